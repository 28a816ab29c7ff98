"""Texture packing and bilinear lookups, and the UsdPreviewSurface -> SurfaceParams mapping.

Truth: texel values written by hand, and NumPy bilinear interpolation with repeat wrap at texel centres
u = (x + 0.5) / W, v = 1 - (y + 0.5) / H.
"""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from warp_ibl.materials import preview_surface as P
from warp_ibl.materials import textures as T
from warp_ibl.scene.description import Material, Texture
from warp_ibl.testing import texture_batch as TB

wp.config.quiet = True

H, W = 5, 7


@pytest.fixture(scope="module")
def image():
    return np.random.default_rng(0).random((H, W, 3)).astype(np.float32)


@pytest.fixture(scope="module")
def tex(image):
    gray = np.arange(6, dtype=np.float32).reshape(2, 3)  # (H, W): one channel
    la = np.stack([gray, 10 + gray], axis=-1)  # luminance + alpha
    rgba = np.random.default_rng(1).random((3, 4, 4)).astype(np.float32)
    return T.upload_textures([Texture(image, "rgb"), Texture(gray, "gray"), Texture(la, "la"), Texture(rgba, "rgba")])


def centre_uv(x, y, w=W, h=H):
    return ((x + 0.5) / w, 1.0 - (y + 0.5) / h)


def ref_bilinear(img, u, v):
    h, w = img.shape[:2]
    fx = u * w - 0.5
    fy = (1.0 - v) * h - 0.5
    x0, y0 = np.floor(fx), np.floor(fy)
    tx, ty = fx - x0, fy - y0
    x0, y0 = int(x0) % w, int(y0) % h
    x1, y1 = (x0 + 1) % w, (y0 + 1) % h
    top = (1 - tx) * img[y0, x0] + tx * img[y0, x1]
    bottom = (1 - tx) * img[y1, x0] + tx * img[y1, x1]
    return (1 - ty) * top + ty * bottom


def test_texel_centres_are_exact(tex, image):
    uv = [centre_uv(x, y) for y in range(H) for x in range(W)]
    out = TB.texture_sample_batch(tex, 0, uv)
    np.testing.assert_allclose(out[:, :3], image.reshape(-1, 3), atol=1e-6)
    np.testing.assert_allclose(out[:, 3], 1.0)


def test_midpoints_average_neighbours(tex, image):
    # Halfway between texel centres horizontally, vertically and diagonally.
    x, y = 2, 1
    u0, v0 = centre_uv(x, y)
    du, dv = 0.5 / W, -0.5 / H  # +dv in texel rows is -v
    out = TB.texture_sample_batch(tex, 0, [(u0 + du, v0), (u0, v0 + dv), (u0 + du, v0 + dv)])
    np.testing.assert_allclose(out[0, :3], 0.5 * (image[y, x] + image[y, x + 1]), atol=1e-6)
    np.testing.assert_allclose(out[1, :3], 0.5 * (image[y, x] + image[y + 1, x]), atol=1e-6)
    quad = 0.25 * (image[y, x] + image[y, x + 1] + image[y + 1, x] + image[y + 1, x + 1])
    np.testing.assert_allclose(out[2, :3], quad, atol=1e-6)
    # Arbitrary points match the reference interpolation.
    uv = np.random.default_rng(2).random((500, 2)) * 3 - 1
    out = TB.texture_sample_batch(tex, 0, uv)
    ref = np.array([ref_bilinear(image.astype(np.float64), u, v) for u, v in uv])
    np.testing.assert_allclose(out[:, :3], ref, atol=2e-5)


def test_v_orientation(tex, image):
    """v = 1 is image row 0 (USD st): the top row's centre is at v = 1 - 0.5 / H."""
    out = TB.texture_sample_batch(tex, 0, [(0.5 / W, 1.0 - 0.5 / H), (0.5 / W, 0.5 / H)])
    np.testing.assert_allclose(out[0, :3], image[0, 0], atol=1e-6)
    np.testing.assert_allclose(out[1, :3], image[H - 1, 0], atol=1e-6)


