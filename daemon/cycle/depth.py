"""The automatic depth: the depth of excavation from the measured excavation speed and stalls.

Seed 3.7 sets the depth in two steps: an approximate depth from the dipper coefficient K_d
(Table 2; `daemon.planning.soil.approximate_depth_m`), then the operator's fine-tuning "according
to the excavation speed". The seed leaves the link between the two to future work; this module
is the machine's own fine-tuning, for a job that asks for it (`JobRequest.auto_depth`, off by
default), within the operator's bounds (`JobRequest.depth_bounds_m`). The signal is the plan's
clock in the excavate phase (`daemon.cycle.clock.PlanClock.pass_speed`): it runs at real time
while the bucket follows its plan and slows as the soil holds the bucket back. The rule
(docs/work-cycle.md, "Automatic depth"):

- a pass that stalls is eased at once, 30 % shallower (`STALL_DEPTH_FACTOR`, what the
  scripted operator does), the rest of the pass regenerated from the bucket's pose; a pass
  that stalls again is held where the bucket is, not at its depth (in difficult soil a
  regenerated pass 5 cm deep stalled as the 44 cm one had): the next passes are made 30 %
  shallower still and the pass is left to the operator (end_pass);
- a pass whose clock ran slower than `SLOW_SPEED` over the excavate phase makes the next
  passes `EASE_FACTOR` shallower;
- a pass that ran at `FAST_SPEED` or more with the bucket less than `FULL_FILL` full (loose,
  of the heaped capacity) makes them deeper, in proportion to what the bucket lacked, at most
  by `DEEPEN_MAX_FACTOR`;
- between the two speeds nothing changes; a depth that stalled or ran slow is a ceiling for
  the rest of the job (the depth goes back no deeper than `STALL_DEPTH_FACTOR` of a pass's
  start depth that stalled, `EASE_FACTOR` of one that ran slow) until the operator sets a
  depth; no change smaller than `MIN_CHANGE_M` is made. So the depth settles instead of
  swinging about the depth the soil allows (the clock gives little warning of a stall: in
  difficult soil a pass 17 cm deep ran at 0.98, one of 22 cm stalled).

The rule judges the passes of the excavating patterns (`JUDGED_MODES`: upward, downward,
trench); a shaping pass follows the design, not a depth. No pass is made deeper than one
bucket load allows (the semicircle of seed Fig. 6 that sweeps
one load: the planner refuses a deeper one). Pure: numbers in, a `DepthChange` or None out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from daemon.cycle.job import JobRequest
from daemon.planning.excavation import EXCAVATION_MODES
from daemon.planning.soil import pass_area_m2, semicircle_depth_m, soil_class

JUDGED_MODES = EXCAVATION_MODES
# A stalled pass: 30 % off the depth at once (the scripted operator's easing too).
STALL_DEPTH_FACTOR = 0.7
# The plan clock's mean speed over a pass's excavate phase (1: real time). Measured on the demo
# job (lockstep, seed 1): passes that did not stall 0.91-0.99, in relatively easy soil and in
# difficult soil at 5 cm alike; the passes that stalled and were eased 0.30-0.71.
SLOW_SPEED = 0.8
FAST_SPEED = 0.9
EASE_FACTOR = 0.85  # a slow pass: the next passes this much of its depth
# A bucket less full than this (loose volume over the heaped capacity; issue 26's fill target
# is 0.9-1.1) after a fast pass: the next passes deeper, by FULL_FILL / fill, at most by ...
FULL_FILL = 0.9
DEEPEN_MAX_FACTOR = 1.5
MIN_CHANGE_M = 0.01


@dataclass(frozen=True)
class DepthChange:
    """A change the rule makes: from `old_m` to `new_m` (m below the terrain at the start),
    `why` ("stalled": the pass under way regenerated at the new depth; "stalled_again": for the
    next passes, the pass under way left to the operator; "slow"; "fast"), the plan clock's mean speed over the pass's excavate
    phase so far (1: real time) and the bucket's fill (loose, of the heaped capacity; None
    while the pass is under way)."""

    old_m: float
    new_m: float
    why: str
    speed: float | None
    fill: float | None

    def to_dict(self) -> dict:
        return {"old_m": self.old_m, "new_m": self.new_m, "why": self.why, "speed": self.speed, "fill": self.fill}


class AutoDepth:
    """The rule's state for one job: the bounds, the ceiling a slow or stalled depth left, the
    pass under way's start depth and whether it stalled, and the changes made."""

    def __init__(self, low_m: float, high_m: float, deepest_m: float, capacity_m3: float, swell: float):
        """`low_m`..`high_m`: the operator's bounds (m); `deepest_m`: the deepest pass one
        bucket load allows (the planner's semicircle depth for the job's soil);
        `capacity_m3`: the bucket's heaped capacity; `swell`: the job's soil class's (loose /
        bank volume)."""
        self.low_m, self.high_m = low_m, high_m
        self.deepest_m = deepest_m
        self.capacity_m3 = capacity_m3
        self.swell = swell
        self.ceiling_m = math.inf  # no deeper than this (below a depth that stalled or ran slow)
        self.start_m: float | None = None  # the depth the pass under way began with
        self.stalled = 0  # how often the pass under way stalled
        self.changes: list[DepthChange] = []

    @classmethod
    def for_job(cls, job: JobRequest, geometry) -> AutoDepth:
        """The rule for `job` on a machine of `geometry` (its bucket)."""
        soil = soil_class(job.soil)
        deepest = semicircle_depth_m(pass_area_m2(soil, geometry))
        return cls(*job.depth_bounds_m, deepest, geometry.bucket_capacity_m3, soil.swell)

    def fill(self, cut_m3: float) -> float:
        """The bucket's fill after a pass that cut `cut_m3` (bank): loose, of the heaped capacity."""
        return cut_m3 * self.swell / self.capacity_m3

    def bounds(self, low_m: float, high_m: float) -> None:
        """The operator set new bounds."""
        self.low_m, self.high_m = low_m, high_m

    def operator_set(self) -> None:
        """The operator set the depth: the ceiling is forgotten, the rule goes on from there."""
        self.ceiling_m = math.inf

    def pass_begins(self, depth_m: float) -> None:
        self.start_m, self.stalled = depth_m, 0

    def _change(self, old_m: float, new_m: float, why: str, speed: float | None, fill: float | None) -> DepthChange | None:
        new_m = min(max(new_m, self.low_m), self.high_m)
        if abs(new_m - old_m) < MIN_CHANGE_M:
            return None
        change = DepthChange(old_m, new_m, why, speed, fill)
        self.changes.append(change)
        return change

    def on_stall(self, depth_m: float, speed: float | None) -> DepthChange | None:
        """The pass under way (planned for `depth_m`) has stalled: the depth 30 % shallower
        ("stalled" the first time in the pass, "stalled_again" the second), or None when the
        lower bound leaves none or the pass was left to the operator already (its stall on
        the way out is no matter of the depth)."""
        self.stalled += 1
        if self.stalled > 2:
            return None
        start = self.start_m if self.start_m is not None else depth_m
        self.ceiling_m = min(self.ceiling_m, STALL_DEPTH_FACTOR * start)
        why = "stalled" if self.stalled == 1 else "stalled_again"
        return self._change(depth_m, STALL_DEPTH_FACTOR * depth_m, why, speed, None)

    def on_pass_done(self, depth_m: float, speed: float | None, fill: float) -> DepthChange | None:
        """The pass (last planned for `depth_m`) is done with the clock's mean `speed` over
        its excavate phase and the bucket `fill` full: the next passes' depth, or None."""
        if self.stalled or speed is None:
            return None  # eased already while it was under way
        if speed < SLOW_SPEED:
            self.ceiling_m = min(self.ceiling_m, EASE_FACTOR * depth_m)
            return self._change(depth_m, EASE_FACTOR * depth_m, "slow", speed, fill)
        if speed >= FAST_SPEED and fill < FULL_FILL:
            upper = min(self.high_m, self.deepest_m, self.ceiling_m)
            deeper = min(upper, depth_m * min(DEEPEN_MAX_FACTOR, FULL_FILL / max(fill, 1e-3)))
            if deeper > depth_m:
                return self._change(depth_m, deeper, "fast", speed, fill)
        return None
