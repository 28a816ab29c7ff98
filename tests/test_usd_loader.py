"""USD stage -> Scene description: each test builds a tiny stage and checks the loader against values
worked out by hand (matrices, fans, normals), or against the data it wrote itself (textures, EXRs)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from warp_ibl.images import write_exr
from warp_ibl.scene import SceneError
from warp_ibl.usd import load_scene  # registers the schema before pxr.Usd is used
from warp_ibl.usd.loader import Z_UP_TO_Y_UP, smooth_vertex_normals

from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdShade, Vt  # isort: skip


# ---- helpers ---------------------------------------------------------------------------------------------------
def new_stage(up: str = "Y") -> Usd.Stage:
    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y if up == "Y" else UsdGeom.Tokens.z)
    return stage


def add_mesh(stage, path, points, counts, indices, **attrs) -> UsdGeom.Mesh:
    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreatePointsAttr([Gf.Vec3f(*map(float, p)) for p in points])
    mesh.CreateFaceVertexCountsAttr(list(counts))
    mesh.CreateFaceVertexIndicesAttr(list(indices))
    mesh.CreateSubdivisionSchemeAttr(attrs.pop("scheme", UsdGeom.Tokens.none))
    for name, value in attrs.items():
        mesh.GetPrim().GetAttribute(name).Set(value)
    return mesh


def preview_material(stage, path, **inputs) -> UsdShade.Material:
    """A Material with a UsdPreviewSurface; inputs given as name=(Sdf type, value)."""
    material = UsdShade.Material.Define(stage, path)
    shader = UsdShade.Shader.Define(stage, f"{path}/surface")
    shader.CreateIdAttr("UsdPreviewSurface")
    for name, (sdf_type, value) in inputs.items():
        shader.CreateInput(name, sdf_type).Set(value)
    material.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
    return material


def bind(prim, material) -> None:
    UsdShade.MaterialBindingAPI.Apply(prim.GetPrim() if hasattr(prim, "GetPrim") else prim).Bind(material)


def rot_y(deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, 0, s, 0], [0, 1, 0, 0], [-s, 0, c, 0], [0, 0, 0, 1]])


def translate(x, y, z) -> np.ndarray:
    m = np.eye(4)
    m[:3, 3] = (x, y, z)
    return m


CUBE_POINTS = [(x, y, z) for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]  # index = 4*ix + 2*iy + iz
CUBE_FACES = [  # counter-clockwise seen from outside
    (0, 1, 3, 2),  # -x
    (4, 6, 7, 5),  # +x
    (0, 4, 5, 1),  # -y
    (2, 3, 7, 6),  # +y
    (0, 2, 6, 4),  # -z
    (1, 5, 7, 3),  # +z
]


# ---- camera --------------------------------------------------------------------------------------------------------
def test_camera_values_and_transform():
    stage = new_stage()
    UsdGeom.Xform.Define(stage, "/World").AddTranslateOp().Set((0, 1, 0))
    cam = UsdGeom.Camera.Define(stage, "/World/Cam")
    cam.CreateFocalLengthAttr(35.0)
    cam.CreateHorizontalApertureAttr(36.0)
    cam.CreateVerticalApertureAttr(24.0)
    cam.CreateHorizontalApertureOffsetAttr(1.5)
    cam.CreateVerticalApertureOffsetAttr(-0.5)
    cam.AddTranslateOp().Set((1, 2, 3))
    cam.AddRotateYOp().Set(90.0)
    scene = load_scene(stage)
    c = scene.camera
    assert (c.focal_length, c.horizontal_aperture, c.vertical_aperture) == (35.0, 36.0, 24.0)
    assert (c.horizontal_aperture_offset, c.vertical_aperture_offset) == (1.5, -0.5)
    assert c.name == "/World/Cam"
    # USD applies ops in order, p_world = T_world T(1,2,3) R_y(90) p (column vectors).
    np.testing.assert_allclose(c.world_from_camera, translate(1, 3, 3) @ rot_y(90), atol=1e-12)
    view = c.world_from_camera[:3, :3] @ [0, 0, -1]  # the camera looks down its -Z: here world -X
    np.testing.assert_allclose(view, [-1, 0, 0], atol=1e-12)


def test_camera_choice_and_absence():
    stage = new_stage()
    assert load_scene(stage).camera is None
    UsdGeom.Camera.Define(stage, "/A").CreateFocalLengthAttr(10.0)
    UsdGeom.Camera.Define(stage, "/B").CreateFocalLengthAttr(20.0)
    assert load_scene(stage).camera.focal_length == 10.0
    assert load_scene(stage, camera="/B").camera.focal_length == 20.0
    with pytest.raises(SceneError, match="/Nope"):
        load_scene(stage, camera="/Nope")
    UsdGeom.Camera.Get(stage, "/A").GetFocalLengthAttr().Set(-1.0)
    with pytest.raises(SceneError, match="/A.*focalLength"):
        load_scene(stage)


# ---- dome light ----------------------------------------------------------------------------------------------------
def _env_image() -> np.ndarray:
    h, w = 8, 16
    img = np.zeros((h, w, 3), np.float32)
    img[..., 0] = np.arange(w)[None, :] / 4.0  # exactly representable in half floats
    img[..., 1] = np.arange(h)[:, None] / 2.0
    img[..., 2] = 0.25
    return img


def test_dome_texture_resolved_relative_to_its_layer(tmp_path):
    sub = tmp_path / "lights"
    sub.mkdir()
    write_exr(sub / "env.exr", _env_image())
    dome_layer = Sdf.Layer.CreateNew(str(sub / "dome.usda"))
    dome_stage = Usd.Stage.Open(dome_layer)
    dome = UsdLux.DomeLight.Define(dome_stage, "/Env")
    dome.CreateTextureFileAttr(Sdf.AssetPath("env.exr"))  # relative to lights/dome.usda, not to the root
    dome.CreateIntensityAttr(3.0)
    dome.CreateExposureAttr(2.0)
    dome.CreateColorAttr((1.0, 0.5, 0.25))
    dome.AddRotateYOp().Set(90.0)
    dome_layer.Save()
    root = Usd.Stage.CreateNew(str(tmp_path / "root.usda"))
    root.GetRootLayer().subLayerPaths.append("lights/dome.usda")
    root.Save()

    scene = load_scene(tmp_path / "root.usda")
    env = scene.environment
    np.testing.assert_array_equal(env.image, _env_image())
    assert env.scale == pytest.approx((12.0, 6.0, 3.0))  # intensity * 2^exposure * color
    np.testing.assert_allclose(env.world_from_dome, rot_y(90), atol=1e-12)
    assert scene.warnings == []


def test_dome_missing_texture_warns_naming_layer_prim_and_attribute(tmp_path):
    """A missing dome texture is a warning (the renderer then uses its default sky), not a failure."""
    stage = Usd.Stage.CreateNew(str(tmp_path / "scene.usda"))
    UsdLux.DomeLight.Define(stage, "/Sky").CreateTextureFileAttr(Sdf.AssetPath("missing.exr"))
    stage.Save()
    scene = load_scene(tmp_path / "scene.usda")
    assert scene.environment is None
    (msg,) = [w for w in scene.warnings if "DomeLight texture" in w]
    assert "scene.usda" in msg and "/Sky" in msg and "inputs:texture:file" in msg and "missing.exr" in msg


def test_dome_without_texture_and_unsupported_format():
    stage = new_stage()
    dome = UsdLux.DomeLight.Define(stage, "/Sky")
    dome.CreateIntensityAttr(0.5)
    dome.CreateTextureFormatAttr("mirroredBall")
    UsdLux.DomeLight.Define(stage, "/Sky2")
    scene = load_scene(stage)
    env = scene.environment
    assert np.all(env.image == 1.0) and env.scale == pytest.approx((0.5, 0.5, 0.5))
    assert any("mirroredBall" in w and "/Sky" in w for w in scene.warnings)
    assert any("more than one DomeLight" in w and "/Sky2" in w for w in scene.warnings)
    assert load_scene(new_stage()).environment is None


def test_dome_light_1_pole_axis_z():
    stage = new_stage()
    dome = UsdLux.DomeLight_1.Define(stage, "/Sky")
    dome.GetPrim().CreateAttribute("poleAxis", Sdf.ValueTypeNames.Token).Set("Z")
    env = load_scene(stage).environment
    np.testing.assert_allclose(env.world_from_dome[:3, :3] @ [0, 1, 0], [0, 0, 1], atol=1e-12)


# ---- meshes --------------------------------------------------------------------------------------------------------
def _quad_pentagon(stage, **attrs):
    points = [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0), (2, 0, 0), (3, 0.5, 0), (2.5, 1.5, 0)]
    counts = [4, 5]
    indices = [0, 1, 2, 3, 1, 4, 5, 6, 2]
    return add_mesh(stage, "/M", points, counts, indices, **attrs), np.array(points), counts, np.array(indices)


def test_quad_and_pentagon_fans_with_face_varying_normals_and_st():
    stage = new_stage()
    mesh, points, counts, fvi = _quad_pentagon(stage)
    rng = np.random.default_rng(1)
    fv_normals = rng.normal(size=(len(fvi), 3))
    fv_normals /= np.linalg.norm(fv_normals, axis=1, keepdims=True)
    pv = UsdGeom.PrimvarsAPI(mesh)
    pv.CreatePrimvar("normals", Sdf.ValueTypeNames.Normal3fArray, UsdGeom.Tokens.faceVarying).Set(
        Vt.Vec3fArray.FromNumpy(fv_normals.astype(np.float32))
    )
    mesh.CreateNormalsAttr([(0, 0, 1)] * len(points))  # loses to primvars:normals
    st = np.stack([np.arange(len(fvi)) / 16.0, np.full(len(fvi), 0.5)], axis=1)  # st encodes the face-vertex id
    pv.CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.faceVarying).Set(
        Vt.Vec2fArray.FromNumpy(st.astype(np.float32))
    )
    scene = load_scene(stage)
    m = scene.meshes[0]
    assert m.triangles.shape == (2 + 3, 3)
    corner_fv = np.rint(m.corner_uvs[:, 0] * 16).astype(int)
    # Every corner carries the primvars of the face-vertex it came from...
    np.testing.assert_array_equal(m.triangles.reshape(-1), fvi[corner_fv])
    np.testing.assert_allclose(m.corner_normals, fv_normals[corner_fv], atol=1e-6)
    # ...the quad uses face-vertices 0..3, the pentagon 4..8, as fans from each face's first corner.
    np.testing.assert_array_equal(corner_fv.reshape(-1, 3), [[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7], [4, 7, 8]])
    # The fans tile each polygon: total area = shoelace area of the quad and the pentagon.
    p = points[m.triangles]
    area = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1).sum()

    def shoelace(ids):
        x, y = points[ids, 0], points[ids, 1]
        return 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))

    assert area == pytest.approx(shoelace(fvi[:4]) + shoelace(fvi[4:]))
    assert m.triangle_materials is None and scene.instances[0].mesh == 0


def test_indexed_st_uniform_normals_and_fallback_names():
    stage = new_stage()
    mesh, points, counts, fvi = _quad_pentagon(stage)
    pv = UsdGeom.PrimvarsAPI(mesh)
    mesh.CreateNormalsAttr([(1, 0, 0), (0, 0, 2)])  # uniform (per face), not unit length
    mesh.SetNormalsInterpolation(UsdGeom.Tokens.uniform)
    st = pv.CreatePrimvar("st0", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex)
    st.Set([(0.1 * i, 1.0 - 0.1 * i) for i in range(3)])
    st.SetIndices(Vt.IntArray([i % 3 for i in range(7)]))  # vertex primvar, indexed
    m = load_scene(stage).meshes[0]
    np.testing.assert_allclose(m.corner_normals[:6], [[1, 0, 0]] * 6, atol=1e-7)
    np.testing.assert_allclose(m.corner_normals[6:], [[0, 0, 1]] * 9, atol=1e-7)
    expect = np.array([(0.1 * (i % 3), 1.0 - 0.1 * (i % 3)) for i in range(7)])[m.triangles.reshape(-1)]
    np.testing.assert_allclose(m.corner_uvs, expect, atol=1e-6)


def test_polygonal_meshes_without_normals_are_faceted():
    """UsdGeomMesh: "If a polygonal mesh specifies neither normals nor primvars:normals, then it should be treated
    and rendered as faceted" (subdivisionScheme none; Storm treats bilinear alike)."""
    stage = new_stage()
    add_mesh(stage, "/None", CUBE_POINTS, [4] * 6, [i for f in CUBE_FACES for i in f])
    add_mesh(stage, "/Bilinear", CUBE_POINTS, [4] * 6, [i for f in CUBE_FACES for i in f], scheme="bilinear")
    far = [(x + 1e5, y - 2e5, z + 3e5) for x, y, z in CUBE_POINTS]
    add_mesh(stage, "/Far", far, [4] * 6, [i for f in CUBE_FACES for i in f])
    scene = load_scene(stage)
    assert not any("subdivision" in w for w in scene.warnings)
    for m in scene.meshes:
        p = np.asarray(m.points, np.float64)[m.triangles]
        winding = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
        winding /= np.linalg.norm(winding, axis=1, keepdims=True)
        # each corner carries its face's normal: the cube's axis-aligned winding normal, not a diagonal
        np.testing.assert_allclose(m.corner_normals, np.repeat(winding, 3, axis=0), atol=1e-6, err_msg=m.name)
        assert np.all(np.abs(m.corner_normals).max(axis=1) > 1 - 1e-6), m.name
    # A non-planar quad: one normal for the whole polygon (its vector area, here +z), the same on both fan
    # triangles, whose own winding normals are (-0.3, 0.3, 1) and (0.3, -0.3, 1).
    add_mesh(stage, "/Warped", [(0, 0, 0), (1, 0, 0.3), (1, 1, 0), (0, 1, 0.3)], [4], [0, 1, 2, 3])
    warped = {m.name: m for m in load_scene(stage).meshes}["/Warped"]
    np.testing.assert_allclose(warped.corner_normals, [[0, 0, 1]] * 6, atol=1e-6)
    # Authored normals still win over faceting.
    mesh = add_mesh(stage, "/Authored", [(0, 0, 0), (1, 0, 0), (0, 1, 0)], [3], [0, 1, 2])
    mesh.CreateNormalsAttr([(0, 1, 1)] * 3)
    authored = {m.name: m for m in load_scene(stage).meshes}["/Authored"]
    np.testing.assert_allclose(authored.vertex_normals, [[0, 2**-0.5, 2**-0.5]] * 3, atol=1e-6)


