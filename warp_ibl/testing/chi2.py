"""Chi-square goodness-of-fit of sampled directions against their pdf (after Mitsuba's chi2.py).

Directions are binned on (phi, cos theta) cells, where the solid angle is uniform (d omega =
d phi d cos theta). The expected count of a cell is n times the pdf integrated over the cell with a
midpoint rule; cells expecting fewer than ``min_expected`` samples are pooled into one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import stats


@dataclass
class Chi2Result:
    p_value: float
    statistic: float
    dof: int
    pdf_integral: float  # integral of the pdf over the sphere (1 for a full sampler)
    sample_fraction: float  # fraction of samples that were valid (the sampler may fail, e.g. below horizon)
    message: str

    def passed(self, alpha: float) -> bool:
        return self.p_value >= alpha


def sidak_alpha(alpha: float, num_tests: int) -> float:
    """Per-test significance that keeps the family-wise error at ``alpha`` over ``num_tests`` tests."""
    return 1.0 - (1.0 - alpha) ** (1.0 / num_tests)


def _cell_coords(dirs: np.ndarray, res_phi: int, res_cos: int) -> tuple[np.ndarray, np.ndarray]:
    phi = np.arctan2(dirs[:, 1], dirs[:, 0]) % (2.0 * np.pi)
    cos_theta = np.clip(dirs[:, 2], -1.0, 1.0)
    i = np.minimum((phi / (2.0 * np.pi) * res_phi).astype(np.int64), res_phi - 1)
    j = np.minimum(((cos_theta + 1.0) * 0.5 * res_cos).astype(np.int64), res_cos - 1)
    return i, j


def chi2_directions(
    samples: np.ndarray,
    pdf,
    n_requested: int,
    res_phi: int = 40,
    res_cos: int = 20,
    sub: int = 6,
    min_expected: float = 5.0,
) -> Chi2Result:
    """Test direction samples against a solid-angle pdf.

    samples: (m, 3) unit vectors that the sampler produced (invalid samples already removed), with the
        pole along +Z of the test frame.
    pdf: callable mapping (k, 3) unit vectors to (k,) solid-angle densities.
    n_requested: how many samples were asked for (m <= n_requested; the missing ones failed).
    """
    samples = np.asarray(samples, dtype=np.float64)
    i, j = _cell_coords(samples, res_phi, res_cos)
    observed = np.zeros((res_phi, res_cos))
    np.add.at(observed, (i, j), 1.0)

    # Midpoint rule on a sub x sub grid inside each cell.
    fu = (np.arange(res_phi * sub) + 0.5) / (res_phi * sub)
    fv = (np.arange(res_cos * sub) + 0.5) / (res_cos * sub)
    phi = fu * 2.0 * np.pi
    cos_theta = fv * 2.0 - 1.0
    pp, cc = np.meshgrid(phi, cos_theta, indexing="ij")
    ss = np.sqrt(np.maximum(0.0, 1.0 - cc * cc))
    dirs = np.stack([ss * np.cos(pp), ss * np.sin(pp), cc], axis=-1).reshape(-1, 3)
    dens = np.asarray(pdf(dirs), dtype=np.float64).reshape(res_phi * sub, res_cos * sub)
    cell_area = (2.0 * np.pi / (res_phi * sub)) * (2.0 / (res_cos * sub))
    integral = dens.reshape(res_phi, sub, res_cos, sub).sum(axis=(1, 3)) * cell_area
    expected = integral * n_requested

    obs = observed.ravel()
    exp = expected.ravel()
    order = np.argsort(exp)
    obs, exp = obs[order], exp[order]
    small = exp < min_expected
    pooled_obs = obs[small].sum()
    pooled_exp = exp[small].sum()
    obs, exp = obs[~small], exp[~small]
    if pooled_exp > 0.0:
        obs = np.append(obs, pooled_obs)
        exp = np.append(exp, pooled_exp)
    elif pooled_obs > 0:
        return Chi2Result(
            0.0,
            np.inf,
            0,
            float(integral.sum()),
            len(samples) / n_requested,
            f"{pooled_obs:.0f} samples fell where the pdf is zero",
        )
    # Samples that failed count against the expectation only through the pdf's integral; compare
    # the valid samples' histogram with the pdf's (which then integrates to the success fraction).
    statistic = float(((obs - exp) ** 2 / exp).sum())
    dof = max(len(exp) - 1, 1)
    p_value = float(stats.chi2.sf(statistic, dof))
    return Chi2Result(
        p_value,
        statistic,
        dof,
        float(integral.sum()),
        len(samples) / n_requested,
        f"chi2={statistic:.1f} dof={dof} p={p_value:.3g}",
    )
