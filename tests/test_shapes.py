"""Implicit USD gprims (warp_ibl.geometry.shapes) against an independent float64 reference.

The reference knows each shape only as a sign function in its USD object frame (a max of convex pieces,
axis handled by index, not by the implementation's canonical frames): it samples the function densely
along the ray, bisects the first sign change and takes the normal from the gradient of the active piece.
Sphere-specific cases (grazing, far away, ellipsoid) use closed forms.
"""

from __future__ import annotations

import zlib

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from warp_ibl.geometry.shapes import ShapesData, intersect_shapes, occluded_shapes, shapes_bounds, upload_shapes
from warp_ibl.scene.description import Shape
from warp_ibl.testing.queries import query_kernel, run_queries

AXES = {"X": 0, "Y": 1, "Z": 2}
SEED_OFFSET = 0  # change to re-run the randomized cases with other rays
T_INF = 1.0e20


def make_trace_kernel(intersect, occluded):
    """A kernel running a pair of shape queries (``make_shape_funcs``) over a batch of rays."""
    return query_kernel(ShapesData, intersect, occluded)


GENERIC_TRACE = make_trace_kernel(intersect_shapes, occluded_shapes)


def trace(shapes, ro, rd, t_max=T_INF, kernel=GENERIC_TRACE):
    """Run intersect_shapes and occluded_shapes (or the queries of another trace kernel) over a batch;
    returns a dict of numpy arrays."""
    return run_queries(kernel, upload_shapes(shapes, "cpu"), ro, rd, t_max)


# ----------------------------------------------------------------------------------------- reference


def _pieces(shape: Shape, p: np.ndarray) -> tuple[np.ndarray, list]:
    """Convex pieces of the shape at object points p (..., 3): values (..., K) and a gradient callback."""
    a = AXES[shape.axis]
    o1, o2 = [i for i in range(3) if i != a]
    z = p[..., a]
    rho = np.hypot(p[..., o1], p[..., o2])
    r, hh = shape.radius, 0.5 * shape.height
    if shape.kind == "sphere":
        return np.linalg.norm(p, axis=-1, keepdims=True) - r
    if shape.kind == "cube":
        return np.abs(p) - 0.5 * shape.size
    if shape.kind == "cylinder":
        return np.stack([rho - r, np.abs(z) - hh], axis=-1)
    if shape.kind == "cone":
        return np.stack([rho - r * (hh - z) / (2 * hh), -z - hh], axis=-1)
    if shape.kind == "capsule":
        zc = np.clip(z, -hh, hh)
        q = p.copy()
        q[..., a] = z - zc
        return np.linalg.norm(q, axis=-1, keepdims=True) - r
    raise AssertionError(shape.kind)


def _piece_grad(shape: Shape, p: np.ndarray, k: int) -> np.ndarray:
    """Outward gradient of piece k at one object point p."""
    a = AXES[shape.axis]
    e = np.zeros(3)
    radial = p.copy()
    radial[a] = 0.0
    radial /= max(np.linalg.norm(radial), 1e-300)
    hh = 0.5 * shape.height
    if shape.kind == "sphere":
        return p
    if shape.kind == "cube":
        e[k] = np.sign(p[k])
        return e
    if shape.kind == "cylinder":
        if k == 0:
            return radial
        e[a] = np.sign(p[a])
        return e
    if shape.kind == "cone":
        if k == 0:
            e[a] = shape.radius / (2 * hh)
            return radial + e
        e[a] = -1.0
        return e
    if shape.kind == "capsule":
        q = p.copy()
        q[a] -= np.clip(p[a], -hh, hh)
        return q
    raise AssertionError(shape.kind)


