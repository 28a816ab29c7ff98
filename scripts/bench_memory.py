"""Memory and time of loading a large mesh stage and building its BVHs, per triangle.

    python scripts/bench_memory.py [--triangles 5000000] [--meshes 4] [--keep DIR] [--animated]

Writes a stage (.usdc) of --meshes grid meshes (quads, per-vertex normals and primvars:st, one material) holding
--triangles triangles in all, then in a fresh process: opens the stage (the stage's own memory), loads it
(``load_scene``) and prepares it for rendering (``PreparedScene``: mesh cleaning, baking, BVH build, upload; the
kernels are not compiled). Reports resident memory after each step, the peak (``ru_maxrss``) and the bytes per
triangle above the opened stage's resident memory, with the seconds of each step. The issue's goal: at most
200 bytes per triangle above the stage's own memory. ``--animated``: the points are sampled at time codes 1 and 2
(the second moved), and the second frame is loaded and brought up to date too (``update_prepared``: its BVHs
refit).
"""

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def write_stage(path: Path, triangles: int, meshes: int, animated: bool = False) -> int:
    """A stage of ``meshes`` side-by-side grids of quads; returns the number of triangles."""
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade, Vt

    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    if animated:
        stage.SetStartTimeCode(1.0)
        stage.SetEndTimeCode(2.0)
    material = UsdShade.Material.Define(stage, "/World/Looks/Grey")
    shader = UsdShade.Shader.Define(stage, "/World/Looks/Grey/Surface")
    shader.CreateIdAttr("UsdPreviewSurface")
    shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(0.5, 0.5, 0.5))
    material.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
    side = max(2, int(np.sqrt(triangles / meshes / 2)))
    total = 0
    for k in range(meshes):
        u, v = np.meshgrid(np.linspace(0.0, 1.0, side + 1), np.linspace(0.0, 1.0, side + 1), indexing="ij")
        h = 0.05 * np.sin(20.0 * u) * np.cos(17.0 * v)
        pts = np.stack([u + 1.1 * k, h, v], -1).reshape(-1, 3).astype(np.float32)
        i, j = np.meshgrid(np.arange(side), np.arange(side), indexing="ij")
        a = (i * (side + 1) + j).reshape(-1)
        quads = np.stack([a, a + 1, a + side + 2, a + side + 1], 1).reshape(-1).astype(np.int32)
        nrm = np.stack([-np.gradient(h, axis=0) * side, np.ones_like(h), -np.gradient(h, axis=1) * side], -1)
        nrm = (nrm / np.linalg.norm(nrm, axis=-1, keepdims=True)).reshape(-1, 3).astype(np.float32)
        mesh = UsdGeom.Mesh.Define(stage, f"/World/Grid{k}")
        if animated:
            for t in (1.0, 2.0):
                mesh.CreatePointsAttr().Set(Vt.Vec3fArray.FromNumpy(pts + np.float32(0.01 * (t - 1.0))), t)
        else:
            mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(pts))
        mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(side * side, 4, np.int32)))
        mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(quads))
        mesh.CreateSubdivisionSchemeAttr("none")
        mesh.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(nrm))
        mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
        st = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex)
        st.Set(Vt.Vec2fArray.FromNumpy(np.stack([u, v], -1).reshape(-1, 2).astype(np.float32)))
        UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(material)
        total += 2 * side * side
    stage.GetRootLayer().Save()
    return total


def rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * resource.getpagesize() / 2**20


def peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def measure(path: str) -> dict:
    """In this (fresh) process: open, load, prepare; resident MB and seconds after each step."""
    import warp as wp
    from pxr import Usd

    from warp_ibl.renderer.passes import PreparedScene
    from warp_ibl.usd.loader import load_scene

    wp.config.quiet = True
    wp.init()
    out = {"imports_mb": rss_mb()}
    t0 = time.perf_counter()
    stage = Usd.Stage.Open(path)
    out["open_s"], out["open_mb"] = time.perf_counter() - t0, rss_mb()
    t0 = time.perf_counter()
    scene = load_scene(stage)
    out["load_s"], out["load_mb"], out["load_peak_mb"] = time.perf_counter() - t0, rss_mb(), peak_mb()
    out["scene_arrays_mb"] = (
        sum(
            a.nbytes
            for m in scene.meshes
            for a in (m.points, m.triangles, m.normals, m.uvs, m.triangle_materials)
            if a is not None
        )
        / 2**20
    )
    t0 = time.perf_counter()
    prepared = PreparedScene(scene, "cpu")
    out["prepare_s"], out["prepare_mb"], out["peak_mb"] = time.perf_counter() - t0, rss_mb(), peak_mb()
    out["triangles"] = sum(len(m.triangles) for m in scene.meshes)
    animated = any(m.time_sampled for m in scene.meshes)
    del scene  # (the prepared scene holds it, as a frame loop does)
    if animated:
        from warp_ibl.renderer.frames import update_prepared

        t0 = time.perf_counter()
        second = load_scene(stage, time=2.0)
        update = update_prepared(prepared, second, 2.0)
        out["frame_s"], out["frame_mb"], out["frame_peak_mb"] = time.perf_counter() - t0, rss_mb(), peak_mb()
        out["frame_refits"], out["frame_builds"] = update.mesh_refits, update.mesh_builds
    del prepared
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--triangles", type=int, default=5_000_000)
    ap.add_argument("--meshes", type=int, default=4)
    ap.add_argument("--keep", type=Path, default=None, help="write the stage here (and keep it)")
    ap.add_argument("--animated", action="store_true", help="time-sampled points; measure a second frame too")
    ap.add_argument("--measure", default=None, help=argparse.SUPPRESS)  # the child process
    args = ap.parse_args()
    if args.measure:
        print(json.dumps(measure(args.measure)))
        return
    with tempfile.TemporaryDirectory() as tmp:
        folder = args.keep or Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / f"grid_{args.triangles}.usdc"
        t0 = time.perf_counter()
        n = write_stage(path, args.triangles, args.meshes, args.animated)
        took = time.perf_counter() - t0
        print(f"stage: {n} triangles in {args.meshes} meshes, written in {took:.1f} s ({path.name})")
        child = subprocess.run(
            [sys.executable, __file__, "--measure", str(path)], check=True, capture_output=True, text=True
        )
        r = json.loads(child.stdout.strip().splitlines()[-1])
    per_tri = lambda mb: (mb - r["open_mb"]) * 2**20 / r["triangles"]  # noqa: E731
    print(f"resident MB: after imports {r['imports_mb']:.0f}, stage opened {r['open_mb']:.0f} ({r['open_s']:.2f} s)")
    print(
        f"  loaded {r['load_mb']:.0f} (peak {r['load_peak_mb']:.0f}; {r['load_s']:.2f} s; Scene mesh arrays "
        f"{r['scene_arrays_mb']:.0f} MB), prepared {r['prepare_mb']:.0f} ({r['prepare_s']:.2f} s), "
        f"peak {r['peak_mb']:.0f}"
    )
    print(
        f"bytes per triangle above the opened stage: peak {per_tri(r['peak_mb']):.0f}, after preparing "
        f"{per_tri(r['prepare_mb']):.0f} (goal: at most 200); load + prepare {r['load_s'] + r['prepare_s']:.2f} s"
    )
    if "frame_s" in r:
        print(
            f"second frame: load + update {r['frame_s']:.2f} s ({r['frame_refits']} refits, {r['frame_builds']} "
            f"builds), then {per_tri(r['frame_mb']):.0f} B/tri resident, peak {per_tri(r['frame_peak_mb']):.0f}"
        )


if __name__ == "__main__":
    main()
