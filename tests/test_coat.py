"""Clear coat (UsdPreviewSurface clearcoat / clearcoatRoughness): sampler vs pdf, energy, closed forms, USD.

Independent truth: the chi-square harness (samples against the kernel's own pdf, which the quadrature checks
integrate), the UsdPreviewSurface spec (a white specular lobe with IOR 1.5: F0 = ((1.5 - 1) / (1.5 + 1))^2 =
0.04, Schlick), Schlick's closed form for a smooth coat over a black base, and quadrature over the sphere.
"""

from __future__ import annotations

import numpy as np
import pytest
from test_bsdf import (
    N_UP,
    chi2_rotated,
    direction,
    equator_frame,
    lobe_width,
    quadrature_dirs,
    ref_ggx_d,
    ref_lambda,
    rng,
)

from warp_ibl.materials import bsdf as B
from warp_ibl.testing import bsdf_batch as BB
from warp_ibl.testing.chi2 import sidak_alpha

N_SAMPLES = 200_000
DIFFUSE = dict(base_color=(0.8, 0.5, 0.3), metallic=0.0, alpha=0.3)
WHITE_LAMBERT = dict(base_color=(1, 1, 1), alpha=0.5, specular_color=(0, 0, 0), use_specular_workflow=True)
BLACK = dict(base_color=(0, 0, 0), alpha=0.5, specular_color=(0, 0, 0), use_specular_workflow=True)
ROUGH_METAL = dict(base_color=(0.9, 0.6, 0.4), metallic=1.0, alpha=0.2)
MIRROR_METAL = dict(base_color=(1, 1, 1), metallic=1.0, alpha=0.0)

# (coat, coat alpha, base, theta of wo): rough and smooth coats, rough, delta and black bases, grazing wo.
CHI2_CASES = [
    (1.0, 0.1, DIFFUSE, 30.0),
    (1.0, 0.05, DIFFUSE, 87.0),
    (0.5, 0.4, ROUGH_METAL, 80.0),
    (0.7, 0.3, MIRROR_METAL, 60.0),
    (1.0, 0.0, DIFFUSE, 45.0),
    (0.8, 0.2, BLACK, 85.0),
]
ALPHA = sidak_alpha(0.01, len(CHI2_CASES))


def coated(base, coat, coat_alpha):
    return B.make_surface_params(**base, coat=coat, coat_alpha=coat_alpha)


def sample(s, wo, count, seed):
    r = BB.sample_batch(s, N_UP, wo, rng(seed).random((count, 3)))
    for k in ("wi", "weight", "pdf"):
        assert np.all(np.isfinite(r[k])), k
    return r


def schlick(c, f0=0.04):
    return f0 + (1.0 - f0) * (1.0 - c) ** 5


@pytest.mark.parametrize("coat,coat_alpha,base,theta", CHI2_CASES)
def test_coated_sampler_matches_pdf(coat, coat_alpha, base, theta):
    """The non-delta samples follow bsdf_pdf (chi-square), and each sample's weight and pdf are eval's."""
    s = coated(base, coat, coat_alpha)
    wo = direction(theta, 100.0)
    r = sample(s, wo, N_SAMPLES, 7)
    smooth = r["valid"] & ~r["delta"]
    assert np.all(r["wi"][smooth][:, 2] > 0.0)
    f, pdf = BB.eval_pdf_batch(s, N_UP, wo, r["wi"][smooth])
    np.testing.assert_allclose(pdf, r["pdf"][smooth], rtol=2e-3, atol=1e-6)
    ok = pdf > 1e-3
    np.testing.assert_allclose(f[ok] / pdf[ok, None], r["weight"][smooth][ok], rtol=5e-3, atol=1e-5)
    width = lobe_width(min(coat_alpha or 1.0, base["alpha"] or 1.0), wo[2])
    res = chi2_rotated(r["wi"][smooth], lambda d: BB.pdf_batch(s, N_UP, wo, d).astype(np.float64), N_SAMPLES,
                       equator_frame(wo), width)  # fmt: skip
    assert res.passed(ALPHA), res.message
    assert abs(res.pdf_integral - res.sample_fraction) < 0.01, (res.pdf_integral, res.sample_fraction)


