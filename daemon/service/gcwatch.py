"""The garbage collector's pauses, watched: how long each collection held the process.

A full collection walks every tracked object and runs on whichever thread allocates, so it
lands inside a control tick as often as not; one of 50-100 ms makes every sensor look
silent. `GcPauses` times each collection (`gc.callbacks`) by generation and keeps the count,
the total and the longest, and the last collection's end, so a slow tick can say whether a
collection ran inside it. The service reports them in its run report (`gc`).
"""

from __future__ import annotations

import gc
import time


class GcPauses:
    def __init__(self, clock=time.perf_counter):
        self.clock = clock
        self.count = [0, 0, 0]
        self.total_s = [0.0, 0.0, 0.0]
        self.max_s = [0.0, 0.0, 0.0]
        self.last_end_s: float | None = None
        self.last_s = 0.0
        self.last_generation = -1
        self._t0: float | None = None
        self._installed = False

    def install(self) -> GcPauses:
        if not self._installed:
            gc.callbacks.append(self._callback)
            self._installed = True
        return self

    def remove(self) -> None:
        if self._installed:
            gc.callbacks.remove(self._callback)
            self._installed = False

    def _callback(self, phase: str, info: dict) -> None:
        now = self.clock()
        if phase == "start":
            self._t0 = now
            return
        if self._t0 is None:
            return
        g = min(max(int(info.get("generation", 0)), 0), 2)
        d = now - self._t0
        self._t0 = None
        self.count[g] += 1
        self.total_s[g] += d
        self.max_s[g] = max(self.max_s[g], d)
        self.last_end_s, self.last_s, self.last_generation = now, d, g

    def during(self, t_start_s: float) -> tuple[int, float] | None:
        """(generation, seconds) of a collection that ended at or after `t_start_s` (same
        clock), or None."""
        if self.last_end_s is not None and self.last_end_s >= t_start_s:
            return self.last_generation, self.last_s
        return None

    def summary(self) -> dict:
        return {f"gen{g}": {"count": self.count[g], "total_ms": round(1e3 * self.total_s[g], 3),
                            "max_ms": round(1e3 * self.max_s[g], 3)} for g in range(3)}
