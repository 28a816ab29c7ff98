"""UsdLux lights read from stages (the spec: usdLux/schema.usda in the usd-core wheel) and rendered."""

import math

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux

import warp_ibl
from warp_ibl.scene import SceneError
from warp_ibl.usd import load_scene
from warp_ibl.usd.lights import blackbody_rgb


def _stage(tmp_path, build, name="lights.usda") -> str:
    stage = Usd.Stage.CreateNew(str(tmp_path / name))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    cam = UsdGeom.Camera.Define(stage, "/Cam")
    cam.AddTranslateOp().Set(Gf.Vec3d(0, 1, 6))
    floor = UsdGeom.Plane.Define(stage, "/Floor")
    floor.CreateAxisAttr("Y")
    floor.CreateWidthAttr(20.0)
    floor.CreateLengthAttr(20.0)
    build(stage)
    stage.GetRootLayer().Save()
    return str(tmp_path / name)


def test_every_light_type_is_read_with_its_inputs(tmp_path):
    def build(stage):
        d = UsdLux.DistantLight.Define(stage, "/Sun")
        d.CreateAngleAttr(2.0)
        d.CreateIntensityAttr(3.0)
        d.CreateExposureAttr(1.0)
        d.CreateNormalizeAttr(True)
        s = UsdLux.SphereLight.Define(stage, "/Bulb")
        s.CreateRadiusAttr(0.25)
        s.CreateColorAttr(Gf.Vec3f(1.0, 0.5, 0.25))
        s.CreateTreatAsPointAttr(True)
        s.AddTranslateOp().Set(Gf.Vec3d(1, 2, 3))
        r = UsdLux.RectLight.Define(stage, "/Panel")
        r.CreateWidthAttr(2.0)
        r.CreateHeightAttr(0.5)
        UsdLux.DiskLight.Define(stage, "/Disk").CreateRadiusAttr(0.75)
        c = UsdLux.CylinderLight.Define(stage, "/Tube")
        c.CreateLengthAttr(4.0)
        c.CreateRadiusAttr(0.1)
        # The older, unprefixed attribute names (before UsdLux moved its inputs to inputs:)
        old = UsdLux.SphereLight.Define(stage, "/Old").GetPrim()
        old.CreateAttribute("radius", Sdf.ValueTypeNames.Float).Set(0.4)
        old.CreateAttribute("intensity", Sdf.ValueTypeNames.Float).Set(9.0)

    scene = load_scene(_stage(tmp_path, build))
    by_name = {light.name: light for light in scene.lights}
    assert set(by_name) == {"/Sun", "/Bulb", "/Panel", "/Disk", "/Tube", "/Old"}
    sun = by_name["/Sun"]
    assert sun.kind == "distant" and sun.angle == pytest.approx(2.0) and sun.normalize
    assert sun.radiance == pytest.approx((6.0, 6.0, 6.0))  # intensity * 2^exposure
    bulb = by_name["/Bulb"]
    assert bulb.kind == "sphere" and bulb.treat_as_point and bulb.radius == pytest.approx(0.25)
    assert bulb.radiance == pytest.approx((1.0, 0.5, 0.25))
    np.testing.assert_allclose(bulb.world_from_light[:3, 3], (1, 2, 3))
    panel = by_name["/Panel"]
    assert panel.kind == "rect" and (panel.width, panel.height) == pytest.approx((2.0, 0.5))
    assert by_name["/Disk"].radius == pytest.approx(0.75)
    tube = by_name["/Tube"]
    assert tube.kind == "cylinder" and (tube.length, tube.radius) == pytest.approx((4.0, 0.1))
    old = by_name["/Old"]
    assert old.radius == pytest.approx(0.4) and old.radiance == pytest.approx((9.0,) * 3)
    assert not any("unsupported light" in w for w in scene.warnings)


def test_fallbacks_follow_the_schema(tmp_path):
    def build(stage):
        UsdLux.DistantLight.Define(stage, "/Sun")
        UsdLux.SphereLight.Define(stage, "/Ball")

    lights = {light.name: light for light in load_scene(_stage(tmp_path, build)).lights}
    assert lights["/Sun"].radiance == pytest.approx((50000.0,) * 3)  # DistantLight overrides intensity to 50000
    assert lights["/Sun"].angle == pytest.approx(0.53)
    assert lights["/Ball"].radius == pytest.approx(0.5) and lights["/Ball"].radiance == pytest.approx((1.0,) * 3)


def test_colour_temperature_is_white_at_6500k_and_warm_below():
    np.testing.assert_allclose(blackbody_rgb(6500.0), (1.0, 1.0, 1.0), rtol=1e-6)
    warm = blackbody_rgb(1000.0)
    assert warm[0] > warm[1] > warm[2] >= 0.0
    cool = blackbody_rgb(40000.0)  # past the spec's range of 1000-10000 K: held at its end, finite
    assert np.all(np.isfinite(cool)) and cool[2] > cool[0]


