"""Batch launchers for the UsdLux lights (``warp_ibl.lights``): their ``@wp.func``s over NumPy batches on the CPU.

For tests, chi-square checks and benchmarks; the renderer never calls these. One light (a ``LightRecord``,
e.g. ``records.pack_light(light).record``):

- ``sample_light(rec, p, u)``: its kind's own ``*_sample`` from the point p for each u (n, 2);
- ``light_pdf(rec, p, dirs)``: the pdf that sampler has of each direction, as a BSDF ray finds it (area
  lights: ``*_intersect`` then ``*_eval``; a distant cone: ``distant_eval``), with the hit distance.

A light set (``light_set.upload_lights``): ``set_sample`` (the set's NEE sample: alias pick, the kind's
sample, the pmf folded in) and ``set_seen`` (what a BSDF ray along d finds: ``hit`` for area lights and
``escaped`` for each light at infinity). Also ``alias_pick_batch`` and ``power_heuristic_batch``.

No ``from __future__ import annotations`` here: the set kernels annotate with closure variables, which Warp
must see as types, not strings.
"""

import functools

import numpy as np
import warp as wp

from ..geometry.hit import T_MISS
from ..lights.cylinder import cylinder_eval, cylinder_intersect, cylinder_sample
from ..lights.distant import delta_distant_sample, distant_eval, distant_sample
from ..lights.light import LightSample, no_light
from ..lights.light_set import LightsData, LightSetUpload, light_set_funcs
from ..lights.planar import planar_funcs, planar_intersect
from ..lights.point import point_sample
from ..lights.records import (
    KIND_CYLINDER,
    KIND_DELTA_DISTANT,
    KIND_DISK,
    KIND_DISTANT,
    KIND_POINT,
    KIND_RECT,
    KIND_SPHERE,
    LightRecord,
)
from ..lights.selection import alias_pick
from ..lights.sphere import sphere_eval, sphere_intersect, sphere_sample
from ..materials.textures import TextureData, upload_textures
from ..renderer.integrator import power_heuristic

DEVICE = "cpu"
_planar_sample, _planar_eval = planar_funcs(False)


@wp.func
def record_sample(rec: LightRecord, tex: TextureData, p: wp.vec3, u: wp.vec2) -> LightSample:
    """The sample func of the record's kind (what ``light_set`` dispatches to)."""
    if rec.kind == KIND_SPHERE:
        return sphere_sample(rec, p, u)
    if rec.kind == KIND_RECT or rec.kind == KIND_DISK:
        return _planar_sample(rec, tex, p, u)
    if rec.kind == KIND_CYLINDER:
        return cylinder_sample(rec, p, u)
    if rec.kind == KIND_DISTANT:
        return distant_sample(rec, u)
    if rec.kind == KIND_DELTA_DISTANT:
        return delta_distant_sample(rec)
    if rec.kind == KIND_POINT:
        return point_sample(rec, p)
    return no_light()


@wp.func
def record_seen(rec: LightRecord, tex: TextureData, p: wp.vec3, d: wp.vec3) -> LightSample:
    """What a ray from p along unit d finds of this light alone: ``distance`` T_MISS when it misses."""
    t = float(T_MISS)
    if rec.kind == KIND_SPHERE:
        t = sphere_intersect(rec, p, d, T_MISS)
    elif rec.kind == KIND_RECT or rec.kind == KIND_DISK:
        t = planar_intersect(rec, p, d, T_MISS)
    elif rec.kind == KIND_CYLINDER:
        t = cylinder_intersect(rec, p, d, T_MISS)
    elif rec.kind == KIND_DISTANT:
        return distant_eval(rec, d)
    s = no_light()
    if t < T_MISS:
        if rec.kind == KIND_SPHERE:
            s = sphere_eval(rec, p, d, t)
        elif rec.kind == KIND_CYLINDER:
            s = cylinder_eval(rec, p, d, t)
        else:
            s = _planar_eval(rec, tex, p, d, t)
    s.distance = t
    return s


@wp.func
def store_sample(
    s: LightSample,
    k: int,
    dirs: wp.array(dtype=wp.vec3),
    radiance: wp.array(dtype=wp.vec3),
    pdf: wp.array(dtype=float),
    distance: wp.array(dtype=float),
    delta: wp.array(dtype=wp.int32),
):
    dirs[k] = s.direction
    radiance[k] = s.radiance
    pdf[k] = s.pdf
    distance[k] = s.distance
    delta[k] = s.delta


