"""The operator interface over Zenoh, in one process: commands and their replies, validation
(an invalid command changes nothing), control and takeover, telemetry rate, events, and the
security of the shipped configs (user/password, ACL) with two machines on one router.

Every session listens or connects on tcp/127.0.0.1 on a free port, multicast scouting off,
and is closed by its fixture."""

from __future__ import annotations

import json
import math
import threading
import time
from pathlib import Path

import pytest
import zenoh

from daemon.cli._processes import free_port
from daemon.estimation.joint import JointEstimate
from daemon.estimation.pose import PoseEstimate
from daemon.estimation.state import MachineState
from daemon.loop import TickResult
from daemon.operator import schema
from daemon.operator.client import E_NO_REPLY, OperatorClient
from daemon.operator.schema import CommandError
from daemon.operator.server import ZenohOperator
from daemon.operator.session import session_config
from daemon.safety.lifecycle import Lifecycle

CONFIG = Path(__file__).resolve().parents[2] / "config"
START = {"x_m": 105.0, "y_m": 200.0, "h_m": 49.0}  # 5 m ahead of the machine below
AT = (100.0, 200.0, 50.0)


def tick_result(lifecycle: Lifecycle = Lifecycle.INACTIVE, pose: bool = True) -> TickResult:
    joints = {n: JointEstimate(a, 0.0, 1e-4, 0.0) for n, a in (("boom", 0.3), ("arm", -1.5), ("bucket", -1.2), ("swing", 0.0))}
    p = PoseEstimate(*AT, 0.0, 0.01, 0.02, 0.003, "rtk-fixed", True, "", 0.1) if pose else None
    state = MachineState(1.0, joints, 0.0, 0.0, True, p)
    return TickResult(lifecycle, [], {n: 0.0 for n in joints}, {n: j.angle_rad for n, j in joints.items()},
                      {n: j.angle_rad for n, j in joints.items()}, [], None, state)


class FakeTick:
    """Calls `commands()` every 10 ms like the controller, with a lifecycle that follows
    them (enough for the interface; the real tick is tested with the safety supervisor)."""

    def __init__(self, op):
        self.op = op
        self.lifecycle = Lifecycle.INACTIVE
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.run, name="fake-tick")

    def run(self):
        while not self.stop.is_set():
            c = self.op.commands(tick_result(self.lifecycle), time.monotonic())
            if c.estop:
                self.lifecycle = Lifecycle.ESTOP
            elif self.lifecycle is Lifecycle.ESTOP:
                if c.reset:
                    self.lifecycle = Lifecycle.INACTIVE
            elif not c.enable:
                self.lifecycle = Lifecycle.INACTIVE
            elif c.hold:
                self.lifecycle = Lifecycle.HOLD
            else:
                self.lifecycle = Lifecycle.READY
            self.stop.wait(0.01)

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.stop.set()
        self.thread.join(5)


@pytest.fixture
def machine(machine):
    """The shared interface (tests/conftest.py) after a first tick: the machine knows where it stands."""
    machine.commands(tick_result(), 0.0)
    return machine


@pytest.fixture
def clients():
    made: list[OperatorClient] = []

    def make(endpoint: str, operator_id: str | None, machine_id: str = "ex01", connect: bool = True, **conf) -> OperatorClient:
        c = OperatorClient(session_config("client", connect=[endpoint], lease_ms=300, **conf), machine_id, operator_id, timeout_s=5.0)
        made.append(c)
        if connect:
            c.connect()
        return c

    try:
        yield make
    finally:
        for c in reversed(made):
            c.close()


# ----------------------------------------------------------------------------------------
# Commands and replies


