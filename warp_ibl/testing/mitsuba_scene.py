"""Convert a loaded warp_ibl ``Scene`` into a Mitsuba 3 scene, so both renderers see the same scene.

    from warp_ibl.testing.mitsuba_scene import setup_mitsuba, scene_to_mitsuba, render_mitsuba
    mi, variant = setup_mitsuba()            # llvm_ad_rgb when Debian's libllvm19 is present, else scalar_rgb
    conv = scene_to_mitsuba(scene, camera, width, height, max_depth=8)
    image, seconds = render_mitsuba(conv, spp=64, seed=0)

The conversion starts from the ``Scene`` (not from USD again). What maps exactly and what does not:

- Camera: USD cameras look down -Z with +X to the right; Mitsuba's look down +Z with +X to the LEFT
  (its ``look_at`` builds the frame (left, up, forward)). So Mitsuba's to_world is
  ``world_from_camera @ diag(-1, 1, -1, 1)``. The film window is conformed exactly like warp_ibl
  (``warp_ibl.renderer.camera.film_window``, USD's expandAperture); the horizontal field of view goes into
  ``fov`` with ``fov_axis = "x"`` and a window offset into ``principal_point_offset_x/y`` (in units of the
  film width/height).
- Dome: Mitsuba's ``envmap`` uses u = atan2(x, -z) / 2pi, v = acos(y) / pi in its local frame, which is
  USD's DomeLight convention (u = 0 at -Z, 0.25 at +X, +Y up) with no extra rotation: its ``to_world`` is
  the dome's ``world_from_dome``. Two differences in the texel grid remain: Mitsuba interpolates
  bilinearly where warp_ibl uses the nearest texel, and it puts row j at v = j / (H - 1) (rows at the
  poles) where warp_ibl puts it at (j + 0.5) / H. ``environment_for_mitsuba`` resamples the map (nearest
  texel, ``upsample`` x finer) onto Mitsuba's grid so the two agree except within a fine texel of texel
  edges. tests/test_mitsuba_conversion.py checks this with one-texel suns on both renderers.
- Meshes (and their instances, baked into world space), with per-corner normals and uvs (Mitsuba's
  bitmap row 0 is v = 0, warp_ibl's texture row 0 is v = 1: uvs are flipped). Sphere, Cube and Plane
  shapes map onto Mitsuba's sphere, cube and rectangle; other shapes and SDF solids are not converted
  (``Conversion.skipped`` lists them).
- Lights (``Scene.lights``), from ``warp_ibl.lights.records.pack_light``'s world-space record, so the units
  and the normalization by world area are warp_ibl's: a parallel distant light -> ``directional``
  (irradiance; Mitsuba's ``direction`` is where the light travels, UsdLux's -Z); a distant light with an
  angle -> ``directional`` with the cone's irradiance on a surface facing it (L pi sin^2 of the half-angle):
  exact for a diffuse surface that sees the whole cone, but it casts hard shadows, lights a surface the cone
  partly sets behind as if it did not, and is not seen by camera or mirror rays (``Conversion.approximated``
  says so); a sphere -> ``sphere`` shape with an ``area`` emitter; a point light (treatAsPoint) -> ``point``
  (intensity pi r^2 L); rect and disk -> ``rectangle`` / ``disk`` ([-1, 1]^2 and the unit disk in local XY,
  emitting on the side of their +Z normal, one-sided as UsdLux's: placed by a proper rotation that takes
  +Z to the light's -Z, as a mirror in ``to_world`` confuses Mitsuba's sides), a rect's colour map as the
  emitter's bitmap (times the radiance, turned to UsdLux's texture coordinates); cylinder -> ``cylinder``
  (open, from ``p0`` to ``p1`` along its local Z, emitting outward, like UsdLux's side-only cylinder along
  local X). Light shapes get a black BSDF: warp_ibl's area lights are opaque emitters that reflect nothing.
  A scene with lights and no dome gets no envmap (a black sky); with neither, the built-in sky.
- Materials: pure Lambert (specular workflow with a black specular colour) -> ``diffuse``; metallic 1 ->
  ``roughconductor`` (GGX, alpha = roughness^2, ``specular_reflectance`` = base colour, no complex
  Fresnel), or ``conductor`` when smooth; glass (transmission 1) -> ``dielectric`` / ``roughdielectric``
  (``int_ior`` = ior), a transmission between 0 and 1 -> ``blendbsdf`` of the opaque BSDF and the dielectric;
  anything else (a dielectric-coated diffuse) -> ``roughplastic`` / ``plastic``,
  blended with the conductor by metallic, its diffuse reflectance scaled (``plastic_diffuse_scale``) so that its
  diffuse white-sky albedo is warp_ibl's: Mitsuba's rough interface darkens the diffuse with alpha (the default
  floor, roughness 0.8, converted to half warp_ibl's albedo without it). Exact only for glass, a white (F = 1)
  mirror and, up to Smith G (Mitsuba: separable, warp_ibl: height-correlated), the white rough conductor;
  coloured metals differ by Schlick's grazing brightening, and warp_ibl's diffuse lobe is not Lambert (see the notes
  in docs/benchmarks.md). Opaque BSDFs are wrapped in ``twosided`` (warp_ibl's opaque BSDF is
  two-sided).
  The clear coat (``Material.coat``) is not mapped: Mitsuba's ``principled`` coat is Disney's (GTR1 with
  ``clearcoat_gloss``, a 0.25 weight), not a GGX lobe with IOR 1.5, and a ``blendbsdf`` weight cannot
  follow warp_ibl's angle-dependent attenuation 1 - coat F(cos_o) of the base; coated materials convert
  without their coat.
"""

