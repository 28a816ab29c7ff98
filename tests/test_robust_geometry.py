"""Geometry at the edges of float32 and of sense: huge triangles, items past float32's range, bad sizes, long chains.

- A two-triangle quad scaled to 1e4 or 1e7 under a unit-scale camera (a floor) must render like the implicit
  plane and like the closed form: a Lambertian plane of albedo a under uniform sky radiance L, seen from
  above, reflects a L (it sees the whole upper hemisphere and nothing else).
- Geometry float32 cannot trace (bounds past ``interface.MAX_EXTENT``, non-finite transforms) is left out with
  one warning naming it; the rest of the scene still draws.
- NaN or negative sizes edited into a Scene raise SceneError naming the item and the parameter.
- A sphere chain over ``MAX_CHAIN_SPHERES`` is refused up front, in well under a second.
"""

from __future__ import annotations

import time

import numpy as np
import pytest
from scenes import constant_env, lambert, render_scene, translate

from warp_ibl.geometry.interface import MAX_EXTENT
from warp_ibl.geometry.scene_geometry import upload_geometry
from warp_ibl.geometry.sdf.codegen import MAX_CHAIN_SPHERES
from warp_ibl.renderer.camera import camera_from_fov
from warp_ibl.scene.description import MeshInstance, Scene, SdfNode, SdfSolid, Shape, TriangleMesh
from warp_ibl.scene.errors import SceneError

ALBEDO = 0.5
SKY = 1.0


def scaled(s: float) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] *= s
    return m


def quad_mesh(name="quad") -> TriangleMesh:
    """The unit square [-1, 1]^2 in y = 0, wound (and normals) towards +y."""
    pts = np.array([[-1, 0, -1], [1, 0, -1], [1, 0, 1], [-1, 0, 1]], np.float32)
    normals = np.tile(np.array([0.0, 1.0, 0.0], np.float32), (6, 1))
    return TriangleMesh(name, pts, np.array([[0, 2, 1], [0, 3, 2]], np.int32), normals)


def floor_scene(scale: float, kind: str) -> Scene:
    """A floor of half size ``scale`` (quad mesh or implicit plane) under a camera 2 units above it."""
    base = Scene(
        camera=camera_from_fov((0.3, 2.0, 1.0), (0, 0, 0), 40.0),
        environment=constant_env(SKY),
        materials=[lambert((ALBEDO,) * 3)],
    )
    if kind == "plane":
        base.shapes = [Shape(kind="plane", width=2, length=2, axis="Y", world_from_object=scaled(scale), name="plane")]
    else:
        base.meshes = [quad_mesh()]
        base.instances = [MeshInstance(mesh=0, material=0, world_from_object=scaled(scale), name="/World/Floor")]
    return base


@pytest.mark.parametrize("scale", [1.0e4, 1.0e7])
def test_large_quad_renders_like_the_plane_and_the_closed_form(scale):
    """Before the float64 path the quad came out 27% (1e4) and 36% (1e7) darker with 180 and 296 black pixels
    of 1024 (32x32, one sample, one bounce): rays leaving the quad hit it again. Every pixel sees the floor."""
    means = {}
    for kind in ("mesh", "plane"):
        img = render_scene(floor_scene(scale, kind), spp=2, size=24, max_depth=2).image
        assert np.all(img.max(axis=-1) > 0.0), f"{kind}: {(img.max(axis=-1) <= 0).sum()} black pixels"
        means[kind] = float(img.mean())
    assert abs(means["mesh"] - ALBEDO * SKY) < 0.02 * ALBEDO * SKY, means
    assert abs(means["mesh"] - means["plane"]) < 0.005, means


def test_geometry_past_float32_is_left_out_with_one_warning_each():
    """A sphere of radius 1e20, a mesh placed at 1e30, a mesh with a non-finite transform and an SDF sphere of
    radius 1e20 beside ordinary items: each is left out with one warning naming it; the ordinary ones draw."""
    far = translate(1.0e30, 0.0, 0.0)
    bad = np.eye(4)
    bad[0, 0] = np.nan
    scene = Scene(
        materials=[lambert((0.5, 0.5, 0.5))],
        shapes=[Shape(kind="sphere", radius=1.0e20, name="/World/Huge"), Shape(kind="sphere", name="/World/Unit")],
        meshes=[quad_mesh("/World/QuadMesh")],
        instances=[
            MeshInstance(0, far, name="/World/FarQuad"),
            MeshInstance(0, bad, name="/World/NanQuad"),
            MeshInstance(0, translate(0.0, -1.0, 0.0), name="/World/Floor"),
        ],
        sdf_solids=[
            SdfSolid(SdfNode("sphere", name="/World/Sdf/Ball", params={"radius": 1.0e20}), name="/World/Sdf"),
            SdfSolid(SdfNode("sphere", params={"radius": 0.5}), world_from_object=translate(3, 0, 0), name="/World/S"),
        ],
    )
    geo = upload_geometry(scene, "cpu")
    warnings = geo.warnings
    assert len(warnings) == 4, warnings
    for name in ("/World/Huge", "/World/FarQuad", "/World/NanQuad", "/World/Sdf"):
        assert sum(name in w for w in warnings) == 1, (name, warnings)
    assert all("left out" in w for w in warnings)
    assert {u.kind for u in geo.uploads} == {"shapes", "meshes", "sdf"}  # the ordinary items still draw
    lo, hi = geo.bounds
    assert np.all(np.abs(lo) < 10) and np.all(np.abs(hi) < 10), geo.bounds


