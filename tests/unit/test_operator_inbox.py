"""The operator inbox on an injected clock, without Zenoh: the deadman it times itself (a
session's heartbeat and token), the session `enable` binds control to, the operator id of the
key, the legacy key, the rate limit and the bound on waiting job verbs, the latches handed to
the sink and restored after a restart, the bounded presence table and the refusal log."""

from __future__ import annotations

import json
import logging
import threading
import time

import pytest

from daemon.loop import TickResult
from daemon.operator import schema
from daemon.operator.guard import COMMAND_BURST
from daemon.operator.inbox import MAX_PENDING, STALL_GRACE_S, OperatorInbox, latch_record
from daemon.operator.presence import HEARTBEAT_PERIOD_S, MAX_SESSIONS
from daemon.operator.schema import Limits
from daemon.safety.lifecycle import Lifecycle


class Clock:
    """The inbox's monotonic clock, stepped by the test."""

    def __init__(self, t_s: float = 100.0):
        self.t_s = t_s

    def __call__(self) -> float:
        return self.t_s

    def step(self, dt_s: float) -> None:
        self.t_s += dt_s


@pytest.fixture(scope="module")
def limits():
    from daemon.shared.settings import load_file

    return Limits.from_settings(load_file())


@pytest.fixture
def clock():
    return Clock()


@pytest.fixture
def inbox(limits, clock):
    return OperatorInbox("ex01", limits, clock=clock)


def body(**args) -> str:
    return json.dumps({"v": 1, **args})


def live(inbox: OperatorInbox, operator_id: str, session_id: str) -> None:
    """A session the machine sees live: its token and a heartbeat now."""
    inbox.token(operator_id, session_id, True)
    inbox.heartbeat(operator_id, session_id)


def ok(inbox: OperatorInbox, verb: str, operator_id: str | None, **args) -> dict:
    reply = inbox.handle_command(verb, body(**args), operator_id)
    assert reply["ok"], reply
    return reply


def refused(inbox: OperatorInbox, verb: str, operator_id: str | None, **args) -> dict:
    reply = inbox.handle_command(verb, body(**args), operator_id)
    assert not reply["ok"], reply
    return reply["error"]


def tick(inbox: OperatorInbox, lifecycle: Lifecycle | None = None, alarm: str | None = None):
    result = None if lifecycle is None else TickResult(lifecycle, [], {}, {}, {}, [], alarm)
    return inbox.commands(result, inbox.clock())


def in_control(inbox: OperatorInbox, session_id: str = "s1") -> None:
    live(inbox, "alice", session_id)
    ok(inbox, "enable", "alice")
    c = tick(inbox)
    assert c.enable and c.deadman and not c.hold and c.controller == "alice"


# ----------------------------------------------------------------------------------------
# The deadman


@pytest.mark.safety
def test_a_late_heartbeat_gives_hold_at_0_3_s_and_not_before(inbox, clock):
    in_control(inbox)
    for _ in range(20):  # beating every 100 ms keeps control however long
        clock.step(HEARTBEAT_PERIOD_S)
        inbox.heartbeat("alice", "s1")
        assert not tick(inbox).hold
    clock.step(0.299)
    c = tick(inbox)
    assert not c.hold and c.deadman, "HOLD before the heartbeat is 0.3 s late"
    clock.step(0.002)
    c = tick(inbox)
    assert c.hold and not c.deadman, "no HOLD 0.301 s after the last heartbeat"
    assert "heartbeat is late" in c.hold_reason and inbox.status()["deadman"]["lost"]
    # A heartbeat coming back does not give control back by itself.
    inbox.heartbeat("alice", "s1")
    assert tick(inbox).hold


@pytest.mark.safety
def test_a_stall_of_the_daemon_itself_lets_the_waiting_heartbeats_in_first(inbox, clock):
    in_control(inbox)
    tick(inbox)
    clock.step(0.5)  # no tick for 0.5 s: the daemon stalled, the beats waited in the transport
    assert not tick(inbox).hold, "the first tick after the daemon's own stall judged the operator"
    clock.step(0.04)  # the ticks come again, the beat not yet: within the grace
    assert not tick(inbox).hold
    inbox.heartbeat("alice", "s1")  # taken by the transport's thread right after
    clock.step(0.01)
    assert not tick(inbox).hold
    # ... but only once: without a beat the next tick holds, however slowly the ticks come.
    clock.step(0.5)
    assert not tick(inbox).hold
    clock.step(0.5)
    c = tick(inbox)
    assert c.hold and "heartbeat is late" in c.hold_reason


