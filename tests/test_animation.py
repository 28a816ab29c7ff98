"""Animation: time-sampled stages read as authored, frame ranges and numbered outputs, the between-frame update
(refits, no recompiles), UsdSkel skinning through usd-core, and the animated USDZ assets of ../shared."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

import warp_ibl
from warp_ibl import cli
from warp_ibl.renderer.frames import frame_label, frame_path, parse_frames, render_frames
from warp_ibl.renderer.passes import PreparedScene, RenderSettings, render_prepared
from warp_ibl.usd.loader import load_scene, open_stage, smooth_vertex_normals

from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdShade, UsdSkel, Vt  # isort: skip
from skel_scenes import skinned_strip  # isort: skip

ASSETS = ("AnimatedCube", "BoxAnimated", "InterpolationTest", "AnimatedTriangle", "RiggedSimple")
TINY = RenderSettings(width=24, height=16, spp=2, threads=2)


# ---- frame ranges and names -----------------------------------------------------------------------------------
def test_frame_ranges_include_their_end_and_take_fractional_steps():
    assert parse_frames("1:3") == [1.0, 2.0, 3.0]
    assert parse_frames("0:1:0.25") == [0.0, 0.25, 0.5, 0.75, 1.0]
    assert parse_frames("-2:2:2") == [-2.0, 0.0, 2.0]
    assert parse_frames("5:5") == [5.0]
    for bad in ("3:1", "1:3:0", "1:3:-1", "1", "a:b", "1:nan", "1:2:3:4", "0:1e9:0.001"):
        with pytest.raises(ValueError):
            parse_frames(bad)


def test_frame_paths_number_before_the_extension_or_fill_the_hash_run():
    assert frame_path(Path("out/shot.exr"), 1) == Path("out/shot.0001.exr")
    assert frame_path(Path("shot.###.png"), 7) == Path("shot.007.png")
    assert frame_path(Path("s#_v2.exr"), 12) == Path("s12_v2.exr")  # the run is a minimum width
    assert frame_path(Path("a##b###.exr"), 3) == Path("a##b003.exr")  # the last run
    assert frame_label(-3) == "-0003"
    assert frame_label(2.5) == "0002.5"
    assert frame_label(1.25, 2) == "01.25"


# ---- a synthetic animated stage ---------------------------------------------------------------------------------
def _animated_stage(path: Path) -> Path:
    """Frames 1..3: a grid whose points move and a triangle whose transform moves (both baked), two placements
    of one instanced mesh whose transforms move (the instance level), a sphere that moves, a camera that turns,
    a sphere light that dims."""
    stage = Usd.Stage.CreateNew(str(path))
    stage.SetStartTimeCode(1)
    stage.SetEndTimeCode(3)
    grid = UsdGeom.Mesh.Define(stage, "/Grid")  # 4 x 4 quads, 0.5 wide, whose points move past their old box
    n = 4
    grid.CreateFaceVertexCountsAttr([4] * n * n)
    grid.CreateFaceVertexIndicesAttr(
        [k for j in range(n) for i in range(n) for k in (j * 5 + i, j * 5 + i + 1, j * 5 + i + 6, j * 5 + i + 5)]
    )
    grid.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    points = grid.CreatePointsAttr()
    corners = np.array([(0.125 * i, 0.125 * j, 0.0) for j in range(n + 1) for i in range(n + 1)])
    proto = UsdGeom.Mesh.Define(stage, "/Protos/Quad")
    proto.CreatePointsAttr([(-0.3, -0.3, 0), (0.3, -0.3, 0), (0.3, 0.3, 0), (-0.3, 0.3, 0)])
    proto.CreateFaceVertexCountsAttr([4])
    proto.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    proto.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    stage.GetPrimAtPath("/Protos").SetSpecifier(Sdf.SpecifierClass)
    moves = []
    for i in range(2):
        prim = UsdGeom.Xform.Define(stage, f"/Quad{i}").GetPrim()
        prim.GetReferences().AddInternalReference("/Protos")
        prim.SetInstanceable(True)
        moves.append(UsdGeom.Xformable(prim).AddTranslateOp())
    tri = UsdGeom.Mesh.Define(stage, "/Tri")  # placed once (baked in world space), moved by its transform
    tri.CreatePointsAttr([(0, 0, 0), (0.6, 0, 0), (0, 0.6, 0)])
    tri.CreateFaceVertexCountsAttr([3])
    tri.CreateFaceVertexIndicesAttr([0, 1, 2])
    tri.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    tri_move = tri.AddTranslateOp()
    ball = UsdGeom.Sphere.Define(stage, "/Ball")
    ball.CreateRadiusAttr(0.4)
    ball_move = ball.AddTranslateOp()
    cam = UsdGeom.Camera.Define(stage, "/Cam")
    cam.AddTranslateOp().Set(Gf.Vec3d(0, 0, 6))
    turn = cam.AddRotateYOp()
    lamp = UsdLux.SphereLight.Define(stage, "/Lamp")
    lamp.AddTranslateOp().Set(Gf.Vec3d(0, 3, 3))
    intensity = lamp.CreateIntensityAttr()
    for t in (1, 2, 3):
        points.Set(Vt.Vec3fArray.FromNumpy((corners + (-1.2, 0.6 * t - 1.8, 0)).astype(np.float32)), t)
        for i, op in enumerate(moves):
            op.Set(Gf.Vec3d(1.0 + 0.1 * t, -1.0 + i, -0.5), t)
        ball_move.Set(Gf.Vec3d(0.3 * t - 0.6, 0.8, 0), t)
        tri_move.Set(Gf.Vec3d(-0.4 * t, 0.4 * t - 1.2, 0.2), t)
        turn.Set(2.0 * t, t)
        intensity.Set(10.0 * t, t)
    stage.GetRootLayer().Save()
    return path


def test_every_kind_of_value_is_read_at_the_frame(tmp_path):
    """A gprim's radius, an SDF prim's radius, a material input, a light, a dome and a camera, each sampled at
    t = 0 and 10: read at t = 5 they are USD's linear interpolation (the usdGeom/usdLux/usdShade attributes)."""
    stage = Usd.Stage.CreateInMemory()
    ball = UsdGeom.Sphere.Define(stage, "/Ball")
    sdf = stage.DefinePrim("/Blob", "WarpIblSphere")
    sdf.CreateAttribute("radius", Sdf.ValueTypeNames.Double)
    material = UsdShade.Material.Define(stage, "/Look")
    shader = UsdShade.Shader.Define(stage, "/Look/Surface")
    shader.CreateIdAttr("UsdPreviewSurface")
    colour = shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f)
    material.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
    UsdShade.MaterialBindingAPI.Apply(ball.GetPrim()).Bind(material)
    lamp = UsdLux.SphereLight.Define(stage, "/Lamp")
    dome = UsdLux.DomeLight.Define(stage, "/Dome")
    cam = UsdGeom.Camera.Define(stage, "/Cam")
    for t, v in ((0.0, 1.0), (10.0, 3.0)):
        ball.GetRadiusAttr().Set(v, t)
        sdf.GetAttribute("radius").Set(0.5 * v, t)
        colour.Set(Gf.Vec3f(0.1 * v, 0.2, 0.3), t)
        lamp.CreateIntensityAttr().Set(10.0 * v, t)
        lamp.CreateRadiusAttr().Set(0.1 * v, t)
        dome.CreateIntensityAttr().Set(v, t)
        cam.CreateFocalLengthAttr().Set(20.0 * v, t)
    scene = load_scene(stage, time=5.0)
    assert scene.shapes[0].radius == pytest.approx(2.0)
    assert scene.sdf_solids[0].root.params["radius"] == pytest.approx(1.0)
    assert scene.materials[scene.shapes[0].material].diffuse_color == pytest.approx((0.2, 0.2, 0.3))
    assert scene.lights[0].radiance[0] == pytest.approx(20.0) and scene.lights[0].radius == pytest.approx(0.2)
    assert scene.environment.scale[0] == pytest.approx(2.0)
    assert scene.camera.focal_length == pytest.approx(40.0)


