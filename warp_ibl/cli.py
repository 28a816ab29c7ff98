"""Command line: ``warp-ibl render`` and ``warp-ibl preview``.

Input mistakes (a bad option value, a missing file, a bad prim, an output that cannot be written) print one
line ``warp-ibl: error: ...`` naming what is wrong and exit with status 2, before any rendering; a write that
fails after rendering is one line too, with status 1. There is no traceback unless ``WARP_IBL_DEBUG=1``.
SIGINT and SIGTERM during the passes write the image rendered so far and exit with 130 and 143 (``_Signals``).
``--aovs`` adds AOV layers to the EXR; ``--denoise`` writes a denoised pair beside the raw one (``denoised_paths``).
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import sys
import threading
from pathlib import Path

from .renderer.adaptive import DEFAULT_MIN_SPP

EXIT_FAILED = 1  # the render ran but its images could not be written
EXIT_INPUT = 2  # a mistake in the command line, the scene or the file system, found before rendering
DEFAULT_SPP = 64
ADAPTIVE_DEFAULT_SPP = 1024  # with --noise-threshold, --spp is a pixel's most: the threshold ends most of them first
DEFAULT_SIZE = 512
MAX_EXPOSURE = 64.0  # stops either way: 2^64 keeps every float32 radiance finite in the tone mapping
DEBUG_VARIABLE = "WARP_IBL_DEBUG"  # set: errors keep their traceback
ALL_AOVS = "all"  # --aovs all: every AOV
DENOISED_SUFFIX = ".denoised"  # X.exr -> X.denoised.exr


class _Parser(argparse.ArgumentParser):
    """argparse with each mistake as one line (the usage is one ``--help`` away)."""

    def error(self, message):
        self.exit(EXIT_INPUT, f"warp-ibl: error: {message} (see '{self.prog} --help')\n")


def int_option(low: int = 1, high: int | None = None):
    """An argparse type: an integer from ``low`` to ``high`` (None: no upper bound)."""
    want = "a positive integer" if (low, high) == (1, None) else f"an integer >= {low}"
    if high is not None:
        want = f"an integer from {low} to {high}"

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:  # not a number, or more digits than int() takes
            value = None
        if value is None or value < low or (high is not None and value > high):
            raise argparse.ArgumentTypeError(f"must be {want}, got {text!r}")
        return value

    return parse


def float_option(accept, want: str):
    """An argparse type: a float for which ``accept`` is true (NaN never is unless it says so)."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not accept(value):
            raise argparse.ArgumentTypeError(f"must be {want}, got {text!r}")
        return value

    return parse


def aov_list(text: str) -> tuple[str, ...]:
    """An argparse type: comma-separated AOV names (or ``all``), each once, in ``AOV_NAMES`` order."""
    from .renderer.passes import AOV_NAMES

    names = {part.strip().lower() for part in text.split(",")} - {""}
    if ALL_AOVS in names:
        return AOV_NAMES
    unknown = sorted(names - set(AOV_NAMES))
    choices = f"{', '.join(AOV_NAMES)} or {ALL_AOVS}"
    if unknown:
        raise argparse.ArgumentTypeError(f"unknown AOV {', '.join(map(repr, unknown))}; choose from {choices}")
    if not names:
        raise argparse.ArgumentTypeError(f"give AOV names, comma-separated: {choices}")
    return tuple(name for name in AOV_NAMES if name in names)


_positive_seconds = float_option(lambda v: 0 < v < math.inf, "a positive finite number of seconds")
_noise_threshold = float_option(lambda v: 0 < v < math.inf, "a positive finite number")
_exposure = float_option(
    lambda v: abs(v) <= MAX_EXPOSURE, f"a number of stops from -{MAX_EXPOSURE:g} to {MAX_EXPOSURE:g}"
)


