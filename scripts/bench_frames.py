"""Per-frame overhead of an animation against stills of the same frames, alternating in one process.

    python scripts/bench_frames.py [--spp 16] [--size 256] [--frames 8] [--rounds 3] [--threads N]

Scenes: ``deform`` (a grid of --grid x --grid quads, 2 triangles each, whose points ripple every frame: the
world mesh is refit), ``instances`` (a 40 x 40 grid placed 64 times by a PointInstancer whose positions move: the
instance level is rewritten, the object mesh untouched), ``set + mover`` (a static --grid grid and a small grid
moving over it, both baked: the set is read once and its world arrays reused, the world mesh refit), and, when
../shared is there, the animated USDZ assets InterpolationTest (10 meshes with animated transforms) and
RiggedSimple (UsdSkel skinning). A round renders the frames as an animation (``renderer.frames.render_frames``
with a ``frame_cache``, as the command line does: the first frame prepares, the others update) and as stills
(each frame loaded, prepared and rendered afresh, kernels already compiled). Printed per scene: the
medians over rounds and frames 2.. of the load (stage read at the frame), the update or prepare, and the passes,
and the overhead ratio (load + update) / (load + prepare). Timings are noisy (+-25%): compare the medians.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "usd_assets" / "USDZ"

from warp_ibl.renderer.frames import render_frames  # noqa: E402
from warp_ibl.renderer.passes import PreparedScene, RenderSettings, render_prepared  # noqa: E402
from warp_ibl.usd.loader import load_scene, open_stage  # noqa: E402

from pxr import Gf, Usd, UsdGeom, UsdLux, Vt  # noqa: E402  # isort: skip


def _grid(stage: Usd.Stage, path: str, n: int) -> UsdGeom.Mesh:
    mesh = UsdGeom.Mesh.Define(stage, path)
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    v = (i * (n + 1) + j).ravel()
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray([4] * (n * n)))
    quads = np.stack([v, v + 1, v + n + 2, v + n + 1], axis=1).ravel()
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(quads.astype(np.int32)))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    return mesh


def deform_stage(folder: Path, n: int, frames: int) -> Path:
    """A rippling n x n grid (its points time-sampled) under a camera and a dome."""
    stage = Usd.Stage.CreateNew(str(folder / "deform.usdc"))
    mesh = _grid(stage, "/Grid", n)
    x, z = np.meshgrid(np.linspace(-1, 1, n + 1), np.linspace(-1, 1, n + 1), indexing="ij")
    points = mesh.CreatePointsAttr()
    for t in range(1, frames + 1):
        y = 0.1 * np.sin(6.0 * x + 0.5 * t) * np.cos(4.0 * z)
        p = np.stack([x, y, z], axis=-1).reshape(-1, 3).astype(np.float32)
        points.Set(Vt.Vec3fArray.FromNumpy(p), t)
    _camera_and_light(stage)
    stage.GetRootLayer().Save()
    return folder / "deform.usdc"


def instances_stage(folder: Path, n: int, frames: int) -> Path:
    """64 placements of an n x n grid by a PointInstancer whose positions move every frame."""
    stage = Usd.Stage.CreateNew(str(folder / "instances.usdc"))
    pi = UsdGeom.PointInstancer.Define(stage, "/Crowd")
    mesh = _grid(stage, "/Crowd/Protos/Grid", n)
    x, z = np.meshgrid(np.linspace(-0.05, 0.05, n + 1), np.linspace(-0.05, 0.05, n + 1), indexing="ij")
    p = np.stack([x, np.zeros_like(x), z], axis=-1).reshape(-1, 3).astype(np.float32)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(p))
    pi.CreatePrototypesRel().SetTargets([mesh.GetPath()])
    pi.CreateProtoIndicesAttr(Vt.IntArray([0] * 64))
    positions = pi.CreatePositionsAttr()
    g = np.stack(np.meshgrid(np.linspace(-0.8, 0.8, 8), np.linspace(-0.8, 0.8, 8), indexing="ij"), -1).reshape(-1, 2)
    for t in range(1, frames + 1):
        pos = np.stack([g[:, 0], 0.05 * np.sin(g[:, 0] * 5 + t), g[:, 1]], axis=1).astype(np.float32)
        positions.Set(Vt.Vec3fArray.FromNumpy(pos), t)
    _camera_and_light(stage)
    stage.GetRootLayer().Save()
    return folder / "instances.usdc"


def set_and_mover_stage(folder: Path, n: int, frames: int) -> Path:
    """A static n x n grid (the set) and a small grid moving over it (placed once: both baked in world space)."""
    stage = Usd.Stage.CreateNew(str(folder / "set.usdc"))
    x, z = np.meshgrid(np.linspace(-1, 1, n + 1), np.linspace(-1, 1, n + 1), indexing="ij")
    p = np.stack([x, 0.05 * np.sin(9.0 * x) * np.cos(7.0 * z), z], axis=-1).reshape(-1, 3).astype(np.float32)
    _grid(stage, "/Set", n).CreatePointsAttr(Vt.Vec3fArray.FromNumpy(p))
    mover = _grid(stage, "/Mover", 10)
    mover.CreatePointsAttr(Vt.Vec3fArray.FromNumpy((0.2 * p[:: max(1, len(p) // 121)][:121]).astype(np.float32)))
    op = mover.AddTranslateOp()
    for t in range(1, frames + 1):
        op.Set(Gf.Vec3d(0.1 * t - 0.4, 0.3, 0.0), t)
    _camera_and_light(stage)
    stage.GetRootLayer().Save()
    return folder / "set.usdc"


def _camera_and_light(stage: Usd.Stage) -> None:
    cam = UsdGeom.Camera.Define(stage, "/Cam")
    cam.AddTranslateOp().Set(Gf.Vec3d(0, 1.5, 3))
    cam.AddRotateXOp().Set(-25.0)
    UsdLux.DomeLight.Define(stage, "/Sky").CreateIntensityAttr(1.0)


def bench(name: str, path: Path, times: list[float], settings: RenderSettings, rounds: int) -> None:
    stage = open_stage(path)
    scene_at = lambda t: load_scene(stage, time=t)  # noqa: E731
    PreparedScene(scene_at(times[0])).compile(settings)  # compile outside the timings
    cache: dict = {}
    frame_at = lambda t: load_scene(stage, time=t, frame_cache=cache)  # noqa: E731
    seq = {"load": [], "update": [], "passes": []}
    still = {"load": [], "prepare": [], "passes": []}
    refits = builds = 0
    for _ in range(rounds):
        cache.clear()
        for _t, result, update in list(render_frames(frame_at, times, settings))[1:]:
            seq["load"].append(update.load_seconds)
            seq["update"].append(update.seconds)
            seq["passes"].append(result.seconds)
            refits, builds = refits + update.mesh_refits, builds + update.mesh_builds
        for t in times[1:]:
            t0 = time.perf_counter()
            scene = scene_at(t)
            t1 = time.perf_counter()
            prepared = PreparedScene(scene)
            prepared.compile(settings)
            t2 = time.perf_counter()
            result = render_prepared(prepared, settings)
            still["load"].append(t1 - t0)
            still["prepare"].append(t2 - t1)
            still["passes"].append(result.seconds)
    med = {k: statistics.median(v) for k, v in seq.items()}
    smed = {k: statistics.median(v) for k, v in still.items()}
    ratio = (med["load"] + med["update"]) / (smed["load"] + smed["prepare"])
    print(
        f"{name:18s} frame: load {med['load'] * 1e3:7.1f} ms, update {med['update'] * 1e3:7.1f} ms, passes "
        f"{med['passes']:.3f} s | still: load {smed['load'] * 1e3:7.1f} ms, prepare {smed['prepare'] * 1e3:7.1f} ms, "
        f"passes {smed['passes']:.3f} s | overhead frame/still {ratio:.2f} "
        f"(BVH refits {refits}, builds {builds} over {rounds * (len(times) - 1)} updates)"
    )


def bvh_refit_vs_build(n: int, rounds: int) -> None:
    """The BVH part alone: ``wp.Mesh`` built afresh vs ``refit()`` after new points, on the n x n grid."""
    import warp as wp

    wp.init()
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    v = (i * (n + 1) + j).ravel()
    tris = np.stack([v, v + 1, v + n + 2, v, v + n + 2, v + n + 1], axis=1).reshape(-1).astype(np.int32)
    x, z = np.meshgrid(np.linspace(-1, 1, n + 1), np.linspace(-1, 1, n + 1), indexing="ij")
    frames = [np.stack([x, 0.1 * np.sin(6 * x + t), z], -1).reshape(-1, 3).astype(np.float32) for t in range(8)]
    build, refit = [], []
    mesh = None
    for r in range(rounds * len(frames)):
        p = frames[r % len(frames)]
        t0 = time.perf_counter()
        fresh = wp.Mesh(points=wp.array(p, dtype=wp.vec3), indices=wp.array(tris, dtype=wp.int32))
        t1 = time.perf_counter()
        mesh = mesh or fresh
        mesh.points.assign(p)
        mesh.refit()
        t2 = time.perf_counter()
        build.append(t1 - t0)
        refit.append(t2 - t1)
    print(f"wp.Mesh of {len(tris) // 3 // 1000}k triangles: build {statistics.median(build) * 1e3:.1f} ms, "
          f"points + refit {statistics.median(refit) * 1e3:.1f} ms (medians of {len(build)})")  # fmt: skip


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--spp", type=int, default=16)
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--frames", type=int, default=8)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--grid", type=int, default=200, help="quads per side of the deforming grid (2 n^2 triangles)")
    ap.add_argument("--threads", type=int, default=None)
    args = ap.parse_args()
    settings = RenderSettings(width=args.size, height=args.size, spp=args.spp, threads=args.threads)
    times = [float(t) for t in range(1, args.frames + 1)]
    print(f"{args.size}x{args.size}, {args.spp} spp, frames 2..{args.frames} of 1..{args.frames}, {args.rounds} rounds")
    bvh_refit_vs_build(args.grid, args.rounds)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        bench(f"deform {2 * args.grid**2 // 1000}k tris", deform_stage(folder, args.grid, args.frames), times,
              settings, args.rounds)  # fmt: skip
        bench("instances 64x", instances_stage(folder, 40, args.frames), times, settings, args.rounds)
        bench(f"set {2 * args.grid**2 // 1000}k + mover", set_and_mover_stage(folder, args.grid, args.frames), times,
              settings, args.rounds)  # fmt: skip
    for asset, span in (("InterpolationTest", (0.0, 40.0)), ("RiggedSimple", (1.0, 50.0))):
        path = SHARED / asset / f"{asset}.usdz"
        if path.is_file():
            asset_times = list(np.linspace(*span, args.frames))
            bench(asset, path, asset_times, settings, args.rounds)
        else:
            print(f"{asset}: {path} absent, skipped", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
