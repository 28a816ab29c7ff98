"""Triangle meshes on Warp's BVHs: one baked world-space mesh plus a two-level BVH for instanced meshes.

- Every mesh placed fewer than ``instance_threshold`` times (default: placed once) is transformed to world
  space and baked, together with all other such placements, into one ``wp.Mesh``: most scenes trace a
  single BVH.
- A mesh placed at least ``instance_threshold`` times (instancing, PointInstancer) is kept once in object
  space. A top-level ``wp.Bvh`` over the instances' world AABBs finds candidate instances; the ray is moved
  into each one's object space with its inverse transform (direction not renormalized, so t is the same in
  both spaces and the object-space query's max_t is the current nearest world t) and traced with
  ``mesh_query_ray``.

On the CPU the triangles are traced through this project's 4-wide BVH (``mesh_bvh``: SoA child boxes tested four at
a time, triangles copied in leaf order, Warp's watertight test; ~2x the rays/s of ``mesh_query_ray``, same hits): one
``TriangleBvhData`` holds the baked mesh's BVH (bases 0, 0) followed by the instanced meshes' (``inst_bvh_base``).
Other devices trace ``wp.Mesh`` (``world_mesh``, ``inst_mesh``).

Shading data lives per point or per triangle corner, as ``TriangleMesh`` stores it: the baked mesh keeps normals
and uvs per point when every baked mesh has them so (``vertex_shading``, read through the corners' point indices),
the instanced meshes per corner; they are interpolated with Warp's barycentrics (p = u p0 + v p1 + (1 - u - v) p2).
Geometric normals are precomputed per triangle in float64 from the winding (a zero-area triangle falls back to its
mean corner normal, then to +y), so no hit ever carries a NaN normal; a zero-length interpolated shading normal
falls back to the geometric one.
A mirroring transform (det < 0) is baked with reversed winding, so the baked geometric normal is the
inverse-transposed object normal, exactly as on the instanced path.

Large triangles: Warp's float32 test of a ray starting on a triangle errs by ~EPS32 times the triangle's size,
so from a quad of size 1e4 near the origin (a floor under a unit scene) about a third of the rays leaving it
hit it again (``offset_origin`` moves them 1e-4 off): 20% darker, black pixels at 1e7. Baked triangles for
which that error can exceed the offset (``_needs_float64``) are kept out of the ``wp.Mesh`` and traced in
float64 (``big_triangle_hit``: exact side of the origin, t to float64 precision) through a BVH of their own;
instanced placements that may have such triangles are baked. Scenes without them compile none of this code.

Placements that float32 cannot trace (a non-finite transform, bounds past ``interface.MAX_EXTENT``) and
triangles with non-finite points are left out with a warning naming the mesh (``MeshGeometry.warnings``).

``wp.Mesh`` / ``wp.Bvh`` must be built on the main thread (Warp), launches may come from worker threads.
Warp's queries have no t_min (any t >= 0 counts): callers offset secondary origins (``offset_origin``).
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
from dataclasses import dataclass, field

import numpy as np
import warp as wp

from warp_ibl.geometry.hit import OFFSET_ABS, OFFSET_REL, Hit, miss
from warp_ibl.scene.description import Scene, TriangleMesh

from .interface import GeometryUpload, box_reach, left_out, reach_problem
from .mesh_bvh import TriangleBvh, TriangleBvhData, TriangleHit, bvh_any, bvh_closest, combine

# float32's unit roundoff.
EPS32 = 2.0**-24
# Warp's watertight float32 ray/triangle test, from an origin on (or just off) a triangle of longest edge D,
# misjudges the side of the origin when the offset is below ~0.2 EPS32 D (measured on quads at the origin:
# offset_origin's 1e-4 first fails at D ~ 8e3). Triangles where WARP_TEST_ERROR EPS32 D exceeds the offset
# (a margin of 10) are traced in float64: at the origin, those with D > ~800.
WARP_TEST_ERROR = 2.0
# Slack on the box-diagonal bound of any edge (float32 rounding of the edges that ``_edge_blocks`` measures).
BOUND_MARGIN = 1.01
# Triangles per block where host arrays are computed a block at a time (bounds the float64 temporaries).
BLOCK = 1 << 18
# Trace meshes through ``mesh_bvh`` on CPU devices (False: wp.Mesh everywhere; scripts/bench_rays.py compares both).
WIDE_BVH_ON_CPU = True


@wp.struct
class MeshesData:
    """Device-side mesh geometry. ``world_*`` is the baked mesh; ``inst_*`` / ``obj_*`` the instanced level.

    Per-triangle arrays of the instanced meshes are concatenated; ``inst_tri_offset[i]`` is where the
    triangles of instance i's mesh start (its corners start at 3x that). ``obj_material`` keeps -1 for
    "use the instance's material"; ``world_material`` is already resolved.
    """

    world_mesh: wp.uint64
    world_geo_normal: wp.array(dtype=wp.vec3)  # (T,) unit
    world_normal: wp.array(dtype=wp.vec3)  # (3T,) unit or zero (zero -> geometric normal); (V,) per vertex
    world_uv: wp.array(dtype=wp.vec2)  # (3T,); (V,) per vertex
    # with per-vertex normals and uvs (``vertex_shading``): each corner's vertex (3T,), else unused
    world_corner: wp.array(dtype=wp.int32)
    world_material: wp.array(dtype=wp.int32)  # (T,)
    world_tangent: wp.array(dtype=wp.vec4)  # (T,) dp/du and handedness (Hit.tangent), where a normal map needs it

    # Baked triangles too large for Warp's float32 test (faces big_first.. of the world arrays), in float64:
    # 4 rows each (a corner, the two edges from it, their cross product), and a BVH over their boxes. (One
    # array: the kernels copy this struct, and every field costs in scenes without meshes too.)
    big_bvh: wp.uint64
    big_first: int
    big_tri: wp.array(dtype=wp.vec3d)

    inst_bvh: wp.uint64
    inst_mesh: wp.array(dtype=wp.uint64)  # (I,) object-space wp.Mesh id
    inst_local_from_world: wp.array(dtype=wp.mat44)  # (I,)
    inst_normal_to_world: wp.array(dtype=wp.mat33)  # (I,) inverse transpose of world_from_object's 3x3
    inst_material: wp.array(dtype=wp.int32)  # (I,)
    inst_tri_offset: wp.array(dtype=wp.int32)  # (I,)
    obj_geo_normal: wp.array(dtype=wp.vec3)  # object space
    obj_normal: wp.array(dtype=wp.vec3)
    obj_uv: wp.array(dtype=wp.vec2)
    obj_material: wp.array(dtype=wp.int32)
    obj_tangent: wp.array(dtype=wp.vec4)  # object space, where a normal map needs it
    inst_tangent_to_world: wp.array(dtype=wp.mat33)  # (I,) world_from_object's 3x3 over its largest entry

    # CPU: the 4-wide BVHs (world mesh first, at bases 0, 0) and each instance's mesh's (node, leaf) bases in it
    bvh: TriangleBvhData
    inst_bvh_base: wp.array(dtype=wp.vec2i)  # (I,)


@dataclass
class MeshGeometry:
    """What the renderer needs from the meshes: device data, the specialized query funcs and the bounds."""

    data: MeshesData
    intersect: object  # wp.func (data: MeshesData, ro, rd, t_max) -> Hit
    occluded: object  # wp.func (data: MeshesData, ro, rd, t_max) -> bool
    bounds: tuple[np.ndarray, np.ndarray]  # world (lo, hi), float64; lo = +inf, hi = -inf when empty
    has_world_mesh: bool
    has_instances: bool
    has_big_triangles: bool = False
    has_tangents: bool = False  # hits carry tangents (the scene has a normal map)
    wide_bvh: bool = False  # traced through ``mesh_bvh`` (CPU) rather than wp.Mesh
    vertex_shading: bool = False  # the baked mesh's normals and uvs are stored per vertex (``world_corner``)
    num_world_triangles: int = 0  # in the baked wp.Mesh
    num_big_triangles: int = 0  # baked, traced in float64
    num_instances: int = 0
    # Warp objects the ids in ``data`` point to: they must outlive every launch.
    keep_alive: list = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)  # placements and triangles left out, one line each
    structures: _Structures | None = None  # the BVHs by role, which the next frame's build refits

    @property
    def flags(self) -> tuple[bool, bool, bool, bool, bool, bool]:
        """``make_mesh_funcs``' specialization: (has_world_mesh, has_instances, has_big_triangles, has_tangents,
        wide_bvh, vertex_shading)."""
        return (
            self.has_world_mesh,
            self.has_instances,
            self.has_big_triangles,
            self.has_tangents,
            self.wide_bvh,
            self.vertex_shading,
        )

    @property
    def drawn(self) -> bool:
        return any(self.flags[:3])


# ----------------------------------------------------------------------------------------------- host side


def _unit_rows(v: np.ndarray) -> np.ndarray:
    """Normalize rows (float64); zero, tiny or non-finite rows become 0."""
    v = np.where(np.isfinite(v), v, 0.0)
    n = np.linalg.norm(v, axis=1, keepdims=True)
    ok = n > 1.0e-20
    return np.where(ok, v / np.where(ok, n, 1.0), 0.0)


def _clean(mesh: TriangleMesh) -> dict:
    """Validated compact copies of the mesh's arrays (float32 / int32, computed in float64 where it matters) plus
    object-space winding normals ("gn").

    Normals and uvs ("cn", "uv") stay per vertex ("per_vertex") where the mesh stores both so (or has no uvs), or
    where every corner of each vertex has the same values (``_per_vertex``); else they are per corner. Triangles
    with non-finite vertices are dropped ("dropped" counts them), then vertices no triangle uses (so that the
    points give the bounds).
    """
    pts = np.asarray(mesh.points, dtype=np.float32).reshape(-1, 3)
    tri = np.asarray(mesh.triangles).reshape(-1, 3)
    n_tri = len(tri)
    if n_tri and (tri.min() < 0 or tri.max() >= len(pts)):
        raise ValueError(f"mesh {mesh.name!r}: triangle index out of range (0..{len(pts) - 1})")
    tri = tri.astype(np.int32, copy=False)
    per_vertex = mesh.normals_per_vertex and (mesh.uvs is None or mesh.uvs_per_vertex)
    rows, layout = (len(pts), "per vertex") if per_vertex else (3 * n_tri, "per corner")
    cn = np.asarray(mesh.normals if per_vertex else mesh.corner_normals).reshape(-1, 3)
    if len(cn) != rows:
        raise ValueError(f"mesh {mesh.name!r}: normals has {len(cn)} rows, expected {rows} ({layout})")
    if mesh.uvs is None:
        uv = np.zeros((rows, 2), np.float32)
    else:
        uv = np.asarray(mesh.uvs if per_vertex else mesh.corner_uvs, dtype=np.float32).reshape(-1, 2)
        if len(uv) != rows:
            raise ValueError(f"mesh {mesh.name!r}: uvs has {len(uv)} rows, expected {rows} ({layout})")
        uv = np.where(np.isfinite(uv), uv, np.float32(0.0))
    if mesh.triangle_materials is None:
        mat = np.full(n_tri, -1, dtype=np.int32)
    else:
        mat = np.asarray(mesh.triangle_materials).reshape(-1).astype(np.int32)
        if len(mat) != n_tri:
            raise ValueError(f"mesh {mesh.name!r}: triangle_materials has {len(mat)} rows, expected {n_tri}")
    keep = np.all(np.isfinite(pts), axis=1)[tri].all(axis=1) if n_tri else np.zeros(0, dtype=bool)
    if not keep.all():
        tri, mat = tri[keep], mat[keep]
        if not per_vertex:
            ck = np.repeat(keep, 3)
            cn, uv = cn[ck], uv[ck]
    cn = _unit_rows(cn).astype(np.float32)
    if not per_vertex:
        vn, vuv = _per_vertex(cn, tri.reshape(-1), len(pts)), _per_vertex(uv, tri.reshape(-1), len(pts))
        if vn is not None and vuv is not None:
            cn, uv, per_vertex = vn, vuv, True
    used = np.zeros(len(pts), dtype=bool)
    used[tri.reshape(-1)] = True
    if not used.all():
        used = np.flatnonzero(used)
        remap = np.full(len(pts), -1, dtype=np.int32)
        remap[used] = np.arange(len(used), dtype=np.int32)
        pts, tri = pts[used], remap[tri]
        if per_vertex:
            cn, uv = cn[used], uv[used]
    return {
        "points": pts,
        "tri": tri,
        "cn": cn,
        "uv": uv,
        "per_vertex": per_vertex,
        "mat": mat,
        "gn": _geo_normals(pts, tri, cn, per_vertex),
        "dropped": int(n_tri - len(tri)),
    }


def _longest_edge(c: dict) -> float:
    """A cleaned mesh's longest edge (computed once, when an instanced placement needs it)."""
    if "size" not in c:
        c["size"] = max(
            (float(np.sqrt(np.float64(e.max()))) for e, _, _ in _edge_blocks(c["points"], c["tri"])), default=0.0
        )
    return c["size"]


