"""Curves to quadratic Bezier spans (NumPy, no Warp): the exact tube is the distance to these spans.

- A uniform quadratic B-spline span (P0, P1, P2) *is* the quadratic Bezier ((P0+P1)/2, P1, (P1+P2)/2):
  its tube is exact.
- Cubic spans (uniform cubic B-spline, Bezier, Catmull-Rom) become cubic Beziers, each split into m pieces
  approximated by quadratics Q with ``Q1 = (3 (C1 + C2) - (C0 + C3)) / 4``. Then
  ``C(t) - Q(t) = D/2 t (1-t) (1-2t)`` with ``D = C3 - 3 C2 + 3 C1 - C0``, so the curves are within
  ``sqrt(3)/36 |D|`` of each other (|D| shrinks as 1/m^3 when splitting); m is chosen so this bound is below
  ``CUBIC_TOLERANCE`` times the tube radius. The field is the exact distance to the approximating curve
  (1-Lipschitz), whose surface is within that bound of the exact cubic tube.
- Linear spans are straight quadratics (middle control point at the midpoint).

The seed's sphere chain (``sphere_chain``) places spheres at uniform parameter steps along the spline.
"""

from __future__ import annotations

import math

import numpy as np

#: Cubic-to-quadratic approximation error allowed, relative to the tube radius.
CUBIC_TOLERANCE = 1.0e-3
MAX_CUBIC_SPLITS = 64


def _bspline2_spans(p: np.ndarray) -> np.ndarray:
    a, b, c = p[:-2], p[1:-1], p[2:]
    return np.stack([(a + b) * 0.5, b, (b + c) * 0.5], axis=1)


def _bspline3_cubics(p: np.ndarray) -> np.ndarray:
    p0, p1, p2, p3 = p[:-3], p[1:-2], p[2:-1], p[3:]
    return np.stack([(p0 + 4 * p1 + p2) / 6, (2 * p1 + p2) / 3, (p1 + 2 * p2) / 3, (p1 + 4 * p2 + p3) / 6], axis=1)


def _catmull_rom_cubics(p: np.ndarray) -> np.ndarray:
    p0, p1, p2, p3 = p[:-3], p[1:-2], p[2:-1], p[3:]
    return np.stack([p1, p1 + (p2 - p0) / 6, p2 - (p3 - p1) / 6, p2], axis=1)


def _bezier3_cubics(p: np.ndarray) -> np.ndarray:
    n = (len(p) - 1) // 3
    idx = 3 * np.arange(n)[:, None] + np.arange(4)[None, :]
    return p[idx]


def _blossom(c: np.ndarray, u: tuple[float, float, float]) -> np.ndarray:
    """Polar form of the cubic Bezier ``c`` (4, 3) at (u1, u2, u3) (de Casteljau with three parameters)."""
    pts = c
    for ui in u:
        pts = pts[:-1] * (1.0 - ui) + pts[1:] * ui
    return pts[0]


def cubic_to_quadratics(c: np.ndarray, tolerance: float) -> tuple[np.ndarray, float]:
    """Split one cubic Bezier (4, 3) into quadratics within ``tolerance``; returns (spans (m, 3, 3), error bound)."""
    d = np.linalg.norm(c[3] - 3 * c[2] + 3 * c[1] - c[0])
    bound = math.sqrt(3.0) / 36.0 * d
    m = 1
    if bound > tolerance > 0.0:
        m = min(MAX_CUBIC_SPLITS, math.ceil((bound / tolerance) ** (1.0 / 3.0)))
    spans = []
    for j in range(m):
        u0, u1 = j / m, (j + 1) / m
        s = np.stack([_blossom(c, (u0, u0, u0)), _blossom(c, (u0, u0, u1)), _blossom(c, (u0, u1, u1))])
        s = np.vstack([s, _blossom(c, (u1, u1, u1))[None]])
        spans.append(np.stack([s[0], (3 * (s[1] + s[2]) - (s[0] + s[3])) / 4, s[3]]))
    return np.array(spans), bound / m**3


def _with_wrap(p: np.ndarray, basis: str, degree: int, wrap: str) -> np.ndarray:
    if wrap == "periodic":
        extra = {"bspline": degree, "catmullRom": 3, "bezier": 1, "linear": 1}[basis]
        return np.vstack([p, p[:extra]])
    if wrap == "pinned" and basis in ("bspline", "catmullRom") and degree == 3:
        return np.vstack([2 * p[0] - p[1], p, 2 * p[-1] - p[-2]])  # phantom points: the curve meets the ends
    if wrap == "pinned" and basis == "bspline" and degree == 2:
        return np.vstack([p[:1], p, p[-1:]])
    return p


