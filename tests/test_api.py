"""The public API as users touch it: warp_ibl.load_scene / render called twice in one process (as a notebook
does), the package boundaries (the scene description and the renderer never import pxr), and no side effects
on the caller's objects or on Warp's process-wide settings."""

import importlib
import logging
import pkgutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import warp_ibl
from warp_ibl.scene.description import Environment

ROOT = Path(__file__).resolve().parents[1]
RACE = ROOT / "usd_scenes" / "race.usda"


def _run_python(code: str) -> subprocess.CompletedProcess:
    out = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    return out


def _fresh_python(code: str) -> str:
    return _run_python(code).stdout.strip()


def test_a_cpu_render_prints_nothing_of_warps_own():
    """No "Warp CUDA warning: Could not find or load the NVIDIA CUDA driver" (nor Warp's init banner or module
    logs) around a CPU render: that warning belongs to --device cuda."""
    out = _run_python(
        """
        import warp_ibl
        from warp_ibl.scene import Scene, Shape
        warp_ibl.render(Scene(shapes=[Shape(kind="sphere")]), spp=1, width=8, height=8, threads=1)
        """
    )
    assert out.stdout == "" and out.stderr == "", (out.stdout, out.stderr)


def test_scene_description_and_renderer_do_not_import_usd():
    """The plain description, the renderer and `import warp_ibl` leave pxr out of sys.modules; loading does not."""
    printed = _fresh_python(
        """
        import sys
        import warp_ibl
        import warp_ibl.scene
        import warp_ibl.scene.description
        import warp_ibl.renderer.passes
        import warp_ibl.renderer.integrator
        import warp_ibl.geometry.scene_geometry
        import warp_ibl.lights.environment
        before = "pxr" in sys.modules
        import warp_ibl.usd
        print(before, "pxr" in sys.modules)
        """
    )
    assert printed == "False True"


def test_import_and_render_leave_warps_log_level_alone():
    """warp_ibl lowers Warp's log level only around its own calls; the caller's setting is restored."""
    printed = _fresh_python(
        """
        import logging
        import warp as wp
        wp.config.log_level = logging.ERROR
        import warp_ibl
        after_import = wp.config.log_level
        from warp_ibl.scene import Scene, Shape
        warp_ibl.render(Scene(shapes=[Shape(kind="sphere")]), spp=1, width=8, height=8, threads=1)
        print(after_import == logging.ERROR, wp.config.log_level == logging.ERROR)
        """
    )
    assert printed == "True True"


def test_public_functions_twice_in_one_process():
    """The README's calls, twice each, with the renderer sub-package imported in between (it once rebound
    warp_ibl.render to a module: "TypeError: 'module' object is not callable" the second time)."""
    first = warp_ibl.render(RACE, spp=1, width=16, height=16, threads=1)
    for info in pkgutil.walk_packages(warp_ibl.__path__, "warp_ibl."):  # every sub-package and module, as
        if not info.name.endswith("__main__"):  # `import warp_ibl.render.renderer` once shadowed the function
            importlib.import_module(info.name)

    second = warp_ibl.render(RACE, spp=1, width=16, height=16, threads=1)
    assert callable(warp_ibl.render) and callable(warp_ibl.preview) and callable(warp_ibl.load_scene)
    assert first.shape == second.shape == (16, 16, 3)
    assert np.array_equal(first, second)  # same seed, same image
    scene_a = warp_ibl.load_scene(RACE)
    scene_b = warp_ibl.load_scene(RACE)
    assert len(scene_a.shapes) == len(scene_b.shapes) > 0
    result = warp_ibl.render(scene_a, spp=2, width=16, height=16, threads=1, return_result=True)
    assert result.spp == 2 and result.image.shape == (16, 16, 3)
    again = warp_ibl.render(scene_a, spp=2, width=16, height=16, threads=1, return_result=True)
    assert np.array_equal(result.image, again.image)


def test_render_does_not_change_the_callers_scene():
    """`environment=` lights the render, not the Scene object the caller passed in."""
    scene = warp_ibl.load_scene(RACE)
    before = scene.environment
    bright = Environment(image=np.full((4, 8, 3), 50.0, dtype=np.float32), name="bright")
    lit = warp_ibl.render(scene, environment=bright, spp=1, width=8, height=8, max_depth=1, threads=1)
    assert scene.environment is before
    plain = warp_ibl.render(scene, spp=1, width=8, height=8, max_depth=1, threads=1)
    assert lit.max() > plain.max()  # the override did light the render


def test_renderer_takes_a_scene_only():
    """Only the public API and the CLI open USD: the renderer refuses a path with a clear TypeError."""
    from warp_ibl.renderer.passes import render_scene

    with pytest.raises(TypeError, match="Scene"):
        render_scene(str(RACE), spp=1)


def test_log_level_scope_is_reentrant_and_restores():
    import warp as wp

    from warp_ibl.runtime import quiet_warp

    saved = wp.config.log_level
    try:
        wp.config.log_level = logging.DEBUG
        with quiet_warp():
            assert wp.config.log_level == logging.WARNING
            with quiet_warp():
                assert wp.config.log_level == logging.WARNING
            assert wp.config.log_level == logging.WARNING
        assert wp.config.log_level == logging.DEBUG
    finally:
        wp.config.log_level = saved