@pytest.mark.safety
def test_the_token_going_gives_hold_at_once(inbox, clock):
    in_control(inbox)
    inbox.token("alice", "s1", False)
    c = tick(inbox)  # the same instant: no heartbeat timeout needed
    assert c.hold and not c.deadman and "liveliness token went" in c.hold_reason


def test_enable_needs_a_live_session(inbox, clock):
    err = refused(inbox, "enable", "alice")
    assert err["code"] == schema.E_NO_DEADMAN
    inbox.token("alice", "s1", True)  # a token without a heartbeat is not live
    assert refused(inbox, "enable", "alice")["code"] == schema.E_NO_DEADMAN
    inbox.token("bob", "s2", True)
    inbox.heartbeat("bob", "s2")
    clock.step(0.31)  # a heartbeat too old is not live either
    assert refused(inbox, "enable", "bob")["code"] == schema.E_NO_DEADMAN
    inbox.heartbeat("carol", "s3")  # nor a heartbeat without a token
    assert refused(inbox, "enable", "carol")["code"] == schema.E_NO_DEADMAN
    assert inbox.status()["controller"] is None and inbox.status()["commands_accepted"] == 0


def test_enable_with_two_live_sessions_names_one(inbox, clock):
    live(inbox, "alice", "s1")
    live(inbox, "alice", "s2")
    err = refused(inbox, "enable", "alice")
    assert err["code"] == schema.E_INVALID and "session" in err["message"] and "2 live sessions" in err["message"]
    assert inbox.status()["controller"] is None
    assert refused(inbox, "enable", "alice", session="s9")["code"] == schema.E_NO_DEADMAN  # not one of them
    live(inbox, "bob", "b1")
    assert refused(inbox, "enable", "alice", session="b1")["code"] == schema.E_NO_DEADMAN  # bob's, not alice's
    ok(inbox, "enable", "alice", session="s2")
    assert inbox.status()["deadman"]["session"] == "s2"


@pytest.mark.safety
def test_only_the_controlling_session_keeps_the_deadman(inbox, clock):
    live(inbox, "alice", "s1")
    live(inbox, "alice", "s2")
    ok(inbox, "enable", "alice", session="s1")
    clock.step(0.2)
    inbox.heartbeat("alice", "s2")  # s2 beats on, s1 does not
    clock.step(0.2)
    inbox.heartbeat("alice", "s2")
    tick(inbox)  # the first tick after 0.4 s without one gives the transport STALL_GRACE_S (a stall of the daemon's own)
    clock.step(STALL_GRACE_S)
    c = tick(inbox)
    assert c.hold and not c.deadman and "s1" in c.hold_reason
    # s2 rebinds control to itself and resumes.
    assert "deadman moved to session s2" in ok(inbox, "enable", "alice", session="s2")["note"]
    assert not tick(inbox).hold and tick(inbox).deadman
    assert inbox.status()["deadman"]["session"] == "s2"


@pytest.mark.safety
def test_rebinding_moves_the_deadman_to_the_new_session(inbox, clock):
    live(inbox, "alice", "s1")
    ok(inbox, "enable", "alice")
    live(inbox, "alice", "s2")
    reply = ok(inbox, "enable", "alice", session="s2")
    assert "deadman moved to session s2" in reply["note"]
    inbox.token("alice", "s1", False)  # the old session going no longer matters
    assert not tick(inbox).hold
    inbox.token("alice", "s2", False)
    assert tick(inbox).hold


def test_the_payloads_operator_must_be_the_keys(inbox, clock):
    live(inbox, "alice", "s1")
    live(inbox, "carol", "c1")
    err = refused(inbox, "enable", "alice", operator="carol")
    assert err["code"] == schema.E_INVALID and '"operator"' in err["message"] and "carol" in err["message"]
    assert refused(inbox, "enable", "alice", operator="alice\n")["code"] == schema.E_INVALID
    assert inbox.status()["controller"] is None
    assert ok(inbox, "enable", "alice", operator="alice")["state"]["controller"] == "alice"


