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


def judge(settings, now_m: float, flows: dict[str, float], coast_m: float = 0.0, std_h_m: float = 0.0):
    """`coast_m`: where the joints' present rates carry the bucket with every valve closed;
    `std_h_m`: the pose's height uncertainty (1 sigma)."""
    sup = Supervisor(settings)

    def predict(rates: list[dict[str, float]]) -> list[float]:
        return [now_m + coast_m + sum(GAIN.get(n, 0.0) * r for n, r in one.items()) for one in rates]

    state = SimpleNamespace(clearance_m=now_m, pose=SimpleNamespace(std_h_m=std_h_m))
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


def test_the_pose_height_uncertainty_is_taken_off_the_tolerance(settings):
    """The GNSS height's uncertainty is the clearance's largest error: the estimate keeps
    `design_height_sigmas` of it, so a lowering that the bare tolerance would allow is stopped."""
    s = settings.safety
    std = 0.25 * s.design_tolerance_m / s.design_height_sigmas  # leaves 3/4 of the tolerance
    now = -0.9 * s.design_tolerance_m  # within the tolerance, beyond what it leaves
    assert judge(settings, now, {"boom": 60.0, "bucket": 60.0}, std_h_m=0.0) == []
    alarms = judge(settings, now, {"boom": 60.0, "bucket": 60.0}, std_h_m=std)
    assert [(a.joint, a.reaction) for a in alarms] == [("bucket", Reaction.INHIBIT)]
    assert alarms[0].readings["allowance_m"] == pytest.approx(0.75 * s.design_tolerance_m)
    # and a lowering that the bare tolerance allows, as a whole, is not made either
    lowering = {"boom": -30.0, "bucket": 0.0}
    assert judge(settings, -0.5 * s.design_tolerance_m, lowering, std_h_m=0.0) == []
    alarms = judge(settings, -0.5 * s.design_tolerance_m, lowering, std_h_m=std)
    assert [a.joint for a in alarms] == ["boom"]
    assert -s.design_tolerance_m < alarms[0].readings["clearance_ahead_m"] < -0.75 * s.design_tolerance_m, alarms[0].readings


def test_a_height_too_uncertain_for_the_tolerance_holds_the_bucket_above_the_design(settings):
    s = settings.safety
    std = (s.design_tolerance_m + 0.02) / s.design_height_sigmas  # leaves -2 cm: 2 cm above the design
    # a lowering that ends 1-2 cm above the design: allowed with a settled height, not with this one
    lowering = {"boom": -50.0, "bucket": 0.0}
    assert judge(settings, 0.03, lowering, std_h_m=0.0) == []
    alarms = judge(settings, 0.03, lowering, std_h_m=std)
    assert [a.joint for a in alarms] == ["boom"]
    assert 0.0 < alarms[0].readings["clearance_ahead_m"] < 0.02, alarms[0].readings
    assert alarms[0].readings["allowance_m"] == pytest.approx(-0.02)
    assert judge(settings, 0.01, {"boom": 60.0, "bucket": 0.0}, std_h_m=std) == []  # lifting out goes on


# ----------------------------------------------------------------------------------------
# Exclusion zones, judged on the front's points (`predict_front`)


def zone_alarms(settings, now_pts, ahead_pts, parts):
    from daemon.safety.supervisor import ExclusionZone

    sup = Supervisor(settings)
    sup.exclusion_zones.append(ExclusionZone("cab", 0.0, 0.0, 1.0, 3.0))

    def predict(rates, zones=(), margin=0.0):
        return [(now_pts, parts) if r is None else (ahead_pts, parts) for r in rates]

    measured = {"boom": 0.0, "arm": -1.5, "bucket": -1.0, "swing": 0.0}
    alarms = sup.after_control(measured, measured, {}, {"swing": 50.0, "boom": 0.0, "arm": 0.0, "bucket": 0.0},
                               SimpleNamespace(valve_flows={}), True, 1.0, SimpleNamespace(clearance_m=None), None, predict)
    return [a for a in alarms if a.code == "EXCLUSION_ZONE"]


