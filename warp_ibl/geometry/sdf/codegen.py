"""CSG trees -> generated Warp code: one nested ``@wp.func`` per node, numbers in a params array.

``plan_solid`` flattens an ``SdfSolid`` into a *structure* (nested tuples: kind, has-transform flag,
children) plus the float parameters and curve records it reads. ``field_func(structure)`` generates
the distance function from the structure alone, reading numbers at fixed offsets of
``SdfData.params``: editing a radius, a transform, a smoothness or a curve's points changes only the
arrays, while a new topology (or a node gaining/losing its transform) generates new code. Factories
are cached by structure, so equal topologies share one compiled module.

Transforms: each non-root node with a non-identity ``parent_from_local`` (times the rotation that takes
a primitive's ``axis`` to +Y) stores ``local_from_parent`` (3x4) and ``sigma``, the matrix's smallest
singular value. The node's distance is ``sigma * d_local(local_from_parent p)``: exact for rigid
motions and uniform scale, and for a non-uniform scale still 1-Lipschitz and never above the true
distance (a point at distance D in the parent is at most D / sigma away in the local frame).
The root's transform is applied to rays instead (the tracer marches in object space).
"""

from __future__ import annotations

import functools
import hashlib
import math

import numpy as np
import warp as wp

from ...scene.description import SdfNode, SdfSolid
from ...scene.errors import SceneError
from .curves import curve_spans, span_bounds, sphere_chain
from .operations import op_intersection, op_subtraction, op_union
from .params import NODE_SIGMA, NODE_XFORM, SOLID_BLOCK, XFORM_SIZE, affine_point, pack_affine
from .primitives import (
    dist_bezier2,
    sd_box,
    sd_capped_cone,
    sd_capsule,
    sd_cylinder,
    sd_plane,
    sd_sphere,
    sd_torus,
)

#: Half-width of the box used for unbounded solids (planes): far beyond any scene, still exact in float32.
BIG = 1.0e6
OPERATIONS = ("union", "subtraction", "intersection")
#: Most spheres a sphere chain may have. The chain is a smooth union folded in order, which no bound can
#: skip a sphere of exactly (a far sphere still shifts the fold), so every field evaluation visits all of them:
#: 1e3 spheres trace ~100x slower than the exact tube of the same curve (32x32 pixels, 2 spp: 1 s against
#: 0.01 s), 1e4 take 10 s, and 1e6 would take hours per frame in launches that cannot be interrupted. The
#: limit is ~7x the bundled seed_curve.usda's 600; longer chains are refused (SceneError) for the tube.
MAX_CHAIN_SPHERES = 4096

# Per primitive kind, the params that are sizes (finite and >= 0) and those that only need to be finite.
SIZE_PARAMS = {
    "sphere": ("radius",),
    "box": ("size", "rounding"),
    "torus": ("major_radius", "minor_radius"),
    "cone": ("height", "bottom_radius", "top_radius"),
    "capsule": ("height", "radius"),
    "cylinder": ("height", "radius"),
    "plane": (),
    "curve": ("radii",),
}
FINITE_PARAMS = {"plane": ("normal", "offset"), "curve": ("points", "smoothness")}


@wp.struct
class SdfData:
    """All numbers of all SDF solids of a scene (topology lives in the generated code)."""

    params: wp.array(dtype=float)
    # Curve records, 4 vec4 per tube span: (A, radius), (B, 0), (C, 0), (bounding centre, bounding radius);
    # 1 vec4 per chain sphere: (centre, radius).
    curves: wp.array(dtype=wp.vec4)


# ------------------------------------------------------------------------------------------ planning

_AXIS_FROM_CANON = {
    0: np.array([[0, 1, 0], [0, 0, 1], [1, 0, 0]], dtype=np.float64),  # canonical +Y -> local +X (cyclic)
    1: np.eye(3),
    2: np.array([[0, 0, 1], [1, 0, 0], [0, 1, 0]], dtype=np.float64),  # canonical +Y -> local +Z (cyclic)
}


