"""Display colours: which material each triangle shows and that material's base colour, sRGB-encoded.

The viewer draws flat base colours (no lighting model of its own), enough to tell the parts of a scene
apart and to see which material the loader assigned where.
"""

from __future__ import annotations

import numpy as np

from ..images import linear_to_srgb
from ..scene.description import Material, Scene, TriangleMesh


def base_color(scene: Scene, material: int) -> tuple[float, float, float]:
    """A material's display colour (sRGB-encoded, in [0, 1]): its diffuse colour or the mean of its
    diffuse texture (linear values averaged, then encoded); the default material's for an index out of
    range. Metals show their diffuse colour too: UsdPreviewSurface uses it as their specular colour F0."""
    mat = scene.materials[material] if 0 <= material < len(scene.materials) else Material()
    rgb = np.asarray(mat.diffuse_color, dtype=np.float64)
    if 0 <= mat.diffuse_texture < len(scene.textures):
        img = np.asarray(scene.textures[mat.diffuse_texture].image, dtype=np.float64)
        if img.ndim == 3 and img.size:
            chans = img[..., :3] if img.shape[2] >= 3 else np.repeat(img[..., :1], 3, axis=2)
            finite = np.isfinite(chans).all(axis=2)
            if finite.any():
                rgb = chans[finite].mean(axis=0)
    rgb = np.nan_to_num(rgb, nan=0.18, posinf=1.0, neginf=0.0)
    return tuple(float(c) for c in linear_to_srgb(np.clip(rgb, 0.0, 1.0)))


def triangle_materials(mesh: TriangleMesh, fallback: int) -> np.ndarray:
    """(T,) material index of each triangle: its own, or ``fallback`` (the instance's material) where it
    has none (-1) or the mesh carries no per-triangle list of the right length."""
    n = len(np.asarray(mesh.triangles).reshape(-1, 3))
    if mesh.triangle_materials is None:
        return np.full(n, fallback, dtype=np.int64)
    tm = np.asarray(mesh.triangle_materials, dtype=np.int64).reshape(-1)
    if len(tm) != n:
        return np.full(n, fallback, dtype=np.int64)
    return np.where(tm < 0, fallback, tm)
