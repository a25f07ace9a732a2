"""The Zenoh operator interface driving the real control tick (lockstep plant): enable makes
the machine READY, the controlling operator's disappearance holds it, an e-stop latches."""

from __future__ import annotations

import pytest

from daemon.lockstep import run_lockstep
from daemon.operator.client import OperatorClient
from daemon.operator.session import session_config
from daemon.safety.lifecycle import Lifecycle


@pytest.fixture
def machine_and_operator(settings, machine):
    client = OperatorClient(session_config(mode="client", connect=[machine.endpoint], lease_ms=300), settings.machine.id, "alice")
    try:
        client.connect()
        yield machine, client
    finally:
        client.close()


def test_enable_over_zenoh_makes_the_real_tick_ready(settings, sim_settings, machine_and_operator):
    op, client = machine_and_operator
    result = run_lockstep(settings, sim_settings, op, 1.0)
    assert result.controller.tick_fn.lifecycle is Lifecycle.INACTIVE  # nothing moves unasked
    assert client.command("enable")["ok"]
    result = run_lockstep(settings, sim_settings, op, 1.5)
    assert result.controller.tick_fn.lifecycle is Lifecycle.READY
    assert all(f == 0.0 for f in result.controller.last.flow_pct.values())  # READY: still Blocked


@pytest.mark.safety
def test_operator_estop_over_zenoh_latches_the_real_tick(settings, sim_settings, machine_and_operator):
    op, client = machine_and_operator
    assert client.command("enable")["ok"]
    assert client.command("estop")["ok"]
    result = run_lockstep(settings, sim_settings, op, 1.5)
    assert result.controller.tick_fn.lifecycle is Lifecycle.ESTOP
    assert any(a.code == "ESTOP_OPERATOR" for a in result.controller.last.alarms)
    assert all(v == 0.0 for v in result.sim.valve_outputs().values())