def _per_corner(c: dict, key: str) -> np.ndarray:
    """A cleaned mesh's normals ("cn") or uvs ("uv") per triangle corner."""
    return c[key][c["tri"].reshape(-1)] if c["per_vertex"] else c[key]


def _geo_normals(pts: np.ndarray, tri: np.ndarray, cn: np.ndarray, per_vertex: bool) -> np.ndarray:
    """Unit winding normals per triangle (float32, computed in float64 a block of triangles at a time); zero-area
    ones use their mean corner normal (``cn`` per vertex or per corner), then +y."""
    out = np.empty((len(tri), 3), np.float32)
    for s in range(0, len(tri), BLOCK):
        t = tri[s : s + BLOCK]
        p0 = pts[t[:, 0]].astype(np.float64)
        g = _unit_rows(np.cross(pts[t[:, 1]] - p0, pts[t[:, 2]] - p0))
        bad = ~np.any(g != 0.0, axis=1)
        if np.any(bad):
            corners = cn[t[bad]] if per_vertex else cn.reshape(-1, 3, 3)[s : s + BLOCK][bad]
            g[bad] = _unit_rows(corners.sum(axis=1))
            still = ~np.any(g != 0.0, axis=1)
            g[still] = (0.0, 1.0, 0.0)
        out[s : s + BLOCK] = g
    return out


