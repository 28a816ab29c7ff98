"""Denoising against time: raw renders at 1 s and 20 s against the 1 s render denoised by Open Image Denoise.

    python scripts/bench_denoise.py [--size 256] [--ref-spp 8192] [--scenes race teapot] [--configs]
                                    [--sweep SPP ...] [--experiments SPP ...] [--timing-size 512] [--rounds 5]
                                    [--maps DIR] [--doc]

For the race scene and the shared Teapot under ``studio.exr`` (skipped when ``../shared`` lacks it), at
256x256: the raw image at 1 s and at 20 s, and the 1 s render (with its albedo and normal AOVs) denoised
with ``warp_ibl.denoise``'s defaults, each against a converged reference (8192 spp in two independent
halves, cached in ``.bench_cache/``; at 2048 spp the reference's own noise was a third of the raw 20 s
render's FLIP on the Teapot): relMSE, the same without the 0.1% worst pixels, and FLIP, computed as
``scripts/bench_error.py`` does. Denoised rows are biased: their error does not go to 0 with time.
The denoised row is what ``--denoise`` does (``warp_ibl.denoise.denoise_render``: one filter at quality high,
the auxiliaries taken as noisy, at every sample count); ``--configs`` adds a
row per other OIDN configuration (quality x auxiliary mode) for the same 1 s render. ``--sweep 16 64 256``
adds raw and denoised rows at those sample counts (what the denoiser is worth in samples). ``--maps DIR``
writes, per scene, a PNG of the raw 1 s, denoised 1 s, raw 20 s and reference images above their FLIP
error maps.

``--experiments 16 64`` compares, at those sample counts (mean of two seeds, FLIP of the whole image and of the
pixels the guides change): the first-hit guides against ``specular_guides`` (albedo and normal at the first
non-delta vertex), and denoising the whole image against a light-path split (direct light at the first hit,
rendered with ``max_depth`` 2 and the same seed, so the same first two vertices, and the rest, the full render
minus it), each part denoised with the same guides and summed.

The denoise step is timed apart at ``--timing-size`` (512x512) at quality high with each auxiliary mode
(every quality with ``--configs``): the median of ``--rounds`` calls on a 4 spp render of the race scene,
after one untimed call that creates the filters. ``--doc`` appends the tables, with the command, to
docs/denoise/README.md.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))

from bench_error import (  # noqa: E402
    SHARED,
    cached_reference,
    error_metrics,
    log,
    reference_key,
    tonemap,
    usd_scene,
    warp_half,
    warp_settings,
)

from warp_ibl.denoise import (  # noqa: E402
    AUX_AOVS,
    AUX_MODES,
    DEFAULT_AUX,
    DEFAULT_QUALITY,
    QUALITIES,
    timed_denoise,
)
from warp_ibl.renderer.passes import PreparedScene, render_prepared  # noqa: E402

DOC = ROOT / "docs" / "denoise" / "README.md"
RAW_BUDGETS = (1.0, 20.0)  # seconds of rendering for the raw rows
DENOISE_BUDGET = 1.0  # seconds of rendering before the denoised rows
TIMING_SPP = 4
STEP_GOAL_S = 0.5  # the goal for the denoise step at 512x512
MAP_MAX = 0.3  # FLIP error drawn white in the --maps images
SEED = 7
RACE = ROOT / "usd_scenes" / "race.usda"
TEAPOT = SHARED / "usd_assets" / "Teapot" / "Teapot.usd"
SCENES = {
    "race": (usd_scene(RACE), [RACE, SHARED / "hdri" / "forest.exr"]),
    "teapot": (usd_scene(TEAPOT, "studio.exr"), [TEAPOT, SHARED / "hdri" / "studio.exr"]),
}


def settings(size: int, aovs=(), specular_guides=False, **kw):
    guides = {"specular_guides": True} if specular_guides else {}  # only --experiments asks for them
    return warp_settings(size, cfg={"aovs": aovs, **guides}, **kw)


def row(label: str, res, metrics: dict, denoise_s: float | None = None) -> dict:
    return {"label": label, "spp": res.spp, "render_s": res.seconds, "denoise_s": denoise_s, **metrics}


def bench_scene(name: str, size: int, ref_spp: int, configs: bool, refresh: bool, maps: Path | None,
                sweep=()) -> list[dict]:  # fmt: skip
    build, files = SCENES[name]
    prepared = PreparedScene(build(), "cpu")
    key = reference_key(f"denoise_{name}", files, "warp_ibl", size, ref_spp, None)
    log(f"{name}: reference ({ref_spp} spp, cached in .bench_cache/)")
    ref = cached_reference(key, lambda n, seed: warp_half(prepared, size, n, seed, None), ref_spp, refresh)
    for aovs in ((), AUX_AOVS):  # compile and warm up both kernels outside the clock
        prepared.compile(settings(size, spp=1, aovs=aovs))
        render_prepared(prepared, settings(16, spp=1, aovs=aovs))
    rows, images = [], {}
    for k, budget in enumerate(RAW_BUDGETS):
        res = render_prepared(prepared, settings(size, time_limit=budget, seed=SEED + k))
        rows.append(row(f"raw {budget:g} s", res, error_metrics(res.image, ref)))
        images[f"raw {budget:g} s"] = res.image
        log(f"{name}: {rows[-1]['label']}: {res.spp} spp, FLIP {rows[-1]['flip']:.4f}")
    res = render_prepared(prepared, settings(size, time_limit=DENOISE_BUDGET, seed=SEED + 10, aovs=AUX_AOVS))
    default = (DEFAULT_QUALITY, DEFAULT_AUX)  # what --denoise does
    for quality, mode in variants(configs, default):
        inputs = (res.image, res.aovs["albedo"], res.aovs["normal"])
        timed_denoise(*inputs, quality=quality, aux=mode)  # the device and this variant's filters, outside the clock
        image, seconds = timed_denoise(*inputs, quality=quality, aux=mode)
        how = f"{quality}, {mode} aux"
        if (quality, mode) == default:
            how += ", as --denoise"
            images[f"denoised {DENOISE_BUDGET:g} s"] = image
        label = f"raw {DENOISE_BUDGET:g} s + OIDN ({how}; biased)"
        rows.append(row(label, res, error_metrics(image, ref), seconds))
        rows[-1]["default"] = (quality, mode) == default
        log(f"{name}: {label}: FLIP {rows[-1]['flip']:.4f}, denoise {seconds:.2f} s")
    for spp in sweep:  # equal samples: what the denoiser is worth in samples per pixel
        res = render_prepared(prepared, settings(size, spp=spp, seed=SEED + 100 + spp, aovs=AUX_AOVS))
        rows.append(row(f"raw {spp} spp", res, error_metrics(res.image, ref)))
        inputs = (res.image, res.aovs["albedo"], res.aovs["normal"])
        timed_denoise(*inputs)  # filters outside the clock
        image, seconds = timed_denoise(*inputs)
        rows.append(row(f"raw {spp} spp + OIDN (as --denoise; biased)", res, error_metrics(image, ref), seconds))
        log(f"{name}: {spp} spp: FLIP raw {rows[-2]['flip']:.4f}, denoised {rows[-1]['flip']:.4f}")
    rows.append({"label": "reference", "spp": ref.spp, "render_s": ref.seconds, "floor": ref.floor})
    if maps is not None:
        write_maps(maps / f"denoise_{name}_flip.png", images, ref)
    return rows


EXPERIMENT_SEEDS = (21, 22)
DIRECT_DEPTH = 2  # max_depth of the direct-light part: the camera hit, its NEE and its BSDF ray's emitter


def experiments(name: str, size: int, ref_spp: int, sample_counts) -> list[dict]:
    """First-hit against specular guides, and the whole image against the direct/rest split (see the module)."""
    build, files = SCENES[name]
    prepared = PreparedScene(build(), "cpu")
    ref = cached_reference(reference_key(f"denoise_{name}", files, "warp_ibl", size, ref_spp, None), None, ref_spp,
                           False)  # fmt: skip
    rows = []
    for spp in sample_counts:
        flips: dict[str, list] = {}
        for seed in EXPERIMENT_SEEDS:
            images, guides = {}, {}
            for specular in (False, True):
                s = settings(size, spp=spp, seed=seed, aovs=AUX_AOVS, specular_guides=specular)
                res = render_prepared(prepared, s)
                guides[specular] = (res.aovs["albedo"], res.aovs["normal"])
                images.setdefault("raw", res.image)
                images[f"denoised, {'specular' if specular else 'first-hit'} guides"] = timed_denoise(
                    res.image, *guides[specular]
                )[0]
                if not specular:
                    direct = render_prepared(prepared, replace(s, max_depth=DIRECT_DEPTH)).image
                    rest = np.maximum(res.image - direct, 0.0)
                    images["denoised as direct + rest, first-hit guides"] = (
                        timed_denoise(direct, *guides[False])[0] + timed_denoise(rest, *guides[False])[0]
                    )
            changed = np.abs(guides[True][0] - guides[False][0]).max(axis=2) > 1e-4
            flips.setdefault("changed", []).append(changed.mean())
            for label, image in images.items():
                error = flip_map(image, ref)
                flips.setdefault(label, []).append((error.mean(), error[changed].mean() if changed.any() else np.nan))
        for label, values in flips.items():
            if label != "changed":
                rows.append({"scene": name, "spp": spp, "label": label, "flip": np.mean([v[0] for v in values]),
                             "flip_changed": np.mean([v[1] for v in values]),
                             "changed": np.mean(flips["changed"])})  # fmt: skip
                log(f"{name} {spp} spp {label}: FLIP {rows[-1]['flip']:.4f}, where the guides differ "
                    f"{rows[-1]['flip_changed']:.4f}")  # fmt: skip
    return rows


def flip_map(image: np.ndarray, ref) -> np.ndarray:
    import flip_evaluator as flip

    return np.squeeze(flip.evaluate(ref.tonemapped, tonemap(image), "LDR", inputsRGB=True, applyMagma=False)[0])


def write_maps(path: Path, images: dict, ref) -> None:
    """The tone-mapped images side by side (reference last) above their FLIP error maps (black 0, white
    >= MAP_MAX), for seeing where each one's error sits."""
    import OpenImageIO as oiio

    order = ["raw 1 s", "denoised 1 s", "raw 20 s"]
    tops, bottoms = [], []
    for label in order:
        t = np.clip(flip_map(images[label], ref) / MAP_MAX, 0.0, 1.0)[..., None]
        tops.append(tonemap(images[label]))
        bottoms.append(np.concatenate([np.clip(3 * t - i, 0.0, 1.0) for i in range(3)], axis=2))  # black-red-white
    tops.append(ref.tonemapped)
    bottoms.append(np.zeros_like(ref.tonemapped))
    grid = np.concatenate([np.concatenate(tops, axis=1), np.concatenate(bottoms, axis=1)], axis=0)
    path.parent.mkdir(parents=True, exist_ok=True)
    oiio.ImageBuf(np.ascontiguousarray(grid.astype(np.float32))).write(str(path))  # values already sRGB
    log(f"FLIP maps ({', '.join(order)}, reference) -> {path}")


