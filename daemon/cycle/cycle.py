"""`WorkCycle`: the phase machine of seed 2.3 on the control tick.

Every tick `step(state, lifecycle, t_s)` takes the filtered machine state and returns a
reference per joint (angle and rate: the PID's setpoint and feedforward) with the kind of
motion whose gains apply. What happens in each phase (numbers as in seed 2.3 and Table 1):

1. SELECT: nothing moves until the operator has chosen the pattern and the start point
   (`select_pattern`), the truck is known (`set_truck`) and the operator says `start`.
2. TRAVEL: the swing turns to the start point's azimuth in the site frame first (seed 3.1);
   the boom, arm and bucket follow the pass's approach (a straight line, seed 3.5, with the
   bucket angle of the pattern) but never past its end before the swing has arrived, and,
   coming back from the truck, not before the bucket has swung clear of the truck's sides.
3. EXCAVATE: the pass's cutting, pull or shaping, scooping and lift. `set_depth` regenerates
   the rest of the pass from the measured tip pose (seed 3.3(3), `planning.regenerate`). The
   executed path of the cutting edge lowers the machine's terrain (`SiteModel.sweep`, a
   sample per tick; `record_sweep` at the pass's end).
4. SWING_TO_TRUCK: the target azimuth from the truck's and the machine's positions and the
   machine's azimuth; the swing starts once the bucket is above the truck's sides.
5. TO_UNLOAD: the bucket to the unloading position, chosen from the truck's position, its
   azimuth and the number of loads so far (`TruckSpec.unloading_point`).
6. UNLOAD: the dump, at the operator's unloading speed (`set_unload_speed`). Then back to 1,
   or, when the operator asked for it (``advance``), on to the next start point along the
   design until the region reaches it (then DONE).

The plan's clock runs at real time while every joint follows its reference; it slows when a
joint falls more than `cycle.slow_error_rad` behind and stops at `cycle.stop_error_rad`, so a
pass through hard soil takes longer (the slowdown of seed 3.4(2), 3.6) instead of tripping the
supervisor's tracking-error fault. The reference rate (feedforward) slows with it.

Anything but ACTIVE or READY (HOLD keeps the plan; FAULT, ESTOP or INACTIVE drop the pass back
to SELECT, to be started again by the operator) freezes the clock: the cycle never moves a
machine the lifecycle has stopped.

Planning is never done in `step` (`daemon.cycle.planner`): a pass plan takes milliseconds, a
search along the design several of them. The cycle hands the work (a function of what it knew
when it asked) to its planner and, while the plan is being made, holds the joints where their
references stand (the plan's clock and the swing's ramp wait, their rates fed forward as 0)
and waits in its phase; it takes the plan in the first tick after it is made. A plan not made
within `cycle.plan_late_s` is late: the cycle says so (event ``plan_late``) and goes on waiting.
The operator's verbs that plan (`select_pattern`, `set_depth` under way, `end_pass`) return
`PLANNING` when the plan is not made at once and give their reply, or their refusal, to their
`on_reply` when it is; with the inline planner of the lockstep runs they return at once, and
the cycle does exactly what it did when it planned in the tick. Pure: no clock, no bus, no
thread; times come in as arguments.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from types import SimpleNamespace
from typing import Any, Callable

import numpy as np

from daemon.control.reference import RampReference
from daemon.cycle.job import MIN_AHEAD_OF_FOOT_M, JobError, JobRequest, check_request, check_value
from daemon.cycle.phases import MOVING_PHASES, Phase
from daemon.cycle.planner import InlinePlanner, Planner, PlanTicket
from daemon.cycle.settings import CycleSettings
from daemon.cycle.site import SiteModel
from daemon.geometry import frames
from daemon.geometry import kinematics as kin
from daemon.geometry.truck import TruckSpec
from daemon.planning import Plan, PlanningError, finish_here, plan_pass, regenerate
from daemon.planning.loading import Truck
from daemon.product_model.protection import cutting_edge_site
from daemon.safety.lifecycle import Lifecycle
from daemon.safety.supervisor import ExclusionZone
from daemon.settings import Settings, stopping_times_s

ARM_JOINTS = ("boom", "arm", "bucket")
SHAPING_NEAR_DESIGN_M = 0.03  # a planned tip this close above the design is shaping it
# The swing reference runs at most this share of the stop error ahead of the swing (between
# the slow and the stop error: the plan's clock slows with it, and never stops for it).
SWING_LEAD_SHARE = 0.6
# Phases whose plan moves the bucket (a stall is looked for in them).
# The contour error looks for the nearest point of the planned path this many samples either
# side of the plan's present one (samples are about 1-3 cm apart).
PATH_WINDOW_SAMPLES = 100
# Planned poses keep this far inside the supervisor's end-stop margin (joint_limit_margin_rad).
PLAN_RANGE_MARGIN_RAD = 0.01
# The plan's clock slower than this share of real time counts toward a stall.
STALL_SPEED = 0.05
# ... and so does a swing slower than this that should be turning (rad/s).
SWING_STILL_RAD_S = 0.02
# The plan's clock in free air with an empty bucket (the segments below) waits for a joint
# behind its reference, not for one ahead of it in the way the reference is going. In the pass
# every error counts, and on the way to the truck too: a loaded bucket whose joints are off in
# opposite senses tilts and spills (tried: 0.4 m3 more spilled on the way over a job).
FREE_AIR_SEGMENTS = ("approach", "dumping", "to_standby")
# The unloading point keeps the bucket this much farther from an exclusion zone than the
# supervisor's margin (m), moved along the bed by the bucket's depth in the zone and
# ZONE_STEP_M more at a time, at most ZONE_TRIES plans, within UNLOAD_SPAN of the bed's
# length either side of its centre.
ZONE_CLEARANCE_M = 0.15
ZONE_STEP_M = 0.1
ZONE_TRIES = 4
UNLOAD_SPAN = 0.35
# A reference slower than this is going nowhere: its whole error counts (rad/s) ...
MOVING_RATE_RAD_S = 1e-3
# ... and so does the tip's, where the plan's tip moves slower than this (m/s); its direction
# of travel is found over this step of the plan's joint rates.
MOVING_TIP_M_S = 1e-3
DIRECTION_STEP_S = 0.01
# A planned pass is kept for the 3D view with at most about this many points.
PLANNED_POINTS = 200
# A bucket whose mouth (top face) is more than this from level pours its heaped load out once
# it is out of the ground (rad; 20 deg, the heap's slope [E]): a pass the operator ends in the
# scooping with the bucket still that open curls it on the way up first (`end_pass`).
HOLDING_MOUTH_RAD = 0.35


class _Planning:
    """What an operator verb returns while its plan is being made: the reply goes to its
    `on_reply(result, error)` once the plan is taken in the tick."""

    def __repr__(self) -> str:
        return "PLANNING"


PLANNING = _Planning()
Reply = Callable[[dict | None, "JobError | None"], None]


@dataclass
class _Asked:
    """A plan asked for and not yet taken in: the ticket, when it was asked (the tick's
    clock), what to do with it on the tick (`take(ticket)`: the reply dict, PLANNING when it
    asked for the next plan in turn, or JobError), who waits for the reply."""

    kind: str
    ticket: PlanTicket
    t_asked_s: float
    take: Callable[[PlanTicket], Any]
    on_reply: Reply | None = None
    late: bool = False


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
class CycleOutput:
    references: dict[str, tuple[float, float]]  # joint -> (angle rad, rate rad/s)
    motion: str | None  # traveling | excavating | shaping | loading (control.modes)
    phase: Phase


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


def path_distance_m(path, index: int, x_m: float, z_m: float, window: int = PATH_WINDOW_SAMPLES) -> float:
    """Distance from (x, z) to the planned tip path near sample `index` (its segments within
    `window` samples either side): the contour error, whatever the plan's clock says."""
    lo, hi = max(index - window, 0), min(index + window + 1, len(path.x_m))
    px, pz = path.x_m[lo:hi], path.z_m[lo:hi]
    if px.size < 2:
        return math.hypot(x_m - float(px[0]), z_m - float(pz[0]))
    ax, az, dx, dz = px[:-1], pz[:-1], np.diff(px), np.diff(pz)
    length2 = dx * dx + dz * dz
    f = np.clip(((x_m - ax) * dx + (z_m - az) * dz) / np.where(length2 > 0.0, length2, 1.0), 0.0, 1.0)
    return float(np.min(np.hypot(ax + f * dx - x_m, az + f * dz - z_m)))


