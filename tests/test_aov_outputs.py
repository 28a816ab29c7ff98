"""AOV layers in the output EXR: channel names and pixel types, values that round trip (1e6, +inf depth), and
``warp-ibl render --aovs`` end to end (what it writes, what it refuses, the same seed giving the same layers)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import warp_ibl
from warp_ibl import cli
from warp_ibl.images import AOV_CHANNELS, read_exr_layers, write_exr, write_images
from warp_ibl.renderer.passes import AOV_NAMES

RACE = Path(__file__).resolve().parents[1] / "usd_scenes" / "race.usda"
SIZE = 16
SMALL = ["--spp", "2", "--width", str(SIZE), "--height", str(SIZE), "--quiet", "--threads", "2"]
HUGE = 1.0e6  # far above float16's range: the AOV channels are float32


def _spec(path: Path):
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(str(path))
    assert inp is not None, oiio.geterror()
    try:
        return inp.spec()
    finally:
        inp.close()


def _layers(h: int = 5, w: int = 7) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(3)
    depth = rng.uniform(0.1, 50.0, (h, w)).astype(np.float32)
    depth[0, :3] = np.inf  # background
    variance = rng.uniform(0.0, 1e-3, (h, w, 3)).astype(np.float32)
    variance[1, 1] = HUGE
    return {
        "albedo": rng.random((h, w, 3), dtype=np.float32),
        "normal": (rng.random((h, w, 3), dtype=np.float32) * 2 - 1),
        "depth": depth,
        "samples": np.full((h, w), 1234567.0, np.float32),  # beyond float16's integers too
        "variance": variance,
    }


def test_every_aov_has_channels():
    assert set(AOV_CHANNELS) == set(AOV_NAMES)


def test_layers_round_trip_with_their_channel_names(tmp_path):
    """R, G, B stay half (the beauty fits); every AOV channel is float32 and reads back exactly."""
    beauty = np.random.default_rng(1).random((5, 7, 3), dtype=np.float32)
    layers = _layers()
    write_exr(tmp_path / "x.exr", beauty, layers=layers, metadata={"warp_ibl:spp": 9})
    spec = _spec(tmp_path / "x.exr")
    formats = dict(zip(spec.channelnames, (str(f) for f in spec.channelformats), strict=True))
    expected = {"R", "G", "B", "albedo.R", "albedo.G", "albedo.B", "N.X", "N.Y", "N.Z", "Z", "samples"}
    assert set(spec.channelnames) == expected | {"variance.R", "variance.G", "variance.B"}
    assert {formats[c] for c in ("R", "G", "B")} == {"half"}
    assert {f for c, f in formats.items() if c not in ("R", "G", "B")} == {"float"}
    assert spec.getattribute("warp_ibl:spp") == 9
    back = read_exr_layers(tmp_path / "x.exr")
    assert set(back) == {"beauty", *AOV_NAMES}
    np.testing.assert_allclose(back["beauty"], beauty, rtol=1e-3, atol=1e-4)  # half
    for name, layer in layers.items():
        assert back[name].shape == layer.shape and back[name].dtype == np.float32
        np.testing.assert_array_equal(back[name], layer)
    assert np.isinf(back["depth"][0, :3]).all() and back["variance"][1, 1, 0] == HUGE


def test_a_bright_beauty_is_float_beside_its_layers(tmp_path):
    beauty = np.full((5, 7, 3), 0.5, np.float32)
    beauty[2, 2] = HUGE
    write_exr(tmp_path / "x.exr", beauty, layers={"depth": _layers()["depth"]})
    spec = _spec(tmp_path / "x.exr")
    assert str(spec.format) == "float" and spec.channelnames == ("R", "G", "B", "Z")
    assert read_exr_layers(tmp_path / "x.exr")["beauty"][2, 2, 0] == HUGE


def test_layers_go_in_the_exr_only(tmp_path):
    """The PNG and HDR of a set are the beauty alone; the EXR beside them holds the layers."""
    beauty = np.full((5, 7, 3), 0.25, np.float32)
    paths = [tmp_path / "x.exr", tmp_path / "x.png", tmp_path / "x.hdr"]
    write_images(paths, beauty, layers={"albedo": _layers()["albedo"]})
    assert len(_spec(paths[0]).channelnames) == 6
    assert _spec(paths[2]).nchannels == 3


@pytest.mark.parametrize(
    "name, layer", [("albedo", np.zeros((5, 7))), ("depth", np.zeros((5, 7, 3))), ("sheen", np.zeros((5, 7, 3)))]
)
def test_a_bad_layer_is_refused_and_nothing_written(tmp_path, name, layer):
    with pytest.raises(ValueError, match=name):
        write_exr(tmp_path / "x.exr", np.zeros((5, 7, 3), np.float32), layers={name: layer})
    assert list(tmp_path.iterdir()) == []


def test_cli_writes_the_chosen_layers(tmp_path, capsys):
    out = tmp_path / "race.exr"
    assert cli.main(["render", str(RACE), *SMALL, "--aovs", "depth, albedo,samples", "-o", str(out)]) == 0
    assert "race.exr, " in capsys.readouterr().out
    spec = _spec(out)
    assert set(spec.channelnames) == {"R", "G", "B", "Z", "albedo.R", "albedo.G", "albedo.B", "samples"}
    assert spec.getattribute("warp_ibl:aovs") == "albedo,depth,samples"
    layers = read_exr_layers(out)
    assert np.all(layers["samples"] == 2.0)
    assert np.isinf(layers["depth"]).any() and np.isfinite(layers["depth"]).any()  # sky and spheres
    assert 0.0 <= layers["albedo"].min() and layers["albedo"].max() <= 1.0
    assert (tmp_path / "race.png").is_file()


def test_cli_layers_are_the_renderers_and_repeat_with_the_seed(tmp_path, capsys):
    """``--aovs all`` twice with one seed: the same layers, and those of ``warp_ibl.render`` with that seed."""
    files = [tmp_path / "a.exr", tmp_path / "b.exr"]
    for path in files:
        assert cli.main(["render", str(RACE), *SMALL, "--seed", "5", "--aovs", "all", "-o", str(path)]) == 0
    capsys.readouterr()
    first, second = (read_exr_layers(p) for p in files)
    assert set(first) == {"beauty", *AOV_NAMES}
    result = warp_ibl.render(
        RACE, spp=2, width=SIZE, height=SIZE, seed=5, threads=1, aovs=AOV_NAMES, return_result=True
    )
    for name in AOV_NAMES:
        np.testing.assert_array_equal(first[name], second[name])
        np.testing.assert_array_equal(first[name], result.aovs[name])


def test_cli_writes_layers_in_the_exr_beside_a_png(tmp_path, capsys):
    assert cli.main(["render", str(RACE), *SMALL, "--aovs", "normal", "-o", str(tmp_path / "x.png")]) == 0
    capsys.readouterr()
    normal = read_exr_layers(tmp_path / "x.exr")["normal"]
    length = np.linalg.norm(normal, axis=2)
    assert np.allclose(length[length > 0], 1.0, atol=1e-5) and (length == 0).any()  # unit, or 0 on the sky


@pytest.mark.parametrize(
    "args, words",
    [
        (["--aovs", "albedo,sheen"], "unknown AOV 'sheen'"),
        (["--aovs", ","], "give AOV names"),
        (["--aovs", "depth", "-o", "x.hdr"], "written in an EXR"),
    ],
)
def test_cli_refuses_bad_aovs_in_one_line(tmp_path, capsys, monkeypatch, args, words):
    monkeypatch.chdir(tmp_path)
    assert cli.main(["render", str(RACE), *SMALL, *args]) == cli.EXIT_INPUT
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("warp-ibl: error: ") and words in err[0], err
    assert list(tmp_path.iterdir()) == []
