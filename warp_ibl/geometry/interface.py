"""The geometry interface: what every geometry kind gives the renderer.

A geometry kind (implicit shapes in ``shapes``, triangle meshes in ``meshes``, SDF solids in ``sdf``) has one
upload function, ``upload_<kind>_geometry(scene, device) -> GeometryUpload | None``, which uploads the kind's
part of the scene once and returns:

- ``data``: its device data (a ``wp.struct``);
- ``intersect(data, ro, rd, t_max, cone) -> Hit`` and ``occluded(data, ro, rd, t_max, cone) -> bool``: the
  kernel queries, ``wp.func``s specialized to what the scene holds (``cone`` is the pixel footprint per unit
  distance, which only sphere tracing uses);
- ``bounds``: the world box (lo, hi) of what it uploaded, for the default camera;
- ``key``: a hashable value naming the query code (kernels are cached by it, never by ``id()``);
- ``warnings``: one line per item left out or drawn approximately, naming it.

A kind with nothing to draw returns None, or ``left_out(kind, warnings)`` (``data`` None) when it has warnings
to report, such as items it left out.

Float32 limits: every kind leaves out, with a warning, an item whose world bounds are not finite or reach past
``MAX_EXTENT`` (``beyond_float32``). Beyond it float32 ray tests overflow and hits are lost without a sign:
Warp's triangle test multiplies three coordinate differences (3.4e38 ~ (7e12)^3; a quad of size 1e13 placed
1e13 from the origin vanishes), quadrics square them. Scenes scaled up to 1e12 render as at scale 1.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from ..scene.description import Scene


@dataclass
class GeometryUpload:
    """One kind's geometry on the device (see the module docstring)."""

    kind: str  # its slot in renderer-side ``GeometryData`` ("shapes", "meshes", "sdf")
    data: object  # the kind's wp.struct instance
    intersect: object  # wp.func (data, ro, rd, t_max, cone) -> Hit, nearest hit with t < t_max
    occluded: object  # wp.func (data, ro, rd, t_max, cone) -> bool, any hit with t < t_max
    bounds: tuple[np.ndarray, np.ndarray]
    key: tuple
    keep_alive: list = field(default_factory=list)  # Warp objects (meshes, BVHs) the data's ids point to
    warnings: list[str] = field(default_factory=list)  # what was left out or may render wrongly, one line each

    @property
    def drawn(self) -> bool:
        """False for ``left_out``'s uploads, which carry only warnings."""
        return self.data is not None


#: Largest world coordinate (bounds included) a geometry item may reach; see the module docstring.
MAX_EXTENT = 1.0e12


def left_out(kind: str, warnings: list[str]) -> GeometryUpload | None:
    """The upload of a kind that draws nothing: None, or one carrying the warnings that say what was left out."""
    if not warnings:
        return None
    return GeometryUpload(kind, None, None, None, empty_bounds(), (), warnings=list(warnings))


def box_reach(lo, hi) -> float:
    """The largest magnitude in a world box (lo, hi); inf when it is not finite."""
    corners = np.concatenate([np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)])
    return float(np.max(np.abs(corners))) if np.all(np.isfinite(corners)) else np.inf


def reach_problem(reach: float) -> str | None:
    """Why geometry whose coordinates reach ``reach`` cannot be traced in float32, or None when it can."""
    if not np.isfinite(reach):
        return "its bounds are not finite"
    if reach > MAX_EXTENT:
        return f"its bounds reach {reach:.3g}, beyond the float32 limit of {MAX_EXTENT:g}"
    return None


def beyond_float32(lo, hi) -> str | None:
    """Why a world box (lo, hi) cannot be traced in float32, or None when it can (see ``MAX_EXTENT``)."""
    return reach_problem(box_reach(lo, hi))


class GeometryKind(Protocol):
    """A geometry kind's upload function: its part of ``scene`` on ``device`` (called on the main thread,
    where Warp builds meshes), or None when the scene has nothing of this kind to draw."""

    def __call__(self, scene: Scene, device) -> GeometryUpload | None: ...


def empty_bounds() -> tuple[np.ndarray, np.ndarray]:
    return np.full(3, np.inf), np.full(3, -np.inf)


def union_bounds(boxes) -> tuple[np.ndarray, np.ndarray]:
    """The box holding every (lo, hi) in ``boxes``; empty boxes (lo = +inf) add nothing."""
    lo, hi = empty_bounds()
    for b_lo, b_hi in boxes:
        lo = np.minimum(lo, np.asarray(b_lo, dtype=np.float64))
        hi = np.maximum(hi, np.asarray(b_hi, dtype=np.float64))
    return lo, hi
