"""The public Python API: ``load_scene``, ``render`` and ``preview``, re-exported as ``warp_ibl.<name>``.

These are the only entry points (with the command line) that accept USD: a path, a ``Usd.Stage`` or None
(the bundled default scene) is read into a ``warp_ibl.scene.Scene`` here, and the renderer and the viewer
only ever see that description. The module is deliberately not named like a sub-package, so
``import warp_ibl.renderer`` can never rebind ``warp_ibl.render``.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from .scene.description import Environment, Scene
from .scene.errors import SceneError

SCENES_DIR = Path(__file__).resolve().parents[1] / "usd_scenes"


def default_scene_path() -> Path:
    """The bundled default scene, ``usd_scenes/default.usda`` in the source tree (install with ``pip install -e``)."""
    path = SCENES_DIR / "default.usda"
    if not path.is_file():
        raise SceneError("the bundled default scene is missing (install warp_ibl from its source tree)", file=str(path))
    return path


def load_scene(
    stage_or_path, *, time=None, camera: str | None = None, variants=(), render_settings: str | None = None
) -> Scene:
    """Read a USD stage (a path or a ``Usd.Stage``) into a plain ``Scene``; see ``warp_ibl.usd.loader``."""
    from .usd import load_scene as _load

    return _load(stage_or_path, time=time, camera=camera, variants=variants, render_settings=render_settings)


def as_scene(stage_or_path) -> Scene:
    """A ``Scene`` as is; a path or ``Usd.Stage`` loaded; None: the bundled default scene."""
    if isinstance(stage_or_path, Scene):
        return stage_or_path
    return load_scene(default_scene_path() if stage_or_path is None else stage_or_path)


def with_environment(scene: Scene, environment) -> Scene:
    """A shallow copy of ``scene`` lit by ``environment`` (an ``Environment`` or an image path); the caller's
    ``Scene`` is left as it was."""
    if environment is None:
        return scene
    if not isinstance(environment, Environment):
        from .lights.default_env import load_environment

        environment = load_environment(environment)
    return replace(scene, environment=environment)


def render(
    stage_or_path=None,
    *,
    environment=None,
    return_result: bool = False,
    aovs=(),
    denoise: bool = False,
    scheduler=None,
    workers: int | None = None,
    security=None,
    **settings,
):
    """Render a USD stage (path or ``Usd.Stage``), a ``Scene``, or the default scene (None).

    Returns the linear float32 (H, W, 3) image, or the full ``RenderResult`` with ``return_result`` (its
    ``aovs`` holds the ``aovs`` asked for: names of ``warp_ibl.renderer.passes.AOV_NAMES``). ``denoise``:
    also denoise the image with Open Image Denoise (``pip install pyoidn``), guided by the albedo and
    normal AOVs it adds, and return ``(image, denoised)``, or the ``RenderResult`` with ``denoised`` set;
    without pyoidn it raises ``warp_ibl.denoise.DenoiserUnavailable`` before rendering.
    ``environment`` (an ``Environment`` or an image path) replaces the stage's dome light. The other
    keywords are those of ``warp_ibl.renderer.render_scene``: ``spp=64, time_limit=None, width=512,
    height=512, max_depth=8, seed=0, device="cpu", threads=None, progress=False, strategy="mis",
    env_sampling="importance", sampler="sobol", noise_threshold=None, adaptive_min_spp=32`` (``noise_threshold``:
    adaptive sampling, README "Adaptive sampling"; ``spp`` is then a pixel's most and ``pixel_samples`` of the
    result holds each pixel's count).
    A USD stage's shot (docs/animation.md): ``time`` (a time code; default the stage's start), or ``frames`` (a
    ``"START:END[:STEP]"`` string or time codes: a list of images, or of results, one per frame, the scene
    updated between frames rather than prepared again), ``camera`` (a prim path), ``variants`` (``set=selection``
    strings), ``render_settings`` (a ``UsdRender.Settings`` prim path; the stage's own is used by default, and
    its resolution unless ``width`` / ``height`` are given).
    ``scheduler`` (a ``tcp://``/``tls://`` address or a ``distributed.Client``) or ``workers`` (a number of local
    worker processes) renders on a Dask cluster (``pip install 'warp-ibl[cluster]'``, docs/cluster.md): the
    stage and ``environment`` must be paths, which every worker opens; ``security``: a ``distributed.Security``
    or (ca, cert, key) PEM paths. The image is the local render's, bit for bit.
    """
    from .renderer.passes import render_scene

    cluster = None if scheduler is None and workers is None else dict(scheduler=scheduler, workers=workers,
                                                                         security=security)  # fmt: skip
    if cluster is not None and (aovs or denoise):
        raise ValueError("aovs and denoise are not available on a cluster (scheduler/workers) yet")
    if cluster is not None and settings.get("noise_threshold") is not None:
        raise ValueError("noise_threshold (adaptive sampling) is not available on a cluster (scheduler/workers) yet")
    if not isinstance(aovs, str):  # a string is left for RenderSettings.validate to refuse
        aovs = tuple(aovs)
    if denoise:
        from .denoise import AUX_AOVS, INSTALL_MESSAGE, DenoiserUnavailable, available

        if not available():
            raise DenoiserUnavailable(INSTALL_MESSAGE)
        if not isinstance(aovs, str):
            aovs += tuple(name for name in AUX_AOVS if name not in aovs)
    if aovs:
        settings["aovs"] = aovs
    shot_keys = {k: settings.pop(k) for k in SHOT_KEYWORDS if settings.get(k) not in (None, ())}
    if isinstance(stage_or_path, Scene):
        if cluster is not None:
            raise TypeError("a cluster render takes a stage path (every worker opens it), not a Scene")
        if shot_keys:
            raise ValueError(f"{', '.join(shot_keys)}: only for a USD stage, not a Scene")
        results = [render_scene(with_environment(stage_or_path, environment), **settings)]
    else:
        results = _render_shot(stage_or_path, environment, shot_keys, settings, cluster)
    if denoise:
        from .denoise import denoise_render

        for result in results:
            result.denoised = denoise_render(result)[0]
    out = [r if return_result else (r.image, r.denoised) if denoise else r.image for r in results]
    return out if "frames" in shot_keys else out[0]


# render()'s keywords that choose the shot of a USD stage (see _render_shot).
SHOT_KEYWORDS = ("time", "frames", "camera", "variants", "render_settings")


def _render_shot(stage_or_path, environment, shot: dict, settings: dict, cluster: dict | None = None) -> list:
    """The RenderResults of a stage at ``time`` (one) or at each of ``frames`` (a ``START:END[:STEP]`` string or
    time codes), through ``camera`` or the render settings' (``variants`` selected first); the stage's
    ``UsdRender.Settings`` resolution applies unless ``width`` / ``height`` are given. ``cluster``: the
    ``scheduler``, ``workers`` and ``security`` of ``warp_ibl.cluster.connect``, whose workers render it."""
    from .renderer.frames import parse_frames, render_frames
    from .renderer.passes import RenderSettings
    from .usd.render_settings import StageShot

    if "time" in shot and "frames" in shot:
        raise ValueError("give time or frames, not both")
    source = default_scene_path() if stage_or_path is None else stage_or_path
    variants = tuple(shot.get("variants", ()))
    stage = StageShot(source, camera=shot.get("camera"), variants=variants, render_settings=shot.get("render_settings"))
    width, height = stage.resolution(settings.get("width"), settings.get("height"), (512, 512))
    settings.update(width=width, height=height)
    env = None if cluster else with_environment(Scene(), environment).environment  # read once for every frame
    device = settings.pop("device", "cpu")
    frames = shot.get("frames")
    times = parse_frames(frames) if isinstance(frames, str) else None if frames is None else [float(t) for t in frames]
    render_settings = RenderSettings(**settings)
    render_settings.validate()
    if cluster is not None:
        from .cluster.client import render_shot_on_cluster

        return render_shot_on_cluster(source, environment, shot, times or [shot.get("time")], render_settings,
                                      device=device, **cluster)  # fmt: skip

    def scene_at(t):
        scene = stage.scene(t, width, height)
        return scene if env is None else replace(scene, environment=env)

    frames_out = render_frames(scene_at, times or [shot.get("time")], render_settings, device=device)
    return [result for _, result, _ in frames_out]


def preview(stage_or_path, **kwargs):
    """Show the scene's geometry in pyvista; returns the ``pyvista.Plotter`` (see ``warp_ibl.viewer.preview``)."""
    from .viewer import preview as _preview

    return _preview(as_scene(stage_or_path), **kwargs)
