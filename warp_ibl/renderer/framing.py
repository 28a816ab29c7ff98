"""A default camera for stages without one: frame the scene's bounds from the front, slightly above."""

from __future__ import annotations

import numpy as np

from ..scene.description import Camera, Scene
from .camera import camera_from_fov

DEFAULT_FOV_DEG = 40.0


def framed_bounds(scene: Scene, boxes=()) -> tuple[np.ndarray, np.ndarray]:
    """World AABB of the implicit shapes plus ``boxes`` (the (lo, hi) of meshes and SDF solids, which
    their geometry modules compute); a unit box at the origin when nothing is bounded."""
    from ..geometry.shapes import shapes_bounds

    boxes = list(boxes)
    if scene.shapes:
        boxes.append(shapes_bounds(scene.shapes))
    boxes = [(np.asarray(lo, float), np.asarray(hi, float)) for lo, hi in boxes if np.all(np.isfinite(lo))]
    if not boxes:
        return np.full(3, -1.0), np.full(3, 1.0)
    return np.min([b[0] for b in boxes], axis=0), np.max([b[1] for b in boxes], axis=0)


def default_camera(scene: Scene, boxes=(), aspect: float = 1.0) -> Camera:
    """``frame_bounds`` of ``framed_bounds(scene, boxes)``: the meshes' and SDF solids' boxes plus the shapes'."""
    return frame_bounds(*framed_bounds(scene, boxes), aspect)


def frame_bounds(lo, hi, aspect: float = 1.0) -> Camera:
    """Look at the box's centre from +Z and a little above, far enough that the bounding sphere fits; a unit
    box at the origin stands in for an empty (lo = +inf) or non-finite box."""
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        lo, hi = np.full(3, -1.0), np.full(3, 1.0)
    center = 0.5 * (lo + hi)
    radius = max(0.5 * float(np.linalg.norm(hi - lo)), 1e-3)
    direction = np.array([0.0, 0.35, 1.0])
    direction /= np.linalg.norm(direction)
    distance = radius / np.sin(np.radians(DEFAULT_FOV_DEG) * 0.5)
    cam = camera_from_fov(center + direction * distance, center, DEFAULT_FOV_DEG, aspect)
    cam.name = "default (frames the scene bounds)"
    return cam
