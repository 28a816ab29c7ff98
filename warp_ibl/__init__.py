"""warp_ibl: a physically based path tracer in NVIDIA Warp for USD stages lit by HDR environments.

The public API is ``load_scene``, ``render`` and ``preview`` (defined in ``warp_ibl.api``). Importing
warp_ibl changes no process-wide setting: Warp's log level is lowered only around warp_ibl's own calls.
"""

__version__ = "0.1.0"

from .api import load_scene, preview, render

__all__ = ["__version__", "load_scene", "preview", "render"]