@wp.kernel(enable_backward=False)
def _record_sample_kernel(
    rec: LightRecord,
    tex: TextureData,
    p: wp.vec3,
    u: wp.array(dtype=wp.vec2),
    dirs: wp.array(dtype=wp.vec3),
    radiance: wp.array(dtype=wp.vec3),
    pdf: wp.array(dtype=float),
    distance: wp.array(dtype=float),
    delta: wp.array(dtype=wp.int32),
):
    k = wp.tid()
    store_sample(record_sample(rec, tex, p, u[k]), k, dirs, radiance, pdf, distance, delta)


@wp.kernel(enable_backward=False)
def _record_seen_kernel(
    rec: LightRecord,
    tex: TextureData,
    p: wp.vec3,
    dirs: wp.array(dtype=wp.vec3),
    pdf: wp.array(dtype=float),
    distance: wp.array(dtype=float),
):
    k = wp.tid()
    s = record_seen(rec, tex, p, wp.normalize(dirs[k]))
    pdf[k] = s.pdf
    distance[k] = s.distance


@functools.cache
def no_textures() -> TextureData:
    """An empty texture set on the CPU (rect lights without a colour map)."""
    return upload_textures([], DEVICE)


def _vec3s(a) -> wp.array:
    return wp.array(np.ascontiguousarray(np.asarray(a, dtype=np.float32).reshape(-1, 3)), dtype=wp.vec3, device=DEVICE)


def _vec2s(a) -> wp.array:
    return wp.array(np.ascontiguousarray(np.asarray(a, dtype=np.float32).reshape(-1, 2)), dtype=wp.vec2, device=DEVICE)


def _empty(n: int, dtype) -> wp.array:
    return wp.empty(n, dtype=dtype, device=DEVICE)


def _sample_outputs(n: int) -> list:
    return [_empty(n, wp.vec3), _empty(n, wp.vec3), _empty(n, float), _empty(n, float), _empty(n, wp.int32)]


def _sample_dict(outs: list, n: int) -> dict:
    dirs, rad, pdf, dist, delta = (a.numpy() for a in outs)
    return {"dirs": dirs.reshape(n, 3), "radiance": rad.reshape(n, 3), "pdf": pdf, "distance": dist,
            "delta": delta != 0}  # fmt: skip


def sample_light(rec, p, u) -> dict:
    """The kind's sample func for each u (n, 2): dirs (n, 3), radiance (n, 3), pdf, distance, delta (n,)."""
    u_wp = _vec2s(u)
    n = u_wp.shape[0]
    outs = _sample_outputs(n)
    wp.launch(_record_sample_kernel, dim=n, inputs=[rec, no_textures(), wp.vec3(*p), u_wp], outputs=outs,
              device=DEVICE)  # fmt: skip
    return _sample_dict(outs, n)


def light_pdf(rec, p, dirs) -> tuple[np.ndarray, np.ndarray]:
    """(pdf (n,), distance (n,)) of directions (n, 3) from p as a ray finds the light (T_MISS: missed)."""
    d_wp = _vec3s(dirs)
    n = d_wp.shape[0]
    pdf, dist = _empty(n, float), _empty(n, float)
    wp.launch(_record_seen_kernel, dim=n, inputs=[rec, no_textures(), wp.vec3(*p), d_wp], outputs=[pdf, dist],
              device=DEVICE)  # fmt: skip
    return pdf.numpy(), dist.numpy()


# ---------------------------------------------------------------------------------------------
# A light set
# ---------------------------------------------------------------------------------------------


@functools.cache
def _set_kernels(key):
    """(sample, seen) kernels for a ``LightSetKey``."""
    sample, escaped, hit, _occluded = light_set_funcs(key)

    @wp.kernel(enable_backward=False, module="unique")
    def sample_kernel(
        ls: LightsData,
        tex: TextureData,
        p: wp.vec3,
        u_select: wp.array(dtype=float),
        u: wp.array(dtype=wp.vec2),
        dirs: wp.array(dtype=wp.vec3),
        radiance: wp.array(dtype=wp.vec3),
        pdf: wp.array(dtype=float),
        distance: wp.array(dtype=float),
        delta: wp.array(dtype=wp.int32),
        light: wp.array(dtype=wp.int32),
    ):
        k = wp.tid()
        s = sample(ls, tex, p, u_select[k], u[k])
        store_sample(s, k, dirs, radiance, pdf, distance, delta)
        light[k] = s.light

    @wp.kernel(enable_backward=False, module="unique")
    def seen_kernel(
        ls: LightsData,
        tex: TextureData,
        p: wp.vec3,
        dirs: wp.array(dtype=wp.vec3),
        hit_pdf: wp.array(dtype=float),
        hit_distance: wp.array(dtype=float),
        escaped_pdf: wp.array2d(dtype=float),
    ):
        k = wp.tid()
        d = wp.normalize(dirs[k])
        h = hit(ls, tex, p, d, T_MISS)
        hit_pdf[k] = h.pdf
        hit_distance[k] = h.distance
        for j in range(ls.escaped_count):
            escaped_pdf[k, j] = escaped(ls, j, d).pdf

    return sample_kernel, seen_kernel


