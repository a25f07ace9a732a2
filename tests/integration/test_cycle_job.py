"""The work cycle against the simulated machine in lockstep, on the example site: phases in
the order of seed 2.3, soil into the truck, the depth change regenerating the pass, and the
lifecycle stopping the cycle (HOLD keeps the plan, an e-stop drops it), valves Blocked."""

from __future__ import annotations

from dataclasses import replace

import pytest

from daemon.lockstep import run_job_lockstep
from daemon.safety.lifecycle import Lifecycle
from daemon.shared.settings import CONFIG_DIR, load_file
from sim import settings as sim_config

JOB = CONFIG_DIR / "demo-job.toml"
ORDER = ["travel", "excavate", "swing_to_truck", "to_unload", "unload"]


def _sim():
    return sim_config.load_file(None, sim_config.EXAMPLE_SITE_OVERRIDES)


class Watched:
    """Around the job script: `look(script, result)` on every tick's result, then the script's
    commands, unchanged."""

    def __init__(self, script, look):
        self.script, self.look = script, look

    @property
    def finished(self):
        return self.script.finished

    def commands(self, result, t_s):
        if result is not None:
            self.look(self.script, result)
        return self.script.commands(result, t_s)


class Recorder:
    """Around the job script: what each tick did (lifecycle, largest valve flow, plan clock),
    and an operator action at a time: ("hold", t0, t1) or ("estop", t0)."""

    def __init__(self, script, action=None):
        self.script, self.action = script, action
        self.rows: list[tuple[float, Lifecycle, float, float, str]] = []

    @property
    def finished(self):
        return self.script.finished

    def commands(self, result, t_s):
        cmds = self.script.commands(result, t_s)
        if result is not None:
            cycle = self.script.cycle
            self.rows.append((t_s, result.lifecycle, max(abs(v) for v in result.flow_pct.values()), cycle.plan_t, cycle.phase.value))
        if self.action is not None:
            kind, t0, *rest = self.action
            if kind == "hold" and t0 <= t_s < rest[0]:
                cmds = replace(cmds, hold=True)
            elif kind == "hold" and t_s >= rest[0]:
                cmds = replace(cmds, resume=True)
            elif kind == "estop" and t_s >= t0:
                cmds = replace(cmds, estop=True)
        return cmds


@pytest.fixture(scope="module")
def job_run():
    return run_job_lockstep(load_file(), _sim(), JOB, duration_s=42.0, depth_changes=[(1, 0.3)])


def test_phases_follow_the_seed_and_a_cycle_loads_the_truck(job_run):
    phases = [e["phase"] for e in job_run.cycle.events if e["event"] == "phase"]
    assert phases[: len(ORDER) + 1] == ORDER + ["travel"]
    summary = job_run.summary
    assert summary["cycles"] >= 2
    assert summary["alarms"] == []
    assert summary["truck_m3"] > 0.3  # soil really reached the simulated truck bed
    assert summary["volume_m3"] > 0.3
    assert 5.0 < summary["best_cycle_s"] < 40.0
    # design protection on, the planner above the design: never deeper than the bound
    assert summary["overdig_max_m"] <= 0.03


def test_the_13t_machine_digs_and_loads_its_job_on_its_own_hydraulics():
    """The second machine class (config/machine-13t.toml, sim-13t.toml, demo-job-13t.toml), as
    the 20 t's job above: cycles in order, soil in the truck, no alarm, no over-dig."""
    sim = sim_config.load_file(CONFIG_DIR / "sim-13t.toml", sim_config.EXAMPLE_SITE_OVERRIDES)
    run = run_job_lockstep(load_file(CONFIG_DIR / "machine-13t.toml"), sim, CONFIG_DIR / "demo-job-13t.toml", duration_s=30.0)
    phases = [e["phase"] for e in run.cycle.events if e["event"] == "phase"]
    assert phases[: len(ORDER) + 1] == ORDER + ["travel"]
    summary = run.summary
    assert summary["cycles"] >= 2 and summary["alarms"] == []
    assert summary["truck_m3"] > 0.3
    assert summary["overdig_bucket_m"] <= 0.03
    assert run.lockstep.sim.plant.figures.pump_max_flow_m3_s == pytest.approx(241.5 / 60000.0)


def test_unloading_positions_move_along_the_bed_by_load(job_run):
    cycle = job_run.cycle
    points = [cycle.truck.unloading_point(k, cycle.cfg.unload_positions) for k in range(cycle.loads)]
    assert cycle.loads >= 2 and points[0] != points[1]


