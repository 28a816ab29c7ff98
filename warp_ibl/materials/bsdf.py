"""BSDFs for a UsdPreviewSurface-style material: opaque metal/dielectric-coated diffuse, and glass.

Conventions (the integrator codes against these):
- All vectors are world-space unit vectors. ``wo`` points from the surface towards the previous
  path vertex (where the light goes), ``wi`` towards the light.
- ``n`` is the shading normal in the geometry's outward orientation, not face-forwarded. The glass
  BSDF reads the side of ``wo`` (sign of dot(wo, n)) to know whether the ray is inside; the opaque
  BSDF flips ``n`` to wo's side itself and reflects only.
- Returned ``f`` values already include |cos(n, wi)|. A sample's ``weight`` is f |cos| / pdf.
- Radiance transport (camera paths): refraction scales f by 1 / eta^2, with eta = n_wi_side / n_wo_side,
  so f(wo, wi) / n_wo^2 = f(wi, wo) / n_wi^2 (generalised reciprocity, Veach 1997, 5.2).
- Delta lobes (alpha < ALPHA_DELTA: mirror metal, smooth coat, smooth glass) are never returned by
  ``bsdf_eval``/``bsdf_pdf``; only ``bsdf_sample`` produces them, marked ``delta = 1``. For a delta
  sample ``pdf`` holds the discrete probability of choosing that lobe (not a density: do not use it
  for MIS). For smooth samples ``pdf`` is the solid-angle density of the whole mixture, the same
  number ``bsdf_pdf`` returns.

The opaque model (UsdPreviewSurface): f = metallic * f_conductor + (1 - metallic) * (f_coat + f_diffuse).
Conductor: GGX with Schlick F0 = base colour. Coat: GGX with Schlick F0 = ((ior-1)/(ior+1))^2, or the
specular colour in the specular workflow (where metallic is ignored). Diffuse: the Ashikhmin-Shirley
coupled diffuse, base * (1 - F0) * 28/(23 pi) * (1 - (1 - cos_o/2)^5) (1 - (1 - cos_i/2)^5), blended
to Lambert as the coat's F90 = saturate(50 max F0) goes to 0: symmetric in (wo, wi), and with the
Schlick coat its albedo never pushes the total past 1. ``bsdf_eval_pdf`` gives f and pdf in one pass.

Clear coat (UsdPreviewSurface clearcoat / clearcoatRoughness), only in kernels built with ``bsdf_funcs(True)``:
a white GGX lobe with IOR 1.5 (F0 = 0.04, Schlick, F90 = 1) over the opaque model, weight c = clearcoat:
f = c F_c(cos_o) D G2 / (4 cos_o cos_i) + (1 - c F_c(cos_o)) f_base, F_c(x) = 0.04 + 0.96 (1 - x)^5.
The coat's Fresnel is taken at the viewing angle (not at the half vector), so with G2 <= G1 the coat reflects
at most c F_c(cos_o) and the total albedo is at most c F_c + (1 - c F_c) * 1 <= 1. The usual one-bounce
approximation, not a layered simulation: no inter-reflection between coat and base, no refraction of the
base's lobes through the coat, no absorption. Glass ignores the coat.
"""

import functools

import warp as wp

from .sampling import (
    INV_PI,
    cosine_hemisphere_pdf,
    fresnel_dielectric,
    fresnel_schlick,
    ggx_d,
    ggx_g1,
    ggx_g2,
    ggx_g2_over_cos,
    ggx_lambda_root,
    luminance,
    make_frame,
    reflect_about,
    reflect_local,
    refract_about,
    safe_normalize,
    sample_cosine_hemisphere,
    sample_ggx_vndf,
    to_local,
    to_world,
)

# GGX alpha below which a lobe is a perfect (delta) mirror or refraction. D peaks at 1/(pi alpha^2):
# at 1e-3 that is 3e5, still well inside float32, and visually indistinguishable from a mirror.
ALPHA_DELTA = wp.constant(1.0e-3)
# Keep the two opaque lobes' selection probabilities inside [P_MIN, 1 - P_MIN] whenever both exist, so
# a lobe whose expected weight estimate is ~0 at this wo (but not elsewhere) is still sampled.
P_MIN = wp.constant(0.05)
# 28 / (23 pi): normalises the Ashikhmin-Shirley diffuse so its albedo is base * (1 - F0) at most.
AS_DIFFUSE_NORM = wp.constant(28.0 / (23.0 * 3.14159265358979323846))


