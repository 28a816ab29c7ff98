"""Read a composed USD stage into the plain ``Scene`` description (no Warp here).

What is read: the first (or a chosen) ``UsdGeom.Camera``; the first ``UsdLux.DomeLight`` as the lat-long
environment; ``UsdGeom.Mesh`` as triangle meshes (instanceable prims and ``PointInstancer`` prototypes
share one ``TriangleMesh`` among many ``MeshInstance``\\ s); the implicit gprims as ``Shape``; warp_ibl's SDF
prims and ``BasisCurves`` through ``sdf_prims``; materials through ``materials``. Composition
(references, payloads, variants, instancing) is USD's: we only traverse the composed stage. Anything not
supported is reported once per kind in ``Scene.warnings`` and skipped or approximated: every kind is a row of
``support.FEATURES`` (docs/usd_support.md), and its text comes from ``support.warning``.

Every value is read at one time code: the given ``time``, else the stage's start time code (0 when it is not
authored; USD holds the first sample before it), so an attribute that is only time-sampled reads as authored.
Bad input (a composition arc to a missing file, a value of the wrong type, a token outside the schema's) is
one ``SceneError`` line naming the file, the prim and the attribute.
"""

from __future__ import annotations

import math
import re
import traceback
from collections import defaultdict
from dataclasses import replace
from pathlib import Path

import numpy as np
from pxr import Pcp, Sdf, Tf, Usd, UsdGeom, UsdLux, UsdShade, UsdSkel

from ..lights.default_env import image_problem
from ..scene.description import Camera, Environment, MeshInstance, Scene, Shape, TriangleMesh
from ..scene.errors import SceneError
from .lights import light_image, light_kind, read_light, unmodelled_features
from .materials import MaterialReader, asset_file
from .materialx import attach_documents
from .render_settings import all_render_settings, read_render_settings, select_variants, settings_prim
from .sdf_prims import is_sdf_prim, read_sdf_solid
from .skel import SkelPoser
from .support import warning
from .values import array, attribute_file, finite, number, tf_message, token, usd_errors, vector, where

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
_AXES = ("X", "Y", "Z")
_USD_CLIPPING_RANGE = (1.0, 1000000.0)  # UsdGeom.Camera's clippingRange fallback
_SINGULAR = 1e-18  # |det| of a 3x3 below this (relative to its largest entry cubed): a singular transform
# Composition errors that leave part of the stage out (an arc to a file or prim that is not there, a cycle):
# refused, since the render would not show what the stage says. Others (inconsistent property types, a
# missing variant, permissions) are left to USD's own warnings.
_REFUSED_COMPOSITION = frozenset(
    (
        Pcp.ErrorType_InvalidAssetPath,
        Pcp.ErrorType_InvalidSublayerPath,
        Pcp.ErrorType_UnresolvedPrimPath,
        Pcp.ErrorType_InvalidPrimPath,
        Pcp.ErrorType_ArcCycle,
        Pcp.ErrorType_SublayerCycle,
        Pcp.ErrorType_InternalAssetPath,
        Pcp.ErrorType_VariableExpressionError,
    )
)


def load_scene(
    stage_or_path,
    *,
    time=None,
    camera: str | None = None,
    variants=(),
    render_settings: str | None = None,
    frame_cache: dict | None = None,
) -> Scene:
    """Read a USD stage (a file path or an open ``Usd.Stage``) into a ``Scene``.

    ``time``: a ``Usd.TimeCode`` or a finite number (default: the stage's start time code, 0 when unauthored).
    ``camera``: the prim path of the camera to use (default: the render settings' camera, else the first camera
    in traversal order; none -> ``scene.camera`` is None). ``variants``: selections ``set=selection`` or
    ``/Prim{set=selection}`` authored in the stage's session layer first (``render_settings.select_variants``).
    ``render_settings``: the ``UsdRender.Settings`` prim whose camera to use (default: the stage's own, see
    ``render_settings.settings_prim``). ``frame_cache``: a dict kept between the frames of one stage, in which
    meshes none of whose attributes can vary in time (transforms aside) are read once. A path is opened with all
    payloads loaded; a given stage is read as it is composed (its load set). Raises ``SceneError`` (one line
    naming file, prim and attribute) for bad input, a stage that does not parse, and composition arcs
    (references, payloads, sublayers) that do not resolve.
    """
    if isinstance(stage_or_path, Usd.Stage):
        stage = stage_or_path
        source = stage.GetRootLayer().realPath or stage.GetRootLayer().identifier
        error = _composition_error(stage, source)
        if error is not None:
            raise error
        return _read(stage, source, time, camera, variants, render_settings, frame_cache)
    source = str(stage_or_path)
    try:
        stage = _open(Path(stage_or_path), source)
        return _read(stage, source, time, camera, variants, render_settings, frame_cache)
    except SceneError as exc:
        stage = None
        raise _forget_stage(exc) from exc.__cause__


