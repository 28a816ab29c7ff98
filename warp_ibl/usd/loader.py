"""Read a composed USD stage into the plain ``Scene`` description (no Warp here).

What is read: the first (or a chosen) ``UsdGeom.Camera``; the first ``UsdLux.DomeLight`` as the lat-long
environment; ``UsdGeom.Mesh`` as triangle meshes (instanceable prims and ``PointInstancer`` prototypes
share one ``TriangleMesh`` among many ``MeshInstance``\\ s); the implicit gprims as ``Shape``; warp_ibl's SDF
prims and ``BasisCurves`` through ``sdf_prims``; materials through ``materials``. Composition
(references, payloads, variants, instancing) is USD's: we only traverse the composed stage. Anything not
supported is reported once per kind in ``Scene.warnings`` and skipped or approximated: every kind is a row of
``support.FEATURES`` (docs/usd_support.md), and its text comes from ``support.warning``.
"""

from __future__ import annotations

import math
from collections import defaultdict
from dataclasses import replace
from pathlib import Path

import numpy as np
from pxr import Sdf, Usd, UsdGeom, UsdLux, UsdShade

from ..images import expand_channels, read_image
from ..scene.description import Camera, Environment, MeshInstance, Scene, Shape, TriangleMesh
from ..scene.errors import SceneError
from .materials import MaterialReader, asset_file, attribute_file, prim_file
from .sdf_prims import is_sdf_prim, read_sdf_solid
from .support import warning

__all__ = ["load_scene"]

# p_yup = Z_UP_TO_Y_UP @ p_zup: a -90 degree rotation about X (z -> y, y -> -z).
Z_UP_TO_Y_UP = np.array([[1, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 0], [0, 0, 0, 1]], dtype=np.float64)
# DomeLight_1 poleAxis "Z": the lat-long's top pole (+Y of the map frame) rotated onto +Z (+90 deg about X).
_POLE_Y_TO_Z = Z_UP_TO_Y_UP.T.copy()

_TRAVERSAL = Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)
_SHAPE_TYPES = (
    (UsdGeom.Sphere, "sphere"),
    (UsdGeom.Cube, "cube"),
    (UsdGeom.Cylinder, "cylinder"),
    (UsdGeom.Cone, "cone"),
    (UsdGeom.Capsule, "capsule"),
    (UsdGeom.Plane, "plane"),
)
_MAX_NAMED = 4  # prims named per warning line


def load_scene(stage_or_path, *, time=None, camera: str | None = None) -> Scene:
    """Read a USD stage (a file path or an open ``Usd.Stage``) into a ``Scene``.

    ``time``: a ``Usd.TimeCode`` or a number (default ``Usd.TimeCode.Default()``). ``camera``: the prim path
    of the camera to use (default: the first camera in traversal order; none -> ``scene.camera`` is None).
    A path is opened with all payloads loaded; a given stage is read as it is composed (its load set).
    Raises ``SceneError`` (naming file, prim and attribute) for bad input.
    """
    if isinstance(stage_or_path, Usd.Stage):
        stage = stage_or_path
        source = stage.GetRootLayer().realPath or stage.GetRootLayer().identifier
    else:
        path = Path(stage_or_path)
        source = str(path)
        if not path.is_file():
            raise SceneError("USD file not found", file=source)
        try:
            stage = Usd.Stage.Open(str(path), Usd.Stage.LoadAll)
        except Exception as exc:  # pxr raises Tf.ErrorException with the parser's message
            raise SceneError(f"cannot open USD stage: {exc}", file=source) from exc
        if stage is None:
            raise SceneError("cannot open USD stage", file=source)
    if time is None:
        time = Usd.TimeCode.Default()
    elif not isinstance(time, Usd.TimeCode):
        time = Usd.TimeCode(float(time))
    return _Loader(stage, time, source).load(camera)


