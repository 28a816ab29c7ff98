"""Independent references for SDF coverage tests: exact ray-interval CSG and a float64 march of smooth CSG.

A solid is described once as a small tree of ``Prim`` / ``Op`` objects, which give both the ``SdfNode``
the renderer traces and the NumPy reference (nothing here calls the Warp code under test):

- hard CSG: each primitive is convex, so a ray meets it in one interval (closed forms: ray-sphere, slabs,
  ray-cylinder). The tree's membership is constant between consecutive interval end points, so testing
  each open segment's midpoint is exact; segments of zero length are skipped (regularized CSG: a
  zero-thickness skin is not part of the solid).
- smooth CSG: the documented formula (``docs/sdf.md``: the polynomial smooth minimum) evaluated in float64
  and sphere-traced with a step floor of ``MARCH_FLOOR`` (a ray is a hit when the field goes negative).
"""

from __future__ import annotations

import numpy as np

from warp_ibl.scene.description import Camera, SdfNode, SdfSolid

MARCH_FLOOR = 1.0e-5  # float64 march: smallest step (rays closer than this to a tangency may differ)
MARCH_STEPS = 20000


def translate(x, y, z) -> np.ndarray:
    m = np.eye(4)
    m[:3, 3] = (x, y, z)
    return m


def _local_rays(xf: np.ndarray, ro: np.ndarray, rd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rays in a node's local frame (t unchanged: the direction is mapped, not renormalized)."""
    inv = np.linalg.inv(xf)
    return ro @ inv[:3, :3].T + inv[:3, 3], rd @ inv[:3, :3].T


def _slab(ro, rd, lo, hi):
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / rd
        a, b = (lo - ro) * inv, (hi - ro) * inv
    t0 = np.nanmax(np.minimum(a, b), axis=1)
    t1 = np.nanmin(np.maximum(a, b), axis=1)
    return t0, t1


def _quadratic(a, b, c):
    """Interval where a t^2 + 2 b t + c < 0 (a > 0); empty (t0 > t1) when there is none."""
    disc = b * b - a * c
    sq = np.sqrt(np.maximum(disc, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        t0, t1 = (-b - sq) / a, (-b + sq) / a
    empty = disc <= 0.0
    return np.where(empty, np.inf, t0), np.where(empty, -np.inf, t1)


class Prim:
    """A primitive (sphere, box, cylinder) with an optional parent_from_local transform."""

    def __init__(self, kind: str, xf=None, **params):
        self.kind, self.params = kind, params
        self.xf = np.eye(4) if xf is None else np.asarray(xf, dtype=np.float64)

    def node(self) -> SdfNode:
        return SdfNode(self.kind, params=dict(self.params), parent_from_local=self.xf)

    def prims(self) -> list[Prim]:
        return [self]

    def interval(self, ro, rd):
        o, d = _local_rays(self.xf, ro, rd)
        p = self.params
        if self.kind == "sphere":
            return _quadratic(np.sum(d * d, 1), np.sum(o * d, 1), np.sum(o * o, 1) - p["radius"] ** 2)
        if self.kind == "box":
            h = 0.5 * np.asarray(p["size"], dtype=np.float64)
            return _slab(o, d, -h, h)
        if self.kind == "cylinder":  # axis Y
            a = d[:, 0] ** 2 + d[:, 2] ** 2
            b = o[:, 0] * d[:, 0] + o[:, 2] * d[:, 2]
            c = o[:, 0] ** 2 + o[:, 2] ** 2 - p["radius"] ** 2
            t0, t1 = _quadratic(np.maximum(a, 1e-300), b, c)
            h = 0.5 * p["height"]
            s0, s1 = _slab(o[:, 1:2], d[:, 1:2], np.array([-h]), np.array([h]))
            return np.maximum(t0, s0), np.minimum(t1, s1)
        raise ValueError(self.kind)

    def field(self, q: np.ndarray) -> np.ndarray:
        """Exact signed distance in float64 at parent-frame points (N, 3)."""
        inv = np.linalg.inv(self.xf)
        p = q @ inv[:3, :3].T + inv[:3, 3]
        sigma = np.linalg.svd(self.xf[:3, :3], compute_uv=False).min()
        prm = self.params
        if self.kind == "sphere":
            d = np.linalg.norm(p, axis=1) - prm["radius"]
        elif self.kind == "box":
            w = np.abs(p) - 0.5 * np.asarray(prm["size"], dtype=np.float64)
            d = np.linalg.norm(np.maximum(w, 0.0), axis=1) + np.minimum(w.max(axis=1), 0.0)
        elif self.kind == "cylinder":
            dx = np.hypot(p[:, 0], p[:, 2]) - prm["radius"]
            dy = np.abs(p[:, 1]) - 0.5 * prm["height"]
            d = np.minimum(np.maximum(dx, dy), 0.0) + np.hypot(np.maximum(dx, 0.0), np.maximum(dy, 0.0))
        else:
            raise ValueError(self.kind)
        return sigma * d


def smin(a, b, k):
    """The polynomial smooth minimum of docs/sdf.md, in float64 (k <= 0: the minimum)."""
    if k <= 0.0:
        return np.minimum(a, b)
    h = np.clip(0.5 - 0.5 * (a - b) / k, 0.0, 1.0)
    return b + (a - b) * h - k * h * (1.0 - h)


class Op:
    """union / subtraction / intersection of children (left fold), smoothness k."""

    def __init__(self, kind: str, children: list, k: float = 0.0):
        self.kind, self.children, self.k = kind, children, k

    def node(self) -> SdfNode:
        return SdfNode(self.kind, children=[c.node() for c in self.children], smoothness=self.k)

    def prims(self) -> list[Prim]:
        return [p for c in self.children for p in c.prims()]

    def member(self, inside: dict) -> np.ndarray:
        """Membership of segment midpoints given each primitive's (id -> bool array)."""
        vals = [c.member(inside) if isinstance(c, Op) else inside[id(c)] for c in self.children]
        acc = vals[0]
        for v in vals[1:]:
            acc = {"union": acc | v, "intersection": acc & v, "subtraction": acc & ~v}[self.kind]
        return acc

    def field(self, q: np.ndarray) -> np.ndarray:
        vals = [c.field(q) for c in self.children]
        acc = vals[0]
        for v in vals[1:]:
            if self.kind == "union":
                acc = smin(acc, v, self.k)
            elif self.kind == "intersection":
                acc = -smin(-acc, -v, self.k)
            else:
                acc = -smin(-acc, v, self.k)
        return acc


def _member(tree, inside: dict) -> np.ndarray:
    return tree.member(inside) if isinstance(tree, Op) else inside[id(tree)]


def interval_hits(tree, ro: np.ndarray, rd: np.ndarray, chunk: int = 8192) -> np.ndarray:
    """Exact hit / miss of rays (t > 0) against hard CSG ``tree`` (float64)."""
    prims = tree.prims()
    if isinstance(tree, Op) and tree.kind == "union" and all(isinstance(c, Prim) for c in tree.children):
        # a union of convex primitives: hit where any one of them has an interval of positive length at t > 0
        hit = np.zeros(len(ro), dtype=bool)
        for p in prims:
            t0, t1 = p.interval(ro, rd)
            hit |= t1 - np.maximum(t0, 0.0) > 1e-12 * (1.0 + np.abs(t1))
        return hit
    out = np.zeros(len(ro), dtype=bool)
    for s in range(0, len(ro), chunk):
        o, d = ro[s : s + chunk], rd[s : s + chunk]
        ivs = [p.interval(o, d) for p in prims]
        ends = np.concatenate([np.stack(iv, axis=1) for iv in ivs], axis=1)
        ends = np.where(np.isfinite(ends), ends, 0.0)
        ends = np.sort(np.concatenate([np.zeros((len(o), 1)), np.maximum(ends, 0.0)], axis=1), axis=1)
        mids = 0.5 * (ends[:, 1:] + ends[:, :-1])
        length = ends[:, 1:] - ends[:, :-1]
        inside = {id(p): (iv[0][:, None] < mids) & (mids < iv[1][:, None]) for p, iv in zip(prims, ivs, strict=True)}
        seg = _member(tree, inside) & (length > 1e-12 * (1.0 + np.abs(ends[:, 1:])))
        out[s : s + chunk] = seg.any(axis=1)
    return out


def march_hits(tree, ro: np.ndarray, rd: np.ndarray, lo, hi) -> np.ndarray:
    """Hits of a float64 sphere trace of ``tree.field`` between the box (lo, hi) entry and exit."""
    rd = rd / np.linalg.norm(rd, axis=1, keepdims=True)
    t0, t1 = _slab(ro, rd, np.asarray(lo, float), np.asarray(hi, float))
    t = np.maximum(t0, 0.0)
    active = t <= t1
    hit = np.zeros(len(ro), dtype=bool)
    for _ in range(MARCH_STEPS):
        idx = np.flatnonzero(active)
        if not len(idx):
            break
        f = tree.field(ro[idx] + rd[idx] * t[idx, None])
        neg = f < 0.0
        hit[idx[neg]] = True
        t[idx] += np.maximum(f, MARCH_FLOOR)
        active[idx[neg | (t[idx] > t1[idx])]] = False
    assert not active.any(), "float64 reference march ran out of steps"
    return hit


def solid(tree, xf=None, material=0) -> SdfSolid:
    return SdfSolid(root=tree.node(), world_from_object=np.eye(4) if xf is None else xf, material=material)


def camera(eye, target, fov_deg: float = 30.0) -> Camera:
    from warp_ibl.renderer.camera import look_at

    v_ap = 20.955
    focal = 0.5 * v_ap / np.tan(np.radians(fov_deg) * 0.5)
    return Camera(world_from_camera=look_at(eye, target), focal_length=focal, horizontal_aperture=v_ap,
                  vertical_aperture=v_ap)  # fmt: skip


def pixel_rays(cam: Camera, size: int, sub: int) -> tuple[np.ndarray, np.ndarray]:
    """float32 rays through ``sub`` x ``sub`` stratified points of each pixel, pixel-major (as float64)."""
    from warp_ibl.renderer.camera import film_window

    w = film_window(cam, size, size)
    f = (np.arange(sub) + 0.5) / sub
    py, px, sy, sx = np.meshgrid(np.arange(size), np.arange(size), f, f, indexing="ij")
    x = w.left + (w.right - w.left) * (px + sx) / size
    y = w.top - (w.top - w.bottom) * (py + sy) / size
    d = np.stack([x, y, -np.ones_like(x)], axis=-1).reshape(-1, 3)
    m = np.asarray(cam.world_from_camera, dtype=np.float64)
    d = d @ m[:3, :3].T
    d = (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32)
    o = np.broadcast_to(m[:3, 3], d.shape).astype(np.float32)
    return o.astype(np.float64), d.astype(np.float64)