def open_stage(path, variants=()) -> Usd.Stage:
    """A stage file opened as ``load_scene`` opens it (every payload loaded), with ``variants`` selected."""
    source = str(path)
    try:
        stage = _open(Path(path), source)
        apply_variants(stage, source, variants)
        return stage
    except SceneError as exc:
        stage = None
        raise _forget_stage(exc) from exc.__cause__


def apply_variants(stage: Usd.Stage, source: str, variants) -> None:
    """``render_settings.select_variants``, then the composition check of the recomposed stage."""
    if variants:
        with Tf.DiagnosticTrap() as trap:  # recomposing repeats USD's warnings about MaterialX arcs: drop those
            select_variants(stage, variants, source)
            trap.EraseMatching(lambda d: _is_mtlx_arc(" ".join(str(d.commentary).split())))
        error = _composition_error(stage, source)
        if error is not None:
            raise error


def _read(stage: Usd.Stage, source: str, time, camera, variants, render_settings, frame_cache=None) -> Scene:
    apply_variants(stage, source, variants)
    settings = settings_prim(stage, source, render_settings)
    if camera is None and settings is not None:
        camera = read_render_settings(stage, source, str(settings.GetPath())).camera
    loader = _Loader(stage, _time_code(stage, time, source), source)
    loader.frame_cache = frame_cache
    several = all_render_settings(stage) if settings is None else []
    for prim in several if len(several) > 1 else ():
        loader.warnings.add(warning("render-settings-choice"), str(prim.GetPath()))
    return loader.load(camera)


def _forget_stage(error: SceneError) -> SceneError:
    """``error`` with the locals of the finished frames of its tracebacks cleared, so that it keeps no stage
    (and no layer) alive: USD reuses a loaded layer, so a stage held by an error would hide the fixed file from
    the next ``load_scene`` of the same path."""
    exc: BaseException | None = error
    while exc is not None:
        if exc.__traceback__ is not None:
            traceback.clear_frames(exc.__traceback__)
        exc = exc.__cause__ or exc.__context__
    return error


def _open(path: Path, source: str) -> Usd.Stage:
    """Open a stage with every payload loaded; USD's own diagnostics about what we refuse are silenced."""
    if not path.is_file():
        raise SceneError("USD file not found", file=source)
    with Tf.DiagnosticTrap() as trap:
        try:
            stage = Usd.Stage.Open(str(path), Usd.Stage.LoadAll)
        except Exception as exc:  # pxr raises Tf.ErrorException with the parser's message
            trap.Clear()
            raise SceneError(f"cannot open USD stage: {tf_message(exc)}", file=source) from exc
        if stage is None:
            trap.Clear()
            raise SceneError("cannot open USD stage", file=source)
        error = _composition_error(stage, source)
        if error is not None:
            trap.Clear()  # USD's multi-line warnings say the same
            raise error
        # The MaterialX arcs become one warning of ours (``mtlx-references``): drop USD's copies of them.
        trap.EraseMatching(lambda d: _is_mtlx_arc(" ".join(str(d.commentary).split())))
    return stage


_MTLX_ASSET = re.compile(r"@([^@]*\.mtlx)(?::SDF_FORMAT_ARGS[^@]*)?@", re.IGNORECASE)


def _is_mtlx_arc(text: str) -> bool:
    """A composition error about a MaterialX document: usd-core has no .mtlx file-format plugin, so such arcs
    never compose; they are reported as a warning (``mtlx-references``) and the rest of the stage renders."""
    match = _MTLX_ASSET.search(text)
    return match is not None and "Cannot determine file format" in text


def _composition_error(stage: Usd.Stage, source: str) -> SceneError | None:
    """One ``SceneError`` for the stage's refused composition errors (the first, and how many more), or None."""
    found = [e for e in stage.GetCompositionErrors() if e.errorType in _REFUSED_COMPOSITION]
    texts = [t for t in dict.fromkeys(" ".join(str(e).split()) for e in found) if not _is_mtlx_arc(t)]
    if not texts:
        return None
    more = f" (and {len(texts) - 1} more)" if len(texts) > 1 else ""
    return SceneError(f"cannot compose the stage: {texts[0]}{more}", file=source)


