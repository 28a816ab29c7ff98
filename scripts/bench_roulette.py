"""Where Russian roulette starts (``warp_ibl.renderer.integrator.RR_START``): error and CPU time per value.

    python scripts/bench_roulette.py [--scenes race default teapot_studio lights_100] [--starts 3 4 5]
                                     [--spp 16] [--seeds 64] [--size 128]

Each value runs in its own process (the constant is compiled into the kernel), rendering each scene of
``scripts/bench_error.py``'s suite for ``--seeds`` seeds at ``--spp`` against the suite's cached converged
reference (made on first use). Printed per scene and value: relMSE as the mean over seeds (the expectation the
equal-time comparison is about: fireflies make it heavy-tailed, so many cheap renders beat a few long ones), its
median, the relMSE without the worst 0.1% of pixels (median), and the CPU seconds per render (mean).
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SEED_BASE = 300


def probe(scene: str, start: int, spp: int, seeds: int, size: int) -> dict:
    """In this process: set RR_START, render, and return the figures (run by ``main`` in a subprocess)."""
    sys.path.insert(0, str(ROOT))
    sys.path.insert(0, str(ROOT / "scripts"))
    import numpy as np

    import warp_ibl.renderer.integrator as integrator

    integrator.RR_START = start  # before any kernel is built
    import bench_error as be

    from warp_ibl.renderer.passes import PreparedScene, render_prepared

    bs = {b.name: b for b in be.suite()}[scene]
    prepared = PreparedScene(bs.build())
    mode = be.MODES["full"]
    cap = bs.ref_cap_s or mode["ref_cap_s"]
    if bs.analytic is not None:
        ref = be.analytic_reference(bs.analytic, size)
    else:
        key = be.reference_key(bs.name, bs.files, "warp_ibl", size, mode["ref_spp"], cap)
        ref = be.cached_reference(
            key, lambda n, seed: be.warp_half(prepared, size, n, seed, cap), mode["ref_spp"], refresh=False
        )
    render_prepared(prepared, be.warp_settings(16, spp=1))  # compile

    def cpu() -> float:
        r = resource.getrusage(resource.RUSAGE_SELF)
        return r.ru_utime + r.ru_stime

    rel, trimmed, seconds = [], [], []
    for seed in range(seeds):
        c0 = cpu()
        res = render_prepared(prepared, be.warp_settings(size, spp=spp, seed=SEED_BASE + seed))
        seconds.append(cpu() - c0)
        m = be.error_metrics(res.image, ref)
        rel.append(m["relmse"])
        trimmed.append(m["relmse_trimmed"])
    return {
        "mean": float(np.mean(rel)),
        "median": float(np.median(rel)),
        "trimmed": float(np.median(trimmed)),
        "cpu_s": float(np.mean(seconds)),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", nargs="+", default=["race", "default", "teapot_studio", "lights_100"])
    ap.add_argument("--starts", nargs="+", type=int, default=[3, 4, 5])
    ap.add_argument("--spp", type=int, default=16)
    ap.add_argument("--seeds", type=int, default=64)
    ap.add_argument("--size", type=int, default=128)
    ap.add_argument("--probe", nargs=2, metavar=("SCENE", "START"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.probe:
        print(json.dumps(probe(args.probe[0], int(args.probe[1]), args.spp, args.seeds, args.size)))
        return 0
    print("| scene | RR start | relMSE mean | median | trimmed median | CPU s per render |")
    print("|---|---|---|---|---|---|")
    for scene in args.scenes:
        for start in args.starts:
            cmd = [sys.executable, __file__, "--probe", scene, str(start), "--spp", str(args.spp),
                   "--seeds", str(args.seeds), "--size", str(args.size)]  # fmt: skip
            out = subprocess.run(cmd, capture_output=True, text=True)
            if out.returncode != 0:
                print(f"{scene} at {start}: failed\n{out.stderr[-2000:]}")
                return 1
            r = json.loads(out.stdout.strip().splitlines()[-1])
            print(f"| {scene} | {start} | {r['mean']:.4g} | {r['median']:.4g} | {r['trimmed']:.4g} | "
                  f"{r['cpu_s']:.3f} |", flush=True)  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
