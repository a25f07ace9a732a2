"""The job verbs over Zenoh acting on the work cycle, against the simulated machine on the
example site: a Zenoh client enables, sets the truck, selects the pattern and starts; the
cycle's phase changes and a completed cycle come out on `events`, telemetry carries the
phase, loads and volumes; `stop` brings the machine back READY with every valve Blocked.
Refusals (the inbox's and the cycle's) are coded errors and change nothing.

The controller and the plant run in lockstep (simulated clock, faster than real time) on a
thread of their own, the operator client in the test's thread: a job command's handler
waits for the control tick to apply it, as in the daemon. Loopback only, multicast scouting
off, every session closed by its fixture."""

from __future__ import annotations

import json
import threading
import time
from dataclasses import replace

import pytest

from daemon.app import build_work_cycle, load_design, load_protection
from daemon.cycle.cycle import WorkCycle
from daemon.cycle.job import load_job_file
from daemon.cycle.site import SiteModel
from daemon.lockstep import run_lockstep
from daemon.operator import schema
from daemon.operator.client import OperatorClient
from daemon.operator.inbox import APPLY_TIMEOUT_S
from daemon.operator.queries import product_model_queries, unpacked
from daemon.operator.schema import CommandError
from daemon.operator.session import session_config
from daemon.operator.work import select_pattern_args, set_truck_args
from daemon.shared.product_model.asbuilt import AsBuiltStore
from daemon.safety.lifecycle import Lifecycle
from daemon.service.asbuilt_writer import AsBuiltWriter
from daemon.shared.settings import CONFIG_DIR, load_site_file
from drivers.readings import ValveState
from sim import settings as sim_config

JOB = CONFIG_DIR / "demo-job.toml"


def wait_for(predicate, timeout_s: float, what: str):
    """Poll until predicate() is true (its value returned); fail after timeout_s."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.02)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


@pytest.fixture(scope="module")
def ground():
    """The demo job's design and terrain grid, read once (each test digs a copy)."""
    from daemon.shared.settings import load_file

    settings, site = load_file(), load_site_file()
    job_file = load_job_file(JOB)
    design = load_design(site, job_file.design_path)
    cycle = build_work_cycle(settings, site, design, job_file.terrain_path, (job_file.truck.x_m, job_file.job.y_m))
    return site, job_file, design, cycle.site.terrain


class DemoJob:
    """The demo job as `backhoe run --job` serves it: its work cycle on a copy of the ground,
    the product model's queries and, with `asbuilt` (a path), the passes to an as-built store
    (its writer's own thread)."""

    def __init__(self, settings, ground, asbuilt=None, planner=None):
        site, self.job_file, design, terrain = ground
        self.site = site
        self.cycle = WorkCycle(settings, SiteModel(design, terrain.copy(), settings.cycle.region_half_width_m), planner)
        self.asbuilt = (AsBuiltWriter.for_cycle(self.cycle, asbuilt, settings.machine.id, site.site.zone, created_s=0.0)
                        if asbuilt is not None else None)
        self.queries = product_model_queries(design=design, design_source=str(self.job_file.design_path), zone=site.site.zone,
                                             asbuilt=self.asbuilt)
        self.protection = load_protection(settings, site, design)

    def close(self) -> None:
        if self.asbuilt is not None:
            self.asbuilt.close()


