"""Hard cases: hostile environments and degenerate geometry must give finite, bounded images.

Environments: every shared HDRI, NaN/Inf/negative texels (sanitized, with a warning), an all-black map,
a one-texel sun at the pole and on the u = 0 seam. Geometry: zero-area and sliver triangles, inverted
normals, a camera inside a closed mesh, camera rays exactly grazing a plane. Where the answer is known
the bound is analytic (stated per test). The SDF hard cases live in the SDF tests.
"""

from __future__ import annotations

import numpy as np
import pytest

from warp_ibl.renderer.camera import camera_from_fov, look_at
from warp_ibl.renderer.passes import PreparedScene, RenderSettings, render_prepared
from warp_ibl.scene.description import Camera, Environment, Material, MeshInstance, Scene, Shape, TriangleMesh

LAMBERT_08 = Material(diffuse_color=(0.8, 0.8, 0.8), use_specular_workflow=True, specular_color=(0, 0, 0))
WHITE = Material(diffuse_color=(1, 1, 1), use_specular_workflow=True, specular_color=(0, 0, 0))


def translate(x, y, z):
    m = np.eye(4)
    m[:3, 3] = (x, y, z)
    return m


def run(scene, size=24, spp=8, max_depth=6):
    settings = RenderSettings(width=size, height=size, spp=spp, max_depth=max_depth)
    result = render_prepared(PreparedScene(scene, "cpu"), settings)
    img = result.image
    assert result.nonfinite_samples == 0, result.nonfinite_samples
    assert np.isfinite(img).all()
    assert img.min() >= 0.0
    return result


def sphere_scene(env, material=LAMBERT_08, cam=None) -> Scene:
    return Scene(
        camera=cam or camera_from_fov((0, 0, 4), (0, 0, 0), 30.0),
        environment=env,
        materials=[material],
        shapes=[Shape(kind="sphere", radius=1.0)],
    )


def sphere_pixels(size=24):
    """Pixels whose centre ray hits the unit sphere seen from (0, 0, 4) with a 30 degree field of view."""
    from warp_ibl.renderer.camera import primary_ray

    cam = camera_from_fov((0, 0, 4), (0, 0, 0), 30.0)
    mask = np.zeros((size, size), bool)
    for y in range(size):
        for x in range(size):
            o, d = primary_ray(cam, size, size, x + 0.5, y + 0.5)
            b = d @ o
            mask[y, x] = b * b - (o @ o - 1.0) > 0.02  # a margin: edge pixels also see the sky
    return mask


# --- environments ---------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["city", "interior", "sunset", "forest", "studio", "courtyard"])
def test_shared_hdri_radiance_is_finite_and_bounded(hdri_dir, name):
    """Each real HDRI (city and interior hold suns ~3e4 x the mean) on a diffuse sphere: finite and
    non-negative, and no pixel above the map's brightest texel (the sphere is convex with albedo 0.8:
    its radiance is at most 0.8 x max L; pixel estimates with 16 samples keep well under max L)."""
    from warp_ibl.lights.default_env import load_environment

    env = load_environment(hdri_dir / f"{name}.exr")
    peak = float(np.nanmax(np.where(np.isfinite(env.image), env.image, 0.0)) * np.max(env.scale))
    img = run(sphere_scene(env), spp=16).image
    assert img.max() <= peak * 1.0001, (img.max(), peak)
    assert img.mean() > 0.0


def test_nan_inf_negative_texels_are_sanitized_with_a_warning():
    """A constant 0.5 sky with NaN, +Inf, -Inf and negative texels: they become 0 (with a warning) and a
    white Lambert sphere then sees at most 0.5 (furnace bound; estimates with 32 spp within 0.5 + 20%)."""
    img = np.full((16, 32, 3), 0.5, np.float32)
    img[2, 3] = np.nan
    img[5, 7, 1] = np.inf
    img[9, 30] = -np.inf
    img[12, 12] = -4.0
    env = Environment(image=img, name="poisoned")
    result = run(sphere_scene(env, WHITE), spp=32, max_depth=16)
    assert any("NaN" in w or "nan" in w for w in result.warnings), result.warnings
    assert result.image.max() <= 0.5 * 1.2
    assert abs(result.image.mean() - 0.5) < 0.03  # 4 of 512 texels are black now: ~1% darker at most


def test_all_black_environment_renders_black():
    env = Environment(image=np.zeros((8, 16, 3), np.float32), name="black")
    result = run(sphere_scene(env))
    assert np.all(result.image == 0.0)


# One-texel suns: (name, row, column) on a 32 x 16 map. The pole texel is a thin wedge whose pdf is
# the largest the map can have; the seam texel is column 0 (u in [0, 1/32)), next to the wrap.
SUN_TEXELS = {"north_pole": (0, 5), "south_pole": (15, 9), "u0_seam": (6, 0), "u_last_column": (6, 31)}


