"""The run recorded for the 3D view: what `sim.view` draws, sampled from the plant.

`TraceRecorder(plant)` keeps, every `period_s` (10 Hz by default) of the plant's clock, the
joint angles, the executed bucket-tip position (site frame), the material ledger (bucket,
truck, spilled, removed; bank m^3), the soil force and the phase when the caller knows it;
every `terrain_period_s` (1 s) the cells of the present terrain and of the truck's load that
changed since the last record. Its `trace()` is the dict `sim.view` renders and
`trace.json` holds.

It is made for a real-time loop: `maybe_sample()` is one comparison when nothing is due, a
sample reads a few floats, a terrain record is one numpy block-minimum and a compare over a
view grid of 25 cm cells (80 x 80 for the default 10 m around the machine). Nothing here
reads a clock; times come from the plant (`plant.t_s`, seconds since it started).

Trace format (version 2; `sim.view` also reads the version-1 traces of `sim.lockstep`):

    v, source, t0_monotonic_s (the simulator's start on the host's monotonic clock, when
    known), t_s[], joints{boom, arm, bucket, swing}[] (rad), tip[] ([X, Y, H] m, site frame),
    phase[] (or null), bucket_m3[], truck_m3[], spilled_m3[], removed_m3[], soil_force_n[],
    machine{geometry, x_m, y_m, h_m, heading_rad (grid azimuth of the body x axis at swing 0)},
    terrain_axes{x[], y[]} (cell centres, site X and Y),
    terrain[]: the first {t_s, h[[...]]} in full, then {t_s, i[], h[]}: flat indices (row-major,
    X then Y) and new heights of the cells that changed,
    truck (bed summary with wall_m and cell_m, or null), truck_corners,
    truck_load[]: {t_s, i[], v[]} the bed cells' bank m^3 that changed, swell (loose / bank).
"""

from __future__ import annotations

import math

import numpy as np

from daemon.shared.settings import JOINT_NAMES
from sim.linkage import pins_record

TRACE_VERSION = 2
SAMPLE_PERIOD_S = 0.1
TERRAIN_PERIOD_S = 1.0
VIEW_CELL_M = 0.25  # the view's terrain cells
VIEW_HALF_M = 10.0  # the view's terrain reaches this far from the swing axis (the reach is 9.9 m)
TERRAIN_TOLERANCE_M = 0.002  # a cell that moved less than this is not recorded again


def _window(terrain, centre_x_m: float, centre_y_m: float, half_m: float, cell_m: float):
    """Index ranges of the terrain cells within `half_m` of the centre, in whole view blocks,
    and the block size in cells."""
    step = max(1, round(cell_m / terrain.cell_m))
    nx, ny = terrain.heights_m.shape
    i0 = max(int(math.floor((centre_x_m - half_m - terrain.x0_m) / terrain.cell_m)), 0)
    j0 = max(int(math.floor((centre_y_m - half_m - terrain.y0_m) / terrain.cell_m)), 0)
    i1 = min(int(math.ceil((centre_x_m + half_m - terrain.x0_m) / terrain.cell_m)), nx)
    j1 = min(int(math.ceil((centre_y_m + half_m - terrain.y0_m) / terrain.cell_m)), ny)
    i1 = i0 + (i1 - i0) // step * step
    j1 = j0 + (j1 - j0) // step * step
    if i1 <= i0 or j1 <= j0:
        raise ValueError("the terrain grid does not cover the machine")
    return i0, i1, j0, j1, step


def view_grid(terrain, i0: int, i1: int, j0: int, j1: int, step: int) -> np.ndarray:
    """The terrain resampled to view blocks: the lowest cell of each block, so that a trench
    narrower than a view cell still shows."""
    h = terrain.heights_m[i0:i1, j0:j1]
    nx, ny = h.shape[0] // step, h.shape[1] // step
    return h.reshape(nx, step, ny, step).min(axis=(1, 3))


