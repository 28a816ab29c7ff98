"""Sphere tracing of generated SDF solids: the functions the integrator calls, and host-side helpers.

Per solid, in its object frame (rays are transformed, so objects far from the origin keep float32
precision near their surface):

0. a root with a closed-form interval (sphere, sharp box, half-space, hard intersection of them:
   ``intervals.py``) is answered without marching;
1. slab test against the solid's object-space box (dilated for smooth blends; for a span group, also its
   chord capsules): skip empty space and start the march at the entry, re-based so coordinates stay small;
2. the sign of the field at the start picks the side: a ray starting inside traces the negated field
   (refraction inside glass CSG);
3. over-relaxed sphere tracing (a step of 2 / (1 - slope) field values, scaled by 0.9 and capped, from the
   field's slope along the ray; plain steps once consecutive unbounding spheres fail to overlap, after
   Keinert et al. 2014). A hit is a crossing: the field must go below
   ``-SKIN_REL * scale`` (beyond float32 rounding) after a point where it was positive. A ray that comes
   within the noise band ``EPS_REL * scale`` of the surface without crossing it (a tangent ray, or a
   zero-thickness skin such as a cutter's face lying in the solid's face: regularized CSG, docs/sdf.md)
   steps through the band with doubling strides and marches on. No tolerance grows with distance or pixel
   footprint, so silhouettes are not dilated;
4. a step cap (rays creeping along a surface at grazing angles) followed by doubling probes that look
   ahead for a sign change; without one the ray misses (never a hit where nothing is crossed);
5. the bracket around the crossing is refined onto the surface by regula falsi, and normals come from the
   tetrahedron technique with a step tied to the pixel footprint (``cone``) and float precision.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import warp as wp

from ...scene.description import Scene, SdfSolid
from ..hit import Hit, miss
from ..interface import GeometryUpload, left_out, reach_problem
from . import item_bvh
from .codegen import (
    BIG,
    SdfData,
    check_finite,
    check_node,
    field_dispatch,
    min_scale,
    object_box,
    plan_solid,
    root_matrix,
    solid_block,
    solid_reach,
    structure_classes,
    structure_key,
    transform_box,
)
from .curves import curve_spans
from .hulls import NO_HULL, cutter_dispatch, hull_dispatch
from .intervals import Interval, interval_dispatch
from .item_bvh import T_MISS, Dists, Stack, box_entry, holds, safe_inverse
from .params import (
    BLOCK_BASE,
    BLOCK_BOX_HI,
    BLOCK_BOX_LO,
    BLOCK_CLASS,
    BLOCK_MATERIAL,
    BLOCK_PARENT,
    BLOCK_SIGMA,
    BLOCK_XFORM,
    SOLID_BLOCK,
    XF_NONE,
    affine_point,
    affine_transpose_vector,
    affine_vector,
)

MAX_STEPS = 1024
EPS_REL = 2.0e-6  # float32 noise band of the field relative to the coordinate magnitude (~16 float32 ulps)
SKIN_REL = 1.0e-6  # a crossing needs the field below -SKIN_REL * scale (beyond rounding noise)
BAND_STEP = 2.0  # first stride through the noise band, in noise-band widths (doubling while in the band)
GRADIENT_SLACK = 0.1  # a tetrahedron gradient whose length is off 1 by more than this is taken again, finer
NORMAL_REL = 1.0e-4  # tetrahedron step floor relative to the coordinate magnitude (float32 noise: ~0.03 deg)
PROBES = 24  # doubling probes after the step cap (strides up to 2^24 times the last distance)
ANY_HIT = wp.constant(2)  # march mode (the want_normal argument) for shadow rays: any crossing, unrefined
REFINE_STEPS = 12
GAP_CHECKS = 3  # most new brackets a refined hit's uncovered gap may start (see the refinement)
GAP_SAMPLES = 4  # samples across that gap, evenly spaced
PROBE_PAST = 1.25  # a near-surface probe looks this far past the crossing the field's slope predicts
CREEP = 0.25  # the field falling by less than this per unit of march is a grazing approach (probe ahead)
OMEGA = 1.6  # the first step's over-relaxation (no slope known yet)
RELAX_SAFETY = 0.9  # fraction of the overlap limit 2 / (1 - slope) a relaxed step takes
MAX_RELAX = wp.constant(8.0)  # most field values one relaxed step may take
LEAVE_STEP = 1.0e-2  # the backward difference of the leaving test spans this times the coordinate magnitude
CUT_BACK = 0.999  # a ray starting in a cutter starts marching this fraction of the way to the cutter's exit


@wp.struct
class TraceResult:
    """A hit in world units plus the work spent (for benchmarks): marching steps and all field evaluations."""

    hit: Hit
    steps: int  # sphere-tracing iterations and probes, over all solids whose box the ray entered
    evals: int  # field evaluations including start-side tests, hit refinement and normal taps
    visits: int  # marches started (BVH items, or solids, the ray was tested against)
    side: float  # 1: the hit enters the solid, -1: it leaves it (the ray started inside)
    point: wp.vec3  # the hit in the solid's object frame, the normal's finite-difference step, the block
    h: float
    block: int


@wp.func
def _safe_inv(x: float) -> float:
    if wp.abs(x) < 1.0e-20:
        if x < 0.0:
            return -1.0e20
        return 1.0e20
    return 1.0 / x


@wp.func
def slab(ro: wp.vec3, rd: wp.vec3, lo: wp.vec3, hi: wp.vec3) -> wp.vec2:
    """Entry and exit t of the ray with a box (entry > exit when it misses)."""
    t0 = float(-1.0e30)
    t1 = float(1.0e30)
    for i in range(3):
        inv = _safe_inv(rd[i])
        a = (lo[i] - ro[i]) * inv
        b = (hi[i] - ro[i]) * inv
        t0 = wp.max(t0, wp.min(a, b))
        t1 = wp.min(t1, wp.max(a, b))
    return wp.vec2(t0, t1)


@wp.func
def _max_abs(v: wp.vec3) -> float:
    return wp.max(wp.abs(v[0]), wp.max(wp.abs(v[1]), wp.abs(v[2])))


def make_normal(field):
    """Fill in a hit's normals: the tetrahedron technique at its object-space point, step ``h``. The gradient
    must oppose the crossing (the field falls along a ray entering, rises along one leaving) and have about the
    unit length of an exact field; where it does not, the taps straddled a feature thinner than ``h`` (tubes
    far thinner than the pixel footprint) or an edge: again with the float-precision step."""

    def tetra(data: SdfData, c: int, b: int, p: wp.vec3, h: float) -> wp.vec3:
        k0 = wp.vec3(1.0, -1.0, -1.0)
        k1 = wp.vec3(-1.0, -1.0, 1.0)
        k2 = wp.vec3(-1.0, 1.0, -1.0)
        k3 = wp.vec3(1.0, 1.0, 1.0)
        return (
            k0 * field(data, c, b, p + k0 * h)
            + k1 * field(data, c, b, p + k1 * h)
            + k2 * field(data, c, b, p + k2 * h)
            + k3 * field(data, c, b, p + k3 * h)
        )

    tetra = wp.func(tetra)

    def with_normal(data: SdfData, res: TraceResult, rd_w: wp.vec3) -> TraceResult:
        if res.h <= 0.0:  # a closed-form hit: its normal is already there
            return res
        P = data.params
        so = res.block * SOLID_BLOCK
        c = int(P[so + BLOCK_CLASS])
        b = int(P[so + BLOCK_BASE])
        out = res
        g = tetra(data, c, b, res.point, res.h)
        out.evals = res.evals + 4
        h_fine = NORMAL_REL * wp.max(_max_abs(res.point), 1.0)
        slope = wp.length(g) / (4.0 * res.h)  # |grad f| as the taps see it: 1 for an exact field
        opposes = wp.dot(g, affine_vector(P, so + BLOCK_XFORM, rd_w)) * res.side < 0.0
        if (not opposes or wp.abs(slope - 1.0) > GRADIENT_SLACK) and h_fine < res.h:
            g = tetra(data, c, b, res.point, h_fine)
            out.evals = out.evals + 4
        nw = affine_transpose_vector(P, so + BLOCK_XFORM, g)
        ln = wp.length(nw)
        n = -rd_w
        if ln > 1.0e-30:
            n = nw / ln
        else:
            ld = wp.length(rd_w)
            if ld > 0.0:
                n = n / ld
        out.hit.normal = n
        out.hit.geo_normal = n
        return out

    return with_normal


@wp.func
def _world_normal(P: wp.array(dtype=float), so: int, n: wp.vec3, rd_w: wp.vec3) -> wp.vec3:
    """An object-space outward normal (any length) as a world unit vector (facing the ray when degenerate)."""
    nw = affine_transpose_vector(P, so + BLOCK_XFORM, n)
    ln = wp.length(nw)
    if ln > 1.0e-30:
        return nw / ln
    return -wp.normalize(rd_w)


@wp.func
def _closed_form_hit(P: wp.array(dtype=float), solid: int, iv: Interval, tmax_o: float, rd_len: float,
                     rd_w: wp.vec3, res: TraceResult) -> TraceResult:  # fmt: skip
    """The hit of a ray with a convex solid's exact interval: its entry from outside, its exit from inside;
    none where the interval is empty or one point (tangent rays, zero thickness: no crossing)."""
    out = res
    t = float(-1.0)
    n = wp.vec3(0.0)
    if iv.t0 < iv.t1:
        if iv.t0 >= 0.0:
            t = iv.t0
            n = iv.n0
        elif iv.t1 > 0.0:
            t = iv.t1
            n = iv.n1
    if t >= 0.0 and t < tmax_o:
        so = solid * SOLID_BLOCK
        out.hit.t = t / rd_len
        out.hit.material = int(P[so + BLOCK_MATERIAL])
        nw = _world_normal(P, so, n, rd_w)
        out.hit.normal = nw
        out.hit.geo_normal = nw
        out.block = solid
        out.h = 0.0  # the normal is final (with_normal leaves it)
    return out


@wp.func
def _relaxation(rise: float, step: float) -> float:
    """The relaxed step, in units of the field, from the field's rise over the last step (its slope along the
    ray is g = rise / step). Were the field linear, the next unbounding sphere would still overlap this one up
    to a step of 2 / (1 - g): take a fraction of that (leaving a surface, g ~ cos of the angle to its normal,
    steps grow fast; approaching one head on, g ~ -1, it is a plain step). A step past the overlap is detected
    and redone as a plain one. Written as 2 step / (step - rise): one division on the march's critical path."""
    room = step - rise  # step * (1 - g)
    if room <= 0.0:  # g >= 1
        return MAX_RELAX
    return wp.clamp(RELAX_SAFETY * 2.0 * step / room, 1.0, MAX_RELAX)


