"""Batch launchers for ``warp_ibl.lights.envmap``: its ``@wp.func``s run over NumPy batches on the CPU.

For tests, chi-square checks and benchmarks; the renderer never calls these. Each helper takes the map as
``EnvTables``, ``EnvData`` or an ``Environment`` (tables are built and uploaded to the CPU, the last upload
cached), launches one kernel, and returns NumPy arrays.

No ``from __future__ import annotations`` here: ``_sampler_kernel`` annotates its kernel with closure variables,
which Warp must see as types, not strings.
"""

import numpy as np
import warp as wp

from ..lights.envmap import (
    LIGHT_POOL_SIZE,
    EnvData,
    EnvTables,
    build_env_tables,
    env_eval,
    env_sample,
    fill_light_pool,
    pooled_sample,
    upload_env,
)
from ..scene.description import Environment


def _sampler_kernel(source_type, u_type, sample):
    """A kernel writing ``sample(source, u[k]) -> EnvSample`` to (dirs, radiance, pdf) for each k."""

    @wp.kernel(enable_backward=False, module="unique")
    def kernel(
        source: source_type,
        u: wp.array(dtype=u_type),
        dirs: wp.array(dtype=wp.vec3),
        radiance: wp.array(dtype=wp.vec3),
        pdf: wp.array(dtype=float),
    ):
        k = wp.tid()
        s = sample(source, u[k])
        dirs[k] = s.direction
        radiance[k] = s.radiance
        pdf[k] = s.pdf

    return kernel


_sample_kernel = _sampler_kernel(EnvData, wp.vec2, env_sample)
_pooled_kernel = _sampler_kernel(wp.array(dtype=wp.vec4), wp.vec2, pooled_sample)


@wp.kernel(enable_backward=False)
def _eval_kernel(
    env: EnvData,
    dirs: wp.array(dtype=wp.vec3),
    radiance: wp.array(dtype=wp.vec3),
    pdf: wp.array(dtype=float),
):
    k = wp.tid()
    s = env_eval(env, dirs[k])
    radiance[k] = s.radiance
    pdf[k] = s.pdf


def _as_data(env) -> EnvData:
    if isinstance(env, EnvTables):
        return _upload_cpu_cached(env)
    if isinstance(env, Environment):
        return _upload_cpu_cached(build_env_tables(env))
    if isinstance(env, EnvData.cls):  # a wp.struct is not a Python type; its instances are of .cls
        return env
    raise TypeError(f"expected EnvTables, EnvData or Environment, got {type(env).__name__}")


_last_upload: list = []  # (tables, data): re-uploading the same tables for every batch call is wasteful


def _upload_cpu_cached(tables: EnvTables) -> EnvData:
    if _last_upload and _last_upload[0][0] is tables:
        return _last_upload[0][1]
    data = upload_env(tables, "cpu")
    _last_upload[:] = [(tables, data)]
    return data


def _device_of(data: EnvData):
    return data.texels.device


def _run_sampler(kernel, source, u: wp.array) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Launch a batch sampler kernel (source, u) -> (dirs, radiance, pdf) and return NumPy arrays."""
    n, dev = u.shape[0], u.device
    dirs = wp.empty(n, dtype=wp.vec3, device=dev)
    rad = wp.empty(n, dtype=wp.vec3, device=dev)
    pdf = wp.empty(n, dtype=float, device=dev)
    if n:
        wp.launch(kernel, dim=n, inputs=[source, u], outputs=[dirs, rad, pdf], device=dev)
    return dirs.numpy().reshape(n, 3), rad.numpy().reshape(n, 3), pdf.numpy()


def sample_env(env, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Run ``env_sample`` on n points u (n, 2) in [0, 1)^2: (dirs (n, 3), radiance (n, 3), pdf (n,))."""
    data = _as_data(env)
    u = np.ascontiguousarray(u, dtype=np.float32).reshape(-1, 2)
    return _run_sampler(_sample_kernel, data, wp.array(u, dtype=wp.vec2, device=_device_of(data)))


def env_eval_numpy(env, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``env_eval`` for world directions dirs (n, 3): (radiance (n, 3), pdf (n,)) from one lookup each."""
    data = _as_data(env)
    dev = _device_of(data)
    dirs = np.ascontiguousarray(dirs, dtype=np.float32).reshape(-1, 3)
    n = len(dirs)
    d_wp = wp.array(dirs, dtype=wp.vec3, device=dev)
    rad = wp.empty(n, dtype=wp.vec3, device=dev)
    pdf = wp.empty(n, dtype=float, device=dev)
    if n:
        wp.launch(_eval_kernel, dim=n, inputs=[data, d_wp], outputs=[rad, pdf], device=dev)
    return rad.numpy().reshape(n, 3), pdf.numpy()


def env_pdf_numpy(env, dirs: np.ndarray) -> np.ndarray:
    """``env_pdf`` for world directions dirs (n, 3): (n,) float32."""
    return env_eval_numpy(env, dirs)[1]


def env_radiance_numpy(env, dirs: np.ndarray) -> np.ndarray:
    """``env_radiance`` for world directions dirs (n, 3): (n, 3) float32."""
    return env_eval_numpy(env, dirs)[0]


def light_pool(env, seed: int, size: int = LIGHT_POOL_SIZE) -> wp.array:
    """A filled light pool (CPU) for the environment, as the renderer makes one per pass."""
    data = _as_data(env)
    pool = wp.empty(2 * size, dtype=wp.vec4, device=_device_of(data))
    wp.launch(fill_light_pool, dim=size, inputs=[data, int(seed), pool], device=_device_of(data))
    return pool


def light_pool_numpy(pool: wp.array) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The entries of a pool: (dirs (K, 3), radiance (K, 3), pdf (K,))."""
    a = pool.numpy().reshape(-1, 2, 4)
    return a[:, 0, :3].copy(), a[:, 1, :3].copy(), a[:, 0, 3].copy()


def pooled_sample_numpy(pool: wp.array, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``pooled_sample`` for each row u of (m, 2) in [0, 1)^2: (dirs, radiance, pdf)."""
    u = np.ascontiguousarray(u, dtype=np.float32).reshape(-1, 2)
    return _run_sampler(_pooled_kernel, pool, wp.array(u, dtype=wp.vec2, device=pool.device))
