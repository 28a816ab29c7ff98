"""The lat-long (equirectangular) convention of the USD DomeLight, in one place for every user of it.

UsdLux DomeLight (``usdLux/schema.usda``, DomeLight: "the top of the texture maps to +Y, ... the left edge
is -Z ... wrapping around through +X"), in the dome's local frame:

- +Y is the top pole; u = 0 at -Z, u = 0.25 at +X, u = 0.5 at +Z, u = 0.75 at -X;
- v = 0 is the top image row (theta = pi v, measured from +Y).

For a direction d (any length)::

    u = 0.5 - atan2(d.x, d.z) / (2 pi)    wrapped to [0, 1)
    v = acos(d.y / |d|) / pi

and back, with phi = 2 pi u: ``d = (sin theta sin phi, cos theta, -sin theta cos phi)``. Texel (row i,
column j) of an H x W map covers u in [j/W, (j+1)/W) and v in [i/H, (i+1)/H).

The NumPy functions serve the host (the default sky, the viewer, the tests, the Mitsuba converter); the
``@wp.func`` ones the kernels (``lights.envmap``). OpenUSD issue 938 records renderers that disagreed:
the tests check this module against the spec's axes.
"""

from __future__ import annotations

import math

import numpy as np
import warp as wp

INV_TWO_PI = wp.constant(1.0 / (2.0 * math.pi))
INV_PI = wp.constant(1.0 / math.pi)
TWO_PI = wp.constant(2.0 * math.pi)


def direction_to_uv(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(u, v) in [0, 1) x [0, 1] of dome-frame directions ``d`` (..., 3), any length (zero: the top pole)."""
    d = np.asarray(d, dtype=np.float64)
    u = (0.5 - np.arctan2(d[..., 0], d[..., 2]) / (2.0 * np.pi)) % 1.0
    length = np.linalg.norm(d, axis=-1)
    cos_t = np.divide(d[..., 1], length, out=np.ones_like(length), where=length > 0)
    v = np.arccos(np.clip(cos_t, -1.0, 1.0)) / np.pi
    return u, v


def uv_to_direction(u, v) -> np.ndarray:
    """Unit dome-frame directions (..., 3) for lat-long coordinates (the inverse of ``direction_to_uv``)."""
    phi = 2.0 * np.pi * np.asarray(u, dtype=np.float64)
    theta = np.pi * np.asarray(v, dtype=np.float64)
    s = np.sin(theta)
    return np.stack([s * np.sin(phi), np.cos(theta), -s * np.cos(phi)], axis=-1)


def texel_of(d: np.ndarray, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """(row, column) integer arrays of the texel seen along dome-frame directions ``d`` (nearest lookup)."""
    u, v = direction_to_uv(d)
    j = np.clip((u * width).astype(np.int64), 0, width - 1)
    i = np.clip((v * height).astype(np.int64), 0, height - 1)
    return i, j


def texel_centre_directions(width: int, height: int) -> np.ndarray:
    """Unit dome-frame directions (H, W, 3) through the texel centres."""
    jj, ii = np.meshgrid(np.arange(width), np.arange(height))
    return uv_to_direction((jj + 0.5) / width, (ii + 0.5) / height)


@wp.func
def latlong_u(local: wp.vec3) -> float:
    """u in [0, 1] of a dome-frame direction (1 only from atan2 = -pi: callers wrap column W to 0)."""
    return 0.5 - wp.atan2(local[0], local[2]) * INV_TWO_PI


@wp.func
def latlong_cos_theta(local: wp.vec3) -> float:
    """cos theta (theta = pi v, measured from +Y) of a dome-frame direction of any length; the zero vector: 1."""
    len_d = wp.length(local)
    cos_t = float(1.0)
    if len_d > 0.0:
        cos_t = wp.clamp(local[1] / len_d, -1.0, 1.0)
    return cos_t


@wp.func
def latlong_direction(cos_t: float, phi: float) -> wp.vec3:
    """The dome-frame unit direction at cos theta and phi = 2 pi u (inverse of ``latlong_u``)."""
    sin_t = wp.sqrt(wp.max(1.0 - cos_t * cos_t, 0.0))
    # u = 0.5 - atan2(x, z) / (2 pi) means atan2(x, z) = pi - phi: x = sin(phi), z = -cos(phi).
    return wp.vec3(sin_t * wp.sin(phi), cos_t, -sin_t * wp.cos(phi))
