"""Analytic ray intersection for USD's implicit gprims: sphere, cube, cylinder, cone, capsule, plane.

Each shape is solved in a *canonical* local frame: the USD ``axis`` is folded into the shape's matrix at
upload time, so cylinder, cone and capsule always run along local +z and a plane always has normal +z
(width along local x, length along local y). The world ray is moved into that frame with the full affine
inverse and its direction is **not** renormalized, so the ray parameter t is the same in both frames.
Normals go back to the world with the inverse transpose, which keeps them outward under non-uniform and
mirroring scales.

Robustness:
- Before solving, the local origin is moved along the ray to its point of closest approach to the shape's
  centre (t_shift). Quadratics are then built from numbers of the shape's size, not of the camera distance,
  so a shape 1e4 units away keeps its precision (no catastrophic cancellation in b^2 - ac).
- Quadratics use the stable form q = -(b + sign(b) sqrt(disc)), roots q/a and c/q, which also covers the
  degenerate a = 0 case (a ray parallel to a cone's side) without a division by zero.
- Every candidate is accepted with ``t > t_lo and t < t_hi``, which rejects NaN as well.
- All shapes but the plane are convex, so the nearest valid root over the surface pieces (side, caps,
  hemispheres) is the exact first crossing, also for rays that start inside (they get the far side).

Input: a size parameter (``SIZE_PARAMS``) that is NaN, infinite or negative raises ``SceneError`` naming the
shape and the parameter, as the USD loader does for the attribute: such a shape is an error in the scene, not
something to draw. A shape float32 cannot trace (a non-finite transform, bounds past ``interface.MAX_EXTENT``
such as a sphere of radius 1e20) is left out with a warning naming it; a singular transform (a zero scale)
has no area and is left out silently.

Two common cases skip the canonical frame (chosen at upload): a sphere under a similarity transform is
solved in world space from the ray's closest approach to its centre (ROUND_SPHERE), and a plane whose axes
map onto world axes is an axis-aligned rectangle (AXIS_RECT, one division).

Scenes hold few implicit shapes, so the shapes are tested linearly (no BVH), sorted by solver kind: the
funcs from ``make_shape_funcs`` compile one loop per kind the scene has, with that kind's solver inlined,
and no texture coordinates when the scene has no textures.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import warp as wp

from warp_ibl.geometry.hit import T_MISS, Hit, miss
from warp_ibl.scene.description import Scene, Shape
from warp_ibl.scene.errors import SceneError

from .interface import GeometryUpload, beyond_float32, left_out

KIND_IDS = {"sphere": 0, "cube": 1, "cylinder": 2, "cone": 3, "capsule": 4, "plane": 5}
# Solver kinds beyond the USD ones, picked at upload for the common cases, solved in world space without the
# canonical transform: a sphere under a similarity transform (translate, rotate, uniform scale) and a plane
# whose canonical axes map onto world axes (an axis-aligned rectangle, the usual floor).
ROUND_SPHERE = 6
AXIS_RECT = 7
SOLVER_KINDS = 8
# Entries this small (relative to the largest) count as zero when recognizing those transforms.
_AXIS_TOL = 1.0e-7

# Columns are the images of the canonical x, y, z axes in the shape's USD object frame (proper rotations).
# Spine shapes: canonical z -> the USD axis. Plane: canonical x -> width axis, y -> length axis, z -> normal
# (USD: width along x for axis Z/Y and along z for axis X; length along y for Z/X and along z for Y).
_SPINE_FRAMES = {
    "Z": np.eye(3),
    "X": np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]),  # x'->Y, y'->Z, z'->X
    "Y": np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]]),  # x'->Z, y'->X, z'->Y
}
_PLANE_FRAMES = {
    "Z": np.eye(3),
    "Y": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]),  # x'->X, y'->-Z, z'->Y
    "X": np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]),  # x'->-Z, y'->Y, z'->X
}

_INV_TWO_PI = 1.0 / (2.0 * math.pi)
_INV_PI = 1.0 / math.pi
# Directions this small (squared length) cannot define a ray.
_TINY = 1.0e-30


@wp.struct
class ShapesData:
    """Implicit shapes on the device, one row per shape, sorted by kind.

    A world point x maps into the shape's canonical frame as ``linear * (x - center)`` (``center`` is the
    canonical origin in world space; subtracting it first keeps float32 precise far from the origin);
    ``bounding_radius`` rejects rays that miss a shape before its transform; ``normal_to_world`` is the
    inverse transpose of the upper 3x3 of world_from_local (canonical normal -> world normal, unnormalized).
    ``params`` per kind: sphere (r), cube (half size), cylinder/cone/capsule (r, half height), plane
    (half width, half length); round sphere (world radius; ``normal_to_world`` is the identity), axis
    rectangle (world half width, half length, and the world axes of width and length as floats).
    """

    center: wp.array(dtype=wp.vec3)
    linear: wp.array(dtype=wp.mat33)
    bounding_radius: wp.array(dtype=float)  # world radius about ``center`` enclosing the shape
    normal_to_world: wp.array(dtype=wp.mat33)
    params: wp.array(dtype=wp.vec4)
    material: wp.array(dtype=wp.int32)
    kind_start: wp.array(dtype=wp.int32)  # sorted by solver kind: those of kind k are kind_start[k:k+2]


# ----------------------------------------------------------------------------------------------- host side


def _canonical_frame(shape: Shape) -> np.ndarray:
    axis = str(shape.axis).upper()
    if axis not in _SPINE_FRAMES:
        raise ValueError(f"shape {shape.name!r}: axis must be X, Y or Z, got {shape.axis!r}")
    frames = _PLANE_FRAMES if shape.kind == "plane" else _SPINE_FRAMES
    r = np.eye(4)
    r[:3, :3] = frames[axis]
    return r


# The size parameters each kind reads (USD attribute names).
SIZE_PARAMS = {
    "sphere": ("radius",),
    "cube": ("size",),
    "cylinder": ("radius", "height"),
    "cone": ("radius", "height"),
    "capsule": ("radius", "height"),
    "plane": ("width", "length"),
}


def _params(shape: Shape) -> tuple[float, float, float, float]:
    """The kind's numbers as ``ShapesData.params`` stores them; a size that is not a finite non-negative
    number raises SceneError naming the shape and the parameter (as the USD loader does for the attribute)."""
    k = shape.kind
    if k not in SIZE_PARAMS:
        raise ValueError(f"shape {shape.name!r}: unknown kind {k!r}")
    for name in SIZE_PARAMS[k]:
        v = float(getattr(shape, name))
        if not (math.isfinite(v) and v >= 0.0):
            raise SceneError(
                f"{k} {name} must be a finite non-negative number, got {v}", prim=shape.name or k, attribute=name
            )
    if k == "sphere":
        return (float(shape.radius), 0.0, 0.0, 0.0)
    if k == "cube":
        return (0.5 * float(shape.size), 0.0, 0.0, 0.0)
    if k in ("cylinder", "cone", "capsule"):
        return (float(shape.radius), 0.5 * float(shape.height), 0.0, 0.0)
    return (0.5 * float(shape.width), 0.5 * float(shape.length), 0.0, 0.0)


def _canonical_bounds(kind: str, p: tuple[float, float, float, float]) -> tuple[np.ndarray, np.ndarray]:
    """The shape's AABB in its canonical frame."""
    if kind == "sphere":
        h = np.array([p[0], p[0], p[0]])
    elif kind == "cube":
        h = np.array([p[0], p[0], p[0]])
    elif kind in ("cylinder", "cone"):
        h = np.array([p[0], p[0], p[1]])
    elif kind == "capsule":
        h = np.array([p[0], p[0], p[1] + p[0]])
    else:  # plane
        h = np.array([p[0], p[1], 0.0])
    return -h, h


