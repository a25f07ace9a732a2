"""Kinematics of the boom/arm/bucket chain (seed 3.2): FK against hand-computed values, IK
round trips over the whole workspace, refusals that say why and by how much, the Jacobian,
the working range of the shipped machine and the bucket model."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from daemon.shared import settings
from daemon.shared.errors import BackhoeError
from daemon.shared.geometry import kinematics as kin


@pytest.fixture(scope="module")
def shipped():
    """The shipped machine file's settings, read once for the module."""
    return settings.load_file()


@pytest.fixture(scope="module")
def g(shipped):
    return shipped.geometry


@pytest.fixture(scope="module")
def j(shipped):
    return shipped.joints


# ---------------------------------------------------------------------------------------
# Forward kinematics, by hand


def test_fk_straight_chain_along_x(g):
    x, z, phi = kin.forward(0.0, 0.0, 0.0, g)
    assert x == pytest.approx(5.70 + 2.925 + 1.45)
    assert z == pytest.approx(0.0)
    assert phi == 0.0


def test_fk_boom_up_arm_forward_bucket_down(g):
    # boom vertical: arm pin at (0, L1); arm level forward: bucket pin at (L2, L1);
    # bucket straight down: tip at (L2, L1 - L3)
    x, z, phi = kin.forward(math.pi / 2, -math.pi / 2, -math.pi / 2, g)
    assert x == pytest.approx(2.925, abs=1e-12)
    assert z == pytest.approx(5.70 - 1.45, abs=1e-12)
    assert phi == pytest.approx(-math.pi / 2)


def test_fk_hand_computed_general_pose(g):
    # theta = (30 deg, -90 deg, -60 deg): boom (4.936344, 2.85), arm at -60 deg
    # (1.4625, -2.533124), bucket at -120 deg (-0.725, -1.255737); worked out by hand
    x, z, phi = kin.forward(math.radians(30), math.radians(-90), math.radians(-60), g)
    assert x == pytest.approx(4.936344 + 1.4625 - 0.725, abs=1e-6)
    assert z == pytest.approx(2.85 - 2.533124 - 1.255737, abs=1e-6)
    assert phi == pytest.approx(math.radians(-120))


def test_fk_uses_the_machine_lengths(g):
    longer = dataclasses.replace(g, boom_length_m=6.0)
    assert kin.forward(0.0, 0.0, 0.0, longer).x_m == pytest.approx(6.0 + 2.925 + 1.45)


def test_fk_array_matches_scalar(g):
    rng = np.random.default_rng(1)
    t = rng.uniform(-2.5, 1.0, size=(50, 3))
    xs, zs, ps = kin.forward_array(t[:, 0], t[:, 1], t[:, 2], g)
    for i in range(50):
        assert (xs[i], zs[i], ps[i]) == pytest.approx(tuple(kin.forward(*t[i], g)), abs=1e-12)


# ---------------------------------------------------------------------------------------
# Inverse kinematics


def _joint_grid(j, n):
    return [
        (b, a, k)
        for b in np.linspace(j.boom.min_rad, j.boom.max_rad, n)
        for a in np.linspace(j.arm.min_rad, j.arm.max_rad, n)
        for k in np.linspace(j.bucket.min_rad, j.bucket.max_rad, n)
    ]


def test_ik_round_trip_over_the_whole_joint_range(g, j):
    count = 0
    for angles in _joint_grid(j, 13):
        pose = kin.forward(*angles, g)
        back = kin.inverse(*pose, g, j)
        assert back == pytest.approx(angles, abs=1e-9), (angles, back)
        count += 1
    assert count == 13**3