def test_enable_replies_with_the_resulting_state(machine, clients):
    alice = clients(machine.endpoint, "alice")
    reply = alice.command("enable")
    assert reply["v"] == 1 and reply["ok"] and reply["verb"] == "enable" and reply["effect"] == "acted_on"
    assert reply["state"]["controller"] == "alice" and reply["state"]["enabled"]
    c = machine.commands(tick_result(), 1.0)
    assert c.enable and c.deadman and not c.hold and c.controller == "alice"

    reply = alice.command("select_pattern", mode="trench", start=START, depth_m=1.5, soil="difficult")
    assert reply["effect"] == "stored"
    assert reply["state"]["intent"]["pattern"]["mode"] == "trench"
    assert reply["state"]["intent"]["depth_m"] == 1.5
    assert machine.commands(tick_result(), 1.0).intent["pattern"]["soil"] == "difficult"

    truck = {"position": {"x_m": 100.0, "y_m": 206.0, "h_m": 50.0}, "heading_rad": 1.57,
             "bed": {"length_m": 5.0, "width_m": 2.3, "height_m": 2.5}}
    assert alice.command("set_truck", **truck)["state"]["intent"]["truck"]["bed"]["width_m"] == 2.3
    assert alice.command("set_unload_speed", speed_pct=60)["state"]["intent"]["unload_speed_pct"] == 60.0
    assert alice.command("set_depth", depth_m=2.0)["state"]["intent"]["depth_m"] == 2.0


BAD = [
    ("enable", b"not json", schema.E_INVALID),
    ("enable", b"[1, 2]", schema.E_INVALID),
    ("enable", b'{"operator": "alice"}', schema.E_VERSION),
    ("enable", b'{"v": 2, "operator": "alice"}', schema.E_VERSION),
    ("enable", b"", schema.E_VERSION),
    ("enable", b'{"v": 1, "operator": "al/ice"}', schema.E_INVALID),
    ("enable", b'{"v": 1, "operator": "alice", "takeover": "yes"}', schema.E_INVALID),
    ("enable", b'{"v": 1, "operator": "alice", "lease_ms": 10000}', schema.E_INVALID),
    ("select_pattern", b'{"v": 1, "operator": "alice", "mode": "sideways", "start": {"x_m": 105, "y_m": 200, "h_m": 49}}', schema.E_INVALID),
    ("select_pattern", b'{"v": 1, "operator": "alice", "mode": "trench"}', schema.E_INVALID),
    ("select_pattern", b'{"v": 1, "operator": "alice", "mode": "trench", "start": {"x_m": 105, "h_m": 49}}', schema.E_INVALID),
    ("select_pattern", b'{"v": 1, "operator": "alice", "mode": "trench", "start": {"x_m": 105, "y_m": 200}, "advance": 1}', schema.E_INVALID),
    ("select_pattern", b'{"v": 1, "operator": "alice", "mode": "trench", "start": {"x_m": 105, "y_m": 200, "h_m": 49}, "soil": "mud"}', schema.E_INVALID),
    ("select_pattern", b'{"v": 1, "operator": "alice", "mode": "trench", "start": {"x_m": 105, "y_m": 200, "h_m": 49}, "depth_m": 40}', schema.E_INVALID),
    ("select_pattern", b'{"v": 1, "operator": "alice", "mode": "trench", "start": {"x_m": 105, "y_m": 200, "h_m": 49}, "tip_angle_rad": 3}', schema.E_INVALID),
    ("select_pattern", b'{"v": 1, "operator": "alice", "mode": "floor", "start": {"x_m": 130, "y_m": 200, "h_m": 49}}', schema.E_UNREACHABLE),
    ("select_pattern", b'{"v": 1, "operator": "alice", "mode": "floor", "start": {"x_m": 100.5, "y_m": 200, "h_m": 49}}', schema.E_UNREACHABLE),
    ("set_depth", b'{"v": 1, "operator": "alice", "depth_m": -1}', schema.E_INVALID),
    ("set_depth", b'{"v": 1, "operator": "alice", "depth_m": true}', schema.E_INVALID),
    ("set_depth", b'{"v": 1, "operator": "alice", "depth_m": 1, "extra": 1}', schema.E_INVALID),
    ("set_unload_speed", b'{"v": 1, "operator": "alice", "speed_pct": 5}', schema.E_INVALID),
    ("set_truck", b'{"v": 1, "operator": "alice", "position": {"x_m": 100, "y_m": 206, "h_m": 50}, "heading_rad": 0, "bed": {"length_m": 50, "width_m": 2, "height_m": 2}}', schema.E_INVALID),
    ("set_truck", b'{"v": 1, "operator": "alice", "position": {"x_m": 100, "y_m": 260, "h_m": 50}, "heading_rad": 0, "bed": {"length_m": 5, "width_m": 2, "height_m": 2}}', schema.E_UNREACHABLE),
    ("set_truck", b'{"v": 1, "operator": "alice", "position": {"x_m": 100, "y_m": 206, "h_m": 50}, "heading_rad": 0, "bed": {"length_m": 5, "width_m": 2, "height_m": 2, "side_height_m": 4}}', schema.E_INVALID),
    ("end_pass", b'{"v": 1, "operator": "alice"}', schema.E_STATE),  # no work cycle in this daemon
    ("start", b'{"v": 1, "operator": "alice"}', schema.E_STATE),  # no pattern selected
    ("resume", b'{"v": 1, "operator": "alice"}', schema.E_STATE),
    ("dig_faster", b'{"v": 1, "operator": "alice"}', schema.E_UNKNOWN_VERB),
]


