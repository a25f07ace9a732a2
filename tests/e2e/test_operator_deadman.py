"""The deadman end to end: the controlling operator is a separate process (the real
`OperatorClient`, 300 ms lease); it is killed (SIGKILL) or frozen (SIGSTOP), and the
machine's interface must ask for HOLD within 0.5 s. Measured from the signal to the first
`commands()` (polled every millisecond, as the 10 ms tick would see it, only finer) that
returns hold with the deadman lost. Both arrangements: the daemon embedding the router (the
demo default) and the daemon as a client of a site router."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest
import zenoh

from daemon.cli._processes import Child, free_port
from daemon.operator import schema
from daemon.operator.server import ZenohOperator
from daemon.operator.session import session_config

OPERATOR = r"""
import sys, time
from daemon.operator.client import OperatorClient
from daemon.operator.session import session_config
client = OperatorClient(session_config("client", connect=[sys.argv[1]], lease_ms=300), "ex01", "alice")
client.connect()
client.command("enable", lease_ms=300)
print("ready", flush=True)
time.sleep(120)
"""


def hold_after(op: ZenohOperator, proc: Child, sig: int, limit_s: float = 5.0) -> float:
    """Seconds from sending `sig` to the first commands() asking for HOLD."""
    t0 = time.monotonic()
    os.kill(proc.pid, sig)
    while time.monotonic() - t0 < limit_s:
        c = op.commands(None, time.monotonic())
        if c.hold and not c.deadman:
            return time.monotonic() - t0
        time.sleep(0.001)
    return float("inf")


def run_operator(endpoint: str, tmp_path) -> Child:
    """The operator process, once it is connected and in control; stopped with SIGKILL
    (which ends it stopped or not)."""
    proc = Child("operator", [sys.executable, "-c", OPERATOR, endpoint], tmp_path / "operator.log", stdout=subprocess.PIPE,
                 stop_signal=signal.SIGKILL)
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


@pytest.mark.safety
@pytest.mark.parametrize("arrangement", ["embedded", "behind_router"])
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGSTOP], ids=["kill-9", "sigstop"])
def test_operator_gone_asks_for_hold_within_half_a_second(request, arrangement, sig, tmp_path):
    op, endpoint = request.getfixturevalue(arrangement)
    proc = run_operator(endpoint, tmp_path)
    try:
        assert op.status()["controller"] == "alice"
        before = op.commands(None, time.monotonic())
        assert before.enable and before.deadman and not before.hold
        latency_s = hold_after(op, proc, sig)
        print(f"\n{arrangement} {signal.Signals(sig).name}: HOLD requested {1e3 * latency_s:.0f} ms after the signal")
        assert latency_s < schema.DEADMAN_BUDGET_S, f"HOLD after {latency_s:.3f} s"
        status = op.status()
        assert status["hold"] and status["deadman"]["lost"] and "deadman" in status["hold_reason"]
    finally:
        proc.stop(10.0)
    # The hold stays when the token is gone for good: nothing resumes by itself.
    time.sleep(0.2)
    assert op.commands(None, time.monotonic()).hold
