"""The pyvista plotter: ``preview`` puts a ``Scene``'s geometry, lights, sky and camera in one,
``geometry_mask`` reads its silhouette back.

The actors come from the other modules (``tessellate``, ``isosurface``, ``lights``, ``sky``, ``camera``); this one
owns the window: offscreen or not, the order actors are added in, the screenshot, and the depth buffer
read for comparisons with the renderer's ``coverage_mask``.

Headless machines render offscreen through EGL (Debian ``libegl1 libgl1-mesa-dri``): VTK picks its
window class when it creates the first render window, and ``preview`` sets
``VTK_DEFAULT_OPENGL_WINDOW=vtkEGLRenderWindow`` before that when there is no display and the variable
is unset, as an X window cannot open there.
"""

from __future__ import annotations

import os
import sys
import time
import warnings
from dataclasses import dataclass, field

import numpy as np

from ..images import write_8bit_image
from ..scene.description import Camera, Scene
from .bounds import SceneBounds, merge_boxes, scene_bounds
from .camera import apply_camera, frustum_polydata, preview_camera, set_overview_camera
from .colors import base_color, triangle_materials
from .isosurface import MAX_SDF_TRIANGLES, MAX_TRIANGLES_PER_SOLID, sdf_solid_polydata
from .lights import DrawnLight, add_lights
from .sky import brightest_direction, env_background_image
from .tessellate import mesh_polydata, shape_polydata, valid_triangles

BACKGROUND = (0.32, 0.34, 0.38)  # shown where there is no environment (and behind it while it loads)
SUN_COLOR = (1.0, 0.85, 0.2)  # the marker at the environment's brightest direction
FRUSTUM_COLOR = (0.95, 0.3, 0.25)


