"""UsdLux lights packed for the device: one ``LightRecord`` per light, in world space, with its UsdLux units.

Units (``usdLux/schema.usda``, LightAPI ``intensity``, ``exposure``, ``normalize``): a light emits radiance
L = intensity * 2^exposure * color (the loader multiplies those into ``Light.radiance``). With ``normalize``
L is divided by the light's world-space size factor: the surface area of a sphere, rect, disk or cylinder
(transform scale included), and for a distant light of half-angle t = angle / 2: pi sin^2 t (t <= pi / 2),
(2 - sin^2 t) pi (t > pi / 2), 1 (t = 0). So a normalized distant light's intensity is the illuminance in
lux on a surface facing it, and a normalized area light's power does not change with its size.

Record kinds and what their fields mean (all world space):

- SPHERE: ``center``, ``radius`` (the transform's mean scale: UsdLux spheres stay spheres here).
- RECT: ``center``; ``axis_u`` / ``axis_v`` the half-width / half-height vectors (local X, Y scaled);
  ``dual_u`` / ``dual_v`` their dual basis in the plane (q = a axis_u + b axis_v has a = q . dual_u);
  ``normal`` the unit emission direction (local -Z as a plane normal); a texture on ``texture``.
- DISK: as RECT with ``axis_u`` / ``axis_v`` the radius vectors (an ellipse under non-uniform scale).
- CYLINDER: ``center``; ``axis_u`` the half-length vector (local X), ``normal`` its unit direction,
  ``radius`` (mean of the radial scales); it emits from its side only.
- DISTANT: a cone of half-angle t towards unit ``normal`` (the light is in that direction): ``cos_max``,
  ``one_minus_cos`` (= 1 - cos t, computed without cancellation). DELTA_DISTANT (angle 0): ``radiance`` is
  the irradiance on a surface facing it.
- POINT (a sphere with treatAsPoint or radius 0): ``center``; ``radiance`` is the intensity I = pi r^2 L
  (L / 4 with normalize), the irradiance a sphere of radius r and radiance L gives far from it.
- ENVIRONMENT: the DomeLight (``lights.environment``), a slot in the selection table.

``power`` is the estimated emitted power's luminance (W-like units: pi A L for one-sided area emitters,
the irradiance times the scene's cross-section pi R^2 for lights at infinity), which light selection uses.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import warp as wp

from ..scene.description import Light
from ..scene.errors import SceneError
from .envmap import LUMINANCE

KIND_ENVIRONMENT = 0
KIND_SPHERE = 1
KIND_RECT = 2
KIND_DISK = 3
KIND_CYLINDER = 4
KIND_DISTANT = 5
KIND_DELTA_DISTANT = 6
KIND_POINT = 7
DELTA_KINDS = (KIND_DELTA_DISTANT, KIND_POINT)
AREA_KINDS = (KIND_SPHERE, KIND_RECT, KIND_DISK, KIND_CYLINDER)  # intersectable: rays hit them

MIN_SIZE = 1.0e-12  # a world size below this is zero (a point sphere, a light with no area)
SCALE_TOLERANCE = 1.0e-3  # relative spread of scales above which a sphere or cylinder is approximated


@wp.struct
class LightRecord:
    kind: int
    center: wp.vec3
    axis_u: wp.vec3
    axis_v: wp.vec3
    dual_u: wp.vec3
    dual_v: wp.vec3
    normal: wp.vec3
    radius: float
    cos_max: float
    one_minus_cos: float
    radiance: wp.vec3
    area: float
    texture: int


@dataclass
class PackedLight:
    record: object  # LightRecord
    kind: int
    power: float  # for light selection (see the module docstring); lights at infinity: per unit pi R^2
    at_infinity: bool
    bounds: tuple[np.ndarray, np.ndarray] | None  # world box of an intersectable light
    warnings: list[str]


def _lum(c) -> float:
    return float(np.asarray(LUMINANCE) @ np.asarray(c, dtype=np.float64))


def distant_size_factor(half_angle: float) -> float:
    """UsdLux's sizeFactor of a distant light (see the module docstring)."""
    if half_angle <= 0.0:
        return 1.0
    s2 = math.sin(half_angle) ** 2
    return math.pi * s2 if half_angle <= 0.5 * math.pi else math.pi * (2.0 - s2)