def _tangents(v: np.ndarray, uv: np.ndarray, gn: np.ndarray) -> np.ndarray:
    """Per triangle (T, 4): unit dp/du from the uv layout (corners (T, 3, 3) points, (T, 3, 2) uvs, in Warp's
    corner order) and in w the handedness sign(dot(cross(gn, dp/du), dp/dv)); zero rows where the uvs are
    degenerate (the normal map is then not applied)."""
    v = np.asarray(v, dtype=np.float64).reshape(-1, 3, 3)
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 3, 2)
    e1, e2 = v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]
    d1, d2 = uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]
    det = d1[:, 0] * d2[:, 1] - d2[:, 0] * d1[:, 1]
    ok = np.abs(det) > 1.0e-20
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)[:, None]
    dpdu = (e1 * d2[:, 1:2] - e2 * d1[:, 1:2]) * inv
    dpdv = (e2 * d1[:, 0:1] - e1 * d2[:, 0:1]) * inv
    t = _unit_rows(dpdu)
    w = np.sign(np.einsum("ij,ij->i", np.cross(gn, t), dpdv))
    keep = ok & np.any(t != 0.0, axis=1) & (w != 0.0)
    return np.where(keep[:, None], np.concatenate([t, w[:, None]], axis=1), 0.0)


def _normal_matrix(a: np.ndarray) -> np.ndarray:
    """Inverse transpose of a 3x3, divided by its largest entry (a uniform factor: directions and blend
    weights are unchanged, and float32 stays in range for tiny or huge scales)."""
    if not abs(np.linalg.det(a)) > 1.0e-300:
        return np.eye(3)
    n = np.linalg.inv(a).T
    return n / np.max(np.abs(n))


def _transform_points(m: np.ndarray, p: np.ndarray) -> np.ndarray:
    return _times(p, m[:3, :3]) + m[:3, 3]


def _times(rows: np.ndarray, a: np.ndarray) -> np.ndarray:
    """``rows @ a.T`` in float64 (``np.dot`` of float64 operands: BLAS, where float32 rows times a float64 matrix
    take NumPy's generic loop, 4x slower)."""
    return np.dot(np.asarray(rows, dtype=np.float64), np.asarray(a, dtype=np.float64).T)


def _box_corners(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])


def _pad(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Grow boxes (3,) or (N, 3) a little so float32 rounding of the stored bounds never clips a triangle."""
    scale = np.maximum(np.abs(lo), np.abs(hi)).max(axis=-1) + (hi - lo).max(axis=-1)
    eps = (1.0e-6 * scale + 1.0e-30)[..., None]
    return lo - eps, hi + eps


def _offset_near(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """The smallest ``offset_origin`` offset anywhere in boxes (N, 3): it grows with max|p_i|, whose lower
    bound over a box is its largest per-axis distance from 0."""
    gap = np.where(lo > 0.0, lo, np.where(hi < 0.0, -hi, 0.0)).max(axis=-1)
    return OFFSET_ABS + OFFSET_REL * gap


def _per_vertex(corner_values: np.ndarray, corner_vertex: np.ndarray, n_vertices: int) -> np.ndarray | None:
    """Values (3T, k) given per triangle corner as (V, k) per vertex, when every corner of a vertex has the same
    value (vertex-interpolated normals and uvs, expanded by the loader); None otherwise."""
    out = np.zeros((n_vertices, corner_values.shape[1]), corner_values.dtype)
    out[corner_vertex] = corner_values
    return out if np.array_equal(out[corner_vertex], corner_values) else None


def _edge_blocks(pts: np.ndarray, tri: np.ndarray):
    """Per block of ``BLOCK`` triangles of float32 points: squared longest edge (float32, to its rounding) and box
    (exact, float64 (B, 3) lo and hi), computed a corner at a time (no (T, 3, 3) temporaries)."""
    for s in range(0, len(tri), BLOCK):
        t = tri[s : s + BLOCK]
        c = [pts[t[:, k]] for k in range(3)]
        lo = np.minimum(np.minimum(c[0], c[1]), c[2]).astype(np.float64)
        hi = np.maximum(np.maximum(c[0], c[1]), c[2]).astype(np.float64)
        size2 = np.zeros(len(t), np.float32)
        for i, j in ((0, 1), (1, 2), (2, 0)):
            d = c[j] - c[i]
            np.maximum(size2, np.einsum("ij,ij->i", d, d), out=size2)
        yield size2, lo, hi


def _big_triangles(pts: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """``_needs_float64`` per triangle (T,) of float32 points, a block at a time; none (without looking at each)
    when even an edge as long as the points' box diagonal would not need it anywhere (every offset is at least
    OFFSET_ABS)."""
    if len(pts):
        diagonal = np.linalg.norm(pts.max(axis=0).astype(np.float64) - pts.min(axis=0))
        if WARP_TEST_ERROR * EPS32 * diagonal * BOUND_MARGIN <= OFFSET_ABS:
            return np.zeros(len(tri), dtype=bool)
    blocks = [_needs_float64(np.sqrt(e.astype(np.float64)), lo, hi) for e, lo, hi in _edge_blocks(pts, tri)]
    return np.concatenate(blocks) if blocks else np.zeros(0, dtype=bool)


def _needs_float64(size: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Whether Warp's float32 test can misjudge the side of an offset origin on triangles of this longest edge
    inside these boxes: its error is ~ WARP_TEST_ERROR * EPS32 * size, compared with the offset there."""
    return WARP_TEST_ERROR * EPS32 * np.asarray(size) > _offset_near(lo, hi)


class _LeftOut:
    """Placements left out, one warning per mesh and reason however many placements share it."""

    def __init__(self, scene: Scene):
        self.scene = scene
        self.items: dict[tuple[int, bool], tuple[list[str], float]] = {}

    def add(self, mesh: int, name: str, reach: float | None) -> None:
        """``reach``: the placement's box_reach, None for a non-finite transform."""
        names, worst = self.items.get((mesh, reach is None), ([], 0.0))
        names.append(name)
        self.items[(mesh, reach is None)] = (names, worst if reach is None else max(worst, reach))

    def warnings(self) -> list[str]:
        out = []
        for (mesh, bad_transform), (names, reach) in self.items.items():
            reason = "its transform is not finite" if bad_transform else reach_problem(reach)
            what = f"mesh {self.scene.meshes[mesh].name!r}"
            if len(names) == 1:
                where = f"{what} placed as {names[0]!r}" if names[0] else what
            else:
                where = f"{len(names)} placements of {what} (the first {names[0]!r})"
            out.append(f"{where}: {reason}; left out")
        return out


