"""UsdSkel skinning through usd-core's own UsdSkel API: the posed points (and normals) of skinned meshes.

The UsdSkel spec (https://openusd.org/release/api/_usd_skel__schemas.html) skins in skeleton space:
``p_skel = sum_i w_i K_i(t) G p_local`` with ``G`` the mesh's ``geomBindTransform`` and ``K_i`` the joints'
skinning transforms; the world point is ``S(t) p_skel``, ``S`` the Skeleton prim's local-to-world. The skinned
mesh's own xformOps do not apply. ``UsdSkel.Cache`` finds the bindings under each ``SkelRoot``,
``SkinningQuery.ComputeSkinnedPoints`` (linear or dual-quaternion, as authored) poses the points,
``UsdSkel.SkinNormals`` the vertex normals; a rigidly deformed prim gets ``ComputeSkinnedTransform``.
Blend shapes are not applied (warning ``skel-blendshapes``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pxr import Gf, Usd, UsdGeom, UsdSkel, Vt

_PREDICATE = Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)


@dataclass
class Posed:
    """A skinned mesh at one time: points in its own frame, that frame's world matrix (row-vector, USD's)."""

    points: np.ndarray | None  # (N, 3) float64; None for a rigid deformation (the authored points apply)
    normals: np.ndarray | None  # (N, 3) posed vertex normals when the authored ones are vertex-interpolated
    world: Gf.Matrix4d  # skeleton space (or the rigid skinned frame) to world
    has_blend_shapes: bool


class SkelPoser:
    """The skinning queries of a stage's ``SkelRoot``\\ s, populated on first sight of each root."""

    def __init__(self, time: Usd.TimeCode):
        self.time = time
        self.cache = UsdSkel.Cache()
        self.xf = UsdGeom.XformCache(time)
        self.queries: dict[str, tuple] = {}  # skinned prim path -> (SkinningQuery, SkeletonQuery)

    def add_root(self, prim: Usd.Prim) -> None:
        """Find the skinned prims under the SkelRoot ``prim``."""
        root = UsdSkel.Root(prim)
        self.cache.Populate(root, _PREDICATE)
        for binding in self.cache.ComputeSkelBindings(root, _PREDICATE):
            skel_query = self.cache.GetSkelQuery(binding.GetSkeleton())
            for query in binding.GetSkinningTargets():
                self.queries[str(query.GetPrim().GetPath())] = (query, skel_query)

    def pose(self, prim: Usd.Prim, points: np.ndarray, normals) -> Posed | None:
        """The posed mesh ``prim`` (None when it is not skinned); ``normals``: its authored (N, 3) vertex
        normals or None."""
        found = self.queries.get(str(prim.GetPath()))
        if found is None:
            return None
        query, skel_query = found
        if not skel_query.HasBindPose() or not query.HasJointInfluences():
            return None  # USD does not skin it either
        xforms = skel_query.ComputeSkinningTransforms(self.time)
        skel_world = self.xf.GetLocalToWorldTransform(skel_query.GetPrim())
        blend = bool(query.HasBlendShapes())
        if query.IsRigidlyDeformed():
            rigid = query.ComputeSkinnedTransform(xforms, self.time)
            return Posed(None, None, rigid * skel_world, blend)
        posed = Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(points, dtype=np.float32))
        if not query.ComputeSkinnedPoints(xforms, posed, self.time):
            return None
        posed_normals = None
        if normals is not None and query.GetInterpolation() == UsdGeom.Tokens.vertex:
            posed_normals = self._normals(query, xforms, normals)
        return Posed(np.asarray(posed, dtype=np.float64), posed_normals, skel_world, blend)

    def _normals(self, query, xforms, normals: np.ndarray) -> np.ndarray | None:
        """Vertex normals skinned by the inverse transposes of the skinning and bind transforms."""
        mapper = query.GetJointMapper()
        if mapper is not None and not mapper.IsIdentity():
            xforms = mapper.RemapTransforms(xforms, Gf.Matrix4d(1.0))
        joint_normal = Vt.Matrix3dArray([m.ExtractRotationMatrix().GetInverse().GetTranspose() for m in xforms])
        bind_normal = query.GetGeomBindTransform(self.time).ExtractRotationMatrix().GetInverse().GetTranspose()
        influences = query.ComputeJointInfluences(self.time)
        if not influences:
            return None
        indices, weights = influences
        out = Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(normals, dtype=np.float32))
        n = query.GetNumInfluencesPerComponent()
        if not UsdSkel.SkinNormals(query.GetSkinningMethod(), bind_normal, joint_normal, indices, weights, n, out):
            return None
        return np.asarray(out, dtype=np.float64)
