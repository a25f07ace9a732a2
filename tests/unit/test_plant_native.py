"""The plant's C step (sim/_native.c) gives the floats of its Python step (sim/plant.py), to the
bit, and many steps in one call give what a step at a time gives.

The same scripted sequence runs on a plant with the C step and on one without it (the module's
handle set to None, as where the extension is not built): the scripted dig of `run_dig` (soil
contact, a full bucket swung to the truck and dumped), then all valves open at once (the
pump's flow and its power limit), the boom, arm and bucket against their end stops, a stuck
spool and a stuck swing valve, and a loaded bucket swung. Every joint, spool, function state
and plant figure is compared after every step of the sequence with float.hex (so -0.0 is not
0.0), and the terrain grid cell by cell. What Python writes between calls (a joint's angle, a
refreshed terrain) the C step takes; its math.hypot is CPython's. SimMachine.advance_to gives
the same frames and plant a step per call and many steps per call (either step).
"""

from __future__ import annotations

import math
import random

import numpy as np
import pytest

import sim.plant as plant_module
from daemon.shared.settings import JOINT_NAMES, load_site_file
from drivers.machine import codec_for
from drivers.readings import FailSafeMode, NmtCommand, ValveCommand, ValveState
from sim.lockstep import run_dig
from sim.machine import SimMachine, make_plant

native = plant_module._native
needs_c = pytest.mark.skipif(native is None, reason="the C step is not built (sim/_native.c)")


def bits(values) -> list:
    return [v.hex() if isinstance(v, float) else v for v in values]


def state(p) -> list:
    """Everything a reader of the plant sees, as bits."""
    led = p.ledger
    out = [p.t_s, p.steps, p.pump_factor, p.pump_power_w, p.soil_force_n, p.cut_depth_m, p.payload_kg, p._extra_inertia,
           p.swing.rate_rad_s, p.swing.pressure_pa, led.removed_m3, led.bucket_m3, led.truck_m3, led.spilled_m3]
    for name in JOINT_NAMES:
        j = p.joints[name]
        out += [j.angle_rad, j.rate_rad_s, j.spool, j.at_end_stop]
    for f in p.functions.values():
        out += [f.state.flow_m3_s, f.state.stalled, f.state.inlet_pa, f.state.outlet_pa]
    return bits(out)


def dig_both(monkeypatch, settings, sim, seconds):
    """`run_dig` with the C step and with the Python step."""
    with_c = run_dig(settings, sim, seconds, record=True)
    with monkeypatch.context() as m:
        m.setattr(plant_module, "_native", None)
        in_python = run_dig(settings, sim, seconds, record=True)
    assert with_c.plant._core is not None and in_python.plant._core is None
    return with_c, in_python


@needs_c
def test_the_c_step_gives_the_python_steps_floats(monkeypatch, machine_class):
    settings, sim = machine_class
    with_c, in_python = dig_both(monkeypatch, settings, sim, 30.0)
    a, b = with_c.plant, in_python.plant
    trace = in_python.trace
    # the dig touched the soil, filled the bucket and swung it to the truck
    assert max(trace["soil_force_n"]) > 10e3 and max(trace["bucket_m3"]) > 0.2 and b.ledger.truck_m3 > 0.2
    assert with_c.trace == trace
    assert state(a) == state(b)
    assert np.array_equal(a.terrain.heights_m, b.terrain.heights_m)
    assert np.array_equal(a.truck.load, b.truck.load)

    seen = {"flow limit": 0, "power limit": 0, "end stop": 0, "stuck": 0, "loaded swing": 0}
    available_w = b._available_w

    def steps(commands, seconds, each=None):
        for _ in range(int(round(seconds / b.step_s))):
            a.step(commands)
            b.step(commands)
            assert state(a) == state(b)
            if b.pump_factor < 1.0:
                seen["power limit" if abs(b.pump_power_w - available_w) < 1e-6 * available_w else "flow limit"] += 1
            seen["end stop"] += any(j.at_end_stop for j in b.joints.values())
            if each is not None:
                each()

    steps({"boom": 1.0, "arm": 1.0, "bucket": 1.0, "swing": 1.0}, 1.5)
    steps({"boom": -1.0, "arm": -1.0, "bucket": -1.0, "swing": -1.0}, 1.5)
    steps({"boom": 1.0}, 3.0)
    steps({"arm": 1.0, "bucket": 1.0}, 4.0)
    for p in (a, b):
        p.functions["boom"].stuck = -0.8
        p.swing.stuck = 0.7
    boom_before = b.joints["boom"].angle_rad

    def stuck():
        seen["stuck"] += b.joints["boom"].angle_rad < boom_before and b.swing.rate_rad_s > 0.0

    steps({}, 1.5, stuck)
    for p in (a, b):
        p.functions["boom"].stuck = p.swing.stuck = None
        p.ledger.bucket_m3 = 0.6
    steps({"boom": 0.5, "bucket": 1.0}, 1.0)

    def loaded():
        seen["loaded swing"] += b.payload_kg > 0.0 and b._extra_inertia > 0.0 and b.swing.pressure_pa > 0.0

    steps({"swing": -1.0}, 2.0, loaded)
    steps({"swing": 1.0, "arm": -0.6}, 1.0, loaded)
    assert all(seen.values()), seen
    assert np.array_equal(a.terrain.heights_m, b.terrain.heights_m)


