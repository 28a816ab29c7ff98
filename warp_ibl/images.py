"""Image files: reading textures and environment maps (OpenImageIO), writing renders and screenshots.

Every write goes to a temporary file beside the target that is renamed over it (``replacing``) only once
it is complete, so a write that fails half-way (a full disk, a file-size limit) leaves the old file as it
was. Linear images (EXR, Radiance HDR) are written by OpenImageIO and read back before the rename (its PNG
writer reports no truncation and its JPEG writer ends the process on a write error, so the 8-bit formats
are encoded in memory by Pillow and written by Python, which raises on every failed write).

An EXR can hold AOV layers beside the beauty (``AOV_CHANNELS``: ``albedo.R``, ``N.X``, ``Z``, ...), as
float32 channels; ``read_exr_layers`` reads them back by layer.
"""

from __future__ import annotations

import contextlib
import io
import os
import secrets
import tempfile
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .scene.errors import SceneError

HALF_MAX = 65504.0  # the largest finite float16: brighter radiance makes the EXR float32 (see exr_pixel_type)
LINEAR_FORMATS = {".exr": "OpenEXR", ".hdr": "Radiance HDR"}  # scene-referred radiance, as rendered
TONEMAPPED_FORMATS = {".png": "PNG", ".jpg": "JPEG", ".jpeg": "JPEG", ".tif": "TIFF", ".tiff": "TIFF"}  # 8-bit sRGB
TONEMAPPED_EXTENSIONS = tuple(TONEMAPPED_FORMATS)
IMAGE_EXTENSIONS = (*LINEAR_FORMATS, *TONEMAPPED_FORMATS)
JPEG_QUALITY = 95
TEMP_PREFIX = ".warp_ibl-"  # temporary files written beside an output, renamed over it when complete
BEAUTY = "beauty"  # read_exr_layers' name for the R, G, B channels
BEAUTY_CHANNELS = ("R", "G", "B")
# Each AOV's EXR channels (conventional names: N for the normal, Z for depth), in the order written.
# The keys are warp_ibl.renderer.passes.AOV_NAMES; one channel is an (H, W) layer, three an (H, W, 3).
AOV_CHANNELS = {
    "albedo": ("albedo.R", "albedo.G", "albedo.B"),
    "normal": ("N.X", "N.Y", "N.Z"),
    "depth": ("Z",),
    "samples": ("samples",),
    "variance": ("variance.R", "variance.G", "variance.B"),
}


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


def _read_pixels(path: str | Path):
    """Every channel of an image file as float32 (H, W, C), and its OpenImageIO spec."""
    import OpenImageIO as oiio

    path = Path(path)
    if not path.is_file():
        raise SceneError("image file not found", file=str(path))
    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise SceneError(f"cannot read image: {oiio.geterror()}", file=str(path))
    try:
        spec = inp.spec()
        pixels = inp.read_image(0, 0, 0, spec.nchannels, oiio.FLOAT)
    finally:
        inp.close()
    if pixels is None:
        raise SceneError(f"cannot decode image: {oiio.geterror()}", file=str(path))
    return np.asarray(pixels, dtype=np.float32).reshape(spec.height, spec.width, spec.nchannels), spec


def read_image(path: str | Path, *, linearize: bool | None = None) -> np.ndarray:
    """Read an image as float32 (H, W, C), row 0 at the top.

    ``linearize``: decode sRGB to linear. None means "auto": 8-bit (and 16-bit integer) formats are
    taken as sRGB-encoded, float formats (EXR, HDR) as linear.
    """
    import OpenImageIO as oiio

    img, spec = _read_pixels(path)
    if linearize is None:
        linearize = spec.format.basetype not in (oiio.FLOAT, oiio.HALF, oiio.DOUBLE)
    if linearize:
        rgb = min(img.shape[2], 3)
        img[..., :rgb] = srgb_to_linear(img[..., :rgb]).astype(np.float32)
    return img


