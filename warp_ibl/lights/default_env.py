"""The default environment (a procedural sky made at run time) and loading environment maps from files.

No Warp and no pxr at import: the USD loader reads dome textures through ``read_environment_image`` too.
"""

from __future__ import annotations

import functools
import math
from pathlib import Path

import numpy as np

from ..scene.description import Environment
from ..scene.errors import SceneError

# Sun placement: elevation above the horizon and direction in the horizontal plane (world = dome frame).
SUN_ELEVATION_DEG = 35.0
SUN_AZIMUTH = (1.0, -1.0)  # (x, z): between +X and -Z, so a camera looking down -Z sees lit and shadowed sides
SUN_RADIUS_DEG = 1.25  # angular radius of the disc (the real sun's is 0.27 deg; this one spans a few texels)
SUN_TO_SKY = 3.0  # the sun's irradiance on a horizontal surface, in units of the sky's
SUN_COLOR = (1.0, 0.93, 0.82)
ZENITH = (0.30, 0.45, 0.85)
HORIZON = (0.85, 0.90, 1.00)
GROUND = (0.28, 0.25, 0.22)
SUPERSAMPLE = 8  # per-texel sub-samples (per axis) for the sun disc's coverage
# The widest environment the device tables take: ``lights.envmap`` keeps each row's sampling guide as uint16.
MAX_ENVIRONMENT_WIDTH = 65536
_NO_REASON = "the file is truncated or corrupt (the decoder gave no reason)"


def sun_direction() -> np.ndarray:
    """Unit direction towards the default sun."""
    e = math.radians(SUN_ELEVATION_DEG)
    ax, az = SUN_AZIMUTH
    n = math.hypot(ax, az)
    return np.array([math.cos(e) * ax / n, math.sin(e), math.cos(e) * az / n])


def _sky(d: np.ndarray) -> np.ndarray:
    """Radiance of the sky dome and ground without the sun: (..., 3)."""
    y = d[..., 1:2]
    up = np.sqrt(np.clip(y, 0.0, 1.0))
    sky = np.asarray(HORIZON) * (1.0 - up) + np.asarray(ZENITH) * up
    # A faint glow around the sun (forward scattering), so the sky is brighter on the sun's side.
    cos_sun = d @ sun_direction()
    sky = sky * (1.0 + 0.6 * np.exp((cos_sun - 1.0) * 4.0))[..., None]
    # The ground: darker below the horizon, a little lighter towards it.
    ground = np.asarray(GROUND) * (1.0 + 0.5 * np.exp(8.0 * np.minimum(y, 0.0)))
    return np.where(y >= 0.0, sky, ground)


@functools.cache
def _default_image(width: int, height: int) -> np.ndarray:
    from .latlong import uv_to_direction  # imports Warp: only when the sky is made

    jj, ii = np.meshgrid(np.arange(width), np.arange(height))
    d = uv_to_direction((jj + 0.5) / width, (ii + 0.5) / height)
    image = _sky(d)

    # Sun disc coverage per texel by supersampling the texels near it (exact enough, deterministic).
    sun = sun_direction()
    cos_r = math.cos(math.radians(SUN_RADIUS_DEG))
    near = d @ sun > math.cos(math.radians(SUN_RADIUS_DEG) + 2.0 * math.pi / min(width, 2 * height) * 2.0)
    ni, nj = np.nonzero(near)
    s = (np.arange(SUPERSAMPLE) + 0.5) / SUPERSAMPLE
    su, sv = np.meshgrid(s, s)
    sub = uv_to_direction((nj[:, None] + su.ravel()) / width, (ni[:, None] + sv.ravel()) / height)
    # Weight sub-samples by sin(theta) so coverage is a fraction of the texel's solid angle.
    sin_t = np.sin(np.pi * (ni[:, None] + sv.ravel()) / height)
    inside = (sub @ sun > cos_r) * sin_t
    coverage = inside.sum(axis=1) / np.maximum(sin_t.sum(axis=1), 1e-300)

    # Sun radiance: its horizontal irradiance is SUN_TO_SKY x the sky's (luminance, on the texel grid).
    lum = np.array([0.2126, 0.7152, 0.0722])
    theta_edges = np.pi * np.arange(height + 1) / height
    omega = (2.0 * np.pi / width) * (np.cos(theta_edges[:-1]) - np.cos(theta_edges[1:]))
    cos_up = np.maximum(d[..., 1], 0.0)
    e_sky = float(((image @ lum) * cos_up * omega[:, None]).sum())
    sun_solid_angle = float((coverage * omega[ni]).sum())
    sun_lum = SUN_TO_SKY * e_sky / (sun_solid_angle * sun[1] * float(np.asarray(SUN_COLOR) @ lum))
    image[ni, nj] = image[ni, nj] * (1.0 - coverage[:, None]) + np.asarray(SUN_COLOR) * sun_lum * coverage[:, None]
    image = image.astype(np.float32)
    image.setflags(write=False)
    return image


@functools.cache
def make_default_environment(width: int = 512, height: int = 256) -> Environment:
    """A deterministic procedural sky: gradient, darker ground, a small bright sun (35 deg up, towards +X/-Z).

    Sky radiance is about 0.5-1; the sun's irradiance on a horizontal surface is 3x the sky's, so a grey
    0.18 diffuse object exposes sensibly at exposure 0. The returned object is shared (cached): copy
    it before changing it.
    """
    return Environment(image=_default_image(int(width), int(height)), name="default sky")


def image_problem(exc: SceneError) -> str:
    """What went wrong in an image-reading ``SceneError``, without its file name, and never empty."""
    text = str(exc)
    if exc.file and text.startswith(f"{exc.file}: "):
        text = text[len(exc.file) + 2 :]
    text = " ".join(text.split())
    return f"{text} {_NO_REASON}" if text.endswith(":") else text or _NO_REASON


def _image_width(path: str | Path) -> int | None:
    """The width in the file's header (None when the header cannot be read: ``read_image`` says why)."""
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        oiio.geterror()  # clear it: read_image reports the problem
        return None
    try:
        return int(inp.spec().width)
    finally:
        inp.close()


def read_environment_image(path: str | Path) -> np.ndarray:
    """A lat-long image as float32 (H, W, 3); ``SceneError`` naming the file, with a non-empty reason, when it
    cannot be read or is wider than ``MAX_ENVIRONMENT_WIDTH`` (checked from the header, before decoding)."""
    from ..images import expand_channels, read_image

    width = _image_width(path) if Path(path).is_file() else None
    if width is not None and width > MAX_ENVIRONMENT_WIDTH:
        raise SceneError(
            f"environment image is {width} texels wide; at most {MAX_ENVIRONMENT_WIDTH} are supported", file=str(path)
        )
    try:
        image = read_image(path)
    except SceneError as exc:
        raise SceneError(image_problem(exc), file=str(path)) from exc
    return expand_channels(image)


def load_environment(path: str | Path, name: str | None = None) -> Environment:
    """Read an EXR/HDR lat-long map (USD DomeLight convention) into an Environment (scale 1, no rotation)."""
    return Environment(image=read_environment_image(path), name=name if name is not None else Path(path).stem)
