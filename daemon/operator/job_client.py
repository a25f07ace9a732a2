"""The demo's scripted operator as a real client of the Zenoh interface: `JobClient`.

The decisions of `daemon.cycle.operator.JobScript` (the in-process operator of
``backhoe run --job`` and ``backhoe demo --lockstep``), taken from what a remote operator
sees (telemetry ``state`` and ``events``) and carried out as commands (docs/operator-api.md)
through an `OperatorClient`, whose session (token and heartbeat) holds the deadman for as long as it runs:

1. ``enable``; wait until the machine is READY and knows its position and the bucket tip
   (`WAIT_FOR_POSE_S` from the first telemetry);
2. the design and the present terrain confirmed (seed 2.3 (1)): ``query/design``'s and
   ``query/terrain``'s summaries, logged and kept in `design_confirmed` and
   `terrain_confirmed`; then ``set_unload_speed``, ``set_truck``, ``select_pattern`` (the job
   file's pattern and start point, with ``advance`` so that the system goes on along the
   design), ``start``;
3. on a ``stalled`` event while the pass still stands in ``excavate``: ``set_depth`` 30 %
   shallower (`eased_depth`), or ``end_pass`` when none is left to try or it is refused (with
   the job's automatic depth the machine eases it itself: ``end_pass`` when it could not);
4. done on ``job_done``; with the job file's ``finish``, the excavation's ``job_done`` is
   followed, once the work has ended (the machine parked, ``work_ended``), by ``finish`` with
   ``confirm``, and the job is done on the finishing's ``job_done`` (or at once when nothing
   is left to finish). No survey is taken first: the simulator's process takes none on
   request while it runs, so the machine finishes its own terrain (the layer its passes left;
   the spill it does not know of stays). Failed on ``cycle_aborted``, the work ending
   otherwise, a latched lifecycle (FAULT, ESTOP), a refused command or the machine gone silent.

`start()` runs it on a thread of its own; `progress` (a `JobProgress`) says where it is, with
the controller's clock for `t_started_s` and `t_done_s`; `close()` stops it (the caller
closes the client).
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from typing import Any, Callable

from daemon.cycle.job import JobRequest
from daemon.cycle.operator import WAIT_FOR_POSE_S, JobProgress, eased_depth
from daemon.shared.geometry.truck import TruckSpec
from daemon.operator import schema
from daemon.operator.client import OperatorClient
from daemon.operator.schema import CommandError
from daemon.operator.session import OperatorLinkError
from daemon.operator.work import select_pattern_args, set_truck_args

log = logging.getLogger("backhoe.operator.job")

TELEMETRY_SILENCE_S = 5.0  # the machine's telemetry silent this long: it is gone
STALL_VIEW_WAIT_S = 1.0  # how long to wait for telemetry as new as a stall event


class JobClient:
    def __init__(self, client: OperatorClient, job: JobRequest, truck: TruckSpec, unload_speed: float = 1.0,
                 clock: Callable[[], float] = time.monotonic, finish: bool = False):
        self.client = client
        self.job = job
        self.truck = truck
        self.unload_speed = unload_speed
        self.clock = clock
        self.progress = JobProgress()
        self.depth_eased = 0  # times it eased the depth of a stalled pass
        self.passes_ended = 0  # stalled passes it ended where they stood
        self.terrain_confirmed: dict[str, Any] | None = None  # query/terrain's summary before the pattern
        self.design_confirmed: dict[str, Any] | None = None  # query/design's
        self._stalls_handled = 0  # the cycle's stall count it has acted on
        self.latest: dict[str, Any] | None = None  # the last telemetry sample
        self.alarm = ""  # the last alarm event's text (why the machine stopped)
        self._t_latest = -float("inf")
        self.finish = finish  # the finishing confirmed after the excavation (step 4)
        self._excavated: str | None = None  # the excavation's job_done reason, while the finishing is to come
        self._finish_sent = False
        self._events: queue.Queue[dict[str, Any] | None] = queue.Queue()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def finished(self) -> bool:
        return self.progress.state in ("done", "failed")

    def report(self) -> dict[str, Any]:
        """The progress as the job summary's `script`: JobScript's keys, its counters, and
        `t_last_s`, the controller clock of the last telemetry seen (the end of the work
        when it did not finish)."""
        latest = self.latest or {}
        return {**self.progress.__dict__, "depth_eased": self.depth_eased, "passes_ended": self.passes_ended,
                "t_last_s": latest.get("t_s")}

    def start(self) -> None:
        self.client.subscribe("state", self._on_state)
        self.client.subscribe("events", self._events.put)
        self._thread = threading.Thread(target=self._run, name="backhoe-job-client", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        self._events.put(None)
        if self._thread is not None:
            self._thread.join(10.0)
            self._thread = None

    # Zenoh threads -------------------------------------------------------------------

    def _on_state(self, sample: dict[str, Any]) -> None:
        self.latest = sample
        self._t_latest = self.clock()

    # the operator's thread ----------------------------------------------------------

    def _run(self) -> None:
        try:
            self._work()
        except CommandError as exc:
            self._fail(f"{exc.code}: {exc.message}")
        except OperatorLinkError as exc:
            self._fail(str(exc))
        except Exception as exc:  # the demo must end with a reason, not hang
            log.exception("the scripted operator failed")
            self._fail(f"{type(exc).__name__}: {exc}")

    def _fail(self, reason: str) -> None:
        if not self.finished:
            self.progress.state, self.progress.reason = "failed", reason
            log.error("job failed: %s", reason)

    def _command(self, verb: str, **args: Any) -> dict[str, Any]:
        reply = self.client.command(verb, **args)
        log.info("%s: %s", verb, reply.get("note", "ok"))
        return reply

    def _wait_state(self, ready: Callable[[dict[str, Any]], bool], timeout_s: float, why: str) -> dict[str, Any]:
        """The first telemetry sample for which `ready(sample)` holds; failing after
        `timeout_s`, on a latched lifecycle, or when telemetry stops."""
        deadline = self.clock() + timeout_s
        while not self._stop.is_set():
            sample = self.latest
            if sample is not None:
                if sample.get("lifecycle") in ("FAULT", "ESTOP"):
                    raise CommandError(schema.E_STATE, _latched(sample, self.alarm))
                if ready(sample):
                    return sample
            if self.clock() > deadline:
                raise CommandError(schema.E_STATE, why)
            self._stop.wait(0.02)
        raise CommandError(schema.E_STATE, "stopped")

    def _work(self) -> None:
        p = self.progress
        self._wait_state(lambda s: True, TELEMETRY_SILENCE_S, f"no telemetry from backhoe/{self.client.machine_id}/state")
        # 1. control; the tick goes READY once every sensor is fresh
        self._command("enable")
        self._wait_state(_knows_where_it_is, WAIT_FOR_POSE_S, f"no machine position (GNSS) within {WAIT_FOR_POSE_S:g} s")
        # 2. the job, on the terrain the machine knows (the operator's confirmation, Table 1)
        self._confirm_terrain()
        self._command("set_unload_speed", speed_pct=100.0 * self.unload_speed)
        self._command("set_truck", **set_truck_args(self.truck))
        self._command("select_pattern", **select_pattern_args(self.job))
        reply = self._command("start")
        p.state = "working"
        p.t_started_s = (reply["state"].get("cycle") or {}).get("t_s")
        # 3. the events
        while not self._stop.is_set() and not self.finished:
            events = []
            try:
                events.append(self._events.get(timeout=0.1))
                while True:
                    events.append(self._events.get_nowait())
            except queue.Empty:
                pass
            if self.clock() - self._t_latest > TELEMETRY_SILENCE_S:
                raise OperatorLinkError(f"the machine's telemetry stopped for {TELEMETRY_SILENCE_S:g} s")
            for event in events:
                if event is not None and not self.finished:
                    self._on_event(event)
            sample = self.latest
            if sample is not None and sample.get("lifecycle") in ("FAULT", "ESTOP"):
                self._fail(_latched(sample, self.alarm))
            elif sample is not None and not self.finished:
                # a stall the telemetry still shows and no event has been acted on (the event
                # came before the telemetry showed it, or was missed): act on the view
                view = sample.get("cycle") or {}
                if view.get("stalled") and view.get("phase") == "excavate" and view.get("stalls", 0) > self._stalls_handled:
                    self._stalled({"t_s": view.get("t_s") or 0.0})

    def _confirm_terrain(self) -> None:
        """The terrain the pattern will be planned on, as the machine knows it: the survey
        it was given, or the as-built terrain of earlier work (revision > 0 before any pass
        of this run)."""
        try:
            d = self.client.query("design", params={"tin": False})["data"]
            t = self.client.query("terrain", params={"heights": False})["data"]
        except CommandError as exc:
            if exc.code != schema.E_NOT_AVAILABLE:
                raise
            # a daemon of API revision 2, or one without a work cycle: nothing to look at
            log.warning("terrain not confirmed: %s", exc.message)
            return
        self.design_confirmed = {k: d[k] for k in ("name", "source", "points", "triangles")}
        log.info("design: %s (%s), %d points, %d triangles, H %s..%s m", d["name"], d["source"], d["points"],
                 d["triangles"], _m(d["h_min_m"]), _m(d["h_max_m"]))
        self.terrain_confirmed = {k: t[k] for k in ("name", "revision", "passes", "known_cells", "h_min_m", "h_max_m")}
        grid = t["grid"]
        log.info("terrain confirmed: %s, %d x %d cells of %g m (%d with a height), H %s..%s m, revision %d%s",
                 t["name"], grid["ni"], grid["nj"], grid["cell_m"], t["known_cells"], _m(t["h_min_m"]), _m(t["h_max_m"]),
                 t["revision"], " (earlier work recovered from the as-built store)" if t["revision"] > t["passes"] else "")

    def _on_event(self, event: dict[str, Any]) -> None:
        p, kind = self.progress, event.get("kind")
        if kind == "alarm":
            self.alarm = event.get("text") or ""
        elif kind == "stalled":
            self._stalled(event)
        elif kind == "job_done" and self.finish and not self._finish_sent:
            self._excavated = event.get("reason") or ""
            p.t_excavated_s = event.get("t_s")
            log.info("excavation done: %s; the finishing once the machine has parked", self._excavated)
        elif kind == "job_done":
            self._done(event.get("t_s"), event.get("reason") or "")
        elif kind == "cycle_aborted":
            self._fail(event.get("reason") or "the pass was aborted")
        elif kind == "work_ended" and self._excavated is not None and not self._finish_sent:
            self._finish_sent = True
            try:
                result = self._command("finish", confirm=True).get("result") or {}
            except CommandError as exc:  # the excavation is done all the same
                result = {"confirmed": False, "reason": f"finish refused: {exc.code}: {exc.message}"}
            p.finishing.append({"round": 1, "t_s": event.get("t_s"), "finish": {k: v for k, v in result.items() if k != "left_at"}})
            if not result.get("confirmed"):
                self._done(event.get("t_s"), result.get("reason") or "")
        elif kind == "work_ended":
            self._fail(event.get("reason") or "the work ended")
        elif kind == "lifecycle" and event.get("to") in ("FAULT", "ESTOP"):
            self._fail(f"machine went to {event['to']}: {event.get('alarm') or self.alarm}".rstrip(": "))

    def _done(self, t_s: float | None, reason: str) -> None:
        p = self.progress
        p.state, p.t_done_s = "done", t_s
        p.reason = reason if self._excavated is None else f"{self._excavated}; finishing: {reason}"
        log.info("job done: %s", p.reason)

    def _stalled(self, event: dict[str, Any]) -> None:
        """What JobScript does while the cycle says stalled in excavate: judged on telemetry
        at least as new as the event (the pass may have ended meanwhile)."""
        t_event = event.get("t_s") or 0.0
        sample = self._wait_state(lambda s: ((s.get("cycle") or {}).get("t_s") or -1.0) >= t_event, STALL_VIEW_WAIT_S,
                                  "no telemetry after the stall")
        view = sample["cycle"]
        if not (view.get("stalled") and view.get("phase") == "excavate"):
            return
        self._stalls_handled = max(self._stalls_handled, view.get("stalls", 0))
        # the machine's automatic depth eases a stalled pass itself; one still stalled it could not
        depth = None if view.get("auto_depth") is not None else eased_depth(view.get("current_depth_m"))
        if depth is not None:
            try:
                self._command("set_depth", depth_m=depth)
                self.depth_eased += 1
                return
            except CommandError as exc:
                if exc.code not in (schema.E_UNREACHABLE, schema.E_INVALID, schema.E_STATE):
                    raise
                log.info("set_depth %.3f m refused (%s): ending the pass", depth, exc.message)
        try:
            self._command("end_pass")
            self.passes_ended += 1
        except CommandError as exc:
            self._fail(f"stalled pass: {exc.code}: {exc.message}")


def _m(x: float | None) -> str:
    return "-" if x is None else f"{x:.2f}"


def _latched(sample: dict[str, Any], alarm: str) -> str:
    """Why the machine is latched: the alarm that latched it, else the faults it reports."""
    why = alarm or sample.get("alarm") or "; ".join((sample.get("faults") or [])[:2])
    return f"machine went to {sample['lifecycle']}: {why}".rstrip(": ")


def _knows_where_it_is(sample: dict[str, Any]) -> bool:
    pose = sample.get("machine_pose") or {}
    return (sample.get("lifecycle") in ("READY", "ACTIVE") and pose.get("x_m") is not None
            and sample.get("tip_body") is not None)


def connect_when_up(make: Callable[[], OperatorClient], timeout_s: float,
                    alive: Callable[[], bool] = lambda: True, poll_s: float = 0.2) -> OperatorClient:
    """A connected client (its token seen by the machine), retrying while the machine's
    router comes up; OperatorLinkError after `timeout_s`, or at once when `alive()` turns
    false (the daemon exited)."""
    deadline = time.monotonic() + timeout_s
    while True:
        client = make()
        try:
            client.connect()
            return client
        except (OperatorLinkError, CommandError) as exc:
            client.close()
            if not alive():
                raise OperatorLinkError(f"the machine's daemon exited before its operator interface came up ({exc})") from exc
            if time.monotonic() > deadline:
                raise OperatorLinkError(f"no operator interface within {timeout_s:g} s: {exc}") from exc
        time.sleep(poll_s)
