"""Operators bound to their login, and recovery once the controller has gone, on the shipped
config/zenoh-acl.json5 site router (user/password + ACL) with machine ex01 its client, as
tests/integration/test_operator_zenoh.py's `site`: an operator cannot command, declare a
session or beat under another operator's id; a second session of the controller does not
keep the deadman; an e-stop or a fault latched when the controller's session dies is cleared
by another operator with `reset` then `enable` (the real control tick, in lockstep); after
an e-stop and a reset the work cycle's pattern is gone from telemetry.

Every session connects on tcp/127.0.0.1 on a free port, multicast scouting off, and is
closed by its fixture."""

from __future__ import annotations

import contextlib
import json
import threading
import time

import pytest

from daemon.lockstep import run_lockstep
from daemon.operator import schema
from daemon.operator.client import E_NO_REPLY
from daemon.operator.schema import CommandError
from daemon.operator.server import ZenohOperator
from daemon.operator.session import session_config
from daemon.operator.work import select_pattern_args, set_truck_args
from daemon.safety.lifecycle import Lifecycle
from sim import settings as sim_config
from tests.integration.test_operator_cycle import DemoJob, Lockstep, ground, wait_for  # noqa: F401 (ground: a fixture)
from tests.integration.test_operator_zenoh import START, acl_router, clients, tick_result  # noqa: F401 (clients: a fixture)

PASSWORDS = {"alice": "change-me-alice", "carol": "change-me-carol"}


@contextlib.contextmanager
def site_router(settings, tmp_path, **parts):
    """The shipped ACL router on a free loopback port and machine ex01 (`parts`: its
    ZenohOperator keyword arguments, e.g. a work cycle) as its client: (endpoint, machine)."""
    router, endpoint = acl_router(tmp_path)
    machine = None
    try:
        machine = ZenohOperator(settings, session_config("client", connect=[endpoint], user="machine-ex01",
                                                         password="change-me-ex01"), **parts)
        machine.start()
        yield endpoint, machine
    finally:
        if machine is not None:
            machine.close()
        router.close()


@pytest.fixture
def site(settings, tmp_path):
    with site_router(settings, tmp_path) as (endpoint, machine):
        machine.commands(tick_result(), 0.0)
        yield endpoint, machine


@pytest.fixture
def login(clients):
    """An operator client of ex01 logged in as `operator_id` (its own password)."""

    def make(endpoint: str, operator_id: str, connect: bool = True):
        return clients(endpoint, operator_id, connect=connect, user=operator_id, password=PASSWORDS[operator_id])

    return make


def refused(client, verb: str, **args) -> CommandError:
    with pytest.raises(CommandError) as exc:
        client.command(verb, **args)
    return exc.value


def wait_deadman_lost(machine, timeout_s: float = 3.0) -> dict:
    return wait_for(lambda: (s := machine.status())["deadman"]["lost"] and s, timeout_s, "the deadman lost")


# ----------------------------------------------------------------------------------------
# (a) One's own id only


@pytest.mark.safety
def test_an_operator_cannot_command_under_another_operators_id(site, login):
    endpoint, machine = site
    alice = login(endpoint, "alice")
    before = machine.status()
    for verb in ("enable", "estop", "reset"):
        replies = list(alice.session.get(f"backhoe/ex01/op/carol/cmd/{verb}", payload=json.dumps({"v": 1}), timeout=1.5))
        assert replies == [], f"cmd/{verb} on carol's key reached the machine: {replies}"
    with pytest.raises(CommandError) as exc:
        alice._get("backhoe/ex01/op/carol/cmd/enable", json.dumps({"v": 1, "operator": "carol"}), 1.5)
    assert exc.value.code == E_NO_REPLY  # dropped by the router's ACL
    assert machine.status() == before
    assert before["controller"] is None and not before["estop"] and before["commands_accepted"] == 0

    # On her own key, the payload cannot name another operator.
    replies = list(alice.session.get("backhoe/ex01/op/alice/cmd/enable", payload=json.dumps({"v": 1, "operator": "carol"}),
                                     timeout=5.0))
    assert len(replies) == 1 and replies[0].err is not None
    err = json.loads(replies[0].err.payload.to_bytes())["error"]
    assert err["code"] == schema.E_INVALID and '"operator"' in err["message"] and "carol" in err["message"], err
    assert machine.status()["controller"] is None and machine.status()["commands_accepted"] == 0


