"""Adaptive sampling: passes stop, pixel by pixel, once a pixel's estimated error is below a threshold.

``RenderSettings(noise_threshold=t)`` (``--noise-threshold T``). Every pixel takes at least ``adaptive_min_spp``
samples. After each block of ``PASS_BLOCK`` passes a pixel whose relative standard error

    e = sqrt(Var[mean] / (mean^2 + ERROR_FLOOR)),  the largest of the three channels,

is at most ``t`` leaves the render for good; the render ends when no pixel is left (or at ``spp`` or the time
limit, whichever comes first). ``Var[mean]`` is the i.i.d. estimate s^2 / n from the sums of the samples and of
their squares (the variance AOV's): under the Sobol sampler it is an upper bound of the true variance, so pixels
stop later than needed, never earlier. A pixel that stops keeps the first n passes (0 .. n - 1), so its Sobol
points stay whole nets.

Bias: the number of samples depends on the samples themselves, so the estimate is consistent (it converges as
``t`` -> 0) but not unbiased: a pixel whose first samples all missed a rare bright path (a caustic found once in
a thousand samples) looks converged and stops dark. ``adaptive_min_spp`` bounds how rare such a path may be
before it is missed. The default render (no threshold) is unaffected and compiles none of this.

The error's floor ERROR_FLOOR = 0.01 is the one of the relMSE the benchmarks report (Rousselle et al. 2011,
as Mitsuba's and pbrt's tools use): near-black pixels are judged by absolute rather than relative error, so
they do not sample for ever.
"""

from __future__ import annotations

import numpy as np

ERROR_FLOOR = 0.01
DEFAULT_MIN_SPP = 32  # two blocks: a pixel's first decision rests on at least 32 samples


def relative_error(total: np.ndarray, squares: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Per pixel, the relative standard error of the mean (largest channel) from the sums of ``counts`` samples
    (``total``) and of their squares (``squares``); +inf where fewer than 2 samples were taken."""
    n = counts.astype(np.float64)[..., None]
    safe_n = np.maximum(n, 2.0)
    mean = total / safe_n
    s2 = np.maximum(squares.astype(np.float64) - safe_n * mean * mean, 0.0) / (safe_n - 1.0)
    err = np.sqrt(s2 / safe_n / (mean * mean + ERROR_FLOOR)).max(axis=-1)
    return np.where(counts >= 2, err, np.inf)


class AdaptiveState:
    """Which pixels still take samples (``active``, uint8 on the host) and how many each has taken (``counts``)."""

    def __init__(self, width: int, height: int, threshold: float, min_spp: int):
        self.threshold, self.min_spp = float(threshold), int(min_spp)
        self.active = np.ones((height, width), dtype=np.int32)
        self.counts = np.zeros((height, width), dtype=np.int64)

    def add_passes(self, passes: int) -> None:
        """``passes`` passes ran with the current mask."""
        self.counts += passes * self.active

    def update(self, total: np.ndarray, squares: np.ndarray) -> bool:
        """Retire the pixels that reached the threshold; True when any pixel is still active."""
        err = relative_error(total, squares, self.counts)
        done = (self.counts >= self.min_spp) & (err <= self.threshold)
        self.active[done] = 0
        return bool(self.active.any())

    @property
    def converged_fraction(self) -> float:
        return 1.0 - float(self.active.mean())
