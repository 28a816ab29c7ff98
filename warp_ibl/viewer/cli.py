"""``warp-ibl preview``: its arguments and its run, the only place in the viewer that reads a USD stage.

The stage is read through ``warp_ibl.api.as_scene`` (as ``warp_ibl.preview`` does); a window opens where
a display exists, otherwise (or with ``--screenshot``) a PNG is written. Every path and size is checked
before the stage is read, so a mistake is one line (``warp_ibl.cli``) and no work.
"""

from __future__ import annotations

import sys
import time

from ..api import as_scene
from ..cli import input_file, int_option, output_in
from ..images import TONEMAPPED_EXTENSIONS, check_output_path, display_path
from .plotter import has_display, preview

MAX_SDF_RESOLUTION = 1024  # ~1e9 grid cells; 25000 would ask for 171 TiB (the triangle budget coarsens far below)
MAX_WINDOW_SIZE = 16384  # pixels per side: the largest framebuffer OpenGL drivers commonly allow


def add_preview_arguments(parser) -> None:
    """Arguments of ``warp-ibl preview`` (``warp_ibl.cli`` adds them to its sub-command parser)."""
    parser.add_argument("scene", help="USD stage to preview (.usd, .usda, .usdc, .usdz)")
    parser.add_argument("--screenshot", metavar="OUT.png", help="write a PNG offscreen instead of opening a window")
    size = int_option(1, MAX_WINDOW_SIZE)
    parser.add_argument("--width", type=size, default=800, help="window / screenshot width in pixels (800)")
    parser.add_argument("--height", type=size, default=600, help="window / screenshot height in pixels (600)")
    parser.add_argument(
        "--sdf-resolution",
        type=int_option(1, MAX_SDF_RESOLUTION),
        default=128,
        help=f"about N^3 grid cells per SDF solid for its isosurface (128, at most {MAX_SDF_RESOLUTION})",
    )
    parser.add_argument(
        "--from-camera", action="store_true", help="look through the render camera (compare with a render)"
    )


def run_preview(args) -> int:
    """Run ``warp-ibl preview``: a window where a display exists, else (or with --screenshot) a PNG.

    Returns 0; a bad stage or screenshot path raises ``SceneError`` or ``OutputPathError`` (the CLI prints it
    and exits with status 2). ``--screenshot`` naming a folder writes ``<scene name>_preview.png`` in it."""
    t_start = time.perf_counter()
    scene_path = input_file(args.scene, "scene")
    default_name = scene_path.stem + "_preview.png"
    screenshot = args.screenshot
    if screenshot is None and not has_display():
        screenshot = default_name
        print(f"no display: writing {display_path(screenshot)}", file=sys.stderr)
    if screenshot is not None:
        screenshot = check_output_path(output_in(screenshot, default_name), TONEMAPPED_EXTENSIONS)
    scene = as_scene(scene_path)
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
        print(f"wrote {display_path(screenshot)} ({args.width}x{args.height}) in {time.perf_counter() - t_start:.2f} s")
        plotter.close()
    else:
        plotter.show()
    return 0
