"""Tangent-space normal maps: a constant tilted map makes a flat mirror reflect like a tilted one, and never lets
light through the surface.

Truth: the reflection law about the tilted normal, whose direction follows from the quad's uv layout (T = dp/du,
B = dp/dv), and an environment that encodes direction in colour (R = u, G = v of the USD DomeLight lat-long
convention, written here with NumPy); for the leak test, a plane lit only from below must stay black on top.
"""

import numpy as np
import pytest
from material_scenes import add_material, add_texture, place, quad, white_lambert
from scenes import render_scene, translate

from warp_ibl.materials.preview_surface import material_features
from warp_ibl.renderer.camera import camera_from_fov
from warp_ibl.scene.description import Environment, MeshInstance, Scene

W, H = 512, 256
EYE = np.array([6.0, 6.0, 1.0])  # reflections land near u = 0.75, far from the lat-long seam at -Z


def _direction_env() -> Environment:
    """Texel (x, y) holds (u, v, 1) at its centre: the colour seen along a ray names the ray's direction."""
    u = (np.arange(W) + 0.5) / W
    v = (np.arange(H) + 0.5) / H
    uu, vv = np.meshgrid(u, v)
    return Environment(image=np.stack([uu, vv, np.ones_like(uu)], axis=-1).astype(np.float32))


def _dome_uv(d):
    """USD DomeLight lat-long coordinates of a world direction (+Y up, u = 0 at -Z, u = 0.25 at +X)."""
    d = np.asarray(d, np.float64) / np.linalg.norm(d)
    u = (0.5 - np.arctan2(d[0], d[2]) / (2.0 * np.pi)) % 1.0
    return u, np.arccos(np.clip(d[1], -1.0, 1.0)) / np.pi


def _normal_texel(tilt_deg: float, axis: str):
    """A constant map tilted by ``tilt_deg`` towards +T ("u") or +B ("v"), stored in [0, 1] (scale 2, bias -1)."""
    s, c = np.sin(np.radians(tilt_deg)), np.cos(np.radians(tilt_deg))
    n = (s, 0.0, c) if axis == "u" else (0.0, s, c)
    return (np.array(n) + 1.0) / 2.0


def _mirror_scene(tilt_deg: float, axis: str, with_map: bool = True, instanced: bool = False) -> Scene:
    scene = Scene(camera=camera_from_fov(EYE, (0.0, 0.0, 0.0), 1.0), environment=_direction_env())
    fields = {"diffuse_color": (1.0, 1.0, 1.0), "metallic": 1.0, "roughness": 0.0}
    if with_map:
        img = np.tile(_normal_texel(tilt_deg, axis), (2, 2, 1)).astype(np.float32)
        fields["normal_texture"] = add_texture(scene, img, scale=(2, 2, 2, 1), bias=(-1, -1, -1, 0))
    # the floor y = 0, facing +y: u grows along +x, v along -z (so T = +x, B = -z, N = +y)
    place(scene, quad("floor", (-5.0, 0.0, 5.0), (10.0, 0.0, 0.0), (0.0, 0.0, -10.0)), add_material(scene, **fields))
    if instanced:  # a second placement far below: the mesh goes to the instanced level (object-space tangents)
        scene.instances.append(MeshInstance(0, world_from_object=translate(0.0, -100.0, 0.0), material=1))
    return scene


def _expected_uv(tilt_deg: float, axis: str):
    s, c = np.sin(np.radians(tilt_deg)), np.cos(np.radians(tilt_deg))
    n = np.array([s, c, 0.0]) if axis == "u" else np.array([0.0, c, -s])
    d = -EYE / np.linalg.norm(EYE)  # the camera looks at the origin
    return _dome_uv(d - 2.0 * np.dot(d, n) * n)