class _Warnings:
    """Warnings collected by kind; each kind becomes one line naming its first few prims."""

    def __init__(self):
        self._paths: dict[str, list[str]] = defaultdict(list)

    def add(self, kind: str, path: str) -> None:
        paths = self._paths[kind]
        if path not in paths:
            paths.append(path)

    def lines(self) -> list[str]:
        out = []
        for kind, paths in self._paths.items():
            named = ", ".join(paths[:_MAX_NAMED])
            more = f" and {len(paths) - _MAX_NAMED} more ({len(paths)} in all)" if len(paths) > _MAX_NAMED else ""
            out.append(f"{kind}: {named}{more}")
        return out


def _col(m) -> np.ndarray:
    """A USD (row-vector) Gf.Matrix4d as a column-vector float64 4x4."""
    return np.array(m, dtype=np.float64).reshape(4, 4).T.copy()


def _check_finite(array: np.ndarray, attr: Usd.Attribute, time) -> None:
    if not np.all(np.isfinite(array)):
        bad = int(np.argwhere(~np.isfinite(array.reshape(len(array), -1)))[0, 0])
        raise SceneError(
            f"non-finite value at index {bad}",
            file=attribute_file(attr, time),
            prim=str(attr.GetPrim().GetPath()),
            attribute=attr.GetName(),
        )


