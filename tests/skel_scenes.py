"""Small UsdSkel stages built in the tests: a two-joint skeleton bending a quad strip, animated over time."""

from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt

# The strip's points: x from 0 to 2 along the two bones, z = +-0.25.
STRIP_POINTS = [(x, 0.0, z) for x in (0.0, 1.0, 2.0) for z in (-0.25, 0.25)]


def skinned_strip(stage: Usd.Stage, root: str, blend_shapes: bool = False) -> str:
    """A SkelRoot at ``root`` holding a skeleton (joints ``a``, ``a/b``; b at x = 1) whose joint b turns about
    +Z by 0 degrees at t = 0 and 90 degrees at t = 10, and a strip mesh bound to it (the far points follow b).
    Returns the mesh path. ``blend_shapes``: the mesh also names a blend shape (which warp_ibl does not apply)."""
    skel_root = UsdSkel.Root.Define(stage, root)
    skel = UsdSkel.Skeleton.Define(stage, f"{root}/Skel")
    skel.CreateJointsAttr(["a", "a/b"])
    rest = Vt.Matrix4dArray([Gf.Matrix4d(1.0), Gf.Matrix4d(1.0).SetTranslate(Gf.Vec3d(1, 0, 0))])
    skel.CreateRestTransformsAttr(rest)
    skel.CreateBindTransformsAttr(Vt.Matrix4dArray([Gf.Matrix4d(1.0), Gf.Matrix4d(1.0).SetTranslate((1, 0, 0))]))
    anim = UsdSkel.Animation.Define(stage, f"{root}/Anim")
    anim.CreateJointsAttr(["a", "a/b"])
    anim.CreateTranslationsAttr(Vt.Vec3fArray([(0, 0, 0), (1, 0, 0)]))
    anim.CreateScalesAttr(Vt.Vec3hArray([(1, 1, 1), (1, 1, 1)]))
    rotations = anim.CreateRotationsAttr()
    for t, degrees in ((0.0, 0.0), (10.0, 90.0)):
        turn = Gf.Rotation(Gf.Vec3d(0, 0, 1), degrees).GetQuat()
        rotations.Set(Vt.QuatfArray([Gf.Quatf(1.0), Gf.Quatf(turn)]), t)
    UsdSkel.BindingAPI.Apply(skel.GetPrim()).CreateAnimationSourceRel().SetTargets([anim.GetPath()])
    mesh = UsdGeom.Mesh.Define(stage, f"{root}/Strip")
    mesh.CreatePointsAttr(STRIP_POINTS)
    mesh.CreateFaceVertexCountsAttr([4, 4])
    mesh.CreateFaceVertexIndicesAttr([0, 1, 3, 2, 2, 3, 5, 4])
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    binding = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
    binding.CreateSkeletonRel().SetTargets([skel.GetPath()])
    binding.CreateJointIndicesPrimvar(False, 1).Set([0, 0, 0, 0, 1, 1])
    binding.CreateJointWeightsPrimvar(False, 1).Set([1.0] * 6)
    binding.CreateGeomBindTransformAttr(Gf.Matrix4d(1.0))
    if blend_shapes:
        shape = UsdSkel.BlendShape.Define(stage, f"{root}/Strip/Lift")
        shape.CreateOffsetsAttr([(0, 1, 0)])
        shape.CreatePointIndicesAttr([0])
        binding.CreateBlendShapesAttr(["lift"])
        binding.CreateBlendShapeTargetsRel().SetTargets([Sdf.Path(f"{root}/Strip/Lift")])
    assert skel_root
    return str(mesh.GetPath())
