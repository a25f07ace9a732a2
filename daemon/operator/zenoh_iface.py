"""The operator interface over Eclipse Zenoh (DESIGN.md "Operator interface", issue 9).

Owns the key space under ``backhoe/<machine_id>/`` (docs/operator-api.md is the contract):

- ``state``: telemetry, JSON ``"v": 1``, published at 20 Hz by a thread of its own;
- ``events``: lifecycle changes, alarms, operator and control events, completed cycles;
- ``cmd/<verb>``: one queryable; every command gets one reply, ok (``reply``) with the
  resulting intent, or a coded error (``reply_err``), and an invalid one changes nothing;
- ``query/<name>``: config and status; design, terrain and records from the product model
  (`daemon.operator.queries`) when the daemon has them;
- liveliness ``operator/<operator_id>``: the deadman. One operator holds control; when its
  token goes (process killed, link cut, process frozen past its 300 ms lease) the next
  `commands()` asks for HOLD.

Two layers: `OperatorInbox` is the thread-safe operator intent and control logic (no Zenoh:
fed by `handle_command`, `token_appeared`, `token_gone`) and a `CommandSource` for the
`Controller`; `ZenohOperator` puts it on a Zenoh session. `OperatorClient` is the client side
(the `backhoe op` CLI, the tests, the benchmark). Zenoh calls back on its own threads: the
handlers take the inbox lock for microseconds and never block on the control loop, and the
tick reads an immutable snapshot, so neither waits on the other.
"""

from __future__ import annotations

import collections
import concurrent.futures
import dataclasses
import json
import logging
import math
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import zenoh

from daemon.errors import BackhoeError

from daemon.loop import Commands, CommandSource, TickResult
from daemon.operator import schema, work
from daemon.operator.queries import NOT_AVAILABLE, TerrainSnapshot, terrain_answer
from daemon.operator.schema import CommandError, Limits, MachinePosition

log = logging.getLogger("backhoe.operator")

TELEMETRY_RATE_HZ = 20.0
OPERATOR_LEASE_MS = 300  # an operator's session lease: the deadman's detection time
OPERATOR_KEEP_ALIVE = 4  # keep-alives per lease (one every 75 ms)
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
JOB_VERB_THREADS = 4  # job verbs waiting for the tick at once (a stop must get past a pattern being planned)
TICK_APPLY_LIMIT_S = 30.0
FAST_CYCLE_VERBS = ("start", "stop", "set_unload_speed")  # flags only, applied under the lock
VIEW_PERIOD_S = 0.05  # the cycle's state for telemetry is taken this often (tick clock)


def keys(machine_id: str) -> dict[str, str]:
    """The key expressions of one machine."""
    base = f"backhoe/{machine_id}"
    return {
        "base": base,
        "state": f"{base}/state",
        "events": f"{base}/events",
        "cmd": f"{base}/cmd/*",
        "query": f"{base}/query/*",
        "operators": f"{base}/operator/*",
    }


# ----------------------------------------------------------------------------------------
# Sessions


def session_config(
    mode: str = "client",
    connect: list[str] | tuple[str, ...] = (),
    listen: list[str] | tuple[str, ...] = (),
    config_file: str | Path | None = None,
    user: str | None = None,
    password: str | None = None,
    lease_ms: int | None = None,
) -> zenoh.Config:
    """A Zenoh configuration: from `config_file` (JSON5) if given, then the arguments on top.
    Multicast scouting is always switched off: endpoints are explicit (DESIGN.md)."""
    try:
        conf = zenoh.Config.from_file(str(config_file)) if config_file else zenoh.Config()
        if mode and (config_file is None or mode != "client" or not connect):
            conf.insert_json5("mode", json.dumps(mode))
        if connect:
            conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
        if listen:
            conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
        conf.insert_json5("scouting/multicast/enabled", "false")
        if user is not None:
            conf.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
            conf.insert_json5("transport/auth/usrpwd/password", json.dumps(password or ""))
        if lease_ms is not None:
            conf.insert_json5("transport/link/tx/lease", str(int(lease_ms)))
            conf.insert_json5("transport/link/tx/keep_alive", str(OPERATOR_KEEP_ALIVE))
    except Exception as exc:  # zenoh.ZError and OSError: one line for the user
        from daemon.errors import ConfigError

        raise ConfigError(f"zenoh config {config_file or '<arguments>'}: {exc}") from exc
    return conf


