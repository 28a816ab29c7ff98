"""Read warp_ibl's SDF/CSG prims (and UsdGeom.BasisCurves) into ``SdfSolid`` trees. No Warp here.

The loader calls ``is_sdf_prim`` during traversal; for an SDF prim whose parent is not one it calls
``read_sdf_solid`` with the prim's world matrix and bound material, and prunes the children (they are
the operands). Each child node keeps its own local transform (``parent_from_local``, column-vector),
so translate, rotate and scale apply at every level of the tree.

Node ``params`` (the names the geometry code reads, see ``warp_ibl.geometry.sdf``):

- sphere: ``radius``
- box: ``size`` (3 full edge lengths), ``rounding``
- torus: ``major_radius``, ``minor_radius``, ``axis`` (0 = X, 1 = Y, 2 = Z)
- plane: ``normal`` (unit 3-vector), ``offset`` (inside: dot(normal, p) <= offset)
- cone: ``height``, ``bottom_radius``, ``top_radius``, ``axis`` (an authored ``angle`` is turned into radii)
- capsule / cylinder: ``height``, ``radius``, ``axis``
- curve: ``points`` (N, 3), ``basis`` ("bspline", "bezier", "catmullRom", "linear"), ``degree``
  (1, 2 or 3), ``wrap`` ("nonperiodic", "periodic", "pinned"), ``curve_vertex_counts`` (C,),
  ``radii`` (N,) per control point, ``mode`` ("tube" or "spheres"), ``sphere_count``, ``smoothness``.

A non-uniform scale is kept in ``parent_from_local``; the geometry multiplies the local distance by
the matrix's smallest singular value, which keeps the field a 1-Lipschitz lower bound of the distance.
"""

from __future__ import annotations

import math

import numpy as np
from pxr import Usd, UsdGeom

from ..scene.description import SdfNode, SdfSolid
from ..scene.errors import SceneError
from .schema import OPERATION_TYPES, PRIM_TYPES

_AXES = {"X": 0, "Y": 1, "Z": 2}
_OPS = {"WarpIblUnion": "union", "WarpIblSubtraction": "subtraction", "WarpIblIntersection": "intersection"}

# The schema's fallbacks, repeated here so a stage opened before the plugin registered still reads the same.
_FALLBACKS = {
    "radius": {"WarpIblSphere": 1.0, "WarpIblCapsule": 0.5, "WarpIblCylinder": 1.0, "WarpIblCurve": 0.1},
    "size": (1.0, 1.0, 1.0),
    "rounding": 0.0,
    "majorRadius": 1.0,
    "minorRadius": 0.25,
    "axis": "Y",
    "normal": (0.0, 1.0, 0.0),
    "offset": 0.0,
    "height": {"WarpIblCone": 1.0, "WarpIblCapsule": 1.0, "WarpIblCylinder": 2.0},
    "bottomRadius": 0.5,
    "topRadius": 0.0,
    "angle": 0.0,
    "points": ((-1.0, 0.0, 0.0), (-0.5, 1.0, 0.0), (0.5, -1.0, 0.0), (1.0, 0.0, 0.0)),
    "degree": 2,
    "mode": "tube",
    "sphereCount": 100,
    "smoothness": {"WarpIblCurve": 0.25, "": 0.0},
}


def is_sdf_prim(prim: Usd.Prim) -> bool:
    """True for a warp_ibl SDF primitive or operation, or a UsdGeom.BasisCurves (rendered as tubes)."""
    if not prim or not prim.IsValid():
        return False
    return prim.GetTypeName() in PRIM_TYPES or prim.IsA(UsdGeom.BasisCurves)


def read_sdf_solid(prim: Usd.Prim, world_from_prim: np.ndarray, material: int) -> SdfSolid:
    """Read the CSG tree rooted at ``prim``; ``world_from_prim`` (4x4 column-vector) places it in the world.

    The root's own transform is in ``world_from_prim``, so the root node's ``parent_from_local`` is the
    identity; every operand below carries its local xformOps. Raises ``SceneError`` for bad CSG.
    """
    root = _read_node(prim, local=np.eye(4))
    m = np.asarray(world_from_prim, dtype=np.float64).reshape(4, 4)
    if not np.all(np.isfinite(m)) or np.linalg.svd(m[:3, :3], compute_uv=False).min() <= 1e-9:
        raise SceneError("world transform is not finite or singular", prim=str(prim.GetPath()), attribute="xformOp")
    return SdfSolid(root=root, world_from_object=m.copy(), material=int(material), name=str(prim.GetPath()))


# ----------------------------------------------------------------------------------------------- helpers


def _local_matrix(prim: Usd.Prim) -> np.ndarray:
    """The prim's local xformOps as a column-vector 4x4 (USD's matrices are row-vector: transpose)."""
    xf = UsdGeom.Xformable(prim)
    if not xf:
        return np.eye(4)
    m = np.array(xf.GetLocalTransformation(Usd.TimeCode.Default()), dtype=np.float64).T
    if not np.all(np.isfinite(m)):
        raise SceneError("local transform is not finite", prim=str(prim.GetPath()), attribute="xformOpOrder")
    if np.linalg.svd(m[:3, :3], compute_uv=False).min() <= 1e-9:
        raise SceneError("local transform is singular (zero scale?)", prim=str(prim.GetPath()), attribute="xformOp")
    return m