def _normalize_rows(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit rows and a mask of the rows that could be normalized (finite, non-zero length)."""
    n = np.sqrt(np.einsum("ij,ij->i", v, v))
    ok = np.isfinite(n) & (n > 1e-30)
    out = np.zeros_like(v)
    out[ok] = v[ok] / n[ok, None]
    return out, ok


def smooth_vertex_normals(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Angle-weighted vertex normals (Thurmer & Wuthrich): independent of how faces are triangulated.

    Returns (N, 3) float64, not normalized; a vertex whose normals cancel (or that no triangle uses) gets zeros.
    """
    p = points.astype(np.float64)
    p0, p1, p2 = p[triangles[:, 0]], p[triangles[:, 1]], p[triangles[:, 2]]
    e0, e1, e2 = p1 - p0, p2 - p1, p0 - p2
    cross = np.cross(e0, -e2)
    twice_area = np.sqrt(np.einsum("ij,ij->i", cross, cross))
    face = np.divide(cross, twice_area[:, None], out=np.zeros_like(cross), where=twice_area[:, None] > 1e-300)
    normals = np.zeros((len(points), 3))
    # |a x b| at every corner is twice the area; atan2(|a x b|, a.b) stays accurate for tiny and
    # near-straight angles, unlike acos of a normalized dot product.
    for k, (a, b) in enumerate(((e0, -e2), (e1, -e0), (e2, -e1))):
        angle = np.arctan2(twice_area, np.einsum("ij,ij->i", a, b))
        for axis in range(3):  # bincount: a scatter-add much faster than np.add.at
            normals[:, axis] += np.bincount(triangles[:, k], face[:, axis] * angle, minlength=len(points))
    return normals


class _Loader:
    def __init__(self, stage: Usd.Stage, time, source: str):
        self.stage = stage
        self.time = time
        self.scene = Scene(source=source)
        self.xf = UsdGeom.XformCache(time)
        self.warnings = _Warnings()
        self.materials = MaterialReader(self.scene, self.warnings.add, time)
        self.z_up = UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z
        self.mesh_cache: dict[str, int | None] = {}  # mesh (or prototype mesh) path -> Scene.meshes index
        self.proto_cache: dict[str, list] = {}  # PointInstancer prototype path -> items relative to it
        self.cameras: list[Usd.Prim] = []
        self.domes: list[Usd.Prim] = []

    # ---- driver ---------------------------------------------------------------------------------------------
    def load(self, camera_path: str | None) -> Scene:
        for kind, obj, m in self._collect(self.stage.GetPseudoRoot(), None):
            self._emit(kind, obj, self._world(m))
        cam_prim = self._camera_prim(camera_path)
        if cam_prim is not None:
            self.scene.camera = self._camera(cam_prim)
        if self.domes:
            self.scene.environment = self._environment(self.domes[0])
            for extra in self.domes[1:]:
                self.warnings.add(warning("extra-dome"), str(extra.GetPath()))
        self.scene.warnings.extend(self.warnings.lines())
        return self.scene

    def _world(self, m: np.ndarray) -> np.ndarray:
        return Z_UP_TO_Y_UP @ m if self.z_up else m

    def _emit(self, kind: str, obj, m: np.ndarray) -> None:
        """Place an item (from ``_collect``) in the scene with the world matrix ``m``.

        Items with a singular transform (a zero scale is a common way to hide things) are skipped: the
        renderer inverts these matrices.
        """
        det = np.linalg.det(m[:3, :3])
        if not abs(det) > 1e-18 * max(1.0, float(np.abs(m[:3, :3]).max()) ** 3):
            self.warnings.add(warning("singular-transform"), obj[2] if kind == "mesh" else obj.name)
            return
        if kind == "mesh":
            mesh, material, name = obj
            self.scene.instances.append(MeshInstance(mesh=mesh, world_from_object=m, material=material, name=name))
        elif kind == "shape":
            self.scene.shapes.append(replace(obj, world_from_object=m))
        else:
            self.scene.sdf_solids.append(replace(obj, world_from_object=m))

    def _matrix(self, prim: Usd.Prim, root: Usd.Prim | None) -> np.ndarray:
        """Column-vector matrix of ``prim``: world (root None), or relative to ancestor ``root`` (root excluded)."""
        if root is None:
            m = _col(self.xf.GetLocalToWorldTransform(prim))
        elif prim == root:
            return np.eye(4)
        else:
            m = _col(self.xf.ComputeRelativeTransform(prim, root)[0])
        if not np.all(np.isfinite(m)):
            raise SceneError("non-finite transform", **self._where(prim, "xformOpOrder"))
        return m

    def _where(self, prim: Usd.Prim, attr: str = "") -> dict:
        a = prim.GetAttribute(attr) if attr else None
        file = attribute_file(a, self.time) if a else prim_file(prim)
        return {"file": file, "prim": str(prim.GetPath()), "attribute": attr}

    # ---- traversal ------------------------------------------------------------------------------------------
    def _hidden(self, prim: Usd.Prim) -> bool:
        """Invisible, or purpose guide/proxy (both inherit down the tree, so the subtree is pruned)."""
        vis = prim.GetAttribute("visibility")
        if vis and vis.Get(self.time) == UsdGeom.Tokens.invisible:
            return True
        purpose = prim.GetAttribute("purpose")
        return bool(purpose) and purpose.Get() in (UsdGeom.Tokens.guide, UsdGeom.Tokens.proxy)

    def _collect(self, root: Usd.Prim, relative_to: Usd.Prim | None) -> list:
        """Renderable items under ``root``: (kind, object, matrix) with kind "mesh" (object = (mesh index,
        material, name)), "shape" (a Shape) or "sdf" (an SdfSolid); matrices are world matrices when
        ``relative_to`` is None (the top-level pass, which also records cameras and domes), else relative
        to ``relative_to``'s parent frame (prototypes of a PointInstancer).
        """
        top = relative_to is None
        items = []
        it = iter(Usd.PrimRange(root, _TRAVERSAL))
        for prim in it:
            if prim.IsPseudoRoot():
                continue
            if self._hidden(prim):
                it.PruneChildren()
                continue
            if is_sdf_prim(prim):
                m = self._matrix(prim, relative_to)
                material = self.materials.index_for(prim)
                solid = read_sdf_solid(prim, m, material)
                items.append(("sdf", solid, np.asarray(solid.world_from_object, dtype=np.float64)))
                it.PruneChildren()
                continue
            if prim.IsA(UsdShade.Material) or prim.IsA(UsdShade.Shader):
                it.PruneChildren()  # shading networks are read through bindings
                continue
            if prim.IsA(UsdGeom.Camera):
                if top:
                    self.cameras.append(prim)
                continue
            if prim.IsA(UsdLux.DomeLight) or prim.IsA(UsdLux.DomeLight_1):
                if top:
                    self.domes.append(prim)
                else:
                    self.warnings.add(warning("dome-in-prototype"), str(prim.GetPath()))
                continue
            if prim.HasAPI(UsdLux.LightAPI):
                light = prim.GetTypeName() or "LightAPI"
                self.warnings.add(warning("unsupported-light", type=light), str(prim.GetPath()))
                if not prim.IsA(UsdGeom.Gprim):
                    continue  # a mesh light's geometry is still rendered, without emission
            if prim.IsA(UsdGeom.PointInstancer):
                items.extend(self._point_instancer(prim, relative_to))
                it.PruneChildren()
                continue
            if prim.IsA(UsdGeom.Mesh):
                item = self._mesh_item(prim, relative_to)
                if item is not None:
                    items.append(item)
                continue
            shape = self._shape(prim)
            if shape is not None:
                if shape is not False:
                    items.append(("shape", shape, self._matrix(prim, relative_to)))
                continue
            if prim.IsA(UsdGeom.Gprim):
                self.warnings.add(warning("unsupported-gprim", type=prim.GetTypeName()), str(prim.GetPath()))
                continue
            if prim.GetTypeName() and not prim.IsA(Usd.Typed):
                self.warnings.add(warning("unknown-type", type=prim.GetTypeName()), str(prim.GetPath()))
            elif prim.GetTypeName() == "SkelRoot":
                self.warnings.add(warning("skel"), str(prim.GetPath()))
        return items

    # ---- meshes ---------------------------------------------------------------------------------------------
    def _mesh_item(self, prim: Usd.Prim, relative_to):
        material_prim = self.materials.bound_material(prim)
        material = self.materials.index_for(prim, material_prim)
        key = str(prim.GetPrimInPrototype().GetPath()) if prim.IsInstanceProxy() else str(prim.GetPath())
        if key not in self.mesh_cache:
            mesh = self._read_mesh(prim, key, self.materials.uv_primvar(material_prim))
            if mesh is None:
                self.mesh_cache[key] = None
            else:
                self.scene.meshes.append(mesh)
                self.mesh_cache[key] = len(self.scene.meshes) - 1
        index = self.mesh_cache[key]
        if index is None:
            return None
        return ("mesh", (index, material, str(prim.GetPath())), self._matrix(prim, relative_to))

    def _primvar(self, prim: Usd.Prim, name: str):
        """(flattened values as numpy, interpolation, attribute) of an authored primvar, else None."""
        pv = UsdGeom.PrimvarsAPI(prim).GetPrimvar(name)
        if not pv or not pv.HasAuthoredValue():
            return None
        values = pv.Get(self.time)
        if values is None or len(values) == 0:
            return None
        values = np.asarray(values, dtype=np.float64)
        if pv.IsIndexed():
            indices = np.asarray(pv.GetIndices(self.time), dtype=np.int64)
            if len(indices) and (indices.min() < 0 or indices.max() >= len(values)):
                raise SceneError(
                    f"primvar index out of range [0, {len(values)})",
                    **self._where(prim, pv.GetAttr().GetName() + ":indices"),
                )
            values = values[indices]
        return values, str(pv.GetInterpolation()), pv.GetAttr()

    def _read_mesh(self, prim: Usd.Prim, name: str, uv_name: str | None) -> TriangleMesh | None:
        mesh = UsdGeom.Mesh(prim)
        path = str(prim.GetPath())
        points_attr = mesh.GetPointsAttr()
        points = np.asarray(points_attr.Get(self.time) or [], dtype=np.float64).reshape(-1, 3)
        _check_finite(points, points_attr, self.time)
        counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get(self.time) or [], dtype=np.int64)
        fvi = np.asarray(mesh.GetFaceVertexIndicesAttr().Get(self.time) or [], dtype=np.int64)
        if len(counts) and counts.min() < 0:
            raise SceneError("negative face vertex count", **self._where(prim, "faceVertexCounts"))
        if counts.sum() != len(fvi):
            raise SceneError(
                f"faceVertexCounts sum to {counts.sum()} but there are {len(fvi)} faceVertexIndices",
                **self._where(prim, "faceVertexIndices"),
            )
        if len(fvi) and (fvi.min() < 0 or fvi.max() >= len(points)):
            raise SceneError(f"vertex index out of range [0, {len(points)})", **self._where(prim, "faceVertexIndices"))
        n_faces = len(counts)
        if np.any(counts < 3):
            self.warnings.add(warning("degenerate-faces"), path)
        ntri = np.maximum(counts - 2, 0)
        holes = np.asarray(mesh.GetHoleIndicesAttr().Get(self.time) or [], dtype=np.int64)
        holes = holes[(holes >= 0) & (holes < n_faces)]
        ntri[holes] = 0
        if ntri.sum() == 0:
            self.warnings.add(warning("empty-mesh"), path)
            return None
        scheme = mesh.GetSubdivisionSchemeAttr().Get(self.time)
        if scheme and scheme != UsdGeom.Tokens.none:
            self.warnings.add(warning("subdivision", scheme=scheme), path)

        # Fan triangulation in face-vertex space: triangle t of face f uses corners (s, s+k, s+k+1).
        starts = np.cumsum(counts) - counts
        tri_face = np.repeat(np.arange(n_faces), ntri)
        first_tri = np.cumsum(ntri) - ntri
        k = np.arange(len(tri_face)) - first_tri[tri_face] + 1
        tri_fv = np.stack([starts[tri_face], starts[tri_face] + k, starts[tri_face] + k + 1], axis=1)
        if mesh.GetOrientationAttr().Get(self.time) == UsdGeom.Tokens.leftHanded:
            tri_fv = tri_fv[:, [0, 2, 1]]  # clockwise front faces: reverse the winding
        triangles = fvi[tri_fv]
        corner_fv = tri_fv.reshape(-1)
        corner_point = triangles.reshape(-1)
        corner_face = np.repeat(tri_face, 3)

        def expand(values: np.ndarray, interp: str, attr: Usd.Attribute) -> np.ndarray:
            """Per-corner rows of a primvar of any interpolation."""
            sizes = {
                "constant": 1,
                "uniform": n_faces,
                "vertex": len(points),
                "varying": len(points),
                "faceVarying": len(fvi),
            }
            if interp not in sizes:
                raise SceneError(f"unknown interpolation {interp}", **self._where(prim, attr.GetName()))
            if interp == "constant":
                return np.repeat(values[:1], len(corner_fv), axis=0)
            if len(values) < sizes[interp]:
                raise SceneError(
                    f"{interp} primvar has {len(values)} values, expected {sizes[interp]}",
                    **self._where(prim, attr.GetName()),
                )
            index = {"uniform": corner_face, "faceVarying": corner_fv}.get(interp, corner_point)
            return values[index]

        # Normals: primvars:normals wins over the normals attribute; unusable rows fall back to smooth normals.
        normals = None
        authored = self._primvar(prim, "normals")
        if authored is None:
            attr = mesh.GetNormalsAttr()
            values = attr.Get(self.time)
            if values is not None and len(values):
                authored = (np.asarray(values, dtype=np.float64), str(mesh.GetNormalsInterpolation()), attr)
        if authored is not None:
            normals, ok = _normalize_rows(expand(authored[0].reshape(-1, 3), authored[1], authored[2]))
        else:
            ok = np.zeros(len(corner_fv), dtype=bool)
        if not ok.all():
            vertex, vertex_ok = _normalize_rows(smooth_vertex_normals(points, triangles))
            fallback = vertex[corner_point]
            bad = ~vertex_ok[corner_point]
            if bad.any():  # normals cancel at a vertex: the triangle's own normal, else +Y (degenerate)
                t = np.nonzero(bad)[0] // 3
                p = points[triangles[t]]
                face, face_ok = _normalize_rows(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]))
                face[~face_ok] = (0.0, 1.0, 0.0)
                fallback[bad] = face
            normals = fallback if normals is None else np.where(ok[:, None], normals, fallback)

        # UVs: the material's st primvar, else st, st0, UVMap.
        uvs = None
        names = [uv_name] if uv_name else []
        names += [n for n in ("st", "st0", "UVMap") if n not in names]
        for uv in names:
            found = self._primvar(prim, uv)
            if found is not None:
                uvs = expand(found[0].reshape(len(found[0]), -1)[:, :2], found[1], found[2])
                if not np.all(np.isfinite(uvs)):
                    raise SceneError("non-finite texture coordinate", **self._where(prim, found[2].GetName()))
                break

        triangle_materials = self._subset_materials(prim, n_faces, tri_face)
        return TriangleMesh(
            name=name,
            points=points.astype(np.float32),
            triangles=triangles.astype(np.int32),
            corner_normals=normals.astype(np.float32),
            corner_uvs=None if uvs is None else uvs.astype(np.float32),
            triangle_materials=triangle_materials,
        )

    def _subset_materials(self, prim: Usd.Prim, n_faces: int, tri_face: np.ndarray) -> np.ndarray | None:
        """Per-triangle material indices from face GeomSubsets that carry their own binding (-1 elsewhere)."""
        face_material = None
        mesh_material = self.materials.bound_material(prim)
        for subset in UsdGeom.Subset.GetAllGeomSubsets(UsdGeom.Imageable(prim)):
            sub = subset.GetPrim()
            if subset.GetElementTypeAttr().Get() != UsdGeom.Tokens.face:
                continue
            material, rel = UsdShade.MaterialBindingAPI(sub).ComputeBoundMaterial(UsdShade.Tokens.full)
            if not material or not rel:
                continue
            if rel.GetPrim() != sub and mesh_material is not None and material.GetPath() == mesh_material.GetPath():
                continue  # the binding it inherits is the mesh's own
            indices = np.asarray(subset.GetIndicesAttr().Get(self.time) or [], dtype=np.int64)
            if len(indices) and (indices.min() < 0 or indices.max() >= n_faces):
                raise SceneError(f"face index out of range [0, {n_faces})", **self._where(sub, "indices"))
            if face_material is None:
                face_material = np.full(n_faces, -1, dtype=np.int32)
            face_material[indices] = self.materials.index_for(prim, material)
        return None if face_material is None else face_material[tri_face]

    # ---- implicit gprims ------------------------------------------------------------------------------------
    def _positive(self, prim: Usd.Prim, attr: str, value) -> float:
        if value is None:  # a blocked attribute
            raise SceneError("has no value (blocked?)", **self._where(prim, attr))
        v = float(value)
        if not math.isfinite(v) or v < 0.0:
            raise SceneError(f"must be a finite non-negative number, got {v}", **self._where(prim, attr))
        return v

    def _shape(self, prim: Usd.Prim):
        """A Shape for an implicit gprim; False for a zero-size one (skipped); None if not an implicit gprim."""
        kind = next((k for schema, k in _SHAPE_TYPES if prim.IsA(schema)), None)
        params = {}
        if kind is None:
            if prim.IsA(UsdGeom.Cylinder_1) or prim.IsA(UsdGeom.Capsule_1):
                top = prim.GetAttribute("radiusTop").Get(self.time)
                bottom = prim.GetAttribute("radiusBottom").Get(self.time)
                if top != bottom:
                    self.warnings.add(warning("unequal-radii", type=prim.GetTypeName()), str(prim.GetPath()))
                    return False
                kind = "cylinder" if prim.IsA(UsdGeom.Cylinder_1) else "capsule"
                params["radius"] = self._positive(prim, "radiusTop", top)
            else:
                return None
        get = lambda name: prim.GetAttribute(name).Get(self.time)  # noqa: E731
        if kind in ("sphere", "cylinder", "cone", "capsule") and "radius" not in params:
            params["radius"] = self._positive(prim, "radius", get("radius"))
        if kind in ("cylinder", "cone", "capsule"):
            params["height"] = self._positive(prim, "height", get("height"))
        if kind == "cube":
            params["size"] = self._positive(prim, "size", get("size"))
        if kind == "plane":
            params["width"] = self._positive(prim, "width", get("width"))
            params["length"] = self._positive(prim, "length", get("length"))
        if kind != "sphere" and kind != "cube":
            params["axis"] = str(get("axis") or ("Z"))
        sizes = [v for k, v in params.items() if k in ("radius", "size", "width", "length")]
        if kind == "cone" or kind == "cylinder":
            sizes.append(params["height"])
        if any(v == 0.0 for v in sizes):
            self.warnings.add(warning("zero-size"), str(prim.GetPath()))
            return False
        material = self.materials.index_for(prim)
        return Shape(kind=kind, material=material, name=str(prim.GetPath()), **params)

    # ---- point instancers -----------------------------------------------------------------------------------
    def _point_instancer(self, prim: Usd.Prim, relative_to) -> list:
        pi = UsdGeom.PointInstancer(prim)
        path = str(prim.GetPath())
        targets = pi.GetPrototypesRel().GetForwardedTargets()
        proto_indices = np.asarray(pi.GetProtoIndicesAttr().Get(self.time) or [], dtype=np.int64)
        n = len(proto_indices)
        if n == 0:
            return []
        if len(proto_indices) and (proto_indices.min() < 0 or proto_indices.max() >= len(targets)):
            raise SceneError(f"prototype index out of range [0, {len(targets)})", **self._where(prim, "protoIndices"))
        for name in ("positions", "orientations", "orientationsf", "scales"):
            attr = prim.GetAttribute(name)
            values = attr.Get(self.time) if attr else None
            if values is None:
                continue
            if name == "positions" and len(values) != n or name != "positions" and len(values) not in (0, n):
                raise SceneError(f"has {len(values)} values for {n} instances", **self._where(prim, name))
            arr = np.asarray(values, dtype=np.float64)
            if arr.size and not np.all(np.isfinite(arr)):
                raise SceneError("non-finite value", **self._where(prim, name))
        xforms = pi.ComputeInstanceTransformsAtTime(
            self.time, self.time, UsdGeom.PointInstancer.IncludeProtoXform, UsdGeom.PointInstancer.IgnoreMask
        )
        if len(xforms) != n:
            raise SceneError("cannot compute the instance transforms", **self._where(prim, "positions"))
        inst = np.transpose(np.asarray(xforms, dtype=np.float64).reshape(n, 4, 4), (0, 2, 1))
        mask = np.asarray(pi.ComputeMaskAtTime(self.time) or [True] * n, dtype=bool)
        inst = self._matrix(prim, relative_to) @ inst  # instancer frame -> output frame
        items = []
        for j, target in enumerate(targets):
            proto = self.stage.GetPrimAtPath(target)
            if not proto:
                self.warnings.add(warning("missing-prototype"), f"{path} -> {target}")
                continue
            key = str(target)
            if key not in self.proto_cache:
                self.proto_cache[key] = self._collect(proto, proto)
            sel = np.nonzero((proto_indices == j) & mask)[0]
            for kind, obj, m in self.proto_cache[key]:
                placed = inst[sel] @ m
                for i, mi in zip(sel, placed, strict=True):
                    if kind == "mesh":
                        obj_i = (obj[0], obj[1], f"{path}[{i}]{obj[2][len(key) :]}")
                    else:
                        obj_i = obj
                    items.append((kind, obj_i, mi))
        return items

    # ---- camera and dome ------------------------------------------------------------------------------------
    def _camera_prim(self, camera_path: str | None) -> Usd.Prim | None:
        if camera_path is None:
            return self.cameras[0] if self.cameras else None
        prim = self.stage.GetPrimAtPath(Sdf.Path(camera_path))
        if not prim or not prim.IsA(UsdGeom.Camera):
            raise SceneError("no UsdGeom.Camera at this path", file=self.scene.source, prim=camera_path)
        return prim

    def _camera(self, prim: Usd.Prim) -> Camera:
        cam = UsdGeom.Camera(prim)
        values = {}
        for attr, field in (
            (cam.GetFocalLengthAttr(), "focal_length"),
            (cam.GetHorizontalApertureAttr(), "horizontal_aperture"),
            (cam.GetVerticalApertureAttr(), "vertical_aperture"),
            (cam.GetHorizontalApertureOffsetAttr(), "horizontal_aperture_offset"),
            (cam.GetVerticalApertureOffsetAttr(), "vertical_aperture_offset"),
        ):
            v = attr.Get(self.time)
            v = float(getattr(Camera, field) if v is None else v)  # blocked -> the USD fallback
            if not math.isfinite(v) or (not field.endswith("offset") and v <= 0.0):
                raise SceneError(f"must be a finite positive number, got {v}", **self._where(prim, attr.GetName()))
            values[field] = v
        if cam.GetProjectionAttr().Get(self.time) == UsdGeom.Tokens.orthographic:
            self.warnings.add(warning("orthographic"), str(prim.GetPath()))
        f_stop = cam.GetFStopAttr().Get(self.time)
        if f_stop and f_stop > 0.0:
            self.warnings.add(warning("depth-of-field"), str(prim.GetPath()))
        world = self._world(self._matrix(prim, None))
        return Camera(world_from_camera=world, name=str(prim.GetPath()), **values)

    def _environment(self, prim: Usd.Prim) -> Environment | None:
        """The first dome light as an Environment; None (default sky, with a warning) if its texture is missing."""
        light = UsdLux.LightAPI(prim)
        path = str(prim.GetPath())
        intensity = light.GetIntensityAttr().Get(self.time)
        intensity = 1.0 if intensity is None else float(intensity)  # blocked -> the UsdLux fallbacks
        exposure = float(light.GetExposureAttr().Get(self.time) or 0.0)
        color = light.GetColorAttr().Get(self.time) or (1.0, 1.0, 1.0)
        for attr, v in ((light.GetIntensityAttr(), intensity), (light.GetExposureAttr(), exposure)):
            if not math.isfinite(v):
                raise SceneError(f"non-finite value {v}", **self._where(prim, attr.GetName()))
        color = tuple(float(c) for c in color)
        if not all(math.isfinite(c) for c in color):
            raise SceneError(f"non-finite colour {color}", **self._where(prim, "inputs:color"))
        scale = tuple(intensity * 2.0**exposure * c for c in color)
        if light.GetEnableColorTemperatureAttr().Get(self.time):
            self.warnings.add(warning("color-temperature"), path)
        fmt = prim.GetAttribute("inputs:texture:format").Get(self.time)
        if fmt and fmt not in ("automatic", "latlong"):
            self.warnings.add(warning("dome-format", format=fmt), path)
        file_attr = prim.GetAttribute("inputs:texture:file")
        value = file_attr.Get(self.time) if file_attr else None
        if isinstance(value, Sdf.AssetPath) and value.path:
            resolved, authored = asset_file(file_attr, value, self.time)
            if not resolved:
                # Like a missing texture elsewhere, this warns and the render goes on: the stage is lit by
                # the default environment (the bundled race scene relies on it outside the workspace).
                layer = attribute_file(file_attr, self.time)
                self.warnings.add(warning("dome-texture-missing", file=value.path, looked=authored, layer=layer), path)
                return None
            image = expand_channels(read_image(resolved))
            name = resolved
        else:  # no texture: a uniform dome of radiance `scale`
            image = np.ones((8, 16, 3), dtype=np.float32)
            name = path
        world = self._matrix(prim, None)
        if prim.IsA(UsdLux.DomeLight_1):
            pole = prim.GetAttribute("poleAxis").Get()
            if pole == "Z" or (pole == "scene" and self.z_up):
                world = world @ _POLE_Y_TO_Z
        return Environment(image=image, scale=scale, world_from_dome=self._world(world), name=name)
