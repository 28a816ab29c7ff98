"""Scene input: the plain description (``Scene`` and friends) and the USD loader that fills it in.

Importing this package registers warp_ibl's SDF schema plugin with USD (it must happen before any stage
is opened), so import ``warp_ibl.scene`` before using ``pxr.Usd``.
"""

from .description import (
    SHAPE_KINDS,
    Camera,
    Environment,
    Material,
    MeshInstance,
    Scene,
    SdfNode,
    SdfSolid,
    Shape,
    Texture,
    TriangleMesh,
)
from .errors import SceneError
from .usd_loader import load_scene

__all__ = [
    "SHAPE_KINDS",
    "Camera",
    "Environment",
    "Material",
    "MeshInstance",
    "Scene",
    "SceneError",
    "SdfNode",
    "SdfSolid",
    "Shape",
    "Texture",
    "TriangleMesh",
    "load_scene",
]