def test_smooth_vertex_normals_on_a_cube():
    stage = new_stage()  # a subdivision surface (not subdivided here) without normals: smooth normals
    add_mesh(stage, "/Cube", CUBE_POINTS, [4] * 6, [i for f in CUBE_FACES for i in f], scheme="catmullClark")
    m = load_scene(stage).meshes[0]
    # Angle weighting: each corner sees 90 degrees of each of its 3 faces -> the exact diagonal,
    # whatever the triangulation (area weighting would not give this).
    expect = np.sign(np.array(CUBE_POINTS, float)[m.triangles.reshape(-1)]) / math.sqrt(3)
    np.testing.assert_allclose(m.corner_normals, expect, atol=1e-6)
    # Far from the origin (float32 points), the same normals.
    far = [(x + 1e5, y - 2e5, z + 3e5) for x, y, z in CUBE_POINTS]
    add_mesh(stage, "/Far", far, [4] * 6, [i for f in CUBE_FACES for i in f], scheme="catmullClark")
    m_far = load_scene(stage).meshes[1]
    np.testing.assert_allclose(m_far.corner_normals, expect, atol=1e-5)
    # The helper alone, on a triangulation with uneven triangle areas at a vertex.
    tri = np.array([[0, 1, 2], [0, 2, 3], [0, 3, 4]])
    pts = np.array([[0, 0, 0], [1, 0, 0], [1, 0.1, 0], [0, 1, 0], [-1, 0, 1]], float)
    n = smooth_vertex_normals(pts, tri)
    assert np.all(np.isfinite(n))


