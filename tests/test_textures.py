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
        Material(transmission=1.0, roughness=0.2, ior=1.33),  # glass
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


# ---- the texture node's parameters: scale and bias, wrap modes, the uv transform ----------------------------------
def _one(image, **params):
    return T.upload_textures([Texture(np.asarray(image, np.float32), "t", **params)])


def test_scale_and_bias_apply_per_channel_after_expansion(image):
    td = _one(image, scale=(2.0, -1.0, 0.5, 3.0), bias=(-1.0, 1.0, 0.25, -2.0))
    uv = [centre_uv(x, y) for y in range(H) for x in range(W)]
    out = TB.texture_sample_batch(td, 0, uv)
    px = image.reshape(-1, 3)
    np.testing.assert_allclose(out[:, 0], 2 * px[:, 0] - 1, atol=1e-6)
    np.testing.assert_allclose(out[:, 1], 1 - px[:, 1], atol=1e-6)
    np.testing.assert_allclose(out[:, 2], 0.5 * px[:, 2] + 0.25, atol=1e-6)
    np.testing.assert_allclose(out[:, 3], 3 * 1.0 - 2, atol=1e-6)  # an RGB texture's alpha is 1 before scale


def _wrapped(mode, c):
    """Reference per-axis addressing: the coordinate folded into [0, 1] as the mode says (None: outside, black)."""
    if mode == "repeat":
        return c % 1.0
    if mode == "mirror":
        m = c % 2.0
        return 2.0 - m if m > 1.0 else m
    if mode == "clamp":
        return min(max(c, 0.0), 1.0)
    return c if 0.0 <= c <= 1.0 else None


@pytest.mark.parametrize("mode", ["repeat", "mirror", "clamp", "black"])
def test_wrap_modes(image, mode):
    td = _one(image, wrap_s=mode, wrap_t=mode, bias=(0.0, 0.0, 0.0, 0.0))
    # texel centres of the image and of its neighbouring tiles (exact lookups in every mode)
    xs = np.arange(-W, 2 * W)
    ys = np.arange(-H, 2 * H)
    uv = np.array([((x + 0.5) / W, 1.0 - (y + 0.5) / H) for y in ys for x in xs])
    out = TB.texture_sample_batch(td, 0, uv).reshape(len(ys), len(xs), 4)
    for j, y in enumerate(ys):
        for i, x in enumerate(xs):
            u, v = _wrapped(mode, (x + 0.5) / W), _wrapped(mode, (y + 0.5) / H)
            if u is None or v is None:
                np.testing.assert_allclose(out[j, i], 0.0, atol=1e-7)
                continue
            xi, yi = min(int(u * W), W - 1), min(int(v * H), H - 1)
            np.testing.assert_allclose(out[j, i, :3], image[yi, xi], atol=1e-5, err_msg=f"{mode} at {(x, y)}")


def test_clamp_does_not_blend_across_the_edge(image):
    td = _one(image, wrap_s="clamp", wrap_t="clamp")
    y = 2
    out = TB.texture_sample_batch(td, 0, [(0.0, centre_uv(0, y)[1]), (1.0, centre_uv(0, y)[1])])
    np.testing.assert_allclose(out[0, :3], image[y, 0], atol=1e-6)
    np.testing.assert_allclose(out[1, :3], image[y, W - 1], atol=1e-6)


def test_uv_transform_maps_st_before_the_lookup(image):
    m = (0.5, -1.25, 0.3, 2.0, 0.75, -0.2)
    td = _one(image, uv_transform=m)
    uv = np.random.default_rng(5).random((300, 2)) * 2 - 0.5
    out = TB.texture_sample_batch(td, 0, uv)
    st = np.stack([m[0] * uv[:, 0] + m[1] * uv[:, 1] + m[2], m[3] * uv[:, 0] + m[4] * uv[:, 1] + m[5]], axis=1)
    ref = np.array([ref_bilinear(image.astype(np.float64), u, v) for u, v in st])
    np.testing.assert_allclose(out[:, :3], ref, atol=5e-5)


