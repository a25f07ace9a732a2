"""One planned pass: the entry point `plan_pass`, the `Plan` it returns, and `regenerate` for
the operator's depth fine-tuning (seed 2.3(3), 3.7(2)).

A plan is the expected tip trajectory of seed 3.4 as time-stamped samples of the tip pose and
the joint targets that follow it (IK on the excavator's branch, every joint inside its limits),
timed inside each joint's rate and acceleration limits. The controller reads joint targets and
their rates at any time with `Plan.joints_at` / `Plan.rates_at` (setpoint and feedforward).

Which motions a plan holds, per mode (segment names as in the samples):

- upward, downward, trench: approach (traveling, from standby or the given pose), cutting,
  pull (absent for the semicircular pass), scooping, lift;
- cut-slope, embankment-slope, floor: approach, shaping, scooping, lift;
- loading: to_loading, dumping, to_standby.

Pure: no I/O, no clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np

from daemon.shared.geometry import kinematics as kin
from daemon.planning import soil as soils
from daemon.planning import timing
from daemon.planning.errors import PlanningError
from daemon.planning.excavation import EXCAVATION_MODES, ExcavationSpec, Resume, _clear_height, plan_excavation
from daemon.planning.loading import Truck, plan_loading
from daemon.planning.path import PIVOT_STEP_RAD, SAMPLE_SPACING_M, Path, PathBuilder, densify, smoothstep
from daemon.shared.geometry.profile import Polyline
from daemon.planning.shape import clip_attitude, lift_above, lowest_clearance, swept_area
from daemon.planning.shaping import SHAPING_MODES, plan_shaping
from daemon.planning.traveling import CLEARANCE_M, standby_pose, travel

MODES = EXCAVATION_MODES + SHAPING_MODES + ("loading",)
# Largest joint step between two samples; a bigger one would mean the IK changed branch.
MAX_JOINT_STEP_RAD = 0.25


class Sample(NamedTuple):
    t_s: float
    x_m: float
    z_m: float
    phi_rad: float
    boom_rad: float
    arm_rad: float
    bucket_rad: float
    segment: str


@dataclass(frozen=True)
class PassRequest:
    """What was asked, resolved (defaults filled in); kept so that a plan can be regenerated."""

    mode: str
    start_x_m: float
    start_z_m: float
    depth_m: float
    soil: soils.SoilClass
    kd: float
    terrain: Polyline
    design: Polyline | None
    pull_m: float | None
    clearance_m: float
    spacing_m: float
    tip_angle_rad: float | None = None  # the operator's tip angle (3.8); None: from the depth


class Plan:
    """A timed pass. Arrays are per sample; `samples` gives them as named tuples."""

    def __init__(self, request: PassRequest, path: Path, q: np.ndarray, tm: timing.Timing, area_m2: float,
                 info: dict, geometry, joints):
        self.request = request
        self.mode = request.mode
        self.path = path
        self.q = q
        self.timing = tm
        self.area_m2 = float(area_m2)
        self.info = info
        self.geometry = geometry
        self.joints = joints
        self._segments: list[tuple[str, float, float]] | None = None
        self._read: tuple[float, tuple[kin.JointAngles, kin.JointAngles]] | None = None  # the last reading, and its time

    # -- the samples ------------------------------------------------------------------------
    @property
    def t_s(self) -> np.ndarray:
        return self.timing.t_s

    @property
    def duration_s(self) -> float:
        return self.timing.duration_s

    @property
    def segment(self) -> list[str]:
        return self.path.segment

    @property
    def samples(self) -> list[Sample]:
        p, q, t = self.path, self.q, self.timing.t_s
        return [
            Sample(float(t[i]), float(p.x_m[i]), float(p.z_m[i]), float(p.phi_rad[i]),
                   float(q[i, 0]), float(q[i, 1]), float(q[i, 2]), p.segment[i])
            for i in range(len(p))
        ]

    def __len__(self) -> int:
        return len(self.path)

    def segments(self) -> list[tuple[str, float, float]]:
        """(name, t_start_s, t_end_s) of each segment in order (worked out once: a plan is not
        changed after it is made)."""
        if self._segments is None:
            self._segments = self._find_segments()
        return list(self._segments)

    def _find_segments(self) -> list[tuple[str, float, float]]:
        out: list[tuple[str, float, float]] = []
        seg, t = self.path.segment, self.timing.t_s
        start = 0
        for i in range(1, len(seg) + 1):
            if i == len(seg) or seg[i] != seg[start]:
                # the motion into a segment's first sample belongs to that segment
                out.append((seg[start], float(t[start - 1]) if start else 0.0, float(t[i - 1])))
                start = i
        return out

    # -- reading the plan at a time ---------------------------------------------------------
    def joints_at(self, t_s: float) -> kin.JointAngles:
        """Joint targets (boom, arm, bucket) at time t_s from the plan's start."""
        angles, _ = timing.at_time(self.q, self.timing, t_s)
        return kin.JointAngles(*map(float, angles))

    def joints_and_rates_at(self, t_s: float) -> tuple[kin.JointAngles, kin.JointAngles]:
        """`joints_at` and `rates_at` in one reading of the plan (the tick wants both, and
        the tracking the pose: the last reading is kept for the same time)."""
        read = self._read  # (time, reading): one object, so that a reader on another thread
        if read is None or read[0] != t_s:  # (the planner's) never pairs a time with another's reading
            angles, rates = timing.at_time_floats(self.q, self.timing, t_s)
            read = self._read = (t_s, (kin.JointAngles(*angles), kin.JointAngles(*rates)))
        return read[1]

    def rates_at(self, t_s: float) -> kin.JointAngles:
        """Joint target rates (rad/s) at t_s, the feedforward: continuous, within the rate
        limits, changing within the acceleration limits (see timing.at_time)."""
        _, rates = timing.at_time(self.q, self.timing, t_s)
        return kin.JointAngles(*map(float, rates))

    def pose_at(self, t_s: float) -> kin.Pose:
        """Tip pose at t_s (forward kinematics of the joint targets)."""
        return kin.forward(*self.joints_and_rates_at(t_s)[0], self.geometry)

    def segment_at(self, t_s: float) -> str:
        return self.path.segment[timing.locate(self.timing.t_s, t_s) + 1]

    def index_at(self, t_s: float) -> int:
        return timing.locate(self.timing.t_s, t_s)

    # -- output -----------------------------------------------------------------------------
    def to_dict(self) -> dict:
        """The JSON form: `samples` (t_s, x_m, z_m, phi_rad, boom_rad, arm_rad, bucket_rad,
        segment), `duration_s`, `area_m2`, and what the pass was planned with."""
        r = self.request
        return {
            "mode": self.mode,
            "start": {"x_m": r.start_x_m, "z_m": r.start_z_m},
            "depth_m": r.depth_m,
            "soil": r.soil.name,
            "kd": r.kd,
            **{k: v for k, v in self.info.items()},
            "duration_s": self.duration_s,
            "area_m2": self.area_m2,
            "segments": [{"name": n, "t_start_s": a, "t_end_s": b} for n, a, b in self.segments()],
            "samples": [s._asdict() for s in self.samples],
        }


