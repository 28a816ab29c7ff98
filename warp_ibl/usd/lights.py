"""UsdLux lights other than the DomeLight, read into ``warp_ibl.scene.Light`` (the spec is ``usdLux/schema.usda``
in the usd-core wheel).

Read: ``DistantLight`` (``angle``), ``SphereLight`` (``radius``, ``treatAsPoint``), ``RectLight`` (``width``,
``height``, ``texture:file``), ``DiskLight`` (``radius``), ``CylinderLight`` (``length``, ``radius``;
``treatAsLine`` is a hint the spec lets renderers disregard), each with ``intensity``, ``exposure``, ``color``,
``enableColorTemperature`` / ``colorTemperature`` (``UsdLux.BlackbodyTemperatureAsRgb``, divided by its value
at 6500 K so that the default is white, as the spec asks) and ``normalize``; the light's transform and
visibility come from the traversal. Every input is read under its current ``inputs:`` name, or under the older
unprefixed name (``intensity``, ``radius``, ...) when only that is authored.

Not modelled, and reported once per kind naming the prims: ``ShapingAPI`` (cone angle and softness, IES
profiles), light linking and shadow linking collections that exclude anything, ``ShadowAPI`` with shadows
off, the non-physical ``diffuse`` / ``specular`` multipliers when not 1, and light filters.

Light textures (a DomeLight's lat-long map, a RectLight's colour map) are read by ``light_image``: a plain file
directly, an asset inside a ``.usdz`` package (``pkg.usdz[sky.exr]``) through USD's asset resolver, decoded from
memory by OpenImageIO as material textures are (``materials.texture_files``); integer formats are sRGB-decoded,
float formats (EXR, HDR) linear.
"""

from __future__ import annotations

import math

import numpy as np
from pxr import Sdf, Usd, UsdLux

from ..images import expand_channels, srgb_to_linear
from ..lights.default_env import MAX_ENVIRONMENT_WIDTH, read_environment_image
from ..materials import texture_files
from ..scene.description import Light, Scene, Texture
from ..scene.errors import SceneError
from .materials import asset_bytes, asset_file
from .values import finite, where

# (schema class, Light.kind, the geometry inputs it has)
LIGHT_TYPES = (
    (UsdLux.DistantLight, "distant", ("angle",)),
    (UsdLux.SphereLight, "sphere", ("radius",)),
    (UsdLux.RectLight, "rect", ("width", "height")),
    (UsdLux.DiskLight, "disk", ("radius",)),
    (UsdLux.CylinderLight, "cylinder", ("length", "radius")),
)
# Pixel types read as linear (the rest, 8- and 16-bit integers, are sRGB-encoded), as ``images.read_image`` has it.
_LINEAR_PIXEL_TYPES = ("half", "float", "double")
WHITE_POINT_K = 6500.0  # UsdLux: colorTemperature's default, which must give white
# Support-table keys of what ``unmodelled_features`` reports.
UNMODELLED = ("light-shaping", "light-shadow-off", "light-linking", "light-multipliers", "light-filters")


def light_kind(prim: Usd.Prim) -> str | None:
    """The ``Light.kind`` of a supported UsdLux light prim, None for anything else."""
    for schema, kind, _ in LIGHT_TYPES:
        if prim.IsA(schema):
            return kind
    return None


def _input(prim: Usd.Prim, name: str, time):
    """(value, attribute name) of ``inputs:<name>``, else of the older unprefixed ``<name>`` when only that is
    authored, else the schema fallback of ``inputs:<name>`` (None when the prim has neither)."""
    current = prim.GetAttribute(f"inputs:{name}")
    if current and current.HasAuthoredValue():
        return current.Get(time), current.GetName()
    old = prim.GetAttribute(name)
    if old and old.HasAuthoredValue():
        return old.Get(time), old.GetName()
    if current:
        return current.Get(time), current.GetName()
    return None, f"inputs:{name}"


def _number(prim: Usd.Prim, name: str, time, fallback: float) -> float:
    value, attr = _input(prim, name, time)
    return fallback if value is None else finite(value, where(prim, attr, time))


def _flag(prim: Usd.Prim, name: str, time) -> bool:
    value, _ = _input(prim, name, time)
    return bool(value) if value is not None else False


def blackbody_rgb(kelvin: float) -> np.ndarray:
    """UsdLux's colour temperature as a linear RGB multiplier, white at 6500 K (the valid range is 1000 to
    10000 K; ``BlackbodyTemperatureAsRgb`` holds its ends beyond it)."""
    rgb = np.asarray(UsdLux.BlackbodyTemperatureAsRgb(float(kelvin)), dtype=np.float64)
    white = np.asarray(UsdLux.BlackbodyTemperatureAsRgb(WHITE_POINT_K), dtype=np.float64)
    return rgb / white


