"""The plain scene description between USD and the kernels: dataclasses and NumPy arrays, no ``pxr``, no
``warp``. ``warp_ibl.usd`` fills it in from a stage; ``warp_ibl.renderer`` and ``warp_ibl.viewer`` read it.
"""

from .description import (
    LIGHT_KINDS,
    SHAPE_KINDS,
    Camera,
    Environment,
    Light,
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

__all__ = [
    "SHAPE_KINDS",
    "Camera",
    "Environment",
    "LIGHT_KINDS",
    "Light",
    "Material",
    "MeshInstance",
    "Scene",
    "SceneError",
    "SdfNode",
    "SdfSolid",
    "Shape",
    "Texture",
    "TriangleMesh",
]
