"""Denoising with Open Image Denoise: a noisy render comes out closer to the converged one (relMSE and FLIP), a
flat image stays flat, ``--denoise`` writes the raw and the denoised pair (after an interrupt too), and without
pyoidn one line says how to install it."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import warp_ibl
from warp_ibl import cli, denoise
from warp_ibl.images import read_exr_layers, tonemap

pytest.importorskip("pyoidn", reason="the optional denoise extra (pip install pyoidn) is not installed")

ROOT = Path(__file__).resolve().parents[1]
RACE = ROOT / "usd_scenes" / "race.usda"
SMALL = ["--spp", "2", "--width", "16", "--height", "16", "--quiet", "--threads", "2"]
NOISY = dict(width=96, height=96, spp=4, seed=11)
REFERENCE_SPP = 512
EPS = 0.01  # relMSE's denominator offset, as in scripts/bench_error.py
# OIDN is not the identity on a flat image: with the mirrored border (denoise.PAD) its pixels stay within
# ~0.35% of the input (the corners were up to 8% off without it) and ~0.1% on average.
FLAT_MAX_REL = 5e-3
FLAT_MEAN_REL = 2e-3


def relmse(image: np.ndarray, ref: np.ndarray) -> float:
    return float(np.mean((image.astype(np.float64) - ref) ** 2 / (ref.astype(np.float64) ** 2 + EPS)))


@pytest.fixture(scope="module")
def race_reference() -> np.ndarray:
    return warp_ibl.render(RACE, **{**NOISY, "spp": REFERENCE_SPP, "seed": 99})


@pytest.fixture(scope="module")
def noisy_race():
    return warp_ibl.render(RACE, **NOISY, denoise=True, return_result=True)


def test_a_noisy_render_comes_out_closer_to_the_reference(noisy_race, race_reference):
    raw, denoised = noisy_race.image, noisy_race.denoised
    before, after = relmse(raw, race_reference), relmse(denoised, race_reference)
    assert after < 0.3 * before, (before, after)  # seen 0.12-0.18


def test_a_noisy_render_comes_out_closer_by_flip(noisy_race, race_reference):
    flip = pytest.importorskip("flip_evaluator", reason="FLIP needs flip-evaluator (the bench extra)")

    def error(image):
        return flip.evaluate(tonemap(race_reference), tonemap(image), "LDR", inputsRGB=True, applyMagma=False)[1]

    before, after = error(noisy_race.image), error(noisy_race.denoised)
    assert after < 0.8 * before, (before, after)  # seen 0.63-0.66


@pytest.mark.parametrize("value", [0.03, 0.5, 40.0])
@pytest.mark.parametrize("aux", denoise.AUX_MODES)
def test_a_flat_image_stays_flat(value, aux):
    beauty = np.full((40, 56, 3), value, np.float32)
    albedo = np.full_like(beauty, 0.6)
    normal = np.zeros_like(beauty)
    normal[..., 2] = 1.0
    out = denoise.denoise(beauty, albedo, normal, aux=aux)
    rel = np.abs(out / value - 1.0)
    assert out.shape == beauty.shape and out.dtype == np.float32
    assert rel.max() < FLAT_MAX_REL and rel.mean() < FLAT_MEAN_REL, (rel.max(), rel.mean())


def test_inputs_are_checked_and_left_alone():
    beauty = np.random.default_rng(0).random((8, 8, 3), dtype=np.float32)
    copy = beauty.copy()
    assert denoise.denoise(beauty).shape == (8, 8, 3)  # smaller than the mirrored border
    np.testing.assert_array_equal(beauty, copy)
    with pytest.raises(ValueError, match="normal image only together"):
        denoise.denoise(beauty, normal=beauty)
    with pytest.raises(ValueError, match="albedo has shape"):
        denoise.denoise(beauty, beauty[:4])
    with pytest.raises(ValueError, match="quality"):
        denoise.denoise(beauty, quality="best")
    with pytest.raises(ValueError, match="aux must be one of"):
        denoise.denoise(beauty, aux="prefilter")


def test_the_border_is_mirrored_in_place_as_np_pad_does():
    """Each input is written once into its padded buffer, sanitized there (NaN and infinities zeroed, clamped to
    its range) and its border mirrored: the buffer is what ``np.pad`` (reflect; edge when the image is no larger
    than the border) gives for the sanitized image, the sizes where the bottom and right mirrors start at row 0."""
    rng = np.random.default_rng(4)
    pad = denoise.PAD
    for h, w in [(40, 56), (pad + 1, pad + 7), (pad + 1, pad + 1), (pad, 40), (8, 8)]:
        image = rng.normal(size=(h, w, 3)).astype(np.float32)
        image[1, 2, 0], image[3, 1, 1], image[0, 0, 2] = np.nan, np.inf, -np.inf
        buffer = np.full((h + 2 * pad, w + 2 * pad, 3), 7.0, np.float32)
        middle = denoise._fill(buffer, image, -1.0, 1.0)
        clean = np.clip(np.where(np.isfinite(image), image, 0.0), -1.0, 1.0)
        mode = "reflect" if min(h, w) > pad else "edge"
        np.testing.assert_array_equal(buffer, np.pad(clean, ((pad, pad), (pad, pad), (0, 0)), mode=mode))
        assert np.shares_memory(middle, buffer) and middle.shape == image.shape


def test_one_filter_at_every_sample_count_reused_by_the_next_call(noisy_race, race_reference):
    """``denoise_render`` (--denoise) runs one filter, the auxiliaries taken as noisy, whatever the sample count
    (prefiltering runs three, each as costly); a second call of the same size keeps the filters. Taking the
    first-hit auxiliaries as clean, or prefiltering them, is another network and does not beat the default's
    relMSE by more than 10%."""
    args = (noisy_race.image, noisy_race.aovs["albedo"], noisy_race.aovs["normal"])
    noisy = denoise.denoise(*args)  # the default
    filters = denoise._DENOISER._filters
    assert len(filters.filters) == 1 and filters.main is filters.filters[0]
    np.testing.assert_array_equal(noisy_race.denoised, noisy)  # what denoise_render did at 4 spp
    again = denoise.denoise(*args, aux=denoise.DEFAULT_AUX)
    assert denoise._DENOISER._filters is filters  # not rebuilt
    np.testing.assert_array_equal(again, noisy)
    prefiltered = denoise.denoise(*args, aux="prefiltered")
    assert len(denoise._DENOISER._filters.filters) == 3
    clean = denoise.denoise(*args, aux="clean")
    errors = [relmse(image, race_reference) for image in (noisy, prefiltered, clean)]
    # The default is as good as the others within 10% (the three differ by up to 30% whichever environment race
    # gets: forest.exr from ../shared, or the built-in sky where that folder is absent).
    assert errors[0] < 1.1 * min(errors), errors
    assert not np.array_equal(clean, noisy)  # the hint reaches OIDN: another network


def test_the_exposure_is_taken_over_the_surfaces_only():
    """OIDN's exposure (0.18 over the geometric mean luminance) over the pixels showing a surface: a dark
    environment seen directly around them (the Teapot's studio) no longer scales them 60x up."""
    rng = np.random.default_rng(2)
    beauty = np.full((40, 48, 3), 1e-3, np.float32)  # the environment seen directly
    surface = rng.uniform(0.2, 0.8, (40, 24, 1)).astype(np.float32)
    beauty[:, 24:] = surface
    albedo, normal = np.zeros_like(beauty), np.zeros_like(beauty)
    albedo[:, 24:], normal[:, 24:, 1] = 0.5, -1.0
    seen = np.zeros((40, 48), bool)
    seen[:, 24:] = True
    expected = 0.18 / np.exp(np.log(surface.astype(np.float64)).mean())  # grey: luminance = value
    assert denoise.input_scale(beauty, seen) == pytest.approx(expected, rel=1e-5)
    assert np.isnan(denoise.input_scale(beauty, np.zeros_like(seen))) and np.isnan(denoise.input_scale(beauty))
    denoise.denoise(beauty, albedo, normal, aux="clean")
    assert denoise._DENOISER._scale == pytest.approx(expected, rel=1e-5)  # what the beauty's filter was given
    denoise.denoise(beauty, aux="clean")
    assert np.isnan(denoise._DENOISER._scale)  # no auxiliaries: OIDN's own exposure


def test_where_no_sample_saw_a_surface_the_raw_environment_is_kept():
    """Pixels with zero albedo and normal (the camera saw only the environment) keep the beauty's value, which
    the network would blur as noise; the others are denoised."""
    rng = np.random.default_rng(5)
    beauty = (0.5 + 0.4 * rng.random((48, 64, 3))).astype(np.float32)  # "texture" of the environment
    albedo = np.zeros_like(beauty)
    normal = np.zeros_like(beauty)
    albedo[:, 32:] = 0.7
    normal[:, 32:, 2] = 1.0
    for aux in denoise.AUX_MODES:
        out = denoise.denoise(beauty, albedo, normal, aux=aux)
        np.testing.assert_array_equal(out[:, :32], beauty[:, :32])
        assert np.abs(out[:, 32:] - beauty[:, 32:]).mean() > 0.02  # denoised: the noise smoothed away
        blurred = denoise.denoise(beauty, albedo, normal, aux=aux, keep_background=False)
        assert np.abs(blurred[:, :32] - beauty[:, :32]).mean() > 0.02


def test_render_with_denoise_twice_in_one_process():
    """A tuple (image, denoised); the same seed gives the same pair; the RenderResult carries both."""
    first = warp_ibl.render(RACE, spp=2, width=24, height=24, denoise=True)
    second = warp_ibl.render(RACE, spp=2, width=24, height=24, denoise=True)
    assert isinstance(first, tuple) and len(first) == 2
    for a, b in zip(first, second, strict=True):
        assert a.shape == (24, 24, 3)
        np.testing.assert_array_equal(a, b)
    assert not np.array_equal(first[0], first[1])
    result = warp_ibl.render(RACE, spp=2, width=24, height=24, aovs=("depth",), denoise=True, return_result=True)
    assert set(result.aovs) == {"depth", "albedo", "normal"}
    np.testing.assert_array_equal(result.denoised, first[1])


def test_cli_denoise_writes_the_raw_and_the_denoised_pair(tmp_path, capsys):
    out = tmp_path / "race.exr"
    assert cli.main(["render", str(RACE), *SMALL, "--denoise", "-o", str(out)]) == 0
    summary = capsys.readouterr().out
    assert "denoised in " in summary and summary.rstrip().endswith(
        "race.denoised.exr, " + str(tmp_path / "race.denoised.png")
    )
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == ["race.denoised.exr", "race.denoised.png", "race.exr", "race.png"]
    raw, denoised = read_exr_layers(out), read_exr_layers(tmp_path / "race.denoised.exr")
    assert set(raw) == {"beauty", "albedo", "normal"} and set(denoised) == {"beauty"}
    assert not np.allclose(raw["beauty"], denoised["beauty"])
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(str(tmp_path / "race.denoised.exr"))
    spec = inp.spec()
    inp.close()
    assert spec.getattribute("warp_ibl:denoiser").startswith("Open Image Denoise")
    assert spec.getattribute("warp_ibl:denoise_seconds") > 0 and spec.getattribute("warp_ibl:spp") == 2


def test_an_interrupted_render_writes_the_denoised_pair_too(tmp_path):
    """SIGINT after the first passes: the passes done are written raw and denoised, status 130."""
    code = (
        "import os, signal, sys\nfrom dataclasses import replace\nfrom warp_ibl.renderer import passes\n"
        "real = passes.render_prepared\n"
        "def render(prepared, settings, camera=None, stop=None):\n"
        "    result = real(prepared, replace(settings, spp=3), camera)\n"
        "    os.kill(os.getpid(), signal.SIGINT)\n"
        "    result.interrupted = True\n    return result\n"
        "passes.render_prepared = render\n"
        "from warp_ibl.cli import main\nraise SystemExit(main(sys.argv[1:]))\n"
    )
    args = ["render", str(RACE), *SMALL, "--denoise", "-o", str(tmp_path / "x.exr")]
    r = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=300)
    assert r.returncode == 130, r.stderr
    assert r.stderr.strip().splitlines()[-1] == "warp-ibl: interrupted after 3 spp"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.denoised.exr", "x.denoised.png", "x.exr", "x.png"]


def test_without_pyoidn_one_line_says_how_to_install_it(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "pyoidn", None)  # import pyoidn raises ImportError
    assert not denoise.available()
    with pytest.raises(denoise.DenoiserUnavailable, match="pip install pyoidn"):
        denoise.denoise(np.zeros((4, 4, 3), np.float32))
    with pytest.raises(denoise.DenoiserUnavailable, match="pip install pyoidn"):
        warp_ibl.render(RACE, spp=1, width=8, height=8, denoise=True)
    out = tmp_path / "x.exr"
    assert cli.main(["render", str(RACE), *SMALL, "--denoise", "-o", str(out)]) == cli.EXIT_INPUT
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"warp-ibl: error: {denoise.INSTALL_MESSAGE}"]
    assert list(tmp_path.iterdir()) == []