def variants(configs: bool, default: tuple[str, str]) -> list[tuple[str, str]]:
    """(quality, auxiliary mode) pairs: the default first, then every other with ``configs``."""
    every = [(q, m) for q in QUALITIES for m in AUX_MODES]
    return [default] + [v for v in every if v != default] if configs else [default]


def time_denoise(size: int, rounds: int, configs: bool) -> list[dict]:
    """Seconds of the denoise step on a TIMING_SPP render of the race scene at size x size, at quality high with
    each auxiliary mode (every quality with configs), alternated over ``rounds``: each round calls every variant
    twice, the first call building its filters (the denoiser keeps one variant's), the second timed alone."""
    build, _ = SCENES["race"]
    prepared = PreparedScene(build(), "cpu")
    res = render_prepared(prepared, settings(size, spp=TIMING_SPP, seed=SEED, aovs=AUX_AOVS))
    pairs = variants(configs, (DEFAULT_QUALITY, DEFAULT_AUX))
    if not configs:
        pairs += [(DEFAULT_QUALITY, m) for m in AUX_MODES if m != DEFAULT_AUX]
    args = (res.image, res.aovs["albedo"], res.aovs["normal"])
    firsts, times = ({pair: [] for pair in pairs} for _ in range(2))
    for _ in range(rounds):
        for quality, mode in pairs:
            firsts[(quality, mode)].append(timed_denoise(*args, quality=quality, aux=mode)[1])
            times[(quality, mode)].append(timed_denoise(*args, quality=quality, aux=mode)[1])
    out = []
    for (quality, mode), t in times.items():
        out.append({"quality": quality, "aux": mode, "first_s": statistics.median(firsts[(quality, mode)]),
                    "median_s": statistics.median(t), "min_s": min(t), "max_s": max(t)})  # fmt: skip
        log(f"denoise {size}x{size} {quality} {mode} aux: median {out[-1]['median_s']:.3f} s")
    return out


