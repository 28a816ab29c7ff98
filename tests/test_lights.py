"""UsdLux lights against closed forms and independent numerical integration, MIS consistency, hard cases.

The measured quantity is the radiance of a Lambertian floor (albedo a) at a point x0 seen through a narrow
camera: L_out = a E(x0) / pi, so each test checks the irradiance E(x0) a light gives. References:
- sphere fully above the horizon: E = pi L sin^2(alpha) cos(theta) (alpha the half-angle it subtends);
- coaxial disk facing the point: E = pi L r^2 / (h^2 + r^2);
- distant cone of half-angle t fully above the horizon: E = pi L sin^2(t) cos(i); normalize: E = I cos(i);
- point / parallel light: E = I cos / d^2, E = E0 cos(i);
- rect and cylinder: E = integral of L cos_x cos_l / d^2 over the emitting surface, by a NumPy midpoint rule.
"""

import math

import numpy as np
import pytest
from scenes import lambert, rotate_x, translate

import warp_ibl
from warp_ibl.renderer.camera import camera_from_fov
from warp_ibl.scene.description import Light, Scene, Shape

ALBEDO = 0.5
X0 = np.array([0.3, 0.0, -0.2])  # the floor point the camera looks at
EMIT_DOWN = rotate_x(-90.0)  # local -Z (the emission axis of rect, disk, distant) onto world -Y


def floor_radiance(lights, environment=None, spp=48, size=24, strategy="mis", seed=0) -> float:
    """Mean radiance of the floor around X0 (a 0.5 degree view: the floor is flat there to 1e-4)."""
    eye = X0 + np.array([2.0, 1.5, 2.5])
    cam = camera_from_fov(eye, X0, 0.5)
    floor = Shape(kind="plane", width=100.0, length=100.0, axis="Y")
    scene = Scene(camera=cam, materials=[lambert((ALBEDO,) * 3)], shapes=[floor], lights=list(lights),
                  environment=environment)  # fmt: skip
    img = warp_ibl.render(scene, spp=spp, width=size, height=size, max_depth=2, strategy=strategy, seed=seed)
    return float(img[..., 1].mean())


def expected(e: float) -> float:
    return ALBEDO * e / math.pi


def test_sphere_light_matches_its_closed_form_with_and_without_normalize():
    c, r, L = np.array([0.0, 2.0, 0.5]), 0.4, 3.0
    w = c - X0
    d = float(np.linalg.norm(w))
    e = math.pi * L * (r / d) ** 2 * (w[1] / d)
    light = Light(kind="sphere", world_from_light=translate(*c), radiance=(L,) * 3, radius=r)
    assert floor_radiance([light]) == pytest.approx(expected(e), rel=0.01)
    light.normalize = True
    assert floor_radiance([light]) == pytest.approx(expected(e / (4 * math.pi * r * r)), rel=0.01)


def test_point_light_gives_the_irradiance_of_its_sphere():
    c, r, L = np.array([0.0, 2.0, 0.5]), 0.4, 3.0
    w = c - X0
    d = float(np.linalg.norm(w))
    light = Light(kind="sphere", world_from_light=translate(*c), radiance=(L,) * 3, radius=r, treat_as_point=True)
    e = math.pi * r * r * L * (w[1] / d) / d**2
    assert floor_radiance([light], spp=8) == pytest.approx(expected(e), rel=1e-3)


def test_disk_light_matches_the_coaxial_closed_form():
    h, r, L = 1.5, 0.6, 2.0
    light = Light(kind="disk", world_from_light=translate(*(X0 + [0, h, 0])) @ EMIT_DOWN, radiance=(L,) * 3,
                  radius=r)  # fmt: skip
    assert floor_radiance([light]) == pytest.approx(expected(math.pi * L * r * r / (h * h + r * r)), rel=0.01)


def _surface_integral(points, normals, areas, L) -> float:
    w = points - X0
    d2 = np.einsum("ij,ij->i", w, w)
    d = np.sqrt(d2)
    cos_x = np.clip(w[:, 1] / d, 0.0, None)
    cos_l = np.clip(-np.einsum("ij,ij->i", normals, w) / d, 0.0, None)
    return float(np.sum(L * cos_x * cos_l / d2 * areas))


