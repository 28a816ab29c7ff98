"""The path-tracing kernel, specialized to the scene's features.

Unidirectional path tracing with next-event estimation towards the environment and BSDF sampling,
combined by multiple importance sampling (power heuristic) with the same environment pdf on both
sides. Path length follows Mitsuba's ``max_depth``: 1 shows only what the camera sees of the
environment and emitters, 2 adds direct lighting, and so on.

``make_trace_kernel(features)`` builds the kernel from closures: geometry the scene does not have is
removed at compile time with ``wp.static``, so a scene without meshes compiles no mesh code. Each
distinct feature set compiles once per process (and once per machine, thanks to Warp's kernel cache).
"""

import functools
from dataclasses import dataclass

import warp as wp

from ..geometry.hit import T_MISS, Hit, miss, offset_origin
from ..geometry.meshes import MeshesData
from ..geometry.shapes import ShapesData, make_shape_funcs
from ..lights.envmap import EnvData, EnvSample, env_eval, env_radiance, env_sample, pooled_sample
from ..materials.bsdf import bsdf_eval_pdf, bsdf_has_smooth_lobe, bsdf_sample
from ..materials.preview_surface import MaterialRecord
from ..materials.textures import TextureData, make_surface_at

# Russian roulette starts after this many surface interactions; survival probability is capped
# below 1 so very bright throughputs still terminate eventually.
RR_START = 3
RR_MAX_SURVIVAL = 0.95


@wp.struct
class CameraData:
    """Pinhole camera: the conformed film window on the z = -1 plane of camera space."""

    origin: wp.vec3
    world_from_camera: wp.mat33
    window_min: wp.vec2  # (left, bottom)
    window_size: wp.vec2  # (right - left, top - bottom)
    pixel_cone: float  # SDF hit tolerance per unit distance (a fraction of the pixel's angular size)


@dataclass(frozen=True)
class Features:
    """What the scene contains; one compiled kernel per distinct value (with the identity of the mesh and
    SDF funcs, which their modules already specialize and cache)."""

    shape_kinds: tuple[int, ...]  # solver kinds of the implicit shapes (geometry.shapes.shape_kinds), () if none
    has_textures: bool
    sdf_key: str | None  # topology key of the generated SDF code, None without SDF solids
    strategy: str = "mis"  # "mis": NEE + BSDF sampling, power heuristic; "nee": NEE only; "bsdf": BSDF only
    env_sampling: str = "importance"  # NEE directions from the env CDFs, or "uniform" over the sphere
    sampler: str = "independent"  # or "lowdiscrepancy": R2 sequence, per-pixel random shift, first bounce


STRATEGIES = ("mis", "nee", "bsdf")
ENV_SAMPLINGS = ("importance", "uniform")
SAMPLERS = ("independent", "lowdiscrepancy")

# The R2 sequence (Roberts 2018): x_n = frac(shift + n * (1/g, 1/g^2)), g the plastic number.
R2_A1 = wp.constant(0.7548776662466927)
R2_A2 = wp.constant(0.5698402909980532)
INV_4PI = wp.constant(0.07957747154594767)


@wp.func
def power_heuristic(pdf_a: float, pdf_b: float) -> float:
    """a^2 / (a^2 + b^2), written with the ratio of the smaller to the larger density so that
    squaring never overflows or underflows float32 (pdfs of delta-like lobes reach 1e20)."""
    if pdf_a <= 0.0:
        return 0.0
    if pdf_b <= 0.0:
        return 1.0
    if pdf_a >= pdf_b:
        r = pdf_b / pdf_a
        return 1.0 / (1.0 + r * r)
    q = pdf_a / pdf_b
    return q * q / (1.0 + q * q)


@wp.func
def max_component(v: wp.vec3) -> float:
    return wp.max(v[0], wp.max(v[1], v[2]))


@wp.func
def r2_point(shift: wp.vec2, n: int) -> wp.vec2:
    """Point n of the R2 low-discrepancy sequence, toroidally shifted (Cranley-Patterson rotation)."""
    fn = float(n)
    x = shift[0] + fn * R2_A1
    y = shift[1] + fn * R2_A2
    return wp.vec2(x - wp.floor(x), y - wp.floor(y))