@pytest.mark.safety
def test_an_operator_cannot_hold_a_session_under_another_operators_id(site, login):
    endpoint, machine = site
    alice = login(endpoint, "alice")
    token = alice.session.liveliness().declare_token("backhoe/ex01/op/carol/session/x")
    publisher = alice.session.declare_publisher("backhoe/ex01/op/carol/heartbeat/x")
    try:
        for seq in range(15):  # 1.5 s of heartbeats as carol
            publisher.put(json.dumps({"v": 1, "seq": seq}))
            time.sleep(0.1)
            assert "carol" not in machine.status()["sessions"]
        assert not machine.presence.has_token("carol", "x") and machine.presence.beat_age_s("carol", "x") == float("inf")
    finally:
        publisher.undeclare()
        token.undeclare()
    # The same from carol's own login is seen: the check above can see one.
    carol = login(endpoint, "carol")
    assert machine.status()["sessions"]["carol"] == [carol.session_id]


# ----------------------------------------------------------------------------------------
# (b) The controlling session holds the deadman


@pytest.mark.safety
def test_a_second_session_of_the_controller_does_not_keep_the_deadman(site, login):
    endpoint, machine = site
    a = login(endpoint, "alice")
    a.command("enable")
    a.command("select_pattern", mode="trench", start=START)
    a.command("start")
    b = login(endpoint, "alice")
    assert sorted(machine.status()["sessions"]["alice"]) == sorted([a.session_id, b.session_id])
    assert b.command("set_unload_speed", speed_pct=70)["ok"], "any live session of the controller sends its verbs"
    assert machine.status()["deadman"]["session"] == a.session_id
    c = machine.commands(tick_result(), 1.0)
    assert c.enable and c.deadman and not c.hold

    a.close()
    status = wait_deadman_lost(machine)
    assert b.session_id in status["sessions"]["alice"], "session B lives on"
    c = machine.commands(tick_result(), 2.0)
    assert c.hold and not c.deadman and c.run == "paused"

    reply = b.command("enable")  # rebinds control to B
    assert reply["state"]["deadman"]["session"] == b.session_id and not reply["state"]["deadman"]["lost"]
    assert machine.commands(tick_result(), 3.0).hold, "paused after the deadman until resume"
    assert b.command("resume")["state"]["run"] == "running"
    c = machine.commands(tick_result(), 3.1)
    assert not c.hold and c.deadman and c.resume
    assert b.command("reset")["ok"]
    assert machine.status()["controller"] is None


# ----------------------------------------------------------------------------------------
# (c, d) Recovery by another operator once the controller's session has gone


class RealTick:
    """The real controller and plant in lockstep on a thread, `machine` their operator."""

    def __init__(self, settings, machine):
        self.settings, self.machine = settings, machine
        self.controller = None
        self.error: BaseException | None = None
        self._halt = threading.Event()
        self.thread = threading.Thread(target=self._run, name="lockstep")

    def _run(self) -> None:
        def on_step(t_s, controller, sim):
            self.controller = controller

        try:
            run_lockstep(self.settings, sim_config.load_file(), self.machine, 3600.0,
                         until=lambda _: self._halt.is_set(), on_step=on_step)
        except BaseException as exc:  # reported by the test, not lost on the thread
            self.error = exc

    def lifecycle(self) -> Lifecycle | None:
        if self.error is not None:
            raise self.error
        return None if self.controller is None else self.controller.tick_fn.lifecycle

    def wait(self, lifecycle: Lifecycle, timeout_s: float = 20.0) -> None:
        wait_for(lambda: self.lifecycle() is lifecycle, timeout_s, lifecycle.value)

    def __enter__(self) -> "RealTick":
        self.thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._halt.set()
        self.thread.join(30.0)