def test_rect_light_matches_numerical_integration():
    width, height, L = 1.2, 0.5, 4.0
    m = translate(0.5, 1.2, 0.0) @ rotate_x(70.0)  # tilted: it faces the point obliquely
    light = Light(kind="rect", world_from_light=m, radiance=(L,) * 3, width=width, height=height)
    n = 400
    a, b = np.meshgrid((np.arange(n) + 0.5) / n - 0.5, (np.arange(n) + 0.5) / n - 0.5)
    local = np.stack([a.ravel() * width, b.ravel() * height, np.zeros(n * n), np.ones(n * n)], axis=1)
    pts = (m @ local.T).T[:, :3]
    normal = np.linalg.inv(m[:3, :3]).T @ np.array([0.0, 0.0, -1.0])
    normal /= np.linalg.norm(normal)
    e = _surface_integral(pts, np.tile(normal, (n * n, 1)), np.full(n * n, width * height / n**2), L)
    assert floor_radiance([light]) == pytest.approx(expected(e), rel=0.01)


def test_cylinder_light_matches_numerical_integration():
    length, r, L = 1.6, 0.15, 5.0
    m = translate(0.0, 1.0, 0.3)
    light = Light(kind="cylinder", world_from_light=m, radiance=(L,) * 3, length=length, radius=r)
    nx, nphi = 400, 400
    x = ((np.arange(nx) + 0.5) / nx - 0.5) * length
    phi = (np.arange(nphi) + 0.5) / nphi * 2 * np.pi
    xx, pp = np.meshgrid(x, phi)
    normals = np.stack([np.zeros(xx.size), np.cos(pp.ravel()), np.sin(pp.ravel())], axis=1)
    pts = m[:3, 3] + np.stack([xx.ravel(), np.zeros(xx.size), np.zeros(xx.size)], axis=1) + r * normals
    e = _surface_integral(pts, normals, np.full(xx.size, length * 2 * np.pi * r / xx.size), L)
    assert floor_radiance([light]) == pytest.approx(expected(e), rel=0.01)


@pytest.mark.parametrize("normalize", [False, True], ids=["plain", "normalized"])
def test_distant_light_cone_matches_its_closed_form(normalize):
    angle, L = 8.0, 2.0
    tilt = rotate_x(-30.0) @ EMIT_DOWN  # 30 degrees off the vertical
    light = Light(kind="distant", world_from_light=tilt, radiance=(L,) * 3, angle=angle, normalize=normalize)
    toward = tilt[:3, :3] @ np.array([0.0, 0.0, 1.0])
    cos_i = toward[1] / np.linalg.norm(toward)
    t = math.radians(angle) / 2
    e = L * cos_i if normalize else math.pi * L * math.sin(t) ** 2 * cos_i
    assert floor_radiance([light]) == pytest.approx(expected(e), rel=0.01)


def test_parallel_distant_light_gives_its_irradiance():
    tilt = rotate_x(-40.0) @ EMIT_DOWN
    light = Light(kind="distant", world_from_light=tilt, radiance=(3.0,) * 3, angle=0.0)
    assert floor_radiance([light], spp=4) == pytest.approx(expected(3.0 * math.cos(math.radians(40.0))), rel=1e-3)


def test_several_lights_add_up_and_strategies_agree():
    """Light selection, MIS, NEE only and BSDF only estimate the same sum (no bias from mismatched pdfs)."""
    sphere = Light(kind="sphere", world_from_light=translate(0.0, 2.0, 0.5), radiance=(3.0,) * 3, radius=0.4)
    disk = Light(kind="disk", world_from_light=translate(*(X0 + [0.5, 1.0, 0])) @ EMIT_DOWN, radiance=(2.0,) * 3,
                 radius=0.5)  # fmt: skip
    cone = Light(kind="distant", world_from_light=rotate_x(-30.0) @ EMIT_DOWN, radiance=(400.0,) * 3, angle=6.0)
    parts = [floor_radiance([x]) for x in (sphere, disk, cone)]
    total = floor_radiance([sphere, disk, cone], spp=96)
    assert total == pytest.approx(sum(parts), rel=0.015)
    nee = floor_radiance([sphere, disk, cone], spp=96, strategy="nee")
    bsdf = floor_radiance([sphere, disk, cone], spp=512, strategy="bsdf")
    assert nee == pytest.approx(total, rel=0.015)
    assert bsdf == pytest.approx(total, rel=0.04)


