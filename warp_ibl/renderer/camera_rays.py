"""The camera on the device: ``CameraData`` (the conformed film window of ``camera.film_window``, the
clipping planes) and the primary ray through a film point."""

from __future__ import annotations

import math

import numpy as np
import warp as wp

from ..scene.description import Camera
from ..scene.errors import SceneError
from .camera import film_window

SDF_CONE_FRACTION = 0.25  # where the SDF march probes for a crossing, in pixel footprints (docs/sdf.md)
FLOAT32_MAX = wp.constant(3.4028234e38)  # an infinite far plane, as a float32 distance


@wp.struct
class CameraData:
    """Pinhole camera: the conformed film window on the z = -1 plane of camera space."""

    origin: wp.vec3
    world_from_camera: wp.mat33
    window_min: wp.vec2  # (left, bottom)
    window_size: wp.vec2  # (right - left, top - bottom)
    pixel_cone: float  # SDF hit tolerance per unit distance (a fraction of the pixel's angular size)
    near: float  # clipping planes z = -near, z = -far in camera space (far may be inf)
    far: float


@wp.struct
class CameraRay:
    """A primary ray: it starts on the near plane and sees geometry up to ``t_max`` (the far plane)."""

    origin: wp.vec3
    direction: wp.vec3
    t_max: float


def camera_data(camera: Camera, width: int, height: int) -> CameraData:
    """The device camera for an image of ``width`` x ``height`` pixels."""
    win = film_window(camera, width, height)
    m = np.asarray(camera.world_from_camera, dtype=np.float64)
    rot = m[:3, :3]
    det = np.linalg.det(rot) if np.all(np.isfinite(m)) else float("nan")
    if not abs(det) > 1e-300:
        raise SceneError("the camera's transform is singular or not finite (a zero scale?): it sees nothing",
                         prim=camera.name)  # fmt: skip
    near, far = (float(x) for x in camera.clipping_range)
    if not (0.0 <= near < far) or math.isnan(far) or not math.isfinite(near):
        raise SceneError(f"clipping range {camera.clipping_range} must have 0 <= near < far", prim=camera.name)
    cam = CameraData()
    cam.origin = wp.vec3(*m[:3, 3].astype(np.float32))
    cam.world_from_camera = wp.mat33(*rot.astype(np.float32).ravel())
    cam.window_min = wp.vec2(win.left, win.bottom)
    cam.window_size = wp.vec2(win.right - win.left, win.top - win.bottom)
    # The pixel footprint per unit distance that the SDF march probes with (a quarter of a pixel), scaled by
    # the camera's scale (if any); it never makes a hit (docs/sdf.md).
    scale = float(np.cbrt(abs(det))) or 1.0
    cam.pixel_cone = float(SDF_CONE_FRACTION * (win.top - win.bottom) / height / scale)
    cam.near = near
    cam.far = min(far, FLOAT32_MAX)
    return cam


@wp.func
def camera_ray_direction(cam: CameraData, fx: float, fy: float) -> wp.vec3:
    """Direction through film coordinates (fx, fy) in [0, 1]^2, fy = 0 at the top row."""
    x = cam.window_min[0] + cam.window_size[0] * fx
    y = cam.window_min[1] + cam.window_size[1] * (1.0 - fy)
    return wp.normalize(cam.world_from_camera * wp.vec3(x, y, -1.0))


@wp.func
def camera_ray(cam: CameraData, fx: float, fy: float) -> CameraRay:
    """The primary ray through film point (fx, fy), clipped to the camera's clipping range.

    The camera-space point at depth z on the pixel's line is z (x, y, -1), so the planes z = -near and
    z = -far lie at world distances near |M v| and far |M v| along the ray, v = (x, y, -1), M the camera's
    linear part (scale included)."""
    x = cam.window_min[0] + cam.window_size[0] * fx
    y = cam.window_min[1] + cam.window_size[1] * (1.0 - fy)
    w = cam.world_from_camera * wp.vec3(x, y, -1.0)
    length = wp.length(w)
    r = CameraRay()
    r.direction = w / length
    t_near = cam.near * length
    r.origin = cam.origin + r.direction * t_near
    r.t_max = wp.min(cam.far * length, FLOAT32_MAX) - t_near
    return r
