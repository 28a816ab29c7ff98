"""Thin-walled dielectric (MaterialX standard_surface ``thin_walled``, open_pbr ``geometry_thin_walled``).

The surface is an infinitely thin slab of the material's IOR with air on both sides: light that enters leaves
again at once on the far side, so transmission does not bend and nothing is ever "inside". Summing the slab's
inter-reflections (reflect at the first face with F; or pass it, bounce 2k times inside and leave on either side)
gives, with F the interface's Fresnel reflectance at that angle (the geometric series of pbrt-v4's thin
dielectric, written here in closed form):

    R = F + (1 - F)^2 F / (1 - F^2) = 2F / (1 + F),    T = (1 - F)^2 / (1 - F^2) = (1 - F) / (1 + F),

so R + T = 1 exactly (a clear slab absorbs nothing).

Smooth (alpha < ALPHA_DELTA): two delta lobes, the mirror direction with probability R and ``wi = -wo`` with
probability T, each of weight 1. Rough: the reflection lobe is GGX (VNDF sampled) with R taken at the microfacet
(wo . h); the transmission lobe is that reflection lobe mirrored through the surface plane (a thin slab's two faces
share their microfacet's orientation, so the light leaves parallel to the reflected ray's mirror image) with T(wo . h).
f and pdf of a transmitted wi are those of the reflected direction (wi.x, wi.y, -wi.z) with R replaced by T: the
pair stays reciprocal and f |cos| / pdf = G2 / G1 <= 1 for both lobes. This is an approximation of a rough slab
(exact at alpha -> 0); both sides of the surface see the same slab, so the shading normal's side does not matter.

Only kernels of scenes with a thin-walled transmissive material compile it (``thin_walled_funcs``).
"""

import functools

import warp as wp

from .bsdf import BsdfSample, SurfaceParams, invalid_sample, is_delta, lobe_override, smooth_sample
from .sampling import (
    fresnel_dielectric,
    ggx_d,
    ggx_g1,
    ggx_g2,
    ggx_g2_over_cos,
    ggx_lambda_root,
    reflect_about,
    reflect_local,
    sample_ggx_vndf,
)

# An IOR of exactly 1 is no interface: keep the Fresnel term defined (the same floor glass uses).
THIN_IOR_MIN = wp.constant(1.0001)


@wp.func
def slab_reflectance(cos_theta: float, ior: float) -> float:
    """R = 2F / (1 + F): the reflectance of a thin slab with its inter-reflections summed (T = 1 - R)."""
    f = fresnel_dielectric(cos_theta, wp.max(ior, THIN_IOR_MIN))
    return 2.0 * f / (1.0 + f)


@wp.func
def mirror_z(w: wp.vec3) -> wp.vec3:
    """w mirrored through the surface plane (local frame)."""
    return wp.vec3(w[0], w[1], -w[2])


@wp.func
def thin_eval_pdf_local(s: SurfaceParams, wo: wp.vec3, wi: wp.vec3):
    """(f |cos_i|, pdf) of the rough thin slab (wo.z > 0); 0 for a smooth one (delta lobes only)."""
    if is_delta(s) == 1 or wo[2] <= 0.0 or wi[2] == 0.0:
        return wp.vec3(0.0), 0.0
    wr = wi
    if wi[2] < 0.0:
        wr = mirror_z(wi)
    a = s.alpha
    h = wp.normalize(wo + wr)
    r = slab_reflectance(wp.dot(wo, h), s.ior)
    lobe = r
    if wi[2] < 0.0:
        lobe = 1.0 - r
    d = ggx_d(h, a)
    f = lobe * 0.25 * d * ggx_g2_over_cos(wo, wr, a) * wr[2]
    return wp.vec3(f), lobe * d / wp.max(2.0 * (wo[2] + ggx_lambda_root(wo, a)), 1.0e-30)


@wp.func
def thin_sample_local(s: SurfaceParams, wo: wp.vec3, u: wp.vec3) -> BsdfSample:
    """u.x picks reflection (probability R) or transmission; u.yz the microfacet of a rough slab."""
    r = invalid_sample()
    if wo[2] <= 0.0:
        return r
    if is_delta(s) == 1:
        refl = slab_reflectance(wo[2], s.ior)
        r.delta = 1
        r.valid = 1
        r.weight = wp.vec3(1.0)
        if u[0] < refl:
            r.wi = reflect_local(wo)
            r.pdf = refl
        else:
            r.wi = -wo
            r.pdf = 1.0 - refl
        return r
    a = s.alpha
    h = sample_ggx_vndf(wo, a, wp.vec2(u[1], u[2]))
    voh = wp.dot(wo, h)
    if voh <= 0.0:
        return r
    wr = reflect_about(wo, h)
    if wr[2] <= 0.0:
        return r
    wi = wr
    if u[0] >= slab_reflectance(voh, s.ior):
        wi = mirror_z(wr)
    f, pdf = thin_eval_pdf_local(s, wo, wi)
    if pdf <= 0.0:
        return r
    r = smooth_sample(wi, f, pdf)
    r.weight = wp.vec3(ggx_g2(wo, wr, a) / wp.max(ggx_g1(wo, a), 1.0e-30))  # f |cos| / pdf without cancellation
    return r


@wp.func
def is_thin(s: SurfaceParams) -> int:
    """1 where the thin slab applies: the glass lobe of a thin-walled material."""
    if s.dielectric != 0 and s.thin_walled != 0:
        return 1
    return 0


@functools.cache
def thin_walled_funcs(inner_eval_pdf, inner_sample, inner_has_smooth_lobe):
    """(bsdf_eval_pdf, bsdf_sample, bsdf_has_smooth_lobe) that run the thin slab where ``is_thin`` and the inner
    (plain or coated) functions elsewhere. The inner has_smooth_lobe already answers for a dielectric."""
    eval_pdf, sample = lobe_override(is_thin, thin_eval_pdf_local, thin_sample_local, inner_eval_pdf, inner_sample)
    return eval_pdf, sample, inner_has_smooth_lobe
