"""Writes the bundled scenes ``usd_scenes/default.usda`` and ``usd_scenes/race.usda``.

The stages are committed; this script documents how they were made and re-creates them:
``python scripts/make_scenes.py``.
"""

from __future__ import annotations

import math
from pathlib import Path

from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdShade

SCENES = Path(__file__).resolve().parents[1] / "usd_scenes"
# Horizontal aperture of USD's default camera (tenths of a unit); focal length follows from the FOV.
APERTURE = 20.955


def preview_material(stage, path, *, diffuse=(0.18, 0.18, 0.18), metallic=0.0, roughness=0.5, opacity=1.0,
                     ior=1.5, specular_color=None, emissive=None):  # fmt: skip
    """A UsdPreviewSurface material. ``specular_color`` given means the specular workflow (black = no
    specular layer, i.e. pure Lambertian diffuse)."""
    material = UsdShade.Material.Define(stage, path)
    shader = UsdShade.Shader.Define(stage, f"{path}/PreviewSurface")
    shader.CreateIdAttr("UsdPreviewSurface")
    shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*diffuse))
    shader.CreateInput("metallic", Sdf.ValueTypeNames.Float).Set(metallic)
    shader.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(roughness)
    shader.CreateInput("opacity", Sdf.ValueTypeNames.Float).Set(opacity)
    shader.CreateInput("ior", Sdf.ValueTypeNames.Float).Set(ior)
    if specular_color is not None:
        shader.CreateInput("useSpecularWorkflow", Sdf.ValueTypeNames.Int).Set(1)
        shader.CreateInput("specularColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*specular_color))
    if emissive is not None:
        shader.CreateInput("emissiveColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*emissive))
    material.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
    return material


def glass_material(stage, path, *, ior=1.5, roughness=0.0):
    """Clear glass as a MaterialX Standard Surface network authored as UsdShade prims: transmission 1 (the glass
    lobe), white base, the given IOR and specular roughness."""
    material = UsdShade.Material.Define(stage, path)
    shader = UsdShade.Shader.Define(stage, f"{path}/StandardSurface")
    shader.CreateIdAttr("ND_standard_surface_surfaceshader")
    shader.CreateInput("base", Sdf.ValueTypeNames.Float).Set(1.0)
    shader.CreateInput("base_color", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(1.0, 1.0, 1.0))
    shader.CreateInput("specular_roughness", Sdf.ValueTypeNames.Float).Set(roughness)
    shader.CreateInput("specular_IOR", Sdf.ValueTypeNames.Float).Set(ior)
    shader.CreateInput("transmission", Sdf.ValueTypeNames.Float).Set(1.0)
    out = shader.CreateOutput("out", Sdf.ValueTypeNames.Token)
    material.CreateSurfaceOutput("mtlx").ConnectToSource(out)
    return material


def bind(prim, material):
    UsdShade.MaterialBindingAPI.Apply(prim.GetPrim()).Bind(material)


def camera(stage, path, eye, target, vertical_fov_deg):
    cam = UsdGeom.Camera.Define(stage, path)
    cam.CreateHorizontalApertureAttr(APERTURE)
    cam.CreateVerticalApertureAttr(APERTURE)
    cam.CreateFocalLengthAttr(0.5 * APERTURE / math.tan(math.radians(vertical_fov_deg) / 2))
    view = Gf.Matrix4d().SetLookAt(Gf.Vec3d(*eye), Gf.Vec3d(*target), Gf.Vec3d(0, 1, 0))
    cam.AddTransformOp().Set(view.GetInverse())
    return cam


def floor(stage, path, size):
    h = size / 2
    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreatePointsAttr([(-h, 0, -h), (-h, 0, h), (h, 0, h), (h, 0, -h)])
    mesh.CreateFaceVertexCountsAttr([4])
    mesh.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    mesh.CreateSubdivisionSchemeAttr("none")
    mesh.CreateExtentAttr([(-h, 0, -h), (h, 0, h)])
    return mesh


def ground_plane(stage, path, size):
    """An implicit UsdGeom.Plane (Y normal): exact and cheaper to trace than a two-triangle mesh."""
    plane = UsdGeom.Plane.Define(stage, path)
    plane.CreateAxisAttr(UsdGeom.Tokens.y)
    plane.CreateWidthAttr(size)
    plane.CreateLengthAttr(size)
    return plane


def sphere(stage, path, center, radius):
    s = UsdGeom.Sphere.Define(stage, path)
    s.CreateRadiusAttr(radius)
    s.AddTranslateOp().Set(Gf.Vec3d(*center))
    return s


def new_stage(path):
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    return stage


def make_race():
    """The benchmark scene Mitsuba 3 is measured on (docs/benchmarking.md): three spheres on a grey floor."""
    stage = new_stage(SCENES / "race.usda")
    stage.GetRootLayer().documentation = "Benchmark scene: rough gold, glass and red diffuse spheres under forest.exr"
    camera(stage, "/World/Camera", (0, 1.5, 6), (0, 0.5, 0), 40.0)
    dome = UsdLux.DomeLight.Define(stage, "/World/Dome")
    dome.CreateTextureFileAttr("../../shared/hdri/forest.exr")
    dome.CreateTextureFormatAttr("latlong")
    gold = preview_material(stage, "/World/Looks/RoughGold", diffuse=(1.0, 0.71, 0.29), metallic=1.0,
                            roughness=math.sqrt(0.2))  # GGX alpha = roughness^2 = 0.2  # fmt: skip
    glass = glass_material(stage, "/World/Looks/Glass", ior=1.5, roughness=0.0)
    red = preview_material(stage, "/World/Looks/RedDiffuse", diffuse=(0.8, 0.2, 0.2), specular_color=(0, 0, 0))
    grey = preview_material(stage, "/World/Looks/GreyDiffuse", diffuse=(0.5, 0.5, 0.5), specular_color=(0, 0, 0))
    for name, x, mat in (("Gold", -1.2, gold), ("Glass", 0.0, glass), ("Red", 1.2, red)):
        bind(sphere(stage, f"/World/{name}", (x, 0.6, 0), 0.6), mat)
    bind(ground_plane(stage, "/World/Floor", 20.0), grey)
    stage.GetRootLayer().Save()


def make_default():
    """The default scene: meshes and spheres in metal, glass and diffuse, under the built-in sky and sun."""
    stage = new_stage(SCENES / "default.usda")
    stage.GetRootLayer().documentation = "warp_ibl default scene (lit by the built-in procedural sky with a sun)"
    camera(stage, "/World/Camera", (0.0, 2.0, 7.0), (0.0, 0.55, 0.0), 35.0)
    grey = preview_material(stage, "/World/Looks/Floor", diffuse=(0.45, 0.45, 0.42), roughness=0.8)
    copper = preview_material(stage, "/World/Looks/Copper", diffuse=(0.95, 0.64, 0.54), metallic=1.0, roughness=0.3)
    chrome = preview_material(stage, "/World/Looks/Chrome", diffuse=(0.9, 0.9, 0.9), metallic=1.0, roughness=0.0)
    glass = glass_material(stage, "/World/Looks/Glass", ior=1.5, roughness=0.0)
    blue = preview_material(stage, "/World/Looks/BluePlastic", diffuse=(0.1, 0.25, 0.7), roughness=0.35)
    bind(floor(stage, "/World/Floor", 30.0), grey)

    # A rotated cube mesh (flat faces, authored as a Mesh to exercise the triangle path).
    cube = UsdGeom.Mesh.Define(stage, "/World/CopperBox")
    pts = [(x, y, z) for x in (-0.5, 0.5) for y in (0.0, 1.0) for z in (-0.5, 0.5)]
    cube.CreatePointsAttr(pts)
    faces = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    cube.CreateFaceVertexCountsAttr([4] * 6)
    cube.CreateFaceVertexIndicesAttr([i for f in faces for i in f])
    cube.CreateSubdivisionSchemeAttr("none")
    cube.AddTranslateOp().Set(Gf.Vec3d(-1.45, 0.0, -0.9))
    cube.AddRotateYOp().Set(30.0)
    cube.AddScaleOp().Set(Gf.Vec3f(1.0, 1.0, 1.0))
    bind(cube, copper)

    bind(sphere(stage, "/World/GlassBall", (0.0, 0.7, 0.4), 0.7), glass)
    bind(sphere(stage, "/World/ChromeBall", (1.55, 0.55, -0.3), 0.55), chrome)
    bind(sphere(stage, "/World/BlueBall", (0.8, 0.3, 1.3), 0.3), blue)
    stage.GetRootLayer().Save()


if __name__ == "__main__":
    SCENES.mkdir(exist_ok=True)
    make_race()
    make_default()
    print(f"wrote {SCENES / 'race.usda'} and {SCENES / 'default.usda'}")