def test_a_scene_of_nothing_but_untraceable_geometry_still_warns():
    """Every kind left out entirely must still report (its upload carries only the warnings)."""
    scene = Scene(
        shapes=[Shape(kind="cube", size=1.0, world_from_object=translate(2 * MAX_EXTENT, 0, 0), name="/World/Far")],
        meshes=[quad_mesh()],
        instances=[MeshInstance(0, scaled(1.0e13), name="/World/Big")],
    )
    geo = upload_geometry(scene, "cpu")
    assert geo.uploads == ()
    assert len(geo.warnings) == 2 and "/World/Far" in geo.warnings[0] and "/World/Big" in geo.warnings[1]


def test_many_placements_left_out_share_one_warning_and_nan_points_are_counted():
    """A point-instancer-like crowd of far copies gives one line, not one per copy; triangles with a NaN corner
    are dropped from the mesh with a line counting them, and the rest of the mesh draws."""
    holey = quad_mesh("/World/Holey")
    holey.points = holey.points.copy()
    holey.points[3, 1] = np.nan  # only the second triangle uses point 3
    scene = Scene(
        meshes=[quad_mesh("/World/Rock"), holey],
        instances=[MeshInstance(0, translate(0, 0, k * 1.0e13), name=f"/World/Rocks/{k}") for k in (1, 2, 3)]
        + [MeshInstance(1, name="/World/Holey")],
    )
    geo = upload_geometry(scene, "cpu")
    assert len(geo.warnings) == 2, geo.warnings
    assert "1 triangles with non-finite points" in geo.warnings[0] and "/World/Holey" in geo.warnings[0]
    assert "3 placements" in geo.warnings[1] and "/World/Rocks/1" in geo.warnings[1]
    assert geo.upload_of("meshes").keep_alive[0].num_world_triangles == 1


def test_scene_up_to_the_limit_renders_as_at_unit_scale():
    """The limit is not too strict: the floor and a sphere on it, all scaled and moved by 1e11, render as at 1."""
    images = []
    for s in (1.0, 1.0e11):
        off = np.array([1.0, 0.5, -0.7]) * s
        place = scaled(s)
        place[:3, 3] = off
        ball = place @ translate(0.0, 0.3, 0.0)
        scene = Scene(
            camera=camera_from_fov(tuple(off + np.array([0.3, 2.0, 1.0]) * s), tuple(off), 40.0),
            environment=constant_env(SKY),
            materials=[lambert((ALBEDO,) * 3)],
            shapes=[Shape(kind="sphere", radius=0.3, world_from_object=ball)],
            meshes=[quad_mesh()],
            instances=[MeshInstance(0, place)],
        )
        result = render_scene(scene, spp=2, size=16, max_depth=3)
        assert result.warnings == []
        images.append(result.image)
    assert abs(images[0].mean() - images[1].mean()) < 0.01 * images[0].mean()


BAD_SIZES = [
    (Shape(kind="sphere", radius=float("nan"), name="/World/Ball"), "/World/Ball", "radius"),
    (Shape(kind="sphere", radius=-1.0, name="/World/Ball"), "/World/Ball", "radius"),
    (Shape(kind="cylinder", height=-2.0, name="/World/Can"), "/World/Can", "height"),
    (Shape(kind="plane", width=float("inf"), name="/World/Ground"), "/World/Ground", "width"),
    (SdfSolid(SdfNode("sphere", name="/World/Blob/Ball", params={"radius": -0.5})), "/World/Blob/Ball", "radius"),
    (SdfSolid(SdfNode("box", name="/World/Box", params={"size": [1.0, np.nan, 1.0]})), "/World/Box", "size"),
]


@pytest.mark.parametrize("item, name, attribute", BAD_SIZES)
def test_nan_or_negative_size_raises_naming_the_item_and_parameter(item, name, attribute):
    """The USD loader refuses such attributes; a Scene edited to hold them is refused the same way at upload."""
    scene = Scene(shapes=[item]) if isinstance(item, Shape) else Scene(sdf_solids=[item])
    with pytest.raises(SceneError) as err:
        upload_geometry(scene, "cpu")
    assert err.value.prim == name and err.value.attribute == attribute
    assert name in str(err.value) and attribute in str(err.value)


def _chain(count: int) -> SdfSolid:
    s = np.linspace(0.0, 1.0, 28)
    points = np.stack([np.cos(3 * np.pi * s), 0.6 * s, np.sin(3 * np.pi * s)], axis=1)
    params = {
        "points": points,
        "basis": "bspline",
        "degree": 2,
        "wrap": "nonperiodic",
        "curve_vertex_counts": np.array([len(points)]),
        "radii": np.full(len(points), 0.1),
        "mode": "spheres",
        "sphere_count": count,
        "smoothness": 0.25,
    }
    return SdfSolid(SdfNode("curve", name="/World/Chain", params=params), name="/World/Chain")


def test_a_million_sphere_chain_is_refused_up_front():
    """Each chain field evaluation visits every sphere: 1e6 spheres did not finish a frame in 120 s. Refused
    before any sphere is placed, with one line naming the prim, the count and the limit."""
    t0 = time.perf_counter()
    with pytest.raises(SceneError) as err:
        upload_geometry(Scene(sdf_solids=[_chain(1_000_000)]), "cpu")
    assert time.perf_counter() - t0 < 1.0
    msg = str(err.value)
    assert "/World/Chain" in msg and "1000000" in msg and str(MAX_CHAIN_SPHERES) in msg and "\n" not in msg
    assert err.value.attribute == "sphereCount"
    geo = upload_geometry(Scene(sdf_solids=[_chain(MAX_CHAIN_SPHERES)]), "cpu")  # the limit itself uploads
    assert geo.upload_of("sdf") is not None and geo.warnings == []
