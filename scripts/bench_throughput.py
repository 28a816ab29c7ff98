"""Throughput benchmark: M paths/s and seconds on the race scene and the default scene.

    python scripts/bench_throughput.py [--spp 16] [--rounds 3] [--threads N] [--device cpu]

Each scene is prepared (loaded, uploaded, compiled) once; compile time is reported separately. Rounds
alternate between scenes and the median is reported, since these machines are noisy (+-25%).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from warp_ibl.render.renderer import PreparedScene, RenderSettings, render_prepared  # noqa: E402
from warp_ibl.scene.usd_loader import load_scene  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--spp", type=int, default=16)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--max-depth", type=int, default=8)
    ap.add_argument("--scenes", nargs="*", default=["race.usda", "default.usda"])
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

    rates = {name: [] for name in args.scenes}
    seconds = {name: [] for name in args.scenes}
    threads_used = None
    for r in range(args.rounds):
        for name in args.scenes:
            settings = RenderSettings(
                args.size, args.size, args.spp, None, args.max_depth, r, args.device, args.threads
            )
            res = render_prepared(prepared[name], settings)
            rates[name].append(res.paths_per_second / 1e6)
            seconds[name].append(res.seconds)
            threads_used = res.threads

    print(f"\n{args.size}x{args.size}, {args.spp} spp, max depth {args.max_depth}, device {args.device}, "
          f"{threads_used} threads, {os.cpu_count()} cores, {args.rounds} rounds (median [min-max])")  # fmt: skip
    print(f"{'scene':<16} {'M paths/s':>22} {'seconds':>10}")
    for name in args.scenes:
        rs = rates[name]
        print(f"{name:<16} {statistics.median(rs):8.2f} [{min(rs):.2f}-{max(rs):.2f}]"
              f" {statistics.median(seconds[name]):10.2f}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
