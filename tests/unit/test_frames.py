"""Site <-> body frames: hand-computed cases, round trips with pitch/roll and swing, the tip
pose, bearings, the swing angle through a point, the antenna lever arm."""

from __future__ import annotations

import math

import numpy as np
import pytest

from daemon.shared.geometry import frames as fr
from daemon.shared.geometry import kinematics as kin

FOOT = fr.BoomFoot(boom_foot_forward_m=0.15, boom_foot_height_m=1.95)
CENTRE = (-12_345.0, 23_456.0, 41.5)  # X, Y, H of the swing centre on the ground
DEG = math.pi / 180.0


def pose(heading_deg=0.0, swing_deg=0.0, pitch_deg=0.0, roll_deg=0.0) -> fr.MachinePose:
    return fr.MachinePose(*CENTRE, heading_deg * DEG, swing_deg * DEG, pitch_deg * DEG, roll_deg * DEG)


def site(dx=0.0, dy=0.0, dh=0.0) -> fr.SitePoint:
    return fr.SitePoint(CENTRE[0] + dx, CENTRE[1] + dy, CENTRE[2] + dh)


def close(a, b, tol=1e-9):
    return all(abs(p - q) <= tol for p, q in zip(a, b))


def random_poses(n, seed=4):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        yield fr.MachinePose(
            float(rng.uniform(-50_000, 50_000)), float(rng.uniform(-50_000, 50_000)), float(rng.uniform(-5, 900)),
            float(rng.uniform(0, 2 * math.pi)), float(rng.uniform(-4 * math.pi, 4 * math.pi)),
            float(rng.uniform(-0.3, 0.3)), float(rng.uniform(-0.3, 0.3)),
        )


# ----------------------------------------------------------------------------------------
# Hand-computed cases


def test_heading_0_swing_90_points_the_body_x_axis_grid_west():
    frame = fr.BodyFrame(pose(heading_deg=0, swing_deg=90), FOOT)
    assert close(frame.ex, (0.0, -1.0, 0.0))  # -Y: west
    assert close(frame.ey, (-1.0, 0.0, 0.0))  # left of west-facing is south
    assert close(frame.ez, (0.0, 0.0, 1.0))
    assert pose(heading_deg=0, swing_deg=90).boom_azimuth_rad == pytest.approx(270 * DEG)
    # the boom foot is 0.15 m west of the swing centre, 1.95 m up
    assert close((frame.pin.x_m, frame.pin.y_m, frame.pin.h_m), (CENTRE[0], CENTRE[1] - 0.15, CENTRE[2] + 1.95))
    # a point 5 m further west at the pin's height is 5 m ahead in the body frame
    b = frame.to_body(site(dy=-5.15, dh=1.95))
    assert close((b.x_m, b.y_m, b.z_m), (5.0, 0.0, 0.0))


def test_heading_east_level_point_on_the_ground():
    b = fr.site_to_body(site(dy=10.0), pose(heading_deg=90), FOOT)
    assert close((b.x_m, b.y_m, b.z_m), (10.0 - 0.15, 0.0, -1.95))
    # a point to the north is on the machine's left when it faces east
    b = fr.site_to_body(site(dx=3.0, dh=1.95), pose(heading_deg=90), FOOT)
    assert close((b.x_m, b.y_m, b.z_m), (-0.15, 3.0, 0.0))


def test_pitch_nose_up_raises_the_boom_side_and_the_body_frame_stays_level():
    p = 10 * DEG
    uf, ul, uu = fr.attitude_axes(0.0, p, 0.0)
    assert close(uf, (math.cos(p), 0.0, math.sin(p)))
    assert close(uu, (-math.sin(p), 0.0, math.cos(p)))  # the swing axis leans back
    frame = fr.BodyFrame(pose(heading_deg=0, pitch_deg=10), FOOT)
    # the boom foot sits on the tilted upper structure ...
    assert frame.pin.h_m == pytest.approx(CENTRE[2] + 0.15 * math.sin(p) + 1.95 * math.cos(p))
    assert frame.pin.x_m == pytest.approx(CENTRE[0] + 0.15 * math.cos(p) - 1.95 * math.sin(p))
    # ... but without roll the boom plane is vertical: x horizontal, z the plumb line (seed Fig. 3)
    assert close(frame.ex, (1.0, 0.0, 0.0)) and close(frame.ez, (0.0, 0.0, 1.0))
    assert frame.plane_pitch_rad == pytest.approx(p)


