"""M rays/s of the CPU's 4-wide BVH (warp_ibl.geometry.mesh_bvh) against wp.mesh_query_ray, one thread.

    python scripts/bench_rays.py [--triangles 1000000] [--rays 131072] [--rounds 9] [--paths] [--pairs 6] [--threads 1]

Meshes: the Teapot (../shared/usd_assets, all its placements baked) when present, and a generated bumpy sphere
of about --triangles triangles. Rays: from a camera-like point 1.5 diagonals away towards random points of the
mesh's box, and from random points in the box in random directions (like bounce rays); closest hit and any-hit.
Each round launches both queries back to back; rates are medians of the rounds, timed on the launching thread's
CPU clock (time.thread_time: other processes on the machine do not count). The hits are compared: hit/miss,
face and t. Build times (4-wide BVH, wp.Mesh; CPU seconds of the building thread) are printed per mesh.

--paths: Teapot under studio.exr rendered by the path tracer (256 px, 4 spp, --threads) with the 4-wide BVH and
with wp.Mesh (``meshes.WIDE_BVH_ON_CPU``), alternated in --pairs pairs: median M paths/s and ratio.
"""

import argparse
import statistics
import time
from pathlib import Path

import numpy as np
import warp as wp

from warp_ibl.geometry import mesh_bvh, meshes
from warp_ibl.testing.queries import NO_HIT, mesh_query_closest

ROOT = Path(__file__).resolve().parents[1]
TEAPOT = ROOT.parent / "shared" / "usd_assets" / "Teapot" / "Teapot.usd"
STUDIO = ROOT.parent / "shared" / "hdri" / "studio.exr"
ORIGIN = wp.vec2i(0, 0)


@wp.kernel(enable_backward=False)
def closest_ours(
    b: mesh_bvh.TriangleBvhData, o: wp.array(dtype=wp.vec3), d: wp.array(dtype=wp.vec3), out: wp.array(dtype=wp.vec4)
):
    i = wp.tid()
    h = mesh_bvh.bvh_closest(b, ORIGIN, o[i], d[i], NO_HIT)
    out[i] = wp.vec4(h.t, h.u, h.v, float(h.face))


@wp.kernel(enable_backward=False)
def any_ours(
    b: mesh_bvh.TriangleBvhData, o: wp.array(dtype=wp.vec3), d: wp.array(dtype=wp.vec3), out: wp.array(dtype=wp.vec4)
):
    i = wp.tid()
    out[i] = wp.vec4(wp.where(mesh_bvh.bvh_any(b, ORIGIN, o[i], d[i], NO_HIT), 1.0, 0.0))


@wp.kernel(enable_backward=False)
def any_warp(m: wp.uint64, o: wp.array(dtype=wp.vec3), d: wp.array(dtype=wp.vec3), out: wp.array(dtype=wp.vec4)):
    i = wp.tid()
    out[i] = wp.vec4(wp.where(wp.mesh_query_ray_anyhit(m, o[i], d[i], NO_HIT), 1.0, 0.0))


def teapot_mesh() -> tuple[np.ndarray, np.ndarray]:
    from warp_ibl.usd.loader import load_scene

    scene = load_scene(TEAPOT)
    pts, tris, base = [], [], 0
    for inst in scene.instances:
        m = scene.meshes[inst.mesh]
        w = np.asarray(inst.world_from_object, dtype=np.float64)
        pts.append(m.points @ w[:3, :3].T + w[:3, 3])
        tris.append(np.asarray(m.triangles) + base)
        base += len(m.points)
    return np.concatenate(pts).astype(np.float32), np.concatenate(tris).astype(np.int32)