@pytest.mark.parametrize("coat_alpha", [0.0, 0.05, 0.5, 1.0])
def test_coated_white_lambert_albedo_at_most_one(coat_alpha):
    """White furnace: a coated white Lambert keeps its albedo <= 1 at every angle (sampler and quadrature)."""
    s = coated(WHITE_LAMBERT, 1.0, coat_alpha)
    for theta in (0.0, 45.0, 75.0, 88.0):
        wo = direction(theta, 15.0)
        w = sample(s, wo, 60_000, int(theta) + 1)["weight"][:, 0].astype(np.float64)
        mc, err = w.mean(), w.std() / np.sqrt(len(w))
        assert mc <= 1.0 + 4 * err, (theta, mc)
        # The white base keeps all of its share 1 - c F_c: only the coat's single-scattering GGX loses light.
        assert mc >= 1.0 - schlick(wo[2]) - 4 * err, (theta, mc)
        dirs, d_omega = quadrature_dirs(300, wo)
        quad = BB.eval_batch(s, N_UP, wo, dirs)[:, 0].astype(np.float64).sum() * d_omega
        assert quad <= 1.0 + 1e-3, (theta, quad)
        if coat_alpha >= 0.05 and theta < 80.0:  # the grid does not resolve a narrow grazing lobe
            assert abs(mc - quad) < 0.01 + 4 * err, (theta, mc, quad)


def test_coated_mirror_metal_reflects_everything():
    """A smooth coat over a white mirror metal: c F + (1 - c F) * 1 = 1 at every angle, all of it delta."""
    s = coated(MIRROR_METAL, 0.6, 0.0)
    for theta in (0.0, 50.0, 85.0):
        r = sample(s, direction(theta, 30.0), 20_000, 3)
        assert np.all(r["valid"]) and np.all(r["delta"])
        assert abs(r["weight"][:, 0].mean() - 1.0) < 2e-3, theta
    # A rough coat over it loses only what single-scattering GGX loses of the coat's share (<= c F).
    s = coated(MIRROR_METAL, 1.0, 0.3)
    w = sample(s, direction(40.0), 100_000, 5)["weight"][:, 0]
    assert 0.99 < w.mean() <= 1.0 + 1e-3, w.mean()


@pytest.mark.parametrize("coat", [1.0, 0.5, 0.2])
def test_smooth_coat_over_black_is_schlick(coat):
    """Over a black base the coat alone reflects: c * 0.04 at normal incidence, c F_Schlick(cos) elsewhere."""
    s = coated(BLACK, coat, 0.0)
    for theta in (0.0, 60.0, 80.0):
        wo = direction(theta, 0.0)
        r = sample(s, wo, 4000, 11)
        assert np.all(r["valid"]) and np.all(r["delta"])
        np.testing.assert_allclose(r["wi"], np.broadcast_to(wo * [-1, -1, 1], r["wi"].shape), atol=1e-6)
        expected = coat * schlick(np.cos(np.radians(theta)))
        np.testing.assert_allclose(r["weight"][:, 0].mean(), expected, rtol=1e-4)
    assert abs(r["weight"][:, 0].mean() - coat * 0.04) > 0.01 or coat < 0.5  # 80 deg is not the normal value
    s = coated(BLACK, coat, 0.0)
    np.testing.assert_allclose(sample(s, direction(0.0), 100, 2)["weight"][:, 0], coat * 0.04, rtol=1e-5)


def test_rough_coat_over_black_matches_quadrature():
    """A rough coat over black: the sampler's albedo is the quadrature of c F_c(cos_o) D G2 / (4 cos_o)."""
    a = 0.3
    s = coated(BLACK, 1.0, a)
    wo = direction(30.0, 0.0)
    dirs, d_omega = quadrature_dirs(400, wo)
    up = dirs[dirs[:, 2] > 0]
    h = up + wo
    h /= np.linalg.norm(h, axis=1, keepdims=True)
    g2 = 1.0 / (1.0 + ref_lambda(wo[2], a) + ref_lambda(up[:, 2], a))
    ref = schlick(wo[2]) * (ref_ggx_d(h[:, 2], a) * g2 / (4 * wo[2])).sum() * d_omega
    w = sample(s, wo, 100_000, 9)["weight"][:, 0].astype(np.float64)
    assert abs(w.mean() - ref) < 2e-4 + 4 * w.std() / np.sqrt(len(w)), (w.mean(), ref)


