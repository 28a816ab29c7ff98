"""Exact signed distance functions (after Inigo Quilez's catalogue), each 1-Lipschitz.

Every primitive is centred at the origin of its frame with its axis along +Y; other axes are a
rotation folded into the node's transform by the code generator. Negative inside, positive outside.
"""

import warp as wp


@wp.func
def max_comp(v: wp.vec3) -> float:
    return wp.max(v[0], wp.max(v[1], v[2]))


@wp.func
def sd_sphere(p: wp.vec3, radius: float) -> float:
    return wp.length(p) - radius


@wp.func
def sd_box(p: wp.vec3, half: wp.vec3, rounding: float) -> float:
    """Exact (rounded) box: the outer half-extents stay ``half``; edges are rounded by ``rounding``.

    ``q = |p| - b``: outside, the distance to the nearest point of the box is ``|max(q, 0)|``; inside, it
    is the largest (least negative) component. The seed's per-axis max is exact only on the faces.
    """
    b = half - wp.vec3(rounding)
    q = wp.vec3(wp.abs(p[0]), wp.abs(p[1]), wp.abs(p[2])) - b
    outside = wp.length(wp.vec3(wp.max(q[0], 0.0), wp.max(q[1], 0.0), wp.max(q[2], 0.0)))
    return outside + wp.min(max_comp(q), 0.0) - rounding


@wp.func
def sd_torus(p: wp.vec3, major: float, minor: float) -> float:
    """Torus around the Y axis: distance to the ring of radius ``major`` in the XZ plane, minus ``minor``."""
    q = wp.vec2(wp.length(wp.vec2(p[0], p[2])) - major, p[1])
    return wp.length(q) - minor


@wp.func
def sd_plane(p: wp.vec3, normal: wp.vec3, offset: float) -> float:
    """Half-space ``dot(n, p) <= offset`` with unit ``n``: exact."""
    return wp.dot(normal, p) - offset


@wp.func
def sd_capsule(p: wp.vec3, height: float, radius: float) -> float:
    """Segment from y = -height/2 to +height/2 swept by a sphere of ``radius``."""
    h = 0.5 * height
    y = p[1] - wp.clamp(p[1], -h, h)
    return wp.length(wp.vec3(p[0], y, p[2])) - radius


@wp.func
def sd_cylinder(p: wp.vec3, height: float, radius: float) -> float:
    """Exact capped cylinder of half-height ``height/2`` (Quilez sdCappedCylinder)."""
    dx = wp.length(wp.vec2(p[0], p[2])) - radius
    dy = wp.abs(p[1]) - 0.5 * height
    return wp.min(wp.max(dx, dy), 0.0) + wp.length(wp.vec2(wp.max(dx, 0.0), wp.max(dy, 0.0)))


@wp.func
def sd_capped_cone(p: wp.vec3, height: float, r_bottom: float, r_top: float) -> float:
    """Exact capped cone (Quilez sdCappedCone): radius ``r_bottom`` at y = -h/2, ``r_top`` at +h/2.

    Works in the (radial, axial) half-plane: the distance to the closer of the cap segment and the slanted
    side segment, negative when the point is inside both the slab and the side.
    """
    h = 0.5 * height
    qx = wp.length(wp.vec2(p[0], p[2]))
    qy = p[1]
    cap_r = r_top
    if qy < 0.0:
        cap_r = r_bottom
    ca = wp.vec2(qx - wp.min(qx, cap_r), wp.abs(qy) - h)
    k1 = wp.vec2(r_top, h)
    k2 = wp.vec2(r_top - r_bottom, 2.0 * h)
    q = wp.vec2(qx, qy)
    k2k2 = wp.max(wp.dot(k2, k2), 1.0e-20)  # zero only for a point-like cone
    cb = q - k1 + k2 * wp.clamp(wp.dot(k1 - q, k2) / k2k2, 0.0, 1.0)
    s = 1.0
    if cb[0] < 0.0 and ca[1] < 0.0:
        s = -1.0
    return s * wp.sqrt(wp.min(wp.dot(ca, ca), wp.dot(cb, cb)))


