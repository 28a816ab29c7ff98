"""AOVs from the first visible hit, against closed forms: albedo, normal, depth, samples, variance."""

from pathlib import Path

import numpy as np
import pytest
from scenes import constant_env, lambert, rotate_y, sphere_scene, translate

from warp_ibl.renderer.camera import camera_from_fov, look_at, primary_ray
from warp_ibl.renderer.passes import AOV_NAMES, PreparedScene, RenderSettings, render_prepared
from warp_ibl.scene.description import Camera, Material, Scene, Shape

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
    with pytest.raises(ValueError, match="specular_guides must be True or False"):
        RenderSettings(specular_guides=1).validate()


def _mirror_scene(plane: bool, env: float = 0.0) -> Scene:
    """A smooth metal mirror at the origin turned 45 degrees about Y (normal (sin 45, 0, cos 45)), seen from +Z:
    it sends the camera's rays to +X, onto a Lambertian plane facing it at x = 3 (``plane``) or into a constant
    environment."""
    mirror = Material(diffuse_color=MIRROR, metallic=1.0, roughness=0.0)
    shapes = [Shape(kind="plane", width=2.0, length=2.0, axis="Z", world_from_object=rotate_y(45.0))]
    if plane:
        shapes.append(Shape(kind="plane", width=100.0, length=100.0, axis="X", material=1,
                            world_from_object=translate(3.0, 0.0, 0.0)))  # fmt: skip
    return Scene(camera=camera_from_fov((0, 0, 4), (0, 0, 0), 30.0), environment=constant_env(env),
                 materials=[mirror, lambert(PLANE)], shapes=shapes)  # fmt: skip


MIRROR = (0.9, 0.6, 0.3)  # the mirror's base colour: its reflectance at normal incidence (Schlick's F0)
PLANE = (0.2, 0.5, 0.8)


def test_specular_guides_see_the_plane_in_a_mirror_times_its_reflectance():
    """specular_guides: the albedo AOV of a pixel showing a plane in a mirror is the plane's colour times the
    mirror's reflectance at that pixel's angle (Schlick, F0 + (1 - F0)(1 - cos)^5, what the metal reflects), the
    normal the plane's; seen in the mirror, a constant environment L is L / (1 + L) times the reflectance. The
    first-hit AOVs (the default) stay the mirror's; the beauty is the same bit for bit."""
    size = 16
    n = np.array([np.sin(np.radians(45.0)), 0.0, np.cos(np.radians(45.0))])
    centre = slice(size // 2 - 3, size // 2 + 3)  # inside the mirror's image
    scene = _mirror_scene(plane=True, env=0.5)
    cos = np.array([[abs(primary_ray(scene.camera, size, size, px + 0.5, py + 0.5)[1] @ n) for px in range(size)]
                    for py in range(size)])[centre, centre, None]  # fmt: skip
    reflectance = np.array(MIRROR) + (1.0 - np.array(MIRROR)) * (1.0 - cos) ** 5
    prepared = PreparedScene(scene, "cpu")
    args = dict(width=size, height=size, spp=4, seed=1, aovs=("albedo", "normal"), max_depth=4)
    guided = render_prepared(prepared, RenderSettings(**args, specular_guides=True))
    first = render_prepared(prepared, RenderSettings(**args))
    np.testing.assert_allclose(guided.aovs["albedo"][centre, centre], reflectance * PLANE, rtol=2e-3)
    np.testing.assert_allclose(guided.aovs["normal"][centre, centre], np.broadcast_to((-1.0, 0.0, 0.0), (6, 6, 3)),
                               atol=1e-6)  # fmt: skip
    np.testing.assert_allclose(first.aovs["albedo"][centre, centre], np.broadcast_to(MIRROR, (6, 6, 3)), rtol=1e-6)
    np.testing.assert_allclose(first.aovs["normal"][centre, centre], np.broadcast_to(n, (6, 6, 3)), atol=1e-5)
    np.testing.assert_array_equal(guided.image, first.image)
    assert np.all(guided.aovs["albedo"][0, 0] == 0.0)  # the environment seen directly: no surface, as before
    sky = 3.0
    open_sky = render_prepared(PreparedScene(_mirror_scene(plane=False, env=sky), "cpu"),
                               RenderSettings(**args, specular_guides=True))  # fmt: skip
    np.testing.assert_allclose(open_sky.aovs["albedo"][centre, centre], reflectance * sky / (1.0 + sky), rtol=2e-3)
    np.testing.assert_allclose(open_sky.aovs["normal"][centre, centre], np.broadcast_to(n, (6, 6, 3)), atol=1e-5)


def test_render_takes_specular_guides_for_a_stage_and_a_scene():
    """``warp_ibl.render(..., specular_guides=True)``: on race the glass ball's albedo changes (the floor and the
    forest behind it), nothing else does, and the beauty is the same; a ``Scene`` takes the keyword too."""
    import warp_ibl

    race = Path(__file__).resolve().parents[1] / "usd_scenes" / "race.usda"
    args = dict(spp=2, width=32, height=32, aovs=("albedo", "normal"), return_result=True)
    first, guided = (warp_ibl.render(race, **args, specular_guides=g) for g in (False, True))
    np.testing.assert_array_equal(first.image, guided.image)
    changed = np.abs(first.aovs["albedo"] - guided.aovs["albedo"]).max(axis=2) > 1e-4
    assert 0.01 < changed.mean() < 0.2, changed.mean()  # the glass ball only (6% of the image at 256 px)
    scene = warp_ibl.render(_mirror_scene(plane=True), **{**args, "width": 8, "height": 8}, specular_guides=True)
    np.testing.assert_allclose(scene.aovs["normal"][4, 4], (-1.0, 0.0, 0.0), atol=1e-6)
