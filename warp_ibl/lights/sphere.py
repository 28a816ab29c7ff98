"""Sphere lights: uniform sampling of the cone the sphere subtends (pbrt-v4 ``SampleUniformCone`` over the
spherical cap), its pdf, and ray intersection.

From a point p outside a sphere of centre c and radius r at distance d, the sphere fills the cone of
half-angle t with sin^2 t = r^2 / d^2. Directions uniform in that cone have the solid-angle pdf
1 / (2 pi (1 - cos t)); ``1 - cos t = sin^2 t / (1 + cos t)`` keeps tiny, distant spheres exact in float32.
Every direction in the cone meets the sphere's outer side, which emits ``radiance``. A point inside (or on)
the sphere sees only its inner side, which emits nothing (UsdLux: "light emitted outward from a sphere").
"""

import warp as wp

from ..geometry.hit import T_MISS
from ..materials.sampling import make_frame, to_world
from .light import LightSample, no_light
from .records import LightRecord

INSIDE_TOLERANCE = wp.constant(1.0e-5)  # relative: a point this close to the surface counts as inside


@wp.func
def _cone_one_minus_cos(rec: LightRecord, p: wp.vec3) -> float:
    """1 - cos t of the cone the sphere subtends from p; 0 when p is inside."""
    wc = rec.center - p
    d2 = wp.dot(wc, wc)
    r2 = rec.radius * rec.radius
    if d2 <= r2 * (1.0 + INSIDE_TOLERANCE):
        return 0.0
    sin2 = r2 / d2
    return sin2 / (1.0 + wp.sqrt(wp.max(0.0, 1.0 - sin2)))


@wp.func
def sphere_sample(rec: LightRecord, p: wp.vec3, u: wp.vec2) -> LightSample:
    one_minus = _cone_one_minus_cos(rec, p)
    if one_minus <= 0.0:
        return no_light()
    wc = rec.center - p
    d = wp.length(wc)
    x = u[0] * one_minus  # 1 - cos theta, uniform in [0, 1 - cos t]
    cos_t = 1.0 - x
    sin_t = wp.sqrt(wp.max(0.0, x * (2.0 - x)))
    phi = 2.0 * wp.pi * u[1]
    direction = to_world(make_frame(wc / d), wp.vec3(sin_t * wp.cos(phi), sin_t * wp.sin(phi), cos_t))
    # Distance to the near side: d cos(theta) - sqrt(r^2 - d^2 sin^2(theta)) (0 under the root at the rim).
    s = LightSample()
    s.direction = direction
    s.radiance = rec.radiance
    s.pdf = 1.0 / (2.0 * wp.pi * one_minus)
    s.distance = d * cos_t - wp.sqrt(wp.max(0.0, rec.radius * rec.radius - d * d * sin_t * sin_t))
    s.delta = 0
    s.light = -1
    return s


@wp.func
def sphere_eval(rec: LightRecord, ro: wp.vec3, rd: wp.vec3, t: float) -> LightSample:
    """What a ray from ro that hit the sphere at distance t sees, with ``sphere_sample``'s pdf of rd."""
    one_minus = _cone_one_minus_cos(rec, ro)
    if one_minus <= 0.0:
        return no_light()  # from inside: the inner side does not emit
    s = LightSample()
    s.direction = rd
    s.radiance = rec.radiance
    s.pdf = 1.0 / (2.0 * wp.pi * one_minus)
    s.distance = t
    s.delta = 0
    s.light = -1
    return s


@wp.func
def sphere_intersect(rec: LightRecord, ro: wp.vec3, rd: wp.vec3, t_max: float) -> float:
    """Nearest t in (0, t_max) where the unit-direction ray meets the sphere, T_MISS otherwise.

    The discriminant is r^2 - |oc - (oc . rd) rd|^2 (the squared distance of the ray from the centre),
    which stays accurate when the sphere is far away and small."""
    oc = ro - rec.center
    b = wp.dot(oc, rd)
    perp = oc - rd * b
    disc = rec.radius * rec.radius - wp.dot(perp, perp)
    if disc < 0.0:
        return T_MISS
    q = wp.sqrt(disc)
    t0 = -b - q
    t1 = -b + q
    if t0 > 0.0 and t0 < t_max:
        return t0
    if t1 > 0.0 and t1 < t_max:
        return t1
    return T_MISS
