"""CSG operations on distances: hard and smooth (clamped polynomial smooth minimum), all 1-Lipschitz."""

import warp as wp


@wp.func
def smooth_min(p: float, q: float, k: float) -> float:
    """Polynomial smooth minimum of radius k (Quilez); k <= 0 is the hard minimum.

    ``h = clamp(0.5 - 0.5 (p - q) / k, 0, 1)`` is the weight of p, so the blend is ``lerp(q, p, h)`` minus
    ``k h (1 - h)`` (at most k/4, where p = q). The seed wrote ``lerp(p, q, h)``, which is a maximum, and
    left h unclamped, which sends the field to -infinity away from the blend. The gradient is
    ``h grad p + (1 - h) grad q``, so the result is 1-Lipschitz when p and q are. Where ``|p - q| >= k`` the
    clamped h is 0 or 1 and the blend term vanishes: the hard minimum is returned without the division.
    """
    d = p - q
    if k <= 0.0 or wp.abs(d) >= k:  # h clamps to 0 or 1 there: the blend is exactly the hard minimum
        return wp.min(p, q)
    h = 0.5 - 0.5 * d / k
    return q + d * h - k * h * (1.0 - h)


@wp.func
def op_union(a: float, b: float, k: float) -> float:
    return smooth_min(a, b, k)


@wp.func
def op_intersection(a: float, b: float, k: float) -> float:
    """max(a, b), smoothed: -smin(-a, -b). Never below the hard intersection."""
    return -smooth_min(-a, -b, k)


@wp.func
def op_subtraction(a: float, b: float, k: float) -> float:
    """a minus b = a intersected with the complement of b: -smin(-a, b)."""
    return -smooth_min(-a, b, k)