def test_depth_change_regenerates_the_pass(job_run):
    sets = [e for e in job_run.cycle.events if e["event"] == "depth_set"]
    assert sets and sets[0]["depth_m"] == pytest.approx(0.3)
    assert sets[0]["regenerated"] is True


def test_hold_blocks_the_valves_at_once_and_keeps_the_plan():
    holder = {}

    def wrap(script):
        holder["r"] = Recorder(script, ("hold", 6.0, 7.0))
        return holder["r"]

    run = run_job_lockstep(load_file(), _sim(), JOB, duration_s=24.0, wrap_operator=wrap)
    rows = holder["r"].rows
    held = [r for r in rows if r[1] is Lifecycle.HOLD]
    assert held, "the hold request did not reach HOLD"
    first = held[0]
    assert first[0] - 6.0 <= 0.011  # HOLD on the first tick after the request
    assert all(r[2] == 0.0 for r in held)  # every valve Blocked while held
    clocks = {round(r[3], 9) for r in held}
    assert len(clocks) == 1  # the plan's clock stands still
    after = [r for r in rows if r[0] > 7.05]
    assert after and after[0][1] is Lifecycle.ACTIVE
    assert run.summary["cycles"] >= 1  # and the cycle goes on to the truck after the resume


def test_estop_blocks_the_valves_and_drops_the_pass():
    holder = {}

    def wrap(script):
        holder["r"] = Recorder(script, ("estop", 9.0))
        return holder["r"]

    run = run_job_lockstep(load_file(), _sim(), JOB, duration_s=11.0, wrap_operator=wrap)
    rows = holder["r"].rows
    stopped = [r for r in rows if r[0] >= 9.0 and r[1] is Lifecycle.ESTOP]
    assert stopped and stopped[0][0] - 9.0 <= 0.011
    assert all(r[2] == 0.0 for r in rows if r[0] > stopped[0][0])
    cycle = run.cycle
    assert cycle.phase.value == "select" and not cycle.started and cycle.plan is None
    assert any(e["event"] == "cycle_aborted" for e in cycle.events)


def test_the_planned_passes_and_the_design_go_to_the_3d_view(job_run, tmp_path):
    import json

    import numpy as np

    from daemon.cycle.report import write_view_inputs

    files = write_view_inputs(job_run.cycle, tmp_path)
    assert [f.name for f in files] == ["planned.json", "design.json"]
    planned = json.loads((tmp_path / "planned.json").read_text())
    assert planned["v"] == 1 and len(planned["passes"]) >= 2  # the first pass and the regenerated one at least
    start = job_run.cycle.job
    first = np.array(planned["passes"][0]["points"])
    # site coordinates: the pass lies along the dig azimuth, through the job's start point
    assert np.min(np.hypot(first[:, 0] - start.x_m, first[:, 1] - start.y_m)) < 0.5
    design = json.loads((tmp_path / "design.json").read_text())
    tri = np.array(design["triangles"])
    assert tri.ndim == 3 and tri.shape[1:] == (3, 3) and len(tri) > 0


def test_a_lockstep_job_writes_its_3d_replay(tmp_path):
    import json

    run = run_job_lockstep(load_file(), _sim(), JOB, duration_s=8.0, view_dir=tmp_path)
    for name in ("trace.json", "replay.html", "snapshot.png", "planned.json", "design.json"):
        assert (tmp_path / name).stat().st_size > 0, name
    trace = json.loads((tmp_path / "trace.json").read_text())
    assert len(trace["t_s"]) >= 70  # 10 Hz over 8 s
    assert "excavate" in trace["phase"] or "travel" in trace["phase"]
    planned = json.loads((tmp_path / "planned.json").read_text())
    assert planned["clock"] == "sim" and planned["passes"]
    assert run.summary["replay"]["html"].endswith("replay.html")


