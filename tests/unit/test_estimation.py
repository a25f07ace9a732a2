"""The joint Kalman filter: equal to filterpy's, converging, predicting through dropouts,
gating outliers; the pose's filter equal to filterpy's bit for bit."""

from __future__ import annotations

import math

import numpy as np
import pytest
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter

from daemon.estimation.joint import JointFilter, SlowAngleFilter
from daemon.estimation.pose import RandomWalkKalman


def reference(accel, r_angle, r_rate, x0, dt):
    kf = KalmanFilter(dim_x=2, dim_z=2)
    kf.x = np.array(x0, dtype=float)
    kf.P = np.diag([r_angle**2, r_rate**2])
    kf.F = np.array([[1.0, dt], [0.0, 1.0]])
    kf.H = np.eye(2)
    kf.R = np.diag([r_angle**2, r_rate**2])
    kf.Q = Q_discrete_white_noise(dim=2, dt=dt, var=accel**2)
    return kf


def test_the_written_out_equations_equal_filterpy():
    rng = np.random.default_rng(1)
    f = JointFilter(accel_noise_rad_s2=2.0, angle_noise_rad=1e-3, rate_noise_rad_s=0.02)
    kf = reference(2.0, 1e-3, 0.02, (0.3, 0.1), 0.01)
    f.update(0.3, 0.1, 0.0)
    for k in range(1, 300):
        t = 0.01 * k
        z = (0.3 + 0.1 * t + rng.normal(0, 1e-3), 0.1 + rng.normal(0, 0.02))
        f.update(z[0], z[1], t)
        kf.predict()
        kf.update(np.array(z))
        assert f.angle_rad == pytest.approx(kf.x[0], abs=1e-12)
        assert f.rate_rad_s == pytest.approx(kf.x[1], abs=1e-12)
        assert f.p00 == pytest.approx(kf.P[0, 0], rel=1e-9)
        assert f.p01 == pytest.approx(kf.P[0, 1], rel=1e-9)
        assert f.p11 == pytest.approx(kf.P[1, 1], rel=1e-9)


def test_the_pose_filter_equals_filterpy_bit_for_bit():
    """Position (3), rapid position (2) and heading (1) updates between predictions of
    irregular steps, as the pose filter makes them: the same state and covariance, exactly."""
    rng = np.random.default_rng(7)
    x0 = np.array([-12_345.678, 23_456.789, 41.2, 1.3])
    p0 = np.diag([0.02**2, 0.02**2, 0.03**2, 0.01**2])
    ours = RandomWalkKalman(x0.copy(), p0.copy())
    kf = KalmanFilter(dim_x=4, dim_z=3)
    kf.x, kf.F, kf.P = x0.copy(), np.eye(4), p0.copy()
    measurements = [(np.eye(3, 4), np.diag([4e-4, 4e-4, 9e-4])), (np.eye(2, 4), np.diag([4e-4, 4e-4])),
                    (np.array([[0.0, 0.0, 0.0, 1.0]]), np.array([[1e-4]]))]
    for k in range(300):
        dt = float(rng.uniform(0.02, 0.15))
        q = np.diag([1e-6 * dt, 1e-6 * dt, 1e-6 * dt, 4e-8 * dt])
        ours.predict(q)
        kf.Q = q
        kf.predict()
        h, r = measurements[k % 3]
        z = h @ x0 + rng.normal(0.0, 0.02, size=h.shape[0])
        ours.update(z, r, h)
        kf.update(z, R=r, H=h)
        assert np.array_equal(ours.x, kf.x)
        assert np.array_equal(ours.P, kf.P)
    assert not np.array_equal(ours.x, x0)  # the measurements moved it


def test_position_only_update_equals_filterpy():
    f = JointFilter(1.0, 1e-3, 0.05)
    kf = KalmanFilter(dim_x=2, dim_z=1)
    kf.x = np.array([0.0, 0.0])
    kf.P = np.diag([1e-6, 0.05**2])
    kf.F = np.array([[1.0, 0.01], [0.0, 1.0]])
    kf.H = np.array([[1.0, 0.0]])
    kf.R = np.array([[1e-6]])
    kf.Q = Q_discrete_white_noise(dim=2, dt=0.01, var=1.0)
    f.update(0.0, 0.0, 0.0)
    for k in range(1, 100):
        z = 0.002 * k
        f.update(z, None, 0.01 * k)
        kf.predict()
        kf.update(np.array([z]))
        assert f.angle_rad == pytest.approx(kf.x[0], abs=1e-12)
        assert f.rate_rad_s == pytest.approx(kf.x[1], abs=1e-10)


