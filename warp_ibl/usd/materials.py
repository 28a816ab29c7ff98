"""UsdShade materials (UsdPreviewSurface + UsdUVTexture + UsdPrimvarReader) -> ``Material`` / ``Texture``.

One ``Material`` per USD material (deduplicated by prim path; a material whose inputs read a gprim primvar,
like the Teapot's ``displayColor`` reader, gets one ``Material`` per distinct value read). Texture files
are read once. Unauthored inputs take their defaults from the Sdr node definition of UsdPreviewSurface /
UsdUVTexture, so they follow the spec (openusd.org/release/spec_usdpreviewsurface.html).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import astuple
from functools import cache

import numpy as np
from pxr import Sdf, Sdr, Usd, UsdGeom, UsdShade

from ..images import expand_channels, read_image
from ..lights.default_env import image_problem
from ..scene.description import Material, Scene, Texture
from ..scene.errors import SceneError
from .support import IGNORED_SURFACE_INPUTS, warning
from .values import attribute_file, prim_file, vector, where

_DEFAULT_TIME = Usd.TimeCode.Default()

# Fallbacks if the Sdr registry has no UsdPreviewSurface/UsdUVTexture node (the spec's defaults).
_SPEC_DEFAULTS = {
    "UsdPreviewSurface": {
        "diffuseColor": (0.18, 0.18, 0.18),
        "emissiveColor": (0.0, 0.0, 0.0),
        "useSpecularWorkflow": 0,
        "specularColor": (0.0, 0.0, 0.0),
        "metallic": 0.0,
        "roughness": 0.5,
        "ior": 1.5,
        "opacity": 1.0,
    },
    "UsdUVTexture": {
        "fallback": (0.0, 0.0, 0.0, 1.0),
        "scale": (1.0, 1.0, 1.0, 1.0),
        "bias": (0.0, 0.0, 0.0, 0.0),
        "sourceColorSpace": "auto",
    },
}

_CHANNELS = {"r": 0, "g": 1, "b": 2, "a": 3}
_PRIMVAR_READERS = (
    "UsdPrimvarReader_float",
    "UsdPrimvarReader_float2",
    "UsdPrimvarReader_float3",
    "UsdPrimvarReader_float4",
    "UsdPrimvarReader_int",
    "UsdPrimvarReader_normal",
    "UsdPrimvarReader_point",
    "UsdPrimvarReader_vector",
)


@cache
def _sdr_default(node_id: str, name: str):
    """Default of an input of a shader node, from Sdr (falls back to the spec table)."""
    node = Sdr.Registry().GetShaderNodeByIdentifier(node_id)
    inp = node.GetShaderInput(name) if node else None
    value = inp.GetDefaultValue() if inp else None
    if value is None:
        value = _SPEC_DEFAULTS.get(node_id, {}).get(name)
    return value


def asset_file(attr: Usd.Attribute, value: Sdf.AssetPath, time=_DEFAULT_TIME) -> tuple[str, str]:
    """(resolved path or "", the path as authored made absolute against the authoring layer) of an asset value."""
    resolved = value.resolvedPath or ""
    authored = value.path
    layer_file = attribute_file(attr, time)
    try:
        stack = attr.GetPropertyStack(time)
        if stack and authored:
            authored = stack[0].layer.ComputeAbsolutePath(authored)
    except Exception:
        pass
    return resolved, authored or layer_file


def _finite_tuple(value, n: int, at: dict) -> tuple[float, ...]:
    """A value (scalar or Gf vector) as an n-tuple of floats (a scalar repeated, a short vector padded with 1);
    NaN/Inf or a value that is not numbers -> SceneError at ``at`` (``SceneError`` keywords)."""
    vals = vector(value, at)
    vals = vals * n if len(vals) == 1 else (vals + (1.0,) * n)[:n]
    if not all(math.isfinite(v) for v in vals):
        raise SceneError(f"value {vals} is not finite", **at)
    return vals


class MaterialReader:
    """Turns bound USD materials into indices into ``scene.materials`` (creating them once).

    ``warn(kind, prim_path)`` collects warnings by kind (the loader reports each kind once); every kind's text
    comes from ``support.warning``.
    """

    def __init__(self, scene: Scene, warn: Callable[[str, str], None], time=_DEFAULT_TIME):
        self.scene = scene
        self.warn = warn
        self.time = time
        self._static: dict[str, int] = {}  # material path -> index (material reads no gprim primvar)
        self._varying: set[str] = set()  # material paths whose values depend on the gprim
        self._by_value: dict[tuple, int] = {}  # (path, astuple(material)) -> index
        self._display: dict[tuple, int] = {}  # displayColor -> index (gprims without material)
        self._textures: dict[tuple, int] = {}  # (file, linearize, scale, bias) -> texture index
        self._images: dict[tuple, np.ndarray] = {}  # (file, linearize) -> decoded image (read once)
        self._unreadable: dict[str, str] = {}  # image file -> why it cannot be read (tried once)
        self._uv_names: dict[str, str | None] = {}
        self._unusable: set[str] = set()  # materials without a UsdPreviewSurface
        self._means: dict[int, np.ndarray] = {}  # texture index -> per-channel mean

    # ---- binding -------------------------------------------------------------------------------------------
    @staticmethod
    def bound_material(prim: Usd.Prim) -> UsdShade.Material | None:
        """The material bound to ``prim`` (``full`` purpose, falling back to all-purpose; inherited bindings)."""
        material, _rel = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial(UsdShade.Tokens.full)
        return material if material and material.GetPrim().IsValid() else None

    def index_for(self, gprim: Usd.Prim, material: UsdShade.Material | None = None) -> int:
        """Index into ``scene.materials`` for a gprim: its bound (or the given) material, else displayColor."""
        if material is None:
            material = self.bound_material(gprim)
        if material is None:
            return self._display_color_material(gprim)
        path = str(material.GetPath())
        if path in self._static:
            return self._static[path]
        if path in self._unusable or self._surface(material) is None:
            self._unusable.add(path)  # like Hydra: a material we cannot read falls back to displayColor
            return self._display_color_material(gprim)
        mat, reads_primvars = self._build(material, gprim)
        if not reads_primvars:
            index = self.scene.add_material(mat)
            self._static[path] = index
            return index
        key = (path, astuple(mat))
        if key not in self._by_value:
            self._by_value[key] = self.scene.add_material(mat)
        return self._by_value[key]

    def uv_primvar(self, material: UsdShade.Material | None) -> str | None:
        """The primvar name the material's textures read their st from (None when it uses no texture)."""
        if material is None:
            return None
        path = str(material.GetPath())
        if path not in self._uv_names:
            self._uv_names[path] = None
            shader = self._surface(material, warn=False)
            if shader is not None:
                for name in ("diffuseColor", "roughness", "metallic"):
                    src = self._source(shader, name)
                    if src[0] == "output" and src[1].GetShaderId() == "UsdUVTexture":
                        self._uv_names[path] = self._st_varname(src[1])
                        break
        return self._uv_names[path]

    # ---- displayColor fallback ------------------------------------------------------------------------------
    def _primvar_first(self, gprim: Usd.Prim, name: str):
        """First value of a gprim primvar (the constant value when constant), or None."""
        pv = UsdGeom.PrimvarsAPI(gprim).GetPrimvar(name)
        if not pv or not pv.HasAuthoredValue():
            return None
        values = pv.ComputeFlattened(self.time)
        if values is None or len(values) == 0:
            return None
        if pv.GetInterpolation() != UsdGeom.Tokens.constant and len(values) > 1:
            self.warn(warning("varying-primvar", name=name), str(gprim.GetPath()))
        return values[0]

    def _display_color_material(self, gprim: Usd.Prim) -> int:
        value = self._primvar_first(gprim, "displayColor")
        if value is None:
            return 0  # Scene.materials[0]: the default grey
        color = _finite_tuple(value, 3, where(gprim, "primvars:displayColor", self.time))
        color = tuple(max(c, 0.0) for c in color)
        if color not in self._display:
            self._display[color] = self.scene.add_material(Material(name=f"displayColor{color}", diffuse_color=color))
        return self._display[color]

    # ---- network traversal ----------------------------------------------------------------------------------
    def _surface(self, material: UsdShade.Material, warn: bool = True) -> UsdShade.Shader | None:
        shader, _name, _type = material.ComputeSurfaceSource()
        if shader and shader.GetPrim().IsValid():
            shader_id = shader.GetShaderId()
            if shader_id == "UsdPreviewSurface":
                return shader
            if warn:
                shader_name = shader_id or "(no info:id)"
                self.warn(warning("surface-shader", shader=shader_name), str(material.GetPath()))
            return None
        if warn:
            contexts = [o.GetBaseName() for o in material.GetSurfaceOutputs()]
            what = ", ".join(contexts) or "none"
            self.warn(warning("no-surface", outputs=what), str(material.GetPath()))
        return None

    def _source(self, shader: UsdShade.Shader, name: str):
        """Where an input's value comes from: ("output", shader, output name) or ("value", v, attr) or ("none",)."""
        inp = shader.GetInput(name)
        if not inp:
            return ("none",)
        attrs = inp.GetValueProducingAttributes(False)
        if not attrs:
            return ("none",)
        attr = attrs[0]
        base, kind = UsdShade.Utils.GetBaseNameAndType(attr.GetName())
        if kind == UsdShade.AttributeType.Output:
            return ("output", UsdShade.Shader(attr.GetPrim()), str(base))
        value = attr.Get(self.time)
        if value is None:
            return ("none",)
        return ("value", value, attr)

    def _value(self, shader: UsdShade.Shader, node_id: str, name: str):
        """Authored (or connected-interface) value of an input, else its Sdr default."""
        src = self._source(shader, name)
        if src[0] == "value":
            return src[1]
        return _sdr_default(node_id, name)

    def _st_varname(self, texture: UsdShade.Shader) -> str:
        src = self._source(texture, "st")
        if src[0] == "output":
            node = src[1]
            if node.GetShaderId() == "UsdTransform2d":
                self.warn(warning("transform2d"), str(node.GetPath()))
                src = self._source(node, "in")
                if src[0] != "output":
                    return "st"
                node = src[1]
            if node.GetShaderId() in _PRIMVAR_READERS:
                name = self._value(node, node.GetShaderId(), "varname")
                if name:
                    return str(name)
        return "st"

    # ---- textures -------------------------------------------------------------------------------------------
    def _image(self, path: str, color_space: str) -> tuple[np.ndarray, bool]:
        """Decoded image (at least 3 channels) for a file and a sourceColorSpace; read once per decode."""
        if color_space == "sRGB":
            linearize = True
        elif color_space == "raw":
            linearize = False
        else:  # auto
            linearize = _is_integer_color_file(path)
        key = (path, linearize)
        if path in self._unreadable:
            raise SceneError(self._unreadable[path], file=path)
        if key not in self._images:
            img = read_image(path, linearize=linearize)
            # RGB, or RGBA where the file has alpha (an RGB file's alpha reads as 1 without a channel).
            self._images[key] = expand_channels(img, alpha=img.shape[2] == 2 or img.shape[2] >= 4)
        return self._images[key], linearize

    def _texture(self, tex: UsdShade.Shader, output: str, n: int, input_where: str):
        """A UsdUVTexture feeding an n-channel input.

        Returns (texture index or -1, channel, constant): the constant is the texture mean (the value used
        where a mesh has no UVs) or, when the file is missing, the texture's fallback.
        """
        tex_path = str(tex.GetPath())
        scale, bias, fallback = (
            _finite_tuple(self._value(tex, "UsdUVTexture", name), 4, where(tex.GetPrim(), f"inputs:{name}", self.time))
            for name in ("scale", "bias", "fallback")
        )
        channel = _CHANNELS.get(output, 0)
        if n == 3 and output != "rgb":
            self.warn(warning("colour-from-channel", input=input_where), tex_path)
            channel = 0
        if n == 1 and output == "rgb":
            self.warn(warning("scalar-from-rgb", input=input_where), tex_path)
        file_attr = tex.GetInput("file")
        value = file_attr.Get(self.time) if file_attr else None
        resolved, authored = ("", "no file")
        if isinstance(value, Sdf.AssetPath) and value.path:
            resolved, authored = asset_file(file_attr.GetAttr(), value, self.time)
        const = fallback[:3] if n == 3 else (fallback[channel],)
        udim = resolved == "" and isinstance(value, Sdf.AssetPath) and "<UDIM>" in value.path
        if not resolved or udim:
            # (the UDIM text has no {problem} field: str.format ignores it)
            self.warn(warning("udim" if udim else "texture-missing", problem="not found"), f"{tex_path} ({authored})")
            return -1, channel, const
        color_space = str(self._value(tex, "UsdUVTexture", "sourceColorSpace") or "auto")
        try:
            img, linearize = self._image(resolved, color_space)
        except SceneError as exc:  # a corrupt or truncated file: like a missing one, the fallback is used
            problem = self._unreadable.setdefault(resolved, image_problem(exc))
            layer = attribute_file(file_attr.GetAttr(), self.time)
            self.warn(
                warning("texture-missing", problem=f"unreadable ({problem})"),
                f"{tex_path} ({resolved}, attribute inputs:file, authored in {layer})",
            )
            return -1, channel, const
        if channel >= img.shape[2]:  # alpha of an RGB file: 1
            alpha = scale[3] * 1.0 + bias[3]
            return -1, 0, (alpha,)
        key = (resolved, linearize, scale, bias)
        if key not in self._textures:
            c = img.shape[2]
            s = np.asarray(scale[:c], np.float32)
            b = np.asarray(bias[:c], np.float32)
            baked = img if (np.all(s == 1) and np.all(b == 0)) else np.ascontiguousarray(img * s + b, np.float32)
            self.scene.textures.append(Texture(image=baked, name=resolved))
            self._textures[key] = len(self.scene.textures) - 1
        index = self._textures[key]
        if index not in self._means:
            baked = self.scene.textures[index].image
            self._means[index] = baked.reshape(-1, baked.shape[2]).mean(axis=0, dtype=np.float64)
        mean = self._means[index]
        const = tuple(float(x) for x in mean[:3]) if n == 3 else (float(mean[channel]),)
        return self._textures[key], channel, const

    # ---- one material ---------------------------------------------------------------------------------------
    def _build(self, material: UsdShade.Material, gprim: Usd.Prim) -> tuple[Material, bool]:
        """The ``Material`` for a USD material; also whether it read a primvar of ``gprim``."""
        mat_path = str(material.GetPath())
        shader = self._surface(material)
        if shader is None:
            return Material(name=mat_path), False
        reads_primvars = False
        shader_path = str(shader.GetPath())
        out = {"name": mat_path}

        def read(name: str, n: int, texture_field: str | None = None, channel_field: str | None = None):
            nonlocal reads_primvars
            src = self._source(shader, name)
            attr_name = f"inputs:{name}"
            if src[0] == "value":
                return _finite_tuple(src[1], n, where(src[2].GetPrim(), src[2].GetName(), self.time))
            if src[0] == "output":
                node = src[1]
                node_id = node.GetShaderId()
                if node_id == "UsdUVTexture":
                    index, channel, const = self._texture(node, src[2], n, attr_name)
                    if texture_field is None:
                        if index >= 0:
                            self.warn(warning("texture-on-input", input=attr_name), shader_path)
                        return const
                    out[texture_field] = index
                    if channel_field is not None:
                        out[channel_field] = channel
                    return const
                if node_id in _PRIMVAR_READERS:
                    varname = str(self._value(node, node_id, "varname") or "")
                    reads_primvars = True
                    value = self._primvar_first(gprim, varname) if varname else None
                    if value is None:
                        value = self._value(node, node_id, "fallback")
                    if value is None:
                        value = _sdr_default("UsdPreviewSurface", name)
                    return _finite_tuple(value, n, where(gprim, f"primvars:{varname}", self.time))
                shader_name = node_id or "(no info:id)"
                self.warn(warning("shader-feeding", shader=shader_name), str(node.GetPath()))
            return _finite_tuple(_sdr_default("UsdPreviewSurface", name), n, where(shader.GetPrim(), attr_name))

        def clamp(name: str, v: float, lo: float, hi: float) -> float:
            if not lo <= v <= hi:
                self.warn(warning("clamped", name=name, lo=lo, hi=hi), shader_path)
            return min(max(v, lo), hi)

        diffuse = read("diffuseColor", 3, "diffuse_texture")
        out["diffuse_color"] = tuple(clamp("diffuseColor", c, 0.0, 1.0) for c in diffuse)
        out["metallic"] = clamp("metallic", read("metallic", 1, "metallic_texture", "metallic_channel")[0], 0.0, 1.0)
        out["roughness"] = clamp(
            "roughness", read("roughness", 1, "roughness_texture", "roughness_channel")[0], 0.0, 1.0
        )
        out["use_specular_workflow"] = bool(round(read("useSpecularWorkflow", 1)[0]))
        out["specular_color"] = tuple(clamp("specularColor", c, 0.0, 1.0) for c in read("specularColor", 3))
        ior = read("ior", 1)[0]
        if ior <= 0.0:
            raise SceneError(
                f"ior must be positive, got {ior}",
                file=prim_file(shader.GetPrim()),
                prim=shader_path,
                attribute="inputs:ior",
            )
        out["ior"] = ior
        out["opacity"] = clamp("opacity", read("opacity", 1)[0], 0.0, 1.0)
        out["emissive_color"] = tuple(clamp("emissiveColor", c, 0.0, math.inf) for c in read("emissiveColor", 3))
        for name in IGNORED_SURFACE_INPUTS:
            inp = shader.GetInput(name)
            if inp and (inp.HasConnectedSource() or inp.GetAttr().HasAuthoredValue()):
                default = _sdr_default("UsdPreviewSurface", name)
                if inp.HasConnectedSource() or inp.Get(self.time) != default:
                    self.warn(warning("surface-input-ignored", name=name), shader_path)
        return Material(**out), reads_primvars


def _is_integer_color_file(path: str) -> bool:
    """True when an image file stores 8-bit RGB(A) pixels: what sourceColorSpace 'auto' decodes as sRGB
    (as Hydra's Hio does; float, 16-bit and single-channel files are taken as raw)."""
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(path)
    if inp is None:
        return True  # read_image will report the problem
    try:
        spec = inp.spec()
        return spec.format.basetype == oiio.UINT8 and spec.nchannels >= 3
    finally:
        inp.close()