def emitted_radiance(prim: Usd.Prim, time) -> tuple[float, float, float]:
    """L = intensity * 2^exposure * color (* the colour temperature), UsdLux's fallbacks where unauthored."""
    intensity_fallback = 50000.0 if prim.IsA(UsdLux.DistantLight) else 1.0
    intensity = _number(prim, "intensity", time, intensity_fallback)
    exposure = _number(prim, "exposure", time, 0.0)
    color_value, color_attr = _input(prim, "color", time)
    color = np.ones(3) if color_value is None else np.asarray(color_value, dtype=np.float64).reshape(-1)
    if color.size != 3 or not np.all(np.isfinite(color)):
        raise SceneError(f"must be 3 finite numbers, got {tuple(color)}", **where(prim, color_attr, time))
    if _flag(prim, "enableColorTemperature", time):
        color = color * blackbody_rgb(_number(prim, "colorTemperature", time, WHITE_POINT_K))
    if not -1000.0 < exposure < 1000.0:
        raise SceneError(f"exposure {exposure} is out of range", **where(prim, "inputs:exposure", time))
    scale = intensity * 2.0**exposure
    rgb = color * scale
    if not np.all(np.isfinite(rgb)):
        raise SceneError(f"the emitted radiance {tuple(rgb)} is not finite", **where(prim, "inputs:intensity", time))
    return tuple(float(c) for c in rgb)


def unmodelled_features(prim: Usd.Prim, time) -> list[str]:
    """Support-table keys of the parts of this light that are not modelled (see the module docstring)."""
    keys = []
    if prim.HasAPI(UsdLux.ShapingAPI):
        shaping = UsdLux.ShapingAPI(prim)
        cone = shaping.GetShapingConeAngleAttr().Get(time)
        ies = shaping.GetShapingIesFileAttr().Get(time)
        focus = shaping.GetShapingFocusAttr().Get(time)
        if (cone is not None and cone < 180.0) or (ies and ies.path) or (focus and focus != 0.0):
            keys.append("light-shaping")
    if prim.HasAPI(UsdLux.ShadowAPI):
        enabled = UsdLux.ShadowAPI(prim).GetShadowEnableAttr().Get(time)
        if enabled is False:
            keys.append("light-shadow-off")
    api = UsdLux.LightAPI(prim)
    for collection in (api.GetLightLinkCollectionAPI(), api.GetShadowLinkCollectionAPI()):
        include_root = collection.GetIncludeRootAttr().Get(time)
        excludes = collection.GetExcludesRel().GetTargets()
        includes = collection.GetIncludesRel().GetTargets()
        if include_root is False or excludes or (includes and include_root is not True):
            keys.append("light-linking")
            break
    for name in ("diffuse", "specular"):
        value, _ = _input(prim, name, time)
        if value is not None and value != 1.0:
            keys.append("light-multipliers")
            break
    if api.GetFiltersRel().GetTargets():
        keys.append("light-filters")
    return keys


def read_light(prim: Usd.Prim, world_from_light: np.ndarray, scene: Scene, time) -> Light:
    """A supported UsdLux light prim (``light_kind`` is not None) as a ``Light`` in the world."""
    kind = light_kind(prim)
    _, _, geometry = next(t for t in LIGHT_TYPES if t[1] == kind)
    light = Light(kind=kind, world_from_light=world_from_light, name=str(prim.GetPath()))
    light.radiance = emitted_radiance(prim, time)
    light.normalize = _flag(prim, "normalize", time)
    for name in geometry:
        fallback = getattr(Light, name)
        value = _number(prim, name, time, fallback)
        if value < 0.0:
            _, attr = _input(prim, name, time)
            raise SceneError(f"must not be negative, got {value:g}", **where(prim, attr, time))
        setattr(light, name, value)
    if kind == "distant" and light.angle >= 360.0:
        light.angle = math.nextafter(360.0, 0.0)  # the spec clips the angular diameter to [0, 360)
    if kind == "sphere":
        point = prim.GetAttribute("treatAsPoint")
        light.treat_as_point = bool(point.Get(time)) if point and point.HasAuthoredValue() else False
    if kind == "rect":
        light.texture = _rect_texture(prim, scene, time)
    return light


def _rect_texture(prim: Usd.Prim, scene: Scene, time) -> int:
    """The RectLight's colour map as a scene texture (index), -1 without one; an unreadable file is an error
    naming the prim and the attribute, like a DomeLight's."""
    value, attr_name = _input(prim, "texture:file", time)
    if not isinstance(value, Sdf.AssetPath) or not value.path:
        return -1
    attr = prim.GetAttribute(attr_name)
    resolved, authored = asset_file(attr, value, time)
    at = where(prim, attr_name, time)
    if not resolved:
        raise SceneError(f"texture {value.path!r} not found (looked for {authored})", **at)
    try:
        image = light_image(resolved)
    except SceneError as exc:
        raise SceneError(f"{resolved}: {exc}", **at) from exc
    scene.textures.append(Texture(image=image, name=resolved))
    return len(scene.textures) - 1


def light_image(resolved: str) -> np.ndarray:
    """A light's texture as linear float32 (H, W, 3) from its resolved path: a plain file, or an asset inside a
    package read through USD's asset resolver; ``SceneError`` naming the file when it cannot be read or is wider
    than ``MAX_ENVIRONMENT_WIDTH``."""
    try:
        data = asset_bytes(resolved)
        if data is None:
            return read_environment_image(resolved)
        pixels, pixel_type, _ = texture_files.decode(resolved, data)
    except texture_files.TextureReadError as exc:
        raise SceneError(str(exc), file=resolved) from None
    if pixels.shape[1] > MAX_ENVIRONMENT_WIDTH:
        raise SceneError(f"image is {pixels.shape[1]} texels wide; at most {MAX_ENVIRONMENT_WIDTH} are supported",
                         file=resolved)  # fmt: skip
    if pixel_type not in _LINEAR_PIXEL_TYPES:
        rgb = min(pixels.shape[2], 3)
        pixels[..., :rgb] = srgb_to_linear(pixels[..., :rgb]).astype(np.float32)
    return expand_channels(pixels)