@pytest.mark.parametrize("mode, ahead_m", [
    ("upward", 6.0), ("downward", 6.0), ("trench", 6.0),  # excavating, seed Fig. 4
    ("floor", 4.5), ("cut-slope", 6.5), ("embankment-slope", 5.0),  # shaping
])
def test_every_operation_mode_completes_a_pass_to_the_truck(mode, ahead_m, tmp_path):
    """One pass of each pattern from a start `ahead_m` north of the machine on the example
    site, with design protection on: the pass is dug, the truck loaded, no alarm, no over-dig
    beyond the bound. The example's trench has a floor (3.5-5.5 m) and a cut slope (its far
    side) but no embankment slope, a part falling away from the machine, which embankment-slope
    shaping shapes: for it, a design falling away 1:2 from a crest at 3 m to 2 m down at 7 m."""
    from daemon.shared.product_model import example

    design = CONFIG_DIR / "example-design.xml"
    if mode == "embankment-slope":
        design = tmp_path / "embankment.xml"
        example.write_section_design(design, 0.0, ((-1.0, 0.0), (3.0, 0.0), (7.0, 2.0), (9.0, 2.0)), "embankment 1:2",
                                     half_length_m=10.0)
    job = JOB.read_text().replace('mode = "trench"', f'mode = "{mode}"').replace("advance = true", "advance = false")
    job = job.replace('"example-design.xml"', f'"{design}"').replace(
        '"example-terrain.xml"', f'"{CONFIG_DIR / "example-terrain.xml"}"')
    job = job.replace("start_x_m = 11540.628", f"start_x_m = {example.MACHINE_X_M + ahead_m:.3f}")
    path = tmp_path / "job.toml"
    path.write_text(job)
    run = run_job_lockstep(load_file(), _sim(), path, duration_s=40.0)
    events = [e["event"] for e in run.cycle.events]
    assert "pass_done" in events and "cycle_done" in events, run.summary["reason"]
    assert run.cycle.cycles[0].mode == mode and run.cycle.cycles[0].cut_m3 > 0.0
    assert run.summary["alarms"] == []
    assert run.summary["truck_m3"] > 0.0
    assert run.summary["overdig_max_m"] <= 0.03


def _short_job(tmp_path):
    """A shallow pit 0.4 m deep, 5.0..7.0 m north of the machine (1:1 ends), on the example
    site's present ground: a short job of a few passes."""
    import numpy as np

    from daemon.shared.product_model import example
    from daemon.shared.product_model.landxml import write_landxml

    profile = ((4.9, 0.0), (5.0, 0.0), (5.4, 0.4), (6.6, 0.4), (7.0, 0.0), (7.7, 0.0))
    u = np.array([p[0] for p in profile])
    v = np.arange(-4.0, 4.5, 1.0)
    xx, yy = np.meshgrid(example.MACHINE_X_M + u, example.MACHINE_Y_M + v, indexing="ij")
    depth = np.interp(xx - example.MACHINE_X_M, u, [p[1] for p in profile])
    surface = example._structured(xx, yy, example.ground_h_m(xx, yy) - depth, "pit design")
    design = tmp_path / "pit.xml"
    write_landxml(design, [surface], example.ZONE, date_iso=example.DATE_ISO, time_iso=example.TIME_ISO)
    job = JOB.read_text().replace('"example-design.xml"', f'"{design}"').replace(
        '"example-terrain.xml"', f'"{CONFIG_DIR / "example-terrain.xml"}"')
    job = job.replace("start_x_m = 11540.628", f"start_x_m = {example.MACHINE_X_M + 6.7:.3f}")
    path = tmp_path / "pit-job.toml"
    path.write_text(job)
    return path


def test_a_short_job_reaches_the_design_without_over_dig(tmp_path):
    run = run_job_lockstep(load_file(), _sim(), _short_job(tmp_path), duration_s=300.0)
    s = run.summary
    assert s["state"] == "done", s["reason"]
    assert s["alarms"] == []
    # the region dug down to the design (what is left: a few cm at the reach's far end)
    assert s["remaining_m3"] < 0.05, s["reason"]
    assert s["overdig_max_m"] <= 0.03  # the bound, the true tip normal to the design
    assert s["grade_rms_m"] < 0.05  # the simulator's terrain over the region against the design