def _world_from_canonical(shape: Shape) -> np.ndarray:
    m = np.asarray(shape.world_from_object, dtype=np.float64).reshape(4, 4)
    return m @ _canonical_frame(shape)


def _invertible(m: np.ndarray) -> bool:
    """False for singular or non-finite transforms (a zero scale: the shape has no area and is skipped)."""
    if not np.all(np.isfinite(m)):
        return False
    a = m[:3, :3]
    scale = np.max(np.abs(a))
    return bool(scale > 0.0 and abs(np.linalg.det(a / scale)) > 1.0e-12)


def shapes_bounds(shapes: list[Shape]) -> tuple[np.ndarray, np.ndarray]:
    """World AABB (lo, hi) of the drawn shapes, float64 (tight for spheres, else the transformed local box).

    Empty input gives lo = +inf, hi = -inf.
    """
    return _drawn_bounds(_renderable(shapes)[0])


def _shape_box(s: Shape, m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World AABB of one shape under world_from_canonical ``m``."""
    prm = _params(s)
    with np.errstate(over="ignore", invalid="ignore"):
        if s.kind == "sphere":
            # tight: the half extent of an affine image of a ball along world axis i is r * |row i of A|
            half = prm[0] * np.linalg.norm(m[:3, :3], axis=1)
            return m[:3, 3] - half, m[:3, 3] + half
        blo, bhi = _canonical_bounds(s.kind, prm)
        corners = np.array(
            [[x, y, z, 1.0] for x in (blo[0], bhi[0]) for y in (blo[1], bhi[1]) for z in (blo[2], bhi[2])]
        )
        w = (m @ corners.T).T[:, :3]
        return w.min(axis=0), w.max(axis=0)


def _drawn_bounds(drawn: list[tuple[Shape, np.ndarray, int]]) -> tuple[np.ndarray, np.ndarray]:
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    for s, m, _ in drawn:
        blo, bhi = _shape_box(s, m)
        lo = np.minimum(lo, blo)
        hi = np.maximum(hi, bhi)
    return lo, hi


def _axis_of(column: np.ndarray) -> int | None:
    """The world axis a column of a linear map points along, or None if it is not axis-aligned."""
    k = int(np.argmax(np.abs(column)))
    others = np.delete(np.abs(column), k)
    return k if np.all(others <= _AXIS_TOL * abs(column[k])) else None


def _solver_kind(shape: Shape, m: np.ndarray) -> int:
    """The solver a shape gets: ROUND_SPHERE / AXIS_RECT where the transform allows, else its USD kind."""
    a = m[:3, :3]
    if shape.kind == "sphere":
        gram = a.T @ a
        s2 = np.trace(gram) / 3.0
        if np.all(np.abs(gram - s2 * np.eye(3)) <= 1.0e-6 * s2):
            return ROUND_SPHERE
    if shape.kind == "plane":
        axes = [_axis_of(a[:, c]) for c in range(3)]
        if None not in axes and len(set(axes)) == 3:
            return AXIS_RECT
    return KIND_IDS[shape.kind]


def _renderable(shapes: list[Shape]) -> tuple[list[tuple[Shape, np.ndarray, int]], list[str]]:
    """(shape, world_from_canonical, solver kind) of the shapes that are drawn, sorted by solver kind (stably)
    as ``ShapesData`` stores them, and a warning for each shape left out because float32 cannot trace it
    (a non-finite transform, bounds past ``MAX_EXTENT``). A singular transform has no area: left out silently.
    """
    out, warnings = [], []
    for s in shapes:
        if s.kind not in KIND_IDS:
            raise ValueError(f"shape {s.name!r}: unknown kind {s.kind!r} (expected one of {sorted(KIND_IDS)})")
        m = _world_from_canonical(s)
        why = "its transform is not finite" if not np.all(np.isfinite(m)) else None
        if why is None and _invertible(m):
            why = beyond_float32(*_shape_box(s, m))
            if why is None:
                out.append((s, m, _solver_kind(s, m)))
        if why:
            warnings.append(f"shape {s.name or s.kind!r}: {why}; left out")
    return sorted(out, key=lambda smk: smk[2]), warnings


def shape_kinds(shapes: list[Shape]) -> tuple[int, ...]:
    """The solver kinds drawn in this scene, ascending: the specialization key of ``make_shape_funcs``."""
    return tuple(sorted({k for _, _, k in _renderable(shapes)[0]}))


def upload_shape_geometry(scene: Scene, device) -> GeometryUpload | None:
    """The scene's implicit shapes as a geometry kind (``geometry.interface``): one pass over them gives the
    device data, the bounds and the solver kinds the queries are specialized to; None if none is drawn."""
    drawn, warnings = _renderable(scene.shapes)
    if not drawn:
        return left_out("shapes", warnings)
    kinds = tuple(sorted({k for _, _, k in drawn}))
    with_uv = bool(scene.textures)
    intersect, occluded = shape_queries(kinds, with_uv)
    data = _pack(drawn, device)
    return GeometryUpload(
        "shapes", data, intersect, occluded, _drawn_bounds(drawn), (kinds, with_uv), warnings=warnings
    )


def upload_shapes(shapes: list[Shape], device=None) -> ShapesData:
    """Pack shapes into a ShapesData on ``device``, sorted by solver kind. Shapes with singular transforms are
    left out."""
    return _pack(_renderable(shapes)[0], device)


def _pack(drawn: list[tuple[Shape, np.ndarray, int]], device) -> ShapesData:
    kinds, centers, linears, radii, n_t_w, params, mats = [], [], [], [], [], [], []
    for s, m, kind in drawn:
        inv = np.linalg.inv(m)
        prm = _params(s)
        lo, hi = _canonical_bounds(s.kind, prm)
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        offsets = corners @ m[:3, :3].T  # box corners relative to the centre, in world units
        a = m[:3, :3]
        normal_map = inv[:3, :3].T  # (A^-1)^T: canonical normal -> world normal
        if kind == ROUND_SPHERE:
            prm = (prm[0] * float(np.sqrt(np.trace(a.T @ a) / 3.0)), 0.0, 0.0, 0.0)  # world radius
            normal_map = np.eye(3)  # its hits carry world normals
        elif kind == AXIS_RECT:
            # world half extents along the width and length axes, then those axes' indices (the normal's
            # axis is the third one)
            ax_w, ax_l = _axis_of(a[:, 0]), _axis_of(a[:, 1])
            prm = (prm[0] * abs(a[ax_w, 0]), prm[1] * abs(a[ax_l, 1]), float(ax_w), float(ax_l))
        kinds.append(kind)
        centers.append(m[:3, 3])
        linears.append(inv[:3, :3])
        # Padded so float32 rounding never rejects a true hit.
        radii.append(float(np.linalg.norm(offsets, axis=1).max()) * (1.0 + 1e-4) + 1e-6)
        n_t_w.append(normal_map)
        params.append(prm)
        mats.append(int(s.material))
    n = len(kinds)

    def device_array(values, dtype, shape, np_dtype=np.float32):
        return wp.array(np.array(values, dtype=np_dtype).reshape(n, *shape), dtype=dtype, device=device)

    data = ShapesData()
    data.center = device_array(centers, wp.vec3, (3,))
    data.linear = device_array(linears, wp.mat33, (3, 3))
    data.bounding_radius = device_array(radii, float, ())
    data.normal_to_world = device_array(n_t_w, wp.mat33, (3, 3))
    data.params = device_array(params, wp.vec4, (4,))
    data.material = device_array(mats, wp.int32, (), np.int32)
    starts = np.searchsorted(np.array(kinds, dtype=np.int64), np.arange(SOLVER_KINDS + 1), side="left")
    data.kind_start = wp.array(starts.astype(np.int32), dtype=wp.int32, device=device)
    return data


# ------------------------------------------------------------------------------------------- device side


@wp.struct
class LocalHit:
    """A candidate in the canonical frame: t, the unnormalized normal and the hit point (for the uv,
    which is computed once, for the nearest shape only: it needs atan2/asin)."""

    t: float
    normal: wp.vec3
    point: wp.vec3
    found: int


@wp.func
def local_hit(t: float, n: wp.vec3, p: wp.vec3) -> LocalHit:
    h = LocalHit()
    h.t = t
    h.normal = n
    h.point = p
    h.found = 1
    return h


@wp.func
def no_hit(t_hi: float) -> LocalHit:
    """The running best before any candidate: t = t_hi, found = 0."""
    h = LocalHit()
    h.t = t_hi
    h.normal = wp.vec3(0.0, 0.0, 1.0)
    h.point = wp.vec3(0.0, 0.0, 0.0)
    h.found = 0
    return h


@wp.func
def quadratic_roots(a: float, b: float, c: float) -> wp.vec2:
    """Real roots (ascending) of a t^2 + 2 b t + c = 0 in the stable form; T_MISS where none.

    q = -(b + sign(b) sqrt(b^2 - ac)) avoids subtracting nearly equal numbers; the roots are q/a and c/q,
    so a = 0 (a linear equation) gives its one root c/q without dividing by zero.
    """
    disc = b * b - a * c
    r0 = T_MISS
    r1 = T_MISS
    if disc >= 0.0:
        sq = wp.sqrt(disc)
        q = -(b + wp.where(b >= 0.0, sq, -sq))
        if a != 0.0:
            r0 = q / a
        if q != 0.0:
            r1 = c / q
    return wp.vec2(wp.min(r0, r1), wp.max(r0, r1))


@wp.func
def azimuth_u(x: float, y: float) -> float:
    """Azimuth of (x, y) mapped to [0, 1]."""
    return 0.5 + wp.atan2(y, x) * _INV_TWO_PI


@wp.func
def disk_uv(p: wp.vec3, r: float) -> wp.vec2:
    s = 0.5 / wp.max(r, 1.0e-30)
    return wp.vec2(0.5 + p[0] * s, 0.5 + p[1] * s)


@wp.func
def hit_sphere_at(o: wp.vec3, d: wp.vec3, center: wp.vec3, r: float) -> wp.vec2:
    """Both roots of |o + t d - center| = r (ascending), T_MISS where none."""
    oc = o - center
    return quadratic_roots(wp.dot(d, d), wp.dot(oc, d), wp.dot(oc, oc) - r * r)


@wp.func
def intersect_sphere(o: wp.vec3, d: wp.vec3, prm: wp.vec4, t_lo: float, t_hi: float) -> LocalHit:
    """Sphere of radius prm[0] at the origin; uv: u = azimuth about +y (from +z towards +x), v = latitude."""
    best = no_hit(t_hi)
    r = prm[0]
    roots = hit_sphere_at(o, d, wp.vec3(0.0, 0.0, 0.0), r)
    for k in range(2):
        t = roots[k]
        if t > t_lo and t < best.t:
            p = o + t * d
            best = local_hit(t, p, p)
    return best


@wp.func
def intersect_cube(o: wp.vec3, d: wp.vec3, prm: wp.vec4, t_lo: float, t_hi: float) -> LocalHit:
    """Axis-aligned cube of half size prm[0] (slab method); uv: planar on each face."""
    best = no_hit(t_hi)
    b = prm[0]
    t_near = -T_MISS
    t_far = T_MISS
    ax_near = int(0)
    ax_far = int(0)
    inside = bool(True)
    for i in range(3):
        if d[i] != 0.0:
            inv = 1.0 / d[i]
            t0 = (-b - o[i]) * inv
            t1 = (b - o[i]) * inv
            lo = wp.min(t0, t1)
            hi = wp.max(t0, t1)
            if lo > t_near:
                t_near = lo
                ax_near = i
            if hi < t_far:
                t_far = hi
                ax_far = i
        elif wp.abs(o[i]) > b:
            inside = False  # parallel to this slab and outside it
    if inside and t_near <= t_far:
        t = t_near
        ax = ax_near
        s = float(-1.0)  # entering: the face looks against the ray
        if not (t_near > t_lo):
            t = t_far
            ax = ax_far
            s = 1.0  # leaving from inside: the face looks along the ray
        if t > t_lo and t < t_hi:
            n = wp.vec3(0.0, 0.0, 0.0)
            n[ax] = wp.where(d[ax] >= 0.0, s, -s)
            best = local_hit(t, n, o + t * d)
    return best


@wp.func
def intersect_tube(best: LocalHit, o: wp.vec3, d: wp.vec3, r: float, hh: float, t_lo: float) -> LocalHit:
    """The side of a z-aligned cylinder of radius r for |z| <= hh."""
    roots = quadratic_roots(d[0] * d[0] + d[1] * d[1], o[0] * d[0] + o[1] * d[1], o[0] * o[0] + o[1] * o[1] - r * r)
    for k in range(2):
        t = roots[k]
        if t > t_lo and t < best.t:
            p = o + t * d
            if wp.abs(p[2]) <= hh:
                best = local_hit(t, wp.vec3(p[0], p[1], 0.0), p)
    return best


@wp.func
def intersect_cap(best: LocalHit, o: wp.vec3, d: wp.vec3, z: float, nz: float, r: float, t_lo: float) -> LocalHit:
    """The disk of radius r in the plane z, facing nz (+1 or -1)."""
    if d[2] != 0.0:
        t = (z - o[2]) / d[2]
        if t > t_lo and t < best.t:
            p = o + t * d
            if p[0] * p[0] + p[1] * p[1] <= r * r:
                best = local_hit(t, wp.vec3(0.0, 0.0, nz), p)
    return best


@wp.func
def intersect_cylinder(o: wp.vec3, d: wp.vec3, prm: wp.vec4, t_lo: float, t_hi: float) -> LocalHit:
    """Capped cylinder: radius prm[0], z in [-prm[1], prm[1]]. uv: (azimuth, height) on the side, planar caps."""
    best = no_hit(t_hi)
    r = prm[0]
    hh = prm[1]
    best = intersect_tube(best, o, d, r, hh, t_lo)
    best = intersect_cap(best, o, d, hh, 1.0, r, t_lo)
    best = intersect_cap(best, o, d, -hh, -1.0, r, t_lo)
    return best


@wp.func
def intersect_cone(o: wp.vec3, d: wp.vec3, prm: wp.vec4, t_lo: float, t_hi: float) -> LocalHit:
    """USD cone: apex at z = +hh, base disk of radius r at z = -hh (hh = prm[1], r = prm[0]).

    Side: x^2 + y^2 = k^2 (hh - z)^2 with k = r / (2 hh), restricted to |z| <= hh (which drops the mirrored
    nappe above the apex). Its gradient (x, y, k^2 (hh - z)) is the outward normal; it vanishes only at the
    apex, where the world-space normalization falls back to the axis.
    """
    best = no_hit(t_hi)
    r = prm[0]
    hh = prm[1]
    if hh > 0.0:
        k2 = (r / (2.0 * hh)) * (r / (2.0 * hh))
        w = hh - o[2]  # distance below the apex along the axis
        a = d[0] * d[0] + d[1] * d[1] - k2 * d[2] * d[2]
        b = o[0] * d[0] + o[1] * d[1] + k2 * w * d[2]
        c = o[0] * o[0] + o[1] * o[1] - k2 * w * w
        roots = quadratic_roots(a, b, c)
        for i in range(2):
            t = roots[i]
            if t > t_lo and t < best.t:
                p = o + t * d
                if wp.abs(p[2]) <= hh:
                    n = wp.vec3(p[0], p[1], k2 * (hh - p[2]))
                    best = local_hit(t, n, p)
    best = intersect_cap(best, o, d, -hh, -1.0, r, t_lo)
    return best


@wp.func
def intersect_capsule(o: wp.vec3, d: wp.vec3, prm: wp.vec4, t_lo: float, t_hi: float) -> LocalHit:
    """Capsule: a cylinder (radius r = prm[0], |z| <= hh = prm[1]) closed by hemispheres centred at z = +-hh.

    uv: u = azimuth, v runs from the bottom pole (0) to the top pole (1) along the axis.
    """
    best = no_hit(t_hi)
    r = prm[0]
    hh = prm[1]
    best = intersect_tube(best, o, d, r, hh, t_lo)
    for s in range(2):
        sz = wp.where(s == 0, hh, -hh)
        c = wp.vec3(0.0, 0.0, sz)
        roots = hit_sphere_at(o, d, c, r)
        for i in range(2):
            t = roots[i]
            if t > t_lo and t < best.t:
                p = o + t * d
                # only the hemisphere beyond the cylinder part belongs to the surface
                if (s == 0 and p[2] >= hh) or (s == 1 and p[2] <= -hh):
                    best = local_hit(t, p - c, p)
    return best


@wp.func
def intersect_plane(o: wp.vec3, d: wp.vec3, prm: wp.vec4, t_lo: float, t_hi: float) -> LocalHit:
    """Rectangle |x| <= prm[0], |y| <= prm[1] in z = 0 with normal +z, hit from both sides; planar uv."""
    best = no_hit(t_hi)
    if d[2] != 0.0:
        t = -o[2] / d[2]
        if t > t_lo and t < t_hi:
            p = o + t * d
            if wp.abs(p[0]) <= prm[0] and wp.abs(p[1]) <= prm[1]:
                best = local_hit(t, wp.vec3(0.0, 0.0, 1.0), p)
    return best


@wp.func
def sphere_uv(p: wp.vec3, n: wp.vec3, prm: wp.vec4) -> wp.vec2:
    """u = azimuth about +y (from +z towards +x), v = latitude."""
    rr = wp.max(wp.length(p), 1.0e-30)
    return wp.vec2(0.5 + wp.atan2(p[0], p[2]) * _INV_TWO_PI, 0.5 + wp.asin(wp.clamp(p[1] / rr, -1.0, 1.0)) * _INV_PI)


@wp.func
def cube_uv(p: wp.vec3, n: wp.vec3, prm: wp.vec4) -> wp.vec2:
    """Planar on each face (the normal n picks the face)."""
    ax = int(0)
    if wp.abs(n[1]) > wp.abs(n[ax]):
        ax = 1
    if wp.abs(n[2]) > wp.abs(n[ax]):
        ax = 2
    inv2b = 0.5 / wp.max(prm[0], 1.0e-30)
    return wp.vec2(0.5 + p[(ax + 1) % 3] * inv2b, 0.5 + p[(ax + 2) % 3] * inv2b)


@wp.func
def plane_uv(p: wp.vec3, n: wp.vec3, prm: wp.vec4) -> wp.vec2:
    return wp.vec2(0.5 + 0.5 * p[0] / wp.max(prm[0], 1.0e-30), 0.5 + 0.5 * p[1] / wp.max(prm[1], 1.0e-30))


@wp.func
def capped_uv(p: wp.vec3, n: wp.vec3, prm: wp.vec4) -> wp.vec2:
    """Cylinder and cone: (azimuth, height) on the side, planar on the caps (a cap's normal is +-z)."""
    if n[0] == 0.0 and n[1] == 0.0:
        return disk_uv(p, prm[0])
    return wp.vec2(azimuth_u(p[0], p[1]), 0.5 + p[2] * 0.5 / wp.max(prm[1], 1.0e-30))


@wp.func
def capsule_uv(p: wp.vec3, n: wp.vec3, prm: wp.vec4) -> wp.vec2:
    """u = azimuth, v from the bottom pole (0) to the top pole (1) along the axis."""
    return wp.vec2(azimuth_u(p[0], p[1]), 0.5 + p[2] * 0.5 / wp.max(prm[1] + prm[0], 1.0e-30))


@wp.func
def round_sphere_uv(p_world: wp.vec3, lin: wp.mat33, prm: wp.vec4) -> wp.vec2:
    """A round sphere's hit point is a world offset from its centre: the canonical point is lin times it."""
    return sphere_uv(lin * p_world, wp.vec3(0.0), prm)


@wp.func
def axis_rect_uv(p_world: wp.vec3, lin: wp.mat33, prm: wp.vec4) -> wp.vec2:
    """The canonical plane uv, 0.5 + 0.5 p_canonical / half extent, from the world offset: on an axis-aligned
    map that is the offset along the width (length) axis over the world half extent, signed like lin."""
    a_w = int(prm[2])
    a_l = int(prm[3])
    u = 0.5 + 0.5 * wp.sign(lin[0, a_w]) * p_world[a_w] / wp.max(prm[0], 1.0e-30)
    v = 0.5 + 0.5 * wp.sign(lin[1, a_l]) * p_world[a_l] / wp.max(prm[1], 1.0e-30)
    return wp.vec2(u, v)


# Per USD kind id: the canonical-frame solver and the texture coordinates of its hits.
SOLVERS = (intersect_sphere, intersect_cube, intersect_cylinder, intersect_cone, intersect_capsule, intersect_plane)
UV_FUNCS = (sphere_uv, cube_uv, capped_uv, capped_uv, capsule_uv, plane_uv)
ALL_KINDS = tuple(range(SOLVER_KINDS))


@wp.func
def round_sphere_one(data: ShapesData, i: int, ro: wp.vec3, rd: wp.vec3, t_max: float) -> LocalHit:
    """A sphere under a similarity transform, in world space (radius params[0] about center): the roots
    come from the ray's closest approach to the centre, which stays precise for grazing rays; from over
    1e3 radii away that approach is computed in float64. The hit carries the world offset and normal."""
    h = no_hit(T_MISS)
    r = data.params[i][0]
    oc = ro - data.center[i]
    rr = wp.max(wp.dot(rd, rd), _TINY)
    t_c = -wp.dot(oc, rd) / rr
    closest = oc + t_c * rd
    if wp.dot(oc, oc) > 1.0e6 * r * r:
        oc64 = wp.vec3d(ro) - wp.vec3d(data.center[i])
        rd64 = wp.vec3d(rd)
        t_c64 = -wp.dot(oc64, rd64) / wp.float64(rr)
        closest = wp.vec3(oc64 + t_c64 * rd64)
        t_c = float(t_c64)
    disc = r * r - wp.dot(closest, closest)
    if disc >= 0.0:
        half = wp.sqrt(disc / rr)
        t = t_c - half
        if not (t > 0.0 and t < t_max):
            t = t_c + half  # the near root is behind the origin (or beyond t_max): the origin is inside
        if t > 0.0 and t < t_max:
            p = oc + t * rd
            h = local_hit(t, p, p)
    return h


@wp.func
def axis_rect_one(data: ShapesData, i: int, ro: wp.vec3, rd: wp.vec3, t_max: float) -> LocalHit:
    """An axis-aligned rectangle: the plane x[a] = center[a] with half extents params[0] (along axis
    params[2]) and params[1] (along axis params[3]); a is the remaining axis. Hit from both sides; the
    normal is the canonical +z (normal_to_world maps it), the point the world offset from the centre."""
    h = no_hit(T_MISS)
    prm = data.params[i]
    a_w = int(prm[2])
    a_l = int(prm[3])
    a = 3 - a_w - a_l
    if rd[a] != 0.0:
        oc = ro - data.center[i]
        t = -oc[a] / rd[a]
        if t > 0.0 and t < t_max:
            p = oc + t * rd
            if wp.abs(p[a_w]) <= prm[0] and wp.abs(p[a_l]) <= prm[1]:
                h = local_hit(t, wp.vec3(0.0, 0.0, 1.0), p)
    return h


@functools.cache
def _intersect_one_for(kind: int):
    """``intersect_one(data, i, ro, rd, t_max)`` for shapes of one solver kind (its solver compiled in)."""
    if kind == ROUND_SPHERE:
        return round_sphere_one
    if kind == AXIS_RECT:
        return axis_rect_one
    solve = SOLVERS[kind]

    @wp.func
    def intersect_one(data: ShapesData, i: int, ro: wp.vec3, rd: wp.vec3, t_max: float) -> LocalHit:
        """Shape i in its canonical frame; returns t in the world ray's units (T_MISS when missed).

        The origin is first slid along the ray to its closest approach to the shape's centre (t_shift), so
        the solvers see O(shape size) coordinates; candidates then have to lie in (-t_shift, t_max - t_shift).
        The ray origin is taken relative to the shape's centre before the linear map: the difference of two
        far-away float32 points is nearly exact. Rays from far away (over 1e3 canonical units) redo this in
        float64, where the slide cancels two terms the size of the distance; near rays stay in float32 (a
        float64 prologue on every test doubled the cost of the shape loop).
        """
        h = no_hit(T_MISS)
        # Reject rays that miss the world bounding sphere, before any transform: most rays miss most shapes.
        # Written with the closest-approach point (not |oc|^2 - r^2, which cancels far from the origin) and
        # padded by float32 rounding of that point, so a true hit is never rejected.
        oc = ro - data.center[i]
        rr = wp.dot(rd, rd)
        b = wp.dot(oc, rd)
        t_c = -b / wp.max(rr, _TINY)
        closest = oc + t_c * rd
        big_r = data.bounding_radius[i] + 4.0e-7 * (wp.abs(oc[0]) + wp.abs(oc[1]) + wp.abs(oc[2]))
        gap = big_r * big_r - wp.dot(closest, closest)
        if wp.dot(oc, oc) > big_r * big_r:  # the origin is outside the bounding sphere
            if b >= 0.0 or gap < 0.0:
                return h  # moving away from it, or passing it by
            if t_c - wp.sqrt(gap / wp.max(rr, _TINY)) > t_max:
                return h  # it begins beyond t_max
        lin = data.linear[i]
        o = lin * oc
        d = lin * rd
        dd = wp.dot(d, d)
        if dd > _TINY:
            # The slide cancels: |o| and |t_shift d| are both ~ the distance to the shape. Near the shape
            # float32 is plenty; beyond 1e3 of its canonical size the slide runs in float64, from the exact
            # float64 difference ro - center.
            t_shift = -wp.dot(o, d) / dd
            o_s = o + t_shift * d
            if wp.dot(o, o) > 1.0e6:
                o64 = wp.mat33d(lin) * (wp.vec3d(ro) - wp.vec3d(data.center[i]))
                d64 = wp.vec3d(d)
                t_shift64 = -wp.dot(o64, d64) / wp.float64(dd)
                o_s = wp.vec3(o64 + t_shift64 * d64)
                t_shift = float(t_shift64)
            h = solve(o_s, d, data.params[i], -t_shift, t_max - t_shift)
            t = h.t + t_shift
            # re-check in the caller's units: the shift's rounding must not let t reach 0 or t_max
            if h.found == 0 or not (t > 0.0 and t < t_max):
                t = T_MISS
            h.t = t
        return h

    return intersect_one


@wp.func
def normal_to_world_safe(nm: wp.mat33, n: wp.vec3, fallback: wp.vec3) -> wp.vec3:
    """Unit world normal from a canonical-frame normal; ``fallback`` where it has no direction (cone apex)."""
    w = nm * n
    len2 = wp.dot(w, w)
    if len2 > 1.0e-30 and len2 < 1.0e30:
        return w / wp.sqrt(len2)
    w2 = nm * fallback
    len2 = wp.dot(w2, w2)
    if len2 > 1.0e-30 and len2 < 1.0e30:
        return w2 / wp.sqrt(len2)
    return wp.vec3(0.0, 1.0, 0.0)


@wp.struct
class ShapeBest:
    """The running nearest hit of the shape loops: t, the shape's index and kind, and its local hit."""

    t: float
    index: int
    kind: int
    local: LocalHit


# The specialized loops are chains of closures, one link per kind the scene has, each capturing its kind id
# and solver directly: Warp hashes captured ints and funcs into the kernel's cache key. (A ``wp.static`` of
# an unrolled loop's variable, the obvious alternative, is left out of that key in Warp 1.19, so scenes
# with different kinds would share a cached kernel.)


@functools.cache
def _nearest_chain(kinds: tuple[int, ...]):
    """``nearest(data, ro, rd, best) -> ShapeBest`` over the shapes of these kinds."""
    if not kinds:

        @wp.func
        def nearest_none(data: ShapesData, ro: wp.vec3, rd: wp.vec3, best: ShapeBest) -> ShapeBest:
            return best

        return nearest_none
    kind = kinds[0]
    intersect_one = _intersect_one_for(kind)
    rest = _nearest_chain(kinds[1:])

    @wp.func
    def nearest(data: ShapesData, ro: wp.vec3, rd: wp.vec3, best: ShapeBest) -> ShapeBest:
        for i in range(data.kind_start[kind], data.kind_start[kind + 1]):
            h = intersect_one(data, i, ro, rd, best.t)
            if h.t < best.t:  # NaN never passes
                best.t = h.t
                best.index = i
                best.kind = kind
                best.local = h
        return rest(data, ro, rd, best)

    return nearest


@functools.cache
def _occluded_chain(kinds: tuple[int, ...]):
    """``occluded(data, ro, rd, t_max) -> bool`` over the shapes of these kinds."""
    if not kinds:

        @wp.func
        def occluded_none(data: ShapesData, ro: wp.vec3, rd: wp.vec3, t_max: float) -> bool:
            return False

        return occluded_none
    kind = kinds[0]
    intersect_one = _intersect_one_for(kind)
    rest = _occluded_chain(kinds[1:])

    @wp.func
    def occluded(data: ShapesData, ro: wp.vec3, rd: wp.vec3, t_max: float) -> bool:
        for i in range(data.kind_start[kind], data.kind_start[kind + 1]):
            h = intersect_one(data, i, ro, rd, t_max)
            if h.t < t_max:
                return True
        return rest(data, ro, rd, t_max)

    return occluded


@functools.cache
def _uv_chain(kinds: tuple[int, ...]):
    """``uv(data, best) -> vec2``: the texture coordinates of the best hit, by its solver kind."""
    if not kinds:

        @wp.func
        def uv_none(data: ShapesData, best: ShapeBest) -> wp.vec2:
            return wp.vec2(0.0, 0.0)

        return uv_none
    kind = kinds[0]
    rest = _uv_chain(kinds[1:])
    if kind >= len(UV_FUNCS):
        world_uv = round_sphere_uv if kind == ROUND_SPHERE else axis_rect_uv

        @wp.func
        def uv_world(data: ShapesData, best: ShapeBest) -> wp.vec2:
            if best.kind == kind:
                return world_uv(best.local.point, data.linear[best.index], data.params[best.index])
            return rest(data, best)

        return uv_world
    uv_of_kind = UV_FUNCS[kind]

    @wp.func
    def uv(data: ShapesData, best: ShapeBest) -> wp.vec2:
        if best.kind == kind:
            return uv_of_kind(best.local.point, best.local.normal, data.params[best.index])
        return rest(data, best)

    return uv


@functools.cache
def make_shape_funcs(kinds: tuple[int, ...] = ALL_KINDS, with_uv: bool = True):
    """``(intersect, occluded)`` funcs for scenes whose shapes are of these solver kinds only.

    Each kind's loop runs over its slice of the kind-sorted arrays with its own solver compiled in (no
    per-shape dispatch); ``with_uv=False`` leaves out the texture coordinates (atan2/asin per hit) for
    scenes without textures. ``intersect(data, ro, rd, t_max) -> Hit`` is the nearest hit with
    0 < t < t_max (miss() otherwise); ``occluded(data, ro, rd, t_max) -> bool`` stops at the first.
    """
    kinds = tuple(sorted(set(kinds)))
    nearest = _nearest_chain(kinds)
    uv = _uv_chain(kinds if with_uv else ())

    @wp.func
    def intersect(data: ShapesData, ro: wp.vec3, rd: wp.vec3, t_max: float) -> Hit:
        start = ShapeBest()
        start.t = t_max
        start.index = -1
        start.kind = -1
        start.local = no_hit(t_max)
        best = nearest(data, ro, rd, start)
        hit = miss()
        if best.index >= 0:
            i = best.index
            n = normal_to_world_safe(data.normal_to_world[i], best.local.normal, wp.vec3(0.0, 0.0, 1.0))
            hit.t = best.t
            hit.normal = n
            hit.geo_normal = n
            hit.uv = uv(data, best)
            hit.material = data.material[i]
        return hit

    return intersect, _occluded_chain(kinds)


@functools.cache
def shape_queries(kinds: tuple[int, ...], with_uv: bool):
    """``make_shape_funcs`` in the geometry interface's signature ``(data, ro, rd, t_max, cone)``."""
    intersect, occluded = make_shape_funcs(kinds, with_uv)

    @wp.func
    def shapes_intersect(data: ShapesData, ro: wp.vec3, rd: wp.vec3, t_max: float, cone: float) -> Hit:
        return intersect(data, ro, rd, t_max)

    @wp.func
    def shapes_occluded(data: ShapesData, ro: wp.vec3, rd: wp.vec3, t_max: float, cone: float) -> bool:
        return occluded(data, ro, rd, t_max)

    return shapes_intersect, shapes_occluded


# Every kind, with texture coordinates: for tests and tools that take any ShapesData.
intersect_shapes, occluded_shapes = make_shape_funcs()