def test_a_zone_is_judged_on_every_point_of_the_front_not_its_tip(settings):
    import numpy as np

    margin = settings.safety.exclusion_margin_m
    parts = np.array([0, 1, 2])  # boom, arm, bucket (its tip last here)
    far = 1.0 + margin + 2.0
    now = np.array([[far, 0.0, 1.0], [far + 1.0, 0.0, 1.0], [far + 2.0, 0.0, 0.0]])
    ahead = now.copy()
    ahead[1, 0] = 1.0 + margin - 0.2  # the arm's point 0.2 m into the grown zone; the tip stays far
    alarms = zone_alarms(settings, now, ahead, parts)
    assert [(a.reaction, a.joint, a.readings["part"]) for a in alarms] == [(Reaction.INHIBIT, None, "arm")]
    assert "the arm would enter exclusion zone 'cab' (by 0.20 m" in alarms[0].message
    # above the zone's top (grown by the margin) the same point is clear
    ahead[1, 2] = 3.0 + margin + 0.01
    assert zone_alarms(settings, now, ahead, parts) == []


def test_a_front_already_in_a_zone_may_move_out_and_not_deeper(settings):
    import numpy as np

    margin = settings.safety.exclusion_margin_m
    parts = np.array([1, 2])
    now = np.array([[1.0 + margin - 0.3, 0.0, 1.0], [8.0, 0.0, 1.0]])  # the arm 0.3 m in (a zone set around it)
    out = now.copy()
    out[0, 0] += 0.1
    assert zone_alarms(settings, now, out, parts) == [], "moving out is allowed"
    deeper = now.copy()
    deeper[0, 0] -= 0.1
    assert [a.readings["part"] for a in zone_alarms(settings, now, deeper, parts)] == ["arm"]
    # another point going in while the arm stays where it is: stopped too
    other = now.copy()
    other[1, 0] = 1.0 + margin - 0.05
    assert [a.readings["part"] for a in zone_alarms(settings, now, other, parts)] == ["bucket"]


def test_a_zone_is_judged_on_the_motion_left_after_design_protection_stops_a_joint(settings):
    """Below the design tolerance the boom's lowering is stopped by design protection; the
    zone is then judged with the boom standing: a bucket curl that takes a point into the
    zone while the boom's (stopped) lift would have kept it out is stopped too."""
    import numpy as np

    from daemon.safety.supervisor import ExclusionZone

    margin = settings.safety.exclusion_margin_m
    tol = settings.safety.design_tolerance_m
    sup = Supervisor(settings)
    sup.exclusion_zones.append(ExclusionZone("post", 0.0, 0.0, 1.0, 3.0))
    parts = np.array([2])
    now = np.array([[1.0 + margin + 0.1, 0.0, 1.0]])

    def front(rates):
        # the point moves in with the bucket's rate, out with the boom's
        if rates is None:
            return now, parts
        p = now.copy()
        p[0, 0] += -0.5 * rates.get("bucket", 0.0) - 1.0 * rates.get("boom", 0.0)  # m per rad/s
        return p, parts

    def fronts(rates, zones=(), margin=0.0):
        return [front(r) for r in rates]

    def clearance(rates):  # the boom presses the bucket deeper, as in `judge`
        return [-tol - 0.01 + 0.05 * one.get("boom", 0.0) for one in rates]

    measured = {"boom": 0.0, "arm": -1.5, "bucket": -1.0, "swing": 0.0}
    flows = {"swing": 0.0, "arm": 0.0, "boom": -60.0, "bucket": 40.0}
    alarms = sup.after_control(measured, measured, {}, flows, SimpleNamespace(valve_flows={}), True, 1.0,
                               SimpleNamespace(clearance_m=-tol - 0.01, pose=SimpleNamespace(std_h_m=0.0)), clearance, fronts)
    codes = [(a.code, a.joint) for a in alarms if a.code in ("DESIGN_SURFACE", "EXCLUSION_ZONE")]
    assert ("DESIGN_SURFACE", "boom") in codes, codes
    assert ("EXCLUSION_ZONE", None) in codes, "the curl alone takes the point into the post"
    # the premise: with the boom's rate counted (0.36 m out against the curl's 0.2 m in) the
    # point would stay out, so a judgement on the commanded motion let the curl go on
    with_boom, _ = front(sup._commanded_rates(flows))
    assert sup.exclusion_zones[0].intrusion_array(with_boom, margin).max() < 0.0