def _vec_array(a: np.ndarray, dtype, device, width: int, np_dtype=np.float32):
    """A read-only device array of rows; on the CPU it shares the (contiguous) host array's memory."""
    a = np.ascontiguousarray(np.asarray(a, dtype=np_dtype).reshape(-1, width))
    if len(a) == 0:  # never read (the flags compile the code out), but struct fields must be arrays
        a = np.zeros((1, width), dtype=np_dtype)
    return wp.array(a, dtype=dtype, device=device, copy=not wp.get_device(device).is_cpu)


def _int_array(a, device, dtype=wp.int32, np_dtype=np.int32):
    a = np.ascontiguousarray(np.asarray(a, dtype=np_dtype).reshape(-1))
    if len(a) == 0:
        a = np.zeros(1, dtype=np_dtype)
    return wp.array(a, dtype=dtype, device=device, copy=not wp.get_device(device).is_cpu)


def _placements(scene: Scene, cleaned: list[dict], left: _LeftOut) -> dict[int, list]:
    """{mesh: [(world_from_object, material, name), ...]} of the placements that can be drawn; the others
    (non-finite transform or points, bounds past float32's limit) go to ``left``."""
    placements: dict[int, list] = {}
    for inst in scene.instances:
        if not 0 <= inst.mesh < len(scene.meshes):
            raise ValueError(f"instance {inst.name!r}: mesh index {inst.mesh} out of range")
        c = cleaned[inst.mesh]
        if len(c["tri"]) == 0:
            continue
        m = np.asarray(inst.world_from_object, dtype=np.float64).reshape(4, 4)
        if not np.all(np.isfinite(m)):
            left.add(inst.mesh, inst.name, None)
            continue
        if abs(np.linalg.det(m[:3, :3])) <= 1.0e-300:
            continue  # a zero scale flattens the placement: nothing to hit
        with np.errstate(over="ignore", invalid="ignore"):
            w = _transform_points(m, c["obj_box"])
        reach = box_reach(w.min(axis=0), w.max(axis=0))
        if reach_problem(reach):
            left.add(inst.mesh, inst.name, reach)
            continue
        placements.setdefault(inst.mesh, []).append((m, int(inst.material), inst.name))
    return placements


class _Structures:
    """The ``wp.Mesh`` (``TriangleBvh`` on the CPU) / ``wp.Bvh`` objects of one build by role, with digests of the
    float32 host arrays they were built from (not the arrays: a large mesh would keep a copy). A build given the
    previous frame's (``build_meshes(..., previous=)``) reuses an object whose topology (triangle indices, box
    count) is unchanged: as it is when its points or boxes are too, else refitted (``TriangleBvh.refit``,
    ``wp.Mesh.refit``, ``wp.Bvh.refit``); only a new topology builds a new one. ``builds``/``refits`` count.

    Host work (cleaned meshes, baked placements) is kept for the next frame only by a build given a previous one
    (an animation past its first frame; a still keeps no host copies), only for meshes that are not
    ``time_sampled`` (the next frame reads those anew, so their copies could never be reused), and a baked
    placement only where it did not move since the previous frame (``bake_keys``: every build's placements)."""

    def __init__(self, previous: _Structures | None, device):
        self.previous = previous.items if previous is not None else {}
        self.items: dict = {}
        self.device = device
        self.builds = self.refits = 0
        # host-side work reused from the previous build: cleaned meshes by index, baked placements by key
        self.previous_cleaned = previous.cleaned if previous is not None else {}
        self.previous_baked = previous.baked if previous is not None else {}
        self.keep_host = previous is not None
        self.previous_bake_keys = previous.bake_keys if previous is not None else set()
        self.cleaned: dict = {}
        self.baked: dict = {}
        self.bake_keys: set = set()

    def clean(self, index: int, mesh: TriangleMesh) -> dict:
        """``_clean(mesh)``, or the previous build's when that mesh index held the same arrays."""
        arrays = (mesh.points, mesh.triangles, mesh.normals, mesh.uvs, mesh.triangle_materials)
        layout = (mesh.normals_per_vertex, mesh.uvs_per_vertex)
        old = self.previous_cleaned.get(index)
        same = (
            old is not None and old[1] == layout and all(_same_array(a, b) for a, b in zip(old[0], arrays, strict=True))
        )
        c = old[2] if same else _clean(mesh)
        if self.keep_host and not mesh.time_sampled:
            self.cleaned[index] = (arrays, layout, c)
        return c

    def bake(self, index: int, c: dict, m: np.ndarray, material: int, keep: bool) -> tuple:
        """``_bake(c, m, material)``, or the previous build's for the same cleaned mesh, transform and material;
        ``keep``: whether the mesh's host work is kept (``clean``)."""
        key = (index, m.tobytes(), int(material))
        old = self.previous_baked.get(key)
        out = old[1] if old is not None and old[0] is c else _bake(c, m, material)
        if keep and self.keep_host and key in self.previous_bake_keys:
            self.baked[key] = (c, out)
        self.bake_keys.add(key)
        return out

    def _reused(self, role, kind, a: np.ndarray, b: np.ndarray, topology: bool):
        """(previous object, whether a or b changed), None when there is none or (``topology``) b changed."""
        key = (a.shape, _digest(a), _digest(b))
        self.digests = key
        old = self.previous.get(role)
        if old is None or not isinstance(old[0], kind) or old[1][0] != a.shape or (topology and old[1][2] != key[2]):
            return None
        return old[0], old[1] != key

    def mesh(self, role, points: np.ndarray, indices: np.ndarray):
        points = np.ascontiguousarray(points, dtype=np.float32)
        indices = np.ascontiguousarray(indices, dtype=np.int32).reshape(-1)
        wide = _wide(self.device)
        kind = TriangleBvh if wide else wp.Mesh
        found = self._reused(role, kind, points, indices, True)
        if found is None:
            if wide:
                obj = TriangleBvh(points, indices)
            else:
                obj = wp.Mesh(
                    points=wp.array(points, dtype=wp.vec3, device=self.device),
                    indices=wp.array(indices, dtype=wp.int32, device=self.device),
                )
            self.builds += 1
        else:
            obj, moved = found
            if moved:
                if wide:
                    obj.refit(points)
                else:
                    obj.points.assign(points)
                    obj.refit()
                self.refits += 1
        self.items[role] = (obj, self.digests)
        return obj

    def bvh(self, role, lo: np.ndarray, hi: np.ndarray):
        lo = np.ascontiguousarray(lo, dtype=np.float32)
        hi = np.ascontiguousarray(hi, dtype=np.float32)
        found = self._reused(role, wp.Bvh, lo, hi, False)
        if found is None:
            device = self.device
            obj = wp.Bvh(wp.array(lo, dtype=wp.vec3, device=device), wp.array(hi, dtype=wp.vec3, device=device))
            self.builds += 1
        else:
            obj, moved = found
            if moved:
                obj.lowers.assign(lo)
                obj.uppers.assign(hi)
                obj.refit()
                self.refits += 1
        self.items[role] = (obj, self.digests)
        return obj


