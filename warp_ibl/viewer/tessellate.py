"""Triangle meshes and implicit USD gprims as pyvista PolyData, in their object frames.

Each actor carries its world transform as a VTK user matrix, so a mesh placed many times is one PolyData
shared by all its instances. Implicit gprims are tessellated from the canonical shape the renderer
intersects (``warp_ibl.geometry.shapes``: the same parameters and the same frame for the USD ``axis``),
finely enough that their silhouettes match a render.
"""

from __future__ import annotations

import numpy as np

from ..geometry.shapes import _canonical_frame, _params
from ..scene.description import Shape, TriangleMesh

SHAPE_RESOLUTION = 96  # segments around implicit gprims


def valid_triangles(mesh: TriangleMesh) -> np.ndarray:
    """(T,) bool: triangles whose indices are all in range (the others are not drawn)."""
    tris = np.asarray(mesh.triangles, dtype=np.int64).reshape(-1, 3)
    n = len(np.asarray(mesh.points).reshape(-1, 3))
    return np.all((tris >= 0) & (tris < n), axis=1)


def mesh_polydata(mesh: TriangleMesh):
    """A PolyData with one point per triangle corner, so the authored corner normals (creases and
    all) shade it exactly. Degenerate input (no triangles, out-of-range indices) gives an empty mesh."""
    import pyvista as pv

    pts = np.asarray(mesh.points, dtype=np.float32).reshape(-1, 3)
    tris = np.asarray(mesh.triangles, dtype=np.int64).reshape(-1, 3)
    ok = valid_triangles(mesh)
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


def shape_polydata(shape: Shape):
    """A triangulated implicit gprim in its object frame (USD parameters and axis)."""
    import pyvista as pv

    res = SHAPE_RESOLUTION
    a, b = _params(shape)[:2]  # the renderer's canonical parameters (radius or half sizes, half height)
    z = (0.0, 0.0, 1.0)  # the canonical spine; a plane's normal (width along x, length along y)
    if shape.kind == "sphere":
        poly = pv.Sphere(radius=a, theta_resolution=res, phi_resolution=res // 2)
    elif shape.kind == "cube":
        poly = pv.Cube(x_length=2.0 * a, y_length=2.0 * a, z_length=2.0 * a)
    elif shape.kind == "plane":
        quad = np.array([[-a, -b, 0.0], [a, -b, 0.0], [a, b, 0.0], [-a, b, 0.0]])
        poly = pv.PolyData(quad, faces=[4, 0, 1, 2, 3])
    elif shape.kind == "cylinder":
        poly = pv.Cylinder(direction=z, radius=a, height=2.0 * b, resolution=res, capping=True)
    elif shape.kind == "cone":  # pyvista's apex, like USD's, is at +height/2 along the direction
        poly = pv.Cone(direction=z, height=2.0 * b, radius=a, resolution=res, capping=True)
    else:  # capsule (_params rejected any other kind)
        poly = pv.Capsule(direction=z, radius=a, cylinder_length=2.0 * b, resolution=res)
    return poly.triangulate().transform(_canonical_frame(shape), inplace=False)