def make_march(field, with_normal, interval=None, hull=None, cutter=None):
    """The march of any solid: ``field(data, class, base, p)`` is the scene's generated field dispatch;
    ``interval(data, class, base, ro, rd)`` (``intervals.interval_dispatch``), where some class may have a
    closed form, answers those solids without marching; ``hull(data, class, base, p)`` (``hulls.hull_dispatch``),
    a convex field below the solid's, lets a ray that starts outside the hull and moves away from it skip the
    march; ``cutter(data, class, base, ro, rd)`` (``hulls.cutter_dispatch``), the exit of a hard subtraction's
    closed-form cutters that hold the ray's origin, where the march of a ray starting there begins."""
    closed = interval is not None
    interval = interval or _no_interval
    hulled = hull is not None
    hull = hull or _no_hull
    cuts = cutter is not None
    cutter = cutter or _no_cutter

    def march(
        data: SdfData, solid: int, ro_w: wp.vec3, rd_w: wp.vec3, t_max: float, cone: float, want_normal: int
    ) -> TraceResult:
        P = data.params
        so = solid * SOLID_BLOCK
        c = int(P[so + BLOCK_CLASS])
        b = int(P[so + BLOCK_BASE])
        res = _start()
        res.visits = 1
        rdv = affine_vector(P, so + BLOCK_XFORM, rd_w)
        rd_len = wp.length(rdv)
        if rd_len < 1.0e-30 or rd_len > 1.0e30:
            return res
        rd = rdv / rd_len
        ro = affine_point(P, so + BLOCK_XFORM, ro_w)
        tmax_o = wp.min(t_max, 1.0e30) * rd_len  # object-space lengths are world lengths * rd_len
        iv = Interval()
        iv.ok = 0
        if wp.static(closed):
            iv = interval(data, c, b, ro, rd)
            if iv.ok == 1:  # (before the box's slab test, which a closed form does not need)
                return _closed_form_hit(P, solid, iv, tmax_o, rd_len, rd_w, res)
        lo = wp.vec3(P[so + BLOCK_BOX_LO], P[so + BLOCK_BOX_LO + 1], P[so + BLOCK_BOX_LO + 2])
        hi = wp.vec3(P[so + BLOCK_BOX_HI], P[so + BLOCK_BOX_HI + 1], P[so + BLOCK_BOX_HI + 2])
        span = slab(ro, rd, lo, hi)
        if iv.ok == 2:  # a tighter bound than the box: march only there (outside it: no evaluation)
            span = wp.vec2(wp.max(span[0], iv.t0), wp.min(span[1], iv.t1))
        t_start = wp.max(span[0], 0.0)
        t_end = wp.min(span[1], tmax_o)
        if t_start > t_end:
            return res
        base = ro + rd * t_start  # re-based origin: the march works with small numbers near the solid
        # Coordinates along the march are at most scale + s in magnitude: float32 noise (and so the epsilon
        # floor and the normal step) scales with that.
        scale = wp.max(_max_abs(base), 1.0)
        eps_floor = EPS_REL * scale
        sgn = float(1.0)
        f0 = float(0.0)
        if span[0] <= 0.0:  # the ray starts in the box: inside the solid -> trace the negated field
            f0 = field(data, c, b, base)
            res.evals += 1
            if f0 < 0.0:
                sgn = -1.0
            elif wp.static(hulled):
                # Outside a convex hull field a (field >= a) and leaving it: phi(t) = a(base + t rd) is convex, so
                # phi(t) >= phi(0) + t phi'(0) >= phi(0) > 0 once the backward difference (a lower bound of
                # phi'(0)) is positive beyond float noise: the ray never enters the hull, nor crosses the solid.
                a0 = hull(data, c, b, base)
                if a0 > NO_HULL:  # (a class without a hull evaluates nothing)
                    res.evals += 1
                if a0 > 2.0 * eps_floor:
                    a1 = hull(data, c, b, base - rd * (LEAVE_STEP * scale))
                    res.evals += 1
                    if a0 - a1 > 4.0 * eps_floor:
                        return res
        s = float(0.0)  # distance marched from base
        s_end = t_end - t_start
        skin = SKIN_REL * scale  # |field| below this is float noise: a crossing needs field < -skin
        omega = float(OMEGA)
        prev_r = float(0.0)
        step = float(0.0)
        band_step = float(BAND_STEP) * eps_floor
        r_probe = float(1.0e30)
        bracketed = int(0)
        capped = int(1)
        r = float(0.0)
        s_safe = float(0.0)  # last evaluated point strictly outside the surface, and its field value
        r_safe = float(0.0)
        if span[0] <= 0.0:
            r_safe = sgn * f0
        if wp.static(cuts):
            if sgn > 0.0:
                # Inside a hard subtraction's cutter (a ray leaving the wall of a spherical hole, or entering the
                # box through the hole): no point of the solid lies strictly inside it, so the march starts just
                # before the cutter's exit.
                t_cut = cutter(data, c, b, base, rd)
                if t_cut > 0.0:
                    if t_cut >= s_end:
                        return res
                    s = CUT_BACK * t_cut
                    if span[0] > 0.0:  # no field value at the box entry: the bracket's outside end is here
                        s_safe = s
        for _i in range(MAX_STEPS):
            if s > s_end:
                if omega > 1.0 and step > prev_r:
                    # A relaxed step may jump past the surface and the box exit: redo it as a plain step.
                    s = s - step + prev_r
                    step = prev_r
                    omega = 1.0
                    continue
                capped = 0
                break
            r = sgn * field(data, c, b, base + rd * s)
            res.evals += 1
            res.steps += 1
            if omega > 1.0 and r + prev_r < step:
                # The relaxed step left the previous unbounding sphere: go back to its plain step.
                s = s - step + prev_r
                step = prev_r
                omega = 1.0
                continue
            if r < -skin:
                # A sign change between the last outside point and here: the ray crosses the surface.
                bracketed = 1
                capped = 0
                break
            if r < eps_floor:
                # Within float noise of the surface, not through it: a tangent ray, or a zero-thickness skin
                # (regularized CSG: not a surface). Step through the noise band with doubling strides.
                if r > 0.0:
                    s_safe = s
                    r_safe = r
                prev_r = 0.0
                step = 0.0
                omega = 1.0
                s = s + band_step
                band_step = 2.0 * band_step
                continue
            band_step = float(BAND_STEP) * eps_floor
            s_safe = s
            r_safe = r
            # the field falls, but slowly: a grazing approach (a field that grows or stays is not approaching)
            creeping = step > 0.0 and prev_r > r and prev_r - r < CREEP * step
            if (r < cone * (t_start + s) or creeping) and r < 0.5 * r_probe:
                # Within a fraction of the pixel footprint: look just past the surface for the crossing (a
                # bracket for the refinement) instead of converging on it step by step: at twice the distance
                # or, creeping towards a face at a grazing angle, past where the field's fall along the ray
                # predicts it. No crossing there (a ray passing by): march on, and probe again only once
                # the field has halved. A hit still needs the sign change.
                ahead = 2.0 * r
                if step > 0.0 and prev_r > r:
                    ahead = wp.max(ahead, PROBE_PAST * r * step / (prev_r - r))
                r_probe = r
                sp = wp.min(s + ahead + cone * (t_start + s), s_end)
                fp = sgn * field(data, c, b, base + rd * sp)
                res.evals += 1
                if fp < -skin:
                    s = sp
                    r = fp
                    bracketed = 1
                    capped = 0
                    break
            relax = omega
            if omega > 1.0 and step > 0.0:
                relax = _relaxation(r - prev_r, step)
            prev_r = r
            step = r * relax
            s = s + step
        sa = s_safe
        fa = r_safe
        sb = s
        fb = r
        if capped == 1:
            # Out of steps while creeping along a surface (grazing): probe ahead with doubling strides for a
            # sign change (a crossing is certain between a positive and a negative sample); none is a miss.
            sa = s_safe
            fa = r_safe
            stride = 2.0 * r_safe
            for _j in range(PROBES):
                sb = wp.min(sa + wp.max(stride, fa), s_end)
                fb = sgn * field(data, c, b, base + rd * sb)
                res.evals += 1
                res.steps += 1
                if fb < -skin:
                    bracketed = 1
                    break
                if sb >= s_end:
                    break
                if fb > 0.0:
                    sa = sb
                    fa = fb
                stride = 2.0 * stride
        if bracketed == 0:
            return res
        if want_normal == ANY_HIT:
            # A shadow ray needs only that a crossing lies before t_max: the bracket proves it.
            res.hit.t = (t_start + sa) / rd_len
            res.hit.material = int(P[so + BLOCK_MATERIAL])
            return res
        # Regula falsi, Illinois variant, on [sa, sb] with fa > 0 > fb: lands on the surface to float precision.
        # A bracket from a probe may hold several crossings (a grazed operand's entry and exit, then the next
        # one's entry) and the refinement may settle on a later one: where the part of the bracket no
        # unbounding sphere covered is long, samples across it; one inside starts a new bracket there.
        s0 = sa
        gap_lo = sa + fa  # covered up to here by the sphere at the bracket's start
        s = sa
        for _v in range(GAP_CHECKS + 1):
            side = int(0)
            for _j in range(REFINE_STEPS):
                sm = (sa * fb - sb * fa) / (fb - fa)
                fm = sgn * field(data, c, b, base + rd * sm)
                res.evals += 1
                if fm > 0.0:
                    sa = sm
                    fa = fm
                    if side == 1:
                        fb = 0.5 * fb
                    side = 1
                else:
                    sb = sm
                    fb = fm
                    if side == -1:
                        fa = 0.5 * fa
                    side = -1
                if wp.abs(fm) < 0.1 * eps_floor:  # far below any origin offset (1e-4 * scale)
                    break
            s = sa  # the last point on the ray's own side: the next segment starts outside the surface
            if wp.abs(fb) < 0.5 * wp.abs(fa):
                s = sb
            if s - gap_lo <= 2.0 * (gap_lo - s0):
                break
            fm = float(0.0)
            sm = gap_lo
            for k in range(GAP_SAMPLES):
                sm = gap_lo + (s - gap_lo) * (float(k) + 0.5) / float(GAP_SAMPLES)
                fm = sgn * field(data, c, b, base + rd * sm)
                res.evals += 1
                if fm < -skin:
                    break
            if fm >= -skin:
                break
            sa = s0  # an earlier crossing: refine [s0, sm] instead
            fa = gap_lo - s0
            sb = sm
            fb = fm
        eps = wp.max(EPS_REL * wp.max(scale, s), cone * (t_start + s))
        t_obj = t_start + s
        res.hit.t = t_obj / rd_len
        res.hit.material = int(P[so + BLOCK_MATERIAL])
        res.point = base + rd * s
        res.h = wp.max(eps, NORMAL_REL * wp.max(scale, s))
        res.block = solid
        res.side = sgn
        if want_normal != 0:
            res = with_normal(data, res, rd_w)
        return res

    return march


