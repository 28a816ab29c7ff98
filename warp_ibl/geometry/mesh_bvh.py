"""A 4-wide BVH over triangles for the CPU: SoA child boxes, triangles stored in leaf order, Warp's watertight test.

Warp's ``mesh_query_ray`` walks a binary BVH one box at a time and reaches every triangle through two index
lookups; on the CPU a ray costs ~20 ns per node visit, mostly latency. Here a node holds the boxes of its four
children as six ``vec4`` rows (lower x, y, z, upper x, y, z), so one visit tests four boxes in straight-line
code, the tree has half the levels, and hit children are pushed in distance order (nearest on top, each with its
entry distance so a closest-hit query skips what lies behind its best hit). Leaves hold up to ``LEAF_MAX``
consecutive triangles whose corners are copied in leaf order.

The triangle test is Woop, Benthin and Wald's watertight test ("Watertight Ray/Triangle Intersection", JCGT
2013), as Warp's ``intersect_ray_tri_woop``, with the ray's shear computed once per ray and the edge functions'
2x2 determinants in float64 (exact products; the sign is exact, so a ray through a shared edge or vertex never
slips between two triangles). Hits are reported like ``wp.mesh_query_ray``'s: 0 <= t < t_max and barycentrics
(u, v) with p = u p0 + v p1 + (1 - u - v) p2.

The build (``build_bvh``) is a binned SAH top-down build in one serial Warp kernel (C++ speed on the CPU); a
node takes its four children by splitting the largest child in two until there are four. ``TriangleBvh.refit``
keeps the tree and recomputes its boxes for moved points (animation).
"""

from __future__ import annotations

import numpy as np
import warp as wp

# Triangles per leaf at most (the leaf code keeps the count in 4 bits).
LEAF_MAX = 4
LEAF_BITS = 4
# SAH bins per axis.
BINS = 16
# Nodes deeper than this split at the median (each binary split then halves a range: fewer than 27 more levels).
SAH_DEPTH = 16
# Traversal stack entries (plain C arrays, never cleared: their size costs nothing): a node visit leaves at most 4
# pending, so 4 x (SAH_DEPTH + 27) < STACK; the build checks its depth against it.
STACK = 256
# Pending nodes of the serial build (depth-first: each level leaves at most 3 behind).
BUILD_STACK = 1024
# Box slab far distances grow by this factor: the float32 rounding of the slab distances can never make a ray
# that touches a box's face miss it (the triangle test alone decides).
FAR_SCALE = 1.0 + 2.0**-20
# Empty child slots get this box: no ray with t_max below it can reach it.
FAR_BOX = 1.0e30
# A zero direction component is replaced by this (as Warp does) so 1/d stays finite.
TINY_DIR = 1.0e-20
BIG = 3.0e38


@wp.struct
class TriangleBvhData:
    """Device side of one or more ``TriangleBvh`` (concatenated: nodes and leaves of each after the last's).

    ``box``: 6 rows per node (its children's lower x, y, z, upper x, y, z). ``child``: per node, a child >= 0 is
    a node index, < 0 the leaf ``-1 - child``. A leaf holds up to 4 triangles as 9 rows of ``tri`` (corner 0 x, y,
    z, corner 1 x, y, z, corner 2 x, y, z; lane k is triangle k) and their face indices in ``face`` (-1 in unused
    lanes, whose corners are all 0: a zero-area triangle, never hit). Empty child slots point to an empty leaf.
    """

    box: wp.array(dtype=wp.vec4)
    child: wp.array(dtype=wp.vec4i)
    tri: wp.array(dtype=wp.vec4)
    face: wp.array(dtype=wp.vec4i)


