"""The BVH over SDF solids: a ray visits only the solids whose box it meets, with the same first hit as
marching every solid, and bounds per CSG subtree leave the field's value unchanged."""

from __future__ import annotations

import functools

import numpy as np
import pytest
import warp as wp

from warp_ibl.geometry.sdf import SdfData, evaluate_fields, make_sdf_geometry
from warp_ibl.geometry.sdf.tracer import world_boxes
from warp_ibl.scene.description import SdfNode, SdfSolid

RNG = np.random.default_rng(14)


@functools.cache
def _kernel(stats, occluded):
    @wp.kernel(enable_backward=False, module="unique")
    def trace(
        data: SdfData,
        ro: wp.array(dtype=wp.vec3),
        rd: wp.array(dtype=wp.vec3),
        t_max: float,
        out_t: wp.array(dtype=float),
        out_n: wp.array(dtype=wp.vec3),
        out_m: wp.array(dtype=int),
        out_evals: wp.array(dtype=int),
        out_occ: wp.array(dtype=int),
    ):
        i = wp.tid()
        r = stats(data, ro[i], rd[i], t_max, 0.0)
        out_t[i] = r.hit.t
        out_n[i] = r.hit.normal
        out_m[i] = r.hit.material
        out_evals[i] = r.evals
        out_occ[i] = int(occluded(data, ro[i], rd[i], t_max, 0.0))

    return trace


def trace(solids, ro, rd, use_bvh, t_max=1e30, hulls=True):
    geom = make_sdf_geometry(solids, "cpu", use_bvh=use_bvh, hulls=hulls)
    n = len(ro)
    outs = [wp.zeros(n, dtype=float), wp.zeros(n, dtype=wp.vec3), wp.zeros(n, dtype=int)]
    outs += [wp.zeros(n, dtype=int), wp.zeros(n, dtype=int)]
    ins = [wp.array(np.asarray(a, np.float32), dtype=wp.vec3) for a in (ro, rd)]
    wp.launch(_kernel(geom.intersect_stats, geom.occluded), n, inputs=[geom.data, *ins, t_max, *outs])
    t, nrm, mat, evals, occ = (o.numpy() for o in outs)
    np.testing.assert_array_equal(occ.astype(bool), t < t_max)
    return t, nrm, mat, evals


def _xf(rng, spread):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    r = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    m = np.eye(4)
    m[:3, :3] = r * rng.uniform(0.5, 1.5)
    m[:3, 3] = rng.uniform(-spread, spread, 3)
    return m


def _piece(rng, template: int) -> SdfNode:
    """Six templates (six structures: the scene compiles six fields, whatever the count), random numbers."""
    u = rng.uniform
    if template == 0:
        return SdfNode("sphere", params={"radius": u(0.2, 0.6)})
    if template == 1:
        return SdfNode("box", params={"size": tuple(u(0.2, 1.0, 3)), "rounding": 0.0})
    if template == 2:
        return SdfNode("torus", params={"major_radius": u(0.3, 0.6), "minor_radius": u(0.05, 0.2), "axis": 1})
    if template == 3:
        return SdfNode("capsule", params={"height": u(0.2, 1.0), "radius": u(0.1, 0.3), "axis": 2})
    hole = np.eye(4)
    hole[:3, 3] = u(-0.3, 0.3, 3)
    box = SdfNode("box", params={"size": (0.8, 0.8, 0.8), "rounding": 0.05})
    ball = SdfNode("sphere", params={"radius": u(0.3, 0.5)}, parent_from_local=hole)
    kind = "subtraction" if template == 4 else "union"
    return SdfNode(kind, children=[box, ball], smoothness=0.0 if template == 4 else 0.1)


def random_scene(n=100, spread=6.0, seed=0) -> list[SdfSolid]:
    rng = np.random.default_rng(seed)
    return [
        SdfSolid(root=_piece(rng, i % 6), world_from_object=_xf(rng, spread), material=i, name=f"s{i}")
        for i in range(n)
    ]


