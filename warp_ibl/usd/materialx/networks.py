"""MaterialX shading networks authored as UsdShade prims -> ``Material`` and ``Texture``.

A surface shader whose ``info:id`` is ``ND_standard_surface_surfaceshader``, ``ND_open_pbr_surface_surfaceshader``
or ``ND_UsdPreviewSurface_surfaceshader`` (flattened assets, and what ``documents.py`` makes of ``.mtlx`` files)
is read input by input. Each input reduces to a constant or to one texture lookup with a per-component affine
map (component i = scale_i * texel[channel_i] + bias_i), because that is what the kernels take: a ``Texture``
holds scale and bias per channel. The node graphs of real assets reduce exactly: ``image``, ``tiledimage``,
``UsdUVTexture``; their coordinates from ``texcoord``, ``geompropvalue``, ``UsdPrimvarReader`` through
``multiply``/``add``/``subtract``/``divide`` by constants, ``place2d``, ``UsdTransform2d`` (an affine uv map);
``constant``, ``dot``, ``convert``, ``extract``, ``combine2/3/4``, ``multiply``, ``add``, ``subtract``,
``divide``, ``mix``, ``invert``, ``normalmap`` with a constant on one side. What does not reduce (two textures
combined, a node kind not listed) is one warning per kind naming the material and node, and the documented
fallback (docs/materials.md, "MaterialX").

Unauthored inputs take their defaults from the MaterialX node definitions in the ``materialx`` package's
standard library (``documents.node_definition``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
from pxr import Sdf, Usd, UsdShade

from ...lights.default_env import image_problem
from ...scene.description import Material, Texture
from ...scene.errors import SceneError
from ..support import warning
from .documents import node_definition

MTLX_CONTEXT = "mtlx"
SURFACE_MODELS = {
    "ND_standard_surface_surfaceshader": "standard_surface",
    "ND_standard_surface_surfaceshader_100": "standard_surface",
    "ND_open_pbr_surface_surfaceshader": "open_pbr_surface",
    "ND_UsdPreviewSurface_surfaceshader": "UsdPreviewSurface",
}
_IDENTITY_UV = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0)
_WRAPS = {"periodic": "repeat", "repeat": "repeat", "mirror": "mirror", "clamp": "clamp", "constant": "black",
          "black": "black", "useMetadata": "repeat"}  # fmt: skip
_PRIMARY_UV = "st"  # the primvar texcoord index 0 reads (usdMtlx / UsdImaging's primary uv set)


class _Unreduced(Exception):
    """A network piece that does not reduce to a constant or one affine texture lookup."""

    def __init__(self, kind: str, node: str):
        super().__init__(kind)
        self.kind, self.node = kind, node


@dataclass(frozen=True)
class _Image:
    """One image lookup as authored: the file input, decoding, wrap and coordinates (before any arithmetic)."""

    node: str  # prim path of the image node
    attr: Usd.Attribute | None
    color_space: str
    wrap: tuple[str, str]
    uv: tuple[float, ...]  # row-major 2x3 affine map of the coordinates
    uv_set: str
    fallback: tuple[float, ...]


@dataclass(frozen=True)
class _Val:
    """n components: constants, or ``scale[i] * texel[channels[i]] + bias[i]`` of ``image``."""

    value: tuple[float, ...]  # the constant (where textured: the image's fallback mapped the same way)
    image: _Image | None = None
    channels: tuple[int, ...] = ()
    scale: tuple[float, ...] = ()
    bias: tuple[float, ...] = ()

    @property
    def n(self) -> int:
        return len(self.value)


@dataclass(frozen=True)
class _UV:
    """Texture coordinates: a primvar and an affine map (row-major 2x3) applied to it."""

    uv_set: str = _PRIMARY_UV
    m: tuple[float, ...] = _IDENTITY_UV


def _const(values) -> _Val:
    return _Val(tuple(float(v) for v in values))


def _resize(v: _Val, n: int) -> _Val:
    """MaterialX's implicit conversions: a scalar broadcast to n components, a vector cut or padded with 1."""
    if v.n == n:
        return v

    def fit(t, pad):
        return tuple(t) * n if len(t) == 1 else (tuple(t) + (pad,) * n)[:n]

    if v.image is None:
        return _Val(fit(v.value, 1.0))
    return _Val(fit(v.value, 1.0), v.image, fit(v.channels, 0), fit(v.scale, 0.0), fit(v.bias, 1.0))


def _affine(v: _Val, mul, add) -> _Val:
    """v * mul + add, component-wise (mul and add constant tuples of v's size)."""
    value = tuple(a * m + b for a, m, b in zip(v.value, mul, add, strict=True))
    if v.image is None:
        return _Val(value)
    scale = tuple(s * m for s, m in zip(v.scale, mul, strict=True))
    bias = tuple(b * m + c for b, m, c in zip(v.bias, mul, add, strict=True))
    return _Val(value, v.image, v.channels, scale, bias)


def _texture_val(image: _Image, channels: tuple[int, ...]) -> _Val:
    n = len(channels)
    value = tuple(image.fallback[c] if c < len(image.fallback) else 1.0 for c in channels)
    return _Val(value, image, channels, (1.0,) * n, (0.0,) * n)


