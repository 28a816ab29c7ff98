"""Texture colour spaces and pixel formats, as the loader decodes them (UsdUVTexture sourceColorSpace and the file
attribute's colorSpace metadata).

Truth: the sRGB curve of IEC 61966-2-1; the ACEScg (AP1) -> linear Rec.709 matrix built here from the two sets of
primaries and white points with the Bradford chromatic adaptation (independent of OpenColorIO); CMYK -> RGB as
R = (1 - C)(1 - K); integer pixels scaled by their maximum.
"""

import numpy as np
import OpenImageIO as oiio
import pytest
from material_scenes import textured_stage, write_image

from warp_ibl.usd import load_scene

BRADFORD = np.array([[0.8951, 0.2664, -0.1614], [-0.7502, 1.7135, 0.0367], [0.0389, -0.0685, 1.0296]])


def _xyz(x, y):
    return np.array([x / y, 1.0, (1.0 - x - y) / y])


def _rgb_to_xyz(primaries, white):
    m = np.stack([_xyz(*p) for p in primaries], axis=1)
    return m * np.linalg.solve(m, _xyz(*white))


def acescg_to_rec709() -> np.ndarray:
    """AP1 -> XYZ (D60) -> Bradford to D65 -> linear Rec.709."""
    d60, d65 = (0.32168, 0.33767), (0.3127, 0.3290)
    ap1 = _rgb_to_xyz([(0.713, 0.293), (0.165, 0.830), (0.128, 0.044)], d60)
    rec709 = _rgb_to_xyz([(0.64, 0.33), (0.30, 0.60), (0.15, 0.06)], d65)
    lms_scale = np.diag((BRADFORD @ _xyz(*d65)) / (BRADFORD @ _xyz(*d60)))
    cat = np.linalg.inv(BRADFORD) @ lms_scale @ BRADFORD
    return np.linalg.inv(rec709) @ cat @ ap1


def srgb_to_linear(c):
    c = np.asarray(c, np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def _stage(tmp_path, file_name, source="auto", colour_space=None):
    stage, _tex, _mesh = textured_stage(tmp_path / "s.usda", file_name, source=source, colour_space=colour_space)
    stage.Save()
    return tmp_path / "s.usda"


def _texture(path):
    scene = load_scene(path)
    m = scene.materials[scene.instances[0].material]
    assert m.diffuse_texture >= 0, scene.warnings
    return scene.textures[m.diffuse_texture].image, scene.warnings


def test_acescg_texels_are_converted_to_linear_rec709(tmp_path):
    texels = np.array([[[1, 0, 0], [0, 1, 0], [0, 0, 1], [0.18, 0.5, 0.9]]], np.float32)
    write_image(tmp_path / "ap1.exr", texels, oiio.FLOAT)
    image, warnings = _texture(_stage(tmp_path, "ap1.exr", colour_space="ACEScg"))
    expected = texels.reshape(-1, 3) @ acescg_to_rec709().T
    np.testing.assert_allclose(image.reshape(-1, 3), expected, atol=2e-3)
    assert image[0, 0, 1] < 0.0  # saturated AP1 red is outside Rec.709: a negative green, kept (not clipped)
    assert not warnings


def test_the_same_exr_without_metadata_is_raw(tmp_path):
    texels = np.array([[[1, 0, 0], [0.18, 0.5, 0.9]]], np.float32)
    write_image(tmp_path / "lin.exr", texels, oiio.FLOAT)
    image, _ = _texture(_stage(tmp_path, "lin.exr"))
    np.testing.assert_allclose(image, texels, atol=1e-6)


@pytest.mark.parametrize(("source", "linear"), [("auto", True), ("sRGB", True), ("raw", False)])
def test_srgb_texels(tmp_path, source, linear):
    texels = np.array([[[0, 128, 255], [10, 64, 200]]], np.uint8)
    write_image(tmp_path / "c.png", texels, oiio.UINT8)
    image, _ = _texture(_stage(tmp_path, "c.png", source=source))
    value = texels / 255.0
    np.testing.assert_allclose(image, srgb_to_linear(value) if linear else value, atol=1e-6)
    if linear:
        assert image[0, 0, 1] == pytest.approx(0.2158605, abs=1e-6)  # 128 / 255 through the sRGB curve


def test_16_bit_and_grey_images_read_raw_under_auto(tmp_path):
    grey = np.array([[[0], [32768], [65535]]], np.uint16)
    write_image(tmp_path / "g.png", grey, oiio.UINT16)
    image, _ = _texture(_stage(tmp_path, "g.png"))
    np.testing.assert_allclose(image[0, :, 0], grey[0, :, 0] / 65535.0, atol=1e-6)
    np.testing.assert_allclose(image[..., 0], image[..., 2], atol=0)  # grey expands to (r, r, r)


def test_cmyk_is_turned_into_rgb(tmp_path):
    cmyk = np.array([[[0, 0, 0, 0], [255, 0, 0, 0], [51, 102, 153, 51]]], np.uint8)
    write_image(tmp_path / "k.tif", cmyk, oiio.UINT8, ("C", "M", "Y", "K"), [("tiff:ColorSpace", "CMYK")])
    image, _ = _texture(_stage(tmp_path, "k.tif", source="raw"))
    c = cmyk / 255.0
    expected = (1.0 - c[..., :3]) * (1.0 - c[..., 3:4])
    np.testing.assert_allclose(image, expected, atol=1.0 / 255.0)


def test_an_unknown_colour_space_is_one_warning_and_the_fallback(tmp_path):
    write_image(tmp_path / "x.exr", np.ones((1, 1, 3), np.float32), oiio.FLOAT)
    scene = load_scene(_stage(tmp_path, "x.exr", colour_space="NoSuchSpace"))
    m = scene.materials[scene.instances[0].material]
    assert m.diffuse_texture == -1 and m.diffuse_color == (0.0, 0.0, 0.0)  # UsdUVTexture fallback rgb
    assert [w for w in scene.warnings if "NoSuchSpace" in w and "/Root/M/tex" in w and "diffuseColor" in w]