def test_a_frame_cache_reads_static_meshes_once_and_replays_their_warnings(tmp_path):
    """``frame_cache``: a mesh whose own attributes are not time-sampled (its transform may be) is the same
    TriangleMesh in every frame, with its warnings (here: subdivision) each time; a deforming one is read anew."""
    stage = Usd.Stage.Open(str(_animated_stage(tmp_path / "anim.usda")))
    UsdGeom.Mesh(stage.GetPrimAtPath("/Protos/Quad")).CreateSubdivisionSchemeAttr(UsdGeom.Tokens.catmullClark)
    cache: dict = {}
    scenes = [load_scene(stage, time=t, frame_cache=cache) for t in (1.0, 2.0)]
    by_name = [
        {scene.meshes[i.mesh].name.split("/")[-1]: scene.meshes[i.mesh] for i in scene.instances} for scene in scenes
    ]
    assert by_name[0]["Quad"] is by_name[1]["Quad"]  # static (the instances' prototype): read once
    assert by_name[0]["Grid"] is not by_name[1]["Grid"]  # its points are time-sampled
    assert not np.array_equal(by_name[0]["Grid"].points, by_name[1]["Grid"].points)
    assert scenes[0].warnings == scenes[1].warnings == load_scene(stage, time=2.0).warnings
    assert any(w.startswith("subdivision (catmullClark)") for w in scenes[1].warnings)
    uncached = load_scene(stage, time=2.0)
    assert [i.world_from_object.tolist() for i in uncached.instances] == [
        i.world_from_object.tolist() for i in scenes[1].instances
    ]


