"""CSG trees -> generated Warp code: one nested ``@wp.func`` per node, numbers in a params array.

``plan_solid`` flattens an ``SdfSolid`` into a *structure* (nested tuples: kind, transform kind,
children) plus the float parameters and curve records it reads. ``field_dispatch(classes)`` generates
the distance functions from the distinct structures alone, reading numbers at offsets from a base index
into ``SdfData.params`` passed at run time: editing a radius, a transform, a smoothness or a curve's
points changes only the arrays, while a new topology (or a node gaining/losing its transform) generates
new code. Solids and subtrees of equal structure share one function, and scenes with the same set of
structures share one compiled module (a grid of 1000 equal CSG pieces compiles one piece).

Transforms: each non-root node with a non-identity ``parent_from_local`` (times the rotation that takes
a primitive's ``axis`` to +Y) stores ``local_from_parent`` (3x4) and ``sigma``, the matrix's smallest
singular value. The node's distance is ``sigma * d_local(local_from_parent p)``: exact for rigid
motions and uniform scale, and for a non-uniform scale still 1-Lipschitz and never above the true
distance (a point at distance D in the parent is at most D / sigma away in the local frame). A pure
translation, alone or with an axial primitive's X or Z axis, is its own transform kind (``xf_kind``): 3
offsets, the local point ``p - t`` (coordinates permuted for the axis), no sigma: 3 subtractions instead of
a 3x4 product per evaluation. The kind is part of the structure (a translated node gaining a rotation
generates new code, as a node gaining a transform did).
The root's transform is applied to rays instead (the tracer marches in object space).
"""

from __future__ import annotations

import functools
import hashlib
import math

import numpy as np
import warp as wp

from ...scene.description import SdfNode, SdfSolid
from ...scene.errors import SceneError
from .curves import curve_spans, span_bend, span_bounds, sphere_chain
from .operations import op_intersection, op_subtraction, op_union
from .params import (
    NODE_SIGMA,
    NODE_XFORM,
    SOLID_BLOCK,
    TRANSLATE_SIZE,
    TRANSLATIONS,
    XF_AFFINE,
    XF_AXIS_X,
    XF_AXIS_Z,
    XF_NONE,
    XF_TRANSLATE,
    XFORM_SIZE,
    affine_point,
    pack_affine,
    xf_size,
)
from .primitives import (
    dist2_segment,
    dist_bezier2,
    sd_box,
    sd_capped_cone,
    sd_capsule,
    sd_cylinder,
    sd_plane,
    sd_sphere,
    sd_torus,
)

#: Half-width of the box used for unbounded solids (planes): far beyond any scene, still exact in float32.
BIG = 1.0e6
OPERATIONS = ("union", "subtraction", "intersection")
#: Most spheres a sphere chain may have. The chain is a smooth union folded in order, which no bound can
#: skip a sphere of exactly (a far sphere still shifts the fold), so every field evaluation visits all of them:
#: 1e3 spheres trace ~100x slower than the exact tube of the same curve (32x32 pixels, 2 spp: 1 s against
#: 0.01 s), 1e4 take 10 s, and 1e6 would take hours per frame in launches that cannot be interrupted. The
#: limit is ~7x the bundled seed_curve.usda's 600; longer chains are refused (SceneError) for the tube.
MAX_CHAIN_SPHERES = 4096

# Per primitive kind, the params that are sizes (finite and >= 0) and those that only need to be finite.
SIZE_PARAMS = {
    "sphere": ("radius",),
    "box": ("size", "rounding"),
    "torus": ("major_radius", "minor_radius"),
    "cone": ("height", "bottom_radius", "top_radius"),
    "capsule": ("height", "radius"),
    "cylinder": ("height", "radius"),
    "plane": (),
    "curve": ("radii",),
}
FINITE_PARAMS = {"plane": ("normal", "offset"), "curve": ("points", "smoothness")}


@wp.struct
class SdfData:
    """All numbers of all SDF solids of a scene (topology lives in the generated code)."""

    params: wp.array(dtype=float)
    # Curve records, 4 vec4 per tube span: (A, radius), (B, bend), (C, 0), (bounding centre, bounding radius);
    # 1 vec4 per chain sphere: (centre, radius).
    curves: wp.array(dtype=wp.vec4)
    count: int  # number of solids
    # The BVH over the items (solids, span groups of split curves, operands of split unions: item_bvh.py):
    # 4 boxes per node (its children's lo, hi), and per node its children (>= 0: a node, < 0: block -1 - r).
    boxes: wp.array(dtype=wp.vec3)
    children: wp.array(dtype=wp.vec2i)


# ------------------------------------------------------------------------------------------ planning

_AXIS_FROM_CANON = {
    0: np.array([[0, 1, 0], [0, 0, 1], [1, 0, 0]], dtype=np.float64),  # canonical +Y -> local +X (cyclic)
    1: np.eye(3),
    2: np.array([[0, 0, 1], [1, 0, 0], [0, 1, 0]], dtype=np.float64),  # canonical +Y -> local +Z (cyclic)
}