@functools.cache
def _malloc_trim():
    try:
        return ctypes.CDLL(None).malloc_trim
    except (OSError, AttributeError):  # not glibc
        return None


def release_free_heap() -> None:
    """Hand the heap's free pages back to the system. glibc keeps freed blocks below its (growing) mmap threshold
    in the heap, so a large build's NumPy temporaries would stay resident (1M triangles: ~80 MB after loading,
    ~90 after preparing) until ``malloc_trim``; a no-op without glibc."""
    trim = _malloc_trim()
    if trim is not None:
        trim(0)


def _digest(a: np.ndarray) -> bytes:
    return hashlib.blake2b(np.ascontiguousarray(a), digest_size=16).digest()


def _wide(device) -> bool:
    return bool(device.is_cpu and WIDE_BVH_ON_CPU)


def _same_array(a, b) -> bool:
    if a is b:
        return True
    if a is None or b is None:
        return a is b
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and a.dtype == b.dtype and np.array_equal(a, b)


def _bake(c: dict, m: np.ndarray, mat: int) -> tuple:
    """One baked placement of cleaned mesh ``c``: world points, triangles (from 0), geometric normals, normals and
    uvs (per vertex or per corner, as in ``c``), resolved materials (float32 / int32, transformed in float64), and
    the points' box (float64). An identity placement shares ``c``'s arrays."""
    a = m[:3, :3]
    tri, cn, uv = c["tri"], c["cn"], c["uv"]
    if np.linalg.det(a) < 0.0:
        # mirrored: reverse the winding so its normal agrees with the inverse-transposed one
        tri = tri[:, [0, 2, 1]]
        if not c["per_vertex"]:
            cn = cn.reshape(-1, 3, 3)[:, [0, 2, 1]].reshape(-1, 3)
            uv = uv.reshape(-1, 3, 2)[:, [0, 2, 1]].reshape(-1, 2)
    if np.array_equal(m, np.eye(4)):
        pts, gn = c["points"], c["gn"]
        lo, hi = pts.min(axis=0).astype(np.float64), pts.max(axis=0).astype(np.float64)
    else:
        ntw = _normal_matrix(a)
        pts = _transform_points(m, c["points"])
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        pts = pts.astype(np.float32)
        # not renormalized: blending these equals blending in object space, as the instanced path does
        cn = _times(cn, ntw).astype(np.float32)
        # an affine map turns the winding normal n into det(A) A^-T n; the winding flip above cancels det(A)'s sign
        gn = _unit_rows(_times(c["gn"], ntw)).astype(np.float32)
    materials = np.where(c["mat"] >= 0, c["mat"], mat).astype(np.int32)
    return pts, tri, gn, cn, uv, materials, lo, hi


def _gather(parts: list[np.ndarray], offsets: list[int] | None = None) -> np.ndarray:
    """``np.concatenate(parts)`` (``offsets[i]`` added to part i), without a copy when there is one part and no
    offset."""
    if len(parts) == 1 and not (offsets and offsets[0]):
        return parts[0]
    out = np.empty((sum(len(q) for q in parts), *parts[0].shape[1:]), parts[0].dtype)
    start = 0
    for i, q in enumerate(parts):
        if offsets:
            np.add(q, offsets[i], out=out[start : start + len(q)])
        else:
            out[start : start + len(q)] = q
        start += len(q)
    return out