@wp.func
def dist2_segment(p: wp.vec3, a: wp.vec3, c: wp.vec3) -> float:
    """Squared distance from p to the segment a-c (a zero-length segment is a point)."""
    ac = c - a
    t = wp.clamp(wp.dot(p - a, ac) / wp.max(wp.dot(ac, ac), 1.0e-30), 0.0, 1.0)
    d = p - (a + ac * t)
    return wp.dot(d, d)


@wp.func
def bezier2_dist2_at(d: wp.vec3, c: wp.vec3, b: wp.vec3, t: float) -> float:
    """|B(t) - p|^2 with B(t) - p = d + (c + b t) t (the power form used by dist_bezier2)."""
    v = d + (c + b * t) * t
    return wp.dot(v, v)


@wp.func
def cbrt(x: float) -> float:
    """Real cube root. Through powf: glibc's cbrtf (``wp.cbrt``) made the curve scenes' rays 4-5% slower."""
    return wp.sign(x) * wp.pow(wp.abs(x), 1.0 / 3.0)


@wp.func
def dist_bezier2(p: wp.vec3, A: wp.vec3, B: wp.vec3, C: wp.vec3) -> float:
    """Exact distance from p to the quadratic Bezier A, B, C (in 3D).

    Minimising |B(t) - p|^2 over t gives a cubic in t, solved in closed form (Cardano / trigonometric; Quilez
    sdBezier); the roots are clamped to [0, 1], which also covers the end points. A span that is straight
    within 1e-6 of its size (|A - 2B + C| / 4 is the largest gap to its chord) uses the segment distance,
    where the cubic's leading coefficient vanishes. One guarded Newton step polishes float32 roots.
    """
    a = B - A
    b = A - 2.0 * B + C
    c = a * 2.0
    d = A - p
    bb = wp.dot(b, b)
    size2 = wp.max(wp.dot(C - A, C - A), wp.dot(a, a))
    if bb <= 1.6e-11 * size2 + 1.0e-30:
        return wp.sqrt(dist2_segment(p, A, C))
    kk = 1.0 / bb
    kx = kk * wp.dot(a, b)
    ky = kk * (2.0 * wp.dot(a, a) + wp.dot(d, b)) / 3.0
    kz = kk * wp.dot(d, a)
    pp = ky - kx * kx
    p3 = pp * pp * pp
    q = kx * (2.0 * kx * kx - 3.0 * ky) + kz
    h = q * q + 4.0 * p3
    t = float(0.0)
    res = float(0.0)
    if h >= 0.0:
        hs = wp.sqrt(h)
        x0 = 0.5 * (hs - q)
        x1 = 0.5 * (-hs - q)
        t = wp.clamp(cbrt(x0) + cbrt(x1) - kx, 0.0, 1.0)
        res = bezier2_dist2_at(d, c, b, t)
    else:
        z = wp.sqrt(-pp)
        ang = wp.acos(wp.clamp(q / wp.min(pp * z * 2.0, -1.0e-30), -1.0, 1.0)) / 3.0
        m = wp.cos(ang)
        n = wp.sin(ang) * 1.7320508075688772
        t0 = wp.clamp((m + m) * z - kx, 0.0, 1.0)
        t1 = wp.clamp((-n - m) * z - kx, 0.0, 1.0)
        r0 = bezier2_dist2_at(d, c, b, t0)
        r1 = bezier2_dist2_at(d, c, b, t1)
        t = t0
        res = r0
        if r1 < r0:  # the third root is a maximum: never the closest
            t = t1
            res = r1
    # Newton on g(t) = (B(t) - p) . B'(t); keep the step only if it brings the curve closer.
    v = d + (c + b * t) * t
    dv = c + b * (2.0 * t)
    g1 = wp.dot(dv, dv) + 2.0 * wp.dot(v, b)
    if g1 > 1.0e-30:
        tn = wp.clamp(t - wp.dot(v, dv) / g1, 0.0, 1.0)
        res = wp.min(res, bezier2_dist2_at(d, c, b, tn))
    return wp.sqrt(wp.max(res, 0.0))