# ----------------------------------------------------------------------------------------


def _machine_parts(machine):
    geometry = getattr(machine, "geometry", None)
    joints = getattr(machine, "joints", None)
    if geometry is None or joints is None:
        raise TypeError("machine must have .geometry and .joints (daemon.shared.settings.Settings)")
    return geometry, joints


def _resolve_soil(soil) -> tuple[soils.SoilClass, float]:
    if isinstance(soil, soils.SoilClass) or soil is None:
        cls = soils.soil_class(soil)
        return cls, cls.kd
    if isinstance(soil, (int, float)) and not isinstance(soil, bool):
        return soils.classify_kd(float(soil)), float(soil)
    text = str(soil).strip()
    try:
        value = float(text)
    except ValueError:
        cls = soils.soil_class(text)
        return cls, cls.kd
    return soils.classify_kd(value), value


def _resolve_start(start, terrain: Polyline) -> tuple[float, float]:
    if isinstance(start, (int, float)):
        x, z = float(start), None
    else:
        values = list(start)
        if len(values) not in (1, 2):
            raise PlanningError(f"start must be X or (X, Z), got {start!r}")
        x = float(values[0])
        z = float(values[1]) if len(values) == 2 and values[1] is not None else None
    if not math.isfinite(x) or (z is not None and not math.isfinite(z)):
        raise PlanningError(f"start must be finite, got {start!r}")
    return x, (terrain.z_at(x) if z is None else z)


