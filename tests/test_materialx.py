"""MaterialX: .mtlx documents referenced by a stage, MaterialX networks authored as UsdShade prims, and the mapping
of standard_surface / open_pbr_surface onto warp_ibl's BSDF.

Truth: the inputs as authored and the MaterialX node definitions (standard library of the ``materialx`` package:
``stdlib_defs.mtlx``, ``bxdf/standard_surface.mtlx``, ``bxdf/open_pbr_surface.mtlx``); the MaterialX spec's
node semantics (``mix`` = fg * mix + bg * (1 - mix), ``normalmap`` = 2 in - 1 with x, y times ``scale``,
``tiledimage`` uv = uv * uvtiling - uvoffset); the equivalent UsdPreviewSurface rendered by warp_ibl itself.
"""

from __future__ import annotations

import subprocess
import sys
from dataclasses import astuple, replace
from pathlib import Path

import numpy as np
import pytest

import warp_ibl
from warp_ibl.scene.description import Material
from warp_ibl.usd import load_scene, support

from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade  # isort: skip

ROOT = Path(__file__).resolve().parents[1]
ASSETS = ROOT.parent / "shared" / "usd_assets"
needs_assets = pytest.mark.skipif(not ASSETS.is_dir(), reason="../shared/usd_assets is absent (shared test assets)")
_T = Sdf.ValueTypeNames
F, C3, F2, V3, TOKEN = _T.Float, _T.Color3f, _T.Float2, _T.Float3, _T.Token
STD = "ND_standard_surface_surfaceshader"


def _shader(stage, path, identifier, **inputs):
    shader = UsdShade.Shader.Define(stage, path)
    shader.CreateIdAttr(identifier)
    for name, (kind, value) in inputs.items():
        shader.CreateInput(name, kind).Set(value)
    return shader


def _material(stage, path, identifier, context="mtlx", **inputs):
    material = UsdShade.Material.Define(stage, path)
    shader = _shader(stage, f"{path}/Surface", identifier, **inputs)
    material.CreateSurfaceOutput(context).ConnectToSource(shader.CreateOutput("out", TOKEN))
    return material, shader


def _ball(stage, path, material):
    sphere = UsdGeom.Sphere.Define(stage, path)
    UsdShade.MaterialBindingAPI.Apply(sphere.GetPrim()).Bind(material)
    return sphere


def _camera(stage):
    cam = UsdGeom.Camera.Define(stage, "/Cam")
    cam.AddTranslateOp().Set(Gf.Vec3d(0, 0, 4))
    cam.CreateFocalLengthAttr(35.0)


def _mat(scene, name):
    return next(m for m in scene.materials if m.name == name)


def _write_png(path: Path, pixels: np.ndarray) -> None:
    import OpenImageIO as oiio

    out = oiio.ImageOutput.create(str(path))
    spec = oiio.ImageSpec(pixels.shape[1], pixels.shape[0], pixels.shape[2], oiio.UINT8)
    out.open(str(path), spec)
    out.write_image(np.ascontiguousarray(pixels))
    out.close()


# ---- standard_surface with constant inputs renders like the equivalent UsdPreviewSurface ---------------------------
def test_constant_standard_surface_renders_like_the_equivalent_preview_surface():
    """base 0.9 x base_color, metalness, specular_roughness and IOR are UsdPreviewSurface's diffuseColor, metallic,
    roughness and ior (both GGX with alpha = roughness^2): the two stages render the same image, and renders with
    other seeds agree within their noise."""
    renders = {}
    for kind in ("mtlx", "preview"):
        stage = Usd.Stage.CreateInMemory()
        _camera(stage)
        if kind == "mtlx":
            base = (0.7 / 0.9, 0.35 / 0.9, 0.2 / 0.9)
            material, _ = _material(stage, "/Look", STD, base=(F, 0.9), base_color=(C3, base), metalness=(F, 0.25),
                                    specular_roughness=(F, 0.45), specular_IOR=(F, 1.7))  # fmt: skip
        else:
            material, _ = _material(stage, "/Look", "UsdPreviewSurface", context="",
                                    diffuseColor=(C3, (0.7, 0.35, 0.2)), metallic=(F, 0.25), roughness=(F, 0.45),
                                    ior=(F, 1.7))  # fmt: skip
            UsdShade.Shader(stage.GetPrimAtPath("/Look/Surface")).CreateOutput("surface", TOKEN)
            material.CreateSurfaceOutput().ConnectToSource(
                UsdShade.Shader(stage.GetPrimAtPath("/Look/Surface")).GetOutput("surface")
            )
        _ball(stage, "/Ball", material)
        scene = load_scene(stage)
        assert scene.warnings == []
        renders[kind] = [warp_ibl.render(scene, spp=8, width=24, height=24, seed=s) for s in (0, 1)]
    np.testing.assert_allclose(renders["mtlx"][0], renders["preview"][0], rtol=1e-5, atol=1e-6)
    a, b = renders["mtlx"][1], renders["preview"][0]
    assert abs(a.mean() / b.mean() - 1.0) < 0.05, (a.mean(), b.mean())  # independent seeds: within noise
    assert a.mean() > 0.02


