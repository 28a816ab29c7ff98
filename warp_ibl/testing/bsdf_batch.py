"""Batch launchers for ``warp_ibl.materials.bsdf`` and ``.sampling``: their ``@wp.func``s over NumPy batches.

For tests, chi-square checks and benchmarks; the renderer never calls these. Each helper launches one kernel
on ``device`` (the CPU by default) and returns NumPy arrays. Build the material with
``bsdf.make_surface_params``. A material with a clear coat (``coat > 0``) runs the ``bsdf_funcs(True)``
variants, as a render of a scene with a coat does; ``coat=True`` forces them for any material. A thin-walled
material (``thin_walled=True``) runs the thin-slab wrappers (``materials.thin_walled``), as its render does.
"""

import functools

import numpy as np
import warp as wp

from ..materials.bsdf import SurfaceParams, bsdf_funcs
from ..materials.sampling import cosine_hemisphere_pdf, ggx_vndf_pdf, sample_cosine_hemisphere, sample_ggx_vndf

# ---------------------------------------------------------------------------------------------
# The full BSDF (world space)
# ---------------------------------------------------------------------------------------------


@functools.cache
def _bsdf_kernels(coat: bool, thin_walled: bool = False):
    """(sample kernel, eval/pdf kernel) over the plain or the clear-coat (and thin-walled) BSDF functions."""
    bsdf_eval_pdf, bsdf_sample, _ = bsdf_funcs(coat, thin_walled)

    @wp.kernel(enable_backward=False, module="unique")
    def sample_kernel(
        s: SurfaceParams,
        n: wp.array(dtype=wp.vec3),
        wo: wp.array(dtype=wp.vec3),
        u: wp.array(dtype=wp.vec3),
        wi_out: wp.array(dtype=wp.vec3),
        weight_out: wp.array(dtype=wp.vec3),
        pdf_out: wp.array(dtype=float),
        flags_out: wp.array(dtype=wp.vec2i),
    ):
        i = wp.tid()
        r = bsdf_sample(s, n[i], wo[i], u[i])
        wi_out[i] = r.wi
        weight_out[i] = r.weight
        pdf_out[i] = r.pdf
        flags_out[i] = wp.vec2i(r.valid, r.delta)

    @wp.kernel(enable_backward=False, module="unique")
    def eval_pdf_kernel(
        s: SurfaceParams,
        n: wp.array(dtype=wp.vec3),
        wo: wp.array(dtype=wp.vec3),
        wi: wp.array(dtype=wp.vec3),
        f_out: wp.array(dtype=wp.vec3),
        pdf_out: wp.array(dtype=float),
    ):
        i = wp.tid()
        f, pdf = bsdf_eval_pdf(s, n[i], wo[i], wi[i])
        f_out[i] = f
        pdf_out[i] = pdf

    return sample_kernel, eval_pdf_kernel


def _kernels_for(s: SurfaceParams, coat) -> tuple:
    return _bsdf_kernels(bool(s.coat > 0.0) if coat is None else bool(coat), bool(s.thin_walled))


def _broadcast_vec3(count: int, *arrays) -> list[np.ndarray]:
    out = []
    for a in arrays:
        a = np.asarray(a, dtype=np.float32)
        out.append(np.ascontiguousarray(np.broadcast_to(a, (count, 3))))
    return out


def sample_batch(s: SurfaceParams, n, wo, u, device="cpu", coat=None) -> dict:
    """bsdf_sample for each row of u (m, 3); n and wo broadcast to (m, 3).

    Returns a dict of NumPy arrays: wi (m, 3), weight (m, 3), pdf (m,), valid (m,) bool, delta (m,) bool.
    """
    u = np.asarray(u, dtype=np.float32).reshape(-1, 3)
    m = len(u)
    n, wo = _broadcast_vec3(m, n, wo)
    args = [wp.array(a, dtype=wp.vec3, device=device) for a in (n, wo, u)]
    wi_out = wp.empty(m, dtype=wp.vec3, device=device)
    weight_out = wp.empty(m, dtype=wp.vec3, device=device)
    pdf_out = wp.empty(m, dtype=float, device=device)
    flags_out = wp.empty(m, dtype=wp.vec2i, device=device)
    wp.launch(_kernels_for(s, coat)[0], dim=m, inputs=[s, *args, wi_out, weight_out, pdf_out, flags_out], device=device)
    flags = flags_out.numpy()
    return {
        "wi": wi_out.numpy(),
        "weight": weight_out.numpy(),
        "pdf": pdf_out.numpy(),
        "valid": flags[:, 0] != 0,
        "delta": flags[:, 1] != 0,
    }


