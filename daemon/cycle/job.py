"""What the operator asks of the work cycle, checked before anything moves.

`JobRequest`: the excavation pattern (an operation mode of seed Fig. 4), the excavation start
point in the site frame (X northing, Y easting, H; H may be left to the terrain), the depth
(None: the soil class's approximate depth, seed 3.7(1)), the soil class (seed Table 2), an
optional tip angle, whether the system may go on to the next start point along the design
by itself (``advance``, off unless asked), the length of the dig line the job takes
(``extent_m``, centred on the start point; all the design within reach unless given), and
whether the machine may change the depth by itself from the measured excavation speed and
stalls (``auto_depth``, off unless asked; within the operator's bounds
`depth_min_m`..`depth_max_m`, `daemon.cycle.depth`). The truck
(`daemon.shared.geometry.truck.TruckSpec`) and the unloading speed (the ``[cycle]`` table's
`unload_speed`) are declared where their owners
keep them. Each figure's unit and bounds are declared once, on its field; the job file, the
operator schema and the work cycle read them from there.

A request that cannot be carried out raises `JobError` with a stable `code` and a message
saying why (every problem of the request at once); nothing is changed by a refused request.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from daemon.shared.cycle_settings import CycleSettings
from daemon.shared.errors import BackhoeError
from daemon.shared.geometry.frames import SITE_H_MAX_M, SITE_H_MIN_M, SITE_XY_LIMIT_M
from daemon.shared.geometry.truck import TruckSpec
from daemon.planning import MODES, SOIL_CLASSES
from daemon.planning.soil import TIP_ANGLE_MAX_RAD, TIP_ANGLE_MIN_RAD
from daemon.shared.settings_schema import field_problems, like, load_schema, read_toml, setting, value_problems

LOADING_MODE = "loading"
DIG_MODES = tuple(m for m in MODES if m != LOADING_MODE)
SOIL_NAMES = tuple(c.name for c in SOIL_CLASSES)
# A start point closer than this ahead of the boom foot pin (body x) is under the machine. The
# cycle's search for a next start point begins here, and the demo job's late passes start
# between 0.5 and 1 m (the operator schema's 1 m refused such a start the cycle digs).
MIN_AHEAD_OF_FOOT_M = 0.5
# The work cycle's range of the depth below the terrain at the start: every depth the operator
# gives (the job's, a change, the automatic depth's bounds) lies in it. The shallowest: a cut no
# deeper than the GNSS's height noise (2 cm, 1 sigma) is not one; the scripted operator's eased
# depth stops there.
DEPTH_MIN_M, DEPTH_MAX_M = 0.05, 3.0


class JobError(BackhoeError):
    """A refused operator request: `code` is stable (docs/operator-api.md), the message says why."""

    def __init__(self, code: str, message: str, detail: dict | None = None):
        """`detail`: more of the refusal for the reply's error object (`proposed_start`)."""
        super().__init__(message)
        self.code = code
        self.detail = dict(detail or {})


# The codes of a field's bad value where it has its own (else BAD_VALUE for a value of the
# wrong type or not finite, OUT_OF_RANGE for one outside its bounds).
_FIELD_CODES = {"mode": "BAD_MODE", "soil": "BAD_SOIL"}


def _refuse(problems: list[tuple[str, str, str]]) -> None:
    """Raise one JobError for every problem found, with the code of the first."""
    if problems:
        name, kind, _ = problems[0]
        code = _FIELD_CODES.get(name) or ("BAD_VALUE" if kind == "type" else "OUT_OF_RANGE")
        raise JobError(code, "; ".join(line for _, _, line in problems))


def check_request(obj) -> None:
    """Refuse a request (`JobRequest`, `TruckSpec`) whose values lie outside their fields'
    bounds, with every problem in the message."""
    _refuse(value_problems(obj))


def check_value(cls: type, name: str, value) -> float:
    """`value` as the float that field `name` of `cls` takes, or JobError saying why not."""
    _refuse(field_problems(cls, name, value))
    return float(value)


