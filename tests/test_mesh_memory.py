"""What the meshes keep in memory (scripts/bench_memory.py measures how much): vertex-interpolated normals and uvs
stay per vertex from the USD stage to the device, shading exactly as when expanded per corner; a still keeps no
host copy of the cleaned or baked meshes after preparing, and an animation keeps only what its next frame can
reuse."""

import numpy as np
from pxr import Sdf, Usd, UsdGeom, Vt
from test_meshes import random_rays, trace

from warp_ibl.geometry import meshes
from warp_ibl.renderer.frames import update_prepared
from warp_ibl.renderer.passes import PreparedScene
from warp_ibl.scene.description import MeshInstance, Scene, TriangleMesh
from warp_ibl.usd.loader import load_scene

# A 6 x 6 grid of quads on a bump: 49 points, 72 triangles.
SIDE = 6


def _grid():
    u, v = np.meshgrid(np.linspace(0.0, 1.0, SIDE + 1), np.linspace(0.0, 1.0, SIDE + 1), indexing="ij")
    h = 0.2 * np.sin(3.0 * u) * np.cos(2.0 * v)
    pts = np.stack([u, h, v], -1).reshape(-1, 3).astype(np.float32)
    i, j = np.meshgrid(np.arange(SIDE), np.arange(SIDE), indexing="ij")
    a = (i * (SIDE + 1) + j).reshape(-1)
    quads = np.stack([a, a + 1, a + SIDE + 2, a + SIDE + 1], 1).reshape(-1).astype(np.int32)
    nrm = np.stack([-0.6 * np.cos(3.0 * u) * np.cos(2.0 * v), np.ones_like(u), 0.4 * np.sin(3.0 * u) * np.sin(2.0 * v)])
    nrm = np.moveaxis(nrm, 0, -1).reshape(-1, 3)
    nrm = (nrm / np.linalg.norm(nrm, axis=1, keepdims=True)).astype(np.float32)
    st = np.stack([u, v], -1).reshape(-1, 2).astype(np.float32)
    return pts, quads, nrm, st


def _grid_stage(interp: str = UsdGeom.Tokens.vertex) -> Usd.Stage:
    """The grid with normals and primvars:st of interpolation ``interp`` (faceVarying: each corner its vertex's)."""
    pts, quads, nrm, st = _grid()
    stage = Usd.Stage.CreateInMemory()
    mesh = UsdGeom.Mesh.Define(stage, "/Grid")
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(pts))
    mesh.CreateFaceVertexCountsAttr([4] * SIDE * SIDE)
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(quads))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    if interp == UsdGeom.Tokens.faceVarying:
        nrm, st = nrm[quads], st[quads]
    mesh.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(nrm))
    mesh.SetNormalsInterpolation(interp)
    primvar = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, interp)
    primvar.Set(Vt.Vec2fArray.FromNumpy(st))
    return stage


def test_vertex_primvars_stay_per_vertex_from_the_stage_to_the_device():
    """Vertex normals and st (usdGeom: one value per point) are read per point, not expanded to the 3T corners,
    and the baked mesh's device arrays hold one row per point; face-varying ones are per corner (the Scene keeps
    them so, the build finds that they agree at every vertex)."""
    pts, _, nrm, st = _grid()
    mesh = load_scene(_grid_stage()).meshes[0]
    assert mesh.normals_per_vertex and mesh.uvs_per_vertex
    assert mesh.normals.shape == (len(pts), 3) and mesh.uvs.shape == (len(pts), 2)
    np.testing.assert_allclose(mesh.vertex_normals, nrm, atol=1e-6)
    np.testing.assert_array_equal(mesh.vertex_uvs, st)
    faces = load_scene(_grid_stage(UsdGeom.Tokens.faceVarying)).meshes[0]
    assert not faces.normals_per_vertex and faces.normals.shape == (3 * len(mesh.triangles), 3)
    # read per corner, both layouts give the same values
    np.testing.assert_array_equal(faces.corner_normals, mesh.corner_normals)
    np.testing.assert_array_equal(faces.corner_uvs, mesh.corner_uvs)
    for m in (mesh, faces):
        geo = meshes.build_meshes(Scene(meshes=[m], instances=[MeshInstance(0)]), "cpu")
        assert geo.vertex_shading and geo.data.world_normal.shape[0] == len(pts) == geo.data.world_uv.shape[0]


def test_a_constant_primvar_and_fallback_normals_stay_per_vertex_unless_they_cancel():
    """A constant st is one row per point; a zero authored normal takes the smooth vertex normal there (still per
    vertex); where the smooth normals cancel too, that vertex's corners take their own face's normal: per
    corner."""
    stage = _grid_stage()
    prim = stage.GetPrimAtPath("/Grid")
    UsdGeom.PrimvarsAPI(prim).GetPrimvar("st").SetInterpolation(UsdGeom.Tokens.constant)
    normals = UsdGeom.Mesh(prim).GetNormalsAttr()
    nrm = np.array(normals.Get(), np.float32)
    nrm[8] = 0.0
    normals.Set(Vt.Vec3fArray.FromNumpy(nrm))
    mesh = load_scene(stage).meshes[0]
    assert mesh.normals_per_vertex and mesh.uvs_per_vertex
    np.testing.assert_array_equal(mesh.vertex_uvs, np.tile(mesh.vertex_uvs[:1], (len(mesh.points), 1)))
    assert np.linalg.norm(mesh.vertex_normals[8]) > 0.99
    # two triangles of opposite winding over the same points: their smooth normals cancel at every vertex
    flat = Usd.Stage.CreateInMemory()
    m = UsdGeom.Mesh.Define(flat, "/Both")
    m.CreatePointsAttr([(0, 0, 0), (1, 0, 0), (0, 1, 0)])
    m.CreateFaceVertexCountsAttr([3, 3])
    m.CreateFaceVertexIndicesAttr([0, 1, 2, 0, 2, 1])
    both = load_scene(flat).meshes[0]
    assert not both.normals_per_vertex
    np.testing.assert_allclose(both.corner_normals, np.repeat([[0, 0, 1], [0, 0, -1]], 3, axis=0), atol=1e-6)