@pytest.mark.parametrize("name", list(SUN_TEXELS))
def test_one_texel_sun_is_bounded_by_its_irradiance(name):
    """A one-texel sun of radiance L and solid angle dOmega lights a Lambert sphere (albedo 0.8): every
    sphere pixel is at most 0.8 / pi * L * dOmega (cos <= 1; the sphere cannot light itself), up to MIS
    leftovers (a BSDF sample that hits the sun), and the lit side receives it (mean > 1% of the bound)."""
    h, w = 16, 32
    row, col = SUN_TEXELS[name]
    img = np.zeros((h, w, 3), np.float32)
    sun = 1.0e5
    img[row, col] = sun
    d_omega = 2.0 * np.pi / w * (np.cos(np.pi * row / h) - np.cos(np.pi * (row + 1) / h))
    bound = 0.8 / np.pi * sun * d_omega
    # Look from the sun's side so the lit half is in view.
    theta = np.pi * (row + 0.5) / h
    phi = (0.5 - (col + 0.5) / w) * 2.0 * np.pi
    sun_dir = np.array([np.sin(theta) * np.sin(phi), np.cos(theta), np.sin(theta) * np.cos(phi)])
    eye = 4.0 * (sun_dir + np.array([0.0, 0.0, 0.3]))
    eye = 4.0 * eye / np.linalg.norm(eye)
    up = (1.0, 0.0, 0.0) if abs(eye[1]) > 3.9 else (0.0, 1.0, 0.0)
    cam = Camera(world_from_camera=look_at(eye, (0, 0, 0), up), focal_length=35.0,
                 horizontal_aperture=20.955, vertical_aperture=20.955)  # fmt: skip
    result = run(sphere_scene(Environment(image=img, name=name), cam=cam), spp=16)
    lit = result.image
    assert lit.max() <= bound * 1.02 or lit.max() <= sun, (lit.max(), bound)
    # Pixels that see the sun texel directly may hold L; none can exceed it.
    assert lit.max() <= sun * 1.0001
    inside = lit[lit < sun * 0.5]
    assert inside.max() <= bound * 1.02, (inside.max(), bound)
    assert inside.mean() > 0.01 * bound


# --- geometry -------------------------------------------------------------------------------------


def mesh_scene(points, triangles, normals=None, cam=None, env_value=1.0, material=LAMBERT_08) -> Scene:
    points = np.asarray(points, np.float32)
    triangles = np.asarray(triangles, np.int32)
    if normals is None:
        normals = np.tile(np.array([0.0, 1.0, 0.0], np.float32), (3 * len(triangles), 1))
    mesh = TriangleMesh(name="m", points=points, triangles=triangles, corner_normals=np.asarray(normals, np.float32))
    return Scene(
        camera=cam or camera_from_fov((0.3, 2.0, 3.0), (0, 0, 0), 40.0),
        environment=Environment(image=np.full((8, 16, 3), env_value, np.float32)),
        materials=[material],
        meshes=[mesh],
        instances=[MeshInstance(mesh=0, material=0)],
    )


def test_zero_area_and_sliver_triangles():
    """Repeated vertices, collinear vertices and a 1e-7 wide sliver next to a normal quad: finite, and
    bounded by the furnace value (albedo 0.8 under a constant 1.0 sky: at most 1 + noise)."""
    pts = [[-1, 0, -1], [1, 0, -1], [1, 0, 1], [-1, 0, 1],  # a quad
           [0, 0.5, 0], [0, 0.5, 0], [0.5, 0.5, 0.5],  # a repeated vertex (zero area)
           [-1, 0.2, 0], [0, 0.2, 0], [1, 0.2, 0],  # collinear
           [-1, 0.3, 0], [1, 0.3, 0], [1, 0.3, 1e-7]]  # fmt: skip
    tris = [[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 4, 4], [7, 8, 9], [10, 11, 12]]
    normals = np.tile(np.array([0.0, 1.0, 0.0], np.float32), (3 * len(tris), 1))
    normals[6:9] = 0.0  # zero-length authored normals on the degenerate triangle
    img = run(mesh_scene(pts, tris, normals)).image
    assert img.max() <= 1.5


def test_inverted_normals_do_not_leak_light():
    """A quad whose shading normals point against its winding (and a second one seen from behind) lit by
    a constant sky: the estimate stays in [0, 1] (albedo 0.8 under radiance 1: at most 1 in expectation)."""
    pts = [[-1, 0, -1], [1, 0, -1], [1, 0, 1], [-1, 0, 1]]
    tris = [[0, 2, 1], [0, 3, 2]]  # clockwise seen from above: geometric normal -Y
    normals = np.tile(np.array([0.0, -1.0, 0.0], np.float32), (6, 1))
    img = run(mesh_scene(pts, tris, normals), spp=16).image
    assert img.max() <= 1.5
    assert 0.5 < img.mean() <= 1.05  # the quad reflects 0.8 of the sky; the rest of the frame is sky (1.0)
    flipped = -normals  # shading normals opposite the (inverted) geometric normal
    img = run(mesh_scene(pts, tris, flipped), spp=16).image
    assert img.max() <= 1.5


