"""Estimation against the simulator's truth, in lockstep: joints, tilt, machine pose."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from daemon.lockstep import run_lockstep
from daemon.operator.script import Move, ScriptedOperator
from drivers.frames import Frame

MOVES = [Move(boom_rad=0.5, arm_rad=-1.3, swing_rad=1.2, hold_s=0.5), Move(swing_rad=-0.8, bucket_rad=-0.5, hold_s=1.0)]


def record(settings, sim_settings, duration_s=12.0, on_step=None, moves=MOVES):
    op = ScriptedOperator(list(moves), keep_holding=True)
    rows = []

    def step(t, ctl, sim):
        if on_step is not None:
            on_step(t, ctl, sim)
        if round(t * 1000) % 10 == 0 and ctl.last is not None and ctl.last.state is not None:
            rows.append((t, ctl.last.state, sim.body_angles(), sim.machine_pose()))

    result = run_lockstep(settings, sim_settings, op, duration_s, on_step=step)
    return result, rows


def test_joint_estimates_track_the_truth(settings, sim_settings):
    result, rows = record(settings, sim_settings)
    for joint in ("boom", "arm", "bucket", "swing"):
        err = np.array([state.joints[joint].angle_rad - truth[joint] for _, state, truth, _ in rows[50:]])
        if joint == "swing":
            err = np.remainder(err + math.pi, 2 * math.pi) - math.pi
        rms = float(np.sqrt(np.mean(err**2)))
        # encoder noise 1 count (2.4e-5 rad); the boom carries the tilt estimate (0.01 deg noise)
        assert rms < (5e-4 if joint == "boom" else 2e-4), (joint, rms)


def test_pose_converges_to_the_truth_through_the_lever_arm(settings, sim_settings):
    result, rows = record(settings, sim_settings)
    late = [(state.pose, pose) for t, state, _, pose in rows if t > 3.0 and state.pose is not None]
    assert late, "no pose estimate"
    horiz = np.array([math.hypot(e.x_m - p.x_m, e.y_m - p.y_m) for e, p in late])
    vert = np.array([e.h_m - p.h_m for e, p in late])
    heading = np.array([math.remainder(e.heading_rad - p.heading_rad, 2 * math.pi) for e, p in late])
    # while the upper structure swings through 2 rad, the swing centre stays put
    assert float(np.max(horiz)) < 0.03, float(np.max(horiz))
    assert float(np.sqrt(np.mean(vert**2))) < 0.03
    assert float(np.max(np.abs(heading))) < 0.006
    assert all(e.design_ok and e.fix == "rtk-fixed" for e, _ in late)
    pose_filter = result.controller.estimator.pose
    assert pose_filter.rejected == 0 and pose_filter.updates > 100


def test_a_float_fix_stops_design_relative_work(settings, sim_settings):
    sim = dataclasses.replace(sim_settings, pose=dataclasses.replace(sim_settings.pose, fix="rtk-float"))
    _, rows = record(settings, sim, duration_s=4.0)
    pose = rows[-1][1].pose
    assert pose is not None and not pose.design_ok
    assert pose.fix == "rtk-float"
    assert pose.reason == "GNSS fix is rtk-float; design-relative work needs rtk-fixed"


def test_gnss_dropout_predicts_and_then_reports_no_fix(settings, sim_settings):
    def silence(t, ctl, sim):
        if t >= 3.0:
            sim.silenced.add("gnss")

    _, rows = record(settings, sim_settings, duration_s=7.5, on_step=silence)
    before = next(state.pose for t, state, _, _ in rows if t >= 2.99)
    after = rows[-1][1].pose
    assert before.design_ok
    assert not after.design_ok and after.fix == "none"
    assert after.reason.startswith("no GNSS Position Data for ")
    assert after.std_xy_m > before.std_xy_m  # predicted only: the uncertainty grew


def test_encoder_dropout_lets_the_covariance_grow(settings, sim_settings):
    node = settings.joints.bucket.encoder_node
    stds = {}

    def on_step(t, ctl, sim):
        encoder = sim.encoders[node][1]
        encoder.silent = 3.0 <= t < 3.025  # 25 ms: below the 30 ms staleness bound
        f = ctl.estimator.filters["bucket"]
        if f.initialised and round(t * 1000) in (2990, 3024):
            stds[round(t * 1000)] = f.estimate_at(t).angle_std_rad

    result, _ = record(settings, sim_settings, duration_s=4.0, on_step=on_step)
    assert stds[3024] > 3 * stds[2990]
    assert result.controller.tick_fn.lifecycle.value == "ACTIVE"  # not stale yet: no fault


def test_an_encoder_glitch_is_rejected_by_the_gate(settings, sim_settings):
    node = settings.joints.arm.encoder_node
    seen = {}

    def on_step(t, ctl, sim):
        if round(t * 1000) == 2005:
            glitch = ctl.codec.encode_encoder(node, -0.2, 0.0)  # 1 rad away from the truth
            before = ctl.estimator.filters["arm"].angle_rad
            ctl.on_frame(glitch, t)
            seen["jump"] = abs(ctl.estimator.filters["arm"].angle_rad - before)

    result, _ = record(settings, sim_settings, duration_s=3.0, on_step=on_step)
    f = result.controller.estimator.filters["arm"]
    assert f.rejected == 1 and f.resets == 0
    assert seen["jump"] < 1e-3


def test_tip_pose_in_the_site_frame_matches_the_truth(settings, sim_settings):
    from daemon.shared.geometry import frames
    from daemon.shared.geometry.kinematics import forward

    result, rows = record(settings, sim_settings)
    errors = []
    for t, state, truth, pose in rows:
        if t < 3.0 or state.tip_site is None:
            continue
        tip = forward(truth["boom"], truth["arm"], truth["bucket"], settings.geometry)
        true_tip = frames.BodyFrame(pose, settings.geometry).tip_pose(*tip)
        errors.append(math.dist((state.tip_site.x_m, state.tip_site.y_m, state.tip_site.h_m), (true_tip.x_m, true_tip.y_m, true_tip.h_m)))
    assert len(errors) > 500
    # pose noise (about 4 mm) plus heading noise over an 8 m lever plus the angle estimates
    assert float(np.sqrt(np.mean(np.square(errors)))) < 0.02, float(np.sqrt(np.mean(np.square(errors))))