def _node_matrix(node: SdfNode) -> np.ndarray:
    """parent_from_canonical: the node's transform times the axis rotation of axial primitives."""
    m = np.asarray(node.parent_from_local, dtype=np.float64).reshape(4, 4).copy()
    axis = node.params.get("axis", 1) if node.kind in ("torus", "cone", "capsule", "cylinder") else 1
    r = np.eye(4)
    r[:3, :3] = _AXIS_FROM_CANON[int(axis)]
    return m @ r


def min_scale(m: np.ndarray) -> float:
    """Smallest singular value of the linear part: the distance scale that keeps a field a bound."""
    return float(np.linalg.svd(np.asarray(m, dtype=np.float64)[:3, :3], compute_uv=False).min())


def _is_identity(m: np.ndarray) -> bool:
    return bool(np.allclose(m, np.eye(4), rtol=0.0, atol=1e-12))


def xf_kind(m: np.ndarray | None) -> int:
    """The transform kind (``params.XF_*``) of a node whose parent_from_canonical is ``m`` (None: the root)."""
    if m is None or _is_identity(m):
        return XF_NONE
    lin = np.asarray(m, dtype=np.float64)[:3, :3]
    for code, rot in ((XF_TRANSLATE, np.eye(3)), (XF_AXIS_X, _AXIS_FROM_CANON[0]), (XF_AXIS_Z, _AXIS_FROM_CANON[2])):
        if np.allclose(lin, rot, rtol=0.0, atol=1e-12):
            return code
    return XF_AFFINE


class _Plan:
    """Accumulates params and curve records while walking a tree in the generator's order."""

    def __init__(self, curves: list):
        self.params: list[float] = []
        self.curves = curves  # (n, 4) record arrays, shared by all solids of a geometry
        self.n_curves = sum(len(c) for c in curves)

    def add_curves(self, records: np.ndarray) -> int:
        """Append (n, 4) curve records; returns the index of the first."""
        start = self.n_curves
        self.curves.append(np.asarray(records, dtype=np.float64).reshape(-1, 4))
        self.n_curves += len(self.curves[-1])
        return start

    def node(self, node: SdfNode, m: np.ndarray | None) -> tuple:
        """Structure of ``node``; ``m`` is parent_from_canonical, or None for the root (its matrix goes to the ray)."""
        has_xf = xf_kind(m)
        if has_xf == XF_AFFINE:
            sigma = min_scale(m)
            if not sigma > 1e-12:
                raise ValueError(f"SDF node {node.name or node.kind}: singular transform")
            self.params.extend(pack_affine(np.linalg.inv(m)))  # at NODE_XFORM
            self.params.append(sigma)  # at NODE_SIGMA
        elif has_xf != XF_NONE:  # a rigid translation (and axis permutation): distances are unchanged
            self.params.extend(np.asarray(m, dtype=np.float64)[:3, 3].tolist())
        kind, p = node.kind, node.params
        if kind == "sphere":
            self.params.append(p["radius"])
        elif kind == "box":
            size = np.asarray(p["size"], dtype=np.float64) * 0.5
            self.params.extend([*size.tolist(), min(float(p.get("rounding", 0.0)), float(size.min()))])
        elif kind == "torus":
            self.params.extend([p["major_radius"], p["minor_radius"]])
        elif kind == "plane":
            n = np.asarray(p["normal"], dtype=np.float64)
            self.params.extend([*(n / max(np.linalg.norm(n), 1e-30)).tolist(), p.get("offset", 0.0)])
        elif kind == "cone":
            self.params.extend([p["height"], p["bottom_radius"], p["top_radius"]])
        elif kind in ("capsule", "cylinder"):
            self.params.extend([p["height"], p["radius"]])
        elif kind == "curve":
            if p.get("mode", "tube") == "spheres":
                centres, radius, k = sphere_chain(p)
                start = self.add_curves(np.hstack([centres, np.full((len(centres), 1), radius)]))
                self.params.extend([start, len(centres), k])
                return ("chain", has_xf, ())
            spans, radii, _ = curve_spans(p)
            centres, reach = span_bounds(spans, radii)
            if self.n_curves % 4:  # keep tube records 4-aligned after a sphere chain
                self.add_curves(np.zeros((4 - self.n_curves % 4, 4)))
            records = np.zeros((len(spans), 4, 4))
            records[:, :3, :3] = spans
            records[:, 0, 3] = radii
            records[:, 1, 3] = span_bend(spans)  # the span lies within this of its chord A-C
            records[:, 3, :3] = centres
            records[:, 3, 3] = reach
            start = self.add_curves(records.reshape(-1, 4)) // 4
            self.params.extend([start, len(spans)])
        elif kind in OPERATIONS:
            if not node.children:
                raise ValueError(f"SDF {kind} {node.name!r} has no operands")
            k = max(float(node.smoothness), 0.0)
            self.params.append(k)
            outer, blocks, kids, spheres = self.params, [], [], []
            for c in node.children:
                self.params = []
                kids.append(self.node(c, _node_matrix(c)))
                blocks.append(self.params)
                spheres.append(bound_sphere(c))
            self.params = outer
            kids = tuple(kids)
            if kind == "union" and k == 0.0:  # min is commutative: equal children in space order (tight ranges)
                order = _space_order(kids, spheres)
                blocks, spheres = [blocks[i] for i in order], [spheres[i] for i in order]
            for block in blocks:
                self.params.extend(block)
            if kind in SKIPPING:
                for lo, hi in [(i, i + 1) for i in range(len(kids))] + fold_ranges(kids):
                    self.params.extend(_sphere_record(merge_spheres(spheres[lo:hi])))
            return (kind, has_xf, kids)
        else:
            raise ValueError(f"unknown SDF node kind {kind!r} ({node.name})")
        return (kind, has_xf, ())


