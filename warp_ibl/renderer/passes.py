"""Progressive rendering: scene upload, the pass loop over worker threads, and the public ``render``.

Each pass adds one jittered sample per pixel to the film. On the CPU one Warp launch runs on one
thread (and releases the GIL), so a pass is split over ``threads`` workers that each launch every
``threads``-th row: interleaved rows balance cheap sky pixels against expensive geometry. On CUDA one
launch covers the image.
"""

from __future__ import annotations

import os
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace

import numpy as np
import warp as wp

from ..geometry.scene_geometry import make_scene_queries, upload_geometry
from ..lights.environment import SAMPLINGS, EnvironmentData, EnvironmentOptions
from ..lights.envmap import LIGHT_POOL_SIZE, fill_light_pool, fill_pool_cells, pool_points
from ..lights.light_set import LightsData, LightSetUpload, light_set_funcs, upload_lights, with_environment_options
from ..materials.preview_surface import build_material_array, material_features
from ..materials.textures import upload_textures
from ..runtime import init_warp, quiet_warp
from ..scene.description import Camera, Scene
from .adaptive import DEFAULT_MIN_SPP, AdaptiveState
from .camera_rays import camera_data
from .framing import frame_bounds
from .integrator import DEFAULT_SAMPLER, SAMPLERS, STRATEGIES, Features, make_trace_kernel
from .launch import PassInputs, scene_inputs
from .progress import Progress

DEFAULT_WIDTH = 512
DEFAULT_HEIGHT = 512
DEFAULT_MAX_DEPTH = 8


# Limits of the settings (see RenderSettings.validate). Seeds seed Warp's 32-bit signed PCG streams.
SEED_MAX = 2**31 - 1
MAX_DEPTH_LIMIT = 1 << 16  # far past any useful path (Russian roulette ends paths long before)
MAX_LIGHT_SAMPLES = 64  # NEE samples at the first hit; more would compile a longer unrolled loop for nothing
MAX_PIXELS = 2**31 - 1  # pixel indices are 32-bit in the kernels
FILM_BYTES_PER_PIXEL = 3 * 4 * 4  # the float32 film, its host copy, the averaged image and the written one


def _is_int(value) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


@dataclass(kw_only=True)
class RenderSettings:
    width: int = DEFAULT_WIDTH
    height: int = DEFAULT_HEIGHT
    spp: int | None = 64
    time_limit: float | None = None  # seconds; when set, render passes until the next would not fit
    max_depth: int = DEFAULT_MAX_DEPTH
    seed: int = 0  # 0 .. SEED_MAX; the same seed gives the same image at every thread count
    threads: int | None = None  # CPU worker threads; default os.cpu_count() (the device is the PreparedScene's)
    progress: bool = False
    strategy: str = "mis"  # light-transport variant, see warp_ibl.renderer.integrator.Features
    env_sampling: str = "importance"
    sampler: str = DEFAULT_SAMPLER
    aovs: tuple[str, ...] = ()  # arbitrary output variables to fill besides the beauty (AOV_NAMES)
    specular_guides: bool = False  # albedo/normal AOVs at the first non-delta vertex (integrator.Features)
    noise_threshold: float | None = None  # adaptive sampling's relative error goal (renderer.adaptive); None: off
    adaptive_min_spp: int = DEFAULT_MIN_SPP  # samples every pixel takes before it may stop (with noise_threshold)
    light_samples: int = 1  # NEE samples at the first hit (integrator.Features.light_samples)

    @property
    def adaptive(self) -> bool:
        return self.noise_threshold is not None

    def validate(self) -> None:
        """Refuse settings that cannot render as asked, with a ValueError naming the setting."""
        for name in ("width", "height"):
            value = getattr(self, name)
            if not _is_int(value) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if self.width * self.height > MAX_PIXELS:
            raise ValueError(f"{self.width}x{self.height} is {self.width * self.height} pixels; at most {MAX_PIXELS}")
        if self.spp is None and self.time_limit is None:
            raise ValueError("give spp or time_limit")
        if self.spp is not None and (not _is_int(self.spp) or self.spp < 1):
            raise ValueError(f"spp must be a positive integer, got {self.spp!r}")
        if self.time_limit is not None:
            t = self.time_limit
            if isinstance(t, bool) or not isinstance(t, (int, float, np.floating)) or not (0 < t < float("inf")):
                raise ValueError(f"time_limit must be a positive finite number of seconds, got {t!r}")
        if not _is_int(self.max_depth) or not 1 <= self.max_depth <= MAX_DEPTH_LIMIT:
            raise ValueError(f"max_depth must be an integer from 1 to {MAX_DEPTH_LIMIT}, got {self.max_depth!r}")
        if not _is_int(self.seed) or not 0 <= self.seed <= SEED_MAX:
            raise ValueError(f"seed must be an integer from 0 to {SEED_MAX}, got {self.seed!r}")
        if self.threads is not None and (not _is_int(self.threads) or self.threads < 1):
            raise ValueError(f"threads must be a positive integer, got {self.threads!r}")
        for name, allowed in (("strategy", STRATEGIES), ("env_sampling", SAMPLINGS), ("sampler", SAMPLERS)):
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name} must be one of {allowed}, got {getattr(self, name)!r}")
        if isinstance(self.aovs, str) or any(a not in AOV_NAMES for a in self.aovs):
            raise ValueError(f"aovs must be names from {AOV_NAMES}, got {self.aovs!r}")
        if not isinstance(self.specular_guides, bool):
            raise ValueError(f"specular_guides must be True or False, got {self.specular_guides!r}")
        if self.noise_threshold is not None:
            t = self.noise_threshold
            if isinstance(t, bool) or not isinstance(t, (int, float, np.floating)) or not (0 < t < float("inf")):
                raise ValueError(f"noise_threshold must be a positive finite number, got {t!r}")
        if not _is_int(self.adaptive_min_spp) or self.adaptive_min_spp < 1:
            raise ValueError(f"adaptive_min_spp must be a positive integer, got {self.adaptive_min_spp!r}")
        if not _is_int(self.light_samples) or not 1 <= self.light_samples <= MAX_LIGHT_SAMPLES:
            raise ValueError(
                f"light_samples must be an integer from 1 to {MAX_LIGHT_SAMPLES}, got {self.light_samples!r}"
            )


