"""Compile the scene kernels for CUDA ahead of time (NVRTC; no GPU needed) to check they are valid CUDA.

    python scripts/check_cuda_compile.py [SCENE ...] [--arch 90] [--variants]

Each scene's path-tracing and coverage kernels, and the light-pool fill the renderer launches before each
pass, are compiled for the given SM architecture to PTX; ``--variants`` also compiles each scene's trace kernel
with every optional part on (the AOVs, adaptive sampling's mask, several light samples at the first hit). This
catches CPU-only constructs before a GPU run; running the kernels still needs a GPU (``--device cuda:0``).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import warp as wp

ROOT = Path(__file__).resolve().parents[1]

from warp_ibl.lights.envmap import fill_light_pool  # noqa: E402
from warp_ibl.renderer.passes import KERNEL_AOVS, PreparedScene  # noqa: E402
from warp_ibl.usd.loader import load_scene  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scenes", nargs="*", default=[str(p) for p in sorted((ROOT / "usd_scenes").glob("*.usda"))])
    ap.add_argument("--arch", type=int, default=90)
    ap.add_argument("--variants", action="store_true", help="also the trace kernel with every optional part on")
    args = ap.parse_args()
    failures = 0

    def check(label: str, kernel, out: str) -> None:
        nonlocal failures
        t0 = time.perf_counter()
        try:
            wp.compile_aot_module(kernel.module, arch=args.arch, module_dir=out, use_ptx=True)
            status = "ok"
        except Exception as exc:  # report every kernel, then fail
            status = f"FAILED: {exc}"
            failures += 1
        seconds = time.perf_counter() - t0
        print(f"{label:<22} {kernel.key:<44} sm_{args.arch} {seconds:6.1f} s  {status}")

    with tempfile.TemporaryDirectory() as out:
        check("(every scene)", fill_light_pool, out)
        for path in args.scenes:
            prepared = PreparedScene(load_scene(path), "cpu")
            for kernel in prepared.kernels():
                check(Path(path).name, kernel, out)
            if args.variants:
                everything = prepared.kernels(aovs=tuple(KERNEL_AOVS), adaptive=True, light_samples=4)[0]
                check(f"{Path(path).name} (all parts)", everything, out)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