def test_roll_positive_puts_the_right_side_down():
    r = 5 * DEG
    frame = fr.BodyFrame(pose(heading_deg=0, roll_deg=5), FOOT)  # facing north: left is west
    assert close(frame.ey, (0.0, -math.cos(r), math.sin(r)))  # left (west) side up
    assert close(frame.ez, (0.0, math.sin(r), math.cos(r)))  # swing axis leans east, to the right
    # a point 1 m to the right of the pin (east) in the body frame lies below it
    s = frame.to_site(fr.BodyPoint(0.0, -1.0, 0.0))
    assert s.h_m < frame.pin.h_m and s.h_m == pytest.approx(frame.pin.h_m - math.sin(r))


def test_axes_are_orthonormal_and_right_handed_physically():
    for p in random_poses(200):
        ex, ey, ez = fr.attitude_axes(p.heading_rad - p.swing_rad, p.pitch_rad, p.roll_rad)
        m = np.array([ex, ey, ez])
        assert np.allclose(m @ m.T, np.eye(3), atol=1e-12)
        # in east-north-up components (Y, X, H) forward x left = up
        enu = m[:, [1, 0, 2]]
        assert np.allclose(np.cross(enu[0], enu[1]), enu[2], atol=1e-12)
        # the yaw is the boom plane's azimuth, whatever the tilt
        assert math.atan2(ex[1], ex[0]) % (2 * math.pi) == pytest.approx(p.boom_azimuth_rad, abs=1e-12)
        # and euler_from_axes undoes attitude_axes
        az, pitch, roll = fr.euler_from_axes(ex, ey, ez)
        assert (az, pitch, roll) == pytest.approx((p.boom_azimuth_rad, p.pitch_rad, p.roll_rad), abs=1e-12)


# ----------------------------------------------------------------------------------------
# Round trips


def test_site_body_round_trips_with_swing_pitch_and_roll():
    rng = np.random.default_rng(7)
    worst = 0.0
    for p in random_poses(300):
        frame = fr.BodyFrame(p, FOOT)
        for _ in range(5):
            s = fr.SitePoint(p.x_m + rng.uniform(-15, 15), p.y_m + rng.uniform(-15, 15), p.h_m + rng.uniform(-8, 8))
            b = frame.to_body(s)
            back = frame.to_site(b)
            worst = max(worst, math.dist((s.x_m, s.y_m, s.h_m), (back.x_m, back.y_m, back.h_m)))
            # the conversion keeps distances to the pin
            assert math.hypot(b.x_m, b.y_m, b.z_m) == pytest.approx(
                math.dist((s.x_m, s.y_m, s.h_m), (frame.pin.x_m, frame.pin.y_m, frame.pin.h_m)), abs=1e-9)
        body = fr.BodyPoint(*rng.uniform(-10, 10, 3))
        again = fr.site_to_body(fr.body_to_site(body, p, FOOT), p, FOOT)
        worst = max(worst, math.dist((body.x_m, body.y_m, body.z_m), (again.x_m, again.y_m, again.z_m)))
    assert worst < 1e-9


def test_array_conversions_match_the_scalar_ones():
    p = pose(heading_deg=200, swing_deg=-35, pitch_deg=3, roll_deg=-4)
    frame = fr.BodyFrame(p, FOOT)
    pts = np.array([[CENTRE[0] + 5, CENTRE[1] - 2, CENTRE[2] - 1], [CENTRE[0], CENTRE[1], CENTRE[2]],
                    [CENTRE[0] - 7, CENTRE[1] + 3.5, CENTRE[2] + 2]])
    body = frame.to_body_array(pts)
    for row, b in zip(pts, body):
        one = frame.to_body(fr.SitePoint(*row))
        assert close(b, (one.x_m, one.y_m, one.z_m), 1e-9)
    assert np.allclose(frame.to_site_array(body), pts, atol=1e-9)


