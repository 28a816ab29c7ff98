"""The environment (a lat-long DomeLight or the built-in sky) as a light (``lights.light``).

Options (``EnvironmentOptions``):

- ``sampling``: ``"importance"`` draws NEE directions from the map's CDFs (``envmap.env_sample``: pdf
  proportional to luminance x solid angle); ``"uniform"`` draws them uniformly over the sphere (pdf 1/4pi),
  for the speed-vs-error report.

With importance sampling, NEE may read its draws from a per-pass *light pool* (``envmap.fill_light_pool``):
``EnvironmentData.pool`` holds the pass's draws and ``use_pool`` says whether it is filled. A uniformly
chosen entry (the cell of the 2D number u) is distributed exactly as a fresh ``env_sample`` with the same
pdf, so the estimate is unbiased; the pool stays in L2 where the CDFs do not.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import warp as wp

from ..scene.description import Environment
from .envmap import LUMINANCE, EnvData, build_env_tables, env_eval, env_radiance, env_sample, pooled_sample, upload_env
from .light import LightSample, at_infinity

SAMPLINGS = ("importance", "uniform")
INV_4PI = wp.constant(1.0 / (4.0 * math.pi))


@dataclass(frozen=True)
class EnvironmentOptions:
    sampling: str = "importance"


@wp.struct
class EnvironmentData:
    env: EnvData
    pool: wp.array(dtype=wp.vec4)  # the pass's light pool (see envmap.fill_light_pool), or a dummy
    use_pool: int  # 1 when ``pool`` holds this pass's draws


@wp.func
def uniform_sphere(u: wp.vec2) -> wp.vec3:
    """Uniform direction on the unit sphere (pdf 1 / 4 pi): y = 1 - 2 u.x, phi = 2 pi u.y about +Y."""
    y = 1.0 - 2.0 * u[0]
    r = wp.sqrt(wp.max(0.0, 1.0 - y * y))
    phi = 2.0 * wp.pi * u[1]
    return wp.vec3(r * wp.cos(phi), y, r * wp.sin(phi))


@functools.cache
def environment_funcs(options: EnvironmentOptions):
    """``(sample, eval_escaped)`` for these options (one pair per distinct options, compiled once)."""
    if options.sampling not in SAMPLINGS:
        raise ValueError(f"env_sampling must be one of {SAMPLINGS}, got {options.sampling!r}")
    importance = options.sampling == "importance"

    @wp.func
    def sample(data: EnvironmentData, p: wp.vec3, u: wp.vec2) -> LightSample:
        if wp.static(importance):
            if data.use_pool != 0:
                s = pooled_sample(data.pool, u)
                return at_infinity(s.direction, s.radiance, s.pdf)
            s = env_sample(data.env, u)
            return at_infinity(s.direction, s.radiance, s.pdf)
        d = uniform_sphere(u)
        return at_infinity(d, env_radiance(data.env, d), INV_4PI)

    @wp.func
    def eval_escaped(data: EnvironmentData, d: wp.vec3) -> LightSample:
        seen = env_eval(data.env, d)  # radiance and the importance pdf from one texel lookup
        if wp.static(importance):
            return at_infinity(d, seen.radiance, seen.pdf)
        return at_infinity(d, seen.radiance, INV_4PI)

    return sample, eval_escaped


@dataclass
class EnvironmentUpload:
    data: EnvironmentData
    radiance_integral_luminance: float  # the integral of the map's luminance over the sphere (light selection)
    warnings: list[str]
    sampling_footprint: int = 0  # envmap.sampling_footprint: the memory importance sampling keeps reading


def upload_environment_light(environment: Environment, device, options: EnvironmentOptions) -> EnvironmentUpload:
    """An environment's tables on ``device``, with an unfilled light pool."""
    environment_funcs(options)  # refuse unknown options before uploading anything
    tables = build_env_tables(environment)
    data = EnvironmentData()
    data.env = upload_env(tables, device)
    data.pool = wp.zeros(2, dtype=wp.vec4, device=device)  # replaced by a filled pool per pass
    data.use_pool = 0
    power = float(np.asarray(LUMINANCE) @ tables.radiance_integral)
    return EnvironmentUpload(data, power, list(tables.warnings), tables.sampling_footprint)
