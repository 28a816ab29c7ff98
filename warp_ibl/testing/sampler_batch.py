"""Batch launcher for ``warp_ibl.renderer.sobol``: points of many (pixel, pair, index) triples as NumPy."""

import numpy as np
import warp as wp

from ..renderer.sobol import pixel_seed, sobol_2d, sobol_dim1_reversed


@wp.kernel(enable_backward=False)
def _sobol_kernel(
    seed: int,
    pixel: wp.array(dtype=int),
    pair: wp.array(dtype=int),
    index: wp.array(dtype=int),
    out: wp.array(dtype=wp.vec2),
):
    i = wp.tid()
    out[i] = sobol_2d(pixel_seed(seed, pixel[i]), pair[i], index[i])


def sobol_batch(seed: int, pixel, pair, index, device=None) -> np.ndarray:
    """``sobol_2d`` for the broadcast (pixel, pair, index) arrays; returns (..., 2) float32."""
    p, d, k = np.broadcast_arrays(np.asarray(pixel), np.asarray(pair), np.asarray(index))
    shape = p.shape
    args = [wp.array(np.ascontiguousarray(a.reshape(-1), dtype=np.int32), dtype=int, device=device) for a in (p, d, k)]
    out = wp.empty(p.size, dtype=wp.vec2, device=device)
    wp.launch(_sobol_kernel, dim=p.size, inputs=[int(seed), *args, out], device=device)
    return out.numpy().reshape(*shape, 2)


@wp.kernel(enable_backward=False)
def _dim1_kernel(index: wp.array(dtype=wp.uint32), out: wp.array(dtype=wp.uint32)):
    i = wp.tid()
    out[i] = sobol_dim1_reversed(index[i])


def sobol_dim1_batch(index, device=None) -> np.ndarray:
    """``sobol_dim1_reversed`` of each 32-bit index (uint32 array in, uint32 array out)."""
    idx = wp.array(np.ascontiguousarray(index, dtype=np.uint32).reshape(-1), dtype=wp.uint32, device=device)
    out = wp.empty(idx.shape[0], dtype=wp.uint32, device=device)
    wp.launch(_dim1_kernel, dim=idx.shape[0], inputs=[idx, out], device=device)
    return out.numpy()