def _node_label(node: SdfNode) -> str:
    return node.name or f"<unnamed {node.kind}>"


def check_node(node: SdfNode) -> None:
    """Refuse, with a SceneError naming the node and the parameter, numbers the field cannot use: a size that
    is NaN, infinite or negative, any other non-finite number, a sphere chain longer than MAX_CHAIN_SPHERES."""
    p = node.params
    for names, sized in ((SIZE_PARAMS.get(node.kind, ()), True), (FINITE_PARAMS.get(node.kind, ()), False)):
        for name in names:
            if name not in p:
                continue
            v = np.asarray(p[name], dtype=np.float64)
            if not np.all(np.isfinite(v)) or (sized and np.any(v < 0.0)):
                what = "finite non-negative" if sized else "finite"
                shown = v.tolist() if v.size <= 4 else f"{v.size} values, some not {what}"
                raise SceneError(
                    f"{node.kind} {name} must be {what}, got {shown}", prim=_node_label(node), attribute=name
                )
    if node.kind == "curve" and p.get("mode", "tube") == "spheres":
        count = int(p.get("sphere_count", 1))
        if count > MAX_CHAIN_SPHERES:
            raise SceneError(
                f"a sphere chain of {count} spheres is over the limit of {MAX_CHAIN_SPHERES} (each field "
                'evaluation visits every sphere); mode "tube" traces the exact tube at any length',
                prim=_node_label(node),
                attribute="sphereCount",
            )
    if not math.isfinite(float(node.smoothness)):
        raise SceneError(f"smoothness must be finite, got {node.smoothness}", prim=_node_label(node))
    m = np.asarray(node.parent_from_local, dtype=np.float64)
    if not np.all(np.isfinite(m)):
        raise SceneError("transform is not finite", prim=_node_label(node))
    for child in node.children:
        check_node(child)


# Params that are counts or flags, not lengths.
_NOT_LENGTHS = ("axis", "degree", "sphere_count", "curve_vertex_counts")


def _node_reach(node: SdfNode) -> float:
    """The largest magnitude of a length in the node's frame: its own numbers and its children's reach."""
    reach = 0.0
    for name, value in node.params.items():
        if name in _NOT_LENGTHS:
            continue
        try:
            v = np.abs(np.asarray(value, dtype=np.float64))
        except (TypeError, ValueError):
            continue  # mode, basis, wrap
        reach = max(reach, float(np.nanmax(v, initial=0.0)))
    for child in node.children:
        reach = max(reach, _frame_reach(_node_matrix(child), _node_reach(child)))
    return reach


def _frame_reach(m: np.ndarray, reach: float) -> float:
    """A bound on |x| in the parent frame for |y| <= reach in the local one, x = m y."""
    with np.errstate(over="ignore", invalid="ignore"):
        return float(np.linalg.norm(m[:3, 3]) + np.linalg.norm(m[:3, :3], 2) * reach)


def solid_reach(solid: SdfSolid) -> float:
    """A bound on the world magnitude of the solid's numbers (sizes, points, offsets, after its transforms):
    what float32 has to hold, and square, while tracing it."""
    return _frame_reach(root_matrix(solid), _node_reach(solid.root))


def root_matrix(solid: SdfSolid) -> np.ndarray:
    """world_from_object of the solid's root (the root's own transform and axis rotation included)."""
    return np.asarray(solid.world_from_object, dtype=np.float64).reshape(4, 4) @ _node_matrix(solid.root)


def plan_solid(solid: SdfSolid, curves: list) -> tuple[tuple, list[float]]:
    """(structure, node params) of one solid; its curve records are appended to ``curves`` as (n, 4) arrays."""
    check_node(solid.root)
    plan = _Plan(curves)
    structure = plan.node(solid.root, None)
    return structure, plan.params


def node_size(structure: tuple) -> int:
    """Number of params the node block (with its subtree) occupies; a pure function of the structure."""
    kind, has_xf, kids = structure
    n = xf_size(has_xf)
    n += {"sphere": 1, "box": 4, "torus": 2, "plane": 4, "cone": 3, "capsule": 2, "cylinder": 2}.get(kind, 0)
    n += {"curve": 2, "chain": 3, "span": 2}.get(kind, 0)
    if kind in OPERATIONS:
        n += 1 + sum(node_size(k) for k in kids)
        if kind in SKIPPING:
            n += RECORD * (len(kids) + len(fold_ranges(kids)))
    return n


# ------------------------------------------------------------------------------ bounds per subtree
#
# A fold may skip an operand whose field cannot change the result: for a union, smin(acc, f, k) = acc when
# f >= acc + k (min(acc, f) = acc when k = 0); for a subtraction, max(acc, -f) smoothed is acc when
# f >= k - acc. Each operand (and each range of operands) carries a bounding sphere record (centre, R, lam)
# with f(p) >= lam |p - centre| - R everywhere (exact primitives give lam = 1; see bound_sphere), so the test
# ``lam |p - c| - R >= threshold`` skips exactly the evaluations that would not change the field.

