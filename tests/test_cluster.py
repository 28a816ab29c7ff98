"""Rendering on a Dask cluster (warp_ibl.cluster): the merged image is the local render's bit for bit, the
deadline holds for every worker, a killed worker's task runs again elsewhere, a stage a worker cannot open is
one line naming the worker and the file, the local cluster listens on 127.0.0.1 only, and TLS works.

One loopback cluster of 2 worker processes (1 Dask thread each) serves the module; the fault test, which
kills one of its workers, runs last.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("distributed", reason="the cluster tests need dask and distributed (the cluster extra)")

import warp_ibl  # noqa: E402
from warp_ibl import cli  # noqa: E402
from warp_ibl.cluster import StageOpenError, connect, plan_tasks, render_cluster, stage_job  # noqa: E402
from warp_ibl.cluster.client import OrderedSum  # noqa: E402
from warp_ibl.cluster.worker import TaskResult  # noqa: E402
from warp_ibl.images import read_image  # noqa: E402
from warp_ibl.renderer.passes import PASS_BLOCK, RenderSettings  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
STAGE = ROOT / "usd_scenes" / "default.usda"
SIZE = {"width": 64, "height": 48}
SPP = 40  # two whole blocks of 16 passes and a part of a third


@pytest.fixture(scope="module")
def client():
    with connect(workers=2) as c:
        yield c


@pytest.fixture(scope="module")
def local_image():
    return warp_ibl.render(STAGE, spp=SPP, seed=3, **SIZE)


def test_plan_covers_every_pass_once_in_whole_blocks():
    for spp, size, workers in ((40, (64, 48), 2), (4096, (1920, 1080), 100), (1, (8, 8), 3), (256, (512, 512), 2)):
        tasks = plan_tasks(spp, *size, workers)
        assert [f for f, _ in tasks] == sorted(f for f, _ in tasks)
        assert all(f % PASS_BLOCK == 0 for f, _ in tasks)
        passes = [p for f, n in tasks for p in range(f, f + n)]
        assert passes == list(range(spp))
    assert len(plan_tasks(256, 512, 512, 2)) == 256 // PASS_BLOCK  # 16 tasks: 8 a worker, each ~4 M paths


def test_results_are_added_in_pass_order_whatever_order_they_arrive_in():
    """Blocks whose float64 sum depends on the order (1e30 + 1 - 1e30): arrival order must not matter."""
    values = [np.float32(1e30), np.float32(1.0), np.float32(-1e30), np.float32(3.0)]
    results = [
        TaskResult(i * PASS_BLOCK, [(i * PASS_BLOCK, PASS_BLOCK, np.full((1, 1, 3), v, np.float32))], 0, 0.0, "w", 0)
        for i, v in enumerate(values)
    ]
    expected = np.float64(0.0)
    for v in values:
        expected += np.float64(v)
    for order in ((0, 1, 2, 3), (3, 2, 1, 0), (2, 0, 3, 1)):
        merged = OrderedSum(1, 1)
        for r in results:
            merged.expect(r.first)
        for i in order:
            merged.add(results[i])
        total = merged.finish()
        assert total[0, 0, 0] == expected, order
        assert merged.passes == len(values) * PASS_BLOCK


def test_cluster_image_is_the_local_image_bit_for_bit(client, local_image):
    result = warp_ibl.render(STAGE, spp=SPP, seed=3, scheduler=client, return_result=True, **SIZE)
    np.testing.assert_array_equal(result.image, local_image)
    assert result.spp == SPP
    assert result.cluster.tasks == len(plan_tasks(SPP, SIZE["width"], SIZE["height"], 2)) == 3
    assert len(set(result.cluster.task_workers.values())) >= 1
    assert result.threads == 2  # 2 workers on this machine's cores share them: 1 Warp thread each on 2 cores
    # the same job again: both workers still hold the stage prepared, nobody opens it
    again = warp_ibl.render(STAGE, spp=SPP, seed=3, scheduler=client, return_result=True, **SIZE)
    np.testing.assert_array_equal(again.image, local_image)
    assert again.cluster.opened == 0
    other_seed = warp_ibl.render(STAGE, spp=SPP, seed=4, scheduler=client, **SIZE)
    assert not np.array_equal(other_seed, local_image)


ANIMATED = """#usda 1.0
(
    startTimeCode = 1
    endTimeCode = 3
)
def Xform "World"
{
    def Sphere "Ball"
    {
        double radius = 0.5
        double3 xformOp:translate.timeSamples = { 1: (0, 0, 0), 3: (1, 0.5, 0) }
        uniform token[] xformOpOrder = ["xformOp:translate"]
    }
    def Camera "CamA"
    {
        double3 xformOp:translate = (0, 0, 5)
        uniform token[] xformOpOrder = ["xformOp:translate"]
    }
    def Camera "CamB"
    {
        double3 xformOp:translate = (0.5, 0, 7)
        uniform token[] xformOpOrder = ["xformOp:translate"]
    }
}
"""


def test_frames_and_camera_on_the_cluster_are_the_local_frames(client, tmp_path):
    """Each frame is a (time code, passes) job; every worker opens the stage once and updates its prepared scene
    from frame to frame; the shot's camera is the one asked for."""
    stage = tmp_path / "anim.usda"
    stage.write_text(ANIMATED)
    shot = {"frames": "1:3", "camera": "/World/CamB", "spp": 20, "width": 24, "height": 16}
    local = warp_ibl.render(stage, **shot)
    results = warp_ibl.render(stage, scheduler=client, return_result=True, **shot)
    assert len(results) == 3
    for frame, result in zip(local, results, strict=True):
        np.testing.assert_array_equal(result.image, frame)
    assert not np.array_equal(local[0], local[2])  # the ball moved
    assert [r.cluster.opened for r in results] == [2, 0, 0]  # opened once per worker, then updated
    cam_a = warp_ibl.render(stage, time=2, camera="/World/CamA", spp=20, width=24, height=16)
    np.testing.assert_array_equal(
        warp_ibl.render(stage, time=2, camera="/World/CamA", spp=20, width=24, height=16, scheduler=client), cam_a
    )
    assert not np.array_equal(cam_a, local[1])


