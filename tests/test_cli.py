"""The command line under hostile conditions: signals, failed writes, bright radiance, bad input.

Renders are tiny (a few pixels, one sample) so the file stays fast. The subprocess tests run
``python -m warp_ibl`` (a signal, a file-size limit or a traceback is only real in a process of its own);
the others call ``warp_ibl.cli.main`` in-process.
"""

from __future__ import annotations

import errno
import os
import queue
import random
import shutil
import signal
import subprocess
import sys
import threading
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from warp_ibl import cli
from warp_ibl.images import HALF_MAX, TEMP_PREFIX, read_image, write_exr

SCENES = Path(__file__).resolve().parents[1] / "usd_scenes"
SCENE = SCENES / "default.usda"  # lit by the built-in sky: needs nothing outside the repository
TINY = ["--spp", "1", "--width", "8", "--height", "8", "--quiet"]
RUN_TIMEOUT = 180  # seconds for one subprocess (a first run may compile the kernels)
BRIGHT = 1.0e6  # radiance far above float16's 65504
FILE_SIZE_LIMIT = 4096  # bytes: below any 64x64 EXR or PNG
FUZZ_SEED = 20240611
FUZZ_CASES = 40
IS_ROOT = hasattr(os, "geteuid") and os.geteuid() == 0

BRIGHT_STAGE = f"""#usda 1.0
(
    upAxis = "Y"
)

def DomeLight "Sky"
{{
    float inputs:intensity = {BRIGHT / 8:g}
    float inputs:exposure = 3
}}

def Sphere "Ball"
{{
    double radius = 0.5
}}
"""


def _env() -> dict:
    env = dict(os.environ)
    env.pop(cli.DEBUG_VARIABLE, None)
    return env


def _cli(*args, cwd: Path, timeout: float = RUN_TIMEOUT) -> subprocess.CompletedProcess:
    """``warp-ibl ARGS`` in a process of its own."""
    return subprocess.run(
        [sys.executable, "-m", "warp_ibl", *map(str, args)],
        cwd=cwd, capture_output=True, text=True, errors="backslashreplace", timeout=timeout, env=_env(),
    )  # fmt: skip


def _driver(code: str, *args, cwd: Path) -> subprocess.CompletedProcess:
    """Run ``code`` (which patches something), then ``warp_ibl.cli.main(ARGS)``, in a process of its own."""
    script = f"{code}\nfrom warp_ibl.cli import main\nraise SystemExit(main(sys.argv[1:]))\n"
    return subprocess.run(
        [sys.executable, "-c", script, *map(str, args)],
        cwd=cwd, capture_output=True, text=True, errors="backslashreplace", timeout=RUN_TIMEOUT, env=_env(),
    )  # fmt: skip


def _exr_header(path: Path) -> tuple[dict, str]:
    """The EXR's warp_ibl attributes and its pixel type."""
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(str(path))
    assert inp is not None, oiio.geterror()
    try:
        spec = inp.spec()
        attrs = {a.name: a.value for a in spec.extra_attribs if a.name.startswith("warp_ibl:")}
        return attrs, str(spec.format)
    finally:
        inp.close()


def _leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.startswith(TEMP_PREFIX))


def _one_error_line(r: subprocess.CompletedProcess) -> str:
    assert "Traceback" not in r.stderr, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("warp-ibl: error: "), r.stderr
    return lines[0]


# ---- signals -------------------------------------------------------------------------------------------


def _lines(stream) -> queue.Queue:
    """The lines of ``stream`` as they come (None at the end), read by a thread so waiting can time out."""
    q: queue.Queue = queue.Queue()

    def read():
        for line in stream:
            q.put(line)
        q.put(None)

    threading.Thread(target=read, daemon=True).start()
    return q


