"""Tangent-space normal maps (UsdPreviewSurface ``inputs:normal``), and the per-hit choice of the glass lobe.

The map's lookup, after its UsdUVTexture scale and bias (the spec's usual ``scale = 2, bias = -1`` takes 8-bit
[0, 1] texels to [-1, 1]), is a normal in the frame (T, B, N): T the surface's dp/du orthogonalized against the
interpolated normal N, B = handedness * cross(N, T) (``Hit.tangent``: tangents come from the uv layout, one per
triangle). Geometry without tangents (implicit shapes, SDF solids, degenerate uvs) keeps N.

Shading normals must not let light through the surface: a mapped normal that puts the viewer on its other side
is dropped (N is used), and ``consistent_sides`` rejects directions the shading normal and the true surface put
on different sides of the surface (the sample is absorbed: energy is lost, never gained).
"""

from __future__ import annotations

import warp as wp

from ..geometry.hit import Hit
from .bsdf import SurfaceParams
from .preview_surface import MaterialRecord
from .textures import TextureData, texture_sample, textured

# Shortest tangent (after orthogonalization) taken as a direction; shorter ones mean no usable uv layout.
MIN_TANGENT2 = 1.0e-12


@wp.func
def mapped_normal(materials: wp.array(dtype=MaterialRecord), tex: TextureData, hit: Hit, wo: wp.vec3) -> wp.vec3:
    """The shading normal at a hit: the material's normal map in the hit's tangent frame, else hit.normal."""
    m = materials[wp.clamp(hit.material, 0, materials.shape[0] - 1)]
    n = hit.normal
    if not textured(tex, m.normal_texture, hit.uv):
        return n
    t = wp.vec3(hit.tangent[0], hit.tangent[1], hit.tangent[2])
    t = t - n * wp.dot(n, t)
    len2 = wp.dot(t, t)
    if not (len2 > MIN_TANGENT2):
        return n
    t = t / wp.sqrt(len2)
    b = wp.cross(n, t) * hit.tangent[3]
    c = texture_sample(tex, m.normal_texture, hit.uv)
    ns = c[0] * t + c[1] * b + c[2] * n
    l2 = wp.dot(ns, ns)
    if not (l2 > 1.0e-20 and l2 < 1.0e30):
        return n
    ns = ns / wp.sqrt(l2)
    if wp.dot(wo, ns) * wp.dot(wo, hit.geo_normal) <= 0.0:
        return n  # seen from behind the mapped normal: keep the interpolated one
    return ns


@wp.func
def consistent_sides(n: wp.vec3, ng: wp.vec3, wo: wp.vec3, wi: wp.vec3) -> bool:
    """Whether wi is on the same side of the surface as wo (reflection) or the other (transmission) alike for the
    shading normal n and the geometric normal ng."""
    by_shading = wp.dot(wo, n) * wp.dot(wi, n)
    by_geometry = wp.dot(wo, ng) * wp.dot(wi, ng)
    return (by_shading > 0.0) == (by_geometry > 0.0)


@wp.func
def pick_transmission(
    materials: wp.array(dtype=MaterialRecord), material: int, s: SurfaceParams, u: float
) -> SurfaceParams:
    """For 0 < transmission < 1, the glass lobe with probability transmission, else the opaque one: the
    mixture (1 - t) f_opaque + t f_glass estimated by one lobe per hit."""
    m = materials[wp.clamp(material, 0, materials.shape[0] - 1)]
    r = s
    if m.transmission > 0.0 and m.transmission < 1.0:
        if u < m.transmission:
            r.dielectric = 1
        else:
            r.dielectric = 0
    return r