@pytest.mark.parametrize("verb,payload,code", BAD, ids=[f"{v}-{c}-{i}" for i, (v, _, c) in enumerate(BAD)])
def test_an_invalid_command_changes_nothing(machine, clients, verb, payload, code):
    alice = clients(machine.endpoint, "alice")
    alice.command("enable")
    before = machine.status()
    tick_before = machine.commands(tick_result(), 1.0)
    replies = list(alice.session.get(f"backhoe/ex01/op/alice/cmd/{verb}", payload=payload, timeout=5.0))
    assert len(replies) == 1 and replies[0].err is not None, "an error is a reply_err"
    body = json.loads(replies[0].err.payload.to_bytes())
    assert body["v"] == 1 and body["ok"] is False
    assert body["error"]["code"] == code, body
    assert body["error"]["message"]
    assert machine.status() == before
    after = machine.commands(tick_result(), 1.0)
    assert (after.enable, after.hold, after.run, after.intent) == (tick_before.enable, tick_before.hold, tick_before.run, tick_before.intent)


def test_queries(machine, clients):
    viewer = clients(machine.endpoint, None)
    config = viewer.query("config")["data"]
    assert config["machine_id"] == "ex01" and config["modes"] == list(schema.MODES)
    assert math.isclose(config["limits"]["max_reach_m"], 9.88, abs_tol=0.05)
    assert set(config["soil_classes"]) == {"easy", "relatively-easy", "slightly-difficult", "difficult"}
    status = viewer.query("status")["data"]
    assert status["enabled"] is False and status["lifecycle"] == "INACTIVE"
    assert "select_pattern" in status["stored_only"] and "estop" in status["acted_on"]
    for name in ("design", "terrain", "records"):
        with pytest.raises(CommandError) as exc:
            viewer.query(name)
        assert exc.value.code == schema.E_NOT_AVAILABLE
    with pytest.raises(CommandError) as exc:
        viewer.query("weather")
    assert exc.value.code == schema.E_UNKNOWN_QUERY


def test_work_intent_pause_resume_stop_estop_reset(machine, clients):
    alice = clients(machine.endpoint, "alice")
    alice.command("enable")
    alice.command("select_pattern", mode="downward", start=START)
    assert alice.command("start")["state"]["run"] == "running"
    with pytest.raises(CommandError) as exc:
        alice.command("select_pattern", mode="upward", start=START)
    assert exc.value.code == schema.E_STATE
    alice.command("set_depth", depth_m=0.8)  # the seed's fine-tuning, while it digs
    assert alice.command("pause")["state"]["hold"]
    c = machine.commands(tick_result(), 1.0)
    assert c.hold and c.enable and c.run == "paused"
    assert alice.command("resume")["state"]["run"] == "running"
    c = machine.commands(tick_result(), 1.0)
    assert not c.hold and c.resume
    assert alice.command("stop")["state"]["run"] == "idle"

    reply = alice.command("estop", reason="test")
    assert reply["state"]["estop"]
    c = machine.commands(tick_result(), 1.0)
    assert c.estop and not c.enable
    for verb in ("enable", "start"):
        with pytest.raises(CommandError) as exc:
            alice.command(verb)
        assert exc.value.code == schema.E_STATE
    alice.command("reset")
    c = machine.commands(tick_result(Lifecycle.ESTOP), 1.0)
    assert c.reset and not c.estop and not c.enable
    machine.commands(tick_result(Lifecycle.INACTIVE), 1.1)  # the tick took the reset
    alice.command("enable")
    assert machine.commands(tick_result(), 1.0).enable


