"""Denoising with Open Image Denoise (the optional ``pyoidn`` package: ``pip install warp-ibl[denoise]``).

``denoise`` runs OIDN's ``RT`` filter on an HDR beauty image, guided by the first-hit albedo and normal
AOVs, in one of three ways (``AUX_MODES``): ``"clean"`` tells the filter the auxiliaries are noise free;
``"prefiltered"`` first denoises each auxiliary in place by an ``RT`` filter of its own (OIDN's advice for
noisy auxiliaries) and then says the same; ``"noisy"`` runs one filter that expects them noisy. The result
is biased (it converges to the reference only as the noise goes), so the raw image is always kept beside it.

The first-hit auxiliaries are box-filtered over the same jittered camera rays as the beauty, so their only
noise is the anti-aliasing of edges and textures: at 16 spp their mean absolute error against 512 spp is
5e-4 (albedo) and 1e-3 to 3e-3 (normal), against the beauty's 10-40% (race, Teapot). Taken as clean they
score the FLIP of prefiltering within 1% from 4 spp on, with one filter instead of three; but OIDN's
``high`` quality runs a larger network for clean auxiliaries, 2.4x the cost of the one that takes them
noisy (0.35 s at 512x512 on 2 cores). ``denoise_render`` (the command line's and ``warp_ibl.render``'s
step) therefore prefilters below ``CLEAN_AUX_FROM_SPP`` spp, takes them as clean up to
``NOISY_AUX_FROM_SPP`` (5-10% less FLIP than noisy at 4 spp) and as noisy from there on, where the large
network's FLIP gain is -2% to 7% (race 2% worse at 16 spp, the Teapot 7% better) for the 2.4x.

Pixels that no sample's camera ray saw a surface in (normal and albedo both zero) show the environment,
whose only noise is anti-aliasing too: the network would blur it as noise, so they keep the raw value.

One OIDN device serves the whole process, and the filters for the last image size are kept (creating and
committing a filter costs more than running it). Every image is padded by mirroring ``PAD`` pixels on
each side before filtering, which keeps the network's zero padding from darkening or tinting the corners.
"""

from __future__ import annotations

import threading
import time

import numpy as np

INSTALL_MESSAGE = "denoising needs Open Image Denoise: pip install pyoidn"
AUX_AOVS = ("albedo", "normal")  # the AOVs ``denoise`` is guided by (``--denoise`` turns them on)
PAD = 16  # pixels mirrored on each side: OIDN's border artifacts (up to 8% on a flat image) stay outside
QUALITIES = ("high", "balanced", "fast")  # OIDN_QUALITY_*; "fast" needs OIDN >= 2.3
DEFAULT_QUALITY = "high"
EXPOSURE_KEY = 0.18  # the mid-grey OIDN's own auto-exposure maps the geometric mean luminance to
LUMINANCE = np.array([0.2126, 0.7152, 0.0722], np.float32)  # Rec. 709
MIN_LUMINANCE = 1e-8  # darker pixels are left out of the geometric mean
AUX_MODES = ("clean", "prefiltered", "noisy")  # how denoise treats the auxiliary images
CLEAN_AUX_FROM_SPP = 4  # denoise_render prefilters the auxiliaries of renders with fewer samples per pixel,
NOISY_AUX_FROM_SPP = 8  # takes them as clean below this many and as noisy from here on


class DenoiserUnavailable(RuntimeError):
    """``pyoidn`` is not installed (or its OIDN library cannot run here); the message says how to install it."""


def _pyoidn():
    try:
        import pyoidn
    except ImportError:
        raise DenoiserUnavailable(INSTALL_MESSAGE) from None
    return pyoidn


def available() -> bool:
    """Whether ``denoise`` can run (``pyoidn`` imports)."""
    try:
        _pyoidn()
    except DenoiserUnavailable:
        return False
    return True


def _padded(image: np.ndarray) -> np.ndarray:
    return np.pad(image, ((PAD, PAD), (PAD, PAD), (0, 0)), mode="reflect" if min(image.shape[:2]) > PAD else "edge")


