"""End-to-end renderer tests: camera model, dome orientation, furnace, determinism, hard environments."""

import numpy as np
import pytest
import warp as wp
from pxr import Gf, Usd, UsdGeom
from scenes import constant_env, render_scene, rotate_y, sphere_scene, sun_env, translate

from warp_ibl.renderer.camera import camera_from_fov, film_window, primary_ray
from warp_ibl.renderer.camera_rays import camera_data
from warp_ibl.renderer.passes import PreparedScene, RenderSettings, render_prepared
from warp_ibl.scene.description import Camera, Shape

# --- camera ---------------------------------------------------------------------------------------


def test_camera_rays_match_gf_frustum_pick_rays():
    """Our conformed pinhole model agrees with USD's Gf.Frustum for an off-centre, non-square camera."""
    stage = Usd.Stage.CreateInMemory()
    usd_cam = UsdGeom.Camera.Define(stage, "/Cam")
    usd_cam.CreateFocalLengthAttr(35.0)
    usd_cam.CreateHorizontalApertureAttr(36.0)
    usd_cam.CreateVerticalApertureAttr(24.0)
    usd_cam.CreateHorizontalApertureOffsetAttr(2.0)
    usd_cam.CreateVerticalApertureOffsetAttr(-1.5)
    usd_cam.AddTranslateOp().Set(Gf.Vec3d(1.0, 2.0, 3.0))
    usd_cam.AddRotateXYZOp().Set(Gf.Vec3f(-20.0, 30.0, 5.0))
    world = np.array(usd_cam.ComputeLocalToWorldTransform(Usd.TimeCode.Default())).T
    cam = Camera(world_from_camera=world, focal_length=35.0, horizontal_aperture=36.0, vertical_aperture=24.0,
                 horizontal_aperture_offset=2.0, vertical_aperture_offset=-1.5)  # fmt: skip
    width, height = 300, 200  # same aspect as the aperture: no conforming needed, compare with Gf directly
    frustum = usd_cam.GetCamera(Usd.TimeCode.Default()).frustum
    for px, py in [(0, 0), (150, 100), (299.5, 10.25), (12, 199)]:
        origin, direction = primary_ray(cam, width, height, px, py)
        ndc = Gf.Vec2d(2.0 * px / width - 1.0, 1.0 - 2.0 * py / height)
        ray = frustum.ComputePickRay(ndc)
        ref = np.array(ray.direction)
        ref /= np.linalg.norm(ref)
        assert np.allclose(direction, ref, atol=1e-6), (px, py)
        # Gf's pick ray starts on the near plane; it must lie on our ray.
        to_start = np.array(ray.startPoint) - origin
        assert np.linalg.norm(np.cross(to_start, direction)) < 1e-6 * max(1.0, np.linalg.norm(to_start))


def test_camera_conform_expands_aperture():
    cam = Camera(horizontal_aperture=20.0, vertical_aperture=20.0, focal_length=20.0)
    wide = film_window(cam, 200, 100)
    assert np.isclose(wide.right - wide.left, 2.0) and np.isclose(wide.top - wide.bottom, 1.0)
    tall = film_window(cam, 100, 200)
    assert np.isclose(tall.top - tall.bottom, 2.0) and np.isclose(tall.right - tall.left, 1.0)


def test_kernel_camera_matches_host_camera():
    """The kernel's camera_ray_direction equals render.camera.primary_ray (same conform, same y flip)."""
    from warp_ibl.renderer.camera_rays import CameraData, camera_ray_direction

    @wp.kernel(enable_backward=False, module="unique")
    def rays(cam: CameraData, uv: wp.array(dtype=wp.vec2), out: wp.array(dtype=wp.vec3)):
        i = wp.tid()
        out[i] = camera_ray_direction(cam, uv[i][0], uv[i][1])

    cam = Camera(world_from_camera=rotate_y(40) @ translate(1, 2, 3), focal_length=30.0,
                 horizontal_aperture=24.0, vertical_aperture=30.0, vertical_aperture_offset=3.0)  # fmt: skip
    width, height = 64, 48
    pts = np.array([[0.0, 0.0], [0.5, 0.5], [1.0, 0.25], [0.1, 0.9]], np.float32)
    out = wp.zeros(len(pts), dtype=wp.vec3, device="cpu")
    wp.launch(rays, dim=len(pts), inputs=[camera_data(cam, width, height), wp.array(pts, dtype=wp.vec2)],
              outputs=[out], device="cpu")  # fmt: skip
    for (u, v), d in zip(pts, out.numpy(), strict=True):
        _, ref = primary_ray(cam, width, height, u * width, v * height)
        assert np.allclose(d, ref, atol=1e-5)


# --- light transport ------------------------------------------------------------------------------


