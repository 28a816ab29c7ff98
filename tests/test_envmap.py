"""Environment map lighting: orientation (USD spec), sampling vs pdf (chi-square), estimator checks.

The chi-square tests bin samples on (phi, cos theta) cells around the dome's +Y pole (test frame
``(x, -z, y)``). In that frame the texels are rectangles in (phi, cos theta), so the expected count of
every cell is computed *exactly* from the texel pdf table (a bilinear cumulative table), with the
convention re-derived here from the USD spec; the harness's midpoint rule alone cannot integrate a
sun a few texels wide. One case bins the kernel's own ``env_pdf`` in a rotated frame instead.
"""

from __future__ import annotations

import math
import zlib

import numpy as np
import pytest

from warp_ibl.images import write_exr
from warp_ibl.lights import envmap as em
from warp_ibl.lights.default_env import (
    _default_image,
    load_environment,
    make_default_environment,
    sun_direction,
)
from warp_ibl.scene.description import Environment
from warp_ibl.testing import envmap_batch as eb
from warp_ibl.testing.chi2 import chi2_directions, sidak_alpha

LUM = np.array([0.2126, 0.7152, 0.0722])
N_SAMPLES = 200_000
RES_PHI, RES_COS, SUB = 40, 20, 6


# ------------------------------------------------------------------------------------------
# Independent reference: the USD spec convention in float64 NumPy
# ------------------------------------------------------------------------------------------