class _ModuleLoads:
    """Counts Warp module loads (``ModuleExec``\\ s made: a compile, or a kernel-cache load) while active."""

    def __init__(self, monkeypatch):
        from warp._src import context

        self.count = 0
        original = context.ModuleExec.__init__

        def counting(exec_self, *args, **kwargs):
            self.count += 1
            original(exec_self, *args, **kwargs)

        monkeypatch.setattr(context.ModuleExec, "__init__", counting)


def test_frames_update_only_what_changed_and_match_stills_without_recompiling(tmp_path, monkeypatch):
    stage_path = _animated_stage(tmp_path / "anim.usda")
    stage = open_stage(stage_path)
    loads = _ModuleLoads(monkeypatch)
    out = list(render_frames(lambda t: load_scene(stage, time=t), [1.0, 2.0, 3.0], TINY))
    first_loads = loads.count
    assert first_loads >= 1  # the first frame loads its kernels
    for _t, _result, update in out[1:]:
        assert set(update.changed) == {"meshes", "shapes", "lights", "camera"}, update
        assert update.mesh_builds == 0 and update.mesh_refits >= 2, update  # world mesh and instance BVH refit
        assert not update.structure_changed
    assert loads.count == first_loads, "a later frame loaded or compiled a Warp module"
    # Each frame is the still of that time code, bit for bit (a stale BVH, transform or light would differ).
    for t, result, _ in out:
        still = render_prepared(PreparedScene(load_scene(stage_path, time=t)), TINY)
        assert np.array_equal(result.image, still.image), f"frame {t} differs from its still"
    assert not np.array_equal(out[0][1].image, out[2][1].image)


def test_a_frame_whose_structure_changes_loads_its_kernel_once(tmp_path, monkeypatch):
    """A cone that becomes visible at frame 3 is a new scene structure: that frame loads a Warp module (the
    counter sees loads), the frames before it none after the first."""
    stage = Usd.Stage.Open(str(_animated_stage(tmp_path / "anim.usda")))
    visibility = UsdGeom.Cone.Define(stage, "/Cone").CreateVisibilityAttr()
    visibility.Set(UsdGeom.Tokens.invisible, 1.0)
    visibility.Set(UsdGeom.Tokens.inherited, 3.0)
    loads = _ModuleLoads(monkeypatch)
    counts = []
    for _t, _result, update in render_frames(lambda t: load_scene(stage, time=t), [1.0, 2.0, 3.0], TINY):
        counts.append((loads.count, update.structure_changed))
    assert counts[1] == (counts[0][0], False)
    assert counts[2][1] and counts[2][0] > counts[1][0]


