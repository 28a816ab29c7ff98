"""Textures inside .usdz packages (read through USD's asset resolver) and textures that cannot be read.

Truth: the texels written into the package; for unreadable files, the UsdUVTexture fallback and an exit status
of 0 from the command line, with one warning naming the texture prim, the input it feeds and the file.
"""

import numpy as np
import OpenImageIO as oiio
import pytest
from material_scenes import textured_stage, write_image

from warp_ibl import cli
from warp_ibl.usd import load_scene
from warp_ibl.usd.support import kind_of

from pxr import Sdf, UsdShade, UsdUtils  # isort: skip

TINY = ["--spp", "1", "--width", "8", "--height", "8"]


def _textured_stage(path, texture_file, fallback=(0.25, 0.5, 0.75, 1.0)):
    uvs = [(0, 0), (1, 0), (1, 1), (0, 1)]
    stage, _tex, _mesh = textured_stage(path, texture_file, source="raw", fallback=fallback, quad_uvs=uvs)
    stage.Save()
    return path


def test_a_texture_inside_a_usdz_is_read_through_the_asset_resolver(tmp_path):
    pixels = np.random.default_rng(0).integers(0, 256, (3, 5, 3), dtype=np.uint8)
    write_image(tmp_path / "tex.png", pixels, oiio.UINT8)
    _textured_stage(tmp_path / "scene.usda", "tex.png")
    package = tmp_path / "pkg.usdz"
    assert UsdUtils.CreateNewUsdzPackage(Sdf.AssetPath(str(tmp_path / "scene.usda")), str(package))
    (tmp_path / "tex.png").unlink()  # only the package holds the texture now
    scene = load_scene(package)
    assert not [w for w in scene.warnings if "texture" in w], scene.warnings
    m = scene.materials[scene.instances[0].material]
    texture = scene.textures[m.diffuse_texture]
    assert "pkg.usdz[" in texture.name
    np.testing.assert_allclose(texture.image, pixels / 255.0, atol=1e-6)


@pytest.mark.parametrize("content", [b"", b"\x89PNG\r\n\x1a\n truncated", None])
def test_an_unreadable_texture_is_a_warning_and_its_fallback_and_the_render_goes_on(tmp_path, capsys, content):
    if content is not None:
        (tmp_path / "bad.png").write_bytes(content)
    _textured_stage(tmp_path / "s.usda", "bad.png")  # content None: the file is missing
    scene = load_scene(tmp_path / "s.usda")
    m = scene.materials[scene.instances[0].material]
    assert m.diffuse_texture == -1 and m.diffuse_color == pytest.approx((0.25, 0.5, 0.75))
    lines = [w for w in scene.warnings if "bad.png" in w]
    assert len(lines) == 1 and kind_of(lines[0]).key == "texture-missing"
    assert "/Root/M/tex" in lines[0] and "inputs:diffuseColor" in lines[0]
    capsys.readouterr()
    assert cli.main(["render", str(tmp_path / "s.usda"), *TINY, "-o", str(tmp_path / "out.exr")]) == 0
    err = capsys.readouterr().err
    assert err.count("bad.png") == 1 and "Traceback" not in err
    assert (tmp_path / "out.exr").is_file()


@pytest.mark.parametrize("asset", ["RoughnessTest/RoughnessTest.usdz", "USDZ/AnimatedCube/AnimatedCube.usdz"])
def test_real_usdz_assets_render_without_texture_warnings(shared_dir, tmp_path, capsys, asset):
    path = shared_dir / "usd_assets" / asset
    scene = load_scene(path)
    assert scene.textures
    kinds = {kind_of(w).key for w in scene.warnings if kind_of(w)}
    assert not kinds & {"texture-missing", "udim", "texture-on-input", "texture-wrap"}, scene.warnings
    capsys.readouterr()
    assert cli.main(["render", str(path), *TINY, "-o", str(tmp_path / "out.exr")]) == 0
    assert "texture" not in capsys.readouterr().err


