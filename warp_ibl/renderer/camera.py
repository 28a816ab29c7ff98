"""Pinhole camera model shared by the renderer and the preview.

The film window is the camera's aperture (with its offsets) at distance ``focal_length`` down -Z.
It is conformed to the image aspect the way UsdRender's default ``expandAperture`` policy does:
the aperture only grows, so nothing authored is cropped.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..scene.description import Camera


@dataclass(frozen=True)
class FilmWindow:
    """The conformed window on the z = -1 plane in camera space: x in [left, right], y in [bottom, top]."""

    left: float
    right: float
    bottom: float
    top: float


def film_window(camera: Camera, width: int, height: int) -> FilmWindow:
    h_ap, v_ap = float(camera.horizontal_aperture), float(camera.vertical_aperture)
    image_aspect = width / height
    if h_ap / v_ap < image_aspect:
        h_ap = v_ap * image_aspect
    else:
        v_ap = h_ap / image_aspect
    f = float(camera.focal_length)
    cx = float(camera.horizontal_aperture_offset) / f
    cy = float(camera.vertical_aperture_offset) / f
    hx, hy = 0.5 * h_ap / f, 0.5 * v_ap / f
    return FilmWindow(cx - hx, cx + hx, cy - hy, cy + hy)


def primary_ray(camera: Camera, width: int, height: int, px: float, py: float) -> tuple[np.ndarray, np.ndarray]:
    """World-space origin and unit direction through image point (px, py) in pixels, y down (row 0 on top)."""
    w = film_window(camera, width, height)
    x = w.left + (w.right - w.left) * (px / width)
    y = w.top - (w.top - w.bottom) * (py / height)
    m = np.asarray(camera.world_from_camera, dtype=np.float64)
    d = m[:3, :3] @ np.array([x, y, -1.0])
    return m[:3, 3].copy(), d / np.linalg.norm(d)


def look_at(eye, target, up=(0.0, 1.0, 0.0)) -> np.ndarray:
    """world_from_camera for a camera at ``eye`` looking at ``target`` (camera looks down -Z)."""
    eye, target, up = (np.asarray(v, dtype=np.float64) for v in (eye, target, up))
    back = eye - target
    back /= np.linalg.norm(back)
    right = np.cross(up, back)
    if np.linalg.norm(right) < 1e-9:  # looking straight along up: pick another up
        right = np.cross(np.array([0.0, 0.0, 1.0]), back)
    right /= np.linalg.norm(right)
    true_up = np.cross(back, right)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = right, true_up, back, eye
    return m


def camera_from_fov(eye, target, vertical_fov_deg: float, aspect: float = 1.0) -> Camera:
    """A Camera with the given vertical field of view (apertures in USD's tenths of a unit)."""
    v_ap = 20.955 / aspect
    focal = 0.5 * v_ap / np.tan(np.radians(vertical_fov_deg) * 0.5)
    return Camera(
        world_from_camera=look_at(eye, target),
        focal_length=focal,
        horizontal_aperture=20.955,
        vertical_aperture=v_ap,
        name="look_at",
    )