def test_the_legacy_key_takes_estop_only(inbox, clock):
    live(inbox, "alice", "s1")
    for verb in ("enable", "reset", "disable"):
        err = refused(inbox, verb, None, operator="alice")
        assert err["code"] == schema.E_INVALID and "since revision 7" in err["message"], err
    assert inbox.status()["controller"] is None
    reply = ok(inbox, "estop", None, operator="alice", reason="legacy client")
    assert reply["state"]["estop"] and tick(inbox).estop


# ----------------------------------------------------------------------------------------
# Limits


def test_the_rate_limit_per_operator_spares_estop(inbox, clock):
    in_control(inbox)
    live(inbox, "bob", "b1")
    for _ in range(COMMAND_BURST - 1):  # the enable was the first
        ok(inbox, "set_unload_speed", "alice", speed_pct=50)
    accepted = inbox.status()["commands_accepted"]
    err = refused(inbox, "set_unload_speed", "alice", speed_pct=60)
    assert err["code"] == schema.E_RATE_LIMITED
    assert inbox.status()["commands_accepted"] == accepted and inbox.status()["intent"]["unload_speed_pct"] == 50.0
    assert refused(inbox, "enable", "bob")["code"] == schema.E_NOT_CONTROLLER, "bob has a bucket of his own"
    for _ in range(3):
        assert ok(inbox, "estop", "alice")["state"]["estop"], "estop is never limited"
    clock.step(0.06)  # a little over one command's worth at 20 a second
    ok(inbox, "reset", "alice")
    assert refused(inbox, "reset", "alice")["code"] == schema.E_RATE_LIMITED
    clock.step(1.0)
    for _ in range(COMMAND_BURST):
        inbox.heartbeat("alice", "s1")
        ok(inbox, "enable", "alice")
    assert refused(inbox, "enable", "alice")["code"] == schema.E_RATE_LIMITED


@pytest.fixture(scope="module")
def demo_cycle():
    """A work cycle on the demo job's design and terrain (its job verbs wait for the tick)."""
    from daemon.app import build_work_cycle, load_design
    from daemon.cycle.job import load_job_file
    from daemon.shared.settings import CONFIG_DIR, load_file, load_site_file

    settings, site = load_file(), load_site_file()
    job_file = load_job_file(CONFIG_DIR / "demo-job.toml")
    design = load_design(site, job_file.design_path)
    return build_work_cycle(settings, site, design, job_file.terrain_path, (job_file.truck.x_m, job_file.job.y_m))


def test_at_most_max_pending_job_verbs_wait_for_the_tick(limits, clock, demo_cycle):
    inbox = OperatorInbox("ex01", limits, clock=clock, cycle=demo_cycle)
    in_control(inbox)
    replies: list[dict] = []
    waiting = [threading.Thread(target=lambda: replies.append(inbox.handle_command("set_unload_speed", body(speed_pct=70), "alice")))
               for _ in range(MAX_PENDING)]
    try:
        for t in waiting:
            t.start()
        deadline = time.monotonic() + 1.0  # no tick: they wait (APPLY_TIMEOUT_S) until cancelled
        while len(inbox._pending) < MAX_PENDING and time.monotonic() < deadline:
            time.sleep(0.001)
        assert len(inbox._pending) == MAX_PENDING
        err = refused(inbox, "set_unload_speed", "alice", speed_pct=80)
        assert err["code"] == schema.E_RATE_LIMITED and f"{MAX_PENDING} commands already wait" in err["message"]
        assert ok(inbox, "estop", "alice")["state"]["estop"], "an e-stop does not wait behind them"
    finally:
        inbox.cancel_pending("the test ends")
        for t in waiting:
            t.join(5.0)
    assert [r["error"]["code"] for r in replies] == [schema.E_NO_TICK] * MAX_PENDING
    assert demo_cycle.unload_speed == pytest.approx(1.0)


# ----------------------------------------------------------------------------------------
# Latches kept over a restart