def plan_pass(mode: str, start, depth: float | None, soil=None, terrain: Polyline | None = None,
              design: Polyline | None = None, machine=None, *, from_pose: kin.Pose | None = None,
              start_rates=None, pull_m: float | None = None, clearance_m: float = CLEARANCE_M,
              spacing_m: float = SAMPLE_SPACING_M, truck: Truck | None = None,
              tip_angle_rad: float | None = None, rise_over: Polyline | None = None) -> Plan:
    """Plan one pass of `mode` (one of `MODES`) in the body frame.

    start: X, or (X, Z); X alone lies on the terrain. depth: m below the terrain at the start
    (excavating modes; None: the soil's approximate depth, 3.7(1)); for shaping along a
    design, the most a pass takes below the terrain (None: the soil's approximate depth; the
    design is shaped a layer at a time), without one, the depth of the default section; for loading, the truck body's depth (the truck
    stands at X). soil: a Table 2 class name or a K_d value (default relatively-easy).
    terrain: the present terrain (default flat ground under the tracks); design: the design
    line, never planned below. machine: the settings (geometry and joints).
    from_pose / start_rates: where the machine is now (default: standby, at rest).
    pull_m: the excavating modes' pull (None: solved for one bucket load); for shaping, the
    longest run along the design toward the machine (None: `shaping.SHAPING_RUN_M`).
    rise_over: ground the approach first rises above where it starts (the highest ground
    along the swing to the dig, `daemon.cycle.arc.SwingGround.envelope`): the bucket swings
    there before it goes on, not only in this boom plane.
    Raises PlanningError (or a KinematicsError subclass) with the reason.
    """
    geometry, joints = _machine_parts(machine)
    if mode not in MODES:
        raise PlanningError(f"unknown mode {mode!r} (known: {', '.join(MODES)})")
    if terrain is None:
        terrain = Polyline.flat(-geometry.boom_foot_height_m, "flat ground under the tracks")
    x_s, z_s = _resolve_start(start, terrain)
    cls, kd = _resolve_soil(soil)
    target = soils.pass_area_m2(cls, geometry, kd)
    if depth is not None and not (isinstance(depth, (int, float)) and math.isfinite(depth)):
        raise PlanningError(f"depth must be a number, got {depth!r}")
    info: dict = {"target_area_m2": target}
    begin = from_pose if from_pose is not None else standby_pose(geometry)
    obstacles = [terrain, design]

    if mode in EXCAVATION_MODES:
        d = soils.approximate_depth_m(cls, geometry, kd) if depth is None else float(depth)
        if d <= 0:
            raise PlanningError(f"depth {d:g} m: must be > 0")
        if design is not None and z_s < design.z_at(x_s) - 1e-9:
            raise PlanningError(
                f"start x={x_s:.2f} m z={z_s:.2f} m is {design.z_at(x_s) - z_s:.2f} m below the design"
            )
        alpha = _tip_angle(tip_angle_rad, cls, d, geometry, kd)
        spec = ExcavationSpec(mode, x_s, z_s, d, alpha, target, pull_m)
        dig = plan_excavation(spec, terrain, design, geometry, joints, spacing_m=spacing_m)
        # the approach ends in the attitude the cut starts with (the entry angle, raised where
        # the bottom plate must clear the ground behind the start)
        entry = kin.Pose(x_s, z_s, float(dig.path.phi_rad[0]))
        b = PathBuilder()
        b.add_path(travel(begin, entry, obstacles, geometry, "approach", clearance_m, descend_to_target=True,
                          spacing_m=spacing_m, joints=joints, rise_over=rise_over))
        b.add_path(dig.path)
        path = b.build()
        area = dig.area_m2
        info.update(tip_angle_rad=alpha, pull_m=dig.pull_m, radius_scale=dig.radius_scale,
                    limited_by_design=dig.limited_by_design)
    elif mode in SHAPING_MODES:
        if design is not None:
            # the design is shaped a layer at a time: at most the depth (the soil's
            # approximate depth unless given) below the terrain
            d = soils.approximate_depth_m(cls, geometry, kd) if depth is None else float(depth)
            layer = d
        else:
            d, layer = (0.0 if depth is None else float(depth)), None
        result = plan_shaping(mode, x_s, z_s, d, terrain, design, geometry, joints, target, spacing_m, layer, pull_m)
        design = result.design
        x0, z0, p0 = result.path.start
        b = PathBuilder()
        b.add_path(travel(begin, kin.Pose(x0, z0, p0), [terrain, design], geometry, "approach", clearance_m,
                          descend_to_target=True, spacing_m=spacing_m, joints=joints, rise_over=rise_over))
        b.add_path(result.path)
        path = b.build()
        # The last part of the approach may plunge through soil above the design: that is cutting.
        below = terrain.z_at(path.x_m) - path.z_m > 1e-3
        path.segment = ["cutting" if s == "approach" and low else s for s, low in zip(path.segment, below)]
        area = result.area_m2
        info.update(run_m=result.run_m, design=design.to_pairs() if design is not None else None)
    else:
        d = 0.6 if depth is None else float(depth)
        truck = truck or Truck(x_s, z_s, d)
        result = plan_loading(truck, terrain, geometry, joints, from_pose, clearance_m, design)
        path = result.path
        area = 0.0
        info.update(truck={"x_m": truck.x_m, "ground_z_m": truck.ground_z_m, "top_z_m": truck.top_z_m,
                           "bed_z_m": truck.bed_z_m, "width_m": truck.width_m},
                    dump_pin={"x_m": result.dump_pin[0], "z_m": result.dump_pin[1]},
                    standby_raised_m=result.standby_raised_m)
    request = PassRequest(mode, x_s, z_s, d, cls, kd, terrain, design, pull_m, clearance_m, spacing_m, tip_angle_rad)
    return _timed(request, path, area, info, geometry, joints, start_rates)