def test_open_pbr_and_standard_surface_map_alike():
    """The same look in OpenPBR and Standard Surface names gives the same Material (names aside)."""
    stage = Usd.Stage.CreateInMemory()
    common = {"specular_roughness": (F, 0.3), "base_color": (C3, (0.2, 0.4, 0.6))}
    std, _ = _material(stage, "/Std", STD, metalness=(F, 0.5), specular_IOR=(F, 1.4), coat=(F, 0.5),
                       coat_roughness=(F, 0.2), emission=(F, 2.0), emission_color=(C3, (1, 0.5, 0)),
                       transmission=(F, 0.25), thin_walled=(Sdf.ValueTypeNames.Bool, True), **common)  # fmt: skip
    pbr, _ = _material(stage, "/Pbr", "ND_open_pbr_surface_surfaceshader", base_metalness=(F, 0.5),
                       specular_ior=(F, 1.4), coat_weight=(F, 0.5), coat_roughness=(F, 0.2),
                       emission_luminance=(F, 2.0), emission_color=(C3, (1, 0.5, 0)), transmission_weight=(F, 0.25),
                       geometry_thin_walled=(Sdf.ValueTypeNames.Bool, True), **common)  # fmt: skip
    _ball(stage, "/A", std)
    _ball(stage, "/B", pbr)
    scene = load_scene(stage)
    assert scene.warnings == []
    a, b = _mat(scene, "/Std"), _mat(scene, "/Pbr")
    assert astuple(replace(a, name="")) == astuple(replace(b, name=""))
    assert a.metallic == 0.5 and a.transmission == 0.25 and a.thin_walled and a.coat == 0.5
    np.testing.assert_allclose(a.emissive_color, (2.0, 1.0, 0.0))
    np.testing.assert_allclose(a.ior, 1.4, rtol=1e-6)
    np.testing.assert_allclose(a.coat_roughness, 0.2, rtol=1e-6)
    # The base is tinted by the coat colour where the coat covers it: mix(1, coat_color, coat) (both models' graphs).
    np.testing.assert_allclose(a.diffuse_color, (0.2, 0.4, 0.6), rtol=1e-6)


def test_unauthored_inputs_take_the_node_definition_defaults():
    """standard_surface defaults (stdlib): base 1, base_color 0.8, specular_roughness 0.2, specular_IOR 1.5."""
    stage = Usd.Stage.CreateInMemory()
    material, _ = _material(stage, "/Plain", STD)
    _ball(stage, "/A", material)
    mat = _mat(load_scene(stage), "/Plain")
    np.testing.assert_allclose(mat.diffuse_color, (0.8, 0.8, 0.8), rtol=1e-6)
    np.testing.assert_allclose((mat.roughness, mat.ior, mat.metallic, mat.transmission), (0.2, 1.5, 0, 0), rtol=1e-6)


def test_subsurface_is_a_diffuse_lobe_of_the_subsurface_colour():
    """Both models mix the diffuse and subsurface lobes by the subsurface weight; the subsurface lobe is
    approximated by a diffuse one of ``subsurface_color`` (StandardShaderBall's bubblegum is pink this way)."""
    stage = Usd.Stage.CreateInMemory()
    pbr, _ = _material(stage, "/Gum", "ND_open_pbr_surface_surfaceshader", subsurface_weight=(F, 1.0),
                       subsurface_color=(C3, (1.0, 0.22, 0.493)))  # fmt: skip
    std, _ = _material(stage, "/Half", STD, base_color=(C3, (0.2, 0.2, 0.2)), subsurface=(F, 0.5),
                       subsurface_color=(C3, (1.0, 0.6, 0.2)))  # fmt: skip
    _ball(stage, "/A", pbr)
    _ball(stage, "/B", std)
    scene = load_scene(stage)
    assert scene.warnings == []
    np.testing.assert_allclose(_mat(scene, "/Gum").diffuse_color, (1.0, 0.22, 0.493), rtol=1e-6)
    np.testing.assert_allclose(_mat(scene, "/Half").diffuse_color, (0.6, 0.4, 0.2), rtol=1e-6)


