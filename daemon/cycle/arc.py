"""The ground along the swing: the present terrain and the design under the bucket wherever a
swing carries it, so that the motions that swing keep the bucket clear of them along their
real path, not only in the boom plane they were planned in.

A plan is drawn in one boom plane (seed 3.4(1): traveling mode); the swing turns that plane on
a loop of its own while the front follows the plan. `SwingGround` holds, for one swing from an
angle to its target, the highest ground under the bucket's width at each body x, at every
swing angle on the way (`ArcTable`), and answers two questions every tick:

- how far the plan's clock may run before the bucket (its outline, `kinematics.BUCKET_PROFILE`)
  comes nearer than the margin to the ground under any swing angle still to come (`plan_until`):
  the front goes down toward a start point in a cut only once the swing is there;
- how far the swing may turn with the bucket where it is now before its outline comes nearer
  than the margin to the ground on the way (`fence`): a bucket low after a pass swings only as
  far as it clears the soil beside the cut.

Neither lets the bucket go nearer the ground than it already is (a bucket resting on the
ground at the start may rise and swing clear). The ground is the machine's own terrain
(`SiteModel.terrain`, lowered by every pass) or the design where that is higher. Pure: no
clock, no bus.
"""

from __future__ import annotations

import math

import numpy as np

from daemon.cycle.machine import body_frame
from daemon.cycle.site import SiteModel
from daemon.shared.geometry import kinematics as kin
from daemon.shared.geometry.profile import Polyline
from daemon.shared.product_model.terrain import TerrainGrid

try:  # the C build of the two queries a tick makes (pyproject.toml: optional)
    from daemon.shared.product_model import _native
except ImportError:  # pragma: no cover - a machine without a C compiler at install
    _native = None

# The swing angles of a table are this far apart (rad; 0.12 m at 6 m), its body x this far (m).
ARC_STEP_RAD = 0.02
X_STEP_M = 0.1
# Points across the bucket's width at which the ground is read (both side plates and the middle).
ACROSS = 3
# The table's body x reach this far beyond the bucket's outline on the plan and where it is (m).
X_BEYOND_M = 0.5
# A clearance this much below where the bucket stands counts as going nearer the ground (m).
NEARER_M = 0.005


def ground_grid(site: SiteModel) -> TerrainGrid:
    """The machine's terrain with the design where that is higher (a fill), as one grid."""
    h = np.fmax(site.terrain.h_m, site.design_heights)
    t = site.terrain
    return TerrainGrid(t.x0_m, t.y0_m, t.cell_m, h, "ground")


class ArcTable:
    """The highest ground (body z) under the bucket's width at each body x of `x_m`, at each
    swing angle from `start_rad` to `target_rad` (`angles`, in the order the swing meets
    them), and, row by row, the highest over the rest of the way (`ahead`)."""

    def __init__(self, state, grid: TerrainGrid, geometry, start_rad: float, target_rad: float, x_m: np.ndarray):
        way = math.remainder(target_rad - start_rad, 2 * math.pi)
        n = max(2, int(math.ceil(abs(way) / ARC_STEP_RAD)) + 1)
        self.start_rad, self.way_rad = start_rad, way
        self.offsets = np.linspace(0.0, way, n)  # from the start, signed as the way
        self.x_m = x_m
        ys = np.linspace(0.5 * geometry.bucket_width_m, -0.5 * geometry.bucket_width_m, ACROSS)
        body = np.zeros((x_m.size * ACROSS, 3))
        body[:, 0] = np.repeat(x_m, ACROSS)
        body[:, 1] = np.tile(ys, x_m.size)
        # the body frame's axes at every angle, then the points' plan positions all at once
        frames = [body_frame(state, start_rad + off, geometry) for off in self.offsets]
        pin = np.array([[f.pin.x_m, f.pin.y_m, f.pin.h_m] for f in frames])  # (angles, 3)
        ex, ey, ez = (np.array([getattr(f, axis) for f in frames]) for axis in ("ex", "ey", "ez"))
        bx, by = body[:, 0], body[:, 1]
        sx = pin[:, 0:1] + bx * ex[:, 0:1] + by * ey[:, 0:1]
        sy = pin[:, 1:2] + bx * ex[:, 1:2] + by * ey[:, 1:2]
        h = grid.heights_at(sx.ravel(), sy.ravel()).reshape(sx.shape)
        # the ground's body z at each point: its height less the body frame's origin and the
        # tilt's share along x and y (the z axis is all but vertical)
        z = (h - pin[:, 2:3] - bx * ex[:, 2:3] - by * ey[:, 2:3]) / ez[:, 2:3]
        z = np.where(np.isfinite(z), z, -np.inf).reshape(len(frames), x_m.size, ACROSS)
        self.ground = z.max(axis=2)  # (angles, x)
        self.ahead = np.maximum.accumulate(self.ground[::-1], axis=0)[::-1]

    def index(self, swing_rad: float) -> int:
        """The row of the swing angle `swing_rad` (the nearest on the way; past the target: the last)."""
        off = math.remainder(swing_rad - self.start_rad, 2 * math.pi)
        if self.way_rad == 0.0:
            return len(self.offsets) - 1
        share = off / self.way_rad
        last = len(self.offsets) - 1
        return min(max(round(share * last), 0), last)  # an int: numpy's clip of one number costs 20 times more

    def clearance(self, row: np.ndarray, ox: np.ndarray, oz: np.ndarray) -> np.ndarray:
        """For outlines (n, k) in the body frame: each one's least height above the ground
        `row` (over x)."""
        g = np.interp(np.ravel(ox), self.x_m, row, left=-np.inf, right=-np.inf).reshape(np.shape(ox))
        return (oz - g).min(axis=-1)