@dataclass
class _Context:
    """Per-material reading state: the reader's services, memoized node outputs and primvar use."""

    reader: object  # usd.materials.MaterialReader
    material: str
    gprim: Usd.Prim
    memo: dict = field(default_factory=dict)
    reads_primvars: bool = False

    def warn(self, text: str, node: str) -> None:
        """One warning (a ``support.warning`` text) naming the material and the node."""
        self.reader.warn(text, f"{self.material} ({node})")

    def texture(self, v: _Val, feeding: str) -> int:
        """The scene texture of a textured value (-1: none, or its file cannot be read)."""
        return -1 if v.image is None else _textures(self.reader).index(self.warn, v, feeding)

    def mean(self, v: _Val, feeding: str) -> tuple:
        """A textured value's mean over its image (what a surface without uvs shows; its fallback when the file
        cannot be read); a constant as it is."""
        index = self.texture(v, feeding)
        if index < 0:
            return v.value
        tex = self.reader.scene.textures[index]
        means = _textures(self.reader).means(index)
        return tuple(float(tex.scale[c] * means[c] + tex.bias[c]) for c in v.channels)


def surface_shader(material: UsdShade.Material) -> UsdShade.Shader | None:
    """The material's MaterialX surface (``outputs:mtlx:surface``, else a universal output) when it is one of
    SURFACE_MODELS, else None."""
    for context in (MTLX_CONTEXT, ""):
        shader, _name, _type = material.ComputeSurfaceSource(context)
        if shader and shader.GetPrim().IsValid() and shader.GetShaderId() in SURFACE_MODELS:
            return shader
    return None


def read_material(reader, material: UsdShade.Material, shader: UsdShade.Shader, gprim: Usd.Prim):
    """(Material, whether it read a primvar of ``gprim``) for a MaterialX surface shader."""
    ctx = _Context(reader, str(material.GetPath()), gprim)
    model = SURFACE_MODELS[shader.GetShaderId()]
    reading = _Surface(ctx, shader)
    fields = {"standard_surface": _standard_surface, "open_pbr_surface": _open_pbr, "UsdPreviewSurface": _preview}[
        model
    ](reading)
    fields.update(reading.textured)
    return Material(name=ctx.material, **fields), ctx.reads_primvars


def uv_primvar(reader, material: UsdShade.Material, shader: UsdShade.Shader) -> str | None:
    """The primvar the first image node of a MaterialX network (inputs in authored order, depth first) reads its
    texture coordinates from; None when the network has no image."""
    net = _Network(_Context(reader, str(material.GetPath()), None))
    stack, seen = [shader], set()
    while stack:
        node = stack.pop(0)
        for inp in node.GetInputs():
            attrs = inp.GetValueProducingAttributes(False)
            if not attrs or UsdShade.Utils.GetBaseNameAndType(attrs[0].GetName())[1] != UsdShade.AttributeType.Output:
                continue
            source = UsdShade.Shader(attrs[0].GetPrim())
            if str(source.GetPath()) in seen:
                continue
            seen.add(str(source.GetPath()))
            nodedef = node_definition(source.GetShaderId() or "")
            category = nodedef.getNodeString() if nodedef is not None else ""
            if category in ("image", "tiledimage", "UsdUVTexture"):
                try:
                    return net._coords(source, "st" if category == "UsdUVTexture" else "texcoord").uv_set
                except _Unreduced:
                    return None
            stack.append(source)
    return None


# ---- the surface models ---------------------------------------------------------------------------------------
def _tinted_base(s: _Surface, weight: str, color: str, coat: str, coat_color: str, sss: str) -> _Val:
    """The diffuse base: weight x colour, mixed towards ``subsurface_color`` by the subsurface weight (both
    models mix the diffuse and subsurface lobes; the subsurface lobe is approximated by a diffuse one of that
    colour), tinted by the coat's colour where the coat covers it (the layers under the coat are multiplied by
    mix(1, coat_color, coat))."""
    base = s.mul(s.scalar(weight), s.color(color))
    sss_w = s.scalar(sss)
    if sss_w.image is not None or sss_w.value[0] != 0.0:
        base = s.mix(s.color("subsurface_color"), base, sss_w)
    coat_w, tint = s.scalar(coat), s.color(coat_color)
    if coat_w.image is None and coat_w.value[0] == 0.0:
        return base
    one = _const((1.0, 1.0, 1.0))
    return s.mul(base, s.mix(tint, one, coat_w))