@wp.func
def _no_hull(data: SdfData, c: int, b: int, p: wp.vec3) -> float:
    return NO_HULL


@wp.func
def _no_cutter(data: SdfData, c: int, b: int, ro: wp.vec3, rd: wp.vec3) -> float:
    return 0.0


@wp.func
def _no_interval(data: SdfData, c: int, b: int, ro: wp.vec3, rd: wp.vec3) -> Interval:
    iv = Interval()
    iv.ok = 0
    return iv


@wp.func
def _start() -> TraceResult:
    r = TraceResult()
    r.hit = miss()
    r.steps = 0
    r.evals = 0
    r.visits = 0
    r.side = 1.0
    r.point = wp.vec3(0.0)
    r.h = 0.0
    r.block = 0
    return r


@wp.func
def _nearer(best: TraceResult, r: TraceResult) -> TraceResult:
    """The nearer hit of two marches, with the work of both."""
    out = best
    if r.hit.t < best.hit.t:
        out = r
    out.steps = best.steps + r.steps
    out.evals = best.evals + r.evals
    out.visits = best.visits + r.visits
    return out


@functools.cache
def _tracers(classes: tuple, use_bvh: bool, split: bool = False, hulls: bool = True):
    """intersect / occluded / intersect_stats for a set of solid structures (cached by the set).

    With ``use_bvh`` a ray visits only the items whose world box it meets (``wp.Bvh`` over the solids' boxes,
    the spans of split curves and the operands of hard unions at a solid's root, traversal pruned at the
    nearest hit so far); without, every solid whole, in turn (the reference the BVH is tested against). A
    split solid's first hit from outside is the nearest of its pieces' (it is their union); a ray starting
    inside a piece (``split``: found by a point query on the BVH) marches the whole solid instead, and skips
    its pieces (it leaves through the solid's surface, not through a piece's inside another). ``hulls=False``
    leaves out the convex-hull leaving test (``hulls.py``: the reference it is tested against)."""
    field_any, module = field_dispatch(classes)
    with_normal = wp.func(make_normal(field_any), name="sdf_normal", module=module)
    # Out of line: the integrator calls intersect and occluded from several places, and each would otherwise
    # inline its own copies of the march (compile time; a call per solid visited costs nothing measurable).
    hull = hull_dispatch(classes) if hulls else None
    cutter = cutter_dispatch(classes) if hulls else None
    march_f = make_march(field_any, with_normal, interval_dispatch(classes), hull, cutter)
    march = wp.func(march_f, name="sdf_march" + ("" if hulls else "_unhulled"), module=module, inline=False)

    @wp.func
    def inside_split(data: SdfData, ro: wp.vec3) -> wp.vec2i:
        """(the split solid, a curve or a hard union, one of whose pieces holds ro, or -1; evaluations spent)."""
        inside = int(-1)
        evals = int(0)
        if wp.static(split):
            P = data.params
            stack = Stack()
            sp = int(1)  # stack[0] = 0: the root
            while sp > 0 and inside < 0:
                sp -= 1
                ref = stack[sp]
                if ref < 0:
                    blk = -1 - ref
                    so = blk * SOLID_BLOCK
                    parent = int(P[so + BLOCK_PARENT])
                    if parent != blk:
                        p = affine_point(P, so + BLOCK_XFORM, ro)
                        evals += 1
                        if field_any(data, int(P[so + BLOCK_CLASS]), int(P[so + BLOCK_BASE]), p) < 0.0:
                            inside = parent
                else:
                    o = 4 * ref
                    ch = data.children[ref]
                    if holds(ro, data.boxes[o + 2], data.boxes[o + 3]):
                        stack[sp] = ch[1]
                        sp += 1
                    if holds(ro, data.boxes[o], data.boxes[o + 1]):
                        stack[sp] = ch[0]
                        sp += 1
        return wp.vec2i(inside, evals)

    if use_bvh:

        def stats(data: SdfData, ro: wp.vec3, rd: wp.vec3, t_max: float, cone: float) -> TraceResult:
            best = _start()
            best.hit.t = t_max
            start = inside_split(data, ro)
            inside = start[0]
            best.evals = start[1]
            if inside >= 0:
                best = _nearer(best, march(data, inside, ro, rd, t_max, cone, 0))
            inv = safe_inverse(rd)
            stack = Stack()  # references (nodes >= 0, items < 0) and their entry distances, nearest on top
            dist = Dists()
            sp = int(0)
            ref = int(0)  # the reference being visited: the root, then the nearer child of each node met
            steps = best.steps
            evals = best.evals
            visits = best.visits
            walking = int(1)
            while walking == 1:
                pop = int(1)
                if ref < 0:
                    blk = -1 - ref
                    if inside < 0 or int(data.params[blk * SOLID_BLOCK + BLOCK_PARENT]) != inside:
                        # normals only for the nearest, at the end; the work of every march is counted apart, so
                        # that only a nearer hit copies the result
                        r = march(data, blk, ro, rd, best.hit.t, cone, 0)
                        steps += r.steps
                        evals += r.evals
                        visits += r.visits
                        if r.hit.t < best.hit.t:
                            best = r
                else:
                    # (inlined: a function returning both children as a struct made the walk 1.7x slower)
                    o = 4 * ref
                    e0 = box_entry(ro, inv, data.boxes[o], data.boxes[o + 1], best.hit.t)
                    e1 = box_entry(ro, inv, data.boxes[o + 2], data.boxes[o + 3], best.hit.t)
                    ch = data.children[ref]
                    near = ch[0]
                    far = ch[1]
                    if e1 < e0:
                        near = ch[1]
                        far = ch[0]
                        e = e0
                        e0 = e1
                        e1 = e
                    if e1 < T_MISS:
                        stack[sp] = far
                        dist[sp] = e1
                        sp += 1
                    if e0 < T_MISS:  # the nearer child next, without a trip through the stack
                        ref = near
                        pop = int(0)
                if pop == 1:
                    walking = int(0)
                    while sp > 0:
                        sp -= 1
                        if dist[sp] < best.hit.t:  # else it lies behind the best hit: drop it
                            ref = stack[sp]
                            walking = int(1)
                            break
            best.steps = steps
            best.evals = evals
            best.visits = visits
            if best.hit.t >= t_max:
                best.hit = miss()
            else:
                best = with_normal(data, best, rd)
            return best

        def occluded(data: SdfData, ro: wp.vec3, rd: wp.vec3, t_max: float, cone: float) -> bool:
            inside = inside_split(data, ro)[0]
            if inside >= 0:
                if march(data, inside, ro, rd, t_max, cone, ANY_HIT).hit.t < t_max:
                    return True
            inv = safe_inverse(rd)
            stack = Stack()
            sp = int(0)
            ref = int(0)  # the reference being visited: the root, then the last child of each node met
            # Items whose box holds the origin (the solid a shadow ray leaves, which it seldom hits) are marched
            # last, after every other item the ray meets: any hit ends the walk, and those are the likely ones.
            held = wp.vec2i(0, 0)  # up to 2 such item references (< 0); 0: none
            walking = int(1)
            while walking == 1:
                nxt = int(0)  # the child to visit next (no child is the root, 0)
                if ref < 0:
                    blk = -1 - ref
                    if inside < 0 or int(data.params[blk * SOLID_BLOCK + BLOCK_PARENT]) != inside:
                        if march(data, blk, ro, rd, t_max, cone, ANY_HIT).hit.t < t_max:
                            return True
                else:
                    o = 4 * ref
                    e0 = box_entry(ro, inv, data.boxes[o], data.boxes[o + 1], t_max)
                    e1 = box_entry(ro, inv, data.boxes[o + 2], data.boxes[o + 3], t_max)
                    ch = data.children[ref]
                    for side in range(2):
                        e = e0
                        if side == 1:
                            e = e1
                        if e < T_MISS:
                            if e <= 0.0 and ch[side] < 0 and held[1] == 0:
                                held[wp.where(held[0] == 0, 0, 1)] = ch[side]
                            else:
                                if nxt != 0:
                                    stack[sp] = nxt
                                    sp += 1
                                nxt = ch[side]
                if nxt != 0:  # the last child met next, without a trip through the stack (the same order)
                    ref = nxt
                elif sp > 0:
                    sp -= 1
                    ref = stack[sp]
                else:
                    walking = int(0)
            for k in range(2):
                if held[k] < 0:
                    blk = -1 - held[k]
                    if inside < 0 or int(data.params[blk * SOLID_BLOCK + BLOCK_PARENT]) != inside:
                        if march(data, blk, ro, rd, t_max, cone, ANY_HIT).hit.t < t_max:
                            return True
            return False

    else:

        def stats(data: SdfData, ro: wp.vec3, rd: wp.vec3, t_max: float, cone: float) -> TraceResult:
            best = _start()
            best.hit.t = t_max
            for i in range(data.count):
                best = _nearer(best, march(data, i, ro, rd, best.hit.t, cone, 1))
            if best.hit.t >= t_max:
                best.hit = miss()
            return best

        def occluded(data: SdfData, ro: wp.vec3, rd: wp.vec3, t_max: float, cone: float) -> bool:
            for i in range(data.count):
                if march(data, i, ro, rd, t_max, cone, ANY_HIT).hit.t < t_max:
                    return True
            return False

    tag = ("bvh" if use_bvh else "all") + ("_split" if split else "") + ("" if hulls else "_unhulled")
    stats_f = wp.func(stats, name=f"sdf_stats_{tag}", module=module)

    def intersect(data: SdfData, ro: wp.vec3, rd: wp.vec3, t_max: float, cone: float) -> Hit:
        return stats_f(data, ro, rd, t_max, cone).hit

    return (
        wp.func(intersect, name=f"sdf_intersect_{tag}", module=module),
        wp.func(occluded, name=f"sdf_occluded_{tag}", module=module),
        stats_f,
        field_any,
        module,
    )


