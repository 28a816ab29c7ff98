"""World bounds of what the viewer draws, computed once per preview (``scene_bounds``).

One box per drawn item: mesh instances from their transformed points (tight; ``geometry.meshes`` has its
bounds only while building Warp BVHs), implicit gprims from ``geometry.shapes.shapes_bounds`` and SDF
solids from ``geometry.sdf.solid_bounds``, the boxes the renderer itself uses, and the lights that stand in the
scene (``lights.light_boxes``; distant lights are at infinity and left out). An unbounded solid (a
half-space floor reports +-1e6) is clipped to a region around the bounded items, so framing and
isosurface grids stay finite and fine.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..geometry.sdf import solid_bounds
from ..geometry.shapes import shapes_bounds
from ..scene.description import Scene
from .lights import light_boxes

Box = tuple[np.ndarray, np.ndarray]

FOCUS_RATIO = 0.3  # see SceneBounds.focus
UNBOUNDED = 1.0e5  # a box wider than this (an SDF half-space) is clipped to SceneBounds.region


@dataclass(frozen=True)
class SceneBounds:
    """What ``scene_bounds`` found, all world-space (lo, hi) boxes.

    ``box``: everything drawn, unbounded solids clipped to ``region`` (a unit box at the origin for an
    empty scene). ``region``: the bounded items' box padded by its largest extent on every side (a floor
    reaches well past the objects standing on it); unbounded solids are drawn inside it. ``focus``: what
    an overview frames, the items without ground-like ones (a floor or backdrop more than
    ``1 / FOCUS_RATIO`` times as large as the largest of the others would dwarf them), with the lights that
    are not that much larger than what is left. ``framed``: the unclipped boxes of the meshes and SDF solids,
    what the renderer's ``default_camera`` frames (no lights)."""

    box: Box
    region: Box
    focus: Box
    framed: list = field(default_factory=list)


def merge_boxes(boxes) -> Box | None:
    """The box around ``boxes`` (lo, hi), skipping empty or non-finite ones; None when none is left."""
    boxes = [(np.asarray(a, float), np.asarray(b, float)) for a, b in boxes]
    boxes = [(a, b) for a, b in boxes if np.all(np.isfinite(a)) and np.all(np.isfinite(b)) and np.all(b >= a)]
    if not boxes:
        return None
    return np.min([a for a, _ in boxes], axis=0), np.max([b for _, b in boxes], axis=0)


def _instance_boxes(scene: Scene) -> list[Box]:
    boxes = []
    for inst in scene.instances:
        if not 0 <= inst.mesh < len(scene.meshes):
            continue
        pts = np.asarray(scene.meshes[inst.mesh].points, dtype=np.float64).reshape(-1, 3)
        m = np.asarray(inst.world_from_object, dtype=np.float64)
        w = pts @ m[:3, :3].T + m[:3, 3]
        w = w[np.all(np.isfinite(w), axis=1)]
        if len(w):
            boxes.append((w.min(axis=0), w.max(axis=0)))
    return boxes


def _bounded(box: Box) -> bool:
    return float(np.max(box[1] - box[0])) < UNBOUNDED


def _extent(box: Box) -> float:
    return float(np.max(box[1] - box[0]))


def _focus(items: list[Box], lights: list[Box]) -> Box | None:
    """``SceneBounds.focus``: the items less ground-like ones, with the lights that do not dwarf what is left
    (a light's size takes no part in the ground test: a point light would make every item look large)."""
    if not items:
        return merge_boxes(lights)
    size = np.array([_extent(b) for b in items])
    small = [b for b, e in zip(items, size, strict=True) if e < FOCUS_RATIO * size.max()]
    focus = merge_boxes(small or items)
    reach = _extent(focus) / FOCUS_RATIO
    return merge_boxes([focus, *(b for b in lights if _extent(b) <= reach)])


def scene_bounds(scene: Scene) -> SceneBounds:
    """The boxes of ``SceneBounds`` for ``scene``."""
    meshes = _instance_boxes(scene)
    solids = [solid_bounds(s) for s in scene.sdf_solids]
    shapes = [shapes_bounds([s]) for s in scene.shapes]
    items = [b for b in (*meshes, *shapes, *solids) if merge_boxes([b])]
    lights = [b for b in light_boxes(scene) if merge_boxes([b]) and _bounded(b)]
    bounded = merge_boxes([*(b for b in items if _bounded(b)), *lights])
    lo, hi = bounded if bounded is not None else (np.full(3, -1.0), np.full(3, 1.0))
    pad = max(float(np.max(hi - lo)), 1.0)
    region = lo - pad, hi + pad
    clipped = [b if _bounded(b) else (np.maximum(b[0], region[0]), np.minimum(b[1], region[1])) for b in items]
    clipped = [b for b in clipped if merge_boxes([b])]
    box = merge_boxes(clipped + lights) or (np.full(3, -1.0), np.full(3, 1.0))
    focus = _focus(clipped, lights) or box
    return SceneBounds(box=box, region=region, focus=focus, framed=meshes + solids)
