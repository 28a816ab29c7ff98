"""A quick pyvista look at a scene's geometry before spending minutes on a render.

Everything is drawn from the same plain ``Scene`` the renderer reads: meshes with their materials'
base colours and world transforms (one PolyData per mesh, shared by its instances), the implicit USD
gprims, SDF/CSG solids (curves included) as flying-edges isosurfaces of grids whose values come from
the renderer's own generated Warp distance code, the render camera's frustum, axes, and the
environment map as the background plus a marker at its brightest direction (where the sun is).

``from_camera=True`` looks through the render camera with the renderer's exact pinhole model
(``warp_ibl.renderer.camera.film_window``), so a preview and a render of the same size agree pixel for
pixel; ``geometry_mask(plotter)`` gives the preview's silhouette for that comparison.

Headless machines render offscreen through EGL (Debian ``libegl1 libgl1-mesa-dri``); this module sets
``VTK_DEFAULT_OPENGL_WINDOW=vtkEGLRenderWindow`` when there is no display and the variable is unset.
"""

from __future__ import annotations

import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..images import linear_to_srgb, tonemap
from ..renderer.camera import film_window
from ..scene.description import Camera, Environment, Material, Scene, SdfSolid, Shape, TriangleMesh

LUMINANCE = np.array([0.2126, 0.7152, 0.0722])
BACKGROUND = (0.32, 0.34, 0.38)  # shown where there is no environment (and behind it while it loads)
ENV_BACKGROUND_WIDTH = 1024  # the sky texture is resampled to this many columns (half as many rows)
MAX_GRID_AXIS_FACTOR = 4  # an SDF grid axis holds at most this many times sdf_resolution points
MIN_AXIS_CELLS = 8  # cells across the thinnest extent of a solid (thin slabs get a finer axis)
MAX_ANISOTROPY = 64  # ... but a cell is at most this many times longer than it is thin
COARSE_FACTOR = 4  # the narrow-band pre-pass evaluates every 4th grid point per axis first
MAX_TRIANGLES_PER_SOLID = 300_000  # coarser grids beyond this (software GL draws a few M triangles/s)
MAX_SDF_TRIANGLES = 1_200_000  # shared by all the solids of a scene
FOCUS_RATIO = 0.3  # see focus_bounds
UNBOUNDED = 1.0e5  # a box wider than this (an SDF half-space) is clipped to the rest of the scene
SHAPE_RESOLUTION = 96  # segments around implicit gprims (fine enough that silhouettes match the render)


