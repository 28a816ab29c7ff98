"""The light interface (after pbrt-v4's ``Light`` and Mitsuba 3's ``Emitter``), in Warp terms.

Each light kind lives in its own module beside this one, with its sampling routine next to its pdf:
``environment`` (the DomeLight), ``sphere``, ``planar`` (rect and disk), ``cylinder``, ``distant``, ``point``.
A kind provides, for its ``LightRecord`` (``records``: the packed, world-space light with UsdLux units):

- ``<kind>_sample(rec, p, u) -> LightSample``: a direction from the shading point ``p`` towards the light,
  the radiance arriving along it, its solid-angle pdf and the distance to the sampled point;
- ``<kind>_eval(rec, ro, rd, t) -> LightSample`` (lights that rays can reach): what a ray from ``ro`` that
  reached the light sees, and the pdf ``sample`` has of its direction (MIS needs both);
- ``<kind>_intersect(rec, ro, rd, t_max) -> t`` (area lights: they are opaque, visible emitters);
- the power estimate of ``records.pack_light``, which light selection is proportional to.

``light_set`` combines the scene's lights: it selects one per NEE sample, dispatches to its kind (only the
kinds the scene has are compiled), and folds the selection probability into every pdf, so the integrator
needs no branch per light kind.
"""

from __future__ import annotations

import warp as wp

from ..geometry.hit import T_MISS


@wp.struct
class LightSample:
    """A direction towards a light with the radiance arriving along it, its solid-angle pdf and distance."""

    direction: wp.vec3
    radiance: wp.vec3  # for a delta light: what multiplies f cos (radiance times the delta's measure)
    pdf: float  # solid angle (times the light's selection probability where a set picks it); delta: the pmf
    distance: float  # to the sampled point; T_MISS at infinity
    delta: int  # 1: a delta light (no MIS: BSDF sampling cannot find it)
    light: int  # the light's index in its set (shadow rays ignore the light they aim at), -1 for none


@wp.func
def no_light() -> LightSample:
    s = LightSample()
    s.direction = wp.vec3(0.0, 0.0, 1.0)
    s.radiance = wp.vec3(0.0)
    s.pdf = 0.0
    s.distance = 0.0
    s.delta = 0
    s.light = -1
    return s


@wp.func
def at_infinity(direction: wp.vec3, radiance: wp.vec3, pdf: float) -> LightSample:
    """A sample of a light at infinity (the environment, a distant light's cone)."""
    s = LightSample()
    s.direction = direction
    s.radiance = radiance
    s.pdf = pdf
    s.distance = T_MISS
    s.delta = 0
    s.light = -1
    return s


@wp.func
def towards_area(p: wp.vec3, x: wp.vec3, normal: wp.vec3, radiance: wp.vec3, area: float) -> LightSample:
    """Point ``x`` of an area emitter (outward unit ``normal``, uniform-area density 1 / ``area``) seen from ``p``:
    the solid-angle pdf d^2 / (area cos_l) (pbrt-v4, ``Shape::Sample(ctx)``); nothing from behind the emitter."""
    w = x - p
    d2 = wp.dot(w, w)
    if d2 <= 0.0:
        return no_light()
    d = wp.sqrt(d2)
    direction = w / d
    cos_l = -wp.dot(normal, direction)
    if cos_l <= 0.0:
        return no_light()
    s = LightSample()
    s.direction = direction
    s.radiance = radiance
    s.pdf = d2 / (area * cos_l)
    s.distance = d
    s.delta = 0
    s.light = -1
    return s
