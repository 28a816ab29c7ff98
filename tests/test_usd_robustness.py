"""Bad or unusual USD input: every case loads as authored or is one ``SceneError`` line naming the file, the prim
and the attribute (never a traceback from deeper down, never USD's multi-line diagnostics).

Stages are written with pxr (or as .usda text) in ``tmp_path``; the last test feeds the loader random mutations
of a small valid stage.
"""

from __future__ import annotations

import math
import random
import re
import time as clock

import numpy as np
import pytest

from warp_ibl.images import write_exr
from warp_ibl.lights.default_env import MAX_ENVIRONMENT_WIDTH, load_environment
from warp_ibl.scene import SceneError
from warp_ibl.usd import load_scene  # registers the schema before pxr.Usd is used

from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdShade  # isort: skip

FUZZ_SEED = 20240611
FUZZ_CASES = 60
FUZZ_BUDGET_S = 30.0


def one_line(err: pytest.ExceptionInfo) -> str:
    text = str(err.value)
    assert "\n" not in text and "Traceback" not in text, text
    return text


def new_stage(tmp_path, name: str = "stage.usda") -> Usd.Stage:
    return Usd.Stage.CreateNew(str(tmp_path / name))


def saved(stage: Usd.Stage) -> str:
    stage.GetRootLayer().Save()
    return stage.GetRootLayer().realPath


def write(tmp_path, name: str, text: str) -> str:
    path = tmp_path / name
    path.write_text(text)
    return str(path)


# ---- time samples -----------------------------------------------------------------------------------------------
def test_time_sampled_radius_reads_at_the_start_time_code(tmp_path):
    stage = new_stage(tmp_path)
    radius = UsdGeom.Sphere.Define(stage, "/Ball").CreateRadiusAttr()
    radius.Set(2.0, 1.0)  # samples only: the default (schema fallback 1) would be wrong
    radius.Set(4.0, 3.0)
    assert load_scene(stage).shapes[0].radius == 2.0  # start time 0 (unauthored): the first sample holds
    assert load_scene(stage, time=2.0).shapes[0].radius == 3.0
    stage.SetStartTimeCode(3.0)
    assert load_scene(stage).shapes[0].radius == 4.0
    assert load_scene(stage, time=Usd.TimeCode.Default()).shapes[0].radius == 1.0


def test_time_sampled_camera_transform_and_mesh_points(tmp_path):
    stage = new_stage(tmp_path)
    stage.SetStartTimeCode(10.0)
    cam = UsdGeom.Camera.Define(stage, "/Cam")
    op = cam.AddTranslateOp()
    op.Set(Gf.Vec3d(1, 2, 3), 10.0)
    op.Set(Gf.Vec3d(5, 5, 5), 20.0)
    cam.CreateFocalLengthAttr().Set(35.0, 10.0)
    mesh = UsdGeom.Mesh.Define(stage, "/Tri")
    mesh.CreatePointsAttr().Set([(0, 0, 0), (1, 0, 0), (0, 1, 0)], 10.0)
    mesh.CreateFaceVertexCountsAttr([3])
    mesh.CreateFaceVertexIndicesAttr([0, 1, 2])
    scene = load_scene(saved(stage))
    np.testing.assert_allclose(scene.camera.world_from_camera[:3, 3], (1, 2, 3))
    assert scene.camera.focal_length == 35.0
    assert len(scene.meshes) == 1 and scene.meshes[0].points.shape == (3, 3)


def test_time_sampled_sdf_parameters(tmp_path):
    stage = new_stage(tmp_path)
    ball = stage.DefinePrim("/Ball", "WarpIblSphere")
    ball.GetAttribute("radius").Set(0.25, 0.0)
    ball.GetAttribute("radius").Set(0.75, 1.0)
    assert load_scene(stage).sdf_solids[0].root.params["radius"] == 0.25
    assert load_scene(stage, time=1).sdf_solids[0].root.params["radius"] == 0.75