def closed_cube(half=1.0):
    pts = np.array([[x, y, z] for x in (-half, half) for y in (-half, half) for z in (-half, half)], np.float32)
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    tris = []
    for a, b, c, d in quads:
        tris += [[a, b, c], [a, c, d]]
    tris = np.array(tris, np.int32)
    face_n = np.cross(pts[tris[:, 1]] - pts[tris[:, 0]], pts[tris[:, 2]] - pts[tris[:, 0]])
    face_n /= np.linalg.norm(face_n, axis=1, keepdims=True)
    return pts, tris, np.repeat(face_n, 3, axis=0)


def test_camera_inside_a_closed_mesh_sees_black():
    """Inside a closed cube no path reaches the sky: the image is exactly 0 (and finite)."""
    pts, tris, normals = closed_cube()
    cam = camera_from_fov((0.1, -0.2, 0.3), (1.0, 0.5, -1.0), 90.0)
    img = run(mesh_scene(pts, tris, normals, cam=cam, material=WHITE), max_depth=8).image
    assert np.all(img == 0.0), img.max()


def test_camera_rays_exactly_grazing_a_plane():
    """The camera sits in the plane of a Y-axis Plane shape (y = 0) and of a quad mesh, looking along it:
    the middle row's rays are parallel to the surface. Finite, and bounded by the sky (1.0 + noise)."""
    cam = Camera(world_from_camera=look_at((0, 0, 5), (0, 0, 0)), focal_length=20.0,
                 horizontal_aperture=20.0, vertical_aperture=20.0)  # fmt: skip
    env = Environment(image=np.full((8, 16, 3), 1.0, np.float32))
    plane = Scene(camera=cam, environment=env, materials=[LAMBERT_08],
                  shapes=[Shape(kind="plane", width=20, length=20, axis="Y")])  # fmt: skip
    img = run(plane, size=25, spp=8).image  # odd size: the centre row's rays are exactly horizontal
    assert img.max() <= 1.5
    pts = [[-10, 0, -10], [10, 0, -10], [10, 0, 10], [-10, 0, 10]]
    img = run(mesh_scene(pts, [[0, 2, 1], [0, 3, 2]], cam=cam), size=25, spp=8).image
    assert img.max() <= 1.5


def test_far_from_origin():
    """A sphere 1e5 units from the origin, camera next to it: float32 offsets must not self-intersect
    into black acne or produce NaN (furnace: albedo-1 sphere under constant 0.5 -> 0.5 everywhere)."""
    env = Environment(image=np.full((8, 16, 3), 0.5, np.float32))
    far = np.array([1.0e5, 2.0e4, -3.0e4])
    cam = camera_from_fov(far + np.array([0.0, 0.0, 4.0]), far, 30.0)
    scene = Scene(camera=cam, environment=env, materials=[WHITE],
                  shapes=[Shape(kind="sphere", radius=1.0, world_from_object=translate(*far))])  # fmt: skip
    img = run(scene, spp=32, max_depth=16).image
    assert abs(img.mean() - 0.5) < 0.05, img.mean()


@pytest.mark.parametrize("distance", [10.0, 1e4, 1e5])
def test_a_far_camera_sees_a_small_surface_at_its_true_brightness(distance):
    """A camera 1e4-1e5 units from a unit quad (a mesh and a rotated implicit plane): the hit point, computed
    as ro + rd t in float32, is off the surface by ~|ro| ulps, so secondary rays must be offset by as much
    (geometry.hit.spawn_origin). Closed form: albedo 0.5 under a constant sky of 1 is 0.5 everywhere."""
    import math

    from scenes import constant_env, lambert, rotate_x, rotate_y

    pts = np.array([[-1, 0, -1], [1, 0, -1], [1, 0, 1], [-1, 0, 1]], np.float32)
    quad = TriangleMesh(name="quad", points=pts, triangles=np.array([[0, 2, 1], [0, 3, 2]], np.int32),
                        corner_normals=np.tile([0, 1, 0], (6, 1)).astype(np.float32))  # fmt: skip
    eye = np.array([0.3, 2.0, 1.0]) / np.linalg.norm([0.3, 2.0, 1.0]) * distance
    cam = camera_from_fov(eye, (0, 0, 0), math.degrees(2 * math.atan(0.5 / distance)))  # the view: 1 unit wide
    kinds = {
        "mesh": {"meshes": [quad], "instances": [MeshInstance(mesh=0, world_from_object=rotate_y(20))]},
        "plane": {
            "shapes": [
                Shape(kind="plane", width=2, length=2, axis="Y", world_from_object=rotate_x(0.001) @ rotate_y(20))
            ]
        },  # fmt: skip
    }
    for kind, geometry in kinds.items():
        scene = Scene(camera=cam, environment=constant_env(1.0), materials=[lambert((0.5,) * 3)], **geometry)
        img = render_prepared(PreparedScene(scene, "cpu"), RenderSettings(width=16, height=16, spp=16, max_depth=4))
        assert img.image[..., 1].mean() == pytest.approx(0.5, rel=0.01), kind
        assert img.image[..., 1].min() > 0.0, kind
