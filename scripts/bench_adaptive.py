"""Adaptive sampling against uniform sampling at equal time.

    python scripts/bench_adaptive.py [--scenes race default teapot_studio] [--thresholds 0.1 0.05 0.03]
                                     [--size 128] [--pairs 3] [--ref-spp 2048] [--max-spp 4096]

For each scene and threshold: an adaptive render (``noise_threshold``, at most ``--max-spp``) takes T seconds;
a uniform render is then given T seconds (``time_limit``). The two alternate, ``--pairs`` times with new seeds,
both against one converged uniform reference (``--ref-spp``, its own seed). Printed per threshold: mean spp,
seconds, relMSE of both (and without the worst 0.1% of pixels), and the median of the per-pair ratios
adaptive / uniform of relMSE (at equal time, so the ratio of relMSE x seconds as well). Adaptive sampling is
consistent, not unbiased (warp_ibl/renderer/adaptive.py): the relMSE includes its bias.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
SHARED = ROOT.parent / "shared"

from warp_ibl.renderer.passes import PreparedScene, RenderSettings, render_prepared  # noqa: E402

REF_SEED = 987_654
TRIM = 0.001  # the worst 0.1% of pixels left out of the trimmed relMSE


def load(name: str):
    from warp_ibl.api import with_environment
    from warp_ibl.usd.loader import load_scene

    if name.startswith("teapot_"):
        scene = load_scene(SHARED / "usd_assets" / "Teapot" / "Teapot.usd")
        return with_environment(scene, SHARED / "hdri" / f"{name.split('_', 1)[1]}.exr")
    return load_scene(ROOT / "usd_scenes" / f"{name}.usda")


def rel_mse(image: np.ndarray, ref: np.ndarray, trim: float = 0.0) -> float:
    """Mean over pixels of sum over channels of (x - ref)^2 / (ref^2 + 0.01), optionally without the worst pixels."""
    per_pixel = ((image.astype(np.float64) - ref) ** 2 / (ref.astype(np.float64) ** 2 + 0.01)).sum(axis=-1).ravel()
    if trim:
        per_pixel = np.sort(per_pixel)[: int(len(per_pixel) * (1.0 - trim))]
    return float(per_pixel.mean())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", nargs="+", default=["race", "default", "teapot_studio"])
    ap.add_argument("--thresholds", nargs="+", type=float, default=[0.1, 0.05, 0.03])
    ap.add_argument("--size", type=int, default=128)
    ap.add_argument("--pairs", type=int, default=3)
    ap.add_argument("--ref-spp", type=int, default=2048)
    ap.add_argument("--max-spp", type=int, default=4096)
    ap.add_argument("--min-spp", type=int, default=None, help="adaptive_min_spp (default: the renderer's)")
    args = ap.parse_args()

    size = args.size
    print(f"bench_adaptive: {size}x{size}, {args.pairs} pairs, reference {args.ref_spp} spp ({time.strftime('%H:%M')})")
    print(
        "| scene | threshold | adaptive spp (mean) | s | uniform spp | relMSE adaptive | uniform | trimmed "
        "adaptive | uniform | ratio (median) |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name in args.scenes:
        prepared = PreparedScene(load(name))
        base = dict(width=size, height=size)
        render_prepared(prepared, RenderSettings(**base, spp=1))  # compile both kernels before timing
        extra = {} if args.min_spp is None else {"adaptive_min_spp": args.min_spp}
        render_prepared(prepared, RenderSettings(**base, spp=1, noise_threshold=1.0, **extra))
        ref = render_prepared(prepared, RenderSettings(**base, spp=args.ref_spp, seed=REF_SEED)).image
        for t in args.thresholds:
            rows = []
            for k in range(args.pairs):
                a = render_prepared(prepared, RenderSettings(**base, spp=args.max_spp, seed=k, noise_threshold=t,
                                                             **extra))  # fmt: skip
                u = render_prepared(prepared, RenderSettings(**base, spp=None, time_limit=a.seconds, seed=k))
                rows.append((a, u))
            ra = [rel_mse(a.image, ref) for a, _ in rows]
            ru = [rel_mse(u.image, ref) for _, u in rows]
            ta = [rel_mse(a.image, ref, TRIM) for a, _ in rows]
            tu = [rel_mse(u.image, ref, TRIM) for _, u in rows]
            # at equal time the relMSE ratio is the relMSE x seconds ratio (the seconds differ by under a pass)
            pairs = zip(ra, ru, rows, strict=True)
            ratio = statistics.median(x * a.seconds / (y * u.seconds) for x, y, (a, u) in pairs)
            med = statistics.median
            print(
                f"| {name} | {t:g} | {med(float(a.pixel_samples.mean()) for a, _ in rows):.0f} | "
                f"{med(a.seconds for a, _ in rows):.2f} | {med(u.spp for _, u in rows):.0f} | {med(ra):.4g} | "
                f"{med(ru):.4g} | {med(ta):.4g} | {med(tu):.4g} | {ratio:.3f} |",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