def test_specular_weight_and_colour_of_a_dielectric_become_its_f0():
    """specular 0.5 x specular_color on a non-metal: F0 = 0.5 c ((ior - 1) / (ior + 1))^2 (specular workflow)."""
    stage = Usd.Stage.CreateInMemory()
    material, _ = _material(stage, "/Tinted", STD, specular=(F, 0.5), specular_color=(C3, (1.0, 0.5, 0.25)))
    _ball(stage, "/A", material)
    mat = _mat(load_scene(stage), "/Tinted")
    assert mat.use_specular_workflow
    np.testing.assert_allclose(mat.specular_color, np.array([1.0, 0.5, 0.25]) * 0.5 * 0.04, rtol=1e-5)


# ---- node graphs --------------------------------------------------------------------------------------------------
def _image_node(stage, path, file, identifier="ND_image_color3"):
    node = UsdShade.Shader.Define(stage, path)
    node.CreateIdAttr(identifier)
    node.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath(str(file)))
    return node


def test_mix_multiply_normalmap_and_place2d_reduce_to_one_texture_lookup(tmp_path):
    """base_color = mix(fg = image * 0.5, bg = (0.2, 0.4, 0.6), mix = 0.25): scale 0.125, bias 0.75 bg; the image's
    coordinates through place2d (scale 2, offset (0.1, 0); NG_place2d_vector2): uv' = uv / scale - offset;
    normal = normalmap of an image with scale 0.5: 2 in - 1 with x and y halved, i.e. scale (1, 1, 2), bias
    (-0.5, -0.5, -1)."""
    png = tmp_path / "albedo.png"
    _write_png(png, np.full((4, 4, 3), 128, np.uint8))
    stage = Usd.Stage.CreateInMemory()
    material, surface = _material(stage, "/Look", STD)
    uv = _shader(stage, "/Look/UV", "ND_texcoord_vector2")
    place = _shader(stage, "/Look/Place", "ND_place2d_vector2", scale=(F2, (2.0, 2.0)), offset=(F2, (0.1, 0.0)))
    place.CreateInput("texcoord", F2).ConnectToSource(uv.CreateOutput("out", F2))
    image = _image_node(stage, "/Look/Image", png)
    image.CreateInput("texcoord", F2).ConnectToSource(place.CreateOutput("out", F2))
    half = _shader(stage, "/Look/Half", "ND_multiply_color3FA", in2=(F, 0.5))
    half.CreateInput("in1", C3).ConnectToSource(image.CreateOutput("out", C3))
    mix = _shader(stage, "/Look/Mix", "ND_mix_color3", bg=(C3, (0.2, 0.4, 0.6)), mix=(F, 0.25))
    mix.CreateInput("fg", C3).ConnectToSource(half.CreateOutput("out", C3))
    surface.CreateInput("base_color", C3).ConnectToSource(mix.CreateOutput("out", C3))
    bump = _image_node(stage, "/Look/Bump", png, "ND_image_vector3")
    normal = _shader(stage, "/Look/Normal", "ND_normalmap_float", scale=(F, 0.5))
    normal.CreateInput("in", V3).ConnectToSource(bump.CreateOutput("out", V3))
    surface.CreateInput("normal", V3).ConnectToSource(normal.CreateOutput("out", V3))
    _ball(stage, "/Ball", material)
    scene = load_scene(stage)
    # The material is read whole; only its normal map cannot apply to a sphere (no uv tangents).
    assert [support.kind_of(w).key for w in scene.warnings] == ["normal-map-on-shape"], scene.warnings
    mat = _mat(scene, "/Look")
    tex = scene.textures[mat.diffuse_texture]
    np.testing.assert_allclose(tex.scale[:3], [0.125] * 3)
    np.testing.assert_allclose(tex.bias[:3], [0.15, 0.3, 0.45], rtol=1e-6)
    np.testing.assert_allclose(tex.uv_transform, (0.5, 0, -0.1, 0, 0.5, 0), atol=1e-7)
    assert tex.uv_set == "st" and (tex.wrap_s, tex.wrap_t) == ("repeat", "repeat")
    texel = 128 / 255  # an untagged image is in the document's working space: linear (raw)
    np.testing.assert_allclose(mat.diffuse_color, 0.125 * texel + np.array([0.15, 0.3, 0.45]), rtol=1e-5)
    ntex = scene.textures[mat.normal_texture]
    np.testing.assert_allclose(ntex.scale[:3], (1, 1, 2))
    np.testing.assert_allclose(ntex.bias[:3], (-0.5, -0.5, -1))
    assert ntex.uv_transform == (1, 0, 0, 0, 1, 0)


