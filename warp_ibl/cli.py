"""Command line: ``warp-ibl render``, ``warp-ibl preview`` and ``warp-ibl bench``.

User mistakes (a missing file, a bad prim) print one line naming the file, prim and attribute and exit
with status 2; there is no traceback unless ``WARP_IBL_DEBUG=1``.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text}")
    return value


def _positive_float(text: str) -> float:
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {text}")
    return value


def add_render_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scene", nargs="?", help="USD stage to render (default: the bundled usd_scenes/default.usda)")
    p.add_argument("-o", "--output", help="output EXR (an sRGB PNG preview is written beside it); "
                   "default: <scene name>.exr in the current folder")  # fmt: skip
    budget = p.add_mutually_exclusive_group()
    budget.add_argument("--spp", type=_positive_int, help="samples per pixel (default 64)")
    budget.add_argument("--time", type=_positive_float, metavar="SECONDS",
                        help="render passes until the next would not fit in SECONDS")  # fmt: skip
    p.add_argument("--width", type=_positive_int, help="image width (default 512)")
    p.add_argument("--height", type=_positive_int, help="image height (default 512)")
    p.add_argument(
        "--max-depth",
        type=_positive_int,
        default=8,
        help="longest path in segments (1: environment and emitters only; 2: direct light; default 8)",
    )
    p.add_argument("--seed", type=int, default=0, help="random seed; the same seed gives the same image")
    p.add_argument("--device", default="cpu", help="Warp device: cpu or cuda:0 (default cpu)")
    p.add_argument("--threads", type=_positive_int, help="CPU worker threads (default: all cores)")
    p.add_argument("--env", metavar="FILE", help="lat-long EXR/HDR environment that replaces the stage's dome light")
    p.add_argument("--exposure", type=float, default=0.0, help="exposure (stops) of the PNG preview only")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--strategy", choices=["mis", "nee", "bsdf"], default="mis",
                   help="light sampling: NEE + BSDF with MIS (default), NEE only, or BSDF sampling only")  # fmt: skip
    p.add_argument("--env-sampling", choices=["importance", "uniform"], default="importance",
                   help="how NEE picks environment directions (default: importance, from the map's CDFs)")  # fmt: skip
    p.add_argument("--sampler", choices=["independent", "lowdiscrepancy"], default="independent",
                   help="random numbers: independent PCG, or R2 low-discrepancy (pixel and first bounce)")  # fmt: skip


def run_render(args: argparse.Namespace) -> int:
    import warp as wp

    from .api import as_scene, default_scene_path, with_environment
    from .images import write_exr, write_png
    from .renderer.passes import PreparedScene, RenderSettings, render_prepared
    from .runtime import init_warp

    scene_path = Path(args.scene) if args.scene else default_scene_path()
    if not scene_path.is_file():
        raise _UserError(f"{scene_path}: no such file")
    init_warp(args.device)
    if args.device != "cpu":
        try:
            wp.get_device(args.device)
        except Exception as exc:
            raise _UserError(f"device {args.device!r} is not available: {exc}") from None
    scene = with_environment(as_scene(scene_path), args.env)
    prepared = PreparedScene(scene, args.device)
    for w in prepared.warnings:
        print(f"warning: {w}", file=sys.stderr)
    settings = RenderSettings(
        width=args.width or 512,
        height=args.height or 512,
        spp=None if args.time else (args.spp or 64),
        time_limit=args.time,
        max_depth=args.max_depth,
        seed=args.seed,
        threads=args.threads,
        progress=not args.quiet and sys.stderr.isatty(),
        strategy=args.strategy,
        env_sampling=args.env_sampling,
        sampler=args.sampler,
    )
    result = render_prepared(prepared, settings)
    out = Path(args.output) if args.output else Path(scene_path.stem + ".exr")
    exr = out.with_suffix(".exr")
    png = out.with_suffix(".png")
    out.parent.mkdir(parents=True, exist_ok=True)
    write_exr(exr, result.image)
    write_png(png, result.image, exposure=args.exposure)
    for w in result.warnings[len(prepared.warnings) :]:
        print(f"warning: {w}", file=sys.stderr)
    h, w_ = result.image.shape[:2]
    where = f"{result.threads} threads" if result.device == "cpu" else result.device
    print(f"{scene_path.name}: {w_}x{h}, {result.spp} spp, {result.seconds:.2f} s, "
          f"{result.paths_per_second / 1e6:.2f} M paths/s ({where}) -> {exr}, {png}")  # fmt: skip
    return 0


class _UserError(Exception):
    pass


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="warp-ibl", description="Path-trace USD stages under HDR environment maps.")
    sub = parser.add_subparsers(dest="command", required=True)
    add_render_arguments(sub.add_parser("render", help="render a USD stage to EXR + PNG"))
    try:
        from .viewer import add_preview_arguments
    except ImportError:
        add_preview_arguments = None
    if add_preview_arguments is not None:
        add_preview_arguments(sub.add_parser("preview", help="show the scene's geometry in pyvista"))
    return parser


def main(argv: list[str] | None = None) -> int:
    from .scene.errors import SceneError

    args = build_parser().parse_args(argv)
    try:
        if args.command == "render":
            return run_render(args)
        if args.command == "preview":
            from .viewer import run_preview

            return run_preview(args)
        raise AssertionError(args.command)
    except (SceneError, _UserError, FileNotFoundError) as exc:
        if os.environ.get("WARP_IBL_DEBUG"):
            raise
        print(f"warp-ibl: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("warp-ibl: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
