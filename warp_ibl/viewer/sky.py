"""The environment as the viewer's background (a vtkSkybox texture) and its brightest direction (the sun).

Nothing here knows the lat-long convention or how the map is sanitized: directions come from
``lights.latlong`` and radiance from ``lights.envmap.radiance_host`` (the renderer's nearest-texel lookup,
NaN/Inf cleared, dome scale and rotation applied), so the background shows the texel a render would.
"""

from __future__ import annotations

import numpy as np

from ..images import tonemap
from ..lights.envmap import LUMINANCE, EnvTables, build_env_tables, radiance_host
from ..lights.latlong import uv_to_direction
from ..scene.description import Environment

ENV_BACKGROUND_WIDTH = 1024  # the sky texture is resampled to this many columns (half as many rows)

_tables_cache: list = []  # [(env, tables)]: the last environment's, read by all three functions below


def env_tables(env: Environment) -> EnvTables:
    """``build_env_tables(env)``, kept for the last environment asked for."""
    if not (_tables_cache and _tables_cache[0][0] is env):
        _tables_cache[:] = [(env, build_env_tables(env))]
    return _tables_cache[0][1]


def _luminance(env: Environment) -> np.ndarray:
    return env_tables(env).radiance.astype(np.float64) @ np.asarray(LUMINANCE)


def brightest_direction(env: Environment) -> np.ndarray | None:
    """World direction through the environment's brightest texel centre (the sun), None for a black map."""
    lum = _luminance(env)
    if float(lum.max()) <= 0.0:
        return None
    h, w = lum.shape
    i, j = np.unravel_index(int(np.argmax(lum)), lum.shape)
    return env_tables(env).world_from_dome @ uv_to_direction((j + 0.5) / w, (i + 0.5) / h)


def env_exposure(env: Environment) -> float:
    """Display exposure (stops) putting the map's median luminance at 0.5 before the Reinhard curve."""
    lum = _luminance(env)
    med = float(np.median(lum))
    if med <= 0.0:
        med = float(lum.mean()) if lum.mean() > 0 else 1.0
    return float(np.clip(np.log2(0.5 / med), -40.0, 40.0))


def skybox_directions(width: int, height: int) -> np.ndarray:
    """World directions (H, W, 3) of the texel centres of a vtkSkybox sphere-projection texture.

    Measured on VTK 9.7 (the tests check it through the rendered background): the texture is a lat-long
    map turned a quarter, its column fraction c showing lat-long u = c - 0.25, rows as lat-long v. The
    skybox ignores its floor plane / right vectors in this mode, so a dome rotation is baked into the
    texture (world directions, looked up in the dome's frame by ``radiance_host``)."""
    c, v = np.meshgrid((np.arange(width) + 0.5) / width, (np.arange(height) + 0.5) / height)
    return uv_to_direction(c - 0.25, v)


def env_background_image(env: Environment, width: int = ENV_BACKGROUND_WIDTH) -> np.ndarray:
    """The tone-mapped environment as a uint8 (H, W, 3) vtkSkybox sphere texture in world orientation."""
    radiance = radiance_host(env_tables(env), skybox_directions(width, width // 2))
    ldr = tonemap(radiance.astype(np.float32), env_exposure(env))
    return np.ascontiguousarray((ldr * 255.0 + 0.5).astype(np.uint8))
