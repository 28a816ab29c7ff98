"""Benchmark the SDF sphere tracer on the shipped SDF scenes, against a fixed-128-step tracer on the same field.

For each scene: marching steps per primary ray (mean, p99), field evaluations per path (primary ray plus
one mirror bounce), compile time cold (empty temporary Warp kernel cache, in a fresh process) and warm
(same cache, fresh process), and M rays/s for primary rays. The baseline marches like Warp's
``example_raymarch.py``: 128 steps of t += d from the camera, no bounding boxes, hit when d < 0.01 at the
end, central-difference normals; it calls the same generated field code.

    python scripts/bench_sdf.py [--width 320 --height 240 --repeats 5] [scenes...]

``--throughput``: M paths/s of full renders (``render_prepared``, all threads) of race and the SDF scenes,
plus two synthetic ones (``grid1000``: 1000 small CSG solids; ``curve10k``: a tube through 10,000 control
points), in alternating rounds, medians, and each scene's ratio to race in the same rounds, by wall time and by
the process's CPU time (steadier on a shared machine).
``--breakdown``: per scene and ray type (primary, diffuse secondary from the primary hits, shadow), CPU time
per ray on one thread, marching steps, field evaluations and marches started (BVH items visited) per ray.
``--ab REV``: CPU time per render of race and the SDF scenes with the working tree against the same tree with
``warp_ibl/geometry/sdf`` from git revision REV (the same renderer: the SDF code's share of a change); with
``--breakdown``, the breakdown's CPU time per ray of both in alternated fresh processes, and their work counts.
``--start``: cold (empty temporary Warp kernel cache) and warm (same cache) start to the end of the first
pass of each scene, each in a fresh process: load, upload, compile or load kernels, one 1-spp pass at 64x64.

    python scripts/bench_sdf.py --throughput [--size 256 --spp 4 --rounds 3] [scenes...]
    python scripts/bench_sdf.py --start [scenes...]
    python scripts/bench_sdf.py --breakdown [--width 160 --height 120 --repeats 3] [scenes...]
    python scripts/bench_sdf.py --ab REV [--size 128 --rounds 3] [scenes...]
    python scripts/bench_sdf.py --ab REV --breakdown [--width 160 --height 120 --repeats 3 --rounds 6] [scenes...]
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SCENES = ["seed_csg", "seed_curve", "sdf_primitives"]
SYNTHETIC = ["grid1000", "curve10k"]  # built by synthetic_scene (no fixed-128 baseline: far too slow on them)


def camera_rays(camera, width, height):
    from warp_ibl.renderer.camera import film_window

    w = film_window(camera, width, height)
    px, py = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    x = w.left + (w.right - w.left) * px / width
    y = w.top - (w.top - w.bottom) * py / height
    d_cam = np.stack([x, y, -np.ones_like(x)], axis=-1).reshape(-1, 3)
    m = np.asarray(camera.world_from_camera, dtype=np.float64)
    d = d_cam @ m[:3, :3].T
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    o = np.broadcast_to(m[:3, 3], d.shape)
    cone = (w.right - w.left) / width  # radians per pixel at the centre
    return o.astype(np.float32), d.astype(np.float32), float(cone)


def build_kernels(geom):
    """Our tracer (primary + one mirror bounce, with counts) and the fixed-step baseline, for one geometry."""
    import warp as wp

    from warp_ibl.geometry.hit import offset_origin
    from warp_ibl.geometry.sdf import SdfData
    from warp_ibl.geometry.sdf.params import (
        BLOCK_BASE,
        BLOCK_CLASS,
        BLOCK_SIGMA,
        BLOCK_XFORM,
        SOLID_BLOCK,
        affine_point,
    )

    stats = geom.intersect_stats
    field_any = geom.field_any

    @wp.func
    def world_f(data: SdfData, p: wp.vec3) -> float:
        # world distance = min over solids of sigma * field(object_from_world p), as evaluate_field does
        P = data.params
        d = float(1.0e30)
        for s in range(data.count):
            so = SOLID_BLOCK * s
            q = affine_point(P, so + BLOCK_XFORM, p)
            c = int(P[so + BLOCK_CLASS])
            d = wp.min(d, P[so + BLOCK_SIGMA] * field_any(data, c, int(P[so + BLOCK_BASE]), q))
        return d

    @wp.kernel(enable_backward=False, module="unique")
    def ours(
        data: SdfData,
        ro: wp.array(dtype=wp.vec3),
        rd: wp.array(dtype=wp.vec3),
        cone: float,
        bounce: int,
        steps: wp.array(dtype=int),
        evals: wp.array(dtype=int),
        depth: wp.array(dtype=float),
    ):
        i = wp.tid()
        r = stats(data, ro[i], rd[i], 1.0e30, cone)
        steps[i] = r.steps
        evals[i] = r.evals
        depth[i] = r.hit.t
        if bounce != 0 and r.hit.t < 1.0e29:
            n = r.hit.normal
            d = rd[i] - n * (2.0 * wp.dot(rd[i], n))
            o = offset_origin(ro[i] + rd[i] * r.hit.t, n, d)
            r2 = stats(data, o, d, 1.0e30, cone)
            evals[i] = evals[i] + r2.evals

    @wp.kernel(enable_backward=False, module="unique")
    def fixed128(
        data: SdfData,
        ro: wp.array(dtype=wp.vec3),
        rd: wp.array(dtype=wp.vec3),
        depth: wp.array(dtype=float),
        normals: wp.array(dtype=wp.vec3),
    ):
        i = wp.tid()
        t = float(0.0)
        d = float(0.0)
        for _ in range(128):
            d = world_f(data, ro[i] + rd[i] * t)
            t = t + d
        depth[i] = 1.0e30
        if d < 0.01:
            p = ro[i] + rd[i] * t
            e = 1.0e-5
            n = wp.vec3(
                world_f(data, p + wp.vec3(e, 0.0, 0.0)) - world_f(data, p - wp.vec3(e, 0.0, 0.0)),
                world_f(data, p + wp.vec3(0.0, e, 0.0)) - world_f(data, p - wp.vec3(0.0, e, 0.0)),
                world_f(data, p + wp.vec3(0.0, 0.0, e)) - world_f(data, p - wp.vec3(0.0, 0.0, e)),
            )
            normals[i] = n
            depth[i] = t

    return ours, fixed128


def breakdown_kernels(geom):
    """Per ray type: primary rays (from the camera), diffuse secondary rays (a cosine-distributed direction from
    each primary hit: intersect) and shadow rays (another such direction: occluded, which stops at the first
    crossing). Returns (primary, secondary, shadow) kernels."""
    import warp as wp

    from warp_ibl.geometry.hit import offset_origin
    from warp_ibl.geometry.sdf import SdfData

    stats, occluded = geom.intersect_stats, geom.occluded

    @wp.func
    def cosine_dir(n: wp.vec3, u1: float, u2: float) -> wp.vec3:
        a = wp.vec3(1.0, 0.0, 0.0)
        if wp.abs(n[0]) > 0.9:
            a = wp.vec3(0.0, 1.0, 0.0)
        t = wp.normalize(wp.cross(a, n))
        r, phi = wp.sqrt(u1), 6.2831853 * u2
        return t * (r * wp.cos(phi)) + wp.cross(n, t) * (r * wp.sin(phi)) + n * wp.sqrt(wp.max(0.0, 1.0 - u1))

    @wp.kernel(enable_backward=False, module="unique")
    def primary(
        data: SdfData,
        ro: wp.array(dtype=wp.vec3),
        rd: wp.array(dtype=wp.vec3),
        cone: float,
        work: wp.array(dtype=wp.vec3i),
        o2: wp.array(dtype=wp.vec3),
        d2: wp.array(dtype=wp.vec3),
        d3: wp.array(dtype=wp.vec3),
        hit: wp.array(dtype=int),
    ):
        i = wp.tid()
        r = stats(data, ro[i], rd[i], 1.0e30, cone)
        work[i] = wp.vec3i(r.steps, r.evals, r.visits)
        hit[i] = 0
        if r.hit.t < 1.0e29:
            n = r.hit.normal
            if wp.dot(n, rd[i]) > 0.0:
                n = -n
            rng = wp.rand_init(7, i)
            d2[i] = cosine_dir(n, wp.randf(rng), wp.randf(rng))
            d3[i] = cosine_dir(n, wp.randf(rng), wp.randf(rng))
            o2[i] = offset_origin(ro[i] + rd[i] * r.hit.t, n, d2[i])
            hit[i] = 1

    @wp.kernel(enable_backward=False, module="unique")
    def secondary(
        data: SdfData,
        ro: wp.array(dtype=wp.vec3),
        rd: wp.array(dtype=wp.vec3),
        hit: wp.array(dtype=int),
        cone: float,
        work: wp.array(dtype=wp.vec3i),
    ):
        i = wp.tid()
        work[i] = wp.vec3i(0)
        if hit[i] != 0:
            r = stats(data, ro[i], rd[i], 1.0e30, cone)
            work[i] = wp.vec3i(r.steps, r.evals, r.visits)

    @wp.kernel(enable_backward=False, module="unique")
    def shadow(
        data: SdfData,
        ro: wp.array(dtype=wp.vec3),
        rd: wp.array(dtype=wp.vec3),
        hit: wp.array(dtype=int),
        cone: float,
        blocked: wp.array(dtype=int),
    ):
        i = wp.tid()
        blocked[i] = 0
        if hit[i] != 0:
            blocked[i] = int(occluded(data, ro[i], rd[i], 1.0e30, cone))

    return primary, secondary, shadow


def breakdown(scene: str, width: int, height: int, repeats: int) -> list[str]:
    """Table rows: per ray type, CPU microseconds per ray (thread time: steadier than wall time on a shared
    machine), marching steps, field evaluations, marches started (BVH items visited)."""
    import warp as wp

    from warp_ibl.geometry.sdf import make_sdf_geometry

    s = scene_by_name(scene)
    geom = make_sdf_geometry(s.sdf_solids, "cpu")
    primary, secondary, shadow = breakdown_kernels(geom)
    o, d, cone = camera_rays(s.camera, width, height)
    n = len(o)
    ro, rd = wp.array(o, dtype=wp.vec3), wp.array(d, dtype=wp.vec3)
    o2, d2, d3 = (wp.zeros(n, dtype=wp.vec3) for _ in range(3))
    hit, blocked = wp.zeros(n, dtype=int), wp.zeros(n, dtype=int)
    w1, w2 = wp.zeros(n, dtype=wp.vec3i), wp.zeros(n, dtype=wp.vec3i)
    runs = [
        ("primary", primary, [geom.data, ro, rd, cone, w1, o2, d2, d3, hit], w1),
        ("diffuse secondary", secondary, [geom.data, o2, d2, hit, cone, w2], w2),
        ("shadow", shadow, [geom.data, o2, d3, hit, cone, blocked], None),
    ]
    rows = []
    for name, kernel, inputs, work in runs:
        wp.launch(kernel, n, inputs=inputs)
        times = []
        for _ in range(repeats):
            t0 = time.thread_time()
            wp.launch(kernel, n, inputs=inputs)  # a CPU launch runs on this thread
            times.append(time.thread_time() - t0)
        h = hit.numpy().astype(bool)
        rays = n if name == "primary" else int(h.sum())
        us = float(np.median(times)) / max(rays, 1) * 1e6
        if work is None:
            rows.append(f"| {scene} | {name} | {us:.2f} | | | | blocked {blocked.numpy()[h].mean():.2f} |")
            continue
        w = work.numpy() if name == "primary" else work.numpy()[h]
        steps, evals, visits = (float(w[:, k].mean()) for k in range(3))
        rows.append(f"| {scene} | {name} | {us:.2f} | {steps:.1f} | {evals:.1f} | {visits:.2f} | |")
    return rows


def compile_probe(scene: str) -> None:
    """Child process: time make_sdf_geometry + first load of the tracing kernel (cold or warm per cache)."""
    import warp as wp

    wp.config.quiet = True
    from warp_ibl.geometry.sdf import make_sdf_geometry

    wp.init()
    s = scene_by_name(scene)
    t0 = time.perf_counter()
    geom = make_sdf_geometry(s.sdf_solids, "cpu")
    ours, _ = build_kernels(geom)
    wp.load_module(ours.module, device="cpu")
    print(json.dumps({"compile_s": time.perf_counter() - t0}))


def compile_times(scene: str) -> tuple[float, float]:
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, WARP_CACHE_PATH=cache)
        out = []
        for _ in range(2):  # first run: empty cache (cold), second: same cache (warm)
            cmd = [sys.executable, __file__, "--compile-probe", scene]
            p = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
            out.append(json.loads(p.stdout.strip().splitlines()[-1])["compile_s"])
    return out[0], out[1]


def bench_scene(
    scene: str, width: int, height: int, repeats: int, compile_too: bool = True, fixed_too: bool = True
) -> dict:
    import warp as wp

    from warp_ibl.geometry.sdf import make_sdf_geometry

    s = scene_by_name(scene)
    geom = make_sdf_geometry(s.sdf_solids, "cpu")
    ours, fixed = build_kernels(geom)
    o, d, cone = camera_rays(s.camera, width, height)
    n = len(o)
    ro, rd = wp.array(o, dtype=wp.vec3), wp.array(d, dtype=wp.vec3)
    steps, evals = wp.zeros(n, dtype=int), wp.zeros(n, dtype=int)
    depth, depth_b = wp.zeros(n, dtype=float), wp.zeros(n, dtype=float)
    normals_b = wp.zeros(n, dtype=wp.vec3)

    def run(kernel, inputs):
        wp.launch(kernel, n, inputs=inputs)  # warm-up (and compile)
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            wp.launch(kernel, n, inputs=inputs)
            wp.synchronize()
            times.append(time.perf_counter() - t0)
        return float(np.median(times))

    # alternate rounds between the two tracers (machine noise)
    t_ours = run(ours, [geom.data, ro, rd, cone, 0, steps, evals, depth])
    t_fixed = run(fixed, [geom.data, ro, rd, depth_b, normals_b]) if fixed_too else float("nan")
    t_ours = min(t_ours, run(ours, [geom.data, ro, rd, cone, 0, steps, evals, depth]))
    st, ev_primary, z = steps.numpy().copy(), evals.numpy().copy(), depth.numpy().copy()
    wp.launch(ours, n, inputs=[geom.data, ro, rd, cone, 1, steps, evals, depth])
    ev_path = evals.numpy()
    zb = depth_b.numpy()
    hit, hit_b = z < 1e29, zb < 1e29
    both = hit & hit_b
    cold, warm = compile_times(scene) if compile_too else (float("nan"), float("nan"))
    return {
        "scene": scene,
        "rays": n,
        "coverage": float(hit.mean()),
        "steps_mean": float(st.mean()),
        "steps_p99": float(np.percentile(st, 99)),
        "evals_primary": float(ev_primary.mean()),
        "evals_path": float(ev_path.mean()),
        "mrays": n / t_ours / 1e6,
        "mrays_fixed128": n / t_fixed / 1e6,
        "speedup": t_fixed / t_ours,
        "fixed_disagree": float((hit != hit_b).mean()),
        "fixed_depth_err": float(np.median(np.abs(z[both] - zb[both]) / zb[both])) if both.any() else 0.0,
        "compile_cold_s": cold,
        "compile_warm_s": warm,
    }


def synthetic_scene(name: str):
    """grid1000: a 10 x 10 x 10 grid of rounded boxes minus spheres (1000 solids, one structure) on a floor;
    curve10k: one tube curve through 10,000 control points (a spiral), on a floor."""
    from warp_ibl.renderer.framing import default_camera
    from warp_ibl.scene.description import Material, Scene, SdfNode, SdfSolid

    def placed(x, y, z):
        m = np.eye(4)
        m[:3, 3] = (x, y, z)
        return m

    floor = SdfSolid(SdfNode("box", params={"size": (60.0, 0.5, 60.0), "rounding": 0.0}), placed(0, -0.75, 0), 1)
    solids = [floor]
    if name == "grid1000":
        for i in range(1000):
            x, y, z = i % 10, (i // 10) % 10, i // 100
            box = SdfNode("box", params={"size": (0.6, 0.6, 0.6), "rounding": 0.05})
            ball = SdfNode("sphere", params={"radius": 0.38}, parent_from_local=placed(0.15, 0.15, 0.15))
            root = SdfNode("subtraction", children=[box, ball])
            solids.append(SdfSolid(root, placed(x - 4.5, y * 0.9, z - 4.5), i % 2))
    elif name == "curve10k":
        t = np.linspace(0.0, 1.0, 10000)
        pts = np.stack([(1 + 3 * t) * np.cos(60 * t), 4 * t, (1 + 3 * t) * np.sin(60 * t)], axis=1)
        params = {"points": pts, "basis": "bspline", "degree": 2, "wrap": "nonperiodic", "mode": "tube"}
        params.update(curve_vertex_counts=np.array([len(pts)]), radii=np.full(len(pts), 0.05))
        solids.append(SdfSolid(SdfNode("curve", params=params), np.eye(4), 0))
    else:
        raise ValueError(name)
    mats = [Material(name="a", diffuse_color=(0.7, 0.3, 0.2), roughness=0.3), Material(name="b")]
    scene = Scene(materials=mats, sdf_solids=solids)
    scene.camera = default_camera(scene)
    return scene


def scene_by_name(name: str):
    from warp_ibl import load_scene

    if name in SYNTHETIC:
        return synthetic_scene(name)
    return load_scene(str(ROOT / "usd_scenes" / f"{name}.usda"))


def throughput(names: list[str], size: int, spp: int, rounds: int) -> None:
    from warp_ibl.renderer.passes import PreparedScene, RenderSettings, render_prepared

    prepared = {}
    for name in names:
        t0 = time.perf_counter()
        prepared[name] = PreparedScene(scene_by_name(name), "cpu")
        prepared[name].compile()
        print(f"{name}: prepared and compiled in {time.perf_counter() - t0:.1f} s", flush=True)
    rates = {n: [] for n in names}
    cpu = {n: [] for n in names}  # paths per CPU second of the process (all threads): steadier under load
    for r in range(rounds):
        for name in names:
            t0 = time.process_time()
            res = render_prepared(prepared[name], RenderSettings(width=size, height=size, spp=spp, seed=r))
            cpu[name].append(res.paths / max(time.process_time() - t0, 1e-9) / 1e6)
            rates[name].append(res.paths_per_second / 1e6)
    race, race_cpu = rates.get("race"), cpu.get("race")
    print(f"\n{size}x{size}, {spp} spp, max depth 8, {rounds} rounds, all threads (median; ratio to race per round)")
    print("| scene | M paths/s | of race | M paths per CPU s | of race (CPU time) |\n|---|---|---|---|---|")
    for name in names:
        ratio = np.median(np.array(rates[name]) / np.array(race)) if race else float("nan")
        ratio_cpu = np.median(np.array(cpu[name]) / np.array(race_cpu)) if race else float("nan")
        print(
            f"| {name} | {np.median(rates[name]):.2f} | {100 * ratio:.0f}% | {np.median(cpu[name]):.2f} | "
            f"{100 * ratio_cpu:.0f}% |"
        )


_AB_CHILD = r"""
import json, sys, time
sys.path.insert(0, sys.argv[2])
import bench_sdf
from warp_ibl.renderer.passes import PreparedScene, RenderSettings, render_prepared
out = {}
for name in sys.argv[1].split(","):
    prepared = PreparedScene(bench_sdf.scene_by_name(name), "cpu")
    prepared.compile()
    render_prepared(prepared, RenderSettings(width=32, height=32, spp=1))
    times = []
    for r in range(3):
        t0 = time.process_time()
        render_prepared(prepared, RenderSettings(width=int(sys.argv[3]), height=int(sys.argv[3]), spp=4, seed=r))
        times.append(time.process_time() - t0)
    out[name] = min(times)
