"""Denoising with Open Image Denoise (the optional ``pyoidn`` package: ``pip install warp-ibl[denoise]``).

``denoise`` runs OIDN's ``RT`` filter on an HDR beauty image, guided by the first-hit albedo and normal
AOVs, in one of three ways (``AUX_MODES``): ``"clean"`` tells the filter the auxiliaries are noise free;
``"prefiltered"`` first denoises each auxiliary in place by an ``RT`` filter of its own (OIDN's advice for
noisy auxiliaries) and then says the same; ``"noisy"`` runs one filter that expects them noisy. The result
is biased (it converges to the reference only as the noise goes), so the raw image is always kept beside it.

The first-hit auxiliaries are box-filtered over the same jittered camera rays as the beauty, so their only
noise is the anti-aliasing of edges and textures: at 16 spp their mean absolute error against 512 spp is
5e-4 (albedo) and 1e-3 to 3e-3 (normal), against the beauty's 10-40% (race, Teapot). ``denoise_render``
(the command line's and ``warp_ibl.render``'s step) runs one filter at every sample count, with the
auxiliaries taken as noisy (``DEFAULT_AUX``): 0.29 s at 512x512 on 2 cores. Every filter costs about that
(OIDN has no smaller network for the auxiliaries: ``fast`` and ``balanced`` prefilters take the same time),
so prefiltering (three filters, 0.86 s at balanced, 2.1 s at high) cannot meet a 0.5 s step, nor can the
large network ``high`` runs for clean auxiliaries (0.72 s). What that costs in error below 8 spp, where the
earlier defaults used them (against 8192 spp, 256x256, two seeds): race FLIP 4-13% more than prefiltered
(most at 1-2 spp), the Teapot 2% less to 2% more; relMSE equal or lower on both. For noisy auxiliaries
``high`` and ``balanced`` run the same network (bit-identical output), so the beauty stays at ``high``.

Pixels that no sample's camera ray saw a surface in (normal and albedo both zero) show the environment,
whose only noise is anti-aliasing too: the network would blur it as noise, so they keep the raw value.

One OIDN device serves the whole process, and the filters for the last image size and options are kept with
their buffers (a second call of that size rebuilds nothing). Every image is written once, sanitized in
place, into the middle of its float32 buffer, whose ``PAD`` pixels on each side are then mirrored from it:
that border keeps the network's zero padding from darkening or tinting the corners.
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
DEFAULT_AUX = "noisy"  # what denoise_render (--denoise) does at every sample count: one filter, the 0.5 s step
RANGES = {"color": (0.0, None), "albedo": (0.0, 1.0), "normal": (-1.0, 1.0)}  # each input clamped to its range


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


def _fill(buffer: np.ndarray, image: np.ndarray, low: float, high: float | None) -> np.ndarray:
    """Write ``image`` into the middle of the (H + 2 PAD, W + 2 PAD, 3) float32 ``buffer`` with NaN and
    infinities zeroed and values clamped to [low, high], and mirror the border from it (``np.pad``'s
    ``reflect``; ``edge`` for images no larger than the border); returns the middle (a view)."""
    h, w = image.shape[:2]
    middle = buffer[PAD : PAD + h, PAD : PAD + w]
    np.copyto(middle, image)
    middle[~np.isfinite(middle)] = 0.0
    np.clip(middle, low, high, out=middle)
    if min(h, w) <= PAD:
        buffer[...] = np.pad(middle, ((PAD, PAD), (PAD, PAD), (0, 0)), mode="edge")
        return middle
    buffer[:PAD, PAD : PAD + w] = middle[PAD:0:-1]  # padded row PAD - k is row k
    buffer[PAD + h :, PAD : PAD + w] = middle[_backwards(h - 2)]  # padded row PAD + h - 1 + k is row h - 1 - k
    buffer[:, :PAD] = buffer[:, 2 * PAD : PAD : -1]  # then the columns, corners included
    buffer[:, PAD + w :] = buffer[:, _backwards(PAD + w - 2)]
    return middle


def _backwards(start: int) -> slice:
    """``PAD`` indices from ``start`` down (to 0 at the least)."""
    return slice(start, start - PAD if start >= PAD else None, -1)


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

    def run(self, images: dict[str, np.ndarray], quality: str, mode: str, keep_background: bool) -> np.ndarray:
        """Denoise ``images`` ("color" and the ``AUX_AOVS`` given, (H, W, 3) each): see ``denoise``."""
        oidn = _pyoidn()
        with self._lock:
            if self._device is None:
                device = oidn.Device()
                device.commit()
                self._device = device
                self._check()
            aux = tuple(name for name in AUX_AOVS if name in images)
            h, w = images["color"].shape[:2]
            key = ((h + 2 * PAD, w + 2 * PAD), quality, aux, mode)
            if key != self._key:
                if self._filters is not None:
                    self._filters.release()
                self._filters, self._key = None, None
                self._filters = _Filters(oidn, self._device, key[0], quality, aux, mode)
                self._key, self._scale = key, float("nan")
                self._check()
            buffers = self._filters.buffers
            inputs = {name: _fill(buffers[name], image, *RANGES[name]) for name, image in images.items()}
            seen = None  # pixels where some sample's camera ray met a surface
            if "normal" in inputs:
                seen = _nonzero(inputs["albedo"]) | _nonzero(inputs["normal"])
            scale = input_scale(inputs["color"], seen)
            if not (scale == self._scale or np.isnan(scale) and np.isnan(self._scale)):
                self._filters.main.set_float("inputScale", scale)
                self._filters.main.commit()
                self._scale = scale
            for flt in (*self._filters.prefilters, self._filters.main):
                flt.execute()
                self._check()
            out = buffers["output"][PAD : PAD + h, PAD : PAD + w].copy()
            if keep_background and seen is not None:
                np.copyto(out, inputs["color"], where=~seen[..., None])
            return out


def _nonzero(image: np.ndarray) -> np.ndarray:
    """(H, W) mask of the pixels with a non-zero channel (per channel: faster than ``any(axis=2)`` on a view)."""
    return (image[..., 0] != 0.0) | (image[..., 1] != 0.0) | (image[..., 2] != 0.0)


_DENOISER = _Denoiser()


def _rgb(image, name: str, shape=None) -> np.ndarray:
    """``image`` as an array (not copied), its shape checked."""
    a = np.asarray(image)
    if a.ndim != 3 or a.shape[2] != 3 or min(a.shape[:2]) < 1:
        raise ValueError(f"{name} must be an (H, W, 3) image, got shape {np.shape(image)}")
    if shape is not None and a.shape != shape:
        raise ValueError(f"{name} has shape {a.shape}, the beauty {shape}")
    return a


def denoise(
    beauty: np.ndarray,
    albedo: np.ndarray | None = None,
    normal: np.ndarray | None = None,
    *,
    aux: str = DEFAULT_AUX,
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
    images = {"color": _rgb(beauty, "beauty")}
    if albedo is not None:
        images["albedo"] = _rgb(albedo, "albedo", images["color"].shape)
    if normal is not None:
        images["normal"] = _rgb(normal, "normal", images["color"].shape)
    return _DENOISER.run(images, quality, aux, keep_background)


def input_scale(color: np.ndarray, seen: np.ndarray | None = None) -> float:
    """The beauty filter's exposure: ``EXPOSURE_KEY`` over the geometric mean luminance, as OIDN's own
    auto-exposure, but over the ``seen`` pixels (those showing a surface) only; NaN (OIDN's own, over the
    whole image) without a mask or where none shows a surface. A dark environment seen directly drags the
    whole image's mean down: OIDN's own exposure is about 30 on the Teapot under the studio map, 0.5 over
    its surfaces, and a 16 spp render denoised at 0.5 scores 6% less FLIP (race: 0.43 and 0.28, no change)."""
    if seen is None or not seen.any():
        return float("nan")
    lum = sum(float(weight) * color[..., c] for c, weight in enumerate(LUMINANCE))
    lum = lum[seen & (lum > MIN_LUMINANCE)]
    if lum.size == 0:
        return float("nan")
    return float(EXPOSURE_KEY / np.exp(np.mean(np.log(lum), dtype=np.float64)))


def timed_denoise(*args, **kwargs) -> tuple[np.ndarray, float]:
    """``denoise`` and the seconds it took (the first call in a process includes creating the device)."""
    t0 = time.perf_counter()
    image = denoise(*args, **kwargs)
    return image, time.perf_counter() - t0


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
    image, seconds = timed_denoise(result.image, result.aovs["albedo"], result.aovs["normal"], aux=DEFAULT_AUX)
    return image, seconds, DEFAULT_AUX