@wp.struct
class SurfaceParams:
    """Material parameters at one surface point (after textures)."""

    base_color: wp.vec3  # diffuse albedo, or conductor F0 when metallic
    metallic: float
    alpha: float  # GGX alpha = roughness^2; < ALPHA_DELTA means a delta lobe
    ior: float  # interior index of refraction (exterior is 1)
    specular_color: wp.vec3  # coat F0 in the specular workflow
    use_specular_workflow: int
    dielectric: int  # 1: glass (clear: reflection and transmission untinted)
    emission: wp.vec3
    coat: float  # clear-coat weight in [0, 1] (read only by the bsdf_funcs(True) variants)
    coat_alpha: float  # the coat's GGX alpha; < ALPHA_DELTA: a smooth (delta) coat
    thin_walled: int  # 1: the glass lobe is a thin slab (read only by the thin_walled.py variants)


@wp.struct
class BsdfSample:
    wi: wp.vec3
    weight: wp.vec3  # f |cos| / pdf
    pdf: float  # solid-angle pdf of the mixture, or the discrete lobe probability when delta
    delta: int
    valid: int
    # The 1/eta^2 refraction put into ``weight`` (1 unless refracted): Russian roulette divides it back out,
    # so paths inside glass are not cut for a radiance scale they lose again on the way out (pbrt-v4 etaScale).
    eta_scale: float


@wp.func
def invalid_sample() -> BsdfSample:
    r = BsdfSample()
    r.eta_scale = 1.0
    r.wi = wp.vec3(0.0, 0.0, 1.0)
    r.weight = wp.vec3(0.0)
    r.pdf = 0.0
    r.delta = 0
    r.valid = 0
    return r


@wp.func
def smooth_sample(wi: wp.vec3, f: wp.vec3, pdf: float) -> BsdfSample:
    """The sample of a non-delta lobe from its (f |cos|, pdf); invalid where pdf = 0."""
    r = invalid_sample()
    if pdf <= 0.0:
        return r
    r.wi = wi
    r.weight = f / pdf
    r.pdf = pdf
    r.valid = 1
    return r


@wp.func
def is_delta(s: SurfaceParams) -> int:
    if s.alpha < ALPHA_DELTA:
        return 1
    return 0


# ---------------------------------------------------------------------------------------------
# Opaque: conductor + dielectric-coated diffuse (local frame, wo.z > 0)
# ---------------------------------------------------------------------------------------------


@wp.func
def effective_metallic(s: SurfaceParams) -> float:
    """The specular workflow ignores metallic (UsdPreviewSurface spec)."""
    if s.use_specular_workflow != 0:
        return 0.0
    return wp.clamp(s.metallic, 0.0, 1.0)


@wp.func
def coat_f0(s: SurfaceParams) -> wp.vec3:
    """Normal-incidence reflectance of the dielectric coat."""
    if s.use_specular_workflow != 0:
        return wp.vec3(
            wp.clamp(s.specular_color[0], 0.0, 1.0),
            wp.clamp(s.specular_color[1], 0.0, 1.0),
            wp.clamp(s.specular_color[2], 0.0, 1.0),
        )
    r = (s.ior - 1.0) / wp.max(s.ior + 1.0, 1.0e-6)
    return wp.vec3(r * r)


@wp.func
def coat_f90(f0: wp.vec3) -> float:
    """Grazing reflectance of the coat: saturate(50 max(F0)) (Filament's convention), so a black
    specularColor means no coat at all (F = 0 at every angle) and F0 >= 0.02 gives the usual F90 = 1."""
    return wp.clamp(50.0 * wp.max(f0[0], wp.max(f0[1], f0[2])), 0.0, 1.0)


@wp.func
def clamp01(c: wp.vec3) -> wp.vec3:
    return wp.vec3(wp.clamp(c[0], 0.0, 1.0), wp.clamp(c[1], 0.0, 1.0), wp.clamp(c[2], 0.0, 1.0))


@wp.func
def as_diffuse_factor(cos_theta: float) -> float:
    """1 - (1 - cos/2)^5: the Ashikhmin-Shirley diffuse's angular factor."""
    m = 1.0 - 0.5 * wp.clamp(cos_theta, 0.0, 1.0)
    m2 = m * m
    return 1.0 - m2 * m2 * m


