"""Scenes with an analytic answer: white furnace, a diffuse plane under an environment, a mirror ball,
and the MIS bookkeeping (weights sum to one; every strategy converges to the same value).

Truth is computed independently of the kernels: the USD lat-long convention and texel solid angles in
NumPy, ray-sphere intersection and reflection in NumPy. Tolerances are stated per test; they are a few
standard errors of the Monte Carlo estimate (measured at the stated spp), well below the size of any
real mistake (a wrong pdf, a missed cos, a flipped dome are >10% errors).
"""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp
from scenes import lambert, rotate_x, rotate_y, translate, usd_direction

from warp_ibl.renderer.camera import camera_from_fov, primary_ray
from warp_ibl.renderer.integrator import power_heuristic
from warp_ibl.renderer.passes import PreparedScene, RenderSettings, render_prepared
from warp_ibl.scene.description import Environment, Material, Scene, Shape

WHITE_MIRROR = Material(diffuse_color=(1, 1, 1), metallic=1.0, roughness=0.0)  # Schlick F0 = 1: F = 1
CLEAR_GLASS = Material(diffuse_color=(1, 1, 1), transmission=1.0, roughness=0.0, ior=1.5)


def render(scene, size, spp, max_depth=8, seed=0, **features):
    w, h = size if isinstance(size, tuple) else (size, size)
    settings = RenderSettings(width=w, height=h, spp=spp, max_depth=max_depth, seed=seed, **features)
    result = render_prepared(PreparedScene(scene, "cpu"), settings)
    assert result.nonfinite_samples == 0
    assert np.isfinite(result.image).all()
    return result.image


# --- USD lat-long convention in NumPy (the spec, not warp_ibl's code) ------------------------------


def usd_lookup(image, world_from_dome, dirs):
    """Nearest-texel radiance of world directions (n, 3)."""
    local = dirs @ np.asarray(world_from_dome)[:3, :3]  # inverse of a rotation = its transpose
    local /= np.linalg.norm(local, axis=-1, keepdims=True)
    u = (0.5 - np.arctan2(local[:, 0], local[:, 2]) / (2.0 * np.pi)) % 1.0
    v = np.arccos(np.clip(local[:, 1], -1.0, 1.0)) / np.pi
    h, w = image.shape[:2]
    return image[np.minimum((v * h).astype(int), h - 1), np.minimum((u * w).astype(int), w - 1)]


