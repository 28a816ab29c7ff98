"""Animation: frame ranges, numbered outputs, and rendering frames with the scene updated between them.

A frame is the stage read at one USD time code (``scene_at(time)``, a ``Scene``). The first frame prepares the
scene (upload, kernel compile); each later one compares its ``Scene`` with the previous frame's and uploads
only what changed (``update_prepared``): a geometry kind whose items changed is uploaded again (the meshes refit
their BVHs with ``wp.Mesh.refit`` / ``wp.Bvh.refit`` where the topology is the same, so a transform change
rewrites the instance level and a points change refits that mesh), materials and textures when they changed,
the light set when the lights, the dome or (with lights other than the dome) the geometry's bounds changed, the
camera when the stage has one. The trace kernel is keyed by the scene's structure (``Features``), so while that
stays the same no kernel is compiled or loaded again; a frame whose structure differs (a kind appears, a light of
a new kind) compiles its kernel once, like a new still.
"""

from __future__ import annotations

import math
import re
import threading
import time as _time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, fields, is_dataclass
from pathlib import Path

import numpy as np

from ..geometry.meshes import release_free_heap
from ..geometry.scene_geometry import upload_geometry
from ..materials.preview_surface import build_material_array
from ..materials.textures import upload_textures
from ..runtime import quiet_warp
from ..scene.description import Scene
from .passes import PreparedScene, RenderResult, RenderSettings, render_prepared

FRAME_PADDING = 4  # digits of a frame number when -o has no '#' run: out.0001.exr
MAX_FRAMES = 1_000_000  # a frame range longer than this is a mistake
_HASHES = re.compile(r"#+")

# The geometry kinds (``scene_geometry`` slots) and the Scene fields each is made of.
_GEOMETRY_FIELDS = {"meshes": ("meshes", "instances"), "shapes": ("shapes",), "sdf": ("sdf_solids",)}


def parse_frames(text: str) -> list[float]:
    """``START:END[:STEP]`` (inclusive, as USD frame ranges are) as the list of time codes; ValueError if bad."""
    parts = text.split(":")
    if len(parts) not in (2, 3):
        raise ValueError(f"frames are START:END or START:END:STEP, got {text!r}")
    try:
        start, end, step = (float(p) for p in (*parts, "1")[:3])
    except ValueError:
        raise ValueError(f"frames are numbers START:END[:STEP], got {text!r}") from None
    if not all(math.isfinite(v) for v in (start, end, step)):
        raise ValueError(f"frames must be finite numbers, got {text!r}")
    if step <= 0.0:
        raise ValueError(f"the frame step must be positive, got {text!r}")
    if end < start:
        raise ValueError(f"the last frame comes before the first, got {text!r}")
    count = int(math.floor((end - start) / step + 1e-9)) + 1
    if count > MAX_FRAMES:
        raise ValueError(f"{text!r} is {count} frames; at most {MAX_FRAMES}")
    return [start + i * step for i in range(count)]


def frame_label(time: float, padding: int = FRAME_PADDING) -> str:
    """A time code as a file name shows it: ``0001`` (``padding`` digits), ``0001.5`` for a fractional one."""
    whole = math.floor(time + 0.5) if abs(time - round(time)) < 1e-9 else math.floor(time)
    sign = "-" if whole < 0 else ""
    label = f"{sign}{abs(int(whole)):0{padding}d}"
    fraction = time - whole
    if abs(fraction) >= 1e-9:
        label += f"{fraction:.6f}"[1:].rstrip("0")
    return label


def frame_path(path: Path, time: float) -> Path:
    """The output of one frame: the last run of ``#`` in the file name replaced by the frame number padded to
    its length (``out.###.exr`` -> ``out.001.exr``), else the number before the extension (``out.0001.exr``)."""
    path = Path(path)
    runs = list(_HASHES.finditer(path.name))
    if runs:
        run = runs[-1]
        name = path.name[: run.start()] + frame_label(time, len(run.group())) + path.name[run.end() :]
    else:
        name = f"{path.stem}.{frame_label(time)}{path.suffix}"
    return path.with_name(name)


def _same(a, b) -> bool:
    """Deep equality of scene values: dataclasses, lists, tuples, dicts, NumPy arrays, numbers."""
    if a is b:
        return True
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        if not (isinstance(a, np.ndarray) and isinstance(b, np.ndarray)):
            return False
        return a.shape == b.shape and a.dtype == b.dtype and np.array_equal(a, b)
    if is_dataclass(a) and not isinstance(a, type):
        return type(a) is type(b) and all(_same(getattr(a, f.name), getattr(b, f.name)) for f in fields(a))
    if isinstance(a, (list, tuple)):
        return isinstance(b, (list, tuple)) and len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    return type(a) is type(b) and a == b


