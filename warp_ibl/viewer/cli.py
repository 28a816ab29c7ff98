"""``warp-ibl preview``: its arguments and its run, the only place in the viewer that reads a USD stage.

The stage is read through ``warp_ibl.api.as_scene`` (as ``warp_ibl.preview`` does); a window opens where
a display exists, otherwise (or with ``--screenshot``) a PNG is written.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from ..api import as_scene
from .plotter import has_display, preview


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text}")
    return value


def add_preview_arguments(parser) -> None:
    """Arguments of ``warp-ibl preview`` (``warp_ibl.cli`` adds them to its sub-command parser)."""
    parser.add_argument("scene", help="USD stage to preview (.usd, .usda, .usdc, .usdz)")
    parser.add_argument("--screenshot", metavar="OUT.png", help="write a PNG offscreen instead of opening a window")
    parser.add_argument("--width", type=_positive_int, default=800, help="window / screenshot width in pixels (800)")
    parser.add_argument("--height", type=_positive_int, default=600, help="window / screenshot height in pixels (600)")
    parser.add_argument(
        "--sdf-resolution",
        type=_positive_int,
        default=128,
        help="about N^3 grid cells per SDF solid for its isosurface (128)",
    )
    parser.add_argument(
        "--from-camera", action="store_true", help="look through the render camera (compare with a render)"
    )


def run_preview(args) -> int:
    """Run ``warp-ibl preview``: a window where a display exists, else (or with --screenshot) a PNG.

    Returns 0; a bad stage raises ``SceneError`` (the CLI prints it and exits with status 2)."""
    t_start = time.perf_counter()
    screenshot = args.screenshot
    if screenshot is None and not has_display():
        screenshot = Path(args.scene).stem + "_preview.png"
        print(f"no display: writing {screenshot}", file=sys.stderr)
    scene = as_scene(args.scene)
    for w in scene.warnings:
        print(f"warning: {w}", file=sys.stderr)
    plotter = preview(
        scene,
        screenshot=screenshot,
        width=args.width,
        height=args.height,
        sdf_resolution=args.sdf_resolution,
        from_camera=args.from_camera,
        off_screen=screenshot is not None,
    )
    if screenshot is not None:
        print(f"wrote {screenshot} ({args.width}x{args.height}) in {time.perf_counter() - t_start:.2f} s")
        plotter.close()
    else:
        plotter.show()
    return 0
