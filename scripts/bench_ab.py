"""Paired A/B throughput: the working tree against a git revision, alternating in one process.

    python scripts/bench_ab.py [--baseline REV] [--scene race.usda | teapot_studio | furnace] [--pairs 20] [--spp 2]
                               [--threads 1]
                               [--error REF_SPP] [--sampler sobol --base-sampler independent]

These machines drift by up to 2x within minutes, so two benchmark runs minutes apart cannot tell a 5%
change. Here the baseline's package (``git archive REV warp_ibl``, renamed to ``warp_ibl_base``) and the
working tree's are imported side by side; each pair renders the same scene with both, back to back, and
the median of the per-pair ratios is reported with its interquartile range.
"""

import argparse
import dataclasses
import importlib
import io
import pickle
import re
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

BASE_NAME = "warp_ibl_base"
REF_SEED = 1_000_003  # the --error reference's seed, apart from the pairs' seeds 0, 1, ...


def rel_mse(image: np.ndarray, reference: np.ndarray) -> float:
    """Mean of (x - ref)^2 / (ref^2 + 0.01), as scripts/bench_error.py defines relMSE."""
    return float(np.mean((image - reference) ** 2 / (reference**2 + 0.01)))


def export_baseline(rev: str, dest: Path) -> None:
    """Unpack ``warp_ibl`` and ``usd_scenes`` at ``rev`` into dest/warp_ibl_base and dest/usd_scenes, with the
    package's absolute imports renamed. Each side renders its own revision's scene file: a scene re-authored
    for a new feature (the glass as a MaterialX surface) would otherwise render as something else on the old
    side."""
    archive = subprocess.run(
        ["git", "-C", str(ROOT), "archive", rev, "warp_ibl", "usd_scenes"], check=True, capture_output=True
    )
    subprocess.run(["tar", "-x", "-C", str(dest)], input=archive.stdout, check=True)
    (dest / "warp_ibl").rename(dest / BASE_NAME)
    for path in (dest / BASE_NAME).rglob("*.py"):
        path.write_text(re.sub(r"\bwarp_ibl\b", BASE_NAME, path.read_text()))


# (renderer module, loader module) in each package layout the baseline may have.
LAYOUTS = (("renderer.passes", "usd.loader"), ("render.renderer", "scene.usd_loader"))


def import_side(package: str):
    """The renderer and loader modules of ``package``, whichever layout its revision has."""
    for renderer, loader in LAYOUTS:
        try:
            return importlib.import_module(f"{package}.{renderer}"), importlib.import_module(f"{package}.{loader}")
        except ModuleNotFoundError:
            continue
    raise SystemExit(f"{package}: no known renderer layout")


class _BaseUnpickler(pickle.Unpickler):
    """Unpickles the working tree's objects as the baseline package's classes (same names, renamed package)."""

    def find_class(self, module, name):
        if module == "warp_ibl" or module.startswith("warp_ibl."):
            module = BASE_NAME + module[len("warp_ibl") :]
        return super().find_class(module, name)


def suite_scenes(name: str):
    """A scene of scripts/bench_error.py's suite (``furnace``, ``teapot_studio``, ...; the Teapot and the HDRIs are
    read from ../shared) built once by the working tree, as (baseline's copy, working tree's): the same scene on
    both sides, in each side's own classes."""
    sys.path.insert(0, str(ROOT / "scripts"))
    import bench_error

    suite = {bs.name: bs for bs in bench_error.suite()}
    if name not in suite:
        raise SystemExit(f"{name}: not a file in usd_scenes/ nor one of {', '.join(suite)}")
    scene = suite[name].build()
    return _BaseUnpickler(io.BytesIO(pickle.dumps(scene))).load(), scene


