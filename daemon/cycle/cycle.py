"""`WorkCycle`: the phase machine of seed 2.3 on the control tick, composed of its parts.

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
   the rest of the pass from the measured tip pose (seed 3.3(3), `planning.regenerate`); a
   job with ``auto_depth`` has the machine change it from the measured excavation speed and
   stalls, within the operator's bounds (`daemon.cycle.depth`, event ``depth_changed``). The
   executed path of the cutting edge lowers the machine's terrain (`SiteModel.sweep`, a
   sample per tick; `record_sweep` at the pass's end).
4. SWING_TO_TRUCK: the target azimuth from the truck's and the machine's positions and the
   machine's azimuth; the swing starts once the bucket is above the truck's sides.
5. TO_UNLOAD: the bucket to the unloading position, chosen from the truck's position, its
   azimuth and the number of loads so far (`TruckSpec.unloading_point`).
6. UNLOAD: the dump, at the operator's unloading speed (`set_unload_speed`). Then back to 1,
   or, when the operator asked for it (``advance``), on to the next start point along the
   design until the region reaches it (then DONE).

After the job's excavation (DONE, the machine parked) the operator may have it finished
(`finish`, `daemon.cycle.finish`): asked, the cycle says where the present terrain (a survey
taken in since included) stands above the design by more than `cycle.finish_tolerance_m`;
confirmed, shaping passes along the design take that last layer and the spilled soil, through
the same phases (each load to the truck), from one place to the next until none is left
(DONE again, ``job_done`` with ``finishing``).

The plan's clock runs at real time while every joint follows its reference; it slows when a
joint falls more than `cycle.slow_error_rad` behind and stops at `cycle.stop_error_rad`, so a
pass through hard soil takes longer (the slowdown of seed 3.4(2), 3.6) instead of tripping the
supervisor's tracking-error fault (`daemon.cycle.clock`). The reference rate (feedforward)
slows with it.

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
the cycle does exactly what it did when it planned in the tick.

The phase machine holds the phases, the operator's decisions, the plan under way and the
references; each part it composes keeps its own state: the plan's clock and the stall watch
(`clock.PlanClock`), the swing's target and ramp (`swing.SwingMotion`), the truck, its
exclusion zones and the way to the dump (`loading.TruckApproach`), the passes planned from a
start point and the search for the next one (`start.StartPoints`), the records of the passes
and cycles (`records.CycleRecords`), the plan asked for beside the tick (`planner.PlanAsker`);
`machine` has the body frame at another swing and the joints the plans are timed for. Pure: no
clock, no bus, no thread; times come in as arguments.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Callable

from daemon.cycle.arc import SwingGround
from daemon.cycle.clock import STALL_SPEED, PlanClock
from daemon.cycle.depth import JUDGED_MODES, AutoDepth, DepthChange
from daemon.cycle.finish import FINISH_MIN_CUT_M3, FINISH_PASSES_MAX, Finishing, finishing_job
from daemon.cycle.job import MIN_AHEAD_OF_FOOT_M, JobError, JobRequest, check_request, check_value
from daemon.cycle.loading import TruckApproach
from daemon.cycle.machine import body_frame, swing_for
from daemon.cycle.phases import MOVING_PHASES, Phase
from daemon.cycle.planner import Asked, InlinePlanner, PlanAsker, Planner, PlanTicket, Reply
from daemon.cycle.records import CycleRecord, CycleRecords, PassDone, Tracking
from daemon.shared.cycle_settings import CycleSettings
from daemon.cycle.site import SiteModel
from daemon.cycle.survey import SurveyLoader, SurveyRequest, SurveyTaken
from daemon.cycle.start import PROPOSAL_ACROSS_M, PROPOSAL_ALONG_M, StartPoints, left_at, why_no_pass
from daemon.cycle.swing import SwingMotion
from daemon.shared.geometry import frames
from daemon.shared.geometry import kinematics as kin
from daemon.shared.geometry.truck import TruckSpec
from daemon.planning import Plan, PlanningError, finish_here, regenerate
from daemon.safety.lifecycle import Lifecycle
from daemon.shared.settings import Settings

# A bucket whose mouth (top face) is more than this from level pours its heaped load out once
# it is out of the ground (rad; 20 deg, the heap's slope [E]): a pass the operator ends in the
# scooping with the bucket still that open curls it on the way up first (`end_pass`).
HOLDING_MOUTH_RAD = 0.35
# The plan's clock slows into a hold of the ground along the swing (`arc.SwingGround.plan_until`):
# at the plan's time left to it over this (s), never below GATE_MIN_SPEED of its pace.
GATE_SLOW_S = 0.5
GATE_MIN_SPEED = 0.1


@dataclass
class CycleOutput:
    references: dict[str, tuple[float, float]]  # joint -> (angle rad, rate rad/s)
    motion: str | None  # traveling | excavating | shaping | loading (control.modes)
    phase: Phase


class WorkCycle:
    def __init__(self, settings: Settings, site: SiteModel, planner: Planner | None = None):
        """`planner`: who makes the plans (`daemon.cycle.planner`); by default the inline one,
        which makes them at once."""
        self.settings = settings
        self.cfg = settings.cycle
        self.geometry = settings.geometry
        self.site = site
        self.clock = PlanClock(self.cfg, self.geometry)
        self.loading = TruckApproach(settings, site)
        self.arc = SwingGround(settings, site)
        self.starts = StartPoints(settings, site, self.arc)
        self.finisher = Finishing(self.starts, self.cfg.finish_tolerance_m)
        self.records = CycleRecords(site, self.geometry)
        self.asker = PlanAsker(planner if planner is not None else InlinePlanner(), self.cfg.plan_late_s, self._event,
                               self._plan_late)
        self.swing = SwingMotion(settings)
        self.surveys = SurveyLoader(site, lambda: self.asker.runner, lambda: site.zone)
        # told of every survey the terrain takes in (the as-built record), in the tick
        self.on_survey: Callable[[SurveyTaken], None] | None = None
        self._in_free_air = False  # this tick's motion keeps the bucket out of the ground
        self._gate_speed = 1.0  # the plan clock's pace this tick, slowed into a hold of the ground
        self.phase = Phase.SELECT
        self.job: JobRequest | None = None
        self.depth_m: float | None = None
        self.auto_depth: AutoDepth | None = None  # the job's automatic depth, when it asked for it
        self.unload_speed = self.cfg.unload_speed
        self.started = False
        self.plan: Plan | None = None
        self.plan_t = 0.0
        self.parking = False  # moving back to the dig azimuth after the last dump, nothing to dig
        self.dig_swing: float | None = None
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
        self.events: list[dict] = []
        self.remaining_m3: float | None = None
        self.message = "waiting for the operator: select_pattern, set_truck, start"
        self.last_dig_depth_m: float | None = None  # the depth the last pass was planned for
        self.finishing = False  # the job's finishing passes are under way (`finish`)
        self.finish_passes = 0  # finishing passes since the operator confirmed them
        self.finish_tried: list[float] = []  # body x of finishing starts that cut next to nothing

    # -- what the service, the operator interface and the reports read ----------------------
    @property
    def plan_runner(self) -> Planner:
        """Who makes the plans; the service sets its threaded planner here before it starts."""
        return self.asker.runner

    @plan_runner.setter
    def plan_runner(self, runner: Planner) -> None:
        self.asker.runner = runner

    @property
    def truck(self) -> TruckSpec | None:
        """The truck the operator set (`set_truck`)."""
        return self.loading.truck

    @property
    def exclusion_zones(self) -> list:
        """What the supervisor keeps the bucket out of for this work (the truck's cab)."""
        return self.loading.zones

    @property
    def free_ground(self):
        """The ground the supervisor keeps the bucket out of this tick (`arc.ground_grid`: the
        machine's terrain, the design where that is higher), or None: given while the bucket
        moves in free air (travelling with the swing not yet at the dig, the way to the truck
        once the bucket is above the truck's sides, the dump, parking), not in the cut, nor on the approach's last way down onto the start
        point once the swing is there (its own plane, which the plan keeps clear)."""
        return self.arc.ground() if self._in_free_air else None

    @property
    def on_pass(self) -> Callable[[PassDone], None] | None:
        """Told of every finished pass that cut something (the as-built record), in the tick."""
        return self.records.on_pass

    @on_pass.setter
    def on_pass(self, told: Callable[[PassDone], None] | None) -> None:
        self.records.on_pass = told

    @property
    def cycles(self) -> list[CycleRecord]:
        """The cycles completed, in order."""
        return self.records.cycles

    @property
    def tracking(self) -> Tracking:
        """The tip's tracking error per segment."""
        return self.records.tracking

    @property
    def planned(self) -> list[dict]:
        """The passes as planned, in the site frame, for the 3D view."""
        return self.records.planned

    @property
    def stalled(self) -> bool:
        """The pass under way has stalled (the operator is told to change the depth)."""
        return self.clock.stalled

    @property
    def stalls(self) -> int:
        """How many passes stalled."""
        return self.clock.stalls

    @property
    def slowed_s(self) -> float:
        """How long the plan's clock ran slower than real time."""
        return self.clock.slowed_s

    def clock_report(self) -> dict[str, dict]:
        """The plan clock's account per moving phase (`PlanClock.report`)."""
        return self.clock.report()

    # -- planning beside the tick ----------------------------------------------------------
    @property
    def planning(self) -> str | None:
        """What plan the cycle waits for (its kind), or None."""
        return self.asker.kind

    def _plan_late(self, asked: Asked, waited: float) -> None:
        """The plan asked for is late: the operator is told the joints hold."""
        self.message = f"waiting for the planner: {asked.kind} asked {waited:.2f} s ago; the joints hold where they are"
        self._event("plan_late", plan=asked.kind, waited_s=round(waited, 3), phase=self.phase.value)

    def _waiting_output(self, measured: dict[str, float]) -> CycleOutput:
        """While a plan is being made: the references stand where they are, their rates 0 (the
        joints brake to them, never a jump), the phase unchanged."""
        if not self.refs:
            self._hold_at(measured)
            return CycleOutput({}, None, self.phase)
        self.refs = {name: (angle, 0.0) for name, (angle, _) in self.refs.items()}
        self.ref_ways = {}
        return CycleOutput(dict(self.refs), self._motion(), self.phase)

    # -- the operator's decisions (Table 1, man) -------------------------------------------
    def select_pattern(self, job: JobRequest, on_reply: Reply | None = None):
        """Phase 1: the pattern and start point. Planned before the reply so that an
        unreachable start is refused with the reason; refused outside SELECT and DONE. The
        reply dict, or PLANNING (the reply to `on_reply`)."""
        if self.phase not in (Phase.SELECT, Phase.DONE):
            raise JobError("BUSY", f"a pattern is chosen in phase {Phase.SELECT.value}; the cycle is in {self.phase.value}")
        self.asker.refuse_while_planning("select_pattern")
        state = self._need_state()

        def work():
            plan, dig_swing, start_x = self._plan_dig(state, job, job.depth_m)
            pose = state.pose
            window = None
            if job.extent_m is not None:  # the job's stretch of the line, centred on the start point
                u = math.hypot(job.x_m - pose.x_m, job.y_m - pose.y_m)
                window = (u - 0.5 * job.extent_m, u + 0.5 * job.extent_m)
            region = self.site.region_from(pose.x_m, pose.y_m, (pose.heading_rad - dig_swing) % (2 * math.pi),
                                           self.starts.reach_m, window)
            return plan, dig_swing, start_x, region, self.arc.make(state, state.joints["swing"].angle_rad, dig_swing, plan)

        return self.asker.ask("select_pattern", work, lambda ticket: self._selected(state, job, *ticket.result()),
                              self.t_last_s or 0.0, on_reply)

    def _selected(self, state, job: JobRequest, plan: Plan, dig_swing: float, start_x: float, region, arc) -> dict:
        if self.phase not in (Phase.SELECT, Phase.DONE):  # pragma: no cover - nothing moves the phase meanwhile
            raise JobError("BUSY", f"the cycle went on to {self.phase.value} while the pattern was planned")
        self.job, self.depth_m = job, job.depth_m
        self.finishing = False
        self.auto_depth = AutoDepth.for_job(job, self.geometry) if job.auto_depth else None
        self.plan, self.plan_t, self.dig_swing = plan, 0.0, dig_swing
        self.plan_start_x_m = start_x
        self.parking = False
        self.phase = Phase.SELECT
        self.site.use_region(region)
        self.arc.use(arc, dig_swing, plan)
        self.remaining_m3 = self.site.remaining_m3()
        self.message = "pattern selected: set_truck and start"
        self._event("pattern_selected", mode=job.mode, start_x_m=start_x, dig_swing_rad=dig_swing,
                    duration_s=plan.duration_s, remaining_m3=self.remaining_m3)
        return {"mode": job.mode, "start_body_x_m": start_x, "dig_swing_rad": dig_swing, "plan_duration_s": plan.duration_s,
                "remaining_m3": self.remaining_m3}

    def set_truck(self, truck: TruckSpec) -> dict:
        self.asker.refuse_while_planning("set_truck")  # the plan being made may be the way to this truck
        check_request(truck)
        state = self._need_state()
        point = truck.unloading_point(0, self.cfg.unload_positions)
        d = math.hypot(point[0] - state.pose.x_m, point[1] - state.pose.y_m)
        if d - self.geometry.boom_foot_forward_m > self.starts.reach_m:
            raise JobError("UNREACHABLE", f"the truck's bed centre is {d:.1f} m from the swing centre, beyond the reach "
                                          f"of {self.starts.reach_m:.2f} m from the boom foot pin")
        if d < 3.0:
            raise JobError("UNREACHABLE", f"the truck's bed centre is {d:.1f} m from the swing centre: too close to dump into")
        self.loading.use(truck)
        self._event("truck_set", x_m=truck.x_m, y_m=truck.y_m, heading_rad=truck.heading_rad)
        return {"distance_m": d}

    def set_depth(self, depth_m: float, on_reply: Reply | None = None, **job_changes):
        """Phase 3: the operator's fine-tuning of the depth; the pass is regenerated from where
        the bucket is (seed 3.3(3)) when it is under way, else kept for the next passes. The
        reply dict, or PLANNING while the regenerated pass is made (the reply to `on_reply`).
        `job_changes`: the job's ``auto_depth``, ``depth_min_m``, ``depth_max_m`` anew (the
        depth must lie within the bounds in force, the job's or these)."""
        depth_m = float(check_value(JobRequest, "depth_m", depth_m))
        self.asker.refuse_while_planning("set_depth")
        if job_changes and self.job is None:
            raise JobError("NO_PATTERN", "the automatic depth and its bounds are the job's: select_pattern first")
        job = dataclasses.replace(self.job, depth_m=depth_m, **job_changes) if self.job is not None else None
        if self._pass_takes_depth():
            segment = self.plan.segment_at(self.plan_t)
            if segment in ("scooping", "lift"):
                # the pass is coming up out of its cut: there is no depth left to change
                raise JobError("BAD_PHASE", f"the pass is {segment}: its depth no longer applies; end_pass lifts it out from here")
            return self._regenerate(depth_m, lambda: self._depth_set(depth_m, True, job if job_changes else None), on_reply)
        return self._depth_set(depth_m, False, job if job_changes else None)

    def _pass_takes_depth(self) -> bool:
        """A pass is on its way or under way: a new depth regenerates it."""
        return self.plan is not None and self.phase in (Phase.TRAVEL, Phase.EXCAVATE) and not self.parking

    def _regenerate(self, depth: float, then: Callable[[], Any], on_reply: Reply | None):
        """The rest of the pass under way planned anew at `depth` from the bucket's pose
        (beside the tick), then `then()` (the reply)."""
        state = self._need_state()
        tip = state.tip_body
        rates = kin.JointAngles(*(state.joints[n].rate_rad_s for n in kin.FRONT_JOINTS))
        plan, plan_t = self.plan, self.plan_t

        def work() -> Plan:
            try:
                return regenerate(plan, plan_t, depth, pose=tip, rates=rates)
            except (PlanningError, kin.KinematicsError) as exc:
                raise JobError("UNREACHABLE", f"depth {depth:g} m refused: {exc}") from exc

        def take(ticket: PlanTicket) -> dict:
            self.plan, self.plan_t = ticket.result(), 0.0
            self.clock.clear()
            self.message = ""
            return then()

        return self.asker.ask("set_depth", work, take, self.t_last_s or 0.0, on_reply)

    def _depth_set(self, depth_m: float, regenerated: bool, job: JobRequest | None) -> dict:
        """The operator's depth in force (and `job`, with its automatic depth anew, when given)."""
        self.depth_m = depth_m
        if job is not None:
            self.job = job
            if not job.auto_depth:
                self.auto_depth = None
            elif self.auto_depth is None:
                self.auto_depth = AutoDepth.for_job(job, self.geometry)
            else:
                self.auto_depth.bounds(*job.depth_bounds_m)
        if self.auto_depth is not None:
            self.auto_depth.operator_set()
        self._event("depth_set", depth_m=self.depth_m, regenerated=regenerated)
        return {"depth_m": self.depth_m, "regenerated": regenerated}

    def _auto_changed(self, change: DepthChange, in_pass: bool) -> None:
        """The automatic depth's `change`: the depth in force for the next passes, and, when
        `in_pass` (a stall in the cut), the rest of the pass under way regenerated at it."""

        def done(regenerated: bool, why: str = "") -> None:
            self.depth_m = change.new_m
            self._event("depth_changed", **change.to_dict(), regenerated=regenerated)
            if regenerated:
                self.message = f"the pass stalled: the automatic depth eased it to {change.new_m:.2f} m"
            elif why:
                self.message = why

        def replied(_result, error: JobError | None) -> None:
            if error is not None:
                done(False, f"the automatic depth's {change.new_m:.2f} m is for the next passes: {error}; end_pass")

        if in_pass:
            try:
                self._regenerate(change.new_m, lambda: done(True), replied)
            except JobError as exc:  # the inline planner refused it at once
                replied(None, exc)
            return
        done(False)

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
        self.asker.refuse_while_planning("end_pass")
        state = self._need_state()
        segment = self.plan.segment_at(self.plan_t)
        open_ = segment == "scooping" and kin.mouth_angle_rad(state.tip_body.phi_rad) > HOLDING_MOUTH_RAD
        if (segment not in ("scooping", "lift") or open_) and "ended_at_s" not in self.plan.info:
            rates = kin.JointAngles(*(state.joints[n].rate_rad_s for n in kin.FRONT_JOINTS))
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
                self.clock.clear()
                self.message = "pass ended by the operator: curling and lifting out"
                self._event("pass_ended", by="operator", curl=True)
                return {"phase": self.phase.value}

            return self.asker.ask("end_pass", work, take, self.t_last_s or 0.0, on_reply)
        return self._end_pass_here(state, on_reply)

    def _end_pass_here(self, state, on_reply: Reply | None):
        """The pass ends where the bucket is: on to the truck with what it holds."""
        t_s = self.t_last_s or 0.0
        self._finish_pass(t_s)
        self._event("pass_ended", by="operator", curl=False)
        return self._begin_loading(state, {n: e.angle_rad for n, e in state.joints.items()}, t_s,
                                   then=lambda: {"phase": self.phase.value}, on_reply=on_reply)

    def load_survey(self, request: SurveyRequest, on_reply: Reply | None = None):
        """A new survey replaces the present terrain where it covers it (`daemon.cycle.survey`),
        read beside the tick and taken in on it, in any phase; the next pass planned after
        that plans on it. PLANNING: the reply goes to `on_reply`."""

        def taken(done: SurveyTaken) -> dict:
            if self.site.region is not None:
                self.remaining_m3 = self.site.remaining_m3()
            fit = done.fit
            what = {"name": fit.name, "source": fit.source, "format": fit.kind, "points": fit.points, "cells": fit.cells,
                    "changed_cells": done.changed_cells, "volume_change_m3": done.volume_change_m3,
                    "remaining_m3": self.remaining_m3}
            self._event("survey_loaded", **what)
            if self.on_survey is not None:
                self.on_survey(done)
            return {**what, "sha256": fit.sha256}

        return self.surveys.load(request, taken, on_reply)

    def finish(self, confirm: bool = False, on_reply: Reply | None = None):
        """After the job's excavation (phase DONE, the machine parked): the finishing passes
        (`daemon.cycle.finish`) on the present terrain, the last survey taken in included.
        Planned beside the tick; the reply says where the terrain stands more than
        `cycle.finish_tolerance_m` above the design and the first pass. Without `confirm`
        nothing changes (the operator is asked); with it the passes begin, along the design
        until none is left (then DONE again, event ``job_done`` with ``finishing``). The reply
        dict, or PLANNING (the reply to `on_reply`)."""
        if self.phase is not Phase.DONE or not self.finished or self.parking:
            where = "parking" if self.phase is Phase.DONE else self.phase.value
            raise JobError("BAD_PHASE", f"finishing follows the job's excavation (phase {Phase.DONE.value}, the machine "
                                        f"parked); the cycle is {where}")
        if self.job is None or self.dig_swing is None:
            raise JobError("NO_PATTERN", "no job to finish: select_pattern and start, and finish once its excavation is done")
        if self.loading.truck is None:
            raise JobError("NO_TRUCK", "no truck position set (set_truck): the scrapings go to the truck")
        self.asker.refuse_while_planning("finish")
        state = self._need_state()
        job, swing, depth = self.job, self.dig_swing, self.depth_m
        layer = depth or self.last_dig_depth_m or 0.0

        def work():  # reads the cycle, changes nothing
            found, refused, left = self.finisher.next_pass(state, job, depth, swing, layer, [])
            arc = self.arc.make(state, state.joints["swing"].angle_rad, swing, found[0]) if found and confirm else None
            return found, refused, left, arc

        return self.asker.ask("finish", work, lambda ticket: self._finish_found(confirm, *ticket.result()),
                              self.t_last_s or 0.0, on_reply)

    def _finish_found(self, confirm: bool, found, refused: list[str], left: list[dict], arc) -> dict:
        t_s = self.t_last_s or 0.0
        tolerance = self.finisher.tolerance_m
        what = {"tolerance_m": tolerance, "excess_m3": self.site.excess_m3(tolerance), "left_at": left,
                "first_pass": None if found is None else {"mode": found[0].mode, "start_body_x_m": found[2],
                                                          "plan_duration_s": found[0].duration_s}}
        if found is None:
            return {**what, "confirmed": False, "reason": self.finisher.why_done(refused, left)}
        if not confirm:
            return {**what, "confirmed": False, "reason": "finishing passes plan from here: confirm to begin them"}
        if self.phase is not Phase.DONE:  # pragma: no cover - nothing moves the phase meanwhile
            raise JobError("BUSY", f"the cycle went on to {self.phase.value} while the finishing was planned")
        self.finishing, self.finish_passes, self.finish_tried = True, 0, []
        self.plan, self.plan_t, self.plan_start_x_m = found
        self.arc.use(arc, self.dig_swing, self.plan)
        self.started, self.parking = True, False
        self.message = "finishing: shaping passes along the design"
        self._event("finishing_started", tolerance_m=tolerance, excess_m3=what["excess_m3"], left_at=left,
                    mode=found[0].mode, start_x_m=found[2])
        self._set_phase(Phase.SELECT, t_s)
        return {**what, "confirmed": True, "reason": self.message}

    def set_unload_speed(self, share: float) -> dict:
        self.unload_speed = check_value(CycleSettings, "unload_speed", share)
        return {"unload_speed": self.unload_speed}

    def start(self) -> dict:
        if self.asker.asked is not None and self.asker.asked.kind == "select_pattern":
            raise JobError("BUSY", "start: the pattern is still being planned (select_pattern's reply says when it is)")
        if self.job is None:
            raise JobError("NO_PATTERN", "no excavation pattern selected (select_pattern)")
        if self.loading.truck is None:
            raise JobError("NO_TRUCK", "no truck position set (set_truck)")
        if self.phase is Phase.DONE:
            raise JobError("DONE", "the job is done; select a new pattern")
        self.started = True
        self.message = ""
        return {"phase": self.phase.value}

    def stop(self) -> dict:
        """End the job: the machine holds where it is, the plan is dropped (and one being made)."""
        self.asker.drop("the job was stopped")
        self.started = False
        self.finishing = False
        self._record_cut(self.t_last_s or 0.0)
        self.plan = None
        self._set_phase(Phase.DONE, self.t_last_s or 0.0)
        self.message = "stopped by the operator"
        return {"phase": self.phase.value}

    def flush_pass(self, t_s: float) -> None:
        """The controller stops with a pass under way (SIGTERM, the end of a run): what the
        bucket swept so far lowers the machine's terrain and goes to the as-built record, as
        a pass cut short does; the cycle is not otherwise changed."""
        if self.phase is Phase.EXCAVATE and self.records.sweep.samples >= 2:
            self._record_cut(t_s)

    @property
    def finished(self) -> bool:
        return self.phase is Phase.DONE and self.plan is None and self.swing.target is None and self.asker.asked is None

    # -- the tick --------------------------------------------------------------------------
    def step(self, state, lifecycle: Lifecycle, t_s: float) -> CycleOutput:
        dt = 0.0 if self.t_last_s is None else min(max(t_s - self.t_last_s, 0.0), 0.05)
        self.t_last_s = t_s
        self.last_state = state
        self._in_free_air = False
        self._gate_speed = 1.0
        measured = {n: e.angle_rad for n, e in state.joints.items()}
        # (a swing's table of the ground is in use while the work goes on: one left from the
        # parking at a job's end is not, and a survey after the job is taken in at once)
        self.surveys.step(t_s, self.asker.asked is not None
                          or (self.arc.table is not None and (self.started or self.parking)))
        if lifecycle in (Lifecycle.FAULT, Lifecycle.ESTOP, Lifecycle.INACTIVE):
            if self.asker.asked is not None:
                if self.started or self.asker.asked.kind != "select_pattern":
                    self.asker.drop(f"the lifecycle went to {lifecycle.value}")
                else:
                    self.asker.take(t_s)  # a pattern chosen while nothing runs: it moves nothing
            if self.started and self.phase not in (Phase.SELECT, Phase.DONE):
                self._abort(t_s, f"stopped in {self.phase.value}: lifecycle {lifecycle.value}")
            self._hold_at(measured)
            return CycleOutput({}, None, self.phase)
        if self.asker.asked is not None and not self.asker.take(t_s):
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

        segment = self.plan.segment_at(self.plan_t) if self.plan is not None else None
        speed, cause = self.clock.speed(measured, state.tip_body, self.refs, self.ref_ways, segment)
        self.clock.run(dt, speed, cause, self.phase.value if self.plan is not None and self.phase in MOVING_PHASES else None)
        moving = self.plan is not None and not self.parking and self.phase in MOVING_PHASES
        # a swing held short of the ground on purpose while the bucket rises is not stuck; it
        # is when the front waits for it too (the plan at its limit): neither can go on
        stuck = self.swing.stuck(state.joints.get("swing")) and (not self.swing.ground_held or self._held_plan is not None)
        if self.clock.watch(dt, (speed < STALL_SPEED or stuck) and moving):
            seg = self.plan.segment_at(self.plan_t)
            auto = self.auto_depth if self.phase is Phase.EXCAVATE and self.plan.mode in JUDGED_MODES else None
            eased = auto.on_stall(self.current_depth_m(), self.clock.pass_speed()) if auto is not None else None
            # eased in the cut (the pass regenerated); else the depth is the next passes' and
            # the operator ends the pass (a pass coming up out of its cut has no depth to change)
            in_pass = eased is not None and eased.why == "stalled" and seg not in ("scooping", "lift")
            self._event("stalled", segment=seg, phase=self.phase.value, depth_m=self.current_depth_m(),
                        auto_depth_m=eased.new_m if in_pass else None)
            if self.phase is Phase.EXCAVATE:
                self.message = f"the pass stalled in {seg}: the soil holds the bucket; change the depth (set_depth)"
                if eased is not None:
                    self._auto_changed(eased, in_pass)
                if auto is not None and not in_pass:
                    self.message = (f"the pass stalled in {seg}: the automatic depth holds {self.depth_m or 0.0:.2f} m "
                                    "for the next passes; end_pass")
            elif self.phase is Phase.TRAVEL and stuck:
                # the swing back to the dig stands still short of it: the pass cannot start here
                self._abort(t_s, f"the swing back to the dig is held at {measured['swing']:.2f} rad (target "
                                 f"{self.swing.target:.2f} rad): something the terrain model does not know is in the "
                                 "way, or the supervisor stopped it (an exclusion zone such as the truck's cab)")
                self._hold_at(measured)
                return CycleOutput({}, None, self.phase)
            elif self.phase is Phase.TRAVEL:
                self._start_here(state, t_s)
                if self.asker.asked is not None:
                    return self._waiting_output(measured)
                if self.plan is None:
                    return CycleOutput({}, None, self.phase)
            elif self.phase is Phase.SWING_TO_TRUCK and not self.swing.backing_off and self.swing.gate_z is not None:
                # Held fast on the way round below the truck's sides: the bucket swung into
                # ground the terrain model does not have (a trench's wall, spill beside the
                # cut). It goes back the way it came, to the dig azimuth, while the lift goes
                # on, and round again only above the truck's sides, where nothing is in the way.
                self.swing.backing_off = True
                self.clock.clear()
                self.message = "the swing to the truck was held fast low down: back, up, and round above the truck's sides"
                self._event("swing_backed_off", segment=seg, swing_rad=measured["swing"])
            else:
                self._abort(t_s, f"the bucket is held fast in {seg} ({self.phase.value}), not in a cut: "
                                 "something the terrain model does not know is in the way, or the supervisor "
                                 "stopped it (an exclusion zone such as the truck's cab, the design)")
                self._hold_at(measured)
                return CycleOutput({}, None, self.phase)
        self._advance(state, measured, dt, speed, t_s)
        if self.asker.asked is not None:  # a plan asked for on the way (the next pass, the way to the truck)
            return self._waiting_output(measured)
        if self.records.new_plan(self.plan):
            if self.plan is not None and self.plan.mode != "loading" and self.dig_swing is not None:
                self.last_dig_depth_m = self.plan.request.depth_m
                self.records.add_plan(self.plan, body_frame(state, self.dig_swing, self.geometry), t_s, self.cycle_index)
        return self._output(state, measured, speed)

    # -- phases ----------------------------------------------------------------------------
    def _begin_travel(self, t_s: float) -> None:
        self.cycle_start_s = t_s
        self.cycle_index += 1
        self.swing.aim(self.dig_swing)
        self._set_phase(Phase.TRAVEL, t_s)

    def _advance(self, state, measured, dt: float, speed: float, t_s: float) -> None:
        swing_now = measured["swing"]
        plan = self.plan
        # the ground under the swing on its way: the swing turns the bucket, as it is, only as
        # far as it clears it, and the plan goes on only as far as it keeps the bucket clear
        # of the ground still to come under the swing
        arc = self.arc.for_swing(state, swing_now, self.swing.target, plan)
        ground_stop = self.arc.fence(state.tip_body, swing_now) if arc is not None else None
        self.swing.step(state, swing_now, dt, self.dig_swing, self.loading.fence, ground_stop)
        swing_arrived = self.swing.arrived(swing_now)
        # (on the way to the truck once the bucket is above the truck's sides: rising out of the
        # cut below them, the bucket is beside the walls the terrain model draws from the
        # cutting edge's path alone, and the swing's fence keeps it from turning into them)
        self._in_free_air = (self.parking or self.phase in (Phase.TO_UNLOAD, Phase.UNLOAD)
                             or (self.phase is Phase.SWING_TO_TRUCK and self.swing.gate_z is None)
                             or (self.phase is Phase.TRAVEL and not swing_arrived))
        if plan is None:
            if self.parking and swing_arrived:
                self.parking = False
                self.swing.target = None
            return
        # the plan's clock
        limit = plan.duration_s
        phase = self.phase
        if phase is Phase.TRAVEL or (self.parking and phase in (Phase.SELECT, Phase.DONE)):
            if self.loading.sector is not None and self.loading.over_truck(swing_now):
                # not down while the bucket is still over the truck: the plan goes on only as
                # far as it keeps the bucket above the truck's sides
                limit = min(limit, self.loading.above_until(plan, self.plan_t))
            elif not swing_arrived:
                limit = min(limit, self._segment_end(plan, "approach"))
        elif phase in (Phase.SWING_TO_TRUCK, Phase.TO_UNLOAD):
            if not swing_arrived:
                limit = min(limit, self._segment_end(plan, "to_loading"))
            else:
                limit = self._segment_end(plan, "to_loading")
        elif phase is Phase.UNLOAD:
            limit = self._segment_end(plan, "dumping")
        gate = 1.0
        if arc is not None and not swing_arrived and limit > self.plan_t:
            held = self.arc.plan_until(plan, self.plan_t, swing_now, limit)
            if held < limit:
                # the clock slows into the hold, so that the joints come to it slowly: the
                # supervisor judges a joint's stop from its rate, and one that met the hold at
                # the plan's full rate was judged to go on into the ground
                gate = min(1.0, max(GATE_MIN_SPEED, (held - self.plan_t) / GATE_SLOW_S))
                limit = held
        self._gate_speed = gate
        rate = (self.unload_speed if phase is Phase.UNLOAD else 1.0) * gate
        self.plan_t = min(max(self.plan_t, min(self.plan_t + dt * speed * rate, limit)), plan.duration_s)
        at_end = self.plan_t >= limit - 1e-9
        # held at a limit (waiting for the swing): the reference stands there, its rate is 0
        self._held_plan = plan if at_end else None
        if phase is Phase.EXCAVATE:
            self.records.add_edge(state)
            self.records.track(self.plan, self.plan_t, state.tip_body)
            self.records.add_clearance(getattr(state, "clearance_m", None))
        # transitions
        if self.parking:
            if at_end and swing_arrived and self.plan_t >= plan.duration_s - 1e-9:
                self.parking = False
                self.plan = None
                self.swing.target = None
                if self.phase is not Phase.DONE:
                    self.message = "waiting for the operator: next start point"
            return
        if phase is Phase.TRAVEL:
            if swing_arrived and self.plan_t >= self._segment_end(plan, "approach") - 1e-9:
                self.loading.sector = None
                self.swing.target = None
                self._set_phase(Phase.EXCAVATE, t_s)
        elif phase is Phase.EXCAVATE:
            if self.plan_t >= plan.duration_s - 1e-9:
                self._finish_pass(t_s)
                self._begin_loading(state, measured, t_s)
        elif phase in (Phase.SWING_TO_TRUCK, Phase.TO_UNLOAD):
            over_bed = at_end and self.loading.over_bed(state)
            if swing_arrived or over_bed:
                self._set_phase(Phase.TO_UNLOAD, t_s)
            if over_bed or (at_end and swing_arrived):
                # At the dump pose with the whole bucket over the bed: the dump begins, the
                # swing (still braking into the unloading position) goes on to its target.
                self._set_phase(Phase.UNLOAD, t_s)
        elif phase is Phase.UNLOAD:
            if swing_arrived:
                self.swing.target = None
            if at_end:
                self._finish_cycle(state, t_s)

    def _record_cut(self, t_s: float):
        """The pass's swept cutting edge lowers the machine's terrain (also a pass cut short:
        the bucket did cut what it swept), the region's remaining volume follows, the as-built
        record is told. The `Cut`, or None."""
        cut = self.records.record_sweep()
        if cut is not None:
            self.remaining_m3 = self.site.remaining_m3()
        self.records.pass_ends(cut, t_s, self.plan.mode if self.plan else "", self.cycle_index)
        return cut

    def _finish_pass(self, t_s: float) -> None:
        self.clock.clear()
        cut = self._record_cut(t_s)
        self.passes += 1
        self.pass_cut_m3 = cut.volume_m3 if cut is not None else 0.0
        self._event("pass_done", passes=self.passes, cut_m3=self.pass_cut_m3, remaining_m3=self.remaining_m3,
                    mode=self.plan.mode if self.plan else None)
        auto = self.auto_depth
        if auto is not None and self.plan is not None and self.plan.mode in JUDGED_MODES:
            change = auto.on_pass_done(self.plan.request.depth_m, self.clock.pass_speed(), auto.fill(self.pass_cut_m3))
            if change is not None:
                self._auto_changed(change, False)

    def _begin_loading(self, state, measured, t_s: float, then: Callable[[], Any] | None = None,
                       on_reply: Reply | None = None):
        """Phase 4 begins: the way to the truck and the dump, planned beside the tick; `then()`
        once it is taken in (the reply of the verb that ended the pass)."""
        u0, position, start = self.loading.unloading_start(self.loads)

        def work():
            found = self.loading.find_unloading(state, measured, start)
            plan, swing = found[0], found[1]
            return found, (self.arc.make(state, measured["swing"], swing, plan) if plan is not None else None)

        def take(ticket: PlanTicket):
            found, arc = ticket.result()
            self._loading_found(state, u0, position, *found)
            if found[0] is not None and self.plan is found[0]:
                self.arc.use(arc, self.swing.target, self.plan)
            return then() if then is not None else None

        return self.asker.ask("loading", work, take, self.t_last_s or 0.0, on_reply)

    def _loading_found(self, state, u0: float, position: int, plan, swing, frame, top, u: float, zone: str,
                       failed: str | None) -> None:
        t_s = self.t_last_s or 0.0
        if failed is not None:
            self._abort(t_s, failed)
            return
        if u != u0:
            self._event("unloading_moved", load=self.loads, u_m=u, moved_m=u - u0, zone=zone)
        gate_z = self.loading.dump_at(state, position, u0, u, zone, swing, top)
        self.plan, self.plan_t = plan, 0.0
        self.swing.aim(swing, loaded=True, zoned=bool(self.loading.zones), slack_rad=self.loading.zone_slack_rad)
        self.swing.gate_z = gate_z
        self.swing.backing_off = False
        self._set_phase(Phase.SWING_TO_TRUCK, t_s)

    def _finish_cycle(self, state, t_s: float) -> None:
        self.loads += 1
        record = CycleRecord(self.cycle_index, self.job.mode if self.job else "", self.cycle_start_s or t_s, t_s,
                             self.pass_cut_m3, self.plan_start_x_m,
                             self.depth_m if self.depth_m is not None else math.nan, self.loads - 1)
        self.records.cycles.append(record)
        self._event("cycle_done", **record.to_dict(), remaining_m3=self.remaining_m3)
        job = self.job
        if self.finishing:
            self.finish_passes += 1
            if self.pass_cut_m3 < FINISH_MIN_CUT_M3:
                self.finish_tried.append(self.plan_start_x_m)
        more = self.finish_passes < FINISH_PASSES_MAX if self.finishing else job is not None and job.advance
        if job is not None and more and self.passes < self.cfg.max_passes:
            loading_plan = self.plan
            finishing, tried = self.finishing, list(self.finish_tried)

            def work():  # the next pass along the design: reads the cycle, changes nothing
                layer = self.depth_m or self.last_dig_depth_m or 0.0  # one pass's depth
                if finishing:
                    found, refused, left = self.finisher.next_pass(state, self.job, self.depth_m, self.dig_swing, layer, tried)
                else:
                    found, refused, left = self.starts.next_pass(state, self.job, self.depth_m, self.dig_swing, layer)
                # the swing back to the dig: with the next pass, or parking on the way to the truck's end
                arc = self.arc.make(state, state.joints["swing"].angle_rad, self.dig_swing,
                                    found[0] if found is not None else loading_plan)
                return found, refused, left, arc

            self.asker.ask("next_pass", work, lambda ticket: self._next_found(*ticket.result()), self.t_last_s or 0.0)
            return
        self._end_cycles(job, t_s)

    def _next_found(self, found, refused: list[str], left_at: list[dict], arc) -> None:
        """The search for the next start point is done: its pass, or the job's end (`arc`:
        the ground along the swing back to the dig, for either)."""
        t_s = self.t_last_s or 0.0
        if found is not None:
            self.plan, self.plan_t, self.plan_start_x_m = found
            self.cycle_start_s = t_s
            self.cycle_index += 1
            self.swing.aim(self.dig_swing)
            self.arc.use(arc, self.dig_swing, self.plan)
            self._set_phase(Phase.TRAVEL, t_s)
            return
        self.arc.use(arc, self.dig_swing, self.plan)
        why = (self.finisher.why_done(refused, left_at) if self.finishing
               else why_no_pass(refused, left_at, self.remaining_m3, self.cfg.min_cut_m))
        self._end_cycles(self.job, t_s, why, left_at)

    def _end_cycles(self, job: JobRequest | None, t_s: float, done_why: str | None = None, left_at: list[dict] | None = None) -> None:
        """No next pass: park over the dig area and end the job (or wait for the operator)."""
        left_at = left_at or []
        advancing = job is not None and (job.advance or self.finishing)
        if done_why is None and self.finishing and self.finish_passes >= FINISH_PASSES_MAX:
            done_why = f"the finishing's limit of {FINISH_PASSES_MAX} passes was reached"
        elif done_why is None:
            done_why = f"the pass limit of {self.cfg.max_passes} was reached" if advancing else ""
        # back over the dig area: up, swing clear of the truck, then the rest of the loading plan
        self._park()
        if advancing:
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
        self._event("job_done", reason=why, cycles=len(self.records.cycles), cut_m3=self.site.cut_m3,
                    remaining_m3=self.remaining_m3, left_at=list(left_at or []), finishing=self.finishing,
                    excess_m3=self.site.excess_m3(self.finisher.tolerance_m))
        self.finishing = False

    def _park(self) -> None:
        if self.plan is not None and self.plan.mode == "loading":
            end = self._segment_end(self.plan, "dumping")
            self.plan_t = end
        self.parking = True
        self.swing.aim(self.dig_swing)

    # -- planning --------------------------------------------------------------------------
    def _plan_dig(self, state, job: JobRequest, depth):
        pose = state.pose
        azimuth = math.atan2(job.y_m - pose.y_m, job.x_m - pose.x_m) % (2 * math.pi)
        swing = swing_for(azimuth, state.joints["swing"].angle_rad, pose, self.swing.joint)
        frame = body_frame(state, swing, self.geometry)
        h = job.h_m if job.h_m is not None else self.site.terrain.height_at(job.x_m, job.y_m)
        if not math.isfinite(h):
            raise JobError("OUTSIDE_TERRAIN", f"the start point X={job.x_m:.2f} Y={job.y_m:.2f} has no present terrain under it")
        p = frame.to_body(frames.SitePoint(job.x_m, job.y_m, h))
        if not MIN_AHEAD_OF_FOOT_M < p.x_m < self.starts.reach_m:
            inside = min(max(p.x_m, MIN_AHEAD_OF_FOOT_M + 0.1), self.starts.reach_m - 0.1)
            raise self._refused_start(state, job, depth, swing, inside, True,
                                      f"the start point is {p.x_m:.2f} m ahead of the boom foot, "
                                      f"outside {MIN_AHEAD_OF_FOOT_M:g}..{self.starts.reach_m:.2f} m")
        try:
            plan = self.starts.plan_at(state, job, p.x_m, p.z_m if job.h_m is not None else None, depth, swing)
        except (PlanningError, kin.KinematicsError) as exc:
            raise self._refused_start(state, job, depth, swing, p.x_m, False,
                                      f"{job.mode} from X={job.x_m:.2f} Y={job.y_m:.2f}: {exc}") from exc
        return plan, swing, p.x_m

    def _refused_start(self, state, job: JobRequest, depth, swing: float, x: float, here_too: bool, why: str) -> JobError:
        """UNREACHABLE for a start point no pass plans from, with the nearest one a pass of the
        same job plans from (`StartPoints.propose`) in its message and as `proposed_start`."""
        found = self.starts.propose(state, job, depth, swing, x, here_too)
        if found is None:
            return JobError("UNREACHABLE", f"{why}; no start point within {max(PROPOSAL_ALONG_M):g} m along the dig line "
                                           f"or {max(PROPOSAL_ACROSS_M):g} m across it plans either")
        article = "an" if job.mode[0] in "aeiou" else "a"
        return JobError("UNREACHABLE", f"{why}; {article} {job.mode} pass plans from X={found['x_m']:.2f} Y={found['y_m']:.2f} "
                                       f"({found['moved_m']:.2f} m from it): select_pattern there",
                        {"proposed_start": found})

    @staticmethod
    def _segment_end(plan: Plan, name: str) -> float:
        ends = [b for n, a, b in plan.segments() if n == name]
        return ends[-1] if ends else 0.0

    # -- references ------------------------------------------------------------------------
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
            moving = speed * (self.unload_speed if self.phase is Phase.UNLOAD else 1.0) * self._gate_speed
            # at the plan's end, or held where the plan may not go on yet (the approach before
            # the swing has arrived, the bucket over the truck): the reference is not moving,
            # and a rate fed forward there would drive the joints past it
            at_rest = self.plan_t >= plan.duration_s - 1e-9 or plan is self._held_plan
            for i, name in enumerate(kin.FRONT_JOINTS):
                refs[name] = (float(q[i]), 0.0 if at_rest else float(r[i]) * moving)
                ways[name] = 0.0 if at_rest else float(r[i])
                self.hold[name] = float(q[i])
        else:
            for name in kin.FRONT_JOINTS:
                refs[name] = (self.hold[name], 0.0)
        if self.swing.ref.angle_rad is not None and (self.swing.target is not None or "swing" in self.refs):
            refs["swing"] = (self.swing.ref.angle_rad, self.swing.ref.rate_rad_s)
            ways["swing"] = self.swing.ref.rate_rad_s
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
            self.swing.ref.reset(measured["swing"])

    # -- a pass held on its approach -------------------------------------------------------
    def _start_here(self, state, t_s: float) -> None:
        """The approach is held in soil the terrain model does not have (soil spilled or
        pushed there): the pass starts where the bucket is, its depth counted from there."""
        tip, job, depth, dig_swing = state.tip_body, self.job, self.depth_m, self.dig_swing
        if self.finishing and self.plan is not None:  # a finishing pass: the shaping of the design there
            job = finishing_job(job, self.plan.mode)
        advancing = job.advance or self.finishing

        def work():
            try:
                return self.starts.plan_at(state, job, tip.x_m, tip.z_m, depth, dig_swing), None
            except (PlanningError, kin.KinematicsError) as exc:
                # where the soil is left, for the operator, when none can be dug from here
                layer = self.depth_m or self.last_dig_depth_m or 0.0  # one pass's depth
                return None, (exc, left_at(*self.starts.candidates(state, self.dig_swing, layer)) if advancing else [])

        self.asker.ask("start_here", work, lambda ticket: self._started_here(tip, advancing, *ticket.result()),
                       self.t_last_s or 0.0)

    def _started_here(self, tip, advancing: bool, plan: Plan | None, failed) -> None:
        t_s = self.t_last_s or 0.0
        if plan is None:
            exc, left = failed
            why = f"the approach is held in soil the terrain model does not have, and no pass starts there: {exc}"
            if advancing:
                # what is left is where the machine cannot dig it from here: lift out and end
                self.plan = None
                self._park()
                self.swing.target, self.parking = None, False
                self._end_job(t_s, f"no further pass can be planned from here ({self.remaining_m3 or 0.0:.2f} m3 remain above the design): {why}",
                              left)
            else:
                self._abort(t_s, why)
            return
        self.plan, self.plan_t, self.plan_start_x_m = plan, 0.0, tip.x_m
        self.clock.clear()
        self.message = "soil on the approach where the terrain model has none: the pass starts here"
        self._event("pass_moved", start_x_m=tip.x_m, start_z_m=tip.z_m, reason="approach held in soil")

    def _abort(self, t_s: float, why: str) -> None:
        self._record_cut(t_s)
        self.plan = None
        self.started = False
        self.finishing = False
        self.parking = False
        self.swing.target = None
        self.loading.sector = None
        self.message = why + "; select_pattern and start again"
        self._event("cycle_aborted", reason=why)
        self._set_phase(Phase.SELECT, t_s)

    def _set_phase(self, phase: Phase, t_s: float) -> None:
        if phase is Phase.EXCAVATE and self.phase is not Phase.EXCAVATE:
            self.records.pass_begins(t_s)
            self.clock.pass_begins()
            if self.auto_depth is not None:
                self.auto_depth.pass_begins(self.current_depth_m())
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
            "clock_speed": self.clock.speed_now,
            "stalled": self.clock.stalled,
            "stalls": self.clock.stalls,
            "depth_m": self.depth_m,
            "auto_depth": None if self.auto_depth is None else {
                "min_m": self.auto_depth.low_m, "max_m": self.auto_depth.high_m, "changes": len(self.auto_depth.changes)},
            "unload_speed": self.unload_speed,
            "planning": self.planning,
            "plans_late": self.asker.plans_late,
            "survey": self.surveys.current.fit.name if self.surveys.current is not None else None,
            "finishing": self.finishing,
            "message": self.message,
        }