def _time_code(stage: Usd.Stage, time, source: str) -> Usd.TimeCode:
    """The time code to read at: ``time`` (a finite number or a ``Usd.TimeCode``), else the start time code."""
    if isinstance(time, Usd.TimeCode):
        if time.IsDefault():
            return time
        value, what = time.GetValue(), "time"
    elif time is None:
        value, what = stage.GetStartTimeCode(), "the stage's startTimeCode"
    elif isinstance(time, bool) or not isinstance(time, int | float | np.integer | np.floating):
        raise SceneError(f"time must be a number or a Usd.TimeCode, got {time!r}", file=source)
    else:
        value, what = float(time), "time"
    if not math.isfinite(value):
        raise SceneError(f"{what} must be finite, got {value}", file=source)
    return Usd.TimeCode(value)


class _Warnings:
    """Warnings collected by kind; each kind becomes one line naming its first few prims."""

    def __init__(self):
        self._paths: dict[str, list[str]] = defaultdict(list)
        self.log: list[tuple[str, str]] = []  # every add in order (a frame cache replays a mesh's)

    def add(self, kind: str, path: str) -> None:
        self.log.append((kind, path))
        paths = self._paths[kind]
        if path not in paths:
            paths.append(path)

    def replay(self, entries) -> None:
        """Add again (kind, path) entries of ``log`` (a frame cache's mesh: its warnings come with it)."""
        for kind, path in entries:
            self.add(kind, path)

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


def _check_finite(values: np.ndarray, attr: Usd.Attribute, time) -> None:
    if not np.all(np.isfinite(values)):
        bad = int(np.argwhere(~np.isfinite(values.reshape(len(values), -1)))[0, 0])
        raise SceneError(
            f"non-finite value at index {bad}",
            file=attribute_file(attr, time),
            prim=str(attr.GetPrim().GetPath()),
            attribute=attr.GetName(),
        )


def _singular(m: np.ndarray) -> bool:
    """True when the 3x3 part of ``m`` cannot be inverted (a zero scale)."""
    a = np.asarray(m, dtype=np.float64)[:3, :3]
    return not abs(np.linalg.det(a)) > _SINGULAR * max(1.0, float(np.abs(a).max()) ** 3)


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


