"""Uniform sampling of the solid angle a rectangle subtends (Urena, Fajardo and King 2013, "An
Area-Preserving Parametrization for Spherical Rectangles"), for rect lights that are near and large.

From a point o, the rectangle (corner s, orthonormal edges ex, ey of lengths lx, ly) is a spherical
rectangle of solid angle S; ``spherical_rect_sample`` maps u in [0, 1)^2 onto it with the constant density
1 / S, so the NEE estimate carries no 1 / d^2 or 1 / cos variance at all. ``spherical_rect_setup`` returns
S (0 when the point is in the rectangle's plane); for a small or distant rectangle S is computed with
cancellation (it is a difference of angles near 2 pi), so callers use area sampling below
``SOLID_ANGLE_MIN``, deciding from the same S in sampling and in the MIS pdf.
"""

import warp as wp

SOLID_ANGLE_MIN = wp.constant(0.02)  # sr: below this the area-sampling pdf d^2 / (A cos) is as good and exact
ORTHOGONAL_TOL = wp.constant(1.0e-4)  # |cos| between the edges above this: a parallelogram (area sampling)


@wp.struct
class SphericalRect:
    o: wp.vec3
    x: wp.vec3
    y: wp.vec3
    z: wp.vec3
    x0: float
    x1: float
    y0: float
    y1: float
    z0: float
    b0: float
    b1: float
    k: float
    solid_angle: float


@wp.func
def spherical_rect_setup(o: wp.vec3, corner: wp.vec3, ex: wp.vec3, ey: wp.vec3, lx: float, ly: float) -> SphericalRect:
    r = SphericalRect()
    r.o = o
    r.x = ex
    r.y = ey
    r.z = wp.cross(ex, ey)
    d = corner - o
    r.x0 = wp.dot(d, r.x)
    r.y0 = wp.dot(d, r.y)
    r.z0 = wp.dot(d, r.z)
    if r.z0 > 0.0:  # the frame's z points away from the rectangle
        r.z0 = -r.z0
        r.z = -r.z
    r.x1 = r.x0 + lx
    r.y1 = r.y0 + ly
    r.solid_angle = 0.0
    if r.z0 > -1.0e-12 * (lx + ly):
        return r  # o lies in the rectangle's plane
    v00 = wp.vec3(r.x0, r.y0, r.z0)
    v01 = wp.vec3(r.x0, r.y1, r.z0)
    v10 = wp.vec3(r.x1, r.y0, r.z0)
    v11 = wp.vec3(r.x1, r.y1, r.z0)
    n0 = wp.normalize(wp.cross(v00, v10))
    n1 = wp.normalize(wp.cross(v10, v11))
    n2 = wp.normalize(wp.cross(v11, v01))
    n3 = wp.normalize(wp.cross(v01, v00))
    g0 = wp.acos(wp.clamp(-wp.dot(n0, n1), -1.0, 1.0))
    g1 = wp.acos(wp.clamp(-wp.dot(n1, n2), -1.0, 1.0))
    g2 = wp.acos(wp.clamp(-wp.dot(n2, n3), -1.0, 1.0))
    g3 = wp.acos(wp.clamp(-wp.dot(n3, n0), -1.0, 1.0))
    r.b0 = n0[2]
    r.b1 = n2[2]
    r.k = 2.0 * wp.pi - g2 - g3
    r.solid_angle = wp.max(g0 + g1 - r.k, 0.0)
    return r


@wp.func
def spherical_rect_sample(r: SphericalRect, u: wp.vec2) -> wp.vec3:
    """The point of the rectangle in the direction u maps to (uniform in solid angle)."""
    au = u[0] * r.solid_angle + r.k
    fu = (wp.cos(au) * r.b0 - r.b1) / wp.sin(au)
    cu = 1.0 / wp.sqrt(fu * fu + r.b0 * r.b0)
    if fu <= 0.0:
        cu = -cu
    cu = wp.clamp(cu, -1.0, 1.0)
    xu = -(cu * r.z0) / wp.max(wp.sqrt(1.0 - cu * cu), 1.0e-12)
    xu = wp.clamp(xu, r.x0, r.x1)
    dd = wp.sqrt(xu * xu + r.z0 * r.z0)
    h0 = r.y0 / wp.sqrt(dd * dd + r.y0 * r.y0)
    h1 = r.y1 / wp.sqrt(dd * dd + r.y1 * r.y1)
    hv = h0 + u[1] * (h1 - h0)
    hv2 = hv * hv
    yv = r.y1
    if hv2 < 1.0 - 1.0e-7:
        yv = (hv * dd) / wp.sqrt(1.0 - hv2)
    yv = wp.clamp(yv, r.y0, r.y1)
    return r.o + r.x * xu + r.y * yv + r.z * r.z0