def _clipped_sphere_coverage(near: float, far: float, scale: float = 1.0) -> np.ndarray:
    """Coverage of a unit sphere 4 units in front of a camera clipped to (near, far) (camera units)."""
    from warp_ibl.renderer.passes import coverage_mask
    from warp_ibl.scene.description import Scene

    cam = camera_from_fov((0, 0, 4.0 * scale), (0, 0, 0), 30.0)
    cam.world_from_camera = cam.world_from_camera @ np.diag([scale, scale, scale, 1.0])
    cam.clipping_range = (near, far)
    return coverage_mask(Scene(camera=cam, shapes=[Shape(kind="sphere", radius=scale)]), 32, 32)


def test_camera_clipping_range_is_honoured():
    """Geometry in front of the near plane or behind the far plane is not seen by camera rays (the sphere
    spans camera depths 3 to 5; the planes are in camera units, so a scaled camera scales them too)."""
    full = _clipped_sphere_coverage(0.0, float("inf"))
    assert full[16, 16] and full.sum() > 50
    assert not _clipped_sphere_coverage(6.0, 1e6).any()  # all of it in front of the near plane
    assert not _clipped_sphere_coverage(0.1, 2.9).any()  # all of it behind the far plane
    cut = _clipped_sphere_coverage(3.5, 1e6)  # the near plane cuts the front cap: the back shell is seen
    assert cut[16, 16] and cut.sum() == full.sum()
    ring = _clipped_sphere_coverage(0.1, 3.5)  # only the front cap, a disc smaller than the silhouette
    assert ring[16, 16] and 0 < ring.sum() < full.sum()
    np.testing.assert_array_equal(_clipped_sphere_coverage(0.1, 3.5, scale=10.0), ring)


def test_a_camera_with_zero_scale_is_refused():
    from warp_ibl.scene.errors import SceneError

    cam = camera_from_fov((0, 0, 4), (0, 0, 0), 30.0)
    cam.world_from_camera = cam.world_from_camera @ np.diag([0.0, 0.0, 0.0, 1.0])
    with pytest.raises(SceneError, match="singular"):
        camera_data(cam, 8, 8)
    cam = camera_from_fov((0, 0, 4), (0, 0, 0), 30.0)
    cam.clipping_range = (5.0, 1.0)
    with pytest.raises(SceneError, match="clipping range"):
        camera_data(cam, 8, 8)


def test_white_furnace_sphere():
    """An albedo-1 Lambertian sphere in a constant environment is invisible: every pixel equals the sky."""
    result = render_scene(sphere_scene(constant_env(0.8)), spp=64, size=24, max_depth=64)
    img = result.image
    assert result.nonfinite_samples == 0
    # Russian roulette keeps it unbiased; the mean over the sphere's pixels must match within noise.
    assert abs(img.mean() - 0.8) < 0.01, img.mean()
    assert np.abs(img - 0.8).max() < 0.25


def test_furnace_with_absorbing_albedo_matches_closed_form():
    """A convex albedo-a Lambertian object under constant L: one bounce only (convex), pixel = a * L."""
    result = render_scene(sphere_scene(constant_env(1.0), albedo=(0.5, 0.5, 0.5)), spp=64, size=24)
    img = result.image
    centre = img[10:14, 10:14]
    assert abs(centre.mean() - 0.5) < 0.02, centre.mean()


def test_sun_at_plus_x_lights_the_plus_x_side():
    """USD DomeLight convention: u = 0.25, v = 0.5 is +X. The sphere's +X half must be the bright one."""
    scene = sphere_scene(sun_env(0.25 + 0.5 / 64, 0.5 + 0.5 / 32))
    img = render_scene(scene, spp=8, size=32, max_depth=2).image.mean(axis=2)
    right, left = img[12:20, 18:26].mean(), img[12:20, 6:14].mean()
    assert right > 20 * max(left, 1e-3), (left, right)


def test_dome_rotation_moves_the_sun():
    """Rotating the dome by +90 deg about Y carries +X to -Z, so the sun then lights the side away from the
    camera (at +Z) and the front of the sphere goes dark while a camera at -Z sees it lit."""
    env = sun_env(0.25 + 0.5 / 64, 0.5 + 0.5 / 32)
    env.world_from_dome = rotate_y(90)
    front = render_scene(sphere_scene(env), spp=8, size=32, max_depth=2).image.mean()
    back_cam = camera_from_fov((0, 0, -4), (0, 0, 0), 30.0)
    back = render_scene(sphere_scene(env, camera=back_cam), spp=8, size=32, max_depth=2).image.mean()
    assert back > 20 * max(front, 1e-4), (front, back)