def test_an_unchanged_frame_uploads_nothing(tmp_path):
    stage = open_stage(_animated_stage(tmp_path / "anim.usda"))
    out = list(render_frames(lambda t: load_scene(stage, time=3.0), [1.0, 2.0], TINY))
    update = out[1][2]
    assert update.changed == () and update.mesh_builds == update.mesh_refits == 0
    assert np.array_equal(out[0][1].image, out[1][1].image)


def test_the_topology_changing_builds_a_new_bvh_and_stays_correct(tmp_path):
    """A mesh whose face count changes between frames cannot be refit: a new BVH, the same kernels."""
    stage = Usd.Stage.CreateNew(str(tmp_path / "grow.usda"))
    mesh = UsdGeom.Mesh.Define(stage, "/M")
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreatePointsAttr([(-1, -1, 0), (1, -1, 0), (1, 1, 0), (-1, 1, 0)])
    counts, indices = mesh.CreateFaceVertexCountsAttr(), mesh.CreateFaceVertexIndicesAttr()
    counts.Set([3], 1)
    indices.Set([0, 1, 2], 1)
    counts.Set([3, 3], 2)
    indices.Set([0, 1, 2, 0, 2, 3], 2)
    stage.GetRootLayer().Save()
    out = list(render_frames(lambda t: load_scene(stage, time=t), [1.0, 2.0], TINY))
    update = out[1][2]
    assert update.mesh_builds == 1 and not update.structure_changed
    still = render_prepared(PreparedScene(load_scene(stage, time=2.0)), TINY)
    assert np.array_equal(out[1][1].image, still.image)


# ---- UsdSkel -------------------------------------------------------------------------------------------------------
def _world_points(scene) -> np.ndarray:
    inst = scene.instances[0]
    m = inst.world_from_object
    return scene.meshes[inst.mesh].points.astype(np.float64) @ m[:3, :3].T + m[:3, 3]


def test_skinning_bends_the_strip_as_the_joint_turns():
    """Joint b turns 0 -> 90 degrees about +Z over t = 0..10 (quaternions slerp: 45 at t = 5); the far points,
    bound to b at x = 1, go round it: (1 + cos a, sin a, z)."""
    stage = Usd.Stage.CreateInMemory()
    skinned_strip(stage, "/Root")
    for t, degrees in ((0.0, 0.0), (5.0, 45.0), (10.0, 90.0)):
        scene = load_scene(stage, time=t)
        assert scene.warnings == []
        a = math.radians(degrees)
        expected = np.array([(0, 0, -0.25), (0, 0, 0.25), (1, 0, -0.25), (1, 0, 0.25)] + [
            (1 + math.cos(a), math.sin(a), z) for z in (-0.25, 0.25)
        ])  # fmt: skip
        np.testing.assert_allclose(_world_points(scene), expected, atol=1e-6)


def test_blend_shapes_are_reported_and_the_mesh_still_skinned():
    stage = Usd.Stage.CreateInMemory()
    skinned_strip(stage, "/Root", blend_shapes=True)
    scene = load_scene(stage, time=10.0)
    assert scene.warnings == ["UsdSkel blend shapes not applied: /Root/Strip"]
    np.testing.assert_allclose(_world_points(scene)[4], (1, 1, -0.25), atol=1e-6)


def _asset(shared_dir, name: str) -> Path:
    path = shared_dir / "usd_assets" / "USDZ" / name / f"{name}.usdz"
    if not path.is_file():
        pytest.skip(f"{path} is absent")
    return path


