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


# atan(a) / (2 pi) ~= a * P(a^2) on [0, 1]: P's coefficients, lowest first, a minimax fit (Lawson's weighted least
# squares on a dense grid, degree 7 in a^2, rounded to float32). The fit's own error is 6e-9 turns; evaluated in
# float32 its measured error is at most 3.1e-8 turns (1.9e-7 rad, under one float32 ulp of pi).
ATAN_TURNS_C0 = wp.constant(0.15915483236312866)
ATAN_TURNS_C1 = wp.constant(-0.05304612219333649)
ATAN_TURNS_C2 = wp.constant(0.031745944172143936)
ATAN_TURNS_C3 = wp.constant(-0.022136270999908447)
ATAN_TURNS_C4 = wp.constant(0.015346030704677105)
ATAN_TURNS_C5 = wp.constant(-0.00889871921390295)
ATAN_TURNS_C6 = wp.constant(0.003479595063254237)
ATAN_TURNS_C7 = wp.constant(-0.0006453036330640316)
# The stated bound of latlong_uv's error in u and in v against float64 atan2/acos of the same float32 direction
# (tests/test_latlong_uv.py measures it): a texel differs from the exact one only within this of a texel edge.
LATLONG_UV_MAX_ERROR = 2.0e-7


@wp.func
def atan_turns(a: float) -> float:
    """atan(a) / (2 pi) for a in [0, 1] (a polynomial: no libm call). Estrin's scheme: the kernels are compiled
    without FMA contraction, so Horner's rule would be a chain of 16 dependent float operations; this is 7."""
    s = a * a
    s2 = s * s
    p01 = ATAN_TURNS_C0 + s * ATAN_TURNS_C1
    p23 = ATAN_TURNS_C2 + s * ATAN_TURNS_C3
    p45 = ATAN_TURNS_C4 + s * ATAN_TURNS_C5
    p67 = ATAN_TURNS_C6 + s * ATAN_TURNS_C7
    p = (p01 + s2 * p23) + (s2 * s2) * (p45 + s2 * p67)
    return a * p


@wp.func
def latlong_uv(local: wp.vec3) -> wp.vec2:
    """(u, v) of a dome-frame direction of any length: u = 0.5 - atan2(x, z) / (2 pi) in [0, 1] (1 only on the
    seam, from atan2 = -pi: callers wrap column W to 0), v = theta / pi in [0, 1] with theta = atan2(rho, y),
    rho = |(x, z)| (acos(y / |d|), but accurate near the poles); the zero vector gives (0.5, 0).

    Both angles come from one float32 polynomial (``atan_turns``) of the octant-reduced ratio min / max, instead
    of libm's atan2f and acosf; the two are independent, so their latencies overlap. A vector shorter than 1e-15
    or longer than 1e15 is first scaled by a power of two (exact), so that rho^2 neither underflows nor
    overflows where it matters. Error at most ``LATLONG_UV_MAX_ERROR`` in u and v."""
    d = local
    m = wp.max(wp.max(wp.abs(d[0]), wp.abs(d[1])), wp.abs(d[2]))
    if m < 1.0e-15:
        d = d * 1.2676506e30  # 2^100: the largest component becomes at least 1.8e-15 (from 1.4e-45)
    elif m > 1.0e15:
        d = d * 7.888609e-31  # 2^-100
    ax = wp.abs(d[0])
    az = wp.abs(d[2])
    ay = wp.abs(d[1])
    lo = wp.min(ax, az)
    hi = wp.max(ax, az)
    rho = wp.sqrt(d[0] * d[0] + d[2] * d[2])
    lo2 = wp.min(rho, ay)
    hi2 = wp.max(rho, ay)
    # Selects, not branches: the octant of a random direction is unpredictable. 0 / 0 (the zero vector, the
    # poles) is discarded by the select.
    t = atan_turns(wp.where(hi > 0.0, lo / hi, 0.0))  # atan2(|x|, |z|) / (2 pi) in [0, 1/4], from its octant
    h = 2.0 * atan_turns(wp.where(hi2 > 0.0, lo2 / hi2, 0.0))  # atan2(rho, |y|) / pi in [0, 1/2]
    t = wp.where(ax > az, 0.25 - t, t)
    t = wp.where(d[2] < 0.0, 0.5 - t, t)
    u = wp.where(d[0] < 0.0, 0.5 + t, 0.5 - t)
    h = wp.where(rho > ay, 0.5 - h, h)
    h = wp.where(d[1] < 0.0, 1.0 - h, h)
    return wp.vec2(u, h)


@wp.func
def latlong_direction(cos_t: float, phi: float) -> wp.vec3:
    """The dome-frame unit direction at cos theta and phi = 2 pi u (inverse of ``latlong_uv``)."""
    sin_t = wp.sqrt(wp.max(1.0 - cos_t * cos_t, 0.0))
    # u = 0.5 - atan2(x, z) / (2 pi) means atan2(x, z) = pi - phi: x = sin(phi), z = -cos(phi).
    return wp.vec3(sin_t * wp.sin(phi), cos_t, -sin_t * wp.cos(phi))