@wp.func
def opaque_diffuse_albedo(s: SurfaceParams) -> wp.vec3:
    """Diffuse colour after metallic and the coat: (1 - metallic) base (1 - F0)."""
    return (1.0 - effective_metallic(s)) * wp.cw_mul(clamp01(s.base_color), wp.vec3(1.0) - coat_f0(s))


@wp.func
def opaque_specular_reflectance(s: SurfaceParams, cos_theta: float) -> wp.vec3:
    """Fresnel of the specular lobes at one angle: metallic F_conductor + (1 - metallic) F_coat."""
    m = effective_metallic(s)
    f0 = coat_f0(s)
    f90 = coat_f90(f0)
    # Schlick with a general F90: F0 + (F90 - F0) (1 - cos)^5; fresnel_schlick(0) is the (1 - cos)^5 weight.
    coat = f0 + (wp.vec3(f90) - f0) * fresnel_schlick(wp.vec3(0.0), cos_theta)[0]
    return m * fresnel_schlick(clamp01(s.base_color), cos_theta) + (1.0 - m) * coat


@wp.func
def opaque_spec_probability(s: SurfaceParams, cos_o: float) -> float:
    """Probability of sampling the GGX (or mirror) lobe rather than the diffuse one; depends on wo only."""
    return terms_spec_probability(opaque_terms(s), cos_o)


@wp.struct
class OpaqueTerms:
    """What the opaque model's lobes read from the material, computed once per eval or sample (opaque_terms)."""

    base: wp.vec3  # clamped base colour (the conductor's F0)
    metallic: float
    f0: wp.vec3  # the coat's F0
    f90: float  # the coat's F90
    diffuse: wp.vec3  # opaque_diffuse_albedo
    diffuse_lum: float


@wp.func
def opaque_terms(s: SurfaceParams) -> OpaqueTerms:
    t = OpaqueTerms()
    t.base = clamp01(s.base_color)
    t.metallic = effective_metallic(s)
    t.f0 = coat_f0(s)
    t.f90 = coat_f90(t.f0)
    t.diffuse = (1.0 - t.metallic) * wp.cw_mul(t.base, wp.vec3(1.0) - t.f0)
    t.diffuse_lum = luminance(t.diffuse)
    return t


@wp.func
def terms_specular_reflectance(t: OpaqueTerms, cos_theta: float) -> wp.vec3:
    """opaque_specular_reflectance from the terms."""
    coat = t.f0 + (wp.vec3(t.f90) - t.f0) * fresnel_schlick(wp.vec3(0.0), cos_theta)[0]
    return t.metallic * fresnel_schlick(t.base, cos_theta) + (1.0 - t.metallic) * coat


@wp.func
def terms_spec_probability(t: OpaqueTerms, cos_o: float) -> float:
    """opaque_spec_probability from the terms."""
    w_diff = t.diffuse_lum
    if w_diff <= 0.0:
        return 1.0
    if t.metallic <= 0.0 and wp.max(t.f0[0], wp.max(t.f0[1], t.f0[2])) <= 0.0:
        return 0.0  # no conductor and no coat (F0 = F90 = 0): the specular lobes are identically zero
    w_diff = w_diff * (t.f90 * as_diffuse_factor(cos_o) + (1.0 - t.f90))
    w_spec = luminance(terms_specular_reflectance(t, cos_o))
    p = w_spec / wp.max(w_spec + w_diff, 1.0e-12)
    return wp.clamp(p, P_MIN, 1.0 - P_MIN)