def test_left_handed_flips_winding():
    stage = new_stage()
    add_mesh(stage, "/R", [(0, 0, 0), (1, 0, 0), (0, 1, 0)], [3], [0, 1, 2])
    add_mesh(stage, "/L", [(0, 0, 0), (1, 0, 0), (0, 1, 0)], [3], [0, 1, 2], orientation="leftHanded")
    right, left = load_scene(stage).meshes
    np.testing.assert_array_equal(right.triangles, [[0, 1, 2]])
    np.testing.assert_array_equal(left.triangles, [[0, 2, 1]])
    np.testing.assert_allclose(right.corner_normals, [[0, 0, 1]] * 3, atol=1e-7)
    np.testing.assert_allclose(left.corner_normals, [[0, 0, -1]] * 3, atol=1e-7)


def test_degenerate_faces_holes_and_bad_normals():
    stage = new_stage()
    mesh = add_mesh(
        stage, "/M", [(0, 0, 0), (1, 0, 0), (0, 1, 0), (1, 1, 0)], [3, 2, 3], [0, 1, 2, 0, 1, 1, 3, 2], scheme="loop"
    )
    mesh.CreateNormalsAttr([(0, 0, 0)] * 8)  # zero normals everywhere: replaced by computed ones
    mesh.SetNormalsInterpolation(UsdGeom.Tokens.faceVarying)
    scene = load_scene(stage)
    m = scene.meshes[0]
    np.testing.assert_array_equal(m.triangles, [[0, 1, 2], [1, 3, 2]])
    np.testing.assert_allclose(m.corner_normals, [[0, 0, 1]] * 6, atol=1e-7)
    assert any("fewer than 3" in w and "/M" in w for w in scene.warnings)
    assert any("subdivision (loop)" in w for w in scene.warnings)
    mesh.CreateHoleIndicesAttr([0])
    np.testing.assert_array_equal(load_scene(stage).meshes[0].triangles, [[1, 3, 2]])
    # A sliver (collinear) triangle and a repeated vertex: finite unit normals, no NaN.
    add_mesh(stage, "/Line", [(0, 0, 0), (1, 0, 0), (2, 0, 0)], [3, 3], [0, 1, 2, 0, 0, 1])
    line = {x.name: x for x in load_scene(stage).meshes}["/Line"]
    assert np.all(np.isfinite(line.corner_normals))
    np.testing.assert_allclose(np.linalg.norm(line.corner_normals, axis=1), 1.0, atol=1e-6)