def test_the_machine_files_geometry_serves_as_the_boom_foot(settings):
    g = settings.geometry
    a = fr.site_to_body(site(dx=4, dy=1, dh=-1), pose(30, 5, 2, 1), g)
    b = fr.site_to_body(site(dx=4, dy=1, dh=-1), pose(30, 5, 2, 1), fr.BoomFoot(g.boom_foot_forward_m, g.boom_foot_height_m))
    assert a == b


# ----------------------------------------------------------------------------------------
# Tip pose


def test_tip_pose_level():
    p = pose(heading_deg=30, swing_deg=10)  # boom plane azimuth 20 deg
    tip = fr.tip_pose(6.0, -1.0, -1.2, p, FOOT)
    reach = 0.15 + 6.0
    assert tip.x_m == pytest.approx(CENTRE[0] + reach * math.cos(20 * DEG))
    assert tip.y_m == pytest.approx(CENTRE[1] + reach * math.sin(20 * DEG))
    assert tip.h_m == pytest.approx(CENTRE[2] + 1.95 - 1.0)
    assert tip.azimuth_rad == pytest.approx(20 * DEG)
    assert tip.elevation_rad == pytest.approx(-1.2)
    # pin -> tip pointing back toward the machine: the direction's azimuth turns round
    back = fr.tip_pose(6.0, -1.0, -2.0, p, FOOT)
    assert back.azimuth_rad == pytest.approx(200 * DEG)
    assert back.elevation_rad == pytest.approx(-(math.pi - 2.0))


def test_tip_pose_pitched_keeps_phi_gravity_referenced():
    p = pose(heading_deg=0, pitch_deg=4)
    tip = fr.tip_pose(5.0, -1.0, -0.5, p, FOOT)
    pin = fr.BodyFrame(p, FOOT).pin
    assert tip.elevation_rad == pytest.approx(-0.5)
    assert tip.azimuth_rad == pytest.approx(0.0)
    assert close((tip.x_m, tip.y_m, tip.h_m), (pin.x_m + 5.0, pin.y_m, pin.h_m - 1.0))


def test_relative_encoder_angles_plus_the_plane_pitch_give_the_true_tip(settings):
    """The chain on the tilted upper structure, computed the long way (upper-structure frame,
    full rotation), lands where the body frame puts the forward kinematics of the boom angle
    plus boom_plane_pitch_rad: exact for any pitch and roll."""
    g = settings.geometry
    for p in random_poses(50, seed=31):
        rel = (0.3, -1.4, -1.1)  # boom on the upper structure, arm, bucket
        uf, ul, uu = fr.attitude_axes(p.heading_rad - p.swing_rad, p.pitch_rad, p.roll_rad)
        chain = kin.forward(*rel, g)  # in the upper structure's f-u plane, from the pin
        fwd, up = g.boom_foot_forward_m + chain.x_m, g.boom_foot_height_m + chain.z_m
        truth = (p.x_m + fwd * uf[0] + up * uu[0], p.y_m + fwd * uf[1] + up * uu[1], p.h_m + fwd * uf[2] + up * uu[2])
        body = kin.forward(rel[0] + fr.boom_plane_pitch_rad(p.pitch_rad, p.roll_rad), rel[1], rel[2], g)
        tip = fr.tip_pose(body.x_m, body.z_m, body.phi_rad, p, g)
        assert close((tip.x_m, tip.y_m, tip.h_m), truth, 1e-9)
        # the direction of the pin -> tip line too
        c, s_ = math.cos(chain.phi_rad), math.sin(chain.phi_rad)
        d = tuple(c * a + s_ * b for a, b in zip(uf, uu))
        assert tip.elevation_rad == pytest.approx(math.asin(d[2]), abs=1e-12)
        assert tip.azimuth_rad == pytest.approx(math.atan2(d[1], d[0]) % (2 * math.pi), abs=1e-12)