@pytest.mark.parametrize("light_pool", [True, False], ids=["light-pool", "direct-nee"])
def test_same_seed_same_image_and_threads_do_not_matter(light_pool, monkeypatch):
    """Bit-identical for one seed whatever the thread count (each thread's light pool holds the same draws);
    the pool and direct NEE are different random draws of the same estimator."""
    import warp_ibl.renderer.passes as renderer

    monkeypatch.setattr(renderer, "POOL_MIN_PIXELS", 0 if light_pool else 1 << 40)
    scene = sphere_scene(sun_env(0.3, 0.3, sky=0.2))
    a = render_scene(scene, spp=4, size=24, seed=7, threads=1).image
    b = render_scene(scene, spp=4, size=24, seed=7, threads=2).image
    c = render_scene(scene, spp=4, size=24, seed=8, threads=2).image
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)
    # The same with independent numbers, and pool and direct NEE differ for them too.
    a = render_scene(scene, spp=4, size=24, seed=7, threads=1, sampler="independent").image
    assert np.array_equal(a, render_scene(scene, spp=4, size=24, seed=7, threads=2, sampler="independent").image)
    monkeypatch.setattr(renderer, "POOL_MIN_PIXELS", 1 << 40 if light_pool else 0)
    assert not np.array_equal(a, render_scene(scene, spp=4, size=24, seed=7, threads=1, sampler="independent").image)


def test_time_budget_stops_rendering():
    prepared = PreparedScene(sphere_scene(constant_env(0.5)), "cpu")
    result = render_prepared(prepared, RenderSettings(width=16, height=16, spp=None, time_limit=0.5, max_depth=4))
    assert result.spp >= 1
    assert result.seconds < 1.5


@pytest.mark.parametrize("name", ["city", "interior", "sunset", "forest", "studio", "courtyard"])
def test_shared_hdris_render_finite(hdri_dir, name):
    """Tiny bright suns (city, interior: ~3e4 x the mean) must not produce NaN/Inf anywhere."""
    from warp_ibl.lights.default_env import load_environment

    env = load_environment(hdri_dir / f"{name}.exr")
    scene = sphere_scene(env, albedo=(0.8, 0.8, 0.8))
    scene.shapes.append(Shape(kind="plane", width=20, length=20, axis="Y", world_from_object=translate(0, -1, 0)))
    result = render_scene(scene, spp=4, size=32)
    assert result.nonfinite_samples == 0
    assert np.isfinite(result.image).all()
    assert result.image.min() >= 0.0


def test_shared_teapot_renders_with_its_texture(shared_dir):
    """The Fancy Teapot (payload + modelVariant + UsdUVTexture) renders, and its texture shows: the same
    render with each texture replaced by its mean colour differs on the teapot."""
    import dataclasses

    from warp_ibl.usd import load_scene

    stage = Usd.Stage.Open(str(shared_dir / "usd_assets/Teapot/Teapot.usd"))
    stage.GetPrimAtPath("/Teapot").GetVariantSet("modelVariant").SetVariantSelection("Fancy")
    scene = load_scene(stage)
    assert scene.textures and any(m.diffuse_texture >= 0 for m in scene.materials)
    textured = render_scene(scene, spp=4, size=48, max_depth=3)
    assert textured.nonfinite_samples == 0
    flat = dataclasses.replace(scene, materials=[dataclasses.replace(m, diffuse_texture=-1) for m in scene.materials])
    untextured = render_scene(flat, spp=4, size=48, max_depth=3)
    covered = PreparedScene(scene, "cpu").coverage(48, 48)
    assert covered.mean() > 0.1  # the default camera frames the teapot
    diff = np.abs(textured.image - untextured.image).mean(axis=2)
    assert diff[covered].mean() > 0.01
    # Same seed, same paths: the background is untouched except edge pixels whose jittered samples hit it.
    assert np.median(diff[~covered]) < 1e-6


def test_race_kernels_and_light_pool_compile_for_cuda(tmp_path):
    """The benchmark scene's specialized kernels and the per-pass light-pool fill build for CUDA (NVRTC, to
    PTX, no GPU needed): the same kernels run there in one launch."""
    from pathlib import Path

    from warp_ibl.lights.envmap import fill_light_pool
    from warp_ibl.usd.loader import load_scene

    race = Path(__file__).resolve().parents[1] / "usd_scenes" / "race.usda"
    kernels = [*PreparedScene(load_scene(race)).kernels(), fill_light_pool]
    for kernel in kernels:
        try:
            out = wp.compile_aot_module(kernel.module, arch=90, module_dir=tmp_path, use_ptx=True)
        except RuntimeError as e:
            if "nvrtc" in str(e).lower() or "not supported" in str(e).lower():
                pytest.skip(f"no CUDA compiler in this warp build: {e}")
            raise
        assert out and all(p.stat().st_size > 0 for p in out)
