"""Choosing a shot the USD way: variant selections, a ``UsdRender.Settings`` prim, the camera.

- ``select_variants(stage, ["set=selection", "/Prim{set=selection}"])`` authors the selections in the stage's
  session layer (the stage's own files are not touched): without a prim path every prim that has the variant
  set gets the selection, repeatedly until none changes (a selection can bring in prims with the same set).
- ``read_render_settings(stage, path)`` reads the settings prim named by ``path``, else the stage's
  ``renderSettingsPrimPath`` metadata, else the only ``RenderSettings`` prim of the stage (several and no choice:
  none, with a warning). Read (``usdRender/schema.usda`` in the usd-core wheel): ``resolution``,
  ``pixelAspectRatio``, ``camera``, and the ``productName`` of the first of its ``products`` (whose own
  ``resolution``, ``pixelAspectRatio`` and ``camera``, when authored, override the settings' as the schema says).
  ``aspectRatioConformPolicy`` is taken as its fallback ``expandAperture``, what the renderer does.
- ``with_pixel_aspect(camera, width, height, ratio)``: non-square pixels (``ratio`` = pixel width / height).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, replace

import numpy as np
from pxr import Sdf, Usd, UsdRender

from ..renderer.camera import film_window
from ..scene.description import Camera
from ..scene.errors import SceneError
from .values import number, where

_MAX_ROUNDS = 16  # variant selections applied until nothing changes (each round may compose new prims)
_VARIANT = re.compile(r"^(?:(?P<prim>/[^{}]*)\{)?(?P<set>[^=/{}\s]+)=(?P<sel>[^=/{}\s]*)(?(prim)\})$")


@dataclass
class Shot:
    """What a ``UsdRender.Settings`` prim asks for (None: not authored)."""

    path: str | None = None  # the settings prim
    resolution: tuple[int, int] | None = None
    pixel_aspect: float = 1.0
    camera: str | None = None
    product_name: str | None = None


def parse_variant(text: str) -> tuple[str | None, str, str]:
    """``set=selection`` or ``/Prim/Path{set=selection}`` as (prim path or None, set, selection)."""
    m = _VARIANT.match(text.strip())
    if m is None:
        raise ValueError(f"a variant selection is set=selection or /Prim{{set=selection}}, got {text!r}")
    return m.group("prim"), m.group("set"), m.group("sel")


def select_variants(stage: Usd.Stage, variants, source: str) -> None:
    """Author each of ``variants`` (``parse_variant`` forms) in the session layer; SceneError names a set no prim
    has, or a selection the set does not offer (with the ones it does)."""
    for text in variants:
        try:
            prim_path, name, selection = parse_variant(text)
        except ValueError as exc:
            raise SceneError(str(exc), file=source) from None
        with Usd.EditContext(stage, stage.GetSessionLayer()):
            if prim_path is not None:
                prim = stage.GetPrimAtPath(Sdf.Path(prim_path))
                if not prim:
                    raise SceneError(f"no prim for --variant {text!r}", file=source, prim=prim_path)
                if not _select(prim, name, selection, source):
                    raise SceneError(f"has no variant set {name!r}", file=source, prim=prim_path)
                continue
            found = False
            for _ in range(_MAX_ROUNDS):
                changed = False
                for prim in list(stage.Traverse()):
                    selected = _select(prim, name, selection, source)
                    found |= selected is not None
                    changed |= bool(selected)
                if not changed:
                    break
            if not found:
                raise SceneError(f"no prim has a variant set {name!r} (--variant {text})", file=source)


def _select(prim: Usd.Prim, name: str, selection: str, source: str) -> bool | None:
    """Select ``selection`` in ``prim``'s variant set ``name``: True if that changed it, False if it was selected,
    None if the prim has no such set."""
    sets = prim.GetVariantSets()
    if not sets.HasVariantSet(name):
        return None
    vset = sets.GetVariantSet(name)
    names = vset.GetVariantNames()
    if selection not in names:
        offered = ", ".join(names) or "none"
        raise SceneError(f"variant set {name!r} has no variant {selection!r} (it has {offered})",
                         file=source, prim=str(prim.GetPath()))  # fmt: skip
    if vset.GetVariantSelection() == selection:
        return False
    vset.SetVariantSelection(selection)
    return True


def all_render_settings(stage: Usd.Stage) -> list[Usd.Prim]:
    return [p for p in stage.Traverse() if p.IsA(UsdRender.Settings)]


def settings_prim(stage: Usd.Stage, source: str, path: str | None = None) -> Usd.Prim | None:
    """The settings prim to use: ``path``, else the stage's ``renderSettingsPrimPath``, else its only one (None
    when it has none, or several and none is chosen: the loader warns ``render-settings-choice``)."""
    if path is not None:
        prim = stage.GetPrimAtPath(Sdf.Path(path))
        if not prim or not prim.IsA(UsdRender.Settings):
            raise SceneError("no UsdRender.Settings prim at this path (--render-settings)", file=source, prim=path)
        return prim
    prim = UsdRender.Settings.GetStageRenderSettings(stage).GetPrim()
    if prim:
        return prim
    found = all_render_settings(stage)
    return found[0] if len(found) == 1 else None


def read_render_settings(stage: Usd.Stage, source: str, path: str | None = None) -> Shot:
    """The shot of the stage's render settings (``path``: the settings prim to use); an empty ``Shot`` without."""
    prim = settings_prim(stage, source, path)
    if prim is None:
        return Shot()
    time = Usd.TimeCode.Default()
    shot = Shot(path=str(prim.GetPath()))
    _read_base(UsdRender.Settings(prim), shot, source, time)
    products = UsdRender.Settings(prim).GetProductsRel().GetForwardedTargets()
    if products:
        product = stage.GetPrimAtPath(products[0])
        if not product or not product.IsA(UsdRender.Product):
            raise SceneError("products[0] is not a UsdRender.Product", **where(prim, "products"))
        _read_base(UsdRender.Product(product), shot, source, time, only_authored=True)
        name = UsdRender.Product(product).GetProductNameAttr().Get(time)
        shot.product_name = str(name) if name else None
    return shot


