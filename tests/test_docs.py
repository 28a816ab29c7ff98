"""The documentation is kept true by these checks.

- docs/usd_support.md holds exactly the tables ``warp_ibl.usd.support`` generates (the single source of truth);
- every warning the loader emits is a warning kind of that table marked "approximated" or "warned-and-skipped":
  the bundled scenes and a stage written here that triggers every kind the table lists are loaded, and each
  warning line must match exactly one kind's template; every warning site in ``warp_ibl/usd`` takes its text
  from ``support.warning`` with a key of the table;
- the README's module table names every sub-package and top-level module of ``warp_ibl/`` and nothing else;
- docs/cli.md names every option of ``warp-ibl render`` and ``warp-ibl preview``;
- relative links in README.md and docs/*.md point at files that exist.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import numpy as np
import pytest

from warp_ibl.scene import SceneError
from warp_ibl.usd import load_scene, support  # registers the schema before pxr.Usd is used

from pxr import Sdf, Usd, UsdGeom, UsdLux, UsdRender, UsdShade  # isort: skip
from skel_scenes import skinned_strip  # isort: skip

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "warp_ibl"


# ---- (a) the support table -----------------------------------------------------------------------------------
def test_usd_support_doc_matches_the_table():
    text = (ROOT / "docs" / "usd_support.md").read_text()
    assert support.doc_block(text) == support.markdown_tables(), (
        "docs/usd_support.md is out of date: run `python -c 'import warp_ibl.usd.support as s; s.update_doc()'`"
    )


def test_table_rows_are_well_formed():
    assert len(support.BY_KEY) == len(support.FEATURES), "feature keys must be unique"
    for f in support.FEATURES:
        assert f.family in support.FAMILIES and f.status in support.STATUSES, f
        assert re.fullmatch(r"[a-z0-9-]+", f.key), f.key
        if f.warning:
            assert f.status != support.SUPPORTED, f"{f.key}: a warning kind cannot be 'supported'"
    for family in support.FAMILIES:
        assert any(f.family == family for f in support.FEATURES), family


# ---- (b) every warning the loader emits is a kind of the table ----------------------------------------------
def _kinds(warnings: list[str]) -> set[str]:
    found = set()
    for line in warnings:
        matches = support.kinds_of(line)
        assert len(matches) == 1, f"warning {line!r} matches {[m.key for m in matches]} (need exactly one kind)"
        assert matches[0].status in (support.APPROXIMATED, support.SKIPPED), (line, matches[0])
        found.add(matches[0].key)
    return found


@pytest.mark.parametrize("path", sorted((ROOT / "usd_scenes").glob("*.usda")), ids=lambda p: p.name)
def test_bundled_scene_warnings_are_table_kinds(path):
    _kinds(load_scene(path).warnings)


def _png(path: Path, rgb: np.ndarray) -> None:
    import OpenImageIO as oiio

    assert oiio.ImageBuf(np.ascontiguousarray(rgb.astype(np.uint8))).write(str(path))


def _triangle(stage, path, **attrs) -> UsdGeom.Mesh:
    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreatePointsAttr([(0, 0, 0), (1, 0, 0), (0, 1, 0)])
    mesh.CreateFaceVertexCountsAttr([3])
    mesh.CreateFaceVertexIndicesAttr([0, 1, 2])
    for name, value in attrs.items():
        mesh.GetPrim().GetAttribute(name).Set(value)
    return mesh


def _surface(stage, path) -> tuple[UsdShade.Material, UsdShade.Shader]:
    material = UsdShade.Material.Define(stage, path)
    shader = UsdShade.Shader.Define(stage, f"{path}/surface")
    shader.CreateIdAttr("UsdPreviewSurface")
    material.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
    return material, shader


def _shader(stage, path, shader_id, output, output_type=Sdf.ValueTypeNames.Float3) -> UsdShade.Output:
    shader = UsdShade.Shader.Define(stage, path)
    shader.CreateIdAttr(shader_id)
    return shader.CreateOutput(output, output_type)


def _texture(stage, path, file, output, output_type=Sdf.ValueTypeNames.Float3) -> UsdShade.Output:
    out = _shader(stage, path, "UsdUVTexture", output, output_type)
    UsdShade.Shader(out.GetPrim()).CreateInput("file", Sdf.ValueTypeNames.Asset).Set(str(file))
    return out


def _bound(stage, path, material):
    """A sphere at ``path`` bound to ``material``."""
    sphere = UsdGeom.Sphere.Define(stage, path)
    UsdShade.MaterialBindingAPI.Apply(sphere.GetPrim()).Bind(material)
    return sphere


def _every_warning_stage(tmp_path: Path) -> Usd.Stage:
    """One stage that makes the loader emit every warning kind of the support table."""
    stage = Usd.Stage.CreateNew(str(tmp_path / "warnings.usda"))
    f3, f1, token = Sdf.ValueTypeNames.Float3, Sdf.ValueTypeNames.Float, Sdf.ValueTypeNames.Token
    # UsdLux: the first dome has a missing texture, an unsupported format and a colour temperature; a second dome.
    sky = UsdLux.DomeLight.Define(stage, "/Sky")
    sky.CreateTextureFileAttr(Sdf.AssetPath(str(tmp_path / "no_sky.exr")))
    sky.CreateTextureFormatAttr("mirroredBall")
    sky.CreateEnableColorTemperatureAttr(True)
    UsdLux.DomeLight.Define(stage, "/Sky2")
    # Lights with what is not modelled: shaping, shadows off, linking, multipliers, filters; an unsupported kind.
    spot = UsdLux.SphereLight.Define(stage, "/Spot")
    UsdLux.ShapingAPI.Apply(spot.GetPrim()).CreateShapingConeAngleAttr(30.0)
    UsdLux.ShadowAPI.Apply(spot.GetPrim()).CreateShadowEnableAttr(False)
    spot.CreateDiffuseAttr(0.5)
    linked = UsdLux.LightAPI(UsdLux.RectLight.Define(stage, "/Linked").GetPrim())
    linked.GetLightLinkCollectionAPI().CreateExcludesRel().AddTarget("/Flat")
    linked.CreateFiltersRel().AddTarget("/Spot")
    UsdLux.PortalLight.Define(stage, "/Portal")
    # A MaterialX document that does not parse
    (tmp_path / "look.mtlx").write_text('<?xml version="1.0"?>\n<materialx version="1.38"><oops></materialx>\n')
    stage.DefinePrim("/MxLook").GetReferences().AddReference(str(tmp_path / "look.mtlx"))
    # UsdGeom
    cam = UsdGeom.Camera.Define(stage, "/Cam")
    cam.CreateProjectionAttr(UsdGeom.Tokens.orthographic)
    cam.CreateFStopAttr(2.8)
    UsdGeom.Sphere.Define(stage, "/Flat").AddScaleOp().Set((0.0, 1.0, 1.0))
    UsdGeom.Sphere.Define(stage, "/Dot").CreateRadiusAttr(0.0)
    cyl = UsdGeom.Cylinder_1.Define(stage, "/Taper")
    cyl.CreateRadiusTopAttr(1.0)
    cyl.CreateRadiusBottomAttr(0.5)
    UsdGeom.Points.Define(stage, "/Pts")
    stage.DefinePrim("/Weird", "NoSuchSchemaType")
    skinned_strip(stage, "/Skinned", blend_shapes=True)  # skinned, but its blend shapes are not applied
    stage.DefinePrim("/Instancer/Protos/P/Skel", "SkelRoot")  # skinning inside a prototype is not applied
    UsdRender.Settings.Define(stage, "/Render/A")  # two settings prims and none chosen
    UsdRender.Settings.Define(stage, "/Render/B")
    mesh = _triangle(stage, "/Degenerate")  # the fallback subdivisionScheme is catmullClark
    mesh.GetFaceVertexCountsAttr().Set([3, 2])
    mesh.GetFaceVertexIndicesAttr().Set([0, 1, 2, 0, 1])
    UsdGeom.Mesh.Define(stage, "/Empty")
    pi = UsdGeom.PointInstancer.Define(stage, "/Instancer")
    proto = UsdGeom.Xform.Define(stage, "/Instancer/Protos/P")
    UsdLux.DomeLight.Define(stage, "/Instancer/Protos/P/Dome")
    UsdLux.SphereLight.Define(stage, "/Instancer/Protos/P/Lamp")
    UsdGeom.Sphere.Define(stage, "/Instancer/Protos/P/Ball")
    pi.CreatePrototypesRel().SetTargets([proto.GetPath(), Sdf.Path("/Instancer/Protos/Gone")])
    pi.CreateProtoIndicesAttr([0])
    pi.CreatePositionsAttr([(0.0, 0.0, 0.0)])
    # UsdShade
    image = tmp_path / "grey.png"
    _png(image, np.full((4, 4, 3), 128))
    material, shader = _surface(stage, "/Looks/Textures")
    shader.CreateInput("diffuseColor", f3).ConnectToSource(_texture(stage, "/Looks/Textures/Gone", "gone.png", "r", f1))
    shader.CreateInput("roughness", f1).ConnectToSource(_texture(stage, "/Looks/Textures/Udim", "t.<UDIM>.png", "rgb"))
    shader.CreateInput("ior", f1).ConnectToSource(_texture(stage, "/Looks/Textures/Grey", image, "r", f1))
    grey = UsdShade.Shader(stage.GetPrimAtPath("/Looks/Textures/Grey"))
    grey.CreateInput("wrapS", Sdf.ValueTypeNames.Token).Set("bogus")  # an unknown wrap mode
    shader.CreateInput("metallic", f1).ConnectToSource(_shader(stage, "/Looks/Textures/Mx", "ND_image_float", "out"))
    shader.CreateInput("displacement", f1).Set(1.0)  # clearcoat is modelled now
    normal = _texture(stage, "/Looks/Textures/Normal", image, "rgb")
    shader.CreateInput("normal", Sdf.ValueTypeNames.Normal3f).ConnectToSource(normal)  # on a sphere: not applied
    _bound(stage, "/Textured", material)
    material, shader = _surface(stage, "/Looks/Clamped")
    shader.CreateInput("roughness", f1).Set(2.0)
    _bound(stage, "/Rough", material)
    material, shader = _surface(stage, "/Looks/Transformed")
    tex = _texture(stage, "/Looks/Transformed/Tex", image, "rgb")
    shader.CreateInput("diffuseColor", f3).ConnectToSource(tex)
    xf = _shader(stage, "/Looks/Transformed/Xf", "UsdTransform2d", "result", Sdf.ValueTypeNames.Float2)
    UsdShade.Shader(tex.GetPrim()).CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(xf)
    UsdShade.MaterialBindingAPI.Apply(_triangle(stage, "/Tri").GetPrim()).Bind(material)
    material, shader = _surface(stage, "/Looks/Reader")
    reader = _shader(stage, "/Looks/Reader/Read", "UsdPrimvarReader_float3", "result")
    UsdShade.Shader(reader.GetPrim()).CreateInput("varname", Sdf.ValueTypeNames.String).Set("displayColor")
    shader.CreateInput("diffuseColor", f3).ConnectToSource(reader)
    ball = _bound(stage, "/Painted", material)
    ball.CreateDisplayColorPrimvar(UsdGeom.Tokens.vertex).Set([(1, 0, 0), (0, 1, 0)])
    material = UsdShade.Material.Define(stage, "/Looks/Gltf")
    mx = _shader(stage, "/Looks/Gltf/Surface", "ND_gltf_pbr_surfaceshader", "out", token)
    material.CreateSurfaceOutput().ConnectToSource(mx)
    _bound(stage, "/Mx", material)
    _materialx_warnings(stage, f3)
    material = UsdShade.Material.Define(stage, "/Looks/Mdl")
    mdl = _shader(stage, "/Looks/Mdl/Surface", "OmniPBR", "out", token)
    material.CreateSurfaceOutput("mdl").ConnectToSource(mdl)
    _bound(stage, "/MdlBall", material)
    return stage


def _materialx_warnings(stage, f3) -> None:
    """A standard_surface fed by a noise node, a texture on its IOR, a swizzled colour, two textures multiplied and
    an unmodelled sheen."""
    material = UsdShade.Material.Define(stage, "/Looks/MaterialX")
    mx = UsdShade.Shader.Define(stage, "/Looks/MaterialX/Surface")
    mx.CreateIdAttr("ND_standard_surface_surfaceshader")
    mx.CreateInput("sheen", Sdf.ValueTypeNames.Float).Set(0.5)
    material.CreateSurfaceOutput("mtlx").ConnectToSource(mx.CreateOutput("out", Sdf.ValueTypeNames.Token))
    noise = _shader(stage, "/Looks/MaterialX/Noise", "ND_noise2d_color3", "out", f3)
    mx.CreateInput("emission_color", f3).ConnectToSource(noise)
    image = _shader(stage, "/Looks/MaterialX/Image", "ND_image_color3", "out", f3)
    UsdShade.Shader(image.GetPrim()).CreateInput("file", Sdf.ValueTypeNames.Asset).Set(str(ROOT / "docs" / "race.png"))
    ior = _shader(stage, "/Looks/MaterialX/Ior", "ND_extract_color3", "out", Sdf.ValueTypeNames.Float)
    UsdShade.Shader(ior.GetPrim()).CreateInput("in", f3).ConnectToSource(image)
    mx.CreateInput("specular_IOR", Sdf.ValueTypeNames.Float).ConnectToSource(ior)
    swizzle = _shader(stage, "/Looks/MaterialX/Swizzle", "ND_combine3_color3", "out", f3)
    for k, channel in enumerate((2, 1, 0)):
        pick = _shader(stage, f"/Looks/MaterialX/Pick{k}", "ND_extract_color3", "out", Sdf.ValueTypeNames.Float)
        UsdShade.Shader(pick.GetPrim()).CreateInput("in", f3).ConnectToSource(image)
        UsdShade.Shader(pick.GetPrim()).CreateInput("index", Sdf.ValueTypeNames.Int).Set(channel)
        UsdShade.Shader(swizzle.GetPrim()).CreateInput(f"in{k + 1}", Sdf.ValueTypeNames.Float).ConnectToSource(pick)
    mx.CreateInput("base_color", f3).ConnectToSource(swizzle)
    other = _shader(stage, "/Looks/MaterialX/Other", "ND_image_color3", "out", f3)
    UsdShade.Shader(other.GetPrim()).CreateInput("file", Sdf.ValueTypeNames.Asset).Set(str(ROOT / "docs" / "race.png"))
    product = _shader(stage, "/Looks/MaterialX/Product", "ND_multiply_color3", "out", f3)
    UsdShade.Shader(product.GetPrim()).CreateInput("in1", f3).ConnectToSource(image)
    UsdShade.Shader(product.GetPrim()).CreateInput("in2", f3).ConnectToSource(other)
    mx.CreateInput("coat", Sdf.ValueTypeNames.Float).Set(1.0)
    mx.CreateInput("coat_color", f3).ConnectToSource(product)  # two textures in one input
    _bound(stage, "/MxBall", material)


def test_every_warning_kind_is_emitted_and_classified(tmp_path):
    scene = load_scene(_every_warning_stage(tmp_path))
    found = _kinds(scene.warnings)
    assert found == set(support.WARNING_KINDS), (
        f"kinds not triggered: {sorted(set(support.WARNING_KINDS) - found)}; warnings: {scene.warnings}"
    )


def test_an_unknown_curve_basis_is_an_error_as_the_table_says(tmp_path):
    """BasisCurves outside the schema's allowed tokens raise SceneError (docs: 'basis-curves')."""
    stage = Usd.Stage.CreateInMemory()
    curves = UsdGeom.BasisCurves.Define(stage, "/C")
    curves.CreatePointsAttr([(0, 0, 0), (1, 0, 0), (2, 1, 0), (3, 0, 0)])
    curves.CreateCurveVertexCountsAttr([4])
    curves.CreateTypeAttr("cubic")
    curves.CreateBasisAttr("hermite")
    assert "SceneError" in support.BY_KEY["basis-curves"].note
    with pytest.raises(SceneError, match="basis"):
        load_scene(stage)