def test_dropout_predicts_and_the_uncertainty_grows():
    f = JointFilter(2.0, 5e-5, 0.01)
    for k in range(100):
        f.update(0.5 * 0.01 * k, 0.5, 0.01 * k)
    before = f.estimate_at(0.99)
    later = f.estimate_at(1.29)  # 300 ms without samples
    assert later.angle_rad == pytest.approx(before.angle_rad + 0.5 * 0.3, abs=1e-4)
    assert later.angle_std_rad > 10 * before.angle_std_rad
    assert later.age_s == pytest.approx(0.3)
    assert f.t_s == pytest.approx(0.99)  # estimate_at changes nothing


def test_an_outlier_is_rejected_and_counted_and_a_real_jump_resets():
    f = JointFilter(2.0, 5e-5, 0.01, max_rejects=5)
    for k in range(50):
        f.update(0.2, 0.0, 0.01 * k)
    assert not f.update(0.9, 0.0, 0.50)
    assert f.rejected == 1 and f.angle_rad == pytest.approx(0.2, abs=1e-6)
    for k in range(1, 5):
        f.update(0.9, 0.0, 0.50 + 0.01 * k)
    assert f.resets == 1 and f.angle_rad == 0.9


def test_continuous_joint_is_unwrapped():
    f = JointFilter(2.0, 5e-5, 0.01, continuous=True)
    angle = 3.0
    for k in range(200):
        angle += 0.01
        f.update(math.remainder(angle, 2 * math.pi), 1.0, 0.01 * k)
    assert f.angle_rad == pytest.approx(angle, abs=1e-3)  # beyond pi, no jump


def test_slow_angle_filter_smooths_noise():
    rng = np.random.default_rng(2)
    f = SlowAngleFilter(drift_rad_per_sqrt_s=1e-4, noise_rad=math.radians(0.02))
    for k in range(2000):
        f.update(0.01 + rng.normal(0, math.radians(0.02)), 0.01 * k)
    assert abs(f.angle_rad - 0.01) < math.radians(0.005)


def test_a_sudden_stop_resets_the_filter_but_is_not_implausible():
    f = JointFilter(10.0, 5e-5, 0.01, max_rate_rad_s=1.2)
    angle = 0.0
    for k in range(100):  # 1 rad/s, then a dead stop (end stop, rock)
        angle = min(1.0 * 0.01 * k, 0.5)
        rate = 1.0 if angle < 0.5 else 0.0
        f.update(angle, rate, 0.01 * k)
    assert f.implausible_resets == 0
    g = JointFilter(10.0, 5e-5, 0.01, max_rate_rad_s=1.2)
    for k in range(50):
        g.update(0.2 + (0.4 if k >= 30 else 0.0), 0.0, 0.01 * k)  # the encoder slips by 0.4 rad
    assert g.resets == 1 and g.implausible_resets == 1


def test_the_front_s_plan_bound_never_calls_a_zone_clear_that_a_front_point_comes_near():
    """`Estimator.fronts_after` skips the front's points when the boom plane's strip is clear
    of every zone: for random tilted poses, joint angles anywhere in their ranges and zones
    around the machine, a zone the bound calls clear has no front point within its radius and
    margin in plan; and the bound does call most far zones clear (it is worth having)."""
    import numpy as np

    from daemon.estimation.state import Estimator
    from daemon.shared.geometry import frames
    from daemon.shared.geometry.kinematics import front_points_body
    from daemon.safety.supervisor import ExclusionZone
    from daemon.shared.settings import SiteSettings, load_file

    settings = load_file()
    est = Estimator(settings, SiteSettings())
    j = settings.joints
    rng = np.random.default_rng(11)
    cleared = 0
    for _ in range(400):
        pose = frames.MachinePose(100.0, 200.0, 25.0, rng.uniform(0, 6.3), rng.uniform(-3, 3), rng.normal(0, 0.08),
                                  rng.normal(0, 0.08))
        frame = frames.BodyFrame(pose, settings.geometry)
        zone = ExclusionZone("z", 100.0 + rng.uniform(-14, 14), 200.0 + rng.uniform(-14, 14), rng.uniform(0.3, 2.0), 30.0)
        clear = est._strip_clear(frame, [zone], 0.5)
        cleared += clear
        for _ in range(20):
            t = [rng.uniform(getattr(j, n).min_rad, getattr(j, n).max_rad) for n in ("boom", "arm", "bucket")]
            body, _ = front_points_body(*t, settings.geometry)
            site = frame.to_site_array(body)
            near = np.hypot(site[:, 0] - zone.x_m, site[:, 1] - zone.y_m).min() <= zone.radius_m + 0.5
            assert not (clear and near), (pose, zone, t)
    assert cleared > 150