def open_session(conf: zenoh.Config) -> zenoh.Session:
    try:
        return zenoh.open(conf)
    except Exception as exc:
        raise OperatorLinkError(f"zenoh: cannot open the session: {exc}") from exc


class OperatorLinkError(BackhoeError):
    """No Zenoh session, or no reply where one was due (client side)."""


# ----------------------------------------------------------------------------------------
# The operator's intent and what the tick gets


@dataclass
class OperatorCommands(Commands):
    """`Commands` plus the operator's intent, for the lifecycle and the work cycle.

    Mapped onto the fields of `daemon.loop.Commands` (which ControlTick reads):
    - `enable`: the controlling operator enabled the machine and no e-stop is latched here;
    - `hold`: HOLD requested: paused, taken over while running, or the deadman lost;
    - `resume`: offered for RESET_HOLD_S after a `resume` verb (HOLD -> ACTIVE);
    - `deadman`: False from the moment the controlling operator's liveliness token goes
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

    `handle_command(verb, payload)` validates and applies one command and returns its reply
    (a dict); `token_appeared/token_gone(operator_id)` follow the liveliness tokens;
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
    """

    def __init__(self, machine_id: str, limits: Limits, motion: CommandSource | None = None,
                 clock: Callable[[], float] = time.monotonic, cycle: Any = None):
        self.machine_id = machine_id
        self.limits = limits
        self.motion = motion
        self.cycle = cycle
        self.clock = clock
        self._lock = threading.Lock()
        self._alive: dict[str, float] = {}  # operator id -> when its token appeared
        self._controller: str | None = None
        self._enabled = False
        self._run = "idle"
        self._hold_reason = ""  # non-empty: HOLD requested (pause, deadman, takeover)
        self._deadman_lost = False
        self._estop = False
        self._estop_reason = ""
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

    # -- the tick side ------------------------------------------------------------------

    def commands(self, result: TickResult | None, t_s: float) -> OperatorCommands:
        """The operator's commands for this tick; never blocks on the Zenoh side (job
        commands waiting for the tick are applied to the work cycle here, first)."""
        self._last_result = result
        if result is not None:
            life = result.lifecycle.value
            if life != self._last_lifecycle:
                self._event("lifecycle", {"from": self._last_lifecycle, "to": life, "alarm": result.alarm})
                self._last_lifecycle = life
            if result.alarm:
                self._event("alarm", {"text": result.alarm})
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

    def token_appeared(self, operator_id: str) -> None:
        with self._lock:
            self._alive[operator_id] = self.clock()
        self._event("operator_joined", {"operator": operator_id})

    def token_gone(self, operator_id: str) -> None:
        with self._lock:
            self._alive.pop(operator_id, None)
            lost = operator_id == self._controller
            if lost:
                self._deadman_lost = True
                self.t_deadman_lost_s = self.clock()
                self.t_hold_seen_s = None
                if self._run == "running":
                    self._run = "paused"
                self._hold_reason = f"deadman: controlling operator {operator_id}'s liveliness token went"
                self._snap = self._build_snapshot()
        self._event("operator_left", {"operator": operator_id, "was_controller": lost})
        if lost:
            log.warning("deadman: operator %s gone; HOLD requested", operator_id)
            self._event("deadman", {"operator": operator_id, "hold": True})

    # -- the command side ----------------------------------------------------------------

    def handle_command(self, verb: str, payload: bytes | str | None) -> dict[str, Any]:
        """Validate and apply one command; the reply (ok or coded error) as a dict. With a
        work cycle, a job verb waits for the control tick to apply it (see the class)."""
        try:
            request = schema.parse_request(verb, payload, self.limits)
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
        pending = _Pending(request, work.cycle_input(verb, request.args))
        with self._lock:
            self._check_job_verb(request)  # refuse at once what the inbox can tell
            if self._closed:
                raise CommandError(schema.E_NO_TICK, f"cmd/{verb}: the daemon is stopping; nothing changed")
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
        """The deadman: commands come from an operator whose liveliness token is seen."""
        if op not in self._alive:
            raise CommandError(
                schema.E_NO_DEADMAN,
                f"cmd/{verb}: no liveliness token backhoe/{self.machine_id}/operator/{op} seen; "
                "declare it (the deadman) before commanding",
            )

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
        raise CommandError(schema.E_UNKNOWN_VERB, f"cmd/{verb}: not handled")  # pragma: no cover

    def _apply(self, req: schema.Request) -> str:
        """Change the intent for a valid request, or raise CommandError (changing nothing).
        Called with the lock held; returns a sentence for the reply."""
        op, verb, args = req.operator_id, req.verb, req.args
        latched = self._lifecycle() in ("FAULT", "ESTOP")
        if verb == "estop":
            # Anyone who may send commands may stop the machine, controller or not.
            self._estop, self._estop_reason = True, args.get("reason") or f"by {op}"
            self._enabled, self._run = False, "idle"
            return f"ESTOP latched ({self._estop_reason}); reset to clear"
        self._check_sender(op, verb)
        if verb == "enable":
            if self._estop:
                raise CommandError(schema.E_STATE, "enable: ESTOP is latched; reset first")
            if latched:
                raise CommandError(schema.E_STATE, f"enable: machine in {self._lifecycle()}; reset first")
            other = self._controller
            note = ""
            if other is not None and other != op:
                if other in self._alive and not args["takeover"]:
                    raise CommandError(
                        schema.E_NOT_CONTROLLER,
                        f"enable: operator {other} holds control; send takeover: true to take it",
                    )
                note = f"took control from {other}" + ("" if other in self._alive else " (its token had gone)")
                if self._run == "running":
                    self._run = "paused"
                    self._hold_reason = f"takeover by {op}: resume to continue"
                self._event("takeover", {"from": other, "to": op})
            self._controller = op
            self._enabled = True
            if self._deadman_lost:
                self._deadman_lost = False
                if self._run != "paused":
                    self._hold_reason = ""
                elif self._hold_reason.startswith("deadman"):
                    self._hold_reason = "paused after the deadman: resume to continue"
            return note or "enabled"
        # reset is the controller's, or anyone's while nobody holds control: a fault latched
        # before anyone enabled would otherwise stay for good (enable is refused while latched)
        if verb != "reset" or self._controller is not None:
            self._check_controller(op, verb)
        if verb == "reset":
            self._estop, self._estop_reason = False, ""
            self._deadman_lost, self._hold_reason = False, ""
            self._enabled, self._run = False, "idle"
            self._reset_until_s = self.clock() + RESET_HOLD_S
            return "reset offered to the safety supervisor; the machine comes back INACTIVE: enable again"
        if self._estop:
            raise CommandError(schema.E_STATE, f"cmd/{verb}: ESTOP is latched; reset first")
        if verb == "disable":
            self._enabled, self._run, self._hold_reason = False, "idle", ""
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
            self._deadman_lost = False
            self._hold_reason = ""
            self._resume_until_s = self.clock() + RESET_HOLD_S
            if self._run == "paused":
                self._run = "running"
            return "resumed"
        raise CommandError(schema.E_UNKNOWN_VERB, f"cmd/{verb}: not handled")  # pragma: no cover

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
            "operators": sorted(self._alive),
            "deadman": {"controller_alive": self._controller in self._alive if self._controller else None,
                        "lost": self._deadman_lost},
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

    def terrain_snapshot(self) -> TerrainSnapshot | None:
        """The work cycle's terrain as the tick last copied it (None without a work cycle)."""
        return self._terrain

    def trajectory(self) -> dict[str, Any] | None:
        """The work cycle's plan under way (telemetry's `trajectory`), or None."""
        return self._trajectory

    def loads(self) -> dict[str, Any] | None:
        view = self._cycle_view
        return None if view is None else work.loads_view(view, self._last_cycle)


