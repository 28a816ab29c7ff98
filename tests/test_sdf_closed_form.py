"""Closed-form intervals (sdf/intervals.py): spheres, sharp boxes, half-spaces and hard intersections of them at
a solid's root are hit without marching, at the exact ray-solid interval (float64 reference below)."""

from __future__ import annotations

import numpy as np
from test_sdf_bvh import _xf, trace

from warp_ibl.scene.description import SdfNode, SdfSolid


def _box(size, m=None, rounding=0.0):
    return SdfNode("box", params={"size": tuple(size), "rounding": rounding}, parent_from_local=_m(m))


def _m(m):
    return np.eye(4) if m is None else m


def _solids(rng):
    tilt = _xf(rng, 0.3)
    plane = SdfNode("plane", params={"normal": (0.3, 1.0, -0.2), "offset": 0.1}, parent_from_local=tilt)
    return [
        SdfSolid(SdfNode("sphere", params={"radius": 0.7}), _xf(rng, 3.0), 0, "sphere"),
        SdfSolid(_box((1.2, 0.4, 0.8)), _xf(rng, 3.0), 1, "box"),
        # a floor like sdf_primitives': a half-space cut to a box, here with transformed operands
        SdfSolid(SdfNode("intersection", children=[plane, _box((3.0, 2.0, 2.5), _xf(rng, 0.2))]), _xf(rng, 3.0), 2),
        SdfSolid(
            SdfNode("intersection", children=[_box((1.0, 1.0, 1.0)), SdfNode("sphere", params={"radius": 0.65})]),
            _xf(rng, 3.0),
            3,
            "cube cut by a ball",
        ),
        # operands with translations only (their own transform kind: p - t, directions and normals unchanged)
        SdfSolid(
            SdfNode(
                "intersection",
                children=[
                    _box((1.0, 0.8, 1.2), _moved(0.2, -0.1, 0.15)),
                    SdfNode("sphere", params={"radius": 0.7}, parent_from_local=_moved(-0.1, 0.05, 0.0)),
                ],
            ),
            _xf(rng, 3.0),
            4,
            "translated box cut by a translated ball",
        ),  # fmt: skip
    ]


def _moved(x, y, z):
    m = np.eye(4)
    m[:3, 3] = (x, y, z)
    return m


def _interval(node: SdfNode, o, d):
    """Float64 (t0, t1, n0, n1) of the ray o + t d inside the node (in its parent's frame; d of any length)."""
    m = np.asarray(node.parent_from_local, np.float64)
    inv = np.linalg.inv(m)
    o, d = inv[:3, :3] @ o + inv[:3, 3], inv[:3, :3] @ d
    kind, p = node.kind, node.params
    if kind == "sphere":
        a, b, c = d @ d, o @ d, o @ o - p["radius"] ** 2
        disc = b * b - a * c
        if disc <= 0:
            return np.inf, -np.inf, None, None
        t0, t1 = (-b - np.sqrt(disc)) / a, (-b + np.sqrt(disc)) / a
        n0, n1 = o + d * t0, o + d * t1
    elif kind == "box":
        half = 0.5 * np.asarray(p["size"], np.float64)
        with np.errstate(divide="ignore", invalid="ignore"):
            a, b = (-half - o) / d, (half - o) / d
        lo, hi = np.minimum(a, b), np.maximum(a, b)
        i0, i1 = int(np.argmax(lo)), int(np.argmin(hi))
        t0, t1 = lo[i0], hi[i1]
        n0, n1 = np.zeros(3), np.zeros(3)
        n0[i0], n1[i1] = -np.sign(d[i0]), np.sign(d[i1])
    elif kind == "plane":
        n = np.asarray(p["normal"], np.float64) / np.linalg.norm(p["normal"])
        t = (p["offset"] - n @ o) / (n @ d)
        t0, t1, n0, n1 = (t, np.inf, n, None) if n @ d < 0 else (-np.inf, t, None, n)
    else:  # a hard intersection
        t0, t1, n0, n1 = -np.inf, np.inf, None, None
        for child in node.children:
            c0, c1, cn0, cn1 = _interval(child, o, d)
            if c0 > t0:
                t0, n0 = c0, cn0
            if c1 < t1:
                t1, n1 = c1, cn1
    lin = inv[:3, :3].T  # outward normals back to the parent frame
    return t0, t1, None if n0 is None else lin @ n0, None if n1 is None else lin @ n1


