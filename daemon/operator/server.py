"""The daemon's side of the operator interface on Eclipse Zenoh: `ZenohOperator` (DESIGN.md
"Operator interface", issue 9).

Owns the key space under ``backhoe/<machine_id>/`` (docs/operator-api.md is the contract):

- ``state``: telemetry (`daemon.operator.telemetry`), JSON ``"v": 1``, published at 20 Hz
  by a thread of its own;
- ``events``: lifecycle changes, alarms, operator and control events, completed cycles;
- ``cmd/<verb>``: one queryable; every command gets one reply, ok (``reply``) with the
  resulting intent, or a coded error (``reply_err``), and an invalid one changes nothing;
- ``query/<name>``: config and status; design, terrain and records from the product model
  (`daemon.operator.queries`) when the daemon has them;
- liveliness ``operator/<operator_id>``: the deadman (`daemon.operator.inbox`).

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
from daemon.operator.inbox import OperatorInbox
from daemon.operator.queries import NOT_AVAILABLE, terrain_answer
from daemon.operator.schema import CommandError, Limits
from daemon.operator.session import keys, open_session
from daemon.operator.telemetry import telemetry

log = logging.getLogger("backhoe.operator")

TELEMETRY_RATE_HZ = 20.0
JOB_VERB_THREADS = 4  # job verbs waiting for the tick at once (a stop must get past a pattern being planned)


class ZenohOperator(OperatorInbox):
    """The inbox on a Zenoh session: queryables, liveliness, telemetry and events.

    `ZenohOperator(settings, conf, machine_id=None, motion=None, queries=None, cycle=None)`
    (`cycle`: the work cycle the job verbs act on, see `OperatorInbox`); `start()`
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


def _finite(obj: Any) -> Any:
    """JSON has no NaN: a non-finite number becomes null."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    return obj