def fmt(x, digits=3) -> str:
    if x is None:
        return ""
    return f"{x:.{digits}g}" if isinstance(x, float) else str(x)


def markdown(command: str, size: int, results: dict, timing: list[dict], timing_size: int, extra=()) -> str:
    load = os.getloadavg()
    lines = [
        f"`{command}` ({time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, {platform.machine()}, "
        f"{os.cpu_count()} cores, load average {load[0]:.1f} / {load[1]:.1f} when the report was written; "
        f"{size}x{size}, errors against each scene's converged reference):",
        "",
        "| scene | image | spp | render s | denoise s | relMSE | relMSE trimmed | FLIP |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for name, rows in results.items():
        for r in rows:
            if r["label"] == "reference":
                continue
            lines.append(
                f"| {name} | {r['label']} | {r['spp']} | {r['render_s']:.2f} | {fmt(r['denoise_s'], 2)} | "
                f"{fmt(r['relmse'])} | {fmt(r['relmse_trimmed'])} | {fmt(r['flip'])} |"
            )
    refs = ", ".join(
        f"{name} {r['spp']} spp in {r['render_s']:.0f} s (relMSE floor {r['floor']:.2g})"
        for name, rows in results.items()
        for r in rows
        if r["label"] == "reference"
    )
    lines += ["", f"References: {refs}.", ""]
    lines += [
        f"The denoise step at {timing_size}x{timing_size} (race, {TIMING_SPP} spp; seconds, medians of the rounds; "
        "the first call builds the variant's filters, the device already made):",
        "",
        "| quality | auxiliaries | first call | median | min | max |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for t in timing:
        aux = f"{t['aux']} ({3 if t['aux'] == 'prefiltered' else 1} filter{'s' if t['aux'] == 'prefiltered' else ''})"
        if (t["quality"], t["aux"]) == (DEFAULT_QUALITY, DEFAULT_AUX):
            aux += ", as --denoise"
        lines.append(
            f"| {t['quality']} | {aux} | {t['first_s']:.2f} | {t['median_s']:.2f} | {t['min_s']:.2f} | "
            f"{t['max_s']:.2f} |"
        )
    if extra:
        lines += ["", f"Experiments (FLIP, mean of seeds {EXPERIMENT_SEEDS}; the last column over the pixels whose "
                  "guides the specular chain changes, the fraction of the image in brackets):", "",
                  "| scene | spp | image | FLIP | FLIP where the guides differ |",
                  "| --- | --- | --- | --- | --- |"]  # fmt: skip
        lines += [f"| {r['scene']} | {r['spp']} | {r['label']} | {r['flip']:.4f} | {r['flip_changed']:.4f} "
                  f"({r['changed']:.3f}) |" for r in extra]  # fmt: skip
    lines += ["", *goals(results, timing, timing_size)]
    return "\n".join(lines) + "\n"


def goals(results: dict, timing: list[dict], timing_size: int) -> list[str]:
    """The issue's goals: --denoise's FLIP at 1 s below the raw FLIP at 20 s; the step under 0.5 s."""
    out = []
    for name, rows in results.items():
        denoised = next(r for r in rows if r.get("default"))
        raw = next(r for r in rows if r["label"] == f"raw {RAW_BUDGETS[-1]:g} s")
        verdict = "met" if denoised["flip"] < raw["flip"] else "not met"
        out.append(f"- {name}: FLIP denoised at {DENOISE_BUDGET:g} s {denoised['flip']:.4f} against raw at "
                   f"{RAW_BUDGETS[-1]:g} s {raw['flip']:.4f}: {verdict}")  # fmt: skip
    for t in timing:
        if (t["quality"], t["aux"]) == (DEFAULT_QUALITY, DEFAULT_AUX):  # what --denoise runs at every spp
            verdict = "met" if t["median_s"] < STEP_GOAL_S else "not met"
            out.append(f"- denoise step at {timing_size}x{timing_size} (--denoise: {t['aux']} aux at every spp): "
                       f"{t['median_s']:.2f} s against {STEP_GOAL_S} s: {verdict}")  # fmt: skip
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--ref-spp", type=int, default=8192)
    ap.add_argument("--scenes", nargs="*", default=list(SCENES), choices=list(SCENES))
    ap.add_argument("--configs", action="store_true", help="every OIDN quality with every auxiliary mode")
    ap.add_argument(
        "--sweep",
        type=int,
        nargs="*",
        default=[],
        metavar="SPP",
        help="also raw and denoised rows at these sample counts (what the denoiser is worth in spp)",
    )
    ap.add_argument("--experiments", type=int, nargs="*", default=[], metavar="SPP",
                    help="specular guides and the direct/rest split against the defaults at these spp")  # fmt: skip
    ap.add_argument("--timing-size", type=int, default=512)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--refresh-refs", action="store_true")
    ap.add_argument("--maps", type=Path, help="write each scene's images and FLIP error maps as a PNG here")
    ap.add_argument("--doc", action="store_true", help="append the tables to docs/denoise/README.md")
    args = ap.parse_args()
    command = "python scripts/bench_denoise.py " + " ".join(sys.argv[1:])
    results = {}
    for name in args.scenes:
        missing = [str(p) for p in SCENES[name][1] if not Path(p).is_file()]
        if missing:
            log(f"{name}: skipped (missing {', '.join(missing)})")
            continue
        results[name] = bench_scene(
            name, args.size, args.ref_spp, args.configs, args.refresh_refs, args.maps, args.sweep
        )
    extra = [r for name in results for r in experiments(name, args.size, args.ref_spp, args.experiments)]
    timing = time_denoise(args.timing_size, args.rounds, args.configs)
    report = markdown(command.strip(), args.size, results, timing, args.timing_size, extra)
    print(report)
    if args.doc:
        with open(DOC, "a", encoding="utf-8") as f:
            f.write("\n" + report)
        log(f"appended to {DOC.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
