"""Which light pool a render takes (renderer.passes.pool_size) and the map's sampling footprint it is chosen by."""

import numpy as np
from scenes import sphere_scene, sun_env

import warp_ibl.renderer.passes as renderer
from warp_ibl.lights.envmap import CACHE_LINE, LIGHT_POOL_SIZE, build_env_tables, sampling_footprint
from warp_ibl.renderer.passes import (
    POOL_MIN_FOOTPRINT,
    POOL_MIN_PIXELS,
    PassRunner,
    PreparedScene,
    RenderSettings,
    pool_size,
    render_prepared,
)
from warp_ibl.scene.description import Environment


def spread_env(h=128, w=256) -> Environment:
    """A smooth map with no bright spot: env_sample's draws spread over all of its 0.5 MB of texels."""
    v, u = np.meshgrid((np.arange(h) + 0.5) / h, (np.arange(w) + 0.5) / w, indexing="ij")
    lum = 1.0 + 0.5 * np.sin(6 * np.pi * u) * np.cos(3 * np.pi * v)
    return Environment(image=np.repeat(lum[..., None], 3, axis=2).astype(np.float32), name="spread")


def test_sampling_footprint_counts_the_lines_that_hold_most_of_the_probability():
    one = build_env_tables(sun_env(0.3, 0.6, w=256, h=128))
    assert one.sampling_footprint == CACHE_LINE  # all of it in the sun texel's line
    spread = build_env_tables(spread_env())
    lines = 128 * 257 * 16 / CACHE_LINE
    # 90% of the probability, less than 90% of the lines: rows near the poles hold little (sin theta)
    assert 0.6 * lines * CACHE_LINE < spread.sampling_footprint < 0.9 * lines * CACHE_LINE
    assert spread.sampling_footprint >= POOL_MIN_FOOTPRINT
    pmf = np.zeros((4, 8))
    pmf[0, :4] = 0.25  # one line (texels 0-3 of row 0)
    assert sampling_footprint(pmf) == CACHE_LINE
    pmf[:] = 0.0
    pmf[1, 3:5] = 0.5  # row 1 starts at texel 9 (W + 1 a row): texels 12 and 13 share line 3
    assert sampling_footprint(pmf) == CACHE_LINE
    pmf[1, 3:5] = 0.0
    pmf[1, 2:4] = 0.5  # texels 11 and 12: two lines
    assert sampling_footprint(pmf) == 2 * CACHE_LINE


def test_pool_size_rules():
    assert pool_size(POOL_MIN_PIXELS, 0) == LIGHT_POOL_SIZE
    assert pool_size(POOL_MIN_PIXELS - 1, POOL_MIN_FOOTPRINT) == LIGHT_POOL_SIZE
    assert pool_size(POOL_MIN_PIXELS - 1, POOL_MIN_FOOTPRINT - 1) == 0  # the draws stay in cache: direct
    assert pool_size(POOL_MIN_PIXELS // 4 - 1, 1 << 30) == 0  # too few pixels to repay a fill


def test_small_images_under_a_spread_map_take_the_pool_and_the_same_estimate(monkeypatch):
    """96 x 96 px under a spread map: a pool; the image is the direct NEE's within noise, bit for bit the
    same at 1 and 2 threads; a concentrated map at the same size samples directly."""
    scene = sphere_scene(spread_env(), albedo=(0.5, 0.5, 0.5))
    prepared = PreparedScene(scene, "cpu")
    settings = RenderSettings(width=96, height=96, spp=16, max_depth=3, seed=5, threads=1)
    runner = PassRunner(prepared, settings)
    assert runner.pooling and runner.pool_size == LIGHT_POOL_SIZE
    runner.close()
    pooled = render_prepared(prepared, settings).image
    two = render_prepared(prepared, RenderSettings(width=96, height=96, spp=16, max_depth=3, seed=5, threads=2))
    assert np.array_equal(pooled, two.image)
    monkeypatch.setattr(renderer, "POOL_MIN_FOOTPRINT", 1 << 40)
    runner = PassRunner(prepared, settings)
    assert not runner.pooling
    runner.close()
    direct = render_prepared(prepared, settings).image
    assert not np.array_equal(pooled, direct)
    assert abs(pooled.mean() / direct.mean() - 1.0) < 0.01, (pooled.mean(), direct.mean())
    monkeypatch.undo()
    concentrated = PreparedScene(sphere_scene(sun_env(0.3, 0.3, sky=0.2)), "cpu")
    runner = PassRunner(concentrated, settings)
    assert not runner.pooling
    runner.close()