def _node_matrix(node: SdfNode) -> np.ndarray:
    """parent_from_canonical: the node's transform times the axis rotation of axial primitives."""
    m = np.asarray(node.parent_from_local, dtype=np.float64).reshape(4, 4).copy()
    axis = node.params.get("axis", 1) if node.kind in ("torus", "cone", "capsule", "cylinder") else 1
    r = np.eye(4)
    r[:3, :3] = _AXIS_FROM_CANON[int(axis)]
    return m @ r


def min_scale(m: np.ndarray) -> float:
    """Smallest singular value of the linear part: the distance scale that keeps a field a bound."""
    return float(np.linalg.svd(np.asarray(m, dtype=np.float64)[:3, :3], compute_uv=False).min())


def _is_identity(m: np.ndarray) -> bool:
    return bool(np.allclose(m, np.eye(4), rtol=0.0, atol=1e-12))


class _Plan:
    """Accumulates params and curve records while walking a tree in the generator's order."""

    def __init__(self, curves: list):
        self.params: list[float] = []
        self.curves = curves  # (n, 4) record arrays, shared by all solids of a geometry
        self.n_curves = sum(len(c) for c in curves)

    def add_curves(self, records: np.ndarray) -> int:
        """Append (n, 4) curve records; returns the index of the first."""
        start = self.n_curves
        self.curves.append(np.asarray(records, dtype=np.float64).reshape(-1, 4))
        self.n_curves += len(self.curves[-1])
        return start

    def node(self, node: SdfNode, m: np.ndarray | None) -> tuple:
        """Structure of ``node``; ``m`` is parent_from_canonical, or None for the root (its matrix goes to the ray)."""
        has_xf = m is not None and not _is_identity(m)
        if has_xf:
            sigma = min_scale(m)
            if not sigma > 1e-12:
                raise ValueError(f"SDF node {node.name or node.kind}: singular transform")
            self.params.extend(pack_affine(np.linalg.inv(m)))  # at NODE_XFORM
            self.params.append(sigma)  # at NODE_SIGMA
        kind, p = node.kind, node.params
        if kind == "sphere":
            self.params.append(p["radius"])
        elif kind == "box":
            size = np.asarray(p["size"], dtype=np.float64) * 0.5
            self.params.extend([*size.tolist(), min(float(p.get("rounding", 0.0)), float(size.min()))])
        elif kind == "torus":
            self.params.extend([p["major_radius"], p["minor_radius"]])
        elif kind == "plane":
            n = np.asarray(p["normal"], dtype=np.float64)
            self.params.extend([*(n / max(np.linalg.norm(n), 1e-30)).tolist(), p.get("offset", 0.0)])
        elif kind == "cone":
            self.params.extend([p["height"], p["bottom_radius"], p["top_radius"]])
        elif kind in ("capsule", "cylinder"):
            self.params.extend([p["height"], p["radius"]])
        elif kind == "curve":
            if p.get("mode", "tube") == "spheres":
                centres, radius, k = sphere_chain(p)
                start = self.add_curves(np.hstack([centres, np.full((len(centres), 1), radius)]))
                self.params.extend([start, len(centres), k])
                return ("chain", has_xf, ())
            spans, radii, _ = curve_spans(p)
            centres, reach = span_bounds(spans, radii)
            if self.n_curves % 4:  # keep tube records 4-aligned after a sphere chain
                self.add_curves(np.zeros((4 - self.n_curves % 4, 4)))
            records = np.zeros((len(spans), 4, 4))
            records[:, :3, :3] = spans
            records[:, 0, 3] = radii
            records[:, 3, :3] = centres
            records[:, 3, 3] = reach
            start = self.add_curves(records.reshape(-1, 4)) // 4
            self.params.extend([start, len(spans)])
        elif kind in OPERATIONS:
            if not node.children:
                raise ValueError(f"SDF {kind} {node.name!r} has no operands")
            self.params.append(max(float(node.smoothness), 0.0))
            kids = tuple(self.node(c, _node_matrix(c)) for c in node.children)
            return (kind, has_xf, kids)
        else:
            raise ValueError(f"unknown SDF node kind {kind!r} ({node.name})")
        return (kind, has_xf, ())


def _node_label(node: SdfNode) -> str:
    return node.name or f"<unnamed {node.kind}>"