def test_tiledimage_and_address_modes(tmp_path):
    """tiledimage uvtiling (3, 2) and uvoffset (0.5, 0): uv' = uv * tiling - offset; clamp / mirror address modes
    and a float image read on roughness (channel 0) with an sRGB-tagged colour image beside it (decoded)."""
    png = tmp_path / "t.png"
    _write_png(png, np.full((2, 2, 3), 255, np.uint8))
    stage = Usd.Stage.CreateInMemory()
    material, surface = _material(stage, "/Look", STD)
    tiled = _image_node(stage, "/Look/Tiled", png, "ND_tiledimage_float")
    tiled.CreateInput("uvtiling", F2).Set((3.0, 2.0))
    tiled.CreateInput("uvoffset", F2).Set((0.5, 0.0))
    surface.CreateInput("specular_roughness", F).ConnectToSource(tiled.CreateOutput("out", F))
    grey = tmp_path / "grey.png"
    _write_png(grey, np.full((2, 2, 3), 128, np.uint8))
    color = _image_node(stage, "/Look/Color", grey)
    color.GetInput("file").GetAttr().SetColorSpace("srgb_texture")
    color.CreateInput("uaddressmode", Sdf.ValueTypeNames.String).Set("clamp")
    color.CreateInput("vaddressmode", Sdf.ValueTypeNames.String).Set("mirror")
    surface.CreateInput("base_color", C3).ConnectToSource(color.CreateOutput("out", C3))
    _ball(stage, "/Ball", material)
    scene = load_scene(stage)
    assert scene.warnings == []
    mat = _mat(scene, "/Look")
    rough = scene.textures[mat.roughness_texture]
    assert mat.roughness_channel == 0
    np.testing.assert_allclose(rough.uv_transform, (3, 0, -0.5, 0, 2, 0))
    base = scene.textures[mat.diffuse_texture]
    assert (base.wrap_s, base.wrap_t) == ("clamp", "mirror")
    srgb = ((128 / 255 + 0.055) / 1.055) ** 2.4  # IEC 61966-2-1 decoding of the tagged srgb_texture
    np.testing.assert_allclose(mat.diffuse_color, [srgb] * 3, rtol=1e-3)  # base 1 (the default) x the texel


def test_two_textures_in_one_input_read_the_second_as_its_mean(tmp_path):
    """base_color = image A x image B: A is looked up, scaled by B's mean (one warning naming the node)."""
    a, b = tmp_path / "a.png", tmp_path / "b.png"
    _write_png(a, np.full((2, 2, 3), 255, np.uint8))
    _write_png(b, np.array([[[0, 0, 0]], [[255, 255, 255]]], np.uint8))  # mean 0.5 (raw)
    stage = Usd.Stage.CreateInMemory()
    material, surface = _material(stage, "/Look", STD)
    product = _shader(stage, "/Look/Product", "ND_multiply_color3")
    product.CreateInput("in1", C3).ConnectToSource(_image_node(stage, "/Look/A", a).CreateOutput("out", C3))
    product.CreateInput("in2", C3).ConnectToSource(_image_node(stage, "/Look/B", b).CreateOutput("out", C3))
    surface.CreateInput("base_color", C3).ConnectToSource(product.CreateOutput("out", C3))
    _ball(stage, "/Ball", material)
    scene = load_scene(stage)
    assert len(scene.warnings) == 1 and support.kind_of(scene.warnings[0]).key == "mtlx-two-textures"
    assert "/Look (/Look/Product)" in scene.warnings[0]
    mat = _mat(scene, "/Look")
    tex = scene.textures[mat.diffuse_texture]
    assert tex.name.endswith("a.png")
    np.testing.assert_allclose(tex.scale[:3], [0.5] * 3)