def has_display() -> bool:
    """True where an interactive window can open (always on Windows/macOS; X11 or Wayland on Linux)."""
    if sys.platform in ("win32", "darwin"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def _import_pyvista(off_screen: bool):
    # VTK reads this when it creates the first render window: EGL needs no X server (see NOTES.md).
    if off_screen and not has_display():
        os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    import pyvista as pv

    return pv


# --------------------------------------------------------------------------------------------
# Colours and bounds
# --------------------------------------------------------------------------------------------


def base_color(scene: Scene, material: int) -> tuple[float, float, float]:
    """A material's display colour (sRGB-encoded, in [0, 1]): its diffuse colour or the mean of its
    diffuse texture (linear values averaged, then encoded)."""
    if not 0 <= material < len(scene.materials):
        mat = Material()
    else:
        mat = scene.materials[material]
    rgb = np.asarray(mat.diffuse_color, dtype=np.float64)
    if 0 <= mat.diffuse_texture < len(scene.textures):
        img = np.asarray(scene.textures[mat.diffuse_texture].image, dtype=np.float64)
        if img.ndim == 3 and img.size:
            chans = img[..., :3] if img.shape[2] >= 3 else np.repeat(img[..., :1], 3, axis=2)
            finite = np.isfinite(chans).all(axis=2)
            if finite.any():
                rgb = chans[finite].mean(axis=0)
    if mat.metallic > 0.5 and not (0 <= mat.diffuse_texture < len(scene.textures)):
        # Metals carry their colour in the specular lobe; UsdPreviewSurface uses diffuseColor as F0.
        rgb = np.asarray(mat.diffuse_color, dtype=np.float64)
    rgb = np.nan_to_num(rgb, nan=0.18, posinf=1.0, neginf=0.0)
    return tuple(float(c) for c in linear_to_srgb(np.clip(rgb, 0.0, 1.0)))


def _transform_points(m: np.ndarray, p: np.ndarray) -> np.ndarray:
    m = np.asarray(m, dtype=np.float64)
    return np.asarray(p, dtype=np.float64) @ m[:3, :3].T + m[:3, 3]


def _merge_bounds(boxes) -> tuple[np.ndarray, np.ndarray] | None:
    boxes = [(np.asarray(a, float), np.asarray(b, float)) for a, b in boxes]
    boxes = [(a, b) for a, b in boxes if np.all(np.isfinite(a)) and np.all(np.isfinite(b)) and np.all(b >= a)]
    if not boxes:
        return None
    return np.min([a for a, _ in boxes], axis=0), np.max([b for _, b in boxes], axis=0)


# --------------------------------------------------------------------------------------------
# Meshes
# --------------------------------------------------------------------------------------------


def mesh_polydata(mesh: TriangleMesh):
    """A PolyData with one point per triangle corner, so the authored corner normals (creases and
    all) shade it exactly. Degenerate input (no triangles, out-of-range indices) gives an empty mesh."""
    import pyvista as pv

    pts = np.asarray(mesh.points, dtype=np.float32).reshape(-1, 3)
    tris = np.asarray(mesh.triangles, dtype=np.int64).reshape(-1, 3)
    ok = _valid_triangles(mesh)
    if not ok.any():
        return pv.PolyData()
    corners = pts[tris[ok]].reshape(-1, 3)
    n = len(corners) // 3
    faces = np.column_stack([np.full(n, 3), np.arange(3 * n).reshape(n, 3)]).ravel()
    poly = pv.PolyData(corners, faces=faces)
    normals = np.asarray(mesh.corner_normals, dtype=np.float32).reshape(-1, 3)
    if len(normals) == 3 * len(tris):
        normals = normals.reshape(-1, 3, 3)[ok].reshape(-1, 3)
        if np.all(np.isfinite(normals)):
            poly.point_data["Normals"] = normals
            poly.point_data.active_normals_name = "Normals"
    return poly


def _valid_triangles(mesh: TriangleMesh) -> np.ndarray:
    """(T,) bool: triangles whose indices are all in range (the others are not drawn)."""
    tris = np.asarray(mesh.triangles, dtype=np.int64).reshape(-1, 3)
    n = len(np.asarray(mesh.points).reshape(-1, 3))
    return np.all((tris >= 0) & (tris < n), axis=1)


def _triangle_materials(mesh: TriangleMesh, fallback: int) -> np.ndarray:
    n = len(np.asarray(mesh.triangles).reshape(-1, 3))
    if mesh.triangle_materials is None:
        return np.full(n, fallback, dtype=np.int64)
    tm = np.asarray(mesh.triangle_materials, dtype=np.int64).reshape(-1)
    if len(tm) != n:
        return np.full(n, fallback, dtype=np.int64)
    return np.where(tm < 0, fallback, tm)


def mesh_bounds(scene: Scene) -> tuple[np.ndarray, np.ndarray] | None:
    """World AABB of every mesh instance (tight: the transformed points)."""
    boxes = []
    for inst in scene.instances:
        if not 0 <= inst.mesh < len(scene.meshes):
            continue
        pts = np.asarray(scene.meshes[inst.mesh].points, dtype=np.float64).reshape(-1, 3)
        if len(pts):
            w = _transform_points(inst.world_from_object, pts)
            w = w[np.all(np.isfinite(w), axis=1)]
            if len(w):
                boxes.append((w.min(axis=0), w.max(axis=0)))
    return _merge_bounds(boxes)


# --------------------------------------------------------------------------------------------
# Implicit gprims
# --------------------------------------------------------------------------------------------

# Local frames: the sources below are built around +Z; these map +Z onto the USD axis (cyclic
# permutations, so handedness is kept).
_AXIS_FROM_Z = {
    "Z": np.eye(3),
    "X": np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]),
    "Y": np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]]),
}
# UsdGeom.Plane: (normal, width axis, length axis), from UsdGeom's own extent computation.
_PLANE_AXES = {"X": (0, 2, 1), "Y": (1, 0, 2), "Z": (2, 0, 1)}