def _standard_surface(s: _Surface) -> dict:
    """Autodesk Standard Surface 1.0 (its MaterialX node definition) -> the UsdPreviewSurface-like Material."""
    out = {}
    base = _tinted_base(s, "base", "base_color", "coat", "coat_color", "subsurface")
    s.color_field(out, "diffuse_color", base, "diffuse_texture", "base_color")
    s.scalar_field(out, "metallic", s.scalar("metalness"), "metallic_texture", "metallic_channel", "metalness")
    roughness = s.scalar("specular_roughness")
    s.scalar_field(out, "roughness", roughness, "roughness_texture", "roughness_channel", "specular_roughness")
    out["ior"] = s.number("specular_IOR")
    _specular_tint(s, out, s.number("specular"), s.constant_color("specular_color"), out["ior"], "metalness")
    out["transmission"] = s.number("transmission")
    _coat(out, s, "coat", "coat_roughness")
    emission = s.mul(s.scalar("emission"), s.color("emission_color"))
    s.color_field(out, "emissive_color", emission, "emissive_texture", "emission_color")
    s.scalar_field(out, "opacity", s.luminance(s.color("opacity")), "opacity_texture", "opacity_channel", "opacity")
    out["thin_walled"] = bool(s.number("thin_walled"))
    s.normal_field(out, "normal")
    s.ignored(
        ("diffuse_roughness", "specular_anisotropy", "transmission_color", "transmission_depth",
         "transmission_scatter", "transmission_dispersion", "transmission_extra_roughness", "sheen",
         "coat_anisotropy", "coat_IOR", "coat_normal", "coat_affect_color", "coat_affect_roughness",
         "thin_film_thickness", "tangent")
    )  # fmt: skip
    return out


def _open_pbr(s: _Surface) -> dict:
    """OpenPBR Surface 1.1 (its MaterialX node definition) -> the UsdPreviewSurface-like Material."""
    out = {}
    base = _tinted_base(s, "base_weight", "base_color", "coat_weight", "coat_color", "subsurface_weight")
    s.color_field(out, "diffuse_color", base, "diffuse_texture", "base_color")
    metal = s.scalar("base_metalness")
    s.scalar_field(out, "metallic", metal, "metallic_texture", "metallic_channel", "base_metalness")
    roughness = s.scalar("specular_roughness")
    s.scalar_field(out, "roughness", roughness, "roughness_texture", "roughness_channel", "specular_roughness")
    out["ior"] = s.number("specular_ior")
    _specular_tint(s, out, s.number("specular_weight"), s.constant_color("specular_color"), out["ior"],
                   "base_metalness")  # fmt: skip
    out["transmission"] = s.number("transmission_weight")
    _coat(out, s, "coat_weight", "coat_roughness")
    emission = s.mul(s.scalar("emission_luminance"), s.color("emission_color"))
    s.color_field(out, "emissive_color", emission, "emissive_texture", "emission_color")
    opacity = s.scalar("geometry_opacity")
    s.scalar_field(out, "opacity", opacity, "opacity_texture", "opacity_channel", "geometry_opacity")
    out["thin_walled"] = bool(s.number("geometry_thin_walled"))
    s.normal_field(out, "geometry_normal")
    s.ignored(
        ("base_diffuse_roughness", "specular_roughness_anisotropy", "transmission_color", "transmission_depth",
         "transmission_scatter", "transmission_dispersion_scale", "fuzz_weight",
         "coat_roughness_anisotropy", "coat_ior", "coat_darkening", "thin_film_weight", "geometry_coat_normal",
         "geometry_tangent")
    )  # fmt: skip
    return out


def _preview(s: _Surface) -> dict:
    """MaterialX's UsdPreviewSurface node: the UsdPreviewSurface inputs, one to one."""
    out = {}
    s.color_field(out, "diffuse_color", s.color("diffuseColor"), "diffuse_texture", "diffuseColor")
    s.scalar_field(out, "metallic", s.scalar("metallic"), "metallic_texture", "metallic_channel", "metallic")
    s.scalar_field(out, "roughness", s.scalar("roughness"), "roughness_texture", "roughness_channel", "roughness")
    out["use_specular_workflow"] = bool(round(s.number("useSpecularWorkflow")))
    out["specular_color"] = s.constant_color("specularColor")
    out["ior"] = s.number("ior")
    s.scalar_field(out, "opacity", s.scalar("opacity"), "opacity_texture", "opacity_channel", "opacity")
    out["opacity_threshold"] = s.number("opacityThreshold")
    s.color_field(out, "emissive_color", s.color("emissiveColor"), "emissive_texture", "emissiveColor")
    _coat(out, s, "clearcoat", "clearcoatRoughness")
    s.normal_field(out, "normal")
    s.ignored(("displacement",))
    return out


def _coat(out: dict, s: _Surface, weight: str, roughness: str) -> None:
    """The coat's weight, and its roughness where there is a coat (either may be a texture)."""
    s.scalar_field(out, "coat", s.scalar(weight), "coat_texture", "coat_channel", weight)
    if out["coat"] > 0.0 or "coat_texture" in s.textured:
        s.scalar_field(out, "coat_roughness", s.scalar(roughness), "coat_roughness_texture",
                       "coat_roughness_channel", roughness)  # fmt: skip


def _specular_tint(s: _Surface, out: dict, weight: float, color: tuple, ior: float, metalness: str) -> None:
    """A dielectric's specular weight and colour: F0 = weight * color * ((ior - 1) / (ior + 1))^2 through the
    specular workflow when they differ from (1, white) on a non-metal; on a metal they are not modelled."""
    if weight == 1.0 and all(c == 1.0 for c in color):
        return
    metal = s.scalar(metalness)
    if metal.image is None and metal.value[0] >= 1.0:  # a metal has no dielectric specular layer
        if any(c != 1.0 for c in color):
            s.note_ignored("specular_color")  # the F82 edge tint of standard_surface and OpenPBR metals
        return
    if metal.image is not None or metal.value[0] > 0.0:
        s.note_ignored("specular_color" if weight == 1.0 else "specular")
        return
    f0 = ((ior - 1.0) / (ior + 1.0)) ** 2
    out["use_specular_workflow"] = True
    out["specular_color"] = tuple(min(max(weight * c * f0, 0.0), 1.0) for c in color)


