"""The demo's operator for a whole job: `JobScript`, in the control tick.

It does what a remote operator does through the Zenoh interface (docs/operator-api.md), on
the control tick instead: enables the machine once its sensors are fresh, sets the truck,
selects the excavation pattern and start point with ``advance`` on (so that the system goes
on along the design by itself, Table 1), starts the job and keeps the deadman held until the
work cycle reports the job done; on a stalled pass it eases the depth (`eased_depth`) or ends
the pass (with the job's ``auto_depth`` the machine eases it itself, `daemon.cycle.depth`: the
script ends a pass only when the machine could not). With the job file's ``finish`` it has the
job finished once the excavation is done (`finish`, `daemon.cycle.finish`): the site surveyed
(its `survey` source: the simulator's ground in lockstep; none, and the machine's own terrain
is finished, in `backhoe run --job`), the survey loaded (`load_survey`), the finishing
confirmed, up to FINISH_ROUNDS times while a new survey still finds terrain above the tolerance.
A refused request or a latched fault ends the script with the reason; the machine
is then disabled. A pattern planned beside the tick (the service's planner) is waited for
before `start`; while the cycle waits for a plan the script asks nothing more of it. `backhoe run --job` and `backhoe demo --lockstep` use it; the processes
demo runs the same decisions as a real Zenoh client (`daemon.operator.job_client`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

from daemon.cycle.cycle import WorkCycle
from daemon.cycle.depth import STALL_DEPTH_FACTOR  # a stalled pass: 30 % off the depth
from daemon.cycle.job import JobError, JobRequest
from daemon.cycle.planner import PLANNING
from daemon.cycle.survey import SurveyRequest
from daemon.shared.geometry.truck import TruckSpec
from daemon.loop import Commands, TickResult
from daemon.safety.lifecycle import Lifecycle
from daemon.shared.settings_schema import closed_range


WAIT_FOR_POSE_S = 15.0
# A survey, the finishing confirmed, its passes: at most this many times, each while the new
# survey still finds terrain above the tolerance (the finishing passes spill a little too).
FINISH_ROUNDS = 2
# The scripted operator eases a stalled pass as the automatic depth does, but no shallower than the cycle takes a depth: it ends the pass instead
MIN_EASED_DEPTH_M = closed_range(JobRequest, "depth_m")[0]


def eased_depth(depth_m: float | None) -> float | None:
    """What the scripted operator of seed 2.3(3) tries when the cut stalls: the depth 30 %
    shallower (m), or None when no shallower depth is left to try (then it ends the pass)."""
    if depth_m is None or depth_m * STALL_DEPTH_FACTOR < MIN_EASED_DEPTH_M:
        return None
    return STALL_DEPTH_FACTOR * depth_m


@dataclass
class JobProgress:
    state: str = "waiting"  # waiting | selecting (the pattern being planned) | working | done | failed
    reason: str = ""
    t_started_s: float | None = None
    t_done_s: float | None = None
    t_excavated_s: float | None = None  # when the excavation ended (the finishing began after it)
    finishing: list[dict] = field(default_factory=list)  # per round: the survey's reply and finish's


class JobScript:
    def __init__(self, cycle: WorkCycle, job: JobRequest, truck: TruckSpec, depth_changes: list[tuple[int, float]] | None = None,
                 finish: bool = False, survey: Callable[[int], str] | None = None):
        """`depth_changes`: (pass number from 1, depth) the operator sets when that pass is
        under way, as an operator does who senses the cut slowing (seed 2.3(3)). `finish`:
        the finishing confirmed after the excavation; `survey(round)`: the path of a new survey
        of the site's ground as it is (None: no survey, the machine's terrain is finished)."""
        self.cycle = cycle
        self.job = job
        self.truck = truck
        self.depth_changes = dict(depth_changes or [])
        self.progress = JobProgress()
        self._depth_done: set[int] = set()
        self._t_first_s: float | None = None
        self.depth_eased = 0  # times the script eased the depth of a stalled pass
        self.passes_ended = 0  # stalled passes it ended where they stood
        self._selected: tuple | None = None  # select_pattern's reply, when it was planned beside the tick
        self.finish = finish
        self.survey = survey
        self._excavation_reason: str | None = None
        self._awaiting: tuple | None = None  # (verb, reply or None) of a finishing request under way

    def _on_selected(self, result, error) -> None:
        self._selected = (result, error)

    @property
    def finished(self) -> bool:
        return self.progress.state in ("done", "failed")

    def commands(self, result: TickResult | None, t_s: float) -> Commands:
        p, cycle = self.progress, self.cycle
        if p.state in ("failed", "done"):
            return Commands(enable=p.state == "done")
        if result is not None and result.lifecycle.latched:
            p.state, p.reason = "failed", f"machine went to {result.lifecycle.value}: {result.alarm or ''}".strip()
            return Commands()
        if p.state == "waiting":
            state = cycle.last_state
            ready = result is not None and result.lifecycle in (Lifecycle.READY, Lifecycle.ACTIVE)
            if not ready or state is None or state.pose is None or state.tip_body is None:
                # Enable once every sensor is fresh; the job waits for the machine's position.
                if self._t_first_s is None:
                    self._t_first_s = t_s
                if t_s - self._t_first_s > WAIT_FOR_POSE_S:
                    p.state, p.reason = "failed", f"no machine position (GNSS) within {WAIT_FOR_POSE_S:g} s"
                    return Commands()
                return Commands(enable=result is not None and not result.faults, design_relative=True)
            try:
                cycle.set_truck(self.truck)
                if cycle.select_pattern(self.job, on_reply=self._on_selected) is PLANNING:
                    p.state = "selecting"
                    return Commands(enable=True, design_relative=True)
                cycle.start()
            except JobError as exc:
                p.state, p.reason = "failed", f"{exc.code}: {exc}"
                return Commands()
            p.state, p.t_started_s = "working", t_s
        if p.state == "selecting":
            if self._selected is None:
                return Commands(enable=True, design_relative=True)
            _, error = self._selected
            try:
                if error is not None:
                    raise error
                cycle.start()
            except JobError as exc:
                p.state, p.reason = "failed", f"{exc.code}: {exc}"
                return Commands()
            p.state, p.t_started_s = "working", t_s
        if p.state == "working" and cycle.planning is not None:
            return Commands(enable=True, design_relative=True)  # the cycle waits for a plan: so does the script
        if p.state == "working":
            if cycle.stalled and cycle.phase.value == "excavate":
                # what the operator of seed 2.3(3) does when the cut slows: a shallower depth
                # (or, when no shallower pass can be planned from here, ends the pass)
                # (with the automatic depth the machine eases it itself: a pass still stalled
                # is one it could not ease, at its bound or refused, and the script ends it)
                depth = None if cycle.auto_depth is not None else eased_depth(cycle.current_depth_m())
                try:
                    if depth is None:
                        raise JobError("TOO_SHALLOW", "no shallower depth to try")
                    cycle.set_depth(depth)
                    self.depth_eased += 1
                except JobError:
                    try:
                        cycle.end_pass()
                        self.passes_ended += 1
                    except JobError as exc:
                        p.state, p.reason = "failed", f"stalled pass: {exc}"
                        return Commands()
            n = cycle.passes + 1
            if n in self.depth_changes and n not in self._depth_done and cycle.phase.value == "excavate":
                self._depth_done.add(n)
                try:
                    cycle.set_depth(self.depth_changes[n])
                except JobError as exc:
                    p.reason = f"depth change refused: {exc}"
            if cycle.finished and not self._finishing(t_s):
                p.state, p.t_done_s = "done", t_s
                p.reason = self._done_reason(cycle.message.removeprefix("job done: "))
            elif not cycle.started and not cycle.parking and cycle.phase.value == "select":
                p.state, p.reason = "failed", cycle.message
        return Commands(enable=True, design_relative=True)

    # -- the finishing after the excavation ------------------------------------------------
    def _finishing(self, t_s: float) -> bool:
        """The cycle is done: survey, load it, confirm the finishing (each a request whose
        reply comes in a later tick). True while the finishing goes on, False once the job is
        done (no finishing asked, the rounds used, or nothing left to finish)."""
        p, cycle = self.progress, self.cycle
        if not self.finish:
            return False
        rounds = p.finishing
        if self._excavation_reason is None:
            self._excavation_reason = cycle.message.removeprefix("job done: ")
            p.t_excavated_s = t_s
        if self._awaiting is not None:
            verb, reply = self._awaiting
            if reply is None:
                return True  # its reply comes in a later tick
            self._awaiting = None
            result, error = reply
            rounds[-1][verb] = ({"error": f"{error.code}: {error}"} if error is not None else
                                {k: v for k, v in result.items() if k != "left_at"})
            if verb == "load_survey":
                return self._confirm(t_s)
            return bool(result and result.get("confirmed"))
        if rounds and not rounds[-1].get("finish", {}).get("confirmed"):
            return False  # the last round found nothing to finish (or was refused)
        if len(rounds) >= FINISH_ROUNDS:
            return False
        rounds.append({"round": len(rounds) + 1, "t_s": t_s})
        if self.survey is None:
            return self._confirm(t_s)
        name = f"survey before finishing {len(rounds)}"
        try:
            path = self.survey(len(rounds))
            self._ask("load_survey", lambda on_reply: cycle.load_survey(SurveyRequest(path, name), on_reply=on_reply))
        except (JobError, OSError, ValueError) as exc:
            rounds[-1]["load_survey"] = {"error": f"{type(exc).__name__}: {exc}"}
            return self._confirm(t_s)  # without it: the machine's own terrain
        return True

    def _confirm(self, t_s: float) -> bool:
        try:
            self._ask("finish", lambda on_reply: self.cycle.finish(confirm=True, on_reply=on_reply))
        except JobError as exc:
            self.progress.finishing[-1]["finish"] = {"error": f"{exc.code}: {exc}"}
            return False
        return True

    def _ask(self, verb: str, call) -> None:
        """A request whose reply comes now or in a later tick (`self._awaiting`)."""
        self._awaiting = (verb, None)

        def replied(result, error) -> None:
            self._awaiting = (verb, (result, error))

        out = call(replied)
        if out is not PLANNING:
            replied(out, None)

    def _done_reason(self, reason: str) -> str:
        """Why the job is done: the excavation's reason, and the finishing's after it."""
        if self._excavation_reason is None:
            return reason
        last = next((r["finish"] for r in reversed(self.progress.finishing) if "finish" in r), None)
        said = (last.get("error") or last.get("reason")) if last is not None else None
        if said is None or reason != self._excavation_reason:
            said = reason
        return f"{self._excavation_reason}; finishing: {said}"
