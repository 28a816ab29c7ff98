"""The CPU's 4-wide triangle BVH (warp_ibl.geometry.mesh_bvh) against a float64 brute force and wp.mesh_query_ray:
random soups, closed meshes hit at their edges and vertices, grazing rays, far from the origin, degenerate and
empty meshes, any-hit against closest-hit, refit, and several BVHs in one array (the instance level)."""

import numpy as np
import warp as wp
from test_meshes import brute_force, uv_sphere

from warp_ibl.geometry import mesh_bvh
from warp_ibl.geometry.mesh_bvh import TriangleBvh, combine
from warp_ibl.testing.queries import NO_HIT, mesh_query_closest


@wp.kernel(enable_backward=False)
def query_kernel(
    b: mesh_bvh.TriangleBvhData,
    base: wp.vec2i,
    o: wp.array(dtype=wp.vec3),
    d: wp.array(dtype=wp.vec3),
    t_max: wp.array(dtype=float),
    hits: wp.array(dtype=wp.vec4),
    occluded: wp.array(dtype=int),
):
    i = wp.tid()
    h = mesh_bvh.bvh_closest(b, base, o[i], d[i], t_max[i])
    hits[i] = wp.vec4(h.t, h.u, h.v, float(h.face))
    occluded[i] = wp.where(mesh_bvh.bvh_any(b, base, o[i], d[i], t_max[i]), 1, 0)


def query(data, ro, rd, t_max=NO_HIT, base=(0, 0)):
    """(t, u, v, face) per ray and the any-hit answer; t = t_max and face -1 on a miss."""
    n = len(ro)
    hits = wp.zeros(n, dtype=wp.vec4, device="cpu")
    occ = wp.zeros(n, dtype=int, device="cpu")
    tm = np.broadcast_to(np.asarray(t_max, np.float32), (n,)).copy()
    args = [wp.array(np.asarray(a, np.float32), dtype=wp.vec3, device="cpu") for a in (ro, rd)]
    wp.launch(query_kernel, n, [data, wp.vec2i(*base), *args, wp.array(tm, device="cpu"), hits, occ], device="cpu")
    return hits.numpy(), occ.numpy().astype(bool)


def warp_query(points, tris, ro, rd):
    mesh = wp.Mesh(
        points=wp.array(np.asarray(points, np.float32), dtype=wp.vec3, device="cpu"),
        indices=wp.array(np.asarray(tris, np.int32).reshape(-1), dtype=wp.int32, device="cpu"),
    )
    hits = wp.zeros(len(ro), dtype=wp.vec4, device="cpu")
    args = [wp.array(np.asarray(a, np.float32), dtype=wp.vec3, device="cpu") for a in (ro, rd)]
    wp.launch(mesh_query_closest, len(ro), [mesh.id, *args, hits], device="cpu")
    return hits.numpy()


def unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def soup(rng, n, spread=1.0, size=0.2, offset=0.0):
    """n random triangles (float32 corners) in a cube of half-size ``spread`` around ``offset``."""
    c = rng.uniform(-spread, spread, (n, 1, 3)) + rng.normal(0.0, size, (n, 3, 3))
    p = (c + offset).reshape(-1, 3).astype(np.float32)
    return p, np.arange(3 * n, dtype=np.int32).reshape(-1, 3)


def rays_at_box(rng, lo, hi, n):
    """Rays from outside the box towards random points in it, and from inside it in random directions."""
    c, r = (lo + hi) / 2, np.linalg.norm(hi - lo)
    o1 = c + unit(rng.normal(size=(n, 3))) * 1.5 * r
    d1 = unit(lo + rng.random((n, 3)) * (hi - lo) - o1)
    o2 = lo + rng.random((n, 3)) * (hi - lo)
    d2 = unit(rng.normal(size=(n, 3)))
    return np.concatenate([o1, o2]).astype(np.float32), np.concatenate([d1, d2]).astype(np.float32)


