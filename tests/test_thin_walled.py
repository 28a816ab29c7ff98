"""Thin-walled dielectric (MaterialX thin_walled / geometry_thin_walled): sampler vs pdf, energy, the slab's
series, reciprocity, and renders of a pane that must pass its environment unbent.

Independent truth: the geometric series of a slab's inter-reflections summed term by term in NumPy with the exact
Fresnel equations in Walter's g-form (test_bsdf.ref_fresnel), the chi-square harness, quadrature over the sphere,
and the straight line through the pane (the image behind it, scaled by the slab's transmittance).
"""

from __future__ import annotations

import numpy as np
import pytest
from test_bsdf import N_UP, chi2_rotated, direction, equator_frame, lobe_width, quadrature_dirs, ref_fresnel, rng

from warp_ibl.materials import bsdf as B
from warp_ibl.testing import bsdf_batch as BB
from warp_ibl.testing.chi2 import sidak_alpha

N_SAMPLES = 200_000
CHI2_CASES = [(a, t) for a in (0.05, 0.3, 0.8) for t in (20.0, 70.0, 86.0)]
ALPHA = sidak_alpha(0.01, len(CHI2_CASES))


def thin(alpha, ior=1.5):
    return B.make_surface_params(dielectric=True, thin_walled=True, alpha=alpha, ior=ior)


def slab_series(cos_theta, ior, terms=400):
    """(R, T) of a thin slab as the sum of its paths: reflect at once (F), or enter, bounce 2k times inside and
    leave through the far face (T) or back through the near one (R)."""
    f = ref_fresnel(np.asarray(cos_theta, np.float64), ior)
    inner = sum(f ** (2 * k) for k in range(terms))
    return f + (1 - f) ** 2 * f * inner, (1 - f) ** 2 * inner


def sample(s, wo, count, seed):
    r = BB.sample_batch(s, N_UP, wo, rng(seed).random((count, 3)))
    for k in ("wi", "weight", "pdf"):
        assert np.all(np.isfinite(r[k])), k
    return r


@pytest.mark.parametrize("ior", [1.33, 1.5, 2.4])
def test_smooth_slab_is_the_series_and_passes_straight_through(ior):
    """A smooth slab: the mirror direction with probability R (the series), wi = -wo otherwise, weight 1 (R + T = 1:
    a white furnace returns exactly 1), the same from either side of the surface."""
    s = thin(0.0, ior)
    for theta in (0.0, 40.0, 75.0, 88.0):
        for z_sign in (1.0, -1.0):
            wo = direction(theta, 30.0, z_sign)
            r = sample(s, wo, 20_000, int(theta) + 2)
            assert np.all(r["valid"]) and np.all(r["delta"])
            np.testing.assert_array_equal(r["weight"], 1.0)
            refl = r["wi"][:, 2] * z_sign > 0
            mirror = wo * [-1, -1, 1]
            np.testing.assert_allclose(r["wi"][refl], np.broadcast_to(mirror, r["wi"][refl].shape), atol=1e-6)
            np.testing.assert_allclose(r["wi"][~refl], np.broadcast_to(-wo, r["wi"][~refl].shape), atol=1e-6)
            R, T = slab_series(np.cos(np.radians(theta)), ior)
            assert abs(R + T - 1.0) < 1e-9
            np.testing.assert_allclose(r["pdf"][refl], R, rtol=1e-4)  # a delta sample's pdf is its lobe's probability
            np.testing.assert_allclose(r["pdf"][~refl], T, rtol=1e-4)
            sigma = np.sqrt(R * T / len(refl))
            assert abs(refl.mean() - R) < 5 * sigma + 1e-4, (theta, refl.mean(), R)
    # The summed inter-reflections, not one interface: at normal incidence through glass R = 2F/(1+F) = 0.0769.
    R0 = sample(thin(0.0), N_UP, 10, 1)
    np.testing.assert_allclose(R0["pdf"][R0["wi"][:, 2] > 0], 0.08 / 1.04, rtol=1e-4)


@pytest.mark.parametrize("alpha,theta", CHI2_CASES)
def test_rough_slab_sampler_matches_pdf(alpha, theta):
    """Rough slab: reflection above and mirrored transmission below follow bsdf_pdf (chi-square over the sphere),
    and each sample's weight and pdf are eval's."""
    s = thin(alpha)
    wo = direction(theta, 100.0)
    r = sample(s, wo, N_SAMPLES, 5)
    assert not np.any(r["delta"])
    ok_rows = r["valid"]
    f, pdf = BB.eval_pdf_batch(s, N_UP, wo, r["wi"][ok_rows])
    np.testing.assert_allclose(pdf, r["pdf"][ok_rows], rtol=2e-3, atol=1e-6)
    big = pdf > 1e-3
    np.testing.assert_allclose(f[big] / pdf[big, None], r["weight"][ok_rows][big], rtol=5e-3, atol=1e-5)
    if theta < 60.0:
        assert (r["wi"][ok_rows][:, 2] < 0).mean() > 0.8  # most of the light passes through
    res = chi2_rotated(r["wi"][ok_rows], lambda d: BB.pdf_batch(s, N_UP, wo, d).astype(np.float64), N_SAMPLES,
                       equator_frame(wo), lobe_width(alpha, wo[2]))  # fmt: skip
    assert res.passed(ALPHA), res.message
    assert abs(res.pdf_integral - res.sample_fraction) < 0.01, (res.pdf_integral, res.sample_fraction)


