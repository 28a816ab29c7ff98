"""Equal-time error, warp_ibl against Mitsuba 3, as medians of alternated pairs in one process.

    python scripts/bench_equal_time.py [--scenes race teapot_studio ...] [--times 5 20] [--pairs 3]
                                       [--mitsuba-samplers independent stratified ...] [--size 256] [--doc]

For each scene of ``scripts/bench_error.py``'s suite that Mitsuba can express, warm (kernels and JIT compiled
before timing), each pair renders warp_ibl (its default settings) and then Mitsuba (each sampler asked for) for
every budget in ``--times``; each renderer is compared with its own converged reference (the cached ones of
bench_error.py: two independent halves of 2048 spp). Reported per scene, renderer and budget, as medians over
the pairs: spp, seconds, M paths/s, relMSE, relMSE without the worst 0.1% of pixels, relMSE less the
reference's own noise (the "floor", estimated from the difference of its two halves: without it, a budget
that reaches the reference's spp measures the reference), and the ratio warp_ibl / Mitsuba of (relMSE -
floor) x seconds computed per pair (below 1: warp_ibl has the lower error at equal time). These machines
drift by up to 2x within minutes: only the per-pair ratios are meaningful.
``--doc`` writes the table to docs/bench/equal_time.md. ``--warp-adaptive T`` adds a line for warp_ibl with
adaptive sampling (``noise_threshold=T``, the same time budgets): consistent, not unbiased, so reported apart;
its ratio is its own over the first Mitsuba sampler's.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))  # the sibling bench_error module

import bench_error as be  # noqa: E402

from warp_ibl.renderer.passes import PreparedScene  # noqa: E402

MITSUBA_SAMPLERS = ("independent", "stratified", "multijitter", "orthogonal", "ldsampler")
MITSUBA_SCENES = ("race", "default", "teapot_studio", "teapot_city", "furnace", "lights_100", "race_sun")


def parallel_suns(scene):
    """The scene with every distant light parallel (angle 0), or None when it has no distant light with an
    extent. Mitsuba's ``directional`` emitter has none (``scene_to_mitsuba`` gives it the cone's irradiance), so
    its render has neither the sun's disc in mirrors nor its caustics: to compare the same integral, warp_ibl
    renders the sun the same way (a normalized distant light keeps its irradiance at angle 0)."""
    if not any(light.kind == "distant" and light.angle > 0.0 for light in scene.lights):
        return None
    lights = [dataclasses.replace(light, angle=0.0) if light.kind == "distant" else light for light in scene.lights]
    return dataclasses.replace(scene, lights=lights)


def references(bs, prepared, scene, conv, variant, size, extra=None):
    """(warp_ibl reference, Mitsuba reference), rendered once and cached as bench_error.py does. A scene with an
    analytic answer (the furnace) is compared with converged renders too: at the benchmark's max depth both
    renderers share a small bias against the analytic value, which would otherwise floor both errors alike and
    hide the noise the comparison is about (the analytic value is tested in tests/test_analytic.py)."""
    mode = be.MODES["full"]
    cap = bs.ref_cap_s or mode["ref_cap_s"]
    key = be.reference_key(bs.name, bs.files, "warp_ibl", size, mode["ref_spp"], cap, extra)
    wref = be.cached_reference(
        key, lambda n, seed: be.warp_half(prepared, size, n, seed, cap), mode["ref_spp"], refresh=False
    )
    from warp_ibl.testing.mitsuba_scene import CONVERSION_VERSION

    mextra = {"conversion": CONVERSION_VERSION} if CONVERSION_VERSION > 1 else None  # version 1: the old keys
    key = be.reference_key(bs.name, bs.files, f"mitsuba_{variant}", size, mode["ref_spp"], cap, mextra)
    mref = be.cached_reference(key, lambda n, seed: be.mitsuba_half(conv, n, seed, cap), mode["ref_spp"], refresh=False)
    return wref, mref


def floored(step: dict) -> float:
    """relMSE less the reference's noise floor, kept positive (a tenth of the raw value at least)."""
    return max(step["relmse_minus_floor"], 0.1 * step["relmse"], 1e-30)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", nargs="*", default=list(MITSUBA_SCENES))
    ap.add_argument("--times", nargs="*", type=float, default=[5.0, 20.0])
    ap.add_argument("--pairs", type=int, default=3)
    ap.add_argument("--size", type=int, default=be.MODES["full"]["size"])
    ap.add_argument("--mitsuba-samplers", nargs="*", default=["independent"], choices=MITSUBA_SAMPLERS)
    ap.add_argument("--warp-adaptive", type=float, metavar="T",
                    help="also warp_ibl with adaptive sampling at this threshold (biased: reported apart)")  # fmt: skip
    ap.add_argument("--doc", action="store_true", help="write docs/bench/equal_time.md")
    ap.add_argument("--doc-append", action="store_true",
                    help="append this run's table to docs/bench/equal_time.md as a new section")  # fmt: skip
    args = ap.parse_args()

    from warp_ibl.testing.mitsuba_scene import scene_to_mitsuba, setup_mitsuba

    _, variant = setup_mitsuba()
    if not variant.startswith("llvm"):  # the issue compares with llvm_ad_rgb; scalar_rgb is several times slower
        be.log(
            f"WARNING: Mitsuba runs {variant}, not llvm_ad_rgb (apt-get install libllvm19): not the issue's baseline"
        )
    rows = []
    for bs in be.suite():
        if bs.name not in args.scenes or not bs.mitsuba:
            continue
        if any(not Path(p).is_file() for p in bs.files):
            be.log(f"{bs.name}: skipped (missing files)")
            continue
        scene = bs.build()
        extra = None
        parallel = parallel_suns(scene)
        if parallel is not None:
            be.log(f"{bs.name}: distant lights made parallel on both sides (Mitsuba's directional has no extent)")
            scene, extra = parallel, {"distant_lights": "parallel"}
        prepared = PreparedScene(scene, "cpu")
        convs = {
            s: scene_to_mitsuba(scene, prepared.camera, args.size, args.size, max_depth=be.MAX_DEPTH, sampler=s)
            for s in args.mitsuba_samplers
        }
        be.log(f"{bs.name}: references")
        wref, mref = references(bs, prepared, scene, convs[args.mitsuba_samplers[0]], variant, args.size, extra)
        lines = {"warp_ibl": []} | {f"mitsuba {s}": [] for s in args.mitsuba_samplers}
        adaptive_name = None
        if args.warp_adaptive is not None:
            adaptive_name = f"warp_ibl adaptive {args.warp_adaptive:g} (consistent, biased)"
            lines[adaptive_name] = []
        for pair in range(args.pairs):
            seed = 1000 + 17 * pair
            lines["warp_ibl"].append(be.run_warp_line(prepared, args.size, args.times, wref, {}, seed_base=seed))
            for s, conv in convs.items():
                lines[f"mitsuba {s}"].append(be.run_mitsuba_line(conv, args.size, args.times, mref, seed_base=seed))
            if args.warp_adaptive is not None:
                cfg = {"noise_threshold": args.warp_adaptive}
                lines[adaptive_name].append(
                    be.run_warp_line(prepared, args.size, args.times, wref, cfg, seed_base=seed)
                )
            be.log(f"{bs.name}: pair {pair + 1}/{args.pairs} done")
        for k, budget in enumerate(args.times):
            warp_steps = [p[k] for p in lines["warp_ibl"]]
            first_mitsuba = [p[k] for p in lines[f"mitsuba {args.mitsuba_samplers[0]}"]]
            for name, pairs in lines.items():
                steps = [p[k] for p in pairs]
                ratio = None
                if name.startswith("mitsuba"):
                    ratio = statistics.median(
                        (floored(w) * w["seconds"]) / (floored(m) * m["seconds"])
                        for w, m in zip(warp_steps, steps, strict=True)
                    )
                elif name == adaptive_name:
                    ratio = statistics.median(
                        (floored(a) * a["seconds"]) / (floored(m) * m["seconds"])
                        for a, m in zip(steps, first_mitsuba, strict=True)
                    )
                rows.append((bs.name, name, budget, steps, ratio))
                med = lambda key, st=steps: statistics.median(s[key] for s in st)  # noqa: E731
                be.log(
                    f"{bs.name} {name} {budget:g} s: {med('spp'):.0f} spp, {med('mpaths_per_s'):.2f} M paths/s, "
                    f"relMSE {med('relmse'):.3g} (trimmed {med('relmse_trimmed'):.3g}, - floor "
                    f"{med('relmse_minus_floor'):.3g})"
                    + (f", warp_ibl/this relMSE x s ratio {ratio:.2f}" if ratio is not None else "")
                )
    table = markdown(rows, args, variant)
    print(table)
    out = ROOT / "docs" / "bench" / "equal_time.md"
    if args.doc or (args.doc_append and not out.is_file()):
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(table)
        be.log(f"wrote {out}")
    elif args.doc_append:
        section = table.replace(
            "# Equal-time error: warp_ibl against Mitsuba 3", f"## Run of {time.strftime('%Y-%m-%d %H:%M')}"
        )
        out.write_text(out.read_text().rstrip("\n") + "\n\n" + section)
        be.log(f"appended to {out}")
    return 0


