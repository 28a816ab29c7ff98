"""Denoising with Open Image Denoise (the optional ``pyoidn`` package: ``pip install warp-ibl[denoise]``).

``denoise`` runs OIDN's ``RT`` filter on an HDR beauty image, guided by the first-hit albedo and normal
AOVs. Those are themselves a Monte Carlo estimate (anti-aliased edges, textures), so they can be
prefiltered first, as the OIDN documentation recommends for noisy auxiliary images: each is denoised in
place by its own ``RT`` filter, then the beauty is denoised with ``cleanAux``. Without prefiltering one
filter takes them as noisy. The result is biased (it converges to the reference only as the noise goes),
so the raw image is always kept beside it.

``denoise_render`` (the command line's and ``warp_ibl.render``'s step) prefilters only renders of fewer
than ``PREFILTER_BELOW_SPP`` samples per pixel: the two prefilter passes cost about 2 s at 512x512 on 2
cores against 0.4 s for the beauty's pass, and from 16 spp on the first-hit auxiliaries are clean enough
that they change FLIP by a few percent either way (``scripts/bench_denoise.py --configs``).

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
PREFILTER_BELOW_SPP = 16  # denoise_render prefilters the auxiliaries of renders with fewer samples per pixel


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

    def __init__(self, oidn, device, shape: tuple[int, int], quality: str, aux: tuple[str, ...], prefilter: bool):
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
            [make({name: self.buffers[name], "output": self.buffers[name]}) for name in aux] if prefilter else []
        )
        beauty = {name: self.buffers[name] for name in ("color", *aux, "output")}
        self.main = make(beauty, hdr=True, cleanAux=bool(aux) and prefilter)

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

    def _check(self) -> None:
        error = self._device.get_error()
        if error:
            raise RuntimeError(f"Open Image Denoise failed: {error}")

    def run(self, images: dict[str, np.ndarray], quality: str, prefilter: bool) -> np.ndarray:
        oidn = _pyoidn()
        with self._lock:
            if self._device is None:
                device = oidn.Device()
                device.commit()
                self._device = device
                self._check()
            aux = tuple(name for name in AUX_AOVS if name in images)
            padded = {name: _padded(image) for name, image in images.items()}
            key = (padded["color"].shape[:2], quality, aux, prefilter)
            if key != self._key:
                if self._filters is not None:
                    self._filters.release()
                self._filters, self._key = None, None
                self._filters = _Filters(oidn, self._device, key[0], quality, aux, prefilter)
                self._key = key
                self._check()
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
    prefilter: bool = True,
    quality: str = DEFAULT_QUALITY,
) -> np.ndarray:
    """The denoised (H, W, 3) float32 of a linear HDR ``beauty``, guided by the first-hit ``albedo`` (in
    [0, 1]) and world-space ``normal`` (in [-1, 1]; 0 where nothing was hit) when given (OIDN takes a
    normal only with an albedo). ``prefilter``: denoise the albedo and normal first and tell the beauty's
    filter they are clean (OIDN's advice for noisy auxiliaries); False: one filter that expects them noisy.
    ``quality``: one of ``QUALITIES``. Raises ``DenoiserUnavailable`` without ``pyoidn``."""
    if quality not in QUALITIES:
        raise ValueError(f"quality must be one of {QUALITIES}, got {quality!r}")
    if normal is not None and albedo is None:
        raise ValueError("Open Image Denoise takes a normal image only together with an albedo image")
    color = np.maximum(_rgb(beauty, "beauty"), 0.0)  # HDR input: non-negative
    images = {"color": color}
    if albedo is not None:
        images["albedo"] = np.clip(_rgb(albedo, "albedo", color.shape), 0.0, 1.0)
    if normal is not None:
        images["normal"] = np.clip(_rgb(normal, "normal", color.shape), -1.0, 1.0)
    return _DENOISER.run(images, quality, prefilter)


def timed_denoise(*args, **kwargs) -> tuple[np.ndarray, float]:
    """``denoise`` and the seconds it took (the first call in a process includes creating the device)."""
    t0 = time.perf_counter()
    image = denoise(*args, **kwargs)
    return image, time.perf_counter() - t0


def prefilters(spp: int) -> bool:
    """Whether ``denoise_render`` prefilters the auxiliaries of a render of ``spp`` samples per pixel."""
    return spp < PREFILTER_BELOW_SPP


def description(prefilter: bool, quality: str = DEFAULT_QUALITY) -> str:
    """How an image was denoised, for the EXR header."""
    aux = "prefiltered albedo and normal" if prefilter else "albedo and normal (not prefiltered)"
    return f"Open Image Denoise RT filter, quality {quality}, {aux}"


def denoise_render(result) -> tuple[np.ndarray, float, bool]:
    """Denoise a ``RenderResult`` rendered with the ``AUX_AOVS``: (image, seconds, prefiltered)."""
    missing = [name for name in AUX_AOVS if name not in result.aovs]
    if missing:
        raise ValueError(f"denoising needs the {' and '.join(missing)} AOV(s): render with aovs={AUX_AOVS}")
    prefilter = prefilters(result.spp)
    image, seconds = timed_denoise(result.image, result.aovs["albedo"], result.aovs["normal"], prefilter=prefilter)
    return image, seconds, prefilter
