"""Sphere tracing: hits and normals vs analytic intersections, and the hard cases (grazing, thin, far, inside, TIR)."""

from __future__ import annotations

import functools

import numpy as np
import pytest
import warp as wp

from warp_ibl.geometry.sdf import SdfData, make_sdf_geometry
from warp_ibl.scene.description import SdfNode, SdfSolid

RNG = np.random.default_rng(3)


@functools.cache
def _kernel(intersect, occluded):
    @wp.kernel(enable_backward=False, module="unique")
    def trace(
        data: SdfData,
        ro: wp.array(dtype=wp.vec3),
        rd: wp.array(dtype=wp.vec3),
        t_max: float,
        cone: float,
        out_t: wp.array(dtype=float),
        out_n: wp.array(dtype=wp.vec3),
        out_m: wp.array(dtype=int),
        out_occ: wp.array(dtype=int),
    ):
        i = wp.tid()
        h = intersect(data, ro[i], rd[i], t_max, cone)
        out_t[i] = h.t
        out_n[i] = h.normal
        out_m[i] = h.material
        out_occ[i] = int(occluded(data, ro[i], rd[i], t_max, cone))

    return trace


def trace(solids, ro, rd, t_max=1e30, cone=0.0):
    geom = make_sdf_geometry(solids, "cpu")
    n = len(ro)
    outs = [wp.zeros(n, dtype=float), wp.zeros(n, dtype=wp.vec3), wp.zeros(n, dtype=int), wp.zeros(n, dtype=int)]
    ro_a = wp.array(np.asarray(ro, np.float32), dtype=wp.vec3)
    rd_a = wp.array(np.asarray(rd, np.float32), dtype=wp.vec3)
    wp.launch(_kernel(geom.intersect, geom.occluded), n, inputs=[geom.data, ro_a, rd_a, t_max, cone, *outs])
    t, nrm, mat, occ = (o.numpy() for o in outs)
    assert np.all(np.isfinite(nrm)) and not np.any(np.isnan(t))
    np.testing.assert_array_equal(occ.astype(bool), t < t_max)  # occluded agrees with intersect
    return t, nrm, mat


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _angle_deg(a, b):
    return np.degrees(np.arccos(np.clip(np.sum(_unit(a) * _unit(b), axis=-1), -1, 1)))


def _placement(translate=(0, 0, 0), angle=0.0, axis=(0, 1, 0), scale=1.0):
    ax = _unit(np.asarray(axis, np.float64))
    k = np.array([[0, -ax[2], ax[1]], [ax[2], 0, -ax[0]], [-ax[1], ax[0], 0]])
    r = np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k
    m = np.eye(4)
    m[:3, :3] = scale * r
    m[:3, 3] = translate
    return m


def _sphere(center, radius, material=0):
    return SdfSolid(
        root=SdfNode("sphere", params={"radius": radius}), world_from_object=_placement(center), material=material
    )


def _f32(a):
    """The values the kernel sees: the analytic truth must start from the same float32 rays."""
    return np.asarray(a, np.float32).astype(np.float64)


def _rays_towards(target, n, spread, dist):
    d = _unit(RNG.normal(size=(n, 3)))
    ro = np.asarray(target) - d * dist + RNG.uniform(-spread, spread, size=(n, 3))
    return _f32(ro), _f32(d)


def _sphere_truth(ro, rd, c, r):
    """Ray-sphere in float64 for |rd| != 1 (float32 unit vectors are not exactly unit: it matters at 1e4)."""
    oc = ro - c
    a = np.sum(rd * rd, axis=1)
    b = np.sum(oc * rd, axis=1)
    disc = b * b - a * (np.sum(oc * oc, axis=1) - r * r)
    sq = np.sqrt(np.maximum(disc, 0))
    t0, t1 = (-b - sq) / a, (-b + sq) / a
    t = np.where(t0 > 0, t0, t1)
    return np.where((disc > 0) & (t1 > 0), t, np.inf)


@pytest.mark.parametrize("center", [(0.3, -0.2, 0.1), (1.0e4, -2.0e3, 5.0e3)])
def test_sphere_hits_and_normals(center):
    c = np.asarray(center, np.float64)
    ro, rd = _rays_towards(c, 3000, 1.2, 6.0)
    t, n, mat = trace([_sphere(c, 1.0, material=5)], ro, rd)
    truth = _sphere_truth(ro, rd, c, 1.0)
    hit = np.isfinite(truth)
    # rays that barely graze may legitimately differ by epsilon: compare those that enter by > 1e-3
    oc = ro - c
    b = np.sum(oc * rd, axis=1)
    clear = (1.0 - (np.sum(oc * oc, axis=1) - b * b)) > 2e-3
    assert np.all((t < 1e29)[hit & clear]) and np.all((t >= 1e29)[~hit])
    sel = hit & clear
    assert np.max(np.abs(t[sel] - truth[sel]) / truth[sel]) < 1e-4
    n_true = ro[sel] + rd[sel] * truth[sel, None] - c
    assert np.max(_angle_deg(n[sel], n_true)) < 0.1
    assert np.all(mat[sel] == 5)