def check_against_brute_force(points, tris, ro, rd, rel_t=2e-5):
    """Hit/miss, t and face against the float64 brute force, except for rays within rounding of an edge."""
    got, occ = query(TriangleBvh(points, tris).data, ro, rd)
    tri64 = points.astype(np.float64)[tris]
    t_ref, face_ref, _, _, unsure = brute_force(tri64, ro, rd)
    hit, hit_ref = got[:, 3] >= 0, np.isfinite(t_ref)
    sure = ~unsure
    assert unsure.mean() < 0.01
    np.testing.assert_array_equal(hit[sure], hit_ref[sure])
    both = hit & hit_ref & sure
    assert both.sum() > 20
    np.testing.assert_allclose(got[both, 0], t_ref[both], rtol=rel_t, atol=1e-6 * np.abs(points).max())
    same_face = got[both, 3].astype(int) == face_ref[both]
    assert same_face.mean() > 0.999
    np.testing.assert_array_equal(occ, hit)  # any-hit with the same t_max agrees
    return got


def test_random_soups_match_brute_force_and_warp():
    rng = np.random.default_rng(3)
    for n in (1, 5, 37, 3000):
        points, tris = soup(rng, n)
        ro, rd = rays_at_box(rng, points.min(axis=0), points.max(axis=0), 1500)
        got = check_against_brute_force(points, tris, ro, rd)
        ref = warp_query(points, tris, ro, rd)
        same = (got[:, 3] >= 0) == (ref[:, 3] >= 0)
        assert same.mean() > 0.999
        both = (got[:, 3] >= 0) & (ref[:, 3] >= 0)
        # the same watertight test: t, u, v to float32 rounding, the same face
        np.testing.assert_allclose(got[both, :3], ref[both, :3], rtol=1e-4, atol=1e-5)
        assert np.mean(got[both, 3] == ref[both, 3]) > 0.999


def test_far_from_the_origin():
    rng = np.random.default_rng(4)
    points, tris = soup(rng, 800, spread=10.0, size=2.0, offset=np.array([3.0e4, -2.0e4, 1.0e4]))
    ro, rd = rays_at_box(rng, points.min(axis=0), points.max(axis=0), 1000)
    check_against_brute_force(points, tris, ro, rd, rel_t=1e-4)


def closed_sphere():
    m = uv_sphere(1.0, 16, 32)
    return m.points.astype(np.float32), m.triangles.astype(np.int32)


def test_closed_mesh_has_no_cracks_at_edges_and_vertices():
    """Rays aimed exactly at (float32) vertices and at points on edges of a closed sphere, from outside and from
    inside it, all hit it."""
    points, tris = closed_sphere()
    p = points.astype(np.float64)
    edges = np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]])
    s = np.linspace(0.05, 0.95, 7)[:, None, None]
    targets = np.concatenate([p, (p[edges[:, 0]] * (1 - s) + p[edges[:, 1]] * s).reshape(-1, 3)])
    rng = np.random.default_rng(5)
    outside = targets * 4.0 + 0.3 * rng.normal(size=targets.shape)  # not grazing: a silhouette may be missed
    bvh = TriangleBvh(points, tris).data
    for origins in (outside, np.zeros_like(targets), 0.2 * rng.normal(size=targets.shape)):
        ro = origins.astype(np.float32)
        rd = unit(targets - ro).astype(np.float32)
        got, occ = query(bvh, ro, rd)
        assert np.all(got[:, 3] >= 0), f"{np.sum(got[:, 3] < 0)} of {len(ro)} rays slipped through"
        assert np.all(occ)


