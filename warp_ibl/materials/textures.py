"""Image textures packed in one flat array, bilinear lookups by USD st, and textured surface parameters.

Convention (UsdUVTexture): st = (0, 0) is the bottom-left of the image, so v = 1 is image row 0;
texel (x, y) has its centre at u = (x + 0.5) / W, v = 1 - (y + 0.5) / H. Wrap mode is repeat.
Channels expand like UsdUVTexture: 1 channel -> (r, r, r, 1), 2 -> (r, r, r, g), 3 -> (r, g, b, 1).
"""

from __future__ import annotations

import functools

import numpy as np
import warp as wp

from ..scene.description import Texture
from .bsdf import SurfaceParams
from .preview_surface import MaterialRecord, record_to_params, roughness_to_alpha


@wp.struct
class TextureData:
    """All textures of a scene: texels row-major, channels interleaved, one texture after another."""

    data: wp.array(dtype=float)
    offset: wp.array(dtype=int)  # first float of each texture
    width: wp.array(dtype=int)
    height: wp.array(dtype=int)
    channels: wp.array(dtype=int)
    count: int


def upload_textures(textures: list[Texture], device=None) -> TextureData:
    """Pack textures ((H, W) or (H, W, C) float images, C <= 4) into one TextureData.

    An empty list gives a valid TextureData with count = 0 (one dummy texel so no array is empty).
    NaN/Inf texels become 0 so they cannot poison a render.
    """
    chunks, offsets, widths, heights, channels = [], [], [], [], []
    pos = 0
    for t in textures:
        img = np.asarray(t.image, dtype=np.float32)
        if img.ndim == 2:
            img = img[:, :, None]
        if img.ndim != 3 or img.shape[2] < 1 or img.shape[0] < 1 or img.shape[1] < 1:
            raise ValueError(f"texture {t.name!r}: expected (H, W, C) image, got shape {img.shape}")
        img = img[:, :, :4]
        img = np.nan_to_num(img, nan=0.0, posinf=0.0, neginf=0.0)
        h, w, c = img.shape
        chunks.append(np.ascontiguousarray(img).ravel())
        offsets.append(pos)
        widths.append(w)
        heights.append(h)
        channels.append(c)
        pos += img.size
    if pos >= 2**31:
        raise ValueError("textures exceed 2^31 floats")
    count = len(offsets)
    if count == 0:
        chunks, offsets, widths, heights, channels = [np.zeros(1, np.float32)], [0], [1], [1], [1]
    td = TextureData()
    td.data = wp.array(np.concatenate(chunks), dtype=float, device=device)
    td.offset = wp.array(np.array(offsets, np.int32), dtype=int, device=device)
    td.width = wp.array(np.array(widths, np.int32), dtype=int, device=device)
    td.height = wp.array(np.array(heights, np.int32), dtype=int, device=device)
    td.channels = wp.array(np.array(channels, np.int32), dtype=int, device=device)
    td.count = count
    return td


@wp.func
def texel(tex: TextureData, index: int, x: int, y: int) -> wp.vec4:
    """One texel (x, y in range), expanded to RGBA."""
    c = tex.channels[index]
    base = tex.offset[index] + (y * tex.width[index] + x) * c
    r = tex.data[base]
    if c == 1:
        return wp.vec4(r, r, r, 1.0)
    g = tex.data[base + 1]
    if c == 2:
        return wp.vec4(r, r, r, g)
    b = tex.data[base + 2]
    if c == 3:
        return wp.vec4(r, g, b, 1.0)
    return wp.vec4(r, g, b, tex.data[base + 3])


@wp.func
def wrap_coord(f: float, size: int) -> float:
    """f modulo size in [0, size): repeat wrap done in float so huge coordinates cannot overflow an int."""
    s = float(size)
    w = f - s * wp.floor(f / s)
    if w >= 0.0 and w < s:
        return w
    return 0.0  # rounding at the top edge, or a non-finite input (NaN fails both comparisons)


@wp.func
def texture_sample(tex: TextureData, index: int, uv: wp.vec2) -> wp.vec4:
    """Bilinear RGBA lookup with repeat wrap; v = 1 at image row 0. (0, 0, 0, 1) for a bad index."""
    if index < 0 or index >= tex.count:
        return wp.vec4(0.0, 0.0, 0.0, 1.0)
    w = tex.width[index]
    h = tex.height[index]
    # Continuous texel coordinates with texel centres on integers + 0.5.
    fx = wrap_coord(uv[0] * float(w) - 0.5, w)
    fy = wrap_coord((1.0 - uv[1]) * float(h) - 0.5, h)
    x0 = wp.clamp(int(fx), 0, w - 1)
    y0 = wp.clamp(int(fy), 0, h - 1)
    tx = wp.clamp(fx - float(x0), 0.0, 1.0)
    ty = wp.clamp(fy - float(y0), 0.0, 1.0)
    x1 = x0 + 1
    if x1 >= w:
        x1 = 0
    y1 = y0 + 1
    if y1 >= h:
        y1 = 0
    top = (1.0 - tx) * texel(tex, index, x0, y0) + tx * texel(tex, index, x1, y0)
    bottom = (1.0 - tx) * texel(tex, index, x0, y1) + tx * texel(tex, index, x1, y1)
    return (1.0 - ty) * top + ty * bottom


@functools.cache
def make_surface_at(has_textures: bool):
    """surface_at(materials, tex, material, uv) -> SurfaceParams; without textures no texture code compiles.

    A connected texture replaces the authored value (UsdPreviewSurface connection semantics): diffuse
    takes the texture's rgb, roughness and metallic the chosen channel (roughness then maps to alpha).
    A texture index outside the table is ignored (the authored value stays).
    """

    @wp.func
    def surface_at_impl(
        materials: wp.array(dtype=MaterialRecord), tex: TextureData, material: int, uv: wp.vec2
    ) -> SurfaceParams:
        mi = wp.clamp(material, 0, materials.shape[0] - 1)
        m = materials[mi]
        s = record_to_params(m)
        if wp.static(has_textures):
            if m.diffuse_texture >= 0 and m.diffuse_texture < tex.count:
                c = texture_sample(tex, m.diffuse_texture, uv)
                s.base_color = wp.vec3(wp.clamp(c[0], 0.0, 1.0), wp.clamp(c[1], 0.0, 1.0), wp.clamp(c[2], 0.0, 1.0))
            if m.roughness_texture >= 0 and m.roughness_texture < tex.count:
                s.alpha = roughness_to_alpha(texture_sample(tex, m.roughness_texture, uv)[m.roughness_channel])
            if m.metallic_texture >= 0 and m.metallic_texture < tex.count:
                s.metallic = wp.clamp(texture_sample(tex, m.metallic_texture, uv)[m.metallic_channel], 0.0, 1.0)
        return s

    return surface_at_impl


surface_at = make_surface_at(True)
