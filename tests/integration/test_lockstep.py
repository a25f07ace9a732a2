"""Daemon and plant in one process, frames over python-can's virtual bus, lockstep clock."""

from __future__ import annotations

import math

import numpy as np
import pytest

from daemon.lockstep import run_lockstep
from daemon.loop import Controller
from daemon.operator.script import Move, ScriptedOperator
from daemon.safety.lifecycle import Lifecycle
from drivers.machine import codec_for
from drivers.readings import ValveCommandReading
from sim.machine import SimMachine

SETPOINTS = {"boom": 0.55, "arm": -1.10, "bucket": -0.40, "swing": -1.20}


@pytest.mark.parametrize("joint", list(SETPOINTS))
def test_each_joint_reaches_and_holds_its_setpoint(machine_class, joint):
    settings, sim_settings = machine_class  # each shipped machine class, on its own hydraulics
    move = Move(**{f"{joint}_rad": SETPOINTS[joint]}, hold_s=2.0, tolerance_rad=0.002)
    operator = ScriptedOperator([move], keep_holding=False)
    result = run_lockstep(settings, sim_settings, operator, 15.0, transport="virtual", until=lambda _: operator.finished)
    progress = operator.progress
    assert progress.state == "done", progress.reason
    distance = abs(SETPOINTS[joint] - result.angles_rad[joint][0])
    rate = getattr(settings.joints, joint).max_rate_rad_s
    # reached no slower than twice the time at 80 % of full rate, plus a second to settle
    assert progress.reached_s[0] < 2.0 * distance / (0.8 * rate) + 1.0
    # held: over the 2 s hold, the truth stays within 2 mrad of the setpoint
    t = np.asarray(result.t_s)
    angles = np.asarray(result.angles_rad[joint])
    t_reached = progress.t_reached_s  # on the lockstep clock, as the trace's times
    hold = angles[(t >= t_reached) & (t <= t_reached + 2.0)]
    assert hold.size > 150
    assert np.max(np.abs(hold - SETPOINTS[joint])) < 0.002
    # the other joints did not move
    for other in SETPOINTS:
        if other != joint:
            trace = np.asarray(result.angles_rad[other])
            # body-frame truth: the boom's includes the tilt, which the loop follows as the swing turns
            assert np.max(np.abs(trace - trace[0])) < 0.002
    assert result.controller.codec.drops.total() == 0, dict(result.controller.codec.drops)


def test_same_seed_same_run_and_another_seed_differs(settings, sim_settings):
    import dataclasses

    def run(seed):
        sim = dataclasses.replace(sim_settings, sim=dataclasses.replace(sim_settings.sim, seed=seed))
        op = ScriptedOperator([Move(boom_rad=0.4, arm_rad=-1.5, hold_s=0.2)], keep_holding=False)
        return run_lockstep(settings, sim, op, 6.0, until=lambda _: op.finished)

    a, b, c = run(3), run(3), run(4)
    assert a.t_s == b.t_s and a.angles_rad == b.angles_rad and a.flows_pct == b.flows_pct
    assert a.angles_rad != c.angles_rad


def test_starts_inactive_with_every_valve_blocked_and_moves_only_when_told(settings, sim_settings):
    from daemon.loop import HoldStill

    result = run_lockstep(settings, sim_settings, HoldStill(), 2.0, transport="virtual")
    assert set(result.lifecycle) == {"INACTIVE"}
    assert all(all(f == 0.0 for f in flows) for flows in result.flows_pct.values())
    assert result.sim.commands_received > 150  # Block frames kept coming, every tick
    assert result.sim.angles() == pytest.approx(
        {n: getattr(sim_settings.initial, f"{n}_rad") for n in SETPOINTS}, abs=1e-12
    )


