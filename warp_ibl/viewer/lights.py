"""UsdLux lights as pyvista actors, drawn where the renderer puts them.

Every number comes from ``lights.records.pack_light`` (the renderer's world-space record): a rect light is
its quad and a disk its ellipse (the transform's shear included), wound so the emitting side is the front
face and drawn dark from behind (they emit from one side only); a sphere light is its sphere, a point light
(treatAsPoint) a small marker; a cylinder light its open side; a distant light an arrow along the light's
travel, from outside the scene towards it, as the environment's sun marker is drawn. They are unshaded in
``LIGHT_COLOR`` so they read as emitters. A light the renderer ignores (it emits nothing) is not drawn.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..lights.records import (
    KIND_CYLINDER,
    KIND_DELTA_DISTANT,
    KIND_DISK,
    KIND_DISTANT,
    KIND_POINT,
    KIND_RECT,
    KIND_SPHERE,
    PackedLight,
    pack_light,
)
from ..scene.description import Scene
from ..scene.errors import SceneError

LIGHT_COLOR = (1.0, 0.9, 0.3)  # the emitting surface of every light
LIGHT_BACK_COLOR = (0.3, 0.27, 0.1)  # the side of a rect or disk light (and a cylinder's inside) that emits nothing
ROUND_SEGMENTS = 96  # around disks, spheres and cylinders
POINT_MARKER_RATIO = 0.015  # a point light's marker radius, as a fraction of the scene box's diagonal
ARROW_FROM, ARROW_TO = 1.6, 1.05  # a distant light's arrow, in units of the focus box's radius from its centre

KIND_NAMES = {
    KIND_SPHERE: "sphere",
    KIND_POINT: "point",
    KIND_RECT: "rect",
    KIND_DISK: "disk",
    KIND_CYLINDER: "cylinder",
    KIND_DISTANT: "distant",
    KIND_DELTA_DISTANT: "distant",
}


@dataclass
class DrawnLight:
    """One light as the preview drew it (``PreviewInfo.lights``), world space.

    ``kind``: what was drawn (distant, sphere, point, rect, disk, cylinder); ``center``: the light's centre,
    for a distant light its arrow's tail; ``direction``: where a rect or disk emits, where a distant light's
    light travels (None otherwise)."""

    name: str
    kind: str
    center: np.ndarray
    direction: np.ndarray | None = None
    actors: list = field(default_factory=list)


def packed_lights(scene: Scene) -> tuple[list[tuple[int, PackedLight]], list[str]]:
    """(index in ``scene.lights``, packed record) of each light the renderer would use, and why others are
    not drawn: one that emits nothing is left out as the renderer leaves it out; one it would refuse
    (``SceneError``) is left out too, with the error, so the preview still shows the rest of the scene."""
    out, notes = [], []
    for i, light in enumerate(scene.lights):
        label = light.name or f"{light.kind} light {i}"
        try:
            packed = pack_light(light, len(scene.textures))
        except SceneError as e:
            notes.append(f"light {label} not drawn: {e}")
            continue
        if packed is None:
            notes.append(f"light {label} not drawn: it emits nothing")
            continue
        out.append((i, packed))
    return out, notes


def light_boxes(scene: Scene) -> list[tuple[np.ndarray, np.ndarray]]:
    """World boxes of the lights that stand in the scene (all but distant ones): what framing includes."""
    boxes = []
    for _, packed in packed_lights(scene)[0]:
        if packed.at_infinity:
            continue
        if packed.bounds is not None:
            boxes.append(tuple(np.asarray(b, dtype=np.float64) for b in packed.bounds))
        else:  # a point light
            c = np.asarray(packed.record.center, dtype=np.float64)
            boxes.append((c, c))
    return boxes


def _vec(v) -> np.ndarray:
    return np.asarray(v, dtype=np.float64).reshape(3)


def _front_facing(points: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """The polygon's points in the order whose right-handed normal is ``normal`` (VTK's front face)."""
    c = points.mean(axis=0)
    winding = np.cross(points[1] - c, points[2] - c)
    return points if winding @ normal >= 0.0 else points[::-1]


def planar_polydata(packed: PackedLight):
    """A rect light's quad or a disk light's ellipse (world space), its front face the emitting side."""
    import pyvista as pv

    rec = packed.record
    c, u, v = _vec(rec.center), _vec(rec.axis_u), _vec(rec.axis_v)
    if packed.kind == KIND_RECT:
        ab = np.array([(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)])
    else:
        t = np.linspace(0.0, 2.0 * np.pi, ROUND_SEGMENTS, endpoint=False)
        ab = np.column_stack([np.cos(t), np.sin(t)])
    pts = _front_facing(c + ab[:, :1] * u + ab[:, 1:] * v, _vec(rec.normal))
    return pv.PolyData(pts, faces=np.r_[len(pts), np.arange(len(pts))]).triangulate()


def light_polydata(packed: PackedLight, marker_radius: float):
    """The surface drawn for an area or point light (world space); ``marker_radius`` sizes a point light."""
    import pyvista as pv

    rec = packed.record
    c = _vec(rec.center)
    if packed.kind in (KIND_RECT, KIND_DISK):
        return planar_polydata(packed)
    if packed.kind == KIND_SPHERE:
        res = ROUND_SEGMENTS
        return pv.Sphere(radius=float(rec.radius), center=c, theta_resolution=res, phi_resolution=res // 2)
    if packed.kind == KIND_CYLINDER:  # the side alone: its ends emit nothing and are open
        size = {"radius": float(rec.radius), "height": 2.0 * float(np.linalg.norm(_vec(rec.axis_u)))}
        tube = pv.Cylinder(center=c, direction=_vec(rec.normal), resolution=ROUND_SEGMENTS, capping=False, **size)
        return tube.triangulate()
    return pv.Sphere(radius=marker_radius, center=c)  # a point light


def add_lights(plotter, scene: Scene, focus, box) -> tuple[list[DrawnLight], list[str]]:
    """Draw ``scene.lights``; ``focus`` (lo, hi) places distant lights' arrows, ``box``'s size point markers.

    Returns what was drawn and the notes on lights that were not."""
    import pyvista as pv

    lo, hi = (np.asarray(b, dtype=np.float64) for b in focus)
    center = 0.5 * (lo + hi)
    radius = max(0.5 * float(np.linalg.norm(hi - lo)), 1e-3)
    marker = POINT_MARKER_RATIO * max(float(np.linalg.norm(np.asarray(box[1]) - np.asarray(box[0]))), 1e-3)
    packed, notes = packed_lights(scene)
    drawn = []
    for index, p in packed:
        light = scene.lights[index]
        name = light.name or f"{light.kind} light {index}"
        kind = KIND_NAMES[p.kind]
        if p.at_infinity:
            toward = _vec(p.record.normal)  # where the light comes from
            tail = center + toward * radius * ARROW_FROM
            arrow = pv.Arrow(start=tail, direction=-toward, scale=radius * (ARROW_FROM - ARROW_TO))
            actor = plotter.add_mesh(arrow, color=LIGHT_COLOR, lighting=False)
            drawn.append(DrawnLight(name, kind, tail, -toward, [actor]))
            continue
        back = {"color": LIGHT_BACK_COLOR, "lighting": False}
        actor = plotter.add_mesh(light_polydata(p, marker), color=LIGHT_COLOR, lighting=False, backface_params=back)
        direction = _vec(p.record.normal) if p.kind in (KIND_RECT, KIND_DISK) else None
        drawn.append(DrawnLight(name, kind, _vec(p.record.center), direction, [actor]))
    return drawn, notes