def reference_hits(shape: Shape, ro: np.ndarray, rd: np.ndarray, t_far: float | None = None):
    """float64 reference (t, world normal, edge flag) per ray; t = inf for a miss.

    The edge flag marks hits within 1e-5 (relative) of an edge between pieces, where the normal is
    ambiguous, and rays that graze the shape within 1e-6 (relative), where hit-or-miss is.
    """
    m = np.asarray(shape.world_from_object, np.float64)
    inv = np.linalg.inv(m)
    o = ro.astype(np.float64) @ inv[:3, :3].T + inv[:3, 3]
    d = rd.astype(np.float64) @ inv[:3, :3].T
    nrm_m = inv[:3, :3].T
    n = len(ro)
    t_hit = np.full(n, np.inf)
    normal = np.zeros((n, 3))
    unsure = np.zeros(n, dtype=bool)
    size = max(shape.radius, 0.5 * shape.height, 0.5 * shape.size, 1e-9) * 4
    if shape.kind == "plane":
        a = AXES[shape.axis]
        w_ax, l_ax = {"Z": (0, 1), "Y": (0, 2), "X": (2, 1)}[shape.axis]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = -o[:, a] / d[:, a]
        p = o + t[:, None] * d
        ok = (t > 0) & (np.abs(p[:, w_ax]) <= shape.width / 2) & (np.abs(p[:, l_ax]) <= shape.length / 2)
        t_hit[ok] = t[ok]
        e = np.zeros(3)
        e[a] = 1.0
        normal[:] = nrm_m @ e
        normal /= np.linalg.norm(normal, axis=1, keepdims=True)
        # rays within a hair of the rectangle's border: hit-or-miss is a rounding question
        edge = np.minimum(shape.width / 2 - np.abs(p[:, w_ax]), shape.length / 2 - np.abs(p[:, l_ax]))
        unsure = np.abs(edge) < 1e-4 * size
        return t_hit, normal, unsure
    dn = np.linalg.norm(d, axis=1)
    t_end = (np.linalg.norm(o, axis=1) + size) / dn if t_far is None else np.full(n, t_far)

    def f(t):
        return _pieces(shape, o + t[:, None] * d).max(axis=-1)

    # Every shape here is convex, so f is convex along a ray: ternary search finds its minimum exactly.
    lo, hi = np.zeros(n), t_end.copy()
    for _ in range(200):
        m1, m2 = lo + (hi - lo) / 3, hi - (hi - lo) / 3
        smaller = f(m1) < f(m2)
        hi = np.where(smaller, m2, hi)
        lo = np.where(smaller, lo, m1)
    t_star = 0.5 * (lo + hi)
    f0, f_star = f(np.zeros(n)), f(t_star)
    inside0 = f0 < 0
    hit = inside0 | (f_star < 0)
    unsure = np.abs(f_star) < 1e-6 * size  # grazing: hit-or-miss is a rounding question
    # first root: in [0, t*] from outside (f: + -> -), in [0, t_end] from inside (f: - -> +)
    lo, hi = np.zeros(n), np.where(inside0, t_end, t_star)
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        past = (f(mid) < 0) != inside0
        hi = np.where(past, mid, hi)
        lo = np.where(past, lo, mid)
    t = 0.5 * (lo + hi)
    for i in np.nonzero(hit)[0]:
        p = o[i] + t[i] * d[i]
        vals = np.atleast_1d(_pieces(shape, p))
        k = int(np.argmax(vals))
        srt = np.sort(vals)
        if len(vals) > 1 and srt[-1] - srt[-2] < 1e-5 * size:
            unsure[i] = True  # on an edge between pieces: the normal is ambiguous
        g = nrm_m @ _piece_grad(shape, p, k)
        t_hit[i] = t[i]
        normal[i] = g / np.linalg.norm(g)
    return t_hit, normal, unsure


def random_transform(rng, mirror: bool = False, scale_range=(0.4, 2.5), offset=3.0) -> np.ndarray:
    """Affine world_from_object: translation @ rotation @ non-uniform scale (optionally mirrored)."""
    s = rng.uniform(*scale_range, size=3)
    if mirror:
        s[rng.integers(3)] *= -1.0
    m = np.eye(4)
    m[:3, :3] = Rotation.random(random_state=rng).as_matrix() @ np.diag(s)
    m[:3, 3] = rng.uniform(-offset, offset, size=3)
    return m


