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

Values are read at the loader's time code (time samples included). Every ``SceneError`` names the file (the
layer of the strongest opinion), the prim and the attribute.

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
from .values import array, integer, number, shown, token, vector, where

_AXES = {"X": 0, "Y": 1, "Z": 2}
_SINGULAR = 1e-9  # smallest singular value of a transform's 3x3 below this: singular (a zero scale)
_DEFAULT_TIME = Usd.TimeCode.Default()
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


def read_sdf_solid(prim: Usd.Prim, world_from_prim: np.ndarray, material: int, time=_DEFAULT_TIME) -> SdfSolid:
    """Read the CSG tree rooted at ``prim`` at ``time``; ``world_from_prim`` (4x4 column-vector) places it.

    The root's own transform is in ``world_from_prim``, so the root node's ``parent_from_local`` is the
    identity; every operand below carries its local xformOps. Raises ``SceneError`` for bad CSG.
    """
    reader = _Reader(time)
    root = reader.node(prim, local=np.eye(4))
    m = np.asarray(world_from_prim, dtype=np.float64).reshape(4, 4)
    if not np.all(np.isfinite(m)) or np.linalg.svd(m[:3, :3], compute_uv=False).min() <= _SINGULAR:
        raise reader.error(prim, "xformOpOrder", "world transform is not finite or singular")
    return SdfSolid(root=root, world_from_object=m.copy(), material=int(material), name=str(prim.GetPath()))


def _fallback(prim: Usd.Prim, name: str):
    """The schema fallback of ``name`` for the prim's type."""
    fb = _FALLBACKS[name]
    if isinstance(fb, dict):
        fb = fb.get(prim.GetTypeName(), fb.get("", None))
    return fb