# The traversals are native C++ (``wp.func_native``): Warp's vec4 arithmetic compiles to scalar code on the CPU,
# clang's vector extensions to one SSE instruction per row. CPU only: CUDA devices keep Warp's wp.Mesh.
_SETUP = """
#if defined(__CUDA_ARCH__)
    __trap();
#else
    typedef float f4 __attribute__((ext_vector_type(4)));
    typedef double d4 __attribute__((ext_vector_type(4)));
    typedef int i4 __attribute__((ext_vector_type(4)));
    // one BVH of several concatenated: its nodes and leaves start at base[0], base[1]
    const float* nodes = (const float*)box.data + 24 * base[0];
    const int* kids = (const int*)child.data + 4 * base[0];
    const float* leaves = (const float*)tri.data + 36 * base[1];
    auto load4 = [](const float* p) { f4 v; __builtin_memcpy(&v, p, sizeof(v)); return v; };
    auto vmin = [](f4 a, f4 b) { return __builtin_elementwise_min(a, b); };
    auto vmax = [](f4 a, f4 b) { return __builtin_elementwise_max(a, b); };
    const float org[3] = {o[0], o[1], o[2]};
    const float dir[3] = {d[0], d[1], d[2]};
    // slab test: 1/d with zero components replaced (as Warp does), the near plane's row per axis
    float inv[3];
    int near_row[3], far_row[3];
    for (int a = 0; a < 3; ++a) {
        inv[a] = 1.0f / (dir[a] == 0.0f ? TINY_DIR : dir[a]);
        near_row[a] = inv[a] >= 0.0f ? a : a + 3;
        far_row[a] = inv[a] >= 0.0f ? a + 3 : a;
    }
    const bool parallel = dir[0] == 0.0f || dir[1] == 0.0f || dir[2] == 0.0f;
    const f4 ox = org[0], oy = org[1], oz = org[2];
    const f4 ix = inv[0], iy = inv[1], iz = inv[2];
    // watertight test (Woop et al. 2013): kz the axis of largest |d|, kx, ky the others (swapped for d[kz] < 0)
    const float adx = fabsf(dir[0]), ady = fabsf(dir[1]), adz = fabsf(dir[2]);
    const int kz = adx > ady ? (adx > adz ? 0 : 2) : (ady > adz ? 1 : 2);
    int kx = kz == 2 ? 0 : kz + 1;
    int ky = kx == 2 ? 0 : kx + 1;
    if (dir[kz] < 0.0f) { const int k = kx; kx = ky; ky = k; }
    const f4 sx = dir[kx] / dir[kz], sy = dir[ky] / dir[kz], sz = 1.0f / dir[kz];
    const f4 okx = org[kx], oky = org[ky], okz = org[kz];
    // the four child boxes' entry distances; lanes that miss (or enter past t_far) get mask 0
    auto enter = [&](int node, float t_far, f4& t_near) {
        const float* b = nodes + 24 * node;
        f4 nx = (load4(b + 4 * near_row[0]) - ox) * ix, fx = (load4(b + 4 * far_row[0]) - ox) * ix;
        f4 ny = (load4(b + 4 * near_row[1]) - oy) * iy, fy = (load4(b + 4 * far_row[1]) - oy) * iy;
        f4 nz = (load4(b + 4 * near_row[2]) - oz) * iz, fz = (load4(b + 4 * far_row[2]) - oz) * iz;
        if (parallel) {
            // an axis the ray does not move along: its slab is everything or nothing (1/TINY_DIR would give a
            // ray in a box's face plane an exit distance of 0 there)
            f4* slab[3][2] = {{&nx, &fx}, {&ny, &fy}, {&nz, &fz}};
            for (int a = 0; a < 3; ++a) {
                if (dir[a] != 0.0f)
                    continue;
                for (int k = 0; k < 4; ++k) {
                    const bool inside = b[4 * a + k] <= org[a] && org[a] <= b[4 * (a + 3) + k];
                    (*slab[a][0])[k] = inside ? -BIG : BIG;
                    (*slab[a][1])[k] = inside ? BIG : -BIG;
                }
            }
        }
        t_near = vmax(vmax(nx, ny), vmax(nz, (f4)0.0f));
        const f4 tf = vmin(vmin(fx, fy), fz) * FAR_SCALE;
        const i4 hit = t_near <= vmin(tf, (f4)t_far);
        return (hit.x & 1) | (hit.y & 2) | (hit.z & 4) | (hit.w & 8);
    };
    // a leaf's four triangles: mask of the lanes hit with 0 <= t < t_far, and t, u, v per lane
    auto leaf_test = [&](int leaf, float t_far, f4& t, f4& u, f4& v) {
        const float* p = leaves + 36 * leaf;
        const f4 akz = load4(p + 4 * kz) - okz, bkz = load4(p + 4 * (3 + kz)) - okz;
        const f4 ckz = load4(p + 4 * (6 + kz)) - okz;
        const f4 ax = load4(p + 4 * kx) - okx - sx * akz, ay = load4(p + 4 * ky) - oky - sy * akz;
        const f4 bx = load4(p + 4 * (3 + kx)) - okx - sx * bkz, by = load4(p + 4 * (3 + ky)) - oky - sy * bkz;
        const f4 cx = load4(p + 4 * (6 + kx)) - okx - sx * ckz, cy = load4(p + 4 * (6 + ky)) - oky - sy * ckz;
        // edge functions with exact products (float64): exact signs, and an edge shared by two triangles gives
        // exactly opposite values, so no ray slips between them
        auto edge = [](f4 px, f4 py, f4 qx, f4 qy) {
            return __builtin_convertvector(__builtin_convertvector(px, d4) * __builtin_convertvector(qy, d4)
                                           - __builtin_convertvector(py, d4) * __builtin_convertvector(qx, d4), f4);
        };
        const f4 eu = edge(cx, cy, bx, by), ev = edge(ax, ay, cx, cy), ew = edge(bx, by, ax, ay);
        const i4 mixed = ((eu < 0.0f) | (ev < 0.0f) | (ew < 0.0f)) & ((eu > 0.0f) | (ev > 0.0f) | (ew > 0.0f));
        const f4 det = eu + ev + ew;
        const f4 rcp = 1.0f / det;
        t = (eu * (sz * akz) + ev * (sz * bkz) + ew * (sz * ckz)) * rcp;
        u = eu * rcp;
        v = ev * rcp;
        const i4 hit = ~mixed & (det != 0.0f) & (t >= 0.0f) & (t < t_far);
        return (hit.x & 1) | (hit.y & 2) | (hit.z & 4) | (hit.w & 8);
    };
    int stack_node[STACK];
    float stack_t[STACK];
    int sp = 0;
    int node = 0;
"""

