"""The alpha test: ray queries that skip the parts of surfaces their material cuts out or lets paths through.

A material's coverage (``MaterialRecord.alpha_mode``, from UsdPreviewSurface opacity and opacityThreshold):

- opaque: every hit counts (no texture is read);
- cut-out (opacityThreshold > 0): a hit counts where opacity >= the threshold (the spec's alpha test);
- stochastic (partial opacity): a hit counts with probability opacity, so a surface 30% opaque lets 70% of
  the rays through unchanged. Shadow rays draw the same way, which estimates the transmittance (1 - opacity)
  without bias.

``make_alpha_queries(intersect, occluded)`` wraps the scene's plain queries: the nearest hit is found, tested,
and when it does not count the ray goes on from just past it (``spawn_origin``), up to ``MAX_LAYERS`` surfaces.
Only scenes with such materials compile this (``MaterialFeatures.alpha``); the others keep the plain queries
and their any-hit shadow rays.
"""

from __future__ import annotations

import functools

import warp as wp

from ..geometry.hit import T_MISS, Hit, miss, spawn_origin
from ..geometry.scene_geometry import GeometryData
from .preview_surface import ALPHA_CUTOUT, ALPHA_OPAQUE, MaterialRecord
from .textures import TextureData, record_opacity

# Most surfaces one ray passes through before it is taken as unobstructed (foliage stacks a few dozen cards).
MAX_LAYERS = 64


@wp.func
def surface_present(
    materials: wp.array(dtype=MaterialRecord), tex: TextureData, hit: Hit, seed: int, layer: int
) -> bool:
    """Whether a hit counts: opaque, or its opacity passes the threshold, or a random draw below its opacity."""
    m = materials[wp.clamp(hit.material, 0, materials.shape[0] - 1)]
    if m.alpha_mode == ALPHA_OPAQUE:
        return True
    a = record_opacity(m, tex, hit.uv)
    if m.alpha_mode == ALPHA_CUTOUT:
        return a >= m.opacity_threshold
    if a >= 1.0:
        return True
    rng = wp.rand_init(seed, layer)
    return wp.randf(rng) < a


@functools.cache
def make_alpha_queries(intersect):
    """(intersect, occluded) over (geometry, materials, textures, ro, rd, t_max, cone, seed) that honour coverage.

    ``intersect`` is the scene's plain nearest-hit query ``(geometry, ro, rd, t_max, cone)``; ``seed`` draws the
    stochastic coverage (one per ray). A returned hit's t is measured from ``ro``; ``occluded`` is "the
    alpha-tested nearest hit is closer than t_max" (any-hit queries cannot test coverage).
    """

    @wp.func
    def alpha_intersect(
        g: GeometryData,
        materials: wp.array(dtype=MaterialRecord),
        tex: TextureData,
        ro: wp.vec3,
        rd: wp.vec3,
        t_max: float,
        cone: float,
        seed: int,
    ) -> Hit:
        o = ro
        travelled = float(0.0)  # distance along rd from ro to o
        for layer in range(MAX_LAYERS):
            h = intersect(g, o, rd, t_max - travelled, cone)
            if h.t >= T_MISS or h.t + travelled >= t_max:
                return miss()
            if surface_present(materials, tex, h, seed, layer):
                h.t = h.t + travelled
                return h
            p = o + rd * h.t
            extent = wp.max(wp.max(wp.abs(o[0]), wp.abs(o[1])), wp.abs(o[2])) + h.t
            o = spawn_origin(p, h.geo_normal, rd, extent)
            travelled = wp.dot(o - ro, rd)
        return miss()

    @wp.func
    def alpha_occluded(
        g: GeometryData,
        materials: wp.array(dtype=MaterialRecord),
        tex: TextureData,
        ro: wp.vec3,
        rd: wp.vec3,
        t_max: float,
        cone: float,
        seed: int,
    ) -> bool:
        return alpha_intersect(g, materials, tex, ro, rd, t_max, cone, seed).t < T_MISS

    return alpha_intersect, alpha_occluded