@pytest.mark.parametrize(
    ("tilt", "axis", "instanced"),
    [(0.0, "u", False), (15.0, "u", False), (-20.0, "u", False), (15.0, "v", False), (-10.0, "v", False),
     (15.0, "v", True), (-20.0, "u", True)],
)  # fmt: skip
def test_a_constant_tilted_map_reflects_like_a_tilted_mirror(tilt, axis, instanced):
    image = render_scene(_mirror_scene(tilt, axis, instanced=instanced), spp=1, size=4, max_depth=2).image
    u, v = image[..., 0].mean(), image[..., 1].mean()
    eu, ev = _expected_uv(tilt, axis)
    # a texel is 1/512 in u and 1/256 in v; the 1 degree field of view spans ~1/360
    assert abs(u - eu) < 3.0 / W and abs(v - ev) < 3.0 / H, ((u, v), (eu, ev))
    if tilt != 0.0:  # and it is not where the flat mirror reflects
        fu, fv = _expected_uv(0.0, axis)
        assert abs(u - fu) > 10.0 / W or abs(v - fv) > 10.0 / H


def _lit_from_below_scene(tilt_deg: float, sky: float) -> Scene:
    """A large white Lambert floor with a strongly tilted map; the environment is 1 below the horizon, ``sky``
    above. Light from below can reach the top only by leaking through the floor."""
    env = np.zeros((64, 128, 3), np.float32)
    env[32:] = 1.0
    env[:32] = sky
    scene = Scene(camera=camera_from_fov((0.0, 4.0, 3.0), (0.0, 0.0, 0.0), 20.0), environment=Environment(image=env))
    img = np.tile(_normal_texel(tilt_deg, "u"), (2, 2, 1)).astype(np.float32)
    tex = add_texture(scene, img, scale=(2, 2, 2, 1), bias=(-1, -1, -1, 0))
    material = add_material(scene, **white_lambert(), normal_texture=tex)
    place(scene, quad("floor", (-50.0, 0.0, 50.0), (100.0, 0.0, 0.0), (0.0, 0.0, -100.0)), material)
    return scene


@pytest.mark.parametrize("tilt", [60.0, -75.0])
def test_a_normal_map_never_sends_light_through_the_surface(tilt):
    dark = render_scene(_lit_from_below_scene(tilt, 0.0), spp=16, size=16, max_depth=4).image
    assert dark.max() == 0.0, f"light leaked through the floor: max {dark.max()}"
    # lit from above it reflects, and no more than the white sky gives (energy is lost at most, never gained)
    lit = render_scene(_lit_from_below_scene(tilt, 1.0), spp=16, size=16, max_depth=4).image
    assert 0.2 < lit.mean() <= 1.0 + 0.02


def test_scenes_without_normal_maps_compile_no_tangent_code():
    assert not material_features(_mirror_scene(0.0, "u", with_map=False).materials, []).normal_maps
    scene = _mirror_scene(10.0, "u")
    assert material_features(scene.materials, scene.textures).normal_maps


def test_a_normal_map_on_an_implicit_gprim_is_one_warning_naming_gprim_and_material(tmp_path):
    """A normal map bound to UsdGeom Sphere / Cube (parametric uvs, no tangents) is ignored with one
    normal-map-on-shape warning naming each gprim and the material; the same material on a mesh is not warned."""
    from material_scenes import textured_stage, write_image
    from pxr import Sdf, UsdGeom, UsdShade

    from warp_ibl.usd import load_scene, support

    write_image(tmp_path / "n.png", np.full((2, 2, 3), (128, 128, 255), np.uint8), "uint8")
    stage, tex, mesh = textured_stage(tmp_path / "s.usda", "n.png", source="raw")
    surface = UsdShade.Shader(stage.GetPrimAtPath("/Root/M/surface"))
    surface.CreateInput("normal", Sdf.ValueTypeNames.Normal3f).ConnectToSource(tex.ConnectableAPI(), "rgb")
    material = UsdShade.Material(stage.GetPrimAtPath("/Root/M"))
    for name, schema in (("Ball", UsdGeom.Sphere), ("Box", UsdGeom.Cube)):
        UsdShade.MaterialBindingAPI.Apply(schema.Define(stage, f"/Root/{name}").GetPrim()).Bind(material)
    stage.Save()
    scene = load_scene(tmp_path / "s.usda")
    assert [support.kind_of(w).key for w in scene.warnings] == ["normal-map-on-shape"], scene.warnings
    line = scene.warnings[0]
    assert "/Root/Ball (material /Root/M)" in line and "/Root/Box (material /Root/M)" in line
    assert "/Root/Geom" not in line
    assert scene.materials[scene.instances[0].material].normal_texture >= 0  # the mesh keeps its normal map