def test_bad_texture_parameters_are_refused(image):
    with pytest.raises(ValueError, match="wrap mode"):
        _one(image, wrap_s="tile")
    with pytest.raises(ValueError, match="uv_transform"):
        _one(image, uv_transform=(1.0, 0.0, np.nan, 0.0, 1.0, 0.0))


def test_emissive_and_opacity_textures(tex, image):
    mats = [Material(emissive_texture=0, opacity_texture=3, opacity_channel=3, opacity_threshold=0.5)]
    arr = P.build_material_array(mats)
    rgba = np.random.default_rng(1).random((3, 4, 4)).astype(np.float32)
    s = TB.surface_at_batch(arr, tex, [0], [centre_uv(4, 3)])
    np.testing.assert_allclose(s["emission"][0], image[3, 4], atol=1e-6)
    np.testing.assert_allclose(TB.opacity_at_batch(arr, tex, [0], [centre_uv(1, 2, 4, 3)]), [rgba[2, 1, 3]], atol=1e-6)
    assert P.material_to_record(mats[0]).alpha_mode == int(P.ALPHA_CUTOUT)


def test_usd_transform2d_on_a_checker(tmp_path):
    """UsdTransform2d (rotation, scale, translation) between the st reader and the texture: the lookup equals the
    checker at st' = translation + R(rotation) (scale * st), the spec's order."""
    from material_scenes import textured_stage, write_image
    from pxr import Sdf, UsdGeom, UsdShade

    from warp_ibl.usd import load_scene

    checker = (np.indices((8, 8)).sum(axis=0) % 2 * 255).astype(np.uint8)[..., None].repeat(3, axis=2)
    checker[:2, :3] = (255, 0, 0)  # a red corner: orientation is checked too
    write_image(tmp_path / "checker.png", checker, "uint8")
    stage, tex, mesh = textured_stage(tmp_path / "s.usda", "checker.png", source="raw")
    for axis in ("wrapS", "wrapT"):  # the transformed st leave [0, 1] (unauthored, a PNG's wrap is black)
        tex.CreateInput(axis, Sdf.ValueTypeNames.Token).Set("repeat")
    reader = UsdShade.Shader.Define(stage, "/Root/M/reader")
    reader.CreateIdAttr("UsdPrimvarReader_float2")
    reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set("myUVs")
    xf = UsdShade.Shader.Define(stage, "/Root/M/xf")
    xf.CreateIdAttr("UsdTransform2d")
    xf.CreateInput("in", Sdf.ValueTypeNames.Float2).ConnectToSource(reader.ConnectableAPI(), "result")
    xf.CreateInput("rotation", Sdf.ValueTypeNames.Float).Set(30.0)
    xf.CreateInput("scale", Sdf.ValueTypeNames.Float2).Set((2.0, 0.5))
    xf.CreateInput("translation", Sdf.ValueTypeNames.Float2).Set((0.25, -0.1))
    tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(xf.ConnectableAPI(), "result")
    pv = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("myUVs", Sdf.ValueTypeNames.TexCoord2fArray, "vertex")
    pv.Set([(0.1, 0.2), (0.9, 0.3), (0.4, 0.8)])
    stage.Save()
    scene = load_scene(tmp_path / "s.usda")
    assert not scene.warnings
    np.testing.assert_allclose(scene.meshes[0].corner_uvs, [(0.1, 0.2), (0.9, 0.3), (0.4, 0.8)])  # the varname
    m = scene.materials[scene.instances[0].material]
    texture = scene.textures[m.diffuse_texture]
    assert texture.uv_set == "myUVs"
    td = T.upload_textures(scene.textures)
    st = np.random.default_rng(6).random((400, 2))
    got = TB.texture_sample_batch(td, m.diffuse_texture, st)[:, :3]
    c, s = np.cos(np.radians(30.0)), np.sin(np.radians(30.0))
    scaled = st * (2.0, 0.5)
    moved = np.stack([c * scaled[:, 0] - s * scaled[:, 1], s * scaled[:, 0] + c * scaled[:, 1]], axis=1) + (0.25, -0.1)
    ref = np.array([ref_bilinear(checker / 255.0, u, v) for u, v in moved])
    np.testing.assert_allclose(got, ref, atol=1e-5)