def test_repeat_wrap_at_seams(tex, image):
    # u = 0 lies halfway between the last and the first column; v = 1 between the last and first row.
    y = 2
    out = TB.texture_sample_batch(tex, 0, [(0.0, centre_uv(0, y)[1]), (1.0, centre_uv(0, y)[1])])
    np.testing.assert_allclose(out[0, :3], 0.5 * (image[y, 0] + image[y, W - 1]), atol=1e-6)
    np.testing.assert_allclose(out[1, :3], out[0, :3], atol=1e-6)
    out = TB.texture_sample_batch(tex, 0, [(centre_uv(3, 0)[0], 1.0), (centre_uv(3, 0)[0], 0.0)])
    np.testing.assert_allclose(out[0, :3], 0.5 * (image[0, 3] + image[H - 1, 3]), atol=1e-6)
    np.testing.assert_allclose(out[1, :3], out[0, :3], atol=1e-6)
    # Periodic: shifting by whole tiles (including negative) changes nothing.
    uv = np.random.default_rng(3).random((200, 2))
    base = TB.texture_sample_batch(tex, 0, uv)
    for shift in ((1.0, 0.0), (-3.0, 2.0), (17.0, -5.0)):
        np.testing.assert_allclose(TB.texture_sample_batch(tex, 0, uv + shift), base, atol=2e-4)


def test_channel_expansion(tex):
    # gray (2 x 3): (r, r, r, 1); luminance-alpha: (r, r, r, a); rgba passes through.
    uv = [centre_uv(x, y, 3, 2) for y in range(2) for x in range(3)]
    g = TB.texture_sample_batch(tex, 1, uv)
    vals = np.arange(6, dtype=np.float32)
    np.testing.assert_allclose(g, np.stack([vals, vals, vals, np.ones(6)], axis=1), atol=1e-5)
    la = TB.texture_sample_batch(tex, 2, uv)
    np.testing.assert_allclose(la, np.stack([vals, vals, vals, 10 + vals], axis=1), atol=1e-5)
    rgba_img = np.random.default_rng(1).random((3, 4, 4)).astype(np.float32)
    uv4 = [centre_uv(x, y, 4, 3) for y in range(3) for x in range(4)]
    np.testing.assert_allclose(TB.texture_sample_batch(tex, 3, uv4), rgba_img.reshape(-1, 4), atol=1e-6)


def test_bad_index_and_uv_are_safe(tex):
    out = TB.texture_sample_batch(
        tex, np.array([-1, 4, 99, 0, 0, 0]), [(0.3, 0.3)] * 3 + [(np.nan, 0.5), (np.inf, -np.inf), (1e9, -1e9)]
    )
    assert np.all(np.isfinite(out))
    np.testing.assert_allclose(out[:3], [[0, 0, 0, 1]] * 3)


def test_upload_sanitises_and_handles_empty():
    bad = np.full((2, 2, 3), np.nan, dtype=np.float32)
    bad[0, 0] = [np.inf, -np.inf, 1.0]
    td = T.upload_textures([Texture(bad)])
    out = TB.texture_sample_batch(td, 0, np.random.default_rng(4).random((50, 2)))
    assert np.all(np.isfinite(out))
    empty = T.upload_textures([])
    assert empty.count == 0
    assert np.all(TB.texture_sample_batch(empty, 0, [(0.5, 0.5)]) == [0, 0, 0, 1])
    with pytest.raises(ValueError):
        T.upload_textures([Texture(np.zeros((0, 3, 3), np.float32))])