@pytest.mark.parametrize("time", [math.nan, math.inf, -math.inf, Usd.TimeCode(math.inf), "12", None])
def test_a_time_that_is_not_a_finite_number_is_refused(tmp_path, time):
    stage = new_stage(tmp_path)
    UsdGeom.Sphere.Define(stage, "/Ball")
    if time is None:  # a startTimeCode of NaN
        stage.SetStartTimeCode(math.nan)
    with pytest.raises(SceneError) as err:
        load_scene(stage, time=time)
    assert "time" in one_line(err)


# ---- camera -----------------------------------------------------------------------------------------------------
def test_clipping_range_is_read_with_the_usd_fallback(tmp_path):
    stage = new_stage(tmp_path)
    UsdGeom.Camera.Define(stage, "/A").CreateClippingRangeAttr(Gf.Vec2f(0.25, 40.0))
    UsdGeom.Camera.Define(stage, "/B")
    assert load_scene(stage, camera="/A").camera.clipping_range == (0.25, 40.0)
    assert load_scene(stage, camera="/B").camera.clipping_range == (1.0, 1000000.0)


@pytest.mark.parametrize("near_far", [(5.0, 1.0), (2.0, 2.0), (-1.0, 10.0), (math.nan, 10.0)])
def test_a_bad_clipping_range_is_refused(tmp_path, near_far):
    stage = new_stage(tmp_path)
    UsdGeom.Camera.Define(stage, "/Cam").CreateClippingRangeAttr(Gf.Vec2f(*near_far))
    with pytest.raises(SceneError) as err:
        load_scene(saved(stage))
    text = one_line(err)
    assert "stage.usda" in text and "prim /Cam" in text and "attribute clippingRange" in text


@pytest.mark.parametrize("on_parent", [False, True])
def test_a_zero_scale_camera_is_refused(tmp_path, on_parent):
    stage = new_stage(tmp_path)
    rig = UsdGeom.Xform.Define(stage, "/Rig")
    cam = UsdGeom.Camera.Define(stage, "/Rig/Cam")
    cam.AddTranslateOp().Set((0, 0, 5))
    (rig if on_parent else cam).AddScaleOp().Set((1.0, 0.0, 1.0))
    with pytest.raises(SceneError) as err:
        load_scene(saved(stage))
    text = one_line(err)
    assert "singular" in text and "stage.usda" in text
    assert ("prim /Rig," if on_parent else "prim /Rig/Cam,") in text and "attribute xformOp:scale" in text


# ---- composition and parsing ------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "arc, missing",
    [
        ('(\n    subLayers = [@gone_sub.usda@]\n)\ndef Sphere "S" {}', "gone_sub.usda"),
        ('def Xform "A" (\n    references = @gone_ref.usda@\n)\n{\n}', "gone_ref.usda"),
        ('def Xform "A" (\n    payload = @gone_payload.usda@\n)\n{\n}', "gone_payload.usda"),
        ('def Xform "A" (\n    references = </Nowhere>\n)\n{\n}', "/Nowhere"),
    ],
    ids=["sublayer", "reference", "payload", "prim"],
)
def test_a_missing_composition_target_is_one_line(tmp_path, capfd, arc, missing):
    path = write(tmp_path, "arcs.usda", f"#usda 1.0\n{arc}\n")
    with pytest.raises(SceneError) as err:
        load_scene(path)
    text = one_line(err)
    assert text.startswith(path) and missing in text
    assert capfd.readouterr().err == ""  # USD's own warnings are not printed as well
    stage = Usd.Stage.Open(path)  # an open stage is refused the same way
    with pytest.raises(SceneError, match=re.escape(missing)):
        load_scene(stage)


