"""A binary BVH over the SDF geometry's items (solids, span groups, union operands), walked nearest-first.

``wp.Bvh``'s ray query hands items back in no particular order, from a generic iterator (a query record with
its own stack, a copy of the tree's descriptor, one box test per node visit): on the CPU that was 15-30% of an
SDF scene's render (``scripts/profile_kernel.py``), and a ray marched items behind its first hit before it met
that hit. Here a node holds the boxes of both children, so one visit tests two boxes; the nearer child is
taken first and each pending child keeps its entry distance, so a closest-hit walk drops whatever lies behind
its best hit so far, and a ray meets its nearest items first.

Layout (``build``): node ``i`` has its children's boxes at ``boxes[4 i : 4 i + 4]`` (lo 0, hi 0, lo 1, hi 1)
and their references at ``children[i]``: ``r >= 0`` is a node, ``r < 0`` the item (a block of
``SdfData.params``) ``-1 - r``. Splits are by the surface area heuristic (an exact sweep over the sorted
centroids on each axis) down to ``SAH_DEPTH`` and for ranges over ``SAH_MIN`` items, at the median below, so
the depth stays under ``STACK``: a walk never overflows its stack (each visit pushes at most 2 and pops 1).
"""

from __future__ import annotations

import numpy as np
import warp as wp

#: Entries of a walk's stack (a local vector, zeroed once per walk: 384 bytes).
STACK = 48
#: Deepest level split by the surface area heuristic; below, median splits halve the count each level.
SAH_DEPTH = 16
#: Ranges of this many items or fewer split at the median (the sweep's cost is not worth it there).
SAH_MIN = 8
#: An entry distance meaning "not hit" (beyond any t_max).
T_MISS = wp.constant(3.0e38)
#: The box of a one-item tree's second child: a point this far out, which no ray reaches before t_max (an
#: inverted box would not do: the slab test takes min and max of its planes, so it would hold everything).
FAR_POINT = 3.0e38

Stack = wp.types.vector(length=STACK, dtype=int)
Dists = wp.types.vector(length=STACK, dtype=float)


def _half_area(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    e = np.maximum(hi - lo, 0.0)
    return e[..., 0] * e[..., 1] + e[..., 1] * e[..., 2] + e[..., 2] * e[..., 0]


def _sah_split(idx: np.ndarray, lo: np.ndarray, hi: np.ndarray, cen: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The two halves of ``idx`` with the lowest surface-area cost over all sorted-centroid splits on 3 axes."""
    n = len(idx)
    left_n = np.arange(1, n)
    best = (np.inf, None, 0)
    for axis in range(3):
        order = idx[np.argsort(cen[idx, axis], kind="stable")]
        lo_s, hi_s = lo[order], hi[order]
        pre = _half_area(np.minimum.accumulate(lo_s)[:-1], np.maximum.accumulate(hi_s)[:-1])
        suf = _half_area(np.minimum.accumulate(lo_s[::-1])[::-1][1:], np.maximum.accumulate(hi_s[::-1])[::-1][1:])
        cost = pre * left_n + suf * (n - left_n)
        k = int(np.argmin(cost))
        if cost[k] < best[0]:
            best = (cost[k], order, k + 1)
    _, order, k = best
    if order is None:  # every cost NaN (degenerate boxes): halve in index order
        order, k = idx, n // 2
    return order[:k], order[k:]


def _median_split(idx: np.ndarray, cen: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    c = cen[idx]
    axis = int(np.argmax(c.max(axis=0) - c.min(axis=0)))
    order = idx[np.argsort(c[:, axis], kind="stable")]
    return order[: len(idx) // 2], order[len(idx) // 2 :]


def build(lo: np.ndarray, hi: np.ndarray, blocks: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """(boxes (4 N, 3) float32, children (N, 2) int32, depth) of the tree over items with boxes ``lo``, ``hi``
    (M, 3) whose blocks are ``blocks`` (M,). One item gives one node whose second child is at ``FAR_POINT``."""
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    cen = 0.5 * (np.clip(lo, -1e6, 1e6) + np.clip(hi, -1e6, 1e6))
    boxes: list[list] = []
    children: list[list[int]] = []
    depth = 1
    # pending nodes: (node index, its items, its depth); children are placed when their parent is split
    todo = [(0, np.arange(len(lo)), 1)]
    boxes.append([None] * 4)
    children.append([0, 0])
    while todo:
        node, idx, level = todo.pop()
        depth = max(depth, level)
        if len(idx) == 1:
            halves = [idx, idx[:0]]
        elif level <= SAH_DEPTH and len(idx) > SAH_MIN:
            halves = list(_sah_split(idx, lo, hi, cen))
        else:
            halves = list(_median_split(idx, cen))
        for side, part in enumerate(halves):
            if len(part) == 0:
                box, ref = (np.full(3, FAR_POINT), np.full(3, FAR_POINT)), -1 - int(blocks[idx[0]])
            else:
                box = (lo[part].min(axis=0), hi[part].max(axis=0))
                if len(part) == 1:
                    ref = -1 - int(blocks[part[0]])
                else:
                    ref = len(children)
                    boxes.append([None] * 4)
                    children.append([0, 0])
                    todo.append((ref, part, level + 1))
            boxes[node][2 * side], boxes[node][2 * side + 1] = box
            children[node][side] = ref
    if depth + 2 > STACK:
        raise ValueError(f"SDF item BVH: depth {depth} over the walk's stack of {STACK}")
    flat = np.array([b for quad in boxes for b in quad], dtype=np.float64).reshape(-1, 3)
    return flat.astype(np.float32), np.array(children, dtype=np.int32).reshape(-1, 2), depth


@wp.func
def safe_inverse(d: wp.vec3) -> wp.vec3:
    """1 / d per component, a zero component as +-1e20 (finite: 0 * 1e20 stays 0 in the slab test)."""
    out = wp.vec3(0.0)
    for i in range(3):
        x = d[i]
        if wp.abs(x) >= 1.0e-20:
            out[i] = 1.0 / x
        elif x < 0.0:
            out[i] = -1.0e20
        else:
            out[i] = 1.0e20
    return out


@wp.func
def box_entry(ro: wp.vec3, inv: wp.vec3, lo: wp.vec3, hi: wp.vec3, t_max: float) -> float:
    """Where the ray enters the box (0 when it starts inside), or ``T_MISS`` when it misses it before t_max."""
    a = wp.cw_mul(lo - ro, inv)
    b = wp.cw_mul(hi - ro, inv)
    t0 = wp.max(wp.max(wp.min(a[0], b[0]), wp.min(a[1], b[1])), wp.max(wp.min(a[2], b[2]), 0.0))
    t1 = wp.min(wp.min(wp.max(a[0], b[0]), wp.max(a[1], b[1])), wp.max(a[2], b[2]))
    if t0 <= t1 and t0 < t_max:
        return t0
    return T_MISS


@wp.func
def holds(p: wp.vec3, lo: wp.vec3, hi: wp.vec3) -> bool:
    return p[0] >= lo[0] and p[1] >= lo[1] and p[2] >= lo[2] and p[0] <= hi[0] and p[1] <= hi[1] and p[2] <= hi[2]
