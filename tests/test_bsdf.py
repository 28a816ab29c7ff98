"""BSDF and sampler tests: chi-square of every sampler against its pdf, reciprocity, energy, robustness.

Independent truth: NumPy re-implementations of GGX (D, Smith Lambda, the visible-normal pdf), of
Walter et al.'s rough dielectric and of the exact Fresnel equations (in Walter's g-form, not the
r_par/r_perp form the kernels use); quadrature over the sphere; binomial statistics.
"""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp
from scipy import stats

from warp_ibl.materials import bsdf as B
from warp_ibl.testing import bsdf_batch as BB
from warp_ibl.testing.chi2 import chi2_directions, sidak_alpha

wp.config.quiet = True

N_SAMPLES = 200_000
FAMILY_ALPHA = 0.01

# Every chi-square test in this file, for the Sidak correction.
COSINE_CASES = [0]
VNDF_ALPHAS = [0.05, 0.2, 0.6, 1.0]
VNDF_ANGLES = [0.0, 45.0, 85.0, 89.0]
METAL_CASES = [(a, t) for a in VNDF_ALPHAS for t in (30.0, 87.0)]
GLASS_CASES = [(a, side, t) for a in (0.1, 0.5) for side in (1, -1) for t in (20.0, 60.0, 85.0)]
OPAQUE_CASES = [(m, t) for m in (0.0, 0.5, 1.0) for t in (30.0, 80.0)] + [("specular", 45.0)]
NUM_CHI2 = len(COSINE_CASES) + len(VNDF_ALPHAS) * len(VNDF_ANGLES) + len(METAL_CASES) + len(GLASS_CASES)
NUM_CHI2 += len(OPAQUE_CASES)
ALPHA = sidak_alpha(FAMILY_ALPHA, NUM_CHI2)

N_UP = np.array([0.0, 0.0, 1.0])


def rng(seed):
    return np.random.default_rng(seed)


def direction(theta_deg, phi_deg=0.0, z_sign=1.0):
    t, p = np.radians(theta_deg), np.radians(phi_deg)
    return np.array([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), z_sign * np.cos(t)])


def unit(v):
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def random_sphere(count, seed):
    return unit(rng(seed).normal(size=(count, 3)))


# ---------------------------------------------------------------------------------------------
# NumPy references (local frame, n = +Z)
# ---------------------------------------------------------------------------------------------


def ref_ggx_d(hz, a):
    a2 = a * a
    t = hz * hz * (a2 - 1.0) + 1.0
    return np.where(hz > 0.0, a2 / (np.pi * t * t), 0.0)


def ref_lambda(z, a):
    z2 = np.clip(z * z, 1e-300, 1.0)
    tan2 = (1.0 - z2) / z2
    return 0.5 * (np.sqrt(1.0 + a * a * tan2) - 1.0)


def ref_vndf_pdf(wo, h, a):
    g1 = 1.0 / (1.0 + ref_lambda(wo[2], a))
    return g1 * np.maximum(h @ wo, 0.0) * ref_ggx_d(h[:, 2], a) / wo[2]