def test_an_image_node_without_a_file_is_its_default():
    """An image with no file reads its ``default`` (MaterialX): emission = extract(image) x convert(image) of one
    file-less image is 0 with no warning (the shader ball's neutral material), base_color its default colour."""
    stage = Usd.Stage.CreateInMemory()
    material, surface = _material(stage, "/Look", STD)
    image = _shader(stage, "/Look/Image", "ND_image_vector3", default=(V3, (0.25, 0.5, 0.75)))
    out = image.CreateOutput("out", V3)
    pick = _shader(stage, "/Look/Pick", "ND_extract_vector3")
    pick.CreateInput("in", V3).ConnectToSource(out)
    colour = _shader(stage, "/Look/Colour", "ND_convert_vector3_color3")
    colour.CreateInput("in", V3).ConnectToSource(out)
    surface.CreateInput("emission", F).ConnectToSource(pick.CreateOutput("out", F))
    surface.CreateInput("emission_color", C3).ConnectToSource(colour.CreateOutput("out", C3))
    surface.CreateInput("base_color", C3).ConnectToSource(colour.GetOutput("out"))
    _ball(stage, "/Ball", material)
    scene = load_scene(stage)
    assert scene.warnings == []
    mat = _mat(scene, "/Look")
    np.testing.assert_allclose(mat.emissive_color, np.array([0.25, 0.5, 0.75]) * 0.25)
    np.testing.assert_allclose(mat.diffuse_color, (0.25, 0.5, 0.75))
    assert mat.diffuse_texture == -1 and mat.emissive_texture == -1


def test_a_geompropvalue_uv_set_is_the_primvar_the_mesh_reads(tmp_path):
    """An image whose texcoord is geompropvalue("uv2"): the texture's uv_set and the mesh's uvs are primvars:uv2
    (not primvars:st, which the mesh also has)."""
    png = tmp_path / "t.png"
    _write_png(png, np.full((2, 2, 3), 200, np.uint8))
    stage = Usd.Stage.CreateInMemory()
    material, surface = _material(stage, "/Look", STD)
    reader = _shader(stage, "/Look/Uv2", "ND_geompropvalue_vector2")
    reader.CreateInput("geomprop", Sdf.ValueTypeNames.String).Set("uv2")
    image = _image_node(stage, "/Look/Image", png)
    image.CreateInput("texcoord", F2).ConnectToSource(reader.CreateOutput("out", F2))
    surface.CreateInput("base_color", C3).ConnectToSource(image.CreateOutput("out", C3))
    mesh = UsdGeom.Mesh.Define(stage, "/Tri")
    mesh.CreatePointsAttr([(0, 0, 0), (1, 0, 0), (0, 1, 0)])
    mesh.CreateFaceVertexCountsAttr([3])
    mesh.CreateFaceVertexIndicesAttr([0, 1, 2])
    mesh.CreateSubdivisionSchemeAttr("none")
    pv = UsdGeom.PrimvarsAPI(mesh)
    pv.CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex).Set([(9, 9)] * 3)
    uv2 = [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0)]
    pv.CreatePrimvar("uv2", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex).Set(uv2)
    UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(material)
    scene = load_scene(stage)
    assert scene.warnings == []
    assert scene.textures[_mat(scene, "/Look").diffuse_texture].uv_set == "uv2"
    np.testing.assert_allclose(scene.meshes[0].corner_uvs, uv2)


def test_an_unsupported_node_kind_is_one_warning_naming_material_and_node():
    """Two materials feed base_color from a noise node: one warning line (one kind), naming the first material and
    its node; the input takes its node-definition default (0.8 grey)."""
    stage = Usd.Stage.CreateInMemory()
    for name in ("A", "B"):
        material, surface = _material(stage, f"/{name}", STD)
        noise = _shader(stage, f"/{name}/Noise", "ND_noise2d_color3")
        surface.CreateInput("base_color", C3).ConnectToSource(noise.CreateOutput("out", C3))
        _ball(stage, f"/Ball{name}", material)
    scene = load_scene(stage)
    lines = [w for w in scene.warnings if support.kind_of(w) is support.WARNING_KINDS["mtlx-node"]]
    assert len(lines) == 1 and len(scene.warnings) == 1, scene.warnings
    assert "noise2d" in lines[0] and "/A (/A/Noise)" in lines[0] and "/B (/B/Noise)" in lines[0], lines
    np.testing.assert_allclose(_mat(scene, "/A").diffuse_color, (0.8, 0.8, 0.8), rtol=1e-6)


def test_unmodelled_inputs_are_one_warning_when_authored_away_from_their_defaults():
    stage = Usd.Stage.CreateInMemory()
    quiet, _ = _material(stage, "/Quiet", STD, sheen=(F, 0.0))  # authored at its default: no warning
    loud, _ = _material(stage, "/Loud", STD, sheen=(F, 0.7), thin_film_thickness=(F, 0.2))
    _ball(stage, "/A", quiet)
    _ball(stage, "/B", loud)
    scene = load_scene(stage)
    assert len(scene.warnings) == 2, scene.warnings
    assert all(support.kind_of(w).key == "mtlx-input-ignored" and "/Loud" in w for w in scene.warnings)