def add_render_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scene", nargs="?", help="USD stage to render (default: the bundled usd_scenes/default.usda)")
    p.add_argument("-o", "--output", help="output image: .exr (default; a PNG preview is written beside it), .hdr "
                   "(+ PNG), or a tone-mapped .png/.jpg/.jpeg/.tif/.tiff (+ the linear EXR); a folder: "
                   "<scene name>.exr in it; default: <scene name>.exr in the current folder")  # fmt: skip
    budget = p.add_mutually_exclusive_group()
    budget.add_argument("--spp", type=int_option(), help=f"samples per pixel (default {DEFAULT_SPP})")
    budget.add_argument("--time", type=_positive_seconds, metavar="SECONDS",
                        help="render passes until the next would not fit in SECONDS")  # fmt: skip
    p.add_argument("--width", type=int_option(), help=f"image width (default {DEFAULT_SIZE})")
    p.add_argument("--height", type=int_option(), help=f"image height (default {DEFAULT_SIZE})")
    p.add_argument(
        "--max-depth",
        type=int_option(),
        default=8,
        help="longest path in segments (1: environment and emitters only; 2: direct light; default 8)",
    )
    p.add_argument("--seed", type=int_option(0), default=0, help="random seed; the same seed gives the same image")
    p.add_argument("--device", default="cpu", help="Warp device: cpu or cuda:0 (default cpu)")
    p.add_argument("--threads", type=int_option(), help="CPU worker threads (default: all cores)")
    p.add_argument("--env", metavar="FILE", help="lat-long EXR/HDR environment that replaces the stage's dome light")
    p.add_argument("--exposure", type=_exposure, default=0.0,
                   help=f"exposure in stops (|EV| <= {MAX_EXPOSURE:g}) of the tone-mapped image only")  # fmt: skip
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--strategy", choices=["mis", "nee", "bsdf"], default="mis",
                   help="light sampling: NEE + BSDF with MIS (default), NEE only, or BSDF sampling only")  # fmt: skip
    p.add_argument("--env-sampling", choices=["importance", "uniform"], default="importance",
                   help="how NEE picks environment directions (default: importance, from the map's CDFs)")  # fmt: skip
    p.add_argument("--sampler", choices=["independent", "sobol"], default="sobol",
                   help="random numbers: Owen-scrambled Sobol points (default), or independent PCG")  # fmt: skip
    p.add_argument("--noise-threshold", type=_noise_threshold, metavar="T",
                   help="adaptive sampling: a pixel stops once its relative standard error is below T (e.g. 0.02); "
                   f"--spp is then the most a pixel takes (default {ADAPTIVE_DEFAULT_SPP}); consistent, not "
                   "unbiased (README, Adaptive sampling)")  # fmt: skip
    p.add_argument(
        "--light-samples",
        type=int_option(),
        metavar="N",
        help="light (NEE) samples at each camera ray's first hit, combined by multi-sample MIS; a power of two "
        "keeps them stratified (default 1; at most 64)",
    )
    p.add_argument(
        "--adaptive-min-spp",
        type=int_option(),
        metavar="N",
        help=f"with --noise-threshold: samples every pixel takes first (default {DEFAULT_MIN_SPP})",
    )
    p.add_argument("--aovs", type=aov_list, default=(), metavar="LIST",
                   help="AOV layers of the EXR, comma-separated: albedo, normal, depth, samples, variance, "
                   "or all")  # fmt: skip
    p.add_argument("--denoise", action="store_true",
                   help="also write X.denoised.exr and X.denoised.png, denoised by Open Image Denoise "
                   "(pip install pyoidn) with the albedo and normal AOVs, which it turns on")  # fmt: skip
    add_cluster_arguments(p)
    add_shot_arguments(p)


def add_shot_arguments(p: argparse.ArgumentParser) -> None:
    """Which frames, camera, variants and render settings (docs/animation.md)."""
    frames = p.add_mutually_exclusive_group()
    frames.add_argument("--frames", type=frame_range, metavar="START:END[:STEP]",
                        help="render these USD time codes (END included), writing X.0001.exr, X.0002.exr, ...; "
                        "a run of '#' in -o sets the digits (-o out.###.exr)")  # fmt: skip
    frames.add_argument("--frame", type=frame_number, metavar="N",
                        help="render the stage at time code N, written as a numbered frame")  # fmt: skip
    p.add_argument("--camera", metavar="PRIM", help="the UsdGeom.Camera to render through (default: the render "
                   "settings' camera, else the first camera)")  # fmt: skip
    p.add_argument("--variant", action="append", default=[], metavar="SET=SELECTION",
                   help="select a variant before reading the stage (on every prim with that variant set, or "
                   "/Prim{SET=SELECTION} on one prim); repeatable")  # fmt: skip
    p.add_argument("--render-settings", metavar="PRIM", help="the UsdRender.Settings prim to use (default: the "
                   "stage's renderSettingsPrimPath, else its only one); options given here override "
                   "it")  # fmt: skip


