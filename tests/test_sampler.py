"""The ``sobol`` sampler (warp_ibl/renderer/sobol.py): stratification, uniformity of every dimension pair,
independence between pairs and pixels, determinism by seed.

The truths are the definition of a (0, m, 2)-net (every elementary interval of area 2^-m holds exactly one of
2^m points) and the uniform distribution (chi-square)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from warp_ibl.runtime import init_warp
from warp_ibl.testing.sampler_batch import sobol_batch, sobol_dim1_batch


@pytest.fixture(scope="module", autouse=True)
def _warp():
    init_warp()


def elementary_interval_counts(points: np.ndarray, a: int, b: int) -> np.ndarray:
    """Points per cell of the 2^a x 2^b grid."""
    i = np.minimum((points[:, 0] * 2**a).astype(np.int64), 2**a - 1)
    j = np.minimum((points[:, 1] * 2**b).astype(np.int64), 2**b - 1)
    return np.bincount(i * 2**b + j, minlength=2 ** (a + b))


def test_dimension_1_is_the_pascal_matrix_applied_to_every_index_bit():
    """The closed form against the definition: the XOR of the direction numbers v_0 = 1, v_k = v_{k-1} ^
    (v_{k-1} << 1) (bit-reversed) over the set bits of the index, for indices that use all 32 bits (the
    shuffled indices do)."""
    rng = np.random.default_rng(11)
    index = np.concatenate([np.arange(64), rng.integers(0, 2**32, 4000), [2**32 - 1, 2**31]]).astype(np.uint64)
    v = np.zeros(32, np.uint64)
    v[0] = 1
    for k in range(1, 32):
        v[k] = (v[k - 1] ^ (v[k - 1] << np.uint64(1))) & np.uint64(0xFFFFFFFF)
    expected = np.zeros_like(index)
    for k in range(32):
        expected ^= np.where((index >> np.uint64(k)) & np.uint64(1), v[k], np.uint64(0))
    np.testing.assert_array_equal(sobol_dim1_batch(index.astype(np.uint32)), expected.astype(np.uint32))


@pytest.mark.parametrize("pixel,pair", [(0, 0), (12345, 1), (7, 9), (2**20 + 3, 40)])
def test_every_power_of_two_block_is_a_0_m_2_net(pixel, pair):
    """The first 2^m points, and each later aligned block of 2^m, stratify every elementary interval shape."""
    pts = sobol_batch(3, pixel, pair, np.arange(512))
    for m in range(1, 9):
        for start in (0, 2**m) if 2 ** (m + 1) <= 512 else (0,):
            block = pts[start : start + 2**m]
            for a in range(m + 1):
                counts = elementary_interval_counts(block, a, m - a)
                assert counts.min() == 1 and counts.max() == 1, (m, start, a)


def test_points_lie_in_the_unit_square():
    pts = sobol_batch(0, np.arange(4096)[:, None], np.arange(8)[None, :], 2**31 - 1)
    assert pts.min() >= 0.0 and pts.max() < 1.0


@pytest.mark.parametrize("index", [0, 1, 6, 1000])
def test_each_pair_is_uniform_over_pixels(index):
    """Scrambling makes a fixed sample index uniform over pixels, for every dimension pair (chi-square)."""
    for pair in (0, 1, 5, 31):
        pts = sobol_batch(11, np.arange(16384), pair, index)
        counts = elementary_interval_counts(pts, 4, 4)
        p = stats.chisquare(counts).pvalue
        assert p > 1e-4, (pair, index, p)


def test_pairs_and_pixels_are_uncorrelated():
    """Two dimension pairs of one pixel (padding), and one pair of neighbouring pixels, are independent:
    correlations over 1024 indices stay within 4.5 standard errors of 0."""
    n = 1024
    idx = np.arange(n)
    limit = 4.5 / np.sqrt(n)
    a = sobol_batch(5, 77, 2, idx)
    for other in (sobol_batch(5, 77, 3, idx), sobol_batch(5, 78, 2, idx), sobol_batch(6, 77, 2, idx)):
        for u in range(2):
            for v in range(2):
                r = np.corrcoef(a[:, u], other[:, v])[0, 1]
                assert abs(r) < limit, (u, v, r)
    # The two coordinates of one pair are not correlated either (the Sobol construction, scrambled).
    assert abs(np.corrcoef(a[:, 0], a[:, 1])[0, 1]) < limit


def test_deterministic_by_seed():
    idx = np.arange(64)
    np.testing.assert_array_equal(sobol_batch(9, 4, 2, idx), sobol_batch(9, 4, 2, idx))
    assert not np.allclose(sobol_batch(9, 4, 2, idx), sobol_batch(10, 4, 2, idx))


def test_the_mean_over_seeds_is_the_centre():
    """Unbiased: averaged over pixel scrambles, every sample index has mean 1/2 in both coordinates."""
    for index in (0, 3, 17):
        pts = sobol_batch(0, np.arange(20000), 4, index)
        assert np.abs(pts.mean(axis=0) - 0.5).max() < 4.5 * np.sqrt(1 / 12 / 20000)