print(json.dumps(out))
"""


def _ab_trees(rev: str, tmp: str) -> dict:
    """{"new": the working tree's package, "old": the same with ``warp_ibl/geometry/sdf`` from ``rev``}: folders
    to put on PYTHONPATH."""
    import shutil

    trees = {"new": Path(tmp) / "new", "old": Path(tmp) / "old"}
    for tree in trees.values():
        shutil.copytree(ROOT / "warp_ibl", tree / "warp_ibl", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.rmtree(trees["old"] / "warp_ibl" / "geometry" / "sdf")
    cmd = ["git", "archive", rev, "warp_ibl/geometry/sdf"]
    archive = subprocess.run(cmd, cwd=ROOT, capture_output=True, check=True)
    subprocess.run(["tar", "-x", "-C", str(trees["old"])], input=archive.stdout, check=True)
    return trees


def sdf_ab(rev: str, names: list[str], size: int, rounds: int) -> None:
    """The working tree against the same tree with ``warp_ibl/geometry/sdf`` taken from ``rev``: the same
    renderer, so the ratio is the SDF code's alone. Fresh processes alternate (the two packages cannot share
    one), each rendering every scene; CPU time of the process per render (min of 3), median ratio over rounds."""
    with tempfile.TemporaryDirectory() as tmp:
        trees = _ab_trees(rev, tmp)
        times = {k: [] for k in trees}
        for _ in range(rounds):
            for key, tree in trees.items():
                cmd = [sys.executable, "-c", _AB_CHILD, ",".join(names), str(ROOT / "scripts"), str(size)]
                env = dict(os.environ, PYTHONPATH=str(tree))
                p = subprocess.run(cmd, env=env, cwd=tmp, capture_output=True, text=True, check=True)
                times[key].append(json.loads(p.stdout.strip().splitlines()[-1]))
    print(f"{size}x{size}, 4 spp, all threads; CPU s per render, median of {rounds} alternated rounds")
    print("| scene | SDF at rev | now | now / rev |\n|---|---|---|---|")
    for name in names:
        old = np.array([t[name] for t in times["old"]])
        new = np.array([t[name] for t in times["new"]])
        print(f"| {name} | {np.median(old):.3f} | {np.median(new):.3f} | {np.median(new / old):.2f} |")


def breakdown_ab(rev: str, names: list[str], width: int, height: int, repeats: int, rounds: int) -> None:
    """``--breakdown`` with the SDF code of ``rev`` and of the working tree, in fresh processes alternating (the
    order swapped every round): per scene and ray type, the median CPU time per ray of each, the median ratio
    over rounds, and the evaluations per ray of each (which do not depend on the load)."""
    rows: dict = {"old": {}, "new": {}}
    with tempfile.TemporaryDirectory() as tmp:
        trees = _ab_trees(rev, tmp)
        for r in range(rounds):
            for key in ("old", "new") if r % 2 == 0 else ("new", "old"):
                cmd = [sys.executable, str(ROOT / "scripts" / "bench_sdf.py"), "--breakdown", "--width", str(width)]
                cmd += ["--height", str(height), "--repeats", str(repeats), *names]
                env = dict(os.environ, PYTHONPATH=str(trees[key]))
                out = subprocess.run(cmd, env=env, cwd=tmp, capture_output=True, text=True, check=True).stdout
                for line in out.splitlines():
                    cells = [c.strip() for c in line.split("|")[1:-1]]
                    if len(cells) == 7 and cells[0] in names:
                        rows[key].setdefault((cells[0], cells[1]), []).append((float(cells[2]), cells[4]))
    print(f"{width}x{height} camera rays, one thread; CPU us per ray, median of {rounds} alternated rounds")
    print("| scene | rays | us, SDF at rev | now | now / rev | evals/ray at rev -> now |\n|---|---|---|---|---|---|")
    for key, old in rows["old"].items():
        new = rows["new"][key]
        ratio = np.median([n[0] / o[0] for o, n in zip(old, new, strict=True)])
        print(
            f"| {key[0]} | {key[1]} | {np.median([o[0] for o in old]):.3f} | {np.median([n[0] for n in new]):.3f} | "
            f"{ratio:.2f} | {old[0][1]} -> {new[0][1]} |"
        )


def start_probe(scene: str) -> None:
    """Child process: load + prepare + compile + first 1-spp pass at 64x64, timed from after the imports."""
    t_import = time.perf_counter()
    import warp as wp

    from warp_ibl.renderer.passes import PreparedScene, RenderSettings, render_prepared

    wp.config.quiet = True
    t0 = time.perf_counter()
    prepared = PreparedScene(scene_by_name(scene), "cpu")
    render_prepared(prepared, RenderSettings(width=64, height=64, spp=1))
    print(json.dumps({"start_s": time.perf_counter() - t0, "import_s": t0 - t_import}))


def start_times(scene: str) -> tuple[float, float, float]:
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, WARP_CACHE_PATH=cache)
        out = []
        for _ in range(2):  # first run: empty cache (cold), second: same cache (warm)
            cmd = [sys.executable, __file__, "--start-probe", scene]
            p = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
            out.append(json.loads(p.stdout.strip().splitlines()[-1]))
    return out[0]["start_s"], out[1]["start_s"], out[1]["import_s"]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("scenes", nargs="*", default=SCENES)
    p.add_argument("--throughput", action="store_true")
    p.add_argument("--start", action="store_true")
    p.add_argument("--ab", metavar="REV", help="render time now against the SDF code of git revision REV")
    p.add_argument("--breakdown", action="store_true", help="work and CPU time per primary, secondary, shadow ray")
    p.add_argument("--size", type=int, default=256)
    p.add_argument("--spp", type=int, default=4)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--no-compile", action="store_true", help="skip the cold/warm compile columns")
    p.add_argument("--start-probe", metavar="SCENE", help=argparse.SUPPRESS)
    p.add_argument("--width", type=int, default=320)
    p.add_argument("--height", type=int, default=240)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--compile-probe", metavar="SCENE", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.compile_probe:
        compile_probe(args.compile_probe)
        return 0
    if args.start_probe:
        start_probe(args.start_probe)
        return 0
    if args.throughput:
        names = ["race"] + [n for n in (args.scenes if args.scenes != SCENES else SCENES + SYNTHETIC)]
        throughput([n for i, n in enumerate(names) if n not in names[:i]], args.size, args.spp, args.rounds)
        return 0
    if args.ab and args.breakdown:
        names = args.scenes if args.scenes != SCENES else SCENES + SYNTHETIC
        breakdown_ab(args.ab, names, args.width, args.height, args.repeats, args.rounds)
        return 0
    if args.ab:
        names = ["race"] + [n for n in (args.scenes if args.scenes != SCENES else SCENES + SYNTHETIC)]
        sdf_ab(args.ab, names, args.size, args.rounds)
        return 0
    if args.breakdown:
        import warp as wp

        wp.config.quiet = True
        print(f"{args.width}x{args.height} camera rays, one thread (CPU time)")
        print("| scene | rays | us/ray | steps/ray | evals/ray | marches/ray | |\n|---|---|---|---|---|---|---|")
        for name in args.scenes if args.scenes != SCENES else SCENES + SYNTHETIC:
            print("\n".join(breakdown(name, args.width, args.height, args.repeats)), flush=True)
        return 0
    if args.start:
        print("| scene | cold start s | warm start s | (imports s) |\n|---|---|---|---|")
        for name in args.scenes if args.scenes != SCENES else ["race", "default", *SCENES]:
            cold, warm, imp = start_times(name)
            print(f"| {name} | {cold:.1f} | {warm:.2f} | {imp:.1f} |", flush=True)
        return 0
    import warp as wp

    wp.config.quiet = True
    rows = [
        bench_scene(s, args.width, args.height, args.repeats, not args.no_compile, s not in SYNTHETIC)
        for s in args.scenes
    ]
    print(f"SDF sphere tracing, {args.width}x{args.height} primary rays, one CPU thread (Warp {wp.__version__})")
    head = (
        "| scene | coverage | steps/ray mean | p99 | evals/primary | evals/path (1 bounce) | M rays/s | "
        "fixed-128 M rays/s | speedup | fixed-128 disagrees | compile cold s | warm s |"
    )
    print(head)
    print("|" + "|".join(["---"] * (head.count("|") - 1)) + "|")
    for r in rows:
        print(
            f"| {r['scene']} | {r['coverage']:.2f} | {r['steps_mean']:.1f} | {r['steps_p99']:.0f} | "
            f"{r['evals_primary']:.1f} | {r['evals_path']:.1f} | {r['mrays']:.2f} | {r['mrays_fixed128']:.3f} | "
            f"{r['speedup']:.0f}x | {100 * r['fixed_disagree']:.1f}% px | {r['compile_cold_s']:.1f} | "
            f"{r['compile_warm_s']:.2f} |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