def test_cli_frames_on_the_cluster(client, tmp_path, capsys):
    stage = tmp_path / "anim.usda"
    stage.write_text(ANIMATED)
    out = tmp_path / "f.##.exr"
    args = [str(stage), "--frames", "1:3:2", "--spp", "8", "--width", "24", "--height", "16", "-o", str(out)]
    assert cli.main(["render", *args, "--scheduler", client.scheduler.address]) == 0
    assert capsys.readouterr().out.count("2 Dask workers") == 2
    local = warp_ibl.render(stage, frames=[1, 3], spp=8, width=24, height=16)
    for label, image in zip(("01", "03"), local, strict=True):
        np.testing.assert_array_equal(
            read_image(tmp_path / f"f.{label}.exr"), image.astype(np.float16).astype(np.float32)
        )


def test_worker_reopens_a_stage_whose_file_changed(client, tmp_path):
    stage = tmp_path / "scene.usda"
    shutil.copy(STAGE, stage)
    first = warp_ibl.render(stage, spp=1, scheduler=client, return_result=True, width=8, height=8)
    assert first.cluster.opened == 2
    assert warp_ibl.render(stage, spp=1, scheduler=client, return_result=True, width=8, height=8).cluster.opened == 0
    os.utime(stage, ns=(time.time_ns(), time.time_ns() + 10**9))
    assert warp_ibl.render(stage, spp=1, scheduler=client, return_result=True, width=8, height=8).cluster.opened == 2


def test_cli_scheduler_writes_the_local_image(client, tmp_path, local_image, capsys):
    out = tmp_path / "c.exr"
    args = [str(STAGE), "--spp", str(SPP), "--seed", "3", "--width", "64", "--height", "48", "-o", str(out)]
    assert cli.main(["render", *args, "--scheduler", client.scheduler.address]) == 0
    summary = capsys.readouterr().out
    assert "40 spp" in summary and "2 Dask workers" in summary
    local = tmp_path / "l.exr"
    assert cli.main(["render", *args[:-1], str(local)]) == 0
    np.testing.assert_array_equal(read_image(out), read_image(local))  # the EXR holds the image as float or half


def test_cli_workers_starts_and_closes_a_local_cluster(tmp_path, capsys):
    import psutil

    before = {p.pid for p in psutil.Process().children(recursive=True)}
    out = tmp_path / "w.exr"
    assert cli.main(["render", str(STAGE), "--spp", "16", "--width", "16", "--height", "12", "--workers", "1",
                     "-o", str(out)]) == 0  # fmt: skip
    assert "(cpu on 1 Dask worker)" in capsys.readouterr().out
    local = warp_ibl.render(STAGE, spp=16, width=16, height=12)
    np.testing.assert_array_equal(read_image(out), local.astype(np.float16).astype(np.float32))  # a half EXR
    after = {p.pid for p in psutil.Process().children(recursive=True) if p.is_running() and p.status() != "zombie"}
    assert after <= before  # the worker processes are gone