def test_geom_subset_materials():
    stage = new_stage()
    mesh = add_mesh(stage, "/M", [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0), (2, 0, 0), (2, 1, 0)], [4, 4],
                    [0, 1, 2, 3, 1, 4, 5, 2])  # fmt: skip
    blue = preview_material(stage, "/Mat/Blue", diffuseColor=(Sdf.ValueTypeNames.Color3f, (0, 0, 1)))
    red = preview_material(stage, "/Mat/Red", diffuseColor=(Sdf.ValueTypeNames.Color3f, (1, 0, 0)))
    bind(mesh, blue)
    subset = UsdGeom.Subset.CreateGeomSubset(mesh, "right", UsdGeom.Tokens.face, Vt.IntArray([1]), "materialBind")
    bind(subset, red)
    UsdGeom.Subset.CreateGeomSubset(mesh, "unbound", UsdGeom.Tokens.face, Vt.IntArray([0]))
    scene = load_scene(stage)
    m, inst = scene.meshes[0], scene.instances[0]
    assert scene.materials[inst.material].diffuse_color == (0.0, 0.0, 1.0)
    tm = m.triangle_materials
    assert list(tm[:2]) == [-1, -1]
    assert scene.materials[tm[2]].diffuse_color == (1.0, 0.0, 0.0) and tm[2] == tm[3]
    subset.GetIndicesAttr().Set(Vt.IntArray([5]))
    with pytest.raises(SceneError, match="/M/right.*indices"):
        load_scene(stage)


# ---- implicit gprims -----------------------------------------------------------------------------------------------
def test_each_implicit_gprim():
    stage = new_stage()
    UsdGeom.Sphere.Define(stage, "/S").CreateRadiusAttr(2.0)
    UsdGeom.Cube.Define(stage, "/B").CreateSizeAttr(3.0)
    cyl = UsdGeom.Cylinder.Define(stage, "/Cy")
    cyl.CreateRadiusAttr(0.5), cyl.CreateHeightAttr(4.0), cyl.CreateAxisAttr("X")
    cone = UsdGeom.Cone.Define(stage, "/Co")
    cone.CreateRadiusAttr(1.5), cone.CreateHeightAttr(2.5), cone.CreateAxisAttr("Y")
    cap = UsdGeom.Capsule.Define(stage, "/Ca")
    cap.CreateRadiusAttr(0.25), cap.CreateHeightAttr(1.0)
    cap.AddTranslateOp().Set((0, 0, 7))
    plane = UsdGeom.Plane.Define(stage, "/P")
    plane.CreateWidthAttr(10.0), plane.CreateLengthAttr(20.0), plane.CreateAxisAttr("Y")
    red = preview_material(stage, "/Red", diffuseColor=(Sdf.ValueTypeNames.Color3f, (1, 0, 0)))
    bind(cone, red)
    UsdGeom.Sphere.Define(stage, "/Default")  # USD fallback radius 1
    scene = load_scene(stage)
    shapes = {s.name: s for s in scene.shapes}
    assert shapes["/S"].kind == "sphere" and shapes["/S"].radius == 2.0
    assert shapes["/B"].kind == "cube" and shapes["/B"].size == 3.0

    def rha(name):
        return shapes[name].kind, shapes[name].radius, shapes[name].height, shapes[name].axis

    assert rha("/Cy") == ("cylinder", 0.5, 4.0, "X")
    assert rha("/Co") == ("cone", 1.5, 2.5, "Y")
    assert rha("/Ca") == ("capsule", 0.25, 1.0, "Z")
    np.testing.assert_allclose(shapes["/Ca"].world_from_object, translate(0, 0, 7))
    assert (shapes["/P"].kind, shapes["/P"].width, shapes["/P"].length, shapes["/P"].axis) == ("plane", 10.0, 20.0, "Y")
    assert shapes["/Default"].radius == 1.0
    assert scene.materials[shapes["/Co"].material].diffuse_color == (1.0, 0.0, 0.0)
    assert shapes["/S"].material == 0  # no binding, no displayColor: the default grey
    UsdGeom.Sphere.Get(stage, "/S").GetRadiusAttr().Set(-1.0)
    with pytest.raises(SceneError, match="/S.*radius"):
        load_scene(stage)