def test_ik_round_trip_over_a_workspace_grid(g, j):
    """Over a grid of tip poses covering the working range, every pose IK accepts comes back
    through FK, and every refusal is a KinematicsError with a reason."""
    accepted = refused = 0
    for x in np.arange(-1.0, 10.5, 0.5):
        for z in np.arange(-8.0, 8.5, 0.5):
            for phi in np.arange(-4.5, 1.0, 0.4):
                try:
                    q = kin.inverse(x, z, phi, g, j)
                except kin.KinematicsError as exc:
                    assert "tip x=" in str(exc)
                    refused += 1
                    continue
                accepted += 1
                assert kin.within_limits(q, j)
                pose = kin.forward(*q, g)
                assert pose.x_m == pytest.approx(x, abs=1e-9)
                assert pose.z_m == pytest.approx(z, abs=1e-9)
                assert math.remainder(pose.phi_rad - phi, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)
    assert accepted > 1000 and refused > 1000


def test_ik_branch_is_the_excavators(g, j):
    """theta2 < 0: the arm pin lies above the line from the boom foot to the bucket pin."""
    for angles in _joint_grid(j, 7):
        q = kin.inverse(*kin.forward(*angles, g), g, j)
        assert q.arm_rad < 0
        ax, az = kin.arm_pin(q.boom_rad, g)
        bx, bz = kin.bucket_pin(q.boom_rad, q.arm_rad, g)
        assert ax * bz - az * bx < 0  # arm pin to the left of (above) foot -> bucket pin


def test_ik_without_limits_takes_the_same_branch(g, j):
    angles = (0.3, -1.2, -0.8)
    assert kin.inverse(*kin.forward(*angles, g), g) == pytest.approx(angles)


def test_ik_array_matches_scalar(g, j):
    poses = [kin.forward(*a, g) for a in _joint_grid(j, 5)]
    x, z, phi = (np.array(c) for c in zip(*poses))
    q = kin.inverse_array(x, z, phi, g, j)
    for i, pose in enumerate(poses):
        assert tuple(q[i]) == pytest.approx(tuple(kin.inverse(*pose, g, j)), abs=1e-9)


def test_ik_array_reports_the_first_refused_pose(g, j):
    x = np.array([6.0, 6.0, 12.0, 13.0])
    z = np.array([-3.0, -2.5, 0.0, 0.0])
    phi = np.full(4, -2.0)
    with pytest.raises(kin.UnreachableError) as info:
        kin.inverse_array(x, z, phi, g, j)
    assert info.value.index == 2
    assert "12.00 m from the boom foot" in str(info.value)


# ---------------------------------------------------------------------------------------
# Refusals: why and by how much, never a silent clamp


def test_refuses_a_tip_beyond_reach_saying_by_how_much(g, j):
    reach = kin.max_reach_m(g, j)
    with pytest.raises(kin.UnreachableError) as info:
        kin.inverse(12.40, 0.0, 0.0, g, j)
    message = str(info.value)
    assert "tip 12.40 m from the boom foot" in message
    assert f"reach is {reach:.2f} m" in message
    assert f"out by {12.40 - reach:.2f} m" in message
    assert isinstance(info.value, BackhoeError)


def test_max_reach_matches_the_class(g, j):
    # PC200-8 class: maximum digging reach about 9.9 m
    assert 9.7 < kin.max_reach_m(g, j) < 10.075
    assert kin.max_reach_m(g) == pytest.approx(5.70 + 2.925 + 1.45)


def test_refuses_a_tip_too_close_to_the_machine(g, j):
    with pytest.raises(kin.UnreachableError) as info:
        kin.inverse(1.0, 0.0, -math.pi / 2, g, j)
    message = str(info.value)
    near = abs(g.boom_length_m - g.arm_length_m)
    assert f"no closer than {near:.2f} m" in message
    assert "short by" in message


def test_refuses_a_joint_limit_naming_the_joint_and_the_excess(g, j):
    # a pose just beyond the arm's max (arm too straight)
    angles = (0.0, j.arm.max_rad + 0.05, -1.0)
    pose = kin.forward(*angles, g)
    with pytest.raises(kin.JointLimitError) as info:
        kin.inverse(*pose, g, j)
    err = info.value
    assert err.joint == "arm"
    assert err.angle_rad == pytest.approx(angles[1])
    assert err.limit_rad == j.arm.max_rad
    assert "beyond its max_rad" in str(err) and "by 0.050 rad" in str(err)