_QUERY = (
    _SETUP
    + """
    // closest hit, or with any_hit the first hit found
    float best = t_max, best_u = 0.0f, best_v = 0.0f;
    int best_slot = -1;
    while (true) {
        if (node >= 0) {
            f4 tn;
            int m = enter(node, best, tn);
            const int* c = kids + 4 * node;
            if (m != 0 && (m & (m - 1)) == 0) {  // one child hit: no stack
                node = c[__builtin_ctz(m)];
                continue;
            }
            if (any_hit) {
                for (; m != 0; m &= m - 1) {
                    const int k = __builtin_ctz(m);
                    stack_node[sp] = c[k];
                    stack_t[sp++] = tn[k];
                }
            } else if (m != 0) {
                // hit children sorted by entry distance, the nearest visited next, the others pushed far to near
                int cn[4];
                float ct[4];
                int n = 0;
                for (; m != 0; m &= m - 1) {
                    const int k = __builtin_ctz(m);
                    int j = n++;
                    for (; j > 0 && ct[j - 1] > tn[k]; --j) {
                        ct[j] = ct[j - 1];
                        cn[j] = cn[j - 1];
                    }
                    ct[j] = tn[k];
                    cn[j] = c[k];
                }
                for (int j = n - 1; j > 0; --j) {
                    stack_node[sp] = cn[j];
                    stack_t[sp++] = ct[j];
                }
                node = cn[0];
                continue;
            }
        } else {
            f4 t, u, v;
            const int leaf = -1 - node;
            for (int m = leaf_test(leaf, best, t, u, v); m != 0; m &= m - 1) {
                const int k = __builtin_ctz(m);
                if (t[k] < best) {
                    best = t[k];
                    best_u = u[k];
                    best_v = v[k];
                    best_slot = 4 * leaf + k;
                }
            }
            if (any_hit && best_slot >= 0)
                break;
        }
        // the nearest pending entry that starts before the best hit
        while (sp > 0 && stack_t[sp - 1] >= best)
            --sp;
        if (sp == 0)
            break;
        node = stack_node[--sp];
    }
    return wp::vec_t<4, double>(best, best_u, best_v, best_slot);
#endif
"""
)


def _native(src: str) -> str:
    consts = {"TINY_DIR": f"{TINY_DIR!r}f", "FAR_SCALE": f"{FAR_SCALE!r}f", "STACK": str(STACK), "BIG": f"{BIG!r}f"}
    consts["BINS"] = str(BINS)
    for k, v in consts.items():
        src = src.replace(k, v)
    return src


@wp.func_native(_native(_QUERY))
def bvh_query_native(
    box: wp.array(dtype=wp.vec4),
    child: wp.array(dtype=wp.vec4i),
    tri: wp.array(dtype=wp.vec4),
    base: wp.vec2i,
    o: wp.vec3,
    d: wp.vec3,
    t_max: float,
    any_hit: bool,
) -> wp.vec4d:
    """(t, u, v, leaf slot 4 leaf + lane) of the nearest hit (with ``any_hit``, the first found); slot -1: none."""
    ...


@wp.struct
class TriangleHit:
    """A query's result: ``face`` -1 on a miss, else t and Warp's barycentrics (u, v)."""

    t: float
    u: float
    v: float
    face: int