def test_rigged_simple_matches_usd_bake_skinning(shared_dir):
    """RiggedSimple's skinned cylinder against usd-core's own UsdSkel.BakeSkinning of the same frames."""
    path = _asset(shared_dir, "RiggedSimple")
    mesh_path = "/RiggedSimple/Geom/Z_UP/Armature/Bone_3/Cylinder_2"
    baked = Usd.Stage.Open(str(path))
    layer = Sdf.Layer.CreateAnonymous(".usda")
    baked.GetSessionLayer().subLayerPaths.append(layer.identifier)
    baked.SetEditTarget(layer)
    assert UsdSkel.BakeSkinning(baked.Traverse(), Gf.Interval(1, 50))
    prim = baked.GetPrimAtPath(mesh_path)
    rest = None
    for t in (1.0, 20.0, 35.0):
        ours = _world_points(load_scene(path, time=t))
        pts = np.array(UsdGeom.Mesh(prim).GetPointsAttr().Get(t), dtype=np.float64)
        m = np.array(UsdGeom.XformCache(t).GetLocalToWorldTransform(prim))
        np.testing.assert_allclose(ours, pts @ m[:3, :3] + m[3, :3], atol=1e-5)
        rest = ours if rest is None else rest
    assert np.abs(ours - rest).max() > 1.0  # the cylinder bends


def test_skinned_normals_follow_the_posed_surface(shared_dir):
    """UsdSkel.SkinNormals turns the authored normals with the joints: they agree with the posed points' own
    smooth normals (within the facets' spread), where the rest normals are ~90 degrees off."""
    scene = load_scene(_asset(shared_dir, "RiggedSimple"), time=30.0)
    mesh = scene.meshes[0]
    smooth = smooth_vertex_normals(mesh.points.astype(np.float64), mesh.triangles)
    smooth = smooth[mesh.triangles.reshape(-1)]
    cosine = np.einsum("ij,ij->i", mesh.corner_normals, smooth) / np.linalg.norm(smooth, axis=1)
    assert np.degrees(np.arccos(np.clip(cosine, -1, 1))).max() < 10.0


@pytest.mark.parametrize("name", ASSETS)
def test_animated_assets_move_as_the_stage_says(shared_dir, name):
    """Every mesh's world points at several frames against pxr's own points and XformCache at that time (the
    skinned RiggedSimple is checked against BakeSkinning above)."""
    path = _asset(shared_dir, name)
    stage = Usd.Stage.Open(str(path))
    start, end = stage.GetStartTimeCode(), stage.GetEndTimeCode()
    times = [start, 0.5 * (start + end) + 0.5, end]  # a fractional time too: USD interpolates
    seen = []
    for t in times:
        scene = load_scene(path, time=t)
        xf = UsdGeom.XformCache(t)
        world = []
        for inst in scene.instances:
            prim = stage.GetPrimAtPath(inst.name)
            m = inst.world_from_object
            ours = scene.meshes[inst.mesh].points.astype(np.float64) @ m[:3, :3].T + m[:3, 3]
            if name != "RiggedSimple":
                pts = np.array(UsdGeom.Mesh(prim).GetPointsAttr().Get(t), dtype=np.float64)
                usd_m = np.array(xf.GetLocalToWorldTransform(prim))
                # the loader keeps the points a triangle uses: compare as sets of rows
                ref = pts @ usd_m[:3, :3] + usd_m[3, :3]
                gap = np.abs(ours[:, None, :] - ref[None, :, :]).max(axis=2).min(axis=1)
                assert gap.max() < 1e-4 * max(1.0, np.abs(ref).max()), (name, t, inst.name)
            world.append(ours)
        seen.append(np.concatenate(world))
    assert max(np.abs(seen[i] - seen[0]).max() for i in (1, 2)) > 1e-3, f"{name}: nothing moved"


@pytest.mark.parametrize("name", ["AnimatedCube", "RiggedSimple"])
def test_animated_assets_render_frames_that_differ(shared_dir, tmp_path, name):
    images = warp_ibl.render(_asset(shared_dir, name), frames="1:9:8", spp=2, width=24, height=24, threads=2)
    assert len(images) == 2 and all(np.all(np.isfinite(i)) for i in images)
    assert np.abs(images[0] - images[1]).max() > 0.05


# ---- the public ways in: Python and the command line -----------------------------------------------------------
def test_render_frames_returns_one_image_per_frame_equal_to_its_still(tmp_path):
    stage = _animated_stage(tmp_path / "anim.usda")
    kw = dict(spp=2, width=24, height=16, threads=2)
    images = warp_ibl.render(stage, frames="1:3:2", **kw)
    assert len(images) == 2
    assert np.array_equal(images[1], warp_ibl.render(stage, time=3, **kw))
    results = warp_ibl.render(stage, frames=[2.0], return_result=True, **kw)
    assert results[0].spp == 2 and np.array_equal(results[0].image, warp_ibl.render(stage, time=2.0, **kw))
    with pytest.raises(ValueError, match="time or frames"):
        warp_ibl.render(stage, time=1, frames="1:2", **kw)


