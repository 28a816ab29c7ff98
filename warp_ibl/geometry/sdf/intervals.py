"""Closed-form ray intervals of convex solids: spheres, sharp boxes, half-spaces and hard intersections of them.

A solid whose root is one of these is not marched: the ray's interval ``[t0, t1]`` inside it is exact, and
under the tracer's rule (a hit is a crossing, docs/sdf.md) the hit is the entry ``t0`` from outside, the
exit ``t1`` from inside, nothing where the interval is empty or a single point (a tangent ray, a box of zero
thickness). The entering and leaving faces give the normals. Whether a solid qualifies can depend on its
numbers (a box's rounding, an intersection's smoothness): the generated function checks them and answers
``ok = 0`` for a rounded box or a smooth intersection, which the tracer then marches.

``interval_dispatch(classes)`` generates one function for the structure classes that may qualify (none
when no class of the scene can: then the tracer compiles no interval code at all).
"""

from __future__ import annotations

import functools

import warp as wp

from .codegen import SdfData, _Gen, node_size, structure_key
from .params import (
    NODE_XFORM,
    TRANSLATE_SIZE,
    TRANSLATIONS,
    XF_AXIS_X,
    XF_AXIS_Z,
    XF_NONE,
    XF_TRANSLATE,
    XFORM_SIZE,
    affine_point,
    affine_transpose_vector,
    affine_vector,
    axis_x_normal,
    axis_x_vector,
    axis_z_normal,
    axis_z_vector,
    translate_point,
)

#: Root structures with a closed-form interval (leaves), and the operation that keeps them convex.
CONVEX_LEAVES = ("sphere", "box", "plane")
T_INF = 1.0e30


@wp.struct
class Interval:
    """The ray's parameter interval inside a convex solid, with the outward normals (unnormalized, in the
    frame of the ray) at its entry and exit; ``ok = 0`` where the solid has no closed form (march it)."""

    t0: float
    t1: float
    n0: wp.vec3
    n1: wp.vec3
    ok: int  # 1: exact; 2: a bound (the solid lies within [t0, t1] on this ray: march there); 0: neither


def closed_form(structure: tuple) -> bool:
    """True when the structure may have a closed-form interval (its numbers decide: see the module doc), or
    a bounding one (the spans of a split curve)."""
    kind, _, kids = structure
    if kind in CONVEX_LEAVES or kind == "span":
        return True
    return kind == "intersection" and all(closed_form(k) for k in kids)


@wp.func
def _empty() -> Interval:
    iv = Interval()
    iv.t0 = T_INF
    iv.t1 = -T_INF
    iv.n0 = wp.vec3(0.0)
    iv.n1 = wp.vec3(0.0)
    iv.ok = 1
    return iv


@wp.func
def sphere_interval(ro: wp.vec3, rd: wp.vec3, radius: float) -> Interval:
    """|ro + t rd| <= radius (rd of any length): the chord about the point nearest the centre, whose
    distance is computed directly (no cancellation in b^2 - ac for rays passing far away)."""
    iv = _empty()
    a = wp.dot(rd, rd)
    if a <= 0.0:
        return iv
    tc = -wp.dot(ro, rd) / a
    q = ro + rd * tc
    h2 = (radius * radius - wp.dot(q, q)) / a
    if h2 > 0.0:
        h = wp.sqrt(h2)
        iv.t0 = tc - h
        iv.t1 = tc + h
        iv.n0 = ro + rd * iv.t0
        iv.n1 = ro + rd * iv.t1
    return iv


@wp.func
def box_interval(ro: wp.vec3, rd: wp.vec3, half: wp.vec3) -> Interval:
    """The slabs |x_i| <= half_i: the latest entry and earliest exit, with the faces they cross."""
    iv = _empty()
    iv.t0 = -T_INF
    iv.t1 = T_INF
    for i in range(3):
        if rd[i] == 0.0:
            if wp.abs(ro[i]) >= half[i]:  # parallel to the slab and not strictly inside it
                return _empty()
        else:
            inv = 1.0 / rd[i]
            a = (-half[i] - ro[i]) * inv
            b = (half[i] - ro[i]) * inv
            s = float(-1.0)  # the face crossed at a (entering when rd[i] > 0)
            if a > b:
                c = a
                a = b
                b = c
                s = 1.0
            n = wp.vec3(0.0)
            n[i] = s
            if a > iv.t0:
                iv.t0 = a
                iv.n0 = n
            if b < iv.t1:
                iv.t1 = b
                iv.n1 = -n
    return iv