def test_rays_starting_inside_exit_with_outward_normals():
    c = np.array([0.2, 0.1, -0.3])
    ro = _f32(c + RNG.uniform(-0.5, 0.5, size=(2000, 3)))
    rd = _f32(_unit(RNG.normal(size=(2000, 3))))
    t, n, _ = trace([_sphere(c, 1.0)], ro, rd)
    truth = _sphere_truth(ro, rd, c, 1.0)
    assert np.max(np.abs(t - truth) / truth) < 1e-4
    p = ro + rd * truth[:, None]
    assert np.max(_angle_deg(n, p - c)) < 0.1


def test_tilted_plane_hits():
    normal = _unit(np.array([0.3, 1.0, -0.2]))
    plane = SdfSolid(root=SdfNode("plane", params={"normal": tuple(normal), "offset": 0.5}))
    ro = _f32(RNG.uniform(-3, 3, size=(2000, 3)) + normal * 4)
    rd = _f32(_unit(RNG.normal(size=(2000, 3))))
    t, n, _ = trace([plane], ro, rd)
    denom = rd @ normal
    truth = (0.5 - ro @ normal) / np.where(np.abs(denom) > 1e-12, denom, 1e-12)
    hit = (truth > 0) & (np.abs(denom) > 1e-3)
    assert np.max(np.abs(t[hit] - truth[hit]) / truth[hit]) < 1e-4
    assert np.max(_angle_deg(n[hit], np.broadcast_to(normal, n[hit].shape))) < 0.1
    assert np.all(t[truth < 0] >= 1e29)


def _torus_truth(ro, rd, R, r):
    """Nearest positive root of the torus quartic (axis Y): (|p|^2 + R^2 - r^2)^2 = 4 R^2 (x^2 + z^2)."""
    out = np.full(len(ro), np.inf)
    for i, (o, d) in enumerate(zip(ro, rd, strict=True)):
        od, oo = o @ d, o @ o
        k = oo + R * R - r * r
        c4, c3, c2 = 1.0, 4 * od, 2 * k + 4 * od * od - 4 * R * R * (d[0] ** 2 + d[2] ** 2)
        c1 = 4 * k * od - 8 * R * R * (o[0] * d[0] + o[2] * d[2])
        c0 = k * k - 4 * R * R * (o[0] ** 2 + o[2] ** 2)
        roots = np.roots([c4, c3, c2, c1, c0])
        real = roots[(np.abs(roots.imag) < 1e-7) & (roots.real > 1e-9)].real
        if len(real):
            out[i] = real.min()
    return out


def test_torus_hits_vs_quartic():
    R, r = 1.0, 0.3
    # axis X in the prim: the quartic is for axis Y, so rotate the rays by the same map
    torus = SdfSolid(root=SdfNode("torus", params={"major_radius": R, "minor_radius": r, "axis": 1}))
    ro, rd = _rays_towards((0, 0, 0), 1500, 1.3, 5.0)
    t, n, _ = trace([torus], ro, rd)
    truth = _torus_truth(ro, rd, R, r)
    hit = np.isfinite(truth)
    p = ro + rd * np.where(hit, truth, 0)[:, None]
    ring = np.stack([p[:, 0], np.zeros(len(p)), p[:, 2]], axis=1)
    ring = _unit(ring) * R
    n_true = p - ring
    # exclude near-tangent rays, where an epsilon decides hit or miss
    cosang = np.abs(np.sum(_unit(n_true) * rd, axis=1))
    clear = hit & (cosang > 0.05)
    assert np.all(t[clear] < 1e29)
    assert np.max(np.abs(t[clear] - truth[clear]) / truth[clear]) < 1e-4
    assert np.max(_angle_deg(n[clear], n_true[clear])) < 0.1
    assert np.all(t[~hit] >= 1e29)


def _box_with_far_operand(half, placement=None):
    """A box united with a small far sphere: the solid's bounding box is much larger than the box."""
    far = np.eye(4)
    far[:3, 3] = [0.0, 3.0, 0.0]
    root = SdfNode(
        "union",
        children=[
            SdfNode("box", params={"size": tuple(2 * np.asarray(half)), "rounding": 0.0}),
            SdfNode("sphere", params={"radius": 0.1}, parent_from_local=far),
        ],
    )
    return SdfSolid(root=root, world_from_object=np.eye(4) if placement is None else placement)


