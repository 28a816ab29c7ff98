"""Distant lights (UsdLux DistantLight): a cone of directions at infinity, or a parallel (delta) light.

With angular diameter ``angle`` > 0 the light fills the cone of half-angle t = angle / 2 around the unit
direction towards it; directions are sampled uniformly in the cone, pdf 1 / (2 pi (1 - cos t)), and a ray
escaping inside the cone sees its radiance (so BSDF sampling finds it too, and MIS weighs the two). With
angle 0 it is a delta light: one direction, whose ``radiance`` is the irradiance on a surface facing it.
"""

import warp as wp

from ..geometry.hit import T_MISS
from ..materials.sampling import make_frame, to_world
from .light import LightSample, at_infinity, no_light
from .records import LightRecord


@wp.func
def distant_sample(rec: LightRecord, u: wp.vec2) -> LightSample:
    x = u[0] * rec.one_minus_cos  # 1 - cos theta, uniform in [0, 1 - cos t]
    cos_t = 1.0 - x
    sin_t = wp.sqrt(wp.max(0.0, x * (2.0 - x)))
    phi = 2.0 * wp.pi * u[1]
    d = to_world(make_frame(rec.normal), wp.vec3(sin_t * wp.cos(phi), sin_t * wp.sin(phi), cos_t))
    return at_infinity(d, rec.radiance, 1.0 / (2.0 * wp.pi * rec.one_minus_cos))


@wp.func
def distant_eval(rec: LightRecord, d: wp.vec3) -> LightSample:
    """The cone's radiance and pdf for an escaping unit direction d (nothing outside the cone)."""
    # 1 - cos(angle to the axis) <= 1 - cos t, with 1 - cos = |d - n|^2 / 2 (no cancellation near the axis)
    w = d - rec.normal
    if 0.5 * wp.dot(w, w) > rec.one_minus_cos:
        return no_light()
    return at_infinity(d, rec.radiance, 1.0 / (2.0 * wp.pi * rec.one_minus_cos))


@wp.func
def delta_distant_sample(rec: LightRecord) -> LightSample:
    s = LightSample()
    s.direction = rec.normal
    s.radiance = rec.radiance
    s.pdf = 1.0
    s.distance = T_MISS
    s.delta = 1
    s.light = -1
    return s
