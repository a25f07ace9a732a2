"""Reference shaping for joint-space moves: the target angle walks toward the setpoint with
a trapezoidal rate profile inside the joint's rate and acceleration limits, so the PID follows
a feasible reference and gets the reference rate as feedforward.

Pure: ``step(setpoint_rad, dt_s) -> (angle_rad, rate_rad_s)``.
"""

from __future__ import annotations

import math


class RampReference:
    def __init__(self, max_rate_rad_s: float, max_accel_rad_s2: float, continuous: bool = False,
                 brake_rad_s2: float | None = None):
        """`brake_rad_s2`: the deceleration the ramp plans its stop at a setpoint with (default
        `max_accel_rad_s2`); less than the acceleration where the joint brakes less hard than
        it is rated for, or lags: the ramp then starts braking early enough for it."""
        self.max_rate = max_rate_rad_s
        self.max_accel = max_accel_rad_s2
        self.brake = max_accel_rad_s2 if brake_rad_s2 is None else min(brake_rad_s2, max_accel_rad_s2)
        self.continuous = continuous
        # The time the joint goes on at its rate before it brakes (s): a stop judged with a
        # delay, as the supervisor judges the exclusion zones (its lookahead and the valve's
        # response), is planned with it, so that the ramp never runs where that judgement
        # says the joint could not stop within `latency_slack_rad` past the setpoint. 0: the
        # plain trapezoid. The slack lets the last stretch land as the plain trapezoid does
        # (with none, the rate near the setpoint would be distance / latency: a crawl).
        self.latency_s = 0.0
        self.latency_slack_rad = 0.0
        self.angle_rad: float | None = None
        self.rate_rad_s = 0.0
        self.accel_rad_s2 = 0.0  # of the last step, for a lead term in the feedforward

    def reset(self, angle_rad: float) -> None:
        self.angle_rad = angle_rad
        self.rate_rad_s = 0.0
        self.accel_rad_s2 = 0.0

    def hold_within(self, measured_rad: float, measured_rate_rad_s: float, lead_rad: float) -> bool:
        """Keep the reference at most `lead_rad` ahead of (or behind) the joint: a joint slower
        than the ramp (a loaded swing accelerates less than the machine file's figure) pulls
        the reference back to it, at its own rate, instead of falling ever further behind.
        True when it did."""
        if self.angle_rad is None:
            return False
        gap = self.angle_rad - measured_rad
        if self.continuous:
            gap = math.remainder(gap, 2.0 * math.pi)
        if abs(gap) <= lead_rad:
            return False
        self.angle_rad = measured_rad + math.copysign(lead_rad, gap)
        if self.continuous:
            self.angle_rad = math.remainder(self.angle_rad, 2.0 * math.pi)
        # no faster than the joint moves toward the reference
        if self.rate_rad_s * gap > 0.0 and abs(self.rate_rad_s) > abs(measured_rate_rad_s):
            self.rate_rad_s = measured_rate_rad_s if measured_rate_rad_s * gap > 0.0 else 0.0
        return True

    def step(self, setpoint_rad: float, dt_s: float) -> tuple[float, float]:
        if self.angle_rad is None:
            self.reset(setpoint_rad)
        assert self.angle_rad is not None
        previous_rate = self.rate_rad_s
        distance = setpoint_rad - self.angle_rad
        if self.continuous:
            distance = math.remainder(distance, 2.0 * math.pi)
        # Fastest rate from which the joint can still stop at the setpoint, decelerating by
        # brake * dt_s per tick (the discrete form of sqrt(2 a d), which would overshoot), and
        # with a latency also stop within the slack past it after running on that long.
        stoppable = _stoppable(self.brake, 0.5 * dt_s, abs(distance))
        if self.latency_s > 0.0:
            stoppable = min(stoppable, _stoppable(self.brake, self.latency_s + 0.5 * dt_s, abs(distance) + self.latency_slack_rad))
        wanted = math.copysign(min(self.max_rate, stoppable), distance)
        step = self.max_accel * dt_s
        rate = self.rate_rad_s + max(-step, min(step, wanted - self.rate_rad_s))
        if abs(distance) <= abs(rate) * dt_s or (abs(distance) < 1e-6 and abs(rate) <= step):
            # Land: this tick covers the rest of the distance, the next one is at rest.
            self.angle_rad = self.angle_rad + distance
            self.rate_rad_s = 0.0
            rate = distance / dt_s if dt_s > 0.0 else 0.0
        else:
            self.angle_rad = self.angle_rad + rate * dt_s
            self.rate_rad_s = rate
        if self.continuous:
            self.angle_rad = math.remainder(self.angle_rad, 2.0 * math.pi)
        self.accel_rad_s2 = (self.rate_rad_s - previous_rate) / dt_s if dt_s > 0.0 else 0.0
        return self.angle_rad, rate


def _stoppable(a: float, c: float, d: float) -> float:
    """The rate v with v c + v^2 / 2a = d: the fastest from which a joint braking at `a`
    after `c` seconds at v stops within `d`."""
    return a * (math.sqrt(c * c + 2.0 * d / a) - c) if a > 0.0 and c > 0.0 else 0.0
