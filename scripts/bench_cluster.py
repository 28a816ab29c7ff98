"""Cluster throughput: --workers N (a loopback Dask cluster, 1 Dask thread and cores/N Warp threads per worker)
against one process on all cores, on the same render, in alternating rounds in one process; and the terms of
the per-task cost model (docs/cluster.md): scheduling round trip, returned bytes, stage load and compile.

    python scripts/bench_cluster.py                      # race, 512x512, 256 spp, 2 workers, 3 rounds
    python scripts/bench_cluster.py --spp 64 --rounds 2 --size 256

Prints each round's seconds, paths/s and CPU seconds, the median ratio cluster/single of paths/s (the >= 0.85
goal) and of paths per CPU second (steadier on a shared machine), whether the images are equal bit for bit,
and the cost-model terms with what they predict for --predict machines.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from pathlib import Path

import numpy as np
import psutil

ROOT = Path(__file__).resolve().parents[1]
EMPTY_TASKS = 200  # no-op tasks timed for the scheduling round trip
BYTES_TASKS = 20  # tasks returning one block's bytes, timed for the transfer


def _noop(i):
    return i


def _block_bytes(i, width, height):
    return np.zeros((height, width, 3), np.float32)


def cpu_seconds(processes) -> float:
    """User + system CPU seconds of these processes (a machine shared with other work slows wall-clock times
    unevenly; the CPU a render costs is steadier)."""
    return sum(sum(p.cpu_times()[:2]) for p in processes)


def per_task_seconds(client, fn, count, *args):
    """Seconds per task of ``count`` tasks of ``fn`` submitted at once and gathered (the scheduler's and the
    transfer's cost on this cluster, its workers busy with nothing else)."""
    t0 = time.perf_counter()
    futures = [client.submit(fn, i, *args, pure=False) for i in range(count)]
    client.gather(futures)
    return (time.perf_counter() - t0) / count


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scene", default=str(ROOT / "usd_scenes" / "race.usda"))
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--spp", type=int, default=256)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--predict", type=int, default=100, help="machines the cost model predicts for")
    args = ap.parse_args(argv)

    import warp_ibl
    from warp_ibl.cluster import connect, render_cluster, stage_job
    from warp_ibl.renderer.passes import PASS_BLOCK, PreparedScene, RenderSettings, render_prepared

    size = {"width": args.size, "height": args.size}
    settings = RenderSettings(spp=args.spp, **size)
    t0 = time.perf_counter()
    prepared = PreparedScene(warp_ibl.load_scene(args.scene))
    prepared.compile(settings)
    local_load = time.perf_counter() - t0
    job = stage_job(args.scene)
    single, cluster, ratios = [], [], []
    with connect(workers=args.workers) as client:
        t0 = time.perf_counter()
        cold = render_cluster(client, job, RenderSettings(spp=1, **size))
        cold_seconds = time.perf_counter() - t0
        info = cold.cluster
        print(f"cold start: first render {cold_seconds:.2f} s (stage load {info.load_seconds:.2f} s, compile "
              f"{info.compile_seconds:.2f} s on the slowest worker); this process: load+compile "
              f"{local_load:.2f} s")  # fmt: skip
        equal = None
        processes = [psutil.Process()] + [psutil.Process(pid) for pid in client.run(os.getpid).values()]
        cpu_ratios = []
        for r in range(args.rounds):
            c0 = cpu_seconds(processes[:1])
            a = render_prepared(prepared, settings)
            single_cpu = cpu_seconds(processes[:1]) - c0
            c1 = cpu_seconds(processes)
            t0 = time.perf_counter()
            b = render_cluster(client, job, settings)
            wall = time.perf_counter() - t0
            cluster_cpu = cpu_seconds(processes) - c1
            single.append(a.paths_per_second)
            cluster.append(b.paths_per_second)
            ratios.append(b.paths_per_second / a.paths_per_second)
            cpu_ratios.append(single_cpu / cluster_cpu)
            equal = np.array_equal(a.image, b.image) if equal is None else equal and np.array_equal(a.image, b.image)
            print(f"round {r}: single {a.seconds:.2f} s {a.paths_per_second / 1e6:.3f} M paths/s ({a.threads} threads,"
                  f" {single_cpu:.1f} CPU s); cluster {b.seconds:.2f} s ({wall:.2f} s with the prepare round trip) "
                  f"{b.paths_per_second / 1e6:.3f} M paths/s ({b.cluster.tasks} tasks, {b.threads} threads, "
                  f"{cluster_cpu:.1f} CPU s in the client, scheduler and workers); ratio {ratios[-1]:.3f}, "
                  f"per CPU second {cpu_ratios[-1]:.3f}")  # fmt: skip
        sched = per_task_seconds(client, _noop, EMPTY_TASKS)
        block = per_task_seconds(client, _block_bytes, BYTES_TASKS, args.size, args.size)
    med = statistics.median(ratios)
    print(f"median: single {statistics.median(single) / 1e6:.3f} M paths/s, cluster "
          f"{statistics.median(cluster) / 1e6:.3f} M paths/s, ratio {med:.3f} (goal >= 0.85), per CPU second "
          f"{statistics.median(cpu_ratios):.3f}; images equal bit for bit: {equal}")  # fmt: skip
    block_mb = args.size * args.size * 12 / 1e6
    print(f"cost model terms: scheduling {sched * 1e3:.2f} ms a task; a {block_mb:.2f} MB block returned "
          f"{block * 1e3:.2f} ms a task (loopback); stage load {info.load_seconds:.2f} s + compile "
          f"{info.compile_seconds:.2f} s a worker, once")  # fmt: skip
    machine_rate = statistics.median(single)  # one machine like this one, all its cores
    predict(args.predict, machine_rate, sched, info.load_seconds + info.compile_seconds, PASS_BLOCK, args.size)


def predict(machines, rate, sched, setup, block, size, link_bytes_per_s=117e6):
    """What the model says for ``machines`` machines like this one behind a 1 Gb/s client link, for this render
    size at 256 spp and at 4096 spp: tasks of one block (16 passes) each."""
    pixels = size * size
    for spp in (256, 4096):
        from math import ceil

        tasks = ceil(spp / block)
        task_render = block * pixels / rate
        waves = ceil(tasks / machines)
        render = waves * (task_render + sched)
        link = tasks * pixels * 12 / link_bytes_per_s
        total = setup + max(render, link)
        ideal = spp * pixels / (rate * machines)
        print(f"predicted, {machines} machines, {size}x{size} {spp} spp: {tasks} tasks of {task_render:.2f} s in "
              f"{waves} waves -> {render:.2f} s of passes; {tasks * pixels * 12 / 1e6:.0f} MB to the client = "
              f"{link:.2f} s at 1 Gb/s; +{setup:.1f} s setup -> {total:.2f} s, {ideal / total:.0%} of "
              f"{machines}x one machine")  # fmt: skip


if __name__ == "__main__":
    os.environ.setdefault("PYTHONWARNINGS", "ignore")
    main()
