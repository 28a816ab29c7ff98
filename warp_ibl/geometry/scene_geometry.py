"""A scene's geometry on the device in one pass over the geometry kinds, and the scene's ray queries.

``upload_geometry(scene, device)`` calls each kind's upload function (``geometry.interface``) once and
returns a ``SceneGeometry``: the ``GeometryData`` struct the kernels take (a kind the scene lacks keeps an
empty placeholder that no code reads), the uploads of the kinds that draw something, their union's bounds, and
every kind's warnings (also of kinds that left all their items out).
``make_scene_queries`` chains the present kinds' queries into the scene's ``intersect`` / ``occluded``;
absent kinds compile no code. Adding a kind: its module's upload function, a slot in ``GeometryData``, a row
in ``_KINDS``.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np
import warp as wp

from ..scene.description import Scene
from .hit import Hit, miss
from .interface import GeometryUpload, union_bounds
from .meshes import MeshesData, upload_mesh_geometry
from .sdf.codegen import SdfData
from .sdf.tracer import upload_sdf_geometry
from .shapes import ShapesData, upload_shape_geometry


@wp.struct
class GeometryData:
    """The device data of every geometry kind, one slot each."""

    shapes: ShapesData
    meshes: MeshesData
    sdf: SdfData


@wp.func
def _shapes_slot(g: GeometryData) -> ShapesData:
    return g.shapes


@wp.func
def _meshes_slot(g: GeometryData) -> MeshesData:
    return g.meshes


@wp.func
def _sdf_slot(g: GeometryData) -> SdfData:
    return g.sdf


# (slot name, upload function, placeholder data type, slot accessor), in query order: the cheap analytic
# shapes first, so their nearest hit bounds the mesh and SDF queries.
_KINDS = (
    ("shapes", upload_shape_geometry, ShapesData, _shapes_slot),
    ("meshes", upload_mesh_geometry, MeshesData, _meshes_slot),
    ("sdf", upload_sdf_geometry, SdfData, _sdf_slot),
)


@dataclass
class SceneGeometry:
    """All of a scene's geometry on one device."""

    data: GeometryData
    uploads: tuple[GeometryUpload, ...]  # the kinds that draw something
    bounds: tuple[np.ndarray, np.ndarray]  # world (lo, hi); lo = +inf when nothing is drawn
    warnings: list[str] = field(default_factory=list)  # every kind's, drawn or not
    by_kind: dict = field(default_factory=dict)  # slot name -> that kind's upload (None, left out or drawn)

    @property
    def key(self) -> tuple:
        """What the scene's query code depends on (the kernel cache key's geometry part)."""
        return tuple((u.kind, u.key) for u in self.uploads)

    def upload_of(self, kind: str) -> GeometryUpload | None:
        return next((u for u in self.uploads if u.kind == kind), None)


def upload_geometry(scene: Scene, device, previous: SceneGeometry | None = None, kinds=None) -> SceneGeometry:
    """Every geometry kind of ``scene`` uploaded once (main thread).

    ``previous`` and ``kinds`` (an animation frame's update): only the kinds named in ``kinds`` are uploaded
    again, the meshes refitting ``previous``'s BVHs where their topology is unchanged; the others are kept."""
    data = GeometryData()
    uploads, warnings, by_kind = [], [], {}
    for name, upload, placeholder, _ in _KINDS:
        if previous is not None and name not in kinds:
            up = previous.by_kind.get(name)
        elif previous is not None and name == "meshes":
            up = upload(scene, device, previous.by_kind.get(name))
        else:
            up = upload(scene, device)
        by_kind[name] = up
        drawn = up is not None and up.drawn
        setattr(data, name, up.data if drawn else placeholder())
        if drawn:
            uploads.append(up)
        if up is not None:
            warnings.extend(up.warnings)
    return SceneGeometry(data, tuple(uploads), union_bounds(u.bounds for u in uploads), warnings, by_kind)


def _slot_queries(slot, intersect, occluded):
    """A kind's queries lifted from its own data to ``GeometryData``."""

    @wp.func
    def slot_intersect(g: GeometryData, ro: wp.vec3, rd: wp.vec3, t_max: float, cone: float) -> Hit:
        return intersect(slot(g), ro, rd, t_max, cone)

    @wp.func
    def slot_occluded(g: GeometryData, ro: wp.vec3, rd: wp.vec3, t_max: float, cone: float) -> bool:
        return occluded(slot(g), ro, rd, t_max, cone)

    return slot_intersect, slot_occluded


def _chain(first, rest):
    """Nearest of ``first`` and ``rest`` (rest searched only up to first's hit); any of either."""
    first_intersect, first_occluded = first
    rest_intersect, rest_occluded = rest

    @wp.func
    def intersect(g: GeometryData, ro: wp.vec3, rd: wp.vec3, t_max: float, cone: float) -> Hit:
        h = first_intersect(g, ro, rd, t_max, cone)
        later = rest_intersect(g, ro, rd, wp.min(t_max, h.t), cone)
        if later.t < h.t:
            return later
        return h

    @wp.func
    def occluded(g: GeometryData, ro: wp.vec3, rd: wp.vec3, t_max: float, cone: float) -> bool:
        if first_occluded(g, ro, rd, t_max, cone):
            return True
        return rest_occluded(g, ro, rd, t_max, cone)

    return intersect, occluded


@wp.func
def _nothing_intersect(g: GeometryData, ro: wp.vec3, rd: wp.vec3, t_max: float, cone: float) -> Hit:
    return miss()


@wp.func
def _nothing_occluded(g: GeometryData, ro: wp.vec3, rd: wp.vec3, t_max: float, cone: float) -> bool:
    return False


@functools.cache
def _queries(kinds: tuple) -> tuple:
    """Chained queries for ((slot accessor, intersect, occluded), ...), in order."""
    lifted = [_slot_queries(*k) for k in kinds]
    if not lifted:
        return _nothing_intersect, _nothing_occluded
    queries = lifted[-1]
    for first in reversed(lifted[:-1]):
        queries = _chain(first, queries)
    return queries


def make_scene_queries(geometry: SceneGeometry) -> tuple:
    """The scene's ``(intersect, occluded)`` over ``GeometryData``: the present kinds, nearest hit wins.

    Cached by the kinds' query funcs, which their modules cache by the upload's key."""
    slots = {name: slot for name, _, _, slot in _KINDS}
    return _queries(tuple((slots[u.kind], u.intersect, u.occluded) for u in geometry.uploads))