from __future__ import annotations

import glob
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..lights.records import (
    KIND_CYLINDER,
    KIND_DELTA_DISTANT,
    KIND_DISK,
    KIND_DISTANT,
    KIND_POINT,
    KIND_RECT,
    KIND_SPHERE,
    pack_light,
)
from ..materials.preview_surface import material_to_record
from ..renderer.camera import film_window
from ..scene.description import Camera, Environment, Light, Material, Scene
from ..scene.errors import SceneError

# Where Debian's libllvm19 puts its library (Dr.Jit's LLVM backend crashes with the system LLVM 14/15).
LLVM19_CANDIDATES = (
    "/usr/lib/x86_64-linux-gnu/libLLVM-19.so",
    "/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1",
    "/usr/lib/llvm-19/lib/libLLVM-19.so",
    "/usr/lib/aarch64-linux-gnu/libLLVM-19.so",
)

_STATE: dict = {}
# Bumped whenever a conversion changes what Mitsuba renders, so cached Mitsuba references are not reused across it
# (scripts/bench_equal_time.py puts it into their cache keys).
CONVERSION_VERSION = 2  # 2: the plastic's diffuse reflectance scaled to warp_ibl's albedo


def find_libllvm19() -> str | None:
    """Path of libLLVM-19.so (DRJIT_LIBLLVM_PATH if already set to an existing file), or None."""
    env = os.environ.get("DRJIT_LIBLLVM_PATH")
    if env and Path(env).is_file():
        return env
    for p in LLVM19_CANDIDATES:
        if Path(p).is_file():
            return p
    hits = sorted(glob.glob("/usr/lib/*/libLLVM-19*.so*"))
    return hits[0] if hits else None


def setup_mitsuba(variant: str | None = None, verbose: bool = True):
    """Import Mitsuba and pick its variant once per process: ``(mitsuba module, variant name)``.

    ``llvm_ad_rgb`` (vectorized, multi-threaded) when libLLVM-19 is found, else ``scalar_rgb``. Raises
    ImportError when mitsuba is not installed (it is the optional ``bench`` extra).
    """
    if "mi" in _STATE:
        return _STATE["mi"], _STATE["variant"]
    llvm = find_libllvm19()
    if llvm:
        os.environ.setdefault("DRJIT_LIBLLVM_PATH", llvm)
    import mitsuba as mi

    chosen = variant or ("llvm_ad_rgb" if llvm and "llvm_ad_rgb" in mi.variants() else "scalar_rgb")
    mi.set_variant(chosen)
    if verbose:
        why = (
            f"libLLVM-19 at {llvm}" if chosen.startswith("llvm") else "libLLVM-19 not found (apt-get install libllvm19)"
        )
        print(f"mitsuba {mi.__version__}: variant {chosen} ({why})", flush=True)
    _STATE["mi"], _STATE["variant"] = mi, chosen
    return mi, chosen


# --- camera ---------------------------------------------------------------------------------------

# USD camera frame (right, up, back) -> Mitsuba's (left, up, forward).
USD_TO_MITSUBA_CAMERA = np.diag([-1.0, 1.0, -1.0, 1.0])


def camera_to_world(camera: Camera) -> np.ndarray:
    """Mitsuba sensor to_world (4x4, column vectors) for a USD camera, with the scale removed."""
    m = np.asarray(camera.world_from_camera, dtype=np.float64).copy()
    for k in range(3):  # Mitsuba's perspective sensor wants a rigid frame; the film window holds the zoom
        n = np.linalg.norm(m[:3, k])
        if n > 0:
            m[:3, k] /= n
    return m @ USD_TO_MITSUBA_CAMERA