#: Operations whose operands carry bound records (an intersection can only skip with an upper bound).
SKIPPING = ("union", "subtraction")
RECORD = 5  # floats per bound record: centre (3), R, lam
#: Consecutive children of equal structure folded in a loop (not unrolled) from this many on, in chunks.
RUN_LOOP = 4
CHUNK = 8
#: A hard/smooth union's range of at most this many fold steps is inlined into its caller (longer ones: a call).
SMALL_FOLD = 4


def fold_steps(kids: tuple) -> list[tuple[int, int, bool]]:
    """The fold's steps after the first operand: (first, end, is_loop) child ranges. Runs of RUN_LOOP or more
    equal children are loops over chunks of at most CHUNK children; other children are one step each."""
    steps, i, n = [], 1, len(kids)
    while i < n:
        j = i
        while j < n and kids[j] == kids[i]:
            j += 1
        if j - i >= RUN_LOOP:
            steps.extend((a, min(a + CHUNK, j), True) for a in range(i, j, CHUNK))
        else:
            steps.extend((a, a + 1, False) for a in range(i, j))
        i = j
    return steps


def fold_ranges(kids: tuple) -> list[tuple[int, int]]:
    """Child ranges that get a bound record besides the children's own, in the generator's order: the apply
    tree's nodes in pre-order (a loop step is a leaf with a record; a single child uses its own)."""
    steps = fold_steps(kids)
    out: list[tuple[int, int]] = []

    def visit(lo: int, hi: int) -> None:
        if hi - lo == 1:
            if steps[lo][2]:
                out.append(steps[lo][:2])
            return
        out.append((steps[lo][0], steps[hi - 1][1]))
        mid = (lo + hi) // 2
        visit(lo, mid)
        visit(mid, hi)

    if steps:
        visit(0, len(steps))
    return out


def merge_spheres(spheres: list) -> tuple[np.ndarray, float, float]:
    """One (centre, R, lam) whose bound holds wherever each of ``spheres``' does (the min of their bounds)."""
    if len(spheres) == 1:
        return spheres[0]
    cs = np.array([s[0] for s in spheres])
    lam = min(s[2] for s in spheres)
    c = 0.5 * (cs.min(axis=0) + cs.max(axis=0))
    # lam_i |p - c_i| - R_i >= lam |p - c| - lam |c - c_i| - R_i
    r = max(s[1] + lam * float(np.linalg.norm(c - s[0])) for s in spheres)
    return c, r, lam


def bound_sphere(node: SdfNode) -> tuple[np.ndarray, float, float]:
    """(centre, R, lam) in the node's parent frame with field(p) >= lam |p - centre| - R for every p.

    Exact primitives: any sphere holding the solid (lam = 1; inside, the depth is at most R - |p - c|).
    A transform with singular values s_min <= s_max: lam *= s_min / s_max, R *= s_min. Unions: the merged
    sphere, R raised by k/4 per smooth blend; subtraction: its first operand's; intersection: the smallest
    operand's (the max is above each). Planes: R = inf (never skipped)."""
    kind, p = node.kind, node.params
    c, lam = np.zeros(3), 1.0
    if kind == "sphere":
        r = float(p["radius"])
    elif kind == "box":
        r = float(np.linalg.norm(np.asarray(p["size"], dtype=np.float64) * 0.5))
    elif kind == "torus":
        r = float(p["major_radius"] + p["minor_radius"])
    elif kind == "cone":
        r = float(np.hypot(0.5 * p["height"], max(p["bottom_radius"], p["top_radius"])))
    elif kind == "capsule":
        r = float(0.5 * p["height"] + p["radius"])
    elif kind == "cylinder":
        r = float(np.hypot(0.5 * p["height"], p["radius"]))
    elif kind == "curve":
        lo, hi = node_box(node, 0.0, np.eye(4))
        c = 0.5 * (lo + hi) if np.all(lo <= hi) else np.zeros(3)
        r = float(np.linalg.norm(hi - lo) * 0.5) if np.all(lo <= hi) else 0.0
    elif kind in OPERATIONS:
        kids = [bound_sphere(ch) for ch in node.children]
        if kind == "union":
            c, r, lam = merge_spheres(kids)
            r += 0.25 * max(float(node.smoothness), 0.0) * (len(kids) - 1)
        elif kind == "subtraction":
            c, r, lam = kids[0]
        else:
            c, r, lam = min(kids, key=lambda s: s[1])
    else:  # plane
        r = math.inf
    m = _node_matrix(node)
    sv = np.linalg.svd(m[:3, :3], compute_uv=False)
    return m[:3, :3] @ c + m[:3, 3], r * float(sv.min()), lam * float(sv.min() / sv.max())


def _sphere_record(sphere) -> list[float]:
    c, r, lam = sphere
    return [*np.asarray(c, dtype=np.float64).tolist(), min(float(r), 1.0e30), float(lam)]


