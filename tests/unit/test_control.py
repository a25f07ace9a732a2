"""PID with deadband compensation and anti-windup; the ramped reference."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, strategies as st

from daemon.control.pid import JointPid, compensate_deadband
from daemon.control.reference import RampReference
from daemon.estimation.state import stopping_distance_rad
from daemon.shared.settings import Pid


def test_deadband_compensation_skips_the_overlap():
    assert compensate_deadband(0.0, 10.0, 100.0) == 0.0
    assert compensate_deadband(1.0, 10.0, 100.0) == pytest.approx(10.9)
    assert compensate_deadband(-50.0, 10.0, 100.0) == pytest.approx(-55.0)
    assert compensate_deadband(100.0, 10.0, 80.0) == 80.0
    assert compensate_deadband(math.nan, 10.0, 100.0) == 0.0


@given(st.floats(-100, 100), st.floats(0, 40))
def test_compensation_is_monotonic_and_bounded(demand, deadband):
    out = compensate_deadband(demand, deadband, 100.0)
    assert abs(out) <= 100.0
    assert out == 0.0 or (out > 0) == (demand > 0)
    assert abs(compensate_deadband(demand * 0.5, deadband, 100.0)) <= abs(out) + 1e-9


def make_pid(settings, **kw):
    base = dict(kp_pct_per_rad=400.0, ki_pct_per_rad_s=100.0, kd_pct_s_per_rad=0.0, integral_limit_pct=20.0, tolerance_rad=0.001)
    base.update(kw)
    return JointPid(Pid(**base), settings.joints.boom, settings.valves)


def test_within_tolerance_the_valve_stays_closed(settings):
    pid = make_pid(settings)
    assert pid.step(0.3005, 0.0, 0.3, 0.01) == 0.0


def test_proportional_action_and_sign(settings):
    pid = make_pid(settings, ki_pct_per_rad_s=0.0)
    # 0.05 rad error -> 20 % demand -> 10 + 20 * 0.9 = 28 % with a 10 % deadband
    assert pid.step(0.35, 0.0, 0.30, 0.01) == pytest.approx(28.0)
    assert pid.step(0.25, 0.0, 0.30, 0.01) == pytest.approx(-28.0)


def test_feedforward_of_the_reference_rate(settings):
    pid = make_pid(settings, kp_pct_per_rad=0.0, ki_pct_per_rad_s=0.0)
    rate = 0.5 * settings.joints.boom.max_rate_rad_s
    assert pid.step(0.3, rate, 0.3, 0.01) == pytest.approx(10.0 + 50.0 * 0.9)


def test_anti_windup_bounds_the_integral_while_saturated(settings):
    pid = make_pid(settings, ki_pct_per_rad_s=1000.0)
    for _ in range(1000):
        out = pid.step(1.0, 0.0, 0.0, 0.01)  # a stuck joint: large error for 10 s
    assert out == 100.0
    assert abs(pid.integral_pct) <= 20.0
    # Once the error reverses, the output follows within one tick instead of unwinding for seconds.
    assert pid.step(0.0, 0.0, 0.05, 0.01) < 0.0


def test_continuous_joint_error_takes_the_short_way(settings):
    pid = JointPid(Pid(kp_pct_per_rad=100.0), settings.joints.swing, settings.valves)
    assert pid.error(math.pi - 0.1, -math.pi + 0.1) == pytest.approx(-0.2)


def test_ramp_respects_rate_and_acceleration_and_lands_exactly():
    ref = RampReference(max_rate_rad_s=0.5, max_accel_rad_s2=1.0)
    ref.reset(0.0)
    rates, angles = [0.0], [0.0]
    for _ in range(600):
        angle, rate = ref.step(1.2, 0.01)
        angles.append(angle)
        rates.append(rate)
    assert max(abs(r) for r in rates) <= 0.5 + 1e-12
    assert max(abs(b - a) for a, b in zip(rates, rates[1:])) <= 1.0 * 0.01 + 1e-12
    assert angles[-1] == 1.2 and rates[-1] == 0.0
    assert all(b >= a for a, b in zip(angles, angles[1:]))  # no overshoot


def test_ramp_on_a_continuous_joint_wraps():
    ref = RampReference(1.0, 2.0, continuous=True)
    ref.reset(math.pi - 0.05)
    for _ in range(200):
        angle, _ = ref.step(-math.pi + 0.05, 0.01)
    assert angle == pytest.approx(-math.pi + 0.05)


def test_a_slower_joint_holds_the_ramp_back_within_the_lead():
    ref = RampReference(max_rate_rad_s=1.0, max_accel_rad_s2=2.0, continuous=True)
    ref.reset(0.0)
    joint, lead = 0.0, 0.06
    for _ in range(300):  # the joint accelerates at a quarter of the ramp's figure
        ref.step(2.0, 0.01)
        ref.hold_within(joint, 0.0, lead)
        joint += 0.25 * (ref.angle_rad - joint)
        assert abs(ref.angle_rad - joint) <= lead + 1e-12
    assert ref.angle_rad == pytest.approx(2.0)  # it still gets there
    assert ref.hold_within(ref.angle_rad, 0.0, lead) is False  # within the lead: untouched
    ref.reset(math.pi - 0.01)  # across the wrap, the short way round
    assert ref.hold_within(-math.pi + 0.2, 0.0, 0.06)
    assert ref.angle_rad == pytest.approx(math.remainder(-math.pi + 0.2 - 0.06, 2 * math.pi))


def test_a_ramp_braking_softer_than_it_accelerates_starts_braking_early_enough_for_a_slow_braking_joint():
    def run(brake):
        ref = RampReference(max_rate_rad_s=1.1, max_accel_rad_s2=0.8, brake_rad_s2=brake)
        ref.reset(0.0)
        angle = rate = peak = 0.0
        late = [(0.0, 0.0)] * 10
        for _ in range(800):  # a loaded swing: its loop sees the ramp 0.1 s late, it turns at most 0.6 rad/s2
            ref.step(1.57, 0.01)
            ref.hold_within(angle, rate, 0.05)  # as the work cycle holds its swing ramp
            late.append((ref.angle_rad, ref.rate_rad_s))
            r_angle, r_rate = late.pop(0)
            want = r_rate + 3.0 * (r_angle - angle)
            rate += max(-0.6 * 0.01, min(0.6 * 0.01, want - rate))
            angle += rate * 0.01
            peak = max(peak, angle)
        return peak - 1.57, ref

    overshoot_rated, _ = run(None)
    overshoot, ref = run(0.48)
    assert ref.brake == 0.48 and ref.angle_rad == pytest.approx(1.57)
    assert overshoot_rated > 0.05  # braking at the rated 0.8, the joint runs on past the target
    assert overshoot < 0.005
    assert RampReference(1.0, 0.8, brake_rad_s2=2.0).brake == 0.8  # never harder than the acceleration


def test_a_ramp_with_a_latency_never_runs_where_a_stop_that_late_would_pass_its_setpoint():
    """The supervisor judges a zone where the joint would stop if it ran on `latency` at its
    rate and then braked: a ramp planned with that latency never runs where that stop passes
    the setpoint; the plain one does, by its rate times the latency, as it starts braking."""
    slack = 0.012

    def worst_overshoot(latency, brake=None):
        ref = RampReference(max_rate_rad_s=1.1, max_accel_rad_s2=0.8, brake_rad_s2=brake, continuous=True)
        ref.latency_s, ref.latency_slack_rad = latency, slack
        ref.reset(0.0)
        worst, t, landed = -math.inf, 0.0, None
        while t < 10.0:
            angle, rate = ref.step(1.7, 0.01)
            judged = angle + stopping_distance_rad(rate, 0.2, 0.8)  # the supervisor's judgement of the stop
            worst = max(worst, judged - 1.7)
            t += 0.01
            if landed is None and ref.angle_rad == pytest.approx(1.7, abs=1e-12) and ref.rate_rad_s == 0.0:
                landed = t
        return worst, landed

    tick = 0.5 * 1.1 * 0.01  # half a tick's travel at the top rate: the ramp plans a tick at a time
    plain, t_plain = worst_overshoot(0.0)
    late, t_late = worst_overshoot(0.2)
    assert plain > 0.15, plain  # braking at the rated figure, a stop judged 0.2 s late passes the setpoint
    assert late <= slack + tick, late
    # it lands as the plain one does, 0.3-0.4 s later (measured 2.92 -> 3.31 s), not crawling in
    # on distance / latency: without the slack it took 5.19 s
    assert t_late is not None and t_late - t_plain <= 0.45, (t_plain, t_late)
    soft, t_soft = worst_overshoot(0.2, brake=0.48)  # a loaded swing's softer braking
    assert soft <= slack + tick and t_soft - worst_overshoot(0.0, brake=0.48)[1] <= 0.45
    slack = 0.0
    assert worst_overshoot(0.2)[1] - t_plain > 1.5  # the crawl the slack is for


def test_the_lead_s_reference_acceleration_is_over_a_period_at_least_and_within_the_joint_s_limit(settings):
    """The plan's clock stepping the reference rate, at two ticks 1 ms apart (a deadline tick
    and the late frames' tick), asked 0.3 / 0.001 = 300 rad/s2 of the lead: +-100 % of a valve."""
    from daemon.loop import reference_accel

    limit = settings.joints.boom.max_accel_rad_s2
    assert reference_accel(0.31, 0.30, 0.010, 0.010, limit) == pytest.approx(1.0)  # a smooth plan: as it is
    assert reference_accel(0.301, 0.300, 0.001, 0.010, limit) == pytest.approx(0.1)  # over the period, not 1 ms
    assert reference_accel(0.0, 0.3, 0.001, 0.010, limit) == -limit  # a clock that stopped: the joint's own limit
    assert reference_accel(0.3, 0.0, 0.0, 0.010, limit) == limit
    lead = settings.control.feedforward_lead_s
    assert lead * limit / settings.joints.boom.max_rate_rad_s < 0.2  # the lead's kick: under a fifth of the valve