def _vec(v) -> wp.vec3:
    return wp.vec3(*(float(x) for x in v))


def _unit(v: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v / n if n > 0 else v


def _record(kind: int, radiance, **fields) -> LightRecord:
    r = LightRecord()
    r.kind = kind
    for name in ("center", "axis_u", "axis_v", "dual_u", "dual_v", "normal"):
        setattr(r, name, _vec(fields.get(name, (0.0, 0.0, 0.0))))
    r.radius = float(fields.get("radius", 0.0))
    r.cos_max = float(fields.get("cos_max", 1.0))
    r.one_minus_cos = float(fields.get("one_minus_cos", 0.0))
    r.radiance = _vec(radiance)
    r.area = float(fields.get("area", 0.0))
    r.texture = int(fields.get("texture", -1))
    return r


def _check(light: Light, what: str, value: float) -> float:
    value = float(value)
    if not math.isfinite(value) or value < 0.0:
        raise SceneError(f"{what} must be a finite non-negative number, got {value}", prim=light.name)
    return value


def _plane_duals(u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Vectors with dual_u . u = 1, dual_u . v = 0 (and the reverse) in the plane of u and v."""
    g = np.array([[u @ u, u @ v], [u @ v, v @ v]])
    inv = np.linalg.inv(g)
    return inv[0, 0] * u + inv[0, 1] * v, inv[1, 0] * u + inv[1, 1] * v


def pack_light(light: Light, num_textures: int = 0) -> PackedLight | None:
    """The device record of one light, or None (with a warning in the caller) when it emits nothing.

    Raises SceneError for values no renderer could use (negative sizes, a non-finite transform)."""
    m = np.asarray(light.world_from_light, dtype=np.float64).reshape(4, 4)
    if not np.all(np.isfinite(m)):
        raise SceneError("the light's transform is not finite", prim=light.name)
    a, c = m[:3, :3], m[:3, 3]
    if not abs(np.linalg.det(a)) > 0.0:
        raise SceneError("the light's transform is singular (a zero scale)", prim=light.name)
    radiance = np.asarray(light.radiance, dtype=np.float64).reshape(-1)[:3]
    if radiance.size == 1:
        radiance = np.repeat(radiance, 3)
    if not np.all(np.isfinite(radiance)):
        raise SceneError(f"radiance {tuple(radiance)} is not finite", prim=light.name)
    warnings: list[str] = []
    if np.any(radiance < 0.0):
        warnings.append(f"light {light.name}: negative emission {tuple(radiance)} clamped to 0")
        radiance = np.maximum(radiance, 0.0)
    if not radiance.max() > 0.0:
        return None
    normal_map = np.linalg.inv(a).T  # plane normals transform by the inverse transpose
    kind = light.kind
    if kind == "distant":
        half = min(max(math.radians(_check(light, "angle", light.angle)) * 0.5, 0.0), math.pi)
        toward = _unit(a @ np.array([0.0, 0.0, 1.0]))  # it emits along local -Z: the light lies along +Z
        if half <= 0.0:
            e = radiance  # a parallel light: the value is the irradiance on a surface facing it
            return PackedLight(_record(KIND_DELTA_DISTANT, e, normal=toward), KIND_DELTA_DISTANT, _lum(e), True,
                               None, warnings)  # fmt: skip
        le = radiance / distant_size_factor(half) if light.normalize else radiance
        one_minus = 2.0 * math.sin(0.5 * half) ** 2
        irradiance = le * distant_size_factor(half)
        rec = _record(KIND_DISTANT, le, normal=toward, cos_max=math.cos(half), one_minus_cos=one_minus)
        return PackedLight(rec, KIND_DISTANT, _lum(irradiance), True, None, warnings)

    scales = np.linalg.norm(a, axis=0)  # the lengths of the light's local axes in the world
    if kind == "sphere":
        r_local = _check(light, "radius", light.radius)
        s = float(np.cbrt(abs(np.linalg.det(a))))
        if np.ptp(scales) > SCALE_TOLERANCE * scales.max():
            warnings.append(f"light {light.name}: a SphereLight under non-uniform scale is drawn as a sphere of "
                            "its mean scale")  # fmt: skip
        r = r_local * s
        if light.treat_as_point or r <= MIN_SIZE:
            # A zero-radius sphere: the intensity of the sphere it stands for (normalize: L / (4 pi r^2) * pi r^2).
            intensity = radiance / 4.0 if light.normalize else radiance * math.pi * r * r
            if not intensity.max() > 0.0:
                return None
            return PackedLight(_record(KIND_POINT, intensity, center=c), KIND_POINT, 4.0 * math.pi * _lum(intensity),
                               False, None, warnings)  # fmt: skip
        area = 4.0 * math.pi * r * r
        le = radiance / area if light.normalize else radiance
        rec = _record(KIND_SPHERE, le, center=c, radius=r, area=area)
        return PackedLight(rec, KIND_SPHERE, math.pi * area * _lum(le), False, (c - r, c + r), warnings)

    if kind in ("rect", "disk"):
        if kind == "rect":
            hu = 0.5 * _check(light, "width", light.width)
            hv = 0.5 * _check(light, "height", light.height)
        else:
            hu = hv = _check(light, "radius", light.radius)
        u, v = a @ np.array([hu, 0.0, 0.0]), a @ np.array([0.0, hv, 0.0])
        cross = float(np.linalg.norm(np.cross(u, v)))
        if cross <= MIN_SIZE:
            return None
        area = 4.0 * cross if kind == "rect" else math.pi * cross
        le = radiance / area if light.normalize else radiance
        normal = _unit(normal_map @ np.array([0.0, 0.0, -1.0]))
        du, dv = _plane_duals(u, v)
        texture = int(light.texture) if kind == "rect" and 0 <= light.texture < num_textures else -1
        code = KIND_RECT if kind == "rect" else KIND_DISK
        rec = _record(code, le, center=c, axis_u=u, axis_v=v, dual_u=du, dual_v=dv, normal=normal, area=area,
                      texture=texture)  # fmt: skip
        corners = np.array([c + su * u + sv * v for su in (-1, 1) for sv in (-1, 1)])
        return PackedLight(rec, code, math.pi * area * _lum(le), False, (corners.min(0), corners.max(0)), warnings)

    if kind == "cylinder":
        half_len = 0.5 * _check(light, "length", light.length)
        r_local = _check(light, "radius", light.radius)
        axis = a @ np.array([half_len, 0.0, 0.0])
        radial = (scales[1] + scales[2]) * 0.5
        if abs(scales[1] - scales[2]) > SCALE_TOLERANCE * max(scales[1], scales[2]):
            warnings.append(f"light {light.name}: a CylinderLight under non-uniform radial scale is drawn with its "
                            "mean radius")  # fmt: skip
        r = r_local * radial
        h = float(np.linalg.norm(axis))
        if r <= MIN_SIZE or h <= MIN_SIZE:
            return None  # treatAsLine is a hint renderers may disregard; a zero-area cylinder emits nothing
        area = 2.0 * math.pi * r * 2.0 * h
        le = radiance / area if light.normalize else radiance
        rec = _record(KIND_CYLINDER, le, center=c, axis_u=axis, normal=axis / h, radius=r, area=area)
        ext = np.abs(axis) + r
        return PackedLight(rec, KIND_CYLINDER, math.pi * area * _lum(le), False, (c - ext, c + ext), warnings)
    raise SceneError(f"unknown light kind {kind!r} (expected one of distant, sphere, rect, disk, cylinder)",
                     prim=light.name)  # fmt: skip
