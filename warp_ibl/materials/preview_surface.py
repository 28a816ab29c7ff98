"""UsdPreviewSurface -> BSDF parameters: the material table the kernels index.

Mapping (docs/usd_support.md lists which USD inputs are read):
- GGX alpha = roughness^2. Below ALPHA_DELTA (roughness < ~0.032) the lobe is a perfect mirror /
  smooth refraction (delta); that threshold is also the smallest alpha a rough lobe ever gets.
- opacity is coverage: with opacityThreshold > 0 an alpha-tested cut-out (opacity < threshold: no surface,
  else fully opaque, as the spec says), else a surface a fraction ``opacity`` of paths meets and the rest
  pass unchanged (stochastic transparency); opacity does not refract.
- transmission is the weight of the glass lobe (a dielectric with the material's ior and roughness;
  untinted): 1 is glass, 0 opaque; in between each hit picks the glass lobe with that probability.
- useSpecularWorkflow: the coat's F0 is specularColor and metallic is ignored; otherwise the coat's
  F0 is ((ior - 1) / (ior + 1))^2 and metallic blends in a conductor with F0 = diffuseColor.
- emissiveColor is emitted radiance.
- clearcoat / clearcoatRoughness: a white GGX coat (IOR 1.5) of that weight and alpha = clearcoatRoughness^2
  over the opaque model (bsdf.py); only kernels of scenes with some clearcoat > 0 (or a clearcoat texture) compile
  it; both inputs may be textured (a texture's channel, as roughness and metallic).
- thin_walled (MaterialX): the glass lobe is a thin slab (thin_walled.py: reflection 2F / (1 + F), the rest passes
  straight through unbent); only kernels of scenes with a thin-walled transmissive material compile it.
"""

from __future__ import annotations

from dataclasses import dataclass

import warp as wp

from ..scene.description import Material
from .bsdf import ALPHA_DELTA, SurfaceParams

ALPHA_DELTA_HOST = 1.0e-3
assert abs(ALPHA_DELTA_HOST - float(ALPHA_DELTA)) < 1e-12
IOR_MIN = 1.0001  # an ior of exactly 1 is no interface at all; keep the Fresnel maths defined
IOR_MAX = 4.0


@wp.struct
class MaterialRecord:
    """One row of the material table: SurfaceParams numbers plus texture bindings (-1 = none)."""

    base_color: wp.vec3
    metallic: float
    alpha: float
    ior: float
    specular_color: wp.vec3
    use_specular_workflow: int
    dielectric: int
    emission: wp.vec3
    diffuse_texture: int
    roughness_texture: int
    roughness_channel: int
    metallic_texture: int
    metallic_channel: int
    emissive_texture: int
    alpha_mode: int  # ALPHA_OPAQUE, ALPHA_CUTOUT or ALPHA_STOCHASTIC
    opacity: float
    opacity_threshold: float
    opacity_texture: int
    opacity_channel: int
    normal_texture: int
    transmission: float  # probability of the glass lobe where 0 < transmission < 1 (else ``dielectric`` says)
    coat: float  # clear-coat weight (0: none)
    coat_alpha: float  # the coat's GGX alpha
    coat_texture: int
    coat_channel: int
    coat_roughness_texture: int
    coat_roughness_channel: int
    thin_walled: int  # 1: the glass lobe is a thin slab (thin_walled.py)


# How a material covers its surface (MaterialRecord.alpha_mode).
ALPHA_OPAQUE = wp.constant(0)
ALPHA_CUTOUT = wp.constant(1)  # present where opacity >= opacity_threshold
ALPHA_STOCHASTIC = wp.constant(2)  # present with probability opacity


@dataclass(frozen=True)
class MaterialFeatures:
    """What the material code of a scene's kernel is specialized to (a value: part of the kernel cache key).

    ``texture_inputs``: the surface_at inputs some material reads from a texture (textures.TEXTURE_INPUTS);
    ``alpha``: some material is cut out or partly transparent (every ray query runs the alpha test);
    ``normal_maps``: some material has a normal map; ``mixed_transmission``: some 0 < transmission < 1;
    ``coat``: some material has a clear coat (the kernel uses ``bsdf.bsdf_funcs(True)``); ``thin_walled``: some
    transmissive material is thin-walled (the kernel wraps its BSDF in ``thin_walled.thin_walled_funcs``).
    """

    texture_inputs: tuple[str, ...] = ()
    alpha: bool = False
    normal_maps: bool = False
    mixed_transmission: bool = False
    coat: bool = False
    thin_walled: bool = False


def _textured(index: int, textures=None) -> bool:
    """Whether a texture index names one of ``textures`` (None: any index >= 0, the kernel checks the range)."""
    return int(index) >= 0 and (textures is None or int(index) < len(textures))


def alpha_mode(mat: Material, textures=None) -> int:
    """ALPHA_OPAQUE, ALPHA_CUTOUT or ALPHA_STOCHASTIC for a material (``textures``: as for ``_textured``)."""
    has_texture = _textured(mat.opacity_texture, textures)
    if not has_texture and float(mat.opacity) >= 1.0:
        return int(ALPHA_OPAQUE)
    return int(ALPHA_CUTOUT) if float(mat.opacity_threshold) > 0.0 else int(ALPHA_STOCHASTIC)