class _Filters:
    """OIDN filters for one padded size and set of inputs, bound once to buffers of their own."""

    def __init__(self, oidn, device, shape: tuple[int, int], quality: str, aux: tuple[str, ...], mode: str):
        self.buffers = {name: np.zeros((*shape, 3), np.float32) for name in ("color", *aux, "output")}
        self.filters = []
        qualities = {"high": oidn.OIDN_QUALITY_HIGH, "balanced": oidn.OIDN_QUALITY_BALANCED}
        qualities["fast"] = getattr(oidn, "OIDN_QUALITY_FAST", oidn.OIDN_QUALITY_BALANCED)
        fmt = oidn.OIDN_FORMAT_FLOAT3

        def make(images: dict, **flags):
            flt = oidn.Filter(device, oidn.OIDN_FILTER_TYPE_RT)
            for name, buffer in images.items():
                flt.set_image(name, buffer, fmt)
            for name, value in flags.items():
                flt.set_bool(name, value)
            flt.set_quality(qualities[quality])
            flt.commit()
            self.filters.append(flt)
            return flt

        # Prefiltering: each auxiliary image denoised in place by a filter of its own (no colour input).
        self.prefilters = (
            [make({name: self.buffers[name], "output": self.buffers[name]}) for name in aux]
            if mode == "prefiltered"
            else []
        )
        beauty = {name: self.buffers[name] for name in ("color", *aux, "output")}
        self.main = make(beauty, hdr=True, cleanAux=bool(aux) and mode != "noisy")

    def release(self) -> None:
        for flt in self.filters:
            flt.release()
        self.filters = []


class _Denoiser:
    """The process's one OIDN device and the filters of the last call's size and options."""

    def __init__(self):
        self._lock = threading.Lock()
        self._device = None
        self._key = None
        self._filters: _Filters | None = None
        self._scale = float("nan")  # the beauty filter's inputScale (NaN: OIDN's own exposure)

    def _check(self) -> None:
        error = self._device.get_error()
        if error:
            raise RuntimeError(f"Open Image Denoise failed: {error}")

    def run(self, images: dict[str, np.ndarray], quality: str, mode: str, scale: float) -> np.ndarray:
        oidn = _pyoidn()
        with self._lock:
            if self._device is None:
                device = oidn.Device()
                device.commit()
                self._device = device
                self._check()
            aux = tuple(name for name in AUX_AOVS if name in images)
            padded = {name: _padded(image) for name, image in images.items()}
            key = (padded["color"].shape[:2], quality, aux, mode)
            if key != self._key:
                if self._filters is not None:
                    self._filters.release()
                self._filters, self._key = None, None
                self._filters = _Filters(oidn, self._device, key[0], quality, aux, mode)
                self._key, self._scale = key, float("nan")
                self._check()
            if not (scale == self._scale or np.isnan(scale) and np.isnan(self._scale)):
                self._filters.main.set_float("inputScale", scale)
                self._filters.main.commit()
                self._scale = scale
            buffers = self._filters.buffers
            for name, image in padded.items():
                buffers[name][...] = image
            for flt in (*self._filters.prefilters, self._filters.main):
                flt.execute()
                self._check()
            h, w = images["color"].shape[:2]
            return buffers["output"][PAD : PAD + h, PAD : PAD + w].copy()


_DENOISER = _Denoiser()


def _rgb(image, name: str, shape=None) -> np.ndarray:
    a = np.asarray(image, dtype=np.float32)
    if a.ndim != 3 or a.shape[2] != 3 or min(a.shape[:2]) < 1:
        raise ValueError(f"{name} must be an (H, W, 3) image, got shape {np.shape(image)}")
    if shape is not None and a.shape != shape:
        raise ValueError(f"{name} has shape {a.shape}, the beauty {shape}")
    return np.nan_to_num(a, nan=0.0, posinf=0.0, neginf=0.0)


