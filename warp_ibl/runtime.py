"""Warp's process-wide state, touched only for the duration of warp_ibl's own calls.

Warp logs every module load at INFO; ``quiet_warp()`` lowers that to warnings around warp_ibl's uploads,
compiles and launches and puts the caller's level back afterwards, so importing warp_ibl (or rendering with
it) never changes how the rest of a program's Warp code logs.
"""

from __future__ import annotations

import contextlib
import logging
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