def curve_spans(params: dict) -> tuple[np.ndarray, np.ndarray, float]:
    """All quadratic Bezier spans of a curve node: (spans (S, 3, 3), radii (S,), cubic error bound)."""
    points = np.asarray(params["points"], dtype=np.float64).reshape(-1, 3)
    radii = np.asarray(params["radii"], dtype=np.float64).reshape(-1)
    counts = np.asarray(params.get("curve_vertex_counts", [len(points)]), dtype=np.int64)
    basis, degree = params.get("basis", "bspline"), int(params.get("degree", 2))
    wrap = params.get("wrap", "nonperiodic")
    all_spans, all_radii, err = [], [], 0.0
    start = 0
    for n in counts:
        p = _with_wrap(points[start : start + n], basis, degree, wrap)
        r = _with_wrap(radii[start : start + n, None], basis, degree, wrap)[:, 0]
        start += n
        if basis == "linear" or degree == 1:
            if len(p) < 2:
                continue
            spans = np.stack([p[:-1], (p[:-1] + p[1:]) * 0.5, p[1:]], axis=1)
            rs = 0.5 * (r[:-1] + r[1:])
        elif degree == 2:
            if len(p) < 3:
                continue
            spans = _bspline2_spans(p)
            rs = (r[:-2] + r[1:-1] + r[2:]) / 3
        else:
            if basis == "bezier":
                cubics = _bezier3_cubics(p)
                rs_c = np.array([r[3 * i : 3 * i + 4].mean() for i in range(len(cubics))])
            else:
                cubics = _bspline3_cubics(p) if basis == "bspline" else _catmull_rom_cubics(p)
                rs_c = (r[:-3] + r[1:-2] + r[2:-1] + r[3:]) / 4
            pieces, rs = [], []
            for c, rc in zip(cubics, rs_c, strict=True):
                q, e = cubic_to_quadratics(c, CUBIC_TOLERANCE * max(rc, 1e-6))
                pieces.append(q)
                rs.append(np.full(len(q), rc))
                err = max(err, e)
            if not pieces:
                continue
            spans, rs = np.concatenate(pieces), np.concatenate(rs)
        all_spans.append(spans)
        all_radii.append(rs)
    if not all_spans:
        return np.zeros((0, 3, 3)), np.zeros(0), 0.0
    return np.concatenate(all_spans), np.concatenate(all_radii), err


def span_bounds(spans: np.ndarray, radii: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bounding sphere of each span's tube: (centres (S, 3), radii (S,)); a span lies in its control hull."""
    lo, hi = spans.min(axis=1), spans.max(axis=1)
    centre = 0.5 * (lo + hi)
    reach = np.linalg.norm(spans - centre[:, None, :], axis=2).max(axis=1)
    return centre, reach + radii


def span_bend(spans: np.ndarray) -> np.ndarray:
    """How far each quadratic span (S, 3, 3) strays from its chord A-C: B(t) - L(t) = t (1 - t) (2B - A - C)
    between the curve and the chord point of the same parameter, at most |2B - A - C| / 4 (t = 1/2). The
    tube of radius r lies in the capsule of radius r + bend around the chord."""
    return np.linalg.norm(2.0 * spans[:, 1] - spans[:, 0] - spans[:, 2], axis=1) / 4.0


def sphere_chain(params: dict) -> tuple[np.ndarray, float, float]:
    """The seed's construction: ``sphere_count`` centres at uniform parameter steps over the whole spline.

    Returns (centres (N, 3), sphere radius, smooth-union k). Spheres are smoothly united in order; each
    union can lower the field by up to k/4, so the chain's apparent radius grows with the count (NOTES #4).
    """
    spans, radii, _ = curve_spans(params)
    n = max(int(params.get("sphere_count", 1)), 1)
    radius = float(np.mean(params["radii"]))
    if len(spans) == 0:
        return np.zeros((0, 3)), radius, float(params.get("smoothness", 0.0))
    u = np.linspace(0.0, len(spans), n) if n > 1 else np.zeros(1)
    i = np.minimum(np.floor(u).astype(np.int64), len(spans) - 1)
    t = (u - i)[:, None]
    a, b, c = spans[i, 0], spans[i, 1], spans[i, 2]
    centres = a * (1 - t) ** 2 + 2 * b * t * (1 - t) + c * t**2
    return centres, radius, float(params.get("smoothness", 0.0))