def test_lights_and_the_environment_together():
    from scenes import constant_env

    """The environment plus a sphere light: the light adds its own irradiance and, being opaque, hides the
    patch of sky behind it (irradiance pi L_sky sin^2(alpha) cos(theta), as for its own emission)."""
    c, r, sky = np.array([0.0, 2.0, 0.5]), 0.4, 0.2
    sphere = Light(kind="sphere", world_from_light=translate(*c), radiance=(3.0,) * 3, radius=r)
    env_only = floor_radiance([], environment=constant_env(sky))
    assert env_only == pytest.approx(expected(math.pi * sky), rel=0.01)  # the furnace-like closed form
    w = c - X0
    d = float(np.linalg.norm(w))
    hidden = expected(math.pi * sky * (r / d) ** 2 * (w[1] / d))
    both = floor_radiance([sphere], environment=constant_env(sky), spp=96)
    assert both == pytest.approx(env_only + floor_radiance([sphere]) - hidden, rel=0.01)


def test_a_scene_with_lights_has_no_default_sky_and_no_light_is_warned():
    dark = Light(kind="sphere", world_from_light=translate(0.0, 2.0, 0.0), radiance=(0.0,) * 3)
    scene = Scene(camera=camera_from_fov((0, 1, 4), (0, 0, 0), 30), shapes=[Shape(kind="sphere")], lights=[dark])
    result = warp_ibl.render(scene, spp=2, width=8, height=8, return_result=True)
    assert not result.image.any()
    assert any("emits nothing" in w for w in result.warnings)
    assert any("no light" in w for w in result.warnings)


@pytest.mark.parametrize(
    "light",
    [
        Light(kind="sphere", world_from_light=translate(0, 0, 0), radius=50.0, radiance=(1.0,) * 3),  # encloses all
        Light(
            kind="rect", world_from_light=translate(0, 1, 0) @ EMIT_DOWN, width=1e-4, height=1e-4, radiance=(1e8,) * 3
        ),  # fmt: skip
        Light(kind="rect", world_from_light=translate(0, 1, 0), width=2.0, height=2.0, radiance=(5.0,) * 3),  # edge on
        Light(kind="sphere", world_from_light=translate(1e5, 1e5, 0), radius=1e3, radiance=(1e4,) * 3),  # far away
        Light(kind="disk", world_from_light=translate(0, 1, 0) @ EMIT_DOWN, radius=0.3, radiance=(-4.0, 1.0, 1.0)),
        Light(kind="cylinder", world_from_light=translate(0, 0.5, 0), length=1e-3, radius=1e-3, radiance=(1e6,) * 3),
    ],
    ids=["enclosing", "tiny-rect", "edge-on", "far", "negative", "tiny-cylinder"],
)
def test_hard_lights_render_finite(light):
    eye = np.array([0.0, 1.0, 3.0])
    scene = Scene(camera=camera_from_fov(eye, (0, 0, 0), 50), materials=[lambert((0.5,) * 3)],
                  shapes=[Shape(kind="plane", width=10, length=10, axis="Y"), Shape(kind="sphere", radius=0.3)],
                  lights=[light])  # fmt: skip
    result = warp_ibl.render(scene, spp=4, width=24, height=24, return_result=True)
    assert np.isfinite(result.image).all() and result.nonfinite_samples == 0
    assert result.image.min() >= 0.0


def test_a_light_inside_a_closed_box_is_dark_outside():
    from warp_ibl.scene.description import MeshInstance, TriangleMesh

    v = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float32)
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    tris = np.array([t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))], dtype=np.int32)
    face = np.cross(v[tris[:, 1]] - v[tris[:, 0]], v[tris[:, 2]] - v[tris[:, 0]])
    face /= np.linalg.norm(face, axis=1, keepdims=True)
    box = TriangleMesh(name="box", points=v, triangles=tris, corner_normals=np.repeat(face, 3, axis=0))
    inside = Light(kind="sphere", world_from_light=translate(0, 1.5, 0), radius=0.2, radiance=(100.0,) * 3)
    scene = Scene(camera=camera_from_fov((0, 3, 6), (0, 0, 0), 40), materials=[lambert((0.5,) * 3)], meshes=[box],
                  instances=[MeshInstance(mesh=0, world_from_object=translate(0, 1.5, 0))],
                  shapes=[Shape(kind="plane", width=20, length=20, axis="Y")], lights=[inside])  # fmt: skip
    img = warp_ibl.render(scene, spp=4, width=24, height=24)
    assert np.isfinite(img).all() and img.max() == 0.0