class SwingGround:
    """The ground along the swing under way: its `ArcTable`, made when the swing's target
    changes, and the limits it sets the plan and the swing."""

    def __init__(self, settings, site: SiteModel):
        self.geometry = settings.geometry
        self.site = site
        self.margin_m = 0.5 * settings.cycle.clearance_m
        # within this of its target the swing has arrived (the dig's own plane): not fenced
        self.arrive_rad = settings.cycle.arrive_tolerance_rad
        self.table: ArcTable | None = None
        self._key: tuple | None = None
        self._plan = None  # the plan the table was made for
        self._grid: tuple[int, TerrainGrid] | None = None
        self._outline: tuple[object, np.ndarray, np.ndarray] | None = None  # a plan and its outline per sample
        self.use_native = _native is not None  # False: the numpy twin (the reference the C build is tested against)

    def ground(self) -> TerrainGrid:
        """The ground as one grid (`ground_grid`), made again when the terrain has changed."""
        return self._grid_now()

    def _grid_now(self) -> TerrainGrid:
        if self._grid is None or self._grid[0] != self.site.revision:
            self._grid = (self.site.revision, ground_grid(self.site))
        return self._grid[1]

    def make(self, state, swing_from: float, target: float, plan) -> ArcTable | None:
        """The table of the swing from `swing_from` to `target` for the machine in `state`,
        over the body x the bucket takes on `plan` (None: none) and where it is in `state`
        (None without a pose or a tip). Reads the terrain and changes nothing: the planner
        makes it beside the tick with the plan it goes with (a few milliseconds)."""
        tip = getattr(state, "tip_body", None)
        if getattr(state, "pose", None) is None or tip is None:
            return None
        ox, _ = kin.bucket_outline_array([tip.x_m], [tip.z_m], [tip.phi_rad], self.geometry)
        lo, hi = float(ox.min()), float(ox.max())
        if plan is not None:
            path = plan.path
            px, _ = kin.bucket_outline_array(path.x_m, path.z_m, path.phi_rad, self.geometry)
            lo, hi = min(lo, float(px.min())), max(hi, float(px.max()))
        x_m = np.arange(lo - X_BEYOND_M, hi + X_BEYOND_M + X_STEP_M, X_STEP_M)
        return ArcTable(state, ground_grid(self.site), self.geometry, swing_from, target, x_m)

    def envelope(self, state, swing_from: float, target: float) -> Polyline | None:
        """The highest ground under the bucket's width along the swing from `swing_from` to
        `target`, at each body x about where the bucket is in `state` (its outline, and
        `X_BEYOND_M` either side), as a line of the boom plane: what the bucket must first
        rise above at the start of an approach, where it swings before it goes on (None
        without a pose or a tip, or where no terrain lies under the way)."""
        table = self.make(state, swing_from, target, None)
        if table is None:
            return None
        z = table.ground.max(axis=0)
        known = np.isfinite(z)
        if known.sum() < 2:
            return None
        return Polyline(table.x_m[known], z[known], "the ground along the swing")

    def use(self, table: ArcTable | None, target: float | None, plan) -> None:
        """The table made beside the tick (`make`) for the swing to `target` with `plan`."""
        if table is not None and target is not None:
            self.table, self._key, self._plan = table, (target, self.site.revision), plan

    def for_swing(self, state, swing_now: float, target: float | None, plan) -> ArcTable | None:
        """The table of the swing under way to `target` with `plan`: the one handed in
        (`use`), or, where none was made for them (parking at the end of a job the operator
        did not let advance, a pass started where its approach was held), one made now, in
        the tick; None without a target, a pose or a tip."""
        if target is None or getattr(state, "pose", None) is None or getattr(state, "tip_body", None) is None:
            self.table, self._key = None, None
            return None
        key = (target, self.site.revision)
        if self._key != key or self._plan is not plan:
            self.table = self.make(state, swing_now, target, plan)
            self._key, self._plan = key, plan
        return self.table

    def _plan_outline(self, plan) -> tuple[np.ndarray, np.ndarray]:
        if self._outline is None or self._outline[0] is not plan:
            path = plan.path
            ox, oz = kin.bucket_outline_array(path.x_m, path.z_m, path.phi_rad, self.geometry)
            self._outline = (plan, ox, oz)
        return self._outline[1], self._outline[2]

    def plan_until(self, plan, plan_t_s: float, swing_now: float, limit_s: float) -> float:
        """How far (plan time, at most `limit_s`) the plan's clock may run from `plan_t_s` while
        the swing is at `swing_now` on the table's way: to the last sample before the bucket
        comes nearer the ground still to come under the swing than the margin, or than it is
        where the clock stands. In the C build (`_native.arc_plan_until`) where there is one,
        else in numpy: the same arithmetic."""
        table = self.table
        if table is None:
            return limit_s
        ox, oz = self._plan_outline(plan)
        i0 = plan.index_at(plan_t_s)
        i1 = plan.index_at(limit_s) + 1
        row = table.ahead[table.index(swing_now)]
        if self.use_native and table.x_m.size >= 2:
            c_ = np.ascontiguousarray
            k = _native.arc_plan_until(c_(row), c_(table.x_m), c_(ox[i0:i1]), c_(oz[i0:i1]), i1 - i0, ox.shape[1],
                                       self.margin_m, NEARER_M)
        else:
            c = table.clearance(row, ox[i0:i1], oz[i0:i1])
            need = min(self.margin_m, float(c[0])) - NEARER_M
            low = np.flatnonzero(c < need)
            k = int(low[0]) if len(low) else -1
        if k < 0:
            return limit_s
        i = i0 + k
        return min(limit_s, float(plan.t_s[i - 1]) if i > i0 else plan_t_s)

    def fence(self, tip: kin.Pose, swing_now: float) -> float | None:
        """The swing angle on the way to the target where the bucket, held as it is (`tip`),
        would come nearer the ground than the margin (or than it is now): the swing stops
        short of it. None: the way is clear to the target, or the swing is within its arrival
        tolerance of it (a pass started where an approach was held, in the cut, finishes
        the swing it stands at the end of). In the C build (`_native.arc_fence`) where there
        is one, else in numpy: the same arithmetic."""
        table = self.table
        if table is None or tip is None:
            return None
        if abs(math.remainder(table.start_rad + table.way_rad - swing_now, 2 * math.pi)) <= self.arrive_rad:
            return None
        ox, oz = kin.bucket_outline_array([tip.x_m], [tip.z_m], [tip.phi_rad], self.geometry)
        j0 = table.index(swing_now)
        x = table.x_m
        if self.use_native and x.size >= 2:
            c_ = np.ascontiguousarray
            k = _native.arc_fence(c_(table.ground), table.ground.shape[0], x.size, float(x[0]), float(x[-1]), X_STEP_M, j0,
                                  c_(ox[0]), c_(oz[0]), self.margin_m, NEARER_M)
        else:
            # the ground at the outline's x at every angle still to come (x outside the table: none)
            f = np.clip((ox[0] - x[0]) / X_STEP_M, 0.0, len(x) - 1.0)
            i = np.minimum(np.floor(f).astype(np.int64), len(x) - 2)
            w = f - i
            rows = table.ground[j0:]
            g = rows[:, i] * (1.0 - w) + rows[:, i + 1] * w
            g[:, (ox[0] < x[0]) | (ox[0] > x[-1])] = -np.inf
            c = (oz[0][None, :] - g).min(axis=1)
            need = min(self.margin_m, max(float(c[0]), 0.0)) - NEARER_M
            low = np.flatnonzero(c < need)
            k = int(low[0]) if len(low) else -1
        if k < 0:
            return None
        j = j0 + k
        return math.remainder(table.start_rad + float(table.offsets[max(j - 1, j0)]), 2 * math.pi)