def check_film_memory(width: int, height: int) -> None:
    """Refuse, before any work, a film that cannot fit in the memory this machine has free."""
    need = width * height * FILM_BYTES_PER_PIXEL
    try:
        free = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):  # not POSIX: only the pixel limit applies
        return
    if need > free:
        raise MemoryError(
            f"a {width}x{height} film needs about {need / 2**30:.1f} GiB and {free / 2**30:.1f} GiB are free"
        )


@dataclass
class RenderResult:
    image: np.ndarray  # (H, W, 3) float32, linear radiance
    spp: int
    seconds: float
    threads: int
    device: str
    nonfinite_samples: int
    warnings: list[str] = field(default_factory=list)
    interrupted: bool = False  # stopped early by ``stop`` (a Ctrl-C): ``spp`` passes were completed
    aovs: dict[str, np.ndarray] = field(default_factory=dict)  # the AOVs asked for (see AOV_NAMES)
    denoised: np.ndarray | None = None  # set by warp_ibl.render(..., denoise=True)
    cluster: object = None  # a cluster render's warp_ibl.cluster.client.ClusterInfo
    pixel_samples: np.ndarray | None = None  # adaptive sampling: (H, W) samples each pixel took (``spp``: the most)

    @property
    def paths(self) -> int:
        h, w = self.image.shape[:2]
        return w * h * self.spp if self.pixel_samples is None else int(self.pixel_samples.sum())

    @property
    def paths_per_second(self) -> float:
        return self.paths / max(self.seconds, 1e-9)


# The light-set fields every thread shares (its environment slot is its own: the light pool).
LIGHTS_SHARED_FIELDS = (
    "records", "pmf", "alias_prob", "alias_index", "env_slot", "cones", "escaped_count", "area_bvh", "area_index",
)  # fmt: skip