@pytest.mark.parametrize("theta", [1e-2, 1e-3, 1e-4])
def test_grazing_rays_on_box_face_do_not_leak(theta):
    """Rays descending onto the top face at tiny angles hit it (no background through the face)."""
    m = _placement((0.3, -0.4, 0.2), angle=0.7, axis=(1, 2, 3))
    solid = _box_with_far_operand((2.0, 1.0, 2.0), m)
    n = 200
    x0 = RNG.uniform(-1.9, -1.5, n)
    z = RNG.uniform(-1.5, 1.5, n)
    h = RNG.uniform(0.2, 1.0, n) * theta  # the ray meets the face after 0.2 to 1 units
    ro_o = np.stack([x0, 1.0 + h, z], axis=1)
    rd_o = np.broadcast_to(_unit(np.array([np.cos(theta), -np.sin(theta), 0.0])), ro_o.shape)
    ro = ro_o @ m[:3, :3].T + m[:3, 3]
    rd = rd_o @ m[:3, :3].T
    t, nrm, _ = trace([solid], ro, rd)
    truth = h / np.sin(theta)
    assert np.all(t < 1e29), f"{np.sum(t >= 1e29)} of {n} grazing rays leaked"
    # a grazing hit is within epsilon of the face: allow epsilon / sin(theta) along the ray
    assert np.max(np.abs(t - truth)) < 2e-5 / np.sin(theta) + 1e-4
    assert np.all(np.isfinite(nrm))


def test_rays_along_a_face_plane():
    """Rays just inside the plane of a face never pass through the box; rays exactly in it only touch the
    solid's boundary (regularized CSG: a miss is as right as a hit at the edge, nothing else is)."""
    solid = _box_with_far_operand((1.0, 1.0, 1.0))
    n = 100
    y = np.concatenate([np.full(n, 1.0), np.full(n, 1.0 - 1e-5), np.full(n, 1.0 - 1e-3)])
    ro = np.stack([np.full(3 * n, -3.0), y, RNG.uniform(-0.9, 0.9, 3 * n)], axis=1)
    rd = np.tile([1.0, 0.0, 0.0], (3 * n, 1))
    t, _, _ = trace([solid], ro, rd)
    assert np.all(t[n:] < 2.0 + 1e-3)
    assert np.all((t[:n] < 2.0 + 1e-3) | (t[:n] >= 1e29))


def test_thin_features_are_hit():
    """A plate 2e-5 thick (10 epsilons at scale 1) is hit from both sides at many angles."""
    plate = SdfSolid(root=SdfNode("box", params={"size": (2.0, 2e-5, 2.0), "rounding": 0.0}))
    n = 1000
    target = np.stack([RNG.uniform(-0.9, 0.9, n), np.zeros(n), RNG.uniform(-0.9, 0.9, n)], axis=1)
    d = _unit(RNG.normal(size=(n, 3)))
    d[:, 1] = np.sign(d[:, 1]) * np.maximum(np.abs(d[:, 1]), 0.05)
    d = _unit(d)
    ro = target - d * 3.0
    t, nrm, _ = trace([plate], ro, d)
    assert np.all(t < 1e29)
    np.testing.assert_allclose(t, 3.0 - 1e-5 / np.abs(d[:, 1]), atol=2e-4)
    assert np.all(np.abs(nrm[:, 1]) > 0.999)


def test_far_from_origin_with_camera_at_origin():
    """A sphere 1e4 away seen from the origin: hits where float32 allows (t error ~ ulp(1e4))."""
    c = np.array([6.0e3, 4.0e3, -6.0e3])
    dist = np.linalg.norm(c)
    ro = np.zeros((500, 3))
    target = c + RNG.uniform(-0.7, 0.7, size=(500, 3))
    rd = _f32(_unit(target - ro))
    t, n, _ = trace([_sphere(c, 1.0)], ro, rd)
    truth = _sphere_truth(ro, rd, c, 1.0)
    # float32 puts the re-based march origin ~ulp(1e4) = 1e-3 off the ray: silhouettes are that uncertain
    impact = np.linalg.norm(np.cross(c - ro, rd), axis=1)
    hit = np.isfinite(truth) & (impact < 1.0 - 2e-3)
    assert np.all(t[hit] < 1e29)
    assert np.all(t[impact > 1.0 + 2e-3] >= 1e29)
    assert np.max(np.abs(t[hit] - truth[hit]) / dist) < 1e-6
    assert np.all(np.isfinite(n))