# ---- reading one surface --------------------------------------------------------------------------------------
class _Surface:
    """The inputs of one surface shader, reduced (``_Val``), and the texture fields they produced."""

    def __init__(self, ctx: _Context, shader: UsdShade.Shader):
        self.ctx = ctx
        self.shader = shader
        self.nodedef = node_definition(shader.GetShaderId())
        self.textured: dict = {}

    # inputs
    def value(self, name: str, n: int) -> _Val:
        """An input reduced to n components; what does not reduce warns and takes the input's default."""
        try:
            return _resize(_Network(self.ctx).input(self.shader, name, self._default(name)), n)
        except _Unreduced as exc:
            self.warn(warning("mtlx-node", node=exc.kind), exc.node)
            return _resize(self._default(name), n)

    def scalar(self, name: str) -> _Val:
        return self.value(name, 1)

    def color(self, name: str) -> _Val:
        return self.value(name, 3)

    def number(self, name: str) -> float:
        """A constant input (a texture on it: its mean, with a warning)."""
        return self._constant(name, self.scalar(name))[0]

    def constant_color(self, name: str) -> tuple:
        return self._constant(name, self.color(name))

    def luminance(self, v: _Val) -> _Val:
        """A colour read as one number (opacity): its mean, or the first channel of a texture."""
        if v.image is None:
            return _Val((sum(v.value) / v.n,))
        return _Val(v.value[:1], v.image, v.channels[:1], v.scale[:1], v.bias[:1])

    def _default(self, name: str) -> _Val:
        inp = self.nodedef.getActiveInput(name) if self.nodedef is not None else None
        value = _mx_value(inp)
        return _const(value if value is not None else (0.0,))

    def _constant(self, name: str, v: _Val) -> tuple:
        if v.image is None:
            return v.value
        self.warn(warning("mtlx-texture-mean", input=name), str(self.shader.GetPath()))
        return self._mean(v, name)

    # arithmetic on reduced values
    def mul(self, a: _Val, b: _Val) -> _Val:
        return _Network(self.ctx).combine("multiply", a, b, str(self.shader.GetPath()))

    def mix(self, fg: _Val, bg: _Val, m: _Val) -> _Val:
        return _Network(self.ctx).mix(fg, bg, m, str(self.shader.GetPath()))

    # Material fields
    def color_field(self, out: dict, name: str, v: _Val, texture_field: str, source: str) -> None:
        """Material field ``name`` (and ``texture_field``) from a colour value read from input ``source``."""
        v = _resize(v, 3)
        if v.image is not None and v.channels != (0, 1, 2):
            if len(set(v.channels)) == 1 and v.channels[0] == 0:
                v = replace(v, channels=(0, 1, 2))  # a grey (1-channel) image reads r = g = b
            else:
                self.warn(warning("mtlx-channels", input=source), v.image.node)
                v = replace(v, channels=(0, 1, 2))
        index = self._texture(v, source)
        if index >= 0:
            self.textured[texture_field] = index
            out[name] = self._mean(v, source)
        else:
            out[name] = v.value

    def scalar_field(self, out: dict, name: str, v: _Val, texture_field: str, channel_field: str, source: str):
        """Material field ``name`` (and its texture and channel fields) from a scalar read from ``source``."""
        index = self._texture(v, source)
        if index >= 0:
            self.textured[texture_field] = index
            self.textured[channel_field] = v.channels[0]
            out[name] = self._mean(v, source)[0]
        else:
            out[name] = v.value[0]

    def normal_field(self, out: dict, name: str) -> None:
        """A normal input: a normal map (``normalmap`` of an image, in tangent space) or nothing."""
        inp = self.shader.GetInput(name)
        if not inp or not inp.HasConnectedSource():
            return
        v = self.value(name, 3)
        if v.image is None:
            return  # a constant normal: the geometric one (the spec's default is (0, 0, 1) in tangent space)
        index = self._texture(replace(v, channels=(0, 1, 2)), name)
        if index >= 0:
            self.textured["normal_texture"] = index

    def ignored(self, names: tuple[str, ...]) -> None:
        """Inputs the BSDF does not model: one warning kind when authored away from their defaults."""
        for name in names:
            inp = self.shader.GetInput(name)
            if not inp:
                continue
            if inp.HasConnectedSource():
                attrs = inp.GetValueProducingAttributes(False)
                if attrs and UsdShade.Utils.GetBaseNameAndType(attrs[0].GetName())[1] == UsdShade.AttributeType.Output:
                    self.note_ignored(name)
                    continue
                value = attrs[0].Get(self.ctx.reader.time) if attrs else None
            else:
                value = inp.Get(self.ctx.reader.time)
            if value is not None and not _same(value, self._default(name).value):
                self.note_ignored(name)

    def note_ignored(self, name: str) -> None:
        self.warn(warning("mtlx-input-ignored", input=name), str(self.shader.GetPath()))

    def warn(self, text: str, node: str) -> None:
        self.ctx.warn(text, node)

    def _feeding(self, name: str) -> str:
        return f"{self.shader.GetPath()}.inputs:{name}"

    def _texture(self, v: _Val, name: str) -> int:
        return self.ctx.texture(v, self._feeding(name))

    def _mean(self, v: _Val, name: str) -> tuple:
        return self.ctx.mean(v, self._feeding(name))