def _lockstep_until_stop(settings, sim_settings, stop_at_s, drop, horizon_s=1.0):
    """Move the boom, then from `stop_at_s` drop the controller's frames that `drop(frame)`
    selects; return (sim, time at which the boom valve output went to 0)."""
    from daemon.shared.settings import load_site_file

    sim = SimMachine(settings, sim_settings, codec_for(settings), load_site_file())
    op = ScriptedOperator([Move(boom_rad=0.9, hold_s=5.0)])
    ctl = Controller(settings, codec_for(settings), op)
    decoder = codec_for(settings)
    for f in ctl.startup_frames(0.0):
        sim.receive(f, 0.0)
    t_last, blocked_at = 0.0, None
    for k in range(1, int((stop_at_s + horizon_s) / 0.001)):
        t = k * 0.001
        sim.advance_to(t)
        trigger = False
        for f in sim.take_frames():
            trigger = ctl.on_frame(f, t) or trigger
        if trigger or t - t_last >= 0.015:
            t_last = t
            for f in ctl.tick(t):
                if t >= stop_at_s and drop(f):
                    continue
                sim.receive(f, t)
        if t >= stop_at_s and blocked_at is None and sim.valves.output(1) == 0.0:
            blocked_at = t
            break
        if t < stop_at_s:
            assert t < 0.5 or sim.valves.output(1) != 0.0 or sim.joints["boom"].angle_rad > 0.89
    return sim, blocked_at


@pytest.mark.safety
def test_valve_node_blocks_when_the_controller_stops_sending(settings, sim_settings):
    sim, blocked_at = _lockstep_until_stop(settings, sim_settings, 1.0, drop=lambda f: True)
    assert sim.valves.output(1) == 0.0
    reaction = blocked_at - 1.0
    # 3 command periods (30 ms) after the last command, within one physics step
    assert 0.020 < reaction <= 0.031, reaction


@pytest.mark.safety
def test_valve_node_blocks_when_only_the_heartbeat_stops(settings, sim_settings):
    decoder = codec_for(settings)

    def is_heartbeat(frame):
        return frame.is_extended_id and (frame.arbitration_id >> 8) & 0x3FFFF == 0xF0E4

    sim, blocked_at = _lockstep_until_stop(settings, sim_settings, 1.0, drop=is_heartbeat)
    assert blocked_at is not None
    reaction = blocked_at - 1.0
    # the last heartbeat was at most 100 ms before the cut: Block 300 ms after it
    assert 0.2 <= reaction <= 0.301, reaction


@pytest.mark.safety
def test_a_silent_encoder_faults_the_controller_and_blocks_every_valve(settings, sim_settings):
    boom_node = settings.joints.boom.encoder_node
    op = ScriptedOperator([Move(boom_rad=0.9, swing_rad=1.0, hold_s=5.0)])
    silenced = {}

    def on_step(t, ctl, sim):
        if t >= 1.5 and not silenced:
            sim.encoders[boom_node][1].silent = True
            silenced["t"] = t
        if silenced and "blocked" not in silenced and all(v == 0.0 for v in sim.valve_outputs().values()):
            silenced["blocked"] = t

    result = run_lockstep(settings, sim_settings, op, 2.5, on_step=on_step)
    assert Lifecycle.FAULT.value in result.lifecycle
    assert result.controller.tick_fn.lifecycle is Lifecycle.FAULT  # latched
    reaction = silenced["blocked"] - silenced["t"]
    # silent for 3 periods (30 ms) is stale; Block goes out in that tick
    assert reaction <= 0.045, reaction
    (t_alarm, alarm), *_ = result.controller.alarms
    assert f"boom encoder (node {boom_node:#04x}): silent for" in alarm
    assert op.progress.state == "failed"


def test_source_staleness_counts_a_never_heard_source_from_the_start(settings, sim_settings):
    from daemon.loop import SensorCache

    cache = SensorCache(settings, codec_for(settings).periods_s)
    assert cache.stale(0.5, 3, t_start_s=0.0) == [
        name for name in cache.ages(0.5) if name != "gnss_position"
    ]  # a 1 Hz source is not stale half a second after start
    assert "gnss_position" in cache.stale(3.5, 3, t_start_s=0.0)
    result = run_lockstep(settings, sim_settings, ScriptedOperator([Move(boom_rad=0.3, hold_s=0.1)]), 3.5)
    assert result.controller.sensors.stale(3.5, 3, t_start_s=0.0) == []


