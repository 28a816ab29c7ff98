"""Triangle meshes on Warp's BVHs: one baked world-space mesh plus a two-level BVH for instanced meshes.

- Every mesh placed fewer than ``instance_threshold`` times (default: placed once) is transformed to world
  space and baked, together with all other such placements, into one ``wp.Mesh``: most scenes trace a
  single BVH.
- A mesh placed at least ``instance_threshold`` times (instancing, PointInstancer) is kept once in object
  space. A top-level ``wp.Bvh`` over the instances' world AABBs finds candidate instances; the ray is moved
  into each one's object space with its inverse transform (direction not renormalized, so t is the same in
  both spaces and the object-space query's max_t is the current nearest world t) and traced with
  ``mesh_query_ray``.

Shading data lives per triangle corner (``TriangleMesh`` layout): normals and uvs are interpolated with
Warp's barycentrics (p = u p0 + v p1 + (1 - u - v) p2). Geometric normals are precomputed per triangle in
float64 from the winding (a zero-area triangle falls back to its mean corner normal, then to +y), so no
hit ever carries a NaN normal; a zero-length interpolated shading normal falls back to the geometric one.
A mirroring transform (det < 0) is baked with reversed winding, so the baked geometric normal is the
inverse-transposed object normal, exactly as on the instanced path.

``wp.Mesh`` / ``wp.Bvh`` must be built on the main thread (Warp), launches may come from worker threads.
Warp's queries have no t_min (any t >= 0 counts): callers offset secondary origins (``offset_origin``).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np
import warp as wp

from warp_ibl.geometry.hit import Hit, miss
from warp_ibl.scene.description import Scene, TriangleMesh

from .interface import GeometryUpload


@wp.struct
class MeshesData:
    """Device-side mesh geometry. ``world_*`` is the baked mesh; ``inst_*`` / ``obj_*`` the instanced level.

    Per-triangle arrays of the instanced meshes are concatenated; ``inst_tri_offset[i]`` is where the
    triangles of instance i's mesh start (its corners start at 3x that). ``obj_material`` keeps -1 for
    "use the instance's material"; ``world_material`` is already resolved.
    """

    world_mesh: wp.uint64
    world_geo_normal: wp.array(dtype=wp.vec3)  # (T,) unit
    world_normal: wp.array(dtype=wp.vec3)  # (3T,) unit or zero (zero -> geometric normal)
    world_uv: wp.array(dtype=wp.vec2)  # (3T,)
    world_material: wp.array(dtype=wp.int32)  # (T,)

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


@dataclass
class MeshGeometry:
    """What the renderer needs from the meshes: device data, the specialized query funcs and the bounds."""

    data: MeshesData
    intersect: object  # wp.func (data: MeshesData, ro, rd, t_max) -> Hit
    occluded: object  # wp.func (data: MeshesData, ro, rd, t_max) -> bool
    bounds: tuple[np.ndarray, np.ndarray]  # world (lo, hi), float64; lo = +inf, hi = -inf when empty
    has_world_mesh: bool
    has_instances: bool
    num_world_triangles: int = 0
    num_instances: int = 0
    # Warp objects the ids in ``data`` point to: they must outlive every launch.
    keep_alive: list = field(default_factory=list)


# ----------------------------------------------------------------------------------------------- host side


def _unit_rows(v: np.ndarray) -> np.ndarray:
    """Normalize rows (float64); zero, tiny or non-finite rows become 0."""
    v = np.where(np.isfinite(v), v, 0.0)
    n = np.linalg.norm(v, axis=1, keepdims=True)
    ok = n > 1.0e-20
    return np.where(ok, v / np.where(ok, n, 1.0), 0.0)


def _clean(mesh: TriangleMesh) -> dict:
    """Validated float64 copies of the mesh's arrays plus object-space winding normals ("gn").

    Triangles with non-finite vertices are dropped, then vertices no triangle uses (so that the points
    give the bounds).
    """
    pts = np.asarray(mesh.points, dtype=np.float64).reshape(-1, 3)
    tri = np.asarray(mesh.triangles, dtype=np.int64).reshape(-1, 3)
    n_tri = len(tri)
    if n_tri and (tri.min() < 0 or tri.max() >= len(pts)):
        raise ValueError(f"mesh {mesh.name!r}: triangle index out of range (0..{len(pts) - 1})")
    cn = np.asarray(mesh.corner_normals, dtype=np.float64).reshape(-1, 3)
    if len(cn) != 3 * n_tri:
        raise ValueError(f"mesh {mesh.name!r}: corner_normals has {len(cn)} rows, expected {3 * n_tri}")
    if mesh.corner_uvs is None:
        uv = np.zeros((3 * n_tri, 2))
    else:
        uv = np.asarray(mesh.corner_uvs, dtype=np.float64).reshape(-1, 2)
        if len(uv) != 3 * n_tri:
            raise ValueError(f"mesh {mesh.name!r}: corner_uvs has {len(uv)} rows, expected {3 * n_tri}")
        uv = np.where(np.isfinite(uv), uv, 0.0)
    if mesh.triangle_materials is None:
        mat = np.full(n_tri, -1, dtype=np.int64)
    else:
        mat = np.asarray(mesh.triangle_materials, dtype=np.int64).reshape(-1)
        if len(mat) != n_tri:
            raise ValueError(f"mesh {mesh.name!r}: triangle_materials has {len(mat)} rows, expected {n_tri}")
    keep = np.all(np.isfinite(pts[tri]), axis=(1, 2)) if n_tri else np.zeros(0, dtype=bool)
    ck = np.repeat(keep, 3)
    tri, cn = tri[keep], _unit_rows(cn[ck])
    used = np.unique(tri)
    remap = np.full(len(pts), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    pts, tri = pts[used], remap[tri]
    return {"points": pts, "tri": tri, "cn": cn, "uv": uv[ck], "mat": mat[keep], "gn": _geo_normals(pts, tri, cn)}


def _geo_normals(pts: np.ndarray, tri: np.ndarray, cn: np.ndarray) -> np.ndarray:
    """Unit winding normals per triangle, float64; zero-area ones use their mean corner normal, then +y."""
    p = pts[tri]
    g = _unit_rows(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]))
    bad = ~np.any(g != 0.0, axis=1)
    if np.any(bad):
        mean = _unit_rows(cn.reshape(-1, 3, 3).sum(axis=1))
        g[bad] = mean[bad]
        still = ~np.any(g != 0.0, axis=1)
        g[still] = (0.0, 1.0, 0.0)
    return g


def _normal_matrix(a: np.ndarray) -> np.ndarray:
    """Inverse transpose of a 3x3, divided by its largest entry (a uniform factor: directions and blend
    weights are unchanged, and float32 stays in range for tiny or huge scales)."""
    if not abs(np.linalg.det(a)) > 1.0e-300:
        return np.eye(3)
    n = np.linalg.inv(a).T
    return n / np.max(np.abs(n))


def _transform_points(m: np.ndarray, p: np.ndarray) -> np.ndarray:
    return p @ m[:3, :3].T + m[:3, 3]


def _box_corners(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])


def _pad(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Grow a box a little so float32 rounding of the stored bounds never clips a triangle."""
    scale = np.maximum(np.abs(lo), np.abs(hi)).max() + (hi - lo).max()
    eps = 1.0e-6 * scale + 1.0e-30
    return lo - eps, hi + eps


