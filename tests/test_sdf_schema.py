"""The codeless USD schema for SDF prims, and reading CSG trees (transforms, errors, BasisCurves) from USD."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from warp_ibl.usd.schema import OPERATION_TYPES, PRIM_TYPES, register

REGISTERED = register()  # at import: before any stage is opened in this process

from pxr import Gf, Usd, UsdGeom  # noqa: E402

from warp_ibl.geometry.sdf import evaluate_field, solid_bounds  # noqa: E402
from warp_ibl.scene.errors import SceneError  # noqa: E402
from warp_ibl.usd.sdf_prims import _FALLBACKS, is_sdf_prim, read_sdf_solid  # noqa: E402

SCENES = Path(__file__).resolve().parents[1] / "usd_scenes"


def _world(prim) -> np.ndarray:
    return np.array(UsdGeom.XformCache().GetLocalToWorldTransform(prim)).T


def test_types_registered_and_xformable():
    assert REGISTERED
    reg = Usd.SchemaRegistry()
    stage = Usd.Stage.CreateInMemory()
    for name in PRIM_TYPES:
        assert reg.FindConcretePrimDefinition(name) is not None, name
        prim = stage.DefinePrim(f"/{name}", name)
        assert prim.IsA(UsdGeom.Xformable), name
        assert is_sdf_prim(prim)
    assert not is_sdf_prim(stage.DefinePrim("/x", "Xform"))
    assert is_sdf_prim(UsdGeom.BasisCurves.Define(stage, "/c").GetPrim())


def test_every_attribute_has_a_fallback_matching_the_reader():
    reg = Usd.SchemaRegistry()
    for name in PRIM_TYPES:
        prim_def = reg.FindConcretePrimDefinition(name)
        own = [
            p
            for p in prim_def.GetPropertyNames()
            if not p.startswith(("xformOp", "visibility", "purpose", "proxyPrim"))
        ]
        assert own, name
        for prop in own:
            value = prim_def.GetAttributeFallbackValue(prop)
            assert value is not None, f"{name}.{prop} has no fallback"
            fb = _FALLBACKS[prop]
            if isinstance(fb, dict):
                fb = fb.get(name, fb.get(""))
            if isinstance(value, str):
                assert value == fb, (name, prop)
            else:
                np.testing.assert_allclose(
                    np.array(value, dtype=float), np.array(fb, dtype=float), err_msg=f"{name}.{prop}"
                )


def test_unauthored_prims_read_with_fallbacks():
    stage = Usd.Stage.CreateInMemory()
    u = stage.DefinePrim("/u", "WarpIblUnion")
    for name in PRIM_TYPES:
        if name not in OPERATION_TYPES:
            stage.DefinePrim(f"/u/{name}", name)
    solid = read_sdf_solid(u, np.eye(4), 0)
    kinds = [c.kind for c in solid.root.children]
    assert kinds == ["sphere", "box", "torus", "plane", "cone", "capsule", "cylinder", "curve"]
    assert solid.root.children[0].params["radius"] == 1.0 and solid.root.smoothness == 0.0
    assert solid.root.children[2].params == {"major_radius": 1.0, "minor_radius": 0.25, "axis": 1}


def test_transforms_of_csg_nodes_apply_to_operands():
    stage = Usd.Stage.CreateInMemory()
    root = UsdGeom.Xform.Define(stage, "/World")
    root.AddTranslateOp().Set(Gf.Vec3d(10, 0, 0))
    u = stage.DefinePrim("/World/U", "WarpIblUnion")
    UsdGeom.Xformable(u).AddTranslateOp().Set(Gf.Vec3d(1, 0, 0))
    UsdGeom.Xformable(u).AddRotateYOp().Set(90.0)
    s = stage.DefinePrim("/World/U/S", "WarpIblSphere")
    s.GetAttribute("radius").Set(0.5)
    xs = UsdGeom.Xformable(s)
    xs.AddTranslateOp().Set(Gf.Vec3d(0, 0, 2))  # rotated by the parent: local +Z -> world +X
    xs.AddScaleOp().Set(Gf.Vec3f(2, 2, 2))  # radius 0.5 * 2 = 1
    b = stage.DefinePrim("/World/U/B", "WarpIblBox")
    b.GetAttribute("size").Set(Gf.Vec3d(1, 1, 1))
    solid = read_sdf_solid(u, _world(u), 3)
    assert solid.material == 3
    centre = np.array([10 + 1 + 2, 0, 0])
    pts = np.array([centre, centre + [0, 1.5, 0], [11, 0, 0], [11, 0.5, 0.0]])
    f = evaluate_field(solid, pts)
    np.testing.assert_allclose(f, [-1.0, 0.5, -0.5, 0.0], atol=1e-5)
    lo, hi = solid_bounds(solid)
    assert np.all(lo <= [10.5, -1, -1]) and np.all(hi >= [14, 1, 1]) and hi[0] < 14.1


def test_axis_and_cone_angle():
    stage = Usd.Stage.CreateInMemory()
    c = stage.DefinePrim("/C", "WarpIblCylinder")
    c.GetAttribute("axis").Set("X")
    c.GetAttribute("height").Set(4.0)
    c.GetAttribute("radius").Set(0.5)
    f = evaluate_field(read_sdf_solid(c, np.eye(4), 0), np.array([[1.9, 0, 0], [0, 0.4, 0], [0, 0, 1.0]]))
    np.testing.assert_allclose(f, [-0.1, -0.1, 0.5], atol=1e-6)
    k = stage.DefinePrim("/K", "WarpIblCone")
    k.GetAttribute("angle").Set(45.0)
    k.GetAttribute("height").Set(1.0)
    node = read_sdf_solid(k, np.eye(4), 0).root
    assert node.params["bottom_radius"] == pytest.approx(1.0) and node.params["top_radius"] == 0.0


def _zero_scale(prim):
    UsdGeom.Xformable(prim).AddScaleOp().Set(Gf.Vec3f(1, 0, 1))
    return prim


@pytest.mark.parametrize(
    ("build", "needle"),
    [
        (lambda s: s.DefinePrim("/A", "WarpIblSubtraction"), "/A"),
        (
            lambda s: s.DefinePrim("/A", "WarpIblSphere").GetAttribute("radius").Set(-1.0) and s.GetPrimAtPath("/A"),
            "radius",
        ),
        (lambda s: (s.DefinePrim("/A", "WarpIblUnion"), s.DefinePrim("/A/B", "WarpIblBlob"))[0], "WarpIblBlob"),
        (lambda s: (s.DefinePrim("/A", "WarpIblUnion"), UsdGeom.Mesh.Define(s, "/A/M"))[0], "/A/M"),
        (lambda s: s.DefinePrim("/A", "WarpIblTorus").GetAttribute("axis").Set("W") and s.GetPrimAtPath("/A"), "axis"),
        (
            lambda s: s.DefinePrim("/A", "WarpIblCurve").GetAttribute("degree").Set(5) and s.GetPrimAtPath("/A"),
            "degree",
        ),
    ],
)
def test_bad_csg_is_a_scene_error_naming_the_prim(build, needle):
    stage = Usd.Stage.CreateInMemory()
    prim = build(stage)
    with pytest.raises(SceneError) as err:
        read_sdf_solid(prim, np.eye(4), 0)
    assert needle in str(err.value) and "/A" in str(err.value)


def test_basis_curves_become_tubes():
    stage = Usd.Stage.CreateInMemory()
    c = UsdGeom.BasisCurves.Define(stage, "/C")
    c.GetTypeAttr().Set("linear")
    c.GetPointsAttr().Set([(0, 0, 0), (2, 0, 0), (2, 2, 0), (5, 5, 5), (6, 5, 5)])
    c.GetCurveVertexCountsAttr().Set([3, 2])
    c.GetWidthsAttr().Set([0.2, 0.2, 0.2, 0.6, 0.6])
    solid = read_sdf_solid(c.GetPrim(), np.eye(4), 1)
    f = evaluate_field(solid, np.array([[1, 0, 0], [2, 1, 0], [1, 1, 0], [5.5, 5, 5], [3.5, 3.5, 3.5]]))
    np.testing.assert_allclose(f[:4], [-0.1, -0.1, np.sqrt(2) * 0 + 1 - 0.1, -0.3], atol=1e-5)
    assert f[4] > 1.0  # no segment joins the two curves


def test_nonuniform_scale_in_tree_stays_bound():
    stage = Usd.Stage.CreateInMemory()
    u = stage.DefinePrim("/U", "WarpIblUnion")
    s = stage.DefinePrim("/U/S", "WarpIblSphere")
    UsdGeom.Xformable(s).AddScaleOp().Set(Gf.Vec3f(3, 1, 1))
    solid = read_sdf_solid(u, np.eye(4), 0)
    # ellipsoid with semi-axes (3, 1, 1): surface at x = 3 and y = 1
    f = evaluate_field(solid, np.array([[3, 0, 0], [0, 1, 0], [4, 0, 0], [0, 2, 0], [0, 0, 0]]))
    np.testing.assert_allclose(f[[0, 1]], 0.0, atol=1e-6)
    assert 0 < f[2] <= 1.0 and f[3] == pytest.approx(1.0, abs=1e-6) and -1.0 <= f[4] < 0


@pytest.mark.parametrize("name", ["seed_csg.usda", "seed_curve.usda", "sdf_primitives.usda"])
def test_shipped_scenes_load(name):
    path = SCENES / name
    if not path.exists():
        pytest.skip(f"{path} not written yet")
    from warp_ibl import load_scene

    scene = load_scene(str(path))
    assert scene.sdf_solids and scene.camera is not None
    for solid in scene.sdf_solids:
        lo, hi = solid_bounds(solid)
        assert np.all(np.isfinite(lo)) and np.all(lo < hi)
    if name == "seed_curve.usda":
        curves = [s for s in scene.sdf_solids if s.root.kind == "curve"]
        assert curves and len(curves[0].root.params["points"]) >= 28 and curves[0].root.params["degree"] == 2
