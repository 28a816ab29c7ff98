"""Choosing one light per NEE sample in O(1): Walker's alias table over the lights' estimated power.

The selection pmf is a defensive mixture, half proportional to power and half uniform over the lights that
emit (``selection_weights``): power estimates of lights at infinity scale with the scene's size (a large
ground plane makes the sun look a thousand times stronger than a lamp), and the uniform half keeps every
light's probability at least 1 / (2 N), so NEE alone never starves a light.

``build_alias(weights)`` (host, float64) gives per slot a probability ``prob[k]`` of keeping slot k and an
``alias[k]`` to take otherwise (Vose's construction); ``pick(u)`` reads one slot. The pmf of light i is
``weights[i] / sum``; it is stored as ``pmf`` so MIS can weigh a light found by a BSDF ray with the very
probability NEE had of choosing it. Lights of zero weight are never picked (and have pmf 0). A set whose
weights are all zero falls back to uniform selection.
"""

from __future__ import annotations

import numpy as np
import warp as wp

UNIFORM_SHARE = 0.5


def selection_weights(powers) -> np.ndarray:
    """The mixture of the module docstring; lights of zero power keep weight 0."""
    p = np.asarray(powers, dtype=np.float64)
    p = np.where(np.isfinite(p) & (p > 0.0), p, 0.0)
    emitting = p > 0.0
    if not emitting.any():
        return p
    return (1.0 - UNIFORM_SHARE) * p / p.sum() + UNIFORM_SHARE * emitting / emitting.sum()


def build_alias(weights) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(pmf, prob, alias) for non-negative ``weights`` (float32, float32, int32)."""
    w = np.asarray(weights, dtype=np.float64)
    w = np.where(np.isfinite(w) & (w > 0.0), w, 0.0)
    n = len(w)
    if n == 0:
        raise ValueError("no lights to choose from")
    if not w.sum() > 0.0:
        w = np.ones(n)
    pmf = w / w.sum()
    scaled = pmf * n
    prob = np.ones(n)
    alias = np.arange(n)
    small = [i for i in range(n) if scaled[i] < 1.0]
    large = [i for i in range(n) if scaled[i] >= 1.0]
    while small and large:
        s, g = small.pop(), large.pop()
        prob[s] = scaled[s]
        alias[s] = g
        scaled[g] -= 1.0 - scaled[s]
        (small if scaled[g] < 1.0 else large).append(g)
    for i in small + large:  # what is left is 1 up to rounding
        prob[i] = 1.0
    prob[pmf == 0.0] = 0.0  # a zero-weight slot always hands over to its alias
    return pmf.astype(np.float32), prob.astype(np.float32), alias.astype(np.int32)


@wp.func
def alias_pick(prob: wp.array(dtype=float), alias: wp.array(dtype=wp.int32), u: float) -> int:
    """Slot k = floor(u n); keep it with probability prob[k] (the fraction of u n decides), else its alias."""
    n = prob.shape[0]
    x = u * float(n)
    k = wp.clamp(int(x), 0, n - 1)
    if x - float(k) < prob[k]:
        return k
    return alias[k]
