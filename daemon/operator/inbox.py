"""The operator's intent, control and deadman as the control tick reads them: `OperatorInbox`.

Zenoh-free (the import contract "The operator's inbox and telemetry import no Zenoh, not even
indirectly" holds it so): fed by `handle_command(verb, payload, operator_id)`, `token(operator_id,
session_id, present)` and `heartbeat(operator_id, session_id)` from whatever thread, read by
the `Controller` as a `CommandSource`
(`commands()`, every tick); `daemon.operator.server.ZenohOperator` puts it on a Zenoh
session. The handlers take the inbox lock for microseconds and never block on the control
loop, and the tick reads an immutable snapshot, so neither waits on the other. With a work
cycle wired, the job verbs are handed to the tick, which applies them to the cycle (see
`OperatorInbox`).

One operator session holds control (`daemon.operator.presence`); when its liveliness token
goes (process killed) or its heartbeat is late (frozen, link cut, whatever its lease), the
next `commands()` asks for HOLD. Latches (an operator's e-stop, the lifecycle's FAULT or
ESTOP) are handed to `latch_sink` to be kept over a restart, and a restored one comes up
latched.
"""

from __future__ import annotations

import collections
import logging
import math
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable

from daemon.loop import Commands, CommandSource, TickResult
from daemon.operator import schema, work
from daemon.operator.guard import COMMAND_BURST, COMMAND_RATE_PER_S, RateLimiter, RefusalLog
from daemon.operator.presence import HEARTBEAT_TIMEOUT_S, Presence
from daemon.operator.queries import TerrainSnapshot
from daemon.operator.schema import CommandError, Limits, MachinePosition

log = logging.getLogger("backhoe.operator")

RESET_HOLD_S = 0.5  # how long a reset is offered to the tick (it needs one tick without faults)
EVENTS_KEPT = 256

# What the daemon acts on without a work cycle, and what it then only stores; with a work
# cycle wired (`cycle=`) the job verbs (work.CYCLE_VERBS) act on it too. The reply of
# every command says which of the two it was (`effect`).
ACTED_ON = ("enable", "disable", "pause", "resume", "stop", "estop", "reset")
STORED = ("select_pattern", "set_depth", "set_truck", "set_unload_speed")
# Job verbs wait for the control tick to apply them: this long for a tick to take one (the
# tick runs every 10 ms), then (taken) this long for the cycle's method to return.
APPLY_TIMEOUT_S = 2.0
TICK_APPLY_LIMIT_S = 30.0
FAST_CYCLE_VERBS = ("start", "stop", "set_unload_speed")  # flags only, applied under the lock
VIEW_PERIOD_S = 0.05  # the cycle's state for telemetry is taken this often (tick clock)
MAX_PENDING = 16  # job verbs waiting for the tick at once; more are refused E_RATE_LIMITED
LATCHED = ("FAULT", "ESTOP")
DAEMON_STALL_S = 0.05  # no tick for this long: the daemon itself stalled (five periods)
STALL_GRACE_S = 0.05  # after it, the heartbeats it kept back have this long to come
LEGACY_SENDER = "the legacy key cmd/<verb>"  # its senders are not known: one rate limit for them all


@dataclass
class OperatorCommands(Commands):
    """`Commands` plus the operator's intent, for the lifecycle and the work cycle.

    Mapped onto the fields of `daemon.loop.Commands` (which ControlTick reads):
    - `enable`: the controlling operator enabled the machine and no e-stop is latched here;
    - `hold`: HOLD requested: paused, taken over while running, or the deadman lost;
    - `resume`: offered for RESET_HOLD_S after a `resume` verb (HOLD -> ACTIVE);
    - `deadman`: False from the moment the controlling session's token goes or its heartbeat is late
      until a live operator enables or resumes (the supervisor's DEADMAN_LOST -> HOLD);
    - `reset`: offered for RESET_HOLD_S after a `reset` verb;
    - `idle`: the operator's work is idle (not started, stopped, done): the tick keeps (or
      brings) the machine READY, valves Blocked, whatever references it gets;
    - `design_relative`: set when a work cycle is wired (its work needs the machine's pose).
    - `estop`: an e-stop from Zenoh, latched here until `reset` (the supervisor's
      ESTOP_OPERATOR; `enable` is already False).
    Added here: `run` ("idle" | "running" | "paused"), `hold_reason`, `controller`, and
    `intent` (pattern, depth, truck, unload speed).
    """

    hold_reason: str = ""
    estop: bool = False
    run: str = "idle"
    controller: str | None = None
    intent: dict[str, Any] = field(default_factory=dict)  # pattern, depth, truck, unload speed


@dataclass(frozen=True)
class _Snapshot:
    """What the tick reads: rebuilt under the lock by every change, read without it."""

    enabled: bool
    hold_reason: str
    estop: bool
    run: str
    controller: str | None
    intent: dict[str, Any]
    reset_until_s: float  # monotonic; reset offered until then
    resume_until_s: float
    deadman: bool


@dataclass(eq=False)
class _Pending:
    """A job command handed from a Zenoh thread to the control tick, and its reply."""

    request: schema.Request
    value: Any  # what the cycle's method takes (work.cycle_input)
    done: threading.Event = field(default_factory=threading.Event)
    taken: bool = False  # the tick has it: it will reply
    reply: dict[str, Any] | None = None