def frame_range(text: str) -> list[float]:
    """An argparse type: ``START:END[:STEP]`` as the list of time codes."""
    from .renderer.frames import parse_frames

    try:
        return parse_frames(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


frame_number = float_option(math.isfinite, "a finite time code")


def add_cluster_arguments(p: argparse.ArgumentParser) -> None:
    """--scheduler / --workers and the TLS files: render on a Dask cluster (docs/cluster.md)."""
    where = p.add_mutually_exclusive_group()
    where.add_argument("--scheduler", metavar="ADDRESS", help="render on the Dask cluster of this scheduler "
                       "(tcp://HOST:8786 or tls://HOST:8786); workers read the stage at the same path")  # fmt: skip
    where.add_argument("--workers", type=int_option(), metavar="N",
                       help="render on a new cluster of N worker processes on this machine, on 127.0.0.1 "
                       "only")  # fmt: skip
    for name, what in (("ca", "the CA certificate"), ("cert", "this client's certificate"), ("key", "its key")):
        p.add_argument(f"--tls-{name}", metavar="PEM", help=f"with a tls:// --scheduler: {what} (PEM file)")


class InputError(Exception):
    """A mistake in the command line or the files it names: printed as one line, exit status 2."""


class _Interrupted(BaseException):
    """A signal that ends the run at once (a BaseException, like KeyboardInterrupt, so nothing swallows it)."""

    def __init__(self, signum: int, message: str):
        super().__init__(message)
        self.signum = signum


class _Signals:
    """SIGINT and SIGTERM during one render, installed in the main thread and put back on exit (``main`` is
    also called in-process). Until ``defer()`` a signal ends the run at once (loading and compiling write
    nothing); after it, the first one only sets ``stop``, which the pass loop checks between batches of
    ~0.25 s, so the image of the passes done is written, and a second one ends the run at once."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self):
        self.stop = threading.Event()
        self.signum: int | None = None
        self._deferring = False
        self._previous: dict[int, object] = {}

    def __enter__(self) -> _Signals:
        if threading.current_thread() is threading.main_thread():
            for signum in self.SIGNALS:
                self._previous[signum] = signal.signal(signum, self._handle)
        return self

    def __exit__(self, *exc_info) -> None:
        for signum, handler in self._previous.items():
            signal.signal(signum, signal.SIG_DFL if handler is None else handler)

    def defer(self) -> None:
        self._deferring = True

    def _handle(self, signum, frame) -> None:
        if self._deferring and self.signum is None:
            self.signum = signum
            self.stop.set()
            return
        raise _Interrupted(signum, "interrupted again: stopped without writing" if self._deferring
                           else "interrupted before rendering: nothing written")  # fmt: skip


def input_file(text: str, what: str) -> Path:
    """An input file named on the command line, refused with one line if it cannot be opened."""
    from .images import display_path

    shown = display_path(text)
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        raise InputError(f"{what} {shown}: the file name is not UTF-8 (USD and OpenImageIO cannot open it)") from None
    path = Path(text)
    if path.is_dir():
        raise InputError(f"{what} {shown} is a folder")
    if path.exists() and not path.is_file():
        raise InputError(f"{what} {shown} is not a regular file")
    if not path.is_file():
        raise InputError(f"{what} {shown}: no such file")
    if not os.access(path, os.R_OK):
        raise InputError(f"{what} {shown} cannot be read (permission denied)")
    return path


def output_in(text: str | None, default_name: str) -> Path:
    """The file an output option names: ``default_name`` in the current folder when it is None, in the folder
    it names when that exists or the text ends in ``/`` or is ``.`` or ``..``."""
    if text is None:
        return Path(default_name)
    path = Path(text)
    folder = text.endswith(("/", os.sep)) or path.name in ("", ".", "..") or path.is_dir()
    return path / default_name if folder else path


def output_paths(output: str | None, scene_path: Path) -> list[Path]:
    """The files a render writes, first the one ``-o`` names, each checked (``images.check_output_path``).

    ``-o`` X.exr or X.hdr: that linear file and the tone-mapped X.png; X.png/.jpg/.jpeg/.tif/.tiff: that
    tone-mapped file and the linear X.exr; an existing folder, or a name ending in ``/`` (or ``.``): the
    scene's ``<name>.exr`` and ``<name>.png`` in it; no ``-o``: the same in the current folder."""
    from .images import LINEAR_FORMATS, check_output_path, require_extension

    first = output_in(output, scene_path.stem + ".exr")
    ext = require_extension(first)
    paths = [first, first.with_suffix(".png" if ext in LINEAR_FORMATS else ".exr")]
    for path in paths:
        check_output_path(path)
    return paths


def denoised_paths(paths: list[Path]) -> list[Path]:
    """The denoised twin of each output, ``X.denoised.exr`` beside ``X.exr``, each checked."""
    from .images import check_output_path

    twins = [path.with_name(path.stem + DENOISED_SUFFIX + path.suffix) for path in paths]
    for path in twins:
        check_output_path(path)
    return twins


def _metadata(scene_path: Path, env: Path | None, settings, result) -> dict:
    """The EXR/HDR header attributes that say how the image was made."""
    from . import __version__

    return {
        "Software": f"warp_ibl {__version__}",
        "warp_ibl:version": __version__,
        "warp_ibl:scene": os.fsdecode(scene_path.name),
        "warp_ibl:environment": None if env is None else os.fsdecode(env.name),
        "warp_ibl:spp": result.spp,
        "warp_ibl:spp_target": settings.spp,
        "warp_ibl:time_limit": settings.time_limit,
        "warp_ibl:seed": settings.seed,
        "warp_ibl:max_depth": settings.max_depth,
        "warp_ibl:strategy": settings.strategy,
        "warp_ibl:env_sampling": settings.env_sampling,
        "warp_ibl:sampler": settings.sampler,
        "warp_ibl:light_samples": settings.light_samples,
        "warp_ibl:seconds": result.seconds,
        "warp_ibl:interrupted": result.interrupted,
        "warp_ibl:aovs": ",".join(result.aovs) or None,
    }


def _outputs(outputs: list[Path], denoised: list[Path], result, metadata: dict, denoising: tuple | None) -> list:
    """The files to write together: the raw pair (its EXR with the AOV layers), then the denoised pair.
    ``denoising``: (seconds, prefiltered) of the denoise step, or None."""
    from .images import OutputImage

    files = [OutputImage(path, result.image, metadata, result.aovs) for path in outputs]
    if denoising is not None:
        from .denoise import description

        seconds, prefiltered = denoising
        extra = {"warp_ibl:denoiser": description(prefiltered), "warp_ibl:denoise_seconds": seconds}
        files += [OutputImage(path, result.denoised, {**metadata, **extra, "warp_ibl:aovs": None}) for path in denoised]
    return files


def run_render(args: argparse.Namespace) -> int:
    """Run ``warp-ibl render``: check every input and output, load, render, write; returns the exit status."""
    from .api import default_scene_path
    from .images import display_path
    from .renderer.passes import AOV_NAMES, RenderSettings, check_film_memory

    scene_path = input_file(args.scene, "scene") if args.scene else default_scene_path()
    env = input_file(args.env, "--env") if args.env else None
    aovs = set(args.aovs)
    if args.denoise:
        from .denoise import AUX_AOVS, INSTALL_MESSAGE, available

        if not available():
            raise InputError(INSTALL_MESSAGE)
        aovs.update(AUX_AOVS)
    progress = not args.quiet and sys.stderr.isatty()
    shot = _open_shot(args, scene_path)
    width, height = shot.resolution(args.width, args.height, (DEFAULT_SIZE, DEFAULT_SIZE))
    settings = RenderSettings(
        width=width,
        height=height,
        spp=None if args.time else (args.spp or (ADAPTIVE_DEFAULT_SPP if args.noise_threshold else DEFAULT_SPP)),
        time_limit=args.time,
        max_depth=args.max_depth,
        seed=args.seed,
        threads=args.threads,
        progress=progress,
        strategy=args.strategy,
        env_sampling=args.env_sampling,
        sampler=args.sampler,
        aovs=tuple(name for name in AOV_NAMES if name in aovs),
        noise_threshold=args.noise_threshold,
        adaptive_min_spp=args.adaptive_min_spp or DEFAULT_MIN_SPP,
        light_samples=args.light_samples or 1,
    )
    try:
        settings.validate()
        check_film_memory(settings.width, settings.height)
    except (ValueError, MemoryError) as exc:
        raise InputError(str(exc)) from None
    outputs = output_paths(args.output or shot.shot.product_name, scene_path)
    if args.aovs and not any(p.suffix.lower() == ".exr" for p in outputs):
        raise InputError(f"--aovs: the AOV layers are written in an EXR, and {display_path(outputs[0])} "
                         "has none beside it (use -o X.exr or X.png)")  # fmt: skip
    denoised = denoised_paths(outputs) if args.denoise else []
    _check_cluster_options(args)
    times = args.frames or ([args.frame] if args.frame is not None else None)
    if times is not None:
        return _run_frames(args, shot, scene_path, env, settings, outputs + denoised, times)
    with _Signals() as signals:
        result, warnings_before = _render(args, scene_path, env, settings, signals, shot)
        if result.spp == 0:  # stopped before the first pass ended
            raise _Interrupted(signals.signum or signal.SIGINT, "interrupted before rendering: nothing written")
        denoising = _write(args, scene_path, env, settings, result, outputs, denoised)
    for w in result.warnings[warnings_before:]:
        print(f"warning: {w}", file=sys.stderr)
    _summary(scene_path.name, result, outputs + denoised, denoising)
    if signals.signum is not None:
        print(f"warp-ibl: interrupted after {result.spp} spp", file=sys.stderr)
        return 128 + signals.signum
    return 0


def _write(args, scene_path: Path, env, settings, result, outputs, denoised, extra=None):
    """Denoise (``--denoise``) and write one render's files; returns the denoise (seconds, prefiltered) or None."""
    from .images import write_outputs

    denoising = None
    if args.denoise:  # after an interrupt too: the image of the passes done is denoised
        from .denoise import denoise_render

        result.denoised, seconds, prefiltered = denoise_render(result)
        denoising = (seconds, prefiltered)
    metadata = {**_metadata(scene_path, env, settings, result), **(extra or {})}
    write_outputs(_outputs(outputs, denoised, result, metadata, denoising), exposure=args.exposure)
    return denoising


def _summary(name: str, result, paths, denoising) -> None:
    """The one-line summary of a render (or of one frame: ``name`` says which)."""
    from .images import display_path

    h, w_ = result.image.shape[:2]
    where = f"{result.threads} threads" if result.device == "cpu" else result.device
    note = "" if denoising is None else f", denoised in {denoising[0]:.2f} s"
    spp = (
        f"{result.spp} spp"
        if result.pixel_samples is None
        else (f"{result.pixel_samples.mean():.0f} spp (adaptive, {result.pixel_samples.min()}-{result.spp})")
    )
    print(f"{display_path(name)}: {w_}x{h}, {spp}, {result.seconds:.2f} s, "
          f"{result.paths_per_second / 1e6:.2f} M paths/s ({where}){note} -> "
          f"{', '.join(display_path(p) for p in paths)}")  # fmt: skip


def _open_shot(args, scene_path: Path):
    """The stage opened once, its --variant selections made and its render settings read."""
    from .usd.render_settings import StageShot

    return StageShot(scene_path, camera=args.camera, variants=args.variant, render_settings=args.render_settings)


def _run_frames(args, shot, scene_path: Path, env: Path | None, settings, paths: list[Path], times) -> int:
    """Render ``times`` one after the other (``renderer.frames``), writing each frame's numbered files as it ends."""
    from .api import with_environment
    from .images import check_output_path
    from .renderer.frames import frame_label, frame_path, render_frames
    from .runtime import init_warp
    from .scene.description import Scene

    frame_paths = [[frame_path(p, t) for p in paths] for t in times]
    for path in (p for group in frame_paths for p in group):
        check_output_path(path)
    init_warp(args.device)
    printed: set[str] = set()
    environment = with_environment(Scene(), env).environment  # --env read once for every frame

    def scene_at(t: float):
        return with_environment(shot.scene(t, settings.width, settings.height), environment)

    def prepared(prep) -> None:
        for w in prep.warnings:
            if w not in printed:
                print(f"warning: {w}", file=sys.stderr)
                printed.add(w)
        prep.compile(settings)  # the first frame's compile: a signal here ends the run at once
        signals.defer()
        _say_started(args, settings)

    n_out = len(paths) // 2 if args.denoise else len(paths)
    with _Signals() as signals:
        if args.scheduler or args.workers:
            frames = _cluster_frames(args, scene_path, env, settings, signals, times, set())
        else:
            frames = render_frames(scene_at, times, settings, device=args.device, stop=signals.stop,
                                   on_prepared=prepared)  # fmt: skip
        for (t, result, _update), group in zip(frames, frame_paths, strict=False):
            if result.spp == 0:
                raise _Interrupted(signals.signum or signal.SIGINT, "interrupted before the frame ended: not written")
            extra = {"warp_ibl:time_code": t}
            denoising = _write(args, scene_path, env, settings, result, group[:n_out], group[n_out:], extra)
            _summary(f"{scene_path.name} frame {frame_label(t)}", result, group, denoising)
    if signals.signum is not None:
        print(f"warp-ibl: interrupted at frame {frame_label(t)} after {result.spp} spp", file=sys.stderr)
        return 128 + signals.signum
    return 0


def _check_cluster_options(args) -> None:
    """Refuse what a cluster render cannot do, and TLS files that are incomplete or missing, before any work."""
    tls = (args.tls_ca, args.tls_cert, args.tls_key)
    if any(tls) and not all(tls):
        raise InputError("--tls-ca, --tls-cert and --tls-key go together")
    if any(tls) and not (args.scheduler or "").startswith("tls://"):
        raise InputError("--tls-ca/--tls-cert/--tls-key need a tls:// --scheduler address")
    for name, path in zip(("--tls-ca", "--tls-cert", "--tls-key"), tls, strict=True):
        if path:
            input_file(path, name)
    if (args.scheduler or args.workers) and (args.aovs or args.denoise):
        raise InputError("--aovs and --denoise are not available on a cluster (--scheduler/--workers) yet")
    if (args.scheduler or args.workers) and args.noise_threshold:
        raise InputError("--noise-threshold is not available on a cluster (--scheduler/--workers) yet")


def _cluster_frames(args, scene_path: Path, env: Path | None, settings, signals: _Signals, times, printed: set):
    """Render ``times`` on the cluster of --scheduler or --workers, yielding (time, result, None) per frame; the
    workers open the stage themselves, with the shot's camera, variants and render settings."""
    from .cluster import cluster_frames, connect, stage_job

    security = (args.tls_ca, args.tls_cert, args.tls_key) if args.tls_ca else None

    def prepared(warnings):
        for w in warnings:
            if w not in printed:
                print(f"warning: {w}", file=sys.stderr)
                printed.add(w)
        signals.defer()
        _say_started(args, settings)

    shot = dict(device=args.device, camera=args.camera, variants=args.variant, render_settings=args.render_settings)
    jobs = [stage_job(scene_path, env, time_code=t, size=(settings.width, settings.height), **shot) for t in times]
    with connect(args.scheduler, args.workers, security) as client:
        yield from cluster_frames(client, jobs, settings, stop=signals.stop, on_prepared=prepared)


def _render_cluster(args, scene_path: Path, env: Path | None, settings, signals: _Signals):
    """A still on the cluster: its result and how many warnings were printed."""
    printed: set[str] = set()
    ((_, result, _),) = list(_cluster_frames(args, scene_path, env, settings, signals, [None], printed))
    return result, len(printed)


def _say_started(args, settings) -> None:
    if not args.quiet and not settings.progress:  # no progress bar (stderr is not a terminal): say it started
        budget = f"{settings.time_limit:g} s" if settings.time_limit else f"{settings.spp} spp"
        note = "SIGINT/SIGTERM: stop and write the image so far"
        print(f"rendering {settings.width}x{settings.height}, {budget} ({note})", file=sys.stderr, flush=True)


def _render(args, scene_path: Path, env: Path | None, settings, signals: _Signals, shot=None):
    """Load, compile and render under ``signals``; returns the RenderResult and how many warnings were printed."""
    if args.scheduler or args.workers:
        return _render_cluster(args, scene_path, env, settings, signals)
    import warp as wp

    from .api import as_scene, with_environment
    from .renderer.passes import PreparedScene, render_prepared
    from .runtime import init_warp

    init_warp(args.device)
    if args.device != "cpu":
        try:
            wp.get_device(args.device)
        except Exception as exc:
            raise InputError(f"device {args.device!r} is not available: {exc}") from None
    scene = with_environment(shot.scene(None, settings.width, settings.height) if shot else as_scene(scene_path), env)
    prepared = PreparedScene(scene, args.device)
    for w in prepared.warnings:
        print(f"warning: {w}", file=sys.stderr)
    prepared.compile(settings)  # may take minutes the first time: a signal here ends the run at once
    signals.defer()
    _say_started(args, settings)
    return render_prepared(prepared, settings, stop=signals.stop), len(prepared.warnings)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="warp-ibl", description="Path-trace USD stages under HDR environment maps.")
    sub = parser.add_subparsers(dest="command", required=True)
    add_render_arguments(sub.add_parser("render", help="render a USD stage to EXR + PNG"))
    try:
        from .viewer import add_preview_arguments
    except ImportError:
        add_preview_arguments = None
    if add_preview_arguments is not None:
        add_preview_arguments(sub.add_parser("preview", help="show the scene's geometry in pyvista"))
    return parser


