"""Small scene-building helpers shared by the renderer tests (matrices, materials, environments)."""

import numpy as np

from warp_ibl.renderer.camera import camera_from_fov
from warp_ibl.renderer.passes import PreparedScene, RenderSettings, render_prepared
from warp_ibl.scene.description import Environment, Material, Scene, Shape


def translate(x, y, z) -> np.ndarray:
    m = np.eye(4)
    m[:3, 3] = (x, y, z)
    return m


def rotate_y(deg) -> np.ndarray:
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    m = np.eye(4)
    m[0, 0], m[0, 2], m[2, 0], m[2, 2] = c, s, -s, c
    return m


def rotate_x(deg) -> np.ndarray:
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    m = np.eye(4)
    m[1, 1], m[1, 2], m[2, 1], m[2, 2] = c, -s, s, c
    return m


def usd_direction(u, v) -> np.ndarray:
    """The USD DomeLight spec in NumPy (not warp_ibl's code): u = 0 at -Z, 0.25 at +X, 0.5 at +Z; v = 0 at +Y."""
    phi = (0.5 - np.asarray(u)) * 2.0 * np.pi  # atan2(dx, dz)
    theta = np.asarray(v) * np.pi
    return np.stack([np.sin(theta) * np.sin(phi), np.cos(theta), np.sin(theta) * np.cos(phi)], axis=-1)


def lambert(albedo) -> Material:
    """A pure Lambertian material (specular workflow with a black specular colour: no coat)."""
    return Material(diffuse_color=tuple(albedo), use_specular_workflow=True, specular_color=(0, 0, 0), roughness=1.0)


def constant_env(value=1.0, w=32, h=16) -> Environment:
    return Environment(image=np.full((h, w, 3), value, np.float32), name="constant")


def sun_env(u, v, w=64, h=32, sun=5000.0, sky=0.0) -> Environment:
    """A black (or ``sky``-valued) map with one bright texel at (u, v)."""
    img = np.full((h, w, 3), sky, np.float32)
    img[int(v * h), int(u * w)] = sun
    return Environment(image=img, name="sun")


def sphere_scene(env: Environment, albedo=(1, 1, 1), camera=None) -> Scene:
    """A unit Lambertian sphere at the origin seen from +Z."""
    cam = camera or camera_from_fov((0, 0, 4), (0, 0, 0), 30.0)
    return Scene(camera=cam, environment=env, materials=[lambert(albedo)], shapes=[Shape(kind="sphere", radius=1.0)])


def render_scene(scene: Scene, spp=16, size=32, max_depth=8, seed=0, threads=None, **options):
    """Render on the CPU; returns the RenderResult."""
    w, h = size if isinstance(size, tuple) else (size, size)
    settings = RenderSettings(width=w, height=h, spp=spp, max_depth=max_depth, seed=seed, threads=threads, **options)
    return render_prepared(PreparedScene(scene, "cpu"), settings)