@pytest.mark.parametrize("joint", ["boom", "arm", "bucket", "swing"])
def test_each_joint_settles_on_its_target_through_the_valve_command_s_0p4_percent_steps(settings, joint):
    # The PID's command goes out in an Auxiliary Valve Command, whose byte 0 carries the flow
    # to the nearest 0.4 %, to a spool with its lag and overlap (the simulator's); the joint
    # still comes to rest within its tolerance of the target, the valve closed. A demand under
    # 0.22 % is sent as the overlap's edge and passes nothing, so the last fraction of a mrad
    # can take the integral several seconds (the bucket 9.7 s; 0.8 s unquantized).
    from drivers.codec import Codec
    from drivers.readings import ValveCommand, ValveState
    from sim.hydraulics import Spool

    spec = getattr(settings.joints, joint)
    pid = JointPid(getattr(settings.control.pid, joint), spec, settings.valves)
    codec = Codec()
    valve = ValveCommand.from_signed(spec.valve, 0.0).valve
    spool = Spool(lag_s=0.06, deadband=settings.valves.deadband_pct / 100.0, delay_steps=5)
    angle, target = 0.0, 0.05
    sent = set()
    for tick in range(1500):  # 15 s of 10 ms ticks, 1 ms physics steps
        flow = pid.step(target, 0.0, angle, 0.01)
        reading = codec.decode(codec.encode_valve_command(ValveCommand.from_signed(valve, flow)), 0.0)
        signed = {ValveState.EXTEND: 1.0, ValveState.RETRACT: -1.0}.get(reading.state, 0.0) * reading.flow_pct
        sent.add(round(signed / 0.4, 6))
        for _ in range(10):
            angle += spool.step(signed / 100.0, 0.001) * spec.max_rate_rad_s * 0.001
    assert all(step == int(step) for step in sent)  # the valve saw 0.4 % steps only
    assert abs(target - angle) <= getattr(settings.control.pid, joint).tolerance_rad + 1e-6
    assert flow == 0.0 and abs(spool.position) < 0.01
