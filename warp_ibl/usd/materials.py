"""UsdShade materials (UsdPreviewSurface + UsdUVTexture + UsdPrimvarReader) -> ``Material`` / ``Texture``.

One ``Material`` per USD material (deduplicated by prim path; a material whose inputs read a gprim primvar,
like the Teapot's ``displayColor`` reader, gets one ``Material`` per distinct value read). Texture files
are read once. Unauthored inputs take their defaults from the Sdr node definition of UsdPreviewSurface /
UsdUVTexture, so they follow the spec (openusd.org/release/spec_usdpreviewsurface.html).
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import astuple
from functools import cache

import numpy as np
from pxr import Ar, Sdf, Sdr, Usd, UsdGeom, UsdShade

from ..images import expand_channels
from ..lights.default_env import image_problem
from ..materials import texture_files
from ..scene.description import WRAP_MODES, Material, Scene, Texture
from ..scene.errors import SceneError
from . import materialx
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
IDENTITY_UV = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0)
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
        self._textures: dict[tuple, int] = {}  # (file, colour space, scale, bias, wrap, uv) -> texture index
        self._images: dict[tuple, np.ndarray] = {}  # (file, colour space) -> image in the rendering space
        self._decoded: dict[str, tuple] = {}  # file -> (pixels as stored, pixel type): read once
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
        """Index into ``scene.materials`` for a gprim: its bound (or the given) material, else displayColor. A normal
        map on a gprim that is not a mesh (an implicit shape, an SDF solid: no uv tangents) is warned, naming the
        gprim and the material."""
        index = self._index_for(gprim, material)
        mat = self.scene.materials[index]
        if mat.normal_texture >= 0 and not gprim.IsA(UsdGeom.Mesh):
            self.warn(warning("normal-map-on-shape"), f"{gprim.GetPath()} (material {mat.name})")
        return index

    def _index_for(self, gprim: Usd.Prim, material: UsdShade.Material | None) -> int:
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
            if shader is not None and shader.GetShaderId() in materialx.SURFACE_MODELS:
                self._uv_names[path] = materialx.uv_primvar(self, material, shader)
            elif shader is not None:
                for inp in shader.GetInputs():
                    src = self._source(shader, inp.GetBaseName())
                    if src[0] == "output" and src[1].GetShaderId() == "UsdUVTexture":
                        self._uv_names[path] = self._st_source(src[1])[0]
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
        mtlx = materialx.surface_shader(material)  # standard_surface, open_pbr_surface, ... (usd/materialx)
        if mtlx is not None:
            return mtlx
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

    def _st_source(self, texture: UsdShade.Shader) -> tuple[str, tuple[float, ...]]:
        """(primvar name, row-major 2x3 uv transform) of a UsdUVTexture's ``st``: a UsdPrimvarReader (any
        ``varname``), optionally through one UsdTransform2d; unconnected: "st" untransformed."""
        transform = IDENTITY_UV
        src = self._source(texture, "st")
        if src[0] != "output":
            return "st", transform
        node = src[1]
        if node.GetShaderId() == "UsdTransform2d":
            transform = self._transform2d(node)
            src = self._source(node, "in")
            if src[0] != "output":
                return "st", transform
            node = src[1]
        if node.GetShaderId() in _PRIMVAR_READERS:
            name = self._value(node, node.GetShaderId(), "varname")
            if name:
                return str(name), transform
        return "st", transform

    def _transform2d(self, node: UsdShade.Shader) -> tuple[float, ...]:
        """UsdTransform2d as a 2x3 affine map: st' = translation + R(rotation) (scale * st), rotation in degrees
        counter-clockwise (the UsdPreviewSurface spec's order: scale, then rotate, then translate)."""
        at = {name: where(node.GetPrim(), f"inputs:{name}", self.time) for name in ("rotation", "scale", "translation")}
        rotation = _finite_tuple(self._value(node, "UsdTransform2d", "rotation") or 0.0, 1, at["rotation"])[0]
        sx, sy = _finite_tuple(self._value(node, "UsdTransform2d", "scale") or (1.0, 1.0), 2, at["scale"])
        tx, ty = _finite_tuple(self._value(node, "UsdTransform2d", "translation") or (0.0, 0.0), 2, at["translation"])
        c, s = math.cos(math.radians(rotation)), math.sin(math.radians(rotation))
        return (c * sx, -s * sy, tx, s * sx, c * sy, ty)

    # ---- textures -------------------------------------------------------------------------------------------
    def _colour_space(self, tex: UsdShade.Shader, file_attr: Usd.Attribute) -> str:
        """The colour space a texture's file is decoded from: ``sourceColorSpace`` sRGB or raw, else (auto) the
        file attribute's ``colorSpace`` metadata, else "auto" (8-bit RGB(A) files sRGB, the others raw)."""
        token = str(self._value(tex, "UsdUVTexture", "sourceColorSpace") or "auto")
        if token in ("sRGB", "raw"):
            return token
        if file_attr.HasColorSpace():
            return str(file_attr.GetColorSpace())
        return "auto"

    def _image(self, path: str, color_space: str) -> tuple[np.ndarray, str]:
        """Decoded image (RGB, or RGBA where the file has alpha) in linear Rec.709 and the colour space it was
        decoded from, for a resolved path (a file, or a packaged asset such as ``pkg.usdz[tex.png]``, read through
        Ar) and a colour space ("sRGB", "raw", "auto" or a name OpenImageIO knows). Read once per decoding;
        SceneError (file=path) when it cannot be read or the colour space is unknown."""
        if path in self._unreadable:
            raise SceneError(self._unreadable[path], file=path)
        try:
            if path not in self._decoded:
                self._decoded[path] = texture_files.decode(path, asset_bytes(path))
            pixels, pixel_type, _ = self._decoded[path]
        except texture_files.TextureReadError as exc:
            self._unreadable[path] = str(exc)
            raise SceneError(str(exc), file=path) from None
        space = {"sRGB": texture_files.SRGB_SPACE, "raw": texture_files.RAW_SPACE}.get(color_space, color_space)
        if space == "auto":
            srgb = pixel_type == "uint8" and pixels.shape[2] >= 3
            space = texture_files.SRGB_SPACE if srgb else texture_files.RAW_SPACE
        if texture_files.known_colour_space(space) is None:
            raise SceneError(f"unknown colour space {color_space!r}", file=path)
        key = (path, space)
        if key not in self._images:
            img = texture_files.to_render_space(pixels, space)
            # RGB, or RGBA where the file has alpha (an RGB file's alpha reads as 1 without a channel).
            self._images[key] = expand_channels(img, alpha=img.shape[2] == 2 or img.shape[2] >= 4)
        return self._images[key], space

    def _texture(self, tex: UsdShade.Shader, output: str, n: int, input_where: str):
        """A UsdUVTexture feeding an n-channel input (``input_where``: "<shader path>.inputs:<name>").

        Returns (texture index or -1, channel, constant): the constant is the texture mean (the value used
        where a mesh has no UVs) or, when the file is missing or unreadable, the texture's fallback (one warning
        naming the texture prim, the input it feeds and the file).
        """
        tex_path = str(tex.GetPath())
        scale, bias, fallback = (
            _finite_tuple(self._value(tex, "UsdUVTexture", name), 4, where(tex.GetPrim(), f"inputs:{name}", self.time))
            for name in ("scale", "bias", "fallback")
        )
        channel = _CHANNELS.get(output, 0)
        input_name = input_where.rsplit(".", 1)[-1]
        if n == 3 and output != "rgb":
            self.warn(warning("colour-from-channel", input=input_name), tex_path)
            channel = 0
        if n == 1 and output == "rgb":
            self.warn(warning("scalar-from-rgb", input=input_name), tex_path)
        file_input = tex.GetInput("file")
        value = file_input.Get(self.time) if file_input else None
        resolved, authored = ("", "no file")
        if isinstance(value, Sdf.AssetPath) and value.path:
            resolved, authored = asset_file(file_input.GetAttr(), value, self.time)
        const = fallback[:3] if n == 3 else (fallback[channel],)
        udim = resolved == "" and isinstance(value, Sdf.AssetPath) and "<UDIM>" in value.path
        if not resolved or udim:
            # (the UDIM text has no {problem} field: str.format ignores it)
            self.warn(
                warning("udim" if udim else "texture-missing", problem="not found"),
                f"{tex_path} (feeding {input_where}; file {authored})",
            )
            return -1, channel, const
        color_space = self._colour_space(tex, file_input.GetAttr())
        try:
            img, space = self._image(resolved, color_space)
        except SceneError as exc:  # missing, empty, corrupt or unsupported: the fallback is used
            problem = image_problem(exc)
            layer = attribute_file(file_input.GetAttr(), self.time)
            self.warn(
                warning("texture-missing", problem=f"unreadable ({problem})"),
                f"{tex_path} (feeding {input_where}; file {resolved}, inputs:file authored in {layer})",
            )
            return -1, channel, const
        if channel >= img.shape[2]:  # alpha of an RGB file: 1
            alpha = scale[3] * 1.0 + bias[3]
            return -1, 0, (alpha,)
        file_wrap = self._decoded[resolved][2]
        wrap = tuple(self._wrap(tex, name, file_wrap[axis]) for axis, name in enumerate(("wrapS", "wrapT")))
        uv_set, transform = self._st_source(tex)
        key = (resolved, space, scale, bias, wrap, uv_set, transform)
        if key not in self._textures:
            texture = Texture(
                image=img, name=resolved, scale=scale, bias=bias, wrap_s=wrap[0], wrap_t=wrap[1],
                uv_transform=transform, uv_set=uv_set,
            )  # fmt: skip
            self.scene.textures.append(texture)
            self._textures[key] = len(self.scene.textures) - 1
        index = self._textures[key]
        if index not in self._means:
            image = self.scene.textures[index].image
            mean = image.reshape(-1, image.shape[2]).mean(axis=0, dtype=np.float64)
            c = len(mean)
            self._means[index] = mean * np.asarray(scale[:c]) + np.asarray(bias[:c])
        mean = self._means[index]
        const = tuple(float(x) for x in mean[:3]) if n == 3 else (float(mean[channel]),)
        return index, channel, const

    def _wrap(self, tex: UsdShade.Shader, name: str, file_mode: str | None) -> str:
        """A UsdUVTexture wrap mode: repeat, mirror, clamp or black. useMetadata (the fallback) is the file's own
        wrap metadata (``file_mode``, texture_files.file_wrap_modes), else black, as the UsdPreviewSurface spec says
        and Hydra's Storm does (an unresolved opinion samples with a black border); an unknown token is warned and
        read as useMetadata."""
        mode = str(self._value(tex, "UsdUVTexture", name) or "useMetadata")
        if mode in WRAP_MODES:
            return mode
        if mode != "useMetadata":
            self.warn(warning("texture-wrap", mode=mode), str(tex.GetPath()))
        return file_mode or "black"

    # ---- one material ---------------------------------------------------------------------------------------
    def _build(self, material: UsdShade.Material, gprim: Usd.Prim) -> tuple[Material, bool]:
        """The ``Material`` for a USD material; also whether it read a primvar of ``gprim``."""
        mat_path = str(material.GetPath())
        shader = self._surface(material)
        if shader is None:
            return Material(name=mat_path), False
        if shader.GetShaderId() in materialx.SURFACE_MODELS:
            return materialx.read_material(self, material, shader, gprim)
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
                    index, channel, const = self._texture(node, src[2], n, f"{shader_path}.{attr_name}")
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
        out["opacity"] = clamp("opacity", read("opacity", 1, "opacity_texture", "opacity_channel")[0], 0.0, 1.0)
        out["opacity_threshold"] = clamp("opacityThreshold", read("opacityThreshold", 1)[0], 0.0, 1.0)
        emissive = read("emissiveColor", 3, "emissive_texture")
        out["emissive_color"] = tuple(clamp("emissiveColor", c, 0.0, math.inf) for c in emissive)
        normal = read("normal", 3, "normal_texture")
        if self._source(shader, "normal")[0] == "value" and tuple(normal) != (0.0, 0.0, 1.0):
            self.warn(warning("surface-input-ignored", name="normal"), shader_path)  # a constant tilted normal
        out["coat"] = clamp("clearcoat", read("clearcoat", 1, "coat_texture", "coat_channel")[0], 0.0, 1.0)
        coat_roughness = read("clearcoatRoughness", 1, "coat_roughness_texture", "coat_roughness_channel")[0]
        out["coat_roughness"] = clamp("clearcoatRoughness", coat_roughness, 0.0, 1.0)
        for name in IGNORED_SURFACE_INPUTS:
            inp = shader.GetInput(name)
            if inp and (inp.HasConnectedSource() or inp.GetAttr().HasAuthoredValue()):
                default = _sdr_default("UsdPreviewSurface", name)
                if inp.HasConnectedSource() or inp.Get(self.time) != default:
                    self.warn(warning("surface-input-ignored", name=name), shader_path)
        return Material(**out), reads_primvars


def asset_bytes(path: str) -> bytes | None:
    """The bytes of a resolved asset that is not a plain file (inside a ``.usdz``: ``pkg.usdz[tex.png]``), read
    through USD's asset resolver; None for a plain file (OpenImageIO reads it itself)."""
    if os.path.isfile(path):
        return None
    asset = Ar.GetResolver().OpenAsset(Ar.ResolvedPath(path))
    if asset is None:
        raise texture_files.TextureReadError("the asset resolver cannot open it")
    data = asset.GetBuffer()
    return bytes(data) if data is not None else b""