def has_display() -> bool:
    """True where an interactive window can open (always on Windows/macOS; X11 or Wayland on Linux)."""
    if sys.platform in ("win32", "darwin"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def _import_pyvista(off_screen: bool):
    if off_screen and not has_display():
        os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    import pyvista as pv

    return pv


@dataclass
class PreviewInfo:
    """What ``preview`` built, kept on the plotter (``preview_info(plotter)``)."""

    scene: Scene
    camera: Camera
    width: int
    height: int
    from_camera: bool
    bounds: SceneBounds
    geometry_actors: list = field(default_factory=list)
    overlay_actors: list = field(default_factory=list)  # sky first, then sun marker, frustum: not geometry
    lights: list[DrawnLight] = field(default_factory=list)  # the scene's lights as drawn, in scene order
    light_actors: list = field(default_factory=list)  # their actors (not geometry either)
    warnings: list[str] = field(default_factory=list)  # lights not drawn, and why
    sun_direction: np.ndarray | None = None
    sun_marker: np.ndarray | None = None  # where the sun marker is drawn
    timings: dict = field(default_factory=dict)


def _add_meshes(plotter, scene: Scene, info: PreviewInfo) -> None:
    by_mesh: dict[int, list] = {}
    for inst in scene.instances:
        if 0 <= inst.mesh < len(scene.meshes):
            by_mesh.setdefault(inst.mesh, []).append(inst)
    for mesh_index, instances in by_mesh.items():
        mesh = scene.meshes[mesh_index]
        poly = mesh_polydata(mesh)  # one PolyData per mesh, shared by all of its instances
        if poly.n_cells == 0:
            continue
        variants: dict[int, object] = {}  # instance material -> the (shallow) copy carrying its colours
        for inst in instances:
            mats = triangle_materials(mesh, inst.material)[valid_triangles(mesh)]
            distinct = np.unique(mats)
            kwargs = {}
            if len(distinct) == 1:
                kwargs["color"] = base_color(scene, int(distinct[0]))
                data = poly
            else:
                data = variants.get(inst.material)
                if data is None:
                    table = np.array([base_color(scene, int(k)) for k in distinct])
                    rgb = table[np.searchsorted(distinct, mats)]
                    data = poly.copy(deep=False)
                    data.cell_data["base_color"] = (rgb * 255.0 + 0.5).astype(np.uint8)
                    variants[inst.material] = data
                kwargs.update(scalars="base_color", rgb=True, preference="cell")
            actor = plotter.add_mesh(data, user_matrix=np.asarray(inst.world_from_object, dtype=np.float64), **kwargs)
            info.geometry_actors.append(actor)


def _add_shapes(plotter, scene: Scene, info: PreviewInfo) -> None:
    for shape in scene.shapes:
        poly = shape_polydata(shape)
        if poly.n_cells == 0:
            continue
        actor = plotter.add_mesh(
            poly,
            color=base_color(scene, shape.material),
            user_matrix=np.asarray(shape.world_from_object, dtype=np.float64),
            smooth_shading=shape.kind != "cube",
        )
        info.geometry_actors.append(actor)


def _add_sdf_solids(plotter, scene: Scene, info: PreviewInfo, resolution: int) -> None:
    budget = max(min(MAX_TRIANGLES_PER_SOLID, MAX_SDF_TRIANGLES // max(len(scene.sdf_solids), 1)), 50_000)
    for solid in scene.sdf_solids:
        surf = sdf_solid_polydata(solid, resolution, info.timings, clip=info.bounds.region, max_triangles=budget)
        if surf.n_cells:
            info.geometry_actors.append(plotter.add_mesh(surf, color=base_color(scene, solid.material)))


def _add_environment(plotter, scene: Scene, info: PreviewInfo, pv) -> None:
    from vtkmodules.vtkRenderingCore import vtkSkybox  # not `import vtk`: that loads every module (0.8 s)

    env = scene.environment
    if env is None and scene.lights:
        return  # the renderer's rule: lights without a dome see a black sky, and no built-in one
    if env is None:
        from ..lights.default_env import make_default_environment

        env = make_default_environment()  # the renderer lights stages without a dome with this sky
    sky = vtkSkybox()
    sky.SetProjectionToSphere()
    tex = pv.Texture(env_background_image(env))
    tex.interpolate = True
    sky.SetTexture(tex)
    plotter.renderer.AddActor(sky)
    info.overlay_actors.append(sky)
    sun = brightest_direction(env)
    info.sun_direction = sun
    if sun is None:
        return
    lo, hi = info.bounds.focus
    center = 0.5 * (lo + hi)
    radius = max(0.5 * float(np.linalg.norm(hi - lo)), 1e-3)
    tip = center + sun * radius * 1.6
    info.sun_marker = tip
    marker = pv.Sphere(radius=0.08 * radius, center=tip)
    arrow = pv.Line(tip, center + sun * radius * 1.05)
    info.overlay_actors.append(plotter.add_mesh(marker, color=SUN_COLOR, lighting=False))
    info.overlay_actors.append(plotter.add_mesh(arrow, color=SUN_COLOR, line_width=3, lighting=False))


def _add_frustum_and_overview(plotter, info: PreviewInfo) -> None:
    """Draw the render camera's frustum and frame it, the focus box and the sun marker from outside."""
    camera = info.camera
    eye = np.asarray(camera.world_from_camera, dtype=np.float64)[:3, 3]
    lo, hi = info.bounds.focus
    depth = max(float(np.linalg.norm(0.5 * (lo + hi) - eye)), 0.25 * float(np.linalg.norm(hi - lo)), 1e-3)
    frustum = frustum_polydata(camera, info.width, info.height, depth)
    info.overlay_actors.append(plotter.add_mesh(frustum, color=FRUSTUM_COLOR, line_width=2, lighting=False))
    framed = [info.bounds.focus, (eye, eye)]
    if info.sun_marker is not None:
        framed.append((info.sun_marker, info.sun_marker))
    framed += [(d.center, d.center) for d in info.lights if d.kind == "distant"]  # their arrows' tails
    set_overview_camera(plotter, camera, merge_boxes(framed))


def preview(
    scene: Scene,
    *,
    screenshot=None,
    width: int = 800,
    height: int = 600,
    sdf_resolution: int = 128,
    from_camera: bool = False,
    off_screen: bool | None = None,
):
    """Build a pyvista Plotter showing the scene's geometry and lights; write ``screenshot`` (PNG) if given.

    ``scene``: a ``warp_ibl`` ``Scene`` (``warp_ibl.preview`` takes USD paths and stages too).
    ``off_screen`` None means: offscreen when a screenshot is asked for or no display exists.
    ``from_camera``: look through the render camera (no frustum drawn) instead of an overview.
    Returns the Plotter (call ``.show()`` for a window); ``preview_info(plotter)`` says what was built.
    """
    if not isinstance(scene, Scene):
        raise TypeError(f"expected a warp_ibl Scene, got {type(scene).__name__} (warp_ibl.preview reads USD)")
    t_start = time.perf_counter()
    width, height = max(int(width), 1), max(int(height), 1)
    if off_screen is None:
        off_screen = screenshot is not None or not has_display()
    elif not off_screen and not has_display():
        warnings.warn("no display: rendering offscreen", RuntimeWarning, stacklevel=2)
        off_screen = True  # VTK would abort trying to open an X window
    pv = _import_pyvista(off_screen)

    bounds = scene_bounds(scene)
    camera = preview_camera(scene, bounds)
    info = PreviewInfo(scene=scene, camera=camera, width=width, height=height, from_camera=from_camera, bounds=bounds)

    plotter = pv.Plotter(off_screen=off_screen, window_size=(width, height))
    if off_screen:
        # No multisampling offscreen: software GL pays ~4x for it, and single samples at pixel centres
        # are what the renderer's coverage mask (one ray per pixel centre) sees.
        plotter.render_window.SetMultiSamples(0)
    plotter.set_background(BACKGROUND)
    plotter._warp_ibl_preview = info
    _add_meshes(plotter, scene, info)
    _add_shapes(plotter, scene, info)
    t0 = time.perf_counter()
    _add_sdf_solids(plotter, scene, info, sdf_resolution)
    info.timings["sdf_s"] = time.perf_counter() - t0
    info.lights, info.warnings = add_lights(plotter, scene, info.bounds.focus, info.bounds.box)
    info.light_actors = [a for d in info.lights for a in d.actors]
    _add_environment(plotter, scene, info, pv)
    plotter.add_axes()
    if from_camera:
        apply_camera(plotter, camera, width, height)
    else:
        _add_frustum_and_overview(plotter, info)
    info.timings["build_s"] = time.perf_counter() - t_start
    if screenshot is not None:
        t0 = time.perf_counter()
        # Written through warp_ibl.images: a temporary file renamed over the old one once complete.
        write_8bit_image(screenshot, plotter.screenshot(None, return_img=True))
        info.timings["first_screenshot_s"] = time.perf_counter() - t0
        info.timings["time_to_screenshot_s"] = time.perf_counter() - t_start
    return plotter


def preview_info(plotter) -> PreviewInfo:
    """The ``PreviewInfo`` that ``preview`` attached to its plotter."""
    info = getattr(plotter, "_warp_ibl_preview", None)
    if info is None:
        raise ValueError("this plotter was not made by warp_ibl.preview")
    return info


def geometry_mask(plotter) -> np.ndarray:
    """(H, W) bool, row 0 on top: pixels where scene geometry is seen (lights, frustum, sun marker, sky
    and axes hidden), read from the depth buffer; comparable with the renderer's ``coverage_mask``."""
    from vtkmodules.util.numpy_support import vtk_to_numpy
    from vtkmodules.vtkCommonCore import vtkFloatArray

    info = preview_info(plotter)
    if not plotter._rendered:  # pyvista reads buffers only after a first show()
        plotter.show(auto_close=False, interactive=False)
    hidden = [a for a in (*info.overlay_actors, *info.light_actors) if a.GetVisibility()]
    for a in hidden:
        a.SetVisibility(False)
    axes = getattr(plotter.renderer, "axes_widget", None)
    axes_on = bool(axes is not None and axes.GetEnabled())
    if axes_on:
        axes.SetEnabled(False)
    try:
        plotter.renderer.ResetCameraClippingRange()
        plotter.render()
        # The raw z-buffer: 1.0 exactly where nothing was drawn. (pyvista's get_image_depth converts to
        # distances first and then misses the background by float rounding on large clipping ranges.)
        zbuf = vtkFloatArray()
        w, h = plotter.render_window.GetSize()
        plotter.render_window.GetZbufferData(0, 0, w - 1, h - 1, zbuf)
        depth = vtk_to_numpy(zbuf).reshape(h, w)[::-1]  # OpenGL rows go bottom-up
    finally:
        for a in hidden:
            a.SetVisibility(True)
        if axes_on:
            axes.SetEnabled(True)
        plotter.render()
    return np.asarray(depth) < 1.0