# ---- instancing ----------------------------------------------------------------------------------------------------
def test_instanceable_prims_share_one_mesh():
    stage = new_stage()
    proto = stage.CreateClassPrim("/_proto")
    add_mesh(stage, "/_proto/Geo", [(0, 0, 0), (1, 0, 0), (0, 1, 0)], [3], [0, 1, 2])
    UsdGeom.Xform(stage.GetPrimAtPath("/_proto/Geo")).AddTranslateOp().Set((0, 0, 1))
    mats = []
    for i in range(3):
        x = UsdGeom.Xform.Define(stage, f"/Inst{i}")
        x.GetPrim().GetInherits().AddInherit(proto.GetPath())
        x.GetPrim().SetInstanceable(True)
        x.AddTranslateOp().Set((10.0 * i, 0, 0))
        mats.append(preview_material(stage, f"/M{i}", roughness=(Sdf.ValueTypeNames.Float, 0.1 * (i + 1))))
        bind(x, mats[-1])
    scene = load_scene(stage)
    assert stage.GetPrimAtPath("/Inst1").IsInstance()
    assert len(scene.meshes) == 1 and len(scene.instances) == 3
    for i, inst in enumerate(sorted(scene.instances, key=lambda k: k.name)):
        assert inst.mesh == 0 and inst.name == f"/Inst{i}/Geo"
        np.testing.assert_allclose(inst.world_from_object, translate(10.0 * i, 0, 1))
        assert scene.materials[inst.material].roughness == pytest.approx(0.1 * (i + 1))


def _quat_matrix(w, x, y, z) -> np.ndarray:
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def test_point_instancer_counts_and_transforms():
    stage = new_stage()
    pi = UsdGeom.PointInstancer.Define(stage, "/PI")
    pi.AddTranslateOp().Set((0, 100, 0))
    protos = stage.DefinePrim("/PI/Protos")
    mesh = add_mesh(stage, "/PI/Protos/Tri", [(0, 0, 0), (1, 0, 0), (0, 1, 0)], [3], [0, 1, 2])
    mesh.AddTranslateOp().Set((0, 0, 2))  # the prototype's own transform is kept (IncludeProtoXform)
    UsdGeom.Sphere.Define(stage, "/PI/Protos/Ball").CreateRadiusAttr(0.5)
    assert protos
    pi.CreatePrototypesRel().SetTargets(["/PI/Protos/Tri", "/PI/Protos/Ball"])
    n = 5
    positions = [(float(i), 0.0, 0.0) for i in range(n)]
    quats = [(math.cos(0.25 * i), 0.0, math.sin(0.25 * i), 0.0) for i in range(n)]  # rotations about +Y
    scales = [(1.0, 2.0, 0.5 + i) for i in range(n)]
    pi.CreatePositionsAttr(positions)
    pi.CreateOrientationsAttr(Vt.QuathArray([Gf.Quath(*q) for q in quats]))
    pi.CreateScalesAttr(scales)
    pi.CreateProtoIndicesAttr([0, 1, 0, 1, 0])
    pi.CreateInvisibleIdsAttr(Vt.Int64Array([2]))
    scene = load_scene(stage)
    assert len(scene.meshes) == 1 and len(scene.instances) == 2 and len(scene.shapes) == 2
    placed = {int(inst.name.split("[")[1].split("]")[0]): inst.world_from_object for inst in scene.instances}
    assert sorted(placed) == [0, 4]
    for i, m in placed.items():
        q = Gf.Quath(*quats[i])  # the authored half-precision quaternion
        r = np.eye(4)
        r[:3, :3] = _quat_matrix(q.GetReal(), *q.GetImaginary())
        expect = translate(0, 100, 0) @ translate(*positions[i]) @ r @ np.diag([*scales[i], 1.0]) @ translate(0, 0, 2)
        np.testing.assert_allclose(m, expect, rtol=1e-3, atol=1e-3)  # USD composes in half/float precision
    assert all(s.kind == "sphere" and s.radius == 0.5 for s in scene.shapes)
    centres = sorted(s.world_from_object[0, 3] for s in scene.shapes)
    assert centres == pytest.approx([1.0, 3.0])
    pi.CreateProtoIndicesAttr([0, 1, 0, 1, 2])
    with pytest.raises(SceneError, match="/PI.*protoIndices"):
        load_scene(stage)


# ---- up axis, visibility, warnings ------------------------------------------------------------------------------
def test_z_up_stage_rotated_to_y_up():
    stage = new_stage(up="Z")
    UsdGeom.Sphere.Define(stage, "/S").AddTranslateOp().Set((1, 2, 5))
    cam = UsdGeom.Camera.Define(stage, "/Cam")
    cam.AddTranslateOp().Set((0, -10, 1))
    cam.AddRotateXOp().Set(90.0)  # Z-up convention: a camera looking along +Y (the horizon)
    UsdLux.DomeLight.Define(stage, "/Sky")
    scene = load_scene(stage)
    np.testing.assert_allclose(scene.shapes[0].world_from_object[:3, 3], [1, 5, -2], atol=1e-12)
    cm = scene.camera.world_from_camera
    np.testing.assert_allclose(cm[:3, 3], [0, 1, 10], atol=1e-12)
    np.testing.assert_allclose(cm[:3, :3] @ [0, 0, -1], [0, 0, -1], atol=1e-12)  # now looks along -Z
    np.testing.assert_allclose(cm[:3, :3] @ [0, 1, 0], [0, 1, 0], atol=1e-12)  # and its up is +Y
    np.testing.assert_allclose(scene.environment.world_from_dome, Z_UP_TO_Y_UP)


def test_invisible_and_guide_prims_skipped():
    stage = new_stage()
    UsdGeom.Xform.Define(stage, "/Hidden").CreateVisibilityAttr("invisible")
    UsdGeom.Sphere.Define(stage, "/Hidden/S")
    UsdGeom.Sphere.Define(stage, "/Guide").CreatePurposeAttr("guide")
    UsdGeom.Sphere.Define(stage, "/Proxy").CreatePurposeAttr("proxy")
    UsdGeom.Sphere.Define(stage, "/Render").CreatePurposeAttr("render")
    UsdGeom.Sphere.Define(stage, "/Plain")
    inactive = UsdGeom.Sphere.Define(stage, "/Inactive")
    inactive.GetPrim().SetActive(False)
    assert sorted(s.name for s in load_scene(stage).shapes) == ["/Plain", "/Render"]