@wp.func
def terms_eval_pdf_local(s: SurfaceParams, t: OpaqueTerms, p_spec: float, wo: wp.vec3, wi: wp.vec3):
    """opaque_eval_pdf_local given the terms and the lobe probability at wo."""
    if wo[2] <= 0.0 or wi[2] <= 0.0:
        return wp.vec3(0.0), 0.0
    # Coupled diffuse: Ashikhmin-Shirley's shape under a full coat, blending to Lambert as the coat
    # vanishes (F90 -> 0), so a material without a coat is exactly Lambertian (white furnace).
    shaped = AS_DIFFUSE_NORM * as_diffuse_factor(wo[2]) * as_diffuse_factor(wi[2])
    f = t.diffuse * ((t.f90 * shaped + (1.0 - t.f90) * INV_PI) * wi[2])
    pdf = (1.0 - p_spec) * cosine_hemisphere_pdf(wi[2])
    if is_delta(s) == 0:
        a = s.alpha
        h = wp.normalize(wo + wi)  # never zero: both directions are above the surface
        d = ggx_d(h, a)
        root_o = ggx_lambda_root(wo, a)
        # F D G2 / (4 cos_o cos_i) * cos_i
        f = f + terms_specular_reflectance(t, wp.dot(wo, h)) * (0.25 * d * ggx_g2_over_cos(wo, wi, a) * wi[2])
        # VNDF reflection pdf D / (2 (cos_o + root_o)), see ggx_reflect_pdf
        pdf = pdf + p_spec * d / wp.max(2.0 * (wo[2] + root_o), 1.0e-30)
    return f, pdf


@wp.func
def opaque_eval_pdf_local(s: SurfaceParams, wo: wp.vec3, wi: wp.vec3):
    """(f |cos_i|, pdf) of the non-delta lobes, sharing the half vector; 0 unless both are above the surface."""
    if wo[2] <= 0.0 or wi[2] <= 0.0:
        return wp.vec3(0.0), 0.0
    t = opaque_terms(s)
    return terms_eval_pdf_local(s, t, terms_spec_probability(t, wo[2]), wo, wi)


@wp.func
def opaque_sample_local(s: SurfaceParams, wo: wp.vec3, u: wp.vec3) -> BsdfSample:
    return terms_sample_local(s, opaque_terms(s), wo, u)


@wp.func
def terms_sample_local(s: SurfaceParams, t: OpaqueTerms, wo: wp.vec3, u: wp.vec3) -> BsdfSample:
    """opaque_sample_local given the terms."""
    r = invalid_sample()
    p_spec = terms_spec_probability(t, wo[2])
    u2 = wp.vec2(u[1], u[2])
    wi = wp.vec3(0.0)
    if u[0] < p_spec:
        if is_delta(s) == 1:
            r.wi = reflect_local(wo)
            r.weight = terms_specular_reflectance(t, wo[2]) / p_spec
            r.pdf = p_spec
            r.delta = 1
            r.valid = 1
            return r
        h = sample_ggx_vndf(wo, s.alpha, u2)
        wi = reflect_about(wo, h)
    else:
        wi = sample_cosine_hemisphere(u2)
    if wi[2] <= 0.0:
        return r
    f, pdf = terms_eval_pdf_local(s, t, p_spec, wo, wi)
    return smooth_sample(wi, f, pdf)


# ---------------------------------------------------------------------------------------------
# Dielectric (glass): local frame with wo.z > 0; eta = n(wi's side if refracted) / n(wo's side)
# ---------------------------------------------------------------------------------------------


@wp.func
def dielectric_eval_pdf_local(s: SurfaceParams, wo: wp.vec3, wi: wp.vec3, eta: float):
    """(f |cos_i|, pdf) of rough glass (Walter et al. 2007, height-correlated G2); 0 for smooth glass."""
    if is_delta(s) == 1 or wo[2] <= 0.0:
        return wp.vec3(0.0), 0.0
    a = s.alpha
    if wi[2] > 0.0:
        h = wp.normalize(wo + wi)
        F = fresnel_dielectric(wp.dot(wo, h), eta)
        d = ggx_d(h, a)
        root_o = ggx_lambda_root(wo, a)
        f = F * 0.25 * d * ggx_g2_over_cos(wo, wi, a) * wi[2]
        return wp.vec3(f), F * d / wp.max(2.0 * (wo[2] + root_o), 1.0e-30)
    if wi[2] < 0.0:
        # Generalised half vector; |wo + eta wi| = eta (wi.h + wo.h / eta) is the Jacobian's denominator.
        ht = wo + eta * wi
        l2 = wp.dot(ht, ht)
        if l2 < 1.0e-12:
            return wp.vec3(0.0), 0.0
        h = ht / wp.sqrt(l2)
        if h[2] < 0.0:
            h = -h
        voh = wp.dot(wo, h)
        vih = wp.dot(wi, h)
        if voh <= 0.0 or vih >= 0.0:
            return wp.vec3(0.0), 0.0  # facet seen from the wrong side by one of the directions
        F = fresnel_dielectric(voh, eta)
        d = ggx_d(h, a)
        root_o = ggx_lambda_root(wo, a)
        ci = -wi[2]
        # f = (1-F) D G2 |wi.h| |wo.h| / (cos_o cos_i (wi.h + wo.h/eta)^2) / eta^2; times cos_i. The eta^2 cancel.
        f = (1.0 - F) * d * ggx_g2_over_cos(wo, wi, a) * (-vih) * voh * ci / l2
        # pdf = (1-F) VNDF(h) d(omega_h)/d(omega_i), VNDF = 2 voh D / (cos_o + root_o),
        # d(omega_h)/d(omega_i) = |wi.h| / (wi.h + wo.h/eta)^2 = eta^2 |wi.h| / |wo + eta wi|^2
        vndf = 2.0 * voh * d / wp.max(wo[2] + root_o, 1.0e-30)
        return wp.vec3(f), (1.0 - F) * vndf * (-vih) * eta * eta / l2
    return wp.vec3(0.0), 0.0


