"""A quick pyvista look at a scene's geometry before spending minutes on a render.

Everything is drawn from the plain ``Scene`` the renderer reads (``warp_ibl.preview`` loads USD into one):
meshes with their materials' base colours (``colors``, ``tessellate``), the implicit USD gprims
(``tessellate``), SDF/CSG solids as isosurfaces of the renderer's own distance field (``isosurface``),
the UsdLux lights where the renderer puts them (``lights``), the render camera's frustum or the view
through it (``camera``), and the environment as the background
with a marker at its brightest direction (``sky``), in one plotter (``plotter``); ``bounds`` frames them
and ``cli`` is ``warp-ibl preview``.
"""

from .cli import add_preview_arguments, run_preview
from .plotter import BACKGROUND, PreviewInfo, geometry_mask, preview, preview_info

__all__ = [
    "BACKGROUND",
    "PreviewInfo",
    "add_preview_arguments",
    "geometry_mask",
    "preview",
    "preview_info",
    "run_preview",
]