def sensor_dict(camera: Camera, width: int, height: int, spp: int = 16, sampler: str = "independent") -> dict:
    """Mitsuba perspective sensor with the same conformed film window as warp_ibl's pinhole."""
    mi, _ = setup_mitsuba()
    win = film_window(camera, width, height)
    half_w = 0.5 * (win.right - win.left)
    fov_x = float(np.degrees(2.0 * np.arctan(half_w)))
    # The window centre in units of the film size. Mitsuba's x runs to the left, its y is up.
    cx = 0.5 * (win.left + win.right) / (win.right - win.left)
    cy = 0.5 * (win.bottom + win.top) / (win.top - win.bottom)
    return {
        "type": "perspective",
        "fov": fov_x,
        "fov_axis": "x",
        "principal_point_offset_x": float(cx),
        "principal_point_offset_y": float(-cy),
        "near_clip": 1e-3,
        "far_clip": 1e7,
        "to_world": mi.ScalarTransform4f(camera_to_world(camera)),
        "film": {
            "type": "hdrfilm",
            "width": int(width),
            "height": int(height),
            "rfilter": {"type": "box"},  # warp_ibl: one uniform jittered sample per pixel per pass
            "pixel_format": "rgb",
        },
        "sampler": {"type": sampler, "sample_count": int(spp)},
    }


# --- environment ----------------------------------------------------------------------------------


def sanitized_env_image(env: Environment) -> np.ndarray:
    """The environment's radiance (image * scale) with NaN/Inf/negative texels set to 0, as warp_ibl does."""
    img = np.asarray(env.image, dtype=np.float32)[..., :3]
    img = np.where(np.isfinite(img), img, 0.0)
    img = np.maximum(img, 0.0) * np.asarray(env.scale, dtype=np.float32)
    return np.ascontiguousarray(img.astype(np.float32))


