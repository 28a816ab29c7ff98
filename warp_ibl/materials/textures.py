"""Image textures packed in one flat array, bilinear lookups by USD st, and textured surface parameters.

Convention (UsdUVTexture): st = (0, 0) is the bottom-left of the image, so v = 1 is image row 0;
texel (x, y) has its centre at u = (x + 0.5) / W, v = 1 - (y + 0.5) / H.
Channels expand like UsdUVTexture: 1 channel -> (r, r, r, 1), 2 -> (r, r, r, g), 3 -> (r, g, b, 1).

Each texture carries its node's parameters (``Texture``): a 2x3 affine map applied to st first (UsdTransform2d),
the wrap mode per axis (repeat, mirror, clamp, black: black is (0, 0, 0, 0) outside [0, 1], with clamped
addressing inside), then ``scale * texel + bias`` per channel (UsdUVTexture scale and bias).
"""

from __future__ import annotations

import functools

import numpy as np
import warp as wp

from ..scene.description import WRAP_MODES, Texture
from .bsdf import SurfaceParams
from .preview_surface import MaterialRecord, record_to_params, roughness_to_alpha

WRAP_REPEAT = wp.constant(WRAP_MODES.index("repeat"))
WRAP_MIRROR = wp.constant(WRAP_MODES.index("mirror"))
WRAP_CLAMP = wp.constant(WRAP_MODES.index("clamp"))
WRAP_BLACK = wp.constant(WRAP_MODES.index("black"))

# The texture inputs of a material that surface_at can read (make_surface_at compiles only those a scene uses).
TEXTURE_INPUTS = ("diffuse", "roughness", "metallic", "emissive", "coat", "coat_roughness")


@wp.struct
class TextureData:
    """All textures of a scene: texels row-major, channels interleaved, one texture after another."""

    data: wp.array(dtype=float)
    offset: wp.array(dtype=int)  # first float of each texture
    width: wp.array(dtype=int)
    height: wp.array(dtype=int)
    channels: wp.array(dtype=int)
    scale: wp.array(dtype=wp.vec4)
    bias: wp.array(dtype=wp.vec4)
    transform_u: wp.array(dtype=wp.vec3)  # u' = dot(row, (u, v, 1))
    transform_v: wp.array(dtype=wp.vec3)
    wrap: wp.array(dtype=wp.vec2i)  # (wrap_s, wrap_t) as indices into WRAP_MODES
    count: int


def upload_textures(textures: list[Texture], device=None) -> TextureData:
    """Pack textures ((H, W) or (H, W, C) float images, C <= 4) into one TextureData.

    An empty list gives a valid TextureData with count = 0 (one dummy texel so no array is empty).
    NaN/Inf texels become 0 so they cannot poison a render. An unknown wrap mode raises ValueError.
    Textures that share one image array (one file read for several nodes) share its texels.
    """
    chunks, offsets, widths, heights, channels = [], [], [], [], []
    params = [_texture_params(t) for t in textures] or [_texture_params(Texture(np.zeros((1, 1, 1))))]
    pos = 0
    placed: dict[int, tuple] = {}  # id(image) -> (offset, w, h, c)
    for t in textures:
        if id(t.image) in placed:
            for column, value in zip((offsets, widths, heights, channels), placed[id(t.image)], strict=True):
                column.append(value)
            continue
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
        placed[id(t.image)] = (pos, w, h, c)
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
    cols = list(zip(*params, strict=True))
    td.scale = wp.array(np.array(cols[0], np.float32), dtype=wp.vec4, device=device)
    td.bias = wp.array(np.array(cols[1], np.float32), dtype=wp.vec4, device=device)
    td.transform_u = wp.array(np.array(cols[2], np.float32), dtype=wp.vec3, device=device)
    td.transform_v = wp.array(np.array(cols[3], np.float32), dtype=wp.vec3, device=device)
    td.wrap = wp.array(np.array(cols[4], np.int32), dtype=wp.vec2i, device=device)
    td.count = count
    return td


def _finite(values, n: int, name: str, what: str) -> list[float]:
    vals = [float(v) for v in values]
    if len(vals) != n or not all(np.isfinite(vals)):
        raise ValueError(f"texture {name!r}: {what} must be {n} finite numbers, got {values!r}")
    return vals


def _texture_params(t: Texture) -> tuple:
    """(scale, bias, transform row u, transform row v, (wrap_s, wrap_t)) of one texture, validated."""
    wraps = []
    for mode in (t.wrap_s, t.wrap_t):
        if mode not in WRAP_MODES:
            raise ValueError(f"texture {t.name!r}: wrap mode {mode!r} is not one of {WRAP_MODES}")
        wraps.append(WRAP_MODES.index(mode))
    m = _finite(t.uv_transform, 6, t.name, "uv_transform")
    return (
        _finite(t.scale, 4, t.name, "scale"),
        _finite(t.bias, 4, t.name, "bias"),
        m[:3],
        m[3:],
        wraps,
    )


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
def texel_span(c: float, size: int, mode: int) -> wp.vec3:
    """Along one axis, for the coordinate c (0..1 across the image, from texel column/row 0): (first texel,
    second texel, weight of the second) of the bilinear lookup under wrap mode ``mode``."""
    x = c
    if mode == WRAP_MIRROR:
        x = x - 2.0 * wp.floor(x * 0.5)  # [0, 2): a period of the mirrored image
        if x > 1.0:
            x = 2.0 - x
    f = x * float(size) - 0.5
    i0 = int(0)
    i1 = int(0)
    if mode == WRAP_REPEAT:
        f = wrap_coord(f, size)
        i0 = wp.clamp(int(f), 0, size - 1)
        i1 = i0 + 1
        if i1 >= size:
            i1 = 0
    else:
        if not (f >= 0.0):  # below the first texel centre, or NaN
            f = 0.0
        f = wp.min(f, float(size - 1))
        i0 = wp.clamp(int(f), 0, size - 1)
        i1 = wp.min(i0 + 1, size - 1)
    return wp.vec3(float(i0), float(i1), wp.clamp(f - float(i0), 0.0, 1.0))