def test_the_stopping_distance_is_the_run_on_then_the_braking_worked_by_hand():
    """1.1 rad/s run on for 0.2 s: 0.22 rad; then braked at 0.8 rad/s2, 1.375 s to rest at a
    mean 0.55 rad/s: 0.75625 rad. The same backwards, and nothing from rest."""
    from daemon.estimation.state import stopping_distance_rad

    assert stopping_distance_rad(1.1, 0.2, 0.8) == pytest.approx(0.22 + 0.75625, abs=1e-12)
    assert stopping_distance_rad(-1.1, 0.2, 0.8) == pytest.approx(-(0.22 + 0.75625), abs=1e-12)
    assert stopping_distance_rad(0.0, 0.2, 0.8) == 0.0
    assert stopping_distance_rad(0.5, 0.0, 2.0) == pytest.approx(0.5 * 0.25 / 2.0, abs=1e-12)  # v t / 2, t = v / a


def test_each_fix_name_is_reported_as_a_method_that_counts_as_that_name():
    """The simulator reports FIX_METHOD[name]; the controller ranks it by FIX_RANK: every
    settings fix name comes back as itself, and DGNSS and precise GNSS count alike."""
    from daemon.shared.settings import FIX_NAMES
    from drivers.readings import FIX_METHOD, FIX_RANK, GnssMethod

    assert [FIX_NAMES[FIX_RANK[FIX_METHOD[name]]] for name in FIX_NAMES] == list(FIX_NAMES)
    assert FIX_RANK[GnssMethod.PRECISE_GNSS] == FIX_RANK[GnssMethod.DGNSS]


def test_the_bucket_s_height_above_the_terrain_is_the_same_in_c_and_numpy():
    """`Estimator.ground_clearances_after` (the supervisor's terrain judgement, every tick the
    bucket travels, swings and loads) places and judges the bucket's outline in one C call
    where the C build is there, and with `bucket_points_body_many` and `least_height_above` in
    numpy otherwise: for tilted poses over a bumpy grid with a hole without data, random
    joint angles and rates (now and several motions at once), the same figures bit for bit
    (None alike where no point has ground under it)."""
    from daemon.estimation.joint import JointEstimate
    from daemon.estimation import state as state_mod
    from daemon.estimation.state import Estimator, MachineState
    from daemon.shared.geometry import frames
    from daemon.shared.product_model.terrain import TerrainGrid
    from daemon.shared.settings import JOINT_NAMES, SiteSettings, load_file

    if state_mod._bucket_clearances is None:
        pytest.skip("the C build is absent (no C compiler at install): the terrain is read in numpy")
    settings = load_file()
    est = Estimator(settings, SiteSettings())
    rng = np.random.default_rng(5)
    h = 20.0 + 0.3 * rng.standard_normal((90, 90))
    h[30:40, 20:35] = np.nan
    grid = TerrainGrid(5000.0, 7000.0, 0.2, h)
    j = settings.joints
    seen = {"none": 0, "some": 0}
    for _ in range(1500):
        joints = {n: JointEstimate(rng.uniform(getattr(j, n).min_rad, getattr(j, n).max_rad), rng.uniform(-0.6, 0.6), 1e-4, 0.0)
                  for n in JOINT_NAMES}
        machine = frames.MachinePose(5000.0 + rng.uniform(2, 16), 7000.0 + rng.uniform(2, 16), 20.5, rng.uniform(0, 6.3),
                                     joints["swing"].angle_rad, rng.normal(0, 0.05), rng.normal(0, 0.05))
        state = MachineState(0.0, joints, machine.pitch_rad, machine.roll_rad, True, None, machine=machine,
                             frame=frames.BodyFrame(machine, settings.geometry))
        rates = [None] + [{n: rng.uniform(-0.8, 0.8) for n in JOINT_NAMES} for _ in range(int(rng.integers(0, 4)))]
        est.use_native = True
        c = est.ground_clearances_after(state, grid, rates)
        est.use_native = False
        py = est.ground_clearances_after(state, grid, rates)
        assert c == py
        for v in c:
            seen["none" if v is None else "some"] += 1
    assert seen["none"] > 100 and seen["some"] > 1000
