"""The daemon's side of the operator interface on Eclipse Zenoh: `ZenohOperator` (DESIGN.md
"Operator interface", issue 9).

Owns the key space under ``backhoe/<machine_id>/`` (docs/operator-api.md is the contract):

- ``state``: telemetry (`daemon.operator.telemetry`), JSON ``"v": 1``, published at 20 Hz
  by a thread of its own;
- ``events``: lifecycle changes, alarms, operator and control events, completed cycles;
- ``op/<operator_id>/cmd/<verb>``: one queryable; a command as that operator (the router's
  ACL binds the id to a login); every command gets one reply, ok (``reply``) with the
  resulting intent, or a coded error (``reply_err``), and an invalid one changes nothing;
  the legacy ``cmd/<verb>`` takes `estop` only;
- ``query/<name>``: config and status; design, terrain and records from the product model
  (`daemon.operator.queries`) when the daemon has them;
- ``op/<operator_id>/session/<session_id>`` (liveliness) and
  ``op/<operator_id>/heartbeat/<session_id>`` (puts): the sessions and their deadman
  (`daemon.operator.presence`).

A payload is refused by its size before it is read (`schema.MAX_PAYLOAD_BYTES`), a query by
the rate of its name (`guard`), a command by its operator's (in the inbox).

Zenoh calls back on its own threads: the handlers hand each command to the inbox (job verbs
that wait for the tick on threads of their own), reply, and release the query.
"""

from __future__ import annotations

import concurrent.futures
import json
import logging
import math
import threading
import time
from typing import Any, Callable

import zenoh

from daemon.loop import CommandSource
from daemon.operator import schema, work
from daemon.operator.guard import COMMAND_RATE_PER_S, QUERY_BURST, QUERY_RATE_PER_S, RateLimiter
from daemon.operator.inbox import MAX_PENDING, OperatorInbox
from daemon.operator.queries import NOT_AVAILABLE, terrain_answer
from daemon.operator.schema import CommandError, Limits
from daemon.operator.presence import HEARTBEAT_PERIOD_S, HEARTBEAT_TIMEOUT_S
from daemon.operator.session import keys, open_session, parse_operator_key
from daemon.operator.telemetry import telemetry

log = logging.getLogger("backhoe.operator")

TELEMETRY_RATE_HZ = 20.0
JOB_VERB_THREADS = 4  # job verbs waiting for the tick at once (a stop must get past a pattern being planned)