def test_valve_commands_keep_their_period_when_sensor_sets_do_not_complete(settings, sim_settings):
    """A third of the simulator's frames lost for 2 s: many sets of joint readings never
    complete, and the ticks that should have run on them run on the tick schedule instead, a
    little after their due time, with the valve commands: their period stays 10 ms on average
    (within 1 %), no gap is longer than the schedule's grace allows, no tick counts as late,
    and the heartbeat keeps its own 100 ms schedule."""
    import dataclasses

    from daemon.loop import GRACE_PERIODS

    faulty = dataclasses.replace(sim_settings, faults=dataclasses.replace(sim_settings.faults, inject="frames.lost=0.33@1.0+2.0"))
    streaks, heartbeats = [], []

    def on_step(t, ctl, sim):
        streaks.append(ctl.tick_fn.supervisor.overrun_streak)
        if not heartbeats or heartbeats[-1][1] != ctl.t_heartbeat_due_s:  # the tick just now sent one
            heartbeats.append((t, ctl.t_heartbeat_due_s))

    result = run_lockstep(settings, faulty, ScriptedOperator([]), 3.5, on_step=on_step)
    sim = result.sim
    assert sim.faults.frames_lost > 100
    period = settings.control.period_s
    t = np.asarray(result.t_s)
    t = t[(t >= 1.0) & (t <= 3.0)]
    gaps = np.diff(t)
    assert abs(gaps.mean() - period) < 0.01 * period, gaps.mean()
    assert gaps.max() <= period * (1.0 + GRACE_PERIODS) + sim.step_s + 1e-9, gaps.max()
    assert len(set(np.round(gaps, 4))) > 1, "some ticks ran on the schedule, not on a set"
    assert max(streaks) == 0
    assert sim.valves.fail_safe_events == 0, "the valve node never timed out on the commands"
    beats = np.diff([t for t, _ in heartbeats if 1.0 <= t <= 3.0])
    hb = settings.valves.heartbeat_period_s
    assert abs(beats.mean() - hb) < 0.01 * hb and beats.max() <= hb + 0.5 * period + 1e-9, beats


def _late_host(t_s: float) -> float:
    return 0.004 if 1.0 <= t_s < 1.6 else 0.0


@pytest.mark.parametrize("options", [
    {},
    {"frame_delay_s": (0.003, 0.002)},
    {"host_delay_s": _late_host},
    {"transport": "virtual"},
], ids=["direct", "frame_delay", "host_delay", "virtual"])
def test_stopping_only_where_something_happens_is_a_step_at_a_time(settings, sim_settings, options):
    """`run_lockstep` stops only on the physics steps at which something can happen; an
    `on_step` hook without `on_step_due` makes it stop on every one, as it did before it
    skipped any. Both give the same run to the bit: every tick's time, truth, flows and
    lifecycle, and the plant where it ends, with frames held back, with a late host and over
    the virtual buses."""

    def run(on_step):
        op = ScriptedOperator([Move(boom_rad=0.5, arm_rad=-1.4, swing_rad=0.3, hold_s=2.0)], keep_holding=False)
        return run_lockstep(settings, sim_settings, op, 4.0, until=lambda _: op.finished, on_step=on_step, **options)

    every: list[float] = []
    stepped = run(None)
    each = run(lambda t, ctl, sim: every.append(t))
    assert len(every) == round(each.sim_seconds / each.sim.step_s)  # each step was visited
    assert stepped.sim.steps == each.sim.steps and stepped.sim.t_s == each.sim.t_s
    assert stepped.t_s == each.t_s and len(stepped.t_s) > 300
    assert stepped.angles_rad == each.angles_rad and stepped.flows_pct == each.flows_pct
    assert stepped.lifecycle == each.lifecycle and "ACTIVE" in stepped.lifecycle
    assert stepped.sim.angles() == each.sim.angles() and stepped.sim.valve_outputs() == each.sim.valve_outputs()
    assert stepped.sim.commands_received == each.sim.commands_received > 300
    assert stepped.controller.alarms == each.controller.alarms


def test_on_step_due_brings_the_hook_on_the_step_it_asks_for(settings, sim_settings):
    """With `on_step_due`, the hook runs on the steps the run stops on anyway (far fewer than
    all) and on the first step at or after the time it asks for, and never waits past it."""
    op = ScriptedOperator([Move(boom_rad=0.5, hold_s=0.2)], keep_holding=False)
    asked = [0.5005, 1.2345, 1.9999]
    seen: list[float] = []

    def on_step(t, ctl, sim):
        seen.append(t)
        if asked and t >= asked[0]:
            asked.pop(0)

    result = run_lockstep(settings, sim_settings, op, 2.0, on_step=on_step,
                          on_step_due=lambda: asked[0] if asked else math.inf)
    step_s = result.sim.step_s
    assert not asked
    for t_due, t_first in ((0.5005, 0.501), (1.2345, 1.235), (1.9999, 2.0)):
        assert min(t for t in seen if t >= t_due) == pytest.approx(t_first, abs=1e-9)
    assert len(seen) < 0.5 * round(2.0 / step_s)
    assert seen[-1] == pytest.approx(2.0, abs=1e-9)