def rays_at(rng, lo, hi, n, dist=12.0):
    """Rays from a sphere around the box towards random points of (a slightly larger) box."""
    c = 0.5 * (lo + hi)
    ext = 0.5 * (hi - lo) * 1.2
    dirs = rng.normal(size=(n, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    ro = c + dirs * (dist + np.linalg.norm(ext))
    target = c + rng.uniform(-1, 1, size=(n, 3)) * ext
    rd = target - ro
    rd /= np.linalg.norm(rd, axis=1, keepdims=True)
    return ro, rd


def angle_deg(a, b):
    a = a / np.linalg.norm(a, axis=1, keepdims=True)
    b = b / np.linalg.norm(b, axis=1, keepdims=True)
    return np.degrees(np.arccos(np.clip(np.sum(a * b, axis=1), -1.0, 1.0)))


SHAPE_CASES = [
    Shape("sphere", radius=1.3),
    Shape("cube", size=1.7),
    Shape("cylinder", radius=0.8, height=2.2, axis="X"),
    Shape("cylinder", radius=1.1, height=0.6, axis="Y"),
    Shape("cone", radius=1.0, height=2.0, axis="Z"),
    Shape("cone", radius=0.5, height=3.0, axis="Y"),
    Shape("capsule", radius=0.6, height=1.5, axis="Y"),
    Shape("capsule", radius=0.9, height=0.4, axis="X"),
    Shape("plane", width=3.0, length=1.2, axis="Z"),
    Shape("plane", width=2.5, length=0.8, axis="Y"),
    Shape("plane", width=1.5, length=2.8, axis="X"),
]


def _case_id(s):
    return f"{s.kind}-{s.axis}"


def check_against_reference(shape, ro, rd, got, max_unsure=0.01):
    t_ref, n_ref, unsure = reference_hits(shape, ro, rd)
    assert unsure.mean() <= max_unsure, f"too many ambiguous rays: {unsure.mean():.3f}"
    for key in ("t", "n", "g", "uv"):
        assert np.all(np.isfinite(got[key])), key
    hit_ref = np.isfinite(t_ref)
    hit = got["t"] < T_INF
    sure = ~unsure
    bad = (hit != hit_ref) & sure
    assert not bad.any(), f"hit/miss disagree on {bad.sum()} rays, e.g. ro={ro[bad][0]}, rd={rd[bad][0]}"
    both = hit & hit_ref
    assert both.sum() > 30, "test rays should hit"
    rel = np.abs(got["t"][both] - t_ref[both]) / t_ref[both]
    assert rel.max() < 1e-4, f"relative t error {rel.max():.2e}"
    nb = both & sure
    ang = angle_deg(got["n"][nb], n_ref[nb])
    assert ang.max() < 0.1, f"normal error {ang.max():.3f} deg"
    np.testing.assert_array_equal(got["n"], got["g"])  # implicit shapes: shading normal = geometric one
    assert np.all(np.abs(np.linalg.norm(got["n"], axis=1) - 1.0) < 1e-5)
    assert np.all((got["uv"][hit] >= -1e-5) & (got["uv"][hit] <= 1 + 1e-5))
    # the occlusion query agrees with the nearest-hit query
    np.testing.assert_array_equal(got["occ"].astype(bool), hit)
    return t_ref, n_ref, unsure


@pytest.mark.parametrize("shape", SHAPE_CASES, ids=_case_id)
def test_rays_from_outside_match_reference(shape):
    rng = np.random.default_rng(zlib.crc32(_case_id(shape).encode()) + SEED_OFFSET)
    for mirror in (False, True):
        shape.world_from_object = random_transform(rng, mirror=mirror)
        lo, hi = shapes_bounds([shape])
        ro, rd = rays_at(rng, lo, hi, 600)
        got = trace([shape], ro, rd)
        check_against_reference(shape, ro, rd, got)
        # every hit point lies in the reported bounds
        hit = got["t"] < T_INF
        p = ro[hit] + got["t"][hit, None] * rd[hit]
        span = np.max(hi - lo)
        assert np.all(p >= lo - 1e-4 * span) and np.all(p <= hi + 1e-4 * span)


@pytest.mark.parametrize("shape", [s for s in SHAPE_CASES if s.kind != "plane"], ids=_case_id)
def test_rays_from_inside_hit_far_side(shape):
    """Origins inside the solid (refraction): one hit, on the boundary, normal along the ray (leaving)."""
    rng = np.random.default_rng(7)
    shape.world_from_object = random_transform(rng)
    lo, hi = shapes_bounds([shape])
    cand = rng.uniform(lo, hi, size=(20000, 3))
    inv = np.linalg.inv(shape.world_from_object)
    obj = cand @ inv[:3, :3].T + inv[:3, 3]
    inside = _pieces(shape, obj).max(axis=-1) < -1e-3
    ro = cand[inside][:400]
    assert len(ro) == 400
    rd = rng.normal(size=(len(ro), 3))
    rd /= np.linalg.norm(rd, axis=1, keepdims=True)
    got = trace([shape], ro, rd)
    assert np.all(got["t"] < T_INF), "a ray from inside a closed solid must hit"
    check_against_reference(shape, ro, rd, got)
    assert np.all(np.sum(got["n"] * rd, axis=1) > 0.0), "the far-side normal is outward, i.e. along the ray"


def test_grazing_sphere_silhouette():
    """Rays passing at r (1 -+ eps) from the centre: hit just inside the silhouette, miss just outside."""
    r, c = 2.0, np.array([0.3, -0.2, 0.5])
    rng = np.random.default_rng(3)
    n = 400
    eps = 10.0 ** rng.uniform(-5, -2, size=n)
    dirs = rng.normal(size=(n, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    perp = np.cross(dirs, rng.normal(size=(n, 3)))
    perp /= np.linalg.norm(perp, axis=1, keepdims=True)
    shape = Shape("sphere", radius=r, world_from_object=np.eye(4))
    shape.world_from_object[:3, 3] = c
    for sign, should_hit in ((-1.0, True), (1.0, False)):
        ro = (c + perp * r * (1 + sign * eps)[:, None] - 6.0 * dirs).astype(np.float32)
        rd = dirs.astype(np.float32)
        got = trace([shape], ro, rd)
        assert np.all(np.isfinite(got["n"]))
        hit = got["t"] < T_INF
        assert hit.all() == should_hit and hit.any() == should_hit
        if should_hit:
            o = ro.astype(np.float64) - c
            d = rd.astype(np.float64)
            b = np.sum(o * d, axis=1)
            disc = b * b - np.sum(d * d, axis=1) * (np.sum(o * o, axis=1) - r * r)
            t_ref = (-b - np.sqrt(disc)) / np.sum(d * d, axis=1)
            assert np.max(np.abs(got["t"] - t_ref) / t_ref) < 1e-4
            n_ref = o + t_ref[:, None] * d
            assert angle_deg(got["n"], n_ref).max() < 0.1
            assert occluded_agrees(got)


def occluded_agrees(got):
    return np.array_equal(got["occ"].astype(bool), got["t"] < T_INF)


@pytest.mark.parametrize("radius", [1.0, 30.0])
def test_far_from_origin(radius):
    """A sphere 1e4 units away, seen from near the origin and from close by: float32 keeps t and normals."""
    rng = np.random.default_rng(11)
    c = np.array([1.0e4, 2.0e3, -5.0e3])
    shape = Shape("sphere", radius=radius)
    shape.world_from_object = np.eye(4)
    shape.world_from_object[:3, 3] = c
    n = 500
    for origin_dist in (1.2e4, 10.0 * radius):
        dirs = rng.normal(size=(n, 3))
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        ro = (c + dirs * origin_dist).astype(np.float32)
        target = c + rng.normal(size=(n, 3)) * 0.4 * radius
        rd = (target - ro).astype(np.float64)
        rd = (rd / np.linalg.norm(rd, axis=1, keepdims=True)).astype(np.float32)
        got = trace([shape], ro, rd)
        o = ro.astype(np.float64) - c
        d = rd.astype(np.float64)
        a = np.sum(d * d, axis=1)
        b = np.sum(o * d, axis=1)
        disc = b * b - a * (np.sum(o * o, axis=1) - radius**2)
        hit_ref = disc > 0
        assert hit_ref.mean() > 0.8
        t_ref = (-b - np.sqrt(np.maximum(disc, 0))) / a
        hit = got["t"] < T_INF
        sure = np.abs(disc) > 1e-4 * radius**2
        np.testing.assert_array_equal(hit[sure], hit_ref[sure])
        hit &= hit_ref
        assert np.max(np.abs(got["t"][hit] - t_ref[hit]) / t_ref[hit]) < 1e-4
        n_ref = o[hit] + t_ref[hit, None] * d[hit]
        assert angle_deg(got["n"][hit], n_ref).max() < 0.1
        assert occluded_agrees(got)


def test_ellipsoid_world_space_closed_form():
    """A scaled, rotated, translated sphere vs the ellipsoid's quadric solved directly in world space."""
    rng = np.random.default_rng(5)
    semi = np.array([3.0, 0.5, 1.5])
    rot = Rotation.random(random_state=rng).as_matrix()
    c = np.array([1.0, -2.0, 0.5])
    m = np.eye(4)
    m[:3, :3] = rot @ np.diag(semi)
    m[:3, 3] = c
    shape = Shape("sphere", radius=1.0, world_from_object=m)
    lo, hi = shapes_bounds([shape])
    # bounds of an ellipsoid: half extent along world axis i is |row i of rot @ diag(semi)|
    half = np.linalg.norm(rot * semi[None, :], axis=1)
    np.testing.assert_allclose(lo, c - half, rtol=0, atol=1e-9)
    np.testing.assert_allclose(hi, c + half, rtol=0, atol=1e-9)
    ro, rd = rays_at(rng, lo, hi, 800)
    got = trace([shape], ro, rd)
    # world-space quadric: (x - c)^T Q (x - c) = 1 with Q = rot diag(1/semi^2) rot^T; gradient Q (x - c)
    q = rot @ np.diag(1.0 / semi**2) @ rot.T
    o = ro.astype(np.float64) - c
    d = rd.astype(np.float64)
    a = np.einsum("ni,ij,nj->n", d, q, d)
    b = np.einsum("ni,ij,nj->n", o, q, d)
    cc = np.einsum("ni,ij,nj->n", o, q, o) - 1.0
    disc = b * b - a * cc
    hit_ref = disc > 0
    t_ref = (-b - np.sqrt(np.maximum(disc, 0))) / a
    hit = got["t"] < T_INF
    sure = np.abs(disc) > 1e-6 * b * b
    np.testing.assert_array_equal(hit[sure], hit_ref[sure])
    h = hit & hit_ref
    assert h.sum() > 200
    assert np.max(np.abs(got["t"][h] - t_ref[h]) / t_ref[h]) < 1e-4
    n_ref = (o[h] + t_ref[h, None] * d[h]) @ q.T
    assert angle_deg(got["n"][h], n_ref).max() < 0.1


def test_nearest_of_many_shapes_and_materials():
    """With several shapes the nearest wins; t_max cuts; the material comes from the hit shape."""
    rng = np.random.default_rng(9)
    shapes = []
    for i, s in enumerate(SHAPE_CASES):
        s2 = Shape(s.kind, radius=s.radius, height=s.height, size=s.size, width=s.width, length=s.length)
        s2.axis = s.axis
        s2.world_from_object = random_transform(rng, offset=4.0, scale_range=(0.5, 1.2))
        s2.material = 10 + i
        shapes.append(s2)
    lo, hi = shapes_bounds(shapes)
    ro, rd = rays_at(rng, lo, hi, 1500)
    per = [reference_hits(s, ro, rd)[0:3:2] for s in shapes]
    t_all = np.stack([p[0] for p in per])
    unsure = np.any(np.stack([p[1] for p in per]), axis=0)
    t_ref = t_all.min(axis=0)
    which = t_all.argmin(axis=0)
    got = trace(shapes, ro, rd)
    ok = ~unsure
    hit_ref = np.isfinite(t_ref)
    hit = got["t"] < T_INF
    np.testing.assert_array_equal(hit[ok], hit_ref[ok])
    h = hit & hit_ref & ok
    assert h.sum() > 200
    assert np.max(np.abs(got["t"][h] - t_ref[h]) / t_ref[h]) < 1e-4
    # skip rays where two shapes are hit at (nearly) the same t
    t_sorted = np.sort(t_all, axis=0)
    with np.errstate(invalid="ignore"):  # inf - inf where a ray hits only one shape
        distinct = h & ~(t_sorted[1] - t_sorted[0] <= 1e-4 * t_sorted[0])
    np.testing.assert_array_equal(got["mat"][distinct], 10 + which[distinct])
    # t_max: the query ignores hits at or beyond it; occlusion agrees
    t_cut = np.where(hit, got["t"] * rng.choice([0.5, 1.5], size=len(ro)), T_INF).astype(np.float32)
    got2 = trace(shapes, ro, rd, t_max=t_cut)
    near_hit = hit & (t_cut > got["t"])
    np.testing.assert_array_equal(got2["t"] < T_INF, near_hit)
    np.testing.assert_array_equal(got2["occ"].astype(bool), near_hit)


def test_degenerate_rays_and_shapes_never_give_nan():
    """Zero directions, rays down the cone's axis onto its apex, parallel to cube faces, zero-size shapes."""
    shapes = [
        Shape("cone", radius=1.0, height=2.0, axis="Y"),
        Shape("cube", size=2.0),
        Shape("sphere", radius=0.0),
        Shape("cylinder", radius=0.0, height=1.0),
        Shape("capsule", radius=0.5, height=0.0),
        Shape("cone", radius=1.0, height=0.0),
        Shape("plane", width=0.0, length=1.0),
        Shape("sphere", radius=1.0, world_from_object=np.diag([1.0, 0.0, 1.0, 1.0])),  # flattened: skipped
    ]
    for i, s in enumerate(shapes):
        m = np.array(s.world_from_object, dtype=np.float64)
        m[0, 3] += 5.0 * i
        s.world_from_object = m
    ro = []
    rd = []
    for i in range(len(shapes)):
        x = 5.0 * i
        ro += [[x, 5, 0], [x, 5, 0], [x, 1, 3], [x + 1, 1, 3], [x, 0, 0], [x, 0, 0], [x, 0, 0], [x, 1, 0]]
        rd += [[0, -1, 0], [0, 0, 0], [0, 0, -1], [0, 0, -1], [1, 0, 0], [0, 1e-30, 0], [0, 0, 1], [0, -1, 0]]
    got = trace(shapes, np.array(ro, float), np.array(rd, float))
    for key in ("t", "n", "g", "uv"):
        assert np.all(np.isfinite(got[key])), key
    hit = got["t"] < T_INF
    assert np.all(np.abs(np.linalg.norm(got["n"][hit], axis=1) - 1.0) < 1e-5)
    # ray straight down onto the cone apex (USD: apex at +height/2): t = 4, normal = the axis
    assert got["t"][0] == pytest.approx(4.0, rel=1e-6)
    np.testing.assert_allclose(got["n"][0], [0, 1, 0], atol=1e-6)
    assert got["t"][1] >= T_INF  # zero direction
    # along the cube's top face plane (y = 1): parallel to the slab, no NaN whichever way it goes
    assert np.all(np.isfinite(got["t"][[8 + 2, 8 + 3]]))


def test_plane_orientation_and_two_sided():
    """USD Plane: width along x for axis Y, normal +axis whichever side is hit."""
    shape = Shape("plane", width=4.0, length=1.0, axis="Y")
    ro = np.array([[1.9, 3, 0], [1.9, -3, 0], [0, 3, 1.9], [0, -3, 0.4], [0, 3, -0.45]], float)
    rd = np.array([[0, -1, 0], [0, 1, 0], [0, -1, 0], [0, 1, 0], [0, -1, 0]], float)
    got = trace([shape], ro, rd)
    np.testing.assert_array_equal(got["t"] < T_INF, [True, True, False, True, True])
    np.testing.assert_allclose(got["n"][got["t"] < T_INF], np.tile([0, 1, 0], (4, 1)), atol=1e-7)
    np.testing.assert_allclose(got["t"][[0, 1]], [3.0, 3.0])


def test_empty_scene_and_bounds():
    got = trace([], np.zeros((3, 3)), np.tile([0, 0, 1.0], (3, 1)))
    assert np.all(got["t"] >= T_INF) and not got["occ"].any()
    assert np.all(got["t"] == np.float32(1.0e30))  # hit.T_INF
    lo, hi = shapes_bounds([])
    assert np.all(lo == np.inf) and np.all(hi == -np.inf)
    with pytest.raises(ValueError):
        upload_shapes([Shape("torus")], "cpu")


def offset_origin_np(p, n, d):
    """NumPy twin of warp_ibl.geometry.hit.offset_origin (float32)."""
    scale = np.maximum(np.max(np.abs(p), axis=1), 1.0).astype(np.float32)
    eps = np.float32(1.0e-4) * scale
    eps = np.where(np.sum(d * n, axis=1) < 0, -eps, eps)
    return (p + n * eps[:, None]).astype(np.float32)


@pytest.mark.parametrize("far", [False, True])
def test_secondary_rays_do_not_self_intersect(far):
    """From offset hit points: outward rays never return to a convex shape; inward ones exit through it.
    Every canonical-frame solver, and the world-space ones (round sphere, axis rectangle)."""
    from warp_ibl.geometry.shapes import AXIS_RECT, ROUND_SPHERE, shape_kinds

    rng = np.random.default_rng(13)
    shapes = []
    for base in SHAPE_CASES:
        shape = Shape(base.kind, radius=base.radius, height=base.height, size=base.size, width=base.width)
        shape.length, shape.axis = base.length, base.axis
        shape.world_from_object = random_transform(rng)
        shapes.append(shape)
    similarity = np.eye(4)
    similarity[:3, :3] = Rotation.random(random_state=rng).as_matrix() * 1.7
    shapes.append(Shape("sphere", radius=0.8, world_from_object=similarity))
    shapes.append(Shape("plane", width=2.5, length=1.5, axis="Y", world_from_object=axis_permuting_transform(rng)))
    assert shape_kinds(shapes[-2:]) == (ROUND_SPHERE, AXIS_RECT)
    for shape in shapes:
        if far:
            shape.world_from_object = shape.world_from_object.copy()
            shape.world_from_object[:3, 3] += [1.0e3, -2.0e3, 5.0e2]
        lo, hi = shapes_bounds([shape])
        ro, rd = rays_at(rng, lo, hi, 400)
        ro, rd = ro.astype(np.float32), rd.astype(np.float32)
        first = trace([shape], ro, rd)
        hit = first["t"] < T_INF
        p = (ro[hit] + first["t"][hit, None] * rd[hit]).astype(np.float32)
        n = first["n"][hit]
        d = rng.normal(size=p.shape)
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        d = np.where(np.sum(d * n, axis=1, keepdims=True) > 0, d, -d).astype(np.float32)  # outward
        second = trace([shape], offset_origin_np(p, n, d), d)
        assert not np.any(second["t"] < T_INF), f"{_case_id(shape)}: an outward ray hit its own surface again"
        if shape.kind == "plane" or far:
            continue  # the plane has no inside; far away the 1e-4 |p| offset is a sizeable part of the shape
        d_in = -d
        steep = np.sum(d_in * n, axis=1) < -0.3
        third = trace([shape], offset_origin_np(p[steep], n[steep], d_in[steep]), d_in[steep])
        assert np.all(third["t"] < T_INF), f"{_case_id(shape)}: an inward ray did not find the far side"
        assert np.all(np.sum(third["n"] * d_in[steep], axis=1) > 0), f"{_case_id(shape)}: self-hit on entry"


def test_specialized_funcs_match_the_generic_ones_and_never_share_a_kernel():
    """The per-scene funcs (only the kinds present, no uv) give the generic funcs' hits, and scenes with
    different kinds get different compiled kernels (a shared cached kernel would test the wrong kinds)."""
    from warp_ibl.geometry.shapes import AXIS_RECT, KIND_IDS, make_shape_funcs, shape_kinds
    from warp_ibl.renderer.camera import camera_from_fov
    from warp_ibl.renderer.passes import PreparedScene, coverage_mask
    from warp_ibl.scene.description import Scene

    rng = np.random.default_rng(21)
    # Unsorted on purpose (a plane before the spheres), and one singular shape that is left out.
    shapes = [Shape("plane", width=6.0, length=6.0, axis="Y", material=3)]
    for k in range(2):
        shapes.append(Shape("sphere", radius=0.5, material=k, world_from_object=random_transform(rng, offset=1.5)))
    shapes.append(Shape("cube", size=1.0, world_from_object=np.diag([0.0, 1.0, 1.0, 1.0])))
    assert shape_kinds(shapes) == (KIND_IDS["sphere"], AXIS_RECT)
    specialized = make_trace_kernel(*make_shape_funcs(shape_kinds(shapes), False))
    lo, hi = shapes_bounds(shapes[:3])
    ro, rd = rays_at(rng, lo, hi, 800)
    want = trace(shapes, ro, rd)
    got = trace(shapes, ro, rd, kernel=specialized)
    assert (want["t"] < T_INF).sum() > 200
    for key in ("t", "n", "mat", "occ"):
        np.testing.assert_array_equal(got[key], want[key], err_msg=key)
    assert not got["uv"].any()  # no texture coordinates without textures

    def one_shape_scene(kind):
        shape = Shape(kind, radius=1.0, size=2.0, width=4.0, length=4.0, axis="Z")
        return Scene(camera=camera_from_fov((0.0, 0.0, 5.0), (0.0, 0.0, 0.0), 40.0), shapes=[shape])

    kernels = set()
    for kind in ("sphere", "cube", "plane"):
        scene = one_shape_scene(kind)
        kernels.add(PreparedScene(scene).kernels()[0].module.name)
        assert coverage_mask(scene, 16, 16)[8, 8], kind  # each hits its own shape in the image centre
    assert len(kernels) == 3


def axis_permuting_transform(rng, scale_range=(0.4, 2.5)) -> np.ndarray:
    """Translation @ a random signed permutation of the axes (a 90-degree rotation or a mirror) @ scale."""
    perm = np.eye(3)[rng.permutation(3)] * rng.choice([-1.0, 1.0], size=3)[:, None]
    m = np.eye(4)
    m[:3, :3] = perm @ np.diag(rng.uniform(*scale_range, size=3) * rng.choice([-1.0, 1.0], size=3))
    m[:3, 3] = rng.uniform(-3.0, 3.0, size=3)
    return m


def canonical_uv_np(shape: Shape, p: np.ndarray) -> np.ndarray:
    """The canonical-frame uv of world points p (sphere: azimuth about +y from +z, latitude; plane: planar)."""
    from warp_ibl.geometry.shapes import _world_from_canonical

    m = _world_from_canonical(shape)
    q = (np.linalg.inv(m) @ np.c_[p, np.ones(len(p))].T).T[:, :3]
    if shape.kind == "sphere":
        r = np.linalg.norm(q, axis=1)
        return np.c_[0.5 + np.arctan2(q[:, 0], q[:, 2]) / (2 * np.pi), 0.5 + np.arcsin(q[:, 1] / r) / np.pi]
    return np.c_[0.5 + 0.5 * q[:, 0] / (0.5 * shape.width), 0.5 + 0.5 * q[:, 1] / (0.5 * shape.length)]


@pytest.mark.parametrize("case", ["round-sphere", "round-sphere-mirrored", "rect-X", "rect-Y", "rect-Z"])
def test_world_space_solvers_match_reference(case):
    """Spheres under similarity transforms and planes under axis-permuting ones get the world-space solvers
    (no canonical transform); they must agree with the reference like the canonical ones, uv included."""
    from warp_ibl.geometry.shapes import AXIS_RECT, ROUND_SPHERE, shape_kinds

    rng = np.random.default_rng(zlib.crc32(case.encode()) + SEED_OFFSET)
    for _ in range(3):
        if case.startswith("round-sphere"):
            m = random_transform(rng, mirror=case.endswith("mirrored"))
            scale = rng.uniform(0.3, 3.0)
            m[:3, :3] = Rotation.random(random_state=rng).as_matrix() * scale * (-1.0 if "mirror" in case else 1.0)
            shape, kind = Shape("sphere", radius=0.9, world_from_object=m), ROUND_SPHERE
        else:
            m = axis_permuting_transform(rng)
            shape, kind = Shape("plane", width=2.6, length=1.1, axis=case[-1], world_from_object=m), AXIS_RECT
        assert shape_kinds([shape]) == (kind,)
        lo, hi = shapes_bounds([shape])
        ro, rd = rays_at(rng, lo, hi, 600)
        got = trace([shape], ro, rd)
        check_against_reference(shape, ro, rd, got)
        hit = got["t"] < T_INF
        p = ro[hit] + got["t"][hit, None] * rd[hit]
        want = canonical_uv_np(shape, p)
        if shape.kind == "sphere":  # the azimuth wraps at the seam
            du = np.abs(got["uv"][hit, 0] - want[:, 0])
            np.testing.assert_array_less(np.minimum(du, 1.0 - du), 1e-4)
            np.testing.assert_allclose(got["uv"][hit, 1], want[:, 1], atol=1e-4)
        else:
            np.testing.assert_allclose(got["uv"][hit], want, atol=1e-4)
        # the plane's normal is its canonical +z mapped to the world (outward under mirroring), as before
        if shape.kind == "plane":
            from warp_ibl.geometry.shapes import _world_from_canonical

            n_world = np.linalg.inv(_world_from_canonical(shape)[:3, :3]).T @ [0.0, 0.0, 1.0]
            n_world /= np.linalg.norm(n_world)
            np.testing.assert_allclose(got["n"][hit], np.tile(n_world, (hit.sum(), 1)), atol=1e-6)


def test_nearly_axis_aligned_plane_keeps_the_general_solver():
    """A plane tilted by a hair more than the tolerance is not an axis rectangle (and still hits right)."""
    from warp_ibl.geometry.shapes import KIND_IDS, shape_kinds

    m = np.eye(4)
    m[:3, :3] = Rotation.from_euler("x", 1e-4, degrees=True).as_matrix()
    shape = Shape("plane", width=2.0, length=2.0, axis="Y", world_from_object=m)
    assert shape_kinds([shape]) == (KIND_IDS["plane"],)
    rng = np.random.default_rng(3)
    lo, hi = shapes_bounds([shape])
    ro, rd = rays_at(rng, lo, hi, 300)
    check_against_reference(shape, ro, rd, trace([shape], ro, rd))
