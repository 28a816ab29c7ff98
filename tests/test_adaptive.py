"""Adaptive sampling (warp_ibl/renderer/adaptive.py): the error estimate, which pixels stop and when, convergence
to the reference on a scene with a bright caustic, and the settings as users pass them (API, CLI)."""

import numpy as np
import pytest
from scenes import lambert, sphere_scene, translate

import warp_ibl
from warp_ibl import cli
from warp_ibl.renderer.adaptive import ERROR_FLOOR, relative_error
from warp_ibl.renderer.camera import camera_from_fov
from warp_ibl.renderer.passes import PASS_BLOCK, PreparedScene, RenderSettings, render_prepared
from warp_ibl.scene.description import Environment, Material, Scene, Shape


def test_relative_error_is_the_standard_error_of_the_mean_over_the_floored_value():
    rng = np.random.default_rng(3)
    samples = rng.gamma(2.0, 0.3, size=(50, 4, 5, 3))  # 50 samples of a 4 x 5 image
    counts = np.full((4, 5), 50)
    err = relative_error(samples.sum(0), (samples**2).sum(0), counts)
    mean = samples.mean(0)
    expected = np.sqrt(samples.var(0, ddof=1) / 50 / (mean**2 + ERROR_FLOOR)).max(-1)
    np.testing.assert_allclose(err, expected, rtol=1e-10)
    one = relative_error(samples[0], samples[0] ** 2, np.ones((4, 5), int))
    assert np.isinf(one).all()  # one sample says nothing of the spread


def _sphere(size=24):
    # A grey sphere in a constant environment: the background is exactly 1 in every sample (zero variance).
    return PreparedScene(sphere_scene(Environment(image=np.ones((8, 16, 3), np.float32)), albedo=(0.5, 0.5, 0.5)))


def test_noise_free_pixels_stop_at_the_minimum_and_noisy_ones_go_on():
    prepared = _sphere()
    s = dict(width=24, height=24, seed=2)
    result = render_prepared(prepared, RenderSettings(**s, spp=512, noise_threshold=0.01, aovs=("samples",)))
    counts = result.pixel_samples
    hit = np.pad(prepared.coverage(24, 24), 1)
    near = np.zeros_like(hit)  # a pixel whose centre or a neighbour's sees the sphere may be partly covered
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            near |= np.roll(np.roll(hit, dy, 0), dx, 1)
    background = ~near[1:-1, 1:-1]
    assert background.any() and (~background).any()
    assert (counts[background] == 32).all()  # retired at the first decision
    assert counts[near[1:-1, 1:-1]].mean() > 64  # the shaded sphere keeps sampling
    np.testing.assert_array_equal(result.aovs["samples"], counts)
    assert result.spp == counts.max() and result.paths == counts.sum()
    np.testing.assert_allclose(result.image[background], 1.0, rtol=1e-6)  # the sum over the pixel's own count


def test_adaptive_renders_do_not_depend_on_the_thread_count():
    prepared = _sphere(16)
    settings = dict(width=16, height=16, spp=256, noise_threshold=0.02, seed=5)
    a = render_prepared(prepared, RenderSettings(**settings, threads=1))
    b = render_prepared(prepared, RenderSettings(**settings, threads=2))
    np.testing.assert_array_equal(a.image, b.image)
    np.testing.assert_array_equal(a.pixel_samples, b.pixel_samples)


def _caustic_scene() -> Scene:
    """A glass ball on a diffuse floor under a small bright sun: the caustic below the ball is found only by
    BSDF-sampled paths through the glass (the hard case for a per-pixel error estimate)."""
    img = np.full((32, 64, 3), 0.3, np.float32)
    img[2:6, 18:24] = 60.0  # a sun of 24 texels, ~2000x the sky's radiance
    glass = Material(name="glass", diffuse_color=(1, 1, 1), roughness=0.0, transmission=1.0, ior=1.5)
    return Scene(
        camera=camera_from_fov((0, 3.0, 4.0), (0, 0.3, 0), 40.0),
        environment=Environment(image=img, name="sun"),
        materials=[lambert((0.8, 0.8, 0.8)), glass],
        shapes=[
            Shape(kind="plane", width=10, length=10, axis="Y", material=0),
            Shape(kind="sphere", radius=0.8, world_from_object=translate(0, 0.8, 0), material=1),
        ],
    )


def _rel_mse(image, ref) -> float:
    return float((((image - ref) ** 2) / (ref**2 + 0.01)).sum(-1).mean())


def test_adaptive_sampling_converges_to_the_reference_on_a_bright_caustic():
    prepared = PreparedScene(_caustic_scene())
    size = 32
    ref = render_prepared(prepared, RenderSettings(width=size, height=size, spp=2048, seed=99)).image
    errors, means, counts = [], [], []
    for threshold in (0.1, 0.03):
        r = render_prepared(prepared, RenderSettings(width=size, height=size, spp=4096, seed=1,
                                                     noise_threshold=threshold))  # fmt: skip
        errors.append(_rel_mse(r.image, ref))
        means.append(r.image.mean() / ref.mean())
        counts.append(r.pixel_samples)
    assert errors[1] < 0.6 * errors[0], errors  # a tighter threshold converges further
    # Consistent: no pixel left dark or bright on average (the stopping rule's bias is well under 2% here).
    assert abs(means[0] - 1.0) < 0.02 and abs(means[1] - 1.0) < 0.02, means
    assert counts[1].mean() > 2 * counts[0].mean()
    assert counts[1].min() >= 32 and counts[1].max() <= 4096
    assert (counts[1] % PASS_BLOCK == 0).all()  # pixels stop at block ends only


def test_without_a_threshold_nothing_changes():
    prepared = _sphere(16)
    r = render_prepared(prepared, RenderSettings(width=16, height=16, spp=8))
    assert r.pixel_samples is None and r.paths == 16 * 16 * 8
    assert not prepared.features().adaptive


@pytest.mark.parametrize("bad", [0, -0.1, float("inf"), float("nan"), "0.1", True])
def test_a_bad_threshold_is_refused(bad):
    with pytest.raises(ValueError, match="noise_threshold"):
        RenderSettings(noise_threshold=bad).validate()
    with pytest.raises(ValueError, match="adaptive_min_spp"):
        RenderSettings(noise_threshold=0.1, adaptive_min_spp=0).validate()


def test_api_and_cli_take_the_threshold(tmp_path, capsys):
    scene = sphere_scene(Environment(image=np.ones((8, 16, 3), np.float32)), albedo=(0.5, 0.5, 0.5))
    for _ in range(2):  # twice in one process, as a notebook does
        r = warp_ibl.render(scene, width=16, height=16, spp=128, noise_threshold=0.05, adaptive_min_spp=16,
                            return_result=True)  # fmt: skip
        assert r.pixel_samples.min() == 16 and r.spp <= 128
    out = tmp_path / "a.exr"
    assert cli.main(["render", "--width", "16", "--height", "16", "--noise-threshold", "0.05", "--spp", "64",
                     "--quiet", "-o", str(out)]) == 0  # fmt: skip
    assert "adaptive, 32-" in capsys.readouterr().out and out.exists()
    assert cli.main(["render", "--noise-threshold", "0", "-o", str(tmp_path / "b.exr")]) == 2
    assert "--noise-threshold" in capsys.readouterr().err
    with pytest.raises(ValueError, match="cluster"):
        warp_ibl.render(None, workers=2, noise_threshold=0.1)