def _same(value, default: tuple) -> bool:
    if isinstance(value, bool | int | float):
        return len(default) == 1 and float(value) == default[0]
    try:
        return tuple(float(x) for x in value) == tuple(default)
    except TypeError:
        return False


def _mx_value(inp) -> tuple | None:
    """A MaterialX input's value as a tuple of floats (None for none or a non-numeric one)."""
    if inp is None or not inp.hasValueString():
        return None
    value = inp.getValue()
    if hasattr(value, "asTuple"):
        return tuple(float(x) for x in value.asTuple())
    if isinstance(value, bool | int | float):
        return (float(value),)
    return None


# ---- textures ---------------------------------------------------------------------------------------------------
class _TextureTable:
    """Scene textures made from reduced image lookups, one per (file, decoding, wrap, uv, scale, bias)."""

    def __init__(self, reader):
        self.reader = reader
        self.keys: dict[tuple, int] = {}
        self._means: dict[int, np.ndarray] = {}

    def index(self, warn, v: _Val, feeding: str) -> int:
        """The scene texture for a textured value (-1 when its file cannot be read: the fallback is used)."""
        from ..materials import asset_file

        img = v.image
        attr = img.attr
        asset = attr.Get(self.reader.time) if attr is not None else None
        if not isinstance(asset, Sdf.AssetPath) or not asset.path:
            return -1
        resolved, authored = asset_file(attr, asset, self.reader.time)
        if not resolved:
            warn(warning("texture-missing", problem="not found"), f"{img.node} feeding {feeding}; file {authored}")
            return -1
        try:
            pixels, _space = self.reader._image(resolved, img.color_space)
        except SceneError as exc:  # missing, empty, corrupt or unsupported: the fallback is used
            problem = f"unreadable ({image_problem(exc)})"
            warn(warning("texture-missing", problem=problem), f"{img.node} feeding {feeding}; file {resolved}")
            return -1
        scale, bias = [1.0] * 4, [0.0] * 4
        for c, s, b in zip(v.channels, v.scale, v.bias, strict=True):
            scale[c], bias[c] = s, b
        key = (resolved, img.color_space, img.wrap, img.uv, img.uv_set, tuple(scale), tuple(bias))
        if key not in self.keys:
            tex = Texture(image=pixels, name=resolved, scale=tuple(scale), bias=tuple(bias), wrap_s=img.wrap[0],
                          wrap_t=img.wrap[1], uv_transform=img.uv, uv_set=img.uv_set)  # fmt: skip
            self.reader.scene.textures.append(tex)
            self.keys[key] = len(self.reader.scene.textures) - 1
        return self.keys[key]

    def means(self, index: int) -> np.ndarray:
        if index not in self._means:
            image = self.reader.scene.textures[index].image
            mean = image.reshape(-1, image.shape[2]).mean(axis=0, dtype=np.float64)
            self._means[index] = np.concatenate([mean, np.ones(max(0, 4 - len(mean)))])
        return self._means[index]


def _textures(reader) -> _TextureTable:
    table = getattr(reader, "_mtlx_textures", None)
    if table is None:
        table = _TextureTable(reader)
        reader._mtlx_textures = table
    return table