def irradiance(image, world_from_dome, normal, sub=8) -> np.ndarray:
    """E = sum over texels of L * max(0, cos) * solid angle, each texel split into sub x sub cells with
    their exact solid angles (2 pi / (W sub)) * (cos theta_top - cos theta_bottom)."""
    h, w = image.shape[:2]
    img = np.asarray(image, np.float64)
    e = np.zeros(3)
    fu = (np.arange(w * sub) + 0.5) / (w * sub)
    edges = np.arange(h * sub + 1) / (h * sub)
    cos_edges = np.cos(np.pi * edges)
    for r in range(h * sub):
        v = 0.5 * (edges[r] + edges[r + 1])
        d_omega = 2.0 * np.pi / (w * sub) * (cos_edges[r] - cos_edges[r + 1])
        dirs = usd_direction(fu, np.full_like(fu, v)) @ np.asarray(world_from_dome)[:3, :3].T
        cos = np.maximum(dirs @ normal, 0.0)
        e += (img[r // sub, (np.arange(w * sub) // sub)] * cos[:, None]).sum(axis=0) * d_omega
    return e


def sky_with_sun(w=64, h=32, seed=3) -> np.ndarray:
    """A smooth sky plus one small sun ~2000x brighter than the sky (a hard case for the estimators)."""
    rng = np.random.default_rng(seed)
    v = (np.arange(h) + 0.5) / h
    img = np.zeros((h, w, 3), np.float32)
    img[:] = (0.3 + 0.7 * np.cos(np.pi * v) ** 2)[:, None, None] * np.array([0.5, 0.7, 1.0])
    img *= rng.uniform(0.8, 1.2, (h, w, 1)).astype(np.float32)
    img[8, 20] = (2000.0, 1800.0, 1500.0)
    return img


# --- tests ----------------------------------------------------------------------------------------


def test_white_furnace_lambert_mirror_and_glass():
    """Lossless materials in a constant environment are invisible: albedo-1 Lambert, a white mirror and
    clear glass, side by side (interreflections included) render to the environment's value everywhere.

    Tolerance: image mean within 1.5%, every 4x4 block within 6% (64 spp; RR keeps it unbiased; the
    glass sphere's long internal paths are the noisiest)."""
    env = Environment(image=np.full((16, 32, 3), 0.75, np.float32))
    scene = Scene(
        camera=camera_from_fov((0, 0.3, 6), (0, 0, 0), 45.0),
        environment=env,
        materials=[lambert((1, 1, 1)), WHITE_MIRROR, CLEAR_GLASS],
        shapes=[
            Shape(kind="sphere", radius=0.9, material=0, world_from_object=translate(-1.9, 0, 0)),
            Shape(kind="sphere", radius=0.9, material=1, world_from_object=translate(0, 0, 0)),
            Shape(kind="sphere", radius=0.9, material=2, world_from_object=translate(1.9, 0, 0)),
        ],
    )
    img = render(scene, (48, 24), spp=64, max_depth=64)
    assert abs(img.mean() / 0.75 - 1.0) < 0.015, img.mean()
    blocks = img.reshape(6, 4, 12, 4, 3).mean(axis=(1, 3))
    assert np.abs(blocks / 0.75 - 1.0).max() < 0.06, np.abs(blocks / 0.75 - 1.0).max()


def test_inside_a_glowing_sphere_radiance_is_the_geometric_sum():
    """Inside a closed sphere whose wall emits E and reflects albedo a (Lambert), every path collects E at
    each of its max_depth hits with throughput a^k: L = E (1 - a^N) / (1 - a) exactly, at every pixel.

    a = 0.9 and N = 64 put most of the answer far past the roulette's start (only 27% of it is in the first
    3 bounces), so a roulette that does not divide by its survival probability, or cuts paths too early,
    is off by far more than the 1% allowed (measured over 5 seeds: within 0.5%)."""
    a, e, n = 0.9, 0.5, 64
    wall = Material(diffuse_color=(a, a, a), use_specular_workflow=True, specular_color=(0, 0, 0), roughness=1.0,
                    emissive_color=(e, e, e))  # fmt: skip
    scene = Scene(
        camera=camera_from_fov((0.2, -0.1, 0.3), (1, 0.3, -2), 70.0),
        environment=Environment(image=np.zeros((8, 16, 3), np.float32)),
        materials=[wall],
        shapes=[Shape(kind="sphere", radius=2.0, material=0)],
    )
    img = render(scene, (32, 32), spp=64, max_depth=n)
    expected = e * (1.0 - a**n) / (1.0 - a)
    assert abs(img.mean() / expected - 1.0) < 0.01, (img.mean(), expected)


def plane_scene(image, dome, albedo=(0.6, 0.6, 0.6)) -> Scene:
    env = Environment(image=image, world_from_dome=dome)
    floor = Shape(kind="plane", width=1.0e4, length=1.0e4, axis="Y", material=0)
    cam = camera_from_fov((0.0, 2.0, 0.0), (0.0, 0.0, -0.01), 30.0)  # looking (almost) straight down
    return Scene(camera=cam, environment=env, materials=[lambert(albedo)], shapes=[floor])


@pytest.mark.parametrize("light_pool", [True, False], ids=["light-pool", "direct-nee"])
def test_diffuse_plane_matches_summed_irradiance(light_pool, monkeypatch):
    """A Lambertian plane (albedo 0.6) under a rotated sky with a sun: radiance = albedo / pi * E, E from
    summing texels x cos x solid angle. Nothing occludes the plane, so this is exact. NEE from the per-pass
    light pool and NEE inverting the CDFs itself must both get it.

    Tolerance: the mean over the image within 2% (32x32 pixels, 32 spp, sun ~2000x the sky)."""
    import warp_ibl.renderer.passes as renderer

    monkeypatch.setattr(renderer, "POOL_MIN_PIXELS", 0 if light_pool else 1 << 40)
    image = sky_with_sun()
    dome = rotate_y(30.0) @ rotate_x(15.0)
    e = irradiance(image, dome, np.array([0.0, 1.0, 0.0]))
    expected = 0.6 / np.pi * e
    img = render(plane_scene(image, dome), 32, spp=32, max_depth=2)
    got = img.reshape(-1, 3).mean(axis=0)
    assert np.allclose(got, expected, rtol=0.02), (got, expected)


@pytest.mark.parametrize(
    "features",
    [
        {"strategy": "nee"},
        {"strategy": "bsdf"},
        {"strategy": "mis", "env_sampling": "uniform"},
        {"strategy": "mis", "sampler": "sobol"},
        {"strategy": "mis", "light_samples": 4},
        {"strategy": "mis", "sampler": "independent", "light_samples": 3},
        {"strategy": "nee", "light_samples": 2},
    ],
    ids=lambda f: "-".join(map(str, f.values())),
)
def test_every_strategy_converges_to_the_same_irradiance(features):
    """NEE only, BSDF sampling only, uniform environment sampling and the low-discrepancy sampler are
    unbiased too: the plane's radiance matches the summed irradiance. A smooth sky (no sun) keeps the
    BSDF-only and uniform estimators' variance small: tolerance 3% at 64 spp on 24x24 pixels."""
    image = sky_with_sun()
    image[8, 20] = image[8, 21]  # no sun
    dome = rotate_y(-50.0)
    expected = 0.6 / np.pi * irradiance(image, dome, np.array([0.0, 1.0, 0.0]))
    img = render(plane_scene(image, dome), 24, spp=64, max_depth=2, **features)
    got = img.reshape(-1, 3).mean(axis=0)
    assert np.allclose(got, expected, rtol=0.03), (features, got, expected)


@pytest.mark.parametrize("light_pool", [True, False], ids=["light-pool", "direct-nee"])
def test_several_light_samples_at_the_first_hit_are_unbiased_and_cut_direct_noise(light_pool, monkeypatch):
    """light_samples = 4 under the sky with a sun: the plane's radiance still matches the summed irradiance
    (multi-sample MIS: n p_light in both weights, the light samples' sum divided by n), and the per-pixel
    spread at equal spp is well below one sample's (direct light is all there is at max_depth 2)."""
    import warp_ibl.renderer.passes as renderer

    monkeypatch.setattr(renderer, "POOL_MIN_PIXELS", 0 if light_pool else 1 << 40)
    image = sky_with_sun()
    dome = rotate_y(30.0) @ rotate_x(15.0)
    expected = 0.6 / np.pi * irradiance(image, dome, np.array([0.0, 1.0, 0.0]))
    one = render(plane_scene(image, dome), 32, spp=8, max_depth=2)
    four = render(plane_scene(image, dome), 32, spp=8, max_depth=2, light_samples=4)
    assert np.allclose(four.reshape(-1, 3).mean(axis=0), expected, rtol=0.02)
    spread = [float(np.std(img.mean(axis=2)) / np.mean(img)) for img in (one, four)]
    assert spread[1] < 0.6 * spread[0], spread


def gradient_sky(w=128, h=64) -> np.ndarray:
    u = (np.arange(w) + 0.5) / w
    v = (np.arange(h) + 0.5) / h
    uu, vv = np.meshgrid(u, v)
    d = usd_direction(uu, vv)
    return (0.2 + 0.4 * (1.0 + d) + 0.3 * np.sin(3.0 * d[..., :1] + 2.0 * d[..., 1:2])).astype(np.float32)


def test_mirror_ball_pixels_equal_the_environment_in_the_reflected_direction():
    """A white mirror sphere (F = 1): each pixel is the environment in the reflected direction, averaged
    over the pixel. The reference supersamples each pixel on an 8x8 grid in NumPy (ray-sphere hit,
    reflection, USD lat-long lookup). Tolerance: mean |difference| < 0.6% of the mean, max < 6% (64 spp)."""
    image = gradient_sky()
    dome = rotate_y(70.0)
    cam = camera_from_fov((0.5, 0.8, 3.5), (0, 0, 0), 40.0)
    scene = Scene(camera=cam, environment=Environment(image=image, world_from_dome=dome),
                  materials=[WHITE_MIRROR], shapes=[Shape(kind="sphere", radius=1.0)])  # fmt: skip
    size = 24
    img = render(scene, size, spp=64, max_depth=2)

    sub = 8
    ref = np.zeros((size, size, 3))
    offsets = (np.arange(sub) + 0.5) / sub
    for py in range(size):
        for px in range(size):
            dirs, origin = [], None
            for oy in offsets:
                for ox in offsets:
                    origin, d = primary_ray(cam, size, size, px + ox, py + oy)
                    dirs.append(d)
            d = np.array(dirs)
            # |o + t d|^2 = 1
            b = d @ origin
            c = origin @ origin - 1.0
            disc = b * b - c
            t = -b - np.sqrt(np.maximum(disc, 0.0))
            hit = (disc > 0) & (t > 0)
            p = origin + t[:, None] * d
            n = p / np.linalg.norm(p, axis=1, keepdims=True)
            refl = d - 2.0 * (d * n).sum(axis=1, keepdims=True) * n
            look = np.where(hit[:, None], refl, d)
            ref[py, px] = usd_lookup(image, dome, look).mean(axis=0)
    err = np.abs(img - ref)
    assert err.mean() < 0.006 * ref.mean(), (err.mean(), ref.mean())
    assert err.max() < 0.06 * ref.max(), err.max()


# --- MIS: the weights of the two techniques sum to one ------------------------------------------------


@wp.kernel(enable_backward=False)
def _heuristic_kernel(a: wp.array(dtype=float), b: wp.array(dtype=float), out: wp.array(dtype=wp.vec2)):
    i = wp.tid()
    out[i] = wp.vec2(power_heuristic(a[i], b[i]), power_heuristic(b[i], a[i]))


def _heuristic_weights(vals):
    a, b = np.meshgrid(np.asarray(vals, np.float32), np.asarray(vals, np.float32))
    a, b = a.ravel(), b.ravel()
    out = wp.zeros(len(a), dtype=wp.vec2, device="cpu")
    wp.launch(_heuristic_kernel, dim=len(a), inputs=[wp.array(a), wp.array(b), out], device="cpu")
    return a, b, out.numpy()


@pytest.mark.parametrize(
    "vals",
    [
        pytest.param([0.0, 1e-12, 1e-6, 1e-3, 0.5, 1.0, 7.0, 1e6, 1e12, 1e18], id="realistic"),
        pytest.param([0.0, 1e-30, 1e-3, 1.0, 1e20, 1e30], id="squares-over-underflow"),
    ],
)
def test_power_heuristic_weights_sum_to_one(vals):
    """w(a, b) + w(b, a) = 1 for every pair of densities where either is > 0, 0 where both are 0, and
    always finite. (A one-texel polar sun on a 1024 x 512 map has pdf ~1e7; GGX at alpha 1e-3 ~1e6.)"""
    a, b, w = _heuristic_weights(vals)
    assert np.isfinite(w).all() and (w >= 0).all() and (w <= 1).all()
    both_zero = (a == 0) & (b == 0)
    s = w.sum(axis=1)
    assert np.allclose(s[~both_zero], 1.0, atol=1e-5), a[~both_zero][np.abs(s[~both_zero] - 1) > 1e-5]
    assert np.all(s[both_zero] == 0.0)


def test_mis_uses_the_pdfs_the_samplers_draw_from():
    """The weights sum to one over the estimator only if each technique's pdf, as evaluated for the
    other technique's samples, is the density it samples with: env_pdf(d) equals the pdf env_sample
    returns for d, and bsdf_pdf(wi) equals a (non-delta) sample's pdf."""
    from warp_ibl.lights.envmap import build_env_tables
    from warp_ibl.materials.bsdf import make_surface_params
    from warp_ibl.testing.bsdf_batch import pdf_batch, sample_batch
    from warp_ibl.testing.envmap_batch import env_pdf_numpy, sample_env

    tables = build_env_tables(Environment(image=sky_with_sun(), world_from_dome=rotate_y(20.0)))
    u = np.random.default_rng(0).random((4000, 2))
    dirs, _, pdf = sample_env(tables, u)
    assert np.allclose(env_pdf_numpy(tables, dirs), pdf, rtol=1e-3)

    s = make_surface_params(base_color=(0.7, 0.5, 0.3), metallic=0.3, alpha=0.2)
    n = np.array([0.0, 0.0, 1.0])
    wo = np.array([0.6, 0.0, 0.8])
    r = sample_batch(s, n, wo, np.random.default_rng(1).random((4000, 3)))
    good = r["valid"] & ~r["delta"]
    assert good.sum() > 3000
    assert np.allclose(pdf_batch(s, n, wo, r["wi"][good]), r["pdf"][good], rtol=1e-3)