class TraceRecorder:
    """Samples an `ExcavatorPlant` for the view (see the module docstring)."""

    def __init__(self, plant, *, period_s: float = SAMPLE_PERIOD_S, terrain_period_s: float = TERRAIN_PERIOD_S,
                 t0_monotonic_s: float | None = None, source: str = "sim", swell: float | None = None,
                 view_half_m: float = VIEW_HALF_M, view_cell_m: float = VIEW_CELL_M):
        if period_s <= 0 or terrain_period_s <= 0:
            raise ValueError("recording periods must be > 0 s")
        self.plant = plant
        self.period_s = period_s
        self.terrain_period_s = terrain_period_s
        self._next_s = plant.t_s
        self._next_terrain_s = plant.t_s
        p = plant.placement
        g = plant.geometry
        self.t: list[float] = []
        self.joints: dict[str, list[float]] = {n: [] for n in JOINT_NAMES}
        self.tip: list[list[float]] = []
        self.phase: list[str | None] = []
        self.volumes: dict[str, list[float]] = {k: [] for k in ("bucket_m3", "truck_m3", "spilled_m3", "removed_m3")}
        self.soil_force_n: list[float] = []
        self.terrain_frames: list[dict] = []
        self.truck_frames: list[dict] = []
        self.meta = {
            "v": TRACE_VERSION,
            "source": source,
            "t0_monotonic_s": t0_monotonic_s,
            "machine": {
                "boom_length_m": g.boom_length_m, "arm_length_m": g.arm_length_m, "bucket_length_m": g.bucket_length_m,
                "foot_forward_m": g.boom_foot_forward_m, "foot_height_m": g.boom_foot_height_m,
                "bucket_width_m": g.bucket_width_m, "pins": pins_record(plant.front.pins),
                "x_m": p.x_m if p else 0.0, "y_m": p.y_m if p else 0.0, "h_m": p.h_m if p else 0.0,
                "heading_rad": p.heading_rad if p else 0.0,
            },
            "swell": swell if swell is not None else (plant.soil.soil.swell if plant.soil is not None else None),
        }
        self._terrain_last: np.ndarray | None = None
        self._window = None
        terrain = plant.terrain
        if terrain is not None:
            cx, cy = (p.x_m, p.y_m) if p else (terrain.x0_m + 0.5 * terrain.shape[0] * terrain.cell_m,
                                               terrain.y0_m + 0.5 * terrain.shape[1] * terrain.cell_m)
            self._window = _window(terrain, cx, cy, view_half_m, view_cell_m)
            i0, i1, j0, j1, step = self._window
            xs, ys = terrain.axes()
            self.meta["terrain_axes"] = {
                "x": np.round(xs[i0:i1].reshape(-1, step).mean(axis=1), 3).tolist(),
                "y": np.round(ys[j0:j1].reshape(-1, step).mean(axis=1), 3).tolist(),
            }
        truck = plant.truck
        self._truck_last: np.ndarray | None = None
        if truck is not None:
            self.meta["truck"] = dict(truck.summary(), wall_m=truck.wall_m, cell_m=truck.cell_m,
                                      load_shape=list(truck.load.shape))
            self.meta["truck_corners"] = [list(c) for c in truck.corners()]
        else:
            self.meta["truck"] = None
            self.meta["truck_corners"] = None

    # -- recording ---------------------------------------------------------------------------

    @property
    def next_sample_s(self) -> float:
        """The plant time of the next sample (`maybe_sample` records none before it)."""
        return self._next_s

    def maybe_sample(self, phase: str | None = None) -> bool:
        """Record if a sample is due on the plant's clock; True when one was recorded."""
        if self.plant.t_s + 1e-9 < self._next_s:
            return False
        self.sample(phase)
        return True

    def sample(self, phase: str | None = None) -> None:
        plant = self.plant
        t = plant.t_s
        self._next_s = max(self._next_s + self.period_s, t + 0.5 * self.period_s)
        self.t.append(round(t, 4))
        joints = plant.joints
        for name, series in self.joints.items():
            series.append(round(joints[name].angle_rad, 5))
        if plant.placement is not None:
            self.tip.append([round(v, 4) for v in plant.tip_site()])
        else:
            x, z, _ = plant.tip_body()
            self.tip.append([round(x, 4), 0.0, round(z, 4)])
        self.phase.append(phase)
        led = plant.ledger
        self.volumes["bucket_m3"].append(round(led.bucket_m3, 5))
        self.volumes["truck_m3"].append(round(led.truck_m3, 5))
        self.volumes["spilled_m3"].append(round(led.spilled_m3, 5))
        self.volumes["removed_m3"].append(round(led.removed_m3, 5))
        self.soil_force_n.append(round(plant.soil_force_n, 1))
        if t + 1e-9 >= self._next_terrain_s:
            self._next_terrain_s = max(self._next_terrain_s + self.terrain_period_s, t + 0.5 * self.terrain_period_s)
            self.record_terrain()

    def record_terrain(self) -> None:
        """Record the terrain and truck-load cells that changed (all of them the first time)."""
        t = round(self.plant.t_s, 4)
        if self._window is not None:
            grid = view_grid(self.plant.terrain, *self._window)
            if self._terrain_last is None:
                self.terrain_frames.append({"t_s": t, "h": np.round(grid, 3).tolist()})
                self._terrain_last = grid.copy()
            else:
                changed = np.flatnonzero(np.abs(grid - self._terrain_last).ravel() >= TERRAIN_TOLERANCE_M)
                if changed.size:
                    flat = grid.ravel()
                    self.terrain_frames.append({"t_s": t, "i": changed.tolist(), "h": np.round(flat[changed], 3).tolist()})
                    self._terrain_last.ravel()[changed] = flat[changed]
        truck = self.plant.truck
        if truck is not None:
            load = truck.load
            last = self._truck_last if self._truck_last is not None else np.zeros_like(load)
            changed = np.flatnonzero(np.abs(load - last).ravel() > 1e-6)
            if changed.size:
                flat = load.ravel()
                self.truck_frames.append({"t_s": t, "i": changed.tolist(), "v": np.round(flat[changed], 5).tolist()})
                self._truck_last = load.copy()

    # -- the result --------------------------------------------------------------------------

    def trace(self) -> dict:
        """The recorded run (closing with the present state, so that the end is in it)."""
        if not self.t or self.t[-1] < round(self.plant.t_s, 4):
            self.sample(self.phase[-1] if self.phase else None)
        self.record_terrain()
        out = dict(self.meta)
        out.update({
            "t_s": self.t,
            "joints": self.joints,
            "tip": self.tip,
            "phase": self.phase if any(p is not None for p in self.phase) else None,
            "soil_force_n": self.soil_force_n,
            "terrain": self.terrain_frames,
            "truck_load": self.truck_frames,
        })
        out.update(self.volumes)
        if out.get("truck") is not None:
            out["truck"] = dict(out["truck"], load_m3=self.plant.truck.load_m3)
        return out