@pytest.mark.parametrize("alpha", [0.1, 0.5])
def test_rough_slab_energy_and_reciprocity(alpha):
    """R + T = 1 on every microfacet: sample by sample, the slab's weights are those of a white GGX mirror metal
    of the same roughness (only single-scattering GGX loses light); the sampler's albedo equals the quadrature of
    eval; and f(wo, wi) / |cos_i| = f(wi, wo) / |cos_o| for reflected and transmitted pairs."""
    s = thin(alpha)
    white_metal = B.make_surface_params(base_color=(1, 1, 1), metallic=1.0, alpha=alpha)
    for theta in (0.0, 45.0, 70.0):
        wo = direction(theta, 15.0)
        u = rng(int(theta) + 3).random((60_000, 3))
        r = BB.sample_batch(s, N_UP, wo, u)
        metal = BB.sample_batch(white_metal, N_UP, wo, u)
        np.testing.assert_array_equal(r["valid"], metal["valid"])
        np.testing.assert_allclose(r["weight"], metal["weight"], rtol=1e-5, atol=1e-6)
        w = r["weight"][:, 0].astype(np.float64)
        mc, err = w.mean(), w.std() / np.sqrt(len(w))
        assert mc <= 1.0 + 4 * err, (theta, mc)
        dirs, d_omega = quadrature_dirs(300, wo)
        quad = BB.eval_batch(s, N_UP, wo, dirs)[:, 0].astype(np.float64).sum() * d_omega
        assert abs(mc - quad) < 0.01 + 4 * err, (theta, mc, quad)
    a_dirs = np.array([direction(t, p, z) for t, p, z in [(30, 10, 1), (50, 200, 1), (10, 90, 1), (65, 300, 1)]])
    b_dirs = np.array([direction(t, p, z) for t, p, z in [(40, 170, -1), (20, 30, 1), (70, 260, -1), (5, 10, -1)]])
    for a, b in zip(a_dirs, b_dirs, strict=True):
        f_ab = BB.eval_batch(s, N_UP, a, b[None])[0, 0] / abs(b[2])
        f_ba = BB.eval_batch(s, N_UP, b, a[None])[0, 0] / abs(a[2])
        assert f_ab > 0
        np.testing.assert_allclose(f_ab, f_ba, rtol=1e-4)


def test_thin_walled_is_compiled_only_where_present():
    """The thin slab needs the thin_walled kernel variant (bsdf_funcs(..., True)); MaterialFeatures sets it only for
    a thin-walled material with transmission, and the plain variant keeps refracting."""
    from warp_ibl.materials.preview_surface import material_features
    from warp_ibl.scene.description import Material

    assert material_features([Material(), Material(thin_walled=True)], []).thin_walled is False  # opaque
    assert material_features([Material(transmission=1.0)], []).thin_walled is False
    assert material_features([Material(transmission=0.5, thin_walled=True)], []).thin_walled is True
    assert set(B.bsdf_funcs(False)).isdisjoint(B.bsdf_funcs(False, True)[:2])
    assert set(B.bsdf_funcs(True)).isdisjoint(B.bsdf_funcs(True, True)[:2])
    s = thin(0.0)
    wo = direction(20.0)
    plain = BB._bsdf_kernels(False, False)[0]
    assert plain is not BB._bsdf_kernels(False, True)[0]
    r = BB.sample_batch(B.make_surface_params(dielectric=True, alpha=0.0), N_UP, wo, rng(1).random((100, 3)))
    assert np.any(r["wi"][:, 2] < 0) and not np.any(np.all(np.isclose(r["wi"], -wo, atol=1e-4), axis=1))
    r = sample(s, wo, 100, 1)
    assert np.any(np.all(np.isclose(r["wi"], -wo, atol=1e-6), axis=1))


PANE_STAGE = """#usda 1.0
(
    upAxis = "Y"
)
def Camera "Cam"
{
    float focalLength = 20
    float horizontalAperture = 20
    float verticalAperture = 20
}
def DomeLight "Sky"
{
    DOME
}
def Mesh "Pane" (
    prepend apiSchemas = ["MaterialBindingAPI"]
)
{
    point3f[] points = [(-4, -4, -2), (4, -4, -2), (4, 4, -2), (-4, 4, -2)]
    int[] faceVertexCounts = [4]
    int[] faceVertexIndices = [0, 1, 2, 3]
    uniform token subdivisionScheme = "none"
    rel material:binding = </Pane_Mat>
}
def Material "Pane_Mat"
{
    token outputs:mtlx:surface.connect = </Pane_Mat/Surface.outputs:out>
    def Shader "Surface"
    {
        uniform token info:id = "ND_standard_surface_surfaceshader"
        float inputs:specular_IOR = 1.5
        float inputs:specular_roughness = 0
        float inputs:transmission = 1
        bool inputs:thin_walled = THIN
        token outputs:out
    }
}
"""