@wp.func
def plane_interval(ro: wp.vec3, rd: wp.vec3, normal: wp.vec3, offset: float) -> Interval:
    """The half-space dot(n, p) <= offset."""
    iv = _empty()
    dn = wp.dot(normal, rd)
    h = offset - wp.dot(normal, ro)  # > 0: the origin is inside
    if dn == 0.0:
        if h > 0.0:
            iv.t0 = -T_INF
            iv.t1 = T_INF
        return iv
    t = h / dn
    if dn < 0.0:
        iv.t0 = t
        iv.t1 = T_INF
        iv.n0 = normal
    else:
        iv.t0 = -T_INF
        iv.t1 = t
        iv.n1 = normal
    return iv


@wp.func
def ball_span(ro: wp.vec3, rd: wp.vec3, radius: float) -> wp.vec2:
    """(t0, t1) of ``sphere_interval`` without its normals (t0 > t1: the ray misses the ball)."""
    a = wp.dot(rd, rd)
    out = wp.vec2(T_INF, -T_INF)
    if a > 0.0:
        tc = -wp.dot(ro, rd) / a
        q = ro + rd * tc
        h2 = (radius * radius - wp.dot(q, q)) / a
        if h2 > 0.0:
            h = wp.sqrt(h2)
            out = wp.vec2(tc - h, tc + h)
    return out


@wp.func
def cylinder_span(ro: wp.vec3, rd: wp.vec3, a: wp.vec3, c: wp.vec3, radius: float) -> wp.vec2:
    """(t0, t1) of the ray in the finite cylinder around the segment a-c (t0 > t1: it misses, or a = c)."""
    axis = c - a
    ll = wp.dot(axis, axis)
    out = wp.vec2(T_INF, -T_INF)
    if ll > 0.0:
        u = axis / wp.sqrt(ll)
        o = ro - a
        # the infinite cylinder: |(o + t rd) - ((o + t rd).u) u| <= radius
        ro_p = o - u * wp.dot(o, u)
        rd_p = rd - u * wp.dot(rd, u)
        cyl = ball_span(ro_p, rd_p, radius)
        # the slab between the end planes: 0 <= (o + t rd).u <= |axis|
        du = wp.dot(rd, u)
        s0 = float(-T_INF)
        s1 = float(T_INF)
        if du != 0.0:
            sa = -wp.dot(o, u) / du
            sb = (wp.sqrt(ll) - wp.dot(o, u)) / du
            s0 = wp.min(sa, sb)
            s1 = wp.max(sa, sb)
        out = wp.vec2(wp.max(cyl[0], s0), wp.min(cyl[1], s1))
    return out


@wp.func
def _hull(iv: Interval, span: wp.vec2) -> Interval:
    out = iv
    if span[0] < span[1]:
        out.t0 = wp.min(iv.t0, span[0])
        out.t1 = wp.max(iv.t1, span[1])
    return out


@wp.func
def span_group_bound(data: SdfData, b: int, ro: wp.vec3, rd: wp.vec3) -> Interval:
    """A group of tube spans (first record, count at params[b:]): the hull of the ray's intervals in their
    chord capsules (radius + bend), which hold the spans' tubes. ``ok = 2``: a bound to march within. A
    capsule is convex and the union of its end balls and its finite cylinder, so its interval spans theirs."""
    iv = _empty()
    iv.ok = 2
    start = int(data.params[b])
    for i in range(int(data.params[b + 1])):
        j = 4 * (start + i)
        ra = data.curves[j]
        rc = data.curves[j + 2]
        a = wp.vec3(ra[0], ra[1], ra[2])
        c = wp.vec3(rc[0], rc[1], rc[2])
        r = ra[3] + data.curves[j + 1][3]
        iv = _hull(iv, ball_span(ro - a, rd, r))
        iv = _hull(iv, cylinder_span(ro, rd, a, c, r))
        iv = _hull(iv, ball_span(ro - c, rd, r))
    return iv


@wp.func
def _meet(a: Interval, b: Interval) -> Interval:
    """The intersection of two intervals, with the normals of the faces that bound it."""
    out = a
    out.ok = a.ok * b.ok
    if b.t0 > a.t0:
        out.t0 = b.t0
        out.n0 = b.n0
    if b.t1 < a.t1:
        out.t1 = b.t1
        out.n1 = b.n1
    return out


