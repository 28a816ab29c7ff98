"""The client side of a cluster render: connect (or start a loopback cluster), split the passes into tasks, merge
the returned block sums in pass order, show the cluster's progress, and stop at a cluster-wide deadline.

A task is one job (a stage at a time code) and a range of whole pass blocks (``PASS_BLOCK`` passes each). Its
worker returns each block's float32 sum; the client adds them into a float64 total in pass order, exactly as
a local render adds its own blocks, so a render of N spp is bit for bit the local render of N spp.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import time
import uuid
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..renderer.passes import (
    BATCH_SECONDS,
    PASS_BLOCK,
    RenderResult,
    RenderSettings,
    mean_image,
    nonfinite_warning,
)
from ..renderer.progress import Progress
from .worker import StageJob, TaskResult, one_line, prepare_task, render_task

LOOPBACK = "127.0.0.1"  # a local cluster (--workers N) listens here only: a Dask scheduler runs what it is sent
TASK_PATHS = 1 << 22  # a task holds at least this many paths (~3 s of one core) when the render has enough
TASKS_PER_WORKER = 4  # ... and at most 1/(this x workers) of a fixed-spp render, so the last tasks balance
WINDOW_PER_WORKER = 2  # tasks in flight per worker in a time-limited render
CONNECT_SECONDS = 10.0  # how long to try reaching a scheduler, and to wait for its first worker
# A loopback cluster's housekeeping made rarer: Dask's defaults (a 20 ms event-loop tick, a 10 ms profiler, 0.1 s
# memory and 0.5 s system monitors in every process) cost ~0.1 of a core when idle, 0.02 with these (measured).
LOCAL_CLUSTER_CONFIG = {
    "distributed.admin.tick.interval": "1s",
    "distributed.worker.profile.enabled": False,
    "distributed.worker.memory.monitor-interval": "1s",
    "distributed.nanny.memory-monitor-interval": "1s",
    "distributed.admin.system-monitor.interval": "2s",
}
INSTALL_MESSAGE = "a cluster render needs Dask: pip install 'warp-ibl[cluster]' (dask and distributed)"


class ClusterError(Exception):
    """A cluster that cannot be reached or that failed the render: printed as one line."""


def tls_security(ca: str, cert: str, key: str):
    """Dask TLS settings from a CA certificate, this client's certificate and its private key (PEM files)."""
    from distributed.security import Security

    for what, path in (("CA certificate", ca), ("certificate", cert), ("key", key)):
        if not Path(path).is_file():
            raise ClusterError(f"TLS {what} {path}: no such file")
    return Security(tls_ca_file=ca, tls_client_cert=cert, tls_client_key=key, require_encryption=True)


def _distributed():
    try:
        import dask  # noqa: F401
        import distributed
    except ImportError:
        raise ClusterError(INSTALL_MESSAGE) from None
    return distributed


@contextlib.contextmanager
def connect(scheduler=None, workers: int | None = None, security=None):
    """A ``distributed.Client``: of the scheduler at ``scheduler`` (``tcp://`` or ``tls://`` address), or of a
    new cluster of ``workers`` processes on this machine listening on 127.0.0.1 only (closed on exit).
    ``security``: a ``distributed.Security``, or (ca, cert, key) paths; None: Dask's own configuration."""
    distributed = _distributed()
    import dask

    if (scheduler is None) == (workers is None):
        raise ValueError("give a scheduler address or a number of local workers, not both")
    if isinstance(security, (tuple, list)):
        security = tls_security(*security)
    if workers is not None:
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise ValueError(f"workers must be a positive integer, got {workers!r}")
        with dask.config.set(LOCAL_CLUSTER_CONFIG):  # read by the servers as they start, and by the workers
            cluster = distributed.LocalCluster(
                n_workers=workers, threads_per_worker=1, processes=True, host=LOOPBACK,
                dashboard_address=f"{LOOPBACK}:0", scheduler_port=0, silence_logs=logging.CRITICAL,
            )  # fmt: skip
            try:
                with distributed.Client(cluster) as client:
                    yield client
            finally:
                cluster.close()
        return
    if isinstance(scheduler, distributed.Client):
        yield scheduler
        return
    address = str(scheduler)
    if security is not None and not address.startswith("tls://"):
        raise ClusterError(f"TLS settings need a tls:// scheduler address, got {address}")
    try:
        client = distributed.Client(address, security=security, timeout=CONNECT_SECONDS)
    except (OSError, TimeoutError, ValueError, TypeError) as exc:
        raise ClusterError(f"cannot reach the Dask scheduler {address}: {one_line(exc)}") from None
    with client:
        yield client


