"""The layout of ``SdfData.params``, named once for the planner, the generated code and the tracer.

``params`` holds, for solids 0..N-1, one block of ``SOLID_BLOCK`` floats each (at ``SOLID_BLOCK * i``),
then the nodes' numbers in the generator's order. A solid's block::

    BLOCK_XFORM     object_from_world, the 3x4 affine part row by row (12 floats)
    BLOCK_BOX_LO    object-space box lo (3)     BLOCK_BOX_HI  box hi (3)
    BLOCK_MATERIAL  material index (1)          BLOCK_SIGMA   smallest singular value of world_from_object (1)
    BLOCK_CLASS     index of the solid's structure among the scene's distinct structures (1)
    BLOCK_BASE      index in params where the solid's node numbers start (1)
    BLOCK_PARENT    the block's own index for a solid; for a span of a split curve, the curve solid's (1)

Blocks 0..N-1 are the solids; a tube curve at the root of a solid is also split into one block per span
(after the solids), which the BVH holds instead of the whole curve (``tracer.make_sdf_geometry``).

A node with a general transform starts with ``XFORM_SIZE`` floats: local_from_parent (3x4, at ``NODE_XFORM``)
and its sigma (at ``NODE_SIGMA``); a translation (possibly with an axial primitive's axis permutation) with its
3 offsets (``XF_*``, ``xf_size``). Affine maps are packed by ``pack_affine`` and applied by ``affine_point`` /
``affine_vector`` / ``affine_transpose_vector`` (the last maps object normals to world normals: the inverse
transpose of the placement is the transpose of object_from_world's linear part).
"""

from __future__ import annotations

import numpy as np
import warp as wp

AFFINE_SIZE = 12

BLOCK_XFORM = wp.constant(0)
BLOCK_BOX_LO = wp.constant(12)
BLOCK_BOX_HI = wp.constant(15)
BLOCK_MATERIAL = wp.constant(18)
BLOCK_SIGMA = wp.constant(19)
BLOCK_CLASS = wp.constant(20)
BLOCK_BASE = wp.constant(21)
BLOCK_PARENT = wp.constant(22)
SOLID_BLOCK = 23

NODE_XFORM = wp.constant(0)
NODE_SIGMA = wp.constant(12)
XFORM_SIZE = 13

# A node's transform kind (the second element of its structure): none; a translation (3 floats, the parent-frame
# offset t: p_local = p - t); a translation then the axis rotation of an axial primitive along X or Z (3 floats:
# p_local is p - t with its coordinates permuted); any other affine map (XFORM_SIZE floats, as above).
XF_NONE = 0
XF_TRANSLATE = 1
XF_AXIS_X = 2
XF_AXIS_Z = 3
XF_AFFINE = 4
TRANSLATE_SIZE = 3


def xf_size(code: int) -> int:
    """Params a node's transform of kind ``code`` occupies before the node's own numbers."""
    return {XF_NONE: 0, XF_AFFINE: XFORM_SIZE}.get(int(code), TRANSLATE_SIZE)


def pack_affine(m: np.ndarray) -> list[float]:
    """The 3x4 affine part of a 4x4 column-vector matrix, row by row (``AFFINE_SIZE`` floats)."""
    return np.asarray(m, dtype=np.float64)[:3, :4].reshape(-1).tolist()


@wp.func
def affine_point(P: wp.array(dtype=float), o: int, p: wp.vec3) -> wp.vec3:
    """The affine map packed at ``P[o:o + 12]`` applied to a point."""
    return wp.vec3(
        P[o + 0] * p[0] + P[o + 1] * p[1] + P[o + 2] * p[2] + P[o + 3],
        P[o + 4] * p[0] + P[o + 5] * p[1] + P[o + 6] * p[2] + P[o + 7],
        P[o + 8] * p[0] + P[o + 9] * p[1] + P[o + 10] * p[2] + P[o + 11],
    )


@wp.func
def affine_vector(P: wp.array(dtype=float), o: int, v: wp.vec3) -> wp.vec3:
    """Its linear part applied to a vector."""
    return wp.vec3(
        P[o + 0] * v[0] + P[o + 1] * v[1] + P[o + 2] * v[2],
        P[o + 4] * v[0] + P[o + 5] * v[1] + P[o + 6] * v[2],
        P[o + 8] * v[0] + P[o + 9] * v[1] + P[o + 10] * v[2],
    )


@wp.func
def affine_transpose_vector(P: wp.array(dtype=float), o: int, n: wp.vec3) -> wp.vec3:
    """The transpose of its linear part applied to a vector (object normal -> world normal, unnormalized)."""
    return wp.vec3(
        P[o + 0] * n[0] + P[o + 4] * n[1] + P[o + 8] * n[2],
        P[o + 1] * n[0] + P[o + 5] * n[1] + P[o + 9] * n[2],
        P[o + 2] * n[0] + P[o + 6] * n[1] + P[o + 10] * n[2],
    )


@wp.func
def translate_point(P: wp.array(dtype=float), o: int, p: wp.vec3) -> wp.vec3:
    """``p - t`` for the offset t at ``P[o:o + 3]`` (``XF_TRANSLATE``)."""
    return p - wp.vec3(P[o], P[o + 1], P[o + 2])


@wp.func
def axis_x_point(P: wp.array(dtype=float), o: int, p: wp.vec3) -> wp.vec3:
    """``XF_AXIS_X``: p - t in the canonical frame of a primitive whose axis is local X (canonical Y)."""
    q = p - wp.vec3(P[o], P[o + 1], P[o + 2])
    return wp.vec3(q[2], q[0], q[1])


@wp.func
def axis_z_point(P: wp.array(dtype=float), o: int, p: wp.vec3) -> wp.vec3:
    """``XF_AXIS_Z``: p - t in the canonical frame of a primitive whose axis is local Z."""
    q = p - wp.vec3(P[o], P[o + 1], P[o + 2])
    return wp.vec3(q[1], q[2], q[0])


@wp.func
def axis_x_vector(v: wp.vec3) -> wp.vec3:
    return wp.vec3(v[2], v[0], v[1])


@wp.func
def axis_z_vector(v: wp.vec3) -> wp.vec3:
    return wp.vec3(v[1], v[2], v[0])


@wp.func
def axis_x_normal(n: wp.vec3) -> wp.vec3:
    """The inverse permutation of ``axis_x_vector``: a canonical normal back in the parent frame."""
    return wp.vec3(n[1], n[2], n[0])


@wp.func
def axis_z_normal(n: wp.vec3) -> wp.vec3:
    return wp.vec3(n[2], n[0], n[1])


#: The point map of each rigid transform kind (the generated fields call it with the node's offset).
TRANSLATIONS = {XF_TRANSLATE: translate_point, XF_AXIS_X: axis_x_point, XF_AXIS_Z: axis_z_point}