def test_deadline_holds_for_every_worker(client, capsys):
    """Tasks of ~4 M paths (each worker's one task is ~2 s): without the workers' own deadline the render would
    overrun by about one task."""
    limit = 1.0
    job = stage_job(STAGE)
    settings = RenderSettings(width=256, height=256, spp=None, time_limit=limit, progress=True)
    result = render_cluster(client, job, settings)
    assert 0 < result.spp and result.seconds < limit + 0.4, (result.spp, result.seconds)
    bar = capsys.readouterr().err
    assert f"{result.spp} spp" in bar and "M paths/s" in bar  # the cluster's samples per second


def test_stop_ends_a_cluster_render_with_the_passes_returned(client):
    """A stop (the command line's Ctrl-C, here as the passes start) returns at once, interrupted, with the passes
    of the tasks that came back; the tasks not started are cancelled."""
    stop = threading.Event()
    settings = RenderSettings(width=32, height=24, spp=16 * 200)  # 8 tasks of ~0.3 s
    t0 = time.perf_counter()
    result = render_cluster(client, stage_job(STAGE), settings, stop=stop, on_prepared=lambda _: stop.set())
    assert time.perf_counter() - t0 < 2.0
    assert result.interrupted and result.spp < settings.spp
    assert np.isfinite(result.image).all()


def test_stage_a_worker_cannot_open_is_one_line_naming_worker_and_file(client, tmp_path, capsys):
    """The client reads the stage's render settings itself (a broken stage is its own one-line error); the
    environment image only the workers open."""
    env = tmp_path / "sky.exr"
    env.write_bytes(b"not an image")
    pattern = r"worker tcp://127\.0\.0\.1:\d+ cannot open the environment: .*sky\.exr"
    with pytest.raises(StageOpenError, match=pattern):
        warp_ibl.render(STAGE, environment=env, spp=1, scheduler=client, width=8, height=8)
    status = cli.main(["render", str(STAGE), "--env", str(env), "--spp", "1", "--scheduler", client.scheduler.address,
                       "-o", str(tmp_path / "x.exr")])  # fmt: skip
    err = capsys.readouterr().err.strip().splitlines()
    assert status == cli.EXIT_INPUT
    assert len(err) == 1 and "worker tcp://127.0.0.1:" in err[0] and f"environment: {env}" in err[0], err
    assert not (tmp_path / "x.exr").exists()
    bad = tmp_path / "broken.usda"
    bad.write_text("#usda 1.0\ndef Xform 'A' {\n")  # does not parse
    with pytest.raises(warp_ibl.scene.errors.SceneError, match="broken.usda"):
        warp_ibl.render(bad, spp=1, scheduler=client, width=8, height=8)


def test_cluster_options_are_checked_before_any_work(tmp_path, capsys):
    cases = [
        (["--workers", "2", "--scheduler", "tcp://127.0.0.1:1"], "not allowed with argument"),
        (["--workers", "0"], "must be a positive integer"),
        (["--workers", "2", "--aovs", "albedo"], "not available on a cluster"),
        (["--scheduler", "tls://127.0.0.1:1", "--tls-ca", "x.pem"], "go together"),
        (["--scheduler", "tcp://127.0.0.1:1", "--tls-ca", "a", "--tls-cert", "b", "--tls-key", "c"], "tls://"),
        (["--scheduler", "tls://127.0.0.1:1", "--tls-ca", "a", "--tls-cert", "b", "--tls-key", "c"], "no such file"),
    ]
    for extra, message in cases:
        status = cli.main(["render", str(STAGE), "-o", str(tmp_path / "x.exr"), *extra])
        err = capsys.readouterr().err
        assert status == cli.EXIT_INPUT and message in err and len(err.strip().splitlines()) == 1, (extra, err)


def _listening(pids):
    import psutil

    sockets = []
    for pid in pids:
        for conn in psutil.Process(pid).net_connections(kind="inet"):
            if conn.status == psutil.CONN_LISTEN:
                sockets.append(conn.laddr)
    return sockets