def environment_for_mitsuba(env: Environment, upsample: int = 2) -> np.ndarray:
    """Resample a USD lat-long map onto Mitsuba's envmap grid so its bilinear lookup matches warp_ibl's
    nearest-texel one except within half a fine texel of each texel edge.

    Mitsuba reads column i at u = (i + 0.5) / W' (as USD does) but row j at v = j / (H' - 1), rows on the
    poles. With W' = k W, the midpoints between Mitsuba's columns fall on the USD texel edges. With
    H' = k H + 1, every k-th Mitsuba row falls exactly on a USD row edge and takes the mean of the two
    rows it separates, so the bilinear ramp is centred on the edge and no solid angle moves between
    rows (a polar-cap sun keeps its energy).
    """
    img = sanitized_env_image(env)
    h, w = img.shape[:2]
    k = max(1, int(upsample))
    u = (np.arange(k * w) + 0.5) / (k * w)
    cols = np.minimum((u * w).astype(np.int64), w - 1)
    j = np.arange(k * h + 1)
    below = np.minimum(j // k, h - 1)  # the USD row that Mitsuba row j lies in (or starts)
    above = np.clip((j - 1) // k, 0, h - 1)  # the USD row that ends at Mitsuba row j, when j is on an edge
    on_edge = (j % k == 0) & (j > 0) & (j < k * h)
    rows = img[:, cols]
    out = np.where(on_edge[:, None, None], 0.5 * (rows[below] + rows[above]), rows[below])
    return np.ascontiguousarray(out.astype(np.float32))


def emitter_dict(env: Environment, upsample: int = 2) -> dict:
    mi, _ = setup_mitsuba()
    from warp_ibl.lights.envmap import rotation_part

    rot = np.eye(4)
    rot[:3, :3] = rotation_part(env.world_from_dome)  # as warp_ibl: scale and shear do not turn directions
    return {
        "type": "envmap",
        "bitmap": mi.Bitmap(environment_for_mitsuba(env, upsample)),
        "to_world": mi.ScalarTransform4f(rot),
    }


# --- materials ------------------------------------------------------------------------------------

ALPHA_DELTA = 1.0e-3  # warp_ibl.materials.bsdf.ALPHA_DELTA: below it a lobe is a delta lobe


def _alpha(roughness: float) -> float:
    r = min(max(float(roughness), 0.0), 1.0)
    return r * r


def _rgb(c) -> list[float]:
    return [min(max(float(x), 0.0), 1.0) if np.isfinite(x) else 0.0 for x in c]


def texture_rgb(scene: Scene, index: int) -> np.ndarray:
    """Scene.textures[index] as warp_ibl reads its colour: (H, W, 3) float32, one or two channels as grey
    (UsdUVTexture's expansion), NaN/Inf as 0."""
    img = np.asarray(scene.textures[index].image, dtype=np.float32)
    if img.ndim == 2:
        img = img[:, :, None]
    if img.shape[2] < 3:
        img = np.repeat(img[:, :, :1], 3, axis=2)
    return np.ascontiguousarray(np.nan_to_num(img[:, :, :3], nan=0.0, posinf=0.0, neginf=0.0))


def _bitmap_dict(img: np.ndarray) -> dict:
    mi, _ = setup_mitsuba()
    bitmap = mi.Bitmap(np.ascontiguousarray(img, dtype=np.float32))
    return {"type": "bitmap", "bitmap": bitmap, "raw": True, "filter_type": "bilinear", "wrap_mode": "repeat"}


def _texture_dict(scene: Scene, index: int, fallback) -> dict | list:
    """A Mitsuba bitmap texture for Scene.textures[index] (linear data, repeat wrap), or the constant."""
    if index < 0 or index >= len(scene.textures):
        return {"type": "rgb", "value": _rgb(fallback)}
    return _bitmap_dict(texture_rgb(scene, index))


def _gauss_legendre01(n: int) -> tuple[np.ndarray, np.ndarray]:
    x, w = np.polynomial.legendre.leggauss(n)
    return 0.5 * (x + 1.0), 0.5 * w


def warp_diffuse_albedo(mat: Material) -> np.ndarray:
    """White-sky albedo (cosine-weighted mean over incident directions) of warp_ibl's diffuse lobe per unit base
    colour, per channel: (1 - F0) [t (28/23) (2 int_0^1 AS(mu) mu dmu)^2 + (1 - t)], with AS(mu) = 1 - (1 - mu/2)^5,
    t = F90 = saturate(50 max F0) (warp_ibl.materials.bsdf, opaque_eval_pdf_local); metallic is applied apart."""
    if mat.use_specular_workflow:
        f0 = np.clip(np.asarray(_rgb(mat.specular_color), np.float64), 0.0, 1.0)
    else:
        r = (float(mat.ior) - 1.0) / max(float(mat.ior) + 1.0, 1e-6)
        f0 = np.full(3, r * r)
    t = min(max(50.0 * float(f0.max()), 0.0), 1.0)
    mu, w = _gauss_legendre01(64)
    shaped = 28.0 / 23.0 * (2.0 * np.sum(w * (1.0 - (1.0 - 0.5 * mu) ** 5) * mu)) ** 2
    return (1.0 - f0) * (t * shaped + (1.0 - t))


_PLASTIC_ALBEDO: dict = {}


def mitsuba_plastic_diffuse_albedo(alpha: float, ior: float, smooth: bool) -> float:
    """White-sky albedo of the diffuse part of Mitsuba's ``plastic`` / ``roughplastic`` (GGX alpha, int_ior ior,
    nonlinear off) per unit diffuse reflectance: the eval of reflectance 1 less that of reflectance 0 (the
    specular lobe; the smooth plastic's delta lobe is not in eval), integrated by Gauss-Legendre quadrature over
    both hemispheres. Mitsuba's own numbers: its rough interface's transmittance tables make this fall with
    alpha (0.44 at alpha 0.64 and ior 1.5, 0.99 when smooth)."""
    key = (round(float(alpha), 6), round(float(ior), 6), bool(smooth))
    if key in _PLASTIC_ALBEDO:
        return _PLASTIC_ALBEDO[key]
    mi, variant = setup_mitsuba(verbose=False)
    mu, w = _gauss_legendre01(24)
    n_phi = 24
    phi = (np.arange(n_phi) + 0.5) * (2.0 * np.pi / n_phi)
    mo, mi_, ph = (a.ravel() for a in np.meshgrid(mu, mu, phi, indexing="ij"))
    wts = np.meshgrid(w, w, np.full(n_phi, 2.0 * np.pi / n_phi), indexing="ij")
    weight = (wts[0] * wts[1] * wts[2]).ravel()
    so, si_ = np.sqrt(1.0 - mo * mo), np.sqrt(1.0 - mi_ * mi_)
    wo = np.stack([so, np.zeros_like(so), mo], 1)
    wi = np.stack([si_ * np.cos(ph), si_ * np.sin(ph), mi_], 1)
    evals = []
    for refl in (1.0, 0.0):
        d = {"type": "plastic" if smooth else "roughplastic", "int_ior": float(ior), "ext_ior": 1.0,
             "nonlinear": False, "diffuse_reflectance": {"type": "rgb", "value": [refl] * 3}}  # fmt: skip
        if not smooth:
            d.update(distribution="ggx", alpha=float(alpha))
        evals.append(_bsdf_eval_local(mi, variant, mi.load_dict(d), wo, wi))
    # white-sky albedo = (1/pi) int int f cos_i cos_o dw_i dw_o; Mitsuba's eval holds f cos_o (its wo is our wi).
    # By symmetry in phi_o, (1/pi) 2 pi sum over (mu_o, mu_i, phi_i) of (f cos_i) cos_o.
    value = float(2.0 * np.sum((evals[0] - evals[1]) * mo * weight))
    _PLASTIC_ALBEDO[key] = value
    return value


def _bsdf_eval_local(mi, variant: str, bsdf, wo: np.ndarray, wi: np.ndarray) -> np.ndarray:
    """Mitsuba ``bsdf.eval`` (green channel) in the local frame: its si.wi is our wo (towards the viewer), its
    wo our wi (towards the light)."""
    if variant.startswith("scalar"):
        out = np.empty(len(wo))
        ctx = mi.BSDFContext()
        for k in range(len(wo)):
            si = mi.SurfaceInteraction3f()
            si.wi = mi.Vector3f(*(float(c) for c in wo[k]))
            si.sh_frame = mi.Frame3f(mi.Vector3f(0.0, 0.0, 1.0))
            out[k] = float(np.asarray(bsdf.eval(ctx, si, mi.Vector3f(*(float(c) for c in wi[k])))).reshape(-1)[1])
        return out
    import drjit as dr

    si = dr.zeros(mi.SurfaceInteraction3f, len(wo))
    si.wi = mi.Vector3f(*wo.T.astype(np.float32))
    si.sh_frame = mi.Frame3f(mi.Vector3f(0.0, 0.0, 1.0))
    val = bsdf.eval(mi.BSDFContext(), si, mi.Vector3f(*wi.T.astype(np.float32)))
    return np.asarray(val, dtype=np.float64).reshape(3, -1)[1]


def plastic_diffuse_scale(mat: Material, alpha: float, ior: float) -> np.ndarray:
    """Per channel, the factor on the base colour that makes Mitsuba's plastic's diffuse white-sky albedo warp_ibl's
    (warp_diffuse_albedo over mitsuba_plastic_diffuse_albedo). Without it the default scene's floor (base 0.45,
    roughness 0.8) converted to a roughplastic of albedo 0.22 against warp_ibl's 0.44 at normal incidence. The
    angular shapes still differ (Mitsuba: the rough interface's transmittances; warp_ibl: Ashikhmin-Shirley's
    coupled factors); docs/bench/fireflies.md measures what is left."""
    smooth = alpha < ALPHA_DELTA
    return warp_diffuse_albedo(mat) / max(mitsuba_plastic_diffuse_albedo(alpha, ior, smooth), 1e-6)


def _scaled_texture_dict(scene: Scene, index: int, fallback, scale) -> dict:
    """The base colour (texture or constant) times ``scale`` per channel, as a raw bitmap (Mitsuba refuses an
    ``rgb`` reflectance above 1, which the scale can make)."""
    if index < 0 or index >= len(scene.textures):
        img = np.asarray(_rgb(fallback), np.float32).reshape(1, 1, 3)
    else:
        img = texture_rgb(scene, index)
    return _bitmap_dict(img * np.asarray(scale, np.float32))


def material_kind(mat: Material) -> str:
    """How a material maps: 'lambert', 'conductor', 'dielectric', or 'coated' (approximated by roughplastic).

    'dielectric' is what the kernels make glass (``transmission`` 1; ``material_to_record(mat).dielectric``); a
    transmission between 0 and 1 blends the opaque kind with the dielectric (``bsdf_dict``)."""
    if material_to_record(mat).dielectric:
        return "dielectric"
    if mat.use_specular_workflow:
        return "lambert" if max(_rgb(mat.specular_color)) <= 0.0 else "coated"
    if float(mat.metallic) >= 1.0:
        return "conductor"
    return "coated"


def bsdf_dict(mat: Material, scene: Scene | None = None) -> dict:
    """The Mitsuba BSDF closest to a UsdPreviewSurface description (see the module docstring)."""
    scene = scene or Scene()
    kind = material_kind(mat)
    alpha = _alpha(mat.roughness)
    smooth = alpha < ALPHA_DELTA
    base = _texture_dict(scene, mat.diffuse_texture, mat.diffuse_color)
    ior = min(max(float(mat.ior), 1.0001), 4.0)
    glass = {"type": "dielectric" if smooth else "roughdielectric", "int_ior": ior, "ext_ior": 1.0}
    if not smooth:
        glass.update(distribution="ggx", alpha=alpha)
    if kind == "dielectric":
        return glass
    opaque = _opaque_bsdf(mat, kind, base, alpha, smooth, ior, scene)
    transmission = min(max(float(mat.transmission), 0.0), 1.0)
    if transmission <= 0.0:
        return opaque
    # The glass lobe picked with probability ``transmission`` (warp_ibl) is Mitsuba's blend of the two BSDFs.
    return {"type": "blendbsdf", "weight": transmission, "bsdf_0": opaque, "bsdf_1": glass}


def _opaque_bsdf(mat: Material, kind: str, base, alpha: float, smooth: bool, ior: float, scene: Scene) -> dict:
    """The opaque part of a material: Lambert, conductor, or a coated diffuse blended with the conductor."""
    if kind == "lambert":
        return {"type": "twosided", "bsdf": {"type": "diffuse", "reflectance": base}}
    conductor = {"type": "conductor" if smooth else "roughconductor", "material": "none", "specular_reflectance": base}
    if not smooth:
        conductor.update(distribution="ggx", alpha=alpha)
    if kind == "conductor":
        return {"type": "twosided", "bsdf": conductor}
    plastic = {
        "type": "plastic" if smooth else "roughplastic",
        "int_ior": ior,
        "ext_ior": 1.0,
        "diffuse_reflectance": base,
        "nonlinear": False,
    }
    if not smooth:
        plastic.update(distribution="ggx", alpha=alpha)
    # The diffuse reflectance that gives Mitsuba's plastic warp_ibl's diffuse albedo (see plastic_diffuse_scale).
    scale = plastic_diffuse_scale(mat, alpha, ior)
    plastic["diffuse_reflectance"] = _scaled_texture_dict(scene, mat.diffuse_texture, mat.diffuse_color, scale)
    if mat.use_specular_workflow:
        plastic["specular_reflectance"] = {"type": "rgb", "value": _rgb(mat.specular_color)}
    metallic = min(max(float(mat.metallic), 0.0), 1.0)
    if mat.use_specular_workflow or metallic <= 0.0:
        return {"type": "twosided", "bsdf": plastic}
    return {
        "type": "twosided",
        "bsdf": {"type": "blendbsdf", "weight": metallic, "bsdf_0": plastic, "bsdf_1": conductor},
    }


# --- geometry -------------------------------------------------------------------------------------


def _mesh_object(name: str, positions, normals, uvs, bsdf):
    """A Mitsuba Mesh with unshared vertices (three per triangle), so per-corner normals/uvs carry over."""
    mi, _ = setup_mitsuba()
    n_tri = len(positions) // 3
    props = mi.Properties()
    props["bsdf"] = mi.load_dict(bsdf)
    mesh = mi.Mesh(
        name, len(positions), n_tri, props=props, has_vertex_normals=True, has_vertex_texcoords=uvs is not None
    )
    params = mi.traverse(mesh)

    def put(key, values):  # the buffer's own type: mi.Float is a Python float in scalar variants
        params[key] = type(params[key])(np.ascontiguousarray(values).ravel())

    put("vertex_positions", np.asarray(positions, np.float32))
    put("faces", np.arange(3 * n_tri, dtype=np.uint32))
    put("vertex_normals", np.asarray(normals, np.float32))
    if uvs is not None:
        put("vertex_texcoords", np.asarray(uvs, np.float32))
    params.update()
    return mesh


def _safe_unit(v: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=1, keepdims=True)
    ok = (n > 1e-20) & np.isfinite(n)
    return np.where(ok, v / np.where(ok, n, 1.0), fallback)


def mesh_instance_objects(scene: Scene) -> list:
    """One Mitsuba mesh per (instance, material) with the instance transform baked into the vertices."""
    out = []
    for k, inst in enumerate(scene.instances):
        mesh = scene.meshes[inst.mesh]
        m = np.asarray(inst.world_from_object, dtype=np.float64)
        tris = np.asarray(mesh.triangles, dtype=np.int64)
        pts = np.asarray(mesh.points, dtype=np.float64)
        corners = pts[tris.reshape(-1)]
        world = corners @ m[:3, :3].T + m[:3, 3]
        normal_m = np.linalg.inv(m[:3, :3]).T
        geo = np.cross(corners[1::3] - corners[0::3], corners[2::3] - corners[0::3]) @ normal_m.T
        geo = np.repeat(_safe_unit(geo, np.array([0.0, 1.0, 0.0])), 3, axis=0)
        normals = _safe_unit(np.asarray(mesh.corner_normals, np.float64) @ normal_m.T, geo)
        uvs = None
        if mesh.corner_uvs is not None:
            uvs = np.asarray(mesh.corner_uvs, np.float64).copy()
            uvs[:, 1] = 1.0 - uvs[:, 1]  # warp_ibl/USD: v = 1 is image row 0; Mitsuba: v = 0 is row 0
        if mesh.triangle_materials is not None:
            tri_mat = np.where(mesh.triangle_materials >= 0, mesh.triangle_materials, inst.material)
        else:
            tri_mat = np.full(len(tris), inst.material)
        for mat_index in np.unique(tri_mat):
            sel = np.repeat(tri_mat == mat_index, 3)
            mat = scene.materials[int(mat_index)] if 0 <= mat_index < len(scene.materials) else Material()
            out.append(
                _mesh_object(
                    f"mesh{k}_{int(mat_index)}",
                    world[sel],
                    normals[sel],
                    None if uvs is None else uvs[sel],
                    bsdf_dict(mat, scene),
                )
            )
    return out


_AXIS_FROM_Z = {  # rotation taking +Z (Mitsuba's rectangle normal / cylinder axis) to the USD axis
    "X": np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]),
    "Y": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]),
    "Z": np.eye(3),
}


