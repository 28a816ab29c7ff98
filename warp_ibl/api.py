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


def load_scene(stage_or_path, *, time=None, camera: str | None = None) -> Scene:
    """Read a USD stage (a path or a ``Usd.Stage``) into a plain ``Scene``; see ``warp_ibl.usd.loader``."""
    from .usd import load_scene as _load

    return _load(stage_or_path, time=time, camera=camera)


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
    stage_or_path=None, *, environment=None, return_result: bool = False, aovs=(), denoise: bool = False, **settings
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
    env_sampling="importance", sampler="independent"``.
    """
    from .renderer.passes import render_scene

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
    scene = with_environment(as_scene(stage_or_path), environment)
    result = render_scene(scene, **settings)
    if denoise:
        from .denoise import denoise_render

        result.denoised = denoise_render(result)[0]
    if return_result:
        return result
    return (result.image, result.denoised) if denoise else result.image


def preview(stage_or_path, **kwargs):
    """Show the scene's geometry in pyvista; returns the ``pyvista.Plotter`` (see ``warp_ibl.viewer.preview``)."""
    from .viewer import preview as _preview

    return _preview(as_scene(stage_or_path), **kwargs)
