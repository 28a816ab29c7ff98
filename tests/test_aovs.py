"""AOVs from the first visible hit, against closed forms: albedo, normal, depth, samples, variance."""

import numpy as np
import pytest
from scenes import constant_env, lambert, sphere_scene

from warp_ibl.renderer.camera import camera_from_fov, look_at, primary_ray
from warp_ibl.renderer.passes import AOV_NAMES, PreparedScene, RenderSettings, render_prepared
from warp_ibl.scene.description import Camera, Scene, Shape

ALL = AOV_NAMES


def _render(scene, size=32, spp=8, seed=0, aovs=ALL, max_depth=4, sampler="sobol"):
    settings = RenderSettings(width=size, height=size, spp=spp, seed=seed, aovs=tuple(aovs), max_depth=max_depth,
                              sampler=sampler)  # fmt: skip
    return render_prepared(PreparedScene(scene, "cpu"), settings)


def test_albedo_of_a_constant_diffuse_surface_is_its_colour():
    scene = sphere_scene(constant_env(0.5), albedo=(0.2, 0.5, 0.8))
    r = _render(scene, aovs=("albedo",))
    albedo = r.aovs["albedo"]
    np.testing.assert_allclose(albedo[16, 16], (0.2, 0.5, 0.8), rtol=1e-6)
    assert np.all(albedo[0, 0] == 0.0)  # background: the camera ray escaped


def test_normal_layer_of_a_sphere_is_the_analytic_normal():
    scene = sphere_scene(constant_env(0.5))
    size = 32
    r = _render(scene, size=size, spp=16, aovs=("normal",))
    normal = r.aovs["normal"]
    errors = []
    for py in range(size):
        for px in range(size):
            o, d = primary_ray(scene.camera, size, size, px + 0.5, py + 0.5)
            b = float(o @ d)
            disc = b * b - (float(o @ o) - 1.0)
            if disc <= 0.05:  # skip the silhouette, where the pixel mixes sphere and background
                continue
            p = o + d * (-b - np.sqrt(disc))
            errors.append(np.linalg.norm(normal[py, px] - p / np.linalg.norm(p)))
    assert len(errors) > 200
    assert np.median(errors) < 0.02 and np.max(errors) < 0.1  # a pixel's jittered samples average nearby normals


def test_depth_of_a_plane_at_a_known_distance():
    """A camera 3 units above a plane, looking straight down: every pixel's depth along the view axis is 3."""
    cam = Camera(world_from_camera=look_at((0.0, 3.0, 0.0), (0.0, 0.0, 0.0), up=(0.0, 0.0, -1.0)), focal_length=20.0)
    scene = Scene(camera=cam, environment=constant_env(1.0), materials=[lambert((0.5,) * 3)],
                  shapes=[Shape(kind="plane", width=100.0, length=100.0, axis="Y")])  # fmt: skip
    depth = _render(scene, aovs=("depth",)).aovs["depth"]
    np.testing.assert_allclose(depth, 3.0, rtol=1e-5)
    sky = _render(sphere_scene(constant_env(1.0)), aovs=("depth",)).aovs["depth"]
    assert np.isinf(sky[0, 0]) and np.isfinite(sky[16, 16])


def test_samples_layer_counts_the_passes():
    r = _render(sphere_scene(constant_env(1.0)), spp=5, aovs=("samples",))
    assert np.all(r.aovs["samples"] == 5.0)


@pytest.mark.parametrize("sampler", ["independent", "sobol"])
def test_variance_layer_matches_the_variance_of_independent_renders(sampler):
    """The layer estimates Var(pixel mean); the spread of K independent renders of the same pixel measures it.
    With independent samples, their means agree within the estimators' own error. Sobol points are
    stratified, not independent: the layer (which assumes independence) is then an upper bound, and here the
    true variance is well below it (measured 0.18 of it: the sampler's gain)."""
    scene = sphere_scene(constant_env(1.0), albedo=(0.7, 0.7, 0.7),
                         camera=camera_from_fov((0, 0, 4), (0, 0, 0), 30.0))  # fmt: skip
    scene.environment.image[:4] = 20.0  # a bright band: noisy direct light
    renders = [_render(scene, size=24, spp=16, seed=s, aovs=("variance",), sampler=sampler) for s in range(12)]
    means = np.stack([r.image for r in renders])
    measured = means.var(axis=0, ddof=1)  # per pixel and channel, over the renders
    predicted = np.mean([r.aovs["variance"] for r in renders], axis=0)
    lit = predicted > 1e-6
    ratio = measured[lit].mean() / predicted[lit].mean()
    if sampler == "independent":
        assert 0.8 < ratio < 1.25, ratio
    else:
        assert ratio < 0.5, ratio


def test_same_seed_same_aovs_and_the_beauty_does_not_change():
    scene = sphere_scene(constant_env(1.0))
    a = _render(scene, seed=3)
    b = _render(scene, seed=3)
    for name in ALL:
        np.testing.assert_array_equal(a.aovs[name], b.aovs[name])
    plain = _render(scene, seed=3, aovs=())
    np.testing.assert_array_equal(a.image, plain.image)  # the AOVs draw no random numbers
    assert plain.aovs == {}


def test_kernels_compile_only_the_aovs_asked_for():
    prepared = PreparedScene(sphere_scene(constant_env(1.0)), "cpu")
    assert prepared.features(aovs=()).aovs == ()
    assert prepared.features(aovs=("samples",)).aovs == ()  # counted on the host
    assert prepared.features(aovs=("depth", "albedo")).aovs == ("albedo", "depth")
    with pytest.raises(ValueError, match="aovs must be names"):
        RenderSettings(aovs=("beauty",)).validate()