@wp.func
def dielectric_sample_local(s: SurfaceParams, wo: wp.vec3, u: wp.vec3, eta: float) -> BsdfSample:
    r = invalid_sample()
    if wo[2] <= 0.0:
        return r
    if is_delta(s) == 1:
        F = fresnel_dielectric(wo[2], eta)
        r.delta = 1
        r.valid = 1
        if u[0] < F:
            r.wi = reflect_local(wo)
            r.weight = wp.vec3(1.0)
            r.pdf = F
        else:
            wt = refract_about(wo, wp.vec3(0.0, 0.0, 1.0), eta)
            if wt[2] >= 0.0:
                return invalid_sample()  # unreachable: F = 1 under total internal reflection
            r.wi = safe_normalize(wt, wp.vec3(0.0, 0.0, -1.0))
            r.weight = wp.vec3(1.0 / (eta * eta))  # radiance is compressed into the denser side
            r.eta_scale = 1.0 / (eta * eta)
            r.pdf = 1.0 - F
        return r
    a = s.alpha
    h = sample_ggx_vndf(wo, a, wp.vec2(u[1], u[2]))
    voh = wp.dot(wo, h)
    if voh <= 0.0:
        return r
    F = fresnel_dielectric(voh, eta)
    wi = wp.vec3(0.0)
    scale = 1.0
    if u[0] < F:
        wi = reflect_about(wo, h)
        if wi[2] <= 0.0:
            return r
    else:
        wt = refract_about(wo, h, eta)
        if wt[2] >= 0.0:
            return r  # below-horizon refraction through a steep facet (or TIR, where F = 1)
        wi = safe_normalize(wt, wp.vec3(0.0, 0.0, -1.0))
        scale = 1.0 / (eta * eta)
    f, pdf = dielectric_eval_pdf_local(s, wo, wi, eta)
    if pdf <= 0.0:
        return r
    # f |cos| / pdf = G2(wo, wi) / G1(wo) (times 1/eta^2 when refracted): no cancellation error.
    g = ggx_g2(wo, wi, a) / wp.max(ggx_g1(wo, a), 1.0e-30)
    r.wi = wi
    r.weight = wp.vec3(g * scale)
    r.eta_scale = scale
    r.pdf = pdf
    r.valid = 1
    return r


# ---------------------------------------------------------------------------------------------
# Public API (world space)
# ---------------------------------------------------------------------------------------------


@wp.func
def dielectric_eta(s: SurfaceParams, cos_o: float) -> float:
    """n(other side) / n(wo's side): ior outside, 1/ior inside. ior is kept away from 1 (no interface)."""
    ior = wp.max(s.ior, 1.0001)
    if cos_o > 0.0:
        return ior
    return 1.0 / ior


@wp.func
def side_normal(n: wp.vec3, cos_o: float) -> wp.vec3:
    if cos_o < 0.0:
        return -n
    return n


@wp.func
def terms_lambertian(t: OpaqueTerms) -> int:
    """is_lambertian of an opaque surface from its terms."""
    if t.metallic == 0.0 and t.f90 == 0.0:
        return 1
    return 0


@wp.func
def is_lambertian(s: SurfaceParams) -> int:
    """1 for a pure Lambertian surface: opaque, not metallic, no coat (black specularColor)."""
    if s.dielectric == 0 and effective_metallic(s) == 0.0 and coat_f90(coat_f0(s)) == 0.0:
        return 1
    return 0


