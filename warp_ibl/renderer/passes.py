"""Progressive rendering: scene upload, the pass loop over worker threads, and the public ``render``.

Each pass adds one jittered sample per pixel to the film. On the CPU one Warp launch runs on one
thread (and releases the GIL), so a pass is split over ``threads`` workers that each launch every
``threads``-th row: interleaved rows balance cheap sky pixels against expensive geometry. On CUDA one
launch covers the image.
"""

from __future__ import annotations

import os
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace

import numpy as np
import warp as wp

from ..lights.envmap import LIGHT_POOL_SIZE, fill_light_pool
from ..runtime import quiet_warp
from ..scene.description import Camera, Scene
from .camera import film_window
from .progress import Progress

DEFAULT_WIDTH = 512
DEFAULT_HEIGHT = 512
DEFAULT_MAX_DEPTH = 8
SDF_CONE_FRACTION = 0.25  # sphere-tracing hit epsilon, as a fraction of the pixel footprint


@dataclass(kw_only=True)
class RenderSettings:
    width: int = DEFAULT_WIDTH
    height: int = DEFAULT_HEIGHT
    spp: int | None = 64
    time_limit: float | None = None  # seconds; when set, render passes until the next would not fit
    max_depth: int = DEFAULT_MAX_DEPTH
    seed: int = 0
    threads: int | None = None  # CPU worker threads; default os.cpu_count() (the device is the PreparedScene's)
    progress: bool = False
    strategy: str = "mis"  # light-transport variant, see warp_ibl.renderer.integrator.Features
    env_sampling: str = "importance"
    sampler: str = "independent"


@dataclass
class RenderResult:
    image: np.ndarray  # (H, W, 3) float32, linear radiance
    spp: int
    seconds: float
    threads: int
    device: str
    nonfinite_samples: int
    warnings: list[str] = field(default_factory=list)

    @property
    def paths_per_second(self) -> float:
        h, w = self.image.shape[:2]
        return w * h * self.spp / max(self.seconds, 1e-9)


# Mixed into the light pool's seed so its random stream differs from the paths' (seeded _hash32(seed, pass)).
POOL_STREAM = 0x9E3779B9
# The light pool is used when each thread traces at least this many pixels per pass. Filling it costs
# LIGHT_POOL_SIZE env samples; each pick saves ~0.85 of one (bench_components), and a pass makes ~1.3 NEE
# picks per pixel on the race scene, so at twice the pool size the fill costs under half what it saves.
POOL_MIN_PIXELS_PER_THREAD = 2 * LIGHT_POOL_SIZE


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


def camera_data(camera: Camera, width: int, height: int):
    from .integrator import CameraData

    win = film_window(camera, width, height)
    m = np.asarray(camera.world_from_camera, dtype=np.float64)
    rot = m[:3, :3]
    cam = CameraData()
    cam.origin = wp.vec3(*m[:3, 3].astype(np.float32))
    cam.world_from_camera = wp.mat33(*rot.astype(np.float32).ravel())
    cam.window_min = wp.vec2(win.left, win.bottom)
    cam.window_size = wp.vec2(win.right - win.left, win.top - win.bottom)
    # SDF hit tolerance per unit distance: a quarter of a pixel's footprint (a full pixel would fatten
    # silhouettes by up to a pixel), scaled by the camera's scale (if any).
    scale = float(np.cbrt(abs(np.linalg.det(rot)))) or 1.0
    cam.pixel_cone = float(SDF_CONE_FRACTION * (win.top - win.bottom) / height / scale)
    return cam


