"""The plant's end stops and swing wrap, the spool overlap, and the simulated valve node's
fail-safe timeouts."""

from __future__ import annotations

import dataclasses
import math

import pytest

from drivers.readings import FailSafeMode, ValveState
from sim.hydraulics import flow_share
from sim.machine import make_plant
from sim.nodes import ValveNode


def unloaded(settings, sim_settings, **initial):
    """The hydraulic plant with no soil, started at `initial` joint angles (others 0)."""
    sim = dataclasses.replace(sim_settings, soil=dataclasses.replace(sim_settings.soil, enabled=False))
    p = make_plant(settings, sim, 0.0, 0.0, 0.0, 0.0)
    for name, angle in initial.items():
        p.joints[name].angle_rad = angle
    return p


def run(p, commands, seconds):
    for _ in range(int(round(seconds / p.step_s))):
        p.step(commands)


def test_overlap_passes_no_flow_and_saturates():
    assert flow_share(0.1, 0.1) == 0.0
    assert flow_share(-0.05, 0.1) == 0.0
    assert flow_share(0.55, 0.1) == pytest.approx(0.5)
    assert flow_share(-1.0, 0.1) == -1.0
    assert flow_share(3.0, 0.1) == 1.0


def test_a_command_inside_the_overlap_does_not_move_the_joint(settings, sim_settings):
    p = unloaded(settings, sim_settings)
    before = p.joints["arm"].angle_rad
    run(p, {"arm": 0.5 * sim_settings.plant.deadband_pct / 100.0}, 1.0)
    assert p.joints["arm"].angle_rad == before and p.joints["arm"].rate_rad_s == 0.0


@pytest.mark.parametrize("name, command", [("arm", 1.0), ("arm", -1.0), ("bucket", 1.0), ("boom", -1.0)])
def test_end_stops_hold_the_joint_and_are_reported(settings, sim_settings, name, command):
    spec = getattr(settings.joints, name)
    stop = spec.max_rad if command > 0 else spec.min_rad
    p = unloaded(settings, sim_settings, **{name: stop - math.copysign(0.02, command)})
    run(p, {name: command}, 1.0)
    joint = p.joints[name]
    assert joint.angle_rad == stop and joint.rate_rad_s == 0.0
    assert joint.at_end_stop == (1 if command > 0 else -1)
    run(p, {name: -command}, 0.3)  # and it leaves the stop the other way
    assert joint.at_end_stop == 0


def test_the_swing_is_continuous_and_wraps(settings, sim_settings):
    p = unloaded(settings, sim_settings, swing=math.pi - 0.01)
    run(p, {"swing": 1.0}, 2.0)
    swing = p.joints["swing"]
    assert -math.pi < swing.angle_rad <= math.pi
    assert swing.rate_rad_s > 0.0 and swing.angle_rad < 0.0  # past +pi, now counted from -pi
    assert swing.at_end_stop == 0


def live_node(t_s=0.0):
    node = ValveNode([1, 2], period_s=0.01, command_timeout_periods=3, heartbeat_timeout_s=0.3)
    node.on_heartbeat(251, t_s)
    node.on_command(1, 50.0, ValveState.EXTEND, FailSafeMode.BLOCK, t_s)
    node.update(t_s)
    return node


def test_valve_node_blocks_until_it_has_heard_command_and_heartbeat():
    node = ValveNode([1], period_s=0.01, command_timeout_periods=3, heartbeat_timeout_s=0.3)
    node.on_command(1, 50.0, ValveState.EXTEND, FailSafeMode.BLOCK, 0.0)
    node.update(0.0)
    assert node.output(1) == 0.0
    node.on_heartbeat(251, 0.0)
    node.update(0.0)
    assert node.output(1) == 0.5


@pytest.mark.safety
def test_valve_node_blocks_after_three_missed_command_periods():
    node = live_node()
    for t in (0.1, 0.2):  # the heartbeat goes on
        node.on_heartbeat(int(t * 10), t)
    node.update(0.030)
    assert node.output(1) == 0.5  # exactly 3 periods: still live
    node.update(0.031)
    assert node.output(1) == 0.0
    assert node.fail_safe_events == 1  # valve 2 was never commanded: Blocked all along


@pytest.mark.safety
def test_valve_node_blocks_when_the_heartbeat_stops_or_sticks():
    node = live_node()
    t = 0.0
    while t < 0.5:  # commands keep coming, heartbeat stuck at one sequence number
        t += 0.01
        node.on_command(1, 50.0, ValveState.EXTEND, FailSafeMode.BLOCK, t)
        if round(t * 100) % 10 == 0:
            node.on_heartbeat(7, t)
        node.update(t)
        if node.output(1) == 0.0:
            break
    # first heartbeat "7" at 0.1 s counts (new number); the repeats do not: Block 0.3 s later
    assert node.output(1) == 0.0
    assert t == pytest.approx(0.41, abs=0.011)


@pytest.mark.safety
def test_shutdown_heartbeat_blocks_at_once():
    node = live_node()
    node.on_heartbeat(255, 0.005)
    node.on_command(1, 50.0, ValveState.EXTEND, FailSafeMode.BLOCK, 0.006)
    node.update(0.006)
    assert node.output(1) == 0.0


def test_retract_and_block_states():
    node = live_node()
    node.on_command(1, 30.0, ValveState.RETRACT, FailSafeMode.BLOCK, 0.001)
    assert node.output(1) == -0.3
    node.on_command(1, 30.0, ValveState.BLOCK, FailSafeMode.BLOCK, 0.002)
    assert node.output(1) == 0.0