def build_meshes(
    scene: Scene, device=None, instance_threshold: int = 2, previous: MeshGeometry | None = None
) -> MeshGeometry:
    """Upload ``scene.meshes`` as placed by ``scene.instances``; call on the main thread.

    A mesh with ``instance_threshold`` or more placements goes to the instanced level, the rest are baked
    into one world-space mesh (``instance_threshold=1`` instances everything, a huge value bakes everything).
    A placement whose triangles may be too large for float32 tests is baked, and those triangles are traced
    in float64 (``_needs_float64``). Meshes without triangles or without placements contribute nothing;
    placements that float32 cannot trace are left out with a warning (``MeshGeometry.warnings``).
    ``previous``: the build of an earlier frame of the same scene, whose BVHs are refit where the topology is the
    same (``_Structures``).
    """
    device = wp.get_device(device)
    structures = _Structures(previous.structures if previous is not None else None, device)
    cleaned = [structures.clean(i, m) for i, m in enumerate(scene.meshes)]
    for c in cleaned:
        c["obj_box"] = _box_corners(c["points"].min(axis=0), c["points"].max(axis=0)) if len(c["tri"]) else None
    left = _LeftOut(scene)
    placements = _placements(scene, cleaned, left)
    warnings = [
        f"mesh {scene.meshes[mi].name!r}: {cleaned[mi]['dropped']} triangles with non-finite points left out"
        for mi in sorted(placements)
        if cleaned[mi]["dropped"]
    ]

    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    keep_alive: list = []

    # --- baked level
    w_pts, w_tri, w_gn, w_cn, w_uv, w_mat, w_base, w_per_vertex = [], [], [], [], [], [], [], []
    base = 0
    # --- instanced level
    obj_gn, obj_cn, obj_uv, obj_mat, obj_ids, obj_offset = [], [], [], [], {}, {}
    tangents = any(m.normal_texture >= 0 for m in scene.materials)
    obj_tan, i_ttw = [], []
    wide = _wide(device)
    obj_bvhs: list = []  # object-space meshes in first-placement order
    world_bvhs: list = []
    i_mesh, i_lfw, i_ntw, i_mat, i_off, i_lo, i_hi = [], [], [], [], [], [], []
    tri_base = 0

    for mi, places in placements.items():
        c = cleaned[mi]
        bake = places
        if len(places) >= instance_threshold:
            boxes = [_transform_points(m, c["obj_box"]) for m, _, _ in places]
            b_lo, b_hi = _pad(np.array([b.min(axis=0) for b in boxes]), np.array([b.max(axis=0) for b in boxes]))
            # a placement's longest world edge is at most its largest stretch times the longest object edge
            stretch = np.array([np.linalg.norm(m[:3, :3], 2) for m, _, _ in places])
            big = _needs_float64(stretch * _longest_edge(c), b_lo, b_hi)
            bake = [p for p, b in zip(places, big, strict=True) if b]
            for (m, mat, _), blo, bhi, b in zip(places, b_lo, b_hi, big, strict=True):
                if b:
                    continue
                if mi not in obj_ids:
                    pts, tri = c["points"], c["tri"]
                    wm = structures.mesh(("object", mi), pts, tri)
                    keep_alive.append(wm)
                    obj_ids[mi] = len(obj_bvhs) if wide else wm.id
                    obj_bvhs.append(wm)
                    obj_offset[mi] = tri_base
                    tri_base += len(tri)
                    obj_gn.append(c["gn"])
                    obj_cn.append(_per_corner(c, "cn"))
                    obj_uv.append(_per_corner(c, "uv"))
                    obj_mat.append(c["mat"])
                    if tangents:
                        obj_tan.append(_tangents(c["points"][c["tri"]], obj_uv[-1], c["gn"]))
                i_mesh.append(obj_ids[mi])
                i_lfw.append(np.linalg.inv(m))
                i_ntw.append(_normal_matrix(m[:3, :3]))
                i_ttw.append(m[:3, :3] / np.max(np.abs(m[:3, :3])))
                i_mat.append(mat)
                i_off.append(obj_offset[mi])
                i_lo.append(blo)
                i_hi.append(bhi)
                lo = np.minimum(lo, blo)
                hi = np.maximum(hi, bhi)
        for m, mat, _ in bake:
            pts, tri, gn, cn, uv, materials, p_lo, p_hi = structures.bake(
                mi, c, m, mat, not scene.meshes[mi].time_sampled
            )
            w_pts.append(pts)
            w_tri.append(tri)
            w_base.append(base)
            w_per_vertex.append(c["per_vertex"])
            w_gn.append(gn)
            w_cn.append(cn)
            w_uv.append(uv)
            w_mat.append(materials)
            base += len(pts)
            lo = np.minimum(lo, p_lo)
            hi = np.maximum(hi, p_hi)

    data = MeshesData()
    data.world_mesh = wp.uint64(0)
    cat = np.concatenate
    del cleaned  # (the structures keep what the next frame reuses)
    n_world_tri = n_big = 0
    v = np.zeros((0, 3, 3))
    world_arrays = ([], [], [], [])
    vertex_shading = False
    world_tan = []
    world_corner = []
    if w_tri:
        # normals and uvs per vertex when every baked mesh has them so, else all per corner
        vertex_shading = all(w_per_vertex)
        if not vertex_shading:
            for i, (t, per_vertex) in enumerate(zip(w_tri, w_per_vertex, strict=True)):
                if per_vertex:
                    w_cn[i], w_uv[i] = w_cn[i][t.reshape(-1)], w_uv[i][t.reshape(-1)]
        pts32 = _gather(w_pts)
        tri = _gather(w_tri, w_base)
        gn, cn, uv, mat = _gather(w_gn), _gather(w_cn), _gather(w_uv), _gather(w_mat)
        del w_pts, w_tri, w_gn, w_cn, w_uv, w_mat
        # the triangles as stored (float32): longest edge and box in float64, one corner at a time
        big = _big_triangles(pts32, tri)
        n_big = int(big.sum())
        n_world_tri = len(tri) - n_big
        if n_big:
            order = np.concatenate([np.flatnonzero(~big), np.flatnonzero(big)])
            tri, gn, mat = tri[order], gn[order], mat[order]
            if not vertex_shading:
                corners = (3 * order[:, None] + np.arange(3)).reshape(-1)
                cn, uv = cn[corners], uv[corners]
        corner_vertex = tri.reshape(-1)
        if tangents:
            world_tan = _tangents(pts32[tri], uv[corner_vertex] if vertex_shading else uv, gn)
        world_arrays = (gn, cn, uv, mat)
        if n_world_tri:
            world = structures.mesh("world", pts32, tri[:n_world_tri])
            keep_alive.append(world)
            if wide:
                world_bvhs.append(world)
            else:
                data.world_mesh = world.id
        v = pts32[tri[n_world_tri:]].astype(np.float64)
        if vertex_shading:
            # the BVH's own copy of the triangles when it holds them all
            shared = wide and n_big == 0
            world_corner = world.triangles if shared else _int_array(corner_vertex, device)
    data.world_geo_normal = _vec_array(world_arrays[0], wp.vec3, device, 3)
    data.world_normal = _vec_array(world_arrays[1], wp.vec3, device, 3)
    data.world_uv = _vec_array(world_arrays[2], wp.vec2, device, 2)
    data.world_material = _int_array(world_arrays[3], device)
    data.world_corner = world_corner if vertex_shading else _int_array([], device)
    data.world_tangent = _vec_array(world_tan, wp.vec4, device, 4)

    # --- float64 triangles: faces n_world_tri.. of the world arrays, found through their own BVH
    data.big_first = n_world_tri
    if n_big:
        b_lo, b_hi = _pad(v.min(axis=1), v.max(axis=1))
        bvh = structures.bvh("big", b_lo, b_hi)
        keep_alive.append(bvh)
        data.big_bvh = bvh.id
        e1, e2 = v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]
        big_rows = np.stack([v[:, 0], e1, e2, np.cross(e1, e2)], axis=1)
    else:
        data.big_bvh = wp.uint64(0)
        big_rows = []
    data.big_tri = _vec_array(big_rows, wp.vec3d, device, 3, np.float64)

    has_inst = bool(i_lo)
    if has_inst:
        bvh = structures.bvh("instances", np.array(i_lo), np.array(i_hi))
        keep_alive.append(bvh)
        data.inst_bvh = bvh.id
    else:
        data.inst_bvh = wp.uint64(0)
    if wide:
        data.bvh, bases = combine(world_bvhs + obj_bvhs)
        bases = bases[len(world_bvhs) :]
        data.inst_bvh_base = _vec_array([bases[i] for i in i_mesh], wp.vec2i, device, 2, np.int32)
        i_mesh = []
    else:
        data.bvh, _ = combine([], device)
        data.inst_bvh_base = _vec_array([], wp.vec2i, device, 2, np.int32)
    data.inst_mesh = _int_array(i_mesh, device, dtype=wp.uint64, np_dtype=np.uint64)
    data.inst_local_from_world = wp.array(
        np.array(i_lfw if i_lfw else [np.eye(4)], dtype=np.float32), dtype=wp.mat44, device=device
    )
    data.inst_normal_to_world = wp.array(
        np.array(i_ntw if i_ntw else [np.eye(3)], dtype=np.float32), dtype=wp.mat33, device=device
    )
    data.inst_material = _int_array(i_mat, device)
    data.inst_tri_offset = _int_array(i_off, device)
    data.obj_geo_normal = _vec_array(cat(obj_gn) if obj_gn else [], wp.vec3, device, 3)
    data.obj_normal = _vec_array(cat(obj_cn) if obj_cn else [], wp.vec3, device, 3)
    data.obj_uv = _vec_array(cat(obj_uv) if obj_uv else [], wp.vec2, device, 2)
    data.obj_material = _int_array(cat(obj_mat) if obj_mat else [], device)
    data.obj_tangent = _vec_array(cat(obj_tan) if obj_tan else [], wp.vec4, device, 4)
    data.inst_tangent_to_world = wp.array(
        np.array(i_ttw if i_ttw and tangents else [np.eye(3)], dtype=np.float32), dtype=wp.mat33, device=device
    )

    has_world, has_big = n_world_tri > 0, n_big > 0
    intersect, occluded = make_mesh_funcs(has_world, has_inst, has_big, tangents, wide, vertex_shading)
    return MeshGeometry(
        data=data,
        intersect=intersect,
        occluded=occluded,
        bounds=(lo, hi),
        has_world_mesh=has_world,
        has_instances=has_inst,
        has_big_triangles=has_big,
        has_tangents=tangents,
        wide_bvh=wide,
        vertex_shading=vertex_shading,
        num_world_triangles=n_world_tri,
        num_big_triangles=n_big,
        num_instances=len(i_lo),
        keep_alive=keep_alive,
        warnings=warnings + left.warnings(),
        structures=structures,
    )