def _space_order(kids: tuple, spheres: list) -> list[int]:
    """Children reordered along a Morton curve of their sphere centres, within each run of equal structure."""
    order = list(range(len(kids)))
    i = 1
    while i < len(kids):
        j = i
        while j < len(kids) and kids[j] == kids[i]:
            j += 1
        if j - i >= RUN_LOOP:
            cs = np.array([spheres[a][0] for a in range(i, j)])
            lo, hi = cs.min(axis=0), cs.max(axis=0)
            q = np.clip(((cs - lo) / np.maximum(hi - lo, 1e-30) * 1023).astype(np.int64), 0, 1023)
            codes = [_morton(*v) for v in q]
            order[i:j] = [i + a for a in np.argsort(codes, kind="stable")]
        i = j
    return order


def _morton(x: int, y: int, z: int) -> int:
    code = 0
    for bit in range(10):
        code |= ((x >> bit) & 1) << (3 * bit) | ((y >> bit) & 1) << (3 * bit + 1) | ((z >> bit) & 1) << (3 * bit + 2)
    return code


def structure_key(structures: tuple) -> str:
    """A short stable name for a topology (module names, cache keys)."""
    return hashlib.sha1(repr(structures).encode()).hexdigest()[:12]


# ------------------------------------------------------------------------------------------- bounds


def _box_corners(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])