def bumpy_sphere(triangles: int) -> tuple[np.ndarray, np.ndarray]:
    """A closed-ish UV sphere with a radial ripple, about ``triangles`` triangles."""
    nv = max(3, int(np.sqrt(triangles / 4)))
    nu = max(3, triangles // (2 * (nv - 1)))
    u = np.linspace(0.0, 2.0 * np.pi, nu, endpoint=False)
    v = np.linspace(0.01, np.pi - 0.01, nv)
    uu, vv = np.meshgrid(u, v, indexing="ij")
    r = 1.0 + 0.05 * np.sin(7.0 * uu) * np.sin(9.0 * vv)
    p = np.stack([r * np.sin(vv) * np.cos(uu), r * np.cos(vv), r * np.sin(vv) * np.sin(uu)], -1).reshape(-1, 3)
    i, j = np.arange(nu)[:, None], np.arange(nv - 1)[None]
    a, b = i * nv + j, ((i + 1) % nu) * nv + j
    t = np.concatenate([np.stack([a, b, a + 1], -1).reshape(-1, 3), np.stack([b, b + 1, a + 1], -1).reshape(-1, 3)])
    return p.astype(np.float32), t.astype(np.int32)


def ray_sets(points: np.ndarray, n: int) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    lo, hi = points.min(axis=0), points.max(axis=0)
    rng = np.random.default_rng(1)
    towards = np.array([0.3, 0.4, 1.0]) / np.linalg.norm([0.3, 0.4, 1.0])
    eye = (lo + hi) / 2 + towards * 1.5 * np.linalg.norm(hi - lo)
    d1 = lo + rng.random((n, 3)) * (hi - lo) - eye
    o2 = lo + rng.random((n, 3)) * (hi - lo)
    d2 = rng.normal(size=(n, 3))
    unit = lambda d: d / np.linalg.norm(d, axis=1, keepdims=True)  # noqa: E731
    return {"camera": (np.repeat(eye[None], n, 0), unit(d1)), "random": (o2, unit(d2))}


def timed_launch(kernel, arg, o, d, out) -> float:
    t0 = time.thread_time()
    wp.launch(kernel, len(o), [arg, o, d, out], device="cpu")
    wp.synchronize()
    return time.thread_time() - t0


def compare_rays(name: str, points: np.ndarray, tris: np.ndarray, n_rays: int, rounds: int) -> None:
    t0 = time.thread_time()
    ours = mesh_bvh.TriangleBvh(points, tris)
    t_ours = time.thread_time() - t0
    t0 = time.thread_time()
    mesh = wp.Mesh(points=wp.array(points, dtype=wp.vec3), indices=wp.array(tris.reshape(-1), dtype=wp.int32))
    t_warp = time.thread_time() - t0
    print(f"{name}: {len(tris)} triangles; build (CPU s): 4-wide BVH {t_ours:.3f}, wp.Mesh {t_warp:.3f}")
    for rays, (o, d) in ray_sets(points, n_rays).items():
        o = wp.array(o.astype(np.float32), dtype=wp.vec3)
        d = wp.array(d.astype(np.float32), dtype=wp.vec3)
        for query, k_ours, k_warp in (("closest", closest_ours, mesh_query_closest), ("any-hit", any_ours, any_warp)):
            out_ours, out_warp = wp.zeros(n_rays, dtype=wp.vec4), wp.zeros(n_rays, dtype=wp.vec4)
            times: dict[str, list[float]] = {"ours": [], "warp": []}
            for r in range(rounds + 1):  # the first round compiles and warms up
                a = timed_launch(k_ours, ours.data, o, d, out_ours)
                b = timed_launch(k_warp, mesh.id, o, d, out_warp)
                if r:
                    times["ours"].append(a)
                    times["warp"].append(b)
            rate = {k: n_rays / statistics.median(v) / 1e6 for k, v in times.items()}
            a, b = out_ours.numpy(), out_warp.numpy()
            if query == "closest":
                hit_a, hit_b = a[:, 3] >= 0, b[:, 3] >= 0
                both = hit_a & hit_b
                dt = np.abs(a[both, 0] - b[both, 0]) / np.maximum(b[both, 0], 1.0e-3)
                faces = int((a[both, 3] != b[both, 3]).sum())
                check = f"hit/miss differ {int((hit_a != hit_b).sum())}, face differs {faces}"
                check += f", max rel t diff {dt.max() if both.any() else 0.0:.1e}"
            else:
                check = f"differ {int((a[:, 0] != b[:, 0]).sum())}"
            print(
                f"  {rays:6s} {query:7s}: 4-wide BVH {rate['ours']:6.2f} M rays/s, wp.mesh_query_ray "
                f"{rate['warp']:6.2f}, ratio {rate['ours'] / rate['warp']:.2f} ({check})"
            )


def compare_paths(pairs: int, threads: int) -> None:
    from warp_ibl.api import with_environment
    from warp_ibl.renderer.passes import PreparedScene, RenderSettings, render_prepared
    from warp_ibl.usd.loader import load_scene

    scene = with_environment(load_scene(TEAPOT), str(STUDIO))
    sides = {}
    for name, wide in (("4-wide BVH", True), ("wp.Mesh", False)):
        meshes.WIDE_BVH_ON_CPU = wide
        sides[name] = PreparedScene(scene, "cpu")
        sides[name].compile()
    meshes.WIDE_BVH_ON_CPU = True
    settings = RenderSettings(width=256, height=256, spp=4, threads=threads, max_depth=8)
    rates: dict[str, list[float]] = {k: [] for k in sides}
    for r in range(pairs + 1):
        for name, prepared in sides.items():
            result = render_prepared(prepared, settings)
            if r:
                rates[name].append(result.paths_per_second / 1e6)
    ratio = statistics.median(a / b for a, b in zip(rates["4-wide BVH"], rates["wp.Mesh"], strict=True))
    medians = ", ".join(f"{k} {statistics.median(v):.3f}" for k, v in rates.items())
    print(
        f"Teapot/studio.exr 256 px, 4 spp, depth 8, {threads} thread(s), {pairs} pairs: {medians} M paths/s; "
        f"ratio {ratio:.2f}"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--triangles", type=int, default=1_000_000, help="the generated mesh's size (0: none)")
    ap.add_argument("--rays", type=int, default=1 << 17)
    ap.add_argument("--rounds", type=int, default=9)
    ap.add_argument("--paths", action="store_true", help="also A/B the path tracer on the Teapot")
    ap.add_argument("--pairs", type=int, default=6)
    ap.add_argument("--threads", type=int, default=1, help="--paths: render threads")
    args = ap.parse_args()
    wp.config.quiet = True
    wp.init()
    if TEAPOT.is_file():
        compare_rays("Teapot", *teapot_mesh(), args.rays, args.rounds)
    else:
        print(f"{TEAPOT} not found: Teapot skipped")
    if args.triangles:
        compare_rays("bumpy sphere", *bumpy_sphere(args.triangles), args.rays, args.rounds)
    if args.paths and TEAPOT.is_file() and STUDIO.is_file():
        compare_paths(args.pairs, args.threads)


if __name__ == "__main__":
    main()