@wp.func
def bsdf_eval_pdf(s: SurfaceParams, n: wp.vec3, wo: wp.vec3, wi: wp.vec3):
    """(bsdf_eval, bsdf_pdf) in one pass: one frame, one half vector. Use it for NEE + MIS."""
    cos_o = wp.dot(wo, n)
    if cos_o == 0.0:
        return wp.vec3(0.0), 0.0
    if s.dielectric != 0:
        frame = make_frame(side_normal(n, cos_o))
        return dielectric_eval_pdf_local(s, to_local(frame, wo), to_local(frame, wi), dielectric_eta(s, cos_o))
    t = opaque_terms(s)  # once: is_lambertian's test and the opaque model read the same terms
    if terms_lambertian(t) != 0:
        # Fast path, the same values as the opaque model gives without a coat: f = base / pi.
        cos_i = wp.dot(wi, side_normal(n, cos_o))
        if cos_i <= 0.0:
            return wp.vec3(0.0), 0.0
        return t.base * (cos_i * INV_PI), cos_i * INV_PI
    frame = make_frame(side_normal(n, cos_o))
    wo_l = to_local(frame, wo)
    wi_l = to_local(frame, wi)
    if wo_l[2] <= 0.0 or wi_l[2] <= 0.0:
        return wp.vec3(0.0), 0.0
    return terms_eval_pdf_local(s, t, terms_spec_probability(t, wo_l[2]), wo_l, wi_l)


@wp.func
def bsdf_eval(s: SurfaceParams, n: wp.vec3, wo: wp.vec3, wi: wp.vec3) -> wp.vec3:
    """f(wo, wi) |cos(n, wi)| of the non-delta lobes."""
    f, pdf = bsdf_eval_pdf(s, n, wo, wi)
    return f


@wp.func
def bsdf_pdf(s: SurfaceParams, n: wp.vec3, wo: wp.vec3, wi: wp.vec3) -> float:
    """Solid-angle density with which bsdf_sample produces wi (non-delta lobes only)."""
    f, pdf = bsdf_eval_pdf(s, n, wo, wi)
    return pdf


@wp.func
def bsdf_sample(s: SurfaceParams, n: wp.vec3, wo: wp.vec3, u: wp.vec3) -> BsdfSample:
    """Sample wi given wo; u is uniform in [0, 1)^3 (u.x picks the lobe, u.yz the direction)."""
    cos_o = wp.dot(wo, n)
    if cos_o == 0.0:
        return invalid_sample()
    frame = make_frame(side_normal(n, cos_o))
    wo_l = to_local(frame, wo)
    r = invalid_sample()
    if s.dielectric != 0:
        r = dielectric_sample_local(s, wo_l, u, dielectric_eta(s, cos_o))
    else:
        t = opaque_terms(s)
        if terms_lambertian(t) != 0:
            # Fast path: cosine sampling, weight f cos / pdf = base colour (u.x, the lobe choice, is unused).
            wi_l = sample_cosine_hemisphere(wp.vec2(u[1], u[2]))
            if wi_l[2] > 0.0:
                r.wi = wi_l
                r.weight = t.base
                r.pdf = wi_l[2] * INV_PI
                r.delta = 0
                r.valid = 1
        else:
            r = terms_sample_local(s, t, wo_l, u)
    if r.valid != 0:
        r.wi = safe_normalize(to_world(frame, r.wi), side_normal(n, cos_o))
    return r


@wp.func
def bsdf_has_smooth_lobe(s: SurfaceParams) -> int:
    """1 when some lobe is non-delta (light sampling with NEE can help), 0 for pure mirrors/smooth glass."""
    if is_delta(s) == 0:
        return 1
    if s.dielectric != 0:
        return 0
    if luminance(opaque_diffuse_albedo(s)) > 0.0:
        return 1
    return 0


# ---------------------------------------------------------------------------------------------
# Clear coat over the opaque model (local frame, wo.z > 0); see the module docstring
# ---------------------------------------------------------------------------------------------

# Normal-incidence reflectance of the coat: ((1.5 - 1) / (1.5 + 1))^2 (UsdPreviewSurface: clearcoat has IOR 1.5).
COAT_F0 = wp.constant(0.04)