def shape_dict(shape, scene: Scene) -> dict | None:
    """Mitsuba dict of an implicit gprim (sphere, cube, plane), or None when it has no exact peer."""
    mi, _ = setup_mitsuba()
    mat = scene.materials[shape.material] if 0 <= shape.material < len(scene.materials) else Material()
    m = np.asarray(shape.world_from_object, dtype=np.float64)
    local = np.eye(4)
    if shape.kind == "sphere":
        local[:3, :3] *= float(shape.radius)
        kind = "sphere"
    elif shape.kind == "cube":
        local[:3, :3] *= 0.5 * float(shape.size)
        kind = "cube"
    elif shape.kind == "plane":
        # USD Plane: width along the first in-plane axis, length along the second, normal = axis.
        rot = _AXIS_FROM_Z[shape.axis]
        local[:3, :3] = rot @ np.diag([0.5 * float(shape.width), 0.5 * float(shape.length), 1.0])
        kind = "rectangle"
    else:
        return None
    return {"type": kind, "to_world": mi.ScalarTransform4f(m @ local), "bsdf": bsdf_dict(mat, scene)}


# --- lights ---------------------------------------------------------------------------------------

BLACK_BSDF = {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.0, 0.0, 0.0]}}
CONE_APPROXIMATION = (
    "a directional light with the cone's irradiance (hard shadows, exact only where the whole cone is above the "
    "horizon, not seen by camera or mirror rays)"
)