def markdown(rows, args, variant: str = "llvm_ad_rgb") -> str:
    cmd = "python scripts/bench_equal_time.py " + " ".join(sys.argv[1:])
    out = [
        "# Equal-time error: warp_ibl against Mitsuba 3",
        "",
        f"`{cmd}` ({time.strftime('%Y-%m-%d')}; {args.size}x{args.size}, depth {be.MAX_DEPTH}, medians of "
        f"{args.pairs} alternated pairs; each renderer against its own converged reference; Mitsuba `{variant}`). "
        "Ratio: warp_ibl's "
        "(relMSE - floor) x seconds over this line's, per pair, median (below 1: warp_ibl has the lower error at "
        "equal time).",
        "",
        "| scene | renderer | budget s | seconds | spp | M paths/s | relMSE | trimmed | relMSE - floor | "
        "(relMSE - floor) x s | ratio |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for scene, name, budget, steps, ratio in rows:

        def med(key, st=steps):
            return statistics.median(s[key] for s in st)

        eff = statistics.median(floored(s) * s["seconds"] for s in steps)
        out.append(
            f"| {scene} | {name} | {budget:g} | {med('seconds'):.2f} | {med('spp'):.0f} | {med('mpaths_per_s'):.2f} | "
            f"{med('relmse'):.3g} | {med('relmse_trimmed'):.3g} | {med('relmse_minus_floor'):.3g} | {eff:.3g} | "
            + (f"{ratio:.2f}" if ratio is not None else "")
            + " |"
        )
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    sys.exit(main())
