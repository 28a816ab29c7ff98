"""The light interface (after pbrt-v4's ``Light`` and Mitsuba 3's ``Emitter``), in Warp terms.

A light kind lives in its own module beside this one (``environment.py`` is the first) and provides:

- ``upload_<kind>_light(scene, device, options) -> LightUpload | None``: its device data once per scene;
- in the upload, ``wp.func``s specialized to the scene and the options:

  ``sample(data, p, u: vec2, exact_u: int) -> LightSample``
      a direction from the shading point ``p`` towards the light, with the radiance arriving along it,
      its solid-angle pdf and the distance to the light (``T_MISS`` for lights at infinity). ``exact_u``
      1 means ``u`` is a low-discrepancy point whose stratification must survive: the light then maps u
      itself (no pre-drawn samples). The estimate is ``f * radiance * cos / pdf`` (the cosine is in f).
  ``eval_escaped(data, d) -> LightSample``
      for a ray leaving the scene along world direction ``d``: the radiance it sees and the pdf ``sample``
      has of drawing ``d`` (MIS weights BSDF-sampled rays with it), for lights at infinity;

- ``power``: the emitted power's luminance (W, or radiance x sr for a light at infinity: the same measure
  for every kind), which the light selection of a scene with several lights is proportional to.

Today every scene has exactly one light, the environment (the stage's DomeLight or the built-in sky), so
the integrator calls the environment's funcs directly; lights of other kinds join through this interface
(with selection by ``power``) without a per-kind branch in the path loop.
"""

from __future__ import annotations

from dataclasses import dataclass

import warp as wp


@wp.struct
class LightSample:
    """A direction towards a light with the radiance arriving along it, its solid-angle pdf and distance."""

    direction: wp.vec3
    radiance: wp.vec3
    pdf: float
    distance: float


@dataclass
class LightUpload:
    """One light kind on the device (see the module docstring)."""

    kind: str
    data: object  # the kind's wp.struct instance
    sample: object  # wp.func (data, p, u, exact_u) -> LightSample
    eval_escaped: object  # wp.func (data, d) -> LightSample
    power: float
    key: tuple  # what the funcs are specialized to (the kernel cache key's light part)
    warnings: list
