"""The scene's lights as one set: selection, sampling, and what rays that leave or hit lights see.

The set holds the environment (a DomeLight or the built-in sky, when the scene has one) and the UsdLux
lights (``lights.records``). Next-event estimation picks one light with the alias table (``selection``:
half by estimated power, the environment weighted by its integrated radiance, half uniform) and samples it
(``sphere``, ``planar``, ``cylinder``, ``distant``, ``point``; the environment through ``environment``); the
returned pdf is the light's solid-angle pdf times its selection probability, and MIS weighs a BSDF-sampled
ray that reaches a light with exactly that product (``escaped`` for lights at infinity, ``hit_eval`` for
area lights, which rays hit: they are opaque, visible emitters). Delta lights are reached by NEE alone.

Everything is specialized with ``wp.static`` to the kinds a scene has: a scene lit by its environment alone
compiles no selection and no light geometry, exactly as before lights existed.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, replace

import numpy as np
import warp as wp

from ..geometry.hit import T_MISS
from ..materials.textures import TextureData
from ..scene.description import Scene
from .cylinder import cylinder_eval, cylinder_intersect, cylinder_sample
from .default_env import make_default_environment
from .distant import delta_distant_sample, distant_eval, distant_sample
from .environment import EnvironmentData, EnvironmentOptions, environment_funcs, upload_environment_light
from .light import LightSample, no_light
from .planar import planar_funcs, planar_intersect
from .point import point_sample
from .records import (
    AREA_KINDS,
    KIND_CYLINDER,
    KIND_DELTA_DISTANT,
    KIND_DISK,
    KIND_DISTANT,
    KIND_ENVIRONMENT,
    KIND_POINT,
    KIND_RECT,
    KIND_SPHERE,
    LightRecord,
    pack_light,
)
from .selection import alias_pick, build_alias, selection_weights
from .sphere import sphere_eval, sphere_intersect, sphere_sample

SHADOW_T_SCALE = 0.9999  # shadow rays to a light stop this fraction of the way: never on the light itself


@wp.struct
class LightsData:
    records: wp.array(dtype=LightRecord)  # (N,) the lights; the environment's slot has kind ENVIRONMENT
    pmf: wp.array(dtype=float)  # (N,) selection probabilities
    alias_prob: wp.array(dtype=float)
    alias_index: wp.array(dtype=wp.int32)
    environment: EnvironmentData  # read only where a record has kind ENVIRONMENT
    env_slot: int  # the environment's index in records, -1 without one
    cones: wp.array(dtype=wp.int32)  # indices of distant lights with an extent (escaping rays can see them)
    escaped_count: int  # lights an escaping ray can see: the environment (first), then the cones
    area_bvh: wp.uint64  # BVH over the area lights' boxes (item k is record area_index[k]); 0 without any
    area_index: wp.array(dtype=wp.int32)


@dataclass(frozen=True)
class LightSetKey:
    """What the light code is specialized to."""

    kinds: tuple[int, ...]  # record kinds present, ascending
    environment: EnvironmentOptions | None  # None: no environment
    multiple: bool  # more than one light: NEE selects
    textured: bool  # a rect light with a colour map


@dataclass
class LightSetUpload:
    data: LightsData
    key: LightSetKey
    warnings: list[str]
    count: int
    keep_alive: list
    environment_footprint: int = 0  # bytes env_sample keeps reading (envmap.sampling_footprint); 0: no map


def _scene_radius(bounds) -> float:
    lo, hi = (np.asarray(b, dtype=np.float64) for b in bounds)
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        return 1.0
    return max(0.5 * float(np.linalg.norm(hi - lo)), 1.0e-3)


def upload_lights(scene: Scene, device, options: EnvironmentOptions, bounds) -> LightSetUpload:
    """Pack and upload the scene's lights; ``bounds`` (the geometry's world box) sizes the lights at infinity
    for selection. Without any light, the built-in sky lights the scene (``Scene``'s rule)."""
    warnings: list[str] = []
    records, powers, kinds, boxes, area_slots, cones = [], [], set(), [], [], []
    radius = _scene_radius(bounds)
    cross_section = np.pi * radius * radius
    for light in scene.lights:
        packed = pack_light(light, len(scene.textures))
        if packed is None:
            warnings.append(f"light {light.name or light.kind}: it emits nothing (zero intensity or size): ignored")
            continue
        warnings += packed.warnings
        slot = len(records)
        records.append(packed.record)
        powers.append(packed.power * (cross_section if packed.at_infinity else 1.0))
        kinds.add(packed.kind)
        if packed.kind in AREA_KINDS:
            area_slots.append(slot)
            boxes.append(packed.bounds)
        if packed.kind == KIND_DISTANT:
            cones.append(slot)
    environment = scene.environment
    if environment is None and not scene.lights:
        environment = make_default_environment()
    env_data = EnvironmentData()
    env_slot = -1
    env_options = None
    footprint = 0
    if environment is not None:
        env = upload_environment_light(environment, device, options)
        warnings += env.warnings
        env_data = env.data
        env_options = options
        footprint = env.sampling_footprint
        env_slot = len(records)
        rec = LightRecord()
        rec.kind = KIND_ENVIRONMENT
        rec.texture = -1
        records.append(rec)
        # Irradiance of the map on a plane, for a uniform map exactly (integral / 4 = pi L), times pi R^2.
        powers.append(env.radiance_integral_luminance / 4.0 * cross_section)
        kinds.add(KIND_ENVIRONMENT)
    if not records:
        warnings.append("the scene has no light that emits: the image is black")
        rec = LightRecord()
        rec.kind = KIND_POINT  # a zero-intensity stand-in keeps the tables non-empty
        rec.texture = -1
        records.append(rec)
        powers.append(0.0)
        kinds.add(KIND_POINT)
    pmf, prob, alias = build_alias(selection_weights(powers))
    data = LightsData()
    data.records = wp.array(records, dtype=LightRecord, device=device)
    data.pmf = wp.array(pmf, dtype=float, device=device)
    data.alias_prob = wp.array(prob, dtype=float, device=device)
    data.alias_index = wp.array(alias, dtype=wp.int32, device=device)
    data.environment = env_data
    data.env_slot = env_slot
    data.cones = wp.array(np.asarray(cones or [0], dtype=np.int32), dtype=wp.int32, device=device)
    data.escaped_count = (1 if env_slot >= 0 else 0) + len(cones)
    keep_alive = []
    data.area_bvh = wp.uint64(0)
    if area_slots:
        lo = np.array([b[0] for b in boxes], dtype=np.float32)
        hi = np.array([b[1] for b in boxes], dtype=np.float32)
        pad = 1.0e-4 * (np.abs(lo).max(axis=1, keepdims=True) + np.abs(hi).max(axis=1, keepdims=True)) + 1.0e-6
        bvh = wp.Bvh(wp.array(lo - pad, dtype=wp.vec3, device=device), wp.array(hi + pad, dtype=wp.vec3, device=device))
        keep_alive.append(bvh)
        data.area_bvh = bvh.id
    data.area_index = wp.array(np.asarray(area_slots or [0], dtype=np.int32), dtype=wp.int32, device=device)
    textured = any(int(r.texture) >= 0 for r in records if int(r.kind) == KIND_RECT)
    key = LightSetKey(tuple(sorted(kinds)), env_options, len(records) > 1, textured)
    return LightSetUpload(data, key, warnings, len(records), keep_alive, footprint)


def with_environment_options(upload: LightSetUpload, options: EnvironmentOptions) -> LightSetUpload:
    """The same uploaded set with other environment sampling options (the key changes, the data does not)."""
    if upload.key.environment is None:
        return upload
    key = LightSetKey(upload.key.kinds, options, upload.key.multiple, upload.key.textured)
    return replace(upload, key=key)


@functools.cache
def light_set_funcs(key: LightSetKey):
    """``(sample, escaped, hit, occluded)`` for this light set (see the module docstring):

    - ``sample(ls, tex, p, u_select, u) -> LightSample``: NEE; pdf includes the selection pmf;
    - ``escaped(ls, j, d) -> LightSample``: j-th light at infinity seen along escaping d, for
      j < ``escaped_count(ls)`` (the environment first, then the distant lights with an extent);
    - ``hit(ls, tex, ro, rd, t_max) -> LightSample``: the nearest area light before t_max, ``distance`` its
      t (T_MISS when none), with what the ray sees and the pdf NEE had of the direction;
    - ``occluded(ls, ro, rd, t_max, target) -> bool``: an area light other than ``target`` blocks the segment.
    """
    kinds = set(key.kinds)
    has_env = key.environment is not None
    multiple = key.multiple
    has_area = bool(kinds & set(AREA_KINDS))
    has_cones = KIND_DISTANT in kinds
    env_sample, env_escaped = environment_funcs(key.environment or EnvironmentOptions())
    planar_sample, planar_eval = planar_funcs(key.textured)

    env_only = kinds == {KIND_ENVIRONMENT}

    @wp.func
    def sample_one(ls: LightsData, tex: TextureData, i: int, p: wp.vec3, u: wp.vec2) -> LightSample:
        if wp.static(env_only):  # the common case keeps its old cost: no record to read
            return env_sample(ls.environment, p, u)
        rec = ls.records[i]
        if wp.static(has_env):
            if rec.kind == KIND_ENVIRONMENT:
                return env_sample(ls.environment, p, u)
        if wp.static(KIND_SPHERE in kinds):
            if rec.kind == KIND_SPHERE:
                return sphere_sample(rec, p, u)
        if wp.static(KIND_RECT in kinds or KIND_DISK in kinds):
            if rec.kind == KIND_RECT or rec.kind == KIND_DISK:
                return planar_sample(rec, tex, p, u)
        if wp.static(KIND_CYLINDER in kinds):
            if rec.kind == KIND_CYLINDER:
                return cylinder_sample(rec, p, u)
        if wp.static(KIND_DISTANT in kinds):
            if rec.kind == KIND_DISTANT:
                return distant_sample(rec, u)
        if wp.static(KIND_DELTA_DISTANT in kinds):
            if rec.kind == KIND_DELTA_DISTANT:
                return delta_distant_sample(rec)
        if wp.static(KIND_POINT in kinds):
            if rec.kind == KIND_POINT:
                return point_sample(rec, p)
        return no_light()

    @wp.func
    def sample(ls: LightsData, tex: TextureData, p: wp.vec3, u_select: float, u: wp.vec2) -> LightSample:
        if wp.static(not multiple):
            s = sample_one(ls, tex, 0, p, u)
            s.light = 0
            return s
        i = alias_pick(ls.alias_prob, ls.alias_index, u_select)
        s = sample_one(ls, tex, i, p, u)
        s.pdf = s.pdf * ls.pmf[i]
        s.light = i
        return s

    @wp.func
    def escaped(ls: LightsData, j: int, d: wp.vec3) -> LightSample:
        slot = int(-1)
        if wp.static(has_env):
            if j == 0:
                s = env_escaped(ls.environment, d)
                if wp.static(multiple):
                    s.pdf = s.pdf * ls.pmf[ls.env_slot]
                return s
            slot = ls.cones[j - 1]
        else:
            slot = ls.cones[j]
        if wp.static(has_cones):
            s = distant_eval(ls.records[slot], d)
            if wp.static(multiple):
                s.pdf = s.pdf * ls.pmf[slot]
            return s
        return no_light()

    @wp.func
    def intersect_one(rec: LightRecord, ro: wp.vec3, rd: wp.vec3, t_max: float) -> float:
        if wp.static(KIND_SPHERE in kinds):
            if rec.kind == KIND_SPHERE:
                return sphere_intersect(rec, ro, rd, t_max)
        if wp.static(KIND_RECT in kinds or KIND_DISK in kinds):
            if rec.kind == KIND_RECT or rec.kind == KIND_DISK:
                return planar_intersect(rec, ro, rd, t_max)
        if wp.static(KIND_CYLINDER in kinds):
            if rec.kind == KIND_CYLINDER:
                return cylinder_intersect(rec, ro, rd, t_max)
        return T_MISS

    @wp.func
    def eval_one(rec: LightRecord, tex: TextureData, ro: wp.vec3, rd: wp.vec3, t: float) -> LightSample:
        if wp.static(KIND_SPHERE in kinds):
            if rec.kind == KIND_SPHERE:
                return sphere_eval(rec, ro, rd, t)
        if wp.static(KIND_RECT in kinds or KIND_DISK in kinds):
            if rec.kind == KIND_RECT or rec.kind == KIND_DISK:
                return planar_eval(rec, tex, ro, rd, t)
        if wp.static(KIND_CYLINDER in kinds):
            if rec.kind == KIND_CYLINDER:
                return cylinder_eval(rec, ro, rd, t)
        return no_light()

    @wp.func
    def hit(ls: LightsData, tex: TextureData, ro: wp.vec3, rd: wp.vec3, t_max: float) -> LightSample:
        best_t = t_max
        best = int(-1)
        if wp.static(has_area):
            query = wp.bvh_query_ray(ls.area_bvh, ro, rd)
            k = int(0)
            while wp.bvh_query_next(query, k, best_t):
                i = ls.area_index[k]
                t = intersect_one(ls.records[i], ro, rd, best_t)
                if t < best_t:
                    best_t = t
                    best = i
        if best < 0:
            s = no_light()
            s.distance = T_MISS
            return s
        s = eval_one(ls.records[best], tex, ro, rd, best_t)
        s.distance = best_t  # opaque: even a light's dark side ends the ray here
        if wp.static(multiple):
            s.pdf = s.pdf * ls.pmf[best]
        return s

    @wp.func
    def occluded(ls: LightsData, ro: wp.vec3, rd: wp.vec3, t_max: float, target: int) -> bool:
        """Whether an area light other than ``target`` blocks the segment. The target itself never does: the
        segment ends on its near side, and every area light is convex (a segment to a point that faces p
        stays outside it), while testing it would misjudge grazing rays by the origin's offset."""
        if wp.static(has_area):
            query = wp.bvh_query_ray(ls.area_bvh, ro, rd)
            k = int(0)
            while wp.bvh_query_next(query, k, t_max):
                i = ls.area_index[k]
                if i != target:
                    if intersect_one(ls.records[i], ro, rd, t_max) < t_max:
                        return True
        return False

    return sample, escaped, hit, occluded