def make_settings(renderer, **values):
    """``RenderSettings`` from keywords, dropping those this revision does not have (e.g. the old ``device``)."""
    known = {f.name for f in dataclasses.fields(renderer.RenderSettings)}
    return renderer.RenderSettings(**{k: v for k, v in values.items() if k in known})


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--baseline", default="HEAD", help="git revision to compare against (default HEAD)")
    ap.add_argument(
        "--scene", default="race.usda",
        help="a scene in usd_scenes/, or one of scripts/bench_error.py's suite (furnace, teapot_studio, ...: the "
        "Teapot and HDRIs from ../shared), built by the working tree for both sides",
    )  # fmt: skip
    ap.add_argument("--pairs", type=int, default=20)
    ap.add_argument("--spp", type=int, default=2)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--max-depth", type=int, default=8)
    ap.add_argument("--sampler", default=None, help="the working tree's sampler (default: its default)")
    ap.add_argument("--base-sampler", default=None, help="the baseline's sampler (default: its default)")
    ap.add_argument(
        "--error", type=int, default=0, metavar="REF_SPP",
        help="also compare error: relMSE against one reference of REF_SPP rendered by the working tree, and "
        "relMSE x seconds (efficiency; lower is better) per pair",
    )  # fmt: skip
    args = ap.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        export_baseline(args.baseline, Path(tmp))
        sys.path.insert(0, tmp)
        new_renderer, new_loader = import_side("warp_ibl")
        base_renderer, base_loader = import_side(BASE_NAME)

        sides = {}
        if not (ROOT / "usd_scenes" / args.scene).is_file():  # a suite scene (furnace, teapot_studio, ...)
            scenes = dict(zip(("base", "new"), suite_scenes(args.scene), strict=True))
            for name, renderer in (("base", base_renderer), ("new", new_renderer)):
                prepared = renderer.PreparedScene(scenes[name], "cpu")
                prepared.compile()
                sides[name] = (renderer, prepared)
        paths = {"base": ROOT / "usd_scenes" / args.scene, "new": ROOT / "usd_scenes" / args.scene}
        base_copy = Path(tmp) / "usd_scenes" / args.scene
        if not sides and base_copy.is_file():  # beside the working tree's, so its relative asset paths resolve alike
            paths["base"] = ROOT / "usd_scenes" / f".bench_ab_base_{args.scene}"
            paths["base"].write_bytes(base_copy.read_bytes())
        try:
            for name, renderer, loader in (("base", base_renderer, base_loader), ("new", new_renderer, new_loader)):
                if name not in sides:
                    prepared = renderer.PreparedScene(loader.load_scene(paths[name]), "cpu")
                    prepared.compile()
                    sides[name] = (renderer, prepared)
        finally:
            if paths["base"] != paths["new"]:
                paths["base"].unlink()

        samplers = {id(base_renderer): args.base_sampler, id(new_renderer): args.sampler}

        def settings_for(renderer, spp, seed):
            sampler = samplers[id(renderer)]
            return make_settings(
                renderer, width=args.size, height=args.size, spp=spp, max_depth=args.max_depth, seed=seed,
                device="cpu", threads=args.threads, **({"sampler": sampler} if sampler else {}),
            )  # fmt: skip

        reference = None
        if args.error:
            renderer, prepared = sides["new"]
            reference = renderer.render_prepared(prepared, settings_for(renderer, args.error, REF_SEED)).image
        rates = {"base": [], "new": []}
        errors = {"base": [], "new": []}
        for r in range(args.pairs):
            for name, (renderer, prepared) in sides.items():
                result = renderer.render_prepared(prepared, settings_for(renderer, args.spp, r))
                rates[name].append(result.paths_per_second / 1e6)
                if reference is not None:
                    errors[name].append((rel_mse(result.image, reference), result.seconds))
        ratios = sorted(n / b for n, b in zip(rates["new"], rates["base"], strict=True))
        q1, q3 = ratios[len(ratios) // 4], ratios[(3 * len(ratios)) // 4]
        print(
            f"{args.scene}, {args.size}x{args.size}, {args.spp} spp x {args.pairs} pairs, {args.threads} thread(s): "
            f"baseline {args.baseline} {statistics.median(rates['base']):.3f}, working tree "
            f"{statistics.median(rates['new']):.3f} M paths/s (medians); new/base ratio median "
            f"{statistics.median(ratios):.3f} [{q1:.3f}-{q3:.3f}]"
        )
        if reference is not None:
            mse = sorted(n[0] / b[0] for n, b in zip(errors["new"], errors["base"], strict=True))
            eff = sorted(n[0] * n[1] / (b[0] * b[1]) for n, b in zip(errors["new"], errors["base"], strict=True))
            print(
                f"error against a {args.error}-spp reference: relMSE base "
                f"{statistics.median(e for e, _ in errors['base']):.4g}, new "
                f"{statistics.median(e for e, _ in errors['new']):.4g}; new/base relMSE ratio median "
                f"{statistics.median(mse):.3f}, relMSE x seconds ratio median {statistics.median(eff):.3f} "
                f"[{eff[len(eff) // 4]:.3f}-{eff[(3 * len(eff)) // 4]:.3f}]"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
