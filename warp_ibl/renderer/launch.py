"""The trace kernel's inputs as two structs, built once per render: what the scene is, and what a pass does.

``SceneInputs`` holds everything read-only (camera, geometry, the lights, materials, textures);
each worker thread has its own copy only because its light pool is its own. ``PassInputs`` holds the pass's
numbers and the film it accumulates into. Fields are set by name, so no argument order must match a
kernel signature.
"""

from __future__ import annotations

import warp as wp

from ..geometry.scene_geometry import GeometryData
from ..lights.light_set import LightsData
from ..materials.preview_surface import MaterialRecord
from ..materials.textures import TextureData
from .camera_rays import CameraData


@wp.struct
class SceneInputs:
    camera: CameraData
    geometry: GeometryData
    lights: LightsData
    materials: wp.array(dtype=MaterialRecord)
    textures: TextureData


@wp.struct
class PassInputs:
    width: int
    height: int
    row_start: int  # this launch traces rows row_start, row_start + row_step, ...
    row_step: int
    seed: int  # the render's seed (31 bits): fixed per-pixel streams (low-discrepancy shifts)
    pass_seed: int  # hash of (seed, pass): the pass's random stream
    sample_index: int  # the pass number: the index into low-discrepancy sequences
    max_depth: int
    accum: wp.array2d(dtype=wp.vec3)  # (height, width) running sum of path samples
    nonfinite: wp.array(dtype=int)  # (1,) count of path samples dropped as not finite
    # AOV films, (height, width) where the render asked for them (1 x 1 stand-ins the kernel never touches
    # otherwise): sums over samples of the first surface hit's base colour, its camera-facing shading normal,
    # (depth, 1) of samples that hit, and the squared path samples (for the variance of the mean).
    aov_albedo: wp.array2d(dtype=wp.vec3)
    aov_normal: wp.array2d(dtype=wp.vec3)
    aov_depth: wp.array2d(dtype=wp.vec2)
    accum_sq: wp.array2d(dtype=wp.vec3)
    # Adaptive sampling: 0 where a pixel has stopped taking samples ((height, width); a 1 x 1 stand-in otherwise).
    active: wp.array2d(dtype=wp.int32)


def scene_inputs(camera: CameraData, geometry: GeometryData, lights: LightsData, materials, textures):
    s = SceneInputs()
    s.camera = camera
    s.geometry = geometry
    s.lights = lights
    s.materials = materials
    s.textures = textures
    return s