def transform_box(m: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    if np.any(lo > hi):
        return lo, hi  # empty stays empty
    c = _box_corners(np.clip(lo, -BIG, BIG), np.clip(hi, -BIG, BIG)) @ m[:3, :3].T + m[:3, 3]
    return c.min(axis=0), c.max(axis=0)


def node_box(node: SdfNode, c: float, m: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """A box in the parent frame holding every point where the node's field is <= c (c >= 0).

    Smooth unions lower the field by at most k/4 per blend, so their operands are asked for c + k/4;
    smooth subtraction and intersection never lower it. Exact primitives are their box dilated by c.
    """
    m = _node_matrix(node) if m is None else m
    sigma = min_scale(m)
    cl = max(c, 0.0) / sigma  # level c in the parent is at most c / sigma in the local frame
    p, kind = node.params, node.kind
    if kind == "sphere":
        e = np.full(3, p["radius"])
        lo, hi = -e, e
    elif kind == "box":
        e = np.asarray(p["size"], dtype=np.float64) * 0.5
        lo, hi = -e, e
    elif kind == "torus":
        a = p["major_radius"] + p["minor_radius"]
        e = np.array([a, p["minor_radius"], a])
        lo, hi = -e, e
    elif kind == "cone":
        r = max(p["bottom_radius"], p["top_radius"])
        e = np.array([r, 0.5 * p["height"], r])
        lo, hi = -e, e
    elif kind == "capsule":
        e = np.array([p["radius"], 0.5 * p["height"] + p["radius"], p["radius"]])
        lo, hi = -e, e
    elif kind == "cylinder":
        e = np.array([p["radius"], 0.5 * p["height"], p["radius"]])
        lo, hi = -e, e
    elif kind == "plane":
        n = np.asarray(p["normal"], dtype=np.float64)
        n = n / max(np.linalg.norm(n), 1e-30)
        lo, hi = np.full(3, -BIG), np.full(3, BIG)
        for i in range(3):  # an axis-aligned half-space is bounded on one side
            if abs(abs(n[i]) - 1.0) < 1e-12:
                if n[i] > 0:
                    hi[i] = p.get("offset", 0.0)
                else:
                    lo[i] = -p.get("offset", 0.0)
    elif kind == "curve":
        if p.get("mode", "tube") == "spheres":
            pts, radius, k = sphere_chain(p)
            pad = radius + max(len(pts) - 1, 0) * 0.25 * k  # sound: each of n-1 blends lowers <= k/4
        else:
            spans, radii, _ = curve_spans(p)
            pts = spans.reshape(-1, 3)
            pad = float(radii.max()) if len(radii) else 0.0
        if len(pts) == 0:  # no span at all: an empty box (lo > hi) that unions ignore
            lo, hi = np.full(3, BIG), np.full(3, -BIG)
        else:
            lo, hi = pts.min(axis=0) - pad, pts.max(axis=0) + pad
    elif kind == "union":
        k = max(float(node.smoothness), 0.0) * 0.25
        n = len(node.children)
        boxes = []
        for i, child in enumerate(node.children):
            # child i enters the left fold at depth n-1-i (child 0 and 1 both at n-1 blends from the top)
            blends = n - max(i, 1)
            boxes.append(node_box(child, cl + k * blends))
        lo = np.min([b[0] for b in boxes], axis=0)
        hi = np.max([b[1] for b in boxes], axis=0)
        cl = 0.0
    elif kind == "subtraction":
        lo, hi = node_box(node.children[0], cl)
        cl = 0.0
    elif kind == "intersection":
        boxes = [node_box(child, cl) for child in node.children]
        lo = np.max([b[0] for b in boxes], axis=0)
        hi = np.min([b[1] for b in boxes], axis=0)
        cl = 0.0
    else:
        raise ValueError(f"unknown SDF node kind {kind!r}")
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    if np.any(lo > hi):
        return np.full(3, BIG), np.full(3, -BIG)
    return transform_box(m, lo - cl, hi + cl)


def object_box(solid: SdfSolid) -> tuple[np.ndarray, np.ndarray]:
    """The solid's box in its object frame (the frame the tracer marches in), padded for float safety."""
    lo, hi = node_box(solid.root, 0.0, np.eye(4))
    lo, hi = np.maximum(lo, -BIG), np.minimum(hi, BIG)
    if np.all(lo <= hi):
        pad = 1e-4 * max(1.0, float(np.max(np.minimum(np.abs(np.concatenate([lo, hi])), BIG))))
        lo, hi = lo - pad, hi + pad
    return lo, hi


# ----------------------------------------------------------------------------------------- codegen


@wp.func
def _span_distance(data: SdfData, j: int, p: wp.vec3) -> float:
    """Distance from p to the tube around the span whose records start at data.curves[j]."""
    a = data.curves[j]
    b = data.curves[j + 1]
    c = data.curves[j + 2]
    A = wp.vec3(a[0], a[1], a[2])
    return dist_bezier2(p, A, wp.vec3(b[0], b[1], b[2]), wp.vec3(c[0], c[1], c[2])) - a[3]


class _Gen:
    """Builds the closures of a set of structures; one function per distinct (sub)structure.

    Every generated field is ``(data, b, p) -> float`` where ``b`` is the index in ``data.params`` where the
    node's numbers start: offsets inside a node are structure constants, so solids (and subtrees) of equal
    structure share one function, whatever their place in the array.
    """

    def __init__(self, module: str):
        self.module = module
        self.count = 0
        self.memo: dict = {}

    def func(self, f, tag: str, inline=None):
        self.count += 1
        return wp.func(f, name=f"sdf_{tag}_{self.count}", module=self.module, inline=inline)

    def node(self, structure: tuple):
        if structure not in self.memo:
            self.memo[structure] = self._node(structure)
        return self.memo[structure]

    def _node(self, structure: tuple):
        kind, has_xf, kids = structure
        if has_xf == XF_AFFINE:
            inner = self.node((kind, XF_NONE, kids))

            def f_xf(data: SdfData, b: int, p: wp.vec3) -> float:
                P = data.params
                return P[b + NODE_SIGMA] * inner(data, b + XFORM_SIZE, affine_point(P, b + NODE_XFORM, p))

            return self.func(f_xf, "xf")
        if has_xf != XF_NONE:  # rigid: the local point is p - t (permuted), the distance the same
            inner = self.node((kind, XF_NONE, kids))
            to_local = TRANSLATIONS[has_xf]

            def f_move(data: SdfData, b: int, p: wp.vec3) -> float:
                return inner(data, b + TRANSLATE_SIZE, to_local(data.params, b, p))

            return self.func(f_move, "move")
        if kind in OPERATIONS:
            op = {"union": op_union, "subtraction": op_subtraction, "intersection": op_intersection}[kind]
            items, rel = [], 1  # params[b] is the smoothness; children follow, then the bound records
            for kid in kids:
                items.append((self.node(kid), rel))
                rel += node_size(kid)
            if len(items) == 1:
                g, r = items[0]

                def only(data: SdfData, b: int, p: wp.vec3) -> float:
                    return g(data, b + r, p)

                return self.func(only, "op")
            return self._fold(op, kind, items, kids, rel)
        return self.func(_primitive(kind), kind)

    def _fold(self, op, kind: str, items: list, kids: tuple, records: int):
        """The left fold op(...op(op(f0, f1), f2)..., fn) (smooth operations are not associative), as a
        balanced tree of functions applying a range of operands to an accumulator (nesting depth ~log2(n), so
        unions of thousands of children compile); runs of equal children are loops over chunks. For unions and
        subtractions every tree node and operand first tests its bound record and returns the accumulator
        unchanged when the operands cannot change it (see SKIPPING)."""
        skip = {"union": _union_skip, "subtraction": _subtraction_skip}.get(kind, _never_skip)
        steps = fold_steps(kids)
        next_record = [records + RECORD * len(kids)]  # range records follow the children's, in fold_ranges order

        def take() -> int:
            r = next_record[0]
            next_record[0] += RECORD
            return r

        def child_record(i: int) -> int:
            return records + RECORD * i

        def build(lo: int, hi: int):
            """(function, offset of its bound record) of steps lo..hi."""
            if hi - lo == 1:
                first, end, loop = steps[lo]
                g, r = items[first]
                if loop:
                    stride = items[first + 1][1] - r if end - first > 1 else 0
                    rec = take()
                    return self._loop_step(op, skip, g, r, end - first, stride, rec, child_record(first)), rec
                return self._one_step(op, skip, g, r, child_record(first)), child_record(first)
            rec = take()
            mid = (lo + hi) // 2
            left, lrec = build(lo, mid)
            right, rrec = build(mid, hi)
            return self._both(kind, skip, left, right, rec, lrec, rrec, lo, hi), rec

        rest = build(0, len(steps))[0]
        g0, r0 = items[0]

        def f(data: SdfData, b: int, p: wp.vec3) -> float:
            return rest(data, b, p, g0(data, b + r0, p))

        return self.func(f, "op")

    def _one_step(self, op, skip, g, r: int, rec: int):
        def one(data: SdfData, b: int, p: wp.vec3, acc: float) -> float:
            k = data.params[b]
            if skip(data.params, b + rec, p, acc, k):
                return acc
            return op(acc, g(data, b + r, p), k)

        return self.func(one, "fold")

    def _loop_step(self, op, skip, g, r: int, count: int, stride: int, rec: int, rec0: int):
        key = ("loop", op, skip, g, stride)
        if key not in self.memo:
            # One out-of-line loop per operand structure, offsets and count passed at run time: a chunk's
            # operands are compiled once, not unrolled at every chunk.
            def run(data: SdfData, b: int, p: wp.vec3, acc: float, r: int, count: int, rec0: int) -> float:
                k = data.params[b]
                a = acc
                for i in range(count):
                    if not skip(data.params, b + rec0 + i * RECORD, p, a, k):
                        a = op(a, g(data, b + r + i * stride, p), k)
                return a

            self.memo[key] = self.func(run, "run", inline=False)
        run_f = self.memo[key]

        def loop(data: SdfData, b: int, p: wp.vec3, acc: float) -> float:
            if skip(data.params, b + rec, p, acc, data.params[b]):
                return acc
            return run_f(data, b, p, acc, r, count, rec0)

        return self.func(loop, "loop")

    def _both(self, kind: str, skip, left, right, rec: int, lrec: int, rrec: int, lo: int, hi: int):
        if kind != "union":

            def both(data: SdfData, b: int, p: wp.vec3, acc: float) -> float:
                if skip(data.params, b + rec, p, acc, data.params[b]):
                    return acc
                return right(data, b, p, left(data, b, p, acc))

            return self.func(both, "fold")

        def nearer_first(data: SdfData, b: int, p: wp.vec3, acc: float) -> float:
            # A hard union is a min in any order: the side whose bound is nearer first, so that the accumulator
            # is small when the other side's bound is tested (traversal like a BVH's). Smooth: fold order.
            P = data.params
            k = P[b]
            if skip(P, b + rec, p, acc, k):
                return acc
            if k <= 0.0 and _lower(P, b + rrec, p) < _lower(P, b + lrec, p):
                return left(data, b, p, right(data, b, p, acc))
            return right(data, b, p, left(data, b, p, acc))

        # Out of line only for long folds (compile time); a short one inlined saves a call and a copy of SdfData
        # per evaluation (a smooth union of 3 tori in seed_csg).
        return self.func(nearer_first, "fold", inline=False if hi - lo > SMALL_FOLD else None)


@wp.func
def _lower(P: wp.array(dtype=float), o: int, p: wp.vec3) -> float:
    """The bound record at P[o:o + RECORD]: lam |p - c| - R, a lower bound of the operands' fields."""
    return P[o + 4] * wp.length(p - wp.vec3(P[o], P[o + 1], P[o + 2])) - P[o + 3]


@wp.func
def _lower_reaches(P: wp.array(dtype=float), o: int, p: wp.vec3, level: float) -> bool:
    """``_lower(P, o, p) >= level``, compared squared (no square root): lam |p - c| >= level + R."""
    u = level + P[o + 3]
    if u <= 0.0:
        return True
    q = p - wp.vec3(P[o], P[o + 1], P[o + 2])
    lam = P[o + 4]
    return lam * lam * wp.dot(q, q) >= u * u  # u * u overflows to inf for huge levels: no skip


@wp.func
def _union_skip(P: wp.array(dtype=float), o: int, p: wp.vec3, acc: float, k: float) -> bool:
    return _lower_reaches(P, o, p, acc + k)


@wp.func
def _subtraction_skip(P: wp.array(dtype=float), o: int, p: wp.vec3, acc: float, k: float) -> bool:
    return _lower_reaches(P, o, p, k - acc)


@wp.func
def _never_skip(P: wp.array(dtype=float), o: int, p: wp.vec3, acc: float, k: float) -> bool:
    return False


def _primitive(kind: str):  # noqa: C901 - one branch per node kind
    """The field of a leaf node, reading its numbers at params[b:]."""
    if kind == "sphere":

        def f(data: SdfData, b: int, p: wp.vec3) -> float:
            return sd_sphere(p, data.params[b])

    elif kind == "box":

        def f(data: SdfData, b: int, p: wp.vec3) -> float:
            P = data.params
            return sd_box(p, wp.vec3(P[b], P[b + 1], P[b + 2]), P[b + 3])

    elif kind == "torus":

        def f(data: SdfData, b: int, p: wp.vec3) -> float:
            return sd_torus(p, data.params[b], data.params[b + 1])

    elif kind == "plane":

        def f(data: SdfData, b: int, p: wp.vec3) -> float:
            P = data.params
            return sd_plane(p, wp.vec3(P[b], P[b + 1], P[b + 2]), P[b + 3])

    elif kind == "cone":

        def f(data: SdfData, b: int, p: wp.vec3) -> float:
            P = data.params
            return sd_capped_cone(p, P[b], P[b + 1], P[b + 2])

    elif kind == "capsule":

        def f(data: SdfData, b: int, p: wp.vec3) -> float:
            return sd_capsule(p, data.params[b], data.params[b + 1])

    elif kind == "cylinder":

        def f(data: SdfData, b: int, p: wp.vec3) -> float:
            return sd_cylinder(p, data.params[b], data.params[b + 1])

    elif kind == "curve":
        f = _curve_field
    elif kind == "span":

        def f(data: SdfData, b: int, p: wp.vec3) -> float:
            return spans_field(data, int(data.params[b]), int(data.params[b + 1]), p)

    elif kind == "chain":
        f = _chain_field
    else:
        raise ValueError(f"unknown SDF node kind {kind!r}")
    return f


def _curve_field(data: SdfData, b: int, p: wp.vec3) -> float:
    """Exact tube: min over spans of (distance to span - radius)."""
    return spans_field(data, int(data.params[b]), int(data.params[b + 1]), p)


@wp.func
def _span_lower(data: SdfData, j: int, p: wp.vec3) -> float:
    """A lower bound of the tube distance of the span at data.curves[j]: the distance to the capsule around its
    chord A-C of radius r + bend (exact for a straight span)."""
    a = data.curves[j]
    c = data.curves[j + 2]
    reach = a[3] + data.curves[j + 1][3]
    return wp.sqrt(dist2_segment(p, wp.vec3(a[0], a[1], a[2]), wp.vec3(c[0], c[1], c[2]))) - reach


@wp.func
def spans_field(data: SdfData, start: int, count: int, p: wp.vec3) -> float:
    """The tube of spans start..start + count: first the exact distance of the span whose chord capsule is
    nearest (usually the winner), then of the others only where their capsule is nearer than the best so far
    (the capsule holds the span's tube, so the result is the exact minimum)."""
    first = int(0)
    first_lower = float(1.0e30)
    for i in range(count):
        lower = _span_lower(data, 4 * (start + i), p)
        if lower < first_lower:
            first_lower = lower
            first = i
    best = float(1.0e30)
    if count > 0:
        best = _span_distance(data, 4 * (start + first), p)
    for i in range(count):
        j = 4 * (start + i)
        if i != first and _span_lower(data, j, p) < best:
            best = wp.min(best, _span_distance(data, j, p))
    return best


def _chain_field(data: SdfData, b: int, p: wp.vec3) -> float:
    """The seed's chain: spheres smoothly united in order (left fold), k from params."""
    start = int(data.params[b])
    count = int(data.params[b + 1])
    k = data.params[b + 2]
    acc = float(1.0e30)
    for i in range(count):
        s = data.curves[start + i]
        d = wp.length(p - wp.vec3(s[0], s[1], s[2])) - s[3]
        if i == 0:
            acc = d
        else:
            acc = op_union(acc, d, k)
    return acc


def _class_dispatch(gen: _Gen, roots: list, lo: int, hi: int):
    if hi - lo == 1:
        return roots[lo]
    mid = (lo + hi) // 2
    left = _class_dispatch(gen, roots, lo, mid)
    right = _class_dispatch(gen, roots, mid, hi)

    def pick(data: SdfData, c: int, b: int, p: wp.vec3) -> float:
        if c < mid:
            return left(data, c, b, p)
        return right(data, c, b, p)

    return gen.func(pick, "class")


def _class_root(field):
    def root(data: SdfData, c: int, b: int, p: wp.vec3) -> float:
        return field(data, b, p)

    return root


def structure_classes(structures: tuple) -> tuple:
    """The distinct structures of a scene in a canonical order (scenes with the same set share code)."""
    return tuple(sorted(set(structures), key=repr))


@functools.cache
def field_dispatch(classes: tuple) -> tuple:
    """``(field_any, module)``: ``field_any(data, c, b, p_object) -> float`` is the field of structure class
    ``c`` (an index into ``classes``) whose numbers start at ``params[b]``.

    One generated function per distinct (sub)structure; the dispatch is a balanced tree of comparisons on c.
    ``field_any`` is compiled out of line once and called from every place the tracer evaluates a field
    (march, refinement, normal taps), instead of being inlined at each (compile time).
    """
    gen = _Gen(f"warp_ibl_sdf_{structure_key(classes)}")
    roots = [gen.func(_class_root(gen.node(s)), "root") for s in classes]
    pick = _class_dispatch(gen, roots, 0, len(roots))

    def field_any(data: SdfData, c: int, b: int, p: wp.vec3) -> float:
        return pick(data, c, b, p)

    return gen.func(field_any, "any", inline=False), gen.module


def solid_block(solid: SdfSolid, lo: np.ndarray, hi: np.ndarray, cls: int, base: int, parent: int) -> list[float]:
    """The per-solid numbers: object_from_world (3x4), object box, material, sigma, structure class, node base,
    parent block (see params)."""
    m = root_matrix(solid)
    if not np.all(np.isfinite(m)) or not min_scale(m) > 1e-12:
        raise ValueError(f"SDF solid {solid.name!r}: singular or non-finite transform")
    inv = np.linalg.inv(m)
    # In the order of params.BLOCK_XFORM, BLOCK_BOX_LO, BLOCK_BOX_HI, BLOCK_MATERIAL, BLOCK_SIGMA, BLOCK_CLASS,
    # BLOCK_BASE, BLOCK_PARENT.
    block = [*pack_affine(inv), *lo.tolist(), *hi.tolist(), float(solid.material), min_scale(m), float(cls)]
    block += [float(base), float(parent)]
    assert len(block) == SOLID_BLOCK
    return block


def check_finite(values: list[float], what: str) -> None:
    if not all(math.isfinite(v) for v in values):
        raise ValueError(f"{what}: non-finite SDF parameter")