# ---- node graphs ------------------------------------------------------------------------------------------------
class _Network:
    """Reduces what feeds an input: a value, or a node of a supported kind (recursively)."""

    def __init__(self, ctx: _Context):
        self.ctx = ctx
        self.time = ctx.reader.time

    def input(self, shader: UsdShade.Shader, name: str, default: _Val) -> _Val:
        inp = shader.GetInput(name)
        if not inp:
            return default
        attrs = inp.GetValueProducingAttributes(False)
        if not attrs:
            return default
        attr = attrs[0]
        base, kind = UsdShade.Utils.GetBaseNameAndType(attr.GetName())
        if kind == UsdShade.AttributeType.Output:
            return self.output(UsdShade.Shader(attr.GetPrim()), str(base))
        value = attr.Get(self.time)
        if value is None:
            return default
        return _const(_floats(value))

    def raw(self, shader: UsdShade.Shader, name: str):
        """An input's authored (or connected interface) value, not reduced (strings, assets), else None."""
        inp = shader.GetInput(name)
        attrs = inp.GetValueProducingAttributes(False) if inp else []
        if not attrs:
            return None
        base, kind = UsdShade.Utils.GetBaseNameAndType(attrs[0].GetName())
        return None if kind == UsdShade.AttributeType.Output else attrs[0].Get(self.time)

    def arg(self, node: UsdShade.Shader, name: str) -> _Val:
        """A node's input with the node definition's default."""
        nodedef = node_definition(node.GetShaderId())
        inp = nodedef.getActiveInput(name) if nodedef is not None else None
        value = _mx_value(inp)
        return self.input(node, name, _const(value if value is not None else (0.0,)))

    def output(self, node: UsdShade.Shader, output: str):
        key = (str(node.GetPath()), output)
        if key not in self.ctx.memo:
            self.ctx.memo[key] = self._evaluate(node, output)
        return self.ctx.memo[key]

    def _evaluate(self, node: UsdShade.Shader, output: str):
        identifier = node.GetShaderId() or ""
        nodedef = node_definition(identifier)
        category = nodedef.getNodeString() if nodedef is not None else identifier
        path = str(node.GetPath())
        handler = getattr(self, f"_n_{category}", None)
        if handler is None:
            raise _Unreduced(category or "(no info:id)", path)
        return handler(node, output)

    # arithmetic
    def combine(self, op: str, a: _Val, b: _Val, where: str) -> _Val:
        n = max(a.n, b.n)
        a, b = _resize(a, n), _resize(b, n)
        if op == "subtract":
            op, b = "add", _affine(b, (-1.0,) * n, (0.0,) * n)
        if op == "divide":
            if b.image is not None:
                b = self.fold(b, "divide", where)
            op, b = "multiply", _const(1.0 / x if x != 0.0 else 0.0 for x in b.value)
        if a.image is None and b.image is not None:
            a, b = b, a
        if b.image is None:
            if op == "add":
                return _affine(a, (1.0,) * n, b.value)
            return _affine(a, b.value, (0.0,) * n)
        if op == "add" and a.image == b.image and a.channels == b.channels:
            value = tuple(x + y for x, y in zip(a.value, b.value, strict=True))
            scale = tuple(x + y for x, y in zip(a.scale, b.scale, strict=True))
            bias = tuple(x + y for x, y in zip(a.bias, b.bias, strict=True))
            return _Val(value, a.image, a.channels, scale, bias)
        return self.combine(op, a, self.fold(b, op, where), where)

    def fold(self, v: _Val, op: str, where: str) -> _Val:
        """A second texture in one lookup: read as its mean (one ``mtlx-two-textures`` warning)."""
        self.warn(warning("mtlx-two-textures", op=op), where)
        return _Val(self.ctx.mean(v, where))

    def warn(self, text: str, node: str) -> None:
        self.ctx.warn(text, node)

    def mix(self, fg: _Val, bg: _Val, m: _Val, where: str) -> _Val:
        """fg * m + bg * (1 - m)."""
        n = max(fg.n, bg.n)
        fg, bg = _resize(fg, n), _resize(bg, n)
        if m.image is None:
            t = m.value[0]
            zero = (0.0,) * n
            return self.combine("add", _affine(fg, (t,) * n, zero), _affine(bg, (1.0 - t,) * n, zero), where)
        if fg.image is None and bg.image is None:
            m = _resize(m, n)
            return _affine(m, tuple(f - b for f, b in zip(fg.value, bg.value, strict=True)), bg.value)
        return self.mix(fg, bg, self.fold(m, "mix", where), where)

    def _binary(self, node, op):
        where = str(node.GetPath())
        return self.combine(op, self.arg(node, "in1"), self.arg(node, "in2"), where)

    def _n_multiply(self, node, output):
        return self._binary(node, "multiply")

    def _n_add(self, node, output):
        return self._binary(node, "add")

    def _n_subtract(self, node, output):
        return self._binary(node, "subtract")

    def _n_divide(self, node, output):
        return self._binary(node, "divide")

    def _n_mix(self, node, output):
        return self.mix(self.arg(node, "fg"), self.arg(node, "bg"), self.arg(node, "mix"), str(node.GetPath()))

    def _n_constant(self, node, output):
        return self.arg(node, "value")

    def _n_dot(self, node, output):
        return self.arg(node, "in")

    def _n_convert(self, node, output):
        return self.arg(node, "in")  # _resize at the consumer does MaterialX's broadcast / truncation

    def _n_extract(self, node, output):
        v = self.arg(node, "in")
        i = int(self.arg(node, "index").value[0])
        if not 0 <= i < v.n:
            i = 0
        if v.image is None:
            return _Val((v.value[i],))
        return _Val((v.value[i],), v.image, (v.channels[i],), (v.scale[i],), (v.bias[i],))

    def _n_invert(self, node, output):
        v = self.arg(node, "in")
        amount = _resize(self.arg(node, "amount"), v.n)
        return _affine(v, (-1.0,) * v.n, amount.value)

    def _n_combine(self, node, output, count: int):
        parts = [self.arg(node, f"in{i + 1}") for i in range(count)]
        images = {p.image for p in parts if p.image is not None}
        if not images:
            return _const(p.value[0] for p in parts)
        if len(images) > 1:  # channels of several images: the first image's, the others as their means
            first = next(p.image for p in parts if p.image is not None)
            parts = [p if p.image in (None, first) else self.fold(p, "combine", str(node.GetPath())) for p in parts]
        image = next(p.image for p in parts if p.image is not None)
        channels, scale, bias = [], [], []
        for p in parts:
            if p.image is None:
                channels.append(0), scale.append(0.0), bias.append(p.value[0])
            else:
                channels.append(p.channels[0]), scale.append(p.scale[0]), bias.append(p.bias[0])
        return _Val(tuple(p.value[0] for p in parts), image, tuple(channels), tuple(scale), tuple(bias))

    def _n_combine2(self, node, output):
        if node.GetShaderId().endswith("vector2"):
            uvs = [self.arg(node, f"in{i + 1}") for i in range(2)]
            if all(u.image is None for u in uvs):
                return _const((uvs[0].value[0], uvs[1].value[0]))
        return self._n_combine(node, output, 2)

    def _n_combine3(self, node, output):
        return self._n_combine(node, output, 3)

    def _n_combine4(self, node, output):
        return self._n_combine(node, output, 4)

    def _n_normalmap(self, node, output):
        """MaterialX normalmap: n = (2 in - 1) with x and y times ``scale``, in tangent space."""
        v = _resize(self.arg(node, "in"), 3)
        s = self.arg(node, "scale")
        sx, sy = (s.value * 2)[:2] if s.n == 1 else s.value[:2]
        return _affine(v, (2.0 * sx, 2.0 * sy, 2.0), (-sx, -sy, -1.0))

    # images
    def _n_image(self, node, output):
        return self._image(node, output, self._coords(node, "texcoord"))

    def _n_tiledimage(self, node, output):
        """tiledimage: uv' = (uv * uvtiling - uvoffset) * realworldtilesize / realworldimagesize (its graph)."""
        uv = self._coords(node, "texcoord")
        tiling, offset = self.arg(node, "uvtiling").value, self.arg(node, "uvoffset").value
        image_size, tile_size = self.arg(node, "realworldimagesize").value, self.arg(node, "realworldtilesize").value
        k = [t / i if i else 1.0 for t, i in zip(tile_size, image_size, strict=False)] + [1.0, 1.0]
        sx, sy = tiling[0] * k[0], (tiling[1] if len(tiling) > 1 else tiling[0]) * k[1]
        ox, oy = offset[0] * k[0], (offset[1] if len(offset) > 1 else 0.0) * k[1]
        return self._image(node, output, _compose_uv((sx, 0.0, -ox, 0.0, sy, -oy), uv))

    def _n_UsdUVTexture(self, node, output):
        uv = self._coords(node, "st")
        scale, bias = (_resize(self.arg(node, n), 4).value for n in ("scale", "bias"))
        wrap = tuple(str(self.raw(node, n) or "periodic") for n in ("wrapS", "wrapT"))
        v = self._image(node, "out", uv, wrap=wrap, fallback=_resize(self.arg(node, "fallback"), 4).value)
        v = _Val(v.value, v.image, (0, 1, 2, 3), (1.0,) * 4, (0.0,) * 4) if v.image is not None else v
        v = _affine(_resize(v, 4), scale, bias)
        pick = {"r": (0,), "g": (1,), "b": (2,), "a": (3,), "rgb": (0, 1, 2)}.get(output, (0, 1, 2, 3))
        if v.image is None:
            return _Val(tuple(v.value[i] for i in pick))
        return _Val(tuple(v.value[i] for i in pick), v.image, tuple(v.channels[i] for i in pick),
                    tuple(v.scale[i] for i in pick), tuple(v.bias[i] for i in pick))  # fmt: skip

    def _image(self, node, output, uv: _UV, wrap=None, fallback=None) -> _Val:
        inp = node.GetInput("file")
        attrs = inp.GetValueProducingAttributes(False) if inp else []
        attr = attrs[0] if attrs else None
        if wrap is None:
            wrap = tuple(str(self.raw(node, n) or "periodic") for n in ("uaddressmode", "vaddressmode"))
        if fallback is None:
            fallback = _resize(self.arg(node, "default"), 4).value
        nodedef = node_definition(node.GetShaderId())
        kind = nodedef.getType() if nodedef is not None else "color3"
        n = {"float": 1, "vector2": 2, "color3": 3, "vector3": 3, "color4": 4, "vector4": 4}.get(kind, 3)
        asset = attr.Get(self.time) if attr is not None else None
        if not isinstance(asset, Sdf.AssetPath) or not asset.path:
            return _const(tuple(fallback)[:n])  # no file: the node's default, as MaterialX reads an empty filename
        color_space = _color_space(attr, node)
        image = _Image(str(node.GetPath()), attr, color_space, tuple(_WRAPS.get(w, "repeat") for w in wrap), uv.m,
                       uv.uv_set, tuple(fallback))  # fmt: skip
        return _texture_val(image, tuple(range(n)))

    # texture coordinates
    def _coords(self, node, name: str) -> _UV:
        inp = node.GetInput(name)
        attrs = inp.GetValueProducingAttributes(False) if inp else []
        if not attrs:
            return _UV()
        base, kind = UsdShade.Utils.GetBaseNameAndType(attrs[0].GetName())
        if kind != UsdShade.AttributeType.Output:
            return _UV()  # a constant coordinate: treated as the default coordinates (MaterialX's default)
        return self.uv(UsdShade.Shader(attrs[0].GetPrim()))

    def uv(self, node: UsdShade.Shader) -> _UV:
        """A node producing texture coordinates, as a primvar and an affine map."""
        nodedef = node_definition(node.GetShaderId() or "")
        category = nodedef.getNodeString() if nodedef is not None else (node.GetShaderId() or "")
        path = str(node.GetPath())
        if category == "texcoord":
            index = int(self.arg(node, "index").value[0])
            return _UV(_PRIMARY_UV if index == 0 else f"{_PRIMARY_UV}{index}")
        if category in ("geompropvalue", "UsdPrimvarReader"):
            name = self.raw(node, "geomprop" if category == "geompropvalue" else "varname")
            return _UV(str(name) if name else _PRIMARY_UV)
        if category in ("multiply", "add", "subtract", "divide"):
            return self._uv_arith(node, category)
        if category == "place2d":
            return self._place2d(node)
        if category == "UsdTransform2d":
            inner = self._coords(node, "in")
            deg = self.arg(node, "rotation").value[0]
            s, t = self.arg(node, "scale").value, self.arg(node, "translation").value
            c, r = math.cos(math.radians(deg)), math.sin(math.radians(deg))
            m = (s[0] * c, -s[1] * r, t[0], s[0] * r, s[1] * c, t[1])  # translate * rotate * scale
            return replace(inner, m=_compose(m, inner.m))
        raise _Unreduced(f"{category} as texture coordinates", path)

    def _uv_arith(self, node, op) -> _UV:
        a_inp = node.GetInput("in1")
        first_uv = bool(a_inp and a_inp.HasConnectedSource())
        uv = self._coords(node, "in1" if first_uv else "in2")
        other = self.arg(node, "in2" if first_uv else "in1")
        if other.image is not None:
            raise _Unreduced(f"{op} of texture coordinates by a texture", str(node.GetPath()))
        k = _resize(other, 2).value
        if op == "multiply":
            m = (k[0], 0.0, 0.0, 0.0, k[1], 0.0)
        elif op == "divide" and first_uv:
            m = (1.0 / k[0] if k[0] else 0.0, 0.0, 0.0, 0.0, 1.0 / k[1] if k[1] else 0.0, 0.0)
        elif op == "add":
            m = (1.0, 0.0, k[0], 0.0, 1.0, k[1])
        elif op == "subtract":
            m = (1.0, 0.0, -k[0], 0.0, 1.0, -k[1]) if first_uv else (-1.0, 0.0, k[0], 0.0, -1.0, k[1])
        else:
            raise _Unreduced("divide by texture coordinates", str(node.GetPath()))
        return replace(uv, m=_compose(m, uv.m))

    def _place2d(self, node) -> _UV:
        """place2d (operationorder 0: scale, rotate, translate about the pivot; MaterialX's NG_place2d)."""
        uv = self._coords(node, "texcoord")
        pivot, scale = self.arg(node, "pivot").value, self.arg(node, "scale").value
        deg, offset = self.arg(node, "rotate").value[0], self.arg(node, "offset").value
        order = int(self.arg(node, "operationorder").value[0])
        c, s = math.cos(math.radians(-deg)), math.sin(math.radians(-deg))
        to_pivot = (1.0, 0.0, -pivot[0], 0.0, 1.0, -pivot[1])
        inv_scale = (1.0 / scale[0] if scale[0] else 0.0, 0.0, 0.0, 0.0, 1.0 / scale[1] if scale[1] else 0.0, 0.0)
        rotate = (c, -s, 0.0, s, c, 0.0)
        move = (1.0, 0.0, -offset[0], 0.0, 1.0, -offset[1])
        back = (1.0, 0.0, pivot[0], 0.0, 1.0, pivot[1])
        steps = (to_pivot, inv_scale, rotate, move, back) if order == 0 else (to_pivot, move, rotate, inv_scale, back)
        m = _IDENTITY_UV
        for step in steps:
            m = _compose(step, m)
        return replace(uv, m=_compose(m, uv.m))


