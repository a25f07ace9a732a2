"""The work cycle's records: the completed cycles (`CycleRecord`), the passes as planned (for
the 3D view), the tip's tracking error (`Tracking`, with the contour error
`path_distance_m`), and each pass's swept cutting edge, which lowers the machine's terrain
at the pass's end and goes to the as-built record (`PassDone`, handed to `on_pass`).
`CycleRecords` keeps them. Pure: no clock, no bus; times come in as arguments."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from daemon.cycle.machine import body_frame
from daemon.cycle.site import SiteModel
from daemon.planning import Plan
from daemon.shared.product_model.protection import cutting_edge_site

SHAPING_NEAR_DESIGN_M = 0.03  # a planned tip this close above the design is shaping it
# The contour error looks for the nearest point of the planned path this many samples either
# side of the plan's present one (samples are about 1-3 cm apart).
PATH_WINDOW_SAMPLES = 100
# A planned pass is kept for the 3D view with at most about this many points.
PLANNED_POINTS = 200


@dataclass(frozen=True)
class PassDone:
    """A finished pass, as the as-built record takes it (`WorkCycle.on_pass`): the cells its
    cutting edge lowered in the machine's terrain (a `terrain.Cut`), when it started and
    ended (the tick's clock), its pattern, the smallest clearance of the bucket above the
    design that design protection saw during it (None without a design), its cycle."""

    cut: Any
    t_start_s: float
    t_end_s: float
    mode: str
    min_clearance_m: float | None
    cycle: int


@dataclass
class CycleRecord:
    """One completed cycle: from leaving for the start point to the end of the dump."""

    index: int
    mode: str
    t_start_s: float
    t_end_s: float
    cut_m3: float  # the pass's cut, from the machine's terrain
    start_x_m: float  # body x of the start point
    depth_m: float
    load_index: int

    @property
    def duration_s(self) -> float:
        return self.t_end_s - self.t_start_s

    def to_dict(self) -> dict:
        return {"index": self.index, "mode": self.mode, "t_start_s": self.t_start_s, "t_end_s": self.t_end_s,
                "duration_s": self.duration_s, "cut_m3": self.cut_m3, "start_x_m": self.start_x_m,
                "depth_m": self.depth_m, "load_index": self.load_index}


@dataclass
class Tracking:
    """Tip tracking error (estimated tip against the plan's tip at the plan's clock)."""

    squares: dict[str, float] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)
    maxima: dict[str, float] = field(default_factory=dict)

    def add(self, kind: str, error_m: float) -> None:
        self.squares[kind] = self.squares.get(kind, 0.0) + error_m * error_m
        self.counts[kind] = self.counts.get(kind, 0) + 1
        self.maxima[kind] = max(self.maxima.get(kind, 0.0), error_m)

    def rms_m(self, kind: str) -> float | None:
        n = self.counts.get(kind, 0)
        return math.sqrt(self.squares[kind] / n) if n else None

    def to_dict(self) -> dict:
        return {k: {"rms_m": self.rms_m(k), "max_m": self.maxima[k], "samples": self.counts[k]} for k in self.counts}


def path_steps(path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The planned tip path's steps, as `path_distance_m` takes them: each one's dx, dz and
    squared length (1 where it is 0)."""
    dx, dz = np.diff(path.x_m), np.diff(path.z_m)
    length2 = dx * dx + dz * dz
    return dx, dz, np.where(length2 > 0.0, length2, 1.0)


def path_distance_m(path, index: int, x_m: float, z_m: float, window: int = PATH_WINDOW_SAMPLES,
                    steps: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None) -> float:
    """Distance from (x, z) to the planned tip path near sample `index` (its segments within
    `window` samples either side): the contour error, whatever the plan's clock says.
    `steps`: the path's `path_steps`, when the caller keeps them (every tick of a pass)."""
    lo, hi = max(index - window, 0), min(index + window + 1, len(path.x_m))
    px, pz = path.x_m[lo:hi], path.z_m[lo:hi]
    if px.size < 2:
        return math.hypot(x_m - float(px[0]), z_m - float(pz[0]))
    ax, az = px[:-1], pz[:-1]
    if steps is None:
        dx, dz = np.diff(px), np.diff(pz)
        length2 = dx * dx + dz * dz
        length2 = np.where(length2 > 0.0, length2, 1.0)
    else:
        dx, dz, length2 = (a[lo:hi - 1] for a in steps)
    f = np.clip(((x_m - ax) * dx + (z_m - az) * dz) / length2, 0.0, 1.0)
    return float(np.min(np.hypot(ax + f * dx - x_m, az + f * dz - z_m)))


class CycleRecords:
    """The cycles done, the passes as planned, the tracking error, and the pass under way's
    swept cutting edge (a sample per tick), its start and its smallest clearance above the
    design."""

    def __init__(self, site: SiteModel, geometry):
        self.site = site
        self.geometry = geometry
        self.cycles: list[CycleRecord] = []
        self.tracking = Tracking()
        self.sweep = site.sweep()  # the pass's cutting edge, a sample per tick
        # the passes as planned, in the site frame, for the 3D view (`WorkCycle.planned`)
        self.planned: list[dict] = []
        self._plan_seen: Plan | None = None
        self._steps: tuple | None = None  # (a plan's path, its `path_steps`), for the contour error
        self.pass_t_start_s: float | None = None
        self.pass_min_clearance_m: float | None = None
        # Told of every finished pass that cut something (the as-built record). It is called
        # in the tick: it must only hand the pass on (a queue), never write to disk itself.
        self.on_pass: Callable[[PassDone], None] | None = None

    def new_plan(self, plan: Plan | None) -> bool:
        """Whether `plan` is another than the one seen last (then it is the one seen)."""
        if plan is self._plan_seen:
            return False
        self._plan_seen = plan
        return True

    def add_plan(self, plan: Plan, frame, t_s: float, cycle: int) -> None:
        """A pass as planned, in the dig line's body `frame`, kept for the 3D view."""
        path = plan.path
        step = max(1, len(path.x_m) // PLANNED_POINTS)
        x, z = path.x_m[::step], path.z_m[::step]
        pts = frame.to_site_array(np.column_stack([x, np.zeros_like(x), z]))
        self.planned.append({"t_s": round(t_s, 3), "kind": plan.mode, "cycle": cycle,
                             "points": np.round(pts, 3).tolist()})

    def pass_begins(self, t_s: float) -> None:
        self.pass_t_start_s, self.pass_min_clearance_m = t_s, None

    def add_edge(self, state) -> None:
        """The cutting edge where the estimated tip is, a sample of the pass's sweep."""
        tip = state.tip_body
        if tip is None:
            return
        # the estimate's own frame where it has one: the same pose and swing, the same numbers
        frame = getattr(state, "frame", None) or body_frame(state, state.joints["swing"].angle_rad, self.geometry)
        left, right = cutting_edge_site(frame, tip.x_m, tip.z_m, self.geometry.bucket_width_m)
        self.sweep.add(left, right)

    def add_clearance(self, clearance_m: float | None) -> None:
        """The bucket's clearance above the design in this tick (None: not known)."""
        if clearance_m is not None and (self.pass_min_clearance_m is None or clearance_m < self.pass_min_clearance_m):
            self.pass_min_clearance_m = clearance_m

    def track(self, plan: Plan | None, plan_t_s: float, tip) -> None:
        """The estimated tip against the plan's tip at the plan's clock `plan_t_s`."""
        if plan is None or tip is None:
            return
        want = plan.pose_at(plan_t_s)
        err = math.hypot(tip.x_m - want.x_m, tip.z_m - want.z_m)
        seg = plan.segment_at(plan_t_s)
        design = plan.request.design
        near = design is not None and want.z_m - design.z_at(want.x_m) < SHAPING_NEAR_DESIGN_M
        self.tracking.add(seg, err)
        if near and seg != "approach":
            self.tracking.add("along_design", err)
            # off the path rather than behind on it: a tip held back by the soil (the plan's
            # clock slowed) lags along the path it follows, which is not a shaping error
            path = plan.path
            if self._steps is None or self._steps[0] is not path:
                self._steps = (path, path_steps(path))
            self.tracking.add("along_design_path", path_distance_m(path, plan.index_at(plan_t_s), tip.x_m, tip.z_m,
                                                                   steps=self._steps[1]))

    def record_sweep(self):
        """The pass's swept cutting edge lowers the machine's terrain: the `Cut`, or None."""
        return self.site.record_sweep(self.sweep)

    def pass_ends(self, cut, t_s: float, mode: str, cycle: int) -> None:
        """The pass that made `cut` (None: nothing) ended at `t_s`: the as-built record is
        told of a cut that lowered some cells; the next pass starts afresh."""
        if cut is not None:
            if len(cut.cells) and self.on_pass is not None:
                self.on_pass(PassDone(cut, self.pass_t_start_s if self.pass_t_start_s is not None else t_s, t_s,
                                      mode, self.pass_min_clearance_m, cycle))
        self.pass_t_start_s, self.pass_min_clearance_m = None, None