def test_the_truck_cab_on_the_swing_path_stops_the_swing_and_the_cycle_says_why(tmp_path):
    """The truck the other way round (its cab at the end the bucket comes round to): the
    supervisor keeps the bucket out of the cab's zone (from the operator's set_truck), the
    swing stops short of it, and the cycle aborts with the reason instead of waiting for ever
    (or starting a pass where the swing stopped)."""
    import math

    job = JOB.read_text().replace("heading_rad = 3.14159", "heading_rad = 0.0")
    job = job.replace('"example-design.xml"', f'"{CONFIG_DIR / "example-design.xml"}"').replace(
        '"example-terrain.xml"', f'"{CONFIG_DIR / "example-terrain.xml"}"')
    path = tmp_path / "cab-job.toml"
    path.write_text(job)
    sim = sim_config.load_file(None, list(sim_config.EXAMPLE_SITE_OVERRIDES) + ["truck.heading_offset_rad=0.0"])
    seen = {"inside": 0, "closest": math.inf, "zone": None, "faults": 0, "inhibited": 0}

    def look(script, result):
        zones = script.cycle.exclusion_zones
        if zones and result.state is not None and result.state.tip_site is not None:
            zone, tip = zones[0], result.state.tip_site
            seen["zone"] = zone
            d = math.hypot(tip.x_m - zone.x_m, tip.y_m - zone.y_m)
            if tip.h_m < zone.top_h_m:
                seen["closest"] = min(seen["closest"], d)
                seen["inside"] += d < zone.radius_m
            seen["inhibited"] += any(a.code == "EXCLUSION_ZONE" for a in result.alarms)
            seen["faults"] += result.lifecycle.latched

    run = run_job_lockstep(load_file(), sim, path, duration_s=40.0, wrap_operator=lambda script: Watched(script, look))
    assert seen["zone"] is not None and seen["zone"].name == "truck cab"
    assert seen["inhibited"] > 0, seen  # the supervisor stopped the swing at the cab's zone
    assert seen["inside"] == 0, seen  # the bucket never in the cab's cylinder below its roof
    assert seen["faults"] == 0, seen  # stopped, not faulted
    aborted = [e for e in run.cycle.events if e["event"] == "cycle_aborted"]
    assert aborted and "exclusion zone" in aborted[0]["reason"], run.cycle.events[-3:]


def test_the_bucket_dumps_clear_of_the_truck_cab_at_the_bed_s_front_end():
    """The third load goes to the front of the bed, beside the cab: the unloading point moves
    back along the bed until the whole bucket (both side plates) keeps the supervisor's margin
    from the cab's zone, so the supervisor never has to stop the swing there, and no point of
    the front (boom, arm, bucket, from the simulator's joints) is ever inside the cab's zone."""
    import numpy as np

    from daemon.shared.geometry import frames as fr
    from daemon.shared.geometry.kinematics import front_points_body

    settings = load_file()
    g = settings.geometry
    seen = {"deepest_m": -np.inf, "zone": None, "inhibits": 0}

    def look(script, result):
        seen["inhibits"] += sum(a.code == "EXCLUSION_ZONE" for a in result.alarms)

    def on_step(t_s, controller, sim):
        zones = controller.cycle.exclusion_zones if controller.cycle is not None else []
        if not zones or int(round(t_s / sim.step_s)) % 5:
            return
        seen["zone"] = zones[0]
        a = sim.body_angles()
        pts, _ = front_points_body(a["boom"], a["arm"], a["bucket"], g)
        site = fr.BodyFrame(sim.machine_pose(), g).to_site_array(pts)
        seen["deepest_m"] = max(seen["deepest_m"], float(zones[0].intrusion_array(site, 0.0).max()))

    run = run_job_lockstep(settings, _sim(), JOB, duration_s=62.0, wrap_operator=lambda script: Watched(script, look),
                           on_step=on_step)
    assert run.cycle.loads >= 3, "a load at the front of the bed"
    moved = [e for e in run.cycle.events if e["event"] == "unloading_moved"]
    assert moved and moved[0]["load"] == 2 and moved[0]["zone"] == "truck cab", moved
    assert moved[0]["moved_m"] < -0.2, "back along the bed, away from the cab"
    assert seen["inhibits"] == 0, seen
    assert seen["zone"] is not None and seen["deepest_m"] < -settings.safety.exclusion_margin_m + 0.05, seen


def test_the_work_cycle_keeps_its_pace_with_the_frames_3_ms_late_each_way():
    """About what the real-time demo's CAN hub adds: the job keeps the pace it has with no
    delay. The plan's clock ran stop-and-go there once (a joint that overshot a slowed
    reference held it, a plan waiting for the swing fed its rate forward): travel took 10-50 %
    longer a cycle with its clock at 58 % of real time, and the real-time demo's cycles were
    3-4 s longer than lockstep's. (The figures themselves: bench cycle.)"""
    import numpy as np

    prompt = run_job_lockstep(load_file(), _sim(), JOB, duration_s=62.0)
    run = run_job_lockstep(load_file(), _sim(), JOB, duration_s=62.0, frame_delay_s=(0.003, 0.003))
    latency = np.asarray(run.lockstep.sim.latency.samples_s)
    assert np.median(latency) >= 0.006  # the machine saw its commands 6 ms or more after the sensors' burst
    assert run.summary["alarms"] == []
    assert len(run.cycle.cycles) >= len(prompt.cycle.cycles) >= 4  # each began with a travel
    travel, travel_prompt = run.summary["phase_median_s"]["travel"], prompt.summary["phase_median_s"]["travel"]
    assert travel <= 1.05 * travel_prompt, (run.summary["phase_median_s"], prompt.summary["phase_median_s"])
    assert run.cycle.clock_report()["travel"]["mean_speed"] >= 0.75