def _compose(outer: tuple, inner: tuple) -> tuple:
    """outer o inner for row-major 2x3 affine maps."""
    a = np.array([*outer, 0.0, 0.0, 1.0]).reshape(3, 3)
    b = np.array([*inner, 0.0, 0.0, 1.0]).reshape(3, 3)
    return tuple(float(x) for x in (a @ b)[:2].ravel())


def _compose_uv(m: tuple, uv: _UV) -> _UV:
    return replace(uv, m=_compose(m, uv.m))


def _floats(value) -> tuple[float, ...]:
    if isinstance(value, bool | int | float):
        return (float(value),)
    try:
        return tuple(float(x) for x in value)
    except TypeError:
        return (0.0,)


def _color_space(attr: Usd.Attribute | None, node: UsdShade.Shader) -> str:
    """How an image node's file is decoded: its ``colorSpace`` (``srgb_texture``, ``acescg``, ... any name
    OpenImageIO's colour configuration knows; MaterialX's names all are), or UsdUVTexture's ``sourceColorSpace``."""
    if node.GetShaderId().startswith("ND_UsdUVTexture"):
        inp = node.GetInput("sourceColorSpace")
        value = inp.Get() if inp else None
        return str(value) if value in ("sRGB", "raw") else "auto"
    name = str(attr.GetColorSpace()) if attr is not None and attr.HasColorSpace() else ""
    return name or "raw"  # untagged: the document's working space (linear); a name: converted by OpenImageIO
