"""Batch launchers for ``warp_ibl.materials.textures``: its ``@wp.func``s run over NumPy batches.

For tests, chi-square checks and benchmarks; the renderer never calls these. Each helper launches one kernel
on ``device`` (None: Warp's default device) and returns NumPy arrays.
"""

import numpy as np
import warp as wp

from ..materials.preview_surface import MaterialRecord
from ..materials.textures import TextureData, opacity_at, surface_at, texture_sample


@wp.kernel(enable_backward=False)
def _texture_sample_kernel(
    tex: TextureData, index: wp.array(dtype=int), uv: wp.array(dtype=wp.vec2), out: wp.array(dtype=wp.vec4)
):
    i = wp.tid()
    out[i] = texture_sample(tex, index[i], uv[i])


@wp.kernel(enable_backward=False)
def _surface_at_kernel(
    materials: wp.array(dtype=MaterialRecord),
    tex: TextureData,
    material: wp.array(dtype=int),
    uv: wp.array(dtype=wp.vec2),
    base_out: wp.array(dtype=wp.vec3),
    scalars_out: wp.array(dtype=wp.vec3),  # metallic, alpha, ior
    emission_out: wp.array(dtype=wp.vec3),
):
    i = wp.tid()
    s = surface_at(materials, tex, material[i], uv[i])
    base_out[i] = s.base_color
    scalars_out[i] = wp.vec3(s.metallic, s.alpha, s.ior)
    emission_out[i] = s.emission


@wp.kernel(enable_backward=False)
def _opacity_at_kernel(
    materials: wp.array(dtype=MaterialRecord),
    tex: TextureData,
    material: wp.array(dtype=int),
    uv: wp.array(dtype=wp.vec2),
    out: wp.array(dtype=float),
):
    i = wp.tid()
    out[i] = opacity_at(materials, tex, material[i], uv[i])


def texture_sample_batch(tex: TextureData, index, uv, device=None) -> np.ndarray:
    """texture_sample for each row of uv (m, 2); index is an int or (m,) ints. Returns (m, 4)."""
    uv = np.ascontiguousarray(np.asarray(uv, dtype=np.float32).reshape(-1, 2))
    m = len(uv)
    idx = np.ascontiguousarray(np.broadcast_to(np.asarray(index, dtype=np.int32), (m,)))
    out = wp.empty(m, dtype=wp.vec4, device=device)
    wp.launch(
        _texture_sample_kernel,
        dim=m,
        inputs=[tex, wp.array(idx, dtype=int, device=device), wp.array(uv, dtype=wp.vec2, device=device), out],
        device=device,
    )
    return out.numpy()


def surface_at_batch(materials: wp.array, tex: TextureData, material, uv, device=None) -> dict:
    """surface_at for each row of uv; returns base_color (m, 3), metallic, alpha, ior (m,), emission (m, 3)."""
    uv = np.ascontiguousarray(np.asarray(uv, dtype=np.float32).reshape(-1, 2))
    m = len(uv)
    mat = np.ascontiguousarray(np.broadcast_to(np.asarray(material, dtype=np.int32), (m,)))
    base = wp.empty(m, dtype=wp.vec3, device=device)
    sc = wp.empty(m, dtype=wp.vec3, device=device)
    emission = wp.empty(m, dtype=wp.vec3, device=device)
    wp.launch(
        _surface_at_kernel,
        dim=m,
        inputs=[
            materials,
            tex,
            wp.array(mat, dtype=int, device=device),
            wp.array(uv, dtype=wp.vec2, device=device),
            base,
            sc,
            emission,
        ],
        device=device,
    )
    s = sc.numpy()
    return {
        "base_color": base.numpy(),
        "metallic": s[:, 0],
        "alpha": s[:, 1],
        "ior": s[:, 2],
        "emission": emission.numpy(),
    }


def opacity_at_batch(materials: wp.array, tex: TextureData, material, uv, device=None) -> np.ndarray:
    """opacity_at for each row of uv (the alpha test's coverage); returns (m,)."""
    uv = np.ascontiguousarray(np.asarray(uv, dtype=np.float32).reshape(-1, 2))
    m = len(uv)
    mat = np.ascontiguousarray(np.broadcast_to(np.asarray(material, dtype=np.int32), (m,)))
    out = wp.empty(m, dtype=float, device=device)
    args = [wp.array(mat, dtype=int, device=device), wp.array(uv, dtype=wp.vec2, device=device), out]
    wp.launch(_opacity_at_kernel, dim=m, inputs=[materials, tex, *args], device=device)
    return out.numpy()
