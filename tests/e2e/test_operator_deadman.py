"""The deadman end to end: the controlling operator is a separate process (the real
`OperatorClient`); it is killed (SIGKILL), frozen (SIGSTOP) or its link is cut (a TCP relay
between it and the router stops forwarding both ways and keeps its sockets open, so TCP
tells nobody), and the machine's interface must ask for HOLD within 0.5 s, whatever Zenoh
lease the operator opened its session with: 300 ms, Zenoh's default (10 s), or the default
while claiming `lease_ms: 300` in `enable`. Measured from the signal (or the cut) to the
first `commands()` (polled every millisecond, as the 10 ms tick would see it, only finer)
that returns hold with the deadman lost. Both arrangements: the daemon embedding the router
(the demo default) and the daemon as a client of a site router."""

from __future__ import annotations

import os
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from typing import Callable

import pytest
import zenoh

from daemon.cli._processes import Child, free_port
from daemon.operator import schema
from daemon.operator.server import ZenohOperator
from daemon.operator.session import session_config

# argv: the endpoint, and the lease: "300" (opened with 300 ms and says so), "default"
# (Zenoh's default lease, says nothing), "claims-300" (the default lease, says 300 ms).
OPERATOR = r"""
import sys, time
from daemon.operator.client import OperatorClient
from daemon.operator.session import session_config
lease = sys.argv[2]
conf = session_config("client", connect=[sys.argv[1]], lease_ms=300 if lease == "300" else None)
client = OperatorClient(conf, "ex01", "alice")
client.connect()
client.command("enable", **({} if lease == "default" else {"lease_ms": 300}))
print("ready", flush=True)
time.sleep(120)
"""
LEASES = ["300", "default", "claims-300"]


class Relay:
    """A TCP relay on 127.0.0.1 (`port`) to the router at `target_port`, on threads of its
    own; `cut()` black-holes it: every byte either way is read and dropped, every socket
    stays open, so neither end's TCP sees anything but silence."""

    def __init__(self, target_port: int):
        self.target = ("127.0.0.1", target_port)
        self.listener = socket.create_server(("127.0.0.1", 0))
        self.port = self.listener.getsockname()[1]
        self._cut = threading.Event()
        self._stop = threading.Event()
        self._sockets: list[socket.socket] = [self.listener]
        self._threads = [threading.Thread(target=self._accept, name="relay-accept")]
        self._lock = threading.Lock()
        self.dropped_bytes = 0

    def __enter__(self) -> "Relay":
        self._threads[0].start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        for t in list(self._threads):
            t.join(5.0)
        for sock in self._sockets:
            sock.close()

    def cut(self) -> None:
        self._cut.set()

    def _accept(self) -> None:
        while not self._stop.is_set():
            if not select.select([self.listener], [], [], 0.05)[0]:
                continue
            conn, _ = self.listener.accept()
            upstream = socket.create_connection(self.target)
            with self._lock:
                self._sockets += [conn, upstream]
                for src, dst in ((conn, upstream), (upstream, conn)):
                    t = threading.Thread(target=self._pump, args=(src, dst), name="relay-pump")
                    self._threads.append(t)
                    t.start()

    def _pump(self, src: socket.socket, dst: socket.socket) -> None:
        while not self._stop.is_set():
            if not select.select([src], [], [], 0.05)[0]:
                continue
            try:
                data = src.recv(65536)
            except OSError:
                return
            if not data:
                return  # closed by its end (before a cut: the test ends)
            if self._cut.is_set():
                self.dropped_bytes += len(data)
                continue
            try:
                dst.sendall(data)
            except OSError:
                return


def hold_after(op: ZenohOperator, act: Callable[[], None], limit_s: float = 5.0) -> float:
    """Seconds from `act()` (a signal, a cut) to the first commands() asking for HOLD."""
    t0 = time.monotonic()
    act()
    while time.monotonic() - t0 < limit_s:
        c = op.commands(None, time.monotonic())
        if c.hold and not c.deadman:
            return time.monotonic() - t0
        time.sleep(0.001)
    return float("inf")