@pytest.mark.safety
def test_another_operator_clears_an_estop_once_the_controller_has_gone(settings, site, login):
    endpoint, machine = site
    alice, carol = login(endpoint, "alice"), login(endpoint, "carol")
    with RealTick(settings, machine) as tick:
        tick.wait(Lifecycle.INACTIVE)
        alice.command("enable")
        tick.wait(Lifecycle.READY)
        alice.command("estop", reason="test")
        tick.wait(Lifecycle.ESTOP)
        err = refused(carol, "reset")
        assert err.code == schema.E_NOT_CONTROLLER, "while the controller's session is live, reset is the controller's"
        assert refused(carol, "enable", takeover=True).code == schema.E_STATE

        alice.close()  # the controller's session dies with the e-stop latched
        wait_deadman_lost(machine)
        assert refused(carol, "enable", takeover=True).code == schema.E_STATE, "enable is refused while latched"
        reply = carol.command("reset")  # the documented steps: reset, then enable
        assert "control of alice released" in reply["note"] and reply["state"]["controller"] is None
        tick.wait(Lifecycle.INACTIVE)
        assert carol.command("enable")["state"]["controller"] == "carol"
        tick.wait(Lifecycle.READY)
        assert all(f == 0.0 for f in tick.controller.last.flow_pct.values()), "READY: still Blocked"
        status = machine.status()
        assert not status["estop"] and status["controller"] == "carol" and not status["deadman"]["lost"]


@pytest.mark.safety
def test_another_operator_resets_a_fault_once_the_controller_has_gone(site, login):
    endpoint, machine = site
    alice, carol = login(endpoint, "alice"), login(endpoint, "carol")
    alice.command("enable")
    machine.commands(tick_result(Lifecycle.FAULT), 1.0)  # a fault latched while alice controls
    assert refused(carol, "reset").code == schema.E_NOT_CONTROLLER
    assert refused(carol, "enable", takeover=True).code == schema.E_STATE
    alice.close()
    wait_deadman_lost(machine)
    assert carol.command("reset")["ok"]
    assert machine.commands(tick_result(Lifecycle.FAULT), 1.1).reset
    machine.commands(tick_result(Lifecycle.INACTIVE), 1.2)  # the tick took the reset
    assert carol.command("enable")["state"]["controller"] == "carol"
    assert machine.commands(tick_result(), 1.3).enable


# ----------------------------------------------------------------------------------------
# (e) No stale intent after an e-stop and a reset


def test_no_pattern_in_telemetry_after_estop_and_reset_with_a_work_cycle(settings, ground, tmp_path, login):
    demo = DemoJob(settings, ground)
    try:
        with site_router(settings, tmp_path, cycle=demo.cycle, queries=demo.queries) as (endpoint, machine):
            run = Lockstep(settings, demo, machine)
            run.start()
            try:
                alice = login(endpoint, "alice")
                states: list[dict] = []
                alice.subscribe("state", states.append)
                alice.command("enable")
                wait_for(lambda: states and states[-1]["lifecycle"] == "READY" and (states[-1]["machine_pose"] or {}).get("x_m")
                         is not None, 20.0, "READY with the machine's position " + repr(states[-1:] and {k: states[-1][k] for k in ("lifecycle", "operator", "alarm")}))
                alice.command("set_truck", **set_truck_args(demo.job_file.truck))
                reply = alice.command("select_pattern", **select_pattern_args(demo.job_file.job))
                assert reply["state"]["intent"]["pattern"] is not None
                wait_for(lambda: states[-1]["intent"]["pattern"] is not None, 5.0, "the pattern in telemetry")
                assert alice.command("estop")["state"]["intent"]["pattern"] is None
                wait_for(lambda: states[-1]["lifecycle"] == "ESTOP", 5.0, "ESTOP")
                alice.command("reset")
                wait_for(lambda: states[-1]["lifecycle"] == "INACTIVE", 5.0, "INACTIVE after the reset")
                n = len(states)
                wait_for(lambda: len(states) > n + 2, 5.0, "telemetry after the reset")
                assert all(s["intent"]["pattern"] is None for s in states[n:])
                alice.command("enable")
                err = refused(alice, "start")
                assert err.code == schema.E_STATE and "select_pattern" in err.message, err
                assert machine.status()["intent"]["pattern"] is None and states[-1]["intent"]["pattern"] is None
            finally:
                run.close()
    finally:
        demo.close()