# ---- .mtlx documents ----------------------------------------------------------------------------------------------
_DOC = """<?xml version="1.0"?>
<materialx version="1.38" colorspace="lin_rec709">
  <nodegraph name="NG_look">
    <tiledimage name="albedo" type="color3">
      <input name="file" type="filename" value="maps/albedo.png" colorspace="srgb_texture" />
      <input name="uvtiling" type="vector2" value="4.0, 4.0" />
    </tiledimage>
    <multiply name="darker" type="color3">
      <input name="in1" type="color3" nodename="albedo" />
      <input name="in2" type="color3" value="0.5, 0.5, 0.5" />
    </multiply>
    <output name="out_color" type="color3" nodename="darker" />
  </nodegraph>
  <standard_surface name="SR_look" type="surfaceshader">
    <input name="base_color" type="color3" nodegraph="NG_look" output="out_color" />
    <input name="specular_roughness" type="float" value="0.35" />
    <input name="metalness" type="float" value="1" />
  </standard_surface>
  <surfacematerial name="Look" type="material">
    <input name="surfaceshader" type="surfaceshader" nodename="SR_look" />
  </surfacematerial>
  <standard_surface name="SR_glass" type="surfaceshader">
    <input name="transmission" type="float" value="1" />
    <input name="specular_IOR" type="float" value="1.45" />
  </standard_surface>
  <surfacematerial name="Glass" type="material">
    <input name="surfaceshader" type="surfaceshader" nodename="SR_glass" />
  </surfacematerial>
</materialx>
"""


_MORE = """<?xml version="1.0"?>
<materialx version="1.39">
  <open_pbr_surface name="SR_red" type="surfaceshader">
    <input name="base_color" type="color3" value="0.9, 0.1, 0.1" />
  </open_pbr_surface>
  <surfacematerial name="Red" type="material">
    <input name="surfaceshader" type="surfaceshader" nodename="SR_red" />
  </surfacematerial>
  <surfacematerial name="Look" type="material">
    <input name="surfaceshader" type="surfaceshader" nodename="SR_red" />
  </surfacematerial>
</materialx>
"""


def _doc_stage(tmp_path) -> Path:
    (tmp_path / "maps").mkdir()
    _write_png(tmp_path / "maps" / "albedo.png", np.full((2, 2, 3), 255, np.uint8))
    (tmp_path / "looks.mtlx").write_text(_DOC)
    (tmp_path / "more.mtlx").write_text(_MORE)
    stage = Usd.Stage.CreateNew(str(tmp_path / "scene.usda"))
    stage.DefinePrim("/World/Looks").GetReferences().AddReference("./looks.mtlx", "/MaterialX/Materials")
    both = stage.DefinePrim("/World/Mx").GetReferences()  # two documents on one prim, default target /MaterialX
    both.AddReference("./looks.mtlx")
    both.AddReference("./more.mtlx")
    looks, mx = "/World/Looks", "/World/Mx/Materials"
    for name, look in (
        ("Ball", f"{looks}/Look"),
        ("Lens", f"{looks}/Glass"),
        ("Red", f"{mx}/Red"),
        ("Top", f"{mx}/Look"),
    ):
        sphere = UsdGeom.Sphere.Define(stage, f"/World/{name}")
        UsdShade.MaterialBindingAPI.Apply(sphere.GetPrim()).GetDirectBindingRel().SetTargets([look])
    stage.GetRootLayer().Save()
    return tmp_path / "scene.usda"


