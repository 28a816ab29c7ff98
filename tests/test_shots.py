"""Choosing the shot the USD way: --camera, --variant, a UsdRender.Settings prim and --render-settings (the
usdRender schema in the usd-core wheel: resolution, pixelAspectRatio, camera, products' productName)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import warp_ibl
from warp_ibl import cli
from warp_ibl.images import read_image
from warp_ibl.renderer.camera import primary_ray
from warp_ibl.renderer.passes import PreparedScene
from warp_ibl.scene import SceneError
from warp_ibl.scene.description import Camera
from warp_ibl.usd.loader import load_scene
from warp_ibl.usd.render_settings import parse_variant, with_pixel_aspect

from pxr import Gf, Sdf, Usd, UsdGeom, UsdRender  # isort: skip

FAST = ["--spp", "1", "--quiet", "--max-depth", "1"]


def _stage(path: Path, settings: int = 0, metadata: bool = False) -> Path:
    """A sphere seen by cameras /A (the first, from +Z) and /B (from +X); ``settings`` RenderSettings prims
    (/Render/S0 with resolution 40x20, camera /B and a product named shot.exr; /Render/S1 with 16x8, camera /A)."""
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.Sphere.Define(stage, "/Ball").CreateRadiusAttr(0.5)
    a = UsdGeom.Camera.Define(stage, "/A")
    a.AddTranslateOp().Set(Gf.Vec3d(0, 0, 5))
    b = UsdGeom.Camera.Define(stage, "/B")
    b.AddTranslateOp().Set(Gf.Vec3d(5, 0, 0.4))
    b.AddRotateYOp().Set(90.0)
    for i, res in enumerate(((40, 20), (16, 8))[:settings]):
        s = UsdRender.Settings.Define(stage, f"/Render/S{i}")
        s.CreateResolutionAttr(Gf.Vec2i(*res))
        s.CreateCameraRel().SetTargets([Sdf.Path("/B" if i == 0 else "/A")])
        if i == 0:
            product = UsdRender.Product.Define(stage, "/Render/Product")
            product.CreateProductNameAttr("shot.exr")
            s.CreateProductsRel().SetTargets([product.GetPath()])
    if metadata:
        stage.SetMetadata("renderSettingsPrimPath", "/Render/S1")
    stage.GetRootLayer().Save()
    return path


# ---- --camera ------------------------------------------------------------------------------------------------------
def test_camera_path_picks_the_camera_and_a_wrong_one_is_one_line(tmp_path, capsys):
    path = _stage(tmp_path / "s.usda")
    assert load_scene(path).camera.name == "/A"
    assert load_scene(path, camera="/B").camera.name == "/B"
    kw = dict(spp=1, width=12, height=12, max_depth=1)
    via_b = warp_ibl.render(path, camera="/B", **kw)
    assert not np.array_equal(via_b, warp_ibl.render(path, **kw))
    out = tmp_path / "b.exr"
    args = ["render", str(path), "--camera", "/B", "--width", "12", "--height", "12", "-o", str(out)]
    assert cli.main(args + FAST) == 0
    np.testing.assert_allclose(read_image(out), via_b, rtol=2e-3, atol=1e-3)  # half-float EXR
    assert cli.main(["render", str(path), "--camera", "/Ball"] + FAST) == cli.EXIT_INPUT
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"warp-ibl: error: {path}, prim /Ball: no UsdGeom.Camera at this path"]


# ---- --variant -----------------------------------------------------------------------------------------------------
def _variant_stage(path: Path) -> Path:
    """/Thing and /Other each have variant set ``shape`` {ball: a Sphere, box: a Cube}, ball selected."""
    stage = Usd.Stage.CreateNew(str(path))
    for name in ("Thing", "Other"):
        prim = UsdGeom.Xform.Define(stage, f"/{name}").GetPrim()
        vset = prim.GetVariantSets().AddVariantSet("shape")
        for variant, kind in (("ball", UsdGeom.Sphere), ("box", UsdGeom.Cube)):
            vset.AddVariant(variant)
            vset.SetVariantSelection(variant)
            with vset.GetVariantEditContext():
                kind.Define(stage, f"/{name}/Geo")
        vset.SetVariantSelection("ball")
    stage.GetRootLayer().Save()
    return path


def test_variants_are_selected_on_every_prim_or_on_one(tmp_path):
    path = _variant_stage(tmp_path / "v.usda")
    assert [s.kind for s in load_scene(path).shapes] == ["sphere", "sphere"]
    assert [s.kind for s in load_scene(path, variants=["shape=box"]).shapes] == ["cube", "cube"]
    one = load_scene(path, variants=["/Other{shape=box}"])
    assert {s.name: s.kind for s in one.shapes} == {"/Thing/Geo": "sphere", "/Other/Geo": "cube"}
    assert Path(path).read_text().count('shape = "ball"') == 2  # the file itself is not edited
    assert parse_variant(" /A/B{set=x} ") == ("/A/B", "set", "x")
    with pytest.raises(ValueError):
        parse_variant("no-equals")


def test_bad_variants_name_the_file_prim_and_choices(tmp_path, capsys):
    path = _variant_stage(tmp_path / "v.usda")
    with pytest.raises(SceneError, match=r"/Thing: variant set 'shape' has no variant 'cone' \(it has ball, box\)"):
        load_scene(path, variants=["shape=cone"])
    with pytest.raises(SceneError, match="no prim has a variant set 'colour'"):
        load_scene(path, variants=["colour=red"])
    assert cli.main(["render", str(path), "--variant", "shape=cone"] + FAST) == cli.EXIT_INPUT
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "variant 'cone'" in err[0] and str(path) in err[0]
    out = tmp_path / "box.exr"
    args = ["render", str(path), "--variant", "shape=box", "--width", "8", "--height", "8", "-o", str(out)]
    assert cli.main(args + FAST) == 0 and out.is_file()


# ---- UsdRender.Settings --------------------------------------------------------------------------------------------
def test_the_stage_render_settings_set_resolution_camera_and_output(tmp_path, monkeypatch, capsys):
    path = _stage(tmp_path / "s.usda", settings=1)
    monkeypatch.chdir(tmp_path)
    assert cli.main(["render", str(path)] + FAST) == 0
    image = read_image(tmp_path / "shot.exr")  # the product's name, at the settings' resolution
    assert image.shape == (20, 40, 3)
    expected = warp_ibl.render(path, camera="/B", spp=1, width=40, height=20, max_depth=1)
    np.testing.assert_allclose(image, expected, rtol=2e-3, atol=1e-3)
    assert warp_ibl.render(path, spp=1, max_depth=1).shape == (20, 40, 3)  # the Python API honours it too
    # the command line overrides each part
    assert cli.main(["render", str(path), "--width", "30", "--camera", "/A", "-o", "mine.exr"] + FAST) == 0
    image = read_image(tmp_path / "mine.exr")
    assert image.shape == (20, 30, 3)
    np.testing.assert_allclose(image, warp_ibl.render(path, camera="/A", spp=1, width=30, max_depth=1), atol=1e-3)
    assert "shot.exr" in capsys.readouterr().out


def test_several_settings_need_a_choice(tmp_path, capsys):
    path = _stage(tmp_path / "s.usda", settings=2)
    scene = load_scene(path)
    assert scene.warnings == ["several RenderSettings prims and none chosen: none used: /Render/S0, /Render/S1"]
    assert scene.camera.name == "/A"
    assert load_scene(path, render_settings="/Render/S0").camera.name == "/B"
    assert warp_ibl.render(path, render_settings="/Render/S1", spp=1, max_depth=1).shape == (8, 16, 3)
    assert cli.main(["render", str(path), "--render-settings", "/Ball"] + FAST) == cli.EXIT_INPUT
    assert "prim /Ball: no UsdRender.Settings prim at this path" in capsys.readouterr().err
    meta = _stage(tmp_path / "m.usda", settings=2, metadata=True)  # renderSettingsPrimPath picks S1
    assert load_scene(meta).warnings == [] and warp_ibl.render(meta, spp=1, max_depth=1).shape == (8, 16, 3)


def test_a_product_overrides_the_settings_it_belongs_to(tmp_path):
    path = _stage(tmp_path / "s.usda", settings=1)
    stage = Usd.Stage.Open(str(path))
    product = UsdRender.Product(stage.GetPrimAtPath("/Render/Product"))
    product.CreateResolutionAttr(Gf.Vec2i(10, 6))
    product.CreateCameraRel().SetTargets([Sdf.Path("/A")])
    stage.GetRootLayer().Save()
    assert warp_ibl.render(path, spp=1, max_depth=1).shape == (6, 10, 3)
    assert load_scene(path).camera.name == "/A"


# ---- pixelAspectRatio ----------------------------------------------------------------------------------------------
def test_pixel_aspect_widens_the_window_as_the_schema_says():
    """Pixels twice as wide as tall on a 100 x 100 image: the physical aspect is 2, so the 20.955 x 15.2908
    aperture (focal length 50) is expanded to 30.58 x 15.29; a ray through the right edge has x / -z = 0.3058,
    through the top edge y / -z = 0.1529 (closed form through the renderer's own ray)."""
    camera = Camera()
    squeezed = with_pixel_aspect(camera, 100, 100, 2.0)
    ax, ay = 15.2908 * 2.0 / 2 / 50.0, 15.2908 / 2 / 50.0
    _, d = primary_ray(squeezed, 100, 100, 100.0, 50.0)
    np.testing.assert_allclose(d[0] / -d[2], ax, rtol=1e-9)
    np.testing.assert_allclose(d[1] / -d[2], 0.0, atol=1e-12)
    _, d = primary_ray(squeezed, 100, 100, 50.0, 0.0)
    np.testing.assert_allclose(d[1] / -d[2], ay, rtol=1e-9)
    assert with_pixel_aspect(camera, 100, 100, 1.0) is camera


def test_a_render_settings_pixel_aspect_squeezes_the_image(tmp_path):
    """A sphere seen through pixels twice as wide as tall covers half as many columns as rows."""
    path = _stage(tmp_path / "s.usda", settings=1)
    stage = Usd.Stage.Open(str(path))
    UsdRender.Settings(stage.GetPrimAtPath("/Render/S0")).CreatePixelAspectRatioAttr(2.0)
    UsdRender.Settings(stage.GetPrimAtPath("/Render/S0")).CreateResolutionAttr(Gf.Vec2i(64, 64))
    stage.GetRootLayer().Save()
    from warp_ibl.usd.render_settings import StageShot

    scene = StageShot(path).scene(None, 64, 64)
    mask = PreparedScene(scene).coverage(64, 64)
    rows, cols = np.any(mask, axis=1).sum(), np.any(mask, axis=0).sum()
    assert rows > 10 and abs(cols / rows - 0.5) < 0.1, (rows, cols)