@wp.func
def coat_reflectance(s: SurfaceParams, cos_o: float) -> float:
    """c F_c(cos_o): the most the coat reflects at this wo, and what the layers under it lose."""
    return wp.clamp(s.coat, 0.0, 1.0) * fresnel_schlick(wp.vec3(COAT_F0), cos_o)[0]


@wp.func
def opaque_albedo_estimate(s: SurfaceParams, cos_o: float) -> float:
    """Luminance of the opaque model's specular reflectance plus its (angle-shaped) diffuse albedo at wo."""
    t = coat_f90(coat_f0(s))
    w_diff = luminance(opaque_diffuse_albedo(s)) * (t * as_diffuse_factor(cos_o) + (1.0 - t))
    return luminance(opaque_specular_reflectance(s, cos_o)) + w_diff


@wp.func
def coat_probability(s: SurfaceParams, cos_o: float) -> float:
    """Probability of sampling the coat lobe: its weight c F_c against the attenuated base's; depends on wo only."""
    cf = coat_reflectance(s, cos_o)
    w_base = (1.0 - cf) * opaque_albedo_estimate(s, cos_o)
    if w_base <= 0.0:
        return 1.0
    return wp.clamp(cf / wp.max(cf + w_base, 1.0e-12), P_MIN, 1.0 - P_MIN)


@wp.func
def coated_eval_pdf_local(s: SurfaceParams, wo: wp.vec3, wi: wp.vec3):
    """(f |cos_i|, pdf) of the coated opaque model's non-delta lobes: coat lobe + attenuated base."""
    if wo[2] <= 0.0 or wi[2] <= 0.0:
        return wp.vec3(0.0), 0.0
    cf = coat_reflectance(s, wo[2])
    p_coat = coat_probability(s, wo[2])
    f_base, pdf_base = opaque_eval_pdf_local(s, wo, wi)
    f = (1.0 - cf) * f_base
    pdf = (1.0 - p_coat) * pdf_base
    if s.coat_alpha >= ALPHA_DELTA:
        a = s.coat_alpha
        h = wp.normalize(wo + wi)
        d = ggx_d(h, a)
        f = f + wp.vec3(cf * 0.25 * d * ggx_g2_over_cos(wo, wi, a) * wi[2])
        pdf = pdf + p_coat * d / wp.max(2.0 * (wo[2] + ggx_lambda_root(wo, a)), 1.0e-30)
    return f, pdf


@wp.func
def coated_sample_local(s: SurfaceParams, wo: wp.vec3, u: wp.vec3) -> BsdfSample:
    """u.x < p_coat: the coat lobe; else u.x, rescaled to [0, 1), picks the base's own lobe."""
    r = invalid_sample()
    cf = coat_reflectance(s, wo[2])
    p_coat = coat_probability(s, wo[2])
    wi = wp.vec3(0.0)
    if u[0] < p_coat:
        if s.coat_alpha < ALPHA_DELTA:
            r.wi = reflect_local(wo)
            r.weight = wp.vec3(cf / p_coat)
            r.pdf = p_coat
            r.delta = 1
            r.valid = 1
            return r
        wi = reflect_about(wo, sample_ggx_vndf(wo, s.coat_alpha, wp.vec2(u[1], u[2])))
    else:
        u_base = wp.min((u[0] - p_coat) / (1.0 - p_coat), 0.99999994)
        b = opaque_sample_local(s, wo, wp.vec3(u_base, u[1], u[2]))
        if b.valid == 0:
            return b
        if b.delta != 0:
            b.weight = b.weight * ((1.0 - cf) / (1.0 - p_coat))
            b.pdf = b.pdf * (1.0 - p_coat)
            return b
        wi = b.wi
    if wi[2] <= 0.0:
        return r
    f, pdf = coated_eval_pdf_local(s, wo, wi)
    return smooth_sample(wi, f, pdf)


@wp.func
def has_coat(s: SurfaceParams) -> int:
    """1 where the coat applies: an opaque surface with clearcoat > 0."""
    if s.coat > 0.0 and s.dielectric == 0:
        return 1
    return 0


