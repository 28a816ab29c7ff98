"""The plain scene description that stands between USD and the kernels.

Dataclasses and NumPy arrays only: the USD loader fills these in and never sees Warp; the renderer
reads them and never sees USD.

Conventions used throughout warp_ibl:
- Matrices are 4x4 float64 for column vectors: ``p_world = M @ [x, y, z, 1]``. (USD's own matrices
  are row-vector; the loader transposes them.)
- World space is right-handed with +Y up, as in USD stages authored Y-up. A Z-up stage is rotated to
  Y-up by the loader.
- Colours are linear Rec.709 RGB.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


def identity4() -> np.ndarray:
    return np.eye(4, dtype=np.float64)


@dataclass
class Camera:
    """A pinhole camera. It looks down its local -Z with +Y up (USD convention).

    Apertures, offsets and focal length share one unit (USD uses tenths of a scene unit; only the
    ratios matter for a pinhole). The aperture is conformed to the image aspect at render time.
    """

    world_from_camera: np.ndarray = field(default_factory=identity4)
    focal_length: float = 50.0
    horizontal_aperture: float = 20.955
    vertical_aperture: float = 15.2908
    horizontal_aperture_offset: float = 0.0
    vertical_aperture_offset: float = 0.0
    # (near, far): only what lies between the planes z = -near and z = -far of camera space is seen (USD's
    # clippingRange, in camera-space units). The default clips nothing; USD's own fallback is (1, 1e6).
    clipping_range: tuple[float, float] = (0.0, float("inf"))
    name: str = "default"


WRAP_MODES = ("repeat", "mirror", "clamp", "black")


@dataclass
class Texture:
    """An image sampled by UV: (H, W, C) float32, row 0 is the top (v = 1), linear values.

    One per UsdUVTexture (or MaterialX image node), so the node's parameters live here: the lookup returns
    ``scale * texel + bias`` per RGBA channel (after the channel expansion of warp_ibl.materials.textures);
    ``wrap_s`` / ``wrap_t`` are one of WRAP_MODES (UsdUVTexture wrapS / wrapT; outside [0, 1] "black" gives
    (0, 0, 0, 0) before scale and bias); ``uv_transform`` is a row-major 2x3 affine map applied to the
    texture coordinates first (uv' = M @ (u, v, 1): UsdTransform2d); ``uv_set`` is the primvar the
    coordinates come from.
    """

    image: np.ndarray
    name: str = ""
    scale: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    bias: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    wrap_s: str = "repeat"
    wrap_t: str = "repeat"
    uv_transform: tuple[float, float, float, float, float, float] = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0)
    uv_set: str = "st"


@dataclass
class Material:
    """UsdPreviewSurface parameters, as authored (the mapping to BSDFs lives in warp_ibl.materials).

    A ``*_texture`` is an index into ``Scene.textures`` (-1 for none); ``*_channel`` picks the
    texture channel for scalar inputs (0 = r, 1 = g, 2 = b, 3 = a).

    ``opacity`` is coverage: a fraction of paths passes through unchanged (stochastic transparency), or
    with ``opacity_threshold`` > 0 an alpha-tested cut-out (opacity < threshold: no surface). Glass is
    ``transmission`` (the weight of the dielectric lobe). ``normal_texture`` is a tangent-space normal map
    whose lookup (after the texture's scale and bias) is in [-1, 1]. ``coat`` / ``coat_roughness`` are
    UsdPreviewSurface clearcoat / clearcoatRoughness (MaterialX coat), both of which may be textured.
    """

    name: str = "default"
    diffuse_color: tuple[float, float, float] = (0.18, 0.18, 0.18)
    diffuse_texture: int = -1
    metallic: float = 0.0
    metallic_texture: int = -1
    metallic_channel: int = 0
    roughness: float = 0.5
    roughness_texture: int = -1
    roughness_channel: int = 0
    use_specular_workflow: bool = False
    specular_color: tuple[float, float, float] = (0.0, 0.0, 0.0)
    ior: float = 1.5
    opacity: float = 1.0
    emissive_color: tuple[float, float, float] = (0.0, 0.0, 0.0)
    transmission: float = 0.0
    thin_walled: bool = False
    opacity_texture: int = -1
    opacity_channel: int = 0
    opacity_threshold: float = 0.0
    normal_texture: int = -1
    emissive_texture: int = -1
    coat: float = 0.0
    coat_roughness: float = 0.01
    coat_texture: int = -1
    coat_channel: int = 0
    coat_roughness_texture: int = -1
    coat_roughness_channel: int = 0


@dataclass(init=False)
class TriangleMesh:
    """Triangles in the mesh's own (object) space.

    Shading normals always exist (computed smooth normals when none are authored); uvs are None without
    ``primvars:st``. Each is stored either per point (``vertex_normals``, ``vertex_uvs``: N rows, what vertex and
    varying primvars are; the corner ``3*f + k`` takes point ``triangles[f, k]``'s) or per triangle corner
    (``3 * len(triangles)`` rows, corner ``3*f + k``, so face-varying primvars need no re-indexing). Give one of
    ``corner_normals`` / ``vertex_normals`` (and at most one of ``corner_uvs`` / ``vertex_uvs``);
    ``corner_normals`` and ``corner_uvs`` read per corner whichever way they are stored (expanded on demand).
    ``time_sampled``: the mesh's own attributes may differ between frames (the loader reads it anew each frame).
    """

    name: str
    points: np.ndarray  # (N, 3) float32
    triangles: np.ndarray  # (T, 3) int32
    normals: np.ndarray  # unit length, float32: (N, 3) with ``normals_per_vertex``, else (3T, 3)
    uvs: np.ndarray | None  # float32: (N, 2) with ``uvs_per_vertex``, else (3T, 2)
    triangle_materials: np.ndarray | None  # (T,) int32 indices into Scene.materials
    normals_per_vertex: bool
    uvs_per_vertex: bool
    time_sampled: bool

    def __init__(
        self,
        name: str,
        points: np.ndarray,
        triangles: np.ndarray,
        corner_normals: np.ndarray | None = None,
        corner_uvs: np.ndarray | None = None,
        triangle_materials: np.ndarray | None = None,
        *,
        vertex_normals: np.ndarray | None = None,
        vertex_uvs: np.ndarray | None = None,
        time_sampled: bool = False,
    ):
        if (corner_normals is None) == (vertex_normals is None):
            raise ValueError(f"mesh {name!r}: give exactly one of corner_normals and vertex_normals")
        if corner_uvs is not None and vertex_uvs is not None:
            raise ValueError(f"mesh {name!r}: give at most one of corner_uvs and vertex_uvs")
        self.name, self.points, self.triangles = name, points, triangles
        self.normals_per_vertex = vertex_normals is not None
        self.normals = vertex_normals if self.normals_per_vertex else corner_normals
        self.uvs_per_vertex = vertex_uvs is not None
        self.uvs = vertex_uvs if self.uvs_per_vertex else corner_uvs
        self.triangle_materials = triangle_materials
        self.time_sampled = time_sampled

    def _corners(self, values: np.ndarray | None, per_vertex: bool) -> np.ndarray | None:
        if values is None or not per_vertex:
            return values
        return np.asarray(values)[np.asarray(self.triangles).reshape(-1)]

    @property
    def corner_normals(self) -> np.ndarray:
        """(3T, 3) per corner (a new array when they are stored per vertex)."""
        return self._corners(self.normals, self.normals_per_vertex)

    @corner_normals.setter
    def corner_normals(self, value: np.ndarray) -> None:
        self.normals, self.normals_per_vertex = value, False

    @property
    def corner_uvs(self) -> np.ndarray | None:
        """(3T, 2) per corner (a new array when they are stored per vertex), None without uvs."""
        return self._corners(self.uvs, self.uvs_per_vertex)

    @corner_uvs.setter
    def corner_uvs(self, value: np.ndarray | None) -> None:
        self.uvs, self.uvs_per_vertex = value, False

    @property
    def vertex_normals(self) -> np.ndarray | None:
        """(N, 3) per point, None when the normals are stored per corner."""
        return self.normals if self.normals_per_vertex else None

    @property
    def vertex_uvs(self) -> np.ndarray | None:
        """(N, 2) per point, None when the uvs are stored per corner or absent."""
        return self.uvs if self.uvs_per_vertex else None


@dataclass
class MeshInstance:
    """One placement of ``Scene.meshes[mesh]``. Many instances share one mesh (and one BVH)."""

    mesh: int
    world_from_object: np.ndarray = field(default_factory=identity4)
    material: int = 0  # used for triangles whose triangle_materials entry is -1 (or when it is None)
    name: str = ""


# Implicit USD gprims, with their USD parameters in the shape's local frame.
SHAPE_KINDS = ("sphere", "cube", "cylinder", "cone", "capsule", "plane")


@dataclass
class Shape:
    """An implicit gprim (UsdGeom.Sphere, Cube, Cylinder, Cone, Capsule, Plane) in its local frame.

    Parameters (USD meaning): sphere ``radius``; cube ``size`` (edge length, centred);
    cylinder/cone/capsule ``radius``, ``height`` (capsule height excludes the caps), ``axis``;
    plane ``width`` (along the first in-plane axis), ``length``, ``axis`` (the plane's normal).
    ``axis`` is one of "X", "Y", "Z".
    """

    kind: str
    world_from_object: np.ndarray = field(default_factory=identity4)
    radius: float = 1.0
    height: float = 2.0
    size: float = 2.0
    width: float = 2.0
    length: float = 2.0
    axis: str = "Z"
    material: int = 0
    name: str = ""


@dataclass
class SdfNode:
    """A node of a signed-distance CSG tree (custom warp_ibl USD prims).

    ``kind`` is a primitive ("sphere", "box", "torus", "plane", "cone", "capsule", "cylinder",
    "curve") or an operation ("union", "subtraction", "intersection"). ``params`` holds the
    primitive's numbers by name (see warp_ibl.geometry.sdf); ``children`` are operands in authored
    order. ``parent_from_local`` maps points of this node's frame into its parent's frame.
    """

    kind: str
    name: str = ""
    params: dict = field(default_factory=dict)
    children: list[SdfNode] = field(default_factory=list)
    parent_from_local: np.ndarray = field(default_factory=identity4)
    smoothness: float = 0.0


@dataclass
class SdfSolid:
    """A CSG root: a tree placed in the world with one material."""

    root: SdfNode
    world_from_object: np.ndarray = field(default_factory=identity4)
    material: int = 0
    name: str = ""


@dataclass
class Environment:
    """A lat-long environment map in the dome's local frame (USD DomeLight convention).

    ``image`` is (H, W, 3) float32 radiance, row 0 at the top pole (+Y), column 0 at u = 0 (-Z),
    u = 0.25 at +X (see warp_ibl.lights.envmap). Radiance = image * ``scale``, where scale =
    intensity * 2^exposure * color.
    """

    image: np.ndarray
    scale: tuple[float, float, float] = (1.0, 1.0, 1.0)
    world_from_dome: np.ndarray = field(default_factory=identity4)
    name: str = "default"


LIGHT_KINDS = ("distant", "sphere", "rect", "disk", "cylinder")


@dataclass
class Light:
    """A UsdLux light in its local frame (``usdLux/schema.usda`` in the usd-core wheel is the spec).

    ``radiance`` is the emitted radiance L = intensity * 2^exposure * color (* the blackbody colour when
    enabled), before ``normalize``, which divides it by the light's world-space size (surface area; for a
    distant light pi sin^2(angle / 2)). Frames: distant, rect and disk lights emit along local -Z (rect and
    disk from that side only); a sphere emits outward; a cylinder lies along local X and emits from its side.
    ``angle`` is a distant light's angular diameter in degrees (0: a parallel, delta light); a sphere with
    ``treat_as_point`` (or radius 0) is a point light giving the irradiance of the sphere it stands for.
    ``texture`` indexes ``Scene.textures`` (a rect light's colour map), -1 for none.
    """

    kind: str
    world_from_light: np.ndarray = field(default_factory=identity4)
    radiance: tuple[float, float, float] = (1.0, 1.0, 1.0)
    normalize: bool = False
    radius: float = 0.5
    width: float = 1.0
    height: float = 1.0
    length: float = 1.0
    angle: float = 0.53
    treat_as_point: bool = False
    texture: int = -1
    name: str = ""


@dataclass
class Scene:
    """Everything the renderer needs, and nothing USD-specific.

    Lighting: ``environment`` (a DomeLight) and ``lights`` (the other UsdLux lights). A scene with neither
    is lit by the built-in sky; a scene with lights but no environment has a black background.
    """

    camera: Camera | None = None
    environment: Environment | None = None
    materials: list[Material] = field(default_factory=lambda: [Material()])
    textures: list[Texture] = field(default_factory=list)
    meshes: list[TriangleMesh] = field(default_factory=list)
    instances: list[MeshInstance] = field(default_factory=list)
    shapes: list[Shape] = field(default_factory=list)
    sdf_solids: list[SdfSolid] = field(default_factory=list)
    lights: list[Light] = field(default_factory=list)
    source: str = ""
    warnings: list[str] = field(default_factory=list)

    def add_material(self, material: Material) -> int:
        self.materials.append(material)
        return len(self.materials) - 1