def test_nearest_of_several_solids_and_t_max():
    solids = [_sphere((0, 0, 0), 1.0, 1), _sphere((0, 0, -4), 1.0, 2), _sphere((3, 0, 0), 0.5, 3)]
    ro = np.array([[0, 0, 5.0], [0, 0, -10.0], [3, 0, 5.0], [0, 5, 0]])
    rd = np.array([[0, 0, -1.0], [0, 0, 1.0], [0, 0, -1.0], [0, 1.0, 0]])
    t, _, mat = trace(solids, ro, rd)
    np.testing.assert_allclose(t[:3], [4.0, 5.0, 4.5], rtol=1e-5)
    assert t[3] >= 1e29 and list(mat[:3]) == [1, 2, 3]
    t2, _, _ = trace(solids, ro, rd, t_max=4.2)
    assert t2[0] == pytest.approx(4.0, rel=1e-5) and np.all(t2[1:] >= 4.2)


def test_refraction_through_csg_with_total_internal_reflection():
    """A glass CSG bar: entering rays refract, hit the side at steep angles (TIR) and leave at the far end.

    The solid is a box minus a sphere that the paths never reach, so the analytic box is the truth.
    """
    half = np.array([3.0, 0.5, 0.5])
    hole = np.eye(4)
    hole[:3, 3] = [0.0, 0.0, 5.0]
    root = SdfNode(
        "subtraction",
        children=[
            SdfNode("box", params={"size": tuple(2 * half), "rounding": 0.0}),
            SdfNode("sphere", params={"radius": 0.2}, parent_from_local=hole),
        ],
    )
    solid = SdfSolid(root=root)
    eta = 1.5
    n_rays = 64
    # enter through the x = -3 end at 40 degrees: inside, the side walls see ~65 degrees > critical 41.8
    ang = np.radians(40.0)
    ro = np.stack([np.full(n_rays, -4.0), RNG.uniform(-0.3, 0.3, n_rays), RNG.uniform(-0.3, 0.3, n_rays)], axis=1)
    rd = np.tile([np.cos(ang), np.sin(ang), 0.0], (n_rays, 1))
    ro = ro - rd * 0.0
    ro[:, 1] -= np.tan(ang) * 1.0  # reach x = -3 near y in (-0.3, 0.3)
    geom = make_sdf_geometry([solid], "cpu")
    kern = _kernel(geom.intersect, geom.occluded)

    def step(o, d):
        outs = [wp.zeros(len(o), dtype=float), wp.zeros(len(o), dtype=wp.vec3), wp.zeros(len(o), dtype=int)]
        outs.append(wp.zeros(len(o), dtype=int))
        wp.launch(
            kern,
            len(o),
            inputs=[
                geom.data,
                wp.array(o.astype(np.float32), dtype=wp.vec3),
                wp.array(d.astype(np.float32), dtype=wp.vec3),
            ]
            + [1e30, 0.0]
            + outs,
        )
        return outs[0].numpy().astype(np.float64), outs[1].numpy().astype(np.float64)

    def box_exit(o, d):  # analytic: distance to leave the box from inside, and the face normal
        with np.errstate(divide="ignore"):
            tt = np.where(d > 0, (half - o) / d, np.where(d < 0, (-half - o) / d, np.inf))
        ax = np.argmin(tt, axis=1)
        nrm = np.zeros_like(o)
        nrm[np.arange(len(o)), ax] = np.sign(d[np.arange(len(o)), ax])
        return tt[np.arange(len(o)), ax], nrm

    o, d = ro.copy(), rd.copy()
    t, n = step(o, d)
    assert np.all(t < 1e29)
    p = o + d * t[:, None]
    np.testing.assert_allclose(p[:, 0], -3.0, atol=1e-4)
    # refract in (Snell), as the integrator would, and offset inward
    cos_i = -np.sum(n * d, axis=1)
    k = 1 - (1 / eta) ** 2 * (1 - cos_i**2)
    d = _unit(d / eta + n * (cos_i / eta - np.sqrt(k))[:, None])
    o = p - n * 1e-4
    reflections = np.zeros(n_rays, dtype=int)
    for _bounce in range(30):
        active = reflections >= 0
        if not np.any(active):
            break
        t, n = step(o[active], d[active])
        te, ne = box_exit(o[active], d[active])
        assert np.all(t < 1e29), "a ray inside the glass escaped without hitting its surface"
        np.testing.assert_allclose(t, te, rtol=1e-4, atol=1e-4)
        assert np.all(np.sum(n * ne, axis=1) > np.cos(np.radians(0.1)))
        pa = o[active] + d[active] * t[:, None]
        da = d[active]
        cos_i = np.sum(n * da, axis=1)  # leaving: the outward normal faces along d
        k = 1 - eta**2 * (1 - cos_i**2)
        tir = k < 0
        idx = np.flatnonzero(active)
        refl = da - 2 * cos_i[:, None] * n
        o[idx[tir]] = pa[tir] - n[tir] * 1e-4
        d[idx[tir]] = refl[tir]
        reflections[idx[tir]] += 1
        out = ~tir
        assert np.all(np.abs(pa[out, 0] - 3.0) < 1e-3), "only the far end face lets light out"
        reflections[idx[out]] = -1 - reflections[idx[out]]
    assert np.all(reflections < 0), "every path leaves the bar"
    assert np.all(-1 - reflections >= 2)  # several total internal reflections on the way


