"""Each injected fault of sim.faults produces its effect on the bus (SimMachine alone)."""

from __future__ import annotations

import dataclasses

import pytest

from drivers.machine import codec_for
from drivers.readings import EncoderReading, EstopState, FailSafeMode, NmtCommand, ValveCommand, ValveState
from sim.faults import FaultError, parse_spec
from sim.machine import SimMachine


def sim_machine(settings, sim_settings, inject=""):
    from daemon.shared.settings import load_site_file

    sim = dataclasses.replace(sim_settings, faults=dataclasses.replace(sim_settings.faults, inject=inject))
    m = SimMachine(settings, sim, codec_for(settings), load_site_file())
    codec = codec_for(settings)
    m.receive(codec.encode_nmt(NmtCommand.START, 0), 0.0)
    return m, codec


def drive(m, codec, seconds, valves=None, t0=0.0):
    """Keep a controller's heartbeat and valve commands going; return decoded readings."""
    readings, raw = [], []
    valves = valves or {}
    for k in range(1, int(round(seconds / 0.001)) + 1):
        t = t0 + k * 0.001
        if k % 10 == 0:
            m.receive(codec.encode_heartbeat(k // 100 % 250), t) if k % 100 == 0 else None
            for v in (1, 2, 3, 4):
                pct = valves.get(v, 0.0)
                state = ValveState.EXTEND if pct > 0 else ValveState.RETRACT if pct < 0 else ValveState.BLOCK
                m.receive(codec.encode_valve_command(ValveCommand(v, abs(pct), state, FailSafeMode.BLOCK)), t)
        m.advance_to(t)
        for f in m.take_frames():
            raw.append((t, f))
            r = codec.decode(f, t)
            if r is not None:
                readings.append((t, r))
    return readings, raw


def of(readings, cls):
    return [r for _, r in readings if isinstance(r, cls)]


def test_specs_parse_and_bad_ones_are_refused():
    f = parse_spec("valve.arm.stuck_open=0.4@3+1.5")
    assert (f.target, f.joint, f.kind, f.value, f.start_s, f.duration_s) == ("valve", "arm", "stuck_open", 0.4, 3.0, 1.5)
    assert f.active(3.5) and not f.active(2.9) and not f.active(4.6)
    for bad in ("encoder.knee.silent", "frames.lost=2", "gnss.fix=great", "estop.pressed=1", "what"):
        with pytest.raises(FaultError):
            parse_spec(bad)


def test_encoder_silent_sends_nothing(settings, sim_settings):
    m, codec = sim_machine(settings, sim_settings, "encoder.boom.silent@0.5")
    readings, _ = drive(m, codec, 1.0)
    node = settings.joints.boom.encoder_node
    boom = [t for t, r in readings if isinstance(r, EncoderReading) and r.node_id == node]
    assert boom and max(boom) < 0.51


def test_encoder_stuck_reports_a_frozen_angle(settings, sim_settings):
    m, codec = sim_machine(settings, sim_settings, "encoder.arm.stuck=-1.0")
    readings, _ = drive(m, codec, 0.5)
    node = settings.joints.arm.encoder_node
    angles = {round(r.angle_rad, 6) for r in of(readings, EncoderReading) if r.node_id == node}
    assert len(angles) == 1 and abs(angles.pop() + 1.0) < 1e-4


def test_encoder_noisy_spreads_the_angle(settings, sim_settings):
    import numpy as np

    m, codec = sim_machine(settings, sim_settings, "encoder.bucket.noisy=0.01")
    readings, _ = drive(m, codec, 1.0)
    node = settings.joints.bucket.encoder_node
    angles = np.array([r.angle_rad for r in of(readings, EncoderReading) if r.node_id == node])
    assert 0.005 < angles.std() < 0.02


def test_valve_stuck_open_moves_the_joint_with_every_command_blocked(settings, sim_settings):
    m, codec = sim_machine(settings, sim_settings, "valve.arm.stuck_open=0.6")
    before = m.joints["arm"].angle_rad
    drive(m, codec, 1.0)
    assert m.joints["arm"].angle_rad - before > 0.1
    assert m.joints["arm"].spool > 0.5  # and the valve node reports the flow


def test_valve_stuck_closed_ignores_commands(settings, sim_settings):
    m, codec = sim_machine(settings, sim_settings, "valve.boom.stuck_closed")
    before = m.joints["boom"].angle_rad
    drive(m, codec, 1.0, valves={1: 80.0})
    assert m.joints["boom"].angle_rad == pytest.approx(before, abs=1e-9)


def test_frames_lost_drops_a_share(settings, sim_settings):
    _, raw_ok = drive(*sim_machine(settings, sim_settings), 1.0)
    m, codec = sim_machine(settings, sim_settings, "frames.lost=0.3")
    _, raw = drive(m, codec, 1.0)
    assert 0.6 < len(raw) / len(raw_ok) < 0.8
    assert m.faults.frames_lost > 0


def test_bus_errors_garble_frames_and_the_receiver_drops_them(settings, sim_settings):
    m, codec = sim_machine(settings, sim_settings, "bus.errors=0.2")
    readings, raw = drive(m, codec, 1.0)
    assert m.faults.frames_garbled > 0
    assert sum(codec.drops.values()) > 0


def test_gnss_float_and_no_fix(settings, sim_settings):
    m, codec = sim_machine(settings, sim_settings, "gnss.fix=rtk-float")
    assert m.fix() == "rtk-float"
    ok_readings, _ = drive(*sim_machine(settings, sim_settings), 1.2)
    assert "GnssRapidPosition" in {type(r).__name__ for _, r in ok_readings}
    m2, codec2 = sim_machine(settings, sim_settings, "gnss.fix=none")
    readings, raw = drive(m2, codec2, 1.2)
    kinds = {type(r).__name__ for _, r in readings}
    assert "GnssRapidPosition" not in kinds  # no rapid position without a fix
    assert m2.fix() == "none"


def test_estop_pressed_goes_out_on_the_bus(settings, sim_settings):
    from drivers.readings import EstopStatus as EstopReading

    m, codec = sim_machine(settings, sim_settings, "estop.pressed@0.3")
    readings, _ = drive(m, codec, 0.6)
    states = [(t, r.state) for t, r in readings if isinstance(r, EstopReading)]
    assert states[0][1] == EstopState.RELEASED and states[-1][1] == EstopState.PRESSED


@pytest.mark.parametrize("source", ["slope", "valve_flow", "estop", "gnss"])
def test_a_silenced_source_stops_sending(settings, sim_settings, source):
    m, codec = sim_machine(settings, sim_settings, f"{source}.silent@0.5+0.3")
    assert m.faults.find(0.6, source, "silent") is not None
    drive(m, codec, 0.6)
    assert source in m.silenced
    drive(m, codec, 0.4, t0=0.6)
    assert source not in m.silenced  # lifted when the fault ends


def test_run_time_injection(settings, sim_settings):
    m, codec = sim_machine(settings, sim_settings)
    drive(m, codec, 0.2)
    m.faults.inject("valve.bucket.stuck_open=-0.8", m.t_s - m.t0_s)
    before = m.joints["bucket"].angle_rad
    drive(m, codec, 0.5, t0=0.2)
    assert m.joints["bucket"].angle_rad < before - 0.05