def test_body_axes_are_orthonormal_right_handed_with_x_horizontal():
    for p in random_poses(200, seed=5):
        frame = fr.BodyFrame(p, FOOT)
        m = np.array([frame.ex, frame.ey, frame.ez])
        assert np.allclose(m @ m.T, np.eye(3), atol=1e-12)
        enu = m[:, [1, 0, 2]]
        assert np.allclose(np.cross(enu[0], enu[1]), enu[2], atol=1e-12)
        assert frame.ex[2] == 0.0 and frame.ez[2] > 0.9
        assert frame.ey == fr.attitude_axes(p.heading_rad - p.swing_rad, p.pitch_rad, p.roll_rad)[1]
        # x, the horizontal line of the boom plane, turns from heading - swing only when the machine
        # is both pitched and rolled
        offset = math.atan2(math.sin(p.pitch_rad) * math.sin(p.roll_rad), math.cos(p.roll_rad))
        assert fr.wrap_pi(frame.x_azimuth_rad - (p.boom_azimuth_rad - offset)) == pytest.approx(0.0, abs=1e-12)
        assert frame.x_azimuth_rad == pytest.approx(math.atan2(frame.ex[1], frame.ex[0]) % (2 * math.pi))
        assert frame.plane_pitch_rad == pytest.approx(fr.boom_plane_pitch_rad(p.pitch_rad, p.roll_rad), abs=1e-12)
        # the plane leans from the vertical by the lateral tilt
        lean = math.asin(math.cos(p.pitch_rad) * math.sin(p.roll_rad))
        assert math.acos(frame.ez[2]) == pytest.approx(abs(lean), abs=1e-7)
        assert fr.boom_plane_lean_rad(p.pitch_rad, p.roll_rad) == pytest.approx(lean)


def test_body_x_azimuth_is_heading_minus_swing_unless_pitched_and_rolled():
    for pd, rd in ((7, 0), (0, 7)):
        f = fr.BodyFrame(pose(heading_deg=40, swing_deg=15, pitch_deg=pd, roll_deg=rd), FOOT)
        assert f.x_azimuth_rad == pytest.approx(25 * DEG, abs=1e-12)
    f = fr.BodyFrame(pose(heading_deg=40, swing_deg=15, pitch_deg=5, roll_deg=5), FOOT)
    assert 25 * DEG - f.x_azimuth_rad == pytest.approx(math.atan(math.sin(5 * DEG) * math.tan(5 * DEG)), abs=1e-12)  # 0.44 deg left


def test_plane_pitch_differs_from_pitch_only_at_second_order():
    assert fr.boom_plane_pitch_rad(0.1, 0.0) == pytest.approx(0.1, abs=1e-15)
    p, r = 5 * DEG, 5 * DEG
    diff = fr.boom_plane_pitch_rad(p, r) - p
    assert 0 < diff < 4e-4  # 0.02 deg: 3 mm at 10 m


def test_tip_pose_from_kinematics_matches_the_body_frame(settings):
    g = settings.geometry
    p = pose(heading_deg=123, swing_deg=-40, pitch_deg=-2.5, roll_deg=3.0)
    fk = kin.forward(0.4, -1.6, -1.0, g)
    tip = fr.tip_pose(fk.x_m, fk.z_m, fk.phi_rad, p, g)
    s = fr.body_to_site(fr.BodyPoint(fk.x_m, 0.0, fk.z_m), p, g)
    assert close((tip.x_m, tip.y_m, tip.h_m), (s.x_m, s.y_m, s.h_m))
    assert tip.point == s
    # the tip is in the boom plane: back in the body frame it has y = 0
    b = fr.site_to_body(tip.point, p, g)
    assert close((b.x_m, b.y_m, b.z_m), (fk.x_m, 0.0, fk.z_m))
    # roll tilts the boom plane about the forward axis through the swing centre on the ground:
    # a tip dug in below the ground moves sideways by about sin(roll) per metre of depth
    deep = kin.forward(-0.5, -1.3, -1.2, g)
    depth_m = -(deep.z_m + g.boom_foot_height_m)
    assert depth_m > 2.0
    rolled = fr.tip_pose(deep.x_m, deep.z_m, deep.phi_rad, p, g)
    level = fr.tip_pose(deep.x_m, deep.z_m, deep.phi_rad, pose(123, -40, -2.5, 0.0), g)
    sideways = math.hypot(rolled.x_m - level.x_m, rolled.y_m - level.y_m)
    assert sideways == pytest.approx(depth_m * math.sin(3 * DEG), rel=0.05)