def _faceted_normals(
    points: np.ndarray, triangles: np.ndarray, tri_face: np.ndarray, n_faces: int
) -> tuple[np.ndarray, np.ndarray]:
    """(per-corner unit normals, ok) of a faceted polygonal mesh: each corner takes its polygon's normal, the sum of
    its fan's triangle cross products (Newell's vector area for a planar or non-planar polygon alike); a polygon of
    zero area is not ok (the caller's smooth fallback takes over)."""
    p = points.astype(np.float64)
    p0, p1, p2 = p[triangles[:, 0]], p[triangles[:, 1]], p[triangles[:, 2]]
    cross = np.cross(p1 - p0, p2 - p0)
    face = np.stack([np.bincount(tri_face, cross[:, axis], minlength=n_faces) for axis in range(3)], axis=1)
    normals, ok = _normalize_rows(np.repeat(face[tri_face], 3, axis=0))
    return normals, ok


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
        self.expanding: set[str] = set()  # prototypes being collected (one inside itself is refused)
        self.cameras: list[Usd.Prim] = []
        self.domes: list[Usd.Prim] = []
        self.lights: list[Usd.Prim] = []  # UsdLux lights other than domes (``usd.lights``)
        self.skel = SkelPoser(time)  # UsdSkel skinning (``usd.skel``)
        self.posed_frames: dict[str, np.ndarray] = {}  # skinned mesh path -> its posed frame's world matrix
        self.frame_cache: dict | None = None  # see load_scene

    # ---- driver ---------------------------------------------------------------------------------------------
    def load(self, camera_path: str | None) -> Scene:
        for doc, problem in attach_documents(self.stage):  # MaterialX references, composed by usd/materialx
            self.warnings.add(warning("mtlx-unreadable", problem=problem), doc)
        for kind, obj, m in self._collect(self.stage.GetPseudoRoot(), None):
            self._emit(kind, obj, self._world(m))
        cam_prim = self._camera_prim(camera_path)
        if cam_prim is not None:
            with usd_errors(cam_prim, time=self.time):
                self.scene.camera = self._camera(cam_prim)
        if self.domes:
            with usd_errors(self.domes[0], time=self.time):
                self.scene.environment = self._environment(self.domes[0])
            for extra in self.domes[1:]:
                self.warnings.add(warning("extra-dome"), str(extra.GetPath()))
        for prim in self.lights:
            with usd_errors(prim, time=self.time):
                m = self._world(self._matrix(prim, None))
                self.scene.lights.append(read_light(prim, m, self.scene, self.time))
                for key in unmodelled_features(prim, self.time):
                    self.warnings.add(warning(key), str(prim.GetPath()))
        self.scene.warnings.extend(self.warnings.lines())
        return self.scene

    def _world(self, m: np.ndarray) -> np.ndarray:
        return Z_UP_TO_Y_UP @ m if self.z_up else m

    def _emit(self, kind: str, obj, m: np.ndarray) -> None:
        """Place an item (from ``_collect``) in the scene with the world matrix ``m``.

        Items with a singular transform (a zero scale is a common way to hide things) are skipped: the
        renderer inverts these matrices.
        """
        if _singular(m):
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
        return where(prim, attr, self.time)

    # ---- traversal ------------------------------------------------------------------------------------------
    def _hidden(self, prim: Usd.Prim) -> bool:
        """Invisible, or purpose guide/proxy (both inherit down the tree, so the subtree is pruned)."""
        vis = prim.GetAttribute("visibility")
        if vis and vis.Get(self.time) == UsdGeom.Tokens.invisible:
            return True
        purpose = prim.GetAttribute("purpose")
        return bool(purpose) and purpose.Get(self.time) in (UsdGeom.Tokens.guide, UsdGeom.Tokens.proxy)

    def _collect(self, root: Usd.Prim, relative_to: Usd.Prim | None) -> list:
        """Renderable items under ``root``: (kind, object, matrix) with kind "mesh" (object = (mesh index,
        material, name)), "shape" (a Shape) or "sdf" (an SdfSolid); matrices are world matrices when
        ``relative_to`` is None (the top-level pass, which also records cameras and domes), else relative
        to ``relative_to``'s parent frame (prototypes of a PointInstancer).
        """
        items = []
        it = iter(Usd.PrimRange(root, _TRAVERSAL))
        for prim in it:
            if prim.IsPseudoRoot():
                continue
            try:
                self._visit(prim, it, relative_to, items)
            except Tf.ErrorException as exc:  # pxr's own errors (a bad xformOp, a bad relationship) as one line
                raise SceneError(tf_message(exc), **self._where(prim)) from exc
        return items

    def _visit(self, prim: Usd.Prim, it, relative_to: Usd.Prim | None, items: list) -> None:
        """One prim of ``_collect``'s traversal: append its items, record cameras and domes, prune as needed."""
        top = relative_to is None
        if self._hidden(prim):
            it.PruneChildren()
            return
        if is_sdf_prim(prim):
            m = self._matrix(prim, relative_to)
            material = self.materials.index_for(prim)
            solid = read_sdf_solid(prim, m, material, time=self.time)
            items.append(("sdf", solid, np.asarray(solid.world_from_object, dtype=np.float64)))
            it.PruneChildren()
            return
        if prim.IsA(UsdShade.Material) or prim.IsA(UsdShade.Shader):
            it.PruneChildren()  # shading networks are read through bindings
            return
        if prim.IsA(UsdGeom.Camera):
            if top:
                self.cameras.append(prim)
            return
        if prim.IsA(UsdLux.DomeLight) or prim.IsA(UsdLux.DomeLight_1):
            if top:
                self.domes.append(prim)
            else:
                self.warnings.add(warning("dome-in-prototype"), str(prim.GetPath()))
            return
        if light_kind(prim) is not None:
            if top:
                self.lights.append(prim)
            else:
                self.warnings.add(warning("light-in-prototype"), str(prim.GetPath()))
            return
        if prim.HasAPI(UsdLux.LightAPI):
            light = prim.GetTypeName() or "LightAPI"
            self.warnings.add(warning("unsupported-light", type=light), str(prim.GetPath()))
            if not prim.IsA(UsdGeom.Gprim):
                return  # a mesh light's geometry is still rendered, without emission
        if prim.IsA(UsdGeom.PointInstancer):
            items.extend(self._point_instancer(prim, relative_to))
            it.PruneChildren()
            return
        if prim.IsA(UsdGeom.Mesh):
            item = self._mesh_item(prim, relative_to)
            if item is not None:
                items.append(item)
            return
        shape = self._shape(prim)
        if shape is not None:
            if shape is not False:
                items.append(("shape", shape, self._matrix(prim, relative_to)))
            return
        if prim.IsA(UsdGeom.Gprim):
            self.warnings.add(warning("unsupported-gprim", type=prim.GetTypeName()), str(prim.GetPath()))
            return
        if prim.GetTypeName() and not prim.IsA(Usd.Typed):
            self.warnings.add(warning("unknown-type", type=prim.GetTypeName()), str(prim.GetPath()))
        elif prim.IsA(UsdSkel.Root):
            if top:
                self.skel.add_root(prim)
            else:
                self.warnings.add(warning("skel"), str(prim.GetPath()))

    # ---- meshes ---------------------------------------------------------------------------------------------
    def _mesh_item(self, prim: Usd.Prim, relative_to):
        material_prim = self.materials.bound_material(prim)
        material = self.materials.index_for(prim, material_prim)
        key = str(prim.GetPrimInPrototype().GetPath()) if prim.IsInstanceProxy() else str(prim.GetPath())
        if key not in self.mesh_cache:
            mesh = self._cached_mesh(prim, key, self.materials.uv_primvar(material_prim))
            if mesh is None:
                self.mesh_cache[key] = None
            else:
                self.scene.meshes.append(mesh)
                self.mesh_cache[key] = len(self.scene.meshes) - 1
        index = self.mesh_cache[key]
        if index is None:
            return None
        posed = self.posed_frames.get(key)  # a skinned mesh lies in its skeleton's frame
        m = self._matrix(prim, relative_to) if posed is None else posed
        return ("mesh", (index, material, str(prim.GetPath())), m)

    def _cached_mesh(self, prim: Usd.Prim, key: str, uv_name: str | None) -> TriangleMesh | None:
        """``_read_mesh``, or the mesh an earlier frame read (``frame_cache``) when none of the mesh's own
        attributes can vary in time, it is not skinned and has no per-face materials; its warnings are replayed."""
        cache = self.frame_cache
        if cache is None:
            return self._read_mesh(prim, key, uv_name)
        hit = cache.get((key, uv_name))
        if hit is not None:
            self.warnings.replay(hit[1])
            return hit[0]
        start = len(self.warnings.log)
        mesh = self._read_mesh(prim, key, uv_name)
        static = _static_mesh(prim) and key not in self.posed_frames if mesh is None else not mesh.time_sampled
        if static and (mesh is None or mesh.triangle_materials is None):
            cache[(key, uv_name)] = (mesh, self.warnings.log[start:])
        return mesh

    def _primvar(self, prim: Usd.Prim, name: str, widths: tuple[int, ...]):
        """(flattened values as numpy, interpolation, attribute) of an authored primvar, else None."""
        pv = UsdGeom.PrimvarsAPI(prim).GetPrimvar(name)
        if not pv or not pv.HasAuthoredValue():
            return None
        attr_name = pv.GetAttr().GetName()
        values = array(pv.Get(self.time), self._where(prim, attr_name), width=widths)
        if len(values) == 0:
            return None
        if pv.IsIndexed():
            indices = array(pv.GetIndices(self.time), self._where(prim, attr_name + ":indices"), integers=True)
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
        points = array(points_attr.Get(self.time), self._where(prim, "points"), width=3)
        _check_finite(points, points_attr, self.time)
        counts = self._ints(prim, mesh.GetFaceVertexCountsAttr())
        fvi = self._ints(prim, mesh.GetFaceVertexIndicesAttr())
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
        holes = self._ints(prim, mesh.GetHoleIndicesAttr())
        holes = holes[(holes >= 0) & (holes < n_faces)]
        ntri[holes] = 0
        if ntri.sum() == 0:
            self.warnings.add(warning("empty-mesh"), path)
            return None
        scheme = mesh.GetSubdivisionSchemeAttr().Get(self.time)  # the schema's fallback: catmullClark
        polygonal = scheme in (UsdGeom.Tokens.none, UsdGeom.Tokens.bilinear)
        if not polygonal:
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

        def expand(values: np.ndarray, interp: str, attr: Usd.Attribute) -> tuple[np.ndarray, bool]:
            """(rows, per_vertex) of a primvar of any interpolation: one row per point for vertex, varying and
            constant primvars (``per_vertex``), else one per triangle corner."""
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
                return np.repeat(values[:1], len(points), axis=0), True
            if len(values) < sizes[interp]:
                raise SceneError(
                    f"{interp} primvar has {len(values)} values, expected {sizes[interp]}",
                    **self._where(prim, attr.GetName()),
                )
            if interp in ("vertex", "varying"):
                return values[: len(points)], True
            return values[np.repeat(tri_face, 3) if interp == "uniform" else corner_fv], False

        used = np.zeros(len(points), dtype=bool)  # the points some triangle uses
        used[corner_point] = True

        # Normals: primvars:normals wins over the normals attribute; unusable rows fall back to smooth normals.
        normals = None
        authored = self._primvar(prim, "normals", (3,))
        if authored is None:
            attr = mesh.GetNormalsAttr()
            values = array(attr.Get(self.time), self._where(prim, "normals"), width=3)
            if len(values):
                authored = (values, str(mesh.GetNormalsInterpolation()), attr)
        if self.skel.queries:
            points, authored = self._posed(prim, name, points, authored)
        normals_per_vertex = True
        if authored is not None:
            normals, normals_per_vertex = expand(authored[0].reshape(-1, 3), authored[1], authored[2])
            normals, ok = _normalize_rows(normals)
            if normals_per_vertex:
                ok |= ~used  # a point no triangle uses needs no normal
        elif polygonal:
            # UsdGeomMesh: "If a polygonal mesh specifies neither normals nor primvars:normals, then it should be
            # treated and rendered as faceted" (Storm smooths only catmullClark and loop; bilinear is faceted too).
            normals, ok = _faceted_normals(points, triangles, tri_face, n_faces)
            normals_per_vertex = False
        else:
            ok = ~used
        if not ok.all():
            vertex, vertex_ok = _normalize_rows(smooth_vertex_normals(points, triangles))
            if normals_per_vertex and np.all(vertex_ok[~ok]):
                normals = vertex if normals is None else np.where(ok[:, None], normals, vertex)
            else:
                if normals_per_vertex:  # normals cancel at a point: its corners differ, stored per corner
                    normals = None if normals is None else normals[corner_point]
                    ok = np.zeros(len(corner_fv), dtype=bool) if normals is None else ok[corner_point]
                    normals_per_vertex = False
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
        uvs, uvs_per_vertex = None, False
        names = [uv_name] if uv_name else []
        names += [n for n in ("st", "st0", "UVMap") if n not in names]
        for uv in names:
            found = self._primvar(prim, uv, (2, 3))
            if found is not None:
                uvs, uvs_per_vertex = expand(found[0][:, :2], found[1], found[2])
                if not np.all(np.isfinite(uvs[used] if uvs_per_vertex else uvs)):
                    raise SceneError("non-finite texture coordinate", **self._where(prim, found[2].GetName()))
                break

        triangle_materials = self._subset_materials(prim, n_faces, tri_face)
        normals = normals.astype(np.float32)
        uvs = None if uvs is None else uvs.astype(np.float32)
        return TriangleMesh(
            name=name,
            points=points.astype(np.float32),
            triangles=triangles.astype(np.int32),
            corner_normals=None if normals_per_vertex else normals,
            vertex_normals=normals if normals_per_vertex else None,
            corner_uvs=None if uvs_per_vertex else uvs,
            vertex_uvs=uvs if uvs_per_vertex else None,
            triangle_materials=triangle_materials,
            time_sampled=not _static_mesh(prim) or name in self.posed_frames,
        )

    def _posed(self, prim: Usd.Prim, key: str, points: np.ndarray, authored):
        """(points, authored normals) of a mesh, posed by its skeleton when UsdSkel skins it (``usd.skel``):
        vertex normals are skinned with it, others dropped (smooth normals of the posed points replace them)."""
        vertex = authored is not None and authored[1] in ("vertex", "varying") and len(authored[0]) == len(points)
        posed = self.skel.pose(prim, points, authored[0].reshape(-1, 3) if vertex else None)
        if posed is None:
            return points, authored
        if posed.has_blend_shapes:
            self.warnings.add(warning("skel-blendshapes"), str(prim.GetPath()))
        self.posed_frames[key] = _col(posed.world)
        if posed.points is None:  # rigidly deformed: the authored points in the skinned frame
            return points, authored
        _check_finite(posed.points, UsdGeom.Mesh(prim).GetPointsAttr(), self.time)
        normals = None if posed.normals is None else (posed.normals, "vertex", authored[2])
        return posed.points, normals

    def _ints(self, prim: Usd.Prim, attr: Usd.Attribute) -> np.ndarray:
        """An int array attribute at the time code (empty when unauthored)."""
        return array(attr.Get(self.time), self._where(prim, attr.GetName()), integers=True)

    def _subset_materials(self, prim: Usd.Prim, n_faces: int, tri_face: np.ndarray) -> np.ndarray | None:
        """Per-triangle material indices from face GeomSubsets that carry their own binding (-1 elsewhere)."""
        face_material = None
        mesh_material = self.materials.bound_material(prim)
        for subset in UsdGeom.Subset.GetAllGeomSubsets(UsdGeom.Imageable(prim)):
            sub = subset.GetPrim()
            if subset.GetElementTypeAttr().Get(self.time) != UsdGeom.Tokens.face:
                continue
            material, rel = UsdShade.MaterialBindingAPI(sub).ComputeBoundMaterial(UsdShade.Tokens.full)
            if not material or not rel:
                continue
            if rel.GetPrim() != sub and mesh_material is not None and material.GetPath() == mesh_material.GetPath():
                continue  # the binding it inherits is the mesh's own
            indices = self._ints(sub, subset.GetIndicesAttr())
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
        v = number(value, self._where(prim, attr))
        if not math.isfinite(v) or v < 0.0:
            raise SceneError(f"must be a finite non-negative number, got {v}", **self._where(prim, attr))
        return v

    def _shape(self, prim: Usd.Prim):
        """A Shape for an implicit gprim; False for a zero-size one (skipped); None if not an implicit gprim."""
        kind = next((k for schema, k in _SHAPE_TYPES if prim.IsA(schema)), None)
        params = {}
        if kind is None:
            if prim.IsA(UsdGeom.Cylinder_1) or prim.IsA(UsdGeom.Capsule_1):
                top = self._positive(prim, "radiusTop", prim.GetAttribute("radiusTop").Get(self.time))
                bottom = self._positive(prim, "radiusBottom", prim.GetAttribute("radiusBottom").Get(self.time))
                if top != bottom:
                    self.warnings.add(warning("unequal-radii", type=prim.GetTypeName()), str(prim.GetPath()))
                    return False
                kind = "cylinder" if prim.IsA(UsdGeom.Cylinder_1) else "capsule"
                params["radius"] = top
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
            axis = get("axis")
            params["axis"] = "Z" if axis is None else token(axis, _AXES, self._where(prim, "axis"))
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
        proto_indices = self._ints(prim, pi.GetProtoIndicesAttr())
        n = len(proto_indices)
        if n == 0:
            return []
        if len(proto_indices) and (proto_indices.min() < 0 or proto_indices.max() >= len(targets)):
            raise SceneError(f"prototype index out of range [0, {len(targets)})", **self._where(prim, "protoIndices"))
        for name, width in (("positions", 3), ("orientations", 4), ("orientationsf", 4), ("scales", 3)):
            attr = prim.GetAttribute(name)
            values = attr.Get(self.time) if attr else None
            if values is None and name == "positions":
                raise SceneError(f"has no value for {n} instances", **self._where(prim, name))
            if values is None:
                continue
            arr = array(values, self._where(prim, name), width=width)
            if name == "positions" and len(arr) != n or name != "positions" and len(arr) not in (0, n):
                raise SceneError(f"has {len(arr)} values for {n} instances", **self._where(prim, name))
            if arr.size and not np.all(np.isfinite(arr)):
                raise SceneError("non-finite value", **self._where(prim, name))
        xforms = pi.ComputeInstanceTransformsAtTime(
            self.time, self.time, UsdGeom.PointInstancer.IncludeProtoXform, UsdGeom.PointInstancer.IgnoreMask
        )
        if len(xforms) != n:
            raise SceneError("cannot compute the instance transforms", **self._where(prim, "positions"))
        inst = np.transpose(np.asarray(xforms, dtype=np.float64).reshape(n, 4, 4), (0, 2, 1))
        self._ints(prim, pi.GetInvisibleIdsAttr())  # a value of the wrong type: SceneError
        mask = np.asarray(pi.ComputeMaskAtTime(self.time) or [True] * n, dtype=bool)
        inst = self._matrix(prim, relative_to) @ inst  # instancer frame -> output frame
        items = []
        for j, target in enumerate(targets):
            proto = self.stage.GetPrimAtPath(target)
            if not proto:
                self.warnings.add(warning("missing-prototype"), f"{path} -> {target}")
                continue
            key = str(target)
            if key in self.expanding:
                raise SceneError(
                    f"prototype {key} contains this PointInstancer (recursive instancing)",
                    **self._where(prim, "prototypes"),
                )
            if key not in self.proto_cache:
                self.expanding.add(key)
                try:
                    self.proto_cache[key] = self._collect(proto, proto)
                finally:
                    self.expanding.discard(key)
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
            at = self._where(prim, attr.GetName())
            v = float(getattr(Camera, field)) if v is None else number(v, at)  # blocked -> the USD fallback
            if not math.isfinite(v) or (not field.endswith("offset") and v <= 0.0):
                raise SceneError(f"must be a finite positive number, got {v}", **at)
            values[field] = v
        values["clipping_range"] = self._clipping_range(prim, cam.GetClippingRangeAttr())
        if cam.GetProjectionAttr().Get(self.time) == UsdGeom.Tokens.orthographic:
            self.warnings.add(warning("orthographic"), str(prim.GetPath()))
        f_stop = cam.GetFStopAttr().Get(self.time)
        if f_stop is not None and finite(f_stop, self._where(prim, "fStop")) > 0.0:
            self.warnings.add(warning("depth-of-field"), str(prim.GetPath()))
        world = self._world(self._matrix(prim, None))
        if _singular(world):
            owner, op = self._singular_op(prim)
            raise SceneError("the camera's world transform is singular (a zero scale?)", **self._where(owner, op))
        return Camera(world_from_camera=world, name=str(prim.GetPath()), **values)

    def _clipping_range(self, prim: Usd.Prim, attr: Usd.Attribute) -> tuple[float, float]:
        """``clippingRange`` as (near, far) with 0 <= near < far (far may be infinite); blocked: the fallback."""
        value = attr.Get(self.time)
        if value is None:
            return _USD_CLIPPING_RANGE
        at = self._where(prim, attr.GetName())
        clip = vector(value, at)
        if len(clip) != 2 or not 0.0 <= clip[0] < clip[1]:
            raise SceneError(f"must be (near, far) with 0 <= near < far, got {_shown_range(clip)}", **at)
        return clip

    def _singular_op(self, prim: Usd.Prim) -> tuple[Usd.Prim, str]:
        """The prim (``prim`` or an ancestor) and xformOp that make a world transform singular."""
        for p in (prim, *_ancestors(prim)):
            for op in UsdGeom.Xformable(p).GetOrderedXformOps() if p.IsA(UsdGeom.Xformable) else ():
                if _singular(np.array(op.GetOpTransform(self.time))):
                    return p, op.GetName()
        return prim, "xformOpOrder"

    def _environment(self, prim: Usd.Prim) -> Environment | None:
        """The first dome light as an Environment; None (default sky, with a warning) if its texture is missing."""
        light = UsdLux.LightAPI(prim)
        path = str(prim.GetPath())
        intensity = light.GetIntensityAttr().Get(self.time)
        exposure = light.GetExposureAttr().Get(self.time)
        color = light.GetColorAttr().Get(self.time)
        # blocked -> the UsdLux fallbacks
        intensity = 1.0 if intensity is None else finite(intensity, self._where(prim, "inputs:intensity"))
        exposure = 0.0 if exposure is None else finite(exposure, self._where(prim, "inputs:exposure"))
        color = (1.0, 1.0, 1.0) if color is None else vector(color, self._where(prim, "inputs:color"))
        if len(color) != 3 or not all(math.isfinite(c) for c in color):
            raise SceneError(f"must be 3 finite numbers, got {color}", **self._where(prim, "inputs:color"))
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
            try:
                image = light_image(resolved)  # a plain file, or inside a .usdz through the resolver
            except SceneError as exc:
                at = self._where(prim, "inputs:texture:file")
                raise SceneError(f"{resolved}: {image_problem(exc)}", **at) from exc
            name = resolved
        else:  # no texture: a uniform dome of radiance `scale`
            image = np.ones((8, 16, 3), dtype=np.float32)
            name = path
        world = self._matrix(prim, None)
        if prim.IsA(UsdLux.DomeLight_1):
            pole = prim.GetAttribute("poleAxis").Get(self.time)
            if pole == "Z" or (pole == "scene" and self.z_up):
                world = world @ _POLE_Y_TO_Z
        return Environment(image=image, scale=scale, world_from_dome=self._world(world), name=name)


def _static_mesh(prim: Usd.Prim) -> bool:
    """No attribute of the mesh prim but its transform and visibility can vary in time."""
    return not any(
        a.ValueMightBeTimeVarying()
        for a in prim.GetAttributes()
        if not a.GetName().startswith("xformOp") and a.GetName() != "visibility"
    )


def _ancestors(prim: Usd.Prim):
    """The prim's parents up to (not including) the pseudo-root."""
    parent = prim.GetParent()
    while parent and not parent.IsPseudoRoot():
        yield parent
        parent = parent.GetParent()


def _shown_range(values: tuple[float, ...]) -> str:
    """``(1, 0.5)``: numbers as a message shows them."""
    return "(" + ", ".join(f"{v:g}" for v in values) + ")"
