"""The integrator's FIREFLY_LOG diagnostics (scripts/bench_fireflies.py): what it records for known paths."""

import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))

import bench_fireflies as bf  # noqa: E402

# A white mirror ball in a constant sky of radiance 200: every path is either the sky seen directly (one escaped
# contribution of 200 at depth 0) or the sky in the mirror (one of 200 after one delta vertex of the mirror).
CHILD = textwrap.dedent(
    """
    import numpy as np
    import warp_ibl.renderer.integrator as integrator
    integrator.FIREFLY_LOG = 100.0
    from warp_ibl.renderer.camera import camera_from_fov
    from warp_ibl.renderer.passes import PreparedScene, RenderSettings, render_prepared
    from warp_ibl.scene.description import Environment, Material, Scene, Shape
    scene = Scene(
        camera=camera_from_fov((0, 0, 4), (0, 0, 0), 40.0),
        environment=Environment(image=np.full((8, 16, 3), 200.0, np.float32), name="constant"),
        materials=[Material(diffuse_color=(1, 1, 1), metallic=1.0, roughness=0.0)],
        shapes=[Shape(kind="sphere", radius=1.0, material=0, world_from_object=np.eye(4))],
    )
    res = render_prepared(PreparedScene(scene), RenderSettings(width=8, height=8, spp=2, threads=1, max_depth=4))
    """
)


def test_firefly_log_records_the_path_of_each_contribution():
    out = subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    recs = [r for r in (bf.parse_line(ln) for ln in out.stdout.splitlines()) if r is not None]
    assert len(recs) == 8 * 8 * 2  # one contribution per path, each 200 > the threshold
    direct = [r for r in recs if r["depth"] == 0]
    mirrored = [r for r in recs if r["depth"] == 1]
    assert direct and mirrored and len(direct) + len(mirrored) == len(recs)
    for r in recs:
        assert r["kind"] == 2 and abs(r["value"] - 200.0) < 1e-2 and r["mis"] == 1.0
    for r in mirrored:
        assert r["mats"] == 1 and r["lobes"] == 3  # material 0, the specular lobe chosen, a delta one
        assert bf.describe(r, ["Chrome"]) == "Chrome:spec-delta > escaped"
    for r in direct:
        assert r["mats"] == 0 and r["lobes"] == 0 and bf.describe(r, []) == "escaped"


def test_describe_reads_nee_records_with_the_sampling_vertex_last():
    # NEE from the second vertex: mats holds both vertices (floor 1, then glass 2), lobes only the first.
    rec = dict(depth=1, kind=1, mats=0x12, lobes=0o4)
    assert bf.describe(rec, ["Floor", "Glass"]) == "Floor:trans > Glass > NEE"