def test_grazing_rays_and_rays_along_edges():
    # a unit quad in z = 0 (two triangles sharing the diagonal)
    points = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], np.float32)
    tris = np.array([[0, 1, 2], [0, 2, 3]], np.int32)
    bvh = TriangleBvh(points, tris).data
    n = 64
    x = np.linspace(-0.5, 1.5, n, dtype=np.float32)
    # in the quad's plane (parallel to it): no hit, whatever the origin
    ro = np.stack([x, np.full(n, -1.0), np.zeros(n)], 1)
    got, occ = query(bvh, ro, np.tile([0.0, 1.0, 0.0], (n, 1)))
    assert np.all(got[:, 3] < 0) and not occ.any()
    # just above it, parallel: no hit
    got, _ = query(bvh, ro + [0, 0, 1e-6], np.tile([0.0, 1.0, 0.0], (n, 1)))
    assert np.all(got[:, 3] < 0)
    # straight down onto the shared diagonal and the outer edges: hit at t = 1 (the diagonal by either triangle)
    s = np.linspace(0.0, 1.0, n, dtype=np.float32)
    on_edges = np.concatenate([np.stack([s, s], 1), np.stack([s, np.zeros(n)], 1), np.stack([np.ones(n), s], 1)])
    ro = np.concatenate([on_edges, np.ones((len(on_edges), 1))], 1).astype(np.float32)
    got, occ = query(bvh, ro, np.tile([0.0, 0.0, -1.0], (len(ro), 1)))
    assert np.all(got[:, 3] >= 0) and occ.all()
    np.testing.assert_allclose(got[:, 0], 1.0, rtol=1e-6)
    # steep grazing: almost in the plane, from the side, onto the quad's middle
    d = unit(np.array([[1.0, 0.3, -1e-3]]))
    ro = (np.array([[0.5, 0.5, 0.0]]) - 2.0 * d).astype(np.float32)
    got, _ = query(bvh, ro, d.astype(np.float32))
    assert got[0, 3] >= 0
    np.testing.assert_allclose(got[0, 0], 2.0, rtol=1e-4)


def test_degenerate_and_empty_meshes():
    rng = np.random.default_rng(6)
    points, tris = soup(rng, 200)
    # repeated corners (zero area) are never hit, and do not hide the others
    degenerate = np.concatenate([tris[:, [0, 0, 1]], tris[:, [2, 2, 2]], tris[:, [1, 2, 1]]])
    mixed = np.concatenate([degenerate[:300], tris, degenerate[300:]])
    ro, rd = rays_at_box(rng, points.min(axis=0), points.max(axis=0), 800)
    got, _ = query(TriangleBvh(points, mixed).data, ro, rd)
    ref, _ = query(TriangleBvh(points, tris).data, ro, rd)
    hit = got[:, 3] >= 0
    np.testing.assert_array_equal(hit, ref[:, 3] >= 0)
    np.testing.assert_array_equal(got[hit, 0], ref[hit, 0])
    np.testing.assert_array_equal(got[hit, 3] - 300, ref[hit, 3])
    # all triangles degenerate, and no triangles at all: misses
    for p, t in ((points, degenerate), (np.zeros((0, 3)), np.zeros((0, 3)))):
        got, occ = query(TriangleBvh(p, t).data, ro, rd)
        assert np.all(got[:, 3] < 0) and not occ.any()
        np.testing.assert_array_equal(got[:, 0], np.float32(NO_HIT))


def test_any_hit_agrees_with_closest_hit_for_any_t_max():
    rng = np.random.default_rng(7)
    points, tris = soup(rng, 500)
    bvh = TriangleBvh(points, tris).data
    ro, rd = rays_at_box(rng, points.min(axis=0), points.max(axis=0), 1000)
    first, _ = query(bvh, ro, rd)
    hit = first[:, 3] >= 0
    t_hit = np.where(hit, first[:, 0], 10.0)
    for scale in (0.5, 0.999, 1.0, 1.001, 2.0):
        t_max = (t_hit * scale).astype(np.float32)
        got, occ = query(bvh, ro, rd, t_max)
        np.testing.assert_array_equal(occ, got[:, 3] >= 0)
        np.testing.assert_array_equal(occ, hit & (t_hit < t_max))  # 0 <= t < t_max


def test_refit_follows_moved_points():
    rng = np.random.default_rng(8)
    points, tris = soup(rng, 1500)
    bvh = TriangleBvh(points, tris)
    moved = (points * np.float32(1.5) + rng.normal(0, 0.1, points.shape).astype(np.float32)).astype(np.float32)
    ro, rd = rays_at_box(rng, moved.min(axis=0), moved.max(axis=0), 1500)
    bvh.refit(moved)
    got, occ = query(bvh.data, ro, rd)
    ref, _ = query(TriangleBvh(moved, tris).data, ro, rd)
    np.testing.assert_array_equal(got[:, 3], ref[:, 3])
    np.testing.assert_array_equal(got[:, 0], ref[:, 0])
    np.testing.assert_array_equal(occ, ref[:, 3] >= 0)