def shape_polydata(shape: Shape):
    """A tessellation of an implicit gprim in its local (object) frame, USD parameters and axis."""
    import pyvista as pv

    res = SHAPE_RESOLUTION
    axis = shape.axis if shape.axis in _AXIS_FROM_Z else "Z"
    r, h = max(float(shape.radius), 0.0), max(float(shape.height), 0.0)
    z = (0.0, 0.0, 1.0)
    if shape.kind == "sphere":
        return pv.Sphere(radius=r, theta_resolution=res, phi_resolution=res // 2)
    if shape.kind == "cube":
        s = max(float(shape.size), 0.0)
        return pv.Cube(x_length=s, y_length=s, z_length=s).triangulate()
    if shape.kind == "plane":
        n_ax, w_ax, l_ax = _PLANE_AXES[axis]
        hw, hl = 0.5 * max(float(shape.width), 0.0), 0.5 * max(float(shape.length), 0.0)
        quad = np.zeros((4, 3))
        quad[:, w_ax] = [-hw, hw, hw, -hw]
        quad[:, l_ax] = [-hl, -hl, hl, hl]
        return pv.PolyData(quad, faces=[4, 0, 1, 2, 3]).triangulate()
    if shape.kind == "cylinder":
        poly = pv.Cylinder(direction=z, radius=r, height=h, resolution=res, capping=True)
    elif shape.kind == "cone":
        # pyvista's cone, like USD's, has its apex at +height/2 along the direction.
        poly = pv.Cone(direction=z, height=h, radius=r, resolution=res, capping=True)
    elif shape.kind == "capsule":
        poly = pv.Capsule(direction=z, radius=r, cylinder_length=h, resolution=res)
    else:
        raise ValueError(f"unknown implicit shape kind {shape.kind!r} ({shape.name})")
    poly = poly.triangulate()
    rot = np.eye(4)
    rot[:3, :3] = _AXIS_FROM_Z[axis]
    return poly.transform(rot, inplace=False)


def shape_bounds(scene: Scene) -> tuple[np.ndarray, np.ndarray] | None:
    boxes = []
    for shape in scene.shapes:
        poly = shape_polydata(shape)
        if poly.n_points:
            w = _transform_points(shape.world_from_object, poly.points)
            boxes.append((w.min(axis=0), w.max(axis=0)))
    return _merge_bounds(boxes)


# --------------------------------------------------------------------------------------------
# SDF solids
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class GridSpec:
    """A regular grid of points ``origin + spacing * (i, j, k)`` (spacing per axis), i fastest (VTK's
    point order)."""

    origin: np.ndarray
    spacing: np.ndarray  # (3,)
    dims: tuple[int, int, int]

    def points(self) -> np.ndarray:
        nx, ny, nz = self.dims
        o, h = self.origin, self.spacing
        pts = np.empty((nz, ny, nx, 3), dtype=np.float32)
        pts[..., 0] = (o[0] + h[0] * np.arange(nx))[None, None, :]
        pts[..., 1] = (o[1] + h[1] * np.arange(ny))[None, :, None]
        pts[..., 2] = (o[2] + h[2] * np.arange(nz))[:, None, None]
        return pts.reshape(-1, 3)

    @property
    def cell(self) -> float:
        """The largest cell edge (the accuracy of the extracted surface)."""
        return float(np.max(self.spacing))


def grid_for_bounds(lo, hi, resolution: int) -> GridSpec:
    """A grid over [lo, hi] with about ``resolution^3`` cubic cells in all, so the resolution adapts to
    the solid's shape: a flat solid (a word written in curves) gets finer cells than a cube of the same
    extent. Each axis has at most ``MAX_GRID_AXIS_FACTOR * resolution`` cells; an axis thinner than
    ``MIN_AXIS_CELLS`` cells (a floor slab) gets a finer spacing of its own so it is still resolved. The
    grid extends two cells past the bounds on every side so the isosurface is closed."""
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    resolution = max(int(resolution), 4)
    ext = np.maximum(hi - lo, 0.0)
    longest = float(ext.max())
    if not np.isfinite(longest) or longest <= 0.0:
        longest = 1.0
    ext = np.maximum(ext, 1e-6 * longest)
    h = float(np.cbrt(np.prod(ext) / resolution**3))
    h = min(max(h, longest / (MAX_GRID_AXIS_FACTOR * resolution)), longest / 4.0)
    spacing = np.minimum(h, np.maximum(ext / MIN_AXIS_CELLS, h / MAX_ANISOTROPY))
    cells = np.ceil(ext / spacing).astype(int) + 4  # 2 cells of padding on each side
    origin = lo - 0.5 * (cells * spacing - ext)  # centred on the bounds
    return GridSpec(origin=origin, spacing=spacing, dims=tuple(int(c) + 1 for c in cells))


def isosurface(values: np.ndarray, grid: GridSpec):
    """The zero level set of point values on ``grid`` (VTK flying edges), as a triangle PolyData."""
    import pyvista as pv

    image = pv.ImageData(dimensions=grid.dims, spacing=tuple(grid.spacing), origin=tuple(grid.origin))
    v = np.asarray(values, dtype=np.float32).reshape(-1)
    image.point_data["sdf"] = np.nan_to_num(v, nan=1.0e30, posinf=1.0e30, neginf=-1.0e30)
    surf = image.contour([0.0], scalars="sdf", method="flying_edges", compute_normals=False)
    return surf


def _orient_normals_outward(surf, grid: GridSpec, values: np.ndarray) -> None:
    """Flip the mesh normals if they point into the solid (they should follow the field's gradient).

    Decided once per surface from the grid values: the field at the nearest grid point a cell out along
    the normal should exceed the field a cell in."""
    normals = np.asarray(surf.point_data["Normals"])
    if len(normals) == 0:
        return
    nx, ny, nz = grid.dims
    vol = np.asarray(values, dtype=np.float64).reshape(nz, ny, nx)
    rng = np.random.default_rng(0)
    pick = rng.choice(len(normals), size=min(len(normals), 256), replace=False)
    p = np.asarray(surf.points, dtype=np.float64)[pick]
    n = normals[pick].astype(np.float64)
    hi_idx = np.array([nx, ny, nz]) - 1

    def at(q):
        i = np.clip(np.rint((q - grid.origin) / grid.spacing).astype(int), 0, hi_idx)
        return vol[i[:, 2], i[:, 1], i[:, 0]]

    step = grid.cell
    if float(np.sum(at(p + n * step) - at(p - n * step))) < 0.0:
        surf.point_data["Normals"] = -normals


def coarse_grid(grid: GridSpec, factor: int) -> GridSpec:
    """The grid of every ``factor``-th point of ``grid`` (same origin), covering all of it."""
    dims = tuple(int(-(-(n - 1) // factor)) + 1 for n in grid.dims)
    return GridSpec(origin=grid.origin, spacing=grid.spacing * factor, dims=dims)


def sample_field(field, grid: GridSpec, factor: int = COARSE_FACTOR) -> tuple[np.ndarray, dict]:
    """Field values at the points of ``grid`` (VTK order), exact wherever the surface can be.

    The field is first evaluated on the grid of every ``factor``-th point. A coarse cell with a corner
    farther from the surface than the cell's diagonal cannot hold any surface, and the field has that
    corner's sign all through it (distance fields are 1-Lipschitz). Only fine points in the other cells
    are evaluated; the rest take the sign-correct value of a corner of their cell. Flying edges then
    produces exactly the surface of the full evaluation, for a fraction of the field evaluations.
    Returns (values float32, {"evaluated": fine points evaluated, "coarse": coarse points})."""
    nx, ny, nz = grid.dims
    cg = coarse_grid(grid, factor)
    cx, cy, cz = cg.dims
    vc = np.asarray(field(cg.points()), dtype=np.float32).reshape(cz, cy, cx)
    vc = np.nan_to_num(vc, nan=np.float32(1e30), posinf=np.float32(1e30), neginf=np.float32(-1e30))
    far = np.abs(vc) > np.float32(1.01 * float(np.linalg.norm(cg.spacing)))  # beyond the cell diagonal
    cell_far = np.zeros((cz - 1, cy - 1, cx - 1), dtype=bool)
    for dz in (0, 1):
        for dy in (0, 1):
            for dx in (0, 1):
                cell_far |= far[dz : dz + cz - 1, dy : dy + cy - 1, dx : dx + cx - 1]
    near = ~cell_far
    iz, iy, ix = (np.arange(n) for n in (nz, ny, nx))
    cell_z, cell_y, cell_x = (np.minimum(i // factor, c - 2) for i, c in ((iz, cz), (iy, cy), (ix, cx)))
    selected = near[cell_z[:, None, None], cell_y[None, :, None], cell_x[None, None, :]].reshape(-1)
    values = vc[(iz // factor)[:, None, None], (iy // factor)[None, :, None], (ix // factor)[None, None, :]]
    values = values.reshape(-1).copy()
    n_sel = int(selected.sum())
    if n_sel:
        values[selected] = np.asarray(field(grid.points()[selected]), dtype=np.float32)
    return values, {"evaluated": n_sel, "coarse": int(vc.size)}


def sdf_solid_polydata(
    solid: SdfSolid,
    resolution: int = 128,
    stats: dict | None = None,
    clip=None,
    max_triangles: int = MAX_TRIANGLES_PER_SOLID,
):
    """World-space isosurface of one SDF/CSG solid, its grid values computed by the renderer's
    generated Warp distance code (``warp_ibl.geometry.sdf.evaluate_field``).

    ``clip`` (lo, hi) limits the grid (an unbounded solid, e.g. a half-space, is drawn inside it).
    The grid is made coarser when the surface would have more than about ``max_triangles`` triangles
    (a large floor), estimated from the coarse pass (triangle count grows as 1 / cell^2)."""
    import pyvista as pv

    from ..geometry.sdf import evaluate_field, solid_bounds

    lo, hi = (np.asarray(b, dtype=np.float64) for b in solid_bounds(solid))
    if clip is not None:
        lo, hi = np.maximum(lo, clip[0]), np.minimum(hi, clip[1])
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(hi >= lo)):
        return pv.PolyData()  # an empty solid (e.g. a disjoint intersection)

    def field(points):
        return evaluate_field(solid, points)

    t_eval = t_contour = 0.0
    evaluated = 0
    res = max(int(resolution), 4)
    if max_triangles > 0:
        # Estimate the triangle count from a pass on every COARSE_FACTOR-th point (1/64 of the work).
        probe = coarse_grid(grid_for_bounds(lo, hi, res), COARSE_FACTOR)
        t0 = time.perf_counter()
        estimate = isosurface(field(probe.points()), probe).n_cells * COARSE_FACTOR**2
        t_eval += time.perf_counter() - t0
        evaluated += int(np.prod(probe.dims))
        if estimate > max_triangles:
            res = max(int(res * math.sqrt(max_triangles / estimate)), 8)
    for _ in range(3):
        grid = grid_for_bounds(lo, hi, res)
        t0 = time.perf_counter()
        values, counts = sample_field(field, grid)
        t1 = time.perf_counter()
        surf = isosurface(values, grid)
        t_eval, t_contour = t_eval + t1 - t0, t_contour + time.perf_counter() - t1
        evaluated += counts["evaluated"] + counts["coarse"]
        if max_triangles <= 0 or surf.n_cells <= max_triangles or res <= 8:
            break
        # Triangles grow as 1 / cell^2: coarsen once more (cheap for the large flat surfaces that need it).
        res = max(int(0.95 * res * math.sqrt(max_triangles / surf.n_cells)), 8)
    t1 = time.perf_counter()
    if surf.n_cells:
        surf = surf.compute_normals(cell_normals=False, split_vertices=False, consistent_normals=False)
        _orient_normals_outward(surf, grid, values)
    t_contour += time.perf_counter() - t1
    if stats is not None:
        stats.setdefault("sdf", []).append(
            {
                "name": solid.name,
                "dims": grid.dims,
                "cell": grid.cell,
                "points": int(np.prod(grid.dims)),
                "evaluated": evaluated,
                "evaluate_s": t_eval,
                "contour_s": t_contour,
                "triangles": int(surf.n_cells),
            }
        )
    return surf


def sdf_bounds(scene: Scene) -> tuple[np.ndarray, np.ndarray] | None:
    """Merged ``solid_bounds`` of the SDF solids, unclipped (what the renderer frames)."""
    if not scene.sdf_solids:
        return None
    from ..geometry.sdf import solid_bounds

    return _merge_bounds(solid_bounds(s) for s in scene.sdf_solids)


def _bounded(box) -> bool:
    return box is not None and float(np.max(np.asarray(box[1]) - np.asarray(box[0]))) < UNBOUNDED


def drawing_region(scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """The box unbounded solids (SDF half-spaces) are clipped to: the bounded geometry's box, padded
    by its largest extent on every side (a floor reaches well past the objects standing on it)."""
    parts = [mesh_bounds(scene), shape_bounds(scene)]
    if scene.sdf_solids:
        from ..geometry.sdf import solid_bounds

        parts += [solid_bounds(s) for s in scene.sdf_solids]
    box = _merge_bounds(b for b in parts if _bounded(b))
    if box is None:
        lo, hi = np.full(3, -1.0), np.full(3, 1.0)
    else:
        lo, hi = box
    pad = max(float(np.max(hi - lo)), 1.0)
    return lo - pad, hi + pad


def _item_boxes(scene: Scene) -> list:
    """World boxes of the drawn items, one per mesh instance, shape and solid (unbounded solids clipped)."""
    boxes = []
    for inst in scene.instances:
        one = Scene(meshes=scene.meshes, instances=[inst])
        boxes.append(mesh_bounds(one))
    for shape in scene.shapes:
        boxes.append(shape_bounds(Scene(shapes=[shape])))
    if scene.sdf_solids:
        from ..geometry.sdf import solid_bounds

        region = drawing_region(scene)
        for solid in scene.sdf_solids:
            lo, hi = solid_bounds(solid)
            boxes.append((np.maximum(lo, region[0]), np.minimum(hi, region[1])))
    return [b for b in boxes if _merge_bounds([b]) is not None]


def focus_bounds(scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """The box an overview frames: the items, leaving out ground-like ones (a floor or backdrop more
    than ``1 / FOCUS_RATIO`` times as large as the largest of the others would dwarf them)."""
    boxes = _item_boxes(scene)
    if not boxes:
        return scene_bounds(scene)
    size = np.array([float(np.max(hi - lo)) for lo, hi in boxes])
    small = [b for b, e in zip(boxes, size, strict=True) if e < FOCUS_RATIO * size.max()]
    return _merge_bounds(small or boxes)


def scene_bounds(scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """World AABB of everything drawn (unbounded solids clipped to ``drawing_region``); a unit box at
    the origin for an empty scene."""
    parts = [mesh_bounds(scene), shape_bounds(scene), sdf_bounds(scene)]
    b = _merge_bounds(x for x in parts if x is not None)
    if b is None:
        return np.full(3, -1.0), np.full(3, 1.0)
    if not _bounded(b):
        lo, hi = drawing_region(scene)
        b = np.maximum(b[0], lo), np.minimum(b[1], hi)
    return b


# --------------------------------------------------------------------------------------------
# Environment
# --------------------------------------------------------------------------------------------


def dome_direction(u, v) -> np.ndarray:
    """Dome-frame unit direction of lat-long coordinates (u, v): the inverse of the DomeLight lookup
    ``u = 0.5 - atan2(dx, dz) / (2 pi)``, ``v = 0.5 - asin(dy) / pi`` (u = 0 at -Z, 0.25 at +X)."""
    u, v = np.asarray(u, dtype=np.float64), np.asarray(v, dtype=np.float64)
    a = np.pi - 2.0 * np.pi * u  # = atan2(dx, dz)
    s = np.sin(np.pi * v)
    return np.stack([s * np.sin(a), np.cos(np.pi * v), s * np.cos(a)], axis=-1)


def _rotation(m: np.ndarray) -> np.ndarray:
    """The orthogonal factor of a transform's linear part (the renderer's convention for the dome)."""
    from ..lights.envmap import rotation_part

    return rotation_part(m)


_rgb_cache: list = []  # [(env, image)]: the last environment's sanitized radiance


def _finite_rgb(env: Environment) -> np.ndarray:
    """The dome's radiance (image x scale) as (H, W, 3) float32 with NaN/Inf/negatives set to 0."""
    if _rgb_cache and _rgb_cache[0][0] is env:
        return _rgb_cache[0][1]
    img = np.asarray(env.image, dtype=np.float32)
    if img.ndim == 2:
        img = img[..., None]
    if img.ndim != 3 or img.size == 0:
        img = np.zeros((1, 1, 3), np.float32)
    if img.shape[2] < 3:
        img = np.repeat(img[..., :1], 3, axis=2)
    with np.errstate(over="ignore", invalid="ignore"):
        img = img[..., :3] * np.asarray(env.scale, dtype=np.float32).reshape(-1)[:3]
        img = np.where(np.isfinite(img) & (img > 0.0), img, np.float32(0.0))
    _rgb_cache[:] = [(env, img)]
    return img


def brightest_direction(env: Environment) -> np.ndarray | None:
    """World direction of the environment's brightest texel centre (the sun), None for a black map."""
    img = _finite_rgb(env)
    lum = img.astype(np.float64) @ LUMINANCE
    if lum.size == 0 or float(lum.max()) <= 0.0:
        return None
    i, j = np.unravel_index(int(np.argmax(lum)), lum.shape)
    h, w = lum.shape
    d = dome_direction((j + 0.5) / w, (i + 0.5) / h)
    return _rotation(env.world_from_dome) @ d


def _vtk_sky_directions(width: int, height: int) -> np.ndarray:
    """World directions of the texel centres of a vtkSkybox sphere-projection texture.

    Measured on VTK 9.7 (tests check it through the rendered background): column fraction
    c = 0.25 + atan2(dx, -dz) / (2 pi), row fraction from the top t = 0.5 - asin(dy) / pi; the skybox
    ignores its floor plane/right vectors in this mode, so rotations are baked into the texture."""
    c = (np.arange(width) + 0.5) / width
    t = (np.arange(height) + 0.5) / height
    phi = 2.0 * np.pi * (c - 0.25)
    el = np.pi * (0.5 - t)
    ce = np.cos(el)[:, None]
    return np.stack(
        [ce * np.sin(phi)[None, :], np.broadcast_to(np.sin(el)[:, None], (height, width)), -ce * np.cos(phi)[None, :]],
        axis=-1,
    )


def env_lookup(env: Environment, world_dirs: np.ndarray) -> np.ndarray:
    """Nearest-texel radiance (times scale) for world directions (..., 3), the renderer's lookup."""
    img = _finite_rgb(env)
    h, w = img.shape[:2]
    d = np.asarray(world_dirs, dtype=np.float64) @ _rotation(env.world_from_dome)  # = R^T d per row
    d = d / np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), 1e-30)
    u = 0.5 - np.arctan2(d[..., 0], d[..., 2]) / (2.0 * np.pi)
    v = 0.5 - np.arcsin(np.clip(d[..., 1], -1.0, 1.0)) / np.pi
    j = np.floor(u * w).astype(np.int64) % w
    i = np.clip(np.floor(v * h).astype(np.int64), 0, h - 1)
    return img[i, j]


def env_exposure(env: Environment) -> float:
    """Display exposure (stops) putting the map's median luminance at 0.5 before the Reinhard curve."""
    lum = _finite_rgb(env) @ LUMINANCE
    med = float(np.median(lum)) if lum.size else 0.0
    if med <= 0.0:
        med = float(lum.mean()) if lum.size and lum.mean() > 0 else 1.0
    return float(np.clip(np.log2(0.5 / med), -40.0, 40.0))


def env_background_image(env: Environment, width: int = ENV_BACKGROUND_WIDTH) -> np.ndarray:
    """The tone-mapped environment as a uint8 (H, W, 3) vtkSkybox sphere texture in world orientation."""
    dirs = _vtk_sky_directions(width, width // 2)
    ldr = tonemap(env_lookup(env, dirs).astype(np.float32), env_exposure(env))
    return np.ascontiguousarray((ldr * 255.0 + 0.5).astype(np.uint8))


# --------------------------------------------------------------------------------------------
# Camera
# --------------------------------------------------------------------------------------------


def preview_camera(scene: Scene, width: int, height: int) -> Camera:
    """The render camera, or the renderer's default framing of the bounds when the stage has none."""
    if scene.camera is not None:
        return scene.camera
    from ..renderer.framing import default_camera

    return default_camera(scene, [b for b in (mesh_bounds(scene), sdf_bounds(scene)) if b])


def frustum_polydata(camera: Camera, width: int, height: int, depth: float):
    """Lines from the eye to the conformed film window's corners at ``depth`` along the view axis,
    the window's outline, and a small triangle above its top edge marking the camera's up."""
    import pyvista as pv

    w = film_window(camera, width, height)
    m = np.asarray(camera.world_from_camera, dtype=np.float64)
    eye = m[:3, 3]
    fwd_len = max(float(np.linalg.norm(m[:3, :3] @ [0.0, 0.0, -1.0])), 1e-30)

    def at(x, y):
        return eye + (m[:3, :3] @ np.array([x, y, -1.0])) * (depth / fwd_len)

    cx = 0.5 * (w.left + w.right)
    tri_h = 0.25 * (w.top - w.bottom)
    tri_w = 0.2 * (w.right - w.left)
    pts = np.array(
        [
            eye,
            at(w.left, w.bottom),
            at(w.right, w.bottom),
            at(w.right, w.top),
            at(w.left, w.top),
            at(cx - tri_w, w.top + 0.1 * tri_h),
            at(cx + tri_w, w.top + 0.1 * tri_h),
            at(cx, w.top + tri_h),
        ]
    )
    lines = [2, 0, 1, 2, 0, 2, 2, 0, 3, 2, 0, 4, 5, 1, 2, 3, 4, 1, 4, 5, 6, 7, 5]
    return pv.PolyData(pts, lines=np.array(lines))


def apply_camera(plotter, camera: Camera, width: int, height: int) -> None:
    """Make the VTK camera the renderer's pinhole: same eye, axes, vertical field of view and off-centre
    window (``film_window`` after aperture conform), for a ``width x height`` window."""
    w = film_window(camera, width, height)
    m = np.asarray(camera.world_from_camera, dtype=np.float64)
    eye = m[:3, 3]
    # The camera's axes: the orthogonal factor of its matrix. Exact for rigid motion and uniform scale
    # (the renderer's rays do not change under a uniform scale); a sheared camera matrix is approximated.
    r = _rotation(m)
    fwd, up = -r[:, 2], r[:, 1]
    cam = plotter.camera
    cam.position = tuple(eye)
    cam.focal_point = tuple(eye + fwd)
    cam.up = tuple(up)
    half_h = 0.5 * (w.top - w.bottom)
    half_w = 0.5 * (w.right - w.left)
    cam.view_angle = math.degrees(2.0 * math.atan(half_h))
    # vtkCamera's window centre is in units of the half window, y up.
    vtk_cam = plotter.renderer.GetActiveCamera()
    vtk_cam.SetWindowCenter(0.5 * (w.left + w.right) / half_w, 0.5 * (w.bottom + w.top) / half_h)
    plotter.camera_set = True
    plotter.renderer.ResetCameraClippingRange()


def set_overview_camera(plotter, camera: Camera, bounds) -> None:
    """Look at ``bounds`` from behind, to the right of and above the render camera (+Y up)."""
    r = _rotation(camera.world_from_camera)
    back, right = r[:, 2], r[:, 0]
    d = back + 0.7 * right + np.array([0.0, 0.9, 0.0])
    if not np.all(np.isfinite(d)) or np.linalg.norm(d) < 1e-6:
        d = np.array([1.0, 0.8, 1.6])
    d /= np.linalg.norm(d)
    lo, hi = bounds
    center = 0.5 * (np.asarray(lo) + np.asarray(hi))
    up = np.array([0.0, 1.0, 0.0])
    if abs(float(d @ up)) > 0.99:
        up = np.array([0.0, 0.0, -1.0])
    cam = plotter.camera
    cam.focal_point = tuple(center)
    cam.position = tuple(center + d * max(float(np.linalg.norm(np.asarray(hi) - np.asarray(lo))), 1e-3))
    cam.up = tuple(up)
    cam.view_angle = 30.0
    # Fit the box (not every actor: a large floor would shrink the objects to dots), keeping the direction.
    plotter.renderer.ResetCamera(lo[0], hi[0], lo[1], hi[1], lo[2], hi[2])
    plotter.renderer.ResetCameraClippingRange()  # but clip against everything drawn
    plotter.camera_set = True


# --------------------------------------------------------------------------------------------
# The plotter
# --------------------------------------------------------------------------------------------


@dataclass
class PreviewInfo:
    """What ``preview`` built, kept on the plotter (``plotter._warp_ibl_preview``)."""

    scene: Scene
    camera: Camera
    width: int
    height: int
    from_camera: bool
    bounds: tuple[np.ndarray, np.ndarray]
    focus: tuple[np.ndarray, np.ndarray] | None = None  # what the overview frames (see focus_bounds)
    geometry_actors: list = field(default_factory=list)
    overlay_actors: list = field(default_factory=list)  # frustum, sun marker, sky: not geometry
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
            mats = _triangle_materials(mesh, inst.material)[_valid_triangles(mesh)]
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
            actor = plotter.add_mesh(
                data, user_matrix=np.asarray(inst.world_from_object, dtype=np.float64), name=None, **kwargs
            )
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
    region = drawing_region(scene) if scene.sdf_solids else None
    budget = max(min(MAX_TRIANGLES_PER_SOLID, MAX_SDF_TRIANGLES // max(len(scene.sdf_solids), 1)), 50_000)
    for solid in scene.sdf_solids:
        surf = sdf_solid_polydata(solid, resolution, info.timings, clip=region, max_triangles=budget)
        if surf.n_cells == 0:
            continue
        info.geometry_actors.append(plotter.add_mesh(surf, color=base_color(scene, solid.material)))


def _add_environment(plotter, scene: Scene, info: PreviewInfo, pv) -> None:
    env = scene.environment
    if env is None:
        from ..lights.default_env import make_default_environment

        env = make_default_environment()  # the renderer lights stages without a dome with this sky
    from vtkmodules.vtkRenderingCore import vtkSkybox  # not `import vtk`: that loads every module (0.8 s)

    if True:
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
    lo, hi = info.focus if info.focus is not None else info.bounds
    center = 0.5 * (lo + hi)
    radius = max(0.5 * float(np.linalg.norm(hi - lo)), 1e-3)
    tip = center + sun * radius * 1.6
    info.sun_marker = tip
    marker = pv.Sphere(radius=0.08 * radius, center=tip)
    arrow = pv.Line(tip, center + sun * radius * 1.05)
    info.overlay_actors.append(plotter.add_mesh(marker, color=(1.0, 0.85, 0.2), lighting=False))
    info.overlay_actors.append(plotter.add_mesh(arrow, color=(1.0, 0.85, 0.2), line_width=3, lighting=False))


def preview(
    stage_or_path_or_scene,
    *,
    screenshot=None,
    width: int = 800,
    height: int = 600,
    sdf_resolution: int = 128,
    from_camera: bool = False,
    off_screen: bool | None = None,
):
    """Build a pyvista Plotter showing the scene's geometry; write ``screenshot`` (PNG) if given.

    ``stage_or_path_or_scene``: a USD file path, a ``Usd.Stage`` or a ``warp_ibl`` ``Scene``.
    ``off_screen`` None means: offscreen when a screenshot is asked for or no display exists.
    ``from_camera``: look through the render camera (no frustum drawn) instead of an overview.
    Returns the Plotter (call ``.show()`` for a window); ``preview_info(plotter)`` says what was built.
    """
    t_start = time.perf_counter()
    width, height = max(int(width), 1), max(int(height), 1)
    if off_screen is None:
        off_screen = screenshot is not None or not has_display()
    elif not off_screen and not has_display():
        import warnings

        warnings.warn("no display: rendering offscreen", RuntimeWarning, stacklevel=2)
        off_screen = True  # VTK would abort trying to open an X window
    pv = _import_pyvista(off_screen)
    from ..api import as_scene

    scene = as_scene(stage_or_path_or_scene)
    t_loaded = time.perf_counter()

    bounds = scene_bounds(scene)
    camera = preview_camera(scene, width, height)
    info = PreviewInfo(scene=scene, camera=camera, width=width, height=height, from_camera=from_camera, bounds=bounds)
    info.focus = focus_bounds(scene)
    info.timings["load_s"] = t_loaded - t_start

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
    _add_environment(plotter, scene, info, pv)
    plotter.add_axes()

    if from_camera:
        apply_camera(plotter, camera, width, height)
    else:
        eye = np.asarray(camera.world_from_camera, dtype=np.float64)[:3, 3]
        lo, hi = info.focus
        depth = max(float(np.linalg.norm(0.5 * (lo + hi) - eye)), 0.25 * float(np.linalg.norm(hi - lo)), 1e-3)
        frustum = frustum_polydata(camera, width, height, depth)
        info.overlay_actors.append(plotter.add_mesh(frustum, color=(0.95, 0.3, 0.25), line_width=2, lighting=False))
        framed = [info.focus, (eye, eye)]
        if info.sun_marker is not None:
            framed.append((info.sun_marker, info.sun_marker))
        set_overview_camera(plotter, camera, _merge_bounds(framed))
    info.timings["build_s"] = time.perf_counter() - t_start
    if screenshot is not None:
        t0 = time.perf_counter()
        plotter.screenshot(str(screenshot))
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
    """(H, W) bool, row 0 on top: pixels where scene geometry is seen (frustum, sun marker, sky and
    axes hidden), read from the depth buffer; comparable with the renderer's ``coverage_mask``."""
    info = preview_info(plotter)
    if not plotter._rendered:  # pyvista reads buffers only after a first show()
        plotter.show(auto_close=False, interactive=False)
    hidden = [a for a in info.overlay_actors if a.GetVisibility()]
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
        from vtkmodules.util.numpy_support import vtk_to_numpy
        from vtkmodules.vtkCommonCore import vtkFloatArray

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


# --------------------------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------------------------


def _positive_int(text: str) -> int:
    import argparse

    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text}")
    return value


def add_preview_arguments(parser) -> None:
    """Arguments of ``warp-ibl preview`` (the lead's CLI adds them to its sub-command parser)."""
    parser.add_argument("scene", help="USD stage to preview (.usd, .usda, .usdc, .usdz)")
    parser.add_argument("--screenshot", metavar="OUT.png", help="write a PNG offscreen instead of opening a window")
    parser.add_argument("--width", type=_positive_int, default=800, help="window / screenshot width in pixels (800)")
    parser.add_argument("--height", type=_positive_int, default=600, help="window / screenshot height in pixels (600)")
    parser.add_argument(
        "--sdf-resolution",
        type=_positive_int,
        default=128,
        help="about N^3 grid cells per SDF solid for its isosurface (128)",
    )
    parser.add_argument(
        "--from-camera", action="store_true", help="look through the render camera (compare with a render)"
    )


def run_preview(args) -> int:
    """Run ``warp-ibl preview``: a window where a display exists, else (or with --screenshot) a PNG.

    Returns 0; a bad stage raises ``SceneError`` (the CLI prints it and exits with status 2)."""
    screenshot = args.screenshot
    if screenshot is None and not has_display():
        screenshot = Path(args.scene).stem + "_preview.png"
        print(f"no display: writing {screenshot}", file=sys.stderr)
    plotter = preview(
        args.scene,
        screenshot=screenshot,
        width=args.width,
        height=args.height,
        sdf_resolution=args.sdf_resolution,
        from_camera=args.from_camera,
        off_screen=screenshot is not None,
    )
    info = preview_info(plotter)
    for w in info.scene.warnings:
        print(f"warning: {w}", file=sys.stderr)
    if screenshot is not None:
        t = info.timings
        print(f"wrote {screenshot} ({args.width}x{args.height}) in {t.get('time_to_screenshot_s', 0.0):.2f} s")
        plotter.close()
    else:
        plotter.show()
    return 0