def _vec_array(a: np.ndarray, dtype, device, width: int):
    a = np.ascontiguousarray(np.asarray(a, dtype=np.float32).reshape(-1, width))
    if len(a) == 0:  # never read (the flags compile the code out), but struct fields must be arrays
        a = np.zeros((1, width), dtype=np.float32)
    return wp.array(a, dtype=dtype, device=device)


def _int_array(a, device, dtype=wp.int32, np_dtype=np.int32):
    a = np.asarray(a, dtype=np_dtype).reshape(-1)
    if len(a) == 0:
        a = np.zeros(1, dtype=np_dtype)
    return wp.array(a, dtype=dtype, device=device)


def build_meshes(scene: Scene, device=None, instance_threshold: int = 2) -> MeshGeometry:
    """Upload ``scene.meshes`` as placed by ``scene.instances``; call on the main thread.

    A mesh with ``instance_threshold`` or more placements goes to the instanced level, the rest are baked
    into one world-space mesh (``instance_threshold=1`` instances everything, a huge value bakes everything).
    Meshes without triangles or without placements contribute nothing.
    """
    device = wp.get_device(device)
    cleaned = [_clean(m) for m in scene.meshes]
    placements: dict[int, list] = {}
    for inst in scene.instances:
        if not 0 <= inst.mesh < len(scene.meshes):
            raise ValueError(f"instance {inst.name!r}: mesh index {inst.mesh} out of range")
        m = np.asarray(inst.world_from_object, dtype=np.float64).reshape(4, 4)
        if not np.all(np.isfinite(m)):
            continue
        placements.setdefault(inst.mesh, []).append((m, int(inst.material)))

    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    keep_alive: list = []

    # --- baked level
    w_pts, w_tri, w_gn, w_cn, w_uv, w_mat = [], [], [], [], [], []
    base = 0
    # --- instanced level
    obj_gn, obj_cn, obj_uv, obj_mat, obj_ids, obj_offset = [], [], [], [], {}, {}
    i_mesh, i_lfw, i_ntw, i_mat, i_off, i_lo, i_hi = [], [], [], [], [], [], []
    tri_base = 0

    for mi, places in placements.items():
        c = cleaned[mi]
        if len(c["tri"]) == 0:
            continue
        if len(places) >= instance_threshold:
            if mi not in obj_ids:
                pts, tri = c["points"], c["tri"]
                wm = wp.Mesh(
                    points=wp.array(pts.astype(np.float32), dtype=wp.vec3, device=device),
                    indices=wp.array(tri.astype(np.int32).reshape(-1), dtype=wp.int32, device=device),
                )
                keep_alive.append(wm)
                obj_ids[mi] = wm.id
                obj_offset[mi] = tri_base
                tri_base += len(tri)
                obj_gn.append(c["gn"])
                obj_cn.append(c["cn"])
                obj_uv.append(c["uv"])
                obj_mat.append(c["mat"])
                blo, bhi = pts.min(axis=0), pts.max(axis=0)
                c["obj_box"] = _box_corners(blo, bhi)
            for m, mat in places:
                a = m[:3, :3]
                if abs(np.linalg.det(a)) <= 1.0e-300:
                    continue  # a zero scale flattens the instance: nothing to hit
                inv = np.linalg.inv(m)
                i_mesh.append(obj_ids[mi])
                i_lfw.append(inv)
                i_ntw.append(_normal_matrix(a))
                i_mat.append(mat)
                i_off.append(obj_offset[mi])
                w = _transform_points(m, c["obj_box"])
                blo, bhi = _pad(w.min(axis=0), w.max(axis=0))
                i_lo.append(blo)
                i_hi.append(bhi)
                lo = np.minimum(lo, blo)
                hi = np.maximum(hi, bhi)
        else:
            for m, mat in places:
                a = m[:3, :3]
                if abs(np.linalg.det(a)) <= 1.0e-300:
                    continue  # flattened, as on the instanced path
                tri = c["tri"]
                cn = c["cn"].reshape(-1, 3, 3)
                uv = c["uv"].reshape(-1, 3, 2)
                ntw = _normal_matrix(a)
                if np.linalg.det(a) < 0.0:
                    # mirrored: reverse the winding so its normal agrees with the inverse-transposed one
                    tri = tri[:, [0, 2, 1]]
                    cn = cn[:, [0, 2, 1]]
                    uv = uv[:, [0, 2, 1]]
                pts = _transform_points(m, c["points"])
                # not renormalized: blending these equals blending in object space, as the instanced path does
                cn = cn.reshape(-1, 3) @ ntw.T
                w_pts.append(pts)
                w_tri.append(tri + base)
                # an affine map turns the winding normal n into det(A) A^-T n; the winding flip above
                # cancels the sign of det(A)
                w_gn.append(_unit_rows(c["gn"] @ ntw.T))
                w_cn.append(cn)
                w_uv.append(uv.reshape(-1, 2))
                w_mat.append(np.where(c["mat"] >= 0, c["mat"], mat))
                base += len(pts)
                lo = np.minimum(lo, pts.min(axis=0))
                hi = np.maximum(hi, pts.max(axis=0))

    data = MeshesData()
    has_world = bool(w_tri)
    n_world_tri = 0
    if has_world:
        pts = np.concatenate(w_pts)
        tri = np.concatenate(w_tri)
        n_world_tri = len(tri)
        world = wp.Mesh(
            points=wp.array(pts.astype(np.float32), dtype=wp.vec3, device=device),
            indices=wp.array(tri.astype(np.int32).reshape(-1), dtype=wp.int32, device=device),
        )
        keep_alive.append(world)
        data.world_mesh = world.id
    else:
        data.world_mesh = wp.uint64(0)
    cat = np.concatenate
    data.world_geo_normal = _vec_array(cat(w_gn) if w_gn else [], wp.vec3, device, 3)
    data.world_normal = _vec_array(cat(w_cn) if w_cn else [], wp.vec3, device, 3)
    data.world_uv = _vec_array(cat(w_uv) if w_uv else [], wp.vec2, device, 2)
    data.world_material = _int_array(cat(w_mat) if w_mat else [], device)

    has_inst = bool(i_mesh)
    if has_inst:
        bvh = wp.Bvh(
            wp.array(np.array(i_lo, dtype=np.float32), dtype=wp.vec3, device=device),
            wp.array(np.array(i_hi, dtype=np.float32), dtype=wp.vec3, device=device),
        )
        keep_alive.append(bvh)
        data.inst_bvh = bvh.id
    else:
        data.inst_bvh = wp.uint64(0)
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

    intersect, occluded = make_mesh_funcs(has_world, has_inst)
    return MeshGeometry(
        data=data,
        intersect=intersect,
        occluded=occluded,
        bounds=(lo, hi),
        has_world_mesh=has_world,
        has_instances=has_inst,
        num_world_triangles=n_world_tri,
        num_instances=len(i_mesh),
        keep_alive=keep_alive,
    )