def tonemap(image: np.ndarray, exposure: float = 0.0) -> np.ndarray:
    """Display transform for previews: scale by 2^exposure, per-channel Reinhard x/(1+x),
    then the sRGB transfer curve. Returns float32 in [0, 1]."""
    x = np.maximum(image.astype(np.float32), 0.0) * np.float32(2.0**exposure)
    x = x / (1.0 + x)
    return linear_to_srgb(x).astype(np.float32)


def tonemap_8bit(image: np.ndarray, exposure: float = 0.0) -> np.ndarray:
    """``tonemap`` quantized to uint8 (H, W, C), as the PNG, JPEG and TIFF previews hold it."""
    return (tonemap(image, exposure) * 255.0 + 0.5).astype(np.uint8)


class OutputPathError(ValueError):
    """An output path that cannot be written (an unknown extension, a folder, a read-only place): an input
    mistake, found before any work."""


class ImageWriteError(OSError):
    """A write that failed (a full disk, a file-size limit); the file it was to replace is unchanged."""


def display_path(path: str | os.PathLike) -> str:
    """``path`` as printable text: bytes that are not UTF-8 (kept by Python as surrogate escapes) are shown
    as ``\\xNN`` instead of failing the print."""
    return os.fsencode(path).decode("utf-8", "backslashreplace")


def require_extension(path: str | os.PathLike, extensions: Sequence[str] = IMAGE_EXTENSIONS) -> str:
    """The lower-case extension of ``path`` if it is one of ``extensions``, else an OutputPathError naming them."""
    suffix = Path(path).suffix.lower()
    if suffix not in extensions:
        what = f"'{display_path(suffix)}' images" if suffix else "a file without an extension"
        raise OutputPathError(f"{display_path(path)}: cannot write {what}; use one of {', '.join(extensions)}")
    return suffix


def check_output_path(path: str | os.PathLike, extensions: Sequence[str] = IMAGE_EXTENSIONS) -> Path:
    """Refuse, before any work, an output that could not be written, with an OutputPathError naming it: an
    extension not in ``extensions``, an existing folder or special file, a read-only file, a folder that
    cannot be created or written in. Missing folders are created. Returns the path."""
    path = Path(path)
    require_extension(path, extensions)
    shown = display_path(path)
    if path.is_dir():
        raise OutputPathError(f"{shown} is a folder")
    if path.exists() and not path.is_file():
        raise OutputPathError(f"{shown} exists and is not a regular file")
    if path.is_file() and not os.access(path, os.W_OK):
        raise OutputPathError(f"{shown} is read-only")
    folder = path.parent
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=folder, prefix=TEMP_PREFIX)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise OutputPathError(f"{shown}: cannot write in folder {display_path(folder)}: {exc.strerror}") from None
    return path


@contextlib.contextmanager
def replacing(*paths: str | os.PathLike) -> Iterator[list[Path]]:
    """Temporary paths beside ``paths`` (same extensions) for the block to write; when it ends without an
    exception they are renamed over ``paths`` (``os.replace``, atomic per file), else removed, so a write
    that fails leaves every old file as it was. A symbolic link is kept: the file it points to is replaced."""
    targets = [Path(os.path.realpath(p)) for p in paths]
    temps = [t.with_name(f"{TEMP_PREFIX}{secrets.token_hex(6)}{t.suffix.lower()}") for t in targets]
    try:
        yield temps
        for temp, target in zip(temps, targets, strict=True):
            try:
                os.replace(temp, target)
            except OSError as exc:
                raise ImageWriteError(f"{display_path(target)}: cannot replace the file: {exc.strerror}") from None
    except BaseException:
        for temp in temps:
            with contextlib.suppress(OSError):
                temp.unlink()
        raise


def _sync(path: Path, written_as: Path) -> None:
    """Flush a written file to the disk: some file systems report a full disk only here."""
    try:
        with open(path, "rb") as f:
            os.fsync(f.fileno())
    except OSError as exc:
        raise ImageWriteError(f"{display_path(written_as)}: cannot write image: {exc.strerror}") from None


def exr_pixel_type(image: np.ndarray) -> str:
    """The EXR pixel type: half when every value fits float16 (|x| <= HALF_MAX), else float for the whole
    file, so radiance above the half range is never written as Inf."""
    peak = float(np.max(np.abs(image), initial=0.0))
    return "float" if peak > HALF_MAX else "half"