def test_one_controller_others_watch_takeover_explicit(machine, clients):
    alice, bob = clients(machine.endpoint, "alice"), clients(machine.endpoint, "bob")
    alice.command("enable")
    alice.command("select_pattern", mode="trench", start=START)
    alice.command("start")
    for verb, args in (("enable", {}), ("set_depth", {"depth_m": 1.0}), ("pause", {}), ("disable", {})):
        with pytest.raises(CommandError) as exc:
            bob.command(verb, **args)
        assert exc.value.code == schema.E_NOT_CONTROLLER, verb
    assert machine.status()["controller"] == "alice" and machine.status()["run"] == "running"

    reply = bob.command("enable", takeover=True)
    assert reply["state"]["controller"] == "bob" and "took control from alice" in reply["note"]
    c = machine.commands(tick_result(), 1.0)
    assert c.hold and c.run == "paused", "a takeover while running holds until the new operator resumes"
    with pytest.raises(CommandError) as exc:
        alice.command("resume")
    assert exc.value.code == schema.E_NOT_CONTROLLER
    bob.command("resume")
    assert machine.status()["run"] == "running"
    # The e-stop is anyone's.
    assert alice.command("estop")["state"]["estop"]


def test_a_fault_latched_before_anyone_enabled_can_be_reset(machine, clients):
    alice, bob = clients(machine.endpoint, "alice"), clients(machine.endpoint, "bob")
    machine.commands(tick_result(Lifecycle.FAULT), 1.0)  # e.g. a sensor fault at start
    with pytest.raises(CommandError) as exc:
        alice.command("enable")
    assert exc.value.code == schema.E_STATE  # enable is refused while latched ...
    assert alice.command("reset")["ok"]  # ... so nobody in control: any operator may reset
    assert machine.commands(tick_result(Lifecycle.FAULT), 1.1).reset
    machine.commands(tick_result(Lifecycle.INACTIVE), 1.2)
    alice.command("enable")
    with pytest.raises(CommandError) as exc:
        bob.command("reset")  # with a controller, reset is the controller's
    assert exc.value.code == schema.E_NOT_CONTROLLER


def test_a_command_without_a_deadman_token_is_refused(machine, clients):
    ghost = clients(machine.endpoint, None)
    ghost.operator_id = "ghost"  # commands as "ghost" but holds no token
    with pytest.raises(CommandError) as exc:
        ghost.command("enable")
    assert exc.value.code == schema.E_NO_DEADMAN
    assert machine.status()["controller"] is None


def test_telemetry_20_hz_and_events(machine, clients):
    states, events = [], []
    viewer = clients(machine.endpoint, None)
    viewer.subscribe("state", states.append)
    viewer.subscribe("events", events.append)
    alice = clients(machine.endpoint, "alice")
    with FakeTick(machine):
        time.sleep(0.3)
        n0, t0 = len(states), time.monotonic()
        alice.command("enable")
        time.sleep(2.0)
        rate = (len(states) - n0) / (time.monotonic() - t0)
    assert 17.0 <= rate <= 23.0, f"telemetry at {rate:.1f} Hz"
    last = states[-1]
    assert last["v"] == 1 and last["machine"] == "ex01" and last["lifecycle"] == "READY"
    assert set(last["joints"]) == {"boom", "arm", "bucket", "swing"}
    assert last["tip_body"]["x_m"] > 0 and last["tip_site"] is not None and last["gnss"]["fix"] == "rtk-fixed"
    seqs = [s["seq"] for s in states]
    assert seqs == sorted(seqs)
    kinds = [(e["kind"], e.get("to")) for e in events]
    assert ("lifecycle", "READY") in kinds and ("command", None) in kinds


# ----------------------------------------------------------------------------------------
# Security and fleet: the shipped ACL config on a site router, two machines as its clients


def acl_router(tmp_path) -> tuple[zenoh.Session, str]:
    """The shipped config/zenoh-acl.json5 router (user/password + ACL) on a free loopback
    port, with the shipped example's credentials: (session, endpoint)."""
    port = free_port()
    cred = tmp_path / "credentials.txt"
    cred.write_text((CONFIG / "zenoh-credentials.example.txt").read_text())
    cred.chmod(0o600)
    conf = session_config("router", listen=[f"tcp/127.0.0.1:{port}"], config_file=CONFIG / "zenoh-acl.json5")
    conf.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(cred)))
    return zenoh.open(conf), f"tcp/127.0.0.1:{port}"


