"""Scene pieces for the material tests (cut-outs, normal maps): uv-mapped quads, textures, a distant light."""

import numpy as np

from warp_ibl.scene.description import Light, Material, MeshInstance, Texture, TriangleMesh


def quad(name, corner, edge_u, edge_v, uv0=(0.0, 0.0), uv1=(1.0, 1.0)) -> TriangleMesh:
    """A parallelogram corner + a edge_u + b edge_v (a, b in [0, 1]) with st = uv0 + (a, b) (uv1 - uv0), facing
    cross(edge_u, edge_v)."""
    c, eu, ev = (np.asarray(x, np.float64) for x in (corner, edge_u, edge_v))
    pts = np.array([c, c + eu, c + eu + ev, c + ev], np.float32)
    ab = np.array([(0, 0), (1, 0), (1, 1), (0, 1)], np.float64)
    st = (np.asarray(uv0) + ab * (np.asarray(uv1) - np.asarray(uv0))).astype(np.float32)
    tris = np.array([[0, 1, 2], [0, 2, 3]], np.int32)
    n = np.cross(eu, ev)
    n = n / np.linalg.norm(n)
    return TriangleMesh(name, pts, tris, np.tile(n, (6, 1)).astype(np.float32), st[tris.reshape(-1)])


def place(scene, mesh: TriangleMesh, material: int) -> None:
    scene.meshes.append(mesh)
    scene.instances.append(MeshInstance(len(scene.meshes) - 1, material=material, name=mesh.name))


def add_texture(scene, image, **params) -> int:
    scene.textures.append(Texture(np.asarray(image, np.float32), name=f"t{len(scene.textures)}", **params))
    return len(scene.textures) - 1


def add_material(scene, **fields) -> int:
    return scene.add_material(Material(**fields))


def black() -> dict:
    """Material fields of a surface that neither reflects nor emits."""
    return {"diffuse_color": (0.0, 0.0, 0.0), "use_specular_workflow": True, "specular_color": (0.0, 0.0, 0.0)}


def white_lambert() -> dict:
    return {"diffuse_color": (1.0, 1.0, 1.0), "use_specular_workflow": True, "specular_color": (0.0, 0.0, 0.0)}


def distant_light(direction, radiance=1.0) -> Light:
    """A delta distant light whose light travels along ``direction`` (its local -Z mapped onto it)."""
    d = np.asarray(direction, np.float64)
    d = d / np.linalg.norm(d)
    z = -d  # the light's local +Z points back towards where the light comes from
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2] = x, y, z
    return Light("distant", world_from_light=m, radiance=(radiance,) * 3, angle=0.0, name="sun")


def textured_stage(path, texture_file, *, source="auto", colour_space=None, fallback=None, quad_uvs=None):
    """A USD stage at ``path`` (not saved): /Root/M, a UsdPreviewSurface whose diffuseColor reads the UsdUVTexture
    /Root/M/tex (``texture_file``), bound to the mesh /Root/Geom (a triangle, or the unit quad with st
    ``quad_uvs``). Returns (stage, texture shader, mesh)."""
    from pxr import Sdf, Usd, UsdGeom, UsdShade

    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    mat = UsdShade.Material.Define(stage, "/Root/M")
    surf = UsdShade.Shader.Define(stage, "/Root/M/surface")
    surf.CreateIdAttr("UsdPreviewSurface")
    mat.CreateSurfaceOutput().ConnectToSource(surf.ConnectableAPI(), "surface")
    tex = UsdShade.Shader.Define(stage, "/Root/M/tex")
    tex.CreateIdAttr("UsdUVTexture")
    file_attr = tex.CreateInput("file", Sdf.ValueTypeNames.Asset)
    file_attr.Set(texture_file)
    if colour_space:
        file_attr.GetAttr().SetColorSpace(colour_space)
    tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set(source)
    if fallback is not None:
        tex.CreateInput("fallback", Sdf.ValueTypeNames.Float4).Set(fallback)
    surf.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(tex.ConnectableAPI(), "rgb")
    mesh = UsdGeom.Mesh.Define(stage, "/Root/Geom")
    if quad_uvs is None:
        mesh.CreatePointsAttr([(0, 0, 0), (1, 0, 0), (0, 1, 0)])
        mesh.CreateFaceVertexCountsAttr([3])
        mesh.CreateFaceVertexIndicesAttr([0, 1, 2])
    else:
        mesh.CreatePointsAttr([(-1, -1, 0), (1, -1, 0), (1, 1, 0), (-1, 1, 0)])
        mesh.CreateFaceVertexCountsAttr([4])
        mesh.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
        st = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex)
        st.Set(quad_uvs)
    mesh.CreateSubdivisionSchemeAttr("none")
    UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(mat)
    stage.SetDefaultPrim(stage.GetPrimAtPath("/Root"))
    return stage, tex, mesh


def write_image(path, pixels, fmt, channelnames=None, attrs=()):
    """Write ``pixels`` (H, W, C) with OpenImageIO in pixel format ``fmt`` (and extra spec attributes)."""
    import OpenImageIO as oiio

    pixels = np.ascontiguousarray(pixels)
    spec = oiio.ImageSpec(pixels.shape[1], pixels.shape[0], pixels.shape[2], fmt)
    if channelnames:
        spec.channelnames = channelnames
    for k, v in attrs:
        spec.attribute(k, v)
    out = oiio.ImageOutput.create(str(path))
    assert out.open(str(path), spec), oiio.geterror()
    out.write_image(pixels)
    out.close()