def scaled_machine(settings: Settings, share: float):
    """geometry and joints for the planner: the joints' rates scaled by `share`, their ranges
    kept `PLAN_RANGE_MARGIN_RAD` inside the supervisor's end-stop margin (a pass planned into
    that margin is stopped there by the JOINT_LIMIT inhibit and falls behind its plan)."""
    j = settings.joints
    inset = settings.safety.joint_limit_margin_rad + PLAN_RANGE_MARGIN_RAD

    def planned(n: str):
        spec = getattr(j, n)
        return replace(spec, max_rate_rad_s=share * spec.max_rate_rad_s, min_rad=spec.min_rad + inset, max_rad=spec.max_rad - inset)

    joints = replace(j, **{n: planned(n) for n in ARM_JOINTS})
    return SimpleNamespace(geometry=settings.geometry, joints=joints)


def rotate_tilt(pitch_rad: float, roll_rad: float, d_swing_rad: float) -> tuple[float, float]:
    """The upper structure's (pitch, roll) after swinging by d_swing on a tilted undercarriage."""
    c, s = math.cos(d_swing_rad), math.sin(d_swing_rad)
    return pitch_rad * c + roll_rad * s, -pitch_rad * s + roll_rad * c


class WorkCycle:
    def __init__(self, settings: Settings, site: SiteModel, planner: Planner | None = None):
        """`planner`: who makes the plans (`daemon.cycle.planner`); by default the inline one,
        which makes them at once."""
        self.settings = settings
        self.cfg = settings.cycle
        self.geometry = settings.geometry
        self.reach_m = kin.max_reach_m(settings.geometry, settings.joints)  # the tip from the boom foot pin
        self.site = site
        self.planner = scaled_machine(settings, self.cfg.plan_rate_share)
        self.load_planner = scaled_machine(settings, self.cfg.load_rate_share)
        swing = settings.joints.swing
        self.swing_joint = swing
        self.swing_ref = RampReference(self.cfg.swing_rate_share * swing.max_rate_rad_s, swing.max_accel_rad_s2, continuous=True)
        # how long the supervisor's stopping judgement lets a joint run on before it brakes
        # (the lookahead at the commanded rate, the valve's response; the loaded swing's rate
        # is both)
        self.zone_latency_s = sum(stopping_times_s(settings))
        # how far past the dump azimuth that judgement may see the swing stop (rad): half the
        # clearance the dump keeps beyond the supervisor's margin, at the bucket's radius
        self._zone_slack_rad = 0.0
        self._unload_moved: dict[int, tuple[float, str]] = {}  # the dumps found clear of the zones: position -> (u, zone)
        self.phase = Phase.SELECT
        self.job: JobRequest | None = None
        self.truck: TruckSpec | None = None
        self.depth_m: float | None = None
        self.unload_speed = self.cfg.unload_speed
        self.started = False
        self.plan: Plan | None = None
        self.plan_t = 0.0
        self.parking = False  # moving back to the dig azimuth after the last dump, nothing to dig
        self.dig_swing: float | None = None
        self.truck_swing: float | None = None
        self.truck_sector: tuple[float, float] | None = None  # swing offsets from truck_swing the bucket is over the truck
        self.swing_target: float | None = None
        self.swing_gate_z: float | None = None  # the swing waits for the tip to be this high (body z)
        # the way round to the truck was held fast: back to the dig azimuth, round again only
        # once the tip is above the truck's sides (swing_gate_z)
        self.backing_off = False
        # the bucket's lowest point stays above this (body z) while it is over the truck
        self.truck_top_z: float | None = None
        self._above_truck: tuple[Plan, np.ndarray] | None = None  # a plan and its bucket's lowest point per sample
        self.hold: dict[str, float] = {}
        self.refs: dict[str, tuple[float, float]] = {}
        # the way each reference is going (rad/s): the plan's own rate, not slowed by the
        # clock, so that a clock that stopped still knows which side of a joint is behind
        self.ref_ways: dict[str, float] = {}
        self._held_plan: Plan | None = None  # the plan whose clock stands at a limit this tick
        self.last_state = None
        self.t_last_s: float | None = None
        self.cycle_start_s: float | None = None
        self.cycle_index = 0
        self.loads = 0
        self.passes = 0
        self.pass_cut_m3 = 0.0
        self.plan_start_x_m = math.nan  # body x of the start point of the pass under way
        self.cycles: list[CycleRecord] = []
        self.events: list[dict] = []
        self.tracking = Tracking()
        self.sweep = site.sweep()  # the pass's cutting edge, a sample per tick
        self.remaining_m3: float | None = None
        self.message = "waiting for the operator: select_pattern, set_truck, start"
        self.clock_speed = 1.0
        self.slowed_s = 0.0  # time the plan's clock ran slower than real time, summed
        # per moving phase: seconds, the plan's clock's seconds in them, and the seconds each
        # cause (a joint's error, or the tip's) held the clock below real time
        self.clock_account: dict[str, dict] = {}
        self.stopped_s = 0.0  # how long the clock has stood still in this pass
        self.stalled = False  # the pass has stalled (told once per pass)
        self.stalls = 0
        # the passes as planned, in the site frame, for the 3D view (`planned_passes`)
        self.planned: list[dict] = []
        self._recorded_plan: Plan | None = None
        self.last_dig_depth_m: float | None = None  # the depth the last pass was planned for
        self.refused: list[str] = []  # why the last search for a next start point found none
        self.left_at: list[dict] = []  # ... and where the soil it left lies (site X, Y, height above the design)
        # Told of every finished pass that cut something (the as-built record). It is called
        # in the tick: it must only hand the pass on (a queue), never write to disk itself.
        self.on_pass: Callable[[PassDone], None] | None = None
        # what the supervisor keeps the bucket out of for this work (the truck's cab)
        self.exclusion_zones: list = []
        self.pass_t_start_s: float | None = None
        self.pass_min_clearance_m: float | None = None
        self.plan_runner: Planner = planner if planner is not None else InlinePlanner()
        self._asked: _Asked | None = None  # a plan being made beside the tick
        self.plans_asked = 0
        self.plans_late = 0  # plans not made within cycle.plan_late_s
        self.plan_wait_max_s = 0.0  # the longest the cycle waited for one (tick clock)

    # -- planning beside the tick ----------------------------------------------------------
    @property
    def planning(self) -> str | None:
        """What plan the cycle waits for (its kind), or None."""
        return self._asked.kind if self._asked is not None else None

    def _ask(self, kind: str, work: Callable[[], Any], take: Callable[[PlanTicket], Any], on_reply: Reply | None = None):
        """Have the planner do `work`; `take(ticket)` on the tick once it is done. Made at once
        (the inline planner): what `take` returns, or its JobError raised. Else PLANNING, and
        the reply goes to `on_reply` when the plan is taken."""
        if self._asked is not None:  # pragma: no cover - the callers refuse or wait first
            raise JobError("BUSY", f"a plan ({self._asked.kind}) is being made")
        self.plans_asked += 1
        ticket = self.plan_runner.submit(kind, work)
        asked = _Asked(kind, ticket, self.t_last_s or 0.0, take, on_reply)
        if self.plan_runner.poll(ticket):
            return take(ticket)
        self._asked = asked
        return PLANNING

    def _take_asked(self, t_s: float) -> bool:
        """The plan asked for, taken in when it is made (True); False while it is not."""
        asked = self._asked
        waited = t_s - asked.t_asked_s
        self.plan_wait_max_s = max(self.plan_wait_max_s, waited)
        if not self.plan_runner.poll(asked.ticket):
            if waited >= self.cfg.plan_late_s and not asked.late:
                asked.late = True
                self.plans_late += 1
                self.message = f"waiting for the planner: {asked.kind} asked {waited:.2f} s ago; the joints hold where they are"
                self._event("plan_late", plan=asked.kind, waited_s=round(waited, 3), phase=self.phase.value)
            return False
        self._asked = None
        try:
            out = asked.take(asked.ticket)
        except JobError as exc:
            if asked.on_reply is not None:
                asked.on_reply(None, exc)
            return True
        if asked.late:
            self._event("plan_made", plan=asked.kind, waited_s=round(waited, 3))
        if out is PLANNING:
            if self._asked is not None and self._asked.on_reply is None:
                self._asked.on_reply = asked.on_reply  # the next plan in turn gives the reply
            return self._asked is None
        if asked.on_reply is not None:
            asked.on_reply(out, None)
        return True

    def _drop_asked(self, why: str) -> None:
        """The plan asked for is no longer wanted (the work stopped): its result is dropped
        and whoever waits for a reply is told why."""
        asked, self._asked = self._asked, None
        if asked is None:
            return
        self.plan_runner.cancel(asked.ticket)
        self._event("plan_dropped", plan=asked.kind, reason=why)
        if asked.on_reply is not None:
            asked.on_reply(None, JobError("CANCELLED", f"{asked.kind}: not made, {why}"))

    def _waiting_output(self, measured: dict[str, float]) -> CycleOutput:
        """While a plan is being made: the references stand where they are, their rates 0 (the
        joints brake to them, never a jump), the phase unchanged."""
        if not self.refs:
            self._hold_at(measured)
            return CycleOutput({}, None, self.phase)
        self.refs = {name: (angle, 0.0) for name, (angle, _) in self.refs.items()}
        self.ref_ways = {}
        return CycleOutput(dict(self.refs), self._motion(), self.phase)

    def _refuse_while_planning(self, verb: str) -> None:
        if self._asked is not None:
            raise JobError("BUSY", f"{verb}: a plan ({self._asked.kind}) is being made; ask again when it is (status: planning)")

    # -- the operator's decisions (Table 1, man) -------------------------------------------
    def select_pattern(self, job: JobRequest, on_reply: Reply | None = None):
        """Phase 1: the pattern and start point. Planned before the reply so that an
        unreachable start is refused with the reason; refused outside SELECT and DONE. The
        reply dict, or PLANNING (the reply to `on_reply`)."""
        if self.phase not in (Phase.SELECT, Phase.DONE):
            raise JobError("BUSY", f"a pattern is chosen in phase {Phase.SELECT.value}; the cycle is in {self.phase.value}")
        self._refuse_while_planning("select_pattern")
        state = self._need_state()

        def work():
            plan, dig_swing, start_x = self._plan_dig(state, job, job.depth_m)
            pose = state.pose
            region = self.site.region_from(pose.x_m, pose.y_m, (pose.heading_rad - dig_swing) % (2 * math.pi), self.reach_m)
            return plan, dig_swing, start_x, region

        return self._ask("select_pattern", work, lambda ticket: self._selected(state, job, *ticket.result()), on_reply)

    def _selected(self, state, job: JobRequest, plan: Plan, dig_swing: float, start_x: float, region) -> dict:
        if self.phase not in (Phase.SELECT, Phase.DONE):  # pragma: no cover - nothing moves the phase meanwhile
            raise JobError("BUSY", f"the cycle went on to {self.phase.value} while the pattern was planned")
        self.job, self.depth_m = job, job.depth_m
        self.plan, self.plan_t, self.dig_swing = plan, 0.0, dig_swing
        self.plan_start_x_m = start_x
        self.parking = False
        self.refused, self.left_at = [], []  # the last job's search for a next start point
        self.phase = Phase.SELECT
        self.site.use_region(region)
        self.remaining_m3 = self.site.remaining_m3()
        self.message = "pattern selected: set_truck and start"
        self._event("pattern_selected", mode=job.mode, start_x_m=start_x, dig_swing_rad=dig_swing,
                    duration_s=plan.duration_s, remaining_m3=self.remaining_m3)
        return {"mode": job.mode, "start_body_x_m": start_x, "dig_swing_rad": dig_swing, "plan_duration_s": plan.duration_s,
                "remaining_m3": self.remaining_m3}

    def set_truck(self, truck: TruckSpec) -> dict:
        check_request(truck)
        self._refuse_while_planning("set_truck")  # the plan being made may be the way to this truck
        state = self._need_state()
        point = truck.unloading_point(0, self.cfg.unload_positions)
        d = math.hypot(point[0] - state.pose.x_m, point[1] - state.pose.y_m)
        if d - self.geometry.boom_foot_forward_m > self.reach_m:
            raise JobError("UNREACHABLE", f"the truck's bed centre is {d:.1f} m from the swing centre, beyond the reach "
                                          f"of {self.reach_m:.2f} m from the boom foot pin")
        if d < 3.0:
            raise JobError("UNREACHABLE", f"the truck's bed centre is {d:.1f} m from the swing centre: too close to dump into")
        self.truck = truck
        # the cab, where the driver sits: the one zone a loading machine's operator must keep
        # the bucket out of (the bucket goes round over the bed's rear end)
        self.exclusion_zones = [ExclusionZone("truck cab", *truck.cab())]
        self._unload_moved = {}  # the truck moved: the dumps are found clear again
        self._event("truck_set", x_m=truck.x_m, y_m=truck.y_m, heading_rad=truck.heading_rad)
        return {"distance_m": d}

    def set_depth(self, depth_m: float, on_reply: Reply | None = None):
        """Phase 3: the operator's fine-tuning of the depth; the pass is regenerated from where
        the bucket is (seed 3.3(3)) when it is under way, else kept for the next passes. The
        reply dict, or PLANNING while the regenerated pass is made (the reply to `on_reply`)."""
        depth_m = check_value(JobRequest, "depth_m", depth_m)
        self._refuse_while_planning("set_depth")
        if self.plan is not None and self.phase in (Phase.TRAVEL, Phase.EXCAVATE) and not self.parking:
            segment = self.plan.segment_at(self.plan_t)
            if segment in ("scooping", "lift"):
                # the pass is coming up out of its cut: there is no depth left to change
                raise JobError("BAD_PHASE", f"the pass is {segment}: its depth no longer applies; end_pass lifts it out from here")
            state = self._need_state()
            tip = state.tip_body
            rates = kin.JointAngles(*(state.joints[n].rate_rad_s for n in ARM_JOINTS))
            plan, plan_t, depth = self.plan, self.plan_t, float(depth_m)

            def work() -> Plan:
                try:
                    return regenerate(plan, plan_t, depth, pose=tip, rates=rates)
                except (PlanningError, kin.KinematicsError) as exc:
                    raise JobError("UNREACHABLE", f"depth {depth:g} m refused: {exc}") from exc

            def take(ticket: PlanTicket) -> dict:
                self.plan, self.plan_t = ticket.result(), 0.0
                self.stalled, self.stopped_s, self.message = False, 0.0, ""
                return self._depth_set(depth, True)

            return self._ask("set_depth", work, take, on_reply)
        return self._depth_set(float(depth_m), False)

    def _depth_set(self, depth_m: float, regenerated: bool) -> dict:
        self.depth_m = depth_m
        self._event("depth_set", depth_m=self.depth_m, regenerated=regenerated)
        return {"depth_m": self.depth_m, "regenerated": regenerated}

    def end_pass(self, on_reply: Reply | None = None):
        """Phase 3: the operator ends the pass where the bucket is (a stalled cut the depth
        cannot free). In the cutting or pull, the bucket curls from here to hold what it has
        cut and lifts clear (`planning.finish_here`), and the cycle goes on to the truck; so
        it does in the scooping while the bucket is still too open to hold its load (a curl
        the soil stopped early: lifted as it is, it would pour the load out on the way). A
        bucket curled that far, or lifting (or held fast ending a pass), goes from here to the
        truck with what it holds."""
        if self.phase is not Phase.EXCAVATE or self.plan is None:
            raise JobError("BAD_PHASE", f"a pass is ended in phase {Phase.EXCAVATE.value}; the cycle is in {self.phase.value}")
        self._refuse_while_planning("end_pass")
        state = self._need_state()
        segment = self.plan.segment_at(self.plan_t)
        open_ = segment == "scooping" and kin.mouth_angle_rad(state.tip_body.phi_rad) > HOLDING_MOUTH_RAD
        if (segment not in ("scooping", "lift") or open_) and "ended_at_s" not in self.plan.info:
            rates = kin.JointAngles(*(state.joints[n].rate_rad_s for n in ARM_JOINTS))
            plan, plan_t = self.plan, self.plan_t

            def work() -> Plan | None:
                try:
                    return finish_here(plan, plan_t, pose=state.tip_body, rates=rates)
                except (PlanningError, kin.KinematicsError):
                    return None  # no curl from here (the design, a joint's range): straight to the truck

            def take(ticket: PlanTicket):
                curl = ticket.result()
                if curl is None:
                    return self._end_pass_here(state, on_reply)
                self.plan, self.plan_t = curl, 0.0
                self.stalled, self.stopped_s, self.message = False, 0.0, "pass ended by the operator: curling and lifting out"
                self._event("pass_ended", by="operator", curl=True)
                return {"phase": self.phase.value}

            return self._ask("end_pass", work, take, on_reply)
        return self._end_pass_here(state, on_reply)

    def _end_pass_here(self, state, on_reply: Reply | None):
        """The pass ends where the bucket is: on to the truck with what it holds."""
        t_s = self.t_last_s or 0.0
        self._finish_pass(t_s)
        self._event("pass_ended", by="operator", curl=False)
        return self._begin_loading(state, {n: e.angle_rad for n, e in state.joints.items()}, t_s,
                                   then=lambda: {"phase": self.phase.value}, on_reply=on_reply)

    def set_unload_speed(self, share: float) -> dict:
        self.unload_speed = check_value(CycleSettings, "unload_speed", share)
        return {"unload_speed": self.unload_speed}

    def start(self) -> dict:
        if self._asked is not None and self._asked.kind == "select_pattern":
            raise JobError("BUSY", "start: the pattern is still being planned (select_pattern's reply says when it is)")
        if self.job is None:
            raise JobError("NO_PATTERN", "no excavation pattern selected (select_pattern)")
        if self.truck is None:
            raise JobError("NO_TRUCK", "no truck position set (set_truck)")
        if self.phase is Phase.DONE:
            raise JobError("DONE", "the job is done; select a new pattern")
        self.started = True
        self.message = ""
        return {"phase": self.phase.value}

    def stop(self) -> dict:
        """End the job: the machine holds where it is, the plan is dropped (and one being made)."""
        self._drop_asked("the job was stopped")
        self.started = False
        self._record_cut(self.t_last_s or 0.0)
        self.plan = None
        self._set_phase(Phase.DONE, self.t_last_s or 0.0)
        self.message = "stopped by the operator"
        return {"phase": self.phase.value}

    def flush_pass(self, t_s: float) -> None:
        """The controller stops with a pass under way (SIGTERM, the end of a run): what the
        bucket swept so far lowers the machine's terrain and goes to the as-built record, as
        a pass cut short does; the cycle is not otherwise changed."""
        if self.phase is Phase.EXCAVATE and self.sweep.samples >= 2:
            self._record_cut(t_s)

    @property
    def finished(self) -> bool:
        return self.phase is Phase.DONE and self.plan is None and self.swing_target is None and self._asked is None

    # -- the tick --------------------------------------------------------------------------
    def step(self, state, lifecycle: Lifecycle, t_s: float) -> CycleOutput:
        dt = 0.0 if self.t_last_s is None else min(max(t_s - self.t_last_s, 0.0), 0.05)
        self.t_last_s = t_s
        self.last_state = state
        measured = {n: e.angle_rad for n, e in state.joints.items()}
        if lifecycle in (Lifecycle.FAULT, Lifecycle.ESTOP, Lifecycle.INACTIVE):
            if self._asked is not None:
                if self.started or self._asked.kind != "select_pattern":
                    self._drop_asked(f"the lifecycle went to {lifecycle.value}")
                else:
                    self._take_asked(t_s)  # a pattern chosen while nothing runs: it moves nothing
            if self.started and self.phase not in (Phase.SELECT, Phase.DONE):
                self._abort(t_s, f"stopped in {self.phase.value}: lifecycle {lifecycle.value}")
            self._hold_at(measured)
            return CycleOutput({}, None, self.phase)
        if self._asked is not None and not self._take_asked(t_s):
            if lifecycle is Lifecycle.HOLD or not (self.started or self.parking) or state.pose is None:
                self._hold_at(measured)
                return CycleOutput({}, None, self.phase)
            return self._waiting_output(measured)
        if lifecycle is Lifecycle.HOLD or not (self.started or self.parking) or state.pose is None:
            self._hold_at(measured)
            return CycleOutput({}, None, self.phase)
        if self.phase is Phase.SELECT and not self.parking:
            if self.plan is None:
                self._hold_at(measured)
                return CycleOutput({}, None, self.phase)
            self._begin_travel(t_s)
        if not self.hold:
            self._hold_at(measured)

        speed, cause = self._clock_speed(measured, state)
        self.clock_speed = speed
        if speed < 0.999:
            self.slowed_s += dt
        if self.plan is not None and self.phase in MOVING_PHASES:
            acct = self.clock_account.setdefault(self.phase.value, {"s": 0.0, "clock_s": 0.0, "slowed_by_s": {}})
            acct["s"] += dt
            acct["clock_s"] += dt * speed
            if speed < 0.999:
                acct["slowed_by_s"][cause] = acct["slowed_by_s"].get(cause, 0.0) + dt
        # a clock creeping at a few per cent is as stalled as one standing still
        moving = self.plan is not None and not self.parking and self.phase in MOVING_PHASES
        swing_stuck = self._swing_stuck(state)
        self.stopped_s = self.stopped_s + dt if (speed < STALL_SPEED or swing_stuck) and moving else 0.0
        if self.stopped_s >= self.cfg.stall_s and not self.stalled:
            self.stalled = True
            self.stalls += 1
            seg = self.plan.segment_at(self.plan_t)
            self._event("stalled", segment=seg, phase=self.phase.value, depth_m=self.current_depth_m())
            if self.phase is Phase.EXCAVATE:
                self.message = f"the pass stalled in {seg}: the soil holds the bucket; change the depth (set_depth)"
            elif self.phase is Phase.TRAVEL and swing_stuck:
                # the swing back to the dig stands still short of it: the pass cannot start here
                self._abort(t_s, f"the swing back to the dig is held at {measured['swing']:.2f} rad (target "
                                 f"{self.swing_target:.2f} rad): something the terrain model does not know is in the "
                                 "way, or the supervisor stopped it (an exclusion zone such as the truck's cab)")
                self._hold_at(measured)
                return CycleOutput({}, None, self.phase)
            elif self.phase is Phase.TRAVEL:
                self._start_here(state, t_s)
                if self._asked is not None:
                    return self._waiting_output(measured)
                if self.plan is None:
                    return CycleOutput({}, None, self.phase)
            elif self.phase is Phase.SWING_TO_TRUCK and not self.backing_off and self.swing_gate_z is not None:
                # Held fast on the way round below the truck's sides: the bucket swung into
                # ground the terrain model does not have (a trench's wall, spill beside the
                # cut). It goes back the way it came, to the dig azimuth, while the lift goes
                # on, and round again only above the truck's sides, where nothing is in the way.
                self.backing_off = True
                self.stalled, self.stopped_s = False, 0.0
                self.message = "the swing to the truck was held fast low down: back, up, and round above the truck's sides"
                self._event("swing_backed_off", segment=seg, swing_rad=measured["swing"])
            else:
                self._abort(t_s, f"the bucket is held fast in {seg} ({self.phase.value}), not in a cut: "
                                 "something the terrain model does not know is in the way, or the supervisor "
                                 "stopped it (an exclusion zone such as the truck's cab, the design)")
                self._hold_at(measured)
                return CycleOutput({}, None, self.phase)
        self._advance(state, measured, dt, speed, t_s)
        if self._asked is not None:  # a plan asked for on the way (the next pass, the way to the truck)
            return self._waiting_output(measured)
        if self.plan is not self._recorded_plan:
            self._recorded_plan = self.plan
            if self.plan is not None and self.plan.mode != "loading" and self.dig_swing is not None:
                self._record_plan(state, t_s)
        return self._output(state, measured, speed)

    def _swing_stuck(self, state) -> bool:
        """The swing should be turning (a target not reached, its gate open) and stands still:
        held fast, or stopped by the supervisor (an exclusion zone, the design), while the
        front waits for it at the end of its way. Counted toward a stall like a stopped clock."""
        if self.swing_target is None or self.swing_gate_z is not None or self.swing_ref.angle_rad is None:
            return False
        swing = state.joints.get("swing")
        if swing is None:
            return False
        far = abs(math.remainder(swing.angle_rad - self.swing_target, 2 * math.pi)) > 2.0 * self.cfg.arrive_tolerance_rad
        return far and abs(swing.rate_rad_s) < SWING_STILL_RAD_S

    def _record_plan(self, state, t_s: float) -> None:
        self.last_dig_depth_m = self.plan.request.depth_m
        path = self.plan.path
        step = max(1, len(path.x_m) // PLANNED_POINTS)
        x, z = path.x_m[::step], path.z_m[::step]
        pts = self._frame(state, self.dig_swing).to_site_array(np.column_stack([x, np.zeros_like(x), z]))
        self.planned.append({"t_s": round(t_s, 3), "kind": self.plan.mode, "cycle": self.cycle_index,
                             "points": np.round(pts, 3).tolist()})

    # -- phases ----------------------------------------------------------------------------
    def _begin_travel(self, t_s: float) -> None:
        self.cycle_start_s = t_s
        self.cycle_index += 1
        self._aim_swing(self.dig_swing)
        self._set_phase(Phase.TRAVEL, t_s)

    def _aim_swing(self, target: float | None, loaded: bool = False) -> None:
        """The swing's next target; a loaded swing brakes less hard (`loaded_brake_share`)
        and, toward a truck with an exclusion zone (its cab), starts braking as early as the
        supervisor's judgement of the zones asks for (`RampReference.latency_s`: its lookahead
        and the valve's response): else the supervisor sees the swing unable to stop short of
        the dump azimuth, into the cab beyond it, and stops it in mid-swing."""
        self.swing_target = target
        rated = self.swing_joint.max_accel_rad_s2
        self.swing_ref.brake = self.cfg.loaded_brake_share * rated if loaded else rated
        zoned = loaded and bool(self.exclusion_zones)
        self.swing_ref.latency_s = self.zone_latency_s if zoned else 0.0
        self.swing_ref.latency_slack_rad = self._zone_slack_rad if zoned else 0.0

    def _advance(self, state, measured, dt: float, speed: float, t_s: float) -> None:
        swing_now = measured["swing"]
        plan = self.plan
        # the swing: toward its target once its gate opens
        if self.swing_target is not None:
            gate_open = self.swing_gate_z is None or (state.tip_body is not None and state.tip_body.z_m >= self.swing_gate_z)
            target = self.swing_target
            if gate_open:
                self.swing_gate_z = None
                self.backing_off = False
            elif self.backing_off and self.dig_swing is not None:
                target = self.dig_swing  # back out the way it came while the bucket rises
            else:
                # Below the truck's sides: the swing may turn up to the edge of the sector over
                # the truck while the bucket rises (a fence it stops at, not the truck), and on
                # to the truck once the bucket is above them.
                target = self._truck_fence(swing_now)
                if target is None and self.swing_ref.angle_rad is not None:
                    # over the sector's edge already (the swing coasted past the fence): the
                    # ramp stays where it is, still held within its lead of the swing
                    target = self.swing_ref.angle_rad
            if target is not None:
                # The swing has its own loop: its ramp goes on while the plan's clock waits for
                # the front (an upper structure turning at 1 rad/s cannot stop at once; a frozen
                # reference would make it overshoot and turn back), and a swing slower than the
                # ramp (a loaded bucket) holds the ramp back instead.
                self.swing_ref.step(target, dt)
                self.swing_ref.hold_within(swing_now, state.joints["swing"].rate_rad_s, SWING_LEAD_SHARE * self.cfg.stop_error_rad)
        swing_arrived = self.swing_target is None or (
            abs(math.remainder(swing_now - self.swing_target, 2 * math.pi)) < self.cfg.arrive_tolerance_rad
            and self.swing_ref.angle_rad is not None
            and abs(math.remainder(self.swing_ref.angle_rad - self.swing_target, 2 * math.pi)) < 1e-6)
        if plan is None:
            if self.parking and swing_arrived:
                self.parking = False
                self.swing_target = None
            return
        # the plan's clock
        limit = plan.duration_s
        phase = self.phase
        if phase is Phase.TRAVEL or (self.parking and phase in (Phase.SELECT, Phase.DONE)):
            if self.truck_sector is not None and self._over_truck(swing_now):
                # not down while the bucket is still over the truck: the plan goes on only as
                # far as it keeps the bucket above the truck's sides
                limit = min(limit, self._above_truck_until(plan))
            elif not swing_arrived:
                limit = min(limit, self._segment_end(plan, "approach"))
        elif phase in (Phase.SWING_TO_TRUCK, Phase.TO_UNLOAD):
            if not swing_arrived:
                limit = min(limit, self._segment_end(plan, "to_loading"))
            else:
                limit = self._segment_end(plan, "to_loading")
        elif phase is Phase.UNLOAD:
            limit = self._segment_end(plan, "dumping")
        rate = self.unload_speed if phase is Phase.UNLOAD else 1.0
        self.plan_t = min(max(self.plan_t, min(self.plan_t + dt * speed * rate, limit)), plan.duration_s)
        at_end = self.plan_t >= limit - 1e-9
        # held at a limit (waiting for the swing): the reference stands there, its rate is 0
        self._held_plan = plan if at_end else None
        if phase is Phase.EXCAVATE:
            self._record_edge(state)
            self._track(state)
            clearance = getattr(state, "clearance_m", None)
            if clearance is not None and (self.pass_min_clearance_m is None or clearance < self.pass_min_clearance_m):
                self.pass_min_clearance_m = clearance
        # transitions
        if self.parking:
            if at_end and swing_arrived and self.plan_t >= plan.duration_s - 1e-9:
                self.parking = False
                self.plan = None
                self.swing_target = None
                if self.phase is not Phase.DONE:
                    self.message = "waiting for the operator: next start point"
            return
        if phase is Phase.TRAVEL:
            if swing_arrived and self.plan_t >= self._segment_end(plan, "approach") - 1e-9:
                self.truck_sector = None
                self.swing_target = None
                self._set_phase(Phase.EXCAVATE, t_s)
        elif phase is Phase.EXCAVATE:
            if self.plan_t >= plan.duration_s - 1e-9:
                self._finish_pass(t_s)
                self._begin_loading(state, measured, t_s)
        elif phase in (Phase.SWING_TO_TRUCK, Phase.TO_UNLOAD):
            over_bed = at_end and self._over_bed(state)
            if swing_arrived or over_bed:
                self._set_phase(Phase.TO_UNLOAD, t_s)
            if over_bed or (at_end and swing_arrived):
                # At the dump pose with the whole bucket over the bed: the dump begins, the
                # swing (still braking into the unloading position) goes on to its target.
                self._set_phase(Phase.UNLOAD, t_s)
        elif phase is Phase.UNLOAD:
            if swing_arrived:
                self.swing_target = None
            if at_end:
                self._finish_cycle(state, t_s)

    def _record_cut(self, t_s: float):
        """The pass's swept cutting edge lowers the machine's terrain (also a pass cut short:
        the bucket did cut what it swept), the region's remaining volume follows, the as-built
        record is told. The `Cut`, or None."""
        cut = self.site.record_sweep(self.sweep)
        if cut is not None:
            self.remaining_m3 = self.site.remaining_m3()
            if len(cut.cells) and self.on_pass is not None:
                self.on_pass(PassDone(cut, self.pass_t_start_s if self.pass_t_start_s is not None else t_s, t_s,
                                      self.plan.mode if self.plan else "", self.pass_min_clearance_m, self.cycle_index))
        self.pass_t_start_s, self.pass_min_clearance_m = None, None
        return cut

    def _finish_pass(self, t_s: float) -> None:
        self.stalled, self.stopped_s = False, 0.0
        cut = self._record_cut(t_s)
        self.passes += 1
        self.pass_cut_m3 = cut.volume_m3 if cut is not None else 0.0
        self._event("pass_done", passes=self.passes, cut_m3=self.pass_cut_m3, remaining_m3=self.remaining_m3,
                    mode=self.plan.mode if self.plan else None)

    def _begin_loading(self, state, measured, t_s: float, then: Callable[[], Any] | None = None,
                       on_reply: Reply | None = None):
        """Phase 4 begins: the way to the truck and the dump, planned beside the tick; `then()`
        once it is taken in (the reply of the verb that ended the pass)."""
        truck = self.truck
        assert truck is not None
        u0, _ = truck.to_bed(*truck.unloading_point(self.loads, self.cfg.unload_positions))
        position = self.loads % max(1, self.cfg.unload_positions)
        # where this position's dump was found clear before (the truck has not moved): each
        # try is a plan of a few milliseconds
        start = self._unload_moved.get(position, (u0, ""))

        def take(ticket: PlanTicket):
            self._loading_found(state, u0, position, *ticket.result())
            return then() if then is not None else None

        return self._ask("loading", lambda: self._find_unloading(state, measured, start), take, on_reply)

    def _find_unloading(self, state, measured, start: tuple[float, str]):
        """The loading plan and where along the bed (u, m) it dumps, moved clear of the
        exclusion zones: (plan, swing, frame, top, u, zone, None), or Nones and why not."""
        truck = self.truck
        u, zone = start
        for _ in range(ZONE_TRIES):
            try:
                plan, swing, frame, top = self._loading_plan(state, measured, truck.to_site(u, 0.0))
            except (PlanningError, kin.KinematicsError) as exc:
                return None, None, None, None, u, zone, f"no way to the truck: {exc}"
            found = self._zone_shift(plan, frame, top, u)
            if found is None:
                return plan, swing, frame, top, u, zone, None
            shift, zone = found
            moved = u + shift
            if abs(moved) > UNLOAD_SPAN * truck.length_m + 1e-9:
                return None, None, None, None, u, zone, (f"no unloading point over the bed keeps the bucket out of the "
                                                         f"exclusion zone {zone!r}: move the truck")
            u = moved
        return None, None, None, None, u, zone, (f"no unloading point over the bed keeps the bucket out of the exclusion "
                                                 f"zones within {ZONE_TRIES} tries: move the truck")

    def _loading_found(self, state, u0: float, position: int, plan, swing, frame, top, u: float, zone: str,
                       failed: str | None) -> None:
        t_s = self.t_last_s or 0.0
        truck = self.truck
        if failed is not None:
            self._abort(t_s, failed)
            return
        if u != u0:
            self._unload_moved[position] = (u, zone)
            self._event("unloading_moved", load=self.loads, u_m=u, moved_m=u - u0, zone=zone)
        point = truck.to_site(u, 0.0)
        reach = math.hypot(point[0] - state.pose.x_m, point[1] - state.pose.y_m) + self.geometry.bucket_length_m
        self._zone_slack_rad = 0.5 * ZONE_CLEARANCE_M / max(reach, 1.0)
        self.plan, self.plan_t = plan, 0.0
        self.truck_swing = swing
        self.truck_sector = self._sector(state, swing)
        self._aim_swing(swing, loaded=True)
        self.swing_gate_z = top.z_m + 0.5 * self.cfg.clearance_m
        self.truck_top_z = self.swing_gate_z
        self.backing_off = False
        self._set_phase(Phase.SWING_TO_TRUCK, t_s)

    def _loading_plan(self, state, measured, point: tuple[float, float]):
        """The way to the truck and the dump at site (X, Y) `point` over the bed: the plan,
        the swing it is dumped at, the body frame there and the bed's top in it."""
        truck = self.truck
        pose = state.pose
        azimuth = math.atan2(point[1] - pose.y_m, point[0] - pose.x_m) % (2 * math.pi)
        swing = self._swing_for(azimuth, measured["swing"], pose)
        frame = self._frame(state, swing)
        top = frame.to_body(frames.SitePoint(point[0], point[1], truck.top_h_m))
        ground = frame.to_body(frames.SitePoint(point[0], point[1], truck.ground_h_m))
        terrain, _ = self.site.section(frame)
        model = Truck(top.x_m, ground.z_m, body_depth_m=truck.side_height_m, bed_height_m=truck.floor_height_m,
                      width_m=min(truck.width_m, truck.length_m))
        plan = plan_pass("loading", (top.x_m, ground.z_m), truck.side_height_m, terrain=terrain, machine=self.load_planner,
                         from_pose=state.tip_body, truck=model, clearance_m=self.cfg.clearance_m)
        return plan, swing, frame, top

    def _zone_shift(self, plan, frame, top, u_m: float) -> tuple[float, str] | None:
        """How far along the bed (m, + toward the cab) the unloading point must move for the
        bucket to stay out of the exclusion zones over the truck, and the zone's name; None
        when it is clear. The zones are the supervisor's, grown by its margin and
        `ZONE_CLEARANCE_M` more; the bucket is the plan's, at both side plates, where its tip
        is over the bed above the sides (`top`: the bed's top in the plan's frame) and in the
        dump. The supervisor stops a bucket that would enter a zone, so a dump planned into
        one would stall over the truck."""
        zones = self.exclusion_zones
        if not zones:
            return None
        path = plan.path
        seg = np.array(path.segment)
        truck = self.truck
        over_bed = (path.z_m >= top.z_m) & (np.abs(path.x_m - top.x_m) <= 0.5 * min(truck.width_m, truck.length_m))
        keep = (seg == "dumping") | ((seg == "to_loading") & over_bed)
        if not keep.any():
            return None
        ox, oz = kin.bucket_outline_array(path.x_m[keep], path.z_m[keep], path.phi_rad[keep], self.geometry)
        site = frame.to_site_array(kin.at_side_plates(ox, oz, self.geometry.bucket_width_m))
        margin = self.settings.safety.exclusion_margin_m + ZONE_CLEARANCE_M
        worst, way, name = 0.0, 0.0, ""
        for zone in zones:
            depth = float(zone.intrusion_array(site, margin).max())
            if depth > worst:
                zone_u, _ = truck.to_bed(zone.x_m, zone.y_m)
                worst, way, name = depth, (-1.0 if zone_u > u_m else 1.0), zone.name
        if worst <= 0.0:
            return None
        return way * (worst + ZONE_STEP_M), name

    def _finish_cycle(self, state, t_s: float) -> None:
        self.loads += 1
        record = CycleRecord(self.cycle_index, self.job.mode if self.job else "", self.cycle_start_s or t_s, t_s,
                             self.pass_cut_m3, self.plan_start_x_m,
                             self.depth_m if self.depth_m is not None else math.nan, self.loads - 1)
        self.cycles.append(record)
        self._event("cycle_done", **record.to_dict(), remaining_m3=self.remaining_m3)
        job = self.job
        if job is not None and job.advance and self.passes < self.cfg.max_passes:
            self._ask("next_pass", lambda: self._search_next_pass(state), lambda ticket: self._next_found(*ticket.result()))
            return
        self._end_cycles(job, t_s)

    def _next_found(self, found, refused: list[str], left_at: list[dict]) -> None:
        """The search for the next start point is done: its pass, or the job's end."""
        t_s = self.t_last_s or 0.0
        self.refused, self.left_at = refused, left_at
        if found is not None:
            self.plan, self.plan_t, self.plan_start_x_m = found
            self.cycle_start_s = t_s
            self.cycle_index += 1
            self._aim_swing(self.dig_swing)
            self._set_phase(Phase.TRAVEL, t_s)
            return
        self._end_cycles(self.job, t_s, self._why_no_pass(), left_at)

    def _end_cycles(self, job: JobRequest | None, t_s: float, done_why: str | None = None, left_at: list[dict] | None = None) -> None:
        """No next pass: park over the dig area and end the job (or wait for the operator)."""
        left_at = left_at or []
        if done_why is None:
            done_why = f"the pass limit of {self.cfg.max_passes} was reached" if job is not None and job.advance else ""
        # back over the dig area: up, swing clear of the truck, then the rest of the loading plan
        self._park()
        if job is not None and job.advance:
            self._end_job(t_s, done_why, left_at)
        else:
            self.started = False
            self.job = None
            self.message = "waiting for the operator: next pattern and start point"
            self._set_phase(Phase.SELECT, t_s)

    def _end_job(self, t_s: float, why: str, left_at: list[dict] | None = None) -> None:
        """`left_at`: where the soil left above the design lies, when the job ends because no
        further pass can be planned from here (empty: the region reached the design, or the
        pass limit ended it)."""
        self.started = False  # a new select_pattern waits for its own start
        self.message = f"job done: {why}"
        self._set_phase(Phase.DONE, t_s)
        self._event("job_done", reason=why, cycles=len(self.cycles), cut_m3=self.site.cut_m3,
                    remaining_m3=self.remaining_m3, left_at=list(left_at or []))

    def _park(self) -> None:
        if self.plan is not None and self.plan.mode == "loading":
            end = self._segment_end(self.plan, "dumping")
            self.plan_t = end
        self.parking = True
        self._aim_swing(self.dig_swing)

    def _why_no_pass(self) -> str:
        remaining = self.remaining_m3 or 0.0
        if not self.refused:
            return f"the region reached the design ({remaining:.2f} m3 above it, none deeper than {self.cfg.min_cut_m:g} m)"
        where = ""
        if self.left_at:
            deepest = max(self.left_at, key=lambda c: c["excess_m"])
            where = (f"; the soil left is up to {deepest['excess_m']:.2f} m above the design, deepest at X={deepest['x_m']:.2f} "
                     f"Y={deepest['y_m']:.2f} (`left_at`): another pattern or start point may take it")
        return f"no further pass can be planned from here ({remaining:.2f} m3 remain above the design): {self.refused[0]}{where}"

    @staticmethod
    def _left_at(frame: frames.BodyFrame, candidates: list[tuple[float, float]]) -> list[dict]:
        """Where the soil still above the design lies (the start candidates along the dig
        line), in site coordinates, for the operator when no pass can be planned from here."""
        out = []
        for x, excess in candidates:
            p = frame.to_site(frames.BodyPoint(x, 0.0, 0.0))
            out.append({"x_m": round(p.x_m, 3), "y_m": round(p.y_m, 3), "excess_m": round(excess, 3)})
        return out

    def _start_candidates(self, state):
        """The dig line's body frame and where a next pass may start on it, best first
        (`SiteModel.start_candidates`, a pass's depth counted as one layer)."""
        frame = self._frame(state, self.dig_swing)
        layer = self.depth_m or self.last_dig_depth_m or 0.0  # one pass's depth
        return frame, self.site.start_candidates(frame, self.cfg.min_cut_m, self.reach_m, layer_m=layer)

    def _search_next_pass(self, state):
        """The next pass along the design (the operator asked for ``advance``): the start
        candidates of the region, best first; the first that can be planned, as (plan, 0.0,
        x), or None when none can; with why each was refused, and where the soil left lies
        when none can. Reads the cycle, changes nothing: the planner runs it."""
        job, depth, dig_swing = self.job, self.depth_m, self.dig_swing
        frame, candidates = self._start_candidates(state)
        refused: list[str] = []
        for x, excess in candidates:
            try:
                plan = self._plan_at(state, job, x, None, depth, dig_swing)
            except (PlanningError, kin.KinematicsError) as exc:
                refused.append(f"x={x:.2f} m: {exc}")
                continue
            if plan.area_m2 < 0.02:
                refused.append(f"x={x:.2f} m: the pass would sweep only {plan.area_m2:.3f} m2")
                continue
            return (plan, 0.0, x), refused, []
        return None, refused, self._left_at(frame, candidates)

    # -- planning --------------------------------------------------------------------------
    def _plan_dig(self, state, job: JobRequest, depth):
        pose = state.pose
        azimuth = math.atan2(job.y_m - pose.y_m, job.x_m - pose.x_m) % (2 * math.pi)
        swing = self._swing_for(azimuth, state.joints["swing"].angle_rad, pose)
        frame = self._frame(state, swing)
        h = job.h_m if job.h_m is not None else self.site.terrain.height_at(job.x_m, job.y_m)
        if not math.isfinite(h):
            raise JobError("OUTSIDE_TERRAIN", f"the start point X={job.x_m:.2f} Y={job.y_m:.2f} has no present terrain under it")
        p = frame.to_body(frames.SitePoint(job.x_m, job.y_m, h))
        if not MIN_AHEAD_OF_FOOT_M < p.x_m < self.reach_m:
            raise JobError("UNREACHABLE", f"the start point is {p.x_m:.2f} m ahead of the boom foot, "
                                          f"outside {MIN_AHEAD_OF_FOOT_M:g}..{self.reach_m:.2f} m")
        try:
            plan = self._plan_at(state, job, p.x_m, p.z_m if job.h_m is not None else None, depth, swing)
        except (PlanningError, kin.KinematicsError) as exc:
            raise JobError("UNREACHABLE", f"{job.mode} from X={job.x_m:.2f} Y={job.y_m:.2f}: {exc}") from exc
        return plan, swing, p.x_m

    def _plan_at(self, state, job: JobRequest, x: float, z: float | None, depth, swing: float) -> Plan:
        """The job's pass (its pattern, soil and tip angle) from body x (and z) at `swing`."""
        frame = self._frame(state, swing)
        terrain, design = self.site.section(frame)
        start = (x, z) if z is not None else x
        return plan_pass(job.mode, start, depth, job.soil, terrain, design, self.planner, from_pose=state.tip_body,
                         clearance_m=self.cfg.clearance_m, tip_angle_rad=job.tip_angle_rad)

    def _frame(self, state, swing: float) -> frames.BodyFrame:
        pose = state.pose
        pitch, roll = rotate_tilt(state.pitch_rad, state.roll_rad, swing - state.joints["swing"].angle_rad)
        return frames.BodyFrame(frames.MachinePose(pose.x_m, pose.y_m, pose.h_m, pose.heading_rad, swing, pitch, roll), self.geometry)

    def _swing_for(self, azimuth_rad: float, swing_now: float, pose) -> float:
        """The swing angle that points the boom plane at a grid azimuth, the nearest to the
        present swing inside the swing's range (azimuth = heading - swing), for the machine's
        `pose` (the state the plan is made for)."""
        target = math.remainder(pose.heading_rad - azimuth_rad, 2 * math.pi)
        best = None
        for k in (-1, 0, 1):
            cand = target + 2 * math.pi * k
            if self.swing_joint.min_rad <= cand <= self.swing_joint.max_rad:
                if best is None or abs(cand - swing_now) < abs(best - swing_now):
                    best = cand
        if best is None:
            raise JobError("UNREACHABLE", f"azimuth {math.degrees(azimuth_rad):.1f} deg is outside the swing's range")
        return best

    def _sector(self, state, truck_swing: float) -> tuple[float, float]:
        """Swing offsets from `truck_swing` between which some part of the bucket is over the
        truck's bed (its corners' azimuths, widened by half the bucket width and the clearance)."""
        pose = state.pose
        offsets, dist = [], []
        for x, y in self.truck.corners():
            az = math.atan2(y - pose.y_m, x - pose.x_m)
            offsets.append(math.remainder(pose.heading_rad - az - truck_swing, 2 * math.pi))
            dist.append(math.hypot(x - pose.x_m, y - pose.y_m))
        margin = (0.5 * self.geometry.bucket_width_m + self.cfg.clearance_m) / max(min(dist), 1.0)
        return min(offsets) - margin, max(offsets) + margin

    def _truck_fence(self, swing_now: float) -> float | None:
        """The swing angle at the edge of the truck's sector on the way to it (None: the
        swing is inside the sector already, or no truck: it waits where it is)."""
        if self.truck_sector is None or self.truck_swing is None:
            return None
        lo, hi = self.truck_sector
        off = math.remainder(swing_now - self.truck_swing, 2 * math.pi)
        if lo <= off <= hi:
            return None
        edge = hi if off > hi else lo
        return math.remainder(self.truck_swing + edge, 2 * math.pi)

    def _above_truck_until(self, plan: Plan) -> float:
        """How far the plan's clock may run while the bucket is over the truck: to the last
        sample before the bucket's lowest point (its outline) comes down below the truck's
        sides and half the clearance, from where the clock stands (0 without a truck height)."""
        if self.truck_top_z is None:
            return 0.0
        if self._above_truck is None or self._above_truck[0] is not plan:
            path = plan.path
            _, oz = kin.bucket_outline_array(path.x_m, path.z_m, path.phi_rad, self.geometry)
            self._above_truck = (plan, oz.min(axis=1))
        bottom = self._above_truck[1]
        i0 = plan.index_at(self.plan_t) if self.plan is plan else 0
        below = np.flatnonzero(bottom[i0:] < self.truck_top_z)
        if not len(below):
            return plan.duration_s
        i = i0 + int(below[0])
        return float(plan.t_s[i - 1]) if i > 0 else 0.0

    def _over_bed(self, state) -> bool:
        """Whether the bucket (its centre, half its width inside the side boards) is over the
        truck's bed, where what falls from it lands in the bed."""
        tip = state.tip_body
        if tip is None or self.truck is None:
            return False
        half = 0.5 * self.geometry.bucket_length_m
        centre = (tip.x_m - half * math.cos(tip.phi_rad), 0.0, tip.z_m - half * math.sin(tip.phi_rad))
        site = self._frame(state, state.joints["swing"].angle_rad).to_site_array(np.array([centre]))[0]
        return self.truck.inside_bed(float(site[0]), float(site[1]), 0.5 * self.geometry.bucket_width_m)

    def _over_truck(self, swing_now: float) -> bool:
        lo, hi = self.truck_sector
        off = math.remainder(swing_now - self.truck_swing, 2 * math.pi)
        return lo <= off <= hi

    @staticmethod
    def _segment_end(plan: Plan, name: str) -> float:
        ends = [b for n, a, b in plan.segments() if n == name]
        return ends[-1] if ends else 0.0

    # -- references ------------------------------------------------------------------------
    def _clock_speed(self, measured: dict[str, float], state) -> tuple[float, str]:
        """1 while every joint and the tip follow the references; down to 0 as the worst of
        them falls behind (joint angle errors, and the tip's distance from the plan's tip,
        which weighs the boom's error by the reach), and what set it: the joint with the largest
        error, or "tip".

        In free air with an empty bucket (`FREE_AIR_SEGMENTS`) only falling behind counts, not
        running ahead: a joint past its reference in the way the reference is going (it
        overshot a reference the clock had slowed) is met by the reference if the clock goes
        on; waiting for it held the front still, the PID pulling back against the reference's
        rate, and the clock ran stop-and-go. There the tip's error is its lag along the plan's
        direction of travel and its distance across it. Elsewhere every error counts,
        whichever its sign."""
        if not self.refs:
            return 1.0, ""
        free = self.plan is not None and self.plan.segment_at(self.plan_t) in FREE_AIR_SEGMENTS
        ways = self.ref_ways if free else {}
        err, cause = 0.0, ""
        for name, (angle, _) in self.refs.items():
            e = math.remainder(angle - measured[name], 2 * math.pi)
            way = ways.get(name, 0.0)
            e = abs(e) if abs(way) < MOVING_RATE_RAD_S else max(0.0, math.copysign(e, way))
            if e > err:
                err, cause = e, name
        cfg = self.cfg
        speed = (cfg.stop_error_rad - err) / (cfg.stop_error_rad - cfg.slow_error_rad)
        if all(n in self.refs for n in ARM_JOINTS) and state.tip_body is not None:
            q = [self.refs[n][0] for n in ARM_JOINTS]
            want = kin.forward(*q, self.geometry)
            ex, ez = state.tip_body.x_m - want.x_m, state.tip_body.z_m - want.z_m
            tip_err = math.hypot(ex, ez)
            if free:
                h = DIRECTION_STEP_S
                ahead = kin.forward(*(a + h * ways.get(n, 0.0) for a, n in zip(q, ARM_JOINTS)), self.geometry)
                dx, dz = ahead.x_m - want.x_m, ahead.z_m - want.z_m
                norm = math.hypot(dx, dz)
                if norm > MOVING_TIP_M_S * h:
                    along = (ex * dx + ez * dz) / norm  # > 0: ahead of the plan's tip
                    across = (ex * dz - ez * dx) / norm
                    tip_err = math.hypot(max(0.0, -along), across)
            by_tip = (cfg.stop_error_m - tip_err) / (cfg.stop_error_m - cfg.slow_error_m)
            if by_tip < speed:
                speed, cause = by_tip, "tip"
        return min(1.0, max(0.0, speed)), cause

    def clock_report(self) -> dict[str, dict]:
        """Per moving phase: the seconds spent in it, the plan clock's mean speed there (1:
        real time), and the seconds each cause held the clock below real time (`tip`: the
        bucket tip off the plan's tip by more than slow_error_m; a joint's name: its angle
        off its reference by more than slow_error_rad, the larger of the two counting)."""
        return {phase: {"s": a["s"], "mean_speed": a["clock_s"] / a["s"] if a["s"] > 0 else 1.0,
                        "slowed_by_s": dict(sorted(a["slowed_by_s"].items(), key=lambda kv: -kv[1]))}
                for phase, a in self.clock_account.items()}

    def current_depth_m(self) -> float | None:
        """The depth the pass under way was planned for (or the job's)."""
        if self.plan is not None and self.plan.mode != "loading":
            return self.plan.request.depth_m
        return self.depth_m

    def _output(self, state, measured, speed: float) -> CycleOutput:
        refs: dict[str, tuple[float, float]] = {}
        ways: dict[str, float] = {}
        plan = self.plan
        if plan is not None:
            q, r = plan.joints_and_rates_at(self.plan_t)
            moving = speed * (self.unload_speed if self.phase is Phase.UNLOAD else 1.0)
            # at the plan's end, or held where the plan may not go on yet (the approach before
            # the swing has arrived, the bucket over the truck): the reference is not moving,
            # and a rate fed forward there would drive the joints past it
            at_rest = self.plan_t >= plan.duration_s - 1e-9 or plan is self._held_plan
            for i, name in enumerate(ARM_JOINTS):
                refs[name] = (float(q[i]), 0.0 if at_rest else float(r[i]) * moving)
                ways[name] = 0.0 if at_rest else float(r[i])
                self.hold[name] = float(q[i])
        else:
            for name in ARM_JOINTS:
                refs[name] = (self.hold[name], 0.0)
        if self.swing_ref.angle_rad is not None and (self.swing_target is not None or "swing" in self.refs):
            refs["swing"] = (self.swing_ref.angle_rad, self.swing_ref.rate_rad_s)
            ways["swing"] = self.swing_ref.rate_rad_s
        else:
            refs["swing"] = (self.hold["swing"], 0.0)
        self.refs, self.ref_ways = refs, ways
        return CycleOutput(refs, self._motion(), self.phase)

    def _motion(self) -> str:
        if self.phase is Phase.TRAVEL or self.parking:
            return "traveling"
        if self.phase is Phase.EXCAVATE:
            seg = self.plan.segment_at(self.plan_t) if self.plan is not None else ""
            return "shaping" if seg == "shaping" else "excavating"
        if self.phase in (Phase.SWING_TO_TRUCK, Phase.TO_UNLOAD, Phase.UNLOAD):
            return "loading"
        return "traveling"

    def _hold_at(self, measured: dict[str, float]) -> None:
        """Nothing planned moves: the references wait where the joints are."""
        self.hold = dict(measured)
        self.refs, self.ref_ways = {}, {}
        if "swing" in measured:  # nothing heard yet (a deadline tick before the first frames): nothing to hold
            self.swing_ref.reset(measured["swing"])

    # -- records ---------------------------------------------------------------------------
    def _record_edge(self, state) -> None:
        tip = state.tip_body
        if tip is None:
            return
        frame = self._frame(state, state.joints["swing"].angle_rad)
        left, right = cutting_edge_site(frame, tip.x_m, tip.z_m, self.geometry.bucket_width_m)
        self.sweep.add(left, right)

    def _track(self, state) -> None:
        plan, tip = self.plan, state.tip_body
        if plan is None or tip is None:
            return
        want = plan.pose_at(self.plan_t)
        err = math.hypot(tip.x_m - want.x_m, tip.z_m - want.z_m)
        seg = plan.segment_at(self.plan_t)
        design = plan.request.design
        near = design is not None and want.z_m - design.z_at(want.x_m) < SHAPING_NEAR_DESIGN_M
        self.tracking.add(seg, err)
        if near and seg != "approach":
            self.tracking.add("along_design", err)
            # off the path rather than behind on it: a tip held back by the soil (the plan's
            # clock slowed) lags along the path it follows, which is not a shaping error
            self.tracking.add("along_design_path", path_distance_m(plan.path, plan.index_at(self.plan_t), tip.x_m, tip.z_m))

    def _start_here(self, state, t_s: float) -> None:
        """The approach is held in soil the terrain model does not have (soil spilled or
        pushed there): the pass starts where the bucket is, its depth counted from there."""
        tip, job, depth, dig_swing = state.tip_body, self.job, self.depth_m, self.dig_swing

        def work():
            try:
                return self._plan_at(state, job, tip.x_m, tip.z_m, depth, dig_swing), None
            except (PlanningError, kin.KinematicsError) as exc:
                # where the soil is left, for the operator, when none can be dug from here
                return None, (exc, self._left_at(*self._start_candidates(state)) if job.advance else [])

        self._ask("start_here", work, lambda ticket: self._started_here(tip, job, *ticket.result()))

    def _started_here(self, tip, job: JobRequest, plan: Plan | None, failed) -> None:
        t_s = self.t_last_s or 0.0
        if plan is None:
            exc, left_at = failed
            why = f"the approach is held in soil the terrain model does not have, and no pass starts there: {exc}"
            if job.advance:
                # what is left is where the machine cannot dig it from here: lift out and end
                self.refused = [why]
                self.left_at = left_at
                self.plan = None
                self._park()
                self.swing_target, self.parking = None, False
                self._end_job(t_s, f"no further pass can be planned from here ({self.remaining_m3 or 0.0:.2f} m3 remain above the design): {why}",
                              self.left_at)
            else:
                self._abort(t_s, why)
            return
        self.plan, self.plan_t, self.plan_start_x_m = plan, 0.0, tip.x_m
        self.stalled, self.stopped_s = False, 0.0
        self.message = "soil on the approach where the terrain model has none: the pass starts here"
        self._event("pass_moved", start_x_m=tip.x_m, start_z_m=tip.z_m, reason="approach held in soil")

    def _abort(self, t_s: float, why: str) -> None:
        self._record_cut(t_s)
        self.plan = None
        self.started = False
        self.parking = False
        self.swing_target = None
        self.truck_sector = None
        self.message = why + "; select_pattern and start again"
        self._event("cycle_aborted", reason=why)
        self._set_phase(Phase.SELECT, t_s)

    def _set_phase(self, phase: Phase, t_s: float) -> None:
        if phase is Phase.EXCAVATE and self.phase is not Phase.EXCAVATE:
            self.pass_t_start_s, self.pass_min_clearance_m = t_s, None
        if phase is not self.phase:
            self._event("phase", phase=phase.value, previous=self.phase.value, cycle=self.cycle_index)
            self.phase = phase

    def _event(self, kind: str, **data) -> None:
        self.events.append({"event": kind, "t_s": self.t_last_s, **data})

    def _need_state(self):
        state = self.last_state
        if state is None:
            raise JobError("NO_STATE", "no machine state yet (sensors not heard)")
        if state.pose is None:
            raise JobError("NO_POSE", "the machine's position is not known (GNSS): the work is site-relative")
        if state.tip_body is None:
            raise JobError("NO_STATE", "the bucket tip is not known yet")
        return state

    def status(self) -> dict:
        return {
            "phase": self.phase.value,
            "phase_number": self.phase.number,
            "cycle": self.cycle_index,
            "passes": self.passes,
            "loads": self.loads,
            "moved_m3": self.site.cut_m3,
            "remaining_m3": self.remaining_m3,
            "plan_t_s": self.plan_t,
            "plan_duration_s": self.plan.duration_s if self.plan is not None else None,
            "segment": self.plan.segment_at(self.plan_t) if self.plan is not None else None,
            "clock_speed": self.clock_speed,
            "stalled": self.stalled,
            "stalls": self.stalls,
            "depth_m": self.depth_m,
            "unload_speed": self.unload_speed,
            "planning": self.planning,
            "plans_late": self.plans_late,
            "message": self.message,
        }
