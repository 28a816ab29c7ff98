"""The path-tracing kernel, specialized to the scene.

Unidirectional path tracing with next-event estimation towards the light and BSDF sampling, combined by
multiple importance sampling (power heuristic) with the same light pdf on both sides. Path length follows
Mitsuba's ``max_depth``: 1 shows only what the camera sees of the environment and emitters, 2 adds direct
lighting, and so on.

The kernel is assembled from three parts a reader can follow one at a time:

- scene queries: ``geometry.scene_geometry.make_scene_queries`` chains the present geometry kinds'
  ``intersect`` / ``occluded`` (a kind the scene lacks compiles no code);
- light sampling: ``lights.light_set``'s ``sample`` / ``escaped`` / ``hit`` / ``occluded`` (one set for every
  light kind, with the selection probability folded into its pdfs);
- the path loop: ``_path_kernels`` below (camera ray, NEE, BSDF sampling, MIS, Russian roulette).

``make_trace_kernel(features, queries, light)`` builds (or reuses) the kernels; ``Features`` is the
value-keyed cache key, so each distinct scene structure compiles once per process (and once per machine,
thanks to Warp's kernel cache).
"""

from dataclasses import dataclass

import warp as wp

from ..geometry.hit import T_MISS, Hit, spawn_origin
from ..lights.light_set import SHADOW_T_SCALE
from ..lights.records import AREA_KINDS, KIND_DISTANT
from ..materials.alpha import make_alpha_queries
from ..materials.bsdf import BsdfSample, SurfaceParams, bsdf_funcs, is_lambertian, opaque_spec_probability
from ..materials.normal_map import consistent_sides, mapped_normal, pick_transmission
from ..materials.preview_surface import MaterialFeatures
from ..materials.textures import make_surface_at
from .camera_rays import camera_ray
from .launch import PassInputs, SceneInputs
from .sobol import pixel_seed, sobol_2d

# Russian roulette starts after this many surface interactions (as Mitsuba 3's default rr_depth = 5); survival
# probability is capped below 1 so very bright throughputs still terminate eventually. Starting earlier cut
# paths whose survivors then met a small sun with weight 1 / q: from 3 to 5, relMSE at 16 spp fell to 0.80x on
# race, 0.26x on default (its sun's caustics), 0.69x on lights_100, at the same CPU time (docs/benchmarking.md).
RR_START = 5
RR_MAX_SURVIVAL = 0.95
# Diagnostics (scripts/bench_fireflies.py): when > 0 at kernel build time, every contribution whose largest
# channel exceeds this is printed (``FF`` lines: pixel, pass, event, the path's materials and lobes, weights).
# 0 compiles none of it; set it before the first kernel is built, in a process of its own.
FIREFLY_LOG = 0.0


@dataclass(frozen=True)
class Features:
    """What the kernel is specialized to; one compiled kernel per distinct value."""

    geometry_key: tuple  # SceneGeometry.key: the geometry kinds present and what their queries depend on
    light_key: object  # lights.light_set.LightSetKey: the light kinds present, environment options, selection
    has_textures: bool
    strategy: str = "mis"  # "mis": NEE + BSDF sampling, power heuristic; "nee": NEE only; "bsdf": BSDF only
    sampler: str = "sobol"  # or "independent" (PCG numbers for every dimension)
    aovs: tuple[str, ...] = ()  # the AOV films the kernel fills (renderer.passes.AOV_NAMES), () for none
    # The albedo and normal AOVs taken through delta (perfectly specular) vertices, at the first non-delta one,
    # the albedo times the chain's tint (OIDN's advice for mirrors and smooth glass); False: at the first hit.
    specular_guides: bool = False
    materials: MaterialFeatures = MaterialFeatures()  # texture inputs, alpha test, normal maps (preview_surface)
    adaptive: bool = False  # adaptive sampling: retired pixels (frame.active == 0) take no sample (renderer.adaptive)
    light_samples: int = 1  # NEE samples at the first hit (deeper hits take one), combined by multi-sample MIS


STRATEGIES = ("mis", "nee", "bsdf")
SAMPLERS = ("independent", "sobol")
# Sobol points lower relMSE at equal time (bench_ab --error) by 0.35x on Teapot under studio.exr, 0.70x on race.
DEFAULT_SAMPLER = "sobol"

