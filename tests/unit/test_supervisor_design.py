"""Design protection's judgement in the supervisor (`Supervisor.after_control`), on a linear
stand-in for the bucket's clearance: how far each joint's commanded rate takes it in the
lookahead. The lockstep tests in tests/integration/test_safety.py show the valves Blocked."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from daemon.safety.supervisor import Reaction, Supervisor

# clearance change per rad/s of each joint over the lookahead (m): the boom lifts the bucket,
# the bucket's curl presses its plate down, the arm does nothing here
GAIN = {"boom": 0.05, "arm": 0.0, "bucket": -0.02}


def judge(settings, now_m: float, flows: dict[str, float], coast_m: float = 0.0):
    """`coast_m`: where the joints' present rates carry the bucket with every valve closed."""
    sup = Supervisor(settings)

    def predict(rates: dict[str, float]) -> float:
        return now_m + coast_m + sum(GAIN.get(n, 0.0) * r for n, r in rates.items())

    state = SimpleNamespace(clearance_m=now_m)
    measured = {"boom": 0.0, "arm": -1.5, "bucket": -1.0, "swing": 0.0}
    alarms = sup.after_control(measured, measured, {}, {"swing": 0.0, "arm": 0.0, **flows}, SimpleNamespace(valve_flows={}),
                               True, 1.0, state, predict, None)
    return [a for a in alarms if a.code == "DESIGN_SURFACE"]


def test_below_the_tolerance_a_joint_that_presses_deeper_is_stopped_while_the_lifting_one_goes_on(settings):
    tol = settings.safety.design_tolerance_m
    # the whole motion lifts the bucket out (boom +0.05, curl -0.02 per rad/s), but the curl alone goes deeper
    alarms = judge(settings, -tol - 0.01, {"boom": 60.0, "bucket": 60.0})
    assert [(a.joint, a.reaction) for a in alarms] == [("bucket", Reaction.INHIBIT)]
    assert alarms[0].readings["clearance_ahead_m"] < -tol - 0.01


def test_within_the_tolerance_the_whole_motion_is_judged(settings):
    tol = settings.safety.design_tolerance_m
    # shaping near the design: the curl's own share goes down, the motion as a whole does not
    assert judge(settings, -0.5 * tol, {"boom": 60.0, "bucket": 60.0}) == []


def test_a_motion_that_takes_the_bucket_deeper_stops_the_joint_that_does_it(settings):
    tol = settings.safety.design_tolerance_m
    # the boom lowers the bucket through the design; the bucket's own motion lifts it: it goes on
    alarms = judge(settings, -0.5 * tol, {"boom": -100.0, "bucket": -60.0})
    assert [a.joint for a in alarms] == ["boom"]
    assert alarms[0].readings["clearance_ahead_m"] < -tol


def test_a_bucket_carried_deeper_by_its_own_momentum_stops_every_joint(settings):
    tol = settings.safety.design_tolerance_m
    # the present motion alone coasts 3 cm on: stopping the boom is not enough
    alarms = judge(settings, -0.5 * tol, {"boom": -100.0, "bucket": -60.0}, coast_m=-0.03)
    assert [a.joint for a in alarms] == [None]  # None: every valve


@pytest.mark.parametrize("flows", [{"boom": 60.0, "bucket": 0.0}, {"boom": 60.0, "bucket": -60.0}])
def test_below_the_tolerance_motions_that_each_lift_out_are_left_alone(settings, flows):
    tol = settings.safety.design_tolerance_m
    assert judge(settings, -tol - 0.01, flows) == []
