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

from pxr import Sdf, UsdUtils  # isort: skip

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
