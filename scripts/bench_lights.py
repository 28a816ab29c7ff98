"""Many lights against one: M paths/s of the race scene under its environment with 1 sphere light and with
100 small ones (the same total area and radiance, so the same power), rendered alternately in one process.

    python scripts/bench_lights.py [--spp 8] [--rounds 5] [--size 256] [--threads N] [--lights 100]

Both scenes are prepared (uploaded, compiled) before timing. Each round renders both with the same seed;
the medians of the rounds and the median of the per-round ratios (many / one) are printed, with the race
scene as loaded (its environment alone) for reference. The light
grid is ``bench_components.sphere_grid``, which times the same sets' NEE samples on their own.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import statistics
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))  # bench_components: the shared light grid

from bench_components import ONE_LIGHT_RADIUS, sphere_grid  # noqa: E402

from warp_ibl.renderer.passes import PreparedScene, RenderSettings, render_prepared  # noqa: E402
from warp_ibl.usd.loader import load_scene  # noqa: E402

TARGET_RATIO = 0.5  # the lights issue: many lights keep at least this share of one light's paths/s


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--spp", type=int, default=8)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--max-depth", type=int, default=8)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--lights", type=int, default=100, help="sphere lights in the many-light scene")
    args = ap.parse_args()

    race = load_scene(ROOT / "usd_scenes" / "race.usda")
    scenes = {
        "env only (race as loaded)": race,
        "1 sphere light + env": dataclasses.replace(race, lights=sphere_grid(1, ONE_LIGHT_RADIUS)),
        f"{args.lights} sphere lights + env": dataclasses.replace(
            race, lights=sphere_grid(args.lights, ONE_LIGHT_RADIUS / args.lights**0.5)
        ),
    }
    prepared = {}
    for name, scene in scenes.items():
        p = PreparedScene(scene, "cpu")
        print(f"{name}: kernel load/compile {p.compile():.2f} s")
        prepared[name] = p

    rates = {name: [] for name in scenes}
    threads = None
    for r in range(args.rounds):
        for name, p in prepared.items():
            settings = RenderSettings(width=args.size, height=args.size, spp=args.spp, max_depth=args.max_depth,
                                      seed=r, threads=args.threads)  # fmt: skip
            res = render_prepared(p, settings)
            rates[name].append(res.paths_per_second / 1e6)
            threads = res.threads
    one, many = (rates[name] for name in list(scenes)[1:])
    ratios = [m / o for m, o in zip(many, one, strict=True)]
    print(f"\nrace, {args.size}x{args.size}, {args.spp} spp, max depth {args.max_depth}, {threads} threads, "
          f"{os.cpu_count()} cores, {args.rounds} rounds (median [min-max])")  # fmt: skip
    for name, rs in rates.items():
        print(f"{name:<30} {statistics.median(rs):8.2f} M paths/s [{min(rs):.2f}-{max(rs):.2f}]")
    ratio = statistics.median(ratios)
    print(f"{'ratio (many / one)':<30} {ratio:8.3f} [{min(ratios):.3f}-{max(ratios):.3f}] "
          f"({'meets' if ratio >= TARGET_RATIO else 'below'} the {TARGET_RATIO} target)")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