def _warning_calls():
    """(file, line, first argument) of every ``*.warnings.add(...)`` and ``self.warn(...)`` in warp_ibl/usd."""
    for path in sorted((PACKAGE / "usd").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if not (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)):
                continue
            func = node.func
            is_add = func.attr == "add" and isinstance(func.value, ast.Attribute) and func.value.attr == "warnings"
            is_warn = func.attr == "warn" and isinstance(func.value, ast.Name) and func.value.id == "self"
            if is_add or is_warn:
                yield path.name, node.lineno, node.args[0]


def _keys(arg: ast.expr) -> list[str]:
    """The table keys a ``warning(...)`` argument can take (a literal, a conditional of literals, or ``key``:
    the loop over ``usd.lights.unmodelled_features``, whose keys are ``usd.lights.UNMODELLED``)."""
    from warp_ibl.usd.lights import UNMODELLED

    if isinstance(arg, ast.Constant) and isinstance(arg.value, str):
        return [arg.value]
    if isinstance(arg, ast.Name) and arg.id == "key":
        return list(UNMODELLED)
    if isinstance(arg, ast.IfExp):
        return _keys(arg.body) + _keys(arg.orelse)
    return []


def test_every_warning_site_takes_its_text_from_the_table():
    used = set()
    calls = list(_warning_calls())
    assert calls
    for file, line, arg in calls:
        where = f"{file}:{line}"
        assert isinstance(arg, ast.Call) and getattr(arg.func, "id", None) == "warning", (
            f"{where}: pass support.warning(key, ...) so the kind is a row of the table"
        )
        keys = _keys(arg.args[0])
        assert keys and all(k in support.WARNING_KINDS for k in keys), f"{where}: unknown warning key {keys}"
        used.update(keys)
    assert used == set(support.WARNING_KINDS), f"kinds no site emits: {sorted(set(support.WARNING_KINDS) - used)}"


