"""Shared fixtures: the optional ../shared data folder (real HDRIs, the Teapot asset)."""

from pathlib import Path

import pytest

# warp_ibl's SDF schema must be registered before any test touches pxr.Usd (usd-core builds its schema
# registry once); importing warp_ibl.usd registers it. Test modules that build stages with pxr rely on this.
import warp_ibl.usd  # noqa: F401

SHARED = Path(__file__).resolve().parents[1].parent / "shared"


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    if not SHARED.is_dir():
        pytest.skip(f"{SHARED} is absent: the shared HDRIs and USD assets are only in the project workspace")
    return SHARED


@pytest.fixture(scope="session")
def hdri_dir(shared_dir) -> Path:
    d = shared_dir / "hdri"
    if not d.is_dir():
        pytest.skip(f"{d} is absent")
    return d