# ----------------------------------------------------------------------------------------
# Telemetry


def telemetry(inbox: OperatorInbox, settings, seq: int) -> dict[str, Any]:
    """The `state` sample: versioned JSON of the last tick and the operator's intent."""
    from daemon.geometry import frames, kinematics

    status = inbox.status()
    result = inbox._last_result
    view = status["cycle"]
    out: dict[str, Any] = {
        "v": schema.VERSION,
        "machine": inbox.machine_id,
        "seq": seq,
        "stamp_unix_s": time.time(),
        "lifecycle": status["lifecycle"],
        # the work cycle's phase (select, travel, ..., done) when one is wired, else the run state
        "phase": view["phase"] if view is not None else status["run"],
        "operator": {k: status[k] for k in ("enabled", "run", "hold", "hold_reason", "estop", "controller", "operators")},
        "intent": status["intent"],
        "cycle": view,  # the work cycle's state (work.cycle_view), null without one
        "joints": None,
        "targets_rad": None,
        "flow_pct": None,
        "tip_body": None,
        "tip_site": None,
        "machine_pose": None,
        "gnss": None,
        "trajectory": inbox.trajectory(),  # the pass under way (work.trajectory_view), null without
        "loads": inbox.loads(),  # truck loads and volumes (work.loads_view), null without a work cycle
        "faults": [],
        "alarm": None,
    }
    if result is None:
        return out
    out["t_s"] = result.state.t_s if result.state is not None else None
    out["targets_rad"] = dict(result.targets_rad)
    out["flow_pct"] = dict(result.flow_pct)
    out["faults"] = list(result.faults)
    out["alarm"] = result.alarm
    state = result.state
    if state is not None and state.joints:
        out["joints"] = {n: {"angle_rad": e.angle_rad, "rate_rad_s": e.rate_rad_s} for n, e in state.joints.items()}
        j = state.joints
        tip = getattr(state, "tip_body", None)  # the estimator's, when it gives one
        site = getattr(state, "tip_site", None)
        if tip is None and all(n in j for n in ("boom", "arm", "bucket")) and settings is not None:
            tip = kinematics.forward(j["boom"].angle_rad, j["arm"].angle_rad, j["bucket"].angle_rad, settings.geometry)
        if tip is not None:
            out["tip_body"] = {"x_m": tip.x_m, "z_m": tip.z_m, "phi_rad": tip.phi_rad}
            pose = state.pose
            if site is None and pose is not None and settings is not None:
                mp = frames.MachinePose(pose.x_m, pose.y_m, pose.h_m, pose.heading_rad,
                                        j["swing"].angle_rad if "swing" in j else 0.0, state.pitch_rad, state.roll_rad)
                site = frames.tip_pose(tip.x_m, tip.z_m, tip.phi_rad, mp, settings.geometry)
        if site is not None:
            out["tip_site"] = {"x_m": site.x_m, "y_m": site.y_m, "h_m": site.h_m,
                               "azimuth_rad": site.azimuth_rad, "elevation_rad": site.elevation_rad}
        out["machine_pose"] = {"pitch_rad": state.pitch_rad, "roll_rad": state.roll_rad, "tilt_known": state.tilt_known}
        if state.pose is not None:
            p = state.pose
            out["machine_pose"].update({"x_m": p.x_m, "y_m": p.y_m, "h_m": p.h_m, "heading_rad": p.heading_rad})
            out["gnss"] = {"fix": p.fix, "design_ok": p.design_ok, "reason": p.reason, "age_s": p.age_s,
                           "std_xy_m": p.std_xy_m, "std_h_m": p.std_h_m}
    return out