def material_features(materials: list[Material], textures) -> MaterialFeatures:
    """The MaterialFeatures of a scene's materials and textures."""
    fields = {"diffuse": "diffuse_texture", "roughness": "roughness_texture", "metallic": "metallic_texture"}
    fields["emissive"] = "emissive_texture"
    fields["coat"] = "coat_texture"
    fields["coat_roughness"] = "coat_roughness_texture"
    inputs = tuple(k for k, f in fields.items() if any(_textured(getattr(m, f), textures) for m in materials))
    return MaterialFeatures(
        texture_inputs=inputs,
        alpha=any(alpha_mode(m, textures) != int(ALPHA_OPAQUE) for m in materials),
        normal_maps=any(_textured(m.normal_texture, textures) for m in materials),
        mixed_transmission=any(0.0 < float(m.transmission) < 1.0 for m in materials),
        coat=any(_clamp01(m.coat) > 0.0 or _textured(m.coat_texture, textures) for m in materials),
        thin_walled=any(_thin(m) for m in materials),
    )


def _thin(mat: Material) -> bool:
    """Whether a material's glass lobe is a thin slab: thin-walled with some transmission."""
    return bool(mat.thin_walled) and _clamp01(mat.transmission) > 0.0


@wp.func
def roughness_to_alpha(roughness: float) -> float:
    """GGX alpha = roughness^2; 0 (a delta lobe) below ALPHA_DELTA."""
    r = wp.clamp(roughness, 0.0, 1.0)
    a = r * r
    if a < ALPHA_DELTA:
        return 0.0
    return a


def roughness_to_alpha_host(roughness: float) -> float:
    """Host twin of roughness_to_alpha."""
    r = min(max(float(roughness), 0.0), 1.0)
    a = r * r
    return 0.0 if a < ALPHA_DELTA_HOST else a


@wp.func
def record_to_params(m: MaterialRecord) -> SurfaceParams:
    """The untextured SurfaceParams of a material row."""
    s = SurfaceParams()
    s.base_color = m.base_color
    s.metallic = m.metallic
    s.alpha = m.alpha
    s.ior = m.ior
    s.specular_color = m.specular_color
    s.use_specular_workflow = m.use_specular_workflow
    s.dielectric = m.dielectric
    s.emission = m.emission
    s.coat = m.coat
    s.coat_alpha = m.coat_alpha
    s.thin_walled = m.thin_walled
    return s


def _clamp01(x: float) -> float:
    return min(max(float(x), 0.0), 1.0)


def _vec3_clamped(c, lo=0.0, hi=1.0e30) -> wp.vec3:
    vals = [float(v) for v in c]
    vals = [0.0 if not (v == v) else min(max(v, lo), hi) for v in vals]  # NaN -> 0
    return wp.vec3(*vals)


def material_to_record(mat: Material) -> MaterialRecord:
    """Map one UsdPreviewSurface description to a table row (see the module docstring)."""
    r = MaterialRecord()
    r.base_color = _vec3_clamped(mat.diffuse_color, 0.0, 1.0)
    r.metallic = _clamp01(mat.metallic)
    r.alpha = roughness_to_alpha_host(mat.roughness)
    r.ior = min(max(float(mat.ior), IOR_MIN), IOR_MAX)
    r.specular_color = _vec3_clamped(mat.specular_color, 0.0, 1.0)
    r.use_specular_workflow = int(bool(mat.use_specular_workflow))
    transmission = _clamp01(mat.transmission)
    r.dielectric = int(transmission >= 1.0)
    r.transmission = transmission
    r.emission = _vec3_clamped(mat.emissive_color)
    r.diffuse_texture = int(mat.diffuse_texture)
    r.roughness_texture = int(mat.roughness_texture)
    r.roughness_channel = min(max(int(mat.roughness_channel), 0), 3)
    r.metallic_texture = int(mat.metallic_texture)
    r.metallic_channel = min(max(int(mat.metallic_channel), 0), 3)
    r.emissive_texture = int(mat.emissive_texture)
    r.alpha_mode = alpha_mode(mat)
    r.opacity = _clamp01(mat.opacity)
    r.opacity_threshold = _clamp01(mat.opacity_threshold)
    r.opacity_texture = int(mat.opacity_texture)
    r.opacity_channel = min(max(int(mat.opacity_channel), 0), 3)
    r.normal_texture = int(mat.normal_texture)
    r.coat = _clamp01(mat.coat)
    r.coat_alpha = roughness_to_alpha_host(mat.coat_roughness)
    r.coat_texture = int(mat.coat_texture)
    r.coat_channel = min(max(int(mat.coat_channel), 0), 3)
    r.coat_roughness_texture = int(mat.coat_roughness_texture)
    r.coat_roughness_channel = min(max(int(mat.coat_roughness_channel), 0), 3)
    r.thin_walled = int(_thin(mat))
    return r


def build_material_array(materials: list[Material], device=None) -> wp.array:
    """The material table, one MaterialRecord per Material (a default grey one if the list is empty)."""
    mats = list(materials) if materials else [Material()]
    return wp.array([material_to_record(m) for m in mats], dtype=MaterialRecord, device=device)