def test_local_cluster_listens_on_loopback_only(client):
    import psutil

    pids = [os.getpid()] + [p.pid for p in psutil.Process().children(recursive=True)]
    worker_pids = set(client.run(os.getpid).values())
    assert worker_pids <= set(pids)
    sockets = _listening(pids)
    assert len(sockets) >= 5  # the scheduler, 2 nannies, 2 workers (and the scheduler's HTTP server)
    assert all(addr.ip == "127.0.0.1" for addr in sockets), sockets


def _openssl(*args, cwd):
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True)


def _throwaway_ca(folder: Path) -> tuple[str, str, str]:
    """A CA made for this test, and one certificate (for 127.0.0.1) it signed: (ca, cert, key) paths."""
    ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]
    _openssl(
        "req", "-x509", *ec, "-keyout", "ca.key", "-out", "ca.pem", "-days", "1", "-subj", "/CN=test CA", cwd=folder
    )
    _openssl("req", *ec, "-keyout", "node.key", "-out", "node.csr", "-subj", "/CN=127.0.0.1", cwd=folder)
    (folder / "ext.cnf").write_text("subjectAltName=IP:127.0.0.1,DNS:localhost\n")
    _openssl("x509", "-req", "-in", "node.csr", "-CA", "ca.pem", "-CAkey", "ca.key", "-CAcreateserial",
             "-out", "node.pem", "-days", "1", "-extfile", "ext.cnf", cwd=folder)  # fmt: skip
    return str(folder / "ca.pem"), str(folder / "node.pem"), str(folder / "node.key")


@pytest.mark.skipif(shutil.which("openssl") is None, reason="making a throw-away CA needs the openssl command")
def test_tls_cluster_renders_the_same_image(tmp_path, local_image):
    from distributed import LocalCluster
    from distributed.security import Security

    ca, cert, key = _throwaway_ca(tmp_path)
    security = Security(
        tls_ca_file=ca, tls_scheduler_cert=cert, tls_scheduler_key=key, tls_worker_cert=cert, tls_worker_key=key,
        tls_client_cert=cert, tls_client_key=key, require_encryption=True,
    )  # fmt: skip
    with LocalCluster(n_workers=1, threads_per_worker=1, host="127.0.0.1", protocol="tls://", security=security,
                      dashboard_address="127.0.0.1:0", scheduler_port=0) as cluster:  # fmt: skip
        address = cluster.scheduler_address
        assert address.startswith("tls://127.0.0.1:")
        out = tmp_path / "tls.exr"
        args = [str(STAGE), "--spp", str(SPP), "--seed", "3", "--width", "64", "--height", "48", "-o", str(out)]
        tls = ["--tls-ca", ca, "--tls-cert", cert, "--tls-key", key]
        assert cli.main(["render", *args, "--scheduler", address, *tls]) == 0
        image = warp_ibl.render(STAGE, spp=SPP, seed=3, scheduler=address, security=(ca, cert, key), **SIZE)
    np.testing.assert_array_equal(image, local_image)
    np.testing.assert_array_equal(read_image(out), local_image.astype(np.float16).astype(np.float32))  # a half EXR


def test_killed_worker_task_runs_again_elsewhere_and_the_image_is_the_same(client):
    """Kill (SIGKILL) a worker process while it holds a pass task: Dask runs the task again on a live worker
    and the image is still the local one. Runs last: the nanny restarts the worker under a new address."""
    spp, size = 160, {"width": 128, "height": 96}  # 10 tasks of 16 passes, ~0.15 s each
    pids = client.run(os.getpid)
    killed: dict = {}

    def kill_a_busy_worker():
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not killed:
            for worker, keys in client.processing().items():
                tasks = [k for k in keys if "warp-ibl-passes" in str(k)]
                if tasks and worker in pids:
                    killed.update(worker=worker, firsts={int(str(k).rsplit("-", 1)[1]) for k in tasks})
                    os.kill(pids[worker], signal.SIGKILL)
                    return
            time.sleep(0.005)

    killer = threading.Thread(target=kill_a_busy_worker)
    killer.start()
    try:
        result = warp_ibl.render(STAGE, spp=spp, seed=5, scheduler=client, return_result=True, **size)
    finally:
        killer.join()
    assert killed, "no worker was seen holding a task"
    for first in killed["firsts"]:
        assert result.cluster.task_workers[first] != killed["worker"]
    np.testing.assert_array_equal(result.image, warp_ibl.render(STAGE, spp=spp, seed=5, **size))