class PreparedScene:
    """A scene uploaded to one device, with its kernels compiled. Reused across renders."""

    @quiet_warp()
    def __init__(self, scene: Scene, device: str = "cpu"):
        from ..geometry.meshes import MeshesData, build_meshes
        from ..geometry.shapes import ShapesData, shape_kinds, upload_shapes
        from ..lights.default_env import make_default_environment
        from ..lights.envmap import build_env_tables, upload_env
        from ..materials.preview_surface import build_material_array
        from ..materials.textures import upload_textures
        from .framing import default_camera
        from .integrator import Features

        self.scene = scene
        self.device = device
        self.warnings = list(scene.warnings)
        environment = scene.environment or make_default_environment()
        tables = build_env_tables(environment)
        self.warnings += tables.warnings
        self.env = upload_env(tables, device)
        self._no_pool = wp.zeros(2, dtype=wp.vec4, device=device)  # the pool argument when NEE samples directly
        self.materials = build_material_array(scene.materials, device)
        self.textures = upload_textures(scene.textures, device)

        self.shapes = upload_shapes(scene.shapes, device) if scene.shapes else ShapesData()
        mesh_geometry = build_meshes(scene, device) if scene.instances else None
        self.mesh_geometry = mesh_geometry
        self.meshes = mesh_geometry.data if mesh_geometry else MeshesData()
        sdf_geometry = None
        if scene.sdf_solids:
            from ..geometry.sdf import make_sdf_geometry

            sdf_geometry = make_sdf_geometry(scene.sdf_solids, device)
        self.sdf_geometry = sdf_geometry
        if sdf_geometry is not None:
            self.sdf = sdf_geometry.data
        else:
            from .integrator import NoSdfData

            self.sdf = NoSdfData()

        boxes = [g.bounds for g in (mesh_geometry, sdf_geometry) if g is not None]
        self.camera = scene.camera or default_camera(scene, boxes)
        self.features = Features(
            shape_kinds=shape_kinds(scene.shapes),
            has_textures=bool(scene.textures),
            sdf_key=sdf_geometry.key if sdf_geometry else None,
        )
        self._mesh_funcs = (mesh_geometry.intersect, mesh_geometry.occluded) if mesh_geometry else None

    def kernels(self, strategy: str = "mis", env_sampling: str = "importance", sampler: str = "independent"):
        """(trace, coverage) kernels for this scene and these integrator options (built once, then cached)."""
        from .integrator import make_trace_kernel

        features = replace(self.features, strategy=strategy, env_sampling=env_sampling, sampler=sampler)
        return make_trace_kernel(features, self._mesh_funcs, self.sdf_geometry)

    @quiet_warp()
    def compile(self, settings: RenderSettings | None = None) -> float:
        """Load the trace kernel's module on the main thread (workers must not compile). Returns seconds."""
        s = settings or RenderSettings()
        t0 = time.perf_counter()
        wp.load_module(self.kernels(s.strategy, s.env_sampling, s.sampler)[0].module, device=self.device)
        wp.load_module(fill_light_pool.module, device=self.device)
        return time.perf_counter() - t0

    def trace_inputs(
        self, cam, width, height, row_start, row_step, seed, sample_index, max_depth, accum, nonfinite, light_pool
    ):
        """The trace kernel's arguments; ``light_pool`` None makes NEE invert the CDFs itself."""
        pool = light_pool if light_pool is not None else self._no_pool
        return [
            cam, self.env, self.materials, self.textures, self.shapes, self.meshes, self.sdf,
            width, height, row_start, row_step, seed & 0x7FFFFFFF, _hash32(seed, sample_index), sample_index,
            max_depth, accum, nonfinite, pool, int(light_pool is not None),
        ]  # fmt: skip

    def coverage(self, width: int, height: int, camera: Camera | None = None) -> np.ndarray:
        cam = camera_data(camera or self.camera, width, height)
        mask = wp.zeros((height, width), dtype=wp.int32, device=self.device)
        wp.launch(
            self.kernels()[1], dim=(height, width),
            inputs=[cam, self.shapes, self.meshes, self.sdf, width, height, mask], device=self.device,
        )  # fmt: skip
        return mask.numpy().astype(bool)


