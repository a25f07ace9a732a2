"""What the operator asks of the work cycle, checked before anything moves.

`JobRequest`: the excavation pattern (an operation mode of seed Fig. 4), the excavation start
point in the site frame (X northing, Y easting, H; H may be left to the terrain), the depth
(None: the soil class's approximate depth, seed 3.7(1)), the soil class (seed Table 2), an
optional tip angle, and whether the system may go on to the next start point along the design
by itself (``advance``, off unless asked). `TruckSpec`: where the dump truck stands (its bed
centre in the site frame, the grid azimuth of its long axis, bed size and heights).

A request that cannot be carried out raises `JobError` with a stable `code` and a message
saying why; nothing is changed by a refused request.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from daemon.shared.errors import BackhoeError
from daemon.planning import MODES, SOIL_CLASSES
from daemon.planning.soil import TIP_ANGLE_MAX_RAD, TIP_ANGLE_MIN_RAD
from daemon.shared.settings_schema import load_schema, read_toml, setting

LOADING_MODE = "loading"
DIG_MODES = tuple(m for m in MODES if m != LOADING_MODE)
SOIL_NAMES = tuple(c.name for c in SOIL_CLASSES)


class JobError(BackhoeError):
    """A refused operator request: `code` is stable (docs/operator-api.md), the message says why."""

    def __init__(self, code: str, message: str):
        super().__init__(message)
        self.code = code


def _finite(name: str, value, low: float = -math.inf, high: float = math.inf) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise JobError("BAD_VALUE", f"{name} must be a finite number, got {value!r}")
    if not low <= value <= high:
        raise JobError("OUT_OF_RANGE", f"{name} = {value:g} is outside [{low:g}, {high:g}]")
    return float(value)


@dataclass(frozen=True)
class JobRequest:
    mode: str
    x_m: float  # start point, site X (northing)
    y_m: float  # site Y (easting)
    h_m: float | None = None  # None: on the present terrain
    depth_m: float | None = None
    soil: str = "relatively-easy"
    tip_angle_rad: float | None = None
    advance: bool = False  # the operator allows the system to go on along the design

    def __post_init__(self) -> None:
        if self.mode not in DIG_MODES:
            raise JobError("BAD_MODE", f"unknown excavation pattern {self.mode!r} (one of {', '.join(DIG_MODES)})")
        _finite("start x_m", self.x_m)
        _finite("start y_m", self.y_m)
        if self.h_m is not None:
            _finite("start h_m", self.h_m, -1000.0, 10000.0)
        if self.depth_m is not None:
            _finite("depth_m", self.depth_m, 0.01, 3.0)
        if self.soil not in SOIL_NAMES:
            raise JobError("BAD_SOIL", f"unknown soil class {self.soil!r} (one of {', '.join(SOIL_NAMES)})")
        if self.tip_angle_rad is not None:
            # the planner's range of the bucket tip angle (seed 3.8)
            _finite("tip_angle_rad", self.tip_angle_rad, TIP_ANGLE_MIN_RAD, TIP_ANGLE_MAX_RAD)


# The cab of a 10 t class dump truck ahead of its bed [E]: 1.75 m long, 2.3 m wide, its roof
# 2.9 m above the ground, 0.2 m between the bed's front board and the cab.
CAB_LENGTH_M = 1.75
CAB_WIDTH_M = 2.3
CAB_HEIGHT_M = 2.9
CAB_GAP_M = 0.2


@dataclass(frozen=True)
class TruckSpec:
    x_m: float  # bed centre, site X
    y_m: float  # site Y
    heading_rad: float  # grid azimuth of the bed's long axis, toward the cab
    ground_h_m: float  # ground under the truck, site H
    length_m: float = 5.1  # inner bed [E, 10 t class]
    width_m: float = 2.2
    floor_height_m: float = 1.2  # bed floor above the ground
    side_height_m: float = 0.5  # side boards above the floor

    def __post_init__(self) -> None:
        _finite("truck x_m", self.x_m)
        _finite("truck y_m", self.y_m)
        _finite("truck heading_rad", self.heading_rad, -2 * math.pi, 2 * math.pi)
        _finite("truck ground_h_m", self.ground_h_m, -1000.0, 10000.0)
        _finite("truck length_m", self.length_m, 0.5, 20.0)
        _finite("truck width_m", self.width_m, 0.5, 5.0)
        _finite("truck floor_height_m", self.floor_height_m, 0.0, 5.0)
        _finite("truck side_height_m", self.side_height_m, 0.0, 3.0)

    @property
    def top_h_m(self) -> float:
        return self.ground_h_m + self.floor_height_m + self.side_height_m

    def to_site(self, u_m: float, v_m: float) -> tuple[float, float]:
        """Bed coordinates (u along the long axis, v to its left) -> site (X, Y)."""
        c, s = math.cos(self.heading_rad), math.sin(self.heading_rad)
        return self.x_m + u_m * c + v_m * s, self.y_m + u_m * s - v_m * c

    def cab_zone(self):
        """The truck's cab as an exclusion zone for the supervisor (`ExclusionZone`): a
        cylinder round the cab ahead of the bed (+u), up to the cab's roof. The bucket is never
        to come near the cab, where the driver sits (it is the one zone a loading machine's
        operator must keep the bucket out of: the bucket goes round over the bed's rear end)."""
        from daemon.safety.supervisor import ExclusionZone

        x, y = self.to_site(0.5 * self.length_m + CAB_GAP_M + 0.5 * CAB_LENGTH_M, 0.0)
        radius = math.hypot(0.5 * CAB_LENGTH_M, 0.5 * max(self.width_m, CAB_WIDTH_M))
        return ExclusionZone("truck cab", x, y, radius, self.ground_h_m + CAB_HEIGHT_M)

    def to_bed(self, x_m: float, y_m: float) -> tuple[float, float]:
        """Site (X, Y) -> bed coordinates (u, v): the inverse of `to_site`."""
        dx, dy = x_m - self.x_m, y_m - self.y_m
        c, s = math.cos(self.heading_rad), math.sin(self.heading_rad)
        return dx * c + dy * s, dx * s - dy * c

    def inside_bed(self, x_m: float, y_m: float, margin_m: float = 0.0) -> bool:
        """Whether site (X, Y) lies over the bed, at least `margin_m` inside its side boards."""
        u, v = self.to_bed(x_m, y_m)
        return abs(u) <= 0.5 * self.length_m - margin_m and abs(v) <= 0.5 * self.width_m - margin_m

    def corners(self) -> list[tuple[float, float]]:
        hl, hw = 0.5 * self.length_m, 0.5 * self.width_m
        return [self.to_site(u, v) for u, v in ((-hl, -hw), (hl, -hw), (hl, hw), (-hl, hw))]

    def unloading_point(self, load_index: int, positions: int) -> tuple[float, float]:
        """Where the k-th load (from 0) is dumped: spread front to rear over the bed's middle
        60 %, in turn, so that the heap grows evenly along the bed (seed 2.3(5))."""
        if positions <= 1:
            u = 0.0
        else:
            k = load_index % positions
            u = self.length_m * (-0.3 + 0.6 * k / (positions - 1))
        return self.to_site(u, 0.0)


# ----------------------------------------------------------------------------------------
# A job file (TOML): what the demo's operator asks for, and where the design and terrain are.


@dataclass(frozen=True, kw_only=True)
class _JobTable:
    mode: str = setting("trench", doc="excavation pattern (seed Fig. 4)")
    start_x_m: float = setting(unit="m", doc="excavation start point, site X (northing)")
    start_y_m: float = setting(unit="m", doc="site Y (easting)")
    depth_m: float = setting(math.nan, unit="m", doc="depth below the terrain at the start (absent: the soil's approximate depth)")
    soil: str = setting("relatively-easy", doc="seed Table 2 class")
    advance: bool = setting(True, doc="go on to the next start point along the design until the region reaches it")
    unload_speed: float = setting(1.0, doc="unloading speed, share of the planned dump rate", gt=0.05, le=1.0)


@dataclass(frozen=True, kw_only=True)
class _TruckTable:
    x_m: float = setting(unit="m", doc="bed centre, site X")
    y_m: float = setting(unit="m", doc="bed centre, site Y")
    heading_rad: float = setting(0.0, unit="rad", doc="grid azimuth of the bed's long axis")
    ground_h_m: float = setting(unit="m", doc="ground under the truck, site H")
    length_m: float = setting(5.1, unit="m", gt=0.5, le=20.0)
    width_m: float = setting(2.2, unit="m", gt=0.5, le=5.0)
    floor_height_m: float = setting(1.2, unit="m", ge=0.0, le=5.0)
    side_height_m: float = setting(0.5, unit="m", ge=0.0, le=3.0)


@dataclass(frozen=True, kw_only=True)
class _JobFile:
    design: str = setting(doc="design surface (J-LandXML), relative paths from the job file's folder")
    terrain: str = setting(doc="present terrain (LandXML TIN, .npz grid, LAS)")
    job: _JobTable = setting()
    truck: _TruckTable = setting()


@dataclass(frozen=True)
class JobFile:
    job: JobRequest
    truck: TruckSpec
    design_path: Path
    terrain_path: Path
    unload_speed: float


def load_job_file(path: Path | str) -> JobFile:
    """Read a job file (docs/work-cycle.md); a problem raises ConfigError naming the key,
    a request the cycle cannot take raises JobError."""
    path = Path(path)
    raw = load_schema(_JobFile, read_toml(path), str(path))
    j, t = raw.job, raw.truck
    job = JobRequest(j.mode, j.start_x_m, j.start_y_m, None, None if math.isnan(j.depth_m) else j.depth_m, j.soil,
                     None, j.advance)
    truck = TruckSpec(t.x_m, t.y_m, t.heading_rad, t.ground_h_m, t.length_m, t.width_m, t.floor_height_m, t.side_height_m)

    def resolve(p: str) -> Path:
        q = Path(p)
        return q if q.is_absolute() else (path.parent / q)

    return JobFile(job, truck, resolve(raw.design), resolve(raw.terrain), j.unload_speed)