# Below this much under the design, a part of the bucket counts as cutting into it.
DESIGN_TOLERANCE_M = 0.005


def _tip_angle(given: float | None, cls, depth_m: float, geometry, kd: float) -> float:
    """The pass's tip angle (3.8): the operator's, within the planner's range, or the one
    that goes with the soil and the depth."""
    if given is None:
        return soils.tip_angle_for_depth(cls, depth_m, geometry, kd)
    if not (isinstance(given, (int, float)) and math.isfinite(given)) or not soils.TIP_ANGLE_MIN_RAD <= given <= soils.TIP_ANGLE_MAX_RAD:
        raise PlanningError(f"tip angle {given!r} rad: must be within {math.degrees(soils.TIP_ANGLE_MIN_RAD):.0f}"
                            f"..{math.degrees(soils.TIP_ANGLE_MAX_RAD):.0f} deg "
                            f"({soils.TIP_ANGLE_MIN_RAD:.3f}..{soils.TIP_ANGLE_MAX_RAD:.3f} rad)")
    return float(given)


def check_design(path: Path, design: Polyline | None, geometry, mode: str = "") -> None:
    """Refuse a path that brings any part of the bucket below the design, saying where."""
    if design is None:
        return
    low = lowest_clearance(path.x_m, path.z_m, path.phi_rad, design.z_at, geometry)
    if low.size and low[0] < -DESIGN_TOLERANCE_M and path.segment[0] == "approach":
        # The bucket already stands below the design (the line as extended beyond the design's
        # ends, under a bucket at rest): the approach may take it out from there, not deeper;
        # once clear it keeps clear like the rest of the path.
        seg = np.array([n == "approach" for n in path.segment])
        leaving = seg & (np.cumsum(low >= -DESIGN_TOLERANCE_M) == 0)
        low = np.where(leaving & (low >= low[0] - DESIGN_TOLERANCE_M), 0.0, low)
    i = int(np.argmin(low))
    if low[i] < -DESIGN_TOLERANCE_M:
        raise PlanningError(
            f"{mode} pass refused: {path.segment[i]}: the bucket would reach {-low[i]:.2f} m below the design "
            f"with the tip at x={path.x_m[i]:.2f} m z={path.z_m[i]:.2f} m (a wall or slope of the design is in the way; "
            "move the start point)"
        )