def test_unsupported_prims_warned_once_per_kind():
    stage = new_stage()
    for i in range(6):
        UsdLux.PortalLight.Define(stage, f"/Portal{i}")
    UsdLux.GeometryLight.Define(stage, "/MeshLight")
    UsdGeom.Points.Define(stage, "/Pts0")
    UsdGeom.Points.Define(stage, "/Pts1")
    UsdGeom.NurbsPatch.Define(stage, "/Nurbs")
    stage.DefinePrim("/Weird", "NoSuchSchemaType")
    UsdGeom.Sphere.Define(stage, "/Kept")
    scene = load_scene(stage)
    assert [s.name for s in scene.shapes] == ["/Kept"]
    w = scene.warnings
    assert len(w) == 5, w
    portal = [x for x in w if "PortalLight" in x]
    assert len(portal) == 1 and "/Portal0" in portal[0] and "6 in all" in portal[0]
    assert sum("Points" in x and "/Pts0" in x and "/Pts1" in x for x in w) == 1
    assert sum("GeometryLight" in x for x in w) == 1 and sum("NurbsPatch" in x for x in w) == 1
    assert sum("NoSuchSchemaType" in x for x in w) == 1


@pytest.mark.parametrize("case", ["nan_point", "index_range", "count_sum", "st_index", "st_size"])
def test_bad_mesh_input_gives_scene_error(case):
    stage = new_stage()
    points = [(0, 0, 0), (1, 0, 0), (0, 1, 0)]
    indices = [0, 1, 2]
    counts = [3]
    if case == "nan_point":
        points[1] = (float("nan"), 0, 0)
    if case == "index_range":
        indices = [0, 1, 3]
    if case == "count_sum":
        counts = [4]
    mesh = add_mesh(stage, "/World/Bad", points, counts, indices)
    if case.startswith("st"):
        st = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex)
        st.Set([(0, 0), (1, 0)] if case == "st_size" else [(0, 0), (1, 0), (0, 1)])
        if case == "st_index":
            st.SetIndices(Vt.IntArray([0, 1, 7]))
    attribute = {"nan_point": "points", "index_range": "faceVertexIndices", "count_sum": "faceVertexIndices",
                 "st_index": "primvars:st:indices", "st_size": "primvars:st"}[case]  # fmt: skip
    with pytest.raises(SceneError, match=f"/World/Bad.*{attribute}"):
        load_scene(stage)


def test_bad_file_errors(tmp_path):
    with pytest.raises(SceneError, match="not found"):
        load_scene(tmp_path / "nothing.usda")
    bad = tmp_path / "broken.usda"
    bad.write_text('#usda 1.0\ndef Xform "A" {\n  float radius = \n}\n')
    with pytest.raises(SceneError, match="broken.usda"):
        load_scene(bad)


# ---- materials -----------------------------------------------------------------------------------------------------
def _png(path, rgb: np.ndarray) -> None:
    import OpenImageIO as oiio

    buf = oiio.ImageBuf(np.ascontiguousarray(rgb.astype(np.uint8)))
    assert buf.write(str(path))


def _texture_material(stage, path, file, output, input_name, *, color_space=None, scale=None, varname="st"):
    material = UsdShade.Material.Get(stage, path) or UsdShade.Material.Define(stage, path)
    surface = UsdShade.Shader.Get(stage, f"{path}/surface")
    if not surface:
        surface = UsdShade.Shader.Define(stage, f"{path}/surface")
        surface.CreateIdAttr("UsdPreviewSurface")
        material.CreateSurfaceOutput().ConnectToSource(surface.ConnectableAPI(), "surface")
    reader = UsdShade.Shader.Define(stage, f"{path}/uv")
    reader.CreateIdAttr("UsdPrimvarReader_float2")
    reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set(varname)
    tex = UsdShade.Shader.Define(stage, f"{path}/tex_{input_name}")
    tex.CreateIdAttr("UsdUVTexture")
    tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath(file))
    tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(reader.ConnectableAPI(), "result")
    tex.CreateInput("fallback", Sdf.ValueTypeNames.Float4).Set((0.1, 0.2, 0.3, 0.4))
    if color_space:
        tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set(color_space)
    if scale:
        tex.CreateInput("scale", Sdf.ValueTypeNames.Float4).Set(scale)
    out_type = Sdf.ValueTypeNames.Float3 if output == "rgb" else Sdf.ValueTypeNames.Float
    tex.CreateOutput(output, out_type)
    in_type = Sdf.ValueTypeNames.Color3f if output == "rgb" else Sdf.ValueTypeNames.Float
    surface.CreateInput(input_name, in_type).ConnectToSource(tex.ConnectableAPI(), output)
    return material


def test_preview_surface_values_defaults_and_dedup():
    stage = new_stage()
    gold = preview_material(
        stage,
        "/Looks/Gold",
        diffuseColor=(Sdf.ValueTypeNames.Color3f, (1.0, 0.8, 0.3)),
        metallic=(Sdf.ValueTypeNames.Float, 1.0),
        useSpecularWorkflow=(Sdf.ValueTypeNames.Int, 1),
        specularColor=(Sdf.ValueTypeNames.Color3f, (0.5, 0.5, 0.5)),
        opacity=(Sdf.ValueTypeNames.Float, 0.25),
        emissiveColor=(Sdf.ValueTypeNames.Color3f, (2.0, 0.0, 0.0)),
    )
    for name in ("A", "B"):
        bind(UsdGeom.Sphere.Define(stage, f"/{name}"), gold)
    UsdGeom.Sphere.Define(stage, "/Painted").CreateDisplayColorAttr([(0.9, 0.1, 0.1)])
    UsdGeom.Sphere.Define(stage, "/Grey")
    scene = load_scene(stage)
    s = {x.name: x for x in scene.shapes}
    assert s["/A"].material == s["/B"].material  # one Material per USD material
    m = scene.materials[s["/A"].material]
    assert m.name == "/Looks/Gold"
    assert m.diffuse_color == pytest.approx((1.0, 0.8, 0.3)) and m.metallic == 1.0 and m.use_specular_workflow
    assert m.specular_color == pytest.approx((0.5, 0.5, 0.5)) and m.opacity == 0.25
    assert m.emissive_color == pytest.approx((2.0, 0.0, 0.0))
    assert m.roughness == 0.5 and m.ior == 1.5  # unauthored: Sdr defaults of UsdPreviewSurface
    assert scene.materials[s["/Painted"].material].diffuse_color == pytest.approx((0.9, 0.1, 0.1))
    assert s["/Grey"].material == 0 and scene.materials[0].diffuse_color == (0.18, 0.18, 0.18)
    assert len(scene.materials) == 3