# Sobol dimension pairs per bounce (light sample; BSDF direction; lobe choice + light choice), after pair 0,
# the pixel jitter.
SOBOL_PAIRS_PER_BOUNCE = wp.constant(3)
# Bounces past this many use independent numbers: a Sobol point costs ~5x a PCG pair, and the deep
# dimensions of a path gain little from stratification.
SOBOL_DEPTH = wp.constant(2)
FIRST_LIGHT_PAIR = wp.constant(1)  # the first bounce's light-sample pair (pair 1 + SOBOL_PAIRS_PER_BOUNCE * depth)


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


_kernels: dict = {}


def make_trace_kernel(features: Features, queries, light_funcs):
    """The (trace, coverage) kernels for this feature set, built once per distinct ``features``.

    ``queries``: the scene's (intersect, occluded) over ``GeometryData`` (``make_scene_queries``);
    ``light_funcs``: ``lights.light_set.light_set_funcs(features.light_key)``. Both are determined by
    ``features`` (their modules cache them by the same keys), so the cache is keyed by ``features`` alone.
    """
    kernels = _kernels.get(features)
    if kernels is None:
        kernels = _path_kernels(features, queries, light_funcs)
        _kernels[features] = kernels
    return kernels


def _path_kernels(features: Features, queries, light_funcs):
    if features.strategy not in STRATEGIES:
        raise ValueError(f"strategy must be one of {STRATEGIES}, got {features.strategy!r}")
    if features.sampler not in SAMPLERS:
        raise ValueError(f"sampler must be one of {SAMPLERS}, got {features.sampler!r}")
    use_nee = features.strategy != "bsdf"
    if features.light_samples < 1:
        raise ValueError(f"light_samples must be at least 1, got {features.light_samples}")
    first_light_samples = features.light_samples if use_nee else 1
    use_mis = features.strategy == "mis"
    # Without NEE, BSDF-sampled rays that escape carry the whole estimate; without MIS, NEE owns direct
    # light after non-delta bounces and escaped BSDF rays only count after delta bounces (or the camera).
    use_sobol = features.sampler == "sobol"
    want_albedo = "albedo" in features.aovs
    want_normal = "normal" in features.aovs
    want_depth = "depth" in features.aovs
    want_first_hit = want_albedo or want_normal or want_depth
    want_guides = features.specular_guides and (want_albedo or want_normal)
    want_variance = "variance" in features.aovs
    adaptive = features.adaptive
    scene_intersect, scene_occluded = queries
    light_sample, light_escaped, light_hit, light_occluded = light_funcs
    multiple_lights = features.light_key.multiple
    has_area_lights = bool(set(features.light_key.kinds) & set(AREA_KINDS))
    has_cones = KIND_DISTANT in features.light_key.kinds  # distant lights with an extent: escaping rays see them
    has_environment = features.light_key.environment is not None
    mf = features.materials
    surface_at = make_surface_at(mf.texture_inputs)
    has_alpha = mf.alpha
    has_normal_maps = mf.normal_maps
    mixed_transmission = mf.mixed_transmission
    # The clear coat and the thin-walled slab only where present.
    bsdf_eval_pdf, bsdf_sample, bsdf_has_smooth_lobe = bsdf_funcs(mf.coat, mf.thin_walled)
    alpha_intersect, alpha_occluded = make_alpha_queries(scene_intersect)
    firefly_log = float(FIREFLY_LOG)
    log_fireflies = firefly_log > 0.0

    @wp.func
    def intersect(scene: SceneInputs, ro: wp.vec3, rd: wp.vec3, t_max: float, cone: float, seed: int) -> Hit:
        """The scene's nearest hit; with cut-outs or partial opacity, the nearest one the alpha test keeps."""
        if wp.static(has_alpha):
            return alpha_intersect(scene.geometry, scene.materials, scene.textures, ro, rd, t_max, cone, seed)
        return scene_intersect(scene.geometry, ro, rd, t_max, cone)

    @wp.func
    def occluded(scene: SceneInputs, ro: wp.vec3, rd: wp.vec3, t_max: float, cone: float, seed: int) -> bool:
        if wp.static(has_alpha):
            return alpha_occluded(scene.geometry, scene.materials, scene.textures, ro, rd, t_max, cone, seed)
        return scene_occluded(scene.geometry, ro, rd, t_max, cone)

    @wp.func
    def escaped_weight(prev_delta: int, prev_pdf: float, light_pdf: float) -> float:
        """Weight of light found by a BSDF-sampled ray (the camera ray counts as delta). ``light_pdf`` is the
        NEE pdf times the number of light samples taken at the vertex the ray left (Veach's n_i p_i)."""
        if prev_delta != 0:
            return 1.0
        if wp.static(not use_nee):
            return 1.0
        if wp.static(use_mis):
            return power_heuristic(prev_pdf, light_pdf)
        return 0.0

    @wp.func
    def guide_albedo_escaped(guide_open: int, depth: int, tint: wp.vec3, emitted: wp.vec3, albedo: wp.vec3) -> wp.vec3:
        """specular_guides: the albedo of a path that left a delta chain for an emitter (the environment): the
        chain's tint times the emitted radiance mapped into [0, 1) by x / (1 + x), so the denoiser sees what a
        mirror or glass shows as texture; ``albedo`` where the guides have closed or the camera saw it directly."""
        if guide_open == 0 or depth == 0:
            return albedo
        return wp.cw_mul(tint, wp.cw_div(emitted, emitted + wp.vec3(1.0)))

    @wp.func
    def log_contribution(x: int, y: int, sample: int, depth: int, kind: int, c: wp.vec3, mis: float,
                         path: wp.vec2i, weights: wp.vec3, pdf_bsdf: float, pdf_light: float):  # fmt: skip
        """FIREFLY_LOG: one line per large contribution ``c``. kind 1: NEE, 2: escaped ray (environment, distant
        lights), 3: area light hit. path: the materials, a hex digit per vertex (material index + 1, the first
        vertex leading), and the lobes, an octal digit per vertex in the same order (1: the specular lobe chosen,
        2: delta, 4: transmitted); weights: the first two vertices' BSDF weights and the roulette's 1 / survival
        product; the pdfs are the last vertex's (BSDF and light)."""
        m = max_component(c)
        if m > wp.static(firefly_log):
            wp.printf("FF %d %d %d %d %d %x %o %g %g %g %g %g %g %g\n", x, y, sample, depth, kind, path[0], path[1],
                      m, mis, weights[0], weights[1], weights[2], pdf_bsdf, pdf_light)  # fmt: skip

    @wp.func
    def lobe_code(surface: SurfaceParams, n: wp.vec3, wo: wp.vec3, u0: float, bs: BsdfSample) -> int:
        """FIREFLY_LOG: which lobe bsdf_sample took (see log_contribution)."""
        code = int(0)
        cos_o = wp.dot(wo, n)
        if bs.delta != 0:
            code = code + 2
        if wp.dot(bs.wi, n) * cos_o < 0.0:
            code = code + 4
        if surface.dielectric == 0 and is_lambertian(surface) == 0:
            if u0 < opaque_spec_probability(surface, wp.abs(cos_o)):
                code = code + 1
        return code

    @wp.kernel(enable_backward=False, module="unique")
    def trace_pass(scene: SceneInputs, frame: PassInputs):
        ty, x = wp.tid()
        y = frame.row_start + ty * frame.row_step
        if y >= frame.height:
            return
        if wp.static(adaptive):
            if frame.active[y, x] == 0:
                return
        width = frame.width
        pixel = y * width + x
        rng = wp.rand_init(frame.pass_seed, pixel)

        # Anti-aliasing: a fresh jitter inside the pixel each pass (box filter).
        jitter = wp.vec2(wp.randf(rng), wp.randf(rng))
        sobol_seed = wp.uint32(0)
        if wp.static(use_sobol):
            # One Sobol point per pair of path dimensions; the pixel's scrambles stay fixed over passes
            # (seeded without the pass index) and the pass is the index along the sequence.
            sobol_seed = pixel_seed(frame.seed, pixel)
            jitter = sobol_2d(sobol_seed, 0, frame.sample_index)
        fx = (float(x) + jitter[0]) / float(width)
        fy = (float(y) + jitter[1]) / float(frame.height)
        cam = scene.camera
        primary = camera_ray(cam, fx, fy)
        ro = primary.origin
        rd = primary.direction
        t_max = primary.t_max  # the far clipping plane, for the camera ray only
        cone = cam.pixel_cone

        radiance = wp.vec3(0.0)
        throughput = wp.vec3(1.0)
        eta_scale = float(1.0)  # product of the refractions' 1/eta^2 in throughput (for the roulette only)
        prev_pdf = float(0.0)
        prev_delta = int(1)  # the camera ray is not MIS-weighted
        prev_light_samples = float(1.0)  # NEE samples taken at the vertex the current ray left
        first_albedo = wp.vec3(0.0)
        first_normal = wp.vec3(0.0)
        first_depth = wp.vec2(0.0)
        guide_tint = wp.vec3(1.0)  # specular_guides: the delta chain's weight so far (refraction's 1/eta^2 out)
        guide_open = int(wp.static(int(want_guides)))  # 1 while the guides look past delta vertices
        log_path = wp.vec2i(0, 0)  # FIREFLY_LOG's record of the path (log_contribution)
        log_weights = wp.vec3(0.0, 0.0, 1.0)

        for depth in range(frame.max_depth):
            # `depth` surface interactions precede this ray, so it is segment depth + 1 of the path.
            seed = int(0)
            if wp.static(has_alpha):
                seed = wp.randi(rng)
            hit = intersect(scene, ro, rd, t_max, cone, seed)
            t_max = T_MISS
            if wp.static(has_area_lights):
                # Area lights are opaque emitters: a ray that reaches one ends there, weighted by MIS with
                # the pdf NEE had of choosing this light and this direction.
                lit = light_hit(scene.lights, scene.textures, ro, rd, hit.t)
                if lit.distance < hit.t:
                    w = escaped_weight(prev_delta, prev_pdf, lit.pdf * prev_light_samples)
                    c = wp.cw_mul(throughput, lit.radiance) * w
                    radiance += c
                    if wp.static(log_fireflies):
                        log_contribution(x, y, frame.sample_index, depth, 3, c, w, log_path, log_weights, prev_pdf,
                                         lit.pdf)  # fmt: skip
                    if wp.static(want_guides):
                        first_albedo = guide_albedo_escaped(guide_open, depth, guide_tint, lit.radiance, first_albedo)
                    break
            if hit.t >= T_MISS:
                if wp.static(has_cones):
                    for j in range(scene.lights.escaped_count):
                        seen = light_escaped(scene.lights, j, rd)
                        w = escaped_weight(prev_delta, prev_pdf, seen.pdf * prev_light_samples)
                        c = wp.cw_mul(throughput, seen.radiance) * w
                        radiance += c
                        if wp.static(log_fireflies):
                            log_contribution(x, y, frame.sample_index, depth, 2, c, w, log_path, log_weights,
                                             prev_pdf, seen.pdf)  # fmt: skip
                elif wp.static(has_environment):
                    seen = light_escaped(scene.lights, 0, rd)  # radiance and NEE pdf from one texel lookup
                    w = escaped_weight(prev_delta, prev_pdf, seen.pdf * prev_light_samples)
                    c = wp.cw_mul(throughput, seen.radiance) * w
                    radiance += c
                    if wp.static(log_fireflies):
                        log_contribution(x, y, frame.sample_index, depth, 2, c, w, log_path, log_weights, prev_pdf,
                                         seen.pdf)  # fmt: skip
                    if wp.static(want_guides):
                        first_albedo = guide_albedo_escaped(guide_open, depth, guide_tint, seen.radiance, first_albedo)
                break

            p = ro + rd * hit.t
            # p carries float32 error of (|ro| + t) ulps: the spawn offset covers it (geometry.hit)
            extent = wp.max(wp.max(wp.abs(ro[0]), wp.abs(ro[1])), wp.abs(ro[2])) + hit.t
            wo = -rd
            surface = surface_at(scene.materials, scene.textures, hit.material, hit.uv)
            if wp.static(mixed_transmission):
                surface = pick_transmission(scene.materials, hit.material, surface, wp.randf(rng))
            n = hit.normal
            if wp.static(has_normal_maps):
                n = mapped_normal(scene.materials, scene.textures, hit, wo)
            radiance += wp.cw_mul(throughput, surface.emission)
            if wp.static(want_first_hit):
                if depth == 0:  # the AOVs of the first visible surface
                    first_albedo = surface.base_color
                    first_normal = hit.normal
                    if wp.dot(first_normal, rd) > 0.0:
                        first_normal = -first_normal  # facing the camera
                    forward = wp.normalize(cam.world_from_camera * wp.vec3(0.0, 0.0, -1.0))
                    first_depth = wp.vec2(wp.dot(p - cam.origin, forward), 1.0)
            if wp.static(want_guides):
                if guide_open != 0:
                    if bsdf_has_smooth_lobe(surface) != 0 or depth + 1 >= frame.max_depth:
                        guide_open = 0  # the first non-delta vertex (or the path's last): the guides' surface
                        first_albedo = wp.cw_mul(guide_tint, surface.base_color)
                        first_normal = hit.normal
                        if wp.dot(first_normal, rd) > 0.0:
                            first_normal = -first_normal
            if depth + 1 >= frame.max_depth:
                break

            u_light = wp.vec2(wp.randf(rng), wp.randf(rng))
            u_bsdf = wp.vec3(wp.randf(rng), wp.randf(rng), wp.randf(rng))
            u_select = float(0.0)
            if wp.static(multiple_lights):
                u_select = wp.randf(rng)
            if wp.static(use_sobol):
                if depth < SOBOL_DEPTH:
                    pair = 1 + SOBOL_PAIRS_PER_BOUNCE * depth
                    u_light = sobol_2d(sobol_seed, pair, frame.sample_index)
                    direction = sobol_2d(sobol_seed, pair + 1, frame.sample_index)
                    # bsdf_sample picks the lobe with u.x and the direction with (u.y, u.z).
                    u_bsdf = wp.vec3(u_bsdf[0], direction[0], direction[1])
                    # The third pair (lobe choice, light choice) only where something is chosen: a Lambertian
                    # surface has one lobe, and one light needs no choice (the PCG numbers stand in).
                    chooses = int(wp.static(int(multiple_lights)))
                    if chooses == 0 and is_lambertian(surface) == 0:
                        chooses = 1
                    if chooses != 0:
                        lobe_select = sobol_2d(sobol_seed, pair + 2, frame.sample_index)
                        u_bsdf = wp.vec3(lobe_select[0], direction[0], direction[1])
                        u_select = lobe_select[1]

            # Next-event estimation towards the light: one sample, or light_samples at the first hit, where a
            # shadow ray costs little against the camera path that reached it. With n light samples and one
            # BSDF sample, multi-sample MIS (Veach 1997, 9.2.2) weighs each by the power heuristic of n p_light
            # against p_bsdf and divides the light samples' sum by n.
            n_light = int(1)
            if wp.static(first_light_samples > 1):
                if depth == 0:
                    n_light = wp.static(first_light_samples)
            nee_scale = float(n_light)
            for k in range(n_light):
                if n_light > 1:  # the first hit (depth 0), taking several samples
                    if wp.static(use_sobol):
                        # The n samples are points n i .. n i + n - 1 of the light pair's sequence (i: the pass):
                        # an aligned block, so a (0, log2 n, 2)-net for n a power of two, and the whole
                        # render's light samples stay one stratified sequence.
                        u_light = sobol_2d(sobol_seed, FIRST_LIGHT_PAIR, frame.sample_index * n_light + k)
                    elif k > 0:
                        u_light = wp.vec2(wp.randf(rng), wp.randf(rng))
                    if wp.static(multiple_lights):
                        if k > 0:
                            u_select = wp.randf(rng)
                if wp.static(use_nee) and bsdf_has_smooth_lobe(surface) != 0:
                    light = light_sample(scene.lights, scene.textures, p, u_select, u_light)
                    if light.pdf > 0.0:
                        f, light_bsdf_pdf = bsdf_eval_pdf(surface, n, wo, light.direction)
                        if wp.static(has_normal_maps):
                            if not consistent_sides(n, hit.geo_normal, wo, light.direction):
                                f = wp.vec3(0.0)
                        # The light must leave on the side the BSDF scatters to, judged by the true
                        # surface (shading normals must not let light leak through).
                        if max_component(f) > 0.0:
                            shadow_origin = spawn_origin(p, hit.geo_normal, light.direction, extent)
                            # Stop short of the sampled point, which lies on the light itself.
                            t_shadow = light.distance
                            if t_shadow < T_MISS:
                                t_shadow = t_shadow * SHADOW_T_SCALE
                            shadow_seed = int(0)
                            if wp.static(has_alpha):
                                shadow_seed = wp.randi(rng)
                            blocked = occluded(scene, shadow_origin, light.direction, t_shadow, cone, shadow_seed)
                            if wp.static(has_area_lights):
                                if not blocked:
                                    blocked = light_occluded(scene.lights, shadow_origin, light.direction, t_shadow,
                                                             light.light)  # fmt: skip
                            if not blocked:
                                weight = float(1.0)
                                if wp.static(use_mis):
                                    if light.delta == 0:
                                        weight = power_heuristic(light.pdf * nee_scale, light_bsdf_pdf)
                                contribution = wp.cw_mul(wp.cw_mul(throughput, f), light.radiance)
                                radiance += contribution * (weight / (light.pdf * nee_scale))
                                if wp.static(log_fireflies):
                                    here = wp.vec2i(log_path[0] * 16 + hit.material + 1, log_path[1])  # + this vertex
                                    log_contribution(x, y, frame.sample_index, depth, 1,
                                                     contribution * (weight / (light.pdf * nee_scale)), weight, here,
                                                     log_weights, light_bsdf_pdf, light.pdf)  # fmt: skip

            # Continue the path by sampling the BSDF.
            bs = bsdf_sample(surface, n, wo, u_bsdf)
            if bs.valid == 0:
                break
            if wp.static(has_normal_maps):
                if not consistent_sides(n, hit.geo_normal, wo, bs.wi):
                    break  # the mapped normal would send the path through the surface: absorbed
            throughput = wp.cw_mul(throughput, bs.weight)
            eta_scale = eta_scale * bs.eta_scale
            if wp.static(log_fireflies):
                log_path = wp.vec2i(log_path[0] * 16 + hit.material + 1, log_path[1] * 8 + lobe_code(surface, n, wo,
                                    u_bsdf[0], bs))  # fmt: skip
                if depth < 2:
                    log_weights[depth] = max_component(bs.weight)
            if wp.static(want_guides):
                if guide_open != 0:
                    guide_tint = wp.cw_mul(guide_tint, bs.weight) / bs.eta_scale
            prev_pdf = bs.pdf
            prev_delta = bs.delta
            prev_light_samples = nee_scale
            ro = spawn_origin(p, hit.geo_normal, bs.wi, extent)
            rd = bs.wi

            if depth + 1 >= RR_START:
                # Judged without the 1/eta^2 of refractions: inside glass the radiance scale is not a loss.
                survive = wp.min(max_component(throughput) / eta_scale, RR_MAX_SURVIVAL)
                if wp.randf(rng) >= survive:
                    break
                throughput = throughput / survive
                if wp.static(log_fireflies):
                    log_weights[2] = log_weights[2] / survive

        if wp.isfinite(radiance):
            frame.accum[y, x] = frame.accum[y, x] + radiance
            if wp.static(want_variance):
                frame.accum_sq[y, x] = frame.accum_sq[y, x] + wp.cw_mul(radiance, radiance)
        else:
            wp.atomic_add(frame.nonfinite, 0, 1)
        if wp.static(want_albedo):
            frame.aov_albedo[y, x] = frame.aov_albedo[y, x] + first_albedo
        if wp.static(want_normal):
            frame.aov_normal[y, x] = frame.aov_normal[y, x] + first_normal
        if wp.static(want_depth):
            frame.aov_depth[y, x] = frame.aov_depth[y, x] + first_depth

    @wp.kernel(enable_backward=False, module="unique")
    def coverage_pass(scene: SceneInputs, width: int, height: int, mask: wp.array2d(dtype=wp.int32)):
        y, x = wp.tid()
        cam = scene.camera
        ray = camera_ray(cam, (float(x) + 0.5) / float(width), (float(y) + 0.5) / float(height))
        hit = intersect(scene, ray.origin, ray.direction, ray.t_max, cam.pixel_cone, 0)
        if hit.t < T_MISS:
            mask[y, x] = 1

    return trace_pass, coverage_pass