def eval_pdf_batch(s: SurfaceParams, n, wo, wi, device="cpu", coat=None) -> tuple[np.ndarray, np.ndarray]:
    """bsdf_eval (m, 3) and bsdf_pdf (m,) for each row of wi (m, 3); n and wo broadcast to (m, 3)."""
    wi = np.asarray(wi, dtype=np.float32).reshape(-1, 3)
    m = len(wi)
    n, wo = _broadcast_vec3(m, n, wo)
    args = [wp.array(a, dtype=wp.vec3, device=device) for a in (n, wo, wi)]
    f_out = wp.empty(m, dtype=wp.vec3, device=device)
    pdf_out = wp.empty(m, dtype=float, device=device)
    wp.launch(_kernels_for(s, coat)[1], dim=m, inputs=[s, *args, f_out, pdf_out], device=device)
    return f_out.numpy(), pdf_out.numpy()


def eval_batch(s: SurfaceParams, n, wo, wi, device="cpu") -> np.ndarray:
    """bsdf_eval (f |cos_i|) for each row of wi; see eval_pdf_batch."""
    return eval_pdf_batch(s, n, wo, wi, device)[0]


def pdf_batch(s: SurfaceParams, n, wo, wi, device="cpu") -> np.ndarray:
    """bsdf_pdf for each row of wi; see eval_pdf_batch."""
    return eval_pdf_batch(s, n, wo, wi, device)[1]


# ---------------------------------------------------------------------------------------------
# The raw samplers of sampling.py (local frame, +Z up)
# ---------------------------------------------------------------------------------------------

SAMPLER_COSINE = 0
SAMPLER_VNDF = 1


@wp.kernel(enable_backward=False)
def _primitive_kernel(
    kind: int,
    alpha: float,
    wo: wp.vec3,
    u: wp.array(dtype=wp.vec2),
    out: wp.array(dtype=wp.vec3),
    pdf_out: wp.array(dtype=float),
):
    i = wp.tid()
    if kind == 0:  # SAMPLER_COSINE
        w = sample_cosine_hemisphere(u[i])
        out[i] = w
        pdf_out[i] = cosine_hemisphere_pdf(w[2])
    else:
        h = sample_ggx_vndf(wo, alpha, u[i])
        out[i] = h
        pdf_out[i] = ggx_vndf_pdf(wo, h, alpha)


def sample_primitive_batch(kind: int, u, wo=(0.0, 0.0, 1.0), alpha: float = 1.0, device="cpu"):
    """Run a raw sampler on u (m, 2): SAMPLER_COSINE -> directions, SAMPLER_VNDF -> microfacet normals.

    Returns (directions (m, 3), their pdf (m,)) as NumPy arrays; local frame, +Z up.
    """
    u = np.ascontiguousarray(np.asarray(u, dtype=np.float32).reshape(-1, 2))
    m = len(u)
    out = wp.empty(m, dtype=wp.vec3, device=device)
    pdf = wp.empty(m, dtype=float, device=device)
    wp.launch(
        _primitive_kernel,
        dim=m,
        inputs=[int(kind), float(alpha), wp.vec3(*wo), wp.array(u, dtype=wp.vec2, device=device), out, pdf],
        device=device,
    )
    return out.numpy(), pdf.numpy()


@wp.kernel(enable_backward=False)
def _vndf_pdf_kernel(alpha: float, wo: wp.vec3, h: wp.array(dtype=wp.vec3), out: wp.array(dtype=float)):
    i = wp.tid()
    out[i] = ggx_vndf_pdf(wo, h[i], alpha)


def vndf_pdf_batch(wo, h, alpha: float, device="cpu"):
    """ggx_vndf_pdf(wo, h, alpha) for each row of h (m, 3), as NumPy."""
    h = np.ascontiguousarray(np.asarray(h, dtype=np.float32).reshape(-1, 3))
    out = wp.empty(len(h), dtype=float, device=device)
    wp.launch(
        _vndf_pdf_kernel,
        dim=len(h),
        inputs=[float(alpha), wp.vec3(*wo), wp.array(h, dtype=wp.vec3, device=device), out],
        device=device,
    )
    return out.numpy()
