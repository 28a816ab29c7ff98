"""SDF/CSG solids as isosurfaces: the zero level set of the renderer's own distance field on a grid.

Grid values come from the generated Warp code the renderer traces (``warp_ibl.geometry.sdf.evaluate_field``),
so the preview shows the solid the render will, curves and smooth blends included. Flying edges (VTK)
extracts the surface; a narrow-band pass evaluates the field only near it, and the grid adapts to the
solid's shape and to a triangle budget that software OpenGL can still draw interactively.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from ..geometry.sdf import evaluate_field, solid_bounds
from ..runtime import quiet_warp
from ..scene.description import SdfSolid

MAX_GRID_AXIS_FACTOR = 4  # an SDF grid axis holds at most this many times sdf_resolution points
MIN_AXIS_CELLS = 8  # cells across the thinnest extent of a solid (thin slabs get a finer axis)
MAX_ANISOTROPY = 64  # ... but a cell is at most this many times longer than it is thin
COARSE_FACTOR = 4  # the narrow-band pre-pass evaluates every 4th grid point per axis first
MAX_TRIANGLES_PER_SOLID = 300_000  # coarser grids beyond this (software GL draws a few M triangles/s)
MAX_SDF_TRIANGLES = 1_200_000  # shared by all the solids of a scene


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

    lo, hi = (np.asarray(b, dtype=np.float64) for b in solid_bounds(solid))
    if clip is not None:
        lo, hi = np.maximum(lo, clip[0]), np.minimum(hi, clip[1])
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(hi >= lo)):
        return pv.PolyData()  # an empty solid (e.g. a disjoint intersection)

    def field(points):
        with quiet_warp():  # the first call compiles the solid's kernel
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