def _rays(solids, n, rng):
    """Random rays, rays aimed at solids, grazing rays along box faces' planes, and rays from inside solids."""
    lo, hi = world_boxes(solids)
    centres = 0.5 * (lo + hi)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    o = rng.uniform(-9, 9, size=(n, 3))
    aim = centres[rng.integers(0, len(solids), n)] + rng.normal(scale=0.3, size=(n, 3))
    d_aim = aim - o
    d_aim /= np.linalg.norm(d_aim, axis=1, keepdims=True)
    inside = np.array([s.world_from_object[:3, 3] for s in solids if s.root.kind in ("sphere", "box", "union")])
    o_in = inside[rng.integers(0, len(inside), n // 4)]
    d_in = rng.normal(size=(len(o_in), 3))
    d_in /= np.linalg.norm(d_in, axis=1, keepdims=True)
    boxes = [s for s in solids if s.root.kind == "box"]
    graze_o, graze_d = [], []
    for s in boxes[:10]:
        m = s.world_from_object
        half = 0.5 * np.asarray(s.root.params["size"])
        for t in np.linspace(-1, 1, 12):
            local = np.array([-3.0 * half[0], half[1] * (1 + 1e-6 * t), t * 0.8 * half[2]])
            graze_o.append(m[:3, :3] @ local + m[:3, 3])
            dl = np.array([1.0, -1e-3 * t, 0.0])
            graze_d.append(m[:3, :3] @ dl)
    graze_d = np.array(graze_d)
    graze_d /= np.linalg.norm(graze_d, axis=1, keepdims=True)
    return np.concatenate([o, o, o_in, graze_o]), np.concatenate([d, d_aim, d_in, graze_d])


@pytest.mark.parametrize("seed", [0, 1])
def test_first_hit_is_the_same_with_and_without_the_bvh(seed):
    solids = random_scene(seed=seed)
    ro, rd = _rays(solids, 3000, np.random.default_rng(seed))
    t, n, m, ev = trace(solids, ro, rd, use_bvh=True)
    t0, n0, m0, ev0 = trace(solids, ro, rd, use_bvh=False)
    hit = t0 < 1e29
    assert 0.2 < hit.mean() < 0.95  # the rays do meet solids, and miss them too
    np.testing.assert_array_equal(t < 1e29, hit)
    np.testing.assert_allclose(t[hit], t0[hit], rtol=1e-5, atol=1e-5)
    np.testing.assert_array_equal(m[hit], m0[hit])
    assert np.all(np.sum(n[hit] * n0[hit], axis=1) > 0.999)
    # the BVH saves box tests (log n instead of n); field evaluations stay about the same (the visiting
    # order differs, so the nearest hit so far prunes a little differently)
    assert ev.mean() < 1.2 * ev0.mean()
    t_short, *_ = trace(solids, ro, rd, use_bvh=True, t_max=5.0)
    np.testing.assert_array_equal(t_short < 5.0, t0 < 5.0)


def _tube(n_points=60, radius=0.08, seed=2):
    """A wavy degree-2 B-spline tube (n_points control points) over a few other solids."""
    rng = np.random.default_rng(seed)
    s = np.linspace(0, 1, n_points)
    pts = np.stack([6 * s - 3, 0.8 * np.sin(9 * s), 0.6 * np.cos(13 * s)], axis=1) + rng.normal(
        scale=0.05, size=(n_points, 3)
    )
    params = {
        "points": pts,
        "basis": "bspline",
        "degree": 2,
        "wrap": "nonperiodic",
        "curve_vertex_counts": np.array([n_points]),
        "radii": np.full(n_points, radius),
        "mode": "tube",
    }
    m = _xf(rng, 0.5)
    return SdfSolid(root=SdfNode("curve", params=params), world_from_object=m, material=7), pts, m


def test_split_curve_spans_hit_like_the_whole_tube():
    """A tube curve is split into its spans in the BVH: the same first hits as marching the whole tube, also
    for rays starting inside the tube (which must leave through the tube's surface, not a span's)."""
    curve, pts, m = _tube()
    solids = [curve, *random_scene(n=12, spread=3.0, seed=4)]
    rng = np.random.default_rng(8)
    ro, rd = _rays(solids, 1500, rng)
    centre = 0.25 * pts[:-2] + 0.5 * pts[1:-1] + 0.25 * pts[2:]  # span midpoints: on the curve, inside the tube
    o_in = centre @ m[:3, :3].T + m[:3, 3]
    d_in = _unit_rows(rng.normal(size=o_in.shape))
    ro, rd = np.concatenate([ro, o_in, o_in]), np.concatenate([rd, d_in, -d_in])
    geom = make_sdf_geometry(solids, "cpu")
    assert geom.items > len(solids)  # the curve's spans are BVH items
    t, n, mat, ev = trace(solids, ro, rd, use_bvh=True)
    t0, n0, mat0, ev0 = trace(solids, ro, rd, use_bvh=False)
    hit = t0 < 1e29
    np.testing.assert_array_equal(t < 1e29, hit)
    np.testing.assert_allclose(t[hit], t0[hit], rtol=1e-5, atol=1e-5)
    np.testing.assert_array_equal(mat[hit], mat0[hit])
    inside = slice(len(ro) - 2 * len(o_in), None)
    exits = ro[inside] + rd[inside] * t[inside, None]
    assert np.all(t[inside] < 1e29)
    assert np.max(np.abs(evaluate_fields([curve], exits)[0])) < 1e-4  # out through the tube's wall
    assert ev.mean() < ev0.mean()


def test_a_ray_that_misses_every_box_costs_no_field_evaluation():
    solids = random_scene(seed=3)
    lo, hi = world_boxes(solids)
    top = hi[:, 1].max()
    ro = np.stack([RNG.uniform(-9, 9, 500), np.full(500, top + 1.0), RNG.uniform(-9, 9, 500)], axis=1)
    rd = _unit_rows(np.stack([RNG.normal(size=500), RNG.uniform(0.01, 1.0, 500), RNG.normal(size=500)], axis=1))
    t, _, _, evals = trace(solids, ro, rd, use_bvh=True)
    assert np.all(t >= 1e29) and np.all(evals == 0)


def _unit_rows(v):
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def test_subtree_bounds_leave_the_field_unchanged():
    """A hard union of 300 spheres and a smooth one of 40 (bounds skip operands that cannot change the fold)
    against the fold of all operands in float64; a box minus 60 spheres likewise."""
    rng = np.random.default_rng(5)

    def spheres(n):
        out = []
        for _ in range(n):
            m = np.eye(4)
            m[:3, 3] = rng.uniform(-2, 2, 3)
            out.append((m, rng.uniform(0.05, 0.3)))
        return out

    def node(m, r):
        return SdfNode("sphere", params={"radius": r}, parent_from_local=m)

    pts = rng.uniform(-3, 3, size=(4000, 3))

    def dist(m, r):
        return np.linalg.norm(pts - m[:3, 3], axis=1) - r

    def smin(a, b, k):
        h = np.clip(0.5 - 0.5 * (a - b) / k, 0, 1)
        return b + (a - b) * h - k * h * (1 - h)

    hard = spheres(300)
    soft = spheres(40)
    holes = spheres(60)
    solids = [
        SdfSolid(root=SdfNode("union", children=[node(*s) for s in hard])),
        SdfSolid(root=SdfNode("union", children=[node(*s) for s in soft], smoothness=0.2)),
        SdfSolid(
            root=SdfNode(
                "subtraction",
                children=[SdfNode("box", params={"size": (3.0, 3.0, 3.0), "rounding": 0.0})]
                + [node(*s) for s in holes],
            )
        ),
    ]
    f_hard, f_soft, f_holes = evaluate_fields(solids, pts)
    np.testing.assert_allclose(f_hard, np.min([dist(*s) for s in hard], axis=0), atol=2e-6)
    acc = dist(*soft[0])
    for s in soft[1:]:
        acc = smin(acc, dist(*s), 0.2)
    np.testing.assert_allclose(f_soft, acc, atol=2e-6)
    q = np.abs(pts) - 1.5
    box = np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(axis=1), 0)
    np.testing.assert_allclose(f_holes, np.maximum(box, -np.min([dist(*s) for s in holes], axis=0)), atol=2e-6)


def test_span_items_are_marched_only_inside_their_chord_capsules():
    """A diagonal span's box is mostly empty: rays through the box that pass outside the capsule around the
    span's chord (radius + bend) cost no field evaluation; rays aimed at a strongly bent span's outer side
    (outside the thin capsule around its chord, inside the one widened by the bend) hit like the whole tube."""
    pts = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0], [2.0, 2.0, 2.0], [3.0, 0.0, 2.0], [4.0, 2.0, 2.0]])
    params = {"points": pts, "basis": "bspline", "degree": 2, "wrap": "nonperiodic", "mode": "tube"}
    params.update(curve_vertex_counts=np.array([len(pts)]), radii=np.full(len(pts), 0.05))
    curve = SdfSolid(root=SdfNode("curve", params=params))
    n = 200
    corner = np.stack([np.full(n, -1.0), RNG.uniform(1.3, 1.5, n), RNG.uniform(0.5, 0.7, n)], axis=1)
    t, _, _, evals = trace([curve], corner, np.tile([1.0, 0.0, 0.0], (n, 1)), use_bvh=True)
    assert np.all(t >= 1e29) and np.all(evals == 0)
    # the span (2.5, 1, 2) -> (3, 0, 2) -> (3.5, 1, 2) bends 0.5 below its chord: rays from below, upwards
    ro = np.stack([RNG.uniform(2.6, 3.4, n), np.full(n, -2.0), RNG.uniform(1.96, 2.04, n)], axis=1)
    rd = np.tile([0.0, 1.0, 0.0], (n, 1))
    t, *_ = trace([curve], ro, rd, use_bvh=True)
    t0, *_ = trace([curve], ro, rd, use_bvh=False)
    assert np.all(t0 < 1e29)
    np.testing.assert_allclose(t, t0, rtol=1e-5, atol=1e-5)