def test_the_command_line_exits_2_for_a_missing_reference(tmp_path, capsys):
    from warp_ibl.cli import main

    path = write(tmp_path, "arcs.usda", '#usda 1.0\ndef Xform "A" (\n    references = @gone.usda@\n)\n{\n}\n')
    code = main(["render", path, "-o", str(tmp_path / "out.exr"), "--spp", "1", "--width", "4", "--height", "4"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and "gone.usda" in err, err


def test_a_parse_error_is_one_line_with_its_position(tmp_path, capfd):
    path = write(tmp_path, "broken.usda", '#usda 1.0\ndef Sphere "S" {\n    double radius = "abc"\n}\n')
    with pytest.raises(SceneError) as err:
        load_scene(path)
    text = one_line(err)
    assert text.startswith(path) and "line 3, column" in text and "radius" in text
    assert "Error in" not in text and capfd.readouterr().err == ""


# ---- values of the wrong kind -----------------------------------------------------------------------------------
def test_negative_emission_is_clamped_with_a_warning(tmp_path):
    stage = new_stage(tmp_path)
    material = UsdShade.Material.Define(stage, "/Looks/Glow")
    shader = UsdShade.Shader.Define(stage, "/Looks/Glow/surface")
    shader.CreateIdAttr("UsdPreviewSurface")
    shader.CreateInput("emissiveColor", Sdf.ValueTypeNames.Color3f).Set((2.0, -1.0, 0.5))
    material.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
    ball = UsdGeom.Sphere.Define(stage, "/Ball")
    UsdShade.MaterialBindingAPI.Apply(ball.GetPrim()).Bind(material)
    scene = load_scene(stage)
    assert scene.materials[scene.shapes[0].material].emissive_color == (2.0, 0.0, 0.5)
    assert any(w.startswith("inputs:emissiveColor outside [0.0, inf] clamped: /Looks/Glow") for w in scene.warnings)


@pytest.mark.parametrize("schema", [UsdGeom.Capsule, UsdGeom.Plane, UsdGeom.Cylinder, UsdGeom.Cone])
def test_an_axis_outside_xyz_is_refused(tmp_path, schema):
    stage = new_stage(tmp_path)
    schema.Define(stage, "/Thing").GetAxisAttr().Set("W")
    with pytest.raises(SceneError) as err:
        load_scene(saved(stage))
    text = one_line(err)
    assert "stage.usda" in text and "prim /Thing" in text and "attribute axis" in text and "'W'" in text


WRONG_TYPES = {
    "sphere radius": ('def Sphere "P" {\n    string radius = "big"\n}', "/P", "radius"),
    "cube size": ('def Cube "P" {\n    double3 size = (1, 2, 3)\n}', "/P", "size"),
    "camera focal length": ('def Camera "P" {\n    string focalLength = "wide"\n}', "/P", "focalLength"),
    "camera clipping range": ('def Camera "P" {\n    string clippingRange = "near"\n}', "/P", "clippingRange"),
    "mesh points": (
        'def Mesh "P" {\n    string points = "x"\n    int[] faceVertexCounts = [3]\n'
        "    int[] faceVertexIndices = [0, 1, 2]\n}",
        "/P",
        "points",
    ),
    "mesh counts": (
        'def Mesh "P" {\n    point3f[] points = [(0, 0, 0), (1, 0, 0), (0, 1, 0)]\n'
        "    float[] faceVertexCounts = [3.5]\n    int[] faceVertexIndices = [0, 1, 2]\n}",
        "/P",
        "faceVertexCounts",
    ),
    "dome intensity": ('def DomeLight "P" {\n    string inputs:intensity = "bright"\n}', "/P", "inputs:intensity"),
    "sdf radius": ('def WarpIblSphere "P" {\n    string radius = "big"\n}', "/P", "radius"),
    "sdf degree": ('def WarpIblCurve "P" {\n    double degree = nan\n}', "/P", "degree"),
    "display colour": ('def Sphere "P" {\n    string primvars:displayColor = "red"\n}', "/P", "primvars:displayColor"),
    "instancer indices": (
        'def PointInstancer "P" {\n    float[] protoIndices = [0.5]\n    point3f[] positions = [(0, 0, 0)]\n'
        '    rel prototypes = </P/Proto>\n    def Sphere "Proto" {}\n}',
        "/P",
        "protoIndices",
    ),
    "surface input": (
        'def Material "M" {\n    token outputs:surface.connect = </M/S.outputs:surface>\n'
        '    def Shader "S" {\n        uniform token info:id = "UsdPreviewSurface"\n'
        '        string inputs:roughness = "rough"\n        token outputs:surface\n    }\n}\n'
        'def Sphere "Ball" (\n    prepend apiSchemas = ["MaterialBindingAPI"]\n)\n'
        "{\n    rel material:binding = </M>\n}",
        "/M/S",
        "inputs:roughness",
    ),
}


@pytest.mark.parametrize("case", sorted(WRONG_TYPES))
def test_a_value_of_the_wrong_type_is_one_line(tmp_path, case):
    body, prim, attribute = WRONG_TYPES[case]
    path = write(tmp_path, "typed.usda", f"#usda 1.0\n{body}\n")
    with pytest.raises(SceneError) as err:
        load_scene(path)
    text = one_line(err)
    assert text.startswith(f"{path}, prim {prim}, attribute {attribute}:"), text


def test_an_environment_wider_than_the_device_tables_is_refused(tmp_path):
    wide = tmp_path / "wide.exr"
    write_exr(wide, np.ones((2, MAX_ENVIRONMENT_WIDTH + 1, 3), dtype=np.float32))
    with pytest.raises(SceneError) as err:  # --env
        load_environment(wide)
    assert one_line(err).startswith(str(wide)) and str(MAX_ENVIRONMENT_WIDTH + 1) in str(err.value)
    stage = new_stage(tmp_path)
    UsdLux.DomeLight.Define(stage, "/Sky").CreateTextureFileAttr(Sdf.AssetPath(str(wide)))
    with pytest.raises(SceneError) as err:
        load_scene(saved(stage))
    text = one_line(err)
    assert "stage.usda, prim /Sky, attribute inputs:texture:file" in text and "wide.exr" in text


@pytest.mark.parametrize("prototype", ["/World/PI", "/World", "/World/PI/Protos/P"])
def test_a_point_instancer_inside_its_own_prototype_is_refused(tmp_path, prototype):
    stage = new_stage(tmp_path)
    UsdGeom.Xform.Define(stage, "/World")
    pi = UsdGeom.PointInstancer.Define(stage, "/World/PI")
    UsdGeom.Sphere.Define(stage, "/World/PI/Protos/P/Ball")
    if prototype.endswith("/P"):  # a nested instancer that instances its own prototype
        inner = UsdGeom.PointInstancer.Define(stage, "/World/PI/Protos/P/Inner")
        inner.CreatePrototypesRel().SetTargets([Sdf.Path(prototype)])
        inner.CreateProtoIndicesAttr([0])
        inner.CreatePositionsAttr([(0, 0, 0)])
    pi.CreatePrototypesRel().SetTargets([Sdf.Path(prototype)])
    pi.CreateProtoIndicesAttr([0])
    pi.CreatePositionsAttr([(0, 0, 0)])
    with pytest.raises(SceneError) as err:
        load_scene(saved(stage))
    text = one_line(err)
    assert "stage.usda" in text and "attribute prototypes" in text and "recursive" in text


def test_sdf_errors_name_the_file(tmp_path):
    stage = new_stage(tmp_path)
    union = stage.DefinePrim("/Blob", "WarpIblUnion")
    stage.DefinePrim("/Blob/A", "WarpIblSphere").GetAttribute("radius").Set(-1.0)
    assert union
    with pytest.raises(SceneError) as err:
        load_scene(saved(stage))
    assert one_line(err).startswith(f"{tmp_path / 'stage.usda'}, prim /Blob/A, attribute radius:")


def _truncated(tmp_path, name: str) -> str:
    full = tmp_path / f"full_{name}"
    write_exr(full, np.random.default_rng(1).random((32, 32, 3)).astype(np.float32))
    data = full.read_bytes()
    path = tmp_path / name
    path.write_bytes(data[: len(data) // 2])
    return str(path)


def test_a_truncated_texture_warns_with_stage_prim_input_and_reason(tmp_path):
    image = _truncated(tmp_path, "half.exr")
    stage = new_stage(tmp_path)
    material = UsdShade.Material.Define(stage, "/Looks/M")
    surface = UsdShade.Shader.Define(stage, "/Looks/M/surface")
    surface.CreateIdAttr("UsdPreviewSurface")
    material.CreateSurfaceOutput().ConnectToSource(surface.ConnectableAPI(), "surface")
    tex = UsdShade.Shader.Define(stage, "/Looks/M/Tex")
    tex.CreateIdAttr("UsdUVTexture")
    tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath(image))
    tex.CreateInput("fallback", Sdf.ValueTypeNames.Float4).Set((0.1, 0.2, 0.3, 1.0))
    out = tex.CreateOutput("rgb", Sdf.ValueTypeNames.Float3)
    surface.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(out)
    ball = UsdGeom.Sphere.Define(stage, "/Ball")
    UsdShade.MaterialBindingAPI.Apply(ball.GetPrim()).Bind(material)
    scene = load_scene(saved(stage))
    mat = scene.materials[scene.shapes[0].material]
    assert mat.diffuse_texture == -1 and mat.diffuse_color == pytest.approx((0.1, 0.2, 0.3))
    (line,) = [w for w in scene.warnings if "unreadable" in w]
    reason = re.search(r"unreadable \((.*)\) \(UsdUVTexture fallback used\)", line).group(1)
    assert reason.strip(" :") and not reason.endswith(":"), line
    assert "/Looks/M/Tex" in line and "half.exr" in line and "inputs:file" in line and "stage.usda" in line


def test_a_truncated_dome_image_is_one_line_with_a_reason(tmp_path):
    image = _truncated(tmp_path, "sky.exr")
    stage = new_stage(tmp_path)
    UsdLux.DomeLight.Define(stage, "/Sky").CreateTextureFileAttr(Sdf.AssetPath(image))
    with pytest.raises(SceneError) as err:
        load_scene(saved(stage))
    text = one_line(err)
    assert "stage.usda, prim /Sky, attribute inputs:texture:file" in text and "sky.exr" in text
    assert not text.rstrip().endswith(":")
    with pytest.raises(SceneError) as err:  # --env
        load_environment(image)
    assert not one_line(err).rstrip().endswith(":")


def test_a_file_fixed_after_an_error_is_read_afresh(tmp_path):
    """The error keeps no stage alive, so USD does not hand back the broken layer it already loaded."""
    path = write(tmp_path, "fixed.usda", '#usda 1.0\ndef Sphere "Ball" {\n    double radius = -1\n}\n')
    with pytest.raises(SceneError) as err:
        load_scene(path)
    write(tmp_path, "fixed.usda", '#usda 1.0\ndef Sphere "Ball" {\n    double radius = 2\n}\n')
    assert load_scene(path).shapes[0].radius == 2.0 and err.value.prim == "/Ball"


# ---- fuzzing ----------------------------------------------------------------------------------------------------
FUZZ_BASE = """#usda 1.0
(
    upAxis = "Y"
    startTimeCode = 1
)
def Xform "World"
{
    double3 xformOp:translate = (0, 1, 0)
    float3 xformOp:scale = (1, 1, 1)
    uniform token[] xformOpOrder = ["xformOp:translate", "xformOp:scale"]

    def Camera "Cam"
    {
        float focalLength = 35
        float2 clippingRange = (0.1, 100)
        double3 xformOp:translate.timeSamples = {1: (0, 0, 5), 2: (0, 0, 6)}
        uniform token[] xformOpOrder = ["xformOp:translate"]
    }
    def DomeLight "Sky"
    {
        float inputs:intensity = 1
        color3f inputs:color = (1, 1, 1)
        asset inputs:texture:file = @./sky.exr@
    }
    def Sphere "Ball" (
        prepend apiSchemas = ["MaterialBindingAPI"]
    )
    {
        double radius = 0.5
        rel material:binding = </World/Looks/Red>
    }
    def Capsule "Pill"
    {
        uniform token axis = "X"
        double height = 1
        double radius = 0.25
    }
    def Mesh "Tri"
    {
        point3f[] points = [(0, 0, 0), (1, 0, 0), (0, 1, 0)]
        int[] faceVertexCounts = [3]
        int[] faceVertexIndices = [0, 1, 2]
        uniform token subdivisionScheme = "none"
        normal3f[] normals = [(0, 0, 1), (0, 0, 1), (0, 0, 1)] (
            interpolation = "vertex"
        )
        texCoord2f[] primvars:st = [(0, 0), (1, 0), (0, 1)] (
            interpolation = "vertex"
        )
    }
    def PointInstancer "Copies"
    {
        int[] protoIndices = [0, 0]
        point3f[] positions = [(0, 0, 0), (2, 0, 0)]
        rel prototypes = </World/Copies/Protos/Dot>
        def Scope "Protos"
        {
            def Sphere "Dot"
            {
                double radius = 0.1
            }
        }
    }
    def WarpIblUnion "Blob"
    {
        double smoothness = 0.1
        def WarpIblSphere "A"
        {
            double radius = 0.5
        }
        def WarpIblTorus "B"
        {
            uniform token axis = "Y"
            double majorRadius = 1
        }
    }
    def Xform "Ref" (
        references = @./fuzz.usda@</World/Looks>
    )
    {
    }
    def Scope "Looks"
    {
        def Material "Red"
        {
            token outputs:surface.connect = </World/Looks/Red/Surface.outputs:surface>
            def Shader "Surface"
            {
                uniform token info:id = "UsdPreviewSurface"
                color3f inputs:diffuseColor.connect = </World/Looks/Red/Tex.outputs:rgb>
                color3f inputs:emissiveColor = (0, 0, 0)
                float inputs:roughness = 0.4
                token outputs:surface
            }
            def Shader "Tex"
            {
                uniform token info:id = "UsdUVTexture"
                asset inputs:file = @./tex.exr@
                float4 inputs:fallback = (0.5, 0.5, 0.5, 1)
                token inputs:sourceColorSpace = "raw"
                float3 outputs:rgb
            }
        }
    }
}
"""
# Odd values of the declared type's shape (scalar, tuple, array), and (type, value) pairs that retype a
# declaration; a type that does not fit its value is a parse error, which is a case too.
FUZZ_SAME_TYPE = {
    "scalar": ["nan", "inf", "-inf", "-1", "0", "1e300", "-3.5e38", "2147483647"],
    "tuple": ["(nan, 0, 1)", "(0, 0, 0)", "(1e30, -1e30, 0)", "(-1, -1, -1)", "(1, 2)", "(inf, 1, 1)"],
    "array": ["[]", "[(nan, 0, 0)]", "[(0, 0, 0)]", "[-5, 99999]", "[0, 1]", "[(1, 2, 3), (4, 5, 6), (7, 8, 9)]"],
    "token": ['"W"', '"catmullRom"', '""', '"invisible"', '"guide"', '"faceVarying"', '"bogus"', '"x y"'],
}
FUZZ_RETYPED = [
    ("double", "nan"),
    ("double", "-1"),
    ("string", '"abc"'),
    ("token", '"W"'),
    ("int", "2147483647"),
    ("bool", "true"),
    ("float3", "(nan, 0, 1)"),
    ("double3", "(0, 0, 0)"),
    ("int[]", "[-5, 99999]"),
    ("float[]", "[1.5]"),
    ("point3f[]", "[(nan, 0, 0)]"),
    ("asset", "@missing.png@"),
    ("string[]", '["a", "b"]'),
    ("matrix4d", "((0, 0, 0, 0), (0, 0, 0, 0), (0, 0, 0, 0), (0, 0, 0, 1))"),
    ("double", "(1, 2"),  # truncated
    ("double", ""),  # a missing value
]
_DECLARATION = re.compile(r"^(\s*)((?:uniform )?[\w\[\]]+) ([\w:.]+)( = )(.*)$")


def _shape_of(type_name: str) -> str:
    if type_name.endswith("[]"):
        return "array"
    if type_name.split()[-1] in ("token", "string"):
        return "token"
    return "tuple" if type_name[-1].isdigit() and not type_name.startswith("int") else "scalar"


def _mutate(text: str, rng: random.Random) -> str:
    """One to three random edits of the .usda text: a declaration given an odd value of its type or retyped, a
    reference or prim path made dangling, a line dropped, a prim moved under another."""
    lines = text.splitlines()
    for _ in range(rng.randint(1, 3)):
        i = rng.randrange(len(lines))
        match = _DECLARATION.match(lines[i])
        what = rng.random()
        if match and what < 0.5:
            indent, type_name, name, eq, _value = match.groups()
            lines[i] = f"{indent}{type_name} {name}{eq}{rng.choice(FUZZ_SAME_TYPE[_shape_of(type_name)])}"
        elif match and what < 0.75:
            indent, _type, name, eq, _value = match.groups()
            new_type, new_value = rng.choice(FUZZ_RETYPED)
            lines[i] = f"{indent}{new_type} {name}{eq}{new_value}"
        elif what < 0.85:
            lines[i] = re.sub(r"@[^@]*@", rng.choice(["@gone.usda@", "@./fuzz.usda@</Nope>", "@@"]), lines[i])
            lines[i] = re.sub(r"</World/[\w/]+", "</World/Nowhere", lines[i])
        elif what < 0.95:
            del lines[i]
        else:
            lines[i] = lines[i].replace("</World/", "</World/Copies/", 1)
    return "\n".join(lines) + "\n"


def test_fuzzed_stages_load_or_raise_one_scene_error_line(tmp_path):
    """Random mutations of a small valid stage: each loads (a Scene) or is one SceneError line, quickly."""
    path = tmp_path / "fuzz.usda"
    path.write_text(FUZZ_BASE)
    write_exr(tmp_path / "sky.exr", np.full((4, 8, 3), 0.5, dtype=np.float32))
    write_exr(tmp_path / "tex.exr", np.full((2, 2, 3), 0.25, dtype=np.float32))
    base = load_scene(path)
    assert base.camera is not None and base.environment is not None and len(base.textures) == 1, base.warnings
    assert len(base.shapes) == 4 and len(base.sdf_solids) == 1 and not base.warnings, base.warnings
    rng = random.Random(FUZZ_SEED)
    outcomes = {"loaded": 0, "refused": 0}
    start = clock.monotonic()
    for case in range(FUZZ_CASES):
        text = _mutate(FUZZ_BASE, rng)
        path.write_text(text)
        try:
            load_scene(path)
            outcomes["loaded"] += 1
        except SceneError as exc:
            assert "\n" not in str(exc) and str(exc).strip(), (case, str(exc), text)
            outcomes["refused"] += 1
        except Exception as exc:  # noqa: BLE001 - the point of the test
            pytest.fail(f"case {case}: {type(exc).__name__}: {exc}\n{text}")
    elapsed = clock.monotonic() - start
    assert elapsed < FUZZ_BUDGET_S, f"{FUZZ_CASES} cases took {elapsed:.1f} s"
    assert outcomes["loaded"] > 0 and outcomes["refused"] > 0, outcomes