def ref_fresnel(c, eta):
    """Exact dielectric Fresnel, Walter et al. 2007 eq. 22 (g-form)."""
    c = np.abs(c)
    g2 = eta * eta - 1.0 + c * c
    g = np.sqrt(np.maximum(g2, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        a = (g - c) / (g + c)
        b = (c * (g + c) - 1.0) / (c * (g - c) + 1.0)
        f = 0.5 * a * a * (1.0 + b * b)
    return np.where(g2 <= 0.0, 1.0, f)


def ref_metal_pdf(wo, wi, a):
    """Reflection pdf of VNDF sampling: D_wo(h) / (4 wo.h)."""
    h = unit(wo[None, :] + wi)
    p = ref_vndf_pdf(wo, h, a) / (4.0 * np.maximum(h @ wo, 1e-300))
    return np.where(wi[:, 2] > 0.0, p, 0.0)


def ref_dielectric_f(wo, wi, a, ior):
    """Walter et al. 2007 rough dielectric f(wo, wi) (no cosine), radiance transport, height-correlated G2."""
    out = np.zeros(len(wi))
    n_o = np.where(wo[:, 2] > 0.0, 1.0, ior)
    n_i = np.where(wi[:, 2] > 0.0, 1.0, ior)
    refl = np.sign(wo[:, 2]) == np.sign(wi[:, 2])
    h = np.where(refl[:, None], wo + wi, -(n_o[:, None] * wo + n_i[:, None] * wi))
    h = unit(h) * np.sign(unit(h)[:, 2:3])
    ho = np.sum(wo * h, axis=1)
    hi = np.sum(wi * h, axis=1)
    g2 = 1.0 / (1.0 + ref_lambda(wo[:, 2], a) + ref_lambda(wi[:, 2], a))
    # Facets must face each direction from its own side (chi+ terms).
    ok = (ho * wo[:, 2] > 0.0) & (hi * wi[:, 2] > 0.0)
    d = ref_ggx_d(h[:, 2], a)
    n_across = np.where(wo[:, 2] > 0.0, ior, 1.0)
    F = ref_fresnel(ho, n_across / n_o)  # F(wo.h), eta = n_beyond / n_wo_side; symmetric in wo, wi
    co, ci = np.abs(wo[:, 2]), np.abs(wi[:, 2])
    fr = F * d * g2 / (4.0 * co * ci)
    ft = np.abs(hi * ho) / (ci * co) * n_o**2 * (1.0 - F) * g2 * d / (n_i * hi + n_o * ho) ** 2
    out = np.where(refl, fr, ft)
    return np.where(ok, out, 0.0)


def equator_frame(wo):
    """Rotation (rows) taking n = +Z to +X and the plane of (n, wo) onto the equator.

    Reflected and refracted lobes lie near the plane of incidence: there the (phi, cos theta) cells
    are small in both angles, while near the poles one cell spans a wide cone.
    """
    p = np.cross(N_UP, wo)
    p = np.array([0.0, 1.0, 0.0]) if np.linalg.norm(p) < 1e-9 else unit(p)
    e2 = np.cross(p, N_UP)
    return np.stack([N_UP, e2, p])


def chi2_rotated(samples, pdf, n_requested, frame, width):
    """chi2_directions in the frame whose rows are ``frame`` (e.g. equator_frame(wo)).

    ``width`` is the lobe's thinnest angular extent (radians): the (phi, cos) cells and the midpoint
    rule inside them follow it, so that expected counts of narrow lobes are integrated accurately.
    """
    r = frame
    res = 40 if width >= 0.03 else 100
    sub = int(np.clip(np.ceil(6.0 / (width * res)), 16, 20))
    return chi2_directions(samples @ r.T, lambda d: pdf(d @ r), n_requested, res_phi=res, res_cos=res, sub=sub)


def lobe_width(alpha, cos_o=1.0):
    """A scattered lobe's thin extent: ~alpha, compressed by cos_o towards grazing."""
    return max(alpha * max(abs(cos_o), 0.05), 1e-4)


def check_chi2(res, integral_tol=0.01):
    assert res.passed(ALPHA), res.message
    # The pdf integrates to the fraction of samples the sampler did not reject.
    assert abs(res.pdf_integral - res.sample_fraction) < integral_tol, (res.pdf_integral, res.sample_fraction)
    assert res.pdf_integral <= 1.0 + integral_tol


# ---------------------------------------------------------------------------------------------
# Raw samplers
# ---------------------------------------------------------------------------------------------


def test_cosine_hemisphere_chi2():
    u = rng(1).random((N_SAMPLES, 2))
    d, pdf = BB.sample_primitive_batch(BB.SAMPLER_COSINE, u)
    assert np.all(np.isfinite(d)) and np.all(d[:, 2] >= 0.0)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-5)
    np.testing.assert_allclose(pdf, np.maximum(d[:, 2], 0) / np.pi, rtol=1e-5, atol=1e-7)
    res = chi2_directions(d, lambda w: np.maximum(w[:, 2], 0.0) / np.pi, N_SAMPLES)
    check_chi2(res)


@pytest.mark.parametrize("alpha", VNDF_ALPHAS)
@pytest.mark.parametrize("theta", VNDF_ANGLES)
def test_ggx_vndf_chi2(alpha, theta):
    wo = direction(theta, 30.0)
    u = rng(2).random((N_SAMPLES, 2))
    h, pdf = BB.sample_primitive_batch(BB.SAMPLER_VNDF, u, wo=tuple(wo), alpha=alpha)
    assert np.all(np.isfinite(h)) and np.all(np.isfinite(pdf))
    # The kernel's pdf equals the NumPy reference where the samples landed (and at random h) ...
    ref = ref_vndf_pdf(wo, h.astype(np.float64), alpha)
    np.testing.assert_allclose(pdf, ref, rtol=2e-3, atol=1e-6 * ref.max())
    hr = random_sphere(20000, 4)
    ref = ref_vndf_pdf(wo, hr, alpha)
    np.testing.assert_allclose(BB.vndf_pdf_batch(wo, hr, alpha), ref, rtol=2e-3, atol=1e-6 * ref.max())
    # ... and the samples follow it (kernel pdf on the dense quadrature grid: fast).
    frame = equator_frame(wo)
    res = chi2_rotated(h, lambda w: BB.vndf_pdf_batch(wo, w, alpha), N_SAMPLES, frame, lobe_width(alpha))
    check_chi2(res)


# ---------------------------------------------------------------------------------------------
# Full BSDF samplers vs pdfs
# ---------------------------------------------------------------------------------------------


def sample_valid(s, n, wo, count=N_SAMPLES, seed=3):
    r = BB.sample_batch(s, n, wo, rng(seed).random((count, 3)))
    for k in ("wi", "weight", "pdf"):
        assert np.all(np.isfinite(r[k])), k
    return r


def warp_pdf(s, n, wo):
    return lambda d: BB.pdf_batch(s, n, wo, d).astype(np.float64)


@pytest.mark.parametrize("alpha,theta", METAL_CASES)
def test_metal_chi2_against_reference(alpha, theta):
    s = B.make_surface_params(base_color=(1, 1, 1), metallic=1.0, alpha=alpha)
    wo = direction(theta, -60.0)
    r = sample_valid(s, N_UP, wo)
    wi = r["wi"][r["valid"]]
    # The sampler's pdf and bsdf_pdf are the reference one, at the samples and at random directions ...
    np.testing.assert_allclose(
        r["pdf"][r["valid"]], ref_metal_pdf(wo, wi.astype(np.float64), alpha), rtol=5e-3, atol=1e-6
    )
    wr = random_sphere(20000, 8)
    ref = ref_metal_pdf(wo, wr, alpha)
    np.testing.assert_allclose(BB.pdf_batch(s, N_UP, wo, wr), ref, rtol=5e-3, atol=1e-6 * ref.max())
    # ... and the samples follow it.
    width = lobe_width(alpha, wo[2])
    res = chi2_rotated(wi, warp_pdf(s, N_UP, wo), N_SAMPLES, equator_frame(wo), width)
    check_chi2(res)


@pytest.mark.parametrize("alpha,side,theta", GLASS_CASES)
def test_rough_dielectric_chi2(alpha, side, theta):
    """Reflection + refraction from outside (side 1) and inside (side -1; 60 and 85 deg are beyond TIR)."""
    s = B.make_surface_params(dielectric=True, alpha=alpha, ior=1.5)
    wo = direction(theta, 10.0, z_sign=side)
    r = sample_valid(s, N_UP, wo)
    v = r["valid"]
    assert not np.any(r["delta"])
    res = chi2_rotated(r["wi"][v], warp_pdf(s, N_UP, wo), N_SAMPLES, equator_frame(wo), lobe_width(alpha, wo[2]))
    check_chi2(res)
    if side == 1:
        assert np.any(r["wi"][v][:, 2] < 0) and np.any(r["wi"][v][:, 2] > 0)


@pytest.mark.parametrize("metallic,theta", OPAQUE_CASES)
def test_opaque_mixture_chi2(metallic, theta):
    if metallic == "specular":
        s = B.make_surface_params(
            base_color=(0.6, 0.3, 0.1), alpha=0.3, specular_color=(0.3, 0.5, 0.2), use_specular_workflow=True
        )
    else:
        s = B.make_surface_params(base_color=(0.9, 0.6, 0.3), metallic=metallic, alpha=0.3)
    wo = direction(theta, 100.0)
    r = sample_valid(s, N_UP, wo)
    v = r["valid"]
    assert np.all(r["wi"][v][:, 2] > 0.0)
    res = chi2_rotated(r["wi"][v], warp_pdf(s, N_UP, wo), N_SAMPLES, equator_frame(wo), lobe_width(0.3, wo[2]))
    check_chi2(res)


# ---------------------------------------------------------------------------------------------
# Values against references
# ---------------------------------------------------------------------------------------------


def test_metal_eval_matches_reference():
    a = 0.35
    f0 = np.array([0.9, 0.6, 0.3])
    s = B.make_surface_params(base_color=tuple(f0), metallic=1.0, alpha=a)
    wo = direction(50.0, 20.0)
    wi = random_sphere(4000, 5)
    wi = wi[wi[:, 2] > 1e-3]
    f, pdf = BB.eval_pdf_batch(s, N_UP, wo, wi)
    h = unit(wo + wi)
    oh = h @ wo
    F = f0 + (1 - f0) * (1 - oh[:, None]) ** 5
    g2 = 1.0 / (1.0 + ref_lambda(wo[2], a) + ref_lambda(wi[:, 2], a))
    ref = F * (ref_ggx_d(h[:, 2], a) * g2 / (4 * wo[2]))[:, None]  # f * cos_i
    np.testing.assert_allclose(f, ref, rtol=2e-3, atol=1e-6)
    np.testing.assert_allclose(pdf, ref_metal_pdf(wo, wi, a), rtol=2e-3, atol=1e-6)
    # Below the surface an opaque BSDF is black.
    f_below, pdf_below = BB.eval_pdf_batch(s, N_UP, wo, wi * [1, 1, -1])
    assert np.all(f_below == 0) and np.all(pdf_below == 0)


@pytest.mark.parametrize("side", [1, -1])
def test_rough_dielectric_eval_matches_walter(side):
    a, ior = 0.3, 1.5
    s = B.make_surface_params(dielectric=True, alpha=a, ior=ior)
    wo = direction(40.0, 20.0, z_sign=side)
    wi = random_sphere(6000, 6)
    wi = wi[np.abs(wi[:, 2]) > 1e-2]
    f, _ = BB.eval_pdf_batch(s, N_UP, wo, wi)
    ref = ref_dielectric_f(np.broadcast_to(wo, wi.shape), wi, a, ior) * np.abs(wi[:, 2])
    np.testing.assert_allclose(f[:, 0], ref, rtol=3e-3, atol=1e-5 * ref.max())
    assert np.all(f[:, 0] == f[:, 1]) and np.all(f[:, 1] == f[:, 2])  # clear glass: no tint


def test_fresnel_matches_reference():
    s = B.make_surface_params(dielectric=True, alpha=0.0, ior=1.5)
    # Smooth glass: the delta reflection probability is F(cos_o). Read it back from the sampler.
    for side in (1, -1):
        for theta in (0.0, 30.0, 41.0, 42.0, 70.0, 89.9):
            wo = direction(theta, 0.0, z_sign=side)
            r = BB.sample_batch(s, N_UP, wo, [[0.0, 0.5, 0.5]])
            eta = 1.5 if side == 1 else 1.0 / 1.5
            assert r["pdf"][0] == pytest.approx(ref_fresnel(np.cos(np.radians(theta)), eta), abs=2e-5)


# ---------------------------------------------------------------------------------------------
# Smooth (delta) lobes
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("side,theta", [(1, 10.0), (1, 75.0), (-1, 30.0), (-1, 41.0)])
def test_smooth_dielectric_fresnel_frequency_and_snell(side, theta):
    ior = 1.5
    s = B.make_surface_params(dielectric=True, alpha=0.0, ior=ior)
    wo = direction(theta, 35.0, z_sign=side)
    count = 100_000
    r = sample_valid(s, N_UP, wo, count=count, seed=7)
    assert np.all(r["valid"]) and np.all(r["delta"])
    wi = r["wi"].astype(np.float64)
    refl = wi[:, 2] * side > 0
    eta = ior if side == 1 else 1.0 / ior
    F = float(ref_fresnel(np.cos(np.radians(theta)), eta))
    # Binomial test: reflection frequency equals Fresnel.
    p = stats.binomtest(int(refl.sum()), count, F).pvalue
    assert p > 1e-3, (refl.mean(), F)
    # Reflection: the mirror direction, weight 1.
    np.testing.assert_allclose(wi[refl], np.broadcast_to(wo * [-1, -1, 1], wi[refl].shape), atol=1e-5)
    np.testing.assert_allclose(r["weight"][refl], 1.0, atol=1e-6)
    # Refraction: Snell's law, opposite azimuth, radiance scaled by 1/eta^2.
    t = wi[~refl]
    n_o, n_t = (1.0, ior) if side == 1 else (ior, 1.0)
    sin_o = np.hypot(wo[0], wo[1])
    np.testing.assert_allclose(n_t * np.hypot(t[:, 0], t[:, 1]), n_o * sin_o, atol=1e-5)
    assert np.all(t[:, 2] * side < 0)
    np.testing.assert_allclose(
        t[:, :2] / np.linalg.norm(t[:, :2], axis=1, keepdims=True), [-wo[:2] / sin_o] * len(t), atol=1e-5
    )
    np.testing.assert_allclose(r["weight"][~refl], (n_o / n_t) ** 2, rtol=1e-5)
    # Delta lobes are invisible to eval/pdf.
    f, pdf = BB.eval_pdf_batch(s, N_UP, wo, wi)
    assert np.all(f == 0) and np.all(pdf == 0)


def test_total_internal_reflection_smooth():
    s = B.make_surface_params(dielectric=True, alpha=0.0, ior=1.5)
    wo = direction(45.0, 0.0, z_sign=-1)  # inside, beyond the 41.8 deg critical angle
    r = sample_valid(s, N_UP, wo, count=1000)
    assert np.all(r["valid"]) and np.all(r["wi"][:, 2] < 0) and np.allclose(r["weight"], 1.0)


def test_mirror_metal_and_smooth_coat():
    f0 = (0.95, 0.64, 0.54)
    s = B.make_surface_params(base_color=f0, metallic=1.0, alpha=0.0)
    wo = direction(60.0, 0.0)
    r = sample_valid(s, N_UP, wo, count=1000)
    assert np.all(r["valid"]) and np.all(r["delta"])
    np.testing.assert_allclose(r["wi"], np.broadcast_to(wo * [-1, -1, 1], (1000, 3)), atol=1e-6)
    f0 = np.array(f0)
    np.testing.assert_allclose(r["weight"][0], f0 + (1 - f0) * 0.5**5, rtol=1e-5)
    assert _has_smooth(s) == 0
    # Smooth coat over diffuse: a delta + smooth mixture; eval/pdf see the diffuse part only.
    s2 = B.make_surface_params(base_color=(0.5, 0.5, 0.5), metallic=0.0, alpha=0.0)
    r2 = sample_valid(s2, N_UP, wo, count=20000)
    assert r2["delta"].any() and (~r2["delta"]).any() and _has_smooth(s2) == 1
    nd = ~r2["delta"]
    f, pdf = BB.eval_pdf_batch(s2, N_UP, wo, r2["wi"][nd])
    np.testing.assert_allclose(f / pdf[:, None], r2["weight"][nd], rtol=1e-4)
    np.testing.assert_allclose(pdf, r2["pdf"][nd], rtol=1e-5)
    assert _has_smooth(B.make_surface_params(dielectric=True, alpha=0.0)) == 0
    assert _has_smooth(B.make_surface_params(dielectric=True, alpha=0.01)) == 1


@wp.kernel(enable_backward=False)
def _has_smooth_kernel(s: B.SurfaceParams, out: wp.array(dtype=int)):
    out[0] = B.bsdf_has_smooth_lobe(s)


def _has_smooth(s):
    out = wp.zeros(1, dtype=int)
    wp.launch(_has_smooth_kernel, dim=1, inputs=[s, out])
    return int(out.numpy()[0])


# ---------------------------------------------------------------------------------------------
# Reciprocity, energy, pdf normalisation, sample consistency
# ---------------------------------------------------------------------------------------------

MATERIALS = {
    "diffuse": dict(base_color=(0.8, 0.7, 0.6), metallic=0.0, alpha=0.5),
    "plastic": dict(base_color=(0.8, 0.2, 0.1), metallic=0.0, alpha=0.05),
    "half_metal": dict(base_color=(0.9, 0.8, 0.5), metallic=0.5, alpha=0.2),
    "gold": dict(base_color=(1.0, 0.78, 0.34), metallic=1.0, alpha=0.1),
    "rough_metal": dict(base_color=(0.9, 0.9, 0.9), metallic=1.0, alpha=1.0),
    "specular_wf": dict(
        base_color=(0.5, 0.5, 0.5), alpha=0.4, specular_color=(0.9, 0.5, 0.1), use_specular_workflow=True
    ),
    "rough_glass": dict(dielectric=True, alpha=0.3, ior=1.5),
    "frosted_glass": dict(dielectric=True, alpha=0.8, ior=1.33),
}

WHITE = {
    "white_diffuse": dict(base_color=(1, 1, 1), metallic=0.0, alpha=0.6),
    "white_plastic": dict(base_color=(1, 1, 1), metallic=0.0, alpha=0.2, ior=2.0),
    "white_metal": dict(base_color=(1, 1, 1), metallic=1.0, alpha=0.2),
    "white_rough_metal": dict(base_color=(1, 1, 1), metallic=1.0, alpha=1.0),
    "white_half": dict(base_color=(1, 1, 1), metallic=0.5, alpha=0.5),
    "white_specwf": dict(base_color=(1, 1, 1), alpha=0.3, specular_color=(1, 1, 1), use_specular_workflow=True),
    "glass": dict(dielectric=True, alpha=0.2, ior=1.5),
    "frosted_glass": dict(dielectric=True, alpha=0.7, ior=1.5),
}


def _ior_of_side(params, d):
    ior = params.get("ior", 1.5)
    return np.where(d[:, 2] > 0.0, 1.0, ior)


@pytest.mark.parametrize("name", sorted(MATERIALS))
def test_reciprocity(name):
    params = MATERIALS[name]
    s = B.make_surface_params(**params)
    wo = random_sphere(5000, 11)
    wi = random_sphere(5000, 12)
    if not params.get("dielectric"):
        wi[:, 2] = np.abs(wi[:, 2]) * np.sign(wo[:, 2])  # same side: a pair the BRDF can connect
    keep = (np.abs(wo[:, 2]) > 0.05) & (np.abs(wi[:, 2]) > 0.05)
    wo, wi = wo[keep], wi[keep]
    f_oi, _ = BB.eval_pdf_batch(s, N_UP, wo, wi)
    f_io, _ = BB.eval_pdf_batch(s, N_UP, wi, wo)
    a = f_oi / np.abs(wi[:, 2:3])  # strip the cosine
    b = f_io / np.abs(wo[:, 2:3])
    if params.get("dielectric"):
        # Radiance transport: f(wo, wi) / n_wo^2 = f(wi, wo) / n_wi^2.
        a = a / _ior_of_side(params, wo)[:, None] ** 2
        b = b / _ior_of_side(params, wi)[:, None] ** 2
        assert (wo[:, 2] * wi[:, 2] < 0).sum() > 1000 and np.count_nonzero(a) > 1000
    assert np.count_nonzero(a) > 0.5 * len(a)
    np.testing.assert_allclose(a, b, rtol=2e-3, atol=1e-6 * max(a.max(), 1e-30))


def quadrature_dirs(res, wo=N_UP):
    """Midpoint grid on the sphere, uniform in (phi, cos theta) of wo's equator_frame: equal solid angles."""
    phi = (np.arange(2 * res) + 0.5) / (2 * res) * 2 * np.pi
    c = (np.arange(res) + 0.5) / res * 2 - 1
    pp, cc = np.meshgrid(phi, c, indexing="ij")
    ss = np.sqrt(1 - cc * cc)
    d = np.stack([ss * np.cos(pp), ss * np.sin(pp), cc], axis=-1).reshape(-1, 3)
    return d @ equator_frame(wo), 4 * np.pi / len(d)


ENERGY_ANGLES = [0.0, 45.0, 75.0, 88.0, 89.9]


@pytest.mark.parametrize("name", sorted(WHITE))
def test_energy_conservation(name):
    """Albedo <= 1 at every angle, by Monte Carlo with the sampler and by quadrature with eval.

    For glass the albedo counts transmitted energy (f without the radiance 1/eta^2 factor), from both sides.
    """
    params = WHITE[name]
    s = B.make_surface_params(**params)
    sides = (1, -1) if params.get("dielectric") else (1,)
    for side in sides:
        for theta in ENERGY_ANGLES:
            wo = direction(theta, 15.0, z_sign=side)
            dirs, d_omega = quadrature_dirs(300, wo)
            r = sample_valid(s, N_UP, wo, count=60_000, seed=int(theta * 10) + side + 1)
            w = r["weight"][:, 0].astype(np.float64) * r["valid"]
            f, pdf = BB.eval_pdf_batch(s, N_UP, wo, dirs)
            f = f[:, 0].astype(np.float64)
            if params.get("dielectric"):
                eta2 = (_ior_of_side(params, dirs) / _ior_of_side(params, wo[None])) ** 2
                f = f * eta2
                wi = r["wi"].astype(np.float64)
                w = w * (_ior_of_side(params, wi) / _ior_of_side(params, wo[None])) ** 2
            mc = w.mean()
            mc_err = w.std() / np.sqrt(len(w))
            quad = f.sum() * d_omega
            assert mc <= 1.0 + 0.005 + 4 * mc_err, (theta, side, mc)
            assert quad <= 1.005, (theta, side, quad)
            # The sampler and eval agree on the albedo (rough lobes: quadrature resolves them).
            if theta < 89.0:
                assert abs(mc - quad) < 0.01 + 4 * mc_err, (theta, side, mc, quad)
            # The pdf integrates to the fraction of samples the sampler kept.
            assert abs(pdf.sum() * d_omega - r["valid"].mean()) < 0.01, (theta, side)
            assert pdf.sum() * d_omega <= 1.01


@pytest.mark.parametrize("alpha", [0.2, 1.0])
def test_white_metal_albedo_matches_reference(alpha):
    """The albedo of a white (F = 1) GGX conductor equals the NumPy quadrature of D G2 / (4 cos_o).

    Single-scattering GGX loses energy at high roughness (about half at alpha = 1): a lower bound
    from the reference, not from 1, is what the sampler must reach.
    """
    s = B.make_surface_params(base_color=(1, 1, 1), metallic=1.0, alpha=alpha)
    for theta in (10.0, 70.0):
        wo = direction(theta, 40.0)
        dirs, d_omega = quadrature_dirs(400, wo)
        up = dirs[dirs[:, 2] > 0]
        h = unit(wo + up)
        g2 = 1.0 / (1.0 + ref_lambda(wo[2], alpha) + ref_lambda(up[:, 2], alpha))
        ref = (ref_ggx_d(h[:, 2], alpha) * g2 / (4 * wo[2])).sum() * d_omega
        r = sample_valid(s, N_UP, wo, count=100_000)
        w = r["weight"][:, 0].astype(np.float64)
        assert abs(w.mean() - ref) < 0.005 + 4 * w.std() / np.sqrt(len(w)), (theta, w.mean(), ref)
    # A white coated diffuse keeps almost everything at normal incidence.
    s = B.make_surface_params(**WHITE["white_diffuse"])
    assert sample_valid(s, N_UP, direction(0.0), count=50_000)["weight"][:, 0].mean() > 0.95


def test_no_coat_is_exactly_lambertian():
    """Specular workflow with a black specularColor: F90 = 0, no coat, f = base / pi (white furnace = 1)."""
    s = B.make_surface_params(base_color=(1, 1, 1), alpha=0.3, specular_color=(0, 0, 0), use_specular_workflow=True)
    wi = random_sphere(3000, 61)
    wi[:, 2] = np.abs(wi[:, 2])
    for theta in (0.0, 60.0, 89.0):
        wo = direction(theta, 70.0)
        f, _ = BB.eval_pdf_batch(s, N_UP, wo, wi)
        np.testing.assert_allclose(f[:, 0], wi[:, 2] / np.pi, rtol=1e-5, atol=1e-7)
        r = sample_valid(s, N_UP, wo, count=20_000)
        np.testing.assert_allclose(r["weight"][r["valid"]], 1.0, rtol=1e-4)


@pytest.mark.parametrize("name", sorted(MATERIALS))
def test_sample_weight_matches_eval_over_pdf(name):
    s = B.make_surface_params(**MATERIALS[name])
    n = random_sphere(20000, 21)
    wo = random_sphere(20000, 22)
    r = sample_valid(s, n, wo, count=20000, seed=23)
    v = r["valid"] & ~r["delta"]
    assert v.mean() > 0.5
    f, pdf = BB.eval_pdf_batch(s, n[v], wo[v], r["wi"][v])
    np.testing.assert_allclose(pdf, r["pdf"][v], rtol=2e-3, atol=1e-6)
    ok = pdf > 1e-3
    np.testing.assert_allclose(f[ok] / pdf[ok, None], r["weight"][v][ok], rtol=5e-3, atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(r["wi"][v], axis=1), 1.0, atol=1e-5)


# ---------------------------------------------------------------------------------------------
# Robustness: no NaN/Inf anywhere
# ---------------------------------------------------------------------------------------------

HARD_PARAMS = [
    *MATERIALS.values(),
    dict(base_color=(0, 0, 0), metallic=0.0, alpha=0.0),
    dict(base_color=(1, 1, 1), metallic=1.0, alpha=0.001),
    dict(base_color=(1, 1, 1), metallic=0.3, alpha=0.000999),
    dict(dielectric=True, alpha=0.001, ior=1.5),
    dict(dielectric=True, alpha=0.0, ior=1.0),
    dict(dielectric=True, alpha=0.5, ior=1.0),
    dict(dielectric=True, alpha=1.0, ior=3.0),
    dict(base_color=(2, -1, 0.5), metallic=1.5, alpha=0.3, ior=0.5),
]


def hard_directions():
    eps = [0.0, 1e-7, 1e-4, 1e-2]
    out = [direction(0.0), direction(0.0, 0.0, -1)]
    for e in eps:
        for sgn in (1, -1):
            out.append(unit([1.0, 0.0, sgn * e]))
            out.append(unit([0.3, -0.7, sgn * e]))
    out += list(random_sphere(12, 31))
    return np.array(out)


@pytest.mark.parametrize("k", range(len(HARD_PARAMS)))
def test_no_nan_at_grazing_and_degenerate(k):
    s = B.make_surface_params(**HARD_PARAMS[k])
    d = hard_directions()
    normals = [N_UP, -N_UP, np.array([1.0, 0.0, 0.0]), unit([0.0, 0.0, -1.0 + 1e-7]) * -1, unit([1e-8, 0, -1])]
    for n in normals:
        wo = np.repeat(d, len(d), axis=0)
        wi = np.tile(d, (len(d), 1))
        f, pdf = BB.eval_pdf_batch(s, n, wo, wi)
        assert np.all(np.isfinite(f)) and np.all(np.isfinite(pdf))
        assert np.all(f >= 0) and np.all(pdf >= 0)
        u = rng(41).random((len(wo), 3))
        u[:10] = 0.0
        u[10:20] = 1.0 - 1e-7
        r = BB.sample_batch(s, n, wo, u)
        for key in ("wi", "weight", "pdf"):
            assert np.all(np.isfinite(r[key])), key
        assert np.all(r["weight"] >= 0) and np.all(r["pdf"] >= 0)
        v = r["valid"]
        np.testing.assert_allclose(np.linalg.norm(r["wi"][v], axis=1), 1.0, atol=1e-4)
    # n exactly perpendicular to wo: nothing to reflect.
    r = BB.sample_batch(s, (1.0, 0.0, 0.0), (0.0, 0.0, 1.0), rng(42).random((16, 3)))
    assert not r["valid"].any()
    f, pdf = BB.eval_pdf_batch(s, (1.0, 0.0, 0.0), (0.0, 0.0, 1.0), random_sphere(16, 43))
    assert np.all(f == 0) and np.all(pdf == 0)


def test_frame_is_orthonormal_everywhere():
    """make_frame through the public sampler: any normal, incl. the -Z singularity of naive frames."""
    s = B.make_surface_params(base_color=(1, 1, 1), metallic=1.0, alpha=0.0)  # mirror: wi = reflect(wo, n)
    n = np.concatenate([random_sphere(2000, 51), [[0, 0, -1], [0, 0, 1], [1, 0, 0], [0, 1e-9, -1]]])
    n = unit(n)
    wo = unit(n + random_sphere(len(n), 52) * 0.5)
    r = sample_valid(s, n, wo, count=len(n))
    mirror = 2 * np.sum(wo * n, axis=1, keepdims=True) * n - wo
    v = r["valid"]
    np.testing.assert_allclose(r["wi"][v], mirror[v], atol=2e-5)


def test_kernels_compile_for_cuda(tmp_path):
    """The same kernels must build for CUDA: NVRTC (shipped with warp) compiles them to PTX without a GPU.

    bsdf.py and sampling.py hold functions only; the batch kernels compile every one the tests call."""
    for module in (BB,):
        try:
            out = wp.compile_aot_module(module, arch=90, module_dir=tmp_path, use_ptx=True)
        except RuntimeError as e:
            if "nvrtc" in str(e).lower() or "not supported" in str(e).lower():
                pytest.skip(f"no CUDA compiler in this warp build: {e}")
            raise
        assert out and all(p.stat().st_size > 0 for p in out)