@dataclass(frozen=True)
class JobRequest:
    mode: str = setting(doc="excavation pattern (seed Fig. 4)", choices=DIG_MODES)
    x_m: float = setting(unit="m", doc="start point, site X (northing)", ge=-SITE_XY_LIMIT_M, le=SITE_XY_LIMIT_M)
    y_m: float = setting(unit="m", doc="start point, site Y (easting)", ge=-SITE_XY_LIMIT_M, le=SITE_XY_LIMIT_M)
    h_m: float | None = setting(None, unit="m", doc="start point, site H (None: on the present terrain)",
                                ge=SITE_H_MIN_M, le=SITE_H_MAX_M)
    depth_m: float | None = setting(None, unit="m", doc="depth below the terrain at the start (None: the soil's approximate depth)",
                                    ge=DEPTH_MIN_M, le=DEPTH_MAX_M)
    soil: str = setting("relatively-easy", doc="seed Table 2 class", choices=SOIL_NAMES)
    # the planner's range of the bucket tip angle (seed 3.8)
    tip_angle_rad: float | None = setting(None, unit="rad", doc="bucket tip angle", ge=TIP_ANGLE_MIN_RAD, le=TIP_ANGLE_MAX_RAD)
    advance: bool = setting(False, doc="the operator allows the system to go on along the design")
    # The job's stretch of the dig line: the region is the design along it this long, centred
    # on the start point, instead of all the design within reach (a short job, one stretch of
    # a long cut at a time).
    extent_m: float | None = setting(None, unit="m", doc="the length of the dig line the job takes down to the design, "
                                     "centred on the start point (None: all the design within reach)", ge=0.5, le=30.0)
    auto_depth: bool = setting(False, doc="the machine changes the depth from the measured excavation speed and stalls")
    depth_min_m: float | None = setting(None, unit="m", doc="the shallowest depth the machine may set (None: the cycle's shallowest)",
                                        ge=DEPTH_MIN_M, le=DEPTH_MAX_M)
    depth_max_m: float | None = setting(None, unit="m", doc="the deepest depth the machine may set (None: the cycle's deepest)",
                                        ge=DEPTH_MIN_M, le=DEPTH_MAX_M)

    def __post_init__(self) -> None:
        check_request(self)
        low, high = self.depth_bounds_m
        problems = []
        if low > high:
            problems.append(f"depth_min_m: {low:g} m is deeper than depth_max_m, {high:g} m")
        elif self.depth_m is not None and not low <= self.depth_m <= high:
            problems.append(f"depth_m: {self.depth_m:g} m lies outside depth_min_m..depth_max_m, {low:g}..{high:g} m")
        if problems:
            raise JobError("OUT_OF_RANGE", "; ".join(problems))

    @property
    def depth_bounds_m(self) -> tuple[float, float]:
        """The operator's bounds of the depth (m): what the automatic depth may set, and where
        the job's own depth lies; the cycle's range where the operator gave none."""
        return (DEPTH_MIN_M if self.depth_min_m is None else self.depth_min_m,
                DEPTH_MAX_M if self.depth_max_m is None else self.depth_max_m)


# ----------------------------------------------------------------------------------------
# A job file (TOML): what the demo's operator asks for, and where the design and terrain are.


@dataclass(frozen=True, kw_only=True)
class _JobTable:
    mode: str = like(JobRequest, "mode", "trench")
    start_x_m: float = like(JobRequest, "x_m", doc="excavation start point, site X (northing)")
    start_y_m: float = like(JobRequest, "y_m", doc="site Y (easting)")
    depth_m: float = like(JobRequest, "depth_m", math.nan, doc="depth below the terrain at the start (absent: the soil's approximate depth)")
    soil: str = like(JobRequest, "soil")
    advance: bool = setting(True, doc="go on to the next start point along the design until the region reaches it")
    auto_depth: bool = like(JobRequest, "auto_depth")
    depth_min_m: float = like(JobRequest, "depth_min_m", math.nan, doc=f"the shallowest depth the machine may set (absent: {DEPTH_MIN_M:g} m)")
    depth_max_m: float = like(JobRequest, "depth_max_m", math.nan, doc=f"the deepest depth the machine may set (absent: {DEPTH_MAX_M:g} m)")
    unload_speed: float = like(CycleSettings, "unload_speed", 1.0, doc="unloading speed, share of the planned dump rate")
    extent_m: float = like(JobRequest, "extent_m", math.nan, doc="the length of the dig line the job takes down to the design, "
                           "centred on the start point (absent: all the design within reach)")
    finish: bool = setting(False, doc="once the excavation is done, the operator has the site surveyed and confirms the "
                                      "finishing passes (finish)")


@dataclass(frozen=True, kw_only=True)
class _JobFile:
    design: str = setting(doc="design surface (J-LandXML), relative paths from the job file's folder")
    terrain: str = setting(doc="present terrain (LandXML TIN, .npz grid, LAS)")
    job: _JobTable = setting()
    truck: TruckSpec = setting()


@dataclass(frozen=True)
class JobFile:
    job: JobRequest
    truck: TruckSpec
    design_path: Path
    terrain_path: Path
    unload_speed: float
    finish: bool = False  # the scripted operator confirms the finishing after the excavation


def load_job_file(path: Path | str) -> JobFile:
    """Read a job file (docs/work-cycle.md); a problem raises ConfigError naming the key,
    a request the cycle cannot take raises JobError."""
    path = Path(path)
    raw = load_schema(_JobFile, read_toml(path), str(path))
    j = raw.job
    def given(value: float) -> float | None:
        return None if math.isnan(value) else value

    job = JobRequest(j.mode, j.start_x_m, j.start_y_m, None, given(j.depth_m), j.soil, None, j.advance, given(j.extent_m),
                     j.auto_depth, given(j.depth_min_m), given(j.depth_max_m))

    def resolve(p: str) -> Path:
        q = Path(p)
        return q if q.is_absolute() else (path.parent / q)

    return JobFile(job, raw.truck, resolve(raw.design), resolve(raw.terrain), j.unload_speed, j.finish)