def test_relaxed_steps_grow_with_the_field_slope():
    """Rays leaving one rounded box of a union across a gap to the other: the relaxed step follows the field's
    slope along the ray (2 / (1 - slope) field values, capped), so a receding field is crossed in fewer
    evaluations than with a fixed omega = 1.6 (17.7 on average here, against 13.0), and the hits on the far
    face are where the plane of that face says."""
    from test_sdf_bvh import trace

    def at(x):
        m = np.eye(4)
        m[0, 3] = x
        return m

    boxes = [
        SdfNode("box", params={"size": (1.0, 1.0, 1.0), "rounding": 0.1}, parent_from_local=at(x)) for x in (-4, 4)
    ]
    solid = SdfSolid(SdfNode("union", children=boxes))
    ang = np.linspace(0.0, 1.2, 64)
    rd = np.stack([np.cos(ang), 0.1 * np.sin(ang), 0.05 * np.sin(ang)], axis=1)
    rd /= np.linalg.norm(rd, axis=1, keepdims=True)
    ro = np.tile([-3.4999, 0.0, 0.0], (len(rd), 1))
    t, _, _, evals = trace([solid], ro, rd, use_bvh=True)
    assert evals.mean() < 15.0
    face = ro + rd * ((3.5 - ro[:, :1]) / rd[:, :1])  # where each ray meets the far face's plane
    flat = np.all(np.abs(face[:, 1:]) < 0.35, axis=1)
    assert flat.sum() > 10
    np.testing.assert_allclose(t[flat], ((3.5 - ro[:, 0]) / rd[:, 0])[flat], rtol=1e-5)


def test_normals_of_tubes_thinner_than_the_pixel_footprint_face_the_ray():
    """Three parallel tubes of radius 0.002, 0.008 apart, seen with a cone whose footprint (the normal's
    finite-difference step) is 0.05: the taps straddle the tubes and the first gradient can point anywhere
    (without the second look, 742 of 1121 hits here had normals facing away from the ray, and secondary rays
    spawned along them started inside a tube). Every hit's normal opposes the ray and points away from its
    tube's axis."""

    def tube(y, z):
        pts = np.array([[-1.0, y, z], [0.0, y, z], [1.0, y, z]])
        params = {"points": pts, "basis": "bspline", "degree": 2, "wrap": "nonperiodic", "mode": "tube"}
        params.update(curve_vertex_counts=np.array([3]), radii=np.full(3, 0.002))
        return SdfNode("curve", params=params)

    axes = np.array([[0.0, 0.0], [0.008, 0.0], [-0.008, 0.004]])  # (y, z) of each tube's axis
    solid = SdfSolid(SdfNode("union", children=[tube(y, z) for y, z in axes]))
    rng = np.random.default_rng(3)
    n = 2000
    ro = np.stack([rng.uniform(-0.4, 0.4, n), rng.uniform(-0.011, 0.011, n), np.full(n, 5.0)], axis=1)
    rd = np.tile([0.0, 0.0, -1.0], (n, 1))
    t, nrm, _ = trace([solid], ro, rd, cone=0.01)  # footprint 0.01 * 5
    hit = t < 1e29
    assert hit.mean() > 0.4
    p = (ro + rd * t[:, None])[hit][:, 1:]
    off = p[:, None, :] - axes[None]  # from each axis to the hit, in (y, z)
    near = np.argmin(np.linalg.norm(off, axis=2), axis=1)
    radial = _unit(off[np.arange(len(p)), near])
    assert np.all(np.sum(nrm[hit] * rd[hit], axis=1) < 0.0)
    assert np.all(np.sum(nrm[hit][:, 1:] * radial, axis=1) > 0.99)