@functools.cache
def lobe_override(applies, eval_pdf_local, sample_local, inner_eval_pdf, inner_sample):
    """(bsdf_eval_pdf, bsdf_sample) that run the local-frame model (eval_pdf_local, sample_local: wo.z > 0) where
    ``applies(s) != 0`` and the inner world-space functions elsewhere (the clear coat, the thin-walled slab)."""

    @wp.func
    def override_eval_pdf(s: SurfaceParams, n: wp.vec3, wo: wp.vec3, wi: wp.vec3):
        cos_o = wp.dot(wo, n)
        if applies(s) == 0 or cos_o == 0.0:
            f, pdf = inner_eval_pdf(s, n, wo, wi)
            return f, pdf
        frame = make_frame(side_normal(n, cos_o))
        return eval_pdf_local(s, to_local(frame, wo), to_local(frame, wi))

    @wp.func
    def override_sample(s: SurfaceParams, n: wp.vec3, wo: wp.vec3, u: wp.vec3) -> BsdfSample:
        cos_o = wp.dot(wo, n)
        if applies(s) == 0 or cos_o == 0.0:
            return inner_sample(s, n, wo, u)
        frame = make_frame(side_normal(n, cos_o))
        r = sample_local(s, to_local(frame, wo), u)
        if r.valid != 0:
            r.wi = safe_normalize(to_world(frame, r.wi), side_normal(n, cos_o))
        return r

    return override_eval_pdf, override_sample


# bsdf_eval_pdf and bsdf_sample with the clear coat.
coated_bsdf_eval_pdf, coated_bsdf_sample = lobe_override(
    has_coat, coated_eval_pdf_local, coated_sample_local, bsdf_eval_pdf, bsdf_sample
)


@wp.func
def coated_bsdf_has_smooth_lobe(s: SurfaceParams) -> int:
    """bsdf_has_smooth_lobe with the clear coat (a rough coat is a smooth lobe)."""
    if has_coat(s) != 0 and s.coat_alpha >= ALPHA_DELTA:
        return 1
    return bsdf_has_smooth_lobe(s)


def bsdf_funcs(coat: bool, thin_walled: bool = False):
    """(bsdf_eval_pdf, bsdf_sample, bsdf_has_smooth_lobe) for a kernel: the clear-coat variants when ``coat``,
    else the plain ones (a scene without a coat compiles no coat code); wrapped by the thin-walled slab
    (thin_walled.py) when ``thin_walled``."""
    funcs = (bsdf_eval_pdf, bsdf_sample, bsdf_has_smooth_lobe)
    if coat:
        funcs = (coated_bsdf_eval_pdf, coated_bsdf_sample, coated_bsdf_has_smooth_lobe)
    if thin_walled:
        from .thin_walled import thin_walled_funcs  # imports this module

        funcs = thin_walled_funcs(*funcs)
    return funcs


# ---------------------------------------------------------------------------------------------
# Host-side constructor (tests, tools); the batch launchers are in warp_ibl.testing.bsdf_batch
# ---------------------------------------------------------------------------------------------


def make_surface_params(
    base_color=(0.8, 0.8, 0.8),
    metallic: float = 0.0,
    alpha: float = 0.25,
    ior: float = 1.5,
    specular_color=(0.0, 0.0, 0.0),
    use_specular_workflow: bool = False,
    dielectric: bool = False,
    emission=(0.0, 0.0, 0.0),
    coat: float = 0.0,
    coat_alpha: float = 0.0,
    thin_walled: bool = False,
) -> SurfaceParams:
    """A SurfaceParams from Python numbers (alpha and coat_alpha are GGX alphas, not roughness)."""
    s = SurfaceParams()
    s.base_color = wp.vec3(*base_color)
    s.metallic = float(metallic)
    s.alpha = float(alpha)
    s.ior = float(ior)
    s.specular_color = wp.vec3(*specular_color)
    s.use_specular_workflow = int(bool(use_specular_workflow))
    s.dielectric = int(bool(dielectric))
    s.emission = wp.vec3(*emission)
    s.coat = float(coat)
    s.coat_alpha = float(coat_alpha)
    s.thin_walled = int(bool(thin_walled))
    return s


__all__ = [
    "ALPHA_DELTA",
    "BsdfSample",
    "SurfaceParams",
    "bsdf_eval",
    "bsdf_eval_pdf",
    "bsdf_funcs",
    "bsdf_has_smooth_lobe",
    "bsdf_pdf",
    "bsdf_sample",
    "make_surface_params",
    "INV_PI",
]
