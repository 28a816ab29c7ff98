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
@pytest.mark.parametrize("prefilter", [True, False])
def test_a_flat_image_stays_flat(value, prefilter):
    beauty = np.full((40, 56, 3), value, np.float32)
    albedo = np.full_like(beauty, 0.6)
    normal = np.zeros_like(beauty)
    normal[..., 2] = 1.0
    out = denoise.denoise(beauty, albedo, normal, prefilter=prefilter)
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


def test_low_sample_counts_prefilter_the_auxiliaries():
    assert denoise.prefilters(1) and denoise.prefilters(denoise.PREFILTER_BELOW_SPP - 1)
    assert not denoise.prefilters(denoise.PREFILTER_BELOW_SPP)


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
