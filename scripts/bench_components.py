"""Cost of the path tracer's building blocks, in ns per call on one CPU thread.

    python scripts/bench_components.py [--env FILE]

Each kernel calls one building block 100 times per thread on fresh random inputs; the best of 5 launches
is reported, with a random-direction baseline for reference. It answers "what limits the throughput": the
numbers add up to the cost of a bounce (intersect + NEE + BSDF sampling).
"""

import argparse
import sys
import time
from pathlib import Path

import warp as wp

ROOT = Path(__file__).resolve().parents[1]

from warp_ibl.geometry.shapes import AXIS_RECT, ROUND_SPHERE, ShapesData, make_shape_funcs, shape_kinds, upload_shapes  # noqa: E402
from warp_ibl.lights.default_env import load_environment, make_default_environment  # noqa: E402
from warp_ibl.lights.envmap import (  # noqa: E402
    EnvData,
    build_env_tables,
    env_eval,
    env_sample,
    pooled_sample,
    upload_env,
)
from warp_ibl.materials.bsdf import SurfaceParams, bsdf_eval_pdf, bsdf_sample, make_surface_params  # noqa: E402
from warp_ibl.testing.envmap_batch import light_pool  # noqa: E402
from warp_ibl.usd.loader import load_scene  # noqa: E402

CALLS = 100


@wp.func
def direction_from(u: wp.vec3) -> wp.vec3:
    return wp.normalize(u - wp.vec3(0.5))


def loop_kernel(data_type, body):
    """A kernel calling ``body(data, u) -> vec3`` CALLS times per thread on fresh uniform u in [0, 1)^3.

    The random numbers are drawn here and passed in: Warp passes an RNG state to a function by value.
    """

    @wp.kernel(enable_backward=False, module="unique")
    def kernel(data: data_type, out: wp.array(dtype=wp.vec3)):
        i = wp.tid()
        rng = wp.rand_init(1, i)
        acc = wp.vec3(0.0)
        for _k in range(CALLS):
            acc += body(data, wp.vec3(wp.randf(rng), wp.randf(rng), wp.randf(rng)))
        out[i] = acc

    return kernel


# The race scene's camera and a wedge of directions towards its spheres and floor.
@wp.func
def race_ray(u: wp.vec3) -> wp.vec3:
    return wp.normalize(wp.vec3(u[0] - 0.5, u[1] - 0.7, -1.0))


@wp.func
def baseline_body(data: int, u: wp.vec3) -> wp.vec3:
    return direction_from(u)


@wp.func
def bsdf_sample_body(s: SurfaceParams, u: wp.vec3) -> wp.vec3:
    return bsdf_sample(s, wp.vec3(0.0, 1.0, 0.0), wp.normalize(wp.vec3(0.3, 0.9, 0.1)), u).weight


@wp.func
def bsdf_eval_pdf_body(s: SurfaceParams, u: wp.vec3) -> wp.vec3:
    f, pdf = bsdf_eval_pdf(s, wp.vec3(0.0, 1.0, 0.0), wp.normalize(wp.vec3(0.3, 0.9, 0.1)), direction_from(u))
    return f * pdf


@wp.func
def env_sample_body(env: EnvData, u: wp.vec3) -> wp.vec3:
    ls = env_sample(env, wp.vec2(u[0], u[1]))
    return ls.radiance / ls.pdf


@wp.func
def pooled_sample_body(pool: wp.array(dtype=wp.vec4), u: wp.vec3) -> wp.vec3:
    ls = pooled_sample(pool, u[0])
    return ls.radiance / ls.pdf


@wp.func
def env_eval_body(env: EnvData, u: wp.vec3) -> wp.vec3:
    e = env_eval(env, direction_from(u))
    return e.radiance * e.pdf


# The shape funcs the renderer compiles for race.usda: round spheres and an axis-aligned rectangle, no uv.
RACE_KINDS = (ROUND_SPHERE, AXIS_RECT)
race_intersect, race_occluded = make_shape_funcs(RACE_KINDS, with_uv=False)


@wp.func
def intersect_body(data: ShapesData, u: wp.vec3) -> wp.vec3:
    h = race_intersect(data, wp.vec3(0.0, 1.5, 6.0), race_ray(u), 1.0e30)
    return wp.vec3(h.t, h.uv[0], h.normal[0])


@wp.func
def occluded_body(data: ShapesData, u: wp.vec3) -> wp.vec3:
    if race_occluded(data, wp.vec3(0.0, 1.5, 6.0), race_ray(u), 1.0e30):
        return wp.vec3(1.0)
    return wp.vec3(0.0)


def time_kernel(kernel, inputs, threads=20000, repeats=5) -> float:
    out = wp.zeros(threads, dtype=wp.vec3, device="cpu")
    wp.launch(kernel, dim=16, inputs=[*inputs, out], device="cpu")  # compile and warm up
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        wp.launch(kernel, dim=threads, inputs=[*inputs, out], device="cpu")
        wp.synchronize_device("cpu")
        best = min(best, time.perf_counter() - t0)
    return best / threads / CALLS * 1e9


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    shared_forest = ROOT.parent / "shared" / "hdri" / "forest.exr"
    ap.add_argument("--env", default=str(shared_forest) if shared_forest.is_file() else None)
    args = ap.parse_args()
    env_desc = load_environment(args.env) if args.env else make_default_environment()
    env = upload_env(build_env_tables(env_desc), "cpu")
    race_shapes = load_scene(ROOT / "usd_scenes" / "race.usda").shapes
    assert shape_kinds(race_shapes) == RACE_KINDS
    shapes = upload_shapes(race_shapes, "cpu")
    materials = {
        "Lambert": make_surface_params(base_color=(0.5, 0.5, 0.5), use_specular_workflow=True, alpha=1.0),
        "coated diffuse": make_surface_params(base_color=(0.5, 0.5, 0.5), alpha=0.25),
        "rough gold": make_surface_params(base_color=(1.0, 0.71, 0.29), metallic=1.0, alpha=0.2),
        "smooth glass": make_surface_params(base_color=(1, 1, 1), alpha=0.0, dielectric=True),
    }
    rows = [("random direction (baseline)", time_kernel(loop_kernel(int, baseline_body), [0]))]
    for name, s in materials.items():
        rows.append((f"bsdf_sample, {name}", time_kernel(loop_kernel(SurfaceParams, bsdf_sample_body), [s])))
        rows.append((f"bsdf_eval_pdf, {name}", time_kernel(loop_kernel(SurfaceParams, bsdf_eval_pdf_body), [s])))
    rows.append((f"env_sample ({env_desc.name})", time_kernel(loop_kernel(EnvData, env_sample_body), [env])))
    pool = light_pool(env, seed=1)
    pool_type = wp.array(dtype=wp.vec4)
    rows.append((f"light pool pick ({env_desc.name})", time_kernel(loop_kernel(pool_type, pooled_sample_body), [pool])))
    rows.append((f"env_eval ({env_desc.name})", time_kernel(loop_kernel(EnvData, env_eval_body), [env])))
    race = "race: 3 spheres + plane"
    rows.append((f"shapes intersect ({race})", time_kernel(loop_kernel(ShapesData, intersect_body), [shapes])))
    rows.append((f"shapes occluded ({race})", time_kernel(loop_kernel(ShapesData, occluded_body), [shapes])))
    print(f"{'building block':<48} {'ns/call':>8}")
    for name, ns in rows:
        print(f"{name:<48} {ns:8.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
