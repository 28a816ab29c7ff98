"""Render settings as the Python API takes them: refused when they cannot render as asked, deterministic
across thread counts (with and without the light pool), and a render stopped early keeps what it did."""

import threading

import numpy as np
import pytest
from scenes import sphere_scene, sun_env

import warp_ibl
from warp_ibl.renderer import passes
from warp_ibl.renderer.passes import PreparedScene, RenderSettings, render_prepared


@pytest.fixture(scope="module")
def scene():
    return sphere_scene(sun_env(0.3, 0.3, sky=0.2))


@pytest.mark.parametrize(
    "size",
    [(24, 17), (64, 64), (192, 192)],  # the last is past POOL_MIN_PIXELS: the light pool is used
    ids=["odd", "small", "pool"],
)
def test_thread_counts_give_identical_bytes(scene, size):
    w, h = size
    images = [warp_ibl.render(scene, spp=2, width=w, height=h, seed=3, threads=t).tobytes() for t in (1, 2, 3)]
    assert images[0] == images[1] == images[2]


def test_the_pool_rule_does_not_depend_on_threads(scene, monkeypatch):
    """The rule that once broke determinism: the pool was used at one thread count and not at another."""
    calls = []
    real = passes.wp.launch

    def spy(kernel, *args, **kwargs):
        calls.append(kernel is passes.fill_light_pool)
        return real(kernel, *args, **kwargs)

    monkeypatch.setattr(passes.wp, "launch", spy)
    used = []
    for t in (1, 2, 3):
        calls.clear()
        warp_ibl.render(scene, spp=1, width=128, height=128, threads=t)
        used.append(any(calls))
    assert used == [used[0]] * 3


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"spp": 0}, "spp must be a positive integer"),
        ({"spp": -3}, "spp must be a positive integer"),
        ({"spp": 2.5}, "spp must be a positive integer"),
        ({"time_limit": -1.0, "spp": None}, "time_limit must be a positive finite"),
        ({"time_limit": float("nan"), "spp": None}, "time_limit must be a positive finite"),
        ({"threads": -2}, "threads must be a positive integer"),
        ({"threads": 0}, "threads must be a positive integer"),
        ({"max_depth": 2.0}, "max_depth must be an integer"),
        ({"max_depth": 2**32 + 1}, "max_depth must be an integer"),
        ({"max_depth": 0}, "max_depth must be an integer"),
        ({"seed": -1}, "seed must be an integer from 0"),
        ({"seed": 2**32}, "seed must be an integer from 0"),
        ({"seed": 1.5}, "seed must be an integer from 0"),
        ({"width": 0}, "width must be a positive integer"),
        ({"height": True}, "height must be a positive integer"),
        ({"width": 100_000, "height": 100_000}, "pixels; at most"),
        ({"strategy": "best"}, "strategy must be one of"),
        ({"env_sampling": "cdf"}, "env_sampling must be one of"),
        ({"sampler": "lowdiscrepancy"}, "sampler must be one of"),
    ],
)
def test_bad_settings_are_refused_before_any_work(scene, kwargs, message):
    args = {"spp": 1, "width": 8, "height": 8, **kwargs}
    with pytest.raises(ValueError, match=message):
        warp_ibl.render(scene, **args)


def test_a_film_larger_than_free_memory_is_refused_up_front(monkeypatch):
    monkeypatch.setattr(passes.os, "sysconf", lambda name: 1024 if name == "SC_AVPHYS_PAGES" else 4096)
    with pytest.raises(MemoryError, match="40000x40000 film needs about"):
        passes.check_film_memory(40_000, 40_000)


def test_seed_range_ends_are_distinct_images(scene):
    a = warp_ibl.render(scene, spp=1, width=16, height=16, seed=0)
    b = warp_ibl.render(scene, spp=1, width=16, height=16, seed=passes.SEED_MAX)
    assert not np.array_equal(a, b)


def test_a_stopped_render_returns_the_passes_it_finished(scene):
    """The stop event (Ctrl-C in the CLI) ends the render after the passes in flight; the image is the
    average of the passes done, exactly as a render asked for that many passes."""
    prepared = PreparedScene(scene, "cpu")
    stop = threading.Event()
    settings = RenderSettings(width=32, height=32, spp=None, time_limit=60.0, max_depth=3, threads=2)
    timer = threading.Timer(0.5, stop.set)
    timer.start()
    result = render_prepared(prepared, settings, stop=stop)
    timer.cancel()
    assert result.interrupted and 1 <= result.spp and result.seconds < 30
    full = render_prepared(prepared, RenderSettings(width=32, height=32, spp=result.spp, max_depth=3, threads=2))
    assert not full.interrupted
    np.testing.assert_array_equal(result.image, full.image)