@pytest.mark.parametrize(
    "suffix,attrs,authored,expected",
    [
        (".exr", (("wrapmodes", "clamp,mirror"),), {}, ("clamp", "mirror")),  # OpenImageIO's wrapmodes
        (".exr", (("wrapmodes", "periodic"),), {}, ("repeat", "repeat")),  # one mode for both axes
        (".exr", (("wrapS", "mirror"), ("wrapmodes", "clamp,periodic")), {}, ("mirror", "repeat")),  # wrapS wins
        (".png", (), {}, ("black", "black")),  # no metadata: the spec's fallback
        (".exr", (("wrapmodes", "clamp,clamp"),), {"wrapS": "repeat"}, ("repeat", "clamp")),  # authored wins
    ],
)
def test_use_metadata_wrap_reads_the_files_wrap_metadata(tmp_path, suffix, attrs, authored, expected):
    """UsdUVTexture wrapS/wrapT = useMetadata (unauthored): the file's own wrap metadata (string wrapS/wrapT fields
    as the UsdPreviewSurface spec words it, else OpenImageIO's wrapmodes), else black (the spec's fallback)."""
    from material_scenes import textured_stage, write_image
    from pxr import Sdf

    from warp_ibl.usd import load_scene

    pixels = np.full((4, 4, 3), 0.5, np.float32)
    name = f"tex{suffix}"
    write_image(tmp_path / name, (pixels * 255).astype(np.uint8) if suffix == ".png" else pixels,
                "uint8" if suffix == ".png" else "float", attrs=attrs)  # fmt: skip
    stage, tex, _ = textured_stage(tmp_path / "s.usda", name, source="raw")
    for input_name, mode in authored.items():
        tex.CreateInput(input_name, Sdf.ValueTypeNames.Token).Set(mode)
    stage.Save()
    scene = load_scene(tmp_path / "s.usda")
    assert scene.warnings == []
    texture = scene.textures[scene.materials[scene.instances[0].material].diffuse_texture]
    assert (texture.wrap_s, texture.wrap_t) == expected
    if expected == ("black", "black"):
        td = T.upload_textures(scene.textures)
        got = TB.texture_sample_batch(td, 0, [(0.5, 0.5), (1.5, 0.5), (0.5, -0.2)])
        np.testing.assert_allclose(got[:, 0], [127 / 255, 0.0, 0.0], atol=1e-6)  # 0.5 * 255 truncated to 127


def test_unknown_wrap_token_is_warned_and_reads_as_use_metadata(tmp_path):
    from material_scenes import textured_stage, write_image
    from pxr import Sdf

    from warp_ibl.usd import load_scene, support

    write_image(tmp_path / "t.exr", np.ones((2, 2, 3), np.float32), "float", attrs=(("wrapmodes", "mirror"),))
    stage, tex, _ = textured_stage(tmp_path / "s.usda", "t.exr", source="raw")
    tex.CreateInput("wrapS", Sdf.ValueTypeNames.Token).Set("tile")
    stage.Save()
    scene = load_scene(tmp_path / "s.usda")
    assert [support.kind_of(w).key for w in scene.warnings] == ["texture-wrap"], scene.warnings
    assert "'tile'" in scene.warnings[0]
    assert (scene.textures[0].wrap_s, scene.textures[0].wrap_t) == ("mirror", "mirror")
