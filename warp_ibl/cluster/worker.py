"""The worker side of a cluster render: each Dask worker process opens a stage once, keeps it prepared (uploaded,
kernels compiled) for its next tasks, and renders the pass ranges it is sent into raw float32 block sums.

Everything here runs in the worker process; the functions are sent by reference (``warp_ibl`` must be installed
on every worker, at the client's version) and the stage by its path (a shared filesystem is assumed).
"""

from __future__ import annotations

import os
import threading
import time
from collections import OrderedDict
from dataclasses import astuple, dataclass, replace

from ..scene.errors import SceneError

CACHE_SIZE = 4  # prepared scenes a worker keeps (least recently used dropped first): frames of a shot, a few jobs


@dataclass(frozen=True)
class StageJob:
    """What a worker renders: a stage file's shot (camera, variants, render settings, environment) at one time."""

    path: str | None  # absolute path of the stage (None: the bundled default scene)
    environment: str | None = None  # absolute path of an environment image replacing the stage's dome light
    time: float | None = None  # the USD time code (None: the stage's start time code)
    device: str = "cpu"
    version: str = ""  # the client's warp_ibl version: a worker running another one refuses the job
    camera: str | None = None  # a camera prim path (None: the render settings', else the first camera)
    variants: tuple[str, ...] = ()  # "set=selection" strings, selected before the stage is read
    render_settings: str | None = None  # a UsdRender.Settings prim path (None: the stage's own)
    size: tuple[int, int] = (0, 0)  # the image's (width, height): a non-square pixel aspect shapes the camera

    def files(self) -> tuple[str, ...]:
        return tuple(p for p in (self.path, self.environment) if p is not None)

    def shot(self) -> StageJob:
        """The job without its time code: frames of one shot share an opened stage and update one prepared scene."""
        return replace(self, time=None)


class StageOpenError(SceneError):
    """A worker could not open a job's stage (or its environment): names the worker and the file."""


@dataclass
class TaskResult:
    """One task's passes: the block sums of ``warp_ibl.renderer.passes.render_pass_blocks`` and who made them."""

    first: int  # the task's first pass
    blocks: list  # (first pass, passes, (H, W, 3) float32 sum), in pass order
    nonfinite_samples: int
    seconds: float
    worker: str  # the Dask address of the worker that rendered it
    pid: int

    @property
    def passes(self) -> int:
        return sum(n for _, n, _ in self.blocks)


@dataclass(eq=False)
class Prepared:
    """A prepared scene of a shot at one time code, and what the worker learned rendering it."""

    scene: object  # warp_ibl.renderer.passes.PreparedScene
    time: float | None
    pass_seconds: dict  # _estimate_key(settings) -> seconds per pass measured by the last task
    busy: bool = False  # a task (of another Dask thread) is rendering it


@dataclass(eq=False)
class OpenShot:
    """A shot's stage, opened once (``warp_ibl.usd.render_settings.StageShot``), and its prepared scenes."""

    stage: object
    environment: object  # the loaded Environment, or None
    stamp: tuple  # (mtime_ns, size) of each file when it was opened
    prepared: list  # Prepared


_shots: OrderedDict[StageJob, OpenShot] = OrderedDict()
_lock = threading.Lock()  # opening, updating and compiling happen under it, one task at a time


def worker_address() -> str:
    """The Dask address of the worker running this code ("local" outside a worker)."""
    try:
        from distributed import get_worker

        return get_worker().address
    except (ImportError, ValueError):
        return "local"