def test_per_vertex_meshes_shade_as_per_corner_ones_baked_mirrored_and_instanced():
    """The same grid given per vertex and expanded per corner (``_per_vertex`` off, so nothing is folded back),
    placed once mirrored and moved (baked) and three times (instanced): the same hits, normals and uvs."""
    mesh = load_scene(_grid_stage()).meshes[0]
    corner = TriangleMesh("c", mesh.points, mesh.triangles, mesh.corner_normals, mesh.corner_uvs)
    mirror = np.diag([-1.0, 1.0, 1.0, 1.0])
    mirror[:3, 3] = (0.3, 0.1, -0.2)
    moves = [mirror] + [np.eye(4) for _ in range(3)]
    for k in range(1, 4):
        moves[k][:3, 3] = (1.2 * k, 0.0, 0.0)
    rng = np.random.default_rng(3)
    ro, rd = random_rays(rng, np.array([-1.5, -0.5, -0.5]), np.array([5.0, 0.5, 1.5]), 3000)
    results = []
    original = meshes._per_vertex
    for m in (mesh, corner):
        meshes._per_vertex = original if m is mesh else (lambda *args: None)
        try:
            scene = Scene(
                meshes=[m, m], instances=[MeshInstance(0, moves[0])] + [MeshInstance(1, x) for x in moves[1:]]
            )
            geo = meshes.build_meshes(scene, "cpu")
        finally:
            meshes._per_vertex = original
        assert geo.has_world_mesh and geo.has_instances and geo.vertex_shading == (m is mesh)
        results.append(trace(geo, ro, rd))
    got, ref = results
    assert np.mean(ref["t"] < 1e30) > 0.2
    for key in ("t", "n", "g", "uv"):
        np.testing.assert_allclose(got[key], ref[key], rtol=1e-6, atol=1e-6)


def test_a_still_keeps_no_host_copies_and_an_animation_only_what_its_next_frame_reuses(tmp_path):
    """After preparing a still, the mesh build holds no cleaned or baked host arrays (only the device ones). In an
    animation (test_animation's stage: a grid whose points are time-sampled, a static triangle moved by its
    transform, a static instanced quad) the later frames keep the static meshes' cleaned arrays, not the grid's,
    and no baked placement that moved."""
    from test_animation import _animated_stage

    def structures(prepared):
        return prepared.geometry.by_kind["meshes"].keep_alive[0].structures

    still = PreparedScene(load_scene(_grid_stage()), "cpu")
    assert not structures(still).cleaned and not structures(still).baked
    stage = Usd.Stage.Open(str(_animated_stage(tmp_path / "anim.usda")))
    scenes = [load_scene(stage, time=t) for t in (1.0, 2.0, 3.0)]
    names = [m.name for m in scenes[0].meshes]
    assert [m.time_sampled for m in scenes[0].meshes] == [n == "/Grid" for n in names]
    prepared = PreparedScene(scenes[0], "cpu")
    assert not structures(prepared).cleaned and not structures(prepared).baked
    for scene in scenes[1:]:
        update = update_prepared(prepared, scene)
        assert update.mesh_refits > 0 and update.mesh_builds == 0
        kept = sorted(names[i] for i in structures(prepared).cleaned)
        assert kept == sorted(n for n in names if n != "/Grid")
        assert not structures(prepared).baked  # the grid deforms, the triangle moves


def test_preparing_and_each_frame_hand_the_freed_heap_back(monkeypatch, tmp_path):
    """Each mesh upload ends with ``release_free_heap`` (glibc keeps freed NumPy temporaries resident otherwise:
    ~80-90 B per triangle, scripts/bench_memory.py), and so does each frame's update, once the previous frame's
    scene is let go."""
    from test_animation import _animated_stage

    from warp_ibl.renderer import frames

    calls = []
    monkeypatch.setattr(meshes, "release_free_heap", lambda: calls.append("meshes"))
    monkeypatch.setattr(frames, "release_free_heap", lambda: calls.append("frame"))
    PreparedScene(load_scene(_grid_stage()), "cpu")
    assert calls == ["meshes"]
    stage = Usd.Stage.Open(str(_animated_stage(tmp_path / "anim.usda")))
    prepared = PreparedScene(load_scene(stage, time=1.0), "cpu")
    calls.clear()
    update_prepared(prepared, load_scene(stage, time=2.0))
    assert calls == ["meshes", "frame"]
    monkeypatch.undo()
    meshes.release_free_heap()  # the real one (malloc_trim where glibc has it) runs without error
