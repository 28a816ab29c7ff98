"""Warp building blocks for BSDFs: frames, hemisphere sampling, GGX microfacets, Fresnel.

Local frames put the shading normal on +Z. Every function here is written so that it never divides
by zero or takes the square root of a negative number, whatever unit vectors it is given: grazing
and exactly perpendicular directions return zeros, not NaN/Inf.
"""

import warp as wp

PI = wp.constant(3.14159265358979323846)
INV_PI = wp.constant(0.31830988618379067154)
TWO_PI = wp.constant(6.28318530717958647692)


# ---------------------------------------------------------------------------------------------
# Frames
# ---------------------------------------------------------------------------------------------


@wp.func
def make_frame(n: wp.vec3) -> wp.mat33:
    """Orthonormal basis whose rows are (tangent, bitangent, n), continuous except at n.z = 0.

    Duff et al. 2017, "Building an Orthonormal Basis, Revisited": no normalisation, no branch on a
    threshold, exact for n = (0, 0, -1).
    """
    sign = 1.0
    if n[2] < 0.0:
        sign = -1.0
    a = -1.0 / (sign + n[2])
    b = n[0] * n[1] * a
    t = wp.vec3(1.0 + sign * n[0] * n[0] * a, sign * b, -sign * n[0])
    bt = wp.vec3(b, sign + n[1] * n[1] * a, -n[1])
    return wp.mat33(t[0], t[1], t[2], bt[0], bt[1], bt[2], n[0], n[1], n[2])


@wp.func
def to_local(frame: wp.mat33, v: wp.vec3) -> wp.vec3:
    """World vector -> frame coordinates (frame rows are the basis vectors)."""
    return frame * v


@wp.func
def to_world(frame: wp.mat33, v: wp.vec3) -> wp.vec3:
    """Frame coordinates -> world vector."""
    return wp.transpose(frame) * v


@wp.func
def safe_normalize(v: wp.vec3, fallback: wp.vec3) -> wp.vec3:
    """normalize(v), or ``fallback`` when v is (nearly) zero."""
    l2 = wp.dot(v, v)
    if l2 > 1.0e-30:
        return v / wp.sqrt(l2)
    return fallback


@wp.func
def reflect_local(w: wp.vec3) -> wp.vec3:
    """Mirror direction about +Z."""
    return wp.vec3(-w[0], -w[1], w[2])


@wp.func
def reflect_about(w: wp.vec3, h: wp.vec3) -> wp.vec3:
    """Mirror ``w`` about the unit vector ``h`` (both pointing away from the surface)."""
    return 2.0 * wp.dot(w, h) * h - w


# ---------------------------------------------------------------------------------------------
# Hemisphere sampling
# ---------------------------------------------------------------------------------------------


@wp.func
def sample_concentric_disk(u: wp.vec2) -> wp.vec2:
    """Shirley-Chiu concentric map of the unit square onto the unit disk (area preserving)."""
    a = 2.0 * u[0] - 1.0
    b = 2.0 * u[1] - 1.0
    if a == 0.0 and b == 0.0:
        return wp.vec2(0.0, 0.0)
    r = float(0.0)
    phi = float(0.0)
    if wp.abs(a) > wp.abs(b):
        r = a
        phi = (PI / 4.0) * (b / a)
    else:
        r = b
        phi = (PI / 2.0) - (PI / 4.0) * (a / b)
    return wp.vec2(r * wp.cos(phi), r * wp.sin(phi))


@wp.func
def sample_cosine_hemisphere(u: wp.vec2) -> wp.vec3:
    """Cosine-weighted direction about +Z (Malley's method); pdf = cos(theta) / pi."""
    d = sample_concentric_disk(u)
    z = wp.sqrt(wp.max(0.0, 1.0 - d[0] * d[0] - d[1] * d[1]))
    return wp.vec3(d[0], d[1], z)


@wp.func
def cosine_hemisphere_pdf(cos_theta: float) -> float:
    return wp.max(cos_theta, 0.0) * INV_PI