class _IntervalGen(_Gen):
    """One ``(data, b, ro, rd) -> Interval`` function per distinct (sub)structure, numbers at params[b:]."""

    def func(self, f, tag: str, inline=None):
        return super().func(f, f"iv_{tag}", inline)

    def _node(self, structure: tuple):
        kind, has_xf, kids = structure
        if has_xf == XF_TRANSLATE:
            inner = self.node((kind, XF_NONE, kids))

            def f_move(data: SdfData, b: int, ro: wp.vec3, rd: wp.vec3) -> Interval:
                return inner(data, b + TRANSLATE_SIZE, translate_point(data.params, b, ro), rd)

            return self.func(f_move, "move")
        if has_xf in (XF_AXIS_X, XF_AXIS_Z):
            inner = self.node((kind, XF_NONE, kids))
            to_local = TRANSLATIONS[has_xf]
            vec, normal = {XF_AXIS_X: (axis_x_vector, axis_x_normal), XF_AXIS_Z: (axis_z_vector, axis_z_normal)}[has_xf]

            def f_axis(data: SdfData, b: int, ro: wp.vec3, rd: wp.vec3) -> Interval:
                iv = inner(data, b + TRANSLATE_SIZE, to_local(data.params, b, ro), vec(rd))
                iv.n0 = normal(iv.n0)
                iv.n1 = normal(iv.n1)
                return iv

            return self.func(f_axis, "axis")
        if has_xf:
            inner = self.node((kind, XF_NONE, kids))

            def f_xf(data: SdfData, b: int, ro: wp.vec3, rd: wp.vec3) -> Interval:
                # The parameter t is the same in both frames (rd is mapped, not renormalized).
                P = data.params
                iv = inner(
                    data, b + XFORM_SIZE, affine_point(P, b + NODE_XFORM, ro), affine_vector(P, b + NODE_XFORM, rd)
                )
                iv.n0 = affine_transpose_vector(P, b + NODE_XFORM, iv.n0)
                iv.n1 = affine_transpose_vector(P, b + NODE_XFORM, iv.n1)
                return iv

            return self.func(f_xf, "xf")
        if kind == "intersection":
            return self._meet_all(kids)
        if kind == "span":
            return span_group_bound
        if kind == "sphere":

            def f(data: SdfData, b: int, ro: wp.vec3, rd: wp.vec3) -> Interval:
                return sphere_interval(ro, rd, data.params[b])

        elif kind == "box":

            def f(data: SdfData, b: int, ro: wp.vec3, rd: wp.vec3) -> Interval:
                P = data.params
                iv = box_interval(ro, rd, wp.vec3(P[b], P[b + 1], P[b + 2]))
                if P[b + 3] != 0.0:  # rounded edges: no closed form here
                    iv.ok = 0
                return iv

        else:  # plane

            def f(data: SdfData, b: int, ro: wp.vec3, rd: wp.vec3) -> Interval:
                P = data.params
                return plane_interval(ro, rd, wp.vec3(P[b], P[b + 1], P[b + 2]), P[b + 3])

        return self.func(f, kind)

    def _meet_all(self, kids: tuple):
        """A hard intersection (params[b] is the smoothness: smooth ones have no closed form) folded over its
        operands, whose numbers follow at their structure offsets."""
        acc = None
        rel = 1
        for kid in kids:
            acc = self._meet_step(acc, self.node(kid), rel)
            rel += node_size(kid)
        return acc

    def _meet_step(self, acc, g, r: int):
        if acc is None:

            def first(data: SdfData, b: int, ro: wp.vec3, rd: wp.vec3) -> Interval:
                iv = g(data, b + r, ro, rd)
                if data.params[b] > 0.0:
                    iv.ok = 0
                return iv

            return self.func(first, "meet")

        def step(data: SdfData, b: int, ro: wp.vec3, rd: wp.vec3) -> Interval:
            return _meet(acc(data, b, ro, rd), g(data, b + r, ro, rd))

        return self.func(step, "meet")


@wp.func
def _none(data: SdfData, b: int, ro: wp.vec3, rd: wp.vec3) -> Interval:
    iv = _empty()
    iv.ok = 0
    return iv


def _pick(gen: _IntervalGen, chosen: list, lo: int, hi: int, none=None):
    """Dispatch on the class index over ``chosen`` = [(class, function of (data, b, ro, rd))] (a balanced tree
    of comparisons); other classes get ``none`` (default: no interval). The result's type is the functions'."""
    none = none or _none
    if hi - lo == 1:
        c0, g = chosen[lo]

        def one(data: SdfData, c: int, b: int, ro: wp.vec3, rd: wp.vec3):
            if c == c0:
                return g(data, b, ro, rd)
            return none(data, b, ro, rd)

        return gen.func(one, "class")
    mid = (lo + hi) // 2
    left, right = _pick(gen, chosen, lo, mid, none), _pick(gen, chosen, mid, hi, none)
    c_mid = chosen[mid][0]

    def pick(data: SdfData, c: int, b: int, ro: wp.vec3, rd: wp.vec3):
        if c < c_mid:
            return left(data, c, b, ro, rd)
        return right(data, c, b, ro, rd)

    return gen.func(pick, "class")


@functools.cache
def interval_dispatch(classes: tuple):
    """``interval_any(data, c, b, ro, rd) -> Interval`` for the classes with a closed form (``ok = 0`` for
    the others), or None when no class has one."""
    gen = _IntervalGen(f"warp_ibl_sdf_{structure_key(classes)}")
    chosen = [(i, gen.node(s)) for i, s in enumerate(classes) if closed_form(s)]
    if not chosen:
        return None
    return _pick(gen, chosen, 0, len(chosen))