def _pane(tmp_path, name, thin_walled, dome, hide_pane=False):
    text = PANE_STAGE.replace("THIN", "1" if thin_walled else "0").replace("DOME", dome)
    if hide_pane:
        text = text.replace('def Mesh "Pane" (', 'def Mesh "Pane" (\n    active = false')
    path = tmp_path / f"{name}.usda"
    path.write_text(text)
    return path


def test_thin_pane_passes_a_constant_environment_exactly(tmp_path):
    """In front of a white sky a clear thin pane is invisible (R + T = 1, nothing bends away from the sky), where the
    same pane as ordinary glass is not (the camera sees R + T / eta^2 of the sky)."""
    import warp_ibl

    dome = "color3f inputs:color = (1, 1, 1)\n    float inputs:intensity = 1"
    for thin_walled in (True, False):
        path = _pane(tmp_path, f"white{thin_walled}", thin_walled, dome)
        scene = warp_ibl.load_scene(path)
        assert scene.warnings == [], scene.warnings
        assert bool(scene.materials[-1].thin_walled) is thin_walled
        img = warp_ibl.render(path, spp=4, width=16, height=16, seed=2)
        if thin_walled:
            np.testing.assert_allclose(img, 1.0, atol=1e-5)
        else:
            assert img.mean() < 0.6, img.mean()  # 1/1.5^2 of the light, plus a few % reflected


def test_thin_pane_shows_the_environment_unbent(tmp_path):
    """Behind a thin pane the sky is the same image, dimmed by the slab's T at each pixel's angle: stripes of a
    striped sky stay where they are (glass that refracted would move them). The sky behind the camera is black, so
    the pane's reflection adds nothing."""
    import OpenImageIO as oiio

    import warp_ibl

    h, w = 64, 128
    v = (np.arange(h) + 0.5) / h
    u = (np.arange(w) + 0.5) / w
    stripes = 0.2 + (np.floor(v * 8) % 2)[:, None] * np.ones((1, w))
    stripes = stripes * (np.abs(u - 0.5) > 0.25)[None, :]  # u in [0.25, 0.75] is the +Z half: black
    sky = np.repeat(stripes[:, :, None], 3, axis=2).astype(np.float32)
    exr = tmp_path / "stripes.exr"
    out = oiio.ImageOutput.create(str(exr))
    out.open(str(exr), oiio.ImageSpec(w, h, 3, "float"))
    out.write_image(sky)
    out.close()
    dome = f'asset inputs:texture:file = @{exr}@\n    token inputs:texture:format = "latlong"'
    size = 24
    kwargs = dict(spp=16, width=size, height=size, seed=3)
    bare = warp_ibl.render(_pane(tmp_path, "bare", True, dome, hide_pane=True), **kwargs)
    pane = warp_ibl.render(_pane(tmp_path, "thin", True, dome), **kwargs)
    glass = warp_ibl.render(_pane(tmp_path, "glass", False, dome), **kwargs)
    # Each pixel's ray direction (a 20 mm lens on a 20 mm aperture: tan of the half angle is 0.5).
    c = (np.arange(size) + 0.5) / size * 2 - 1
    x, y = np.meshgrid(0.5 * c, -0.5 * c)
    cos_theta = 1.0 / np.sqrt(1 + x * x + y * y)
    transmittance = slab_series(cos_theta, 1.5)[1]
    # Pixel jitter blurs stripe edges alike in both images: compare away from the edges.
    edges = np.zeros(bare.shape[:2], bool)
    edges[1:-1, :] = np.abs(bare[2:, :, 0] - bare[:-2, :, 0]) > 0.05
    flat = ~edges
    assert flat.sum() > size * size // 3
    # Each sample either passes (the sky behind, unbent) or reflects (black): per pixel the ratio is a fraction
    # k / spp near T, and over all pixels it is T within the binomial noise.
    ratio = pane[flat][:, 0] / bare[flat][:, 0]
    assert np.all((ratio > 0.7) & (ratio <= 1.0 + 1e-5)), ratio.min()
    t = transmittance[flat]
    sigma = np.sqrt(np.mean(t * (1 - t)) / (t.size * kwargs["spp"]))
    assert abs(ratio.mean() - t.mean()) < 5 * sigma, (ratio.mean(), t.mean(), sigma)
    glass_ratio = glass[flat][:, 0] / bare[flat][:, 0]
    assert np.mean(np.abs(glass_ratio - 1 / 1.5**2) > 0.3) > 0.1  # refraction moves the stripes
