"""One joint's closed loop: angle PID with rate feedforward, anti-windup and valve deadband
compensation, giving a signed valve flow command in percent.

Pure: ``step(target_rad, target_rate_rad_s, measured_rad, dt_s) -> flow_pct``; the caller
supplies `dt_s` and never a clock.
"""

from __future__ import annotations

import math

from daemon.shared.settings import Joint, Pid, Valves


class JointPid:
    def __init__(self, pid: Pid, joint: Joint, valves: Valves):
        self.pid = pid
        self.joint = joint
        self.deadband_pct = valves.deadband_pct
        self.max_flow_pct = valves.max_flow_pct
        self.integral_pct = 0.0
        self._last_measured: float | None = None
        self.kp_scale = 1.0
        self.ki_scale = 1.0

    def scale(self, kp_scale: float, ki_scale: float) -> None:
        """The gains of one kind of motion (control.modes): factors on kp and ki."""
        self.kp_scale = kp_scale
        self.ki_scale = ki_scale

    def reset(self) -> None:
        self.integral_pct = 0.0
        self._last_measured = None

    def error(self, target_rad: float, measured_rad: float) -> float:
        error = target_rad - measured_rad
        if self.joint.continuous:
            error = math.remainder(error, 2.0 * math.pi)
        return error

    def step(self, target_rad: float, target_rate_rad_s: float, measured_rad: float, dt_s: float) -> float:
        """Signed valve flow command in % (+ extends the cylinder / turns positive), clamped
        to the machine's max_flow_pct. Within the tolerance band and with no feedforward the
        valve is left closed, so a held joint does not chatter on sensor noise."""
        pid, joint = self.pid, self.joint
        error = target_rad - measured_rad  # `error`, written out: four joints every tick
        if joint.continuous:
            error = math.remainder(error, 2.0 * math.pi)
        feedforward = 100.0 * target_rate_rad_s / joint.max_rate_rad_s
        derivative = 0.0
        kd = pid.kd_pct_s_per_rad
        if self._last_measured is not None and dt_s > 0.0 and kd > 0.0:
            change = measured_rad - self._last_measured
            if joint.continuous:
                change = math.remainder(change, 2.0 * math.pi)
            derivative = -kd * change / dt_s
        self._last_measured = measured_rad
        if abs(error) <= pid.tolerance_rad and abs(feedforward) < 1e-9:
            return 0.0
        proportional = self.kp_scale * pid.kp_pct_per_rad * error
        unsaturated = feedforward + proportional + self.integral_pct + derivative
        # Anti-windup: integrate only while the output is not saturated in the error's direction.
        if abs(unsaturated) < 100.0 or (unsaturated > 0.0) != (error > 0.0):
            integral = self.integral_pct + self.ki_scale * pid.ki_pct_per_rad_s * error * dt_s
            limit = pid.integral_limit_pct
            # max(-limit, min(limit, integral)), a NaN taken as min() and max() take it
            integral = integral if integral < limit else limit
            self.integral_pct = integral if integral > -limit else -limit
        demand = feedforward + proportional + self.integral_pct + derivative
        demand = demand if demand < 100.0 else 100.0  # max(-100, min(100, demand)), likewise
        demand = demand if demand > -100.0 else -100.0
        return compensate_deadband(demand, self.deadband_pct, self.max_flow_pct)


def compensate_deadband(demand_pct: float, deadband_pct: float, max_flow_pct: float) -> float:
    """Map a linear flow demand (-100..100 %) onto the valve so that the spool overlap is
    skipped: a demand just above zero opens the valve just past its deadband."""
    if demand_pct == 0.0 or math.isnan(demand_pct):
        return 0.0
    magnitude = deadband_pct + abs(demand_pct) * (100.0 - deadband_pct) / 100.0
    return math.copysign(min(magnitude, max_flow_pct), demand_pct)