# ---------------------------------------------------------------------------------------------
# GGX (Trowbridge-Reitz) microfacets, isotropic, in the local frame
# ---------------------------------------------------------------------------------------------


@wp.func
def ggx_d(h: wp.vec3, alpha: float) -> float:
    """Normal distribution D(h) = alpha^2 / (pi (cos^2 (alpha^2 - 1) + 1)^2), 0 below the horizon."""
    c = h[2]
    if c <= 0.0:
        return 0.0
    a2 = alpha * alpha
    t = c * c * (a2 - 1.0) + 1.0
    return a2 / wp.max(PI * t * t, 1.0e-30)


@wp.func
def ggx_lambda_root(w: wp.vec3, alpha: float) -> float:
    """sqrt(cos^2 + alpha^2 sin^2) = |cos| (1 + 2 Lambda(w)): Smith's Lambda without dividing by cos."""
    c2 = w[2] * w[2]
    return wp.sqrt(wp.max(c2 + alpha * alpha * wp.max(1.0 - c2, 0.0), 0.0))


@wp.func
def ggx_g1(w: wp.vec3, alpha: float) -> float:
    """Smith masking G1(w) = 1 / (1 + Lambda(w)) = 2|cos| / (|cos| + sqrt(cos^2 + alpha^2 sin^2))."""
    c = wp.abs(w[2])
    return 2.0 * c / wp.max(c + ggx_lambda_root(w, alpha), 1.0e-30)


@wp.func
def ggx_g2(wo: wp.vec3, wi: wp.vec3, alpha: float) -> float:
    """Height-correlated Smith G2 = 1 / (1 + Lambda(wo) + Lambda(wi)), written without 1/cos."""
    co = wp.abs(wo[2])
    ci = wp.abs(wi[2])
    den = ci * ggx_lambda_root(wo, alpha) + co * ggx_lambda_root(wi, alpha)
    return 2.0 * co * ci / wp.max(den, 1.0e-30)


@wp.func
def ggx_g2_over_cos(wo: wp.vec3, wi: wp.vec3, alpha: float) -> float:
    """G2 / (|cos_o| |cos_i|), finite even when a cosine is 0 (then G2 is 0 but this is not)."""
    co = wp.abs(wo[2])
    ci = wp.abs(wi[2])
    den = ci * ggx_lambda_root(wo, alpha) + co * ggx_lambda_root(wi, alpha)
    return 2.0 / wp.max(den, 1.0e-30)


@wp.func
def sample_ggx_vndf(wo: wp.vec3, alpha: float, u: wp.vec2) -> wp.vec3:
    """Microfacet normal from the distribution of normals visible from ``wo`` (Heitz 2018).

    ``wo`` must have wo.z > 0. The density of the result is ggx_vndf_pdf(wo, h, alpha).
    """
    # Stretch the view vector to the hemisphere configuration (alpha = 1).
    vh = safe_normalize(wp.vec3(alpha * wo[0], alpha * wo[1], wo[2]), wp.vec3(0.0, 0.0, 1.0))
    lensq = vh[0] * vh[0] + vh[1] * vh[1]
    t1 = wp.vec3(1.0, 0.0, 0.0)
    if lensq > 1.0e-20:
        t1 = wp.vec3(-vh[1], vh[0], 0.0) / wp.sqrt(lensq)
    t2 = wp.cross(vh, t1)
    # Uniform point on the disk, warped onto the visible half of the projected hemisphere.
    r = wp.sqrt(u[0])
    phi = TWO_PI * u[1]
    p1 = r * wp.cos(phi)
    p2 = r * wp.sin(phi)
    s = 0.5 * (1.0 + vh[2])
    p2 = (1.0 - s) * wp.sqrt(wp.max(0.0, 1.0 - p1 * p1)) + s * p2
    nh = p1 * t1 + p2 * t2 + wp.sqrt(wp.max(0.0, 1.0 - p1 * p1 - p2 * p2)) * vh
    # Unstretch back to the ellipsoid configuration.
    return safe_normalize(wp.vec3(alpha * nh[0], alpha * nh[1], wp.max(nh[2], 0.0)), wp.vec3(0.0, 0.0, 1.0))


