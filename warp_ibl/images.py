"""Image files through OpenImageIO: reading textures and environment maps, writing EXR and PNG."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .scene.errors import SceneError


def srgb_to_linear(x: np.ndarray) -> np.ndarray:
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return np.where(x <= 0.0031308, x * 12.92, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)


def expand_channels(image: np.ndarray, *, alpha: bool = False) -> np.ndarray:
    """The one channel rule for every image warp_ibl reads (textures and environments alike).

    1 channel: grey (Y -> Y, Y, Y); 2 channels: luminance + alpha (Y, A -> Y, Y, Y, A); 3: RGB; 4: RGB +
    alpha; more: the first four. Returns float32 (H, W, 3), or (H, W, 4) with ``alpha`` (opaque where the
    file has no alpha).
    """
    c = image.shape[2]
    grey = c <= 2
    rgb = np.repeat(image[..., :1], 3, axis=2) if grey else image[..., :3]
    if not alpha:
        return np.ascontiguousarray(rgb, dtype=np.float32)
    has_alpha = c == 2 or c >= 4
    a = image[..., (1 if c == 2 else 3) : (2 if c == 2 else 4)] if has_alpha else np.ones_like(image[..., :1])
    return np.ascontiguousarray(np.concatenate([rgb, a], axis=2), dtype=np.float32)


def read_image(path: str | Path, *, linearize: bool | None = None) -> np.ndarray:
    """Read an image as float32 (H, W, C), row 0 at the top.

    ``linearize``: decode sRGB to linear. None means "auto": 8-bit (and 16-bit integer) formats are
    taken as sRGB-encoded, float formats (EXR, HDR) as linear.
    """
    import OpenImageIO as oiio

    path = Path(path)
    if not path.is_file():
        raise SceneError("image file not found", file=str(path))
    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise SceneError(f"cannot read image: {oiio.geterror()}", file=str(path))
    try:
        spec = inp.spec()
        is_float = spec.format.basetype in (oiio.FLOAT, oiio.HALF, oiio.DOUBLE)
        pixels = inp.read_image(0, 0, 0, spec.nchannels, oiio.FLOAT)
    finally:
        inp.close()
    if pixels is None:
        raise SceneError(f"cannot decode image: {oiio.geterror()}", file=str(path))
    img = np.asarray(pixels, dtype=np.float32).reshape(spec.height, spec.width, spec.nchannels)
    if linearize is None:
        linearize = not is_float
    if linearize:
        rgb = min(img.shape[2], 3)
        img[..., :rgb] = srgb_to_linear(img[..., :rgb]).astype(np.float32)
    return img


def write_exr(path: str | Path, image: np.ndarray) -> None:
    """Write a linear float image (scene-referred, Rec.709 primaries) as a half-float EXR."""
    import OpenImageIO as oiio

    img = np.ascontiguousarray(image, dtype=np.float32)
    spec = oiio.ImageSpec(img.shape[1], img.shape[0], img.shape[2], oiio.HALF)
    spec.attribute("compression", "zip")
    spec.attribute("oiio:ColorSpace", "lin_rec709")
    out = oiio.ImageOutput.create(str(path))
    if out is None:
        raise OSError(f"{path}: cannot create image: {oiio.geterror()}")
    try:
        if not out.open(str(path), spec) or not out.write_image(img):
            raise OSError(f"{path}: cannot write image: {out.geterror()}")
    finally:
        out.close()


def tonemap(image: np.ndarray, exposure: float = 0.0) -> np.ndarray:
    """Display transform for previews: scale by 2^exposure, per-channel Reinhard x/(1+x),
    then the sRGB transfer curve. Returns float32 in [0, 1]."""
    x = np.maximum(image.astype(np.float32), 0.0) * np.float32(2.0**exposure)
    x = x / (1.0 + x)
    return linear_to_srgb(x).astype(np.float32)


def write_png(path: str | Path, image: np.ndarray, exposure: float = 0.0) -> None:
    """Write an 8-bit sRGB preview of a linear image (see ``tonemap``)."""
    import OpenImageIO as oiio

    ldr = np.ascontiguousarray((tonemap(image, exposure) * 255.0 + 0.5).astype(np.uint8))
    buf = oiio.ImageBuf(ldr)
    if not buf.write(str(path)):
        raise OSError(f"{path}: cannot write image: {buf.geterror()}")