def render_threads(settings, host_slots: dict | None = None) -> int:
    """Warp threads for one task: the asked-for count, or this machine's cores shared among the Dask threads of
    all the workers on it (``host_slots``: host -> Dask threads, from the scheduler): 2 local worker processes
    on 2 cores render with 1 thread each."""
    if settings.threads:
        return settings.threads
    try:
        from distributed import get_worker
        from distributed.comm import get_address_host

        worker = get_worker()
        slots = (host_slots or {}).get(get_address_host(worker.address)) or worker.state.nthreads
    except (ImportError, ValueError):
        slots = 1
    return max(1, (os.cpu_count() or 1) // max(slots, 1))


def _stamp(job: StageJob) -> tuple:
    stamps = []
    for path in job.files():
        try:
            st = os.stat(path)
            stamps.append((st.st_mtime_ns, st.st_size))
        except OSError:
            stamps.append(None)
    return tuple(stamps)


def _open(job: StageJob) -> OpenShot:
    """Open the job's stage (variants selected, render settings read) and its environment image; any failure is
    one StageOpenError line naming this worker and the file."""
    from .. import __version__
    from ..api import default_scene_path, with_environment
    from ..scene.description import Scene
    from ..usd.render_settings import StageShot

    where = worker_address()
    if job.version and job.version != __version__:
        raise StageOpenError(f"worker {where} runs warp_ibl {__version__}, the client {job.version}")
    path = job.path or str(default_scene_path())
    stage = _opened(
        lambda: StageShot(path, camera=job.camera, variants=job.variants, render_settings=job.render_settings),
        where, "stage", path,
    )  # fmt: skip
    env = None
    if job.environment is not None:
        env = _opened(
            lambda: with_environment(Scene(), job.environment).environment, where, "environment", job.environment
        )
    return OpenShot(stage, env, _stamp(job), [])


def _scene_at(job: StageJob, shot: OpenShot):
    """The job's ``Scene`` at its time code, as a local render of the shot reads it."""
    where = worker_address()
    path = job.path or "the default scene"
    scene = _opened(lambda: shot.stage.scene(job.time, *job.size), where, "stage", path)
    return scene if shot.environment is None else replace(scene, environment=shot.environment)


def _opened(open_file, where: str, what: str, path: str):
    """``open_file()``, or a StageOpenError naming the worker and the file (raised outside the ``except``, so it
    carries no USD error as its context: Dask could not send that back)."""
    try:
        return open_file()
    except Exception as exc:  # a missing file, a stage that does not parse, a bad prim
        message = one_line(exc)
    if path not in message:
        message = f"{path}: {message}"
    raise StageOpenError(f"worker {where} cannot open the {what}: {message}")


def _estimate_key(settings) -> tuple:
    """The settings a pass's cost depends on (not the seed, the pass count or the budget)."""
    return astuple(replace(settings, spp=None, time_limit=None, seed=0, progress=False))


def one_line(exc: BaseException) -> str:
    """An exception's message on one line (USD's span several)."""
    return " ".join(part.strip() for part in str(exc).splitlines() if part.strip()) or type(exc).__name__


def acquire(job: StageJob) -> tuple[Prepared, OpenShot, bool]:
    """A prepared scene of the job at its time code, marked busy until ``release``: one at that time already,
    else a free one of the shot brought to it (``renderer.frames.update_prepared``: only what changed is
    uploaded), else a new one. The stage is opened when the worker has not got it or its files changed (the
    stage's or the environment's modification time or size). Returns (prepared, shot, whether it was opened)."""
    from ..renderer.frames import update_prepared
    from ..renderer.passes import PreparedScene

    key, stamp = job.shot(), _stamp(job)
    with _lock:
        shot = _shots.get(key)
        opened = shot is None or shot.stamp != stamp
        if opened:
            _shots.pop(key, None)
            shot = _shots[key] = _open(job)
        _shots.move_to_end(key)
        free = [p for p in shot.prepared if not p.busy]
        entry = next((p for p in free if p.time == job.time), None)
        if entry is None and free:
            entry = free[0]
            update_prepared(entry.scene, _scene_at(job, shot), job.time or 0.0)
            entry.time, entry.pass_seconds = job.time, {}
        elif entry is None:
            entry = Prepared(PreparedScene(_scene_at(job, shot), job.device), job.time, {})
        if entry in shot.prepared:
            shot.prepared.remove(entry)
        shot.prepared.insert(0, entry)  # most recently used first
        entry.busy = True
        _evict()
        return entry, shot, opened


def release(entry: Prepared) -> None:
    with _lock:
        entry.busy = False


def _evict() -> None:
    """Drop the least recently used free prepared scenes (and shots left with none) past CACHE_SIZE."""
    count = sum(len(shot.prepared) for shot in _shots.values())
    for key in list(_shots):
        shot = _shots[key]
        while count > CACHE_SIZE and shot.prepared and not shot.prepared[-1].busy:
            shot.prepared.pop()
            count -= 1
        if not shot.prepared and count >= CACHE_SIZE:
            del _shots[key]


@dataclass
class PrepareReport:
    worker: str
    warnings: list
    load_seconds: float  # opening, reading and uploading the stage (or updating a prepared scene) for this job
    compile_seconds: float
    threads: int
    opened: bool  # whether this render opened the stage (False: it was in the worker's cache)


def prepare_task(job: StageJob, settings, host_slots: dict | None = None) -> PrepareReport:
    """Open the job's stage and compile its kernels on this worker, before the passes start (Dask task)."""
    t0 = time.perf_counter()
    entry, shot, opened = acquire(job)
    load_seconds = time.perf_counter() - t0
    try:
        settings = replace(settings, threads=render_threads(settings, host_slots))
        with _lock:  # kernels are compiled outside the pass threads, once
            seconds = entry.scene.compile(settings)
        warnings = list(entry.scene.warnings)
    finally:
        release(entry)
    return PrepareReport(worker_address(), warnings, load_seconds, seconds, settings.threads, opened)


def render_task(
    job: StageJob, settings, first: int, count: int, deadline: float | None = None, host_slots: dict | None = None
) -> TaskResult:
    """Render passes ``first`` .. ``first + count - 1`` of the job (Dask task). ``deadline``: a ``time.time()``
    value shared by the whole cluster (clocks are assumed in step, e.g. by NTP); no pass starts that would
    end after it."""
    from ..renderer.passes import render_pass_blocks

    entry = acquire(job)[0]
    try:
        settings = replace(settings, threads=render_threads(settings, host_slots))
        with _lock:
            entry.scene.compile(settings)
        local_deadline = None if deadline is None else time.perf_counter() + (deadline - time.time())
        key = _estimate_key(settings)
        estimate = entry.pass_seconds.get(key)
        out = render_pass_blocks(entry.scene, settings, first, count, deadline=local_deadline, pass_seconds=estimate)
        if out.pass_seconds is not None:
            entry.pass_seconds[key] = out.pass_seconds
    finally:
        release(entry)
    return TaskResult(first, out.blocks, out.nonfinite_samples, out.seconds, worker_address(), os.getpid())