def _v(x) -> np.ndarray:
    return np.asarray(x, dtype=np.float64).reshape(3)


def _floats(x) -> list[float]:
    return [float(c) for c in _v(x)]


def _spectrum(value) -> dict:
    return {"type": "rgb", "value": _floats(value)}


def _planar_to_world(rec) -> tuple[np.ndarray, bool]:
    """Mitsuba rectangle/disk ``to_world`` for a rect or disk record, and whether its local y is -axis_v.

    Columns: local x -> axis_u, local y -> +-axis_v, local z -> the emission normal; the sign of y is the
    one that keeps the matrix a rotation times a scale (positive determinant)."""
    u, v, n = _v(rec.axis_u), _v(rec.axis_v), _v(rec.normal)
    flipped = float(np.cross(u, v) @ n) < 0.0  # as for every light whose transform keeps handedness
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = u, -v if flipped else v, n, _v(rec.center)
    return m, flipped


def light_dict(light: Light, scene: Scene) -> tuple[dict | None, str | None]:
    """The Mitsuba emitter (or emitting shape) of one UsdLux light and what it approximates, if anything
    (see the module docstring); ``(None, None)`` for a light that emits nothing (warp_ibl ignores it too).
    Raises ``SceneError`` where warp_ibl's renderer would."""
    mi, _ = setup_mitsuba()
    packed = pack_light(light, len(scene.textures))
    if packed is None:
        return None, None
    rec, kind = packed.record, packed.kind
    radiance = _v(rec.radiance)
    if kind in (KIND_DELTA_DISTANT, KIND_DISTANT):
        irradiance = radiance
        if kind == KIND_DISTANT:  # radiance L over a cone of half-angle t: E = L pi sin^2 t on a facing surface
            omc = float(rec.one_minus_cos)
            irradiance = radiance * np.pi * (omc * (2.0 - omc) if float(rec.cos_max) > 0.0 else 1.0)
        d = {
            "type": "directional",
            "direction": _floats(-_v(rec.normal)),
            "irradiance": _spectrum(irradiance),
        }
        return d, CONE_APPROXIMATION if kind == KIND_DISTANT else None
    if kind == KIND_POINT:
        return {"type": "point", "position": _floats(rec.center), "intensity": _spectrum(radiance)}, None
    emitter = {"type": "area", "radiance": _spectrum(radiance)}
    if kind == KIND_SPHERE:
        shape = {"type": "sphere", "center": _floats(rec.center), "radius": float(rec.radius)}
    elif kind in (KIND_RECT, KIND_DISK):
        m, flipped = _planar_to_world(rec)
        shape = {"type": "rectangle" if kind == KIND_RECT else "disk", "to_world": mi.ScalarTransform4f(m)}
        if int(rec.texture) >= 0:
            # warp_ibl reads column (1 - a) / 2 and row (1 + b) / 2 from the top; Mitsuba u = (1 + x) / 2 and
            # v = (1 + y) / 2 from the top with x = a, y = -+b: the map turns accordingly.
            img = texture_rgb(scene, int(rec.texture))[:: -1 if flipped else 1, ::-1]
            emitter["radiance"] = _bitmap_dict(img * radiance.astype(np.float32))
    elif kind == KIND_CYLINDER:
        c, half = _v(rec.center), _v(rec.axis_u)
        shape = {"type": "cylinder", "p0": _floats(c - half), "p1": _floats(c + half), "radius": float(rec.radius)}
    else:
        raise SceneError(f"light kind {kind} has no Mitsuba mapping", prim=light.name)
    shape.update(emitter=emitter, bsdf=BLACK_BSDF)
    return shape, None