def test_the_loader_maps_opacity_threshold_normal_and_emissive_textures(tmp_path):
    """UsdPreviewSurface inputs:opacity (a texture's a) with opacityThreshold, inputs:normal (rgb, with the spec's
    scale 2 and bias -1) and inputs:emissiveColor land in the Material's texture fields, with no warning."""
    write_image(tmp_path / "rgba.png", np.full((2, 2, 4), 200, np.uint8), oiio.UINT8)
    stage, tex, _mesh = textured_stage(tmp_path / "s.usda", "rgba.png", quad_uvs=[(0, 0), (1, 0), (1, 1), (0, 1)])
    surf = UsdShade.Shader(stage.GetPrimAtPath("/Root/M/surface"))
    surf.CreateInput("opacity", Sdf.ValueTypeNames.Float).ConnectToSource(tex.ConnectableAPI(), "a")
    surf.CreateInput("opacityThreshold", Sdf.ValueTypeNames.Float).Set(0.4)
    surf.CreateInput("emissiveColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(tex.ConnectableAPI(), "rgb")
    normal = UsdShade.Shader.Define(stage, "/Root/M/normal")
    normal.CreateIdAttr("UsdUVTexture")
    normal.CreateInput("file", Sdf.ValueTypeNames.Asset).Set("rgba.png")
    normal.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set("raw")
    normal.CreateInput("scale", Sdf.ValueTypeNames.Float4).Set((2, 2, 2, 1))
    normal.CreateInput("bias", Sdf.ValueTypeNames.Float4).Set((-1, -1, -1, 0))
    surf.CreateInput("normal", Sdf.ValueTypeNames.Normal3f).ConnectToSource(normal.ConnectableAPI(), "rgb")
    stage.Save()
    scene = load_scene(tmp_path / "s.usda")
    assert not scene.warnings
    m = scene.materials[scene.instances[0].material]
    assert m.opacity_texture >= 0 and m.opacity_channel == 3 and m.opacity_threshold == pytest.approx(0.4)
    assert m.emissive_texture == m.diffuse_texture  # the same node: one texture
    n = scene.textures[m.normal_texture]
    assert n.scale == (2.0, 2.0, 2.0, 1.0) and n.bias == (-1.0, -1.0, -1.0, 0.0)
    np.testing.assert_allclose(n.image[..., :3], 200 / 255.0, atol=1e-6)  # raw: not sRGB-decoded


LIGHTS_STAGE = """#usda 1.0
(
    upAxis = "Y"
)
def Camera "Cam"
{
    float focalLength = 50
}
def DomeLight "Sky"
{
    asset inputs:texture:file = @sky.exr@
    token inputs:texture:format = "latlong"
}
def RectLight "Panel"
{
    asset inputs:texture:file = @panel.png@
    float inputs:width = 2
    float inputs:height = 1
    double3 xformOp:translate = (0, 3, 0)
    uniform token[] xformOpOrder = ["xformOp:translate"]
}
"""


def test_dome_and_rect_light_textures_inside_a_usdz_are_read_through_the_asset_resolver(tmp_path):
    """A DomeLight's EXR and a RectLight's PNG packed in a .usdz (and deleted beside it) load from the package: the
    dome's texels exactly (float, linear), the panel's sRGB-decoded; the camera sees the dome's colour."""
    import warp_ibl
    from warp_ibl.images import srgb_to_linear

    rng = np.random.default_rng(3)
    sky = rng.random((8, 16, 3)).astype(np.float32) * 4
    sky[2:6] = (0.25, 0.5, 1.0)  # the band around the horizon the camera looks at
    write_image(tmp_path / "sky.exr", sky, oiio.FLOAT)
    panel = rng.integers(0, 256, (2, 4, 3), dtype=np.uint8)
    write_image(tmp_path / "panel.png", panel, oiio.UINT8)
    (tmp_path / "lights.usda").write_text(LIGHTS_STAGE)
    package = tmp_path / "lights.usdz"
    assert UsdUtils.CreateNewUsdzPackage(Sdf.AssetPath(str(tmp_path / "lights.usda")), str(package))
    for name in ("sky.exr", "panel.png", "lights.usda"):
        (tmp_path / name).unlink()  # only the package holds them now
    scene = load_scene(package)
    assert scene.warnings == [], scene.warnings
    assert "lights.usdz[" in scene.environment.name
    np.testing.assert_array_equal(scene.environment.image, sky)
    rect = next(light for light in scene.lights if light.kind == "rect")
    texture = scene.textures[rect.texture]
    assert "lights.usdz[" in texture.name
    np.testing.assert_allclose(texture.image, srgb_to_linear(panel / 255.0), atol=1e-6)
    img = warp_ibl.render(package, spp=2, width=8, height=8, seed=1)
    np.testing.assert_allclose(img[3:5, 3:5].reshape(-1, 3), np.broadcast_to((0.25, 0.5, 1.0), (4, 3)), rtol=1e-5)