@dataclass
class SdfGeometry:
    """What the integrator needs: pass ``data`` to the kernel, call ``intersect`` / ``occluded`` inside it.

    ``intersect(data, ro, rd, t_max, cone) -> Hit`` (outward normals, ``Hit.material`` = the solid's
    material); ``occluded(data, ro, rd, t_max, cone) -> bool``; ``intersect_stats`` returns a
    ``TraceResult`` (hit plus steps and field evaluations). ``cone`` is the pixel spread in radians: it
    sets the normals' finite-difference step only (hits are crossings, whatever the cone).
    """

    data: SdfData
    intersect: object
    occluded: object
    intersect_stats: object
    field_any: object
    bounds: tuple[np.ndarray, np.ndarray]
    key: str
    structures: tuple
    classes: tuple
    params: wp.array
    curves: wp.array
    bvh: object  # the item BVH's (boxes, children) arrays (``item_bvh``; None without)
    items: int = 0  # BVH items (solids, span groups of split curves, operands of split unions)


#: The structure of a group of spans of a split tube curve (its field is those spans' tube).
SPAN = ("span", XF_NONE, ())
CURVE_ROOT = ("curve", XF_NONE, ())


#: Most consecutive spans in one BVH item of a split curve (spans much shorter than the tube is thick are
#: grouped so that a ray crossing the tube meets a few items, not a dozen overlapping ones).
MAX_GROUP = 8