def _read_base(base, shot: Shot, source: str, time, only_authored: bool = False) -> None:
    """``resolution``, ``pixelAspectRatio`` and ``camera`` of a RenderSettingsBase prim into ``shot``."""
    prim = base.GetPrim()
    res_attr, aspect_attr = base.GetResolutionAttr(), base.GetPixelAspectRatioAttr()
    if res_attr.HasAuthoredValue() or not only_authored:
        res = res_attr.Get(time)
        if res is not None:
            w, h = int(res[0]), int(res[1])
            if w < 1 or h < 1:
                raise SceneError(f"must be two positive integers, got ({w}, {h})", **where(prim, "resolution"))
            shot.resolution = (w, h)
    if aspect_attr.HasAuthoredValue() or not only_authored:
        value = aspect_attr.Get(time)
        if value is not None:
            ratio = number(value, where(prim, "pixelAspectRatio"))
            if not (math.isfinite(ratio) and ratio > 0.0):
                raise SceneError(f"must be a finite positive number, got {ratio}", **where(prim, "pixelAspectRatio"))
            shot.pixel_aspect = ratio
    cameras = base.GetCameraRel().GetForwardedTargets()
    if cameras:
        shot.camera = str(cameras[0])


def with_pixel_aspect(camera: Camera, width: int, height: int, ratio: float) -> Camera:
    """``camera`` seen through pixels ``ratio`` times wider than tall: the aperture is conformed (expanded) to
    the physical image aspect ``width * ratio / height``; the renderer, which conforms to ``width / height``,
    gets that window narrowed by ``ratio`` in x, and a camera frame stretched by ``ratio`` in x restores it."""
    if ratio == 1.0:
        return camera
    win = film_window(camera, width * ratio, height)
    f = float(camera.focal_length)
    stretch = np.diag([ratio, 1.0, 1.0, 1.0])
    return replace(
        camera,
        world_from_camera=np.asarray(camera.world_from_camera, dtype=np.float64) @ stretch,
        horizontal_aperture=(win.right - win.left) * f / ratio,
        vertical_aperture=(win.top - win.bottom) * f,
        horizontal_aperture_offset=0.5 * (win.right + win.left) * f / ratio,
        vertical_aperture_offset=0.5 * (win.top + win.bottom) * f,
    )


class StageShot:
    """A stage opened once for a shot: its variants selected, its render settings read; ``scene(time, width,
    height)`` reads it at a time code with the shot's camera (``camera`` wins over the settings'), pixel aspect
    applied. What the caller gives (``resolution(width, height)``, an output) overrides the settings."""

    def __init__(self, stage_or_path, *, camera: str | None = None, variants=(), render_settings: str | None = None):
        from .loader import apply_variants, open_stage

        if isinstance(stage_or_path, Usd.Stage):
            self.stage = stage_or_path
            layer = self.stage.GetRootLayer()
            self.source = layer.realPath or layer.identifier
            apply_variants(self.stage, self.source, variants)
        else:
            self.source = str(stage_or_path)
            self.stage = open_stage(stage_or_path, variants)
        self.camera = camera
        self.settings_path = render_settings
        self.shot = read_render_settings(self.stage, self.source, render_settings)
        self.frame_cache: dict = {}  # static meshes read once for every frame (load_scene's frame_cache)

    def resolution(self, width: int | None, height: int | None, default: tuple[int, int]) -> tuple[int, int]:
        """The image size: ``width`` / ``height`` where given, else the settings', else ``default``."""
        res = self.shot.resolution or default
        return (width or res[0], height or res[1])

    def scene(self, time=None, width: int = 0, height: int = 0):
        """The ``Scene`` at ``time`` (None: the start time code), its camera seen through the shot's pixels."""
        from .loader import load_scene

        scene = load_scene(
            self.stage, time=time, camera=self.camera, render_settings=self.settings_path, frame_cache=self.frame_cache
        )
        if scene.camera is not None and self.shot.pixel_aspect != 1.0 and width and height:
            scene.camera = with_pixel_aspect(scene.camera, width, height, self.shot.pixel_aspect)
        return scene
