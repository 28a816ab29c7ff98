"""warp_ibl: a physically based path tracer in NVIDIA Warp for USD stages lit by HDR environments."""

__version__ = "0.1.0"

import logging as _logging

import warp as _wp

# Warp logs every module load at INFO; keep the terminal for warp_ibl's own progress output.
_wp.config.log_level = _logging.WARNING


def load_scene(stage_or_path, **kwargs):
    """Read a USD stage (a path or a ``Usd.Stage``) into a plain ``warp_ibl.scene.Scene``."""
    from .scene.usd_loader import load_scene as _load

    return _load(stage_or_path, **kwargs)


def render(stage_or_path=None, **kwargs):
    """Render a USD stage (path, ``Usd.Stage`` or ``Scene``); returns a float32 (H, W, 3) linear image."""
    from .render.renderer import render as _render

    return _render(stage_or_path, **kwargs)


def preview(stage_or_path, **kwargs):
    """Show the scene's geometry in pyvista; returns the ``pyvista.Plotter``."""
    from .preview import preview as _preview

    return _preview(stage_or_path, **kwargs)