# ----------------------------------------------------------------------------------------
# Bearings and swing targets


def test_bearing_from_the_swing_centre():
    b = fr.bearing(site(dx=3.0, dy=4.0, dh=-1.5), pose())
    assert b.azimuth_rad == pytest.approx(math.atan2(4.0, 3.0))
    assert b.distance_m == pytest.approx(5.0)
    assert b.dh_m == pytest.approx(-1.5)
    west = fr.bearing(site(dy=-2.0), fr.SitePoint(*CENTRE))
    assert west.azimuth_rad == pytest.approx(1.5 * math.pi)


def test_swing_to_point_level_is_heading_minus_azimuth():
    p = pose(heading_deg=17, swing_deg=5)
    target = site(dx=6.0 * math.cos(70 * DEG), dy=6.0 * math.sin(70 * DEG), dh=-2.0)
    swing = fr.swing_to_point(target, p)
    assert swing == pytest.approx((17 - 70) * DEG)
    b = fr.site_to_body(target, fr.pose_at_swing(p, swing), FOOT)
    assert abs(b.y_m) < 1e-9 and b.x_m > 0


def test_swing_to_point_takes_the_shorter_way_round():
    p = pose(heading_deg=0, swing_deg=170)  # boom plane azimuth -170 = 190 deg
    target = site(dx=5 * math.cos(200 * DEG), dy=5 * math.sin(200 * DEG))
    swing = fr.swing_to_point(target, p)
    assert swing == pytest.approx((0 - 200 + 360) * DEG)  # 160 deg: 10 deg back, not 350 deg on
    assert abs(swing - p.swing_rad) <= math.pi


def test_swing_to_point_is_exact_on_a_tilted_machine():
    rng = np.random.default_rng(11)
    for p in random_poses(100, seed=12):
        target = fr.SitePoint(p.x_m + rng.uniform(-9, 9), p.y_m + rng.uniform(-9, 9), p.h_m + rng.uniform(-6, 3))
        swing = fr.swing_to_point(target, p)
        assert abs(swing - p.swing_rad) <= math.pi + 1e-12
        turned = fr.pose_at_swing(p, swing)
        b = fr.site_to_body(target, turned, FOOT)
        assert abs(b.y_m) < 1e-9  # in the boom plane
        assert b.x_m + FOOT.boom_foot_forward_m > 0  # on the boom side of the swing axis


def test_the_level_formula_would_miss_on_a_slope():
    p = pose(heading_deg=0, swing_deg=0, pitch_deg=0, roll_deg=4)
    target = site(dx=6.0, dy=1.0, dh=-3.0)
    level_guess = p.heading_rad - fr.bearing(target, p).azimuth_rad
    miss = fr.site_to_body(target, fr.pose_at_swing(p, level_guess), FOOT).y_m
    assert abs(miss) > 0.1  # 10+ cm beside the boom plane
    exact = fr.site_to_body(target, fr.pose_at_swing(p, fr.swing_to_point(target, p)), FOOT).y_m
    assert abs(exact) < 1e-9


def test_a_point_on_the_swing_axis_has_no_boom_plane():
    with pytest.raises(fr.FramesError, match="on the swing axis"):
        fr.swing_to_point(site(dh=5.0), pose(heading_deg=40))