@wp.func
def uniform_sphere(u: wp.vec2) -> wp.vec3:
    z = 1.0 - 2.0 * u[0]
    r = wp.sqrt(wp.max(0.0, 1.0 - z * z))
    phi = 2.0 * wp.pi * u[1]
    return wp.vec3(r * wp.cos(phi), z, r * wp.sin(phi))


@wp.func
def camera_ray_direction(cam: CameraData, fx: float, fy: float) -> wp.vec3:
    """Direction through film coordinates (fx, fy) in [0, 1]^2, fy = 0 at the top row."""
    x = cam.window_min[0] + cam.window_size[0] * fx
    y = cam.window_min[1] + cam.window_size[1] * (1.0 - fy)
    return wp.normalize(cam.world_from_camera * wp.vec3(x, y, -1.0))


@wp.struct
class NoSdfData:
    """Stands in for the SDF data in the kernel signature of scenes without SDF solids."""

    unused: int


def _sdf_funcs(sdf_geometry):
    """The SDF intersect/occluded funcs and data type, or empty ones for a scene without SDFs."""
    if sdf_geometry is not None:
        from ..geometry.sdf import SdfData

        return sdf_geometry.intersect, sdf_geometry.occluded, SdfData
    SdfData = NoSdfData

    @wp.func
    def no_sdf_intersect(data: SdfData, ro: wp.vec3, rd: wp.vec3, t_max: float, cone: float) -> Hit:
        return miss()

    @wp.func
    def no_sdf_occluded(data: SdfData, ro: wp.vec3, rd: wp.vec3, t_max: float, cone: float) -> bool:
        return False

    return no_sdf_intersect, no_sdf_occluded, SdfData


def _kernel_cache_key(features: Features, mesh_funcs, sdf_geometry):
    return (features, id(mesh_funcs[0]) if mesh_funcs else None, id(sdf_geometry.intersect) if sdf_geometry else None)


_kernels: dict = {}


def make_trace_kernel(features: Features, mesh_funcs, sdf_geometry):
    """Build (or reuse) the path-tracing kernel for this feature set.

    ``mesh_funcs``: (intersect, occluded) from warp_ibl.geometry.meshes, or None.
    ``sdf_geometry``: the SdfGeometry of warp_ibl.geometry.sdf, or None.
    """
    key = _kernel_cache_key(features, mesh_funcs, sdf_geometry)
    kernel = _kernels.get(key)
    if kernel is None:
        kernel = _build_trace_kernel(features, mesh_funcs, sdf_geometry)
        _kernels[key] = kernel
    return kernel


