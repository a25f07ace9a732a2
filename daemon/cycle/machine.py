"""The machine as the work cycle plans for it: the joints a plan is timed and bounded for
(`scaled_machine`), the body frame at a swing angle other than the present one
(`body_frame`, with the tilt turned by `rotate_tilt`), and the swing angle that points the
boom plane at a grid azimuth (`swing_for`). Pure: no clock, no bus."""

from __future__ import annotations

import math
from dataclasses import replace
from types import SimpleNamespace

from daemon.cycle.job import JobError
from daemon.shared.geometry import frames
from daemon.shared.geometry.kinematics import FRONT_JOINTS
from daemon.shared.settings import Settings

# Planned poses keep this far inside the supervisor's end-stop margin (joint_limit_margin_rad).
PLAN_RANGE_MARGIN_RAD = 0.01


def scaled_machine(settings: Settings, share: float):
    """geometry and joints for the planner: the joints' rates scaled by `share`, their ranges
    kept `PLAN_RANGE_MARGIN_RAD` inside the supervisor's end-stop margin (a pass planned into
    that margin is stopped there by the JOINT_LIMIT inhibit and falls behind its plan)."""
    j = settings.joints
    inset = settings.safety.joint_limit_margin_rad + PLAN_RANGE_MARGIN_RAD

    def planned(n: str):
        spec = getattr(j, n)
        return replace(spec, max_rate_rad_s=share * spec.max_rate_rad_s, min_rad=spec.min_rad + inset, max_rad=spec.max_rad - inset)

    joints = replace(j, **{n: planned(n) for n in FRONT_JOINTS})
    return SimpleNamespace(geometry=settings.geometry, joints=joints)


def rotate_tilt(pitch_rad: float, roll_rad: float, d_swing_rad: float) -> tuple[float, float]:
    """The upper structure's (pitch, roll) after swinging by d_swing on a tilted undercarriage."""
    c, s = math.cos(d_swing_rad), math.sin(d_swing_rad)
    return pitch_rad * c + roll_rad * s, -pitch_rad * s + roll_rad * c


def body_frame(state, swing: float, geometry) -> frames.BodyFrame:
    """The body frame of the machine in `state` (its pose, tilt and swing) turned to `swing`."""
    pose = state.pose
    pitch, roll = rotate_tilt(state.pitch_rad, state.roll_rad, swing - state.joints["swing"].angle_rad)
    return frames.BodyFrame(frames.MachinePose(pose.x_m, pose.y_m, pose.h_m, pose.heading_rad, swing, pitch, roll), geometry)


def swing_for(azimuth_rad: float, swing_now: float, pose, swing_joint) -> float:
    """The swing angle that points the boom plane at a grid azimuth, the nearest to the
    present swing inside the swing's range (azimuth = heading - swing), for the machine's
    `pose` (the state the plan is made for)."""
    target = math.remainder(pose.heading_rad - azimuth_rad, 2 * math.pi)
    best = None
    for k in (-1, 0, 1):
        cand = target + 2 * math.pi * k
        if swing_joint.min_rad <= cand <= swing_joint.max_rad:
            if best is None or abs(cand - swing_now) < abs(best - swing_now):
                best = cand
    if best is None:
        raise JobError("UNREACHABLE", f"azimuth {math.degrees(azimuth_rad):.1f} deg is outside the swing's range")
    return best