# ---- (c) the README's module table ---------------------------------------------------------------------------
def _readme_modules() -> set[str]:
    text = (ROOT / "README.md").read_text()
    section = text.split("## How it works", 1)[1].split("\n## ", 1)[0]
    rows = [line for line in section.splitlines() if line.startswith("| ") and not line.startswith("| module")]
    assert rows, "the README's 'How it works' section has no module table"
    names = set()
    for row in rows:
        first = row.split("|")[1]
        names.update(re.findall(r"`([^`]+)`", first))
    return names


def _package_modules() -> set[str]:
    out = set()
    for p in PACKAGE.iterdir():
        if p.is_dir() and p.name != "__pycache__" and any(p.glob("*.py")):
            out.add(p.name + "/")
        elif p.suffix == ".py" and p.name != "__init__.py":
            out.add(p.name)
    return out


def test_readme_module_table_matches_the_tree():
    named, actual = _readme_modules(), _package_modules()
    assert not actual - named, f"missing from the README's module table: {sorted(actual - named)}"
    assert not named - actual, f"in the README's module table but not in warp_ibl/: {sorted(named - actual)}"


# ---- docs/cli.md and links -----------------------------------------------------------------------------------
def test_cli_doc_names_every_option():
    from warp_ibl.cli import build_parser

    parser = build_parser()
    text = (ROOT / "docs" / "cli.md").read_text()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    assert set(sub.choices) == {"render", "preview"}
    for name, p in sub.choices.items():
        for action in p._actions:
            for option in action.option_strings:
                if option not in ("-h", "--help"):
                    assert f"`{option}" in text, f"docs/cli.md does not document `warp-ibl {name} {option}`"


def _anchors(markdown: str) -> set[str]:
    """GitHub's heading anchors: lower case, punctuation dropped, spaces as hyphens."""
    out = set()
    for heading in re.findall(r"^#+ (.+)$", markdown, re.M):
        out.add(re.sub(r"[^\w\- ]", "", heading.lower()).replace(" ", "-"))
    return out


@pytest.mark.parametrize("doc", ["README.md", *sorted(p.name for p in (ROOT / "docs").glob("*.md"))])
def test_relative_links_resolve(doc):
    path = ROOT / doc if doc == "README.md" else ROOT / "docs" / doc
    text = path.read_text()
    for target in re.findall(r"\]\(([^)\s]+)\)", text) + re.findall(r"^\[[^\]]+\]: (\S+)", text, re.M):
        if re.match(r"[a-z]+:", target):
            continue
        file, _, anchor = target.partition("#")
        linked = path.parent / file if file else path
        assert linked.exists(), f"{doc}: broken link {target}"
        if anchor and linked.suffix == ".md":
            assert anchor in _anchors(linked.read_text()), f"{doc}: no heading for the anchor in {target}"