@wp.func
def outside_unit(c: float) -> bool:
    return not (c >= 0.0 and c <= 1.0)


@wp.func
def texture_sample(tex: TextureData, index: int, uv: wp.vec2) -> wp.vec4:
    """Bilinear RGBA lookup (v = 1 at image row 0) with the texture's uv transform, wrap modes, scale and bias.
    (0, 0, 0, 1) for a bad index."""
    if index < 0 or index >= tex.count:
        return wp.vec4(0.0, 0.0, 0.0, 1.0)
    w = tex.width[index]
    h = tex.height[index]
    st = wp.vec3(uv[0], uv[1], 1.0)
    u = wp.dot(tex.transform_u[index], st)
    v = wp.dot(tex.transform_v[index], st)
    wrap = tex.wrap[index]
    if (wrap[0] == WRAP_BLACK and outside_unit(u)) or (wrap[1] == WRAP_BLACK and outside_unit(v)):
        return tex.bias[index]
    sx = texel_span(u, w, wrap[0])
    sy = texel_span(1.0 - v, h, wrap[1])
    x0 = int(sx[0])
    x1 = int(sx[1])
    y0 = int(sy[0])
    y1 = int(sy[1])
    tx = sx[2]
    ty = sy[2]
    top = (1.0 - tx) * texel(tex, index, x0, y0) + tx * texel(tex, index, x1, y0)
    bottom = (1.0 - tx) * texel(tex, index, x0, y1) + tx * texel(tex, index, x1, y1)
    c = (1.0 - ty) * top + ty * bottom
    return wp.cw_mul(c, tex.scale[index]) + tex.bias[index]


@wp.func
def textured(tex: TextureData, index: int, uv: wp.vec2) -> bool:
    return index >= 0 and index < tex.count


@functools.cache
def make_surface_at(inputs: tuple[str, ...] | bool):
    """surface_at(materials, tex, material, uv) -> SurfaceParams, reading textures only for ``inputs`` (names in
    TEXTURE_INPUTS; True: all, False or (): none, and then no texture code compiles).

    A connected texture replaces the authored value (UsdPreviewSurface connection semantics): diffuse and
    emissive take the texture's rgb; roughness, metallic, coat and coat_roughness the chosen channel (the
    roughnesses then map to alpha).
    A texture index outside the table is ignored (the authored value stays).
    """
    if isinstance(inputs, bool):
        inputs = TEXTURE_INPUTS if inputs else ()
    unknown = set(inputs) - set(TEXTURE_INPUTS)
    if unknown:
        raise ValueError(f"unknown texture inputs {sorted(unknown)}; expected names in {TEXTURE_INPUTS}")
    diffuse, roughness, metallic, emissive, coat, coat_roughness = (name in inputs for name in TEXTURE_INPUTS)

    @wp.func
    def surface_at_impl(
        materials: wp.array(dtype=MaterialRecord), tex: TextureData, material: int, uv: wp.vec2
    ) -> SurfaceParams:
        mi = wp.clamp(material, 0, materials.shape[0] - 1)
        m = materials[mi]
        s = record_to_params(m)
        if wp.static(diffuse):
            if textured(tex, m.diffuse_texture, uv):
                c = texture_sample(tex, m.diffuse_texture, uv)
                s.base_color = wp.vec3(wp.clamp(c[0], 0.0, 1.0), wp.clamp(c[1], 0.0, 1.0), wp.clamp(c[2], 0.0, 1.0))
        if wp.static(roughness):
            if textured(tex, m.roughness_texture, uv):
                s.alpha = roughness_to_alpha(texture_sample(tex, m.roughness_texture, uv)[m.roughness_channel])
        if wp.static(metallic):
            if textured(tex, m.metallic_texture, uv):
                s.metallic = wp.clamp(texture_sample(tex, m.metallic_texture, uv)[m.metallic_channel], 0.0, 1.0)
        if wp.static(emissive):
            if textured(tex, m.emissive_texture, uv):
                e = texture_sample(tex, m.emissive_texture, uv)
                s.emission = wp.vec3(wp.max(e[0], 0.0), wp.max(e[1], 0.0), wp.max(e[2], 0.0))
        if wp.static(coat):
            if textured(tex, m.coat_texture, uv):
                s.coat = wp.clamp(texture_sample(tex, m.coat_texture, uv)[m.coat_channel], 0.0, 1.0)
        if wp.static(coat_roughness):
            if textured(tex, m.coat_roughness_texture, uv):
                r = texture_sample(tex, m.coat_roughness_texture, uv)[m.coat_roughness_channel]
                s.coat_alpha = roughness_to_alpha(r)
        return s

    return surface_at_impl


@wp.func
def record_opacity(m: MaterialRecord, tex: TextureData, uv: wp.vec2) -> float:
    """A material row's opacity (coverage) at uv: its texture's channel where it has one, else the constant."""
    if textured(tex, m.opacity_texture, uv):
        return wp.clamp(texture_sample(tex, m.opacity_texture, uv)[m.opacity_channel], 0.0, 1.0)
    return m.opacity


@wp.func
def opacity_at(materials: wp.array(dtype=MaterialRecord), tex: TextureData, material: int, uv: wp.vec2) -> float:
    """``record_opacity`` of material index ``material`` (clamped into the table)."""
    return record_opacity(materials[wp.clamp(material, 0, materials.shape[0] - 1)], tex, uv)


surface_at = make_surface_at(True)
