"""The surface hit record every geometry kind returns, and robust secondary-ray origins."""

import warp as wp

# A miss is reported as t = T_MISS (any t >= the query's t_max counts as a miss).
T_MISS = wp.constant(1.0e30)

# offset_origin's offset: OFFSET_ABS + OFFSET_REL * max|p_i|. Geometry kinds use the same numbers to decide
# where float32 ray tests are exact enough to trust with an origin this far off the surface.
OFFSET_ABS = 1.0e-4
OFFSET_REL = 2.0e-6


@wp.struct
class Hit:
    """Nearest intersection along a ray. ``t >= t_max`` means no hit.

    Normals are world-space unit vectors in the geometry's outward orientation (not face-forwarded);
    the integrator flips them towards the incoming ray. ``material`` indexes the material table.
    ``tangent`` is the direction of increasing u (dp/du) with the handedness of (dp/du, dp/dv) in w
    (+1 or -1), filled only by geometry specialized for normal maps; zero where there is none.
    """

    t: float
    normal: wp.vec3  # shading normal
    geo_normal: wp.vec3  # geometric normal
    uv: wp.vec2
    material: int
    tangent: wp.vec4


@wp.func
def miss() -> Hit:
    h = Hit()
    h.t = T_MISS
    h.normal = wp.vec3(0.0, 1.0, 0.0)
    h.geo_normal = wp.vec3(0.0, 1.0, 0.0)
    h.uv = wp.vec2(0.0, 0.0)
    h.material = 0
    h.tangent = wp.vec4(0.0)
    return h


@wp.func
def spawn_origin(p: wp.vec3, geo_normal: wp.vec3, direction: wp.vec3, extent: float) -> wp.vec3:
    """``offset_origin`` for a hit point computed as ``p = ro + rd t`` in float32: its error grows with
    |ro| + t as much as with |p| (a camera 1e4 away from a unit quad puts p 6e-4 off the surface, far past
    the 1e-4 offset), so the offset grows with the larger of |p|_inf and ``extent`` = |ro|_inf + t."""
    scale = wp.max(wp.max(wp.max(wp.abs(p[0]), wp.abs(p[1])), wp.abs(p[2])), extent)
    eps = OFFSET_ABS + OFFSET_REL * scale
    if wp.dot(direction, geo_normal) < 0.0:
        eps = -eps
    return p + geo_normal * eps


@wp.func
def offset_origin(p: wp.vec3, geo_normal: wp.vec3, direction: wp.vec3) -> wp.vec3:
    """Move a surface point off the surface, to the side ``direction`` leaves through.

    Warp's mesh queries have no t_min, so a secondary ray must start clear of the surface. The offset
    is 1e-4 near the origin and grows with the point's magnitude (float32 spacing grows with it, ~6e-8
    |p|): 2e-6 |p| is ~30 float32 steps, so geometry far from the origin neither self-intersects nor
    loses thin parts (at 1e4 units the offset is 0.02). Surfaces whose own float32 ray test is not that
    exact (triangles much larger than the offset over float32's epsilon) are traced in float64 instead
    (``geometry.meshes``), so this one rule holds for every kind.
    """
    scale = wp.max(wp.max(wp.abs(p[0]), wp.abs(p[1])), wp.abs(p[2]))
    eps = OFFSET_ABS + OFFSET_REL * scale
    if wp.dot(direction, geo_normal) < 0.0:
        eps = -eps
    return p + geo_normal * eps