@pytest.fixture
def site(settings, tmp_path):
    """The `acl_router` with machines ex01 and ex02 as clients of it."""
    router, endpoint = acl_router(tmp_path)
    machines = {}
    try:
        for mid in ("ex01", "ex02"):
            m = ZenohOperator(settings, session_config("client", connect=[endpoint], user=f"machine-{mid}", password=f"change-me-{mid}"), machine_id=mid)
            m.start()
            m.commands(tick_result(), 0.0)
            machines[mid] = m
        yield endpoint, machines
    finally:
        for m in machines.values():
            m.close()
        router.close()


def test_wrong_password_is_refused(site, clients):
    endpoint, _ = site
    with pytest.raises(Exception) as exc:
        clients(endpoint, "alice", user="alice", password="wrong")
    assert "cannot open the session" in str(exc.value)
    with pytest.raises(Exception):
        clients(endpoint, "alice")  # no credentials at all


def test_a_viewers_command_is_denied(site, clients):
    endpoint, machines = site
    viewer = clients(endpoint, None, user="viewer", password="change-me-viewer")
    got = []
    viewer.subscribe("state", got.append)
    assert viewer.query("status")["data"]["machine"] == "ex01"  # read-only queries are allowed
    viewer.operator_id = "viewer"
    for verb in ("enable", "estop"):
        with pytest.raises(CommandError) as exc:
            viewer.command(verb, timeout_s=1.5)
        assert exc.value.code == E_NO_REPLY  # dropped by the router: never reached the machine
    status = machines["ex01"].status()
    assert status["controller"] is None and not status["estop"] and status["commands_accepted"] == 0
    deadline = time.monotonic() + 5
    while not got and time.monotonic() < deadline:
        time.sleep(0.05)
    assert got and got[-1]["machine"] == "ex01", "a viewer reads telemetry"


def test_an_operator_of_machine_a_cannot_command_machine_b(site, clients):
    endpoint, machines = site
    alice_a = clients(endpoint, "alice", "ex01", user="alice", password="change-me-alice")
    assert alice_a.command("enable")["ok"]
    alice_b = clients(endpoint, "alice", "ex02", connect=False, user="alice", password="change-me-alice")
    alice_b.connect(wait_seen=False)
    for verb in ("enable", "estop"):
        with pytest.raises(CommandError) as exc:
            alice_b.command(verb, timeout_s=1.5)
        assert exc.value.code == E_NO_REPLY
    status = machines["ex02"].status()
    assert status["controller"] is None and status["operators"] == [] and not status["estop"]


def test_two_machines_two_operators_no_cross_talk(site, clients):
    endpoint, machines = site
    alice = clients(endpoint, "alice", "ex01", user="alice", password="change-me-alice")
    bob = clients(endpoint, "bob", "ex02", user="bob", password="change-me-bob")
    states = {"ex01": [], "ex02": []}
    alice.subscribe("state", states["ex01"].append)
    bob.subscribe("state", states["ex02"].append)
    alice.command("enable")
    bob.command("enable")
    alice.command("select_pattern", mode="trench", start=START)
    bob.command("set_unload_speed", speed_pct=40)
    alice.command("estop")
    a, b = machines["ex01"].status(), machines["ex02"].status()
    assert (a["controller"], a["operators"], a["estop"]) == ("alice", ["alice"], True)
    assert (b["controller"], b["operators"], b["estop"], b["enabled"]) == ("bob", ["bob"], False, True)
    assert a["intent"]["unload_speed_pct"] == 100.0 and b["intent"]["pattern"] is None
    time.sleep(0.5)
    assert states["ex01"] and states["ex02"]
    assert {s["machine"] for s in states["ex01"]} == {"ex01"}
    assert {s["machine"] for s in states["ex02"]} == {"ex02"}
    # Bob's machine does not notice Alice going.
    alice.close()
    time.sleep(0.6)
    assert machines["ex01"].commands(tick_result(), 2.0).hold
    assert not machines["ex02"].commands(tick_result(), 2.0).hold