@pytest.mark.parametrize("signum, status", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_during_the_passes_writes_the_image_so_far(tmp_path, signum, status):
    out = tmp_path / "long.exr"
    args = ["render", SCENE, "--time", "30", "--width", "64", "--height", "64", "-o", out]
    proc = subprocess.Popen(
        [sys.executable, "-m", "warp_ibl", *map(str, args)],
        cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env(),
    )  # fmt: skip
    try:
        errors = _lines(proc.stderr)
        seen = []
        while not (seen and seen[-1].startswith("rendering ")):  # printed when the passes start
            line = errors.get(timeout=RUN_TIMEOUT)
            assert line is not None, f"the render ended without starting: {''.join(seen)}"
            seen.append(line)
        threading.Event().wait(1.0)  # a few batches of passes
        proc.send_signal(signum)
        proc.wait(timeout=60)
        stdout = proc.stdout.read()  # one summary line: it cannot fill the pipe
    finally:
        proc.kill()
    stderr = "".join(seen) + "".join(iter(errors.get, None))
    assert proc.returncode == status, stderr
    assert "Traceback" not in stderr, stderr
    last = stderr.strip().splitlines()[-1]
    assert last.startswith("warp-ibl: interrupted after ") and last.endswith(" spp"), stderr
    spp = int(last.split()[-2])
    assert spp >= 1 and f"{spp} spp" in stdout
    attrs, _ = _exr_header(out)
    assert attrs["warp_ibl:spp"] == spp and attrs["warp_ibl:interrupted"] == 1
    assert attrs["warp_ibl:time_limit"] == 30 and attrs["warp_ibl:scene"] == SCENE.name
    image = read_image(out)
    assert image.shape == (64, 64, 3) and np.all(np.isfinite(image)) and image.max() > 0
    assert read_image(out.with_suffix(".png")).shape[:2] == (64, 64)
    assert _leftovers(tmp_path) == []


def test_a_signal_while_loading_writes_nothing(tmp_path):
    """SIGTERM while the kernels compile: status 143 at once, no file."""
    code = (
        "import os, signal, sys, time\nfrom warp_ibl.renderer import passes\n"
        "def compile(self, settings=None):\n    os.kill(os.getpid(), signal.SIGTERM)\n    time.sleep(30)\n"
        "passes.PreparedScene.compile = compile\n"
    )
    r = _driver(code, "render", SCENE, *TINY, "-o", tmp_path / "x.exr", cwd=tmp_path)
    assert r.returncode == 143, r.stderr
    assert r.stderr.strip() == "warp-ibl: interrupted before rendering: nothing written"
    assert list(tmp_path.iterdir()) == []


def test_a_second_signal_stops_at_once(tmp_path):
    """The first SIGINT only asks the passes to stop; a second one ends the run without writing."""
    code = (
        "import os, signal, sys, time\nfrom warp_ibl.renderer import passes\n"
        "def render(prepared, settings, camera=None, stop=None):\n"
        "    os.kill(os.getpid(), signal.SIGINT)\n    time.sleep(0.2)\n"
        "    print('stop set' if stop is not None and stop.is_set() else 'stop not set', flush=True)\n"
        "    os.kill(os.getpid(), signal.SIGINT)\n    time.sleep(30)\n"
        "passes.render_prepared = render\n"
    )
    r = _driver(code, "render", SCENE, *TINY, "-o", tmp_path / "x.exr", cwd=tmp_path)
    assert r.returncode == 130 and r.stdout.strip() == "stop set", (r.stdout, r.stderr)
    assert r.stderr.strip() == "warp-ibl: interrupted again: stopped without writing"
    assert list(tmp_path.iterdir()) == []


# ---- failed writes -------------------------------------------------------------------------------------


def test_a_file_size_limit_keeps_the_old_files(tmp_path):
    """A write cut short by RLIMIT_FSIZE (as a full disk would) fails with one line; the old files are intact."""
    out = tmp_path / "img.exr"
    first = _cli("render", SCENE, "--spp", "1", "--width", "64", "--height", "64", "--quiet", "-o", out, cwd=tmp_path)
    assert first.returncode == 0, first.stderr
    old = {p.name: p.read_bytes() for p in (out, out.with_suffix(".png"))}
    assert all(len(data) > FILE_SIZE_LIMIT for data in old.values())
    limit = f"import resource, sys\nresource.setrlimit(resource.RLIMIT_FSIZE, ({FILE_SIZE_LIMIT}, {FILE_SIZE_LIMIT}))\n"
    r = _driver(limit, "render", SCENE, "--spp", "2", "--seed", "5", "--width", "64", "--height", "64", "--quiet",
                "-o", out, cwd=tmp_path)  # fmt: skip
    assert r.returncode == cli.EXIT_FAILED, r.stderr
    assert "cannot write" in _one_error_line(r)
    assert {p.name: p.read_bytes() for p in (out, out.with_suffix(".png"))} == old
    assert _leftovers(tmp_path) == []


def test_a_failed_png_write_keeps_the_exr_too(tmp_path, monkeypatch, capsys):
    """The EXR and PNG are replaced together: a PNG that fails (a full disk at its flush) leaves both old files."""
    out = tmp_path / "pair.exr"
    assert cli.main(["render", str(SCENE), *TINY, "-o", str(out)]) == 0
    old = {p.name: p.read_bytes() for p in (out, out.with_suffix(".png"))}
    real_fsync, calls = os.fsync, []

    def fsync(fd):
        calls.append(fd)
        if len(calls) == 2:  # the EXR's went through; the PNG's finds the disk full
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        real_fsync(fd)

    monkeypatch.setattr(os, "fsync", fsync)
    capsys.readouterr()
    assert cli.main(["render", str(SCENE), *TINY, "--seed", "3", "-o", str(out)]) == cli.EXIT_FAILED
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "No space left on device" in err[0] and "pair.png" in err[0]
    assert {p.name: p.read_bytes() for p in (out, out.with_suffix(".png"))} == old
    assert _leftovers(tmp_path) == []


# ---- radiance and formats ------------------------------------------------------------------------------


def test_radiance_above_the_half_range_survives_the_exr(tmp_path, capsys):
    """A dome of 1e6 seen directly: the EXR switches to float32 and holds 1e6, not Inf."""
    stage = tmp_path / "bright.usda"
    stage.write_text(BRIGHT_STAGE)
    out = tmp_path / "bright.exr"
    assert cli.main(["render", str(stage), *TINY, "--max-depth", "1", "-o", str(out)]) == 0
    image = read_image(out)
    assert np.all(np.isfinite(image))
    np.testing.assert_allclose(image.max(), BRIGHT, rtol=1e-4)
    assert _exr_header(out)[1] == "float"
    hdr = tmp_path / "bright.hdr"
    assert cli.main(["render", str(stage), *TINY, "--max-depth", "1", "-o", str(hdr)]) == 0
    np.testing.assert_allclose(read_image(hdr).max(), BRIGHT, rtol=0.01)  # RGBE: 8-bit mantissas


def test_exr_pixel_type_follows_the_range(tmp_path):
    dim = np.full((4, 4, 3), 0.25, np.float32)
    write_exr(tmp_path / "dim.exr", dim)
    assert _exr_header(tmp_path / "dim.exr")[1] == "half"
    bright = dim.copy()
    bright[1, 2] = (BRIGHT, HALF_MAX * 2, 1e-7)
    write_exr(tmp_path / "bright.exr", bright, metadata={"warp_ibl:spp": 3})
    attrs, pixel_type = _exr_header(tmp_path / "bright.exr")
    assert pixel_type == "float" and attrs == {"warp_ibl:spp": 3}
    np.testing.assert_array_equal(read_image(tmp_path / "bright.exr"), bright)


@pytest.mark.parametrize(
    "name, written",
    [
        ("b.EXR", ["b.EXR", "b.png"]),
        ("c.png", ["c.png", "c.exr"]),
        ("d.jpg", ["d.jpg", "d.exr"]),
        ("e.tiff", ["e.tiff", "e.exr"]),
        ("f.hdr", ["f.hdr", "f.png"]),
        ("sub/", ["sub/default.exr", "sub/default.png"]),
        (".", ["default.exr", "default.png"]),
    ],
)
def test_output_names(tmp_path, monkeypatch, capsys, name, written):
    """Each accepted -o writes exactly the documented pair, at the exact names given."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "sub").mkdir()
    assert cli.main(["render", str(SCENE), *TINY, "-o", name]) == 0
    files = sorted(str(p.relative_to(tmp_path)) for p in tmp_path.rglob("*") if p.is_file())
    assert files == sorted(written)
    for f in written:
        assert read_image(tmp_path / f).shape[:2] == (8, 8)
    assert capsys.readouterr().out.rstrip().endswith(", ".join(written))


def test_an_existing_folder_gets_the_scene_name(tmp_path, capsys):
    """-o FOLDER writes <scene name>.exr and .png inside it (and main, called in-process, puts back the signal
    handlers it installed for the render)."""
    folder = tmp_path / "renders"
    folder.mkdir()
    handlers = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    assert cli.main(["render", str(SCENE), *TINY, "-o", str(folder)]) == 0
    assert sorted(p.name for p in folder.iterdir()) == ["default.exr", "default.png"]
    assert not (tmp_path / "renders.exr").exists()
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == handlers


def test_an_output_name_that_is_not_utf8(tmp_path, capsys):
    name = os.fsdecode(b"r\xe9sultat.exr")  # Latin-1 bytes: not UTF-8
    assert cli.main(["render", str(SCENE), *TINY, "-o", str(tmp_path / name)]) == 0
    assert (tmp_path / name).is_file() and (tmp_path / name).with_suffix(".png").is_file()
    assert "r\\xe9sultat.exr" in capsys.readouterr().out


# ---- bad input: one line, status 2 ---------------------------------------------------------------------


def _read_only(tmp_path: Path) -> Path:
    folder = tmp_path / "locked"
    folder.mkdir()
    folder.chmod(0o555)
    return folder


def _not_utf8_env(tmp_path: Path) -> Path:
    path = tmp_path / os.fsdecode(b"\xffsky.exr")
    try:
        path.touch()
    except (OSError, UnicodeError):
        pytest.skip("this file system refuses names that are not UTF-8")
    return path


BAD_INPUTS = {
    "unknown extension": lambda t: ["render", SCENE, *TINY, "-o", t / "out.txt"],
    "no extension": lambda t: ["render", SCENE, *TINY, "-o", t / "name"],
    "exposure nan": lambda t: ["render", SCENE, *TINY, "--exposure", "nan"],
    "exposure inf": lambda t: ["render", SCENE, *TINY, "--exposure", "inf"],
    "exposure 2000": lambda t: ["render", SCENE, *TINY, "--exposure", "2000"],
    "time inf": lambda t: ["render", SCENE, "--time", "inf", "--width", "8", "--height", "8"],
    "time nan": lambda t: ["render", SCENE, "--time", "nan", "--width", "8", "--height", "8"],
    "spp 0": lambda t: ["render", SCENE, "--spp", "0"],
    "seed too large": lambda t: ["render", SCENE, *TINY, "--seed", str(2**31)],
    "max depth too large": lambda t: ["render", SCENE, *TINY, "--max-depth", str(10**6)],
    "a 120 GB film": lambda t: ["render", SCENE, "--spp", "1", "--width", "100000", "--height", "100000"],
    "env name not UTF-8": lambda t: ["render", SCENE, *TINY, "--env", _not_utf8_env(t)],
    "output into /sys": lambda t: ["render", SCENE, *TINY, "-o", "/sys/out.exr"],
    "output under /sys": lambda t: ["render", SCENE, *TINY, "-o", "/sys/warp_ibl/out.exr"],
    "output into a read-only folder": lambda t: ["render", SCENE, *TINY, "-o", _read_only(t) / "out.exr"],
    "companion png is a folder": lambda t: ["render", SCENE, *TINY, "-o", _folder(t / "x.png").with_suffix(".exr")],
    "preview sdf resolution 25000": lambda t: ["preview", SCENES / "seed_csg.usda", "--sdf-resolution", "25000"],
    "preview screenshot into a read-only folder": lambda t: [
        "preview", SCENES / "seed_csg.usda", "--screenshot", _read_only(t) / "shot.png"],
    "preview screenshot into /sys": lambda t: ["preview", SCENES / "seed_csg.usda", "--screenshot", "/sys/shot.png"],
    "preview screenshot as .txt": lambda t: ["preview", SCENES / "seed_csg.usda", "--screenshot", t / "shot.txt"],
}  # fmt: skip


def _folder(path: Path) -> Path:
    path.mkdir()
    return path


@pytest.mark.parametrize("case", list(BAD_INPUTS))
def test_bad_input_is_one_line_and_status_2(tmp_path, case):
    if "read-only" in case and IS_ROOT:
        pytest.skip("root writes into read-only folders (the /sys cases cover a folder that refuses files)")
    if "/sys" in case and not os.path.isdir("/sys"):
        pytest.skip("no /sys here")
    work = tmp_path / "work"
    work.mkdir()
    args = BAD_INPUTS[case](work)
    before = sorted(p.name for p in work.rglob("*"))
    r = _cli(*args, cwd=work)
    assert r.returncode == cli.EXIT_INPUT, (r.stdout, r.stderr)
    _one_error_line(r)
    assert sorted(p.name for p in work.rglob("*")) == before  # nothing written, no temporary file left


# ---- fuzz ----------------------------------------------------------------------------------------------

# Option values, good and hostile; sizes stay small (a valid case renders a few pixels for a moment).
FUZZ_VALUES = {
    "scene": [SCENE] * 6 + ["missing.usda", ".", "/dev/null", "bad.usda", os.fsdecode(b"\xff.usda")],
    "-o": ["x.exr", "x.EXR", "x.png", "x.jpeg", "x.tif", "x.hdr", "x.txt", "x", "sub/", ".", "", "/sys/x.exr",
           "bad.usda/x.exr", os.fsdecode(b"\xfe.exr"), "-"],
    "--spp": ["1", "2", "0", "-3", "abc", "1.5", "nan", ""],
    "--time": ["0.05", "1e-9", "0", "-1", "inf", "nan", "abc"],
    "--width": ["8", "1", "0", "-2", "100000", "abc", "9" * 40],
    "--height": ["8", "3", "0", "-2", "100000", "abc"],
    "--max-depth": ["1", "3", "0", "70000", "abc"],
    "--seed": ["0", "7", "-1", str(2**31), str(2**64), "x"],
    "--threads": ["1", "2", "0", str(10**6), "abc"],
    "--exposure": ["0", "3.5", "-64", "nan", "inf", "-inf", "2000", "1e308", "abc"],
    "--env": ["missing.exr", ".", "bad.usda", "env.exr"],
    "--device": ["cpu", "cpu", "nonsense", "", "cuda:99"],
    "--strategy": ["mis", "bsdf", "bogus"],
    "--sampler": ["independent", "sobol", "???"],
}  # fmt: skip


def _fuzz_cases() -> list[list[str]]:
    """FUZZ_CASES command lines, each with one to three options drawn from FUZZ_VALUES; the rest keep the
    render tiny (one sample of 8x8 pixels)."""
    rng = random.Random(FUZZ_SEED)
    options = [o for o in FUZZ_VALUES if o != "scene"]
    cases = []
    for _ in range(FUZZ_CASES):
        chosen = {o: str(rng.choice(FUZZ_VALUES[o])) for o in rng.sample(options, rng.randint(1, 3))}
        for option, value in {"--width": "8", "--height": "8"}.items():
            chosen.setdefault(option, value)
        if "--time" not in chosen:
            chosen.setdefault("--spp", "1")
        cases.append(["render", str(rng.choice(FUZZ_VALUES["scene"])), "--quiet", *sum(chosen.items(), ())])
    return cases


def test_fuzzed_command_lines_never_crash_or_hang(tmp_path):
    """Random mixes of good and hostile option values: status 0 or 2, never a traceback, never a hang."""
    (tmp_path / "bad.usda").write_text("not a stage")
    write_exr(tmp_path / "env.exr", np.full((8, 16, 3), 0.5, np.float32))

    def run(index_args):
        index, args = index_args
        work = tmp_path / f"case{index}"
        shutil.copytree(tmp_path, work, ignore=shutil.ignore_patterns("case*"))
        try:
            return args, _cli(*args, cwd=work, timeout=120)
        except subprocess.TimeoutExpired:
            return args, None

    with ThreadPoolExecutor(max_workers=2) as pool:
        results = list(pool.map(run, enumerate(_fuzz_cases())))
    for args, r in results:
        assert r is not None, f"hung: warp-ibl {' '.join(args)}"
        assert r.returncode in (0, cli.EXIT_INPUT) and "Traceback" not in r.stderr, (args, r.returncode, r.stderr)
        if r.returncode == cli.EXIT_INPUT:  # after any warnings, the one error line
            assert r.stderr.strip().splitlines()[-1].startswith("warp-ibl: error: "), (args, r.stderr)
    assert {r.returncode for _, r in results} == {0, cli.EXIT_INPUT}  # the mix exercises both outcomes
