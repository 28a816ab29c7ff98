"""SDF fields (the generated Warp code) against brute-force distances, Lipschitz bounds and smooth-op limits."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from warp_ibl.geometry.sdf import evaluate_fields
from warp_ibl.scene.description import SdfNode, SdfSolid

RNG = np.random.default_rng(7)


def _fib_dirs(n: int) -> np.ndarray:
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    phi = np.pi * (1 + 5**0.5) * i
    s = np.sqrt(1 - z * z)
    return np.stack([s * np.cos(phi), z, s * np.sin(phi)], axis=1)


def _star_surface(inside, n: int = 250_000, r_max: float = 3.0) -> np.ndarray:
    """Surface samples of a convex solid (star-shaped from the origin) by bisection on an inside test."""
    d = _fib_dirs(n)
    lo, hi = np.zeros(n), np.full(n, r_max)
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        ins = inside(d * mid[:, None])
        lo, hi = np.where(ins, mid, lo), np.where(ins, hi, mid)
    return d * (0.5 * (lo + hi))[:, None]


def _seg_dist(p, a, b):
    ab = b - a
    t = np.clip(((p - a) @ ab) / (ab @ ab), 0, 1)
    return np.linalg.norm(p - (a + t[:, None] * ab), axis=1)


# Independent inside tests (canonical frames: axis along Y unless noted).
BOX_HALF = np.array([0.6, 0.4, 0.5])


def _in_box(p, rnd=0.15):
    inner = BOX_HALF - rnd
    return np.linalg.norm(p - np.clip(p, -inner, inner), axis=1) <= rnd


def _in_cone(p, h=1.2, rb=0.6, rt=0.2):
    y = p[:, 1]
    r_at = rb + (rt - rb) * (y + h / 2) / h
    return (np.abs(y) <= h / 2) & (np.hypot(p[:, 0], p[:, 2]) <= r_at)


def _in_cyl(p, h=1.0, r=0.5):
    return (np.abs(p[:, 1]) <= h / 2) & (np.hypot(p[:, 0], p[:, 2]) <= r)


def _in_capsule_x(p, h=1.0, r=0.3):  # axis X
    return _seg_dist(p, np.array([-h / 2, 0, 0]), np.array([h / 2, 0, 0])) <= r


def _torus_surface_z(R=0.8, r=0.25, n=700):  # axis Z: ring in the XY plane
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, n, endpoint=False), np.linspace(0, 2 * np.pi, n // 3, endpoint=False))
    u, v = u.ravel(), v.ravel()
    return np.stack([(R + r * np.cos(v)) * np.cos(u), (R + r * np.cos(v)) * np.sin(u), r * np.sin(v)], axis=1)


def _in_torus_z(p, R=0.8, r=0.25):
    return np.hypot(np.hypot(p[:, 0], p[:, 1]) - R, p[:, 2]) <= r


def _prim(kind, **params):
    return SdfNode(kind=kind, params=params)


PRIMS = {
    "sphere": (_prim("sphere", radius=0.8), lambda p: np.linalg.norm(p, axis=1) <= 0.8),
    "box": (_prim("box", size=(1.2, 0.8, 1.0), rounding=0.15), _in_box),
    "box_sharp": (_prim("box", size=(1.2, 0.8, 1.0), rounding=0.0), lambda p: _in_box(p, rnd=0.0)),
    "cone": (_prim("cone", height=1.2, bottom_radius=0.6, top_radius=0.2, axis=1), _in_cone),
    "cylinder": (_prim("cylinder", height=1.0, radius=0.5, axis=1), _in_cyl),
    "capsule": (_prim("capsule", height=1.0, radius=0.3, axis=0), _in_capsule_x),
    "torus": (_prim("torus", major_radius=0.8, minor_radius=0.25, axis=2), _in_torus_z),
}


def _points(n=4000, scale=1.6):
    return RNG.uniform(-scale, scale, size=(n, 3))


@pytest.fixture(scope="module")
def prim_fields():
    pts = _points()
    solids = [SdfSolid(root=node) for node, _ in PRIMS.values()]
    return pts, dict(zip(PRIMS, evaluate_fields(solids, pts), strict=True))


@pytest.mark.parametrize("name", list(PRIMS))
def test_primitive_matches_brute_force(prim_fields, name):
    pts, fields = prim_fields
    node, inside = PRIMS[name]
    if name == "torus":
        surf = _torus_surface_z()
    elif name == "box_sharp":
        # a sharp box: sample its faces directly (rays from the centre under-sample the edges)
        g = np.linspace(-1, 1, 300)
        a, b = (x.ravel() for x in np.meshgrid(g, g))
        half = np.array([0.6, 0.4, 0.5])
        faces = []
        for ax in range(3):
            o = [i for i in range(3) if i != ax]
            for sgn in (-1, 1):
                f = np.zeros((len(a), 3))
                f[:, o[0]], f[:, o[1]], f[:, ax] = a * half[o[0]], b * half[o[1]], sgn * half[ax]
                faces.append(f)
        surf = np.concatenate(faces)
    else:
        surf = _star_surface(inside)
    dist, _ = cKDTree(surf).query(pts)
    truth = np.where(inside(pts), -dist, dist)
    err = np.abs(fields[name] - truth)
    assert np.all(np.isfinite(fields[name]))
    assert err.max() < 6e-3, f"{name}: max |field - brute force| = {err.max():.2e}"


def test_plane_is_exact():
    n = np.array([1.0, 2.0, 2.0]) / 3.0
    m = np.eye(4)
    m[:3, 3] = [0.2, -0.1, 0.4]
    solid = SdfSolid(root=_prim("plane", normal=tuple(n), offset=0.3), world_from_object=m)
    pts = _points(2000, 5.0)
    f = evaluate_fields([solid], pts)[0]
    np.testing.assert_allclose(f, (pts - m[:3, 3]) @ n - 0.3, atol=2e-6)


def _ops(k_union, k_sub, k_int, rot_scale=1.0):
    """One solid per operation with shared operands (and a transformed operand)."""
    m = np.eye(4)
    c, s = np.cos(0.4), np.sin(0.4)
    m[:3, :3] = rot_scale * np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    m[:3, 3] = [0.5, 0.1, 0.0]

    def operands():
        return [
            _prim("box", size=(1.0, 1.0, 1.0), rounding=0.05),
            SdfNode("sphere", params={"radius": 0.6}, parent_from_local=m.copy()),
            _prim("torus", major_radius=0.7, minor_radius=0.15, axis=0),
        ]

    return [
        SdfSolid(root=SdfNode("union", children=operands(), smoothness=k_union)),
        SdfSolid(root=SdfNode("subtraction", children=operands(), smoothness=k_sub)),
        SdfSolid(root=SdfNode("intersection", children=operands()[:2], smoothness=k_int)),
    ]


def _lipschitz_ratio(solids, n=20000):
    a = _points(n, 2.0)
    step = RNG.normal(size=(n, 3))
    step *= (10 ** RNG.uniform(-3, 0, size=n) / np.linalg.norm(step, axis=1))[:, None]
    b = a + step
    fa, fb = evaluate_fields(solids, a), evaluate_fields(solids, b)
    assert np.all(np.isfinite(fa)) and np.all(np.isfinite(fb))
    return np.max(np.abs(fa - fb) / np.linalg.norm(step, axis=1), axis=1)


def test_lipschitz_primitives():
    solids = [SdfSolid(root=node) for node, _ in PRIMS.values()]
    ratios = _lipschitz_ratio(solids)
    assert np.all(ratios <= 1.0 + 1e-3), dict(zip(PRIMS, ratios, strict=True))


@pytest.mark.parametrize("k", [0.0, 0.25, 5.0])
def test_lipschitz_operations(k):
    ratios = _lipschitz_ratio(_ops(k, k, k))
    assert np.all(ratios <= 1.0 + 1e-3), ratios


def test_lipschitz_nonuniform_scale_stays_bound():
    m = np.diag([2.0, 0.5, 1.0, 1.0])
    solid = SdfSolid(root=_prim("sphere", radius=1.0), world_from_object=m)
    assert _lipschitz_ratio([solid])[0] <= 1.0 + 1e-3
    # the ellipsoid x^2/4 + 4 y^2 + z^2 = 1: the field never exceeds the true distance (sampled surface)
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, 600), np.linspace(0, np.pi, 300))
    surf = np.stack([2 * np.sin(v) * np.cos(u), 0.5 * np.cos(v), np.sin(v) * np.sin(u)], axis=-1).reshape(-1, 3)
    pts = _points(3000, 3.0)
    f = evaluate_fields([solid], pts)[0]
    d, _ = cKDTree(surf).query(pts)
    inside = pts[:, 0] ** 2 / 4 + 4 * pts[:, 1] ** 2 + pts[:, 2] ** 2 <= 1
    assert np.all(np.abs(f) <= d + 1e-2)
    assert np.all((f <= 0) == inside)


def test_smooth_ops_tend_to_hard_ops():
    pts = _points(5000, 2.0)
    hard = evaluate_fields(_ops(0.0, 0.0, 0.0), pts)
    soft = evaluate_fields(_ops(1e-5, 1e-5, 1e-5), pts)
    assert np.abs(hard - soft).max() < 1e-5
    # and a visible blend for k = 0.25: the smooth union is below the hard one near the seams only
    blend = evaluate_fields(_ops(0.25, 0.25, 0.25), pts)
    assert np.all(blend[0] <= hard[0] + 1e-6) and np.all(blend[0] >= hard[0] - 0.25 / 4 * 2 - 1e-6)
    assert np.all(blend[1] >= hard[1] - 1e-6) and np.all(blend[2] >= hard[2] - 1e-6)
    assert (hard[0] - blend[0]).max() > 0.03


def test_huge_k_is_still_a_bound():
    """k = 100: the field stays 1-Lipschitz and below the distance to its own zero set (no false hits)."""
    solids = _ops(100.0, 100.0, 100.0)
    assert np.all(_lipschitz_ratio(solids) <= 1.0 + 1e-3)
    pts = _points(3000, 3.0)
    f = evaluate_fields(solids, pts)
    # zero set of the union by bisection along rays from its centre (it contains the origin)
    d = _fib_dirs(20000)
    lo, hi = np.zeros(len(d)), np.full(len(d), 40.0)
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        ins = evaluate_fields(solids[:1], d * mid[:, None])[0] <= 0
        lo, hi = np.where(ins, mid, lo), np.where(ins, hi, mid)
    surf = d * lo[:, None]
    dist, _ = cKDTree(surf).query(pts)
    assert np.all(f[0] <= dist + 0.05)


def test_smooth_union_formula_is_a_min_not_a_max():
    """The seed's lerp(p, q, h) was a max; far from the blend the smooth union must equal the hard min."""
    a = SdfSolid(root=SdfNode("union", smoothness=0.25, children=[_prim("sphere", radius=0.5)]))
    pts = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0]])
    np.testing.assert_allclose(evaluate_fields([a], pts)[0], [-0.5, 1.5], atol=1e-6)
    two = _ops(0.25, 0.25, 0.25)
    far = np.array([[0.0, 0.0, 0.0], [-5.0, 0.0, 0.0]])  # box 4.5, sphere 4.9, torus 4.9: no blend
    hard = evaluate_fields(_ops(0.0, 0.0, 0.0), far)
    np.testing.assert_allclose(evaluate_fields(two, far)[0][1], hard[0][1], atol=1e-6)
    np.testing.assert_allclose(hard[0][1], 4.5, atol=1e-6)