def test_hard_unions_at_the_root_are_split_into_their_operands():
    """A hard union at a solid's root is one BVH item per operand (a sharp box or a sphere operand then has a
    closed form, no march): the same first hits as marching the union whole, also from inside an operand
    where another overlaps it (the ray must leave through the union's surface)."""
    rng = np.random.default_rng(21)
    solids = []
    for i in range(30):
        kids = []
        for j in range(3):
            offset = np.eye(4)
            offset[:3, 3] = rng.uniform(-0.4, 0.4, 3)
            kid = _piece(rng, (i + j) % 5)
            kids.append(SdfNode(kid.kind, params=kid.params, children=kid.children, parent_from_local=offset))
        solids.append(SdfSolid(SdfNode("union", children=kids), _xf(rng, 5.0), i, f"u{i}"))
    geom = make_sdf_geometry(solids, "cpu")
    assert geom.items == 3 * len(solids)  # the operands, not the unions
    centres = np.array([s.world_from_object[:3, 3] for s in solids])
    ro = rng.uniform(-9, 9, size=(2000, 3))
    rd = _unit_rows(centres[rng.integers(0, len(solids), 2000)] + rng.normal(scale=0.5, size=(2000, 3)) - ro)
    o_in = centres  # near the operands' overlap
    o_in = np.repeat(o_in, 20, axis=0) + rng.normal(scale=0.1, size=(20 * len(o_in), 3))
    d_in = _unit_rows(rng.normal(size=o_in.shape))
    ro, rd = np.concatenate([ro, o_in]), np.concatenate([rd, d_in])
    t, n, mat, ev = trace(solids, ro, rd, use_bvh=True)
    t0, n0, mat0, ev0 = trace(solids, ro, rd, use_bvh=False)
    hit = t0 < 1e29
    np.testing.assert_array_equal(t < 1e29, hit)
    np.testing.assert_array_equal(mat[hit], mat0[hit])
    # Marching a union whole, a probe past a grazed operand can bracket that operand's entry and exit and the
    # next operand's entry together (2 of these 1903 hits): the refinement's gap check finds the first one.
    same = np.isclose(t, t0, rtol=1e-5, atol=1e-5)
    assert np.all(same[hit]), np.flatnonzero(hit & ~same)
    assert np.mean(np.sum(n[hit] * n0[hit], axis=1) > 0.999) > 0.999
    inside = slice(len(ro) - len(o_in), None)
    exits = ro[inside] + rd[inside] * t[inside, None]
    left = hit[inside]
    f = evaluate_fields(solids, exits[left])[mat[inside][left], np.arange(left.sum())]  # the solid hit (material i)
    assert np.max(np.abs(f)) < 1e-4  # on its union's surface, not on an operand's inside another