def test_a_referenced_mtlx_document_loads(tmp_path):
    """The documents' materials appear at the referencing prim (the arc's target /MaterialX/Materials mapped onto
    /World/Looks), their graphs reduced: albedo (sRGB) x 0.5 tiled 4 times; the glass is transmission 1."""
    path = _doc_stage(tmp_path)
    for source in (str(path), Usd.Stage.Open(str(path))):
        scene = load_scene(source)
        assert scene.warnings == [], scene.warnings
        look, glass = _mat(scene, "/World/Looks/Look"), _mat(scene, "/World/Looks/Glass")
        tex = scene.textures[look.diffuse_texture]
        assert Path(tex.name) == tmp_path / "maps" / "albedo.png"
        np.testing.assert_allclose(tex.scale[:3], [0.5] * 3)
        np.testing.assert_allclose(tex.uv_transform, (4, 0, 0, 0, 4, 0))
        np.testing.assert_allclose(look.diffuse_color, [0.5] * 3, rtol=1e-4)
        assert look.metallic == 1.0 and abs(look.roughness - 0.35) < 1e-6
        assert glass.transmission == 1.0 and abs(glass.ior - 1.45) < 1e-6
        # Both documents' materials are under /World/Mx/Materials; "Look", in both, is the stronger (first) arc's.
        np.testing.assert_allclose(_mat(scene, "/World/Mx/Materials/Red").diffuse_color, (0.9, 0.1, 0.1), rtol=1e-6)
        assert _mat(scene, "/World/Mx/Materials/Look").metallic == 1.0
    # Loading a stage object again replaces the translation: one session sublayer, not one per load.
    stage = Usd.Stage.Open(str(path))
    load_scene(stage)
    load_scene(stage)
    assert len(stage.GetSessionLayer().subLayerPaths) == 1


def test_a_mtlx_document_that_does_not_parse_is_one_warning_and_no_usd_noise(tmp_path):
    path = _doc_stage(tmp_path)
    (tmp_path / "looks.mtlx").write_text("<materialx version='1.38'><oops></materialx>")
    code = f"import warp_ibl; s = warp_ibl.load_scene({str(path)!r}); print(s.warnings)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "Cannot determine file format" not in out.stderr and "_ReportErrors" not in out.stderr, out.stderr
    warnings = eval(out.stdout)  # noqa: S307 - our own repr of a list of str
    assert len(warnings) == 1 and support.kind_of(warnings[0]).key == "mtlx-unreadable", warnings
    assert "looks.mtlx" in warnings[0]


# ---- the shared assets --------------------------------------------------------------------------------------------
@needs_assets
@pytest.mark.parametrize(
    "asset",
    [
        "MaterialXTest/basic_flatten.usda",
        "MaterialXTest/basic.usda",
        "TextureCoordinateTest/TextureCoordinateTestMaterialX.usda",
    ],
)
def test_shared_materialx_assets_load_without_material_warnings(asset):
    scene = load_scene(str(ASSETS / asset))
    assert scene.warnings == [], scene.warnings
    named = [m for m in scene.materials if "MaterialX" in m.name]
    assert named and all(m != Material(name=m.name) for m in named)


@needs_assets
def test_textured_materialx_asset_warns_only_for_its_absent_texture():
    """basicTextured: brass_color.jpg is absent from the shared copy (../shared/usd_assets/README.md), so its
    colour falls back (one texture warning). The roughness map loads, read raw (untagged: the document's linear
    working space), and feeds coat_roughness as a texture too."""
    for asset in ("basicTextured_flatten.usda", "basicTextured.usda"):
        scene = load_scene(str(ASSETS / "MaterialXTest" / asset))
        kinds = sorted(support.kind_of(w).key for w in scene.warnings)
        assert kinds == ["texture-missing"], scene.warnings
        assert "brass_color.jpg" in next(w for w in scene.warnings if "texture file" in w)
        brass = _mat(scene, "/MaterialX/Materials/Tiled_Brass")
        assert brass.metallic == 1.0 and brass.coat == 1.0
        assert scene.textures[brass.roughness_texture].name.endswith("brass_roughness.jpg")
        assert scene.textures[brass.coat_roughness_texture].name.endswith("brass_roughness.jpg")


def test_bundled_glass_is_standard_surface_transmission():
    for name in ("race", "default"):
        scene = load_scene(str(ROOT / "usd_scenes" / f"{name}.usda"))
        glass = _mat(scene, "/World/Looks/Glass")
        assert (glass.transmission, glass.opacity, glass.ior, glass.roughness) == (1.0, 1.0, 1.5, 0.0)


def test_mitsuba_converter_maps_transmission_to_its_dielectric():
    """transmission 1 is Mitsuba's dielectric (int_ior = ior); 0 < transmission < 1 a blendbsdf of the opaque
    BSDF and the dielectric with that weight (warp_ibl picks the glass lobe with probability transmission)."""
    from warp_ibl.testing import mitsuba_scene as ms

    glass = ms.bsdf_dict(Material(transmission=1.0, roughness=0.0, ior=1.45))
    assert glass == {"type": "dielectric", "int_ior": 1.45, "ext_ior": 1.0}
    rough = ms.bsdf_dict(Material(transmission=1.0, roughness=0.5, ior=1.5))
    assert rough["type"] == "roughdielectric" and rough["alpha"] == 0.25
    part = ms.bsdf_dict(Material(transmission=0.3, roughness=0.5, diffuse_color=(0.5, 0.5, 0.5)))
    assert part["type"] == "blendbsdf" and part["weight"] == 0.3
    assert part["bsdf_1"]["type"] == "roughdielectric" and part["bsdf_0"]["type"] == "twosided"
    assert ms.material_kind(Material(transmission=1.0)) == "dielectric"
    assert ms.material_kind(Material()) == "coated"


