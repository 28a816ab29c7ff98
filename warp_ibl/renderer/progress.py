"""A small terminal progress bar for renders (stderr; no dependency, silent when not a terminal)."""

from __future__ import annotations

import sys


class Progress:
    def __init__(self, total: int | None, *, enabled: bool, unit_scale: int, time_limit: float | None = None):
        self.total, self.enabled, self.unit_scale, self.time_limit = total, enabled, unit_scale, time_limit
        self._shown = False

    def update(self, done: int, seconds: float) -> None:
        if not self.enabled:
            return
        rate = done * self.unit_scale / max(seconds, 1e-9) / 1e6
        if self.total:
            frac = done / self.total
        elif self.time_limit:
            frac = min(seconds / self.time_limit, 1.0)
        else:
            frac = 0.0
        bar = "#" * int(frac * 30)
        of = f"/{self.total}" if self.total else ""
        spp_rate = done / max(seconds, 1e-9)
        sys.stderr.write(f"\r[{bar:<30}] {done}{of} spp  {seconds:6.1f} s {rate:6.2f} M paths/s {spp_rate:6.1f} spp/s")
        sys.stderr.flush()
        self._shown = True

    def close(self) -> None:
        if self._shown:
            sys.stderr.write("\n")
            sys.stderr.flush()
