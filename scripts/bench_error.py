"""Speed against error: warp_ibl (and Mitsuba 3) on a suite of scenes, against converged references.

    python scripts/bench_error.py [--quick] [--out DIR] [--no-mitsuba] [--scenes race furnace ...]
                                  [--refresh-refs] [--skip-chi2]

For each scene and each renderer/configuration the image is rendered for a series of wall-clock
budgets (full: 1, 2, 5, 10, 20 s at 256x256; --quick: 0.25 and 1 s at 96x96) and compared with a
converged reference rendered by the same renderer at high spp:

- relMSE = mean over pixels and channels of (x - ref)^2 / (ref^2 + 0.01); also with the 0.1% of
  pixels with the largest error left out ("trimmed"), so one firefly does not decide it. The
  reference's own noise inflates relMSE by its variance; the reference is rendered as two independent
  halves, whose difference estimates that variance (the "floor", reported; "relMSE - floor" as well).
- FLIP (the flip-evaluator package, LDR mode) on tone-mapped images: x / (1 + x) per channel, then the
  sRGB curve, the same for the test and the reference image.

Outputs (full run; --quick writes to .bench_cache/quick/ unless --out is given, never to the committed docs):
``docs/bench/bench_full.json`` (every figure), ``docs/benchmarks.md`` (tables), ``docs/bench_error_time.png``
and ``docs/bench_error_spp.png`` (log-log, one line per renderer/configuration). References are cached in
``.bench_cache/`` keyed by scene content, warp_ibl's code and the settings (sha1); delete it or pass
--refresh-refs to re-render.

Mitsuba 3 (optional ``bench`` extra) renders the scenes it can express (race, Teapot, furnace), converted
from the same loaded Scene by warp_ibl/testing/mitsuba_scene.py, against its own reference at equal wall time.
Three scenes both express exactly (a white mirror ball, a white rough-metal ball, a glass ball under
forest.exr) are also rendered converged by both, and their difference is compared with the noise.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

from warp_ibl.renderer.camera import camera_from_fov  # noqa: E402
from warp_ibl.renderer.passes import PreparedScene, RenderSettings, render_prepared  # noqa: E402
from warp_ibl.scene.description import Environment, Material, Scene, Shape  # noqa: E402

SHARED = ROOT.parent / "shared"
CACHE = ROOT / ".bench_cache"
EPS = 0.01  # relMSE denominator offset: (x - ref)^2 / (ref^2 + EPS)
TRIM = 0.001  # fraction of pixels (largest error) left out of the trimmed relMSE
MAX_DEPTH = 8
REF_SEEDS = (1_000_001, 2_000_003)

MODES = {
    "full": dict(
        ref_cap_s=90.0,
        size=256,
        times=[1.0, 2.0, 5.0, 10.0, 20.0],
        ref_spp=4096,
        cross_size=128,
        cross_spp=2048,
        chi2_n=200_000,
        table_times=[1.0, 5.0, 20.0],
    ),
    "quick": dict(
        ref_cap_s=6.0,
        size=96,
        times=[0.25, 1.0],
        ref_spp=256,
        cross_size=48,
        cross_spp=256,
        chi2_n=40_000,
        table_times=[0.25, 1.0],
    ),
}

DEFAULT_CONFIG = {"strategy": "mis", "env_sampling": "importance", "sampler": "sobol"}
EXTRA_CONFIGS = [
    {"strategy": "nee"},
    {"strategy": "bsdf"},
    {"env_sampling": "uniform"},
    {"sampler": "independent"},
]


STATIC_NOTES = [
    "References are rendered by this script with the same renderer (warp_ibl or Mitsuba) as two independent halves "
    "of up to ref_spp/2 samples each, a half stopping early at the time cap; the References table gives the spp "
    "reached and the time taken. They are cached in .bench_cache/ (never committed) under a sha1 of the scene "
    "files' content, warp_ibl's source and the settings; `--refresh-refs` re-renders them.",
    "Mitsuba sees the same loaded Scene (warp_ibl/testing/mitsuba_scene.py): camera, dome orientation, spheres and "
    "meshes "
    "convert exactly; the lat-long map is resampled 2x onto Mitsuba's grid (it interpolates bilinearly, warp_ibl "
    "takes the nearest texel). Materials: Lambert -> diffuse and glass -> dielectric are exact; metals use a "
    "constant Fresnel = base colour in Mitsuba (warp_ibl: Schlick) and separable Smith G (warp_ibl: "
    "height-correlated); the coated diffuse of the Teapot's ceramic is approximated by roughplastic. Each renderer "
    "is measured against its own reference, so these differences do not enter either renderer's error.",
    "Mitsuba at equal time: each budget is rendered in chunks of about a sixth of the budget (one mi.render "
    "call each, sized from the measured speed) while the next chunk fits; the seconds column is what it really "
    "took. Mitsuba's JIT compile and warp_ibl's kernel compile are both outside the clock.",
    "warp_ibl renders progressively with `RenderSettings.time_limit` (it stops before a pass that would not fit).",
]


def config_name(cfg: dict) -> str:
    full = {**DEFAULT_CONFIG, **cfg}
    parts = [full["strategy"]]
    if full["env_sampling"] != "importance":
        parts.append("env-" + full["env_sampling"])
    if full["sampler"] != DEFAULT_CONFIG["sampler"]:
        parts.append(full["sampler"])
    return "warp_ibl " + "+".join(parts)


# --- the suite ------------------------------------------------------------------------------------


def lambert(albedo) -> Material:
    return Material(diffuse_color=tuple(albedo), use_specular_workflow=True, specular_color=(0, 0, 0), roughness=1.0)


def translate(x, y, z):
    m = np.eye(4)
    m[:3, 3] = (x, y, z)
    return m


FURNACE_L = 0.75


def furnace_scene() -> Scene:
    """Lossless materials (albedo-1 Lambert, white mirror, clear glass) in a constant sky: every pixel = L."""
    return Scene(
        camera=camera_from_fov((0, 0.3, 6), (0, 0, 0), 45.0),
        environment=Environment(image=np.full((16, 32, 3), FURNACE_L, np.float32), name="constant"),
        materials=[
            lambert((1, 1, 1)),
            Material(diffuse_color=(1, 1, 1), metallic=1.0, roughness=0.0),
            Material(transmission=1.0, roughness=0.0, ior=1.5),
        ],
        shapes=[
            Shape(kind="sphere", radius=0.9, material=k, world_from_object=translate(1.9 * (k - 1), 0, 0))
            for k in range(3)
        ],
        source="furnace",
    )


SUN_LUX = 3.0  # the race scene's distant sun: illuminance on a surface facing it (normalized)
GRID_LIGHTS = 10  # the many-lights scene: GRID_LIGHTS x GRID_LIGHTS small sphere lights


def _race() -> Scene:
    from warp_ibl.usd.loader import load_scene

    return load_scene(ROOT / "usd_scenes" / "race.usda")


def race_sun_scene() -> Scene:
    """The race scene lit by a distant sun of the real sun's size (0.53 degrees) and no environment."""
    from warp_ibl.scene.description import Light

    scene = _race()
    scene.environment = None
    tilt = np.eye(4)
    c, s = np.cos(np.radians(-55.0)), np.sin(np.radians(-55.0))  # local -Z tilted 35 degrees above the horizon
    tilt[1, 1], tilt[1, 2], tilt[2, 1], tilt[2, 2] = c, -s, s, c
    scene.lights = [Light(kind="distant", world_from_light=tilt, radiance=(SUN_LUX,) * 3, angle=0.53, normalize=True,
                          name="sun")]  # fmt: skip
    return scene


