"""Rect and disk lights: one-sided planar emitters, sampled uniformly by area or, for a rect that subtends a
sizeable solid angle, uniformly in that solid angle (``spherical_rect``: pdf 1 / S).

A point x = c + a axis_u + b axis_v of the light ((a, b) in [-1, 1]^2 for a rect, the unit disk for a disk,
through Shirley-Chiu's area-preserving map) is chosen with density 1 / area; seen from p at distance
d = |x - p| under cos_l = normal . (p - x) / d, that is the solid-angle pdf d^2 / (area cos_l) (pbrt-v4,
``Shape::Sample(ctx)``). Only the side the unit ``normal`` points to emits (UsdLux: "emits light along the
-Z axis", from one side): from behind, the light is black but still opaque.

A rect light's colour map (``texture:file``) is sampled at UsdLux's texture coordinates: the texture's min
corner at local (+X, +Y) and its max at (-X, -Y), so (s, t) = ((1 - a) / 2, (1 - b) / 2).
"""

import functools

import warp as wp

from ..geometry.hit import T_MISS
from ..materials.sampling import sample_concentric_disk
from ..materials.textures import TextureData, texture_sample
from .light import LightSample, no_light, towards_area
from .records import KIND_RECT, LightRecord
from .spherical_rect import ORTHOGONAL_TOL, SOLID_ANGLE_MIN, SphericalRect, spherical_rect_sample, spherical_rect_setup

PARALLEL_EPS = wp.constant(1.0e-12)  # |rd . normal| below this: the ray runs along the plane


@wp.func
def plane_coords(rec: LightRecord, x: wp.vec3) -> wp.vec2:
    """(a, b) of a point of the light's plane: x = c + a axis_u + b axis_v."""
    q = x - rec.center
    return wp.vec2(wp.dot(q, rec.dual_u), wp.dot(q, rec.dual_v))


@wp.func
def inside_domain(rec: LightRecord, ab: wp.vec2) -> bool:
    if rec.kind == KIND_RECT:
        return wp.abs(ab[0]) <= 1.0 and wp.abs(ab[1]) <= 1.0
    return ab[0] * ab[0] + ab[1] * ab[1] <= 1.0


@wp.func
def planar_intersect(rec: LightRecord, ro: wp.vec3, rd: wp.vec3, t_max: float) -> float:
    denom = wp.dot(rd, rec.normal)
    if wp.abs(denom) < PARALLEL_EPS:
        return T_MISS
    t = wp.dot(rec.center - ro, rec.normal) / denom
    if t <= 0.0 or t >= t_max:
        return T_MISS
    if inside_domain(rec, plane_coords(rec, ro + rd * t)):
        return t
    return T_MISS


@functools.cache
def planar_funcs(with_texture: bool):
    """(sample, eval) for rect and disk lights; ``with_texture`` compiles the rect colour-map lookup."""

    @wp.func
    def emitted(rec: LightRecord, tex: TextureData, ab: wp.vec2) -> wp.vec3:
        if wp.static(with_texture):
            if rec.texture >= 0:
                c = texture_sample(tex, rec.texture, wp.vec2(0.5 * (1.0 - ab[0]), 0.5 * (1.0 - ab[1])))
                return wp.cw_mul(rec.radiance, wp.vec3(c[0], c[1], c[2]))
        return rec.radiance

    @wp.func
    def towards(rec: LightRecord, tex: TextureData, p: wp.vec3, x: wp.vec3, ab: wp.vec2) -> LightSample:
        return towards_area(p, x, rec.normal, emitted(rec, tex, ab), rec.area)

    @wp.func
    def solid_angle_frame(rec: LightRecord, p: wp.vec3) -> SphericalRect:
        """The rect as a spherical rectangle seen from p; solid_angle 0 where area sampling is used (a disk,
        a sheared rect, a rect subtending less than SOLID_ANGLE_MIN)."""
        r = SphericalRect()
        r.solid_angle = 0.0
        if rec.kind != KIND_RECT:
            return r
        lu = wp.length(rec.axis_u)
        lv = wp.length(rec.axis_v)
        if wp.abs(wp.dot(rec.axis_u, rec.axis_v)) > ORTHOGONAL_TOL * lu * lv:
            return r
        ex = rec.axis_u / lu
        ey = rec.axis_v / lv
        r = spherical_rect_setup(p, rec.center - rec.axis_u - rec.axis_v, ex, ey, 2.0 * lu, 2.0 * lv)
        if r.solid_angle < SOLID_ANGLE_MIN:
            r.solid_angle = 0.0
        return r

    @wp.func
    def by_solid_angle(rec: LightRecord, tex: TextureData, p: wp.vec3, x: wp.vec3, solid_angle: float) -> LightSample:
        """Point x seen from p, with the spherical-rectangle pdf 1 / S (emitting side only)."""
        s = towards_area(p, x, rec.normal, emitted(rec, tex, plane_coords(rec, x)), rec.area)
        if s.pdf > 0.0:
            s.pdf = 1.0 / solid_angle
        return s

    @wp.func
    def sample(rec: LightRecord, tex: TextureData, p: wp.vec3, u: wp.vec2) -> LightSample:
        if wp.dot(p - rec.center, rec.normal) <= 0.0:
            return no_light()  # behind the emitting side: nothing to sample
        frame = solid_angle_frame(rec, p)
        if frame.solid_angle > 0.0:
            return by_solid_angle(rec, tex, p, spherical_rect_sample(frame, u), frame.solid_angle)
        ab = wp.vec2(2.0 * u[0] - 1.0, 2.0 * u[1] - 1.0)
        if rec.kind != KIND_RECT:
            ab = sample_concentric_disk(u)
        return towards(rec, tex, p, rec.center + rec.axis_u * ab[0] + rec.axis_v * ab[1], ab)

    @wp.func
    def evaluate(rec: LightRecord, tex: TextureData, ro: wp.vec3, rd: wp.vec3, t: float) -> LightSample:
        x = ro + rd * t
        frame = solid_angle_frame(rec, ro)
        if frame.solid_angle > 0.0:
            return by_solid_angle(rec, tex, ro, x, frame.solid_angle)
        return towards(rec, tex, ro, x, plane_coords(rec, x))

    return sample, evaluate