class _Reader:
    """Reads SDF prims at one time code."""

    def __init__(self, time):
        self.time = time

    # ------------------------------------------------------------------------------------------- helpers
    def error(self, prim: Usd.Prim, attribute: str, message: str) -> SceneError:
        """A ``SceneError`` naming the file, ``prim`` and ``attribute`` (may be "")."""
        return SceneError(message, **where(prim, attribute, self.time))

    def local_matrix(self, prim: Usd.Prim) -> np.ndarray:
        """The prim's local xformOps as a column-vector 4x4 (USD's matrices are row-vector: transpose)."""
        xf = UsdGeom.Xformable(prim)
        if not xf:
            return np.eye(4)
        m = np.array(xf.GetLocalTransformation(self.time), dtype=np.float64).T
        if not np.all(np.isfinite(m)):
            raise self.error(prim, "xformOpOrder", "local transform is not finite")
        if np.linalg.svd(m[:3, :3], compute_uv=False).min() <= _SINGULAR:
            raise self.error(prim, "xformOpOrder", "local transform is singular (zero scale?)")
        return m

    def get(self, prim: Usd.Prim, name: str):
        """An attribute's value, or the schema fallback (also when the plugin was registered too late)."""
        attr = prim.GetAttribute(name)
        value = attr.Get(self.time) if attr else None
        return _fallback(prim, name) if value is None else value

    def scalar(self, prim: Usd.Prim, name: str, *, minimum: float | None = 0.0) -> float:
        x = number(self.get(prim, name), where(prim, name, self.time))
        if not math.isfinite(x):
            raise self.error(prim, name, f"value {x} is not finite")
        if minimum is not None and x < minimum:
            raise self.error(prim, name, f"value {x} must be >= {minimum}")
        return x

    def integer(self, prim: Usd.Prim, name: str) -> int:
        return integer(self.get(prim, name), where(prim, name, self.time))

    def vector(self, prim: Usd.Prim, name: str, n: int = 3) -> np.ndarray:
        v = np.array(vector(self.get(prim, name), where(prim, name, self.time)), dtype=np.float64)
        if v.shape != (n,) or not np.all(np.isfinite(v)):
            raise self.error(prim, name, f"expected {n} finite numbers, got {v.tolist()}")
        return v

    def token(self, prim: Usd.Prim, name: str, allowed: tuple[str, ...]) -> str:
        return token(self.get(prim, name), allowed, where(prim, name, self.time))

    def axis(self, prim: Usd.Prim) -> int:
        return _AXES[self.token(prim, "axis", tuple(_AXES))]

    def visible(self, prim: Usd.Prim) -> bool:
        img = UsdGeom.Imageable(prim)
        return not img or img.GetVisibilityAttr().Get(self.time) != UsdGeom.Tokens.invisible

    # ------------------------------------------------------------------------------------------- prims
    def primitive_params(self, prim: Usd.Prim, type_name: str) -> tuple[str, dict]:
        if type_name == "WarpIblSphere":
            return "sphere", {"radius": self.scalar(prim, "radius")}
        if type_name == "WarpIblBox":
            size = self.vector(prim, "size")
            if np.any(size < 0):
                raise self.error(prim, "size", f"size {size.tolist()} must be >= 0")
            rounding = self.scalar(prim, "rounding")
            return "box", {"size": tuple(float(x) for x in size), "rounding": min(rounding, 0.5 * float(size.min()))}
        if type_name == "WarpIblTorus":
            return "torus", {
                "major_radius": self.scalar(prim, "majorRadius"),
                "minor_radius": self.scalar(prim, "minorRadius"),
                "axis": self.axis(prim),
            }
        if type_name == "WarpIblPlane":
            n = self.vector(prim, "normal")
            length = float(np.linalg.norm(n))
            if length < 1e-12:
                raise self.error(prim, "normal", "normal must be non-zero")
            normal = tuple(float(x) for x in n / length)
            return "plane", {"normal": normal, "offset": self.scalar(prim, "offset", minimum=None)}
        if type_name == "WarpIblCone":
            height = self.scalar(prim, "height")
            angle = self.scalar(prim, "angle")
            if angle >= 90.0:
                raise self.error(prim, "angle", f"angle {angle} must be < 90 degrees")
            if angle > 0.0:
                bottom, top = height * math.tan(math.radians(angle)), 0.0
            else:
                bottom, top = self.scalar(prim, "bottomRadius"), self.scalar(prim, "topRadius")
            return "cone", {"height": height, "bottom_radius": bottom, "top_radius": top, "axis": self.axis(prim)}
        if type_name in ("WarpIblCapsule", "WarpIblCylinder"):
            kind = "capsule" if type_name == "WarpIblCapsule" else "cylinder"
            params = {"height": self.scalar(prim, "height"), "radius": self.scalar(prim, "radius")}
            return kind, {**params, "axis": self.axis(prim)}
        if type_name == "WarpIblCurve":
            return "curve", self.curve_params(prim)
        raise self.error(prim, "", f"unknown SDF prim type {type_name!r}")

    def curve_params(self, prim: Usd.Prim) -> dict:
        points = array(self.get(prim, "points"), where(prim, "points", self.time), width=3)
        degree = self.integer(prim, "degree")
        if degree not in (2, 3):
            raise self.error(prim, "degree", f"degree must be 2 or 3, got {degree}")
        if len(points) < degree + 1 or not np.all(np.isfinite(points)):
            raise self.error(prim, "points", f"needs at least {degree + 1} finite control points, got {len(points)}")
        radius = self.scalar(prim, "radius")
        mode = self.token(prim, "mode", ("tube", "spheres"))
        count = self.integer(prim, "sphereCount")
        if count < 1:
            raise self.error(prim, "sphereCount", f"sphereCount must be >= 1, got {count}")
        return {
            "points": points,
            "basis": "bspline",
            "degree": degree,
            "wrap": "nonperiodic",
            "curve_vertex_counts": np.array([len(points)], dtype=np.int64),
            "radii": np.full(len(points), radius),
            "mode": mode,
            "sphere_count": count,
            "smoothness": self.scalar(prim, "smoothness"),
        }

    def basis_curves_params(self, prim: Usd.Prim) -> dict:
        """UsdGeom.BasisCurves -> curve params. Widths are diameters; a constant or per-vertex width is kept."""
        curves = UsdGeom.BasisCurves(prim)
        points = array(curves.GetPointsAttr().Get(self.time), where(prim, "points", self.time), width=3)
        counts_at = where(prim, "curveVertexCounts", self.time)
        counts = array(curves.GetCurveVertexCountsAttr().Get(self.time), counts_at, integers=True)
        if len(points) == 0 or len(counts) == 0 or counts.sum() != len(points) or np.any(counts < 1):
            raise self.error(prim, "points", f"curveVertexCounts {counts.tolist()} do not match {len(points)} points")
        if not np.all(np.isfinite(points)):
            raise self.error(prim, "points", "points are not finite")
        ctype = curves.GetTypeAttr().Get(self.time) or "cubic"
        basis = curves.GetBasisAttr().Get(self.time) or "bezier"
        wrap = curves.GetWrapAttr().Get(self.time) or "nonperiodic"
        if ctype not in ("linear", "cubic"):
            raise self.error(prim, "type", f"unsupported curve type {shown(ctype)}")
        if ctype == "cubic" and basis not in ("bezier", "bspline", "catmullRom"):
            raise self.error(prim, "basis", f"unsupported cubic basis {shown(basis)}")
        if wrap not in ("nonperiodic", "periodic", "pinned"):
            raise self.error(prim, "wrap", f"unsupported wrap {shown(wrap)}")
        widths = array(curves.GetWidthsAttr().Get(self.time), where(prim, "widths", self.time))
        if len(widths) == 0:
            widths = np.array([1.0])  # UsdGeom's implied width when none is authored
        if not np.all(np.isfinite(widths)) or np.any(widths < 0):
            raise self.error(prim, "widths", "widths must be finite and >= 0")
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

    def node(self, prim: Usd.Prim, local: np.ndarray) -> SdfNode:
        path = str(prim.GetPath())
        type_name = prim.GetTypeName()
        if prim.IsA(UsdGeom.BasisCurves):
            return SdfNode(kind="curve", name=path, params=self.basis_curves_params(prim), parent_from_local=local)
        if type_name in OPERATION_TYPES:
            children = []
            for child in prim.GetChildren():
                child_type = child.GetTypeName()
                if is_sdf_prim(child):
                    if self.visible(child):
                        children.append(self.node(child, self.local_matrix(child)))
                elif child_type.startswith("WarpIbl"):
                    raise self.error(child, "", f"unknown SDF prim type {child_type!r}")
                elif child.IsA(UsdGeom.Gprim):
                    raise self.error(
                        child,
                        "",
                        f"a {child_type} cannot be an operand of {type_name}; use warp_ibl SDF prims or BasisCurves",
                    )
                # Anything else (Scope, Material, typeless def) is not an operand and is ignored.
            if not children:
                raise self.error(prim, "", f"{type_name} needs at least one visible SDF operand (child prim)")
            return SdfNode(
                kind=_OPS[type_name],
                name=path,
                children=children,
                parent_from_local=local,
                smoothness=self.scalar(prim, "smoothness"),
            )
        if type_name in PRIM_TYPES:
            kind, params = self.primitive_params(prim, type_name)
            return SdfNode(kind=kind, name=path, params=params, parent_from_local=local)
        raise self.error(prim, "", f"unknown SDF prim type {type_name!r}")