def _reference(solids, o, d):
    """Nearest crossing (t, unit normal) over the solids: the entry from outside, the exit from inside."""
    best_t, best_n = np.inf, np.zeros(3)
    for s in solids:
        root = SdfNode(
            s.root.kind, params=s.root.params, children=s.root.children, parent_from_local=s.world_from_object
        )
        t0, t1, n0, n1 = _interval(root, o, d)
        if t0 < t1:
            t, n = (t0, n0) if t0 >= 0 else (t1, n1)
            if 0 <= t < best_t:
                best_t, best_n = t, n / np.linalg.norm(n)
    return best_t, best_n


def _rays(solids, rng, n):
    centres = np.array([s.world_from_object[:3, 3] for s in solids])
    o = rng.uniform(-8, 8, size=(n, 3))
    o[: n // 5] = centres[rng.integers(0, len(solids), n // 5)] + rng.normal(scale=0.1, size=(n // 5, 3))  # inside
    aim = centres[rng.integers(0, len(solids), n)] + rng.normal(scale=0.6, size=(n, 3))
    d = aim - o
    d[: n // 5] = rng.normal(size=(n // 5, 3))
    return o, d / np.linalg.norm(d, axis=1, keepdims=True)


def test_closed_form_hits_match_exact_intervals_with_no_field_evaluation():
    rng = np.random.default_rng(3)
    solids = _solids(rng)
    ro, rd = _rays(solids, rng, 2000)
    t, nrm, _, evals = trace(solids, ro.astype(np.float32), rd.astype(np.float32), use_bvh=True)
    ref = [_reference(solids, ro[i].astype(np.float32).astype(np.float64), rd[i]) for i in range(len(ro))]
    t_ref = np.array([r[0] for r in ref])
    n_ref = np.array([r[1] for r in ref])
    hit = np.isfinite(t_ref)
    assert 0.3 < hit.mean() < 0.95
    # rays within float32 noise of an edge or a tangent may go either way
    agree = (t < 1e29) == hit
    assert agree.mean() > 0.999, np.flatnonzero(~agree)[:10]
    both = hit & (t < 1e29)
    np.testing.assert_allclose(t[both], t_ref[both], rtol=1e-4, atol=1e-4)
    assert np.mean(np.sum(nrm[both] * n_ref[both], axis=1) > 0.9999) > 0.995
    assert np.all(evals == 0)  # none of these is marched


def test_rounded_boxes_and_smooth_intersections_are_marched():
    """Their numbers rule the closed form out: the same structures march (field evaluations), and still hit."""
    rounded = SdfSolid(_box((1.0, 1.0, 1.0), rounding=0.1), np.eye(4), 0)
    smooth = SdfSolid(SdfNode("intersection", children=[_box((1.0, 1.0, 1.0)), _box((0.5, 2.0, 0.5))],
                              smoothness=0.05), np.eye(4), 0)  # fmt: skip
    ro = np.array([[0.0, 0.0, 5.0]], np.float32)
    rd = np.array([[0.0, 0.0, -1.0]], np.float32)
    for solid, depth in ((rounded, 0.5), (smooth, 0.25)):
        t, _, _, evals = trace([solid], ro, rd, use_bvh=True)
        assert evals[0] > 0
        np.testing.assert_allclose(t[0], 5.0 - depth, atol=2e-3)


def test_zero_thickness_and_tangent_rays_miss():
    """A box of zero height is a skin, not a surface; a ray touching a sphere at one point does not cross it."""
    flat = SdfSolid(_box((1.0, 0.0, 1.0)), np.eye(4), 0)
    ball = SdfSolid(SdfNode("sphere", params={"radius": 1.0}), np.eye(4), 0)
    ro = np.array([[0.0, 3.0, 0.0], [-3.0, 1.0, 0.0]], np.float32)
    rd = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0]], np.float32)
    assert trace([flat], ro[:1], rd[:1], use_bvh=True)[0][0] > 1e29
    assert trace([ball], ro[1:], rd[1:], use_bvh=True)[0][0] > 1e29
