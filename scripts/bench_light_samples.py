"""Several light samples at the first hit (``light_samples``) against one, at equal samples per pixel.

    python scripts/bench_light_samples.py [--scenes teapot_studio race lights_100 teapot_city default furnace]
                                          [--light-samples 1 2 4] [--spp 64] [--seeds 8] [--size 128]

Each scene of ``scripts/bench_error.py``'s suite is rendered with every ``--light-samples`` value in turn, for
``--seeds`` seeds (the same seeds for every value), on one thread, against the suite's cached converged reference
(made on first use, as bench_error does). Printed per value: the medians over seeds of the ratios to the first
value of relMSE, of relMSE without the worst 0.1% of pixels, and of the process CPU time, and their products
(the efficiency ratio: below 1, the extra light samples pay). CPU time rather than wall time, so that other jobs
on the machine disturb the figures less.
"""

from __future__ import annotations

import argparse
import resource
import statistics
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

import bench_error as be  # noqa: E402

from warp_ibl.renderer.passes import PreparedScene, render_prepared  # noqa: E402

SEED_BASE = 1000


def cpu_seconds() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def reference(bs, prepared, size):
    if bs.analytic is not None:
        return be.analytic_reference(bs.analytic, size)
    mode = be.MODES["full"]
    cap = bs.ref_cap_s or mode["ref_cap_s"]
    key = be.reference_key(bs.name, bs.files, "warp_ibl", size, mode["ref_spp"], cap)
    return be.cached_reference(
        key, lambda n, seed: be.warp_half(prepared, size, n, seed, cap), mode["ref_spp"], refresh=False
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", nargs="+", default=["teapot_studio", "race", "lights_100", "teapot_city", "default",
                                                    "furnace"])  # fmt: skip
    ap.add_argument("--light-samples", nargs="+", type=int, default=[1, 2, 4])
    ap.add_argument("--spp", type=int, default=64)
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--size", type=int, default=128)
    args = ap.parse_args()
    suite = {bs.name: bs for bs in be.suite()}
    unknown = [name for name in args.scenes if name not in suite]
    if unknown:
        print(f"unknown scenes {unknown}; the suite has {sorted(suite)}")
        return 2
    ns = args.light_samples
    print("| scene | light samples | relMSE ratio | trimmed | CPU time | relMSE x CPU | trimmed x CPU |")
    print("|---|---|---|---|---|---|---|")
    for name in args.scenes:
        bs = suite[name]
        prepared = PreparedScene(bs.build())
        ref = reference(bs, prepared, args.size)
        for n in ns:  # compile every variant before timing
            render_prepared(prepared, be.warp_settings(16, spp=1, cfg={"light_samples": n}))
        runs = {n: [] for n in ns}
        for seed in range(args.seeds):
            for n in ns:
                cfg = {"light_samples": n, "threads": 1}
                c0 = cpu_seconds()
                res = render_prepared(
                    prepared, be.warp_settings(args.size, spp=args.spp, seed=SEED_BASE + seed, cfg=cfg)
                )
                seconds = cpu_seconds() - c0
                m = be.error_metrics(res.image, ref)
                runs[n].append((m["relmse"], m["relmse_trimmed"], seconds))
        for n in ns:
            ratio = [
                statistics.median(a[i] / b[i] for a, b in zip(runs[n], runs[ns[0]], strict=True)) for i in range(3)
            ]
            print(
                f"| {name} | {n} | {ratio[0]:.3f} | {ratio[1]:.3f} | {ratio[2]:.3f} | {ratio[0] * ratio[2]:.3f} | "
                f"{ratio[1] * ratio[2]:.3f} |",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