@wp.func
def ggx_vndf_pdf(wo: wp.vec3, h: wp.vec3, alpha: float) -> float:
    """Density of ``h`` under the visible normal distribution: G1(wo) max(0, wo.h) D(h) / cos_o."""
    co = wp.abs(wo[2])
    # G1(wo) / cos_o = 2 / (cos_o + sqrt(cos_o^2 + alpha^2 sin_o^2)): finite at grazing.
    return 2.0 / wp.max(co + ggx_lambda_root(wo, alpha), 1.0e-30) * wp.max(wp.dot(wo, h), 0.0) * ggx_d(h, alpha)


@wp.func
def ggx_reflect_pdf(wo: wp.vec3, h: wp.vec3, alpha: float) -> float:
    """Solid-angle density of wi = reflect(wo, h) when h ~ VNDF: vndf / (4 wo.h) = D(h) / (2 (cos_o + root_o))."""
    if wp.dot(wo, h) <= 0.0:
        return 0.0
    return ggx_d(h, alpha) / wp.max(2.0 * (wp.abs(wo[2]) + ggx_lambda_root(wo, alpha)), 1.0e-30)


# ---------------------------------------------------------------------------------------------
# Fresnel
# ---------------------------------------------------------------------------------------------


@wp.func
def fresnel_schlick(f0: wp.vec3, cos_theta: float) -> wp.vec3:
    """Schlick's approximation with F90 = 1."""
    m = wp.clamp(1.0 - cos_theta, 0.0, 1.0)
    m2 = m * m
    m5 = m2 * m2 * m
    return f0 + (wp.vec3(1.0) - f0) * m5


@wp.func
def fresnel_dielectric(cos_i: float, eta: float) -> float:
    """Unpolarised Fresnel reflectance of a dielectric interface (exact).

    cos_i >= 0 is the cosine on the incident side; eta = n_transmitted / n_incident. Returns 1 for
    total internal reflection.
    """
    c = wp.clamp(cos_i, 0.0, 1.0)
    sin2_t = (1.0 - c * c) / wp.max(eta * eta, 1.0e-12)
    if sin2_t >= 1.0:
        return 1.0
    cos_t = wp.sqrt(wp.max(0.0, 1.0 - sin2_t))
    d_par = eta * c + cos_t
    d_perp = c + eta * cos_t
    if d_par < 1.0e-12 or d_perp < 1.0e-12:
        return 1.0  # grazing with eta = 1: the limit is total reflection
    r_par = (eta * c - cos_t) / d_par
    r_perp = (c - eta * cos_t) / d_perp
    return wp.clamp(0.5 * (r_par * r_par + r_perp * r_perp), 0.0, 1.0)


@wp.func
def refract_about(wo: wp.vec3, h: wp.vec3, eta: float) -> wp.vec3:
    """Refracted direction of ``wo`` (pointing away, on h's side) through a facet with normal ``h``.

    eta = n_transmitted / n_incident. Returns the zero vector for total internal reflection.
    """
    cos_i = wp.dot(wo, h)
    sin2_t = wp.max(0.0, 1.0 - cos_i * cos_i) / wp.max(eta * eta, 1.0e-12)
    if sin2_t >= 1.0:
        return wp.vec3(0.0, 0.0, 0.0)
    cos_t = wp.sqrt(wp.max(0.0, 1.0 - sin2_t))
    return -wo / eta + (cos_i / eta - cos_t) * h


@wp.func
def luminance(c: wp.vec3) -> float:
    """Rec.709 luminance."""
    return 0.2126 * c[0] + 0.7152 * c[1] + 0.0722 * c[2]
