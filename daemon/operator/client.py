"""The operators' side of the operator interface on Eclipse Zenoh: `OperatorClient` (the
`backhoe op` CLI, the demo's `JobClient`, the tests, the benchmark).
"""

from __future__ import annotations

import json
import logging
import threading
import time
from typing import Any, Callable

import zenoh

from daemon.operator import schema
from daemon.operator.schema import CommandError
from daemon.operator.presence import HEARTBEAT_PERIOD_S
from daemon.operator.session import keys, open_session, operator_keys

log = logging.getLogger("backhoe.operator")

E_NO_REPLY = "E_NO_REPLY"  # client side only: no machine answered within the timeout


class OperatorClient:
    """An operator (or viewer) of one machine: the `backhoe op` CLI, tests and benchmark.

    `connect()` opens the session of `conf` and, for an operator, declares the session's
    liveliness token, starts its heartbeat (a put every HEARTBEAT_PERIOD_S on a thread of its
    own: the deadman the machine times) and waits until the machine sees the session live;
    `session_id` is the session's name in its keys (its Zenoh id). `command(verb, **args)`
    sends the command on ``op/<operator_id>/cmd/<verb>`` and returns the ok reply or raises
    `CommandError` (codes of `schema`, plus E_NO_REPLY when no machine answered: absent, or
    the ACL denied it); `enable` names this session as the one holding the deadman unless
    `session` is given.
    """

    def __init__(self, conf: zenoh.Config, machine_id: str, operator_id: str | None, timeout_s: float = 5.0):
        self.conf = conf
        self.machine_id = machine_id
        self.operator_id = operator_id
        self.timeout_s = timeout_s
        self.keys = keys(machine_id)
        self.session: zenoh.Session | None = None
        self.session_id: str | None = None
        self.token = None
        self._subs: list[Any] = []
        self._beat_stop = threading.Event()
        self._beat_thread: threading.Thread | None = None
        self.beats = 0

    def __enter__(self) -> "OperatorClient":
        self.connect()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def connect(self, wait_seen: bool = True) -> None:
        self.session = open_session(self.conf)
        self.session_id = str(self.session.zid())
        if self.operator_id is not None:
            own = operator_keys(self.machine_id, self.operator_id, self.session_id)
            self.token = self.session.liveliness().declare_token(own["session"])
            publisher = self.session.declare_publisher(own["heartbeat"])
            self._beat_thread = threading.Thread(target=self._beat, args=(publisher,), daemon=True,
                                                 name=f"backhoe-op-heartbeat-{self.operator_id}")
            self._beat_thread.start()
            if wait_seen:
                self.wait_seen()

    def _beat(self, publisher) -> None:
        """The heartbeat: a put every HEARTBEAT_PERIOD_S, on time (no burst after a stall)."""
        t_next = time.monotonic()
        try:
            while not self._beat_stop.is_set():
                publisher.put(json.dumps({"v": schema.VERSION, "seq": self.beats}))
                self.beats += 1
                t_next = max(t_next + HEARTBEAT_PERIOD_S, time.monotonic())
                self._beat_stop.wait(t_next - time.monotonic())
        except Exception:  # the session closed under it
            if not self._beat_stop.is_set():
                log.exception("heartbeat stopped")
        finally:
            try:
                publisher.undeclare()
            except Exception:
                pass

    def wait_seen(self, timeout_s: float | None = None) -> None:
        """Until the machine's status lists this session live (or E_NO_DEADMAN)."""
        deadline = time.monotonic() + (timeout_s or self.timeout_s)
        while True:
            try:
                sessions = self.query("status", timeout_s=min(2.0, self.timeout_s))["data"].get("sessions", {})
                if self.session_id in sessions.get(self.operator_id, ()):
                    return
            except CommandError as exc:
                if exc.code not in (E_NO_REPLY, schema.E_RATE_LIMITED) or time.monotonic() > deadline:
                    raise
            if time.monotonic() > deadline:
                raise CommandError(schema.E_NO_DEADMAN, f"machine {self.machine_id} does not see operator {self.operator_id}'s token")
            time.sleep(0.02)

    def close(self) -> None:
        self._beat_stop.set()
        if self._beat_thread is not None:
            self._beat_thread.join(2.0)
            self._beat_thread = None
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
        if verb == "enable" and "session" not in args and self.session_id is not None:
            args["session"] = self.session_id
        body = {"v": schema.VERSION, "operator": self.operator_id or "", **args}
        own = operator_keys(self.machine_id, self.operator_id or "", self.session_id or "")
        reply = self._get(f"{own['cmd']}/{verb}", json.dumps(body), timeout_s)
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


def _checked(reply: dict[str, Any]) -> dict[str, Any]:
    if reply.get("ok"):
        return reply
    err = reply.get("error") or {}
    detail = {k: v for k, v in err.items() if k not in ("code", "message")}
    raise CommandError(err.get("code", schema.E_INTERNAL), err.get("message", json.dumps(reply)), **detail)