def many_lights_scene() -> Scene:
    """The race scene under its environment plus a grid of 100 small sphere lights above it."""
    from warp_ibl.scene.description import Light

    scene = _race()
    lo, hi = -3.0, 3.0
    for i in range(GRID_LIGHTS):
        for j in range(GRID_LIGHTS):
            x = lo + (hi - lo) * (i + 0.5) / GRID_LIGHTS
            z = lo + (hi - lo) * (j + 0.5) / GRID_LIGHTS
            scene.lights.append(Light(kind="sphere", world_from_light=translate(x, 2.5, z), radius=0.04,
                                      radiance=(40.0, 30.0, 20.0), name=f"lamp_{i}_{j}"))  # fmt: skip
    return scene


def usd_scene(path: Path, hdri: str | None = None):
    def build() -> Scene:
        from warp_ibl.usd.loader import load_scene

        scene = load_scene(path)
        if hdri:
            from warp_ibl.lights.default_env import load_environment

            scene.environment = load_environment(SHARED / "hdri" / hdri)
        return scene

    return build


@dataclass
class BenchScene:
    name: str
    build: object  # () -> Scene
    files: list[Path]  # content hashed into the reference key
    mitsuba: bool = False
    analytic: float | None = None  # constant reference value (furnace)
    configs: list[dict] = field(default_factory=list)
    note: str = ""
    ref_cap_s: float | None = None  # per-half time cap of the full run's reference (default: the mode's)


def suite() -> list[BenchScene]:
    teapot = SHARED / "usd_assets" / "Teapot" / "Teapot.usd"
    shader_ball = SHARED / "usd_assets" / "StandardShaderBall" / "standard_shader_ball_scene.usda"
    scenes = [
        BenchScene(
            "race",
            usd_scene(ROOT / "usd_scenes" / "race.usda"),
            [ROOT / "usd_scenes" / "race.usda", SHARED / "hdri" / "forest.exr"],
            mitsuba=True,
            configs=EXTRA_CONFIGS,
            ref_cap_s=240.0,  # the headline scene gets the most converged reference
        ),
        BenchScene(  # meshes, spheres, glass, metals and a coated floor: all of it converts to Mitsuba
            "default",
            usd_scene(ROOT / "usd_scenes" / "default.usda"),
            [ROOT / "usd_scenes" / "default.usda"],
            mitsuba=True,
        ),
        BenchScene(
            "seed_csg", usd_scene(ROOT / "usd_scenes" / "seed_csg.usda"), [ROOT / "usd_scenes" / "seed_csg.usda"]
        ),
        BenchScene(
            "seed_curve", usd_scene(ROOT / "usd_scenes" / "seed_curve.usda"), [ROOT / "usd_scenes" / "seed_curve.usda"]
        ),
        BenchScene(
            "teapot_studio", usd_scene(teapot, "studio.exr"), [teapot, SHARED / "hdri" / "studio.exr"], mitsuba=True
        ),
        BenchScene(
            "teapot_city",
            usd_scene(teapot, "city.exr"),
            [teapot, SHARED / "hdri" / "city.exr"],
            mitsuba=True,
            configs=[{"strategy": "bsdf"}, {"env_sampling": "uniform"}],
            note="tiny sun ~3e4 x the mean",
        ),
        BenchScene("furnace", furnace_scene, [], mitsuba=True, analytic=FURNACE_L, note="analytic: every pixel 0.75"),
        BenchScene(
            "race_sun",
            race_sun_scene,
            [ROOT / "usd_scenes" / "race.usda"],
            mitsuba=True,
            note="distant sun (0.53 deg, 3 lux), no environment",
        ),
        BenchScene(
            "lights_100",
            many_lights_scene,
            [ROOT / "usd_scenes" / "race.usda", SHARED / "hdri" / "forest.exr"],
            mitsuba=True,
            note="100 small sphere lights + the environment",
        ),
        BenchScene(
            "shader_ball",
            usd_scene(shader_ball),
            [shader_ball],
            mitsuba=True,
            note="StandardShaderBall: a closed room lit by 5 RectLights",
        ),
    ]
    return scenes


# --- metrics --------------------------------------------------------------------------------------


def tonemap(img: np.ndarray) -> np.ndarray:
    """x / (1 + x) per channel, then the sRGB curve: LDR input for FLIP."""
    x = np.clip(np.nan_to_num(img, nan=0.0, posinf=1e6), 0.0, None)
    y = x / (1.0 + x)
    srgb = np.where(y <= 0.0031308, 12.92 * y, 1.055 * np.power(y, 1.0 / 2.4) - 0.055)
    return np.ascontiguousarray(np.clip(srgb, 0.0, 1.0).astype(np.float32))


