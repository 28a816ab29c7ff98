"""Texture images decoded by OpenImageIO into linear Rec.709 float32, from a file or from bytes in memory.

Bytes come from USD's asset resolver (a texture inside a ``.usdz``). OpenImageIO 3.2's Python binding takes
no IOProxy, so the bytes are handed to it as an anonymous in-memory file (``os.memfd_create``; a temporary
file where that does not exist) and OpenImageIO picks the format from the content. 8-, 16- and 32-bit
integer, half and float pixels all read as float32 (integers scaled to [0, 1]); OpenImageIO turns CMYK
into RGB (R = (1 - C)(1 - K)); grey, grey + alpha, RGB and RGBA keep their channels.

Colour: ``colour_space`` is a name OpenImageIO's colour configuration knows (``ACEScg``, ``srgb_texture``,
``lin_rec709``, ``raw``, ...); the RGB channels are converted to the rendering space, linear Rec.709
(``RENDER_SPACE``), with ``ImageBufAlgo.colorconvert``; alpha and ``raw`` / ``data`` images are untouched.
sRGB itself is decoded with the exact IEC 61966-2-1 curve (OpenColorIO's CPU path approximates the power
function to ~2e-5, which would lift white past 1).

Wrap metadata (what UsdUVTexture ``wrapS``/``wrapT`` = ``useMetadata`` reads): string attributes ``wrapS`` /
``wrapT`` of the file (the UsdPreviewSurface spec's wording), else OpenImageIO's ``wrapmodes`` ("s,t" or one mode
for both; ``periodic`` is repeat), as texture tools such as ``maketx`` write it into EXR and TIFF files.
"""

from __future__ import annotations

import contextlib
import os
import tempfile

import numpy as np

from ..images import srgb_to_linear

RENDER_SPACE = "lin_rec709"
RAW_SPACE = "Raw"  # what OpenImageIO resolves "raw" and "data" to
SRGB_SPACE = "srgb_texture"


# OpenImageIO's wrap names (ImageSpec "wrapmodes") -> UsdUVTexture's.
_OIIO_WRAPS = {"black": "black", "clamp": "clamp", "periodic": "repeat", "mirror": "mirror"}
_USD_WRAPS = ("black", "clamp", "repeat", "mirror")


class TextureReadError(ValueError):
    """A texture that cannot be read or decoded (the message says why, without the file name)."""


def _config():
    import OpenImageIO as oiio

    global _CONFIG
    if _CONFIG is None:
        _CONFIG = oiio.ColorConfig()
    return _CONFIG


_CONFIG = None


def known_colour_space(name: str) -> str | None:
    """The colour configuration's own name for ``name`` (case-insensitive aliases), None when it has none."""
    config = _config()
    if not name:
        return None
    resolved = config.resolve(name)
    if config.getColorSpaceIndex(resolved) < 0:
        return None
    return resolved


@contextlib.contextmanager
def _memory_file(data: bytes, name: str):
    """A path OpenImageIO can open that holds ``data``, without writing a file where memfd exists."""
    if hasattr(os, "memfd_create"):
        fd = os.memfd_create(os.path.basename(name) or "texture")
        try:
            os.write(fd, data)
            yield f"/proc/self/fd/{fd}"
        finally:
            os.close(fd)
        return
    suffix = os.path.splitext(name)[1]
    with tempfile.NamedTemporaryFile(suffix=suffix) as f:
        f.write(data)
        f.flush()
        yield f.name


def file_wrap_modes(spec) -> tuple[str | None, str | None]:
    """(wrap s, wrap t) an ImageSpec's metadata gives, as UsdUVTexture modes; None for an axis without one."""
    modes = [spec.get_string_attribute(name).strip() for name in ("wrapS", "wrapT")]
    out = [m if m in _USD_WRAPS else None for m in modes]
    oiio_modes = [m.strip() for m in spec.get_string_attribute("wrapmodes").split(",") if m.strip()]
    if len(oiio_modes) == 1:
        oiio_modes = oiio_modes * 2
    for axis, mode in enumerate(oiio_modes[:2]):
        if out[axis] is None:
            out[axis] = _OIIO_WRAPS.get(mode)
    return out[0], out[1]


def _read(path: str) -> tuple[np.ndarray, str, tuple]:
    """(pixels (H, W, C) float32, the pixel type's base name, file_wrap_modes) of an image file; TextureReadError
    when unreadable."""
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(path)
    if inp is None:
        raise TextureReadError(oiio.geterror().strip() or "not an image OpenImageIO can read")
    try:
        spec = inp.spec()
        if spec.width < 1 or spec.height < 1 or spec.nchannels < 1:
            raise TextureReadError(f"empty image ({spec.width}x{spec.height}, {spec.nchannels} channels)")
        pixels = inp.read_image(oiio.FLOAT)
        if pixels is None or inp.has_error:
            raise TextureReadError(inp.geterror().strip() or "the pixels cannot be decoded")
        base = str(spec.format)
        wrap = file_wrap_modes(spec)
    finally:
        inp.close()
    pixels = np.asarray(pixels, dtype=np.float32).reshape(spec.height, spec.width, -1)
    return np.ascontiguousarray(pixels), base, wrap


def decode(path: str, data: bytes | None = None) -> tuple[np.ndarray, str, tuple]:
    """(pixels (H, W, C) float32 as stored, pixel type name such as "uint8", the file's wrap modes as
    ``file_wrap_modes``) of a file, or of ``data`` (bytes whose name is ``path``). Raises TextureReadError."""
    if data is None:
        if not os.path.isfile(path):
            raise TextureReadError("no such file")
        if os.path.getsize(path) == 0:
            raise TextureReadError("the file is empty")
        return _read(path)
    if len(data) == 0:
        raise TextureReadError("the file is empty")
    with _memory_file(data, path) as memory_path:
        return _read(memory_path)


def to_render_space(pixels: np.ndarray, colour_space: str) -> np.ndarray:
    """RGB of (H, W, C) float32 pixels converted from ``colour_space`` (a known name) to RENDER_SPACE. Grey (C < 3)
    is converted as the grey RGB triple; a fourth (alpha) or second (grey + alpha) channel is kept."""
    import OpenImageIO as oiio

    source = known_colour_space(colour_space)
    if source is None:
        raise ValueError(f"unknown colour space {colour_space!r}")
    target = known_colour_space(RENDER_SPACE)
    if source in (RAW_SPACE, target):
        return pixels
    c = pixels.shape[2]
    if source == known_colour_space(SRGB_SPACE):
        result = pixels.copy()
        rgb = min(c, 3)
        result[..., :rgb] = srgb_to_linear(pixels[..., :rgb]).astype(np.float32)
        return result
    colour = pixels[..., :3] if c >= 3 else np.repeat(pixels[..., :1], 3, axis=2)
    buf = oiio.ImageBuf(np.ascontiguousarray(colour, dtype=np.float32))
    out = oiio.ImageBufAlgo.colorconvert(buf, source, target)
    if out.has_error:
        raise ValueError(f"colour conversion from {colour_space!r} failed: {out.geterror()}")
    converted = np.asarray(out.get_pixels(oiio.FLOAT), dtype=np.float32).reshape(colour.shape)
    result = pixels.copy()
    if c >= 3:
        result[..., :3] = converted
    else:
        result[..., 0] = converted[..., 0]
    return result