def test_each_bus_carries_its_devices_under_40_percent_load(settings, sim_settings):
    """Every joint moving, frames over one virtual bus per [can.buses] table: each reading
    reaches the controller through its own bus (nothing dropped, the machine works), and each
    bus's load with worst-case bit stuffing stays under 40 % (docs/can-bus.md, bus load)."""
    op = ScriptedOperator([Move(boom_rad=0.6, arm_rad=-1.2, bucket_rad=-0.5, swing_rad=0.8, hold_s=0.5)], keep_holding=True)
    result = run_lockstep(settings, sim_settings, op, 6.0, transport="virtual")
    assert "ACTIVE" in result.lifecycle and result.controller.codec.drops.total() == 0, dict(result.controller.codec.drops)
    assert set(result.bus_load_pct) == {"sensor", "isobus"}
    for name, (nominal, stuffed) in result.bus_load_pct.items():
        assert 5.0 < nominal < stuffed < 40.0, (name, result.bus_load_pct)


def test_one_bus_for_everything_works_the_same(settings, sim_settings):
    """The machine file's single-bus form (one [can.buses] table, no [can.devices]) runs the
    same move to the same result as the two buses."""
    import dataclasses

    from daemon.shared.settings import CanBus, CanDevices
    from daemon.shared.settings_schema import NamedTables

    one = dataclasses.replace(settings, can=dataclasses.replace(settings.can, buses=NamedTables(can=CanBus()), devices=CanDevices()))

    def run(st):
        op = ScriptedOperator([Move(boom_rad=0.5, swing_rad=0.4, hold_s=0.3)], keep_holding=False)
        return run_lockstep(st, sim_settings, op, 5.0, transport="virtual", until=lambda _: op.finished)

    two, single = run(settings), run(one)
    assert list(single.bus_load_pct) == ["can"]
    assert single.angles_rad == two.angles_rad and single.flows_pct == two.flows_pct
    # the same frames, counted once on one bus or split over two (bits per second: load x bit rate)
    split = sum(nominal * settings.can.buses[name].bitrate for name, (nominal, _) in two.bus_load_pct.items())
    assert single.bus_load_pct["can"][0] * one.can.buses["can"].bitrate == pytest.approx(split, rel=0.01)


_IMPORTS_IN_TICKS = """
import sys
import daemon.loop as loop
seen, ticks, phases = [], [0], set()
tick = loop.Controller.tick
def watched(self, t_s):
    before = set(sys.modules)
    out = tick(self, t_s)
    seen.extend(sorted(set(sys.modules) - before))
    ticks[0] += 1
    phases.add(self.cycle.phase.value if self.cycle is not None else None)
    return out
loop.Controller.tick = watched
from daemon.lockstep import run_job_lockstep
from daemon.shared.settings import CONFIG_DIR, load_file
from sim import settings as sim_config
run = run_job_lockstep(load_file(), sim_config.load_file(None, list(sim_config.EXAMPLE_SITE_OVERRIDES)),
                       CONFIG_DIR / "demo-job.toml", duration_s=15.0)
assert ticks[0] >= 1500 and {"travel", "excavate"} <= phases, (ticks, phases)
print("imported in ticks:", seen)
"""


def test_no_module_is_imported_inside_a_tick():
    """A module imported lazily on first use costs its import inside the tick that first uses
    it (numpy.ma, which np.unique imports on its first call, took 10-30 ms in the first tick
    that built a patch of the design for design protection). In a fresh interpreter, the demo
    job's first 15 s in lockstep (the job selected, travel, a pass: every stage and design
    protection at work) import nothing inside Controller.tick."""
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", _IMPORTS_IN_TICKS], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "imported in ticks: []" in out.stdout, out.stdout[-2000:]
