"""Batch ray queries for the geometry tests: any (intersect, occluded) pair of Hit funcs over arrays of rays.

No ``from __future__ import annotations`` here: the kernel's first argument is annotated with a closure
variable (the data struct), which Warp must see as a type, not a string.
"""

import numpy as np
import warp as wp

NO_HIT = 1.0e30  # the t of a miss in the (t, u, v, face) records below


@wp.kernel(enable_backward=False)
def mesh_query_closest(
    m: wp.uint64, o: wp.array(dtype=wp.vec3), d: wp.array(dtype=wp.vec3), out: wp.array(dtype=wp.vec4)
):
    """Warp's own ``mesh_query_ray`` per ray as (t, u, v, face), (NO_HIT, 0, 0, -1) on a miss: the reference the
    4-wide BVH (geometry.mesh_bvh) is checked and timed against."""
    i = wp.tid()
    q = wp.mesh_query_ray(m, o[i], d[i], NO_HIT)
    out[i] = wp.vec4(NO_HIT, 0.0, 0.0, -1.0)
    if q.result:
        out[i] = wp.vec4(q.t, q.u, q.v, float(q.face))


def query_kernel(data_type, intersect, occluded):
    """A kernel running ``intersect(data, ro, rd, t_max) -> Hit`` and ``occluded(...) -> bool`` per ray."""

    @wp.kernel(enable_backward=False, module="unique")
    def trace_kernel(
        data: data_type,
        ro: wp.array(dtype=wp.vec3),
        rd: wp.array(dtype=wp.vec3),
        t_max: wp.array(dtype=float),
        t_out: wp.array(dtype=float),
        n_out: wp.array(dtype=wp.vec3),
        g_out: wp.array(dtype=wp.vec3),
        uv_out: wp.array(dtype=wp.vec2),
        mat_out: wp.array(dtype=int),
        occ_out: wp.array(dtype=int),
    ):
        i = wp.tid()
        h = intersect(data, ro[i], rd[i], t_max[i])
        t_out[i] = h.t
        n_out[i] = h.normal
        g_out[i] = h.geo_normal
        uv_out[i] = h.uv
        mat_out[i] = h.material
        occ_out[i] = wp.where(occluded(data, ro[i], rd[i], t_max[i]), 1, 0)

    return trace_kernel


def run_queries(kernel, data, ro, rd, t_max) -> dict:
    """Launch a query_kernel on rays (n, 3): dict of NumPy arrays t, n, g, uv, mat, occ."""
    n = len(ro)
    tm = np.broadcast_to(np.asarray(t_max, dtype=np.float32), (n,)).copy()
    out = {
        "t": wp.zeros(n, dtype=float),
        "n": wp.zeros(n, dtype=wp.vec3),
        "g": wp.zeros(n, dtype=wp.vec3),
        "uv": wp.zeros(n, dtype=wp.vec2),
        "mat": wp.zeros(n, dtype=int),
        "occ": wp.zeros(n, dtype=int),
    }
    wp.launch(
        kernel,
        n,
        inputs=[
            data,
            wp.array(np.asarray(ro, np.float32), dtype=wp.vec3),
            wp.array(np.asarray(rd, np.float32), dtype=wp.vec3),
            wp.array(tm, dtype=float),
        ],
        outputs=list(out.values()),
    )
    return {k: v.numpy() for k, v in out.items()}