@pytest.mark.safety
def test_an_estop_is_handed_to_the_sink_before_its_reply(limits, clock):
    kept: list = []
    inbox = OperatorInbox("ex01", limits, clock=clock, latch_sink=lambda r: kept.append((r, inbox.status()["estop"])))
    live(inbox, "alice", "s1")
    reply = inbox.handle_command("estop", body(reason="man in the trench"), "alice")
    assert reply["ok"]
    assert len(kept) == 1, "the sink has the latch when the reply is sent"
    record, latched = kept[0]
    assert latched and record["kind"] == "estop" and record["reason"] == "man in the trench" and record["by"] == "alice"
    tick(inbox, Lifecycle.ESTOP, "ESTOP_OPERATOR")
    assert len(kept) == 1, "the lifecycle's ESTOP after an operator's e-stop is not kept twice"
    ok(inbox, "reset", "alice")
    tick(inbox, Lifecycle.ESTOP)
    assert len(kept) == 1
    tick(inbox, Lifecycle.INACTIVE)
    assert kept[-1][0] is None, "the latch is cleared once the lifecycle has left ESTOP"


@pytest.mark.safety
def test_a_fault_is_handed_to_the_sink_and_cleared_on_leaving_it(limits, clock):
    kept: list = []
    inbox = OperatorInbox("ex01", limits, clock=clock, latch_sink=kept.append)
    tick(inbox, Lifecycle.READY)
    assert kept == []
    tick(inbox, Lifecycle.FAULT, "SENSOR_STALE boom")
    assert len(kept) == 1 and kept[0]["kind"] == "fault" and kept[0]["reason"] == "SENSOR_STALE boom"
    assert kept[0]["by"] == "lifecycle"
    tick(inbox, Lifecycle.FAULT)
    assert len(kept) == 1
    tick(inbox, Lifecycle.INACTIVE)
    assert kept == [kept[0], None]


@pytest.mark.safety
def test_a_restored_latch_comes_up_estop_latched_until_reset(limits, clock):
    latch = latch_record("estop", "man in the trench", "alice")
    kept: list = []
    inbox = OperatorInbox("ex01", limits, clock=clock, restored_latch=latch, latch_sink=kept.append)
    status = inbox.status()
    assert status["estop"] and "before the restart" in status["estop_reason"] and "man in the trench" in status["estop_reason"]
    assert any(e["kind"] == "latch_restored" for e in inbox.recent_events())
    c = tick(inbox, Lifecycle.INACTIVE)
    assert c.estop and not c.enable
    tick(inbox, Lifecycle.ESTOP, "ESTOP_OPERATOR")  # the supervisor latches it
    assert kept == [], "the restored latch is kept already"
    live(inbox, "carol", "c1")
    err = refused(inbox, "enable", "carol")
    assert err["code"] == schema.E_STATE and "reset first" in err["message"]
    ok(inbox, "reset", "carol")  # nobody holds control: any live operator may
    assert not tick(inbox, Lifecycle.ESTOP).estop
    tick(inbox, Lifecycle.INACTIVE)
    assert kept == [None]
    assert ok(inbox, "enable", "carol")["state"]["controller"] == "carol"
    assert tick(inbox, Lifecycle.INACTIVE).enable


# ----------------------------------------------------------------------------------------
# Bounded tables and the refusal log


def test_the_presence_table_is_bounded(inbox, clock):
    for i in range(MAX_SESSIONS + 40):
        live(inbox, "alice", f"s{i}")
    assert len(inbox.presence) == MAX_SESSIONS and inbox.presence.refused >= 40
    assert f"s{MAX_SESSIONS}" not in inbox.presence.live_sessions("alice")
    clock.step(1.0)  # every one stale: new sessions make room
    live(inbox, "bob", "b1")
    assert inbox.presence.live_sessions("bob") == ["b1"] and len(inbox.presence) <= MAX_SESSIONS


