"""Reading USD stages into the plain ``warp_ibl.scene.Scene`` (the only package that imports ``pxr``, with the
public API, the command line and the preview).

Importing this package registers warp_ibl's SDF schema plugin with USD. That must happen before anything
touches ``Usd.SchemaRegistry`` (opening a stage does): usd-core builds the registry once and ignores plugins
registered later. So import ``warp_ibl.usd`` (or call ``warp_ibl.load_scene``) before using ``pxr.Usd``.

Modules: ``loader`` (the stage traversal: cameras, lights, meshes, gprims, instancing), ``materials``
(UsdPreviewSurface networks and textures), ``sdf_prims`` (warp_ibl's SDF/CSG prims and curves),
``schema`` (the codeless schema plugin).
"""

from .schema import register as _register_schema

_register_schema()

from .loader import load_scene  # noqa: E402

__all__ = ["load_scene"]