def test_no_silent_clamp_just_outside_a_limit(g, j):
    # 1 mrad beyond the bucket's curl limit is refused, 1 mrad inside is accepted
    for offset, ok in ((-1e-3, False), (1e-3, True)):
        angles = (0.2, -1.6, j.bucket.min_rad + offset)
        pose = kin.forward(*angles, g)
        if ok:
            assert kin.inverse(*pose, g, j).bucket_rad == pytest.approx(angles[2])
        else:
            with pytest.raises(kin.JointLimitError, match="bucket"):
                kin.inverse(*pose, g, j)


def test_bucket_angle_is_taken_modulo_two_pi(g, j):
    angles = (0.2, -1.6, -1.0)
    x, z, phi = kin.forward(*angles, g)
    assert kin.inverse(x, z, phi + 2 * math.pi, g, j) == pytest.approx(angles)
    assert kin.inverse(x, z, phi - 2 * math.pi, g, j) == pytest.approx(angles)


# ---------------------------------------------------------------------------------------
# Velocities


def test_jacobian_matches_finite_differences(g):
    angles = np.array([0.25, -1.4, -0.9])
    jac = np.array(kin.jacobian(*angles, g))
    h = 1e-6
    for c in range(3):
        step = np.zeros(3)
        step[c] = h
        plus = np.array(kin.forward(*(angles + step), g))
        minus = np.array(kin.forward(*(angles - step), g))
        assert jac[:, c] == pytest.approx((plus - minus) / (2 * h), abs=1e-6)


def test_jacobian_determinant_is_l1_l2_sin_theta2(g):
    for t2 in (-2.5, -1.2, -0.3):
        jac = np.array(kin.jacobian(0.4, t2, -1.0, g))
        assert np.linalg.det(jac) == pytest.approx(g.boom_length_m * g.arm_length_m * math.sin(t2))


def test_joint_rates_invert_tip_rates(g):
    angles = (0.1, -1.7, -0.6)
    rates = (0.3, -0.5, 0.8)
    tip = kin.tip_rates(angles, rates, g)
    assert kin.joint_rates(angles, *tip, g) == pytest.approx(rates)


def test_joint_rates_refuse_the_straight_arm(g):
    with pytest.raises(kin.KinematicsError, match="straight"):
        kin.joint_rates((0.0, 0.0, 0.0), 0.1, 0.0, 0.0, g)


# ---------------------------------------------------------------------------------------
# The shipped machine's working range


def test_shipped_machine_reaches_a_deep_dig_and_far_ground(g, j):
    env = kin.reach_envelope(g, j)
    assert 6.0 <= env.max_depth_m <= 7.5  # PC200-8: 6.62 m
    assert env.max_ground_reach_m >= 9.5  # from the swing axis
    assert 9.0 <= env.max_height_m <= 11.0
    ground = -g.boom_foot_height_m
    for depth in (4.0, 5.0, 6.0):  # a tip at these depths, bucket hanging
        kin.inverse(4.5, ground - depth, -2.0, g, j)
    # a ground point 9.5 m from the swing axis, at some bucket attitude (reaching out)
    reached = []
    for phi in np.linspace(-1.5, 0.5, 81):
        try:
            kin.inverse(9.5 - g.boom_foot_forward_m, ground, phi, g, j)
            reached.append(phi)
        except kin.KinematicsError:
            pass
    assert reached


def test_shipped_machine_curls_the_bucket_for_carrying(g, j):
    ground = -g.boom_foot_height_m
    for x in (3.0, 4.0, 5.0, 5.5):
        q = kin.inverse(x, ground + 1.0, kin.CARRY_PHI_RAD, g, j)
        assert kin.mouth_angle_rad(sum(q)) == pytest.approx(0.0, abs=1e-9)