def test_cli_writes_numbered_frames(tmp_path, capsys):
    import OpenImageIO as oiio

    from warp_ibl.images import read_exr_layers

    stage = _animated_stage(tmp_path / "anim.usda")
    base = ["render", str(stage), "--spp", "2", "--width", "24", "--height", "16", "--quiet"]
    assert cli.main(base + ["--frames", "1:3", "-o", str(tmp_path / "out" / "f.###.exr")]) == 0
    for t in (1, 2, 3):
        assert (tmp_path / "out" / f"f.00{t}.exr").is_file() and (tmp_path / "out" / f"f.00{t}.png").is_file()
    out = capsys.readouterr().out
    assert "anim.usda frame 0002: 24x16, 2 spp" in out and "f.003.png" in out
    frame = tmp_path / "out" / "f.002.exr"
    inp = oiio.ImageInput.open(str(frame))
    assert float(inp.spec().getattribute("warp_ibl:time_code")) == 2.0
    inp.close()
    still = warp_ibl.render(stage, time=2, spp=2, width=24, height=16)
    np.testing.assert_allclose(read_exr_layers(frame)["beauty"], still, rtol=2e-3, atol=1e-3)  # half floats
    assert cli.main(base + ["--frame", "2", "-o", str(tmp_path / "one.exr")]) == 0
    assert (tmp_path / "one.0002.exr").is_file()
    assert cli.main(base + ["--frames", "3:1"]) == cli.EXIT_INPUT
    assert "the last frame comes before the first" in capsys.readouterr().err


def test_a_signal_during_a_frame_writes_it_and_renders_no_more(tmp_path):
    """SIGINT half a second into frame 2 of 1..3 (--time 60; frame 1 is cut to 2 spp by the driver): frame 1
    complete, frame 2 written with its passes so far (``warp_ibl:interrupted``), no frame 3, status 130."""
    import subprocess
    import sys

    import OpenImageIO as oiio

    stage = _animated_stage(tmp_path / "anim.usda")
    code = (
        "import dataclasses, os, signal, sys, threading\nfrom warp_ibl.renderer import frames\n"
        "real, calls = frames.render_prepared, []\n"
        "def render(prepared, settings, camera=None, stop=None):\n"
        "    calls.append(1)\n"
        "    if len(calls) == 1:\n"
        "        settings = dataclasses.replace(settings, spp=2, time_limit=None)\n"
        "    else:\n"
        "        threading.Timer(0.5, os.kill, (os.getpid(), signal.SIGINT)).start()\n"
        "    return real(prepared, settings, camera, stop)\n"
        "frames.render_prepared = render\n"
        "from warp_ibl.cli import main\nraise SystemExit(main(sys.argv[1:]))\n"
    )
    args = ["render", str(stage), "--frames", "1:3", "--width", "16", "--height", "16", "--quiet", "-o", "f.exr"]
    r = subprocess.run([sys.executable, "-c", code, *args, "--time", "60"], cwd=tmp_path, capture_output=True,
                       text=True, timeout=120)  # fmt: skip
    assert r.returncode == 130, r.stderr
    assert sorted(p.name for p in tmp_path.glob("f.*")) == ["f.0001.exr", "f.0001.png", "f.0002.exr", "f.0002.png"]
    assert r.stderr.strip().splitlines()[-1].startswith("warp-ibl: interrupted at frame 0002 after ")
    for frame, interrupted in (("f.0001.exr", 0), ("f.0002.exr", 1)):
        inp = oiio.ImageInput.open(str(tmp_path / frame))
        assert inp.spec().getattribute("warp_ibl:interrupted") == interrupted
        assert inp.spec().getattribute("warp_ibl:spp") >= 1
        inp.close()