def test_a_refusal_logs_one_line_a_second_per_sender(inbox, clock, caplog):
    caplog.set_level(logging.INFO, logger="backhoe.operator")
    for _ in range(5):
        refused(inbox, "enable", "alice")  # no live session
    for _ in range(3):
        refused(inbox, "enable", "bob")
    lines = [r for r in caplog.records if r.name == "backhoe.operator" and r.getMessage().startswith("refused")]
    assert [r.getMessage().split(":")[0] for r in lines] == ["refused cmd/enable from alice", "refused cmd/enable from bob"]
    assert all(r.exc_info is None and "\n" not in r.getMessage() for r in lines)
    assert schema.E_NO_DEADMAN in lines[0].getMessage()
    clock.step(0.5)
    refused(inbox, "enable", "alice")
    assert len([r for r in caplog.records if r.getMessage().startswith("refused")]) == 2
    clock.step(0.6)
    refused(inbox, "enable", "alice")
    last = [r for r in caplog.records if r.getMessage().startswith("refused")][-1].getMessage()
    assert last.startswith("refused cmd/enable from alice") and "(and 5 more refused in the last 1 s)" in last


def test_load_survey_without_a_work_cycle_is_refused_and_needs_control(inbox, clock):
    live(inbox, "bob", "s2")
    err = refused(inbox, "load_survey", "bob", file="/srv/drone.las")
    assert err["code"] == schema.E_NOT_CONTROLLER, err  # the controller's decision, as the pattern is
    in_control(inbox)
    err = refused(inbox, "load_survey", "alice", file="/srv/drone.las")
    assert err["code"] == schema.E_STATE and "no work cycle" in err["message"], err
    err = refused(inbox, "load_survey", "alice", file="", las_axes="XY")
    assert err["code"] == schema.E_INVALID and "file must be a string of 1 to 4096" in err["message"], err
    assert "las_axes = 'XY': not one of EN, NE" in err["message"], err  # the payload's problems together


def test_a_survey_is_read_only_from_the_daemons_survey_directory(limits, clock, demo_cycle, tmp_path):
    """load_survey's `file` names a file in the daemon's survey directory (`[service]
    survey_dir`): a name or a relative path below it is read there; an absolute path, a `..`
    or a symbolic link leading out of it is refused (E_INVALID, SURVEY_OUTSIDE_DIR) before
    anything waits for the tick, and so is every survey of a daemon without a directory
    (E_STATE, NO_SURVEY_DIR). An operator cannot make the daemon read any file of its computer."""
    from daemon.operator.work import survey_path

    surveys = tmp_path / "surveys"
    (surveys / "flights").mkdir(parents=True)
    (tmp_path / "secret.las").write_bytes(b"not for operators")
    (surveys / "link.las").symlink_to(tmp_path / "secret.las")
    assert survey_path("drone.las", surveys) == surveys.resolve() / "drone.las"
    assert survey_path("flights/10-30.las", surveys) == surveys.resolve() / "flights" / "10-30.las"
    inbox = OperatorInbox("ex01", limits, clock=clock, cycle=demo_cycle, survey_dir=surveys)
    in_control(inbox)
    for outside in (str(tmp_path / "secret.las"), "/etc/passwd", "../secret.las", "flights/../../secret.las", "link.las"):
        err = refused(inbox, "load_survey", "alice", file=outside)
        assert err["code"] == schema.E_INVALID and err["cycle_code"] == "SURVEY_OUTSIDE_DIR", (outside, err)
        assert str(surveys.resolve()) in err["message"]
        assert not inbox._pending
    without = OperatorInbox("ex01", limits, clock=clock, cycle=demo_cycle)
    in_control(without)
    err = refused(without, "load_survey", "alice", file="drone.las")
    assert err["code"] == schema.E_STATE and err["cycle_code"] == "NO_SURVEY_DIR" and "survey_dir" in err["message"], err


def test_a_survey_path_is_looked_into_only_for_the_controller(limits, clock, demo_cycle, tmp_path, monkeypatch):
    """load_survey from an operator without control is refused for that (E_NOT_CONTROLLER)
    before its file is resolved: nobody but the controller learns anything of the survey
    directory (its path, what is a link) from the refusals."""
    from daemon.operator import work

    looked: list[str] = []
    monkeypatch.setattr(work, "survey_path", lambda file, survey_dir: looked.append(file) or tmp_path / file)
    inbox = OperatorInbox("ex01", limits, clock=clock, cycle=demo_cycle, survey_dir=tmp_path)
    in_control(inbox)
    live(inbox, "bob", "s2")
    err = refused(inbox, "load_survey", "bob", file="../../etc/passwd")
    assert err["code"] == schema.E_NOT_CONTROLLER and str(tmp_path) not in err["message"], err
    assert looked == []