class Lockstep:
    """The controller with the job's work cycle and the plant in lockstep on a thread, the
    machine's operator interface (`op`) its operator."""

    def __init__(self, settings, demo: DemoJob, op, sim_overrides: tuple[str, ...] = ()):
        self.settings, self.demo, self.op = settings, demo, op
        self.sim_settings = sim_config.load_file(None, list(sim_config.EXAMPLE_SITE_OVERRIDES) + list(sim_overrides))
        self._halt = threading.Event()
        self.controller = None
        self.result = None
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._run, name="lockstep")

    def _run(self) -> None:
        def on_step(t_s, controller, sim):
            self.controller = controller

        try:
            self.result = run_lockstep(self.settings, self.sim_settings, self.op, 3600.0, self.demo.site,
                                       protection=self.demo.protection, until=lambda _: self._halt.is_set(),
                                       on_step=on_step, cycle=self.demo.cycle)
        except BaseException as exc:  # reported by the test, not lost on the thread
            self.error = exc

    def start(self) -> None:
        self.thread.start()

    def halt(self):
        """Stop the lockstep; its result."""
        self._halt.set()
        self.thread.join(30.0)
        assert not self.thread.is_alive(), "the lockstep did not stop"
        if self.error is not None:
            raise self.error
        return self.result

    def close(self) -> None:
        if self.thread.is_alive():
            self._halt.set()
            self.thread.join(30.0)


class HeldPlanner:
    """A ThreadPlanner (as the service's) whose plans wait until `release` is set."""

    def __init__(self):
        from daemon.service.planner import ThreadPlanner

        self.release = threading.Event()
        release = self.release

        class Held(ThreadPlanner):
            def submit(self, kind, work):
                return super().submit(kind, lambda: release.wait(30.0) and work())

        self.planner = Held().start()

    def close(self) -> None:
        self.release.set()
        self.planner.close()


@pytest.fixture
def planner(request):
    """The work cycle's planner: none (the plans made in the tick), or, parametrized
    indirectly with "held", a `HeldPlanner`."""
    if getattr(request, "param", None) != "held":
        yield None
        return
    held = HeldPlanner()
    try:
        yield held
    finally:
        held.close()


@pytest.fixture
def demo(request, settings, ground, planner, tmp_path):
    """The demo job (`DemoJob`); parametrized indirectly with {"asbuilt": True}, its passes go to
    an as-built store in tmp_path."""
    asbuilt = tmp_path / "asbuilt.sqlite" if getattr(request, "param", {}).get("asbuilt") else None
    j = DemoJob(settings, ground, asbuilt, planner.planner if planner is not None else None)
    try:
        yield j
    finally:
        j.close()


@pytest.fixture
def machine_parts(demo, tmp_path):
    """The shared `machine` (tests/conftest.py) serves the job's work cycle and queries, and
    reads surveys from tmp_path/surveys."""
    (tmp_path / "surveys").mkdir(exist_ok=True)
    return {"cycle": demo.cycle, "queries": demo.queries, "survey_dir": tmp_path / "surveys"}


@pytest.fixture
def lockstep(request, settings, demo, machine):
    """The job run in lockstep against the plant with `machine` its operator interface;
    parametrized indirectly with simulator overrides."""
    run = Lockstep(settings, demo, machine, tuple(getattr(request, "param", ())))
    run.start()
    try:
        yield run
    finally:
        run.close()


class Operator:
    """A Zenoh client of the machine with its telemetry and events recorded."""

    def __init__(self, endpoint: str, operator_id: str):
        self.client = OperatorClient(session_config("client", connect=[endpoint], lease_ms=300), "ex01", operator_id)
        self.states: list[dict] = []
        self.events: list[dict] = []

    def connect(self) -> None:
        self.client.connect()
        self.client.subscribe("state", self.states.append)
        self.client.subscribe("events", self.events.append)

    def command(self, verb: str, **args):
        return self.client.command(verb, **args)

    def refused(self, verb: str, **args) -> CommandError:
        with pytest.raises(CommandError) as exc:
            self.client.command(verb, **args)
        return exc.value

    def latest(self) -> dict | None:
        return self.states[-1] if self.states else None

    def enabled_and_placed(self) -> dict:
        """enable, then wait until the machine is READY and knows where it stands."""
        assert self.command("enable", lease_ms=300)["ok"]

        def placed():
            s = self.latest()
            return s if s and s["lifecycle"] == "READY" and (s["machine_pose"] or {}).get("x_m") is not None else None

        return wait_for(placed, 20.0, "READY with the machine's position in telemetry")

    def close(self) -> None:
        self.client.close()