def set_sample(upload: LightSetUpload, p, u_select, u) -> dict:
    """The set's NEE sample for each (u_select (n,), u (n, 2)): ``sample_light``'s dict plus ``light`` (n,)."""
    u_wp = _vec2s(u)
    n = u_wp.shape[0]
    us = wp.array(np.asarray(u_select, dtype=np.float32).reshape(n), dtype=float, device=DEVICE)
    outs = _sample_outputs(n)
    light = _empty(n, wp.int32)
    wp.launch(_set_kernels(upload.key)[0], dim=n, inputs=[upload.data, no_textures(), wp.vec3(*p), us, u_wp],
              outputs=[*outs, light], device=DEVICE)  # fmt: skip
    out = _sample_dict(outs, n)
    out["light"] = light.numpy()
    return out


def set_seen(upload: LightSetUpload, p, dirs) -> dict:
    """What BSDF rays from p along dirs (n, 3) find, pdfs with the selection pmf (what MIS weighs with):

    hit_pdf, hit_distance (n,) of the nearest area light (T_MISS: none); escaped_pdf (n, escaped_count) of
    each light at infinity, in ``escaped``'s order; escaped_slots: their indices in the set."""
    d_wp = _vec3s(dirs)
    n = d_wp.shape[0]
    data = upload.data
    count = int(data.escaped_count)
    hit_pdf, hit_dist = _empty(n, float), _empty(n, float)
    esc = wp.zeros((n, max(count, 1)), dtype=float, device=DEVICE)
    wp.launch(_set_kernels(upload.key)[1], dim=n, inputs=[data, no_textures(), wp.vec3(*p), d_wp],
              outputs=[hit_pdf, hit_dist, esc], device=DEVICE)  # fmt: skip
    slots = ([int(data.env_slot)] if data.env_slot >= 0 else []) + [int(i) for i in data.cones.numpy()]
    return {"hit_pdf": hit_pdf.numpy(), "hit_distance": hit_dist.numpy(), "escaped_pdf": esc.numpy()[:, :count],
            "escaped_slots": np.array(slots[:count], dtype=np.int64)}  # fmt: skip


# ---------------------------------------------------------------------------------------------
# Selection and MIS
# ---------------------------------------------------------------------------------------------


@wp.kernel(enable_backward=False)
def _alias_kernel(
    prob: wp.array(dtype=float),
    alias: wp.array(dtype=wp.int32),
    u: wp.array(dtype=float),
    out: wp.array(dtype=wp.int32),
):
    k = wp.tid()
    out[k] = alias_pick(prob, alias, u[k])


def alias_pick_batch(prob, alias, u) -> np.ndarray:
    """``alias_pick`` for each u in [0, 1) (n,): the picked slots (n,)."""
    u = np.asarray(u, dtype=np.float32).ravel()
    out = _empty(len(u), wp.int32)
    wp.launch(_alias_kernel, dim=len(u), device=DEVICE, outputs=[out], inputs=[
        wp.array(np.asarray(prob, dtype=np.float32), dtype=float, device=DEVICE),
        wp.array(np.asarray(alias, dtype=np.int32), dtype=wp.int32, device=DEVICE),
        wp.array(u, dtype=float, device=DEVICE)])  # fmt: skip
    return out.numpy()


@wp.kernel(enable_backward=False)
def _power_heuristic_kernel(a: wp.array(dtype=float), b: wp.array(dtype=float), out: wp.array(dtype=float)):
    k = wp.tid()
    out[k] = power_heuristic(a[k], b[k])


def power_heuristic_batch(a, b) -> np.ndarray:
    """The integrator's ``power_heuristic(a, b)`` = a^2 / (a^2 + b^2), elementwise over (n,) float32."""
    a = np.asarray(a, dtype=np.float32).ravel()
    b = np.asarray(b, dtype=np.float32).ravel()
    out = _empty(len(a), float)
    wp.launch(_power_heuristic_kernel, dim=len(a), device=DEVICE, outputs=[out],
              inputs=[wp.array(a, dtype=float, device=DEVICE), wp.array(b, dtype=float, device=DEVICE)])  # fmt: skip
    return out.numpy()