def _error(message: str, status: int) -> int:
    """Print one error line and return ``status``; called in an ``except`` block, which it re-raises instead
    when ``WARP_IBL_DEBUG`` is set."""
    if os.environ.get(DEBUG_VARIABLE):
        raise  # the exception the caller is handling
    one_line = " ".join(part.strip() for part in message.splitlines() if part.strip())  # USD's errors span lines
    print(f"warp-ibl: error: {one_line}", file=sys.stderr)
    return status


def main(argv: list[str] | None = None) -> int:
    """The ``warp-ibl`` entry point; returns the exit status (argparse's own exits included)."""
    from .cluster.client import ClusterError
    from .images import ImageWriteError, OutputPathError
    from .scene.errors import SceneError

    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exc:  # --help (0) or a bad option (2, already printed)
        return exc.code if isinstance(exc.code, int) else EXIT_INPUT
    try:
        if args.command == "render":
            return run_render(args)
        if args.command == "preview":
            from .runtime import init_warp
            from .viewer import run_preview

            init_warp("cpu")  # the preview evaluates SDFs on the CPU: no CUDA-driver warning
            return run_preview(args)
        raise AssertionError(args.command)
    except (SceneError, InputError, OutputPathError, FileNotFoundError, ClusterError) as exc:
        return _error(str(exc), EXIT_INPUT)
    except ImageWriteError as exc:
        return _error(str(exc), EXIT_FAILED)
    except _Interrupted as exc:
        print(f"warp-ibl: {exc}", file=sys.stderr)
        return 128 + exc.signum
    except KeyboardInterrupt:
        print("warp-ibl: interrupted", file=sys.stderr)
        return 128 + signal.SIGINT


if __name__ == "__main__":
    sys.exit(main())