def test_a_ray_meets_its_nearest_item_first():
    """The BVH walk takes the nearer child first and drops what lies behind the best hit: a ray along a row of 64
    rounded boxes (marched, not closed-form) spends exactly the field evaluations of the first box alone (a tree of
    one item, whose second child no ray reaches), from either end: the boxes behind it cost nothing."""
    row = []
    for i in range(64):
        m = np.eye(4)
        m[:3, 3] = (1.5 * i, 0.0, 0.0)
        row.append(SdfSolid(SdfNode("box", params={"size": (1.0, 1.0, 1.0), "rounding": 0.1}), m, 0))
    ro = np.array([[-5.0, 0.1, 0.05], [100.0, -0.1, 0.05]], np.float32)
    rd = np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]], np.float32)
    t, _, _, evals = trace(row, ro, rd, use_bvh=True)
    np.testing.assert_allclose(t, [4.5, 100.0 - 94.5 - 0.5], atol=1e-4)
    first = [trace(row[:1], ro[:1], rd[:1], use_bvh=True)[3][0], trace(row[-1:], ro[1:], rd[1:], use_bvh=True)[3][0]]
    np.testing.assert_array_equal(evals, first)


def _tree_leaves(boxes, children, lo, hi, blocks) -> dict:
    """Walk an item BVH checking that each child box holds its subtree; returns {item: times it is a leaf}."""
    from warp_ibl.geometry.sdf import item_bvh

    leaves: dict = {}
    todo = [(0, np.full(3, -np.inf), np.full(3, np.inf))]
    while todo:
        node, box_lo, box_hi = todo.pop()
        for side in range(2):
            ref = int(children[node, side])
            clo, chi = boxes[4 * node + 2 * side], boxes[4 * node + 2 * side + 1]
            if np.all(clo == item_bvh.FAR_POINT):  # the unreachable second child of a one-item tree
                assert len(lo) == 1 and side == 1
                continue
            assert np.all(clo >= box_lo) and np.all(chi <= box_hi)
            if ref < 0:
                k = int(np.flatnonzero(blocks == -1 - ref)[0])
                leaves[k] = leaves.get(k, 0) + 1
                assert np.all(clo <= lo[k].astype(np.float32)) and np.all(chi >= hi[k].astype(np.float32))
            else:
                todo.append((ref, clo, chi))
    return leaves


def test_item_bvh_holds_every_item():
    """Build invariants on random boxes (a huge one among them, like a floor): every item is a leaf exactly once,
    each child box holds its items' boxes, and the depth fits the walk's stack."""
    from warp_ibl.geometry.sdf import item_bvh

    for n in (1, 2, 3, 17, 500):
        lo = RNG.uniform(-10, 10, size=(n, 3))
        hi = lo + RNG.uniform(0.01, 2.0, size=(n, 3))
        lo[0], hi[0] = (-1e5, -1.0, -1e5), (1e5, 0.0, 1e5)
        blocks = RNG.permutation(n) + 7
        boxes, children, depth = item_bvh.build(lo, hi, blocks)
        assert depth + 2 <= item_bvh.STACK and len(children) == max(n - 1, 1)
        assert _tree_leaves(boxes, children, lo, hi, blocks) == dict.fromkeys(range(n), 1)