def test_no_coat_variant_is_the_plain_bsdf():
    """With coat = 0 the coat kernels give bit for bit what the plain ones give (the lead-in branch)."""
    for base in (DIFFUSE, MIRROR_METAL, dict(dielectric=True, alpha=0.2)):
        s = B.make_surface_params(**base)
        u = rng(4).random((2000, 3))
        wo = direction(50.0, 20.0)
        a, b = BB.sample_batch(s, N_UP, wo, u, coat=False), BB.sample_batch(s, N_UP, wo, u, coat=True)
        for k in a:
            np.testing.assert_array_equal(a[k], b[k])
    # And glass ignores the coat.
    g = B.make_surface_params(dielectric=True, alpha=0.2, coat=1.0, coat_alpha=0.1)
    a = BB.sample_batch(g, N_UP, wo, u, coat=False)
    b = BB.sample_batch(g, N_UP, wo, u, coat=True)
    np.testing.assert_array_equal(a["weight"], b["weight"])


COAT_STAGE = """#usda 1.0
(
    upAxis = "Y"
)
def Camera "Cam"
{
    float focalLength = 50
    float horizontalAperture = 10
    float verticalAperture = 10
    double3 xformOp:translate = (0, 0, 4)
    uniform token[] xformOpOrder = ["xformOp:translate"]
}
def DomeLight "Sky"
{
    color3f inputs:color = (1, 1, 1)
    float inputs:intensity = 1
}
def Sphere "Ball" (
    prepend apiSchemas = ["MaterialBindingAPI"]
)
{
    double radius = 1
    rel material:binding = </Coated>
}
def Material "Coated"
{
    token outputs:surface.connect = </Coated/Surface.outputs:surface>
    def Shader "Surface"
    {
        uniform token info:id = "UsdPreviewSurface"
        color3f inputs:diffuseColor = (0, 0, 0)
        int inputs:useSpecularWorkflow = 1
        color3f inputs:specularColor = (0, 0, 0)
        float inputs:roughness = 0.5
        float inputs:clearcoat = COAT
        float inputs:clearcoatRoughness = 0
        token outputs:surface
    }
}
"""


def test_preview_surface_clearcoat_reaches_the_render(tmp_path):
    """A black sphere with a smooth clearcoat c under a white sky: c * 0.04 at the centre (spec: IOR 1.5), read
    without a warning; clearcoat 0 leaves it black."""
    import warp_ibl

    centre = {}
    for coat in (1.0, 0.5, 0.0):
        path = tmp_path / f"coat{coat}.usda"
        path.write_text(COAT_STAGE.replace("COAT", str(coat)))
        scene = warp_ibl.load_scene(path)
        assert scene.warnings == []
        assert scene.materials[-1].coat == coat and scene.materials[-1].coat_roughness == 0.0
        img = warp_ibl.render(path, spp=4, width=33, height=33, seed=1)
        centre[coat] = img[15:18, 15:18].mean(axis=(0, 1))
        assert np.all(np.isfinite(img))
    np.testing.assert_allclose(centre[1.0], 0.04, rtol=0.01)
    np.testing.assert_allclose(centre[0.5], 0.02, rtol=0.01)
    np.testing.assert_allclose(centre[0.0], 0.0, atol=1e-6)


def test_only_scenes_with_a_coat_compile_it():
    """MaterialFeatures.coat (part of the kernel cache key) is set only by a material with clearcoat > 0."""
    from warp_ibl.materials.preview_surface import material_features
    from warp_ibl.scene.description import Material

    assert material_features([Material(), Material(coat=0.0, coat_roughness=0.5)], []).coat is False
    assert material_features([Material(), Material(coat=0.25)], []).coat is True
    plain, coated_funcs = B.bsdf_funcs(False), B.bsdf_funcs(True)
    assert plain == (B.bsdf_eval_pdf, B.bsdf_sample, B.bsdf_has_smooth_lobe)
    assert set(plain).isdisjoint(coated_funcs)