def upload_mesh_geometry(scene: Scene, device) -> GeometryUpload | None:
    """The scene's meshes as a geometry kind (``geometry.interface``), None when no triangle is placed."""
    if not scene.instances:
        return None
    geo = build_meshes(scene, device)
    if not (geo.has_world_mesh or geo.has_instances):
        return None
    intersect, occluded = mesh_queries(geo.has_world_mesh, geo.has_instances)
    key = (geo.has_world_mesh, geo.has_instances)
    return GeometryUpload("meshes", geo.data, intersect, occluded, geo.bounds, key, keep_alive=[geo])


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
def world_mesh_hit(data: MeshesData, t: float, face: int, u: float, v: float) -> Hit:
    h = Hit()
    g = data.world_geo_normal[face]
    h.t = t
    h.geo_normal = g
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


@functools.cache
def make_mesh_funcs(has_world_mesh: bool, has_instances: bool):
    """(intersect, occluded) wp.funcs specialized at compile time: absent levels generate no code."""

    @wp.func
    def intersect(data: MeshesData, ro: wp.vec3, rd: wp.vec3, t_max: float) -> Hit:
        """Nearest mesh hit with 0 <= t < t_max, miss() otherwise."""
        best_t = t_max
        found = int(0)  # 0 none, 1 world mesh, 2 instance
        face = int(0)
        bu = float(0.0)
        bv = float(0.0)
        inst = int(0)
        if wp.static(has_world_mesh):
            q = wp.mesh_query_ray(data.world_mesh, ro, rd, best_t)
            if q.result and q.t < best_t:
                best_t = q.t
                found = 1
                face = q.face
                bu = q.u
                bv = q.v
        if wp.static(has_instances):
            query = wp.bvh_query_ray(data.inst_bvh, ro, rd)
            i = int(0)
            # max_dist is in multiples of |rd|, like t; shrinking it as hits come in is allowed
            while wp.bvh_query_next(query, i, best_t):
                m = data.inst_local_from_world[i]
                qi = wp.mesh_query_ray(data.inst_mesh[i], wp.transform_point(m, ro), wp.transform_vector(m, rd), best_t)
                if qi.result and qi.t < best_t:
                    best_t = qi.t
                    found = 2
                    face = qi.face
                    bu = qi.u
                    bv = qi.v
                    inst = i
        if wp.static(has_world_mesh):
            if found == 1:
                return world_mesh_hit(data, best_t, face, bu, bv)
        if wp.static(has_instances):
            if found == 2:
                return instance_hit(data, inst, best_t, face, bu, bv)
        return miss()

    @wp.func
    def occluded(data: MeshesData, ro: wp.vec3, rd: wp.vec3, t_max: float) -> bool:
        """True if any triangle is hit with 0 <= t < t_max (first one found ends the search)."""
        if wp.static(has_world_mesh):
            if wp.mesh_query_ray_anyhit(data.world_mesh, ro, rd, t_max):
                return True
        if wp.static(has_instances):
            query = wp.bvh_query_ray(data.inst_bvh, ro, rd)
            i = int(0)
            while wp.bvh_query_next(query, i, t_max):
                m = data.inst_local_from_world[i]
                if wp.mesh_query_ray_anyhit(
                    data.inst_mesh[i], wp.transform_point(m, ro), wp.transform_vector(m, rd), t_max
                ):
                    return True
        return False

    return intersect, occluded


@functools.cache
def mesh_queries(has_world_mesh: bool, has_instances: bool):
    """``make_mesh_funcs`` in the geometry interface's signature ``(data, ro, rd, t_max, cone)``."""
    intersect, occluded = make_mesh_funcs(has_world_mesh, has_instances)

    @wp.func
    def meshes_intersect(data: MeshesData, ro: wp.vec3, rd: wp.vec3, t_max: float, cone: float) -> Hit:
        return intersect(data, ro, rd, t_max)

    @wp.func
    def meshes_occluded(data: MeshesData, ro: wp.vec3, rd: wp.vec3, t_max: float, cone: float) -> bool:
        return occluded(data, ro, rd, t_max)

    return meshes_intersect, meshes_occluded
