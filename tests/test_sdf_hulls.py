"""Rays that start in a solid's box outside it (secondary rays leaving its surface): the convex hull field and
the cutter exit (``warp_ibl/geometry/sdf/hulls.py``) spare them marches and steps, never a hit."""

from __future__ import annotations

import functools

import numpy as np
import warp as wp
from test_sdf_bvh import trace

from warp_ibl.geometry.sdf import SdfData, evaluate_fields
from warp_ibl.geometry.sdf.hulls import has_cutter, has_hull, hull_dispatch
from warp_ibl.geometry.sdf.params import BLOCK_BASE, BLOCK_CLASS, BLOCK_XFORM, SOLID_BLOCK, affine_point
from warp_ibl.geometry.sdf.tracer import _data, _pack
from warp_ibl.scene.description import SdfNode, SdfSolid

RNG = np.random.default_rng(1414)


def _placed(t, scale=1.0, angle=0.0):
    m = np.eye(4)
    c, s = np.cos(angle), np.sin(angle)
    m[:3, :3] = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]) * scale
    m[:3, 3] = t
    return m


def _solids() -> list[SdfSolid]:
    """Hard and smooth subtractions and intersections over convex primitives, placed, and convex primitives
    alone; one template each (the test is about the structures, not the count)."""
    box = SdfNode("box", params={"size": (1.2, 1.0, 0.8), "rounding": 0.1})
    hole = SdfNode("sphere", params={"radius": 0.6}, parent_from_local=_placed((0.3, 0.3, 0.3)))
    sharp = SdfNode("box", params={"size": (1.0, 1.0, 1.0), "rounding": 0.0})
    slot = SdfNode("box", params={"size": (0.4, 2.0, 0.4), "rounding": 0.0}, parent_from_local=_placed((0.2, 0, 0)))
    cyl = SdfNode("cylinder", params={"height": 1.4, "radius": 0.5}, parent_from_local=_placed((0, 0, 0), 1.2, 0.4))
    torus = SdfNode("torus", params={"major_radius": 0.5, "minor_radius": 0.2})
    roots = [
        SdfNode("subtraction", children=[box, hole]),  # the grid piece: a ball's bite out of a rounded box
        SdfNode("subtraction", children=[sharp, slot, hole]),  # two cutters, one closed form on the first face
        SdfNode("subtraction", children=[box, hole], smoothness=0.15),  # smooth: the hull holds, no cutter exit
        SdfNode("intersection", children=[torus, cyl]),  # the hull is the second operand
        SdfNode("capsule", params={"height": 0.8, "radius": 0.35}),
        SdfNode("cone", params={"height": 1.0, "bottom_radius": 0.5, "top_radius": 0.2}),
    ]
    return [SdfSolid(r, _placed((2.5 * i, 0.2 * i, 0.0), 1.0 + 0.1 * i, 0.3 * i), i) for i, r in enumerate(roots)]


@functools.cache
def _hull_kernel(hull):
    @wp.kernel(enable_backward=False, module="unique")
    def k(data: SdfData, pts: wp.array(dtype=wp.vec3), out: wp.array2d(dtype=float)):
        s, i = wp.tid()
        so = s * SOLID_BLOCK
        P = data.params
        p = affine_point(P, so + BLOCK_XFORM, pts[i])
        out[s, i] = hull(data, int(P[so + BLOCK_CLASS]), int(P[so + BLOCK_BASE]), p)

    return k


def test_the_hull_field_lies_below_the_solid_field():
    """field >= hull at every point (so the solid lies inside the hull), with the hull the first operand's field
    (an intersection's first convex one) in the object frame, and the classes that have one."""
    solids = _solids()
    structures, classes, values, curves, _ = _pack(solids)
    assert [has_hull(s) for s in structures] == [True, True, True, True, True, True]
    assert [has_cutter(s) for s in structures] == [True, True, True, False, False, False]
    pts = np.concatenate([RNG.uniform(-1.2, 1.2, (4000, 3)) + [2.5 * i, 0.2 * i, 0] for i in range(len(solids))])
    data = _data(values, curves, "cpu")
    out = wp.zeros((len(solids), len(pts)), dtype=float)
    wp.launch(_hull_kernel(hull_dispatch(classes)), out.shape, inputs=[data, wp.array(pts, dtype=wp.vec3), out])
    hull = out.numpy()
    field = evaluate_fields(solids, pts)
    sigma = np.array([np.linalg.svd(s.world_from_object[:3, :3], compute_uv=False).min() for s in solids])
    # evaluate_fields is in world units (sigma times the object field); the hull is in the object frame
    assert np.all(field / sigma[:, None] >= hull - 1e-5)
    assert np.mean(np.abs(field / sigma[:, None] - hull) < 1e-5) > 0.2  # and equal where the first operand rules


def _trace(solids, ro, rd, hulls):
    t, nrm, _, evals = trace(solids, ro, rd, True, hulls=hulls)  # (intersect's and occluded's hits agree)
    return t, nrm, evals


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def test_rays_leaving_surfaces_hit_what_they_hit_without_the_tests():
    """Secondary rays from surface points (first hits of random rays, offset along the normal, random
    directions on its side), rays from random points in the solids' boxes in random directions, and the first
    rays themselves: the same hits, points and normals with the hull and cutter tests as without, for fewer
    evaluations."""
    solids = _solids()
    n = 6000
    centres = np.array([[2.5 * i, 0.2 * i, 0.0] for i in range(len(solids))])[RNG.integers(0, len(solids), n)]
    ro0 = centres + 3.0 * _unit(RNG.normal(size=(n, 3)))
    rd0 = _unit(centres + RNG.uniform(-0.6, 0.6, (n, 3)) - ro0)
    t0, n0, _ = _trace(solids, ro0, rd0, True)
    hit = t0 < 1e29
    p = ro0[hit] + rd0[hit] * t0[hit, None] + 2e-4 * n0[hit]
    d = _unit(RNG.normal(size=(int(hit.sum()), 3)))
    d = np.where((d * n0[hit]).sum(axis=1, keepdims=True) < 0, -d, d)  # leaving: on the normal's side
    inner = centres[:2000] + RNG.uniform(-1.0, 1.0, (2000, 3))  # anywhere in the boxes, any direction
    ro = np.concatenate([p, inner, ro0])  # and the first rays, from outside the boxes (some through a cutter)
    rd = np.concatenate([d, _unit(RNG.normal(size=(2000, 3))), rd0])
    t, nrm, evals = _trace(solids, ro, rd, True)
    t_ref, nrm_ref, evals_ref = _trace(solids, ro, rd, False)
    both = (t < 1e29) & (t_ref < 1e29)
    np.testing.assert_array_equal(t < 1e29, t_ref < 1e29)
    np.testing.assert_allclose(t[both], t_ref[both], rtol=1e-4, atol=1e-4)
    assert np.mean(np.sum(nrm[both] * nrm_ref[both], axis=1) > 0.999) > 0.999
    assert evals[: len(p)].sum() < 0.8 * evals_ref[: len(p)].sum()  # leaving rays: marches skipped, cut short