def _span_groups(solid: SdfSolid) -> tuple[list[tuple[int, int]], np.ndarray, np.ndarray]:
    """Groups (first span, count) of a root curve's spans, about a tube diameter long, and their object-space
    boxes (G, 3), padded like ``object_box``."""
    spans, radii, _ = curve_spans(solid.root.params)
    lo = spans.min(axis=1) - radii[:, None]
    hi = spans.max(axis=1) + radii[:, None]
    length = np.linalg.norm(spans[:, 2] - spans[:, 0], axis=1)
    groups, j = [], 0
    while j < len(spans):
        n, size = 1, length[j]
        while j + n < len(spans) and n < MAX_GROUP and size + length[j + n] <= 2.0 * radii[j]:
            size += length[j + n]
            n += 1
        groups.append((j, n))
        j += n
    glo = np.array([lo[a : a + n].min(axis=0) for a, n in groups])
    ghi = np.array([hi[a : a + n].max(axis=0) for a, n in groups])
    pad = 1e-4 * np.maximum(1.0, np.max(np.abs(np.concatenate([glo, ghi], axis=1)), axis=1, keepdims=True))
    return groups, glo - pad, ghi + pad


def _union_pieces(solid: SdfSolid) -> list[SdfSolid]:
    """The operands of a hard union at the solid's root as solids of their own (placed where they are in it),
    or [] for any other root. The union is their union, so its first hit from outside is the nearest of theirs."""
    root = solid.root
    if root.kind != "union" or float(root.smoothness) > 0.0 or len(root.children) < 2:
        return []
    m = root_matrix(solid)
    return [SdfSolid(c, m, solid.material, f"{solid.name}/{c.name or c.kind}") for c in root.children]


