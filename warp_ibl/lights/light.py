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