def test_uv_textures_colour_space_channels_and_cache(tmp_path):
    pixels = np.zeros((2, 4, 3), np.uint8)
    pixels[..., 0], pixels[..., 1], pixels[..., 2] = 255, 128, np.arange(4)[None, :] * 60
    _png(tmp_path / "tex.png", pixels)
    stage = Usd.Stage.CreateNew(str(tmp_path / "s.usda"))
    a = _texture_material(stage, "/A", "tex.png", "rgb", "diffuseColor")  # auto: 8-bit RGB is sRGB
    _texture_material(stage, "/A", "tex.png", "g", "roughness", color_space="raw")
    _texture_material(stage, "/A", "tex.png", "b", "metallic", color_space="raw", scale=(0.5, 0.5, 0.5, 1))
    b = _texture_material(stage, "/B", "tex.png", "rgb", "diffuseColor", varname="uvs")  # same file, same decode
    c = _texture_material(stage, "/C", "gone.png", "r", "roughness")
    for name, mat in (("MA", a), ("MB", b), ("MC", c)):
        mesh = add_mesh(stage, f"/{name}", [(0, 0, 0), (1, 0, 0), (0, 1, 0)], [3], [0, 1, 2])
        for uv in ("st", "uvs"):
            pv = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar(uv, Sdf.ValueTypeNames.TexCoord2fArray, "vertex")
            pv.Set([(0, 0), (1, 0), (0, 1)] if uv == "uvs" else [(0.5, 0.5)] * 3)
        bind(mesh, mat)
    stage.Save()
    scene = load_scene(tmp_path / "s.usda")
    by_name = {m.name: m for m in scene.materials}
    ma, mb, mc = by_name["/A"], by_name["/B"], by_name["/C"]
    srgb = pixels / 255.0
    linear = np.where(srgb <= 0.04045, srgb / 12.92, ((srgb + 0.055) / 1.055) ** 2.4)
    np.testing.assert_allclose(scene.textures[ma.diffuse_texture].image, linear, atol=1e-6)
    np.testing.assert_allclose(scene.textures[ma.roughness_texture].image, srgb, atol=1e-6)
    assert ma.roughness_channel == 1 and ma.metallic_channel == 2
    metal = scene.textures[ma.metallic_texture]  # scale and bias travel with the texture, applied at lookup
    np.testing.assert_allclose(metal.image[..., 2], srgb[..., 2], atol=1e-6)
    assert metal.scale == (0.5, 0.5, 0.5, 1.0) and metal.bias == (0.0, 0.0, 0.0, 0.0)
    # one image per (file, decode); /B reads it through another uv set, so its Texture differs in uv_set only
    assert scene.textures[mb.diffuse_texture].image is scene.textures[ma.diffuse_texture].image
    assert scene.textures[mb.diffuse_texture].uv_set == "uvs" and scene.textures[ma.diffuse_texture].uv_set == "st"
    assert len(scene.textures) == 4
    assert mc.roughness_texture == -1 and mc.roughness == pytest.approx(0.1)  # missing file: fallback r
    assert any("texture file not found" in w and "gone.png" in w for w in scene.warnings)
    meshes = {m.name: m for m in scene.meshes}
    np.testing.assert_allclose(meshes["/MB"].corner_uvs, [(0, 0), (1, 0), (0, 1)])  # the material's varname
    np.testing.assert_allclose(meshes["/MA"].corner_uvs, [(0.5, 0.5)] * 3)


def test_unsupported_shader_and_bad_values_reported():
    stage = new_stage()
    mat = UsdShade.Material.Define(stage, "/X")
    shader = UsdShade.Shader.Define(stage, "/X/std")
    shader.CreateIdAttr("ND_gltf_pbr_surfaceshader")  # a MaterialX surface warp_ibl does not read
    mat.CreateSurfaceOutput("mtlx").ConnectToSource(shader.ConnectableAPI(), "out")
    bind(UsdGeom.Sphere.Define(stage, "/S"), mat)
    rough = preview_material(stage, "/R", roughness=(Sdf.ValueTypeNames.Float, 1.5),
                             normal=(Sdf.ValueTypeNames.Normal3f, (0, 0, 1)))  # fmt: skip
    bind(UsdGeom.Sphere.Define(stage, "/T"), rough)
    scene = load_scene(stage)
    assert any("without a UsdPreviewSurface" in w and "/X" in w for w in scene.warnings)
    assert scene.materials[scene.shapes[1].material].roughness == 1.0
    assert any("roughness outside" in w for w in scene.warnings)
    nan = preview_material(stage, "/N", metallic=(Sdf.ValueTypeNames.Float, float("nan")))
    bind(UsdGeom.Sphere.Define(stage, "/U"), nan)
    with pytest.raises(SceneError, match="/N/surface.*inputs:metallic"):
        load_scene(stage)