@pytest.fixture
def alice(lockstep, machine):
    """The operator alice, connected to the machine while the job runs in lockstep."""
    op = Operator(machine.endpoint, "alice")
    try:
        op.connect()
        yield op
    finally:
        op.close()


def phases(op: Operator) -> list[str]:
    return [e["phase"] for e in list(op.events) if e["kind"] == "phase"]


# ----------------------------------------------------------------------------------------
# End to end


@pytest.mark.parametrize("planner", ["held"], indirect=True)
def test_a_verb_that_plans_replies_once_its_plan_is_made_beside_the_tick(planner, demo, lockstep, alice):
    """As the service does it: the plans made on a planner thread, here held until the test
    lets them go. select_pattern's handler waits for its plan; meanwhile `start` is refused at
    once (nothing selected yet), the ticks go on (READY, nothing faults), the late plan is told
    on events, and an e-stop is handled and latched while the pattern still waits (no command
    waits behind a plan). Once the plan is made, select_pattern replies with it."""
    release = planner.release
    asker = None
    try:
        alice.enabled_and_placed()
        assert alice.command("set_truck", **set_truck_args(demo.job_file.truck))["ok"]
        replies: list = []
        asker = threading.Thread(target=lambda: replies.append(alice.command("select_pattern", timeout_s=30.0,
                                                                           **select_pattern_args(demo.job_file.job))))
        asker.start()
        wait_for(lambda: demo.cycle.planning == "select_pattern", 5.0, "the pattern being planned")
        ticks = lockstep.controller.ticks
        err = alice.refused("start")
        assert err.code == schema.E_STATE and "select_pattern" in str(err), err
        wait_for(lambda: any(e["kind"] == "plan_late" and e["plan"] == "select_pattern" for e in list(alice.events)), 10.0,
                 "plan_late on events")
        assert lockstep.controller.ticks > ticks + 10, "the tick goes on while the plan is made"
        assert lockstep.controller.tick_fn.lifecycle is Lifecycle.READY
        assert alice.command("estop")["ok"] and demo.cycle.planning == "select_pattern" and not replies
        wait_for(lambda: lockstep.controller.tick_fn.lifecycle is Lifecycle.ESTOP, 5.0, "ESTOP latched")
        release.set()
        asker.join(30.0)
        assert replies and replies[0]["effect"] == "acted_on" and replies[0]["result"]["plan_duration_s"] > 0.0
    finally:
        release.set()
        if asker is not None:
            asker.join(30.0)


def test_a_zenoh_operator_digs_and_stops_the_work_cycle(demo, lockstep, alice):
    job, truck = demo.job_file.job, demo.job_file.truck
    alice.enabled_and_placed()
    reply = alice.command("set_truck", **set_truck_args(truck))
    assert reply["effect"] == "acted_on" and reply["result"]["distance_m"] > 3.0
    assert demo.cycle.truck == truck, "the cycle got the job file's truck through the payload"
    reply = alice.command("select_pattern", **select_pattern_args(job))
    assert reply["effect"] == "acted_on" and reply["result"]["plan_duration_s"] > 0.0
    assert reply["state"]["cycle"]["phase"] == "select" and reply["state"]["intent"]["pattern"]["advance"] is True
    assert demo.cycle.job == job
    reply = alice.command("start")
    assert reply["state"]["run"] == "running" and reply["state"]["cycle"]["started"]

    wait_for(lambda: "excavate" in phases(alice), 30.0, "the phase change to excavate on events")
    assert phases(alice)[:2] == ["travel", "excavate"]
    digging = wait_for(lambda: (s := alice.latest()) and s["phase"] == "excavate" and s["lifecycle"] == "ACTIVE" and s,
                       10.0, "telemetry in excavate, ACTIVE")
    assert digging["trajectory"]["mode"] == "trench" and len(digging["trajectory"]["x_m"]) > 5
    assert digging["loads"]["truck_loads"] == 0 and digging["loads"]["remaining_m3"] > 0.5
    assert digging["cycle"]["cycle"] == 1

    reply = alice.command("stop")
    assert reply["state"]["run"] == "idle" and reply["state"]["cycle"]["phase"] == "done"
    assert reply["state"]["intent"]["pattern"] is None, "a stopped job is selected again before a new start"
    wait_for(lambda: lockstep.controller.tick_fn.lifecycle is Lifecycle.READY, 10.0, "READY after stop")
    last = lockstep.controller.last
    assert all(c.state is ValveState.BLOCK and c.flow_pct == 0.0 for c in last.valve_commands), last.valve_commands
    result = lockstep.halt()
    assert result.controller.tick_fn.lifecycle is Lifecycle.READY
    assert all(v == 0.0 for v in result.sim.valve_outputs().values()), result.sim.valve_outputs()
    with pytest.raises(CommandError) as exc:
        alice.command("start")
    assert exc.value.code == schema.E_STATE


