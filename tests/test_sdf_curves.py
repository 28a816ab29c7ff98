"""Curve tubes: exact distance to B-spline / Bezier / Catmull-Rom curves, radius independent of sampling,
and the seed's sphere chain (whose radius does depend on the sphere count)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from warp_ibl.geometry.sdf import evaluate_field, evaluate_fields
from warp_ibl.geometry.sdf.curves import cubic_to_quadratics, curve_spans
from warp_ibl.scene.description import SdfNode, SdfSolid

RNG = np.random.default_rng(11)


def de_boor(points: np.ndarray, degree: int, t: np.ndarray) -> np.ndarray:
    """Uniform (unclamped) B-spline by De Boor's algorithm, knots 0, 1, ..., n + degree; t in [degree, n]."""
    points = np.asarray(points, np.float64)
    t = np.asarray(t, np.float64)
    n = len(points)
    k = np.clip(np.floor(t).astype(np.int64), degree, n - 1)  # knot span [k, k+1) (the last span is closed)
    d = np.stack([points[k + j - degree] for j in range(degree + 1)], axis=1)  # (M, degree + 1, 3)
    for r in range(1, degree + 1):
        for j in range(degree, r - 1, -1):
            i = j + k - degree  # knots[i] = i for uniform knots
            a = ((t - i) / (degree + 1 - r))[:, None]
            d[:, j] = (1 - a) * d[:, j - 1] + a * d[:, j]
    return d[:, degree]


def _curve(
    points, degree=2, radius=0.1, mode="tube", sphere_count=100, smoothness=0.25, basis="bspline", wrap="nonperiodic"
):
    pts = np.asarray(points, np.float64)
    params = {
        "points": pts,
        "basis": basis,
        "degree": degree,
        "wrap": wrap,
        "curve_vertex_counts": np.array([len(pts)]),
        "radii": np.full(len(pts), radius),
        "mode": mode,
        "sphere_count": sphere_count,
        "smoothness": smoothness,
    }
    return SdfSolid(root=SdfNode("curve", params=params))


def _helix(n, turns=1.5):
    """Control points of a helix-like curve (n of them, same shape for any n)."""
    s = np.linspace(0, 1, n)
    return np.stack([np.cos(2 * np.pi * turns * s), 0.6 * s, np.sin(2 * np.pi * turns * s)], axis=1)


def _brute(solid_points_fn, pts, radius, samples=120_000):
    curve = solid_points_fn(samples)
    d, _ = cKDTree(curve).query(pts)
    return d - radius


@pytest.mark.parametrize("degree", [2, 3])
def test_tube_matches_brute_force_distance(degree):
    ctrl = _helix(12) + RNG.normal(scale=0.05, size=(12, 3))
    r = 0.08
    solid = _curve(ctrl, degree=degree, radius=r)
    pts = RNG.uniform(-1.3, 1.3, size=(3000, 3))
    pts[:, 1] = RNG.uniform(-0.4, 1.0, size=3000)
    f = evaluate_field(solid, pts)
    truth = _brute(lambda m: de_boor(ctrl, degree, np.linspace(degree, len(ctrl), m)), pts, r)
    _, _, err_bound = curve_spans(solid.root.params)
    # brute-force sampling error: spacing^2 / (8 * distance) is tiny; 2e-4 covers it and float32
    assert np.max(np.abs(f - truth)) < 2e-4 + err_bound
    if degree == 3:
        assert err_bound <= 1e-3 * r + 1e-12  # the documented cubic-to-quadratic tolerance


def test_tube_radius_does_not_depend_on_sampling_but_chain_does():
    r = 0.1
    radii = []
    for n in (6, 28, 200):
        ctrl = de_boor(_helix(6), 2, np.linspace(2, 6, n))  # the same curve, sampled by n control points
        solid = _curve(ctrl, radius=r)
        on_curve = de_boor(ctrl, 2, np.linspace(2, len(ctrl), 500))
        f = evaluate_field(solid, on_curve)
        np.testing.assert_allclose(f, -r, atol=1e-5)
        radii.append(-f.mean())
    assert np.ptp(radii) < 1e-5
    # the seed's sphere chain on one curve: its apparent radius grows with the number of spheres (NOTES #4)
    ctrl = _helix(28)
    on_curve = de_boor(ctrl, 2, np.linspace(2.5, 27.5, 200))
    chains = [_curve(ctrl, radius=r, mode="spheres", sphere_count=c, smoothness=0.25) for c in (10, 1000)]
    f10, f1000 = evaluate_fields(chains, on_curve)
    assert -np.median(f1000) > -np.median(f10) + 0.1