def _build_trace_kernel(features: Features, mesh_funcs, sdf_geometry):
    if features.strategy not in STRATEGIES:
        raise ValueError(f"strategy must be one of {STRATEGIES}, got {features.strategy!r}")
    if features.env_sampling not in ENV_SAMPLINGS:
        raise ValueError(f"env_sampling must be one of {ENV_SAMPLINGS}, got {features.env_sampling!r}")
    if features.sampler not in SAMPLERS:
        raise ValueError(f"sampler must be one of {SAMPLERS}, got {features.sampler!r}")
    use_nee = features.strategy != "bsdf"
    use_mis = features.strategy == "mis"
    # Without NEE, BSDF-sampled rays that escape carry the whole estimate; without MIS, NEE owns direct
    # light after non-delta bounces and escaped BSDF rays only count after delta bounces (or the camera).
    env_importance = features.env_sampling == "importance"
    low_discrepancy = features.sampler == "lowdiscrepancy"
    has_shapes = bool(features.shape_kinds)
    intersect_shapes, occluded_shapes = make_shape_funcs(features.shape_kinds or (0,), features.has_textures)
    has_meshes = mesh_funcs is not None
    has_sdf = sdf_geometry is not None
    if has_meshes:
        mesh_intersect, mesh_occluded = mesh_funcs
    else:
        mesh_intersect, mesh_occluded = _no_mesh_funcs()
    sdf_intersect, sdf_occluded, SdfData = _sdf_funcs(sdf_geometry)
    surface_at = make_surface_at(features.has_textures)

    @wp.func
    def scene_intersect(
        shapes: ShapesData, meshes: MeshesData, sdf: SdfData, ro: wp.vec3, rd: wp.vec3, cone: float
    ) -> Hit:
        best = miss()
        if wp.static(has_shapes):
            h = intersect_shapes(shapes, ro, rd, best.t)
            if h.t < best.t:
                best = h
        if wp.static(has_meshes):
            h = mesh_intersect(meshes, ro, rd, best.t)
            if h.t < best.t:
                best = h
        if wp.static(has_sdf):
            h = sdf_intersect(sdf, ro, rd, best.t, cone)
            if h.t < best.t:
                best = h
        return best

    @wp.func
    def scene_occluded(
        shapes: ShapesData, meshes: MeshesData, sdf: SdfData, ro: wp.vec3, rd: wp.vec3, cone: float
    ) -> bool:
        if wp.static(has_shapes):
            if occluded_shapes(shapes, ro, rd, T_MISS):
                return True
        if wp.static(has_meshes):
            if mesh_occluded(meshes, ro, rd, T_MISS):
                return True
        if wp.static(has_sdf):
            if sdf_occluded(sdf, ro, rd, T_MISS, cone):
                return True
        return False

    @wp.func
    def light_sample(env: EnvData, pool: wp.array(dtype=wp.vec4), u: wp.vec2, from_pool: int) -> EnvSample:
        """An NEE direction: importance-sampled from the pass's light pool (or, for a low-discrepancy point,
        by inverting the CDFs at that point), or uniform over the sphere."""
        if wp.static(env_importance):
            if from_pool != 0:
                return pooled_sample(pool, u[0])
            return env_sample(env, u)
        ls = EnvSample()
        ls.direction = uniform_sphere(u)
        ls.radiance = env_radiance(env, ls.direction)
        ls.pdf = INV_4PI
        return ls

    @wp.func
    def escaped_weight(prev_delta: int, prev_pdf: float, light_pdf: float) -> float:
        """Weight of environment light found by a BSDF-sampled ray (the camera ray counts as delta)."""
        if prev_delta != 0:
            return 1.0
        if wp.static(not use_nee):
            return 1.0
        if wp.static(use_mis):
            if wp.static(env_importance):
                return power_heuristic(prev_pdf, light_pdf)
            return power_heuristic(prev_pdf, INV_4PI)
        return 0.0

    @wp.kernel(enable_backward=False, module="unique")
    def trace_pass(
        cam: CameraData,
        env: EnvData,
        materials: wp.array(dtype=MaterialRecord),
        textures: TextureData,
        shapes: ShapesData,
        meshes: MeshesData,
        sdf: SdfData,
        width: int,
        height: int,
        row_start: int,
        row_step: int,
        seed: int,
        pass_seed: int,
        sample_index: int,
        max_depth: int,
        accum: wp.array2d(dtype=wp.vec3),
        nonfinite: wp.array(dtype=int),
        light_pool: wp.array(dtype=wp.vec4),
        use_light_pool: int,
    ):
        ty, x = wp.tid()
        y = row_start + ty * row_step
        if y >= height:
            return
        pixel = y * width + x
        rng = wp.rand_init(pass_seed, pixel)

        # Anti-aliasing: a fresh jitter inside the pixel each pass (box filter).
        jitter = wp.vec2(wp.randf(rng), wp.randf(rng))
        # Low-discrepancy dimensions for the pixel and the first bounce: the per-pixel shifts stay fixed
        # over passes (seeded without the pass index), the sequence index is the pass.
        ld_light = wp.vec2(0.0)
        ld_bsdf = wp.vec2(0.0)
        if wp.static(low_discrepancy):
            shifts = wp.rand_init(seed, pixel)
            jitter = r2_point(wp.vec2(wp.randf(shifts), wp.randf(shifts)), sample_index)
            ld_light = r2_point(wp.vec2(wp.randf(shifts), wp.randf(shifts)), sample_index)
            ld_bsdf = r2_point(wp.vec2(wp.randf(shifts), wp.randf(shifts)), sample_index)
        fx = (float(x) + jitter[0]) / float(width)
        fy = (float(y) + jitter[1]) / float(height)
        ro = cam.origin
        rd = camera_ray_direction(cam, fx, fy)
        cone = cam.pixel_cone

        radiance = wp.vec3(0.0)
        throughput = wp.vec3(1.0)
        prev_pdf = float(0.0)
        prev_delta = int(1)  # the camera ray is not MIS-weighted

        for depth in range(max_depth):
            # `depth` surface interactions precede this ray, so it is segment depth + 1 of the path.
            hit = scene_intersect(shapes, meshes, sdf, ro, rd, cone)
            if hit.t >= T_MISS:
                seen = env_eval(env, rd)  # radiance and NEE pdf from one texel lookup
                radiance += wp.cw_mul(throughput, seen.radiance) * escaped_weight(prev_delta, prev_pdf, seen.pdf)
                break

            p = ro + rd * hit.t
            wo = -rd
            surface = surface_at(materials, textures, hit.material, hit.uv)
            radiance += wp.cw_mul(throughput, surface.emission)
            if depth + 1 >= max_depth:
                break

            u_light = wp.vec2(wp.randf(rng), wp.randf(rng))
            u_bsdf = wp.vec3(wp.randf(rng), wp.randf(rng), wp.randf(rng))
            from_pool = use_light_pool
            if wp.static(low_discrepancy):
                if depth == 0:
                    u_light = ld_light
                    from_pool = 0  # a pool entry chosen by a low-discrepancy index would lose the stratification
                    # bsdf_sample picks the lobe with u.x and the direction with (u.y, u.z).
                    u_bsdf = wp.vec3(u_bsdf[0], ld_bsdf[0], ld_bsdf[1])

            # Next-event estimation towards the environment.
            if wp.static(use_nee) and bsdf_has_smooth_lobe(surface) != 0:
                light = light_sample(env, light_pool, u_light, from_pool)
                if light.pdf > 0.0:
                    f, light_bsdf_pdf = bsdf_eval_pdf(surface, hit.normal, wo, light.direction)
                    # The light must leave on the side the BSDF scatters to, judged by the true
                    # surface (shading normals must not let light leak through).
                    if max_component(f) > 0.0:
                        shadow_origin = offset_origin(p, hit.geo_normal, light.direction)
                        if not scene_occluded(shapes, meshes, sdf, shadow_origin, light.direction, cone):
                            weight = float(1.0)
                            if wp.static(use_mis):
                                weight = power_heuristic(light.pdf, light_bsdf_pdf)
                            radiance += wp.cw_mul(wp.cw_mul(throughput, f), light.radiance) * (weight / light.pdf)

            # Continue the path by sampling the BSDF.
            bs = bsdf_sample(surface, hit.normal, wo, u_bsdf)
            if bs.valid == 0:
                break
            throughput = wp.cw_mul(throughput, bs.weight)
            prev_pdf = bs.pdf
            prev_delta = bs.delta
            ro = offset_origin(p, hit.geo_normal, bs.wi)
            rd = bs.wi

            if depth + 1 >= RR_START:
                survive = wp.min(max_component(throughput), RR_MAX_SURVIVAL)
                if wp.randf(rng) >= survive:
                    break
                throughput = throughput / survive

        if wp.isfinite(radiance):
            accum[y, x] = accum[y, x] + radiance
        else:
            wp.atomic_add(nonfinite, 0, 1)

    @wp.kernel(enable_backward=False, module="unique")
    def coverage_pass(
        cam: CameraData,
        shapes: ShapesData,
        meshes: MeshesData,
        sdf: SdfData,
        width: int,
        height: int,
        mask: wp.array2d(dtype=wp.int32),
    ):
        y, x = wp.tid()
        rd = camera_ray_direction(cam, (float(x) + 0.5) / float(width), (float(y) + 0.5) / float(height))
        hit = scene_intersect(shapes, meshes, sdf, cam.origin, rd, cam.pixel_cone)
        if hit.t < T_MISS:
            mask[y, x] = 1

    return trace_pass, coverage_pass


@functools.cache
def _no_mesh_funcs():
    @wp.func
    def no_mesh_intersect(data: MeshesData, ro: wp.vec3, rd: wp.vec3, t_max: float) -> Hit:
        return miss()

    @wp.func
    def no_mesh_occluded(data: MeshesData, ro: wp.vec3, rd: wp.vec3, t_max: float) -> bool:
        return False

    return no_mesh_intersect, no_mesh_occluded