class ZenohOperator(OperatorInbox):
    """The inbox on a Zenoh session: queryables, liveliness, telemetry and events.

    `ZenohOperator(settings, conf, machine_id=None, motion=None, queries=None, cycle=None, **inbox)`
    (`cycle`: the work cycle the job verbs act on; `inbox`: the rest of `OperatorInbox`'s
    keywords: the latch's, `survey_dir`); `start()`
    opens the session and declares everything, `close()` undeclares and closes (also as a
    context manager). `conf` is a `zenoh.Config` (`session.session_config`); the demo default is
    router mode listening on tcp/127.0.0.1:7447 (config/zenoh-router.json5). `queries` maps
    the product model's query names (design, records: `queries.product_model_queries`) to
    functions of the query's parameters returning a JSON-able dict; they run on a Zenoh
    thread. With a work cycle, `terrain` answers from the tick's snapshot of its terrain.
    """

    def __init__(self, settings, conf: zenoh.Config, machine_id: str | None = None,
                 motion: CommandSource | None = None,
                 queries: dict[str, Callable[[dict[str, Any]], dict[str, Any]]] | None = None,
                 rate_hz: float = TELEMETRY_RATE_HZ, cycle: Any = None, **inbox: Any):
        super().__init__(machine_id or settings.machine.id, Limits.from_settings(settings), motion, cycle=cycle, **inbox)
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
        self._waiting = 0  # job verbs handed to the waiters and not yet replied
        self._waiting_lock = threading.Lock()
        self.query_rate = RateLimiter(QUERY_RATE_PER_S, QUERY_BURST, self.clock)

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
            self._declared.append(s.declare_queryable(self.keys["op_cmd"], self._on_cmd))
            self._declared.append(s.declare_queryable(self.keys["legacy_cmd"], self._on_cmd))
            self._declared.append(s.declare_queryable(self.keys["query"], self._on_query))
            self._declared.append(s.declare_subscriber(self.keys["op_heartbeats"], self._on_heartbeat))
            self._declared.append(s.liveliness().declare_subscriber(self.keys["op_sessions"], self._on_token, history=True))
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
            parsed = parse_operator_key(key)
            operator_id = parsed[0] if parsed is not None else None
            wildcard = "*" in key or "$" in key
            bad_key = wildcard or (operator_id is not None and not schema.OPERATOR_ID.fullmatch(operator_id))
            if wildcard:
                reply = schema.error_reply(schema.E_UNKNOWN_VERB, f"{key}: commands take one concrete verb, not a wildcard")
            elif bad_key:
                reply = schema.error_reply(schema.E_INVALID, f"{key}: the operator id must be 1-64 of A-Z a-z 0-9 _ -")
            else:
                too_large = _too_large(query, f"cmd/{verb}")
                reply = None if too_large is None else too_large.reply()
            if reply is not None:  # refused before the inbox: logged as the inbox logs its refusals
                self._refused("(not a command's key)" if bad_key else operator_id, verb, reply)
            else:
                reply = self.admit(operator_id, verb)
            if reply is None:
                payload = query.payload.to_bytes() if query.payload is not None else None
                if self.cycle is not None and verb in work.CYCLE_VERBS and self._waiters is not None:
                    reply = self._hand_to_waiter(query, key, verb, payload, operator_id)
                    handed = reply is None
                    if handed:
                        return
                    self._refused(operator_id, verb, reply)  # too many waiting, or stopping
                else:
                    reply = self.handle_admitted(verb, payload, operator_id)
            self._reply(query, key, reply)
        finally:
            if not handed:
                query.drop()

    def _hand_to_waiter(self, query: zenoh.Query, key: str, verb: str, payload: bytes | None,
                        operator_id: str | None) -> dict[str, Any] | None:
        """A job verb onto a waiter thread (None), or its refusal when too many wait already
        or the daemon is stopping."""
        with self._waiting_lock:
            if self._waiting >= MAX_PENDING:
                return schema.error_reply(schema.E_RATE_LIMITED, f"cmd/{verb}: {MAX_PENDING} commands already wait for "
                                          "the control tick; nothing changed, ask again later")
            self._waiting += 1
        try:
            self._waiters.submit(self._serve_waiting, query, key, verb, payload, operator_id)
            return None
        except RuntimeError:  # shutting down
            with self._waiting_lock:
                self._waiting -= 1
            return schema.error_reply(schema.E_NO_TICK, f"cmd/{verb}: the daemon is stopping; nothing changed")

    def _serve_waiting(self, query: zenoh.Query, key: str, verb: str, payload: bytes | None, operator_id: str | None) -> None:
        """A job verb, on a waiter thread: handled (waiting for the tick), replied, released."""
        try:
            self._reply(query, key, self.handle_admitted(verb, payload, operator_id))
        except Exception:  # the reply could not be sent (the session closed): nothing else to do
            log.exception("cmd/%s: the reply was not sent", verb)
        finally:
            with self._waiting_lock:
                self._waiting -= 1
            query.drop()

    def _on_query(self, query: zenoh.Query) -> None:
        try:
            key = str(query.key_expr)
            name = key.rsplit("/", 1)[-1]
            try:
                if "*" in key or "$" in key:
                    raise CommandError(schema.E_UNKNOWN_QUERY, f"{key}: ask for one concrete query")
                too_large = _too_large(query, f"query/{name}")
                if too_large is not None:
                    raise too_large
                if not self.query_rate.allow(name if name in schema.QUERIES else "(unknown)"):
                    raise CommandError(schema.E_RATE_LIMITED, f"query/{name}: asked more than {QUERY_RATE_PER_S:g} times "
                                       "a second; ask again later")
                params = schema.parse_query(name, query.payload.to_bytes() if query.payload is not None else None)
                reply = schema.ok_reply({"query": name, "data": self._answer(name, params)})
            except CommandError as exc:
                reply = exc.reply()
                self.refusals.refused_request(f"query/{name}", f"query/{name}", exc.code, exc.message)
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
            from daemon.shared.settings import as_dict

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
                "heartbeat": {"period_s": HEARTBEAT_PERIOD_S, "timeout_s": HEARTBEAT_TIMEOUT_S},
                "limits_per_s": {"commands": COMMAND_RATE_PER_S, "queries": QUERY_RATE_PER_S},
                "max_payload_bytes": schema.MAX_PAYLOAD_BYTES,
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
        ids = _session_ids(str(sample.key_expr), "session")
        if ids is not None:
            self.token(*ids, present=sample.kind == zenoh.SampleKind.PUT)

    def _on_heartbeat(self, sample: zenoh.Sample) -> None:
        ids = _session_ids(str(sample.key_expr), "heartbeat")
        if ids is not None and sample.kind == zenoh.SampleKind.PUT:
            self.heartbeat(*ids)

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


def _session_ids(key: str, kind: str) -> tuple[str, str] | None:
    """(operator id, session id) of a session's key, or None when it is not one (ids that
    are not whole valid chunks are ignored)."""
    parsed = parse_operator_key(key)
    if parsed is None or parsed[1] != kind:
        return None
    operator_id, _, session_id = parsed
    if not (schema.OPERATOR_ID.fullmatch(operator_id) and schema.OPERATOR_ID.fullmatch(session_id)):
        return None
    return operator_id, session_id


def _too_large(query: zenoh.Query, where: str) -> CommandError | None:
    """E_TOO_LARGE for a payload over schema.MAX_PAYLOAD_BYTES, before it is copied or read."""
    size = len(query.payload) if query.payload is not None else 0
    if size <= schema.MAX_PAYLOAD_BYTES:
        return None
    return CommandError(schema.E_TOO_LARGE, f"{where}: payload of {size} bytes; at most {schema.MAX_PAYLOAD_BYTES} are read")


def _finite(obj: Any) -> Any:
    """JSON has no NaN: a non-finite number becomes null."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    return obj