def _get(prim: Usd.Prim, name: str):
    """An attribute's value, or the schema fallback (also when the plugin was registered too late)."""
    attr = prim.GetAttribute(name)
    value = attr.Get() if attr else None
    if value is None:
        fb = _FALLBACKS[name]
        if isinstance(fb, dict):
            fb = fb.get(prim.GetTypeName(), fb.get("", None))
        value = fb
    return value


def _scalar(prim: Usd.Prim, name: str, *, minimum: float | None = 0.0) -> float:
    value = _get(prim, name)
    try:
        x = float(value)
    except (TypeError, ValueError) as e:
        raise SceneError(f"expected a number, got {value!r}", prim=str(prim.GetPath()), attribute=name) from e
    if not math.isfinite(x):
        raise SceneError(f"value {x} is not finite", prim=str(prim.GetPath()), attribute=name)
    if minimum is not None and x < minimum:
        raise SceneError(f"value {x} must be >= {minimum}", prim=str(prim.GetPath()), attribute=name)
    return x


def _vector(prim: Usd.Prim, name: str, n: int = 3) -> np.ndarray:
    v = np.array(_get(prim, name), dtype=np.float64).reshape(-1)
    if v.shape != (n,) or not np.all(np.isfinite(v)):
        raise SceneError(f"expected {n} finite numbers, got {v.tolist()}", prim=str(prim.GetPath()), attribute=name)
    return v


def _axis(prim: Usd.Prim) -> int:
    token = str(_get(prim, "axis"))
    if token not in _AXES:
        raise SceneError(f"axis must be X, Y or Z, got {token!r}", prim=str(prim.GetPath()), attribute="axis")
    return _AXES[token]


def _primitive_params(prim: Usd.Prim, type_name: str) -> tuple[str, dict]:
    path = str(prim.GetPath())
    if type_name == "WarpIblSphere":
        return "sphere", {"radius": _scalar(prim, "radius")}
    if type_name == "WarpIblBox":
        size = _vector(prim, "size")
        if np.any(size < 0):
            raise SceneError(f"size {size.tolist()} must be >= 0", prim=path, attribute="size")
        rounding = _scalar(prim, "rounding")
        return "box", {"size": tuple(float(x) for x in size), "rounding": min(rounding, 0.5 * float(size.min()))}
    if type_name == "WarpIblTorus":
        return "torus", {
            "major_radius": _scalar(prim, "majorRadius"),
            "minor_radius": _scalar(prim, "minorRadius"),
            "axis": _axis(prim),
        }
    if type_name == "WarpIblPlane":
        n = _vector(prim, "normal")
        length = float(np.linalg.norm(n))
        if length < 1e-12:
            raise SceneError("normal must be non-zero", prim=path, attribute="normal")
        return "plane", {"normal": tuple(float(x) for x in n / length), "offset": _scalar(prim, "offset", minimum=None)}
    if type_name == "WarpIblCone":
        height = _scalar(prim, "height")
        angle = _scalar(prim, "angle")
        if angle >= 90.0:
            raise SceneError(f"angle {angle} must be < 90 degrees", prim=path, attribute="angle")
        if angle > 0.0:
            bottom, top = height * math.tan(math.radians(angle)), 0.0
        else:
            bottom, top = _scalar(prim, "bottomRadius"), _scalar(prim, "topRadius")
        return "cone", {"height": height, "bottom_radius": bottom, "top_radius": top, "axis": _axis(prim)}
    if type_name in ("WarpIblCapsule", "WarpIblCylinder"):
        kind = "capsule" if type_name == "WarpIblCapsule" else "cylinder"
        return kind, {"height": _scalar(prim, "height"), "radius": _scalar(prim, "radius"), "axis": _axis(prim)}
    if type_name == "WarpIblCurve":
        return "curve", _curve_params(prim)
    raise SceneError(f"unknown SDF prim type {type_name!r}", prim=path)


def _curve_params(prim: Usd.Prim) -> dict:
    path = str(prim.GetPath())
    points = np.array(_get(prim, "points"), dtype=np.float64).reshape(-1, 3)
    degree = int(_get(prim, "degree"))
    if degree not in (2, 3):
        raise SceneError(f"degree must be 2 or 3, got {degree}", prim=path, attribute="degree")
    if len(points) < degree + 1 or not np.all(np.isfinite(points)):
        raise SceneError(
            f"needs at least {degree + 1} finite control points, got {len(points)}", prim=path, attribute="points"
        )
    radius = _scalar(prim, "radius")
    mode = str(_get(prim, "mode"))
    if mode not in ("tube", "spheres"):
        raise SceneError(f"mode must be 'tube' or 'spheres', got {mode!r}", prim=path, attribute="mode")
    count = int(_get(prim, "sphereCount"))
    if count < 1:
        raise SceneError(f"sphereCount must be >= 1, got {count}", prim=path, attribute="sphereCount")
    return {
        "points": points,
        "basis": "bspline",
        "degree": degree,
        "wrap": "nonperiodic",
        "curve_vertex_counts": np.array([len(points)], dtype=np.int64),
        "radii": np.full(len(points), radius),
        "mode": mode,
        "sphere_count": count,
        "smoothness": _scalar(prim, "smoothness"),
    }