def test_a_completed_cycle_is_an_event_and_telemetry_counts_the_loads(demo, lockstep, alice):
    job, truck = demo.job_file.job, demo.job_file.truck
    alice.enabled_and_placed()
    alice.command("set_unload_speed", speed_pct=80)
    assert demo.cycle.unload_speed == pytest.approx(0.8)
    alice.command("set_truck", **set_truck_args(truck))
    alice.command("select_pattern", **select_pattern_args(replace(job, advance=False)))
    alice.command("start")
    done = wait_for(lambda: next((e for e in list(alice.events) if e["kind"] == "cycle_completed"), None), 60.0,
                    "a completed cycle on events")
    assert 5.0 < done["duration_s"] < 60.0 and done["volume_m3"] > 0.05
    assert phases(alice)[:5] == ["travel", "excavate", "swing_to_truck", "to_unload", "unload"]
    # one cycle without advance: the cycle waits for the next pattern, the work is idle
    ended = wait_for(lambda: next((e for e in list(alice.events) if e["kind"] == "work_ended"), None), 30.0, "work_ended")
    assert ended["phase"] == "select"
    sample = wait_for(lambda: (s := alice.latest()) and s["loads"]["truck_loads"] >= 1 and s["operator"]["run"] == "idle" and s,
                      5.0, "telemetry counting the load")
    assert sample["loads"]["moved_m3"] > 0.05 and sample["loads"]["last_cycle"]["duration_s"] == done["duration_s"]
    assert sample["cycle"]["cycles_completed"] == 1
    wait_for(lambda: lockstep.controller.tick_fn.lifecycle is Lifecycle.READY, 10.0, "READY once the work ended")
    assert all(c.state is ValveState.BLOCK for c in lockstep.controller.last.valve_commands)