def test_mtlx_references_inside_instanced_prototypes_are_found_and_applied(tmp_path):
    """An asset whose Looks prim references a .mtlx document, placed twice as instanceable references: the
    document's materials compose inside the shared prototype (the instances stay instances, one prototype) and
    bind to both instances' spheres, with no warning; a non-instanced placement agrees."""
    (tmp_path / "more.mtlx").write_text(_MORE)
    asset = Usd.Stage.CreateNew(str(tmp_path / "asset.usda"))
    root = UsdGeom.Xform.Define(asset, "/Asset")
    asset.SetDefaultPrim(root.GetPrim())
    asset.DefinePrim("/Asset/Looks").GetReferences().AddReference("./more.mtlx", "/MaterialX/Materials")
    ball = UsdGeom.Sphere.Define(asset, "/Asset/Ball")
    UsdShade.MaterialBindingAPI.Apply(ball.GetPrim()).GetDirectBindingRel().SetTargets(["/Asset/Looks/Red"])
    asset.GetRootLayer().Save()
    stage = Usd.Stage.CreateNew(str(tmp_path / "scene.usda"))
    for i, name in enumerate(("A", "B", "Plain")):
        prim = UsdGeom.Xform.Define(stage, f"/World/{name}").GetPrim()
        prim.GetReferences().AddReference("./asset.usda")
        prim.SetInstanceable(name != "Plain")
        UsdGeom.XformCommonAPI(prim).SetTranslate(Gf.Vec3d(3.0 * i, 0, 0))
    stage.GetRootLayer().Save()
    for source in (str(tmp_path / "scene.usda"), Usd.Stage.Open(str(tmp_path / "scene.usda"))):
        scene = load_scene(source)
        assert scene.warnings == [], scene.warnings
        assert len(scene.shapes) == 3
        for shape in scene.shapes:
            m = scene.materials[shape.material]
            np.testing.assert_allclose(m.diffuse_color, (0.9, 0.1, 0.1), rtol=1e-6)
    stage = Usd.Stage.Open(str(tmp_path / "scene.usda"))
    load_scene(stage)
    assert stage.GetPrimAtPath("/World/A").IsInstance() and stage.GetPrimAtPath("/World/B").IsInstance()
    assert len(stage.GetPrototypes()) == 1


def test_a_variant_that_switches_mtlx_documents_prints_no_usd_noise(tmp_path):
    """Selecting a variant whose arm references another .mtlx recomposes the stage: USD's 'Cannot determine file
    format' warnings about the documents are dropped there too, and the selected document's material binds."""
    (tmp_path / "looks.mtlx").write_text(_DOC)
    (tmp_path / "more.mtlx").write_text(_MORE)
    stage = Usd.Stage.CreateNew(str(tmp_path / "scene.usda"))
    looks = stage.DefinePrim("/World/Looks")
    vset = looks.GetVariantSets().AddVariantSet("look")
    for name, doc in (("a", "./looks.mtlx"), ("b", "./more.mtlx")):
        vset.AddVariant(name)
        vset.SetVariantSelection(name)
        with vset.GetVariantEditContext():
            looks.GetReferences().AddReference(doc, "/MaterialX/Materials")
    vset.SetVariantSelection("a")
    ball = UsdGeom.Sphere.Define(stage, "/World/Ball")
    UsdShade.MaterialBindingAPI.Apply(ball.GetPrim()).GetDirectBindingRel().SetTargets(["/World/Looks/Red"])
    stage.GetRootLayer().Save()
    code = (f"import warp_ibl; s = warp_ibl.load_scene({str(tmp_path / 'scene.usda')!r}, variants=['look=b']); "
            f"print(repr((s.warnings, s.materials[s.shapes[0].material].diffuse_color)))")  # fmt: skip
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "Cannot determine file format" not in out.stderr and "_ReportErrors" not in out.stderr, out.stderr
    warnings, colour = eval(out.stdout)  # noqa: S307 - our own repr of a tuple
    assert warnings == []
    np.testing.assert_allclose(colour, (0.9, 0.1, 0.1), rtol=1e-6)  # more.mtlx's Red, from variant b