# --- the whole scene ------------------------------------------------------------------------------


@dataclass
class Conversion:
    """A Mitsuba scene built from a warp_ibl Scene, with what could not be converted."""

    scene: object  # mitsuba.Scene
    variant: str
    width: int
    height: int
    skipped: list[str] = field(default_factory=list)
    material_kinds: dict = field(default_factory=dict)
    approximated: list[str] = field(default_factory=list)  # what converted only approximately (distant cones)
    build_seconds: float = 0.0


def scene_dict(
    scene: Scene,
    camera: Camera,
    width: int,
    height: int,
    max_depth: int = 8,
    env_upsample: int = 2,
    environment: Environment | None = None,
    sampler: str = "independent",
) -> tuple[dict, list[str]]:
    """The Mitsuba scene dict (meshes as ready Mitsuba objects), the names of what was skipped and notes on
    what was approximated."""
    d = {
        "type": "scene",
        # Mitsuba's max_depth counts path segments like warp_ibl's; its default rr_depth (5 interactions) is
        # warp_ibl's RR_START.
        "integrator": {"type": "path", "max_depth": int(max_depth), "hide_emitters": False},
        "sensor": sensor_dict(camera, width, height, sampler=sampler),
    }
    env = environment or scene.environment
    if env is None and not scene.lights:  # warp_ibl's rule: the built-in sky lights a scene without lights
        from warp_ibl.lights.default_env import make_default_environment

        env = make_default_environment()
    if env is not None:
        d["emitter"] = emitter_dict(env, env_upsample)
    skipped, approximated = [], []
    for i, light in enumerate(scene.lights):
        label = f"light {light.name or i} ({light.kind})"
        try:
            emitter, note = light_dict(light, scene)
        except SceneError as e:
            skipped.append(f"{label}: {e}")
            continue
        if emitter is not None:
            d[f"light_{i}"] = emitter
        if note:
            approximated.append(f"{label}: {note}")
    for i, obj in enumerate(mesh_instance_objects(scene)):
        d[f"mesh_{i}"] = obj
    for i, shape in enumerate(scene.shapes):
        s = shape_dict(shape, scene)
        if s is None:
            skipped.append(f"shape {shape.name or i} ({shape.kind})")
        else:
            d[f"shape_{i}"] = s
    for i, solid in enumerate(scene.sdf_solids):
        skipped.append(f"sdf solid {solid.name or i}")
    return d, skipped, approximated