def _timed(request, path: Path, area, info, geometry, joints, start_rates=None) -> Plan:
    if len(path) == 2:
        # one segment from rest to rest has no sample to speed up to: put one in the middle
        path = Path(*(np.array([a[0], 0.5 * (a[0] + a[1]), a[1]]) for a in (path.x_m, path.z_m, path.phi_rad)),
                    [path.segment[0], path.segment[1], path.segment[1]])
    check_design(path, request.design, geometry, request.mode)
    q = solve_joints(path, geometry, joints, request.mode)
    start_speed = timing.speed_along(q, start_rates, joints) if start_rates is not None else 0.0
    tm = timing.parametrise(q, joints, start_speed=start_speed)
    return Plan(request, path, q, tm, area, info, geometry, joints)


def solve_joints(path: Path, geometry, joints, mode: str = "") -> np.ndarray:
    """IK of every sample; a refused sample becomes a PlanningError naming the segment."""
    try:
        q = kin.inverse_array(path.x_m, path.z_m, path.phi_rad, geometry, joints)
    except kin.KinematicsError as exc:
        i = getattr(exc, "index", 0)
        raise PlanningError(f"{mode} pass refused: {path.segment[i]}: {exc}") from exc
    steps = np.abs(np.diff(q, axis=0)).max(axis=1) if len(q) > 1 else np.zeros(0)
    if steps.size and steps.max() > MAX_JOINT_STEP_RAD:
        i = int(np.argmax(steps))
        turn = abs(float(path.phi_rad[i + 1] - path.phi_rad[i]))
        move = math.hypot(float(path.x_m[i + 1] - path.x_m[i]), float(path.z_m[i + 1] - path.z_m[i]))
        why = (f"the path turns the bucket {turn:.2f} rad within {100 * move:.1f} cm there" if turn > 0.5 * MAX_JOINT_STEP_RAD
               else f"the tip moves {100 * move:.1f} cm in one step there")
        raise PlanningError(
            f"{mode} pass refused: {path.segment[i + 1]}: joints jump {steps[i]:.2f} rad between two samples "
            f"at tip x={path.x_m[i + 1]:.2f} m z={path.z_m[i + 1]:.2f} m ({why}: a step the joints cannot follow)"
        )
    return q


# ----------------------------------------------------------------------------------------
# The operator's fine-tuning: regenerate from where the bucket is, without a jump.


def regenerate(plan: Plan, t_s: float, depth_m: float, pose: kin.Pose | None = None, rates=None) -> Plan:
    """A new plan for the rest of the pass with the new depth, starting at the plan's pose at
    t_s (or the measured `pose`/`rates`), moving on from there with the joints' current rates.

    Approach: re-planned to the same start with the new depth. Cutting or pull: the depth
    blends from the current one to the new one, the tip angle follows the depth (or stays the operator's, when the pass was asked with one), and the pull
    is re-solved so that the whole pass (already swept plus the rest) sweeps one bucket load.
    Scooping or lift: the depth no longer matters; the rest of the plan is returned re-timed.
    """
    r = plan.request
    if r.mode not in EXCAVATION_MODES:
        raise PlanningError(f"{r.mode}: the depth is fine-tuned in the excavating modes only")
    if not (isinstance(depth_m, (int, float)) and math.isfinite(depth_m) and depth_m > 0):
        raise PlanningError(f"depth {depth_m!r}: must be a number > 0")
    here = pose if pose is not None else plan.pose_at(t_s)
    now_rates = rates if rates is not None else plan.rates_at(t_s)
    segment = plan.segment_at(t_s)
    geometry, joints = plan.geometry, plan.joints
    new_request = replace(r, depth_m=float(depth_m))
    if segment == "approach":
        return _regenerate_approach(plan, t_s, float(depth_m), here, now_rates)
    if segment in ("scooping", "lift"):
        return remainder(plan, t_s, here, now_rates)
    i = plan.index_at(t_s)
    dig = np.array([s not in ("approach",) for s in plan.path.segment[: i + 1]])
    xs = np.concatenate([plan.path.x_m[: i + 1][dig], [here.x_m]])
    zs = np.concatenate([plan.path.z_m[: i + 1][dig], [here.z_m]])
    from daemon.planning.excavation import depth_reference, reference_surface

    surface = reference_surface(r.terrain, r.start_x_m, r.start_z_m)
    guide = depth_reference(r.terrain, r.start_x_m, r.start_z_m, geometry)
    done = swept_area(xs, zs, surface)
    alpha = _tip_angle(r.tip_angle_rad, r.soil, float(depth_m), geometry, r.kd)
    spec = ExcavationSpec(r.mode, r.start_x_m, r.start_z_m, float(depth_m), alpha, plan.info["target_area_m2"], None)
    # The motion now, as slopes along the pass, so that the new path leaves tangentially.
    vx, vz, vphi = kin.tip_rates(plan.joints_at(t_s) if pose is None else kin.inverse(*here, geometry, joints),
                                 now_rates, geometry)
    depth_slope = alpha_slope = 0.0
    if vx < -0.02:
        ground_slope = (guide.z_at(here.x_m + 0.01) - guide.z_at(here.x_m - 0.01)) / 0.02
        depth_slope = max(-3.0, min(3.0, vz / vx - ground_slope))
        alpha_slope = max(-5.0, min(5.0, vphi / -vx))
    resume = Resume(here.x_m, here.z_m, here.phi_rad, done, depth_slope, alpha_slope, (xs[:-1], zs[:-1]))
    dig_result = plan_excavation(spec, r.terrain, r.design, geometry, joints, resume, spacing_m=r.spacing_m)
    path = dig_result.path
    path.x_m[0], path.z_m[0], path.phi_rad[0] = here.x_m, here.z_m, here.phi_rad
    info = dict(plan.info)
    info.update(tip_angle_rad=alpha, pull_m=dig_result.pull_m, radius_scale=dig_result.radius_scale,
                limited_by_design=dig_result.limited_by_design, regenerated_at_s=float(t_s), area_before_m2=done)
    return _timed(new_request, path, dig_result.area_m2, info, geometry, joints, now_rates)