def run_operator(endpoint: str, tmp_path, lease: str = "300") -> Child:
    """The operator process (`lease`: see OPERATOR), once it is connected and in control;
    stopped with SIGKILL (which ends it stopped or not)."""
    proc = Child("operator", [sys.executable, "-c", OPERATOR, endpoint, lease], tmp_path / "operator.log",
                 stdout=subprocess.PIPE, stop_signal=signal.SIGKILL)
    line = proc.ready_line(60.0)
    if line != "ready":
        proc.stop()
        raise AssertionError(f"operator did not start: {line!r}; {proc.tail(40)}")
    return proc


@pytest.fixture
def embedded(settings):
    port = free_port()
    op = ZenohOperator(settings, session_config("router", listen=[f"tcp/127.0.0.1:{port}"]))
    op.start()
    try:
        yield op, f"tcp/127.0.0.1:{port}"
    finally:
        op.close()


@pytest.fixture
def behind_router(settings):
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    router = zenoh.open(session_config("router", listen=[endpoint], lease_ms=300))
    op = ZenohOperator(settings, session_config("client", connect=[endpoint], lease_ms=300))
    try:
        op.start()
        yield op, endpoint
    finally:
        op.close()
        router.close()


def assert_held(op: ZenohOperator, latency_s: float, what: str) -> None:
    print(f"\n{what}: HOLD requested {1e3 * latency_s:.0f} ms after it")
    assert latency_s < schema.DEADMAN_BUDGET_S, f"{what}: HOLD after {latency_s:.3f} s"
    status = op.status()
    assert status["hold"] and status["deadman"]["lost"] and "deadman" in status["hold_reason"]


def in_control(op: ZenohOperator) -> None:
    assert op.status()["controller"] == "alice"
    before = op.commands(None, time.monotonic())
    assert before.enable and before.deadman and not before.hold


@pytest.mark.safety
@pytest.mark.parametrize("arrangement", ["embedded", "behind_router"])
@pytest.mark.parametrize("lease", LEASES, ids=[f"lease-{x}" for x in LEASES])
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGSTOP], ids=["kill-9", "sigstop"])
def test_operator_gone_asks_for_hold_within_half_a_second(request, arrangement, lease, sig, tmp_path):
    op, endpoint = request.getfixturevalue(arrangement)
    proc = run_operator(endpoint, tmp_path, lease)
    try:
        in_control(op)
        latency_s = hold_after(op, lambda: os.kill(proc.pid, sig))
        assert_held(op, latency_s, f"{arrangement} lease {lease} {signal.Signals(sig).name}")
    finally:
        proc.stop(10.0)
    # The hold stays when the token is gone for good: nothing resumes by itself.
    time.sleep(0.2)
    assert op.commands(None, time.monotonic()).hold


@pytest.mark.safety
@pytest.mark.parametrize("arrangement", ["embedded", "behind_router"])
@pytest.mark.parametrize("lease", ["300", "default"], ids=["lease-300", "lease-default"])
def test_a_cut_link_asks_for_hold_within_half_a_second(request, arrangement, lease, tmp_path):
    op, endpoint = request.getfixturevalue(arrangement)
    with Relay(int(endpoint.rsplit(":", 1)[1])) as relay:
        proc = run_operator(f"tcp/127.0.0.1:{relay.port}", tmp_path, lease)
        try:
            in_control(op)
            latency_s = hold_after(op, relay.cut)
            assert_held(op, latency_s, f"{arrangement} lease {lease} link cut")
            time.sleep(0.3)
            assert relay.dropped_bytes > 0, "the operator kept sending into the cut link"
            assert op.commands(None, time.monotonic()).hold
        finally:
            proc.stop(10.0)