def test_material_mapping():
    mats = [
        Material(diffuse_color=(0.2, 0.4, 0.6), roughness=0.5, metallic=0.25, ior=1.45),
        Material(roughness=0.01),  # below the delta threshold
        Material(opacity=0.5, roughness=0.2, ior=1.33),  # glass
        Material(use_specular_workflow=True, specular_color=(0.1, 0.2, 0.3)),
        Material(emissive_color=(5.0, 4.0, 3.0), diffuse_color=(2.0, -1.0, 0.5), roughness=7.0, ior=0.2),
    ]
    arr = P.build_material_array(mats)
    empty = T.upload_textures([])
    s = TB.surface_at_batch(arr, empty, np.arange(len(mats)), [(0.5, 0.5)] * len(mats))
    np.testing.assert_allclose(s["base_color"][0], (0.2, 0.4, 0.6), atol=1e-7)
    np.testing.assert_allclose(s["alpha"], [0.25, 0.0, 0.04, 0.25, 1.0], atol=1e-6)
    np.testing.assert_allclose(s["metallic"][:1], [0.25])
    np.testing.assert_allclose(s["ior"], [1.45, 1.5, 1.33, 1.5, P.IOR_MIN], rtol=1e-6)
    np.testing.assert_allclose(s["base_color"][4], (1.0, 0.0, 0.5))  # clamped to [0, 1]
    recs = [P.material_to_record(m) for m in mats]
    assert [r.dielectric for r in recs] == [0, 0, 1, 0, 0]
    assert recs[3].use_specular_workflow == 1
    np.testing.assert_allclose(np.array(recs[3].specular_color), (0.1, 0.2, 0.3), atol=1e-7)
    np.testing.assert_allclose(np.array(recs[4].emission), (5.0, 4.0, 3.0))
    # Out-of-range material indices clamp into the table; an empty list gets a default material.
    s = TB.surface_at_batch(arr, empty, [-5, 99], [(0.5, 0.5)] * 2)
    np.testing.assert_allclose(s["alpha"], [0.25, 1.0], atol=1e-6)
    assert P.build_material_array([]).shape[0] == 1


def test_surface_at_applies_textures(tex, image):
    mats = [
        Material(diffuse_texture=0, roughness_texture=3, roughness_channel=2, metallic_texture=3, metallic_channel=1),
        Material(diffuse_color=(0.3, 0.3, 0.3), diffuse_texture=7, roughness=0.5),  # index beyond the table
    ]
    arr = P.build_material_array(mats)
    rgba = np.random.default_rng(1).random((3, 4, 4)).astype(np.float32)
    # A uv at a texel centre of both the 7x5 rgb and 4x3 rgba textures is rare: sample separately.
    uv_rgb = centre_uv(4, 3)
    uv_rgba = centre_uv(1, 2, 4, 3)
    s = TB.surface_at_batch(arr, tex, [0, 0, 1], [uv_rgb, uv_rgba, uv_rgb])
    np.testing.assert_allclose(s["base_color"][0], np.clip(image[3, 4], 0, 1), atol=1e-6)
    r = rgba[2, 1, 2]
    np.testing.assert_allclose(s["alpha"][1], P.roughness_to_alpha_host(r), atol=1e-6)
    np.testing.assert_allclose(s["metallic"][1], rgba[2, 1, 1], atol=1e-6)
    np.testing.assert_allclose(s["base_color"][2], (0.3, 0.3, 0.3), atol=1e-7)
    np.testing.assert_allclose(s["alpha"][2], 0.25, atol=1e-7)


_surface_at_plain = T.make_surface_at(False)


@wp.kernel(enable_backward=False)
def _untextured_kernel(
    materials: wp.array(dtype=P.MaterialRecord), tex: T.TextureData, uv: wp.vec2, out: wp.array(dtype=wp.vec3)
):
    s = _surface_at_plain(materials, tex, 0, uv)
    out[0] = s.base_color


def test_untextured_variant_ignores_textures(tex):
    arr = P.build_material_array([Material(diffuse_color=(0.1, 0.2, 0.3), diffuse_texture=0)])
    out = wp.zeros(1, dtype=wp.vec3)
    wp.launch(_untextured_kernel, dim=1, inputs=[arr, tex, wp.vec2(0.5, 0.5), out])
    np.testing.assert_allclose(out.numpy()[0], (0.1, 0.2, 0.3), atol=1e-7)