def _regenerate_approach(plan: Plan, t_s: float, depth_m: float, here: kin.Pose, rates) -> Plan:
    """During the approach: the same way to the start point, the bucket turning toward the
    new entry attitude over the rest of it, then the new dig."""
    r = plan.request
    geometry, joints = plan.geometry, plan.joints
    alpha = _tip_angle(r.tip_angle_rad, r.soil, depth_m, geometry, r.kd)
    spec = ExcavationSpec(r.mode, r.start_x_m, r.start_z_m, depth_m, alpha, plan.info["target_area_m2"], r.pull_m)
    dig = plan_excavation(spec, r.terrain, r.design, geometry, joints, spacing_m=r.spacing_m)
    i = plan.index_at(t_s) + 1
    approach = plan.path.indices("approach")
    rest = approach[approach >= i]
    x = np.concatenate([[here.x_m], plan.path.x_m[rest]])
    z = np.concatenate([[here.z_m], plan.path.z_m[rest]])
    phi = np.concatenate([[here.phi_rad], plan.path.phi_rad[rest]])
    s = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(x), np.diff(z)))])
    f = s / s[-1] if s[-1] > 0 else np.ones_like(s)
    phi = phi + (dig.entry_phi_rad - phi[-1]) * (f * f * (3.0 - 2.0 * f))
    b = PathBuilder()
    b.add("approach", x, z, phi)
    b.add_path(dig.path)
    info = dict(plan.info)
    info.update(tip_angle_rad=alpha, pull_m=dig.pull_m, radius_scale=dig.radius_scale,
                limited_by_design=dig.limited_by_design, regenerated_at_s=float(t_s))
    return _timed(replace(r, depth_m=depth_m), b.build(), dig.area_m2, info, geometry, joints, rates)


# A pass the operator ends backs out this far along its own way before it curls.
BACK_OUT_M = 0.3


# Rounds of raising and sampling again for an ended pass's way up its own cut.
FINISH_ROUNDS = 5