def test_envelope_outline_is_closed_and_contains_the_reachable_poses(g, j):
    env = kin.reach_envelope(g, j)
    outline = env.outline()
    assert outline[0] == outline[-1]
    for angles in _joint_grid(j, 6):
        x, z, _ = kin.forward(*angles, g)
        col = int(np.argmin(np.abs(env.x_m - x)))
        assert env.z_low_m[col] - 0.05 <= z <= env.z_high_m[col] + 0.05


# ---------------------------------------------------------------------------------------
# The bucket model


def test_tip_angle_and_phi_are_inverse():
    for a in np.linspace(-1.2, 1.2, 13):
        assert kin.tip_angle_rad(kin.phi_for_tip_angle(a)) == pytest.approx(a)


def test_tip_angle_is_the_bottom_plate_direction(g):
    phi = -2.0
    outline = kin.bucket_outline(1.0, -2.0, phi, g)
    (tx, tz), (hx, hz) = outline[0], outline[kin.HEEL]
    assert (tx, tz) == pytest.approx((1.0, -2.0))
    assert math.atan2(hz - tz, hx - tx) == pytest.approx(kin.tip_angle_rad(phi))
    # the offset is the named constant
    assert kin.tip_angle_rad(phi) == pytest.approx(phi + math.pi - kin.BUCKET_BOTTOM_OFFSET_RAD)


def test_carry_attitude_has_the_top_face_level_and_the_bucket_below(g):
    outline = kin.bucket_outline(0.0, 0.0, kin.CARRY_PHI_RAD, g)
    rim = outline[-1]
    assert rim[1] == pytest.approx(0.0, abs=1e-12)  # top face horizontal: tip and rim level
    assert rim[0] > 0  # the rim on the dig side, the tip toward the machine
    assert all(z <= 1e-9 for _, z in outline)  # the shell hangs below the top face
    assert kin.mouth_angle_rad(kin.CARRY_PHI_RAD) == pytest.approx(0.0)


def test_the_front_points_run_from_the_boom_foot_over_the_arm_to_both_sides_of_the_bucket(settings):
    import numpy as np

    from daemon.shared.geometry.kinematics import FRONT_PARTS, FRONT_STEP_M, bucket_outline, bucket_pin, forward, front_points_body

    g = settings.geometry
    t1, t2, t3 = 0.4, -1.6, -1.2
    pts, parts = front_points_body(t1, t2, t3, g)
    boom, arm, bucket = (pts[parts == FRONT_PARTS.index(n)] for n in ("boom", "arm", "bucket"))
    assert np.allclose(boom[0], 0.0), "the boom foot pin is the body frame's origin"
    assert np.allclose(boom[-1], [g.boom_length_m * np.cos(t1), 0.0, g.boom_length_m * np.sin(t1)]), "to the arm pin"
    assert np.allclose(arm[-1, [0, 2]], bucket_pin(t1, t2, g)) and np.allclose(arm[:, 1], 0.0)
    line = np.vstack([boom, arm])
    assert np.linalg.norm(np.diff(line, axis=0), axis=1).max() <= FRONT_STEP_M + 1e-9
    tip = forward(t1, t2, t3, g)
    corners = np.array(bucket_outline(tip.x_m, tip.z_m, tip.phi_rad, g))
    outline = np.vstack([corners, 0.5 * (corners + np.roll(corners, -1, axis=0))])  # and each edge's middle
    half = 0.5 * g.bucket_width_m
    assert len(bucket) == 2 * len(outline)
    for side in (half, -half):
        plate = bucket[np.isclose(bucket[:, 1], side)]
        assert np.allclose(plate[:, [0, 2]], outline), "the bucket's outline at each side plate"
    # the rim -> tip edge (the longest) has its middle in
    assert np.allclose(bucket[2 * len(corners) - 1, [0, 2]], 0.5 * (corners[-1] + corners[0]))
    assert np.allclose(bucket[0], [tip.x_m, half, tip.z_m]), "the outline starts at the tip"