def scene_to_mitsuba(
    scene: Scene,
    camera: Camera,
    width: int,
    height: int,
    max_depth: int = 8,
    env_upsample: int = 2,
    environment: Environment | None = None,
    sampler: str = "independent",
) -> Conversion:
    """Build the Mitsuba scene (camera: the one warp_ibl renders with, e.g. ``PreparedScene.camera``;
    ``sampler``: a Mitsuba sampler plugin, e.g. independent, stratified, multijitter, orthogonal, ldsampler)."""
    mi, variant = setup_mitsuba()
    t0 = time.perf_counter()
    d, skipped, approximated = scene_dict(scene, camera, width, height, max_depth, env_upsample, environment, sampler)
    ms = mi.load_dict(d)
    kinds = {m.name: material_kind(m) for m in scene.materials}
    return Conversion(ms, variant, width, height, skipped, kinds, approximated, time.perf_counter() - t0)


def render_mitsuba(conv: Conversion, spp: int, seed: int = 0, chunk: int = 64) -> tuple[np.ndarray, float]:
    """Render ``spp`` samples per pixel (in chunks of ``chunk``, each its own seed, averaged with equal
    weights by sample count so memory stays bounded). Returns the (H, W, 3) float32 image and seconds."""
    mi, _ = setup_mitsuba()
    import drjit as dr

    acc = np.zeros((conv.height, conv.width, 3), np.float64)
    done = 0
    t0 = time.perf_counter()
    k = 0
    while done < spp:
        n = min(chunk, spp - done)
        img = mi.render(conv.scene, spp=n, seed=(seed * 1_000_003 + k) & 0x7FFFFFFF)
        acc += np.asarray(img, dtype=np.float64)[..., :3] * n
        done += n
        k += 1
    dr.sync_thread()
    return (acc / max(done, 1)).astype(np.float32), time.perf_counter() - t0


def envmap_eval(env: Environment, dirs: np.ndarray, upsample: int = 2) -> np.ndarray:
    """Radiance Mitsuba's envmap emitter (built by ``emitter_dict``) returns for world directions (n, 3)."""
    mi, variant = setup_mitsuba()
    emitter = mi.load_dict(emitter_dict(env, upsample))
    dirs = np.asarray(dirs, dtype=np.float64)
    if variant.startswith("scalar"):
        out = []
        for d in dirs:
            si = mi.SurfaceInteraction3f()
            si.wi = mi.Vector3f(*(-d))  # Mitsuba looks the emitter up in direction -wi
            out.append(np.asarray(emitter.eval(si), dtype=np.float64).reshape(-1)[:3])
        return np.array(out)
    import drjit as dr

    si = dr.zeros(mi.SurfaceInteraction3f, len(dirs))
    si.wi = mi.Vector3f(*(-dirs.T.astype(np.float32)))
    val = np.asarray(emitter.eval(si), dtype=np.float64)  # Dr.Jit colour arrays are (3, n)
    return np.ascontiguousarray(np.broadcast_to(val.reshape(3, -1), (3, len(dirs))).T)
