"""Triangle meshes (warp_ibl.geometry.meshes) against float64 brute force and closed forms.

The brute force is a NumPy Moller-Trumbore over every (ray, triangle) pair in float64; baked,
instanced and mixed builds of one scene must agree with it and with each other.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from warp_ibl.geometry.meshes import MeshesData, build_meshes
from warp_ibl.scene.description import MeshInstance, Scene, TriangleMesh
from warp_ibl.testing.queries import query_kernel, run_queries

T_INF = 1.0e20


@functools.cache
def _kernel(flags: tuple[bool, bool, bool]):
    """One trace kernel per specialization (``MeshGeometry.flags``; a handful of compiles for the file)."""
    from warp_ibl.geometry.meshes import make_mesh_funcs

    return query_kernel(MeshesData, *make_mesh_funcs(*flags))


def trace(geo, ro, rd, t_max=T_INF):
    res = run_queries(_kernel(geo.flags), geo.data, ro, rd, t_max)
    for key in ("t", "n", "g", "uv"):
        assert np.all(np.isfinite(res[key])), f"non-finite {key}"
    hit = res["t"] < T_INF
    for key in ("n", "g"):
        assert np.all(np.abs(np.linalg.norm(res[key][hit], axis=1) - 1.0) < 1e-5), f"{key} not unit"
    np.testing.assert_array_equal(res["occ"].astype(bool), hit)  # occlusion agrees with intersection
    return res


# ------------------------------------------------------------------------------------------ meshes


def flat_mesh(name, points, tris, uvs=None, mats=None) -> TriangleMesh:
    """A mesh whose corner normals are its (winding) face normals."""
    points = np.asarray(points, np.float32)
    tris = np.asarray(tris, np.int32)
    p = points[tris].astype(np.float64)
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    ln = np.linalg.norm(n, axis=1, keepdims=True)
    n = np.where(ln > 0, n / np.where(ln > 0, ln, 1), 0)
    return TriangleMesh(name, points, tris, np.repeat(n, 3, axis=0).astype(np.float32), uvs, mats)


def cube_mesh(half=1.0) -> TriangleMesh:
    p = np.array([[x, y, z] for x in (-half, half) for y in (-half, half) for z in (-half, half)])
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    tris = [t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))]
    return flat_mesh("cube", p, tris)


def uv_sphere(r=1.0, n_lat=24, n_lon=48) -> TriangleMesh:
    """Lat-long sphere, outward winding, radial corner normals, (u, v) corner uvs."""
    pts = [[0.0, r, 0.0]]
    for i in range(1, n_lat):
        th = np.pi * i / n_lat
        for j in range(n_lon):
            ph = 2 * np.pi * j / n_lon
            pts.append([r * np.sin(th) * np.sin(ph), r * np.cos(th), r * np.sin(th) * np.cos(ph)])
    pts.append([0.0, -r, 0.0])
    pts = np.array(pts)
    bottom = len(pts) - 1

    def vid(i, j):
        return 1 + (i - 1) * n_lon + (j % n_lon)

    tris = []
    for j in range(n_lon):
        tris.append((0, vid(1, j), vid(1, j + 1)))
        tris.append((bottom, vid(n_lat - 1, j + 1), vid(n_lat - 1, j)))
        for i in range(1, n_lat - 1):
            a, b, c, d = vid(i, j), vid(i + 1, j), vid(i + 1, j + 1), vid(i, j + 1)
            tris += [(a, b, c), (a, c, d)]
    tris = np.array(tris)
    # make the winding outward (checked per triangle, so the construction order above does not matter)
    p = pts[tris]
    outward = np.sum(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]) * p.mean(axis=1), axis=1) > 0
    tris[~outward] = tris[~outward][:, [0, 2, 1]]
    corners = pts[tris.reshape(-1)]
    normals = corners / np.linalg.norm(corners, axis=1, keepdims=True)
    uvs = np.stack(
        [0.5 + np.arctan2(corners[:, 0], corners[:, 2]) / (2 * np.pi), np.arccos(corners[:, 1] / r) / np.pi], 1
    )
    return TriangleMesh(
        "sphere", pts.astype(np.float32), tris.astype(np.int32), normals.astype(np.float32), uvs.astype(np.float32)
    )


# ------------------------------------------------------------------------------------- brute force


def world_triangles(scene: Scene):
    """All placed triangles in world space (float64), with corner normals/uvs and resolved materials."""
    P, N, UV, M = [], [], [], []
    for inst in scene.instances:
        mesh = scene.meshes[inst.mesh]
        m = np.asarray(inst.world_from_object, np.float64)
        p = mesh.points.astype(np.float64)[mesh.triangles] @ m[:3, :3].T + m[:3, 3]
        ntw = np.linalg.inv(m[:3, :3]).T
        n = mesh.corner_normals.astype(np.float64).reshape(-1, 3, 3) @ ntw.T
        P.append(p)
        N.append(n)
        uv = np.zeros((len(p), 3, 2)) if mesh.corner_uvs is None else mesh.corner_uvs.reshape(-1, 3, 2)
        UV.append(uv)
        tm = np.full(len(p), -1) if mesh.triangle_materials is None else mesh.triangle_materials
        M.append(np.where(tm >= 0, tm, inst.material))
        # the outward normal of a placed triangle: its winding normal, flipped by a mirroring transform
        if np.linalg.det(m[:3, :3]) < 0:
            P[-1] = p[:, [0, 2, 1]]
            N[-1] = n[:, [0, 2, 1]]
            UV[-1] = uv[:, [0, 2, 1]]
    return np.concatenate(P), np.concatenate(N), np.concatenate(UV), np.concatenate(M)


def brute_force(tri, ro, rd):
    """Nearest Moller-Trumbore hit per ray in float64: (t, face, b1, b2, edge margin); t = inf on a miss."""
    ro = ro.astype(np.float64)[:, None, :]
    rd = rd.astype(np.float64)[:, None, :]
    p0, e1, e2 = tri[None, :, 0], tri[None, :, 1] - tri[None, :, 0], tri[None, :, 2] - tri[None, :, 0]
    pv = np.cross(rd, e2)
    det = np.sum(e1 * pv, axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / det
        tv = ro - p0
        b1 = np.sum(tv * pv, axis=-1) * inv
        qv = np.cross(tv, e1)
        b2 = np.sum(rd * qv, axis=-1) * inv
        t = np.sum(e2 * qv, axis=-1) * inv
    margin = np.minimum(np.minimum(b1, b2), 1 - b1 - b2)
    ok = (det != 0) & (margin >= 0) & (t > 0)
    t = np.where(ok, t, np.inf)
    face = np.argmin(t, axis=1)
    rows = np.arange(len(t))
    tt = t[rows, face]
    # rays that pass within 1e-5 (barycentric) of some triangle's edge, near the nearest hit: hit-or-miss
    # and which face is a rounding question there
    near_edge = (np.abs(margin) < 1e-5) & (
        np.where(np.isfinite(t), t, 0) <= np.where(np.isfinite(tt), tt, np.inf)[:, None] * 1.001 + 1e-9
    )
    near_edge |= (np.abs(margin) < 1e-5) & ~np.isfinite(tt)[:, None]
    return tt, face, b1[rows, face], b2[rows, face], near_edge.any(axis=1)


def shade_reference(tri, nrm, uv, mats, face, b1, b2):
    """Geometric normal, interpolated normal, uv and material at brute-force hits (corner weights 1-b1-b2, b1, b2)."""
    w = np.stack([1 - b1 - b2, b1, b2], axis=1)[:, :, None]
    p = tri[face]
    g = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    n = np.sum(nrm[face] * w, axis=1)
    return g, n, np.sum(uv[face] * w, axis=1), mats[face]


def angle_deg(a, b):
    a = a / np.linalg.norm(a, axis=1, keepdims=True)
    b = b / np.linalg.norm(b, axis=1, keepdims=True)
    return np.degrees(np.arccos(np.clip(np.sum(a * b, axis=1), -1.0, 1.0)))


def random_rays(rng, lo, hi, n, dist=10.0):
    c = 0.5 * (lo + hi)
    ext = 0.5 * (hi - lo) * 1.1
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    ro = c + d * (dist + np.linalg.norm(ext))
    rd = c + rng.uniform(-1, 1, (n, 3)) * ext - ro
    return ro, rd / np.linalg.norm(rd, axis=1, keepdims=True)


def affine(rng, mirror=False, offset=3.0):
    s = rng.uniform(0.5, 2.0, 3)
    if mirror:
        s[0] = -s[0]
    m = np.eye(4)
    m[:3, :3] = Rotation.random(random_state=rng).as_matrix() @ np.diag(s)
    m[:3, 3] = rng.uniform(-offset, offset, 3)
    return m


def check_vs_brute_force(scene, geo, ro, rd, max_unsure=0.02, normal_tol_deg=0.05):
    got = trace(geo, ro, rd)
    tri, nrm, uv, mats = world_triangles(scene)
    t_ref, face, b1, b2, unsure = brute_force(tri, ro, rd)
    assert unsure.mean() <= max_unsure
    hit_ref = np.isfinite(t_ref)
    hit = got["t"] < T_INF
    sure = ~unsure
    np.testing.assert_array_equal(hit[sure], hit_ref[sure])
    h = hit & hit_ref & sure
    assert h.sum() > 50
    assert np.max(np.abs(got["t"][h] - t_ref[h]) / t_ref[h]) < 1e-5
    g, n, uv_ref, mat_ref = shade_reference(tri, nrm, uv, mats, face[h], b1[h], b2[h])
    assert angle_deg(got["g"][h], g).max() < normal_tol_deg
    assert angle_deg(got["n"][h], n).max() < normal_tol_deg
    np.testing.assert_allclose(got["uv"][h], uv_ref, atol=1e-4)
    np.testing.assert_array_equal(got["mat"][h], mat_ref)
    lo, hi = geo.bounds
    p = ro[hit] + got["t"][hit, None] * rd[hit]
    span = np.max(hi - lo)
    assert np.all(p >= lo - 1e-4 * span) and np.all(p <= hi + 1e-4 * span)
    return got


# ------------------------------------------------------------------------------------------- tests


def test_cube_mesh_matches_analytic_box():
    """Planar faces: t and the face normal are exact (slab test in float64)."""
    rng = np.random.default_rng(1)
    scene = Scene(meshes=[cube_mesh(0.75)], instances=[MeshInstance(0)])
    geo = build_meshes(scene, "cpu")
    assert geo.has_world_mesh and not geo.has_instances
    ro, rd = random_rays(rng, np.full(3, -0.75), np.full(3, 0.75), 800)
    got = trace(geo, ro, rd)
    with np.errstate(divide="ignore", invalid="ignore"):
        t0 = (-0.75 - ro) / rd
        t1 = (0.75 - ro) / rd
    t_near = np.minimum(t0, t1).max(axis=1)
    t_far = np.maximum(t0, t1).min(axis=1)
    hit_ref = t_near < t_far
    p_ref = ro + t_near[:, None] * rd
    # rays within 1e-5 of an edge are ambiguous
    sure = np.sort(np.abs(np.abs(p_ref) - 0.75), axis=1)[:, 1] > 1e-5
    hit = got["t"] < T_INF
    np.testing.assert_array_equal(hit[sure], hit_ref[sure])
    h = hit & hit_ref & sure
    assert h.sum() > 300
    assert np.max(np.abs(got["t"][h] - t_near[h]) / t_near[h]) < 1e-5
    axis = np.argmin(np.abs(np.abs(p_ref[h]) - 0.75), axis=1)
    n_ref = np.zeros((h.sum(), 3))
    n_ref[np.arange(h.sum()), axis] = np.sign(p_ref[h][np.arange(h.sum()), axis])
    np.testing.assert_allclose(got["g"][h], n_ref, atol=1e-6)
    np.testing.assert_allclose(got["n"][h], n_ref, atol=1e-6)


def test_triangulated_sphere_vs_analytic_and_brute_force():
    r = 1.5
    rng = np.random.default_rng(2)
    mesh = uv_sphere(r)
    scene = Scene(meshes=[mesh], instances=[MeshInstance(0, material=3)])
    geo = build_meshes(scene, "cpu")
    ro, rd = random_rays(rng, np.full(3, -r), np.full(3, r), 1000)
    got = check_vs_brute_force(scene, geo, ro, rd)
    hit = got["t"] < T_INF
    # analytic sphere: an inscribed polyhedron's hits lie in the shell [r cos(max half edge angle), r] and
    # the interpolated (radial) normals stay within a facet's angle of the true normal
    p = ro[hit] + got["t"][hit, None] * rd[hit]
    rad = np.linalg.norm(p, axis=1)
    half_angle = np.pi / 24  # lat spacing pi/24; lon spacing 2 pi/48 (same)
    assert np.all(rad <= r * (1 + 1e-5)) and np.all(rad >= r * np.cos(half_angle) ** 2)
    assert angle_deg(got["n"][hit], p).max() < np.degrees(2 * half_angle)
    assert np.all(got["mat"][hit] == 3)


def _scene_with_instances(rng):
    sphere = uv_sphere(0.8, 10, 20)
    sphere.triangle_materials = np.where(np.arange(len(sphere.triangles)) % 3 == 0, 7, -1).astype(np.int32)
    cube = cube_mesh(0.6)
    cube.corner_uvs = rng.uniform(0, 1, (3 * len(cube.triangles), 2)).astype(np.float32)
    instances = [
        MeshInstance(0, affine(rng), material=1),
        MeshInstance(0, affine(rng, mirror=True), material=2),
        MeshInstance(0, affine(rng), material=4),
        MeshInstance(1, affine(rng), material=5),  # placed once
        MeshInstance(1, affine(rng, mirror=True), material=6),
    ]
    return Scene(meshes=[sphere, cube], instances=instances)


def test_instanced_equals_baked_and_brute_force():
    rng = np.random.default_rng(3)
    scene = _scene_with_instances(rng)
    all_baked = build_meshes(scene, "cpu", instance_threshold=10**9)
    all_inst = build_meshes(scene, "cpu", instance_threshold=1)
    assert all_baked.has_world_mesh and not all_baked.has_instances
    assert all_inst.has_instances and not all_inst.has_world_mesh and all_inst.num_instances == 5
    mixed = build_meshes(scene, "cpu", instance_threshold=3)  # sphere instanced, cube baked
    assert mixed.has_world_mesh and mixed.has_instances and mixed.num_instances == 3
    lo, hi = all_baked.bounds
    ro, rd = random_rays(rng, lo, hi, 1500)
    results = [check_vs_brute_force(scene, g, ro, rd) for g in (all_baked, mixed, all_inst)]
    base = results[0]
    both = (base["t"] < T_INF) & np.all([r["t"] < T_INF for r in results], axis=0)
    for other in results[1:]:
        np.testing.assert_array_equal(other["t"] < T_INF, base["t"] < T_INF)
        assert np.max(np.abs(other["t"][both] - base["t"][both]) / base["t"][both]) < 1e-5
        assert angle_deg(other["n"][both], base["n"][both]).max() < 0.05
        assert angle_deg(other["g"][both], base["g"][both]).max() < 0.05
        np.testing.assert_array_equal(other["mat"], base["mat"])
        np.testing.assert_allclose(other["uv"], base["uv"], atol=1e-4)
    # t_max: hits at or beyond it are ignored by both queries
    t_cut = np.where(both, base["t"] * rng.choice([0.5, 2.0], len(ro)), T_INF)
    for g in (all_baked, mixed, all_inst):
        got = trace(g, ro, rd, t_max=t_cut)
        np.testing.assert_array_equal(got["t"] < T_INF, both & (t_cut > base["t"]))


def test_ray_from_inside_closed_mesh_hits_far_side():
    rng = np.random.default_rng(4)
    scene = Scene(meshes=[uv_sphere(1.0)], instances=[MeshInstance(0, affine(rng))])
    for threshold in (1, 2):
        geo = build_meshes(scene, "cpu", instance_threshold=threshold)
        centre = scene.instances[0].world_from_object[:3, 3]
        ro = centre + rng.uniform(-0.3, 0.3, (300, 3))
        rd = rng.normal(size=(300, 3))
        rd /= np.linalg.norm(rd, axis=1, keepdims=True)
        got = check_vs_brute_force(scene, geo, ro, rd)
        assert np.all(got["t"] < T_INF)
        assert np.all(np.sum(got["g"] * rd, axis=1) > 0)  # outward winding normal, seen from inside


def test_inverted_winding_flips_only_the_geometric_normal():
    cube = cube_mesh(1.0)
    inverted = TriangleMesh("inv", cube.points, cube.triangles[:, [0, 2, 1]].copy(), cube.corner_normals.copy())
    scene = Scene(meshes=[cube, inverted], instances=[MeshInstance(0), MeshInstance(1, material=1)])
    ro = np.array([[0.2, 0.3, 5.0], [0.1, 5.0, -0.2], [-5.0, 0.0, 0.4]])
    rd = np.array([[0.0, 0.0, -1.0], [0.0, -1.0, 0.0], [1.0, 0.0, 0.0]])
    for threshold in (1, 3):
        res = []
        for which in (0, 1):
            sc = Scene(meshes=scene.meshes, instances=[scene.instances[which]])
            res.append(trace(build_meshes(sc, "cpu", instance_threshold=threshold), ro, rd))
        np.testing.assert_allclose(res[0]["t"], [4.0, 4.0, 4.0], rtol=1e-6)
        np.testing.assert_allclose(res[1]["t"], res[0]["t"], rtol=1e-6)
        np.testing.assert_allclose(res[1]["g"], -res[0]["g"], atol=1e-6)
        np.testing.assert_allclose(res[1]["n"], res[0]["n"], atol=1e-6)  # authored normals kept as they are
        np.testing.assert_allclose(res[0]["g"], [[0, 0, 1], [0, 1, 0], [-1, 0, 0]], atol=1e-6)


def test_degenerate_and_sliver_triangles_never_give_nan():
    """Zero-area triangles (collinear, repeated index), slivers, and corner normals that cancel or are zero."""
    pts = np.array(
        [
            [0, 0, 0], [1, 0, 0], [2, 0, 0],  # collinear
            [0, 1, 0], [1, 1, 0], [0.5, 1 + 1e-7, 0],  # sliver (height 1e-7)
            [3, 0, 0], [4, 0, 0], [3, 1, 0],  # a proper triangle with cancelling corner normals
            [5, 0, 0], [6, 0, 0], [5, 1, 0],  # a proper triangle with zero corner normals
        ],
        dtype=np.float64,
    )  # fmt: skip
    tris = np.array([[0, 1, 2], [0, 0, 1], [3, 4, 5], [6, 7, 8], [9, 10, 11], [1, 1, 1]])
    mesh = flat_mesh("degenerate", pts, tris)
    cn = mesh.corner_normals.copy()
    cn[9:12] = [[0, 0, 1], [0, 0, -1], [0, 0, 0]]
    cn[12:15] = 0.0
    mesh.corner_normals = cn
    scene = Scene(meshes=[mesh], instances=[MeshInstance(0), MeshInstance(0, affine(np.random.default_rng(5)))])
    # rays aimed at every triangle, along and across its plane, through vertices and edges
    rng = np.random.default_rng(6)
    w = rng.dirichlet([1, 1, 1], size=(60, len(tris)))  # random points on every triangle
    on_tris = np.einsum("sfk,fkc->sfc", w, pts[tris]).reshape(-1, 3)
    targets = np.concatenate([pts, pts[tris].mean(axis=1), on_tris])
    ro_list, rd_list = [], []
    for d in ([0, 0, -1], [0, 0, 1], [1, 0, 0], [0, 1, 0], [1, 1e-7, 0], [0.3, 0.2, -1]):
        d = np.array(d, float) / np.linalg.norm(d)
        ro_list.append(targets - 3 * d)
        rd_list.append(np.tile(d, (len(targets), 1)))
    ro, rd = np.concatenate(ro_list), np.concatenate(rd_list)
    for threshold in (1, 3):
        geo = build_meshes(scene, "cpu", instance_threshold=threshold)
        got = trace(geo, ro, rd)  # trace() asserts finite, unit normals
        hit = got["t"] < T_INF
        assert hit.sum() > 100
        # zero corner normals (triangle 4 of the untransformed placement): shading normal = geometric normal
        p = ro[hit] + got["t"][hit, None] * rd[hit]
        on4 = (p[:, 0] > 5.001) & (p[:, 1] > 0.001) & ((p[:, 0] - 5) + p[:, 1] < 0.999) & (np.abs(p[:, 2]) < 1e-5)
        assert on4.sum() > 20
        np.testing.assert_allclose(got["n"][hit][on4], got["g"][hit][on4], atol=1e-6)
        np.testing.assert_allclose(np.abs(got["g"][hit][on4][:, 2]), 1.0, atol=1e-6)


def test_empty_and_unplaced_meshes():
    empty = TriangleMesh(
        "empty", np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int32), np.zeros((0, 3), np.float32)
    )
    for scene in (Scene(), Scene(meshes=[cube_mesh()]), Scene(meshes=[empty], instances=[MeshInstance(0)])):
        geo = build_meshes(scene, "cpu")
        assert not geo.has_world_mesh and not geo.has_instances
        assert np.all(geo.bounds[0] == np.inf) and np.all(geo.bounds[1] == -np.inf)
        got = trace(geo, np.zeros((2, 3)), np.array([[0, 0, 1.0], [1, 0, 0]]))
        assert np.all(got["t"] >= T_INF)
    with pytest.raises(ValueError):
        bad = TriangleMesh(
            "bad", np.zeros((3, 3), np.float32), np.array([[0, 1, 5]], np.int32), np.zeros((3, 3), np.float32)
        )
        build_meshes(Scene(meshes=[bad], instances=[MeshInstance(0)]))
    with pytest.raises(ValueError):
        build_meshes(Scene(meshes=[cube_mesh()], instances=[MeshInstance(3)]))


def test_far_from_origin_instances():
    """A cube 1e4 units away, baked and instanced: t relative error < 1e-5 and exact face normals."""
    rng = np.random.default_rng(8)
    m = np.eye(4)
    m[:3, 3] = [1.0e4, -3.0e3, 2.0e3]
    scene = Scene(meshes=[cube_mesh(1.0)], instances=[MeshInstance(0, m)])
    for threshold in (1, 2):
        geo = build_meshes(scene, "cpu", instance_threshold=threshold)
        ro, rd = random_rays(rng, m[:3, 3] - 1, m[:3, 3] + 1, 400, dist=20.0)
        check_vs_brute_force(scene, geo, ro.astype(np.float32), rd.astype(np.float32), max_unsure=0.05)


def test_secondary_rays_do_not_self_intersect():
    """Offset origins (hit.offset_origin's rule) on a convex mesh: outward rays escape, inward ones exit."""
    rng = np.random.default_rng(9)
    for far in (False, True):
        m = affine(rng)
        if far:
            m[:3, 3] += [2.0e3, 1.0e3, -1.5e3]
        scene = Scene(meshes=[uv_sphere(1.0, 12, 24)], instances=[MeshInstance(0, m)])
        for threshold in (1, 2):
            geo = build_meshes(scene, "cpu", instance_threshold=threshold)
            ro, rd = random_rays(rng, *geo.bounds, 400)
            ro, rd = ro.astype(np.float32), rd.astype(np.float32)
            first = trace(geo, ro, rd)
            hit = first["t"] < T_INF
            p = (ro[hit] + first["t"][hit, None] * rd[hit]).astype(np.float32)
            g = first["g"][hit]
            d = rng.normal(size=p.shape)
            d /= np.linalg.norm(d, axis=1, keepdims=True)
            d = np.where(np.sum(d * g, axis=1, keepdims=True) > 0, d, -d).astype(np.float32)
            scale = np.maximum(np.abs(p).max(axis=1), 1.0)
            out = trace(geo, p + g * (1e-4 * scale)[:, None], d)
            assert not np.any(out["t"] < T_INF), "an outward ray hit the mesh it left"
            if not far:
                steep = np.sum(-d * g, axis=1) < -0.3
                back = trace(geo, p[steep] - g[steep] * (1e-4 * scale[steep])[:, None], -d[steep])
                assert np.all(back["t"] < T_INF)
                assert np.all(np.sum(back["g"] * -d[steep], axis=1) > 0), "self-hit on entry"


@pytest.mark.parametrize("scale, shift, big", [(1.0e4, 0.0, True), (1.0e7, 0.0, True), (1.0e5, 3.0e5, False)])
def test_rays_leaving_huge_triangles_never_hit_them(scale, shift, big):
    """A tilted two-triangle quad of half size ``scale`` (a floor under a unit scene): rays leaving it from
    offset_origin's offsets must escape, rays arriving must hit where float64 says, in both the baked and the
    instanced build. Around the origin it is baked and traced in float64: Warp's float32 test alone let 30%
    (1e4) to 48% (1e7) of the leaving rays near the origin hit the quad again. Moved 3e5 away, the offsets
    grow enough for the float32 test (``big`` False): that choice must be safe too."""
    from warp_ibl.geometry.hit import OFFSET_ABS, OFFSET_REL

    rng = np.random.default_rng(12)
    m = np.eye(4)
    m[:3, :3] = Rotation.from_euler("xz", [14.0, -9.0], degrees=True).as_matrix() * scale
    m[:3, 3] = (shift, 0.0, 0.0)
    quad = flat_mesh("floor", [[-1, 0, -1], [1, 0, -1], [1, 0, 1], [-1, 0, 1]], [[0, 2, 1], [0, 3, 2]])
    scene = Scene(meshes=[quad], instances=[MeshInstance(0, m)])
    for threshold in (1, 2):
        geo = build_meshes(scene, "cpu", instance_threshold=threshold)
        assert geo.has_big_triangles == big and geo.has_instances == (threshold == 1 and not big)
        # points on the stored (float32) triangles, half of them within 10 units of the quad's centre
        v = (quad.points.astype(np.float64) @ m[:3, :3].T + m[:3, 3]).astype(np.float32).astype(np.float64)
        n = 4000
        w = rng.dirichlet(np.ones(3), n)
        corners = np.array([v[[0, 2, 1]], v[[0, 3, 2]]])[rng.integers(0, 2, n)]
        p = np.einsum("nk,nkj->nj", w, corners)
        near = rng.random(n) < 0.5
        p[near] = m[:3, 3] + (p[near] - m[:3, 3]) * (10.0 / scale)
        p = p.astype(np.float32)
        g = (m[:3, :3] @ [0.0, 1.0, 0.0]) / scale
        d = rng.normal(size=(n, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        up = np.where(np.sum(d * g, axis=1, keepdims=True) > 0, d, -d)
        eps = (OFFSET_ABS + OFFSET_REL * np.abs(p).max(axis=1))[:, None]
        out = trace(geo, (p + g * eps).astype(np.float32), up.astype(np.float32))
        assert not np.any(out["t"] < T_INF), f"{np.mean(out['t'] < T_INF):.1%} of the leaving rays hit the quad"
        below = trace(geo, (p - g * eps).astype(np.float32), (-up).astype(np.float32))
        assert not np.any(below["t"] < T_INF), "rays leaving the underside hit the quad"
        # arriving: from 3 units above, towards the sampled points; t within float32 rounding of the truth
        ro = (p + 3.0 * g).astype(np.float32)
        rd = (p - ro) / np.linalg.norm(p - ro, axis=1, keepdims=True)
        got = trace(geo, ro, rd.astype(np.float32))
        t_ref = np.sum((v[0] - ro) * g, axis=1) / np.sum(rd.astype(np.float32) * g, axis=1)
        assert np.all(got["t"] < T_INF)
        assert np.max(np.abs(got["t"] - t_ref)) < 1e-5 * (1.0 + np.abs(ro).max())
        np.testing.assert_allclose(got["g"], np.broadcast_to(g, got["g"].shape), atol=1e-6)