# ---- the shared Teapot asset ---------------------------------------------------------------------------------------
def test_teapot_loads_with_materials_and_textures(shared_dir):
    path = shared_dir / "usd_assets/Teapot/Teapot.usd"
    stage = Usd.Stage.Open(str(path))
    stage.GetPrimAtPath("/Teapot").GetVariantSet("modelVariant").SetVariantSelection("Fancy")
    scene = load_scene(stage)
    assert len(scene.meshes) == 1 and len(scene.instances) == 1
    mesh = scene.meshes[0]
    assert mesh.corner_uvs is not None and mesh.corner_uvs.shape == (3 * len(mesh.triangles), 2)
    assert np.all(np.isfinite(mesh.corner_normals))
    np.testing.assert_allclose(np.linalg.norm(mesh.corner_normals, axis=1), 1.0, atol=1e-5)
    mat = scene.materials[scene.instances[0].material]
    assert mat.name == "/Teapot/Materials/PorcelainFlowers"
    assert mat.diffuse_texture >= 0 and mat.roughness_texture >= 0 and mat.metallic_texture >= 0
    assert (mat.roughness_channel, mat.metallic_channel) == (1, 2) and mat.ior == pytest.approx(1.327)
    assert mat.roughness_texture == mat.metallic_texture  # the ARM map, read once
    assert len(scene.textures) == 2
    assert scene.textures[mat.diffuse_texture].name.endswith("tea_set_01_diff_2k.jpg")
    assert scene.camera is None and scene.environment is None


def test_teapot_every_variant_loads(shared_dir):
    path = shared_dir / "usd_assets/Teapot/Teapot.usd"
    stage = Usd.Stage.Open(str(path))
    teapot = stage.GetPrimAtPath("/Teapot")
    seen = 0
    for model in teapot.GetVariantSet("modelVariant").GetVariantNames():
        teapot.GetVariantSet("modelVariant").SetVariantSelection(model)
        for shading in teapot.GetVariantSet("shadingVariant").GetVariantNames():
            teapot.GetVariantSet("shadingVariant").SetVariantSelection(shading)
            scene = load_scene(stage)
            assert len(scene.meshes) == 1 and len(scene.instances) == 1, (model, shading)
            mat = scene.materials[scene.instances[0].material]
            display = UsdGeom.Gprim(stage.GetPrimAtPath("/Teapot/Geometry")).GetDisplayColorAttr().Get()[0]
            if mat.name.endswith("Ceramic"):  # diffuseColor comes from a displayColor primvar reader
                assert mat.diffuse_color == pytest.approx(tuple(display))
            seen += 1
    assert seen == 7  # Utah x 6 ceramic colours + Fancy x PorcelainFlowers


# ---- SDF prims (read by warp_ibl.usd.sdf_prims) ------------------------------------------------------------------
def test_sdf_roots_become_solids_with_material_and_world_matrix():
    stage = new_stage(up="Z")
    group = UsdGeom.Xform.Define(stage, "/G")
    group.AddTranslateOp().Set((0, 0, 3))
    union = UsdGeom.Xformable(stage.DefinePrim("/G/Blob", "WarpIblUnion"))
    union.AddTranslateOp().Set((1, 0, 0))
    for i in range(2):
        UsdGeom.Xformable(stage.DefinePrim(f"/G/Blob/S{i}", "WarpIblSphere")).AddTranslateOp().Set((i, 0, 0))
    red = preview_material(stage, "/Red", diffuseColor=(Sdf.ValueTypeNames.Color3f, (1, 0, 0)))
    bind(union.GetPrim(), red)
    curve = UsdGeom.BasisCurves.Define(stage, "/Wire")
    curve.CreatePointsAttr([(0, 0, 0), (1, 1, 0), (2, 0, 0), (3, 1, 0)])
    curve.CreateCurveVertexCountsAttr([4])
    curve.CreateWidthsAttr([0.1])
    scene = load_scene(stage)
    solids = {s.name: s for s in scene.sdf_solids}
    assert sorted(solids) == ["/G/Blob", "/Wire"]  # the operands are inside the tree, not separate solids
    blob = solids["/G/Blob"]
    assert blob.root.kind == "union" and len(blob.root.children) == 2
    assert scene.materials[blob.material].diffuse_color == (1.0, 0.0, 0.0)
    np.testing.assert_allclose(blob.world_from_object, Z_UP_TO_Y_UP @ translate(1, 0, 3), atol=1e-12)
    assert scene.shapes == [] and scene.meshes == []


def test_time_samples_and_instanced_point_instancer_prototypes():
    stage = new_stage()
    asset = stage.CreateClassPrim("/_asset")
    add_mesh(stage, "/_asset/Tri", [(0, 0, 0), (1, 0, 0), (0, 1, 0)], [3], [0, 1, 2])
    pi = UsdGeom.PointInstancer.Define(stage, "/PI")
    proto = UsdGeom.Xform.Define(stage, "/PI/Proto")
    proto.GetPrim().GetInherits().AddInherit(asset.GetPath())
    proto.GetPrim().SetInstanceable(True)
    proto.AddTranslateOp().Set((0, 0, 5))
    pi.CreatePrototypesRel().SetTargets([proto.GetPath()])
    pi.CreateProtoIndicesAttr([0, 0, 0])
    pos = pi.CreatePositionsAttr()
    pos.Set([(0, 0, 0), (1, 0, 0), (2, 0, 0)], 1.0)
    pos.Set([(0, 10, 0), (1, 10, 0), (2, 10, 0)], 3.0)
    for t, y in ((1.0, 0.0), (2.0, 5.0), (Usd.TimeCode(3.0), 10.0)):
        scene = load_scene(stage, time=t)
        assert len(scene.meshes) == 1 and len(scene.instances) == 3
        got = sorted(tuple(i.world_from_object[:3, 3]) for i in scene.instances)
        np.testing.assert_allclose(got, [(x, y, 5) for x in range(3)], atol=1e-6)
