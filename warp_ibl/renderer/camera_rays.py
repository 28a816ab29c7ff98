"""The camera on the device: ``CameraData`` (the conformed film window of ``camera.film_window``) and the
primary ray through a film point."""

from __future__ import annotations

import numpy as np
import warp as wp

from ..scene.description import Camera
from .camera import film_window

SDF_CONE_FRACTION = 0.25  # sphere-tracing hit epsilon, as a fraction of the pixel footprint


@wp.struct
class CameraData:
    """Pinhole camera: the conformed film window on the z = -1 plane of camera space."""

    origin: wp.vec3
    world_from_camera: wp.mat33
    window_min: wp.vec2  # (left, bottom)
    window_size: wp.vec2  # (right - left, top - bottom)
    pixel_cone: float  # SDF hit tolerance per unit distance (a fraction of the pixel's angular size)


def camera_data(camera: Camera, width: int, height: int) -> CameraData:
    """The device camera for an image of ``width`` x ``height`` pixels."""
    win = film_window(camera, width, height)
    m = np.asarray(camera.world_from_camera, dtype=np.float64)
    rot = m[:3, :3]
    cam = CameraData()
    cam.origin = wp.vec3(*m[:3, 3].astype(np.float32))
    cam.world_from_camera = wp.mat33(*rot.astype(np.float32).ravel())
    cam.window_min = wp.vec2(win.left, win.bottom)
    cam.window_size = wp.vec2(win.right - win.left, win.top - win.bottom)
    # SDF hit tolerance per unit distance: a quarter of a pixel's footprint (a full pixel would fatten
    # silhouettes by up to a pixel), scaled by the camera's scale (if any).
    scale = float(np.cbrt(abs(np.linalg.det(rot)))) or 1.0
    cam.pixel_cone = float(SDF_CONE_FRACTION * (win.top - win.bottom) / height / scale)
    return cam


@wp.func
def camera_ray_direction(cam: CameraData, fx: float, fy: float) -> wp.vec3:
    """Direction through film coordinates (fx, fy) in [0, 1]^2, fy = 0 at the top row."""
    x = cam.window_min[0] + cam.window_size[0] * fx
    y = cam.window_min[1] + cam.window_size[1] * (1.0 - fy)
    return wp.normalize(cam.world_from_camera * wp.vec3(x, y, -1.0))