def _smin(a, b, k):
    """The documented smooth minimum in float64 (design.md): h = clamp(0.5 - 0.5 (a - b) / k, 0, 1)."""
    h = np.clip(0.5 - 0.5 * (a - b) / k, 0.0, 1.0)
    return b + (a - b) * h - k * h * (1.0 - h)


def _moved(kind, t, rot=None, **params):
    node = _prim(kind, **params)
    node.parent_from_local = np.eye(4)
    node.parent_from_local[:3, 3] = t
    if rot is not None:
        node.parent_from_local[:3, :3] = rot
    return node


def test_smooth_union_matches_the_formula_in_and_out_of_the_blend():
    """Two spheres smoothly united (k = 0.3) against the float64 formula, where |a - b| < k (the blend) and where
    it is not (the hard minimum, returned without the blend term): both sides of the threshold are covered."""
    k, c0, c1 = 0.3, np.array([-0.4, 0.0, 0.0]), np.array([0.5, 0.1, 0.0])
    kids = [_moved("sphere", c0, radius=0.5), _moved("sphere", c1, radius=0.35)]
    solid = SdfSolid(root=SdfNode("union", smoothness=k, children=kids))
    pts = _points(6000, 1.5)
    a = np.linalg.norm(pts - c0, axis=1) - 0.5
    b = np.linalg.norm(pts - c1, axis=1) - 0.35
    gap = np.abs(a - b)
    assert (gap < k).mean() > 0.1 and (gap >= k).mean() > 0.3
    np.testing.assert_allclose(evaluate_fields([solid], pts)[0], _smin(a, b, k), atol=2e-6)