# Mixed into the light pool's seed so its random stream differs from the paths' (seeded _hash32(seed, pass)).
POOL_STREAM = 0x9E3779B9
# The light pool is used when an image has at least this many pixels, whatever the thread count (so the
# thread count never changes the image). Filling it costs LIGHT_POOL_SIZE env samples per pass (the threads share
# them); each pick saves ~0.85 of one (bench_components) and a pass makes ~1.3 NEE picks per pixel on the race
# scene. (With 2048 entries this threshold was 32768 pixels as with 8192 before: images below it are unchanged.)
POOL_MIN_PIXELS = 16 * LIGHT_POOL_SIZE
# Smaller images, from a quarter of that, use the pool too where env_sample's draws spread over more memory than
# the caches keep (its sampling_footprint, lights.envmap, at least POOL_MIN_FOOTPRINT): there a direct draw waits
# for cache misses and a pooled one is an L2 hit. 128 px, 2 threads, 16 spp (bench_ab --error 512): race 1.27x
# paths/s, default 1.08x, lights_100 1.09x, Teapot under city.exr 0.99x, at the same relMSE (1.003, 1.000, 0.996,
# 0.998); under studio.exr (lights of 24 KB, in cache) a pool for 128 px lost (0.84x) and is not used; at 64 px
# the fill does not pay (race 0.95x).
POOL_MIN_FOOTPRINT = 256 * 1024