def check_node(node: SdfNode) -> None:
    """Refuse, with a SceneError naming the node and the parameter, numbers the field cannot use: a size that
    is NaN, infinite or negative, any other non-finite number, a sphere chain longer than MAX_CHAIN_SPHERES."""
    p = node.params
    for names, sized in ((SIZE_PARAMS.get(node.kind, ()), True), (FINITE_PARAMS.get(node.kind, ()), False)):
        for name in names:
            if name not in p:
                continue
            v = np.asarray(p[name], dtype=np.float64)
            if not np.all(np.isfinite(v)) or (sized and np.any(v < 0.0)):
                what = "finite non-negative" if sized else "finite"
                shown = v.tolist() if v.size <= 4 else f"{v.size} values, some not {what}"
                raise SceneError(
                    f"{node.kind} {name} must be {what}, got {shown}", prim=_node_label(node), attribute=name
                )
    if node.kind == "curve" and p.get("mode", "tube") == "spheres":
        count = int(p.get("sphere_count", 1))
        if count > MAX_CHAIN_SPHERES:
            raise SceneError(
                f"a sphere chain of {count} spheres is over the limit of {MAX_CHAIN_SPHERES} (each field "
                'evaluation visits every sphere); mode "tube" traces the exact tube at any length',
                prim=_node_label(node),
                attribute="sphereCount",
            )
    if not math.isfinite(float(node.smoothness)):
        raise SceneError(f"smoothness must be finite, got {node.smoothness}", prim=_node_label(node))
    m = np.asarray(node.parent_from_local, dtype=np.float64)
    if not np.all(np.isfinite(m)):
        raise SceneError("transform is not finite", prim=_node_label(node))
    for child in node.children:
        check_node(child)


# Params that are counts or flags, not lengths.
_NOT_LENGTHS = ("axis", "degree", "sphere_count", "curve_vertex_counts")


def _node_reach(node: SdfNode) -> float:
    """The largest magnitude of a length in the node's frame: its own numbers and its children's reach."""
    reach = 0.0
    for name, value in node.params.items():
        if name in _NOT_LENGTHS:
            continue
        try:
            v = np.abs(np.asarray(value, dtype=np.float64))
        except (TypeError, ValueError):
            continue  # mode, basis, wrap
        reach = max(reach, float(np.nanmax(v, initial=0.0)))
    for child in node.children:
        reach = max(reach, _frame_reach(_node_matrix(child), _node_reach(child)))
    return reach


def _frame_reach(m: np.ndarray, reach: float) -> float:
    """A bound on |x| in the parent frame for |y| <= reach in the local one, x = m y."""
    with np.errstate(over="ignore", invalid="ignore"):
        return float(np.linalg.norm(m[:3, 3]) + np.linalg.norm(m[:3, :3], 2) * reach)


def solid_reach(solid: SdfSolid) -> float:
    """A bound on the world magnitude of the solid's numbers (sizes, points, offsets, after its transforms):
    what float32 has to hold, and square, while tracing it."""
    return _frame_reach(root_matrix(solid), _node_reach(solid.root))


def root_matrix(solid: SdfSolid) -> np.ndarray:
    """world_from_object of the solid's root (the root's own transform and axis rotation included)."""
    return np.asarray(solid.world_from_object, dtype=np.float64).reshape(4, 4) @ _node_matrix(solid.root)


def plan_solid(solid: SdfSolid, curves: list) -> tuple[tuple, list[float]]:
    """(structure, node params) of one solid; its curve records are appended to ``curves`` as (n, 4) arrays."""
    check_node(solid.root)
    plan = _Plan(curves)
    structure = plan.node(solid.root, None)
    return structure, plan.params


def node_size(structure: tuple) -> int:
    """Number of params the node block (with its subtree) occupies; a pure function of the structure."""
    kind, has_xf, kids = structure
    n = XFORM_SIZE if has_xf else 0
    n += {"sphere": 1, "box": 4, "torus": 2, "plane": 4, "cone": 3, "capsule": 2, "cylinder": 2}.get(kind, 0)
    n += {"curve": 2, "chain": 3}.get(kind, 0)
    if kind in OPERATIONS:
        n += 1 + sum(node_size(k) for k in kids)
    return n