def _layer_pixels(name: str, layer: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """An AOV layer as float32 (H, W, C) with C its channel count, or a ValueError naming it."""
    if name not in AOV_CHANNELS:
        raise ValueError(f"unknown AOV layer {name!r}; known: {', '.join(AOV_CHANNELS)}")
    n = len(AOV_CHANNELS[name])
    pixels = np.asarray(layer, dtype=np.float32)
    if pixels.ndim == 2:
        pixels = pixels[..., None]
    if pixels.shape != (*shape, n):
        raise ValueError(f"AOV layer {name!r} has shape {np.shape(layer)}, expected {shape} with {n} channel(s)")
    return pixels


def _write_linear(
    path: Path, image: np.ndarray, metadata: dict | None, written_as: Path, layers: Mapping[str, np.ndarray]
) -> None:
    """Write ``image`` with OpenImageIO at ``path`` (the format from its extension), then read it back.

    An EXR also holds ``layers`` (AOV name -> array) as float32 channels named by ``AOV_CHANNELS``; the
    beauty channels are half or float (``exr_pixel_type``)."""
    import OpenImageIO as oiio

    img = np.ascontiguousarray(image, dtype=np.float32)
    exr = path.suffix.lower() == ".exr"
    pixel_type = oiio.HALF if exr and exr_pixel_type(img) == "half" else oiio.FLOAT
    names = list(BEAUTY_CHANNELS[: img.shape[2]])
    formats = [pixel_type] * img.shape[2]
    if exr and layers:
        parts = [img]
        for name, layer in layers.items():
            parts.append(_layer_pixels(name, layer, img.shape[:2]))
            names += AOV_CHANNELS[name]
            formats += [oiio.FLOAT] * len(AOV_CHANNELS[name])
        img = np.ascontiguousarray(np.concatenate(parts, axis=2))
    spec = oiio.ImageSpec(img.shape[1], img.shape[0], img.shape[2], pixel_type)
    if exr:
        spec.channelnames = tuple(names)
        if len(set(formats)) > 1:
            spec.channelformats = tuple(formats)
        spec.attribute("compression", "zip")
    spec.attribute("oiio:ColorSpace", "lin_rec709")
    for name, value in (metadata or {}).items():
        if isinstance(value, bool):
            value = int(value)
        elif isinstance(value, str):  # a file name that is not UTF-8 cannot cross into OpenImageIO as is
            value = value.encode("utf-8", "backslashreplace").decode("utf-8")
        if value is not None:
            spec.attribute(name, value)
    shown = display_path(written_as)
    out = oiio.ImageOutput.create(str(path))
    if out is None:
        raise ImageWriteError(f"{shown}: cannot create image: {oiio.geterror()}")
    try:
        ok = out.open(str(path), spec) and out.write_image(img)
        error = "" if ok else out.geterror()
    finally:
        ok = out.close() and ok
    if not ok:
        raise ImageWriteError(f"{shown}: cannot write image: {error or out.geterror() or 'write failed'}")
    _sync(path, written_as)
    # OpenEXR writes its last bytes when the file is closed and reports no error there: read the file back.
    inp = oiio.ImageInput.open(str(path))
    pixels = None if inp is None else inp.read_image(0, 0, 0, spec.nchannels, oiio.FLOAT)
    if inp is not None:
        inp.close()
    if pixels is None:
        raise ImageWriteError(f"{shown}: the written image cannot be read back: {oiio.geterror() or 'truncated'}")


def read_exr_layers(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """An EXR's layers as float32 arrays: ``"beauty"`` (H, W, 3) from R, G, B and each AOV of
    ``AOV_CHANNELS`` whose channels are all there ((H, W) for one channel, (H, W, 3) for three)."""
    img, spec = _read_pixels(path)
    index = {name: i for i, name in enumerate(spec.channelnames)}
    layers = {}
    for name, channels in ((BEAUTY, BEAUTY_CHANNELS), *AOV_CHANNELS.items()):
        if all(c in index for c in channels):
            layer = img[..., [index[c] for c in channels]]
            layers[name] = np.ascontiguousarray(layer[..., 0] if len(channels) == 1 else layer)
    return layers


def _write_8bit(path: Path, pixels: np.ndarray, written_as: Path) -> None:
    """Encode 8-bit pixels (H, W, C) in memory with Pillow (format from the extension) and write them."""
    from PIL import Image

    fmt = TONEMAPPED_FORMATS[path.suffix.lower()]
    options = {"JPEG": {"quality": JPEG_QUALITY}, "TIFF": {"compression": "tiff_deflate"}}.get(fmt, {})
    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(pixels, dtype=np.uint8)).save(buf, format=fmt, **options)
    try:
        with open(path, "xb") as f:
            f.write(buf.getbuffer())
            f.flush()
            os.fsync(f.fileno())
    except OSError as exc:
        raise ImageWriteError(f"{display_path(written_as)}: cannot write image: {exc.strerror or exc}") from None


@dataclass
class OutputImage:
    """One file of a set written together (``write_outputs``)."""

    path: str | os.PathLike
    image: np.ndarray  # linear (H, W, 3)
    metadata: dict | None = None  # EXR/HDR header attributes
    layers: Mapping[str, np.ndarray] | None = None  # AOV name -> array, written in an EXR only


def _write_one(path: Path, output: OutputImage, target: Path, exposure: float) -> None:
    if require_extension(target) in LINEAR_FORMATS:
        _write_linear(path, output.image, output.metadata, target, output.layers or {})
    else:
        _write_8bit(path, tonemap_8bit(output.image, exposure), target)


def write_outputs(outputs: Sequence[OutputImage], *, exposure: float = 0.0) -> None:
    """Write every output, all or none: each is written to a temporary file first and only when all are
    complete are they renamed over the old files (``replacing``). See ``write_images`` for the formats."""
    targets = [Path(o.path) for o in outputs]
    for target in targets:
        require_extension(target)
    with replacing(*targets) as temps:
        for temp, target, output in zip(temps, targets, outputs, strict=True):
            _write_one(temp, output, target, exposure)


def write_images(
    paths: Sequence[str | os.PathLike],
    image: np.ndarray,
    *,
    exposure: float = 0.0,
    metadata: dict | None = None,
    layers: Mapping[str, np.ndarray] | None = None,
) -> None:
    """Write one linear image to every path, all or none (``write_outputs``).

    The format comes from each extension (``IMAGE_EXTENSIONS``): EXR and Radiance HDR hold the linear
    radiance (EXR as float16, or float32 when a value exceeds ``HALF_MAX``), with ``metadata`` as header
    attributes; an EXR also holds ``layers`` (AOVs, float32 channels named by ``AOV_CHANNELS``). PNG, JPEG
    and TIFF are 8-bit sRGB previews (``tonemap`` at ``exposure``). A failed write raises ImageWriteError;
    an unknown extension OutputPathError.
    """
    write_outputs([OutputImage(p, image, metadata, layers) for p in paths], exposure=exposure)


def write_exr(
    path: str | os.PathLike,
    image: np.ndarray,
    *,
    metadata: dict | None = None,
    layers: Mapping[str, np.ndarray] | None = None,
) -> None:
    """Write a linear float image (scene-referred, Rec.709 primaries) as an EXR, with optional AOV
    ``layers`` (see ``write_images``)."""
    require_extension(path, (".exr",))
    write_images([path], image, metadata=metadata, layers=layers)


def write_png(path: str | os.PathLike, image: np.ndarray, exposure: float = 0.0) -> None:
    """Write an 8-bit sRGB preview of a linear image (see ``tonemap``) as PNG, JPEG or TIFF (the extension)."""
    require_extension(path, TONEMAPPED_EXTENSIONS)
    write_images([path], image, exposure=exposure)


def write_8bit_image(path: str | os.PathLike, pixels: np.ndarray) -> None:
    """Write display-ready 8-bit pixels (a screenshot) as PNG, JPEG or TIFF, replacing the file only when complete."""
    target = Path(path)
    require_extension(target, TONEMAPPED_EXTENSIONS)
    with replacing(target) as (temp,):
        _write_8bit(temp, pixels, target)