@wp.func
def bvh_closest(bvh: TriangleBvhData, base: wp.vec2i, o: wp.vec3, d: wp.vec3, t_max: float) -> TriangleHit:
    """The nearest triangle hit with 0 <= t < t_max (``wp.mesh_query_ray``'s contract) in the BVH whose nodes and
    leaves start at ``base`` (0, 0 for the first or only one)."""
    q = bvh_query_native(bvh.box, bvh.child, bvh.tri, base, o, d, t_max, False)
    h = TriangleHit()
    h.t = float(q[0])
    h.u = float(q[1])
    h.v = float(q[2])
    slot = int(q[3])
    h.face = -1
    if slot >= 0:
        h.face = bvh.face[base[1] + slot // 4][slot % 4]
    return h


@wp.func
def bvh_any(bvh: TriangleBvhData, base: wp.vec2i, o: wp.vec3, d: wp.vec3, t_max: float) -> bool:
    """Whether any triangle is hit with 0 <= t < t_max (``wp.mesh_query_ray_anyhit``'s contract), ``base`` as in
    ``bvh_closest``."""
    return bvh_query_native(bvh.box, bvh.child, bvh.tri, base, o, d, t_max, True)[3] >= 0.0


# ------------------------------------------------------------------------------------------------- build


@wp.struct
class BuildScratch:
    """Work arrays of the serial build: SAH bins (3 axes x BINS), the pending-node stack, counters."""

    bin_lo: wp.array(dtype=wp.vec3)
    bin_hi: wp.array(dtype=wp.vec3)
    bin_n: wp.array(dtype=wp.int32)
    right_cost: wp.array(dtype=wp.float32)
    stack: wp.array(dtype=wp.int32)
    stack_box: wp.array(dtype=wp.vec3)  # per pending node: its box (lower, upper) and its centroids' box
    counters: wp.array(dtype=wp.int32)  # [nodes used, stack overflowed]


@wp.struct
class Bounds:
    """A range's box (lo, hi) and its centroids' box (c_lo, c_hi)."""

    lo: wp.vec3
    hi: wp.vec3
    c_lo: wp.vec3
    c_hi: wp.vec3


@wp.struct
class Split:
    """A range split at ``mid`` with the bounds of both parts."""

    mid: int
    a: Bounds
    b: Bounds


# 4 rows of vec3: one per child of the node being built
mat43 = wp.types.matrix(shape=(4, 3), dtype=wp.float32)


@wp.func
def half_area(lo: wp.vec3, hi: wp.vec3) -> float:
    e = wp.max(hi - lo, wp.vec3(0.0))
    return e[0] * e[1] + e[1] * e[2] + e[2] * e[0]


@wp.func
def empty_bounds() -> Bounds:
    r = Bounds()
    r.lo = wp.vec3(BIG)
    r.hi = wp.vec3(-BIG)
    r.c_lo = wp.vec3(BIG)
    r.c_hi = wp.vec3(-BIG)
    return r


@wp.func
def grow(r: Bounds, lo: wp.vec3, hi: wp.vec3) -> Bounds:
    c = (lo + hi) * 0.5
    r.lo = wp.min(r.lo, lo)
    r.hi = wp.max(r.hi, hi)
    r.c_lo = wp.min(r.c_lo, c)
    r.c_hi = wp.max(r.c_hi, c)
    return r


@wp.func
def range_bounds(lo: wp.array(dtype=wp.vec3), hi: wp.array(dtype=wp.vec3), s: int, e: int) -> Bounds:
    r = empty_bounds()
    for i in range(s, e):
        r = grow(r, lo[i], hi[i])
    return r


@wp.func
def bin_of(c: float, c_lo: float, scale: float) -> int:
    return wp.clamp(int((c - c_lo) * scale), 0, BINS - 1)


@wp.func
def swap_prims(
    lo: wp.array(dtype=wp.vec3), hi: wp.array(dtype=wp.vec3), order: wp.array(dtype=wp.int32), i: int, j: int
):
    tl = lo[i]
    lo[i] = lo[j]
    lo[j] = tl
    th = hi[i]
    hi[i] = hi[j]
    hi[j] = th
    to = order[i]
    order[i] = order[j]
    order[j] = to


@wp.func
def median_split(
    lo: wp.array(dtype=wp.vec3), hi: wp.array(dtype=wp.vec3), order: wp.array(dtype=wp.int32), s: int, e: int, axis: int
) -> int:
    """Reorder s..e-1 so that the first half's centroids are <= the second half's along ``axis`` (quickselect)."""
    mid = (s + e) // 2
    a = s
    b = e - 1
    while a < b:
        pivot = lo[(a + b) // 2][axis] + hi[(a + b) // 2][axis]
        i = a
        j = b
        while i <= j:
            while lo[i][axis] + hi[i][axis] < pivot:
                i += 1
            while lo[j][axis] + hi[j][axis] > pivot:
                j -= 1
            if i <= j:
                swap_prims(lo, hi, order, i, j)
                i += 1
                j -= 1
        if mid <= j:
            b = j
        elif mid >= i:
            a = i
        else:
            break
    return mid


_BIN = """
    // the binning pass of sah_split in plain C++ (Warp's indexing through strided arrays costs 3x here)
    const float* l = (const float*)lo.data;
    const float* h = (const float*)hi.data;
    float* bl = (float*)bin_lo.data;
    float* bh = (float*)bin_hi.data;
    int* bn = (int*)bin_n.data;
    for (int k = 0; k < 3 * BINS; ++k) {
        bn[k] = 0;
        for (int a = 0; a < 3; ++a) {
            bl[3 * k + a] = BIG;
            bh[3 * k + a] = -BIG;
        }
    }
    const float c0[3] = {c_lo[0], c_lo[1], c_lo[2]};
    const float sc[3] = {scale[0], scale[1], scale[2]};
    for (int i = s; i < e; ++i) {
        const float* pl = l + 3 * i;
        const float* ph = h + 3 * i;
        for (int a = 0; a < 3; ++a) {
            // as bin_of(): int((c - c_lo) * scale) clamped, c = (lo + hi) * 0.5
            int b = (int)(((pl[a] + ph[a]) * 0.5f - c0[a]) * sc[a]);
            b = b < 0 ? 0 : (b > BINS - 1 ? BINS - 1 : b);
            const int k = a * BINS + b;
            for (int q = 0; q < 3; ++q) {
                bl[3 * k + q] = pl[q] < bl[3 * k + q] ? pl[q] : bl[3 * k + q];
                bh[3 * k + q] = ph[q] > bh[3 * k + q] ? ph[q] : bh[3 * k + q];
            }
            bn[k] += 1;
        }
    }
"""


@wp.func_native(_native(_BIN))
def bin_prims(
    lo: wp.array(dtype=wp.vec3),
    hi: wp.array(dtype=wp.vec3),
    s: int,
    e: int,
    c_lo: wp.vec3,
    scale: wp.vec3,
    bin_lo: wp.array(dtype=wp.vec3),
    bin_hi: wp.array(dtype=wp.vec3),
    bin_n: wp.array(dtype=wp.int32),
):
    """Per axis and bin of primitives s..e-1's centroids: the bin's box and count (``BINS`` bins per axis)."""
    ...


@wp.func
def sah_split(
    lo: wp.array(dtype=wp.vec3),
    hi: wp.array(dtype=wp.vec3),
    order: wp.array(dtype=wp.int32),
    sc: BuildScratch,
    s: int,
    e: int,
    sah: bool,
    c_lo: wp.vec3,
    c_hi: wp.vec3,
) -> Split:
    """Split primitives s..e-1 (centroids in c_lo..c_hi; reordered in place) at the binned SAH's best plane; in
    the middle when the centroids cannot be separated or without ``sah`` (then along the centroids' widest axis).
    Two passes over the range: binning, and the partition, which also bounds both parts."""
    ext = c_hi - c_lo
    scale = wp.vec3(0.0)
    for ax in range(3):
        if ext[ax] > 0.0:
            scale[ax] = float(BINS) * (1.0 - 1.0e-6) / ext[ax]
    bin_prims(lo, hi, s, e, c_lo, scale, sc.bin_lo, sc.bin_hi, sc.bin_n)
    best_cost = float(BIG)
    best_axis = int(-1)
    best_bin = int(0)
    for ax in range(3):
        if ext[ax] > 0.0 and sah:
            b_lo = wp.vec3(BIG)
            b_hi = wp.vec3(-BIG)
            n = int(0)
            for j in range(BINS - 1, 0, -1):
                k = ax * BINS + j
                b_lo = wp.min(b_lo, sc.bin_lo[k])
                b_hi = wp.max(b_hi, sc.bin_hi[k])
                n += sc.bin_n[k]
                sc.right_cost[k] = half_area(b_lo, b_hi) * float(n)
            b_lo = wp.vec3(BIG)
            b_hi = wp.vec3(-BIG)
            n = int(0)
            for j in range(BINS - 1):
                k = ax * BINS + j
                b_lo = wp.min(b_lo, sc.bin_lo[k])
                b_hi = wp.max(b_hi, sc.bin_hi[k])
                n += sc.bin_n[k]
                if n > 0 and n < e - s:
                    cost = half_area(b_lo, b_hi) * float(n) + sc.right_cost[k + 1]
                    if cost < best_cost:
                        best_cost = cost
                        best_axis = ax
                        best_bin = j
    sp = Split()
    mid = (s + e) // 2
    if best_axis >= 0:
        left = empty_bounds()
        right = empty_bounds()
        i = s
        j = e - 1
        while i <= j:
            if bin_of((lo[i][best_axis] + hi[i][best_axis]) * 0.5, c_lo[best_axis], scale[best_axis]) <= best_bin:
                left = grow(left, lo[i], hi[i])
                i += 1
            else:
                right = grow(right, lo[i], hi[i])
                swap_prims(lo, hi, order, i, j)
                j -= 1
        sp.mid = i
        sp.a = left
        sp.b = right
        return sp
    if not sah:
        mid = median_split(lo, hi, order, s, e, int(wp.argmax(ext)))
    sp.mid = mid
    sp.a = range_bounds(lo, hi, s, mid)
    sp.b = range_bounds(lo, hi, mid, e)
    return sp


@wp.func
def leaf_code(first: int, count: int) -> int:
    return -1 - ((first << LEAF_BITS) | count)


@wp.func
def set_slot(box: wp.array(dtype=wp.vec4), node: int, k: int, lo: wp.vec3, hi: wp.vec3):
    for a in range(3):
        row = box[6 * node + a]
        row[k] = lo[a]
        box[6 * node + a] = row
        row = box[6 * node + 3 + a]
        row[k] = hi[a]
        box[6 * node + 3 + a] = row


@wp.kernel(enable_backward=False)
def build_kernel(
    lo: wp.array(dtype=wp.vec3),
    hi: wp.array(dtype=wp.vec3),
    order: wp.array(dtype=wp.int32),
    box: wp.array(dtype=wp.vec4),
    child: wp.array(dtype=wp.vec4i),
    sc: BuildScratch,
):
    """The whole build on one thread: pending nodes (index, first, end, depth; their bounds in ``sc.stack_box``)
    on ``sc.stack``, depth first."""
    n = lo.shape[0]
    sc.stack[0] = 0
    sc.stack[1] = 0
    sc.stack[2] = n
    sc.stack[3] = 0
    root = range_bounds(lo, hi, 0, n)
    sc.stack_box[0] = root.lo
    sc.stack_box[1] = root.hi
    sc.stack_box[2] = root.c_lo
    sc.stack_box[3] = root.c_hi
    top = int(1)
    used = int(1)
    while top > 0:
        top -= 1
        node = sc.stack[4 * top]
        s = sc.stack[4 * top + 1]
        e = sc.stack[4 * top + 2]
        depth = sc.stack[4 * top + 3]
        cs = wp.vec4i(s, 0, 0, 0)
        ce = wp.vec4i(e, 0, 0, 0)
        # the children's boxes and centroid boxes, one row each
        b_lo = mat43(0.0)
        b_hi = mat43(0.0)
        c_lo = mat43(0.0)
        c_hi = mat43(0.0)
        b_lo[0] = sc.stack_box[4 * top]
        b_hi[0] = sc.stack_box[4 * top + 1]
        c_lo[0] = sc.stack_box[4 * top + 2]
        c_hi[0] = sc.stack_box[4 * top + 3]
        count = int(1)
        while count < 4:
            # split the child of largest area that is too big for a leaf
            pick = int(-1)
            pick_area = float(-1.0)
            for k in range(4):
                if k < count and ce[k] - cs[k] > LEAF_MAX:
                    area = half_area(b_lo[k], b_hi[k])
                    if area > pick_area:
                        pick_area = area
                        pick = k
            if pick < 0:
                break
            sp = sah_split(lo, hi, order, sc, cs[pick], ce[pick], depth < SAH_DEPTH, c_lo[pick], c_hi[pick])
            cs[count] = sp.mid
            ce[count] = ce[pick]
            ce[pick] = sp.mid
            b_lo[pick] = sp.a.lo
            b_hi[pick] = sp.a.hi
            c_lo[pick] = sp.a.c_lo
            c_hi[pick] = sp.a.c_hi
            b_lo[count] = sp.b.lo
            b_hi[count] = sp.b.hi
            c_lo[count] = sp.b.c_lo
            c_hi[count] = sp.b.c_hi
            count += 1
        c4 = wp.vec4i(-1)
        for k in range(4):
            slot_lo = wp.vec3(FAR_BOX)
            slot_hi = wp.vec3(FAR_BOX)
            if k < count and ce[k] > cs[k]:
                slot_lo = b_lo[k]
                slot_hi = b_hi[k]
                m = ce[k] - cs[k]
                if m <= LEAF_MAX:
                    c4[k] = leaf_code(cs[k], m)
                elif top < BUILD_STACK:
                    c4[k] = used
                    sc.stack[4 * top] = used
                    sc.stack[4 * top + 1] = cs[k]
                    sc.stack[4 * top + 2] = ce[k]
                    sc.stack[4 * top + 3] = depth + 1
                    sc.stack_box[4 * top] = b_lo[k]
                    sc.stack_box[4 * top + 1] = b_hi[k]
                    sc.stack_box[4 * top + 2] = c_lo[k]
                    sc.stack_box[4 * top + 3] = c_hi[k]
                    top += 1
                    used += 1
                else:
                    sc.counters[1] = 1
            set_slot(box, node, k, slot_lo, slot_hi)
        child[node] = c4
    sc.counters[0] = used


@wp.kernel(enable_backward=False)
def refit_kernel(
    box: wp.array(dtype=wp.vec4),
    child: wp.array(dtype=wp.vec4i),
    tri: wp.array(dtype=wp.vec4),
    face: wp.array(dtype=wp.vec4i),
):
    """New boxes for moved corners, children before parents (a child's index is always above its parent's)."""
    for r in range(child.shape[0]):
        node = child.shape[0] - 1 - r
        c4 = child[node]
        for k in range(4):
            c = c4[k]
            b_lo = wp.vec3(BIG)
            b_hi = wp.vec3(-BIG)
            if c >= 0:
                for j in range(4):
                    b_lo = wp.min(b_lo, wp.vec3(box[6 * c][j], box[6 * c + 1][j], box[6 * c + 2][j]))
                    b_hi = wp.max(b_hi, wp.vec3(box[6 * c + 3][j], box[6 * c + 4][j], box[6 * c + 5][j]))
            else:
                leaf = -1 - c
                for j in range(4):
                    if face[leaf][j] >= 0:
                        for q in range(3):
                            p = wp.vec3(
                                tri[9 * leaf + 3 * q][j], tri[9 * leaf + 3 * q + 1][j], tri[9 * leaf + 3 * q + 2][j]
                            )
                            b_lo = wp.min(b_lo, p)
                            b_hi = wp.max(b_hi, p)
            if b_lo[0] > b_hi[0]:  # an empty slot
                b_lo = wp.vec3(FAR_BOX)
                b_hi = wp.vec3(FAR_BOX)
            set_slot(box, node, k, b_lo, b_hi)


@wp.kernel(enable_backward=False)
def leaf_corners_kernel(
    points: wp.array(dtype=wp.vec3),
    tris: wp.array(dtype=wp.int32),
    leaf_tri: wp.array(dtype=wp.vec4i),
    out: wp.array(dtype=wp.vec4),
):
    """Leaf i's 9 corner rows from the triangles in its lanes (-1: an unused lane, all 0)."""
    leaf = wp.tid()
    lanes = leaf_tri[leaf]
    for q in range(3):
        for a in range(3):
            row = wp.vec4(0.0)
            for k in range(4):
                t = lanes[k]
                if t >= 0:
                    row[k] = points[tris[3 * t + q]][a]
            out[9 * leaf + 3 * q + a] = row


class TriangleBvh:
    """One triangle mesh's 4-wide BVH on the CPU; ``data`` is what the queries read (``combine`` may point it into
    arrays shared with other BVHs). ``points`` (V, 3) and ``triangles`` (T, 3) are traced as float32 / int32 in
    Warp's corner order; hits report triangle indices."""

    def __init__(self, points: np.ndarray, triangles: np.ndarray):
        points = np.ascontiguousarray(points, dtype=np.float32).reshape(-1, 3)
        tri = np.ascontiguousarray(triangles, dtype=np.int32).reshape(-1, 3)
        n = len(tri)
        if n >= 1 << (31 - LEAF_BITS):
            raise ValueError(f"{n} triangles: more than a 4-wide BVH's leaf codes address")
        self.num_triangles = n
        c0, c1, c2 = points[tri[:, 0]], points[tri[:, 1]], points[tri[:, 2]]
        lo = wp.array(np.minimum(np.minimum(c0, c1), c2), dtype=wp.vec3, device="cpu", copy=False)
        hi = wp.array(np.maximum(np.maximum(c0, c1), c2), dtype=wp.vec3, device="cpu", copy=False)
        del c0, c1, c2
        order = wp.array(np.arange(n, dtype=np.int32), dtype=wp.int32, device="cpu", copy=False)
        cap = max(1, n)
        box = wp.empty(6 * cap, dtype=wp.vec4, device="cpu")
        child = wp.empty(cap, dtype=wp.vec4i, device="cpu")
        sc = BuildScratch()
        sc.bin_lo = wp.empty(3 * BINS, dtype=wp.vec3, device="cpu")
        sc.bin_hi = wp.empty(3 * BINS, dtype=wp.vec3, device="cpu")
        sc.bin_n = wp.empty(3 * BINS, dtype=wp.int32, device="cpu")
        sc.right_cost = wp.empty(3 * BINS, dtype=wp.float32, device="cpu")
        sc.stack = wp.empty(4 * BUILD_STACK, dtype=wp.int32, device="cpu")
        sc.stack_box = wp.empty(4 * BUILD_STACK, dtype=wp.vec3, device="cpu")
        sc.counters = wp.zeros(2, dtype=wp.int32, device="cpu")
        wp.launch(build_kernel, 1, [lo, hi, order, box, child, sc], device="cpu")
        used, overflow = sc.counters.numpy()
        if overflow:
            raise RuntimeError("4-wide BVH build: pending-node stack overflow")
        del lo, hi, sc
        order = order.numpy()
        child = child.numpy()[:used]
        # leaves: ranges of ``order`` (codes -1 - (first << LEAF_BITS | count)) -> blocks of 4 lanes
        is_leaf = (child < 0) & (child != -1)
        code = -1 - child[is_leaf]
        first, count = code >> LEAF_BITS, code & ((1 << LEAF_BITS) - 1)
        n_leaves = len(code)
        lane = np.arange(4, dtype=np.int32)
        used_lane = lane[None] < count[:, None]
        slot = np.where(used_lane, first[:, None] + lane[None], 0)
        tri_of_lane = np.where(used_lane, order[slot] if n else 0, -1)  # (L, 4), -1 unused
        # the empty leaf (index n_leaves, all lanes unused) takes the empty slots
        leaf_tri = np.concatenate([tri_of_lane, np.full((1, 4), -1)]).astype(np.int32)
        child = np.where(child == -1, -1 - n_leaves, child)
        child[is_leaf] = -1 - np.arange(n_leaves)
        self.depth = _depth(child)
        if 4 * self.depth > STACK:
            raise RuntimeError(f"4-wide BVH of depth {self.depth}: deeper than its traversal stack allows")
        self.leaf_tri = wp.array(leaf_tri, dtype=wp.vec4i, device="cpu", copy=False)
        # (host arrays are shared, not copied: the CPU is the device)
        self.triangles = wp.array(
            tri.reshape(-1) if n else np.zeros(3, np.int32), dtype=wp.int32, device="cpu", copy=False
        )
        d = TriangleBvhData()
        d.box = wp.clone(box[: 6 * used])
        del box
        d.child = wp.array(child.astype(np.int32), dtype=wp.vec4i, device="cpu", copy=False)
        d.tri = wp.empty(9 * len(leaf_tri), dtype=wp.vec4, device="cpu")
        d.face = self.leaf_tri
        self.data = d
        self._set_corners(points)

    @property
    def num_nodes(self) -> int:
        return self.data.child.shape[0]

    @property
    def num_leaves(self) -> int:
        return self.data.face.shape[0]

    def _set_corners(self, points: np.ndarray) -> None:
        pts = points if len(points) else np.zeros((1, 3), np.float32)
        args = [wp.array(pts, dtype=wp.vec3, device="cpu", copy=False), self.triangles, self.leaf_tri, self.data.tri]
        wp.launch(leaf_corners_kernel, self.num_leaves, args, device="cpu")

    def refit(self, points: np.ndarray) -> None:
        """Same triangles, moved points: new corners and boxes, same tree."""
        self._set_corners(np.ascontiguousarray(points, dtype=np.float32).reshape(-1, 3))
        d = self.data
        wp.launch(refit_kernel, 1, [d.box, d.child, d.tri, d.face], device="cpu")


def _depth(child: np.ndarray) -> int:
    """Levels of nodes below (and including) the root, from the (N, 4) child codes."""
    depth, level = 0, np.zeros(1, dtype=np.int64)
    while len(level):
        depth += 1
        c = child[level].reshape(-1)
        level = c[c >= 0]
    return depth


def combine(bvhs: list[TriangleBvh], device="cpu") -> tuple[TriangleBvhData, np.ndarray]:
    """One ``TriangleBvhData`` holding all of ``bvhs`` and their (node, leaf) bases (N, 2) in it; each BVH's
    ``data`` then points into the shared arrays (so its refits write there). One BVH is its own data; none gives
    placeholder arrays on ``device`` (the BVHs themselves are on the CPU)."""
    bases = np.zeros((len(bvhs), 2), dtype=np.int32)
    if len(bvhs) == 1:
        return bvhs[0].data, bases
    if bvhs:
        device = "cpu"
    out = TriangleBvhData()
    for i, b in enumerate(bvhs[:-1]):
        bases[i + 1] = bases[i] + (b.num_nodes, b.num_leaves)
    n_nodes = sum(b.num_nodes for b in bvhs)
    n_leaves = sum(b.num_leaves for b in bvhs)
    out.box = wp.zeros(max(6, 6 * n_nodes), dtype=wp.vec4, device=device)
    out.child = wp.zeros(max(1, n_nodes), dtype=wp.vec4i, device=device)
    out.tri = wp.zeros(max(9, 9 * n_leaves), dtype=wp.vec4, device=device)
    out.face = wp.full(max(1, n_leaves), wp.vec4i(-1), dtype=wp.vec4i, device=device)
    for b, (node, leaf) in zip(bvhs, bases.tolist(), strict=True):
        d = b.data
        views = []
        for name, rows, start in (("box", 6, node), ("child", 1, node), ("tri", 9, leaf), ("face", 1, leaf)):
            src = getattr(d, name)
            dst = getattr(out, name)[rows * start : rows * start + src.shape[0]]
            wp.copy(dst, src)
            views.append(dst)
        d.box, d.child, d.tri, d.face = views
        b.leaf_tri = d.face
    return out, bases