def structure_key(structures: tuple) -> str:
    """A short stable name for a topology (module names, cache keys)."""
    return hashlib.sha1(repr(structures).encode()).hexdigest()[:12]


# ------------------------------------------------------------------------------------------- bounds


def _box_corners(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])


def transform_box(m: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    if np.any(lo > hi):
        return lo, hi  # empty stays empty
    c = _box_corners(np.clip(lo, -BIG, BIG), np.clip(hi, -BIG, BIG)) @ m[:3, :3].T + m[:3, 3]
    return c.min(axis=0), c.max(axis=0)


def node_box(node: SdfNode, c: float, m: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """A box in the parent frame holding every point where the node's field is <= c (c >= 0).

    Smooth unions lower the field by at most k/4 per blend, so their operands are asked for c + k/4;
    smooth subtraction and intersection never lower it. Exact primitives are their box dilated by c.
    """
    m = _node_matrix(node) if m is None else m
    sigma = min_scale(m)
    cl = max(c, 0.0) / sigma  # level c in the parent is at most c / sigma in the local frame
    p, kind = node.params, node.kind
    if kind == "sphere":
        e = np.full(3, p["radius"])
        lo, hi = -e, e
    elif kind == "box":
        e = np.asarray(p["size"], dtype=np.float64) * 0.5
        lo, hi = -e, e
    elif kind == "torus":
        a = p["major_radius"] + p["minor_radius"]
        e = np.array([a, p["minor_radius"], a])
        lo, hi = -e, e
    elif kind == "cone":
        r = max(p["bottom_radius"], p["top_radius"])
        e = np.array([r, 0.5 * p["height"], r])
        lo, hi = -e, e
    elif kind == "capsule":
        e = np.array([p["radius"], 0.5 * p["height"] + p["radius"], p["radius"]])
        lo, hi = -e, e
    elif kind == "cylinder":
        e = np.array([p["radius"], 0.5 * p["height"], p["radius"]])
        lo, hi = -e, e
    elif kind == "plane":
        n = np.asarray(p["normal"], dtype=np.float64)
        n = n / max(np.linalg.norm(n), 1e-30)
        lo, hi = np.full(3, -BIG), np.full(3, BIG)
        for i in range(3):  # an axis-aligned half-space is bounded on one side
            if abs(abs(n[i]) - 1.0) < 1e-12:
                if n[i] > 0:
                    hi[i] = p.get("offset", 0.0)
                else:
                    lo[i] = -p.get("offset", 0.0)
    elif kind == "curve":
        if p.get("mode", "tube") == "spheres":
            pts, radius, k = sphere_chain(p)
            pad = radius + max(len(pts) - 1, 0) * 0.25 * k  # sound: each of n-1 blends lowers <= k/4
        else:
            spans, radii, _ = curve_spans(p)
            pts = spans.reshape(-1, 3)
            pad = float(radii.max()) if len(radii) else 0.0
        if len(pts) == 0:  # no span at all: an empty box (lo > hi) that unions ignore
            lo, hi = np.full(3, BIG), np.full(3, -BIG)
        else:
            lo, hi = pts.min(axis=0) - pad, pts.max(axis=0) + pad
    elif kind == "union":
        k = max(float(node.smoothness), 0.0) * 0.25
        n = len(node.children)
        boxes = []
        for i, child in enumerate(node.children):
            # child i enters the left fold at depth n-1-i (child 0 and 1 both at n-1 blends from the top)
            blends = n - max(i, 1)
            boxes.append(node_box(child, cl + k * blends))
        lo = np.min([b[0] for b in boxes], axis=0)
        hi = np.max([b[1] for b in boxes], axis=0)
        cl = 0.0
    elif kind == "subtraction":
        lo, hi = node_box(node.children[0], cl)
        cl = 0.0
    elif kind == "intersection":
        boxes = [node_box(child, cl) for child in node.children]
        lo = np.max([b[0] for b in boxes], axis=0)
        hi = np.min([b[1] for b in boxes], axis=0)
        cl = 0.0
    else:
        raise ValueError(f"unknown SDF node kind {kind!r}")
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    if np.any(lo > hi):
        return np.full(3, BIG), np.full(3, -BIG)
    return transform_box(m, lo - cl, hi + cl)


def object_box(solid: SdfSolid) -> tuple[np.ndarray, np.ndarray]:
    """The solid's box in its object frame (the frame the tracer marches in), padded for float safety."""
    lo, hi = node_box(solid.root, 0.0, np.eye(4))
    lo, hi = np.maximum(lo, -BIG), np.minimum(hi, BIG)
    if np.all(lo <= hi):
        pad = 1e-4 * max(1.0, float(np.max(np.minimum(np.abs(np.concatenate([lo, hi])), BIG))))
        lo, hi = lo - pad, hi + pad
    return lo, hi


# ----------------------------------------------------------------------------------------- codegen


@wp.func
def _span_distance(data: SdfData, j: int, p: wp.vec3) -> float:
    """Distance from p to the tube around the span whose records start at data.curves[j]."""
    a = data.curves[j]
    b = data.curves[j + 1]
    c = data.curves[j + 2]
    A = wp.vec3(a[0], a[1], a[2])
    return dist_bezier2(p, A, wp.vec3(b[0], b[1], b[2]), wp.vec3(c[0], c[1], c[2])) - a[3]


class _Gen:
    """Builds the closures of one structure; names are unique within the module."""

    def __init__(self, module: str):
        self.module = module
        self.count = 0

    def func(self, f, tag: str):
        self.count += 1
        return wp.func(f, name=f"sdf_{tag}_{self.count}", module=self.module)

    def node(self, structure: tuple, o: int):
        kind, has_xf, kids = structure
        if has_xf:
            inner = self._shape(structure, o + XFORM_SIZE)

            def f_xf(data: SdfData, p: wp.vec3) -> float:
                P = data.params
                return P[o + NODE_SIGMA] * inner(data, affine_point(P, o + NODE_XFORM, p))

            return self.func(f_xf, "xf")
        return self._shape(structure, o)

    def _shape(self, structure: tuple, o: int):  # noqa: C901 - one branch per node kind
        kind, _, kids = structure
        if kind == "sphere":

            def f(data: SdfData, p: wp.vec3) -> float:
                return sd_sphere(p, data.params[o])

        elif kind == "box":

            def f(data: SdfData, p: wp.vec3) -> float:
                P = data.params
                return sd_box(p, wp.vec3(P[o], P[o + 1], P[o + 2]), P[o + 3])

        elif kind == "torus":

            def f(data: SdfData, p: wp.vec3) -> float:
                return sd_torus(p, data.params[o], data.params[o + 1])

        elif kind == "plane":

            def f(data: SdfData, p: wp.vec3) -> float:
                P = data.params
                return sd_plane(p, wp.vec3(P[o], P[o + 1], P[o + 2]), P[o + 3])

        elif kind == "cone":

            def f(data: SdfData, p: wp.vec3) -> float:
                P = data.params
                return sd_capped_cone(p, P[o], P[o + 1], P[o + 2])

        elif kind == "capsule":

            def f(data: SdfData, p: wp.vec3) -> float:
                return sd_capsule(p, data.params[o], data.params[o + 1])

        elif kind == "cylinder":

            def f(data: SdfData, p: wp.vec3) -> float:
                return sd_cylinder(p, data.params[o], data.params[o + 1])

        elif kind == "curve":

            def f(data: SdfData, p: wp.vec3) -> float:
                # Exact tube: min over spans of (distance to span - radius). First the span whose bounding
                # sphere is nearest (usually the winner), then only spans whose bound can still beat it.
                start = int(data.params[o])
                count = int(data.params[o + 1])
                first = int(0)
                first_lower = float(1.0e30)
                for i in range(count):
                    bs = data.curves[4 * (start + i) + 3]
                    lower = wp.length(p - wp.vec3(bs[0], bs[1], bs[2])) - bs[3]
                    if lower < first_lower:
                        first_lower = lower
                        first = i
                best = float(1.0e30)
                if count > 0:
                    best = _span_distance(data, 4 * (start + first), p)
                for i in range(count):
                    j = 4 * (start + i)
                    bs = data.curves[j + 3]
                    lower = wp.length(p - wp.vec3(bs[0], bs[1], bs[2])) - bs[3]
                    if lower < best and i != first:
                        best = wp.min(best, _span_distance(data, j, p))
                return best

        elif kind == "chain":

            def f(data: SdfData, p: wp.vec3) -> float:
                # The seed's chain: spheres smoothly united in order (left fold), k from params.
                start = int(data.params[o])
                count = int(data.params[o + 1])
                k = data.params[o + 2]
                acc = float(1.0e30)
                for i in range(count):
                    s = data.curves[start + i]
                    d = wp.length(p - wp.vec3(s[0], s[1], s[2])) - s[3]
                    if i == 0:
                        acc = d
                    else:
                        acc = op_union(acc, d, k)
                return acc

        elif kind in OPERATIONS:
            op = {"union": op_union, "subtraction": op_subtraction, "intersection": op_intersection}[kind]
            child_o = o + 1  # params[o] is the smoothness
            funcs = []
            for kid in kids:
                funcs.append(self.node(kid, child_o))
                child_o += node_size(kid)
            if len(funcs) == 1:
                return funcs[0]
            return self._fold(op, funcs, o)
        else:
            raise ValueError(f"unknown SDF node kind {kind!r}")
        return self.func(f, kind)

    def _fold(self, op, funcs: list, ko: int):
        """The left fold op(...op(op(f0, f1), f2)..., fn) (smooth operations are not associative), generated as
        a balanced tree of functions that apply a range of operands to an accumulator: nesting depth log2(n),
        so a union of hundreds of children stays within Python's and Warp's recursion limits."""
        first = funcs[0]
        rest = self._apply(op, funcs, 1, len(funcs), ko)

        def f(data: SdfData, p: wp.vec3) -> float:
            return rest(data, p, first(data, p))

        return self.func(f, "op")

    def _apply(self, op, funcs: list, lo: int, hi: int, ko: int):
        if hi - lo == 1:
            g = funcs[lo]

            def one(data: SdfData, p: wp.vec3, acc: float) -> float:
                return op(acc, g(data, p), data.params[ko])

            return self.func(one, "fold")
        mid = (lo + hi) // 2
        left = self._apply(op, funcs, lo, mid, ko)
        right = self._apply(op, funcs, mid, hi, ko)

        def both(data: SdfData, p: wp.vec3, acc: float) -> float:
            return right(data, p, left(data, p, acc))

        return self.func(both, "fold")


def _root_wrapper(inner):
    def root(data: SdfData, p: wp.vec3) -> float:
        return inner(data, p)

    return root


@functools.cache
def field_funcs(structures: tuple) -> tuple:
    """Generated fields ``(data, p_object) -> float`` for each solid structure, with their param offsets."""
    gen = _Gen(f"warp_ibl_sdf_{structure_key(structures)}")
    funcs, offsets = [], []
    o = SOLID_BLOCK * len(structures)
    for i, s in enumerate(structures):
        root = _root_wrapper(gen.node(s, o))
        # The tracer calls a solid's field from several places (march, refinement, normal taps): keeping the
        # root out of line compiles the tree once per solid instead of once per call site (compile time).
        funcs.append(wp.func(root, name=f"sdf_root_{i}", module=gen.module, inline=False))
        offsets.append(o)
        o += node_size(s)
    return tuple(funcs), tuple(offsets), gen.module


def solid_block(solid: SdfSolid, lo: np.ndarray, hi: np.ndarray) -> list[float]:
    """The per-solid numbers: object_from_world (3x4), object box, material, sigma."""
    m = root_matrix(solid)
    if not np.all(np.isfinite(m)) or not min_scale(m) > 1e-12:
        raise ValueError(f"SDF solid {solid.name!r}: singular or non-finite transform")
    inv = np.linalg.inv(m)
    # In the order of params.BLOCK_XFORM, BLOCK_BOX_LO, BLOCK_BOX_HI, BLOCK_MATERIAL, BLOCK_SIGMA.
    block = [*pack_affine(inv), *lo.tolist(), *hi.tolist(), float(solid.material), min_scale(m)]
    assert len(block) == SOLID_BLOCK
    return block


def check_finite(values: list[float], what: str) -> None:
    if not all(math.isfinite(v) for v in values):
        raise ValueError(f"{what}: non-finite SDF parameter")