def pool_size(pixels: int, footprint: int) -> int:
    """Entries of the light pool for a pass of ``pixels`` pixels under a map of this sampling footprint (bytes;
    0: no map); 0: NEE samples the map directly."""
    if pixels >= POOL_MIN_PIXELS or (pixels >= POOL_MIN_PIXELS // 4 and footprint >= POOL_MIN_FOOTPRINT):
        return LIGHT_POOL_SIZE
    return 0


def _hash32(*values: int) -> int:
    """A 31-bit mix of integers (per-pass RNG seeds; Warp's rand_init takes a signed 32-bit seed)."""
    h = 0x811C9DC5
    for v in values:
        v &= 0xFFFFFFFF
        for _ in range(4):
            h ^= v & 0xFF
            h = (h * 0x01000193) & 0xFFFFFFFF
            v >>= 8
    h ^= h >> 16
    h = (h * 0x7FEB352D) & 0xFFFFFFFF
    h ^= h >> 15
    return h & 0x7FFFFFFF


class PreparedScene:
    """A scene uploaded to one device, with its kernels compiled on first use. Reused across renders.

    Preparing is one pass over the scene: the geometry kinds (``geometry.scene_geometry``), the light
    (``lights.environment``), the materials and textures; the default camera frames the geometry's bounds.
    """

    @quiet_warp()
    def __init__(self, scene: Scene, device: str = "cpu"):
        init_warp(device)
        self.scene = scene
        self.device = device
        self.geometry = upload_geometry(scene, device)
        self.materials = build_material_array(scene.materials, device)
        self.textures = upload_textures(scene.textures, device)
        self._lights: dict[EnvironmentOptions, LightSetUpload] = {}
        self.warnings = list(scene.warnings) + self.geometry.warnings + self.lights().warnings
        self.camera = scene.camera or frame_bounds(*self.geometry.bounds)

    def lights(self, env_sampling: str = "importance") -> LightSetUpload:
        """The scene's lights with these environment sampling options (uploaded once)."""
        options = EnvironmentOptions(env_sampling)
        if options not in self._lights:
            first = next(iter(self._lights.values()), None)
            self._lights[options] = (
                upload_lights(self.scene, self.device, options, self.geometry.bounds) if first is None
                else with_environment_options(first, options)
            )  # fmt: skip
        return self._lights[options]

    def forget_lights(self) -> None:
        """Drop the uploaded light sets (an animation frame changed the lights): ``lights()`` uploads them again."""
        self._lights.clear()

    def features(self, strategy: str = "mis", env_sampling: str = "importance", sampler=DEFAULT_SAMPLER, aovs=(),
                 adaptive: bool = False, light_samples: int = 1, specular_guides: bool = False):  # fmt: skip
        return Features(
            geometry_key=self.geometry.key,
            light_key=self.lights(env_sampling).key,
            has_textures=bool(self.scene.textures),
            materials=material_features(self.scene.materials, self.scene.textures),
            strategy=strategy,
            sampler=sampler,
            aovs=tuple(sorted((set(aovs) | ({"variance"} if adaptive else set())) & KERNEL_AOVS)),
            adaptive=adaptive,
            light_samples=light_samples,
            specular_guides=specular_guides,
        )

    def kernels(self, strategy: str = "mis", env_sampling: str = "importance", sampler=DEFAULT_SAMPLER, aovs=(),
                adaptive: bool = False, light_samples: int = 1, specular_guides: bool = False):  # fmt: skip
        """(trace, coverage) kernels for this scene and these integrator options (built once, then cached).
        ``adaptive``: the trace kernel skips retired pixels and sums squared samples (renderer.adaptive)."""
        features = self.features(strategy, env_sampling, sampler, aovs, adaptive, light_samples, specular_guides)
        return make_trace_kernel(features, make_scene_queries(self.geometry), light_set_funcs(features.light_key))

    def has_environment(self) -> bool:
        return self.lights().key.environment is not None

    @quiet_warp()
    def compile(self, settings: RenderSettings | None = None) -> float:
        """Load the trace kernel's module on the main thread (workers must not compile). Returns seconds."""
        s = settings or RenderSettings()
        t0 = time.perf_counter()
        kernel = self.kernels(s.strategy, s.env_sampling, s.sampler, s.aovs, s.adaptive, s.light_samples,
                              s.specular_guides)[0]  # fmt: skip
        wp.load_module(kernel.module, device=self.device)
        if self.has_environment():
            wp.load_module(fill_light_pool.module, device=self.device)  # also pool_points, fill_pool_cells
        return time.perf_counter() - t0

    def inputs(self, camera: Camera, width: int, height: int, env_sampling: str = "importance", pool=None):
        """The kernels' ``SceneInputs`` for one render; ``pool`` (a light-pool array) makes NEE read from it."""
        base = self.lights(env_sampling).data
        lights = LightsData()
        for name in LIGHTS_SHARED_FIELDS:
            setattr(lights, name, getattr(base, name))
        environment = EnvironmentData()  # each thread's own pool, so a copy of the environment slot
        environment.env = base.environment.env
        environment.pool = pool if pool is not None else base.environment.pool
        environment.use_pool = int(pool is not None)
        lights.environment = environment
        cam = camera_data(camera, width, height)
        return scene_inputs(cam, self.geometry.data, lights, self.materials, self.textures)

    @quiet_warp()
    def coverage(self, width: int, height: int, camera: Camera | None = None) -> np.ndarray:
        mask = wp.zeros((height, width), dtype=wp.int32, device=self.device)
        inputs = self.inputs(camera or self.camera, width, height)
        wp.launch(self.kernels()[1], dim=(height, width), inputs=[inputs, width, height, mask], device=self.device)
        return mask.numpy().astype(bool)


# The film is summed on the device in float32 over blocks of PASS_BLOCK passes (block k holds the passes
# k * PASS_BLOCK .. (k + 1) * PASS_BLOCK - 1), and the blocks' sums are added in block order into a float64
# total on the host. A cluster worker renders whole blocks and returns their float32 sums (render_pass_blocks):
# added in the same order they give the local render's image bit for bit (warp_ibl.cluster).
PASS_BLOCK = 16
BATCH_SECONDS = 0.25  # passes run in batches of about this long, so progress and time checks stay cheap


class PassRunner:
    """One render's device state (the films, the light pools, the kernels' inputs, the thread pool): runs
    passes into ``accum`` with the seeds of their pass indices, whatever the order or the process."""

    def __init__(self, prepared: PreparedScene, settings: RenderSettings, camera: Camera | None = None):
        settings.validate()
        width, height, device = settings.width, settings.height, prepared.device
        check_film_memory(width, height)
        prepared.compile(settings)
        self.settings, self.device = settings, device
        s = settings
        self.trace_kernel = prepared.kernels(s.strategy, s.env_sampling, s.sampler, s.aovs, s.adaptive,
                                             s.light_samples, s.specular_guides)[0]  # fmt: skip
        camera = camera or prepared.camera
        self.accum = wp.zeros((height, width), dtype=wp.vec3, device=device)
        self.nonfinite = wp.zeros(1, dtype=int, device=device)
        self.films = AovFilms(settings.aovs, width, height, device, squares=s.adaptive)
        # Adaptive sampling's mask of the pixels still sampled (a 1 x 1 stand-in the kernel never reads otherwise).
        self.adaptive = AdaptiveState(width, height, s.noise_threshold, s.adaptive_min_spp) if s.adaptive else None
        self.active = wp.ones((height, width) if s.adaptive else (1, 1), dtype=wp.int32, device=device)
        is_cpu = wp.get_device(device).is_cpu
        self.threads = max(1, min(settings.threads or os.cpu_count() or 1, height)) if is_cpu else 1
        # NEE draws from a pool of environment samples made afresh each pass (see warp_ibl.lights.envmap): one
        # pool per pass of a block, filled by all threads together before a batch's passes are traced (the same
        # pool at every thread count); small images (where filling would cost more than it saves) sample directly.
        self.footprint = prepared.lights(settings.env_sampling).environment_footprint
        uses_pool = (
            settings.env_sampling == "importance"
            and settings.strategy != "bsdf"
            and prepared.has_environment()
            and pool_size(width * height, self.footprint) > 0
        )
        self.pool_size = pool_size(width * height, self.footprint) if uses_pool else 0
        slots = PASS_BLOCK if uses_pool else 0  # a batch never crosses a block: its passes' slots differ
        self.pools = [wp.empty(2 * self.pool_size, dtype=wp.vec4, device=device) for _ in range(slots)]
        self.pool_points = [wp.empty(self.pool_size, dtype=wp.vec2, device=device) for _ in range(slots)]
        self.env = prepared.lights(settings.env_sampling).data.environment.env
        self.pool_inputs = [prepared.inputs(camera, width, height, settings.env_sampling, pool) for pool in self.pools]
        # Without a pool (or, with adaptive sampling, once too few pixels are left for one to pay, pool_size) NEE
        # samples directly; the switch depends on the mask alone.
        self.direct_inputs = prepared.inputs(camera, width, height, settings.env_sampling)
        self.pooling = uses_pool
        self.frames = [self._frame(row_start) for row_start in range(self.threads)]
        self.executor = ThreadPoolExecutor(max_workers=self.threads) if self.threads > 1 else None

    def _frame(self, row_start: int) -> PassInputs:
        """The ``PassInputs`` of the thread that traces rows ``row_start``, ``row_start + threads``, ..."""
        s, frame = self.settings, PassInputs()
        frame.width, frame.height, frame.row_start, frame.row_step = s.width, s.height, row_start, self.threads
        frame.seed, frame.max_depth, frame.accum, frame.nonfinite = s.seed, s.max_depth, self.accum, self.nonfinite
        frame.active = self.active
        self.films.attach(frame)
        return frame

    def _fill_pools(self, part: int, first: int, count: int, step) -> None:
        """Thread ``part``'s share (1 / threads of the entries) of one fill step of the pools of passes ``first`` ..
        ``first + count - 1`` (step: ``pool_points``, then, once every part is done, ``fill_pool_cells``)."""
        s, device = self.settings, self.device
        start = part * self.pool_size // self.threads
        n = (part + 1) * self.pool_size // self.threads - start
        for pass_index in range(first, first + count):
            slot = pass_index % PASS_BLOCK
            if step is pool_points:
                inputs = [_hash32(s.seed, pass_index, POOL_STREAM), start, self.pool_points[slot]]
            else:
                inputs = [self.env, start, self.pool_points[slot], self.pools[slot]]
            wp.launch(step, dim=n, inputs=inputs, device=device)

    def _launch_rows(self, row_start: int, pass_index: int) -> None:
        s, device, threads = self.settings, self.device, self.threads
        frame = self.frames[row_start]  # each thread's own; wp.launch copies it, so only the seeds change
        frame.pass_seed, frame.sample_index = _hash32(s.seed, pass_index), pass_index
        rows = (s.height - row_start + threads - 1) // threads
        inputs = self.pool_inputs[pass_index % PASS_BLOCK] if self.pooling else self.direct_inputs
        wp.launch(self.trace_kernel, dim=(rows, s.width), inputs=[inputs, frame], device=device)

    @quiet_warp()
    def run(self, first: int, count: int) -> None:
        """Add passes ``first`` .. ``first + count - 1`` (within one block) to ``accum``: their light pools first,
        split over the threads, then each thread its interleaved rows of every pass."""
        if self.executor is None:
            if self.pooling:
                for step in (pool_points, fill_pool_cells):
                    self._fill_pools(0, first, count, step)
            for s in range(first, first + count):
                self._launch_rows(0, s)
            wp.synchronize_device(self.device)
            return

        def rows(row_start):
            for s in range(first, first + count):
                self._launch_rows(row_start, s)

        if self.pooling:
            for step in (pool_points, fill_pool_cells):  # the second step reads every part of the first
                list(self.executor.map(lambda part, step=step: self._fill_pools(part, first, count, step),
                                       range(self.threads)))  # fmt: skip
        list(self.executor.map(rows, range(self.threads)))

    def take_block(self) -> np.ndarray:
        """The float32 sum of the passes run since the last call, and a zeroed ``accum`` for the next ones."""
        block = self.accum.numpy().copy()
        self.accum.zero_()
        return block

    def retire_converged(self, total: np.ndarray) -> bool:
        """Adaptive sampling, at a block's end (``total``: the float64 sum so far): stop sampling the pixels that
        reached the noise threshold. False when every pixel has."""
        still = self.adaptive.update(total, self.films.squares.numpy())
        self.active.assign(self.adaptive.active)
        if pool_size(int(self.adaptive.active.sum()), self.footprint) == 0:
            self.pooling = False
        return still

    def nonfinite_count(self) -> int:
        return int(self.nonfinite.numpy()[0])

    def close(self) -> None:
        if self.executor is not None:
            self.executor.shutdown()

    def run_blocks(self, first: int, count: int | None, *, deadline=None, pass_seconds=None, stop=None,
                   on_batch=None, on_block=None) -> int:  # fmt: skip
        """Run passes from ``first`` until ``count`` are done (None: no count), the next would end after
        ``deadline`` (a ``time.perf_counter()`` value; ``pass_seconds`` is the first pass's estimate, without
        which one pass always runs) or ``stop`` is set. Each finished block, or the part of one done at the end,
        goes to ``on_block(first pass, passes, float32 sum)``; ``on_batch(done, seconds)`` after every batch.
        Returns the passes done."""
        done, block_start, batch, per_pass = 0, first, 1, pass_seconds
        start = time.perf_counter()
        while (count is None or done < count) and not (stop is not None and stop.is_set()):
            now = time.perf_counter()
            if deadline is not None and per_pass is not None:
                remaining = deadline - now
                if remaining < per_pass:
                    break
                batch = max(1, min(int(remaining / per_pass), int(BATCH_SECONDS / max(per_pass, 1e-6)) or 1))
            at = first + done
            batch = min(batch, PASS_BLOCK - at % PASS_BLOCK, batch if count is None else count - done)
            self.run(at, batch)
            done += batch
            elapsed = time.perf_counter() - now
            per_pass = elapsed / batch
            batch = max(1, int(BATCH_SECONDS / max(per_pass, 1e-6)))
            if (first + done) % PASS_BLOCK == 0:
                on_block(block_start, first + done - block_start, self.take_block())
                block_start = first + done
            if on_batch is not None:
                on_batch(done, time.perf_counter() - start)
        if first + done > block_start:
            on_block(block_start, first + done - block_start, self.take_block())
        self.pass_seconds = per_pass
        return done


@quiet_warp()
def render_prepared(
    prepared: PreparedScene,
    settings: RenderSettings,
    camera: Camera | None = None,
    stop: threading.Event | None = None,
) -> RenderResult:
    """Render passes of one sample per pixel until ``settings.spp`` or ``settings.time_limit`` is reached.

    ``stop``: when it is set (a signal handler does that on Ctrl-C) the passes in flight finish and the
    image of the passes done so far is returned with ``interrupted`` True.
    """
    runner = PassRunner(prepared, settings, camera)
    total = np.zeros((settings.height, settings.width, 3), dtype=np.float64)
    adaptive = runner.adaptive
    converged = threading.Event()  # adaptive sampling: no pixel is left to sample

    def add_block(first: int, passes: int, block: np.ndarray) -> None:
        total[...] += block  # in block order, as the cluster client adds its workers' blocks
        if adaptive is not None:
            adaptive.add_passes(passes)
            if not runner.retire_converged(total):
                converged.set()

    target = settings.spp
    width, height = settings.width, settings.height
    progress = Progress(target, enabled=settings.progress, unit_scale=width * height, time_limit=settings.time_limit)
    start = time.perf_counter()
    deadline = None if settings.time_limit is None else start + settings.time_limit
    try:
        done = runner.run_blocks(0, target, deadline=deadline, stop=_Either(stop, converged), on_batch=progress.update,
                                 on_block=add_block)  # fmt: skip
    finally:
        runner.close()
        progress.close()
    seconds = time.perf_counter() - start
    counts = None if adaptive is None else adaptive.counts
    image = mean_image(total, done) if counts is None else (total / np.maximum(counts, 1)[..., None]).astype(np.float32)
    bad = runner.nonfinite_count()
    warnings = list(prepared.warnings)
    if bad:
        warnings.append(nonfinite_warning(bad))
    interrupted = stop is not None and stop.is_set() and (target is None or done < target)
    result = RenderResult(image, done, seconds, runner.threads, prepared.device, bad, warnings, interrupted)
    result.aovs = runner.films.finish(done, image, counts)
    result.pixel_samples = counts
    return result


class _Either:
    """Set when either event is (``a`` may be None): the pass loop's stop, a Ctrl-C or adaptive convergence."""

    def __init__(self, a: threading.Event | None, b: threading.Event):
        self.a, self.b = a, b

    def is_set(self) -> bool:
        return self.b.is_set() or (self.a is not None and self.a.is_set())


def mean_image(total: np.ndarray, passes: int) -> np.ndarray:
    """The float32 image of a float64 sum of ``passes`` passes (the local render's and the cluster's)."""
    return (total / max(passes, 1)).astype(np.float32)


def nonfinite_warning(count: int) -> str:
    return f"{count} path samples were not finite and were dropped (a bug: please report it)"


@dataclass
class PassBlocks:
    """What ``render_pass_blocks`` returns: the float32 sum of each block of passes it rendered."""

    blocks: list[tuple[int, int, np.ndarray]]  # (first pass, passes, (H, W, 3) float32 sum), in pass order
    nonfinite_samples: int
    seconds: float
    pass_seconds: float | None  # the last batch's seconds per pass (an estimate for the next call)
    threads: int

    @property
    def passes(self) -> int:
        return sum(n for _, n, _ in self.blocks)


@quiet_warp()
def render_pass_blocks(
    prepared: PreparedScene,
    settings: RenderSettings,
    first: int,
    count: int,
    *,
    camera: Camera | None = None,
    deadline: float | None = None,
    pass_seconds: float | None = None,
) -> PassBlocks:
    """Render passes ``first`` .. ``first + count - 1`` with the seeds a local render gives them, and return
    each block's raw float32 sum (``first`` starts a block: a multiple of PASS_BLOCK). ``deadline`` (a
    ``time.perf_counter()`` value) ends the range early, before a pass that would not fit (none at all when
    ``pass_seconds``, the estimate of one pass, does not fit). ``settings.spp``/``time_limit`` are ignored."""
    if first < 0 or first % PASS_BLOCK or count < 1:
        raise ValueError(f"a pass range starts at a multiple of {PASS_BLOCK} and is not empty, got {first}, {count}")
    runner = PassRunner(prepared, replace(settings, spp=count, time_limit=None, progress=False), camera)
    blocks: list[tuple[int, int, np.ndarray]] = []
    start = time.perf_counter()
    try:
        runner.run_blocks(first, count, deadline=deadline, pass_seconds=pass_seconds,
                          on_block=lambda *block: blocks.append(block))  # fmt: skip
    finally:
        runner.close()
    seconds = time.perf_counter() - start
    return PassBlocks(blocks, runner.nonfinite_count(), seconds, runner.pass_seconds, runner.threads)


# Arbitrary output variables: the first visible surface's base colour, camera-facing shading normal and depth
# along the view axis (averaged over the pixel's samples), the samples per pixel, and the variance of the
# pixel's mean estimate (per channel, from the sum of squared path samples).
AOV_NAMES = ("albedo", "normal", "depth", "samples", "variance")
KERNEL_AOVS = frozenset(("albedo", "normal", "depth", "variance"))  # "samples" needs no kernel code


class AovFilms:
    """The device films of the AOVs a render asked for (1 x 1 stand-ins for the others) and their averages."""

    def __init__(self, aovs, width: int, height: int, device, squares: bool = False):
        """``squares``: sum the squared samples even without the variance AOV (adaptive sampling needs them)."""
        self.aovs = tuple(aovs)
        size = (height, width)
        stand_in = (1, 1)

        def film(name, dtype, wanted=False):
            return wp.zeros(size if wanted or name in self.aovs else stand_in, dtype=dtype, device=device)

        self.albedo = film("albedo", wp.vec3)
        self.normal = film("normal", wp.vec3)
        self.depth = film("depth", wp.vec2)
        self.squares = film("variance", wp.vec3, squares)

    def attach(self, frame) -> None:
        frame.aov_albedo, frame.aov_normal, frame.aov_depth, frame.accum_sq = (
            self.albedo, self.normal, self.depth, self.squares
        )  # fmt: skip

    def finish(self, done: int, mean: np.ndarray, counts: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """The averaged AOVs of ``done`` passes; ``counts``: each pixel's own sample count (adaptive sampling)."""
        n = max(done, 1) if counts is None else np.maximum(counts, 1).astype(np.float64)[..., None]
        out: dict[str, np.ndarray] = {}
        if "albedo" in self.aovs:
            out["albedo"] = (self.albedo.numpy() / n).astype(np.float32)
        if "normal" in self.aovs:
            nrm = self.normal.numpy().astype(np.float64)
            length = np.linalg.norm(nrm, axis=2, keepdims=True)
            out["normal"] = np.divide(nrm, length, out=np.zeros_like(nrm), where=length > 0).astype(np.float32)
        if "depth" in self.aovs:
            d = self.depth.numpy().astype(np.float64)
            hit = d[..., 1] > 0
            out["depth"] = np.where(hit, d[..., 0] / np.where(hit, d[..., 1], 1.0), np.inf).astype(np.float32)
        if "samples" in self.aovs:
            taken = np.full(mean.shape[:2], float(done)) if counts is None else counts
            out["samples"] = taken.astype(np.float32)
        if "variance" in self.aovs:
            # sample variance s^2 = (sum x^2 - n mean^2) / (n - 1); the mean's variance is s^2 / n
            sq = self.squares.numpy().astype(np.float64)
            m = mean.astype(np.float64)
            s2 = np.maximum(sq - n * m * m, 0.0) / np.maximum(n - 1, 1)
            if counts is None:
                var = s2 / n if done > 1 else np.full_like(m, np.inf)
            else:
                var = np.where(n > 1, s2 / n, np.inf)
            out["variance"] = var.astype(np.float32)
        return out


def render_scene(
    scene: Scene,
    *,
    spp: int | None = 64,
    time_limit: float | None = None,
    width: int = DEFAULT_WIDTH,
    height: int = DEFAULT_HEIGHT,
    max_depth: int = DEFAULT_MAX_DEPTH,
    seed: int = 0,
    device: str = "cpu",
    threads: int | None = None,
    progress: bool = False,
    strategy: str = "mis",
    env_sampling: str = "importance",
    sampler: str = DEFAULT_SAMPLER,
    aovs: tuple[str, ...] = (),
    noise_threshold: float | None = None,
    adaptive_min_spp: int = DEFAULT_MIN_SPP,
    light_samples: int = 1,
    specular_guides: bool = False,
) -> RenderResult:
    """Render a ``Scene`` once (upload, compile, passes); ``warp_ibl.render`` is the USD-facing wrapper.
    ``noise_threshold``: adaptive sampling (``renderer.adaptive``), ``spp`` then being a pixel's most.

    ``strategy`` ("mis", "nee", "bsdf"), ``env_sampling`` ("importance", "uniform") and ``sampler``
    ("independent", "sobol") pick the integrator variant (see warp_ibl.renderer.integrator); ``light_samples``
    NEE samples at the first hit; ``specular_guides``: the albedo and normal AOVs through mirrors and glass.
    """
    if not isinstance(scene, Scene):
        raise TypeError(f"render_scene takes a warp_ibl.scene.Scene, got {type(scene).__name__}")
    settings = RenderSettings(
        width=width, height=height, spp=spp, time_limit=time_limit, max_depth=max_depth, seed=seed, threads=threads,
        progress=progress, strategy=strategy, env_sampling=env_sampling, sampler=sampler, aovs=tuple(aovs),
        noise_threshold=noise_threshold, adaptive_min_spp=adaptive_min_spp, light_samples=light_samples,
        specular_guides=specular_guides,
    )  # fmt: skip
    settings.validate()  # before the upload: a bad setting costs nothing
    check_film_memory(width, height)
    return render_prepared(PreparedScene(scene, device), settings)


def coverage_mask(scene: Scene, width: int, height: int, device: str = "cpu") -> np.ndarray:
    """First-hit mask (True where the camera ray through the pixel centre hits geometry)."""
    return PreparedScene(scene, device).coverage(width, height)
