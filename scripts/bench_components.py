"""Cost of the path tracer's building blocks, in ns per call on one CPU thread.

    python scripts/bench_components.py [--env FILE]

Each kernel calls one building block 100 times per thread on fresh random inputs; the best of 5 launches
is reported (random numbers are drawn inline: Warp passes an RNG state to a function by value). The
random-direction baseline is printed for reference. It answers "what limits the throughput": the numbers
add up to the cost of a bounce (intersect + NEE + BSDF sampling).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import warp as wp

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from warp_ibl.geometry.shapes import ShapesData, intersect_shapes, occluded_shapes, upload_shapes  # noqa: E402
from warp_ibl.lights.default_env import load_environment, make_default_environment  # noqa: E402
from warp_ibl.lights.envmap import EnvData, build_env_tables, env_eval, env_sample, upload_env  # noqa: E402
from warp_ibl.materials.bsdf import SurfaceParams, bsdf_eval_pdf, bsdf_sample, make_surface_params  # noqa: E402
from warp_ibl.scene.usd_loader import load_scene  # noqa: E402

CALLS = 100


@wp.kernel(enable_backward=False)
def baseline_kernel(out: wp.array(dtype=wp.vec3)):
    i = wp.tid()
    rng = wp.rand_init(1, i)
    acc = wp.vec3(0.0)
    for _k in range(CALLS):
        acc += wp.normalize(wp.vec3(wp.randf(rng) - 0.5, wp.randf(rng) - 0.5, wp.randf(rng) - 0.5))
    out[i] = acc


@wp.kernel(enable_backward=False)
def bsdf_sample_kernel(s: SurfaceParams, out: wp.array(dtype=wp.vec3)):
    i = wp.tid()
    rng = wp.rand_init(1, i)
    acc = wp.vec3(0.0)
    n = wp.vec3(0.0, 1.0, 0.0)
    wo = wp.normalize(wp.vec3(0.3, 0.9, 0.1))
    for _k in range(CALLS):
        bs = bsdf_sample(s, n, wo, wp.vec3(wp.randf(rng), wp.randf(rng), wp.randf(rng)))
        acc += bs.weight
    out[i] = acc


@wp.kernel(enable_backward=False)
def bsdf_eval_pdf_kernel(s: SurfaceParams, out: wp.array(dtype=wp.vec3)):
    i = wp.tid()
    rng = wp.rand_init(1, i)
    acc = wp.vec3(0.0)
    n = wp.vec3(0.0, 1.0, 0.0)
    wo = wp.normalize(wp.vec3(0.3, 0.9, 0.1))
    for _k in range(CALLS):
        f, pdf = bsdf_eval_pdf(
            s, n, wo, wp.normalize(wp.vec3(wp.randf(rng) - 0.5, wp.randf(rng) - 0.5, wp.randf(rng) - 0.5))
        )
        acc += f * pdf
    out[i] = acc


@wp.kernel(enable_backward=False)
def env_sample_kernel(env: EnvData, out: wp.array(dtype=wp.vec3)):
    i = wp.tid()
    rng = wp.rand_init(1, i)
    acc = wp.vec3(0.0)
    for _k in range(CALLS):
        ls = env_sample(env, wp.vec2(wp.randf(rng), wp.randf(rng)))
        acc += ls.radiance / ls.pdf
    out[i] = acc


@wp.kernel(enable_backward=False)
def env_eval_kernel(env: EnvData, out: wp.array(dtype=wp.vec3)):
    i = wp.tid()
    rng = wp.rand_init(1, i)
    acc = wp.vec3(0.0)
    for _k in range(CALLS):
        e = env_eval(env, wp.normalize(wp.vec3(wp.randf(rng) - 0.5, wp.randf(rng) - 0.5, wp.randf(rng) - 0.5)))
        acc += e.radiance * e.pdf
    out[i] = acc


@wp.kernel(enable_backward=False)
def intersect_kernel(data: ShapesData, out: wp.array(dtype=wp.vec3)):
    i = wp.tid()
    rng = wp.rand_init(1, i)
    acc = wp.vec3(0.0)
    ro = wp.vec3(0.0, 1.5, 6.0)  # the race scene's camera
    for _k in range(CALLS):
        rd = wp.normalize(wp.vec3(wp.randf(rng) - 0.5, wp.randf(rng) - 0.7, -1.0))
        h = intersect_shapes(data, ro, rd, 1.0e30)
        acc += wp.vec3(h.t, h.uv[0], h.normal[0])
    out[i] = acc


@wp.kernel(enable_backward=False)
def occluded_kernel(data: ShapesData, out: wp.array(dtype=wp.vec3)):
    i = wp.tid()
    rng = wp.rand_init(1, i)
    acc = wp.vec3(0.0)
    ro = wp.vec3(0.0, 1.5, 6.0)
    for _k in range(CALLS):
        rd = wp.normalize(wp.vec3(wp.randf(rng) - 0.5, wp.randf(rng) - 0.7, -1.0))
        if occluded_shapes(data, ro, rd, 1.0e30):
            acc += wp.vec3(1.0)
    out[i] = acc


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
    shapes = upload_shapes(load_scene(ROOT / "usd_scenes" / "race.usda").shapes, "cpu")
    materials = {
        "Lambert": make_surface_params(base_color=(0.5, 0.5, 0.5), use_specular_workflow=True, alpha=1.0),
        "coated diffuse": make_surface_params(base_color=(0.5, 0.5, 0.5), alpha=0.25),
        "rough gold": make_surface_params(base_color=(1.0, 0.71, 0.29), metallic=1.0, alpha=0.2),
        "smooth glass": make_surface_params(base_color=(1, 1, 1), alpha=0.0, dielectric=True),
    }
    rows = [("random direction (baseline)", time_kernel(baseline_kernel, []))]
    for name, s in materials.items():
        rows.append((f"bsdf_sample, {name}", time_kernel(bsdf_sample_kernel, [s])))
        rows.append((f"bsdf_eval_pdf, {name}", time_kernel(bsdf_eval_pdf_kernel, [s])))
    rows.append((f"env_sample ({env_desc.name})", time_kernel(env_sample_kernel, [env])))
    rows.append((f"env_eval ({env_desc.name})", time_kernel(env_eval_kernel, [env])))
    rows.append(("intersect_shapes (race: 3 spheres + plane)", time_kernel(intersect_kernel, [shapes])))
    rows.append(("occluded_shapes (race)", time_kernel(occluded_kernel, [shapes])))
    print(f"{'building block':<48} {'ns/call':>8}")
    for name, ns in rows:
        print(f"{name:<48} {ns:8.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