def test_a_pass_ended_early_in_the_scooping_curls_the_bucket_before_it_goes_to_the_truck():
    """The operator ends the first pass just after its scooping began (a curl the soil
    stopped, say), the bucket still open at its pull attitude. Lifted as it was, it poured its
    whole load out on the way to the truck (seed 3 of the benchmark: 0.83 m3 in one load). It
    curls on the way up first, and the load goes into the truck."""
    from daemon.shared.geometry import kinematics as kin

    seen = {"ended": None, "spilled_at_end": None, "bucket_at_end": None, "truck_at_end": None, "spilled_after": None}

    def on_step(t, ctl, sim):
        cycle, last = ctl.cycle, ctl.last
        led = sim.plant.ledger
        if seen["ended"] is None:
            if (cycle.phase.value == "excavate" and cycle.plan is not None and cycle.plan.segment_at(cycle.plan_t) == "scooping"
                    and last is not None and last.state is not None and last.state.tip_body is not None
                    and kin.mouth_angle_rad(last.state.tip_body.phi_rad) > 1.2):
                cycle.end_pass()
                seen.update(ended=t, spilled_at_end=led.spilled_m3, bucket_at_end=led.bucket_m3, truck_at_end=led.truck_m3)
        elif seen["spilled_after"] is None and cycle.phase.value == "unload":
            seen["spilled_after"] = led.spilled_m3  # what fell on the way, before the dump

    run = run_job_lockstep(load_file(), _sim(), JOB, duration_s=20.0, on_step=on_step)
    ended = [e for e in run.cycle.events if e["event"] == "pass_ended"]
    assert seen["ended"] is not None and ended, seen
    assert ended[0]["curl"] is True  # curled on the way up, not lifted open
    assert seen["bucket_at_end"] > 0.3, seen  # a load worth carrying
    assert seen["spilled_after"] is not None, seen  # it reached the truck
    # on the way: at most a few litres (an open lift poured out all of it)
    assert seen["spilled_after"] - seen["spilled_at_end"] < 0.05, seen
    led = run.lockstep.sim.plant.ledger
    assert led.truck_m3 - seen["truck_at_end"] > 0.8 * seen["bucket_at_end"], (led.truck_m3, seen)
    assert run.summary["alarms"] == []


def test_a_plan_that_comes_late_holds_the_joints_and_is_not_a_fault():
    """Every plan made 70 ticks (0.7 s) after it was asked for, more than cycle.plan_late_s:
    the pattern, the depth change in the middle of the first pass, the way to the truck, the
    next pass. While the cycle waits it stays in its phase and the joints stand (a depth change
    asked with the bucket moving in the cut: the references stop where they are and the joints
    brake to them), each wait is a plan_late event, then plan_made; nothing faults, and the job
    goes on cycle after cycle."""
    from daemon.cycle.planner import InlinePlanner

    waits: list[tuple[float, str, str, dict]] = []

    def on_step(t_s, controller, sim):
        cycle = controller.cycle
        if cycle.planning is not None and abs(t_s * 100 - round(t_s * 100)) < 1e-6:
            waits.append((t_s, cycle.planning, cycle.phase.value, {n: j.rate_rad_s for n, j in sim.joints.items()}))

    run = run_job_lockstep(load_file(), _sim(), JOB, duration_s=45.0, depth_changes=[(1, 0.3)],
                           planner=InlinePlanner(latency_polls=70), on_step=on_step)
    s, cycle = run.summary, run.cycle
    assert s["alarms"] == [] and s["cycles"] >= 1, (s["alarms"], s["state"], s["reason"])
    late = [e for e in cycle.events if e["event"] == "plan_late"]
    kinds = {e["plan"] for e in late}
    assert {"select_pattern", "set_depth", "loading", "next_pass"} <= kinds, kinds
    assert len([e for e in cycle.events if e["event"] == "plan_made"]) == len(late) == cycle.asker.plans_late
    assert all(e["waited_s"] >= cycle.cfg.plan_late_s for e in late)
    # the depth change: asked in the cut, with the front moving; the phase stays, the front stops
    depth_wait = [w for w in waits if w[1] == "set_depth"]
    assert depth_wait and {w[2] for w in depth_wait} == {"excavate"}
    t0 = depth_wait[0][0]
    moving = max(abs(depth_wait[0][3][n]) for n in ("boom", "arm", "bucket"))
    settled = [w for w in depth_wait if w[0] >= t0 + 0.4]
    assert settled and max(abs(w[3][n]) for w in settled for n in ("boom", "arm", "bucket")) < 0.02, (moving, settled[-1])
    assert moving > 0.05, "the front was moving when the depth change was asked"
    assert s["state"] == "working" and run.lockstep.controller.tick_fn.lifecycle is Lifecycle.ACTIVE