def flip_error(img: np.ndarray, ref_tm: np.ndarray) -> float:
    try:
        import flip_evaluator as flip
    except ImportError:
        return float("nan")
    _, mean, _ = flip.evaluate(ref_tm, tonemap(img), "LDR", inputsRGB=True, applyMagma=False)
    return float(mean)


@dataclass
class Reference:
    image: np.ndarray
    variance: np.ndarray  # per pixel and channel: variance of the reference estimate
    spp: int
    seconds: float
    cached: bool = False
    tonemapped: np.ndarray | None = None

    def __post_init__(self):
        self.tonemapped = tonemap(self.image)

    @property
    def floor(self) -> float:
        return float((self.variance / (self.image**2 + EPS)).mean())


def error_metrics(img: np.ndarray, ref: Reference) -> dict:
    d = ((img.astype(np.float64) - ref.image) ** 2 / (ref.image.astype(np.float64) ** 2 + EPS)).mean(axis=2)
    rel = float(d.mean())
    flat = np.sort(d.ravel())
    keep = flat[: max(1, int(round(len(flat) * (1.0 - TRIM))))]
    return {
        "relmse": rel,
        "relmse_trimmed": float(keep.mean()),
        "relmse_minus_floor": rel - ref.floor,
        "flip": flip_error(img, ref.tonemapped),
    }


# --- references -----------------------------------------------------------------------------------


def file_digest(paths) -> str:
    h = hashlib.sha1()
    for p in paths:
        p = Path(p)
        h.update(str(p.name).encode())
        if p.is_file():
            h.update(hashlib.sha1(p.read_bytes()).digest())
    return h.hexdigest()


def package_digest() -> str:
    """sha1 of warp_ibl's Python sources: both renderers' references depend on them (warp_ibl renders its own, and
    Mitsuba's scene is converted from what warp_ibl's loader read), so a cached reference from other code is stale."""
    return file_digest(sorted((ROOT / "warp_ibl").rglob("*.py")))


def reference_key(scene_name: str, files, renderer: str, size: int, spp: int, cap: float, extra=None) -> str:
    """Cache key: the scene's files (content), warp_ibl's code, the renderer, resolution, spp, time cap and depth."""
    blob = json.dumps(
        {
            "cap_s": cap,
            "scene": scene_name,
            "files": file_digest(files),
            "code": package_digest(),
            "renderer": renderer,
            "size": size,
            "spp": spp,
            "max_depth": MAX_DEPTH,
            "eps": EPS,
            **(extra or {}),
        },
        sort_keys=True,
    )
    return f"{scene_name}-{renderer.replace(' ', '_')}-{hashlib.sha1(blob.encode()).hexdigest()[:16]}"