def _pack(solids: list[SdfSolid], split: bool = False) -> tuple[tuple, tuple, list[float], list, list]:
    """(structures, classes, params, curve records, BVH items with their world boxes).

    Solid blocks first, then (with ``split``) one block per span group of every solid whose root is a tube
    curve and one per operand of every hard union at a solid's root (``BLOCK_PARENT``: that solid), then the
    node numbers. Items: the blocks the BVH holds, as (block, world lo, world hi): a split solid's pieces
    instead of the solid."""
    curves: list = []
    planned = [plan_solid(solid, curves) for solid in solids]
    structures = tuple(p[0] for p in planned)
    spans = []  # (solid index, first span record, (span groups, object boxes lo, hi))
    pieces = []  # (solid index, piece, planned piece)
    if split:
        for i, (solid, (structure, params)) in enumerate(zip(solids, planned, strict=True)):
            if structure == CURVE_ROOT and params[1] > 0:
                spans.append((i, int(params[0]), _span_groups(solid)))
            pieces.extend((i, piece, plan_solid(piece, curves)) for piece in _union_pieces(solid))
    classes = structure_classes(structures + ((SPAN,) if spans else ()) + tuple(p[2][0] for p in pieces))
    index = {c: i for i, c in enumerate(classes)}
    n_blocks = len(solids) + sum(len(sp[2][0]) for sp in spans) + len(pieces)  # a block per span group, piece
    blocks: list[float] = []
    base = SOLID_BLOCK * n_blocks
    for i, (solid, (structure, params)) in enumerate(zip(solids, planned, strict=True)):
        lo, hi = object_box(solid)
        blocks.extend(solid_block(solid, lo, hi, index[structure], base, i))
        base += len(params)
    split_solids = {sp[0] for sp in spans} | {p[0] for p in pieces}
    items = [(i, *solid_bounds(solid)) for i, solid in enumerate(solids) if i not in split_solids]
    span_params: list[float] = []
    for i, first, (groups, los, his) in spans:
        m = root_matrix(solids[i])
        for (j, n), lo, hi in zip(groups, los, his, strict=True):
            items.append((len(blocks) // SOLID_BLOCK, *transform_box(m, lo, hi)))
            blocks.extend(solid_block(solids[i], lo, hi, index[SPAN], base + len(span_params), i))
            span_params.extend([float(first + j), float(n)])
    base += len(span_params)
    for i, piece, (structure, params) in pieces:
        items.append((len(blocks) // SOLID_BLOCK, *solid_bounds(piece)))
        lo, hi = object_box(piece)
        blocks.extend(solid_block(piece, lo, hi, index[structure], base, i))
        base += len(params)
    values = blocks + [v for _, params in planned for v in params] + span_params
    values += [v for *_, (_, params) in pieces for v in params]
    if len(values) >= 2**24:
        raise ValueError("SDF geometry: over 16M parameters (indices are stored as float32)")
    check_finite(values, "SDF geometry")
    return structures, classes, values, curves, items


def _curve_array(curves: list) -> np.ndarray:
    """The planner's (n, 4) curve record blocks as one float32 array (one zero record when there are none)."""
    crv = np.concatenate(curves) if curves else np.zeros((1, 4))
    return np.ascontiguousarray(crv if len(crv) else np.zeros((1, 4)), dtype=np.float32)


def _data(values: list[float], curves: list, device) -> SdfData:
    data = SdfData()
    data.params = wp.array(np.asarray(values if values else [0.0], dtype=np.float32), dtype=float, device=device)
    data.curves = wp.array(_curve_array(curves), dtype=wp.vec4, device=device)
    data.count = 0
    data.boxes = wp.zeros(4, dtype=wp.vec3, device=device)
    data.children = wp.zeros(1, dtype=wp.vec2i, device=device)
    return data


def _padded(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Boxes (N, 3) widened by float32 rounding of the box test."""
    pad = 1e-6 * np.maximum(np.max(np.abs(np.concatenate([lo, hi], axis=1)), axis=1, keepdims=True), 1.0)
    return lo - pad, hi + pad


def world_boxes(solids: list[SdfSolid]) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) arrays (N, 3) of the solids' world boxes, widened by float32 rounding of the box test."""
    boxes = [solid_bounds(s) for s in solids]
    return _padded(np.array([b[0] for b in boxes], np.float64), np.array([b[1] for b in boxes], np.float64))


def make_sdf_geometry(solids: list[SdfSolid], device=None, use_bvh: bool = True, hulls: bool = True) -> SdfGeometry:
    """Generate (or reuse, by the set of structures) the tracing code for ``solids`` and upload their numbers.

    The BVH holds each solid's world box, except that a solid whose root is a tube curve is split into its
    spans (a ray marches only the spans it meets). ``use_bvh=False`` marches every solid whole for every ray
    (the reference for the BVH's tests)."""
    solids = list(solids)
    structures, classes, values, curves, items = _pack(solids, split=use_bvh)
    split = any(it[0] >= len(solids) for it in items)  # curve spans or union operands stand for some solid
    intersect, occluded, stats, field_any, _module = _tracers(classes, use_bvh, split, hulls)
    data = _data(values, curves, device)
    data.count = len(solids)
    bvh = None
    if solids:
        lo, hi = world_boxes(solids)
        bounds = (lo.min(axis=0), hi.max(axis=0))
        if use_bvh and items:
            ilo, ihi = _padded(np.array([it[1] for it in items]), np.array([it[2] for it in items]))
            boxes, children, _ = item_bvh.build(ilo, ihi, np.array([it[0] for it in items]))
            data.boxes = wp.array(boxes, dtype=wp.vec3, device=device)
            data.children = wp.array(children, dtype=wp.vec2i, device=device)
            bvh = (data.boxes, data.children)
    else:
        bounds = (np.full(3, np.inf), np.full(3, -np.inf))
    return SdfGeometry(
        data=data,
        intersect=intersect,
        occluded=occluded,
        intersect_stats=stats,
        field_any=field_any,
        bounds=bounds,
        key=structure_key(classes) + ("" if use_bvh else "-all") + ("" if hulls else "-unhulled"),
        structures=structures,
        classes=classes,
        params=data.params,
        curves=data.curves,
        bvh=bvh,
        items=len(items) if use_bvh else 0,
    )


def upload_sdf_geometry(scene: Scene, device) -> GeometryUpload | None:
    """The scene's SDF solids as a geometry kind (``geometry.interface``), keyed by their topology.

    Numbers the field cannot use raise SceneError (``codegen.check_node``); a solid whose sizes and positions
    reach past ``MAX_EXTENT`` (``codegen.solid_reach``) is left out with a warning naming it.
    """
    if not scene.sdf_solids:
        return None
    kept, warnings = [], []
    for solid in scene.sdf_solids:
        check_node(solid.root)
        why = reach_problem(solid_reach(solid))
        if why:
            warnings.append(f"SDF solid {solid.name or solid.root.kind!r}: {why}; left out")
        else:
            kept.append(solid)
    if not kept:
        return left_out("sdf", warnings)
    geo = make_sdf_geometry(kept, device)
    return GeometryUpload(
        "sdf", geo.data, geo.intersect, geo.occluded, geo.bounds, (geo.key,), keep_alive=[geo], warnings=warnings
    )


def solid_bounds(solid: SdfSolid) -> tuple[np.ndarray, np.ndarray]:
    """World-space box (lo, hi) holding the solid's surface (smooth blends included); planes reach +-1e6."""
    lo, hi = object_box(solid)
    m = root_matrix(solid)
    if np.any(lo > hi):
        return lo, hi
    lo, hi = transform_box(m, np.maximum(lo, -BIG), np.minimum(hi, BIG))
    return lo, hi


@functools.cache
def _field_kernel(classes: tuple):
    """One kernel evaluating any of the solids (world points, world distance bound) for host-side use."""
    field_any, module = field_dispatch(classes)

    def k(data: SdfData, points: wp.array(dtype=wp.vec3), out: wp.array2d(dtype=float)):
        s, i = wp.tid()
        so = s * SOLID_BLOCK
        P = data.params
        p = affine_point(P, so + BLOCK_XFORM, points[i])
        out[s, i] = P[so + BLOCK_SIGMA] * field_any(data, int(P[so + BLOCK_CLASS]), int(P[so + BLOCK_BASE]), p)

    return wp.kernel(k, enable_backward=False, module=module)


def evaluate_fields(solids: list[SdfSolid], points: np.ndarray, device=None) -> np.ndarray:
    """Signed distances (S, N) of several solids at world points (N, 3): one generated kernel for all."""
    pts = np.ascontiguousarray(np.asarray(points, dtype=np.float32).reshape(-1, 3))
    out = wp.zeros((len(solids), len(pts)), dtype=float, device=device)
    if len(pts) and len(solids):
        _, classes, values, curves, _ = _pack(list(solids))
        data = _data(values, curves, device)
        inputs = [data, wp.array(pts, dtype=wp.vec3, device=device), out]
        wp.launch(_field_kernel(classes), (len(solids), len(pts)), inputs=inputs, device=device)
    return out.numpy()


def evaluate_field(solid: SdfSolid, points: np.ndarray, device=None) -> np.ndarray:
    """The solid's signed distance at world points (N, 3), with the same generated code the tracer uses.

    Object distances are scaled by the placement's smallest singular value (exact for rigid motion and
    uniform scale, a 1-Lipschitz lower bound otherwise).
    """
    return evaluate_fields([solid], points, device)[0]


__all__ = [
    "SdfData",
    "SdfGeometry",
    "TraceResult",
    "evaluate_field",
    "evaluate_fields",
    "make_sdf_geometry",
    "min_scale",
    "solid_bounds",
]