def finish_here(plan: Plan, t_s: float, pose: kin.Pose | None = None, rates=None) -> Plan:
    """The operator ends a pass the soil holds (seed 2.3(3)), in its cutting or pull: the
    bucket backs out `BACK_OUT_M` along its own way, rises up the column it has cut to the
    terrain's height curling to the carrying attitude (scooping), so that it holds what it
    has cut on the way to the truck instead of pouring it out of an open mouth, then lifts
    straight up clear of the terrain. No part of the bucket goes lower than where it stood,
    nor below the design."""
    r = plan.request
    geometry, joints = plan.geometry, plan.joints
    here = pose if pose is not None else plan.pose_at(t_s)
    now_rates = rates if rates is not None else plan.rates_at(t_s)
    b = PathBuilder()
    # First back out along the way the bucket came, where it has cut the soil away: the soil
    # that holds it lies ahead, and a bucket held at its relief pressure cannot curl or rise
    # through it.
    i = plan.index_at(t_s)
    dig = [k for k in range(i + 1) if plan.path.segment[k] != "approach"]
    if dig:
        px = np.concatenate([[here.x_m], plan.path.x_m[dig][::-1]])
        pz = np.concatenate([[here.z_m], plan.path.z_m[dig][::-1]])
        pp = np.concatenate([[here.phi_rad], plan.path.phi_rad[dig][::-1]])
        way = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(px), np.diff(pz)))])
        keep = way <= BACK_OUT_M
        if keep.sum() >= 2:
            b.add("scooping", px[keep], pz[keep], pp[keep])
            here = kin.Pose(float(px[keep][-1]), float(pz[keep][-1]), float(pp[keep][-1]))
    # Then up the column it has cut, curling on the way to the terrain's height: a bucket
    # curled about its pin would sweep its tip into the soil ahead again.
    rise = max(0.0, r.terrain.z_at(here.x_m) - here.z_m)
    turn = kin.CARRY_PHI_RAD - here.phi_rad
    n = max(2, int(math.ceil(max(abs(turn) / PIVOT_STEP_RAD, rise / SAMPLE_SPACING_M))) + 1)
    f = np.linspace(0.0, 1.0, n)
    phi = here.phi_rad + turn * smoothstep(f)
    x, z = np.full(n, here.x_m), here.z_m + rise * f
    _, oz = kin.bucket_outline_array(np.array([here.x_m]), np.array([here.z_m]), np.array([here.phi_rad]), geometry)
    lowest = float(oz.min())
    design = r.design

    def floor(xs):
        level = np.full(np.shape(xs), lowest)
        return level if design is None else np.maximum(level, design.z_at(xs))

    want = phi
    for _ in range(FINISH_ROUNDS):
        # raised where the curling bucket would reach below its floor (the tip only ever
        # rises), curled as far as the bucket joint allows there, and sampled densely again
        # where that stretched the way
        for _ in range(2):
            z = np.maximum.accumulate(lift_above(x, z, phi, floor, geometry))
            z[0] = here.z_m
            phi = clip_attitude(x, z, want, geometry, joints)
        rising = densify(Path(x, z, phi, ["scooping"] * len(x)))
        if len(rising) == len(x):
            break
        x, z, phi = rising.x_m, rising.z_m, rising.phi_rad
        want = phi
    else:
        # still stretching after the last round: the samples it put in are raised too
        z = np.maximum.accumulate(lift_above(x, z, phi, floor, geometry))
        z[0] = here.z_m
    b.add("scooping", x, z, phi)
    top = _clear_height(float(x[-1]), float(phi[-1]), r.terrain, design, geometry)
    if top > z[-1]:
        zl = np.linspace(float(z[-1]), top, max(2, int(math.ceil((top - z[-1]) / SAMPLE_SPACING_M)) + 1))
        xl = np.full(zl.size, x[-1])
        # the attitude held, as far as the bucket joint goes while the boom rises
        b.add("lift", xl, zl, clip_attitude(xl, zl, np.full(zl.size, phi[-1]), geometry, joints))
    info = dict(plan.info, ended_at_s=float(t_s))
    return _timed(plan.request, densify(b.build()), plan.area_m2, info, geometry, joints, now_rates)


def remainder(plan: Plan, t_s: float, pose: kin.Pose | None = None, rates=None) -> Plan:
    """The rest of `plan` from t_s, re-timed from the current pose and rates."""
    here = pose if pose is not None else plan.pose_at(t_s)
    now_rates = rates if rates is not None else plan.rates_at(t_s)
    i = plan.index_at(t_s) + 1
    p = plan.path
    b = PathBuilder()
    b.add(plan.segment_at(t_s), [here.x_m], [here.z_m], [here.phi_rad])
    b.add_path(Path(p.x_m[i:], p.z_m[i:], p.phi_rad[i:], p.segment[i:]))
    info = dict(plan.info, regenerated_at_s=float(t_s))
    return _timed(plan.request, b.build(), plan.area_m2, info, plan.geometry, plan.joints, now_rates)