@pytest.mark.parametrize("kelvin", [1000.0, 40000.0])
def test_extreme_colour_temperatures_render_finite(tmp_path, kelvin):
    def build(stage):
        s = UsdLux.SphereLight.Define(stage, "/Lamp")
        s.AddTranslateOp().Set(Gf.Vec3d(0, 2, 0))
        s.CreateIntensityAttr(20.0)
        s.CreateEnableColorTemperatureAttr(True)
        s.CreateColorTemperatureAttr(kelvin)

    img = warp_ibl.render(_stage(tmp_path, build), spp=4, width=24, height=24)
    assert np.isfinite(img).all() and img.max() > 0.0


def test_a_rect_light_lights_a_stage_without_a_dome(tmp_path):
    """The case the issue opened with: a stage lit only by RectLights rendered black."""

    def build(stage):
        r = UsdLux.RectLight.Define(stage, "/Panel")
        r.CreateIntensityAttr(10.0)
        r.CreateWidthAttr(2.0)
        r.CreateHeightAttr(2.0)
        r.AddTranslateOp().Set(Gf.Vec3d(0, 3, 0))
        r.AddRotateXOp().Set(-90.0)  # local -Z (its emission) onto world -Y: it shines on the floor

    result = warp_ibl.render(_stage(tmp_path, build), spp=8, width=32, height=32, return_result=True)
    assert not any("unsupported light" in w for w in result.warnings)
    img = result.image
    assert np.isfinite(img).all()
    assert img[-4:].min() > 0.01  # the floor in front of the camera is lit
    assert img[0].max() == 0.0  # no dome and lights present: a black background, not the built-in sky


def test_unmodelled_light_features_are_warned_naming_the_prims(tmp_path):
    def build(stage):
        s = UsdLux.SphereLight.Define(stage, "/Spot")
        UsdLux.ShapingAPI.Apply(s.GetPrim()).CreateShapingConeAngleAttr(30.0)
        d = UsdLux.DiskLight.Define(stage, "/NoShadow")
        UsdLux.ShadowAPI.Apply(d.GetPrim()).CreateShadowEnableAttr(False)

    warnings = load_scene(_stage(tmp_path, build)).warnings
    assert any("/Spot" in w and "ShapingAPI" in w for w in warnings), warnings
    assert any("/NoShadow" in w and "shadow" in w.lower() for w in warnings), warnings


def test_invisible_lights_are_skipped(tmp_path):
    def build(stage):
        s = UsdLux.SphereLight.Define(stage, "/Hidden")
        UsdGeom.Imageable(s.GetPrim()).CreateVisibilityAttr(UsdGeom.Tokens.invisible)

    scene = load_scene(_stage(tmp_path, build))
    assert scene.lights == []


def test_bad_light_values_name_the_prim_and_attribute(tmp_path):
    def build(stage):
        UsdLux.SphereLight.Define(stage, "/Bad").CreateRadiusAttr(-1.0)

    with pytest.raises(SceneError, match=r"prim /Bad, attribute inputs:radius: must not be negative"):
        load_scene(_stage(tmp_path, build))


def test_standard_shader_ball_renders_lit(shared_dir):
    """StandardShaderBall is a closed room lit by RectLights: before the lights were read, every pixel was 0."""
    path = shared_dir / "usd_assets" / "StandardShaderBall" / "standard_shader_ball_scene.usda"
    if not path.is_file():
        pytest.skip(f"{path} is absent")
    result = warp_ibl.render(str(path), spp=2, width=48, height=48, return_result=True)
    assert np.isfinite(result.image).all()
    assert result.image.mean() > 1e-3 and (result.image.max(axis=2) > 0).mean() > 0.5
    assert math.isfinite(float(result.image.sum()))


def test_materialx_references_are_one_warning_of_ours(tmp_path):
    """usd-core cannot compose .mtlx arcs (no MaterialX file-format plugin; warp_ibl composes them itself): a
    document that does not parse is one warning line of warp_ibl's, and none of USD's multi-line composition
    warnings reach stderr."""
    import subprocess
    import sys

    (tmp_path / "look.mtlx").write_text('<?xml version="1.0"?>\n<materialx version="1.38"><oops></materialx>\n')

    def build(stage):
        stage.DefinePrim("/Look").GetReferences().AddReference(str(tmp_path / "look.mtlx"))
        UsdLux.SphereLight.Define(stage, "/Lamp")

    path = _stage(tmp_path, build)
    code = f"import warp_ibl; s = warp_ibl.load_scene({path!r}); print(len(s.lights), s.warnings)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "_ReportErrors" not in out.stderr and "Cannot determine file format" not in out.stderr, out.stderr
    assert out.stdout.startswith("1 ") and "MaterialX document unreadable" in out.stdout
