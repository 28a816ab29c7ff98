"""The VTK camera from the renderer's camera: looking through it, an overview of it, and its frustum.

The camera model is ``warp_ibl.renderer.camera``'s (film window after aperture conform, ``primary_ray``)
and a stage without a camera gets ``renderer.framing.default_camera``, so a from-camera preview and a
render of the same size agree pixel for pixel. What is left here is the translation into VTK's terms.
"""

from __future__ import annotations

import math

import numpy as np

from ..lights.envmap import rotation_part
from ..renderer.camera import film_window, primary_ray
from ..renderer.framing import default_camera
from ..scene.description import Camera, Scene
from .bounds import SceneBounds


def preview_camera(scene: Scene, bounds: SceneBounds) -> Camera:
    """The render camera, or the renderer's default framing of the scene when the stage has none."""
    return scene.camera if scene.camera is not None else default_camera(scene, bounds.framed)


def _axes(camera: Camera) -> np.ndarray:
    """The camera's axes (columns right, up, back): the orthogonal factor of its matrix. Exact for rigid
    motion and uniform scale (the renderer's rays do not change under a uniform scale); a sheared camera
    matrix is approximated."""
    return rotation_part(camera.world_from_camera)


def apply_camera(plotter, camera: Camera, width: int, height: int) -> None:
    """Make the VTK camera the renderer's pinhole: same eye, axes, vertical field of view and off-centre
    window (``film_window`` after aperture conform), for a ``width x height`` window."""
    w = film_window(camera, width, height)
    eye = np.asarray(camera.world_from_camera, dtype=np.float64)[:3, 3]
    r = _axes(camera)
    cam = plotter.camera
    cam.position = tuple(eye)
    cam.focal_point = tuple(eye - r[:, 2])
    cam.up = tuple(r[:, 1])
    half_h = 0.5 * (w.top - w.bottom)
    half_w = 0.5 * (w.right - w.left)
    cam.view_angle = math.degrees(2.0 * math.atan(half_h))
    # vtkCamera's window centre is in units of the half window, y up.
    vtk_cam = plotter.renderer.GetActiveCamera()
    vtk_cam.SetWindowCenter(0.5 * (w.left + w.right) / half_w, 0.5 * (w.bottom + w.top) / half_h)
    plotter.camera_set = True
    plotter.renderer.ResetCameraClippingRange()


def set_overview_camera(plotter, camera: Camera, box) -> None:
    """Look at ``box`` (lo, hi) from behind, to the right of and above the render camera (+Y up)."""
    r = _axes(camera)
    d = r[:, 2] + 0.7 * r[:, 0] + np.array([0.0, 0.9, 0.0])
    if not np.all(np.isfinite(d)) or np.linalg.norm(d) < 1e-6:
        d = np.array([1.0, 0.8, 1.6])
    d /= np.linalg.norm(d)
    lo, hi = (np.asarray(b, dtype=np.float64) for b in box)
    center = 0.5 * (lo + hi)
    up = np.array([0.0, 1.0, 0.0])
    if abs(float(d @ up)) > 0.99:
        up = np.array([0.0, 0.0, -1.0])
    cam = plotter.camera
    cam.focal_point = tuple(center)
    cam.position = tuple(center + d * max(float(np.linalg.norm(hi - lo)), 1e-3))
    cam.up = tuple(up)
    cam.view_angle = 30.0
    # Fit the box (not every actor: a large floor would shrink the objects to dots), keeping the direction.
    plotter.renderer.ResetCamera(lo[0], hi[0], lo[1], hi[1], lo[2], hi[2])
    plotter.renderer.ResetCameraClippingRange()  # but clip against everything drawn
    plotter.camera_set = True


def frustum_polydata(camera: Camera, width: int, height: int, depth: float):
    """The render camera's corner rays (``primary_ray`` through the image corners) up to ``depth`` along
    the view axis, the image's outline there, and a small triangle above its top edge marking up."""
    import pyvista as pv

    fwd = -_axes(camera)[:, 2]
    # Image points in pixels (y down): the corners, then the triangle over the top edge's middle.
    px = [(0, height), (width, height), (width, 0), (0, 0)]
    px += [(0.3 * width, -0.025 * height), (0.7 * width, -0.025 * height), (0.5 * width, -0.25 * height)]
    rays = [primary_ray(camera, width, height, x, y) for x, y in px]
    pts = [rays[0][0]] + [o + d * (depth / max(float(d @ fwd), 1e-6)) for o, d in rays]  # the eye first
    lines = [2, 0, 1, 2, 0, 2, 2, 0, 3, 2, 0, 4, 5, 1, 2, 3, 4, 1, 4, 5, 6, 7, 5]
    return pv.PolyData(np.array(pts), lines=np.array(lines))