@pytest.mark.timeout(1200)
def test_the_whole_demo_job_in_lockstep_reaches_its_end():
    """The demo job from the first pass to the job's end, as `backhoe demo --lockstep` digs it
    (about 15-25 cycles): the region taken down to the design without a fault or an alarm,
    the whole bucket never more than 3 cm below the design, every plan made (the inline
    planner: at once), the truck loaded. A whole job is a test now that lockstep runs it at
    about 10x real time (BENCHMARKS.md)."""
    run = run_job_lockstep(load_file(), _sim(), JOB, duration_s=900.0)
    s, cycle = run.summary, run.cycle
    assert s["state"] == "done", (s["state"], s["reason"], s["sim_seconds"])
    assert s["alarms"] == [] and cycle.asker.plans_late == 0 and cycle.planning is None
    assert s["cycles"] >= 10 and s["volume_m3"] > 4.0 and s["truck_m3"] > 3.0
    assert s["overdig_bucket_m"] <= 0.03
    assert (s["remaining_m3"] or 0.0) < 1.5


@pytest.mark.timeout(600)
def test_a_way_to_the_truck_from_the_edge_of_the_reach_eases_the_bucket_for_the_arm(tmp_path):
    """The 13 t on a 0.5 m floor at 330 deg (bench matrix): its third pass ends far out, and the
    way to the truck, rising straight up from there at the pass's attitude, needed the arm
    0.1 deg past its limit: the way was refused and the job ended after 2 cycles. The travel
    now eases such an attitude toward the one that brings the wrist nearest the boom foot, and
    the job goes on."""
    from bench.bench_matrix import _write_case

    path = _write_case(tmp_path, "13 t", "floor 0.5 m at 330 deg", "trench", None, extent_m=None)  # the whole floor
    sim = sim_config.load_file(CONFIG_DIR / "sim-13t.toml", list(sim_config.EXAMPLE_SITE_OVERRIDES))
    run = run_job_lockstep(load_file(CONFIG_DIR / "machine-13t.toml"), sim, path, duration_s=80.0)
    s = run.summary
    assert s["state"] in ("working", "done") and s["cycles"] >= 3, (s["state"], s["cycles"], s["reason"])
    assert not any("no way to the truck" in (e.get("reason") or "") for e in run.cycle.events)


def test_the_job_stopping_only_where_something_happens_digs_as_a_step_at_a_time():
    """`run_job_lockstep`'s own hooks (the truth's 10 ms samples, the progress each second)
    say when they next have work, so the run stops on few physics steps; a hook of the
    caller's without `on_step_due` makes it stop on every one. Both dig the same job to the
    bit: the same summary, the truth's over-dig and the fill of the first scoop (both from its
    samples) included, and the same progress calls."""
    import json

    def run(on_step):
        seconds = []
        job = run_job_lockstep(load_file(), _sim(), JOB, duration_s=16.0, on_step=on_step,
                               progress=lambda t, cycle: seconds.append((t, cycle.phase.value)))
        summary = {k: v for k, v in job.summary.items() if k not in ("wall_seconds", "realtime_factor")}
        return json.dumps(summary, sort_keys=True, default=repr), seconds, job

    fast, fast_seconds, job = run(None)
    slow, slow_seconds, _ = run(lambda t, controller, sim: None)
    assert fast == slow
    assert fast_seconds == slow_seconds and len(fast_seconds) == 16
    assert job.summary["fill_factor"]["per_cycle"], "the first scoop ended within the run"
