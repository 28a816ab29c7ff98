"""Cylinder lights: the side of a finite cylinder (UsdLux: along local X, no light from the end caps),
sampled uniformly by area, and ray intersection.

A point of the side at axial position h (2 u - 1) and angle phi = 2 pi u' has density 1 / area, so the
solid-angle pdf from p is d^2 / (area cos_l) with cos_l the cosine at the light between its outward normal
and the direction back to p. The side emits outward only; its inside is black and opaque. ``treatAsLine``
is a hint the spec lets renderers disregard: it is drawn as the cylinder it is.
"""

import warp as wp

from ..geometry.hit import T_MISS
from ..materials.sampling import make_frame, to_world
from .light import LightSample, towards_area
from .records import LightRecord


@wp.func
def _side_normal(rec: LightRecord, x: wp.vec3) -> wp.vec3:
    q = x - rec.center
    radial = q - rec.normal * wp.dot(q, rec.normal)
    return wp.normalize(radial)


@wp.func
def cylinder_sample(rec: LightRecord, p: wp.vec3, u: wp.vec2) -> LightSample:
    phi = 2.0 * wp.pi * u[1]
    n = to_world(make_frame(rec.normal), wp.vec3(wp.cos(phi), wp.sin(phi), 0.0))
    x = rec.center + rec.axis_u * (2.0 * u[0] - 1.0) + n * rec.radius
    return towards_area(p, x, n, rec.radiance, rec.area)


@wp.func
def cylinder_eval(rec: LightRecord, ro: wp.vec3, rd: wp.vec3, t: float) -> LightSample:
    x = ro + rd * t
    return towards_area(ro, x, _side_normal(rec, x), rec.radiance, rec.area)


@wp.func
def cylinder_intersect(rec: LightRecord, ro: wp.vec3, rd: wp.vec3, t_max: float) -> float:
    """Nearest t in (0, t_max) on the side (|axial| <= half length), T_MISS otherwise."""
    a = rec.normal
    half = wp.length(rec.axis_u)
    oc = ro - rec.center
    o_axial = wp.dot(oc, a)
    d_axial = wp.dot(rd, a)
    o_perp = oc - a * o_axial
    d_perp = rd - a * d_axial
    qa = wp.dot(d_perp, d_perp)
    if qa <= 0.0:
        return T_MISS  # along the axis: only the (open) caps lie ahead
    # t^2 |d_perp|^2 + 2 t o_perp.d_perp + |o_perp|^2 - r^2 = 0, the discriminant written as
    # r^2 |d_perp|^2 - |o_perp x d_perp|^2 so a far, thin cylinder keeps its precision.
    b = wp.dot(o_perp, d_perp)
    cr = wp.cross(o_perp, d_perp)
    disc = rec.radius * rec.radius * qa - wp.dot(cr, cr)
    if disc < 0.0:
        return T_MISS
    q = wp.sqrt(disc)
    t0 = (-b - q) / qa
    t1 = (-b + q) / qa
    if t0 > 0.0 and t0 < t_max and wp.abs(o_axial + t0 * d_axial) <= half:
        return t0
    if t1 > 0.0 and t1 < t_max and wp.abs(o_axial + t1 * d_axial) <= half:
        return t1
    return T_MISS