def plan_tasks(spp: int, width: int, height: int, workers: int) -> list[tuple[int, int]]:
    """(first pass, passes) of each task of a fixed-spp render: whole blocks, as few tasks as keep them
    ``TASK_PATHS`` large, as many as give each worker ``TASKS_PER_WORKER``."""
    blocks = math.ceil(spp / PASS_BLOCK)
    per_task = _blocks_per_task(width, height)
    per_task = max(1, min(per_task, blocks // max(1, TASKS_PER_WORKER * workers)))
    step = per_task * PASS_BLOCK
    return [(first, min(step, spp - first)) for first in range(0, spp, step)]


def _blocks_per_task(width: int, height: int) -> int:
    return max(1, math.ceil(TASK_PATHS / (width * height * PASS_BLOCK)))


class OrderedSum:
    """The float64 sum of task results added in pass order whatever order they arrive in."""

    def __init__(self, width: int, height: int):
        self.total = np.zeros((height, width, 3), dtype=np.float64)
        self.expected: list[int] = []  # the tasks' first passes, in submission (pass) order
        self.waiting: dict[int, TaskResult] = {}
        self.passes = 0

    def expect(self, first: int) -> None:
        self.expected.append(first)

    def add(self, result: TaskResult) -> None:
        self.waiting[result.first] = result
        self.passes += result.passes
        while self.expected and self.expected[0] in self.waiting:
            self._fold(self.waiting.pop(self.expected.pop(0)))

    def finish(self) -> np.ndarray:
        """The sum, with any results still waiting (a stopped render's) added in pass order."""
        for first in sorted(self.waiting):
            self._fold(self.waiting.pop(first))
        self.expected.clear()
        return self.total

    def _fold(self, result: TaskResult) -> None:
        for _, _, block in result.blocks:
            self.total[...] += block


@dataclass
class ClusterInfo:
    """What a cluster render learned about its workers (``RenderResult`` keeps it as ``cluster``)."""

    workers: list  # the addresses that prepared the stage
    threads: int  # Warp threads over all those workers
    load_seconds: float  # the slowest worker's stage open, read and upload (~0 where it had the job prepared)
    compile_seconds: float  # the slowest worker's kernel compile or load
    opened: int  # workers that opened the stage for this render (the others had it prepared)
    tasks: int
    task_workers: dict  # task's first pass -> the worker that returned it


def _workers(client) -> tuple[list[str], dict[str, int]]:
    """The workers' addresses, and each host's Dask threads (how many tasks share its cores)."""
    try:
        client.wait_for_workers(1, timeout=CONNECT_SECONDS)
    except (TimeoutError, OSError) as exc:
        raise ClusterError(f"the Dask scheduler {client.scheduler.address} has no workers: {one_line(exc)}") from None
    info = client.scheduler_info()["workers"]
    slots: dict[str, int] = {}
    for w in info.values():
        slots[w["host"]] = slots.get(w["host"], 0) + w["nthreads"]
    return sorted(info), slots


def _prepare(client, job: StageJob, settings: RenderSettings, workers: list[str], slots: dict, token: str):
    """Open the stage and compile on every worker now, so the clock (and a deadline) starts with the passes."""
    futures = [
        client.submit(
            prepare_task,
            job,
            settings,
            slots,
            key=f"warp-ibl-prepare-{token}-{i}",
            workers=[w],
            allow_other_workers=True,
            pure=False,
        )  # fmt: skip
        for i, w in enumerate(workers)
    ]
    return client.gather(futures)


def render_cluster(
    client,
    job: StageJob,
    settings: RenderSettings,
    *,
    stop=None,
    on_prepared=None,
) -> RenderResult:
    """Render ``job`` on the cluster behind ``client`` with ``settings`` (``spp`` or ``time_limit``, which is a
    deadline for every worker). ``stop`` (a ``threading.Event``) ends it early with the passes returned so far;
    ``on_prepared(warnings)`` is called once the workers have the stage, before the passes."""
    distributed = _distributed()
    settings.validate()
    token = uuid.uuid4().hex[:12]
    workers, slots = _workers(client)
    reports = _prepare(client, job, settings, workers, slots, token)
    warnings = list(reports[0].warnings)
    if on_prepared is not None:
        on_prepared(warnings)
    width, height = settings.width, settings.height
    n_workers = len(reports)
    if settings.spp is not None:
        tasks = iter(plan_tasks(settings.spp, width, height, n_workers))
        window = math.inf
    else:
        step = _blocks_per_task(width, height) * PASS_BLOCK
        tasks = ((i * step, step) for i in range(2**62 // step))
        window = WINDOW_PER_WORKER * n_workers
    progress = Progress(
        settings.spp, enabled=settings.progress, unit_scale=width * height, time_limit=settings.time_limit
    )
    merged = OrderedSum(width, height)
    task_settings = replace(settings, progress=False)
    in_flight: dict = {}
    task_workers: dict[int, str] = {}
    nonfinite = 0
    start = time.perf_counter()
    deadline = None if settings.time_limit is None else time.time() + settings.time_limit

    def submit_more() -> None:
        while len(in_flight) < window and (deadline is None or time.time() < deadline):
            task = next(tasks, None)
            if task is None:
                return
            first, count = task
            key = f"warp-ibl-passes-{token}-{first}"
            future = client.submit(render_task, job, task_settings, first, count, deadline, slots, key=key, pure=False)
            in_flight[future] = first
            merged.expect(first)

    try:
        submit_more()
        while in_flight:
            try:  # a short wait, so a stop (Ctrl-C) is seen while long tasks run
                finished = distributed.wait(list(in_flight), timeout=BATCH_SECONDS, return_when="FIRST_COMPLETED")[0]
            except TimeoutError:
                finished = ()
            for future in finished:
                in_flight.pop(future)
                result = _result(future)
                merged.add(result)
                task_workers[result.first] = result.worker
                nonfinite += result.nonfinite_samples
                progress.update(merged.passes, time.perf_counter() - start)
            if stop is not None and stop.is_set():
                for future in in_flight:
                    future.cancel()
                break
            submit_more()
    finally:
        progress.close()
    seconds = time.perf_counter() - start
    done = merged.passes
    image = mean_image(merged.finish(), done)
    if nonfinite:
        warnings.append(nonfinite_warning(nonfinite))
    threads = sum(r.threads for r in reports)
    target = settings.spp
    interrupted = stop is not None and stop.is_set() and (target is None or done < target)
    where = f"{job.device} on {n_workers} Dask worker{'s' if n_workers != 1 else ''}"
    result = RenderResult(image, done, seconds, threads, where, nonfinite, warnings, interrupted)
    result.cluster = ClusterInfo(
        [r.worker for r in reports], threads, max(r.load_seconds for r in reports),
        max(r.compile_seconds for r in reports), sum(r.opened for r in reports), len(task_workers), task_workers,
    )  # fmt: skip
    return result


def _result(future) -> TaskResult:
    """A task's result; a task that killed its workers again and again is one ClusterError line."""
    from distributed import KilledWorker

    try:
        return future.result()
    except KilledWorker as exc:
        raise ClusterError(f"a task died with its worker too many times: {one_line(exc)}") from None


def stage_job(path, environment=None, *, time_code=None, device: str = "cpu", camera=None, variants=(),
              render_settings=None, size=(0, 0)) -> StageJob:  # fmt: skip
    """The job for a stage path (None: the bundled default scene) and its shot: absolute paths, as every worker
    reads them; ``size`` the image's (width, height)."""
    from .. import __version__

    def absolute(p):
        return None if p is None else os.path.abspath(os.fspath(p))

    return StageJob(absolute(path), absolute(environment), None if time_code is None else float(time_code), device,
                    __version__, camera, tuple(variants), render_settings, tuple(size))  # fmt: skip


def cluster_frames(client, jobs, settings: RenderSettings, *, stop=None, on_prepared=None):
    """Render each job (a frame: the shot at one time code) in turn on the cluster behind ``client``, yielding
    (time code, result, None) as ``renderer.frames.render_frames`` yields (time, result, update); ``stop`` set:
    the frame in flight ends early and no further frame starts. Each worker keeps the shot's stage open and
    brings its prepared scene from frame to frame (``worker.acquire``)."""
    for job in jobs:
        yield job.time, render_cluster(client, job, settings, stop=stop, on_prepared=on_prepared), None
        if stop is not None and stop.is_set():
            return


def render_shot_on_cluster(stage_path, environment, shot: dict, times, settings: RenderSettings, *, device="cpu",
                           scheduler=None, workers=None, security=None) -> list[RenderResult]:  # fmt: skip
    """``warp_ibl.render`` on a cluster: the results of a stage path's shot (``camera``, ``variants``,
    ``render_settings`` keys of ``shot``) at each time code; ``environment`` a path or None."""
    if not isinstance(stage_path, (str, os.PathLike)):
        raise TypeError(f"a cluster render takes a stage path (every worker opens it), got {type(stage_path).__name__}")
    if not (environment is None or isinstance(environment, (str, os.PathLike))):
        raise TypeError(f"a cluster render takes an environment path, got {type(environment).__name__}")
    size = (settings.width, settings.height)
    shot_keys = {k: shot[k] for k in ("camera", "variants", "render_settings") if k in shot}
    jobs = [stage_job(stage_path, environment, time_code=t, device=device, size=size, **shot_keys) for t in times]
    with connect(scheduler, workers, security) as client:
        return [result for _, result, _ in cluster_frames(client, jobs, settings)]