def _seed_chain_field(ctrl, n_spheres, r, k, pts):
    """The seed's construction, independently: De Boor positions, spheres smoothly united in order."""
    centres = de_boor(ctrl, 2, np.linspace(2, len(ctrl), n_spheres))
    d = np.linalg.norm(pts[:, None, :] - centres[None], axis=2) - r
    acc = d[:, 0]
    for j in range(1, n_spheres):
        h = np.clip(0.5 - 0.5 * (acc - d[:, j]) / k, 0, 1)
        acc = d[:, j] + (acc - d[:, j]) * h - k * h * (1 - h)
    return acc


def test_sphere_chain_matches_seed_construction():
    ctrl = _helix(28) * 2.0
    pts = RNG.uniform(-2.5, 2.5, size=(2000, 3))
    pts[:, 1] = RNG.uniform(-0.5, 1.7, size=2000)
    for count in (1, 30, 300):
        f = evaluate_field(_curve(ctrl, radius=0.1, mode="spheres", sphere_count=count, smoothness=0.25), pts)
        truth = _seed_chain_field(ctrl, count, 0.1, 0.25, pts)
        np.testing.assert_allclose(f, truth, atol=2e-5)


def _bezier3(c, t):
    t = t[:, None]
    return (1 - t) ** 3 * c[0] + 3 * (1 - t) ** 2 * t * c[1] + 3 * (1 - t) * t**2 * c[2] + t**3 * c[3]


def _catmull_rom(p, t):
    """Uniform Catmull-Rom through p[1] .. p[-2], t in [0, len(p) - 3]."""
    i = np.minimum(np.floor(t).astype(int), len(p) - 4)
    u = (t - i)[:, None]
    p0, p1, p2, p3 = p[i], p[i + 1], p[i + 2], p[i + 3]
    return 0.5 * (
        2 * p1 + (-p0 + p2) * u + (2 * p0 - 5 * p1 + 4 * p2 - p3) * u**2 + (-p0 + 3 * p1 - 3 * p2 + p3) * u**3
    )


def test_basis_curves_bases_match_brute_force():
    ctrl = _helix(7) + RNG.normal(scale=0.1, size=(7, 3))
    r = 0.05
    pts = RNG.uniform(-1.3, 1.3, size=(2000, 3))
    cases = {
        "bezier": (
            lambda m: np.concatenate([_bezier3(ctrl[3 * j : 3 * j + 4], np.linspace(0, 1, m // 2)) for j in range(2)])
        ),
        "catmullRom": (lambda m: _catmull_rom(ctrl, np.linspace(0, len(ctrl) - 3, m))),
        "bspline": (lambda m: de_boor(ctrl, 3, np.linspace(3, len(ctrl), m))),
        "linear": (
            lambda m: np.concatenate(
                [a + (b - a) * np.linspace(0, 1, m // 6)[:, None] for a, b in zip(ctrl[:-1], ctrl[1:], strict=True)]
            )
        ),
    }
    solids = [_curve(ctrl, degree=1 if b == "linear" else 3, radius=r, basis=b) for b in cases]
    fields = evaluate_fields(solids, pts)
    for (name, fn), f in zip(cases.items(), fields, strict=True):
        truth = _brute(fn, pts, r)
        assert np.max(np.abs(f - truth)) < 3e-4, name


def test_cubic_split_error_bound_holds():
    c = np.array([[0, 0, 0], [1, 2, 0], [2, -2, 1], [3, 0, 0]], dtype=np.float64)
    for tol in (1e-1, 1e-3, 1e-5):
        quads, bound = cubic_to_quadratics(c, tol)
        assert bound <= tol or len(quads) == 64
        t = np.linspace(0, 1, 4001)
        exact = _bezier3(c, t)
        m = len(quads)
        u = np.clip(t * m - np.arange(m)[:, None], 0, 1)  # same parameter on each piece
        piece = np.minimum((t * m).astype(int), m - 1)
        uu = t * m - piece
        q = quads[piece]
        approx = (1 - uu)[:, None] ** 2 * q[:, 0] + 2 * (uu * (1 - uu))[:, None] * q[:, 1] + (uu**2)[:, None] * q[:, 2]
        assert np.max(np.linalg.norm(exact - approx, axis=1)) <= bound * (1 + 1e-9) + 1e-12
        del u


def test_degenerate_spans_are_finite():
    """Straight, coincident and nearly straight control points: no NaN, segment distance where straight."""
    ctrl = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [2, 0, 0], [2, 0, 0], [3, 1e-7, 0], [4, 0, 0]], dtype=np.float64)
    solid = _curve(ctrl, radius=0.0)
    pts = np.concatenate([RNG.uniform(-1, 5, size=(2000, 3)), ctrl, [[0.5, 0, 0], [1.5, 0, 0]]])
    f = evaluate_field(solid, pts)
    assert np.all(np.isfinite(f))
    truth = _brute(lambda m: de_boor(ctrl, 2, np.linspace(2, len(ctrl), m)), pts, 0.0)
    assert np.max(np.abs(f - truth)) < 2e-4