def _finite(obj: Any) -> Any:
    """JSON has no NaN: a non-finite number becomes null."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    return obj


# ----------------------------------------------------------------------------------------
# The daemon side on Zenoh


class ZenohOperator(OperatorInbox):
    """The inbox on a Zenoh session: queryables, liveliness, telemetry and events.

    `ZenohOperator(settings, conf, machine_id=None, motion=None, queries=None, cycle=None)`
    (`cycle`: the work cycle the job verbs act on, see `OperatorInbox`); `start()`
    opens the session and declares everything, `close()` undeclares and closes (also as a
    context manager). `conf` is a `zenoh.Config` (see `session_config`); the demo default is
    router mode listening on tcp/127.0.0.1:7447 (config/zenoh-router.json5). `queries` maps
    the product model's query names (design, records: `queries.product_model_queries`) to
    functions of the query's parameters returning a JSON-able dict; they run on a Zenoh
    thread. With a work cycle, `terrain` answers from the tick's snapshot of its terrain.
    """

    def __init__(self, settings, conf: zenoh.Config, machine_id: str | None = None,
                 motion: CommandSource | None = None,
                 queries: dict[str, Callable[[dict[str, Any]], dict[str, Any]]] | None = None,
                 rate_hz: float = TELEMETRY_RATE_HZ, cycle: Any = None):
        super().__init__(machine_id or settings.machine.id, Limits.from_settings(settings), motion, cycle=cycle)
        self.settings = settings
        self.conf = conf
        self.keys = keys(self.machine_id)
        self.providers = dict(queries or {})
        if cycle is not None and "terrain" not in self.providers:
            self.providers["terrain"] = self._terrain_answer
        self.rate_hz = rate_hz
        self.session: zenoh.Session | None = None
        self._declared: list[Any] = []
        self._pub_state = None
        self._pub_events = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.published = 0
        # Job verbs wait for the control tick (and a verb that plans, for its plan): they are
        # served on threads of their own, so that no Zenoh callback thread waits and every
        # other command (an e-stop above all) is handled the moment it comes.
        self._waiters: concurrent.futures.ThreadPoolExecutor | None = None

    def __enter__(self) -> "ZenohOperator":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def start(self) -> None:
        self._waiters = concurrent.futures.ThreadPoolExecutor(max_workers=JOB_VERB_THREADS,
                                                              thread_name_prefix=f"backhoe-op-cmd-{self.machine_id}")
        self.session = open_session(self.conf)
        try:
            s = self.session
            self._pub_state = s.declare_publisher(self.keys["state"])
            self._pub_events = s.declare_publisher(self.keys["events"])
            self._declared += [self._pub_state, self._pub_events]
            self._declared.append(s.declare_queryable(self.keys["cmd"], self._on_cmd))
            self._declared.append(s.declare_queryable(self.keys["query"], self._on_query))
            self._declared.append(s.liveliness().declare_subscriber(self.keys["operators"], self._on_token, history=True))
        except Exception:
            self.close()
            raise
        self._thread = threading.Thread(target=self._telemetry_loop, name=f"backhoe-op-telemetry-{self.machine_id}", daemon=True)
        self._thread.start()
        log.info("operator interface on backhoe/%s/ (zenoh %s)", self.machine_id, self.session.zid())

    def close(self) -> None:
        self.cancel_pending("the daemon is stopping")
        self._stop.set()
        if self._waiters is not None:
            self._waiters.shutdown(wait=True, cancel_futures=False)  # each waits at most for its reply's limit
            self._waiters = None
        if self._thread is not None:
            self._thread.join(5.0)
            self._thread = None
        for obj in reversed(self._declared):
            try:
                obj.undeclare()
            except Exception:
                pass
        self._declared.clear()
        if self.session is not None:
            self.session.close()
            self.session = None

    # Zenoh threads ------------------------------------------------------------------

    def _on_cmd(self, query: zenoh.Query) -> None:
        handed = False
        try:
            key = str(query.key_expr)
            verb = key.rsplit("/", 1)[-1]
            payload = query.payload.to_bytes() if query.payload is not None else None
            if "*" in key or "$" in key:
                reply = schema.error_reply(schema.E_UNKNOWN_VERB, f"{key}: commands take one concrete verb, not a wildcard")
            elif self.cycle is not None and verb in work.CYCLE_VERBS and self._waiters is not None:
                try:
                    self._waiters.submit(self._serve_waiting, query, key, verb, payload)
                    handed = True
                    return
                except RuntimeError:  # shutting down
                    reply = schema.error_reply(schema.E_NO_TICK, f"cmd/{verb}: the daemon is stopping; nothing changed")
            else:
                reply = self.handle_command(verb, payload)
            self._reply(query, key, reply)
        finally:
            if not handed:
                query.drop()

    def _serve_waiting(self, query: zenoh.Query, key: str, verb: str, payload: bytes | None) -> None:
        """A job verb, on a waiter thread: handled (waiting for the tick), replied, released."""
        try:
            self._reply(query, key, self.handle_command(verb, payload))
        except Exception:  # the reply could not be sent (the session closed): nothing else to do
            log.exception("cmd/%s: the reply was not sent", verb)
        finally:
            query.drop()

    def _on_query(self, query: zenoh.Query) -> None:
        try:
            key = str(query.key_expr)
            name = key.rsplit("/", 1)[-1]
            try:
                if "*" in key or "$" in key:
                    raise CommandError(schema.E_UNKNOWN_QUERY, f"{key}: ask for one concrete query")
                params = schema.parse_query(name, query.payload.to_bytes() if query.payload is not None else None)
                reply = schema.ok_reply({"query": name, "data": self._answer(name, params)})
            except CommandError as exc:
                reply = exc.reply()
            except Exception as exc:
                log.exception("query/%s failed", name)
                reply = schema.error_reply(schema.E_INTERNAL, f"query/{name}: {type(exc).__name__}: {exc}")
            self._reply(query, key, reply)
        finally:
            query.drop()

    def _answer(self, name: str, params: dict[str, Any]) -> dict[str, Any]:
        if name == "status":
            return {**self.status(), "recent_events": self.recent_events()[-20:]}
        if name == "config":
            from daemon.settings import as_dict

            lim = self.limits
            return {
                "machine_id": self.machine_id,
                "machine": as_dict(self.settings),
                "limits": {"max_reach_m": lim.max_reach_m, "max_depth_m": lim.max_depth_m,
                           "joint_ranges_rad": {k: list(v) for k, v in lim.joint_ranges_rad.items()}},
                "modes": list(schema.MODES),
                "soil_classes": list(schema.SOIL_CLASSES),
                "verbs": list(schema.VERBS),
                "api": {"v": schema.VERSION, "revision": schema.REVISION},
                "work_cycle": self.cycle is not None,
                "error_codes": list(schema.ERROR_CODES),
                "telemetry_rate_hz": self.rate_hz,
                "operator_lease_ms_max": schema.MAX_OPERATOR_LEASE_MS,
            }
        provider = self.providers.get(name)
        if provider is None:
            raise CommandError(schema.E_NOT_AVAILABLE, f"query/{name}: not available in this daemon: "
                               f"{NOT_AVAILABLE.get(name, 'no provider')}")
        return provider(params)

    def _terrain_answer(self, params: dict[str, Any]) -> dict[str, Any]:
        snap = self.terrain_snapshot()
        if snap is None:
            raise CommandError(schema.E_NOT_AVAILABLE, "query/terrain: the work cycle's terrain is not read yet")
        return terrain_answer(snap, params)

    def _reply(self, query: zenoh.Query, key: str, reply: dict[str, Any]) -> None:
        text = json.dumps(_finite(reply), separators=(",", ":"))
        if reply.get("ok"):
            query.reply(key, text, encoding=zenoh.Encoding.APPLICATION_JSON)
        else:
            query.reply_err(text, encoding=zenoh.Encoding.APPLICATION_JSON)

    def _on_token(self, sample: zenoh.Sample) -> None:
        operator = str(sample.key_expr).rsplit("/", 1)[-1]
        if sample.kind == zenoh.SampleKind.PUT:
            self.token_appeared(operator)
        else:
            self.token_gone(operator)

    # The telemetry thread ------------------------------------------------------------

    def _telemetry_loop(self) -> None:
        period = 1.0 / self.rate_hz
        t_next = time.monotonic()
        seq = 0
        while not self._stop.is_set():
            try:
                for event in self.take_events():
                    self._pub_events.put(json.dumps(_finite(event), separators=(",", ":")), encoding=zenoh.Encoding.APPLICATION_JSON)
                sample = telemetry(self, self.settings, seq)
                self._pub_state.put(json.dumps(_finite(sample), separators=(",", ":")), encoding=zenoh.Encoding.APPLICATION_JSON)
                seq += 1
                self.published = seq
            except Exception:
                if self._stop.is_set():
                    break
                log.exception("telemetry failed")
            t_next += period
            delay = t_next - time.monotonic()
            if delay < -period:  # fell behind (a stalled machine): do not burst to catch up
                t_next = time.monotonic()
                delay = 0.0
            self._stop.wait(max(0.0, delay))


# ----------------------------------------------------------------------------------------
# The client side


class OperatorClient:
    """An operator (or viewer) of one machine: the `backhoe op` CLI, tests and benchmark.

    `connect()` opens the session with the operator lease (300 ms) and, for an operator,
    declares the liveliness token and waits until the machine sees it; `command(verb,
    **args)` returns the ok reply or raises `CommandError` (codes of `schema`, plus
    E_NO_REPLY when no machine answered: absent, or the ACL denied it).
    """

    def __init__(self, conf: zenoh.Config, machine_id: str, operator_id: str | None, timeout_s: float = 5.0):
        self.conf = conf
        self.machine_id = machine_id
        self.operator_id = operator_id
        self.timeout_s = timeout_s
        self.keys = keys(machine_id)
        self.session: zenoh.Session | None = None
        self.token = None
        self._subs: list[Any] = []

    def __enter__(self) -> "OperatorClient":
        self.connect()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def connect(self, wait_seen: bool = True) -> None:
        self.session = open_session(self.conf)
        if self.operator_id is not None:
            self.token = self.session.liveliness().declare_token(f"{self.keys['base']}/operator/{self.operator_id}")
            if wait_seen:
                self.wait_seen()

    def wait_seen(self, timeout_s: float | None = None) -> None:
        """Until the machine's status lists this operator's token (or E_NO_DEADMAN)."""
        deadline = time.monotonic() + (timeout_s or self.timeout_s)
        while True:
            try:
                if self.operator_id in self.query("status", timeout_s=min(2.0, self.timeout_s))["data"]["operators"]:
                    return
            except CommandError as exc:
                if exc.code not in (E_NO_REPLY,) or time.monotonic() > deadline:
                    raise
            if time.monotonic() > deadline:
                raise CommandError(schema.E_NO_DEADMAN, f"machine {self.machine_id} does not see operator {self.operator_id}'s token")
            time.sleep(0.02)

    def close(self) -> None:
        for sub in self._subs:
            try:
                sub.undeclare()
            except Exception:
                pass
        self._subs.clear()
        if self.token is not None:
            try:
                self.token.undeclare()
            except Exception:
                pass
            self.token = None
        if self.session is not None:
            self.session.close()
            self.session = None

    def _get(self, key: str, payload: str | None, timeout_s: float | None) -> dict[str, Any]:
        timeout = timeout_s or self.timeout_s
        replies = self.session.get(key, payload=payload, timeout=timeout)
        for reply in replies:
            if reply.ok is not None:
                return json.loads(reply.ok.payload.to_bytes())
            try:
                return json.loads(reply.err.payload.to_bytes())
            except ValueError:
                raise CommandError(E_NO_REPLY, f"{key}: {reply.err.payload.to_string()}")
        raise CommandError(E_NO_REPLY, f"{key}: no reply within {timeout:g} s (machine absent, or not allowed by the ACL)")

    def command(self, verb: str, timeout_s: float | None = None, **args: Any) -> dict[str, Any]:
        body = {"v": schema.VERSION, "operator": self.operator_id or "", **args}
        reply = self._get(f"{self.keys['base']}/cmd/{verb}", json.dumps(body), timeout_s)
        return _checked(reply)

    def query(self, name: str, timeout_s: float | None = None, params: dict[str, Any] | None = None) -> dict[str, Any]:
        """One query's reply; `params` are its parameters (docs/operator-api.md "Queries")."""
        payload = json.dumps({**(params or {}), "v": schema.VERSION}) if params else None
        reply = self._get(f"{self.keys['base']}/query/{name}", payload, timeout_s)
        return _checked(reply)

    def subscribe(self, what: str, callback: Callable[[dict[str, Any]], None]) -> None:
        """`what` is "state" or "events"; callback(dict) on a Zenoh thread."""
        def on_sample(sample: zenoh.Sample) -> None:
            try:
                callback(json.loads(sample.payload.to_bytes()))
            except Exception:
                log.exception("%s callback failed", what)

        self._subs.append(self.session.declare_subscriber(self.keys[what], on_sample))


E_NO_REPLY = "E_NO_REPLY"  # client side only: no machine answered within the timeout


def _checked(reply: dict[str, Any]) -> dict[str, Any]:
    if reply.get("ok"):
        return reply
    err = reply.get("error") or {}
    detail = {k: v for k, v in err.items() if k not in ("code", "message")}
    raise CommandError(err.get("code", schema.E_INTERNAL), err.get("message", json.dumps(reply)), **detail)