def test_combined_bvhs_answer_for_each_base():
    rng = np.random.default_rng(9)
    meshes = [soup(rng, n, offset=k * 0.3) for k, n in enumerate((3, 400, 1, 90))]
    bvhs = [TriangleBvh(p, t) for p, t in meshes]
    data, bases = combine(bvhs)
    for (p, t), bvh, base in zip(meshes, bvhs, bases.tolist(), strict=True):
        ro, rd = rays_at_box(rng, p.min(axis=0), p.max(axis=0), 300)
        got, occ = query(data, ro, rd, base=base)
        alone, _ = query(TriangleBvh(p, t).data, ro, rd)
        np.testing.assert_array_equal(got, alone)
        np.testing.assert_array_equal(occ, alone[:, 3] >= 0)
        # the BVH's own data points into the combined arrays: a refit there shows in the combined queries
        bvh.refit(p + np.float32(0.5))
        got, _ = query(data, ro + np.float32(0.5), rd, base=base)
        np.testing.assert_array_equal(got[:, 3], alone[:, 3])


def test_per_vertex_normals_and_uvs_are_stored_once_per_vertex(monkeypatch):
    """A mesh whose corner normals and uvs agree at each vertex is uploaded with them per vertex (``world_corner``
    indexing them), and shades exactly as with per-corner arrays; one differing corner keeps them per corner."""
    from test_meshes import random_rays, trace

    from warp_ibl.geometry import meshes
    from warp_ibl.scene.description import MeshInstance, Scene

    mesh = uv_sphere(1.0, 12, 24)
    scene = Scene(meshes=[mesh], instances=[MeshInstance(0)])
    geo = meshes.build_meshes(scene, "cpu")
    assert geo.vertex_shading and geo.data.world_normal.shape[0] == len(mesh.points)
    ro, rd = random_rays(np.random.default_rng(10), mesh.points.min(axis=0), mesh.points.max(axis=0), 2000)
    got = trace(geo, ro, rd)
    monkeypatch.setattr(meshes, "_per_vertex", lambda *args: None)
    corner = meshes.build_meshes(scene, "cpu")
    assert not corner.vertex_shading and corner.data.world_normal.shape[0] == 3 * len(mesh.triangles)
    ref = trace(corner, ro, rd)
    for key in ("t", "n", "uv"):
        np.testing.assert_allclose(got[key], ref[key], rtol=1e-6, atol=1e-6)
    monkeypatch.undo()
    mesh.corner_normals = mesh.corner_normals.copy()
    mesh.corner_normals[5] = -mesh.corner_normals[5]
    assert not meshes.build_meshes(scene, "cpu").vertex_shading


def test_a_deep_tree_stays_within_the_traversal_stack():
    """Triangles at exponentially growing distances up to 5e11 (the SAH cuts off the nearest few at a time: 19
    levels where 400 triangles would take 5): the build stays shallow enough for the traversal stack (it raises
    otherwise), and every triangle is still found."""
    k = np.arange(400, dtype=np.float64)
    x = 1.07**k
    base = np.stack([x, np.zeros_like(x), np.zeros_like(x)], 1)
    size = (0.01 * x)[:, None]
    p = np.stack([base, base + size * [1, 0, 0], base + size * [0, 1, 0]], 1).reshape(-1, 3).astype(np.float32)
    tris = np.arange(len(p), dtype=np.int32).reshape(-1, 3)
    bvh = TriangleBvh(p, tris)
    assert 12 <= bvh.depth and 4 * bvh.depth <= mesh_bvh.STACK
    target = (p[0::3].astype(np.float64) + p[1::3] + p[2::3]) / 3
    ro = (target + [0, 0, 1]).astype(np.float32)
    got, occ = query(bvh.data, ro, np.tile([0.0, 0.0, -1.0], (len(ro), 1)))
    np.testing.assert_array_equal(got[:, 3], np.arange(len(ro)))
    assert occ.all()