def denoise(
    beauty: np.ndarray,
    albedo: np.ndarray | None = None,
    normal: np.ndarray | None = None,
    *,
    aux: str = "prefiltered",
    quality: str = DEFAULT_QUALITY,
    keep_background: bool = True,
) -> np.ndarray:
    """The denoised (H, W, 3) float32 of a linear HDR ``beauty``, guided by the first-hit ``albedo`` (in
    [0, 1]) and world-space ``normal`` (in [-1, 1]; 0 where nothing was hit) when given (OIDN takes a
    normal only with an albedo). ``aux``: one of ``AUX_MODES`` (see the module). ``quality``: one of
    ``QUALITIES``. ``keep_background``: pixels whose albedo and normal are both zero (no sample saw a
    surface) keep the beauty's value. Raises ``DenoiserUnavailable`` without ``pyoidn``."""
    if quality not in QUALITIES:
        raise ValueError(f"quality must be one of {QUALITIES}, got {quality!r}")
    if aux not in AUX_MODES:
        raise ValueError(f"aux must be one of {AUX_MODES}, got {aux!r}")
    if normal is not None and albedo is None:
        raise ValueError("Open Image Denoise takes a normal image only together with an albedo image")
    color = np.maximum(_rgb(beauty, "beauty"), 0.0)  # HDR input: non-negative
    images = {"color": color}
    if albedo is not None:
        images["albedo"] = np.clip(_rgb(albedo, "albedo", color.shape), 0.0, 1.0)
    if normal is not None:
        images["normal"] = np.clip(_rgb(normal, "normal", color.shape), -1.0, 1.0)
    seen = None  # pixels where some sample's camera ray met a surface
    if normal is not None:
        seen = images["albedo"].any(axis=2) | images["normal"].any(axis=2)
    out = _DENOISER.run(images, quality, aux, input_scale(color, seen))
    if keep_background and seen is not None:
        out[~seen] = color[~seen]
    return out


def input_scale(color: np.ndarray, seen: np.ndarray | None = None) -> float:
    """The beauty filter's exposure: ``EXPOSURE_KEY`` over the geometric mean luminance, as OIDN's own
    auto-exposure, but over the ``seen`` pixels (those showing a surface) only; NaN (OIDN's own, over the
    whole image) without a mask or where none shows a surface. A dark environment seen directly drags the
    whole image's mean down: OIDN's own exposure is about 30 on the Teapot under the studio map, 0.5 over
    its surfaces, and a 16 spp render denoised at 0.5 scores 6% less FLIP (race: 0.43 and 0.28, no change)."""
    if seen is None or not seen.any():
        return float("nan")
    lum = color[seen] @ LUMINANCE
    lum = lum[lum > MIN_LUMINANCE]
    if lum.size == 0:
        return float("nan")
    return float(EXPOSURE_KEY / np.exp(np.mean(np.log(lum.astype(np.float64)))))


def timed_denoise(*args, **kwargs) -> tuple[np.ndarray, float]:
    """``denoise`` and the seconds it took (the first call in a process includes creating the device)."""
    t0 = time.perf_counter()
    image = denoise(*args, **kwargs)
    return image, time.perf_counter() - t0


def aux_mode(spp: int) -> str:
    """How ``denoise_render`` treats the auxiliaries of a render of ``spp`` samples per pixel."""
    if spp < CLEAN_AUX_FROM_SPP:
        return "prefiltered"
    return "clean" if spp < NOISY_AUX_FROM_SPP else "noisy"


AUX_DESCRIPTIONS = {
    "clean": "albedo and normal (taken as clean)",
    "prefiltered": "prefiltered albedo and normal",
    "noisy": "albedo and normal (taken as noisy)",
}


def description(aux: str, quality: str = DEFAULT_QUALITY) -> str:
    """How an image was denoised (``aux``: one of ``AUX_MODES``), for the EXR header."""
    return f"Open Image Denoise RT filter, quality {quality}, {AUX_DESCRIPTIONS[aux]}"


def denoise_render(result) -> tuple[np.ndarray, float, str]:
    """Denoise a ``RenderResult`` rendered with the ``AUX_AOVS``: (image, seconds, aux mode)."""
    missing = [name for name in AUX_AOVS if name not in result.aovs]
    if missing:
        raise ValueError(f"denoising needs the {' and '.join(missing)} AOV(s): render with aovs={AUX_AOVS}")
    mode = aux_mode(result.spp)
    image, seconds = timed_denoise(result.image, result.aovs["albedo"], result.aovs["normal"], aux=mode)
    return image, seconds, mode