def test_translated_and_axis_operands_match_their_own_placement():
    """Operands with a translation, an axial primitive's X or Z axis (a permutation of p - t), and a general
    rotation: a hard union of them is the minimum of each placed as a solid of its own (whose placement takes the
    root path, an affine map of the ray), so the shortcuts for rigid translations are checked against it."""
    from warp_ibl.geometry.sdf.codegen import plan_solid
    from warp_ibl.geometry.sdf.params import XF_AFFINE, XF_AXIS_X, XF_AXIS_Z, XF_TRANSLATE

    c, s = np.cos(0.7), np.sin(0.7)
    rot = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    kids = [
        _moved("box", (0.3, -0.2, 0.1), size=(0.5, 0.3, 0.4), rounding=0.05),
        _moved("torus", (-0.4, 0.2, 0.3), axis=0, major_radius=0.5, minor_radius=0.12),
        _moved("capsule", (0.2, 0.5, -0.3), axis=2, height=0.6, radius=0.15),
        _moved("cone", (-0.1, -0.5, -0.2), axis=0, height=0.5, bottom_radius=0.3, top_radius=0.1),
        _moved("cylinder", (0.4, 0.1, 0.5), rot, axis=2, height=0.4, radius=0.2),
    ]
    union = SdfSolid(root=SdfNode("union", children=kids))
    kinds = [k[1] for k in plan_solid(union, [])[0][2]]
    assert kinds == [XF_TRANSLATE, XF_AXIS_X, XF_AXIS_Z, XF_AXIS_X, XF_AFFINE]
    alone = [SdfSolid(root=_prim(k.kind, **k.params), world_from_object=k.parent_from_local) for k in kids]
    pts = _points(4000, 1.2)
    fields = evaluate_fields([union, *alone], pts)
    np.testing.assert_allclose(fields[0], fields[1:].min(axis=0), atol=2e-6)