@pytest.mark.parametrize("demo", [{"asbuilt": True}], indirect=True)
def test_the_operator_sees_the_terrain_before_and_after_the_passes_and_their_records(ground, demo, alice):
    """Seed 2.3 (1): the operator confirms the present terrain. query/terrain answers the
    machine's own terrain (its work cycle's), query/records the as-built store; after a cycle
    the two agree cell by cell, and the terrain is lower where the passes dug."""
    import numpy as np

    survey = ground[3]
    before = alice.client.query("terrain", params={"step": 2})["data"]
    assert (before["revision"], before["passes"], before["region"], before["remaining_m3"]) == (0, 0, None, None)
    ni, nj = survey.shape
    assert before["grid"] == {"x0_m": survey.x0_m, "y0_m": survey.y0_m, "cell_m": survey.cell_m, "ni": ni, "nj": nj}
    h0 = unpacked(before["sample"]["h_m"]).astype(float)
    assert h0.shape == ((ni + 1) // 2, (nj + 1) // 2)
    assert np.allclose(h0, survey.h_m[::2, ::2], atol=1e-5, equal_nan=True), "the survey it was given (float32: micrometres)"
    design = alice.client.query("design", params={"tin": False})["data"]
    assert design["triangles"] == len(ground[2].triangles) and "tin" not in design
    records = alice.client.query("records")["data"]
    assert records["passes_total"] == 0 and records["passes"] == []

    alice.enabled_and_placed()
    alice.command("set_truck", **set_truck_args(demo.job_file.truck))
    alice.command("select_pattern", **select_pattern_args(replace(demo.job_file.job, advance=False)))
    chosen = alice.client.query("terrain", params={"heights": False})["data"]
    assert len(chosen["region"]) == 4 and chosen["remaining_m3"] > 0.5, "the region to dig, once a pattern is chosen"
    alice.command("start")
    wait_for(lambda: next((e for e in list(alice.events) if e["kind"] == "work_ended"), None), 90.0, "work_ended")
    after = wait_for(lambda: (a := alice.client.query("terrain")["data"])["passes"] >= 1 and a, 10.0,
                     "a terrain with the pass in it")
    assert after["revision"] >= 1 and after["cut_m3"] > 0.05
    assert after["remaining_m3"] < chosen["remaining_m3"] - 0.05
    h1 = unpacked(after["sample"]["h_m"]).astype(float)
    lowered = h1 < survey.h_m - 0.02
    assert lowered.sum() > 20, "the pass lowered the terrain"
    assert not (h1 > survey.h_m + 1e-5).any(), "no pass raises the terrain"
    records = wait_for(lambda: (r := alice.client.query("records")["data"])["passes_total"] >= after["passes"] and r,
                       10.0, "the passes in the as-built store")
    assert records["passes_total"] == after["passes"] and records["writer"]["errors"] == 0
    assert records["cut_m3_total"] == pytest.approx(after["cut_m3"], rel=1e-9)
    with AsBuiltStore.open(demo.asbuilt.path) as store:
        latest = store.terrain().h_m
    assert np.allclose(h1, latest, atol=1e-5, equal_nan=True), "the machine's terrain is the store's, cell by cell"
    newer = alice.client.query("records", params={"since_pass_id": records["passes"][-1]["pass_id"]})["data"]
    assert newer["passes"] == []
    with pytest.raises(CommandError) as exc:
        alice.client.query("terrain", params={"stride": 2})
    assert exc.value.code == schema.E_INVALID


@pytest.mark.parametrize("demo", [{"asbuilt": True}], indirect=True)
def test_an_operator_loads_a_new_survey_over_zenoh(ground, demo, alice, tmp_path):
    """load_survey as docs/operator-api.md gives it: a survey file in the daemon's survey
    directory (a LAS cloud of the ground with a heap on it), refused with its cycle code when
    it is not there, covers none of the terrain or lies outside the directory, taken in
    otherwise: the reply's result, the event, telemetry's cycle.survey, query/terrain's
    heights and query/records' surveys."""
    import numpy as np

    from sim.settings import SurveySettings
    from sim.survey import write_survey
    from sim.terrain import Terrain

    survey = ground[3]
    surveys = tmp_path / "surveys"
    alice.enabled_and_placed()
    err = alice.refused("load_survey", file="none.las")
    assert err.code == schema.E_INVALID and err.detail["cycle_code"] == "SURVEY_MISSING", err
    cfg = SurveySettings(density_per_m2=150.0, noise_m=0.005, seed=2)
    away = Terrain(survey.x0_m + 100.0, survey.y0_m, 0.1, np.full((20, 20), 25.0))
    write_survey(surveys / "away.las", away, cfg, zone=9)
    err = alice.refused("load_survey", file="away.las")
    assert err.code == schema.E_INVALID and err.detail["cycle_code"] == "SURVEY_NO_OVERLAP", err
    for outside in (str(surveys / "away.las"), "../surveys/away.las"):
        err = alice.refused("load_survey", file=outside)
        assert err.code == schema.E_INVALID and err.detail["cycle_code"] == "SURVEY_OUTSIDE_DIR", err
    ground_now = Terrain(survey.x0_m, survey.y0_m, survey.cell_m, np.nan_to_num(survey.h_m, nan=25.0))  # as the simulator has it
    x, y = survey.x0_m + 12.0, survey.y0_m + 12.0
    ground_now.deposit(x, y, 0.3, radius_m=0.4)
    write_survey(surveys / "drone.las", ground_now, cfg, zone=9)
    before = alice.client.query("terrain", params={"heights": False})["data"]
    reply = alice.command("load_survey", file="drone.las", name="drone 10:30")
    result = reply["result"]
    assert reply["ok"] and result["name"] == "drone 10:30" and result["format"] == "point cloud"
    assert result["cells"] == survey.h_m.size and result["volume_change_m3"] == pytest.approx(0.3, abs=0.05)
    loaded = wait_for(lambda: next((e for e in list(alice.events) if e["kind"] == "survey_loaded"), None), 5.0, "survey_loaded")
    assert loaded["changed_cells"] == result["changed_cells"]
    wait_for(lambda: (alice.latest()["cycle"] or {}).get("survey") == "drone 10:30", 5.0, "cycle.survey in telemetry")
    after = wait_for(lambda: (a := alice.client.query("terrain")["data"])["revision"] > before["revision"] and a, 5.0,
                     "the terrain after the survey")
    h = unpacked(after["sample"]["h_m"]).astype(float)
    i, j = int((x - survey.x0_m) / survey.cell_m), int((y - survey.y0_m) / survey.cell_m)
    assert h[i, j] > survey.h_m[i, j] + 0.4  # the heap, 0.6 m high, seen by the survey
    records = wait_for(lambda: (r := alice.client.query("records")["data"])["surveys"] and r, 5.0, "the survey in the store")
    (kept,) = records["surveys"]
    assert kept["name"] == "drone 10:30" and kept["source"] == str((surveys / "drone.las").resolve()) and kept["after_pass_id"] == 0
    assert records["base_name"] == survey.name and records["writer"]["survey"] == {"id": 1, "name": "drone 10:30"}


# ----------------------------------------------------------------------------------------
# Refusals: coded, and nothing changes


def _unchanged(machine, before: dict, cycle_keys=("phase", "cycle", "started", "mode", "depth_m", "unload_speed")) -> None:
    """The interface's state and the work cycle's (as the tick last took it; the phase only
    where the work is not running) are as `before`."""
    after = machine.status()
    for key in ("run", "intent", "enabled", "controller", "commands_accepted"):
        assert after[key] == before[key], key
    for key in cycle_keys:
        assert after["cycle"][key] == before["cycle"][key], key


def test_start_before_select_pattern_or_set_truck_is_refused(machine, demo, alice):
    alice.enabled_and_placed()
    before = machine.status()
    err = alice.refused("start")
    assert err.code == schema.E_STATE and "select_pattern first" in err.message
    _unchanged(machine, before)
    assert not demo.cycle.started

    alice.command("select_pattern", **select_pattern_args(demo.job_file.job))
    before = machine.status()
    err = alice.refused("start")  # the truck is the cycle's to ask for
    assert err.code == schema.E_STATE and err.detail["cycle_code"] == "NO_TRUCK", err
    _unchanged(machine, before)
    assert not demo.cycle.started and machine.status()["run"] == "idle"


def test_a_start_no_pass_plans_from_is_answered_with_one_that_does(machine, demo, alice):
    """A downward pass from 7.5 m north of the machine would cut into the design on its pull
    (issue 25: the operator had no hint of a point that works): the refusal names the nearest
    start a downward pass plans from, as `proposed_start`, and selecting it there is taken."""
    import math

    job = demo.job_file.job
    alice.enabled_and_placed()
    asked = replace(job, mode="downward", x_m=job.x_m + 1.5)
    before = machine.status()
    err = alice.refused("select_pattern", **select_pattern_args(asked))
    assert err.code == schema.E_UNREACHABLE and err.detail["cycle_code"] == "UNREACHABLE", err
    proposed = err.detail["proposed_start"]
    assert "below the design" in err.message and f"a downward pass plans from X={proposed['x_m']:.2f}" in err.message
    moved = math.hypot(proposed["x_m"] - asked.x_m, proposed["y_m"] - asked.y_m)
    assert 0.0 < proposed["moved_m"] <= 2.0 and moved == pytest.approx(proposed["moved_m"], abs=0.05)
    _unchanged(machine, before)
    reply = alice.command("select_pattern", **select_pattern_args(replace(asked, x_m=proposed["x_m"], y_m=proposed["y_m"])))
    assert reply["effect"] == "acted_on" and reply["state"]["intent"]["pattern"]["mode"] == "downward"


def test_select_pattern_while_running_is_refused(machine, demo, alice):
    job = demo.job_file.job
    alice.enabled_and_placed()
    alice.command("set_truck", **set_truck_args(demo.job_file.truck))
    alice.command("select_pattern", **select_pattern_args(job))
    alice.command("start")
    wait_for(lambda: "travel" in phases(alice), 20.0, "travel")
    before = machine.status()
    other = select_pattern_args(replace(job, mode="downward", x_m=job.x_m - 1.0))
    err = alice.refused("select_pattern", **other)
    assert err.code == schema.E_STATE and "stop first" in err.message
    _unchanged(machine, before, ("cycle", "started", "mode", "depth_m"))  # the phases go on
    assert demo.cycle.job == job and demo.cycle.started


def test_out_of_range_and_invalid_job_commands_change_nothing(machine, demo, alice):
    job = demo.job_file.job
    alice.enabled_and_placed()
    alice.command("select_pattern", **select_pattern_args(replace(job, depth_m=0.8)))
    before = machine.status()
    err = alice.refused("set_depth", depth_m=40.0)  # beyond the machine's digging depth: the schema
    assert err.code == schema.E_INVALID
    err = alice.refused("set_depth", depth_m=5.0)  # within the machine's, beyond the cycle's [0.05, 3] m: the schema too
    assert err.code == schema.E_INVALID and "cycle_code" not in err.detail and "[0.05, 3] m" in err.message, err
    err = alice.refused("select_pattern", **{**select_pattern_args(job), "mode": "loading"})  # the cycle's, no pattern
    assert err.code == schema.E_INVALID and "cycle_code" not in err.detail and "'loading'" in err.message, err
    err = alice.refused("end_pass")  # nothing under way
    assert err.code == schema.E_STATE
    _unchanged(machine, before)
    assert demo.cycle.depth_m == pytest.approx(0.8)
    # and a valid change goes through, with the cycle's own answer
    reply = alice.command("set_depth", depth_m=0.6)
    assert reply["result"] == {"depth_m": pytest.approx(0.6), "regenerated": False}
    assert demo.cycle.depth_m == pytest.approx(0.6)


def test_a_job_command_no_tick_takes_is_refused_and_never_applied(settings, demo, machine):
    """No control loop running: the handler gives up after APPLY_TIMEOUT_S and the command
    is not applied by a later tick."""
    op = Operator(machine.endpoint, "alice")
    try:
        op.connect()
        op.command("enable")
        t0 = time.monotonic()
        err = op.refused("set_unload_speed", speed_pct=50)
        assert err.code == schema.E_NO_TICK
        assert time.monotonic() - t0 >= APPLY_TIMEOUT_S - 0.05
        machine.commands(None, 0.0)  # a tick now: the command is gone
        assert demo.cycle.unload_speed == settings.cycle.unload_speed
        assert machine.status()["intent"]["unload_speed_pct"] == 100.0
    finally:
        op.close()


def test_backhoe_op_commands_act_on_the_work_cycle(machine, demo, alice, capsys):
    """`backhoe op` one-shot commands, as the operator alice whose watch (here: the test's
    client) holds the deadman token."""
    from daemon.cli import main

    alice.enabled_and_placed()
    conn = ["--connect", machine.endpoint, "--operator-id", "alice"]
    assert main(["op", "set_unload_speed", "40", *conn]) == 0, capsys.readouterr().err
    assert demo.cycle.unload_speed == pytest.approx(0.4)
    out = capsys.readouterr().out
    assert "set_unload_speed: ok (acted_on)" in out and "work cycle: phase select" in out
    job = demo.job_file.job
    assert main(["op", "select_pattern", job.mode, "--x", str(job.x_m), "--y", str(job.y_m), "--advance", *conn]) == 0
    assert demo.cycle.job == job
    assert main(["op", "end_pass", *conn]) == 3  # nothing under way: refused
    assert "E_STATE" in capsys.readouterr().err
    # the queries with their parameters
    assert main(["op", "query", "terrain", "--args", '{"step": 8, "relative": true}', *conn]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["sample"]["step"] == 8 and data["sample"]["relative"] is True and len(data["region"]) == 4
    assert main(["op", "query", "terrain", "--args", '{"step": 0}', *conn]) == 3
    assert "E_INVALID" in capsys.readouterr().err
    assert main(["op", "query", "terrain", "--args", "[8]", *conn]) == 2  # a usage error: not even sent
    assert "--args must be a JSON object" in capsys.readouterr().err
    assert main(["op", "query", "records", *conn]) == 3, "this machine keeps no as-built store"
    assert "E_NOT_AVAILABLE" in capsys.readouterr().err


def test_pause_holds_the_plan_and_stop_from_hold_comes_back_ready(demo, lockstep, alice):
    alice.enabled_and_placed()
    alice.command("set_truck", **set_truck_args(demo.job_file.truck))
    alice.command("select_pattern", **select_pattern_args(demo.job_file.job))
    alice.command("start")
    wait_for(lambda: "excavate" in phases(alice), 30.0, "excavate")
    assert alice.command("pause")["state"]["hold"]
    wait_for(lambda: lockstep.controller.tick_fn.lifecycle is Lifecycle.HOLD, 10.0, "HOLD")
    assert all(c.state is ValveState.BLOCK for c in lockstep.controller.last.valve_commands)
    assert demo.cycle.plan is not None and demo.cycle.started, "HOLD keeps the plan"
    reply = alice.command("stop")
    assert reply["state"]["run"] == "idle" and not reply["state"]["hold"]
    wait_for(lambda: lockstep.controller.tick_fn.lifecycle is Lifecycle.READY, 10.0, "READY after stop from HOLD")
    assert not demo.cycle.started and demo.cycle.plan is None
    assert all(c.state is ValveState.BLOCK for c in lockstep.controller.last.valve_commands)


@pytest.mark.parametrize("lockstep", [("soil.soil_class=difficult",)], indirect=True)
def test_the_demo_operator_over_zenoh_eases_a_stalled_pass(demo, lockstep, machine):
    """The demo's scripted operator (JobClient) against soil harder than the job says: it
    enables, sets the truck, selects the pattern with advance and starts, all over Zenoh,
    and answers the cycle's stall with a shallower depth (or by ending the pass)."""
    from daemon.operator.job_client import JobClient

    op = Operator(machine.endpoint, "demo")
    script = None
    try:
        op.connect()
        job_file = demo.job_file
        script = JobClient(op.client, job_file.job, job_file.truck, job_file.unload_speed)
        script.start()
        # the event and the command's reply come by two ways (events, the reply to the
        # scripted operator's query), in either order: wait for both
        answered = wait_for(lambda: ([e for e in list(op.events) if e["kind"] in ("depth_set", "pass_ended")]
                                     if script.depth_eased + script.passes_ended >= 1 else None) or script.finished,
                            60.0, "the scripted operator's answer to a stall, on events and in its count")
        assert script.progress.state == "working", script.progress.reason
        assert script.depth_eased + script.passes_ended >= 1
        assert demo.cycle.job == job_file.job and demo.cycle.truck == job_file.truck
        kinds = [e["kind"] for e in list(op.events)]
        assert kinds.index("stalled") < kinds.index(answered[0]["kind"])
        if answered[0]["kind"] == "depth_set":
            assert answered[0]["regenerated"] is True
        assert script.progress.t_started_s is not None
    finally:
        if script is not None:
            script.close()
        op.close()