def _same_fields(a: Scene, b: Scene, names) -> bool:
    return all(_same(getattr(a, n), getattr(b, n)) for n in names)


@dataclass
class FrameUpdate:
    """What one frame uploaded again (``changed``: names from "meshes", "shapes", "sdf", "materials", "lights",
    "camera"; "all" for the first frame) and how: BVHs built or refit, whether the kernel structure changed;
    ``seconds`` the update took, ``load_seconds`` reading the frame's ``Scene`` (``render_frames``)."""

    time: float
    changed: tuple[str, ...]
    mesh_builds: int = 0
    mesh_refits: int = 0
    structure_changed: bool = False
    seconds: float = 0.0
    load_seconds: float = 0.0


def _mesh_counts(prepared: PreparedScene) -> tuple[int, int]:
    upload = prepared.geometry.by_kind.get("meshes")
    geo = upload.keep_alive[0] if upload is not None and upload.keep_alive else None
    structures = getattr(geo, "structures", None)
    return (structures.builds, structures.refits) if structures is not None else (0, 0)


@quiet_warp()
def update_prepared(prepared: PreparedScene, scene: Scene, time: float = 0.0) -> FrameUpdate:
    """Bring ``prepared`` (the previous frame's) to ``scene``, uploading only what differs (module docstring)."""
    t0 = _time.perf_counter()
    old = prepared.scene
    key = prepared.features().geometry_key, prepared.features().light_key
    kinds = {kind for kind, names in _GEOMETRY_FIELDS.items() if not _same_fields(old, scene, names)}
    changed = sorted(kinds)
    bounds = prepared.geometry.bounds
    if kinds:
        prepared.geometry = upload_geometry(scene, prepared.device, prepared.geometry, kinds)
    textures_changed = not _same(old.textures, scene.textures)
    if textures_changed or not _same(old.materials, scene.materials):
        prepared.materials = build_material_array(scene.materials, prepared.device)
        prepared.textures = upload_textures(scene.textures, prepared.device)
        changed.append("materials")
    moved = not _same(bounds, prepared.geometry.bounds)
    lights_changed = not (_same(old.lights, scene.lights) and _same(old.environment, scene.environment))
    prepared.scene = scene
    if lights_changed or textures_changed or (moved and scene.lights):
        prepared.forget_lights()
        changed.append("lights")
    if scene.camera is not None and not _same(scene.camera, old.camera):
        prepared.camera = scene.camera  # without one, the first frame's framing stays (no jumping view)
        changed.append("camera")
    prepared.warnings = list(scene.warnings) + prepared.geometry.warnings + prepared.lights().warnings
    del old
    release_free_heap()  # the previous frame's scene and this update's temporaries (glibc keeps them resident)
    builds, refits = _mesh_counts(prepared) if "meshes" in kinds else (0, 0)
    new_key = prepared.features().geometry_key, prepared.features().light_key
    seconds = _time.perf_counter() - t0
    return FrameUpdate(time, tuple(changed), builds, refits, new_key != key, seconds)


def render_frames(
    scene_at: Callable[[float], Scene],
    times: Iterable[float],
    settings: RenderSettings,
    *,
    device: str = "cpu",
    stop: threading.Event | None = None,
    on_prepared: Callable[[PreparedScene], None] | None = None,
) -> Iterator[tuple[float, RenderResult, FrameUpdate]]:
    """Render each time code: yields (time, result, update) per frame. ``stop`` set: the frame in flight ends
    early (its passes so far, ``interrupted``) and no further frame starts. ``on_prepared(prepared)`` runs before
    each frame's passes (the command line prints new warnings and compiles there)."""
    prepared = None
    for t in times:
        t0 = _time.perf_counter()
        scene = scene_at(t)
        loaded = _time.perf_counter()
        if prepared is None:
            prepared = PreparedScene(scene, device)
            update = FrameUpdate(t, ("all",), *_mesh_counts(prepared), True, _time.perf_counter() - loaded)
        else:
            update = update_prepared(prepared, scene, t)
        update.load_seconds = loaded - t0
        if on_prepared is not None:
            on_prepared(prepared)
        result = render_prepared(prepared, settings, stop=stop)
        yield t, result, update
        if stop is not None and stop.is_set():
            return
