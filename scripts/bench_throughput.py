"""Throughput benchmark: M paths/s and seconds on the race scene and the default scene.

    python scripts/bench_throughput.py [--spp 16] [--rounds 3] [--threads N] [--device cpu] [--mitsuba]

Each scene is prepared (loaded, uploaded, compiled) once; compile time is reported separately. Rounds
alternate between scenes and the median is reported, since these machines are noisy (+-25%).
With ``--mitsuba`` (the optional ``bench`` extra), Mitsuba 3 renders the race scene converted from the same
Scene (warp_ibl/testing/mitsuba_scene.py) at the same size, spp and depth, in the same rounds.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

from warp_ibl.renderer.passes import PreparedScene, RenderSettings, render_prepared  # noqa: E402
from warp_ibl.usd.loader import load_scene  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--spp", type=int, default=16)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--max-depth", type=int, default=8)
    ap.add_argument("--scenes", nargs="*", default=["race.usda", "default.usda"])
    ap.add_argument("--mitsuba", action="store_true", help="also time Mitsuba 3 on the race scene")
    args = ap.parse_args()

    prepared = {}
    for name in args.scenes:
        t0 = time.perf_counter()
        scene = load_scene(ROOT / "usd_scenes" / name)
        t1 = time.perf_counter()
        p = PreparedScene(scene, args.device)
        t2 = time.perf_counter()
        compile_s = p.compile()
        env = scene.environment.name if scene.environment else "default sky"
        print(f"{name}: load {t1 - t0:.2f} s, upload {t2 - t1:.2f} s, kernel load/compile {compile_s:.2f} s, "
              f"environment: {env}")  # fmt: skip
        prepared[name] = p

    peers = {}
    if args.mitsuba:
        from warp_ibl.testing.mitsuba_scene import render_mitsuba, scene_to_mitsuba

        race = prepared.get("race.usda") or PreparedScene(load_scene(ROOT / "usd_scenes" / "race.usda"), "cpu")
        conv = scene_to_mitsuba(race.scene, race.camera, args.size, args.size, max_depth=args.max_depth)
        render_mitsuba(conv, spp=1)  # JIT warm-up, not timed
        peers[f"mitsuba {conv.variant} (race)"] = conv

    names = list(args.scenes) + list(peers)
    rates = {name: [] for name in names}
    seconds = {name: [] for name in names}
    threads_used = None
    for r in range(args.rounds):
        for name in args.scenes:
            settings = RenderSettings(
                width=args.size, height=args.size, spp=args.spp, max_depth=args.max_depth, seed=r, threads=args.threads
            )
            res = render_prepared(prepared[name], settings)
            rates[name].append(res.paths_per_second / 1e6)
            seconds[name].append(res.seconds)
            threads_used = res.threads
        for name, conv in peers.items():
            _, sec = render_mitsuba(conv, spp=args.spp, seed=r)
            rates[name].append(args.size * args.size * args.spp / sec / 1e6)
            seconds[name].append(sec)

    print(f"\n{args.size}x{args.size}, {args.spp} spp, max depth {args.max_depth}, device {args.device}, "
          f"{threads_used} threads, {os.cpu_count()} cores, {args.rounds} rounds (median [min-max])")  # fmt: skip
    print(f"{'scene':<34} {'M paths/s':>22} {'seconds':>10}")
    for name in names:
        rs = rates[name]
        print(f"{name:<34} {statistics.median(rs):8.2f} [{min(rs):.2f}-{max(rs):.2f}]"
              f" {statistics.median(seconds[name]):10.2f}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