def _basis_curves_params(prim: Usd.Prim) -> dict:
    """UsdGeom.BasisCurves -> curve params. Widths are diameters; a constant or per-vertex width is kept."""
    path = str(prim.GetPath())
    curves = UsdGeom.BasisCurves(prim)
    points = np.array(curves.GetPointsAttr().Get() or [], dtype=np.float64).reshape(-1, 3)
    counts = np.array(curves.GetCurveVertexCountsAttr().Get() or [], dtype=np.int64)
    if len(points) == 0 or len(counts) == 0 or counts.sum() != len(points) or np.any(counts < 1):
        raise SceneError(
            f"curveVertexCounts {counts.tolist()} do not match {len(points)} points", prim=path, attribute="points"
        )
    if not np.all(np.isfinite(points)):
        raise SceneError("points are not finite", prim=path, attribute="points")
    ctype = str(curves.GetTypeAttr().Get() or "cubic")
    basis = str(curves.GetBasisAttr().Get() or "bezier")
    wrap = str(curves.GetWrapAttr().Get() or "nonperiodic")
    if ctype not in ("linear", "cubic"):
        raise SceneError(f"unsupported curve type {ctype!r}", prim=path, attribute="type")
    if ctype == "cubic" and basis not in ("bezier", "bspline", "catmullRom"):
        raise SceneError(f"unsupported cubic basis {basis!r}", prim=path, attribute="basis")
    if wrap not in ("nonperiodic", "periodic", "pinned"):
        raise SceneError(f"unsupported wrap {wrap!r}", prim=path, attribute="wrap")
    widths = np.array(curves.GetWidthsAttr().Get() or [], dtype=np.float64).reshape(-1)
    if len(widths) == 0:
        widths = np.array([1.0])  # UsdGeom's implied width when none is authored
    if not np.all(np.isfinite(widths)) or np.any(widths < 0):
        raise SceneError("widths must be finite and >= 0", prim=path, attribute="widths")
    if len(widths) == len(points):
        radii = 0.5 * widths
    elif len(widths) == len(counts):  # uniform: one per curve
        radii = 0.5 * np.repeat(widths, counts)
    else:  # constant, or an interpolation we do not resolve per segment: use the mean width
        radii = np.full(len(points), 0.5 * float(widths.mean()))
    return {
        "points": points,
        "basis": "linear" if ctype == "linear" else basis,
        "degree": 1 if ctype == "linear" else 3,
        "wrap": wrap,
        "curve_vertex_counts": counts,
        "radii": radii,
        "mode": "tube",
        "sphere_count": 0,
        "smoothness": 0.0,
    }


def _is_visible(prim: Usd.Prim) -> bool:
    img = UsdGeom.Imageable(prim)
    return not img or img.GetVisibilityAttr().Get() != UsdGeom.Tokens.invisible


def _read_node(prim: Usd.Prim, local: np.ndarray) -> SdfNode:
    path = str(prim.GetPath())
    type_name = prim.GetTypeName()
    if prim.IsA(UsdGeom.BasisCurves):
        return SdfNode(kind="curve", name=path, params=_basis_curves_params(prim), parent_from_local=local)
    if type_name in OPERATION_TYPES:
        children = []
        for child in prim.GetChildren():
            child_type = child.GetTypeName()
            if is_sdf_prim(child):
                if _is_visible(child):
                    children.append(_read_node(child, _local_matrix(child)))
            elif child_type.startswith("WarpIbl"):
                raise SceneError(f"unknown SDF prim type {child_type!r}", prim=str(child.GetPath()))
            elif child.IsA(UsdGeom.Gprim):
                raise SceneError(
                    f"a {child_type} cannot be an operand of {type_name}; use warp_ibl SDF prims or BasisCurves",
                    prim=str(child.GetPath()),
                )
            # Anything else (Scope, Material, typeless def) is not an operand and is ignored.
        if not children:
            raise SceneError(f"{type_name} needs at least one visible SDF operand (child prim)", prim=path)
        return SdfNode(
            kind=_OPS[type_name],
            name=path,
            children=children,
            parent_from_local=local,
            smoothness=_scalar(prim, "smoothness"),
        )
    if type_name in PRIM_TYPES:
        kind, params = _primitive_params(prim, type_name)
        return SdfNode(kind=kind, name=path, params=params, parent_from_local=local)
    raise SceneError(f"unknown SDF prim type {type_name!r}", prim=path)