def cached_reference(key: str, render_half, spp: int, refresh: bool) -> Reference:
    """Two independent halves of spp/2 each; their mean is the reference, their difference its noise.

    ``render_half(spp, seed) -> (image, spp_done)``: a renderer may stop a half early at its time cap."""
    path = CACHE / f"{key}.npz"
    if path.is_file() and not refresh:
        z = np.load(path)
        return Reference(z["image"], z["variance"], int(z["spp"]), float(z["seconds"]), cached=True)
    t0 = time.perf_counter()
    halves = [render_half(spp // 2, seed) for seed in REF_SEEDS]
    seconds = time.perf_counter() - t0
    spp = sum(int(h[1]) for h in halves)
    a, b = (h[0].astype(np.float64) for h in halves)
    image = 0.5 * (a + b)
    variance = 0.25 * (a - b) ** 2  # E[(a - b)^2] = 2 var(half); var(mean) = var(half) / 2
    CACHE.mkdir(exist_ok=True)
    np.savez_compressed(
        path, image=image.astype(np.float32), variance=variance.astype(np.float32), spp=spp, seconds=seconds
    )
    return Reference(image.astype(np.float32), variance.astype(np.float32), spp, seconds)


def analytic_reference(value: float, size: int) -> Reference:
    return Reference(np.full((size, size, 3), value, np.float32), np.zeros((size, size, 3), np.float32), 0, 0.0)


# --- renderers ------------------------------------------------------------------------------------


def warp_settings(size, spp=None, time_limit=None, seed=0, cfg=None) -> RenderSettings:
    full = {**DEFAULT_CONFIG, **(cfg or {})}
    return RenderSettings(
        width=size, height=size, spp=spp, time_limit=time_limit, max_depth=MAX_DEPTH, seed=seed, **full
    )


def warp_half(prepared, size, spp, seed, cap) -> tuple[np.ndarray, int]:
    """Half a reference: spp samples per pixel, or fewer when the time cap (seconds) comes first."""
    res = render_prepared(prepared, warp_settings(size, spp=spp, time_limit=cap, seed=seed))
    return res.image, res.spp


def mitsuba_half(conv, spp, seed, cap) -> tuple[np.ndarray, int]:
    """Half a Mitsuba reference in chunks of 32 spp until spp or the time cap."""
    from warp_ibl.testing.mitsuba_scene import render_mitsuba

    acc, done, t0, k = None, 0, time.perf_counter(), 0
    while done < spp and (cap is None or time.perf_counter() - t0 < cap):
        n = min(32, spp - done)
        img, _ = render_mitsuba(conv, n, seed=seed * 7919 + k, chunk=n)
        acc = img.astype(np.float64) * n if acc is None else acc + img * n
        done += n
        k += 1
    return (acc / done).astype(np.float32), done


def log(msg: str):
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


def run_warp_line(prepared, size, times, ref, cfg, seed_base) -> list[dict]:
    prepared.compile(warp_settings(size, spp=1, cfg=cfg))
    render_prepared(prepared, warp_settings(16, spp=1, cfg=cfg))  # warm-up: caches, thread pool
    out = []
    for k, t in enumerate(times):
        res = render_prepared(prepared, warp_settings(size, time_limit=t, seed=seed_base + k, cfg=cfg))
        m = error_metrics(res.image, ref)
        out.append(
            {"budget_s": t, "seconds": res.seconds, "spp": res.spp, "mpaths_per_s": res.paths_per_second / 1e6, **m}
        )
    return out


DENOISED = "warp_ibl mis + OIDN (biased)"


def run_denoised_line(prepared, size, times, ref, seed_base) -> list[dict]:
    """The default configuration with its albedo and normal AOVs, denoised by Open Image Denoise after each
    budget; the reported seconds include the denoise step. Biased: reported apart from the unbiased lines."""
    from warp_ibl.denoise import denoise_render

    aovs = {"aovs": ("albedo", "normal")}
    prepared.compile(warp_settings(size, spp=1, cfg=aovs))
    render_prepared(prepared, warp_settings(16, spp=1, cfg=aovs))
    out = []
    for k, t in enumerate(times):
        res = render_prepared(prepared, warp_settings(size, time_limit=t, seed=seed_base + k, cfg=aovs))
        t0 = time.perf_counter()
        image = denoise_render(res)[0]  # as --denoise does it (the auxiliaries' handling by spp)
        seconds = res.seconds + time.perf_counter() - t0
        m = error_metrics(image, ref)
        mpaths = res.spp * size * size / max(seconds, 1e-9) / 1e6
        out.append({"budget_s": t, "seconds": seconds, "spp": res.spp, "mpaths_per_s": mpaths, **m})
    return out


def run_mitsuba_line(conv, size, times, ref, seed_base) -> list[dict]:
    """Mitsuba at equal wall time: each budget renders chunks (about a sixth of the budget each, sized
    from the last measured speed) while the next chunk still fits, like warp_ibl's time_limit. The
    reported seconds and spp are the measured ones."""
    from warp_ibl.testing.mitsuba_scene import render_mitsuba

    render_mitsuba(conv, 1, seed=12345)  # JIT compile outside the clock
    t16 = min(render_mitsuba(conv, 16, seed=12346 + i)[1] for i in range(2))
    spp_per_s = 16.0 / max(t16, 1e-6)
    max_chunk = max(1, (4 << 20) // (size * size))  # ~4 M paths per mi.render call bounds memory
    out = []
    for k, t in enumerate(times):
        acc = np.zeros((size, size, 3), np.float64)
        done, calls = 0, 0
        t0 = time.perf_counter()
        while True:
            elapsed = time.perf_counter() - t0
            chunk = int(min(max_chunk, max(1, t * spp_per_s / 6.0), max(1, (t - elapsed) * spp_per_s)))
            if done > 0 and elapsed + chunk / spp_per_s > t:
                break
            t1 = time.perf_counter()
            img, _ = render_mitsuba(conv, chunk, seed=(seed_base + k) * 7919 + calls, chunk=chunk)
            spp_per_s = chunk / max(time.perf_counter() - t1, 1e-6)
            acc += img.astype(np.float64) * chunk
            done += chunk
            calls += 1
        seconds = time.perf_counter() - t0
        m = error_metrics((acc / done).astype(np.float32), ref)
        out.append(
            {"budget_s": t, "seconds": seconds, "spp": done, "mpaths_per_s": size * size * done / seconds / 1e6, **m}
        )
    return out


# --- cross-renderer comparison of converged images --------------------------------------------------


def cross_scenes() -> dict:
    forest = SHARED / "hdri" / "forest.exr"
    mats = {
        "mirror_ball": Material(diffuse_color=(1, 1, 1), metallic=1.0, roughness=0.0),
        "rough_metal_ball": Material(diffuse_color=(1, 1, 1), metallic=1.0, roughness=0.5),
        "glass_ball": Material(transmission=1.0, roughness=0.0, ior=1.5),
    }
    return {name: (mat, forest) for name, mat in mats.items()}


def run_cross(mode: dict, refresh: bool) -> list[dict]:
    from warp_ibl.lights.default_env import load_environment
    from warp_ibl.testing.mitsuba_scene import scene_to_mitsuba

    size, spp, cap = mode["cross_size"], mode["cross_spp"], mode["ref_cap_s"]
    out = []
    for name, (mat, hdri) in cross_scenes().items():
        if not hdri.is_file():
            continue
        scene = Scene(
            camera=camera_from_fov((0, 0.2, 3.2), (0, 0, 0), 45.0),
            environment=load_environment(hdri),
            materials=[mat],
            shapes=[Shape(kind="sphere", radius=1.0)],
        )
        prepared = PreparedScene(scene, "cpu")
        files = [hdri]
        extra = {"material": repr(mat)}
        wref = cached_reference(
            reference_key(name, files, "warp_ibl", size, spp, cap, extra),
            lambda n, seed, p=prepared, c=cap: warp_half(p, size, n, seed, c),
            spp,
            refresh,
        )
        conv = scene_to_mitsuba(scene, prepared.camera, size, size, max_depth=MAX_DEPTH, env_upsample=4)
        mref = cached_reference(
            reference_key(name, files, "mitsuba", size, spp, cap, {**extra, "upsample": 4}),
            lambda n, seed, c=conv: mitsuba_half(c, n, seed, cap),
            spp,
            refresh,
        )
        a, b = wref.image.astype(np.float64), mref.image.astype(np.float64)
        denom = 0.5 * (a + b)
        d_map = ((a - b) ** 2 / (denom**2 + EPS)).mean(axis=2)
        n_map = ((wref.variance + mref.variance) / (denom**2 + EPS)).mean(axis=2)
        diff, noise = float(d_map.mean()), float(n_map.mean())
        # The ball's own pixels (centre ray hits it): the directly seen sky differs at texel edges, where
        # Mitsuba's bilinear lookup of the resampled map still blends over a quarter texel.
        on_ball = prepared.coverage(size, size)
        ratio_ball = float(d_map[on_ball].mean() / max(n_map[on_ball].mean(), 1e-30))
        out.append(
            {
                "scene": name,
                "size": size,
                "spp": spp,
                "relmse_between": diff,
                "relmse_noise": noise,
                "ratio": diff / max(noise, 1e-30),
                "ratio_on_ball": ratio_ball,
                "mean_warp": float(a.mean()),
                "mean_mitsuba": float(b.mean()),
                "mean_rel_diff": float(a.mean() / max(b.mean(), 1e-30) - 1.0),
            }
        )
        log(
            f"cross {name}: relMSE between {diff:.3g}, noise {noise:.3g} (x{diff / max(noise, 1e-30):.2f}; "
            f"on the ball x{ratio_ball:.2f}), "
            f"means {a.mean():.4f} vs {b.mean():.4f}"
        )
    return out


# --- chi-square suite -------------------------------------------------------------------------------


def env_texel_chi2(dirs, pdf, shape, n_requested, sub=2, min_expected=5.0):
    """Chi-square of environment samples on the map's own texel grid, each texel split into sub x sub
    cells of equal solid angle (uniform in phi and in cos theta between the row's edges).

    The environment pdf is constant per texel, so expected counts are exact (n * pdf * solid angle):
    the (phi, cos theta) cells of warp_ibl/testing/chi2.py do not line up with lat-long rows and their midpoint
    rule is off by more than the noise next to a bright texel. USD convention, identity dome."""
    from scipy import stats

    from warp_ibl.testing.chi2 import Chi2Result

    h, w = shape
    d = np.asarray(dirs, np.float64)
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    u = (0.5 - np.arctan2(d[:, 0], d[:, 2]) / (2.0 * np.pi)) % 1.0
    cos_t = np.clip(d[:, 1], -1.0, 1.0)
    row = np.minimum((np.arccos(cos_t) / np.pi * h).astype(np.int64), h - 1)
    col = np.minimum((u * w).astype(np.int64), w - 1)
    edges = np.cos(np.pi * np.arange(h + 1) / h)
    t = (edges[row] - cos_t) / (edges[row] - edges[row + 1])  # 0 at the row's top edge, 1 at its bottom
    sr = np.minimum((t * sub).astype(np.int64), sub - 1)
    sc = np.minimum(((u * w - col) * sub).astype(np.int64), sub - 1)
    observed = np.zeros((h, w, sub, sub))
    np.add.at(observed, (row, col, sr, sc), 1.0)
    # Texel centres (in solid angle) and exact solid angles.
    cos_c = 0.5 * (edges[:-1] + edges[1:])
    sin_c = np.sqrt(np.maximum(0.0, 1.0 - cos_c**2))
    phi = (0.5 - (np.arange(w) + 0.5) / w) * 2.0 * np.pi  # atan2(x, z)
    centres = np.stack(
        [
            sin_c[:, None] * np.sin(phi)[None, :],
            np.broadcast_to(cos_c[:, None], (h, w)),
            sin_c[:, None] * np.cos(phi)[None, :],
        ],
        axis=-1,
    ).reshape(-1, 3)
    d_omega = (2.0 * np.pi / w) * (edges[:-1] - edges[1:])
    mass = np.asarray(pdf(centres), np.float64).reshape(h, w) * d_omega[:, None]
    expected = np.repeat(np.repeat(mass[:, :, None, None], sub, axis=2), sub, axis=3) * n_requested / sub**2
    obs, exp = observed.ravel(), expected.ravel()
    small = exp < min_expected
    if observed.ravel()[exp <= 0.0].sum() > 0:
        return Chi2Result(0.0, np.inf, 0, float(mass.sum()), len(d) / n_requested, "samples where the pdf is 0")
    obs = np.append(obs[~small], obs[small].sum())
    exp = np.append(exp[~small], exp[small].sum())
    keep = exp > 0
    stat = float(((obs[keep] - exp[keep]) ** 2 / exp[keep]).sum())
    dof = max(int(keep.sum()) - 1, 1)
    p = float(stats.chi2.sf(stat, dof))
    return Chi2Result(p, stat, dof, float(mass.sum()), len(d) / n_requested, f"chi2={stat:.1f} dof={dof} p={p:.3g}")


def run_chi2(n: int) -> list[dict]:

    from warp_ibl.lights.envmap import build_env_tables
    from warp_ibl.materials.bsdf import make_surface_params
    from warp_ibl.testing.bsdf_batch import pdf_batch, sample_batch
    from warp_ibl.testing.chi2 import chi2_directions, sidak_alpha
    from warp_ibl.testing.envmap_batch import env_pdf_numpy, sample_env

    rng = np.random.default_rng(7)
    cases = []

    def bsdf_case(label, s, theta_deg, inside=False):
        t = np.radians(theta_deg)
        wo = np.array([np.sin(t), 0.0, -np.cos(t) if inside else np.cos(t)])
        nrm = np.array([0.0, 0.0, 1.0])
        r = sample_batch(s, nrm, wo, rng.random((n, 3)))
        keep = r["valid"] & ~r["delta"]
        samples = r["wi"][keep]
        # sub 48: the midpoint rule must resolve a GGX peak of alpha 0.1 at grazing inside one 40 x 20 cell
        # (at sub 16 the pdf integral is 1.2% low there, enough to fail with 2e5 samples).
        res = chi2_directions(samples, lambda d: pdf_batch(s, nrm, wo, d), n, sub=48)
        cases.append((label, res))

    lam = make_surface_params(
        base_color=(0.8, 0.8, 0.8), alpha=1.0, specular_color=(0, 0, 0), use_specular_workflow=True
    )
    bsdf_case("cosine hemisphere (Lambert), wo 30 deg", lam, 30.0)
    for alpha in (0.1, 0.3, 0.7):
        for theta in (0.0, 60.0, 88.0):
            metal = make_surface_params(base_color=(1, 1, 1), metallic=1.0, alpha=alpha)
            bsdf_case(f"GGX VNDF conductor alpha {alpha}, wo {theta:g} deg", metal, theta)
    plastic = make_surface_params(base_color=(0.5, 0.3, 0.2), alpha=0.2)
    bsdf_case("coated diffuse alpha 0.2, wo 45 deg", plastic, 45.0)
    for alpha, theta, inside in ((0.3, 30.0, False), (0.3, 80.0, False), (0.5, 20.0, True), (0.2, 60.0, True)):
        glass = make_surface_params(alpha=alpha, ior=1.5, dielectric=True)
        where = "inside" if inside else "outside"
        bsdf_case(f"rough dielectric alpha {alpha}, wo {theta:g} deg {where}", glass, theta, inside)

    def env_case(label, image):
        tables = build_env_tables(Environment(image=np.asarray(image, np.float32), name=label))
        dirs, _, _ = sample_env(tables, rng.random((n, 2)))
        cases.append((label, env_texel_chi2(dirs, lambda d: env_pdf_numpy(tables, d), image.shape[:2], n)))

    env_case("env: constant", np.ones((32, 64, 3)))
    one = np.full((32, 64, 3), 0.01)
    one[10, 17] = 1000.0
    env_case("env: one bright texel (1e5 x background)", one)
    for name in ("city", "studio", "sunset"):
        path = SHARED / "hdri" / f"{name}.exr"
        if path.is_file():
            from warp_ibl.lights.default_env import load_environment

            img = np.nan_to_num(np.asarray(load_environment(path).image, np.float64), nan=0.0, posinf=0.0)
            img = np.maximum(img, 0.0)
            h, w = img.shape[:2]
            small = img[: h - h % 8, : w - w % 8].reshape(h // 8, 8, w // 8, 8, 3).mean(axis=(1, 3))
            env_case(f"env: {name}.exr (8x8 box-downsampled)", small)
    alpha = sidak_alpha(0.01, len(cases))
    return [
        {
            "case": label,
            "p_value": r.p_value,
            "statistic": r.statistic,
            "dof": r.dof,
            "pdf_integral": r.pdf_integral,
            "sample_fraction": r.sample_fraction,
            "alpha_sidak": alpha,
            "passed": r.passed(alpha),
        }
        for label, r in cases
    ]


# --- report ---------------------------------------------------------------------------------------


def machine_info(variant: str | None) -> dict:
    cpu = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import warp as wp

    info = {
        "cpu": cpu or platform.processor(),
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "warp": wp.__version__,
        "mitsuba_variant": variant,
        "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime()),
    }
    try:
        import mitsuba

        info["mitsuba"] = mitsuba.__version__
    except ImportError:
        pass
    return info


def fmt(x, digits=3) -> str:
    if x is None or (isinstance(x, float) and not np.isfinite(x)):
        return "-"
    return f"{x:.{digits}g}"


def nearest_step(steps: list[dict], budget: float) -> dict | None:
    for s in steps:
        if abs(s["budget_s"] - budget) < 1e-9:
            return s
    return None


# Where the other speed-vs-error tables are (this report renders each line once, so its ratios carry the drift).
EQUAL_TIME_POINTER = (
    "The paired equal-time comparison the issue tracker asks for (warp_ibl and Mitsuba renders alternated in one "
    "process, medians of 3 pairs, against Mitsuba's independent, stratified and multijitter samplers) is "
    "`scripts/bench_equal_time.py`, its tables in [bench/equal_time.md](bench/equal_time.md); this script's "
    "denoised lines (`--denoised`: race, default, seed_csg, Teapot) are in "
    "[denoise/benchmarks.md](denoise/benchmarks.md)."
)


def markdown(report: dict, mode_name: str, plot_names: tuple[str, str]) -> str:
    mode = report["mode"]
    info = report["machine"]
    lines = [
        "# Benchmarks: speed against error" if mode_name == "full" else "# Benchmarks (--quick run)",
        "",
        f"Generated by `python scripts/bench_error.py{' --quick' if mode_name == 'quick' else ''}` on "
        f"{info['date_utc']} UTC: {info['cpu']}, {info['cores']} cores, Warp {info['warp']} (CPU), "
        f"Mitsuba {info.get('mitsuba', '-')} `{info.get('mitsuba_variant') or 'not run'}`. "
        f"{mode['size']}x{mode['size']} pixels, max depth {MAX_DEPTH}, both renderers on all cores. "
        "Timings on this machine are noisy (+-25% run to run).",
        "",
        f"Error: relMSE = mean((x - ref)^2 / (ref^2 + {EPS})) over pixels and channels; *trimmed* leaves out the "
        f"{TRIM * 100:g}% of pixels with the largest error; FLIP is LDR-FLIP on x/(1+x)-tone-mapped sRGB images. "
        "Each renderer is compared with its own converged reference (see the references table); 'floor' is the "
        "reference's own noise (estimated from two independent halves), which adds to every relMSE below.",
        "",
        EQUAL_TIME_POINTER,
        "",
    ]
    # Headline: race at the table times.
    times = mode["table_times"]
    lines += [
        "## warp_ibl and Mitsuba 3 at equal time",
        "",
        "| scene | renderer | "
        + " | ".join(f"{t:g} s: spp / relMSE / relMSE - floor / trimmed / FLIP" for t in times)
        + " |",
        "|---|---|" + "---|" * len(times),
    ]
    for sc in report["scenes"]:
        for line in sc["lines"]:
            if not (line["renderer"] == "mitsuba" or line["config"] == config_name({})):
                continue
            if not any(x["renderer"] == "mitsuba" for x in sc["lines"]):
                continue
            cells = []
            for t in times:
                s = nearest_step(line["steps"], t)
                cells.append(
                    "-"
                    if s is None
                    else f"{s['spp']} / {fmt(s['relmse'])} / {fmt(s['relmse_minus_floor'])} / "
                    f"{fmt(s['relmse_trimmed'])} / {fmt(s['flip'])}"
                )
            lines.append(f"| {sc['name']} | {line['config']} | " + " | ".join(cells) + " |")
    lines += ["", f"![error against time]({plot_names[0]})", "", f"![error against spp]({plot_names[1]})", ""]

    # Every scene, every line.
    lines += [
        "## All scenes and configurations",
        "",
        "| scene | renderer / configuration | budget s | seconds | spp | M paths/s | relMSE | trimmed | "
        "relMSE - floor | FLIP |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for sc in report["scenes"]:
        for line in sc["lines"]:
            for s in line["steps"]:
                lines.append(
                    f"| {sc['name']} | {line['config']} | {s['budget_s']:g} | {s['seconds']:.2f} | {s['spp']} | "
                    f"{s['mpaths_per_s']:.2f} | {fmt(s['relmse'])} | {fmt(s['relmse_trimmed'])} | "
                    f"{fmt(s['relmse_minus_floor'])} | {fmt(s['flip'])} |"
                )
    # What each technique buys.
    lines += [
        "",
        "## What each technique buys (error at equal time, relative to MIS + importance sampling)",
        "",
        "| scene | configuration | budget s | relMSE | trimmed | relMSE / default's | trimmed / default's |",
        "|---|---|---|---|---|---|---|",
    ]
    for sc in report["scenes"]:
        warp_lines = [x for x in sc["lines"] if x["renderer"] == "warp_ibl"]
        if len(warp_lines) < 2:
            continue
        base = warp_lines[0]
        for line in warp_lines[1:]:
            for s in line["steps"]:
                b = nearest_step(base["steps"], s["budget_s"])
                if b is None or s["budget_s"] not in times:
                    continue
                lines.append(
                    f"| {sc['name']} | {line['config']} | {s['budget_s']:g} | {fmt(s['relmse'])} | "
                    f"{fmt(s['relmse_trimmed'])} | {fmt(s['relmse'] / max(b['relmse'], 1e-30), 2)} | "
                    f"{fmt(s['relmse_trimmed'] / max(b['relmse_trimmed'], 1e-30), 2)} |"
                )
    # References.
    lines += [
        "",
        "## References",
        "",
        "| scene | renderer | spp | seconds to render | floor (relMSE of the reference's own noise) | cached |",
        "|---|---|---|---|---|---|",
    ]
    for sc in report["scenes"]:
        for r in sc["references"]:
            lines.append(
                f"| {sc['name']} | {r['renderer']} | {r['spp'] or 'analytic'} | {r['seconds']:.1f} | "
                f"{fmt(r['floor'])} | {'yes' if r['cached'] else 'no'} |"
            )
    if report.get("cross"):
        lines += [
            "",
            "## Converged images compared across renderers",
            "",
            "Scenes both renderers express exactly (forest.exr, camera 3.2 units away, envmap resampled 4x for "
            "Mitsuba). A ratio near 1 means the images differ only by their noise. 'On the ball': pixels whose "
            "centre ray hits the ball; the directly seen sky differs at texel edges, where Mitsuba's bilinear "
            "lookup of the resampled map still blends over a quarter texel.",
            "",
            "| scene | size, spp (each) | relMSE between | relMSE expected from noise | ratio | ratio on the ball | "
            "mean warp_ibl | mean Mitsuba | mean difference |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for c in report["cross"]:
            lines.append(
                f"| {c['scene']} | {c['size']}^2, {c['spp']} | {fmt(c['relmse_between'])} | "
                f"{fmt(c['relmse_noise'])} | {c['ratio']:.2f} | {c['ratio_on_ball']:.2f} | {c['mean_warp']:.4f} | "
                f"{c['mean_mitsuba']:.4f} "
                f"| {c['mean_rel_diff'] * 100:+.2f}% |"
            )
    if report.get("chi2"):
        alpha = report["chi2"][0]["alpha_sidak"]
        lines += [
            "",
            "## Chi-square tests of the sampling routines",
            "",
            f"{mode['chi2_n']} samples per case, BSDFs binned on 40 x 20 (phi, cos theta) cells "
            "(warp_ibl/testing/chi2.py, 48 x 48 midpoint rule per cell), environment maps on their own texel grid "
            "(2 x 2 equal-solid-angle cells per texel, exact expected counts); cells expecting < 5 "
            f"pooled; family-wise alpha 0.01 with Sidak's correction over {len(report['chi2'])} cases "
            f"(per case {alpha:.2e}).",
            "",
            "| case | chi2 | dof | p-value | pdf integral | valid samples | result |",
            "|---|---|---|---|---|---|---|",
        ]
        for c in report["chi2"]:
            lines.append(
                f"| {c['case']} | {c['statistic']:.1f} | {c['dof']} | {c['p_value']:.3g} | "
                f"{c['pdf_integral']:.4f} | {c['sample_fraction']:.4f} | {'pass' if c['passed'] else 'FAIL'} |"
            )
    if report.get("notes"):
        lines += ["", "## Notes", ""] + [f"- {n}" for n in report["notes"]]
    return "\n".join(lines) + "\n"


def plot(report: dict, key_x: str, path: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scenes = [s for s in report["scenes"] if s["lines"]]
    cols = 4
    rows = (len(scenes) + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.6 * rows), squeeze=False)
    for ax, sc in zip(axes.ravel(), scenes, strict=False):
        for line in sc["lines"]:
            xs = [s[key_x] for s in line["steps"]]
            ys = [max(s["relmse_trimmed"], 1e-12) for s in line["steps"]]
            style = "--" if line["renderer"] == "mitsuba" else "-"
            ax.loglog(xs, ys, style, marker="o", ms=3, lw=1.2, label=line["config"].replace("warp_ibl ", ""))
        ax.set_title(sc["name"], fontsize=9)
        ax.set_xlabel("seconds" if key_x == "seconds" else "spp", fontsize=8)
        ax.set_ylabel("relMSE (trimmed)", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(True, which="both", lw=0.3, alpha=0.5)
        ax.legend(fontsize=6)
    for ax in axes.ravel()[len(scenes) :]:
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=72)
    plt.close(fig)


# --- main -----------------------------------------------------------------------------------------


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="small images, short budgets: under 3 minutes on 2 cores")
    ap.add_argument(
        "--out", default=None, help="folder for the report (default: docs/, or .bench_cache/quick/ with --quick)"
    )
    ap.add_argument("--scenes", nargs="*", default=None, help="subset of the suite (by name)")
    ap.add_argument("--no-mitsuba", action="store_true")
    ap.add_argument("--denoised", action="store_true",
                    help="add a line per scene denoised with Open Image Denoise (biased; needs pyoidn)")  # fmt: skip
    ap.add_argument("--refresh-refs", action="store_true", help="re-render cached references")
    ap.add_argument("--skip-chi2", action="store_true")
    ap.add_argument("--skip-cross", action="store_true")
    ap.add_argument("--refs-only", action="store_true", help="render (cache) the references, then stop")
    args = ap.parse_args()
    mode_name = "quick" if args.quick else "full"
    mode = MODES[mode_name]
    size, times, cap = mode["size"], mode["times"], mode["ref_cap_s"]
    out = Path(args.out) if args.out else (ROOT / "docs" if mode_name == "full" else CACHE / "quick")
    (out / "bench").mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()

    variant = None
    if not args.no_mitsuba:
        try:
            from warp_ibl.testing.mitsuba_scene import setup_mitsuba

            _, variant = setup_mitsuba()
        except ImportError:
            log("mitsuba is not installed (pip install mitsuba): warp_ibl only")

    notes = list(STATIC_NOTES)
    report = {"mode": {"name": mode_name, **mode}, "machine": machine_info(variant), "scenes": [], "notes": notes}
    selected = [s for s in suite() if args.scenes is None or s.name in args.scenes]
    for k, bs in enumerate(selected):
        missing = [str(p) for p in bs.files if not Path(p).is_file()]
        if missing:
            log(f"{bs.name}: skipped (missing {', '.join(missing)})")
            notes.append(f"{bs.name}: not run, missing {', '.join(missing)}")
            continue
        log(f"{bs.name}: loading")
        try:
            scene = bs.build()
            prepared = PreparedScene(scene, "cpu")
            prepared.compile(warp_settings(size, spp=1))
        except Exception as e:  # a scene another engineer is still building must not stop the report
            log(f"{bs.name}: failed to load/prepare: {type(e).__name__}: {e}")
            notes.append(f"{bs.name}: not run ({type(e).__name__}: {e})")
            continue
        cap = bs.ref_cap_s if (bs.ref_cap_s and mode_name == "full") else mode["ref_cap_s"]
        entry = {"name": bs.name, "note": bs.note, "lines": [], "references": [], "warnings": prepared.warnings[:5]}
        if bs.analytic is not None:
            wref = analytic_reference(bs.analytic, size)
        else:
            key = reference_key(bs.name, bs.files, "warp_ibl", size, mode["ref_spp"], cap)
            log(f"{bs.name}: warp_ibl reference ({mode['ref_spp']} spp)")
            wref = cached_reference(
                key,
                lambda n, seed, p=prepared, c=cap: warp_half(p, size, n, seed, c),
                mode["ref_spp"],
                args.refresh_refs,
            )
        entry["references"].append(
            {
                "renderer": "warp_ibl",
                "spp": wref.spp,
                "seconds": wref.seconds,
                "floor": wref.floor,
                "cached": wref.cached,
            }
        )
        for cfg in [] if args.refs_only else [{}] + bs.configs:
            name = config_name(cfg)
            try:
                steps = run_warp_line(prepared, size, times, wref, cfg, seed_base=100 + 10 * k)
            except Exception as e:
                log(f"{bs.name} {name}: failed: {type(e).__name__}: {e}")
                notes.append(f"{bs.name} {name}: failed ({type(e).__name__}: {e})")
                continue
            entry["lines"].append({"renderer": "warp_ibl", "config": name, "steps": steps})
            last = steps[-1]
            log(
                f"{bs.name} {name}: {last['seconds']:.1f} s, {last['spp']} spp, {last['mpaths_per_s']:.2f} Mpaths/s, "
                f"relMSE {last['relmse']:.3g} (trimmed {last['relmse_trimmed']:.3g}), FLIP {last['flip']:.3g}"
            )
        if args.denoised and not args.refs_only:
            steps = run_denoised_line(prepared, size, times, wref, seed_base=300 + 10 * k)
            entry["lines"].append({"renderer": "warp_ibl", "config": DENOISED, "steps": steps})
            last = steps[-1]
            log(f"{bs.name} denoised: {last['seconds']:.1f} s, relMSE {last['relmse']:.3g}, FLIP {last['flip']:.3g}")
        if bs.mitsuba and variant:
            from warp_ibl.testing.mitsuba_scene import scene_to_mitsuba

            conv = scene_to_mitsuba(scene, prepared.camera, size, size, max_depth=MAX_DEPTH)
            if conv.skipped:
                notes.append(f"{bs.name}: Mitsuba skipped {conv.skipped}")
            if bs.analytic is not None:
                mref = wref
            else:
                key = reference_key(bs.name, bs.files, f"mitsuba_{variant}", size, mode["ref_spp"], cap)
                log(f"{bs.name}: Mitsuba reference ({mode['ref_spp']} spp)")
                mref = cached_reference(
                    key, lambda n, seed, c=conv, t=cap: mitsuba_half(c, n, seed, t), mode["ref_spp"], args.refresh_refs
                )
                entry["references"].append(
                    {
                        "renderer": f"mitsuba {variant}",
                        "spp": mref.spp,
                        "seconds": mref.seconds,
                        "floor": mref.floor,
                        "cached": mref.cached,
                    }
                )
            if args.refs_only:
                report["scenes"].append(entry)
                continue
            steps = run_mitsuba_line(conv, size, times, mref, seed_base=500 + 10 * k)
            entry["lines"].append({"renderer": "mitsuba", "config": f"mitsuba {variant}", "steps": steps})
            last = steps[-1]
            log(
                f"{bs.name} mitsuba: {last['seconds']:.1f} s, {last['spp']} spp, {last['mpaths_per_s']:.2f} Mpaths/s, "
                f"relMSE {last['relmse']:.3g} (trimmed {last['relmse_trimmed']:.3g}), FLIP {last['flip']:.3g}"
            )
        report["scenes"].append(entry)

    if variant and not args.skip_cross:
        log("cross-renderer comparison of converged images")
        report["cross"] = run_cross(mode, args.refresh_refs)
    if args.refs_only:
        log(f"references cached in {CACHE}; total {time.perf_counter() - t_start:.0f} s")
        return 0
    if not args.skip_chi2:
        log("chi-square suite")
        report["chi2"] = run_chi2(mode["chi2_n"])
        failed = [c["case"] for c in report["chi2"] if not c["passed"]]
        log(f"chi-square: {len(report['chi2']) - len(failed)}/{len(report['chi2'])} passed {failed or ''}")
    report["total_seconds"] = time.perf_counter() - t_start

    prefix = "" if mode_name == "full" else "bench/quick_"
    plot_names = (f"{prefix}bench_error_time.png", f"{prefix}bench_error_spp.png")
    plot(report, "seconds", out / plot_names[0])
    plot(report, "spp", out / plot_names[1])
    (out / "bench" / f"bench_{mode_name}.json").write_text(json.dumps(report, indent=1, default=float))
    md = markdown(report, mode_name, plot_names)
    md_path = out / ("benchmarks.md" if mode_name == "full" else "bench/quick.md")
    md_path.write_text(md if mode_name == "full" else md.replace("(bench/quick_", "(quick_"))
    log(
        f"wrote {md_path}, {out / 'bench' / f'bench_{mode_name}.json'} and plots; total {report['total_seconds']:.0f} s"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
