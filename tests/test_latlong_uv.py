"""The kernels' direction -> (u, v) of the lat-long map (``latlong.latlong_uv``, a float32 polynomial instead of
libm's atan2f/acosf) against float64 NumPy, and the texel it makes ``env_eval`` choose."""

import numpy as np
import warp as wp

from warp_ibl.lights import envmap as em
from warp_ibl.lights.latlong import LATLONG_UV_MAX_ERROR, atan_turns, direction_to_uv, latlong_uv, texel_of
from warp_ibl.scene.description import Environment
from warp_ibl.testing import envmap_batch as eb

# A texel may differ from the float64 one only where the exact (u, v) lies this close to a texel edge: the uv error
# plus the float32 rounding of u * W (half an ulp of numbers below W, relative 6e-8) and of the wrap.
TEXEL_EDGE_DISTANCE = LATLONG_UV_MAX_ERROR + 1.2e-7


@wp.kernel(enable_backward=False)
def _uv_kernel(d: wp.array(dtype=wp.vec3), out: wp.array(dtype=wp.vec2)):
    k = wp.tid()
    out[k] = latlong_uv(d[k])


@wp.kernel(enable_backward=False)
def _atan_kernel(a: wp.array(dtype=float), out: wp.array(dtype=float)):
    k = wp.tid()
    out[k] = atan_turns(a[k])


def device_uv(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    d = np.ascontiguousarray(d, dtype=np.float32).reshape(-1, 3)
    out = wp.empty(len(d), dtype=wp.vec2, device="cpu")
    wp.launch(_uv_kernel, dim=len(d), inputs=[wp.array(d, dtype=wp.vec3, device="cpu")], outputs=[out], device="cpu")
    uv = out.numpy().astype(np.float64)
    return uv[:, 0], uv[:, 1]


def hard_directions(seed=0) -> np.ndarray:
    """float32 directions where the formulas are hardest: random, the poles, the seam u = 0/1, the octant
    diagonals |x| = |z| and |y| = rho, the horizon, and denormal or tiny components."""
    rng = np.random.default_rng(seed)
    n = 200_000
    g = rng.normal(size=(n, 3))
    parts = [g / np.linalg.norm(g, axis=1, keepdims=True)]
    eps = np.float64(10.0) ** -rng.uniform(1, 44, n)  # down to denormal float32 (the smallest is 1.4e-45)
    sign = rng.choice([-1.0, 1.0], size=(n, 3))
    ones = np.ones(n)
    parts += [
        np.stack([eps * sign[:, 0], sign[:, 1] * ones, rng.uniform(-1, 1, n) * eps], 1),  # at the poles
        np.stack([eps * sign[:, 0], rng.uniform(-1, 1, n), -ones], 1),  # the seam (x -> +-0, z < 0)
        np.stack([eps * sign[:, 0], rng.uniform(-1, 1, n), ones], 1),  # u = 0.5 (x -> 0, z > 0)
        np.stack([sign[:, 0], eps * sign[:, 1], sign[:, 2] * rng.uniform(0, 1, n)], 1),  # grazing: y -> 0
        np.stack([sign[:, 0], rng.uniform(-1, 1, n), sign[:, 2] * (1 + eps * rng.uniform(-1, 1, n))], 1),  # |x|=|z|
        np.stack([sign[:, 0] * eps, sign[:, 1] * eps, sign[:, 2] * eps * rng.uniform(0, 2, n)], 1),  # all tiny
    ]
    t = rng.uniform(0, 2 * np.pi, n)  # |y| = rho: theta near pi/4 and 3pi/4
    c = np.sqrt(0.5) * (1 + 1e-6 * rng.uniform(-1, 1, n))
    parts.append(np.stack([c * np.sin(t), sign[:, 1] * np.sqrt(1 - c * c), c * np.cos(t)], 1))
    fixed = [[0, 1, 0], [0, -1, 0], [0, 0, -1], [-0.0, 0, -1], [0, 0, 1], [1, 0, 0], [-1, 0, 0], [0, 0, 0],
             [1e-45, 1, 0], [-1e-45, 0, -1], [1e-45, 0, -1], [1e-45, 1e-45, 1e-45], [1e38, 1e38, -1e38]]  # fmt: skip
    parts.append(np.array(fixed, np.float64))
    return np.concatenate(parts).astype(np.float32)


def circular_error(u: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """|u - ref| on the circle of u (u = 1 is u = 0, the seam)."""
    e = np.abs(u - ref) % 1.0
    return np.minimum(e, 1.0 - e)


def test_atan_turns_against_float64():
    a = np.linspace(0.0, 1.0, 1_000_001, dtype=np.float32)
    out = wp.empty(len(a), dtype=float, device="cpu")
    wp.launch(_atan_kernel, dim=len(a), inputs=[wp.array(a, dtype=float, device="cpu")], outputs=[out], device="cpu")
    err = np.abs(out.numpy().astype(np.float64) - np.arctan(a.astype(np.float64)) / (2 * np.pi))
    assert err.max() <= 3.2e-8, err.max()
    assert out.numpy()[0] == 0.0


def test_uv_against_float64_within_the_stated_error():
    d = hard_directions()
    u, v = device_uv(d)
    u64, v64 = direction_to_uv(d.astype(np.float64))
    assert np.all((u >= 0.0) & (u <= 1.0) & (v >= 0.0) & (v <= 1.0))
    eu, ev = circular_error(u, u64), np.abs(v - v64)
    assert eu.max() <= LATLONG_UV_MAX_ERROR, (eu.max(), d[np.argmax(eu)])
    assert ev.max() <= LATLONG_UV_MAX_ERROR, (ev.max(), d[np.argmax(ev)])


def test_special_directions_exactly():
    u, v = device_uv(np.array([[0, 1, 0], [0, -1, 0], [0, 0, -1], [1, 0, 0], [0, 0, 1], [-1, 0, 0], [0, 0, 0]]))
    np.testing.assert_array_equal(v, [0.0, 1.0, 0.5, 0.5, 0.5, 0.5, 0.0])
    np.testing.assert_array_equal(u, [0.5, 0.5, 0.0, 0.25, 0.5, 0.75, 0.5])  # the poles' u: atan2(0, 0) = 0


def test_texel_matches_float64_except_at_edges():
    """env_eval's texel (from a map whose texels hold their own indices) is texel_of's in float64, except where the
    exact (u, v) lies within TEXEL_EDGE_DISTANCE of a texel edge."""
    h, w = 512, 1024
    ii, jj = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    img = np.stack([ii + 1, jj + 1, np.ones_like(ii)], axis=-1).astype(np.float32)
    tables = em.build_env_tables(Environment(img))
    d = hard_directions(seed=1)
    rad = eb.env_radiance_numpy(tables, d)
    i_dev, j_dev = rad[:, 0].astype(np.int64) - 1, rad[:, 1].astype(np.int64) - 1
    d64 = d.astype(np.float64)
    i_ref, j_ref = texel_of(d64, w, h)
    u64, v64 = direction_to_uv(d64)
    near_u = np.abs(u64 * w - np.round(u64 * w)) <= TEXEL_EDGE_DISTANCE * w
    near_v = np.abs(v64 * h - np.round(v64 * h)) <= TEXEL_EDGE_DISTANCE * h
    bad_j = (j_dev != j_ref) & ~near_u
    bad_i = (i_dev != i_ref) & ~near_v
    assert not bad_j.any(), d[bad_j][:5]
    assert not bad_i.any(), d[bad_i][:5]
