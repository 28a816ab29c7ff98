"""Warp's process-wide state, touched only for the duration of warp_ibl's own calls.

Warp logs every module load at INFO; ``quiet_warp()`` lowers that to warnings around warp_ibl's uploads,
compiles and launches and puts the caller's level back afterwards, so importing warp_ibl (or rendering with
it) never changes how the rest of a program's Warp code logs.
"""

from __future__ import annotations

import contextlib
import logging
import os
import sys
import tempfile
import threading

_lock = threading.Lock()
_depth = 0
_saved_level: int | None = None


@contextlib.contextmanager
def quiet_warp():
    """Warp's log level at WARNING inside the block (re-entrant; the outermost block restores it)."""
    import warp as wp

    global _depth, _saved_level
    with _lock:
        if _depth == 0:
            _saved_level = wp.config.log_level
            wp.config.log_level = max(_saved_level, logging.WARNING)
        _depth += 1
    try:
        yield
    finally:
        with _lock:
            _depth -= 1
            if _depth == 0:
                wp.config.log_level = _saved_level


# Printed by Warp's native library (to the stderr file descriptor, not through Python) when it initializes on a
# machine without the NVIDIA driver: noise for a CPU render, so it is kept only for CUDA devices.
_CUDA_DRIVER_WARNING = "Could not find or load the NVIDIA CUDA driver"


def init_warp(device: str = "cpu") -> None:
    """Initialize Warp (idempotent) without its CUDA-driver warning when the render is on the CPU.

    The warning is written by native code straight to file descriptor 2, so the descriptor is pointed at a
    temporary file while Warp initializes; every other line it wrote is passed on to stderr unchanged.
    """
    import warp as wp

    if str(device).startswith("cuda"):
        with quiet_warp():
            wp.init()
        return
    sys.stderr.flush()
    with tempfile.TemporaryFile() as captured:
        saved = os.dup(2)
        try:
            os.dup2(captured.fileno(), 2)
            with quiet_warp():
                wp.init()
        finally:
            os.dup2(saved, 2)
            os.close(saved)
        captured.seek(0)
        text = captured.read().decode("utf-8", errors="replace")
    kept = [line for line in text.splitlines() if _CUDA_DRIVER_WARNING not in line]
    if kept:
        print("\n".join(kept), file=sys.stderr)