def _coat_quad_stage(path, png, coat_input, constant_roughness=None):
    """A black quad facing the camera under a white sky whose UsdPreviewSurface reads ``coat_input``
    (clearcoat or clearcoatRoughness) from ``png`` (raw); the other coat input is constant."""
    from material_scenes import textured_stage
    from pxr import Gf, Sdf, UsdGeom, UsdLux, UsdShade

    stage, tex, mesh = textured_stage(path, str(png), source="raw", quad_uvs=[(0, 0), (1, 0), (1, 1), (0, 1)])
    surf = UsdShade.Shader(stage.GetPrimAtPath("/Root/M/surface"))
    surf.GetInput("diffuseColor").GetAttr().Clear()
    surf.GetInput("diffuseColor").ClearSources()
    surf.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set((0, 0, 0))
    surf.CreateInput("useSpecularWorkflow", Sdf.ValueTypeNames.Int).Set(1)
    surf.CreateInput("specularColor", Sdf.ValueTypeNames.Color3f).Set((0, 0, 0))
    other = {"clearcoat": ("clearcoatRoughness", 0.0), "clearcoatRoughness": ("clearcoat", 1.0)}[coat_input]
    surf.CreateInput(other[0], Sdf.ValueTypeNames.Float).Set(other[1])
    texture = surf.CreateInput(coat_input, Sdf.ValueTypeNames.Float)
    if constant_roughness is None:
        texture.ConnectToSource(tex.ConnectableAPI(), "r")
    else:
        texture.Set(constant_roughness)
    cam = UsdGeom.Camera.Define(stage, "/Cam")
    cam.AddTranslateOp().Set(Gf.Vec3d(0, 0, 4))
    cam.CreateFocalLengthAttr(50.0)
    cam.CreateHorizontalApertureAttr(20.0)
    cam.CreateVerticalApertureAttr(20.0)
    UsdLux.DomeLight.Define(stage, "/Sky").CreateIntensityAttr(1.0)
    stage.Save()
    return path


def test_textured_clearcoat_and_roughness_are_read_per_texel(tmp_path):
    """A texture on clearcoat / clearcoatRoughness is looked up, not averaged: a black quad whose clearcoat map is
    0 on the left and 1 on the right shows 0 and the smooth coat's 0.04 (a mean would give 0.02 everywhere); with
    a roughness map 0 | 1 the right half renders as a constant roughness-1 coat does, the left as a mirror coat."""
    from material_scenes import write_image

    import warp_ibl

    halves = np.zeros((2, 8, 3), np.uint8)
    halves[:, 4:] = 255
    write_image(tmp_path / "halves.png", halves, "uint8")
    kwargs = dict(spp=16, width=24, height=24, seed=5)
    path = _coat_quad_stage(tmp_path / "coat.usda", tmp_path / "halves.png", "clearcoat")
    scene = warp_ibl.load_scene(path)
    assert scene.warnings == [], scene.warnings
    assert scene.materials[-1].coat_texture >= 0
    img = warp_ibl.render(path, **kwargs)[..., 0]
    left, right = img[8:16, 2:9], img[8:16, 15:22]  # x < -0.2 and x > 0.2 (the map blends at |x| < 0.125)
    np.testing.assert_allclose(left, 0.0, atol=1e-6)
    np.testing.assert_allclose(right, 0.04, rtol=0.02)
    path = _coat_quad_stage(tmp_path / "rough.usda", tmp_path / "halves.png", "clearcoatRoughness")
    scene = warp_ibl.load_scene(path)
    assert scene.warnings == [] and scene.materials[-1].coat_roughness_texture >= 0
    img = warp_ibl.render(path, **kwargs)[..., 0]
    rough = warp_ibl.render(_coat_quad_stage(tmp_path / "r1.usda", tmp_path / "halves.png", "clearcoatRoughness",
                                             constant_roughness=1.0), **kwargs)[..., 0]  # fmt: skip
    np.testing.assert_allclose(img[8:16, 2:9], 0.04, rtol=0.02)
    assert rough[8:16, 15:22].mean() < 0.035
    np.testing.assert_allclose(img[8:16, 15:22].mean(), rough[8:16, 15:22].mean(), rtol=0.05)