class OperatorInbox:
    """The latest operator intent, control and deadman; a `CommandSource`.

    `handle_command(verb, payload, operator_id)` admits (the rate limit), validates and
    applies one command as that operator and returns its reply (a dict); `token(operator_id,
    session_id, present)` and `heartbeat(operator_id, session_id)` follow the sessions
    (`presence`);
    `commands(result, t_s)` is called by the controller every tick. `motion`, when given, is
    the CommandSource whose setpoints drive the machine while the operator's run state is
    "running" (the scripted moves of `backhoe run --moves`); without it the run state is
    stored and exposed only.

    `cycle`, when given, is the `daemon.cycle.cycle.WorkCycle` the controller steps: the job
    verbs (`work.CYCLE_VERBS`) then act on it. Their handler, on a Zenoh thread, checks what
    the inbox can (deadman, control, run state, reach) and hands the command to the tick,
    which calls the cycle's method at the start of its next `commands()` and hands back the
    reply: ok with the cycle's result and the state after it, or the cycle's refusal as a
    coded error (nothing changed). The handler waits for it at most APPLY_TIMEOUT_S
    (E_NO_TICK when no tick took it). The tick also publishes the cycle's events and its
    state for telemetry, and keeps the run state and the cycle together: the work ends
    (run idle, the pattern to be selected again) when the cycle ends it (job done, pass
    aborted), and a cycle still started when the operator's work is idle (disable, estop,
    reset) is stopped, so that nothing moves later without a new `start`.

    `restored_latch` is a latch kept over a restart (`latch_record`'s dict, or None): the
    inbox comes up with its e-stop latched, saying so, until a `reset`. `latch_sink(record)`
    (record or None) is called, from whatever thread, when a latch is set (an operator's
    e-stop before its reply; the lifecycle entering FAULT or ESTOP) and with None when the
    lifecycle has left it after a reset; it must return at once (the service's writer keeps
    the file off the tick).
    """

    def __init__(self, machine_id: str, limits: Limits, motion: CommandSource | None = None,
                 clock: Callable[[], float] = time.monotonic, cycle: Any = None,
                 restored_latch: dict[str, Any] | None = None,
                 latch_sink: Callable[[dict[str, Any] | None], None] | None = None,
                 survey_dir: Any = None):
        self.machine_id = machine_id
        self.limits = limits
        self.motion = motion
        self.cycle = cycle
        self.clock = clock
        self._lock = threading.Lock()
        self.presence = Presence(clock)
        self.rate = RateLimiter(COMMAND_RATE_PER_S, COMMAND_BURST, clock)
        self.refusals = RefusalLog(log, clock)
        self.latch_sink = latch_sink
        self.survey_dir = survey_dir  # where load_survey's files are (work.survey_path); None: it is refused
        self._controller: str | None = None
        self._controller_session: str | None = None  # the session whose deadman holds control
        self._t_judged_s = -math.inf  # the tick's last judgement of the deadman (the inbox's clock)
        self._judge_from_s = -math.inf  # after a stall of the daemon's own, no judgement before this
        self._stalled_last = False
        self._enabled = False
        self._run = "idle"
        self._hold_reason = ""  # non-empty: HOLD requested (pause, deadman, takeover)
        self._deadman_lost = False
        self._estop = False
        self._estop_reason = ""
        self.restored_latch = restored_latch
        if restored_latch is not None:
            self._estop = True
            self._estop_reason = (f"latched before the restart: {restored_latch.get('kind', 'estop')} "
                                  f"({restored_latch.get('reason') or 'no reason given'}); reset to clear")
        self._intent: dict[str, Any] = {"pattern": None, "depth_m": None, "truck": None, "unload_speed_pct": 100.0}
        self._reset_until_s = -math.inf
        self._resume_until_s = -math.inf
        self._seq = 0  # commands accepted
        self.t_deadman_lost_s: float | None = None  # when the controller's token went
        self.t_hold_seen_s: float | None = None  # first tick that returned hold after that
        self._last_result: TickResult | None = None
        self._last_lifecycle: str | None = None
        self._events: collections.deque[dict[str, Any]] = collections.deque(maxlen=EVENTS_KEPT)
        self._events_out: collections.deque[dict[str, Any]] = collections.deque(maxlen=EVENTS_KEPT)
        # the work cycle's side: `_pending` under the lock; the rest written by the tick thread
        # only (read elsewhere as whole objects)
        self._pending: list[_Pending] = []
        self._closed = False
        self._cycle_events_seen = 0
        self._cycle_view: dict[str, Any] | None = None
        self._t_view_s = -math.inf
        self._plan_seen: Any = None
        self._trajectory: dict[str, Any] | None = None
        self._last_cycle: dict[str, Any] | None = None
        self._terrain: TerrainSnapshot | None = None  # replaced whole by the tick thread
        if cycle is not None:
            self._publish_cycle(None, force=True)
        self._snap = self._build_snapshot()
        if restored_latch is not None:
            self._event("latch_restored", {"latch": dict(restored_latch), "estop_reason": self._estop_reason})

    # -- the tick side ------------------------------------------------------------------

    def commands(self, result: TickResult | None, t_s: float) -> OperatorCommands:
        """The operator's commands for this tick; never blocks on the Zenoh side (job
        commands waiting for the tick are applied to the work cycle here, first)."""
        self._last_result = result
        if result is not None:
            life = result.lifecycle.value
            if life != self._last_lifecycle:
                self._event("lifecycle", {"from": self._last_lifecycle, "to": life, "alarm": result.alarm})
                self._follow_latch(self._last_lifecycle, life, result.alarm)
                self._last_lifecycle = life
            if result.alarm:
                self._event("alarm", {"text": result.alarm})
        self._judge_deadman()
        if self.cycle is not None:
            self._take_pending(t_s)
            self._follow_cycle(t_s)
            self._publish_cycle(t_s)
        s = self._snap
        now = self.clock()
        hold = bool(s.hold_reason)
        if hold and self.t_deadman_lost_s is not None and self.t_hold_seen_s is None:
            self.t_hold_seen_s = now
        enable = s.enabled and not s.estop
        setpoints: dict[str, float] = {}
        if self.motion is not None and enable and not hold and s.run == "running":
            setpoints = dict(self.motion.commands(result, t_s).setpoints)
        return OperatorCommands(
            enable=enable,
            setpoints=setpoints,
            reset=now <= s.reset_until_s,
            hold=hold,
            resume=now <= s.resume_until_s,
            deadman=s.deadman,
            idle=s.run == "idle",
            design_relative=self.cycle is not None,  # the work cycle's work is site-relative
            hold_reason=s.hold_reason,
            estop=s.estop,
            run=s.run,
            controller=s.controller,
            intent=s.intent,
        )

    def cycle_completed(self, duration_s: float, volume_m3: float) -> None:
        """One cycle done (published on `events`), for a work cycle not wired as `cycle`."""
        self._event("cycle_completed", {"duration_s": duration_s, "volume_m3": volume_m3})

    def _take_pending(self, t_s: float) -> None:
        """Apply the job commands handed over since the last tick, in order; each gets its
        reply whatever happens."""
        if not self._pending:
            return
        with self._lock:
            batch, self._pending = self._pending, []
            for p in batch:
                p.taken = True
        for p in batch:
            try:
                reply = self._apply_job_verb(p, t_s)
            except Exception as exc:  # a bug must still give a reply
                log.exception("cmd/%s failed in the tick", p.request.verb)
                reply = schema.error_reply(schema.E_INTERNAL, f"cmd/{p.request.verb}: {type(exc).__name__}: {exc}")
            if reply is not None:  # None: the cycle replies once the verb's plan is made
                p.reply = reply
                p.done.set()

    def _apply_job_verb(self, p: _Pending, t_s: float) -> dict[str, Any] | None:
        """Apply a job verb to the cycle; its reply, or None when the cycle plans for it
        beside the tick and replies (through `_planned`) in the tick that takes the plan."""
        req = p.request
        try:
            if req.verb in FAST_CYCLE_VERBS:
                # flags only: checked, applied and recorded under the lock, so that an
                # e-stop or a disable cannot come in between
                with self._lock:
                    self._check_job_verb(req)
                    result = work.apply(self.cycle, req.verb, p.value)
                    note = self._record(req, result)
                return self._acted(req, result, note, t_s)
            # what a planning verb changes moves nothing until `start`: not under the lock
            with self._lock:
                self._check_job_verb(req)  # again: an e-stop or takeover may have come in between
            result = work.apply(self.cycle, req.verb, p.value, on_reply=lambda r, e: self._planned(p, r, e))
        except CommandError as exc:
            return exc.reply()
        if result is work.PLANNING:
            return None
        return self._record_acted(req, result, t_s)

    def _planned(self, p: _Pending, result: dict[str, Any] | None, error) -> None:
        """The cycle made (or refused) the plan of a verb that waited for it: its reply."""
        req = p.request
        try:
            p.reply = work.refusal(req.verb, error).reply() if error is not None else self._record_acted(
                req, result, self.cycle.t_last_s)
        except Exception as exc:  # a bug must still give a reply
            log.exception("cmd/%s failed in the tick", req.verb)
            p.reply = schema.error_reply(schema.E_INTERNAL, f"cmd/{req.verb}: {type(exc).__name__}: {exc}")
        p.done.set()

    def _record_acted(self, req: schema.Request, result: dict[str, Any], t_s: float | None) -> dict[str, Any]:
        with self._lock:
            note = self._record(req, result)
        return self._acted(req, result, note, t_s)

    def _acted(self, req: schema.Request, result: dict[str, Any], note: str, t_s: float | None) -> dict[str, Any]:
        """The ok reply of a job verb the cycle acted on, with the state after it."""
        self._publish_cycle(t_s, force=True)
        with self._lock:
            self._seq += 1
            self._snap = self._build_snapshot()
            status = self._status_locked()
        self._event("command", {"verb": req.verb, "operator": req.operator_id})
        return schema.ok_reply({"verb": req.verb, "effect": "acted_on", "note": note, "result": result, "state": status})

    def _follow_cycle(self, t_s: float) -> None:
        """Keep the operator's run state and the work cycle together (see the class)."""
        cycle = self.cycle
        run = self._run
        if run == "idle":
            if cycle.started and not cycle.finished:
                cycle.stop()
            return
        if not (cycle.finished or (not cycle.started and not cycle.parking)):
            return
        reason = cycle.message
        if cycle.started:
            # the job is done but the cycle keeps `started`: stop() clears it (a new pattern
            # then waits for `start`), keeping the cycle's own account of why it ended
            cycle.stop()
            cycle.message = reason
        with self._lock:
            if self._run == run:
                self._run = "idle"
                self._intent = {**self._intent, "pattern": None}
                self._snap = self._build_snapshot()
        self._event("work_ended", {"reason": reason, "phase": cycle.phase.value, "t_s": t_s})
        self._publish_cycle(t_s, force=True)

    def _publish_cycle(self, t_s: float | None, force: bool = False) -> None:
        """The cycle's new events onto `events`; its state for telemetry, replies and status
        (every VIEW_PERIOD_S of the tick's clock, and after every change)."""
        cycle = self.cycle
        events = cycle.events
        if len(events) < self._cycle_events_seen:
            self._cycle_events_seen = 0
        if len(events) > self._cycle_events_seen:
            for event in events[self._cycle_events_seen:]:
                kind, data = work.cycle_event(event, cycle.passes)
                if kind == "cycle_completed":
                    self._last_cycle = data
                self._event(kind, data)
            self._cycle_events_seen = len(events)
            force = True
        if not force and t_s is not None and t_s - self._t_view_s < VIEW_PERIOD_S:
            return
        if t_s is not None:
            self._t_view_s = t_s
        if cycle.plan is not self._plan_seen:
            self._plan_seen = cycle.plan
            self._trajectory = work.trajectory_view(cycle.plan)
        self._cycle_view = work.cycle_view(cycle, t_s)
        snap = self._terrain
        if (snap is None or snap.revision != cycle.site.revision or snap.passes != cycle.passes
                or snap.remaining_m3 != cycle.remaining_m3 or (snap.region is None) != (cycle.site.region is None)):
            # a copy of the heights (a pass's cut at most once): query/terrain reads it on a
            # Zenoh thread while the passes lower the grid
            self._terrain = TerrainSnapshot.of(cycle, t_s)

    # -- the liveliness side -------------------------------------------------------------

    def heartbeat(self, operator_id: str, session_id: str) -> None:
        """A heartbeat of an operator session (timed on the inbox's clock)."""
        self.presence.heartbeat(operator_id, session_id)

    def token(self, operator_id: str, session_id: str, present: bool) -> None:
        """An operator session's liveliness token appeared (`present`) or went."""
        changed = self.presence.token(operator_id, session_id, present)
        if present:
            if changed:
                self._event("operator_joined", {"operator": operator_id})
            return
        lost = (operator_id, session_id) == (self._controller, self._controller_session) and not self._deadman_lost
        if changed:
            self._event("operator_left", {"operator": operator_id, "was_controller": operator_id == self._controller})
        if lost:
            self._lose_deadman(operator_id, session_id, "its liveliness token went")

    def _judge_deadman(self) -> None:
        """On the tick: HOLD when the controlling session is no longer live. After a stall
        of the daemon itself (no tick for DAEMON_STALL_S) the judgement waits STALL_GRACE_S,
        so that the heartbeats the stall kept back (in the transport, or in an operator
        stalled with it on the same computer) come first: the machine's stall is not the
        operator's. A stall that follows a stall does not wait again, so however slowly the
        ticks come, every other one judges."""
        now = self.clock()
        stalled = now - self._t_judged_s > DAEMON_STALL_S
        if stalled and not self._stalled_last:
            self._judge_from_s = now + STALL_GRACE_S
        self._stalled_last = stalled
        self._t_judged_s = now
        controller, session = self._controller, self._controller_session
        if controller is None or self._deadman_lost or self.presence.live(controller, session, now):
            return
        if now < self._judge_from_s:
            return
        self._lose_deadman(controller, session, "its heartbeat is late" if self.presence.has_token(controller, session)
                           else "its liveliness token went")

    def _lose_deadman(self, operator_id: str, session_id: str | None, why: str) -> None:
        """The controlling session is gone: HOLD requested until a live operator acts."""
        with self._lock:
            if self._deadman_lost or (operator_id, session_id) != (self._controller, self._controller_session):
                return
            self._deadman_lost = True
            self.t_deadman_lost_s = self.clock()
            self.t_hold_seen_s = None
            if self._run == "running":
                self._run = "paused"
            self._hold_reason = f"deadman: controlling operator {operator_id}'s session {session_id}: {why}"
            self._snap = self._build_snapshot()
        log.warning("deadman: operator %s's session %s: %s; HOLD requested", operator_id, session_id, why)
        self._event("deadman", {"operator": operator_id, "session": session_id, "reason": why, "hold": True})

    # -- the latches kept over a restart -------------------------------------------------

    def _latch(self, kind: str, reason: str, by: str) -> None:
        self._hand_latch(latch_record(kind, reason, by))

    def _hand_latch(self, record: dict[str, Any] | None) -> None:
        """A latch (or None: cleared) to the sink that keeps it over a restart."""
        if self.latch_sink is None:
            return
        try:
            self.latch_sink(record)
        except Exception:  # the sink's own failure must not stop an e-stop or a reset
            log.exception("the latch could not be handed over to be kept")

    def _follow_latch(self, before: str | None, life: str, alarm: str | None) -> None:
        """The lifecycle's FAULT and ESTOP kept over a restart (on the tick: the sink hands
        the write over); cleared once a reset has brought the lifecycle out of them."""
        if life in LATCHED and before not in LATCHED:
            if not (life == "ESTOP" and self._estop):  # an operator's e-stop was kept when it came
                self._latch("fault" if life == "FAULT" else "estop", alarm or life, "lifecycle")
        elif before in LATCHED and life not in LATCHED:
            self._hand_latch(None)

    # -- the command side ----------------------------------------------------------------

    def admit(self, operator_id: str | None, verb: str) -> dict[str, Any] | None:
        """The rate limit of an operator's commands (`estop` is never limited): None when
        the command may go on, else its refusal (E_RATE_LIMITED, nothing changed)."""
        sender = f"operator {operator_id}" if operator_id else LEGACY_SENDER
        if verb == "estop" or self.rate.allow(sender):
            return None
        reply = schema.error_reply(schema.E_RATE_LIMITED, f"cmd/{verb}: more than {COMMAND_RATE_PER_S:g} commands a "
                                   f"second from {sender}; nothing changed, ask again later")
        self._refused(operator_id, verb, reply)
        return reply

    def handle_command(self, verb: str, payload: bytes | str | None, operator_id: str | None) -> dict[str, Any]:
        """Admit (`admit`), validate and apply one command as operator `operator_id` (the
        id in the command's key; None: the legacy key ``cmd/<verb>``, where only `estop` is
        taken); the reply (ok or coded error) as a dict. With a work cycle, a job verb waits
        for the control tick to apply it (see the class)."""
        return self.admit(operator_id, verb) or self.handle_admitted(verb, payload, operator_id)

    def handle_admitted(self, verb: str, payload: bytes | str | None, operator_id: str | None) -> dict[str, Any]:
        """`handle_command` of a command already admitted."""
        reply = self._handle(verb, payload, operator_id)
        if not reply.get("ok"):
            self._refused(operator_id, verb, reply)
        return reply

    def _refused(self, operator_id: str | None, verb: str, reply: dict[str, Any]) -> None:
        err = reply.get("error", {})
        self.refusals.refused_request(operator_id or LEGACY_SENDER, f"cmd/{verb}", err.get("code", ""), err.get("message", ""))

    def _handle(self, verb: str, payload: bytes | str | None, operator_id: str | None) -> dict[str, Any]:
        try:
            if operator_id is None and verb != "estop":
                raise CommandError(schema.E_INVALID, f"cmd/{verb}: commands are sent on backhoe/{self.machine_id}/op/"
                                   f"<operator_id>/cmd/{verb} since revision 7 (only estop is still taken here)")
            request = schema.parse_request(verb, payload, self.limits, operator_id=operator_id)
            if self.cycle is not None and verb in work.CYCLE_VERBS:
                return self._through_tick(request)
            with self._lock:
                note = self._apply(request)
                self._seq += 1
                self._snap = self._build_snapshot()
                status = self._status_locked()
        except CommandError as exc:
            return exc.reply()
        except Exception as exc:  # a bug must still give a reply, and change nothing
            log.exception("cmd/%s failed", verb)
            return schema.error_reply(schema.E_INTERNAL, f"cmd/{verb}: {type(exc).__name__}: {exc}")
        if verb == "estop":  # kept over a restart before the reply says it is latched
            self._latch("estop", self._estop_reason, request.operator_id)
        self._event("command", {"verb": verb, "operator": request.operator_id})
        return schema.ok_reply({
            "verb": verb,
            "effect": "acted_on" if verb in ACTED_ON else "stored",
            "note": note,
            "state": status,
        })

    def _through_tick(self, request: schema.Request) -> dict[str, Any]:
        """Hand a job command to the control tick and wait for its reply."""
        verb = request.verb
        with self._lock:
            self._check_job_verb(request)  # who may, first: nothing of the request is looked into for others
        pending = _Pending(request, work.cycle_input(verb, request.args, self.survey_dir))
        with self._lock:
            self._check_job_verb(request)  # refuse at once what the inbox can tell (again: control may have moved)
            if self._closed:
                raise CommandError(schema.E_NO_TICK, f"cmd/{verb}: the daemon is stopping; nothing changed")
            if len(self._pending) >= MAX_PENDING:
                raise CommandError(schema.E_RATE_LIMITED, f"cmd/{verb}: {MAX_PENDING} commands already wait for the "
                                   "control tick; nothing changed, ask again later")
            self._pending.append(pending)
        if not pending.done.wait(APPLY_TIMEOUT_S):
            with self._lock:
                if not pending.taken:
                    self._pending.remove(pending)
                    raise CommandError(schema.E_NO_TICK, f"cmd/{verb}: the control loop did not take the command within "
                                       f"{APPLY_TIMEOUT_S:g} s (not running?); nothing changed")
            # the tick has it and replies when the cycle's method returns
            if not pending.done.wait(TICK_APPLY_LIMIT_S):
                raise CommandError(schema.E_INTERNAL, f"cmd/{verb}: the control tick took the command but gave no "
                                   f"reply within {TICK_APPLY_LIMIT_S:g} s; query status to see its effect")
        return pending.reply

    def _check_sender(self, op: str, verb: str) -> None:
        """The deadman: commands come from an operator with a live session."""
        if not self.presence.live_sessions(op):
            raise CommandError(
                schema.E_NO_DEADMAN,
                f"cmd/{verb}: no live session of operator {op}: declare the liveliness token "
                f"backhoe/{self.machine_id}/op/{op}/session/<session_id> and put a heartbeat on "
                f"backhoe/{self.machine_id}/op/{op}/heartbeat/<session_id> at least every "
                f"{HEARTBEAT_TIMEOUT_S:g} s before commanding",
            )

    def _controller_alive(self) -> bool:
        """Whether the controlling session holds its deadman (with the lock held)."""
        return (self._controller is not None and not self._deadman_lost
                and self.presence.live(self._controller, self._controller_session))

    def _deadman_session(self, op: str, args: dict[str, Any]) -> str:
        """The session `enable` binds control to: the one it names, or the operator's only
        live one."""
        named = args.get("session")
        live = self.presence.live_sessions(op)
        if named is not None:
            if named not in live:
                raise CommandError(schema.E_NO_DEADMAN, f"enable: session {named} of operator {op} is not live "
                                   f"(its token and a heartbeat within {HEARTBEAT_TIMEOUT_S:g} s)")
            return named
        if len(live) != 1:
            self._check_sender(op, "enable")
            raise CommandError(schema.E_INVALID, f"enable: session: required (the session whose heartbeat holds "
                               f"the deadman): operator {op} has {len(live)} live sessions")
        return live[0]

    def _check_controller(self, op: str, verb: str) -> None:
        if op != self._controller:
            who = f"operator {self._controller} holds control" if self._controller else "nobody holds control"
            raise CommandError(schema.E_NOT_CONTROLLER, f"cmd/{verb}: {who}; enable (with takeover) first")

    def _check_job_verb(self, req: schema.Request) -> None:
        """Everything the inbox refuses of a job verb (with the lock held)."""
        self._check_sender(req.operator_id, req.verb)
        self._check_controller(req.operator_id, req.verb)
        if self._estop:
            raise CommandError(schema.E_STATE, f"cmd/{req.verb}: ESTOP is latched; reset first")
        self._check_work(req.verb, req.args)

    def _check_work(self, verb: str, args: dict[str, Any]) -> None:
        """The run-state and reach checks of the job verbs (with the lock held)."""
        if verb == "select_pattern":
            if self._run != "idle":
                raise CommandError(schema.E_STATE, f"select_pattern: work is {self._run}; stop first")
            self._check_reach(args["start"], "select_pattern: start", 0.0)
        elif verb == "set_truck":
            bed = args["bed"]
            top = {**args["position"], "h_m": args["position"]["h_m"] + bed["height_m"] + bed["side_height_m"]}
            self._check_reach(top, "set_truck: position", 0.5 * math.hypot(bed["length_m"], bed["width_m"]))
        elif verb == "start":
            if not self._enabled:
                raise CommandError(schema.E_STATE, "start: not enabled")
            latched = self._lifecycle() in ("FAULT", "ESTOP")
            if latched:
                raise CommandError(schema.E_STATE, f"start: machine in {self._lifecycle()}; reset first")
            if self._run != "idle":
                raise CommandError(schema.E_STATE, f"start: work is already {self._run}")
            if self._intent["pattern"] is None:
                raise CommandError(schema.E_STATE, "start: select_pattern first")
        elif verb == "stop":
            if self._run == "idle":
                raise CommandError(schema.E_STATE, "stop: work is idle")
        elif verb == "load_survey":
            if self.cycle is None:
                raise CommandError(schema.E_STATE, "load_survey: no work cycle in this daemon, so no present terrain to "
                                   "survey again (run it with a job or a design and terrain)")
        elif verb == "finish":
            if self.cycle is None:
                raise CommandError(schema.E_STATE, "finish: no work cycle in this daemon (run it with a job or a design and terrain)")
            if args["confirm"]:  # the finishing passes move the machine: as start does
                if not self._enabled:
                    raise CommandError(schema.E_STATE, "finish: not enabled")
                if self._lifecycle() in LATCHED:
                    raise CommandError(schema.E_STATE, f"finish: machine in {self._lifecycle()}; reset first")
                if self._run != "idle":
                    raise CommandError(schema.E_STATE, f"finish: work is {self._run}; the finishing follows the job's end")
        elif verb == "end_pass":
            if self.cycle is None:
                raise CommandError(schema.E_STATE, "end_pass: no work cycle in this daemon (run it with a job or a design and terrain)")
            if self._run == "idle":
                raise CommandError(schema.E_STATE, "end_pass: work is idle")

    def _record(self, req: schema.Request, result: dict[str, Any] | None) -> str:
        """The intent and run state after a job verb (with the lock held): the cycle's
        `result` when a work cycle applied it, None when it is only stored; the note."""
        verb, args = req.verb, req.args
        acted = result is not None
        stored = "stored for the work cycle"
        if verb == "select_pattern":
            self._intent = {**self._intent, "pattern": args}
            if "depth_m" in args:
                self._intent["depth_m"] = args["depth_m"]
            if not acted:
                return stored
            return (f"pattern selected: {args['mode']}, the pass planned ({result['plan_duration_s']:.1f} s), "
                    f"{result['remaining_m3']:.2f} m3 above the design in the region; set_truck and start")
        if verb == "set_depth":
            self._intent = {**self._intent, "depth_m": args["depth_m"]}
            if not acted:
                return "stored for the work cycle (re-planning when it runs)"
            return ("depth set; the rest of the pass regenerated from the bucket's pose" if result["regenerated"]
                    else "depth set for the next passes")
        if verb == "set_truck":
            self._intent = {**self._intent, "truck": args}
            return stored if not acted else f"truck set, {result['distance_m']:.1f} m from the swing centre"
        if verb == "set_unload_speed":
            self._intent = {**self._intent, "unload_speed_pct": args["speed_pct"]}
            return stored if not acted else "unloading speed set"
        if verb == "start":
            self._run = "running"
            if acted:
                return f"running: the work cycle starts in phase {result['phase']}"
            return "running" + ("" if self.motion is not None else " (stored: no work cycle wired to act on it yet)")
        if verb == "stop":
            held = bool(self._hold_reason)
            self._run, self._hold_reason = "idle", ""
            if held and not self._deadman_lost:
                self._resume_until_s = self.clock() + RESET_HOLD_S  # out of HOLD: the work is idle, so READY
            if not acted:
                return "stopped; the pattern stays selected"
            self._intent = {**self._intent, "pattern": None}
            return "stopped: the plan is dropped, valves Block; select_pattern and start to dig again"
        if verb == "end_pass":
            return f"pass ended where the bucket is; on to the truck (phase {result['phase']})"
        if verb == "finish":
            if result["confirmed"]:
                self._run = "running"
                return f"finishing: the {result['first_pass']['mode']} passes along the design begin"
            return result["reason"]
        if verb == "load_survey":
            return (f"survey {result['name']} taken in: {result['changed_cells']} of its {result['cells']} cells changed "
                    f"the present terrain ({result['volume_change_m3']:+.3f} m3); the next pass plans on it")
        raise CommandError(schema.E_UNKNOWN_VERB, f"cmd/{verb}: not handled")  # pragma: no cover

    def _apply(self, req: schema.Request) -> str:
        """Change the intent for a valid request, or raise CommandError (changing nothing).
        Called with the lock held; returns a sentence for the reply."""
        op, verb, args = req.operator_id, req.verb, req.args
        latched = self._lifecycle() in LATCHED
        if verb == "estop":
            # Anyone who may send commands may stop the machine, controller or not, deadman or not.
            self._estop, self._estop_reason = True, args.get("reason") or f"by {op}"
            self._enabled, self._run = False, "idle"
            self._drop_pattern()
            return f"ESTOP latched ({self._estop_reason}); reset to clear"
        self._check_sender(op, verb)
        if verb == "enable":
            reset_by = ("the controller, or any live operator once the controller's session has gone"
                        if self._controller_alive() else "any live operator may")
            if self._estop:
                raise CommandError(schema.E_STATE, f"enable: ESTOP is latched ({self._estop_reason}); reset first ({reset_by})")
            if latched:
                raise CommandError(schema.E_STATE, f"enable: machine in {self._lifecycle()}; reset first ({reset_by})")
            session = self._deadman_session(op, args)
            other = self._controller
            note = ""
            if other is not None and other != op:
                alive = self._controller_alive()
                if alive and not args["takeover"]:
                    raise CommandError(
                        schema.E_NOT_CONTROLLER,
                        f"enable: operator {other} holds control; send takeover: true to take it",
                    )
                note = f"took control from {other}" + ("" if alive else " (its session had gone)")
                if self._run == "running":
                    self._run = "paused"
                    self._hold_reason = f"takeover by {op}: resume to continue"
                self._event("takeover", {"from": other, "to": op})
            elif other == op and session != self._controller_session and self._controller_session is not None:
                note = f"enabled; the deadman moved to session {session}"
            self._controller, self._controller_session = op, session
            self._enabled = True
            if self._deadman_lost:
                self._deadman_lost = False
                if self._run != "paused":
                    self._hold_reason = ""
                elif self._hold_reason.startswith("deadman"):
                    self._hold_reason = "paused after the deadman: resume to continue"
            return note or "enabled"
        # reset is the controller's, or any live operator's while no live session holds
        # control: a latch from before anyone enabled, or left by a controller that has gone,
        # would otherwise stay for good (enable is refused while latched)
        if verb != "reset" or self._controller_alive():
            self._check_controller(op, verb)
        if verb == "reset":
            released = self._controller
            self._estop, self._estop_reason = False, ""
            self._deadman_lost, self._hold_reason = False, ""
            self._enabled, self._run = False, "idle"
            self._controller = self._controller_session = None
            self._drop_pattern()
            self._reset_until_s = self.clock() + RESET_HOLD_S
            note = f" (control of {released} released)" if released not in (None, op) else ""
            return f"reset offered to the safety supervisor; the machine comes back INACTIVE: enable again{note}"
        if self._estop:
            raise CommandError(schema.E_STATE, f"cmd/{verb}: ESTOP is latched; reset first")
        if verb == "disable":
            self._enabled, self._run, self._hold_reason = False, "idle", ""
            self._drop_pattern()
            return "disabled: valves Block"
        if verb in work.CYCLE_VERBS:
            self._check_work(verb, args)
            return self._record(req, None)
        if verb == "pause":
            if self._run != "running":
                raise CommandError(schema.E_STATE, f"pause: work is {self._run}, not running")
            self._run, self._hold_reason = "paused", f"paused by {op}"
            return "HOLD requested"
        if verb == "resume":
            if self._run != "paused" and not self._deadman_lost:
                raise CommandError(schema.E_STATE, f"resume: work is {self._run}, not paused")
            if not self._enabled:
                raise CommandError(schema.E_STATE, "resume: not enabled")
            if not self.presence.live(self._controller, self._controller_session):
                raise CommandError(schema.E_NO_DEADMAN, f"resume: the controlling session {self._controller_session} has gone; "
                                   "enable from the session that is to hold the deadman, then resume")
            self._deadman_lost = False
            self._hold_reason = ""
            self._resume_until_s = self.clock() + RESET_HOLD_S
            if self._run == "paused":
                self._run = "running"
            return "resumed"
        raise CommandError(schema.E_UNKNOWN_VERB, f"cmd/{verb}: not handled")  # pragma: no cover

    def _drop_pattern(self) -> None:
        """The work goes idle without `stop` (estop, reset, disable): a work cycle drops its
        plan (the tick stops it), so the intent shows no pattern (with the lock held).
        Without a work cycle the pattern is only stored, and stays."""
        if self.cycle is not None:
            self._intent = {**self._intent, "pattern": None}

    def cancel_pending(self, why: str) -> None:
        """Refuse every job command still waiting for a tick (the daemon stops)."""
        with self._lock:
            self._closed = True
            batch, self._pending = self._pending, []
        for p in batch:
            p.reply = schema.error_reply(schema.E_NO_TICK, f"cmd/{p.request.verb}: {why}; nothing changed")
            p.done.set()

    def _check_reach(self, point: dict[str, float], where: str, slack_m: float) -> None:
        at = self.machine_position()
        if at is None:
            return  # no fix yet: the work cycle checks again against the design when it plans
        if "h_m" not in point:  # on the present terrain: about the ground the machine stands on
            point = {**point, "h_m": at.h_m}
        problem = schema.reach_problem(point, at, self.limits, slack_m)
        if problem:
            raise CommandError(schema.E_UNREACHABLE, f"{where}: {problem}")

    def machine_position(self) -> MachinePosition | None:
        result = self._last_result
        pose = result.state.pose if result is not None and result.state is not None else None
        return None if pose is None else MachinePosition(pose.x_m, pose.y_m, pose.h_m)

    def _lifecycle(self) -> str | None:
        result = self._last_result
        return None if result is None else result.lifecycle.value

    def _build_snapshot(self) -> _Snapshot:
        return _Snapshot(self._enabled, self._hold_reason, self._estop, self._run,
                         self._controller, dict(self._intent), self._reset_until_s,
                         self._resume_until_s, not self._deadman_lost)

    # -- what is shown -------------------------------------------------------------------

    def _event(self, kind: str, data: dict[str, Any]) -> None:
        event = {"v": schema.VERSION, "machine": self.machine_id, "kind": kind, "stamp_unix_s": time.time(), **data}
        self._events.append(event)
        self._events_out.append(event)

    def take_events(self) -> list[dict[str, Any]]:
        out = []
        while self._events_out:
            out.append(self._events_out.popleft())
        return out

    def recent_events(self) -> list[dict[str, Any]]:
        return list(self._events)

    def _status_locked(self) -> dict[str, Any]:
        s = self._snap
        sessions = self.presence.live_operators()
        wired = self.cycle is not None
        return {
            "machine": self.machine_id,
            "lifecycle": self._lifecycle(),
            "enabled": self._enabled,
            "run": self._run,
            "hold": bool(self._hold_reason),
            "hold_reason": self._hold_reason,
            "estop": self._estop,
            "estop_reason": self._estop_reason,
            "controller": self._controller,
            "operators": sorted(sessions),
            "sessions": sessions,
            "deadman": {"controller_alive": self._controller_alive() if self._controller else None,
                        "lost": self._deadman_lost, "session": self._controller_session,
                        "heartbeat_timeout_s": HEARTBEAT_TIMEOUT_S},
            "intent": dict(s.intent),
            "commands_accepted": self._seq,
            "work_cycle": wired,
            "cycle": self._cycle_view,
            "acted_on": list(ACTED_ON) + (list(work.CYCLE_VERBS) if wired else []),
            "stored_only": [] if wired else list(STORED) + ([] if self.motion is not None else ["start"]),
        }

    def status(self) -> dict[str, Any]:
        with self._lock:
            return self._status_locked()

    def last_result(self) -> TickResult | None:
        """The last tick's result (the one `commands()` was given), None before the first."""
        return self._last_result

    def terrain_snapshot(self) -> TerrainSnapshot | None:
        """The work cycle's terrain as the tick last copied it (None without a work cycle)."""
        return self._terrain

    def trajectory(self) -> dict[str, Any] | None:
        """The work cycle's plan under way (telemetry's `trajectory`), or None."""
        return self._trajectory

    def loads(self) -> dict[str, Any] | None:
        view = self._cycle_view
        return None if view is None else work.loads_view(view, self._last_cycle)


def latch_record(kind: str, reason: str, by: str) -> dict[str, Any]:
    """What is kept of a latch over a restart (the service's latch file holds it)."""
    return {"kind": kind, "reason": reason, "since_unix_s": time.time(), "by": by}