def spec_uv(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """USD DomeLight lat-long coordinates of dome-frame directions."""
    d = np.asarray(d, dtype=np.float64)
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    u = (0.5 - np.arctan2(d[..., 0], d[..., 2]) / (2.0 * np.pi)) % 1.0
    v = 0.5 - np.arcsin(np.clip(d[..., 1], -1.0, 1.0)) / np.pi
    return u, v


def spec_dir(u, v) -> np.ndarray:
    """Dome-frame direction of lat-long (u, v): the inverse of ``spec_uv``."""
    phi = 2.0 * np.pi * np.asarray(u, dtype=np.float64)
    theta = np.pi * np.asarray(v, dtype=np.float64)
    return np.stack([np.sin(theta) * np.sin(phi), np.cos(theta), -np.sin(theta) * np.cos(phi)], axis=-1)


def spec_pdf(image: np.ndarray, d_dome: np.ndarray) -> np.ndarray:
    """Solid-angle pdf of a luminance x solid-angle texel distribution, uniform inside each texel."""
    img = np.asarray(image, dtype=np.float64)
    h, w = img.shape[:2]
    edges = np.cos(np.pi * np.arange(h + 1) / h)
    omega = 2.0 * np.pi / w * (edges[:-1] - edges[1:])
    weight = (img @ LUM) * omega[:, None]
    pmf = weight / weight.sum()
    u, v = spec_uv(d_dome)
    i = np.minimum((v * h).astype(int), h - 1)
    j = np.minimum((u * w).astype(int), w - 1)
    return pmf[i, j] / omega[i]


def to_test(d: np.ndarray) -> np.ndarray:
    """Dome frame -> chi2 test frame (a rotation that puts the dome's +Y pole on +Z)."""
    return np.stack([d[:, 0], -d[:, 2], d[:, 1]], axis=1)


def from_test(t: np.ndarray) -> np.ndarray:
    return np.stack([t[:, 0], t[:, 2], -t[:, 1]], axis=1)


def exact_cell_pdf(tables: em.EnvTables, res_phi=RES_PHI, res_cos=RES_COS, sub=SUB):
    """A pdf callable for ``chi2_directions`` returning the exact mean of the texel pdf over the harness's
    sub-cell around each query point (test frame), so the harness's sums are exact cell integrals."""
    pdf = tables.pdf.astype(np.float64)
    h, w = pdf.shape
    edges = np.cos(np.pi * np.arange(h + 1) / h)
    edges[0], edges[-1] = 1.0, -1.0
    omega = 2.0 * np.pi / w * (edges[:-1] - edges[1:])
    # cum[i, j]: probability of cos > edges[i] and dome phi < 2 pi j / w (bilinear inside each texel).
    cum = np.zeros((h + 1, w + 1))
    cum[1:, 1:] = np.cumsum(np.cumsum(pdf * omega[:, None], axis=0), axis=1)

    def g(c, phi):
        """Probability of cos theta > c and dome phi in [0, phi) (phi in [0, 2 pi])."""
        c = np.clip(c, -1.0, 1.0)
        i = np.clip(np.searchsorted(-edges, -c, side="right") - 1, 0, h - 1)
        fr = np.clip((edges[i] - c) / (edges[i] - edges[i + 1]), 0.0, 1.0)
        x = np.clip(phi / (2.0 * np.pi) * w, 0.0, w)
        j = np.minimum(x.astype(int), w - 1)
        fc = x - j
        top = cum[i, j] * (1 - fc) + cum[i, j + 1] * fc
        bot = cum[i + 1, j] * (1 - fc) + cum[i + 1, j + 1] * fc
        return top * (1 - fr) + bot * fr

    def rect(c0, c1, p0, p1):
        return (g(c0, p1) - g(c0, p0)) - (g(c1, p1) - g(c1, p0))

    dphi = 2.0 * np.pi / (res_phi * sub)
    dcos = 2.0 / (res_cos * sub)

    def f(t):
        phi_t = np.arctan2(t[:, 1], t[:, 0]) % (2.0 * np.pi)
        c = t[:, 2]
        c0, c1 = c - 0.5 * dcos, c + 0.5 * dcos
        # Test phi in [a, b] is dome phi in [pi/2 - b, pi/2 - a] (mod 2 pi): split at the seam.
        p0 = (0.5 * np.pi - phi_t - 0.5 * dphi) % (2.0 * np.pi)
        p1 = p0 + dphi
        over = np.maximum(p1 - 2.0 * np.pi, 0.0)
        total = rect(c0, c1, p0, np.minimum(p1, 2.0 * np.pi)) + rect(c0, c1, np.zeros_like(over), over)
        return total / (dphi * dcos)

    return f


# ------------------------------------------------------------------------------------------
# Maps
# ------------------------------------------------------------------------------------------


def one_texel_map(h, w, i, j, value=100.0, background=0.0):
    img = np.full((h, w, 3), background, np.float32)
    img[i, j] = value
    return img


def smooth_random_map(h=32, w=64, seed=3):
    rng = np.random.default_rng(seed)
    u = (np.arange(w) + 0.5) / w
    v = (np.arange(h) + 0.5) / h
    uu, vv = np.meshgrid(u, v)
    lum = np.zeros_like(uu)
    for _ in range(6):
        a, b = rng.integers(1, 4, size=2)
        lum += rng.random() * (1.0 + np.sin(2 * np.pi * (a * uu + rng.random())) * np.cos(np.pi * (b * vv)))
    lum = np.exp(1.5 * lum / lum.max()) - 0.9
    tint = np.stack([1.0 + 0.3 * np.sin(6 * uu), np.ones_like(uu), 1.0 + 0.3 * np.cos(4 * vv)], axis=-1)
    return (lum[..., None] * tint).astype(np.float32)


def rotation(axis, angle_deg) -> np.ndarray:
    """4x4 column-vector rotation about a unit axis (right-handed)."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    t = math.radians(angle_deg)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    m = np.eye(4)
    m[:3, :3] = np.eye(3) + math.sin(t) * k + (1 - math.cos(t)) * k @ k
    return m


def random_rotation(seed) -> np.ndarray:
    rng = np.random.default_rng(seed)
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q @ np.diag(np.sign(np.diag(r)))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    m = np.eye(4)
    m[:3, :3] = q
    return m


SYNTHETIC = {
    "constant": lambda: np.ones((16, 32, 3), np.float32),
    "black": lambda: np.zeros((16, 32, 3), np.float32),
    "one_texel": lambda: one_texel_map(8, 16, 3, 5, value=50.0, background=0.05),
    "smooth_random": smooth_random_map,
    "pole_sun": lambda: one_texel_map(32, 64, 0, 10, value=1e4, background=0.2),
    "south_pole_sun": lambda: one_texel_map(32, 64, 31, 40, value=1e4, background=0.2),
    "seam_sun": lambda: (
        one_texel_map(32, 64, 14, 0, value=1e4, background=0.2) + one_texel_map(32, 64, 17, 63, value=1e4)
    ),
    "default_sky": lambda: make_default_environment().image,
}
HDRIS = ("forest", "city", "interior")
FRAMES = ("aligned", "rotated")
# Every chi-square test in this file, for the Sidak correction (family-wise alpha = 1%).
POOL_CASES = ("seam_sun", "smooth_random")
N_CHI2 = (len(SYNTHETIC) + len(HDRIS)) * len(FRAMES) + 1 + len(POOL_CASES)
ALPHA = sidak_alpha(0.01, N_CHI2)


def _environment(name, hdri_dir=None) -> Environment:
    if name in SYNTHETIC:
        return Environment(image=SYNTHETIC[name](), name=name)
    return load_environment(hdri_dir / f"{name}.exr")


def _chi2_case(env: Environment, frame: str, seed: int):
    if frame == "rotated":
        env = Environment(env.image, env.scale, random_rotation(seed), env.name)
    tables = em.build_env_tables(env)
    rng = np.random.default_rng(seed)
    dirs, radiance, pdf = eb.sample_env(tables, rng.random((N_SAMPLES, 2)))
    assert np.all(np.isfinite(dirs)) and np.all(np.isfinite(radiance)) and np.all(np.isfinite(pdf))
    assert np.all(pdf > 0.0), "a sampled direction must have positive pdf"
    np.testing.assert_allclose(np.linalg.norm(dirs, axis=1), 1.0, atol=1e-5)
    rot = tables.world_from_dome
    dome = dirs.astype(np.float64) @ rot  # rows: R^T d
    result = chi2_directions(to_test(dome), exact_cell_pdf(tables), N_SAMPLES)
    return tables, dirs, radiance, pdf, result


@pytest.mark.parametrize("frame", FRAMES)
@pytest.mark.parametrize("name", list(SYNTHETIC))
def test_chi2_synthetic(name, frame):
    env = _environment(name)
    tables, dirs, radiance, pdf, result = _chi2_case(env, frame, seed=zlib.crc32(f"{name}/{frame}".encode()) % 1000)
    assert abs(result.pdf_integral - 1.0) < 1e-6, result.pdf_integral
    assert result.passed(ALPHA), f"{name}/{frame}: {result.message}"
    # The sample's pdf and radiance are what env_pdf / env_radiance say for its direction.
    rad2, pdf2 = eb.env_eval_numpy(tables, dirs)
    assert np.mean(pdf2 != pdf) < 1e-4 and np.mean(np.any(rad2 != radiance, axis=1)) < 1e-4


@pytest.mark.parametrize("frame", FRAMES)
@pytest.mark.parametrize("name", HDRIS)
def test_chi2_hdri(hdri_dir, name, frame):
    env = _environment(name, hdri_dir)
    tables, dirs, radiance, pdf, result = _chi2_case(env, frame, seed=zlib.crc32(f"{name}/{frame}".encode()) % 1000)
    # The real files hold a few tiny negative texels (compression ringing), clamped with a warning.
    assert all("0 NaN/Inf" in w for w in tables.warnings)
    assert result.passed(ALPHA), f"{name}/{frame}: {result.message}"
    pdf2 = eb.env_pdf_numpy(tables, dirs)
    assert np.mean(pdf2 != pdf) < 1e-4


def test_chi2_kernel_pdf_general_frame():
    """Bin directly against the kernel's env_pdf (midpoint rule) for a smooth map under a rotated dome."""
    env = Environment(smooth_random_map(16, 32, seed=7), world_from_dome=random_rotation(11), name="smooth")
    tables = em.build_env_tables(env)
    rng = np.random.default_rng(5)
    dirs, _, _ = eb.sample_env(tables, rng.random((N_SAMPLES, 2)))
    result = chi2_directions(dirs, lambda d: eb.env_pdf_numpy(tables, d), N_SAMPLES, sub=16)
    assert abs(result.pdf_integral - 1.0) < 5e-3
    assert result.passed(ALPHA), result.message


# ------------------------------------------------------------------------------------------
# pdf and estimator
# ------------------------------------------------------------------------------------------


def _sphere_grid(n_phi, n_cos):
    """Midpoint quadrature on (phi, cos theta): directions and the weight (solid angle) of each."""
    phi = (np.arange(n_phi) + 0.5) / n_phi * 2 * np.pi
    c = (np.arange(n_cos) + 0.5) / n_cos * 2 - 1
    pp, cc = np.meshgrid(phi, c, indexing="ij")
    s = np.sqrt(1 - cc * cc)
    d = np.stack([s * np.cos(pp), s * np.sin(pp), cc], -1).reshape(-1, 3)
    return d, 4 * np.pi / (n_phi * n_cos)


@pytest.mark.parametrize("name", ["smooth_random", "one_texel", "seam_sun", "black"])
def test_pdf_integrates_to_one(name):
    """Quadrature of env_pdf over world directions (rotated dome: the grid does not follow the texels)."""
    env = Environment(SYNTHETIC[name](), world_from_dome=random_rotation(2), name=name)
    tables = em.build_env_tables(env)
    d, dw = _sphere_grid(1600, 800)
    integral = float(eb.env_pdf_numpy(tables, d).astype(np.float64).sum() * dw)
    assert abs(integral - 1.0) < 5e-3, integral


@pytest.mark.parametrize("name", ["pole_sun", "south_pole_sun", "one_texel"])
def test_pdf_integrates_to_one_on_dome_grid(name):
    """The same on sub-cells nested in the texels (exact solid angles), which resolves a sun in a pole row."""
    img = SYNTHETIC[name]()
    h, w = img.shape[:2]
    k = 4
    u = (np.arange(w * k) + 0.5) / (w * k)
    theta_edges = np.pi * np.arange(h * k + 1) / (h * k)
    v = (np.arange(h * k) + 0.5) / (h * k)
    omega = 2 * np.pi / (w * k) * (np.cos(theta_edges[:-1]) - np.cos(theta_edges[1:]))
    uu, vv = np.meshgrid(u, v)
    tables = em.build_env_tables(Environment(img, name=name))
    p = eb.env_pdf_numpy(tables, spec_dir(uu, vv).reshape(-1, 3)).reshape(h * k, w * k)
    integral = float((p * omega[:, None]).sum())
    assert abs(integral - 1.0) < 1e-5, integral


def test_pdf_matches_spec_pdf():
    """env_pdf equals an independent float64 NumPy pdf (USD convention) at random directions."""
    rot = rotation((1, 2, 3), 40)
    img = smooth_random_map()
    tables = em.build_env_tables(Environment(img, world_from_dome=rot))
    rng = np.random.default_rng(1)
    d = rng.normal(size=(20000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    got = eb.env_pdf_numpy(tables, d)
    want = spec_pdf(img, d @ rot[:3, :3])
    close = np.isclose(got, want, rtol=1e-4)
    assert close.mean() > 0.999, close.mean()  # only float rounding on texel edges may differ


def test_radiance_over_pdf_constant_for_one_texel():
    """All other texels black: every sample lands in the texel, with L / pdf = its power exactly."""
    img = one_texel_map(16, 32, 5, 7, value=3.0)
    img[5, 7] = (3.0, 2.0, 1.0)
    tables = em.build_env_tables(Environment(img, scale=(2.0, 1.0, 0.5), world_from_dome=rotation((0, 1, 0), 30)))
    rng = np.random.default_rng(0)
    dirs, radiance, pdf = eb.sample_env(tables, rng.random((50000, 2)))
    ratio = radiance / pdf[:, None]
    power = tables.radiance_integral
    np.testing.assert_allclose(power, np.array([6.0, 2.0, 0.5]) * tables.texel_solid_angle[5], rtol=1e-12)
    np.testing.assert_allclose(ratio, np.broadcast_to(power, ratio.shape), rtol=2e-5)
    # Every sample lies in texel (5, 7) of the dome frame.
    u, v = spec_uv(dirs.astype(np.float64) @ tables.world_from_dome)
    assert np.all(np.floor(v * 16) == 5) and np.all(np.floor(u * 32) == 7)
    # Outside the texel the pdf is 0.
    d, _ = _sphere_grid(64, 32)
    p = eb.env_pdf_numpy(tables, d)
    lum = eb.env_radiance_numpy(tables, d) @ LUM
    assert np.all((p > 0) == (lum > 0))


@pytest.mark.parametrize("name", ["smooth_random", "seam_sun", "default_sky"])
def test_estimator_mean_is_integral(name):
    """E[L / pdf] over env samples equals the integral of L (brute-force quadrature of env_radiance)."""
    env = Environment(SYNTHETIC[name](), world_from_dome=random_rotation(4), name=name)
    tables = em.build_env_tables(env)
    d, dw = _sphere_grid(2048, 1024)
    quad = eb.env_radiance_numpy(tables, d).astype(np.float64).sum(axis=0) * dw
    np.testing.assert_allclose(tables.radiance_integral, quad, rtol=5e-3)
    rng = np.random.default_rng(9)
    n = 400_000
    _, radiance, pdf = eb.sample_env(tables, rng.random((n, 2)))
    est = radiance.astype(np.float64) / pdf[:, None]
    mean = est.mean(axis=0)
    err = est.std(axis=0) / math.sqrt(n)
    assert np.all(np.abs(mean - tables.radiance_integral) < 5 * err + 1e-4 * tables.radiance_integral), (
        mean,
        tables.radiance_integral,
        err,
    )


def test_seed_pdf_would_fail():
    """The seed's pdf (p_uv * sin(theta) / (4 pi)) gives E[L/p] far from the integral: the check has teeth."""
    tables = em.build_env_tables(Environment(smooth_random_map()))
    rng = np.random.default_rng(2)
    dirs, radiance, pdf = eb.sample_env(tables, rng.random((100000, 2)))
    _, v = spec_uv(dirs)
    sin_t = np.sin(np.pi * v)
    p_uv = pdf * 2 * np.pi**2 * sin_t
    seed_pdf = p_uv * sin_t / (4 * np.pi)
    seed_mean = (radiance @ LUM / seed_pdf).mean()
    true = tables.radiance_integral @ LUM
    assert abs(seed_mean / true - 1) > 0.5
    assert abs((radiance @ LUM / pdf).mean() / true - 1) < 0.01


def test_all_black_map_is_uniform():
    tables = em.build_env_tables(Environment(np.zeros((8, 16, 3), np.float32), name="night"))
    assert tables.uniform
    rng = np.random.default_rng(0)
    dirs, radiance, pdf = eb.sample_env(tables, rng.random((10000, 2)))
    np.testing.assert_allclose(pdf, 1.0 / (4 * np.pi), rtol=1e-5)
    assert np.all(radiance == 0.0) and np.all(np.isfinite(dirs))
    d, _ = _sphere_grid(32, 16)
    np.testing.assert_allclose(eb.env_pdf_numpy(tables, d), 1.0 / (4 * np.pi), rtol=1e-5)


def test_widest_supported_map_samples_its_last_column_and_wider_is_refused():
    """The device guide table holds column indices in 16 bits: 65536 columns work, one more is an error."""
    w = 65536
    img = np.zeros((1, w, 3), dtype=np.float32)
    img[0, -1] = 1.0  # all the light in the last column
    dirs, _, pdf = eb.sample_env(em.build_env_tables(Environment(image=img)), np.array([[0.3, 0.9], [0.7, 0.1]]))
    u = (0.5 - np.arctan2(dirs[:, 0], dirs[:, 2]) / (2 * np.pi)) % 1.0
    assert np.all(u >= (w - 1) / w - 1e-6) and np.all(pdf > 0)
    with pytest.raises(ValueError, match="65536"):
        em.upload_env(em.build_env_tables(Environment(image=np.ones((1, w + 1, 3), dtype=np.float32))), "cpu")


@pytest.mark.parametrize("name", POOL_CASES)
def test_chi2_light_pool(name):
    """The renderer's per-pass light pool holds env_sample draws at the points of a scrambled net: the entries of
    pools with different seeds, together, pass the chi-square test against the pdf (under a rotated dome), and each
    entry's pdf and radiance are what env_eval gives for its direction."""
    env = Environment(SYNTHETIC[name](), world_from_dome=random_rotation(17), name=name)
    tables = em.build_env_tables(env)
    n_pools = -(-N_SAMPLES // em.LIGHT_POOL_SIZE)
    pools = [eb.light_pool_numpy(eb.light_pool(tables, seed)) for seed in range(n_pools)]
    dirs = np.concatenate([p[0] for p in pools])
    radiance = np.concatenate([p[1] for p in pools])
    pdf = np.concatenate([p[2] for p in pools])
    assert len(dirs) >= N_SAMPLES and np.all(pdf > 0.0)
    dome = dirs.astype(np.float64) @ tables.world_from_dome  # rows: R^T d
    result = chi2_directions(to_test(dome), exact_cell_pdf(tables), len(dirs))
    assert result.passed(ALPHA), f"pool {name}: {result.message}"
    rad2, pdf2 = eb.env_eval_numpy(tables, dirs)
    assert np.mean(pdf2 != pdf) < 1e-4 and np.mean(np.any(rad2 != radiance, axis=1)) < 1e-4


def test_pooled_sample_picks_the_entry_of_the_cell_at_u():
    """pooled_sample(u) returns the entry of the grid cell holding u unchanged, for u at cell centres and at the
    square's corners, so a uniform u picks each entry with probability 1 / K."""
    tables = em.build_env_tables(Environment(smooth_random_map(), name="smooth"))
    size = 256
    ny = em.POOL_CELLS_Y
    nx = size // ny
    pool = eb.light_pool(tables, seed=3, size=size)
    entries = eb.light_pool_numpy(pool)
    gx, gy = np.meshgrid((np.arange(nx) + 0.5) / nx, (np.arange(ny) + 0.5) / ny, indexing="ij")
    top = np.nextafter(np.float32(1.0), np.float32(0.0))
    u = np.concatenate([np.stack([gx.ravel(), gy.ravel()], axis=1), [[0.0, 0.0], [top, top], [0.0, top]]])
    got = eb.pooled_sample_numpy(pool, u)
    uf = u.astype(np.float32)
    k = np.minimum((uf[:, 0] * nx).astype(int), nx - 1) * ny + np.minimum((uf[:, 1] * ny).astype(int), ny - 1)
    for g, e in zip(got, entries, strict=True):
        np.testing.assert_array_equal(g, e[k])
    assert len(set(map(tuple, entries[0]))) == size  # the draws differ


@pytest.mark.parametrize("size", [64, 1024, em.LIGHT_POOL_SIZE])
def test_light_pool_holds_one_net_point_per_cell(size):
    """Each pool entry is env_sample at the one point of the pass's scrambled Sobol net in its cell: the net's
    points fall one per cell (none missing, none written twice), and the entries equal env_sample there."""
    from warp_ibl.testing.sampler_batch import sobol_batch

    tables = em.build_env_tables(Environment(smooth_random_map(), name="smooth"))
    seed = 11
    points = sobol_batch(seed, 0, 0, np.arange(size))
    ny = em.POOL_CELLS_Y
    nx = size // ny
    cells = np.minimum((points[:, 0] * nx).astype(int), nx - 1) * ny + np.minimum(
        (points[:, 1] * ny).astype(int), ny - 1
    )
    assert np.array_equal(np.sort(cells), np.arange(size))
    dirs, radiance, pdf = eb.sample_env(tables, points)
    got = eb.light_pool_numpy(eb.light_pool(tables, seed=seed, size=size))
    np.testing.assert_array_equal(got[0][cells], dirs)
    np.testing.assert_array_equal(got[2][cells], pdf)


@pytest.mark.parametrize("size", [64, em.LIGHT_POOL_SIZE])
def test_two_step_pool_fill_is_fill_light_pool(size):
    """The renderer's fill (net points stored by cell, then sampled cell after cell, each step split in parts)
    makes fill_light_pool's pool bit for bit."""
    import warp as wp

    tables = em.build_env_tables(Environment(smooth_random_map(64, 128), world_from_dome=random_rotation(5)))
    data = em.upload_env(tables, "cpu")
    seed = 29
    points = wp.empty(size, dtype=wp.vec2, device="cpu")
    pool = wp.empty(2 * size, dtype=wp.vec4, device="cpu")
    half = size // 2  # in two parts, as the renderer's threads share the work
    for start in (half, 0):
        wp.launch(em.pool_points, dim=half, inputs=[seed, start, points], device="cpu")
    for start in (0, half):
        wp.launch(em.fill_pool_cells, dim=half, inputs=[data, start, points, pool], device="cpu")
    np.testing.assert_array_equal(pool.numpy(), eb.light_pool(data, seed, size).numpy())


def test_sanitizes_bad_texels():
    img = smooth_random_map(8, 16)
    img[0, 0] = np.nan
    img[3, 4, 1] = np.inf
    img[5, 9] = (-1.0, 0.5, 0.5)
    img[7, 15, 2] = -np.inf
    tables = em.build_env_tables(Environment(img, name="broken.exr"))
    assert len(tables.warnings) == 1
    assert "4 texel" in tables.warnings[0] and "broken.exr" in tables.warnings[0]
    assert np.all(np.isfinite(tables.radiance)) and np.all(tables.radiance >= 0)
    assert np.all(np.isfinite(tables.pdf)) and np.all(tables.pdf >= 0)
    assert np.all(tables.radiance[0, 0] == 0.0) and tables.radiance[3, 4, 1] == 0.0
    assert tables.radiance[3, 4, 0] == img[3, 4, 0]  # the good channels of a texel are kept
    rng = np.random.default_rng(0)
    out = eb.sample_env(tables, rng.random((10000, 2)))
    assert all(np.all(np.isfinite(a)) for a in out)
    # Clean input gives no warning.
    assert not em.build_env_tables(Environment(smooth_random_map(8, 16))).warnings


def test_degenerate_inputs_are_finite():
    """Poles, the seam, zero and non-unit vectors, extreme u: finite values, the right texel."""
    img = np.arange(4 * 8 * 3, dtype=np.float32).reshape(4, 8, 3) + 1
    tables = em.build_env_tables(Environment(img))
    d = np.array(
        [[0, 1, 0], [0, -1, 0], [0, 0, -1], [-0.0, 0, -1], [0, 0, 0], [1e-30, 1e-30, -1e-30], [3, 0, 0], [1e-8, 1, 0]],
        np.float32,
    )
    rad = eb.env_radiance_numpy(tables, d)
    pdf = eb.env_pdf_numpy(tables, d)
    assert np.all(np.isfinite(rad)) and np.all(np.isfinite(pdf)) and np.all(pdf > 0)
    assert rad[0, 0] == img[0, 4, 0]  # +Y: top row (atan2(0, 0) = 0 -> u = 0.5)
    assert rad[1, 0] == img[3, 4, 0]  # -Y: bottom row
    assert rad[2, 0] == img[2, 0, 0] and rad[3, 0] == img[2, 0, 0]  # -Z is u = 0 (either zero sign)
    assert rad[6, 0] == img[2, 2, 0]  # +X (non-unit) is u = 0.25
    u = np.array([[0, 0], [0.99999994, 0.99999994], [1.0, 1.0], [0.5, 0.0], [0.0, 0.99999994]], np.float32)
    out = eb.sample_env(tables, u)
    assert all(np.all(np.isfinite(a)) for a in out) and np.all(out[2] > 0)
    np.testing.assert_allclose(np.linalg.norm(out[0], axis=1), 1.0, atol=1e-5)


def test_nan_direction_is_finite():
    tables = em.build_env_tables(Environment(smooth_random_map(8, 16)))
    d = np.array([[np.nan, 0, 1], [np.inf, 0, 0], [np.nan, np.nan, np.nan]], np.float32)
    assert np.all(np.isfinite(eb.env_radiance_numpy(tables, d)))
    assert np.all(np.isfinite(eb.env_pdf_numpy(tables, d)))


# ------------------------------------------------------------------------------------------
# Orientation (USD spec) and dome transform
# ------------------------------------------------------------------------------------------


def _bright_dir(tables, n=(96, 48)):
    d, _ = _sphere_grid(*n)
    lum = eb.env_radiance_numpy(tables, d) @ LUM
    return d[lum > 0]


def test_orientation_usd_spec():
    """A bright texel centred on u = 0.25, v = 0.5 is seen towards +X, and only there."""
    img = one_texel_map(3, 6, 1, 1, value=1.0)  # texel (1, 1) covers u in [1/6, 2/6), v in [1/3, 2/3)
    tables = em.build_env_tables(Environment(img))
    axes = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], np.float32)
    lum = eb.env_radiance_numpy(tables, axes) @ LUM
    assert lum[0] > 0 and np.all(lum[1:] == 0)
    # Sampling goes there too.
    dirs, _, _ = eb.sample_env(tables, np.random.default_rng(0).random((1000, 2)))
    assert np.all(dirs[:, 0] > 0.5)
    # The other cardinal points: u = 0 at -Z, u = 0.5 at +Z, v = 0 at +Y.
    for u, v, axis in [
        (0.01, 0.5, [0, 0, -1]),
        (0.51, 0.5, [0, 0, 1]),
        (0.76, 0.5, [-1, 0, 0]),
        (0.5, 0.1, [0.0, 0.951, 0.309]),
    ]:
        h, w = 64, 128
        t = em.build_env_tables(Environment(one_texel_map(h, w, int(v * h), int(u * w))))
        got = _bright_dir(t, (512, 256)).mean(axis=0)
        assert np.dot(got / np.linalg.norm(got), axis) > 0.99, (u, v, got)


def test_dome_rotation_moves_the_light():
    """world_from_dome = 90 deg about +Y (right-handed) carries the dome's +X to world -Z."""
    img = one_texel_map(3, 6, 1, 1, value=1.0)
    axes = np.array([[1, 0, 0], [-1, 0, 0], [0, 0, 1], [0, 0, -1]], np.float32)
    m = rotation((0, 1, 0), 90)
    np.testing.assert_allclose(m[:3, :3] @ [1, 0, 0], [0, 0, -1], atol=1e-12)
    tables = em.build_env_tables(Environment(img, world_from_dome=m))
    lum = eb.env_radiance_numpy(tables, axes) @ LUM
    assert lum[3] > 0 and lum[0] == 0 and lum[1] == 0 and lum[2] == 0
    dirs, _, _ = eb.sample_env(tables, np.random.default_rng(0).random((1000, 2)))
    assert np.all(dirs[:, 2] < -0.5)
    # Scale and translation in the dome's matrix do not change directions.
    m2 = m @ np.diag([3.0, 3.0, 3.0, 1.0])
    m2[:3, 3] = (10, -4, 2)
    tables2 = em.build_env_tables(Environment(img, world_from_dome=m2))
    np.testing.assert_allclose(tables2.world_from_dome, m[:3, :3], atol=1e-12)


def test_scale_applies():
    img = smooth_random_map(8, 16)
    base = em.build_env_tables(Environment(img))
    scaled = em.build_env_tables(Environment(img, scale=(2.0, 3.0, 0.5)))
    d = np.random.default_rng(0).normal(size=(100, 3))
    np.testing.assert_allclose(
        eb.env_radiance_numpy(scaled, d), eb.env_radiance_numpy(base, d) * [2.0, 3.0, 0.5], rtol=1e-6
    )


def test_upload_to_device_and_struct_input():
    import warp as wp

    tables = em.build_env_tables(Environment(smooth_random_map(8, 16)))
    data = em.upload_env(tables, wp.get_device("cpu"))
    u = np.random.default_rng(0).random((100, 2))
    a = eb.sample_env(tables, u)
    b = eb.sample_env(data, u)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)


# ------------------------------------------------------------------------------------------
# Default environment and files
# ------------------------------------------------------------------------------------------


def test_default_environment():
    env = make_default_environment()
    assert env is make_default_environment()  # cached
    img = env.image
    assert img.shape == (256, 512, 3) and img.dtype == np.float32 and np.all(np.isfinite(img)) and img.min() > 0
    fresh = _default_image.__wrapped__(512, 256)
    np.testing.assert_array_equal(fresh, img)  # deterministic
    lum = img.astype(np.float64) @ LUM
    sun = lum > 100.0
    assert 1 <= sun.sum() <= 30  # a few texels
    peak_over_mean = lum.max() / lum[~sun].mean()
    assert 3e3 < peak_over_mean < 3e4, peak_over_mean
    sky = lum[:128][~sun[:128]]
    assert 0.4 < np.median(sky) < 1.2
    assert lum[128:].mean() < 0.5 * sky.mean()  # darker ground
    # The sun is where sun_direction() says, at ~35 deg elevation between +X and -Z.
    tables = em.build_env_tables(env)
    s = sun_direction()
    assert eb.env_radiance_numpy(tables, s[None]) @ LUM == lum.max()
    assert s[0] > 0 and s[2] < 0 and abs(math.degrees(math.asin(s[1])) - 35) < 1
    # Horizontal irradiance: sun ~3x sky.
    h = img.shape[0]
    cos_up = np.maximum(np.cos(np.pi * (np.arange(h) + 0.5) / h), 0)[:, None]
    e = lum * cos_up * tables.texel_solid_angle[:, None]
    assert 2.5 < e[sun].sum() / e[~sun].sum() < 3.5


def test_load_environment(tmp_path):
    img = smooth_random_map(8, 16)
    path = tmp_path / "sky.exr"
    write_exr(path, img)
    env = load_environment(path)
    assert env.name == "sky" and env.image.shape == (8, 16, 3)
    np.testing.assert_allclose(env.image, img, rtol=1e-3)  # half-float file
    assert load_environment(path, name="x").name == "x"