@needs_c
def test_the_c_step_takes_python_writes_between_calls(settings, sim_settings, monkeypatch):
    """A joint put somewhere else, a raised terrain with its ceiling refreshed: both steps go
    on from there."""
    a = make_plant(settings, sim_settings, 0.0, 0.0, 0.0, 0.0)
    with monkeypatch.context() as m:
        m.setattr(plant_module, "_native", None)
        b = make_plant(settings, sim_settings, 0.0, 0.0, 0.0, 0.0)
    assert a._core is not None and b._core is None
    for p in (a, b):
        p.joints["arm"].angle_rad = p.joints["arm"].max_rad - 0.01
        p.joints["swing"].angle_rad = math.pi - 0.001
        p.run({"arm": 1.0, "swing": 1.0}, 300)
        p.terrain.heights_m += 0.25
        p.terrain.max_height_m += 0.25
        p.terrain.refresh_ceiling()
        p.run({"boom": -1.0, "arm": -1.0}, 1500)
    assert state(a) == state(b)
    assert b.joints["swing"].angle_rad < 0.0 and b.cut_depth_m > 0.0


@needs_c
def test_hypot_is_pythons():
    rng = random.Random(5)
    edges = [0.0, -0.0, 5e-324, 2.2250738585072014e-308, 1e-310, 1.0, 3.0, 4.0, 1e308, 1.7976931348623157e308,
             math.inf, -math.inf, math.nan]
    pairs = [(x, y) for x in edges for y in edges]
    for _ in range(100_000):
        e1, e2 = rng.randint(-40, 40), rng.randint(-40, 40)
        pairs.append((rng.uniform(-1.0, 1.0) * 2.0**e1, rng.uniform(-1.0, 1.0) * 2.0**e2))
    for x, y in pairs:
        assert native.hypot(x, y).hex() == math.hypot(x, y).hex(), (x, y)


def drive(m: SimMachine, codec, until_s: float, advance_every_ms: int) -> tuple[list, list]:
    """A controller's heartbeat every 100 ms and valve commands every 10 ms until 1.5 s, then
    silence; the machine advanced at every frame sent to it and every `advance_every_ms`.
    Returns the frames it sent, in order, and the plant's state every 50 ms."""
    frames, states = [], []
    for k in range(1, int(round(until_s / 0.001)) + 1):
        t = k * 0.001
        if k % 10 == 0 and k <= 1500:
            if k % 100 == 0:
                m.receive(codec.encode_heartbeat(k // 100 % 250), t)
            for v in (1, 2, 3, 4):
                pct = 60.0 * math.sin(0.002 * k + v)
                state_ = ValveState.EXTEND if pct > 0 else ValveState.RETRACT
                m.receive(codec.encode_valve_command(ValveCommand(v, abs(pct), state_, FailSafeMode.BLOCK)), t)
        if k % advance_every_ms == 0:
            m.advance_to(t)
            frames += [(f.arbitration_id, bytes(f.data)) for f in m.take_frames()]
        if k % 50 == 0:
            states.append(state(m.plant))
    return frames, states


def test_many_steps_in_one_call_are_a_step_at_a_time(settings, sim_settings):
    """SimMachine.advance_to a step per call and 50 ms per call give the same frames and the
    same plant, through the valves' timeouts after the commands stop."""
    runs = []
    for every_ms in (1, 50):
        m = SimMachine(settings, sim_settings, codec_for(settings), load_site_file())
        codec = codec_for(settings)
        m.receive(codec.encode_nmt(NmtCommand.START, 0), 0.0)
        runs.append((*drive(m, codec, 2.2, every_ms), m.valves.fail_safe_events))
    (frames_1, states_1, events_1), (frames_50, states_50, events_50) = runs
    assert events_1 == events_50 >= 1  # the commands' timeout fell
    assert len(frames_1) > 1000 and frames_1 == frames_50
    assert states_1 == states_50