def upload_mesh_geometry(scene: Scene, device, previous: GeometryUpload | None = None) -> GeometryUpload | None:
    """The scene's meshes as a geometry kind (``geometry.interface``), None when no triangle is placed.
    ``previous``: this kind's upload for an earlier frame of the scene, whose BVHs are refit where they can be."""
    if not scene.instances:
        return None
    before = previous.keep_alive[0] if previous is not None and previous.keep_alive else None
    geo = build_meshes(scene, device, previous=before if isinstance(before, MeshGeometry) else None)
    release_free_heap()  # the loader's and the build's temporaries
    if not geo.drawn:
        return left_out("meshes", geo.warnings)
    intersect, occluded = mesh_queries(*geo.flags)
    return GeometryUpload(
        "meshes", geo.data, intersect, occluded, geo.bounds, geo.flags, keep_alive=[geo], warnings=geo.warnings
    )


# ------------------------------------------------------------------------------------------- device side


@wp.func
def unit_or(v: wp.vec3, fallback: wp.vec3) -> wp.vec3:
    """v normalized, or ``fallback`` when v has (almost) no length or is not finite."""
    len2 = wp.dot(v, v)
    if len2 > 1.0e-24 and len2 < 1.0e30:
        return v / wp.sqrt(len2)
    return fallback


@wp.func
def corner_lerp3(a: wp.array(dtype=wp.vec3), c0: int, u: float, v: float) -> wp.vec3:
    """Barycentric blend of corners c0, c0 + 1, c0 + 2 with Warp's weights (u, v, 1 - u - v)."""
    return u * a[c0] + v * a[c0 + 1] + (1.0 - u - v) * a[c0 + 2]


@wp.func
def corner_lerp2(a: wp.array(dtype=wp.vec2), c0: int, u: float, v: float) -> wp.vec2:
    return u * a[c0] + v * a[c0 + 1] + (1.0 - u - v) * a[c0 + 2]


@wp.func
def instance_tangent(data: MeshesData, inst: int, f: int) -> wp.vec4:
    """An instanced triangle's Hit.tangent in world space (a mirroring placement flips the handedness)."""
    a = data.inst_tangent_to_world[inst]
    t = data.obj_tangent[f]
    w = a * wp.vec3(t[0], t[1], t[2])
    hand = t[3]
    if wp.determinant(a) < 0.0:
        hand = -hand
    return wp.vec4(w[0], w[1], w[2], hand)


@wp.func
def vertex_lerp3(a: wp.array(dtype=wp.vec3), corner: wp.array(dtype=wp.int32), c0: int, u: float, v: float) -> wp.vec3:
    """``corner_lerp3`` of per-vertex values: corner c's value is a[corner[c]]."""
    return u * a[corner[c0]] + v * a[corner[c0 + 1]] + (1.0 - u - v) * a[corner[c0 + 2]]


@wp.func
def vertex_lerp2(a: wp.array(dtype=wp.vec2), corner: wp.array(dtype=wp.int32), c0: int, u: float, v: float) -> wp.vec2:
    return u * a[corner[c0]] + v * a[corner[c0 + 1]] + (1.0 - u - v) * a[corner[c0 + 2]]


@wp.func
def world_mesh_hit(data: MeshesData, t: float, face: int, u: float, v: float, per_vertex: bool) -> Hit:
    """A hit on the baked mesh; ``per_vertex`` (a compile-time constant): normals and uvs per vertex."""
    h = Hit()
    g = data.world_geo_normal[face]
    h.t = t
    h.geo_normal = g
    if per_vertex:
        h.normal = unit_or(vertex_lerp3(data.world_normal, data.world_corner, 3 * face, u, v), g)
        h.uv = vertex_lerp2(data.world_uv, data.world_corner, 3 * face, u, v)
    else:
        h.normal = unit_or(corner_lerp3(data.world_normal, 3 * face, u, v), g)
        h.uv = corner_lerp2(data.world_uv, 3 * face, u, v)
    h.material = data.world_material[face]
    return h


@wp.func
def instance_hit(data: MeshesData, inst: int, t: float, face: int, u: float, v: float) -> Hit:
    h = Hit()
    f = data.inst_tri_offset[inst] + face
    nm = data.inst_normal_to_world[inst]
    g = unit_or(nm * data.obj_geo_normal[f], wp.vec3(0.0, 1.0, 0.0))
    h.t = t
    h.geo_normal = g
    h.normal = unit_or(nm * corner_lerp3(data.obj_normal, 3 * f, u, v), g)
    h.uv = corner_lerp2(data.obj_uv, 3 * f, u, v)
    m = data.obj_material[f]
    h.material = wp.where(m >= 0, m, data.inst_material[inst])
    return h


@wp.func
def big_triangle_hit(data: MeshesData, j: int, o: wp.vec3d, d: wp.vec3d) -> wp.vec3d:
    """The ray o + t d against float64 triangle j: (t, u, v) with Warp's barycentrics (p = u p0 + v p1 +
    (1 - u - v) p2), t = -1 on a miss.

    Moller-Trumbore for the barycentrics; t is the plane distance s.n / det, exact to float64 rounding, so
    an origin offset_origin moved off this triangle is always on the side it was moved to.
    """
    zero = wp.float64(0.0)
    one = wp.float64(1.0)
    none = wp.vec3d(-one, zero, zero)
    e1 = data.big_tri[4 * j + 1]
    pv = wp.cross(d, data.big_tri[4 * j + 2])
    det = wp.dot(e1, pv)
    if det == zero:
        return none
    s = o - data.big_tri[4 * j]
    b1 = wp.dot(s, pv) / det
    if b1 < zero or b1 > one:
        return none
    b2 = wp.dot(d, wp.cross(s, e1)) / det
    if b2 < zero or b1 + b2 > one:
        return none
    return wp.vec3d(wp.dot(s, data.big_tri[4 * j + 3]) / det, one - b1 - b2, b1)