@quiet_warp()
def render_prepared(prepared: PreparedScene, settings: RenderSettings, camera: Camera | None = None) -> RenderResult:
    """Render passes of one sample per pixel until ``settings.spp`` or ``settings.time_limit`` is reached."""
    width, height, device = settings.width, settings.height, prepared.device
    if width < 1 or height < 1:
        raise ValueError("width and height must be positive")
    if settings.spp is None and settings.time_limit is None:
        raise ValueError("give spp or time_limit")
    if settings.max_depth < 1:
        raise ValueError("max_depth must be at least 1")
    prepared.compile(settings)
    trace_kernel = prepared.kernels(settings.strategy, settings.env_sampling, settings.sampler)[0]
    cam = camera_data(camera or prepared.camera, width, height)
    accum = wp.zeros((height, width), dtype=wp.vec3, device=device)
    nonfinite = wp.zeros(1, dtype=int, device=device)

    is_cpu = wp.get_device(device).is_cpu
    threads = max(1, min(settings.threads or os.cpu_count() or 1, height)) if is_cpu else 1

    # NEE draws from a pool of environment samples made afresh each pass (see warp_ibl.lights.envmap).
    # Each thread fills its own copy with the same draws, so the image does not depend on the thread count.
    # A thread with few pixels per pass would spend more on filling it than it saves: it samples directly.
    uses_pool = (
        settings.env_sampling == "importance"
        and settings.strategy != "bsdf"
        and width * height >= threads * POOL_MIN_PIXELS_PER_THREAD
    )
    pools = [wp.empty(2 * LIGHT_POOL_SIZE, dtype=wp.vec4, device=device) if uses_pool else None for _ in range(threads)]

    def launch_rows(row_start: int, pass_index: int):
        rows = (height - row_start + threads - 1) // threads
        pool = pools[row_start]
        if pool is not None:
            pool_seed = _hash32(settings.seed, pass_index, POOL_STREAM)
            wp.launch(fill_light_pool, dim=LIGHT_POOL_SIZE, inputs=[prepared.env, pool_seed, pool], device=device)
        inputs = prepared.trace_inputs(
            cam, width, height, row_start, threads, settings.seed, pass_index, settings.max_depth, accum, nonfinite,
            pool,
        )  # fmt: skip
        wp.launch(trace_kernel, dim=(rows, width), inputs=inputs, device=device)

    def run_passes(first: int, count: int):
        if threads == 1:
            for s in range(first, first + count):
                launch_rows(0, s)
            wp.synchronize_device(device)
            return

        def worker(row_start):
            for s in range(first, first + count):
                launch_rows(row_start, s)

        list(pool.map(worker, range(threads)))

    target = settings.spp
    progress = Progress(target, enabled=settings.progress, unit_scale=width * height, time_limit=settings.time_limit)
    pool = ThreadPoolExecutor(max_workers=threads) if threads > 1 else None
    done = 0
    start = time.perf_counter()
    try:
        # Passes are grouped into batches of ~0.25 s so progress updates and time checks stay cheap.
        batch = 1
        while target is None or done < target:
            if target is not None:
                batch = min(batch, target - done)
            t0 = time.perf_counter()
            run_passes(done, batch)
            done += batch
            dt = time.perf_counter() - t0
            progress.update(done, time.perf_counter() - start)
            per_pass = dt / batch
            elapsed = time.perf_counter() - start
            if settings.time_limit is not None:
                remaining = settings.time_limit - elapsed
                if remaining < per_pass:
                    break
                batch = max(1, min(int(remaining / per_pass), int(0.25 / max(per_pass, 1e-6)) or 1))
            else:
                batch = max(1, int(0.25 / max(per_pass, 1e-6)))
    finally:
        if pool is not None:
            pool.shutdown()
        progress.close()
    seconds = time.perf_counter() - start
    image = accum.numpy() / max(done, 1)
    bad = int(nonfinite.numpy()[0])
    warnings = list(prepared.warnings)
    if bad:
        warnings.append(f"{bad} path samples were not finite and were dropped (a bug: please report it)")
    return RenderResult(image.astype(np.float32), done, seconds, threads, device, bad, warnings)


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
    sampler: str = "independent",
) -> RenderResult:
    """Render a ``Scene`` once (upload, compile, passes); ``warp_ibl.render`` is the USD-facing wrapper.

    ``strategy`` ("mis", "nee", "bsdf"), ``env_sampling`` ("importance", "uniform") and ``sampler``
    ("independent", "lowdiscrepancy") pick the integrator variant (see warp_ibl.renderer.integrator).
    """
    if not isinstance(scene, Scene):
        raise TypeError(f"render_scene takes a warp_ibl.scene.Scene, got {type(scene).__name__}")
    prepared = PreparedScene(scene, device)
    settings = RenderSettings(
        width=width, height=height, spp=spp, time_limit=time_limit, max_depth=max_depth, seed=seed, threads=threads,
        progress=progress, strategy=strategy, env_sampling=env_sampling, sampler=sampler,
    )  # fmt: skip
    return render_prepared(prepared, settings)


def coverage_mask(scene: Scene, width: int, height: int, device: str = "cpu") -> np.ndarray:
    """First-hit mask (True where the camera ray through the pixel centre hits geometry)."""
    return PreparedScene(scene, device).coverage(width, height)