def test_pose_at_swing_turns_about_the_tilted_swing_axis():
    def axes(q):
        return fr.attitude_axes(q.heading_rad - q.swing_rad, q.pitch_rad, q.roll_rad)

    p = pose(heading_deg=50, swing_deg=10, pitch_deg=5, roll_deg=-3)
    half = fr.pose_at_swing(p, p.swing_rad + math.pi)
    assert axes(half)[2] == pytest.approx(axes(p)[2], abs=1e-12)  # the same swing axis
    assert (half.pitch_rad, half.roll_rad) == pytest.approx((-p.pitch_rad, -p.roll_rad), abs=1e-12)
    quarter = fr.pose_at_swing(p, p.swing_rad + math.pi / 2)
    # a quarter turn left: the new forward axis is the old left axis
    assert axes(quarter)[0] == pytest.approx(axes(p)[1], abs=1e-12)
    full = fr.pose_at_swing(p, p.swing_rad + 2 * math.pi)
    assert (full.pitch_rad, full.roll_rad) == pytest.approx((p.pitch_rad, p.roll_rad), abs=1e-12)
    assert (full.heading_rad - p.heading_rad) % (2 * math.pi) == pytest.approx(0.0, abs=1e-12)
    assert (full.x_m, full.y_m, full.h_m) == (p.x_m, p.y_m, p.h_m)
    # level: nothing but the swing changes
    flat = fr.pose_at_swing(pose(heading_deg=50, swing_deg=10), 1.0)
    assert flat.heading_rad == pytest.approx(50 * DEG) and flat.pitch_rad == 0.0 and abs(flat.roll_rad) < 1e-15


# ----------------------------------------------------------------------------------------
# Lever arm


def test_lever_arm_hand_computed():
    arm = fr.LeverArm(forward_m=1.0, left_m=0.5, up_m=3.0)
    a = fr.antenna_position(pose(heading_deg=0, swing_deg=90), arm)  # facing west: left is south
    assert close((a.x_m, a.y_m, a.h_m), (CENTRE[0] - 0.5, CENTRE[1] - 1.0, CENTRE[2] + 3.0))
    c = fr.swing_centre_from_antenna(a, arm, 0.0, 90 * DEG)
    assert close((c.x_m, c.y_m, c.h_m), CENTRE)


def test_lever_arm_round_trip_with_tilt():
    arm = fr.LeverArm(forward_m=-1.8, left_m=1.1, up_m=3.2)
    for p in random_poses(200, seed=21):
        a = fr.antenna_position(p, arm)
        c = fr.swing_centre_from_antenna(a, arm, p.heading_rad, p.swing_rad, p.pitch_rad, p.roll_rad)
        assert close((c.x_m, c.y_m, c.h_m), (p.x_m, p.y_m, p.h_m), 1e-9)
        assert math.dist((a.x_m, a.y_m, a.h_m), (p.x_m, p.y_m, p.h_m)) == pytest.approx(math.hypot(-1.8, 1.1, 3.2))


def test_lever_arm_tilt_moves_a_tall_antenna():
    arm = fr.LeverArm(0.0, 0.0, 3.0)
    a = fr.antenna_position(pose(heading_deg=0, pitch_deg=5), arm)
    # nose up: the mast leans back (south when facing north) by 3 sin 5 deg = 26 cm
    assert a.x_m - CENTRE[0] == pytest.approx(-3.0 * math.sin(5 * DEG))
    assert a.h_m - CENTRE[2] == pytest.approx(3.0 * math.cos(5 * DEG))


# ----------------------------------------------------------------------------------------
# Helpers


def test_roll_from_lateral_tilt_undoes_an_inclinometer_reading():
    for pitch, roll in ((0.1, -0.05), (-0.2, 0.15), (0.0, 0.3)):
        ex, ey, ez = fr.attitude_axes(0.7, pitch, roll)
        lateral_tilt = math.asin(ey[2])
        assert lateral_tilt == pytest.approx(math.asin(math.cos(pitch) * math.sin(roll)))
        assert fr.roll_from_lateral_tilt(pitch, lateral_tilt) == pytest.approx(roll, abs=1e-12)
    with pytest.raises(fr.FramesError):
        fr.roll_from_lateral_tilt(1.5, 0.5)


def test_wrap_pi():
    assert fr.wrap_pi(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    assert fr.wrap_pi(-3 * math.pi / 2) == pytest.approx(math.pi / 2)
    assert fr.wrap_pi(0.25) == pytest.approx(0.25)


def test_values_are_frozen():
    p = pose()
    with pytest.raises(AttributeError):
        p.heading_rad = 1.0  # type: ignore[misc]