@wp.struct
class BigHit:
    """A float64 triangle hit: t, Warp's barycentrics, and its face in the world arrays (-1: none)."""

    t: float
    u: float
    v: float
    face: int


@wp.func
def big_triangles_nearest(data: MeshesData, ro: wp.vec3, rd: wp.vec3, t_max: float, first: bool) -> BigHit:
    """The nearest float64 triangle hit with 0 < t < t_max (with ``first``, the first one found)."""
    h = BigHit()
    h.t = t_max
    h.face = -1
    o64 = wp.vec3d(ro)
    d64 = wp.vec3d(rd)
    query = wp.bvh_query_ray(data.big_bvh, ro, rd)
    j = int(0)
    while wp.bvh_query_next(query, j, h.t):
        tuv = big_triangle_hit(data, j, o64, d64)
        t = float(tuv[0])
        if t > 0.0 and t < h.t:
            h.t = t
            h.u = float(tuv[1])
            h.v = float(tuv[2])
            h.face = data.big_first + j
            if first:
                return h
    return h


@functools.cache
def make_mesh_funcs(
    has_world_mesh: bool,
    has_instances: bool,
    has_big: bool = False,
    has_tangents: bool = False,
    wide: bool = False,
    vertex_shading: bool = False,
):
    """(intersect, occluded) wp.funcs specialized at compile time: absent levels generate no code; hits carry
    tangents only ``has_tangents``; ``wide``: the meshes are traced through ``MeshesData.bvh`` (the CPU's 4-wide
    BVH), else through wp.Mesh; ``vertex_shading``: the baked mesh's normals and uvs are per vertex."""

    @wp.func
    def closest(
        data: MeshesData, mesh: wp.uint64, base: wp.vec2i, ro: wp.vec3, rd: wp.vec3, t_max: float
    ) -> TriangleHit:
        """One mesh's nearest hit with 0 <= t < t_max (face -1: none)."""
        if wp.static(wide):
            return bvh_closest(data.bvh, base, ro, rd, t_max)
        h = TriangleHit()
        h.face = -1
        q = wp.mesh_query_ray(mesh, ro, rd, t_max)
        if q.result and q.t < t_max:
            h.t = q.t
            h.u = q.u
            h.v = q.v
            h.face = q.face
        return h

    @wp.func
    def any_hit(data: MeshesData, mesh: wp.uint64, base: wp.vec2i, ro: wp.vec3, rd: wp.vec3, t_max: float) -> bool:
        if wp.static(wide):
            return bvh_any(data.bvh, base, ro, rd, t_max)
        return wp.mesh_query_ray_anyhit(mesh, ro, rd, t_max)

    @wp.func
    def instance_query(data: MeshesData, i: int, ro: wp.vec3, rd: wp.vec3, t_max: float, first: bool) -> TriangleHit:
        """Instance i's nearest hit with 0 <= t < t_max, the ray moved to its object space (``first``: whether any
        triangle is hit, as face 0 or -1)."""
        m = data.inst_local_from_world[i]
        o = wp.transform_point(m, ro)
        d = wp.transform_vector(m, rd)
        mesh = wp.uint64(0)
        base = wp.vec2i(0, 0)
        if wp.static(wide):
            base = data.inst_bvh_base[i]
        else:
            mesh = data.inst_mesh[i]
        if first:
            h = TriangleHit()
            h.face = wp.where(any_hit(data, mesh, base, o, d, t_max), 0, -1)
            return h
        return closest(data, mesh, base, o, d, t_max)

    @wp.func
    def intersect(data: MeshesData, ro: wp.vec3, rd: wp.vec3, t_max: float) -> Hit:
        """Nearest mesh hit with 0 <= t < t_max (0 < t for float64 triangles), miss() otherwise."""
        best_t = t_max
        found = int(0)  # 0 none, 1 world arrays (baked mesh or float64 triangles), 2 instance
        face = int(0)
        bu = float(0.0)
        bv = float(0.0)
        inst = int(0)
        if wp.static(has_world_mesh):
            q = closest(data, data.world_mesh, wp.vec2i(0, 0), ro, rd, best_t)
            if q.face >= 0:
                best_t = q.t
                found = 1
                face = q.face
                bu = q.u
                bv = q.v
        if wp.static(has_big):
            b = big_triangles_nearest(data, ro, rd, best_t, False)
            if b.face >= 0:
                best_t = b.t
                found = 1
                face = b.face
                bu = b.u
                bv = b.v
        if wp.static(has_instances):
            query = wp.bvh_query_ray(data.inst_bvh, ro, rd)
            i = int(0)
            # max_dist is in multiples of |rd|, like t; shrinking it as hits come in is allowed
            while wp.bvh_query_next(query, i, best_t):
                qi = instance_query(data, i, ro, rd, best_t, False)
                if qi.face >= 0:
                    best_t = qi.t
                    found = 2
                    face = qi.face
                    bu = qi.u
                    bv = qi.v
                    inst = i
        if wp.static(has_world_mesh or has_big):
            if found == 1:
                h = world_mesh_hit(data, best_t, face, bu, bv, vertex_shading)
                if wp.static(has_tangents):
                    h.tangent = data.world_tangent[face]
                return h
        if wp.static(has_instances):
            if found == 2:
                h = instance_hit(data, inst, best_t, face, bu, bv)
                if wp.static(has_tangents):
                    h.tangent = instance_tangent(data, inst, data.inst_tri_offset[inst] + face)
                return h
        return miss()

    @wp.func
    def occluded(data: MeshesData, ro: wp.vec3, rd: wp.vec3, t_max: float) -> bool:
        """True if any triangle is hit with 0 <= t < t_max (first one found ends the search)."""
        if wp.static(has_world_mesh):
            if any_hit(data, data.world_mesh, wp.vec2i(0, 0), ro, rd, t_max):
                return True
        if wp.static(has_big):
            if big_triangles_nearest(data, ro, rd, t_max, True).face >= 0:
                return True
        if wp.static(has_instances):
            query = wp.bvh_query_ray(data.inst_bvh, ro, rd)
            i = int(0)
            while wp.bvh_query_next(query, i, t_max):
                if instance_query(data, i, ro, rd, t_max, True).face >= 0:
                    return True
        return False

    return intersect, occluded


@functools.cache
def mesh_queries(*flags: bool):
    """``make_mesh_funcs(*flags)`` in the geometry interface's signature ``(data, ro, rd, t_max, cone)``."""
    intersect, occluded = make_mesh_funcs(*flags)

    @wp.func
    def meshes_intersect(data: MeshesData, ro: wp.vec3, rd: wp.vec3, t_max: float, cone: float) -> Hit:
        return intersect(data, ro, rd, t_max)

    @wp.func
    def meshes_occluded(data: MeshesData, ro: wp.vec3, rd: wp.vec3, t_max: float, cone: float) -> bool:
        return occluded(data, ro, rd, t_max)

    return meshes_intersect, meshes_occluded
