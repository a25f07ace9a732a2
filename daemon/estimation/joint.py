"""Kalman filter for one joint's angle and rate, and a scalar one for a slow angle (tilt).

The joint model is constant rate with white acceleration noise (the discrete white-noise
acceleration model); a CiA 406 encoder measures the angle (and its speed object the rate).
Samples are applied at their measurement time `t_sample_s`; between samples the state is only
predicted, so the covariance grows while a sensor is late or missing. An innovation gate
(normalised innovation squared against a chi-square bound) rejects outliers and counts them;
after `max_rejects` rejections in a row the filter re-initialises on the measurement (the
joint really is elsewhere) and counts a reset; a reset to an angle the joint could not have
reached at its rate limit counts as implausible, which the safety supervisor treats as a
fault (a joint that merely stopped short, at an end stop or on rock, is not one).

At 100 Hz for five filters, filterpy's general matrices cost about 0.1 ms per step each, so the
two-state equations are written out here; `tests/unit/test_estimation.py` checks that they give
the same numbers as `filterpy.kalman.KalmanFilter`. Pure: times are given, never read.
"""

from __future__ import annotations

import math
from typing import NamedTuple

CHI2_2DOF_999 = 13.8155  # 99.9 % point of chi-square with 2 degrees of freedom
CHI2_1DOF_999 = 10.8276  # ... with 1 degree of freedom


class JointEstimate(NamedTuple):
    """One joint's estimate at the tick's time (five a tick: a named tuple is made in a third
    of a frozen dataclass's time)."""

    angle_rad: float
    rate_rad_s: float
    angle_std_rad: float
    age_s: float  # time since the last accepted measurement


class JointFilter:
    def __init__(
        self,
        accel_noise_rad_s2: float,
        angle_noise_rad: float,
        rate_noise_rad_s: float,
        continuous: bool = False,
        gate: float = CHI2_2DOF_999,
        max_rejects: int = 5,
        timestamp_jitter_s: float = 0.0,
        max_rate_rad_s: float = math.inf,
    ):
        self.q = accel_noise_rad_s2**2  # acceleration variance
        self.r_angle = angle_noise_rad**2
        # A sample stamped up to a few ms off its real time reads as an angle error of
        # rate x jitter: the measurement noise grows with the joint's rate.
        self.jitter2 = timestamp_jitter_s**2
        self.max_rate_rad_s = max_rate_rad_s
        self.r_rate = rate_noise_rad_s**2
        self.continuous = continuous
        self.gate = gate
        self.max_rejects = max_rejects
        self.angle_rad = 0.0  # unwrapped for a continuous joint
        self.rate_rad_s = 0.0
        self.p00 = self.p01 = self.p11 = 0.0
        self.t_s: float | None = None  # time of the state
        self.t_measured_s: float | None = None
        self.updates = 0
        self.rejected = 0
        self.resets = 0
        # Resets whose new angle the joint could not have reached from its last accepted
        # sample at its rate limit: a glitch or a slipped encoder, not a joint that stopped
        # or started more sharply than the filter's model (end stop, rock, stall).
        self.implausible_resets = 0
        self._last_z: tuple[float, float] | None = None  # (angle, time) last accepted
        self._rejects_in_row = 0

    @property
    def initialised(self) -> bool:
        return self.t_s is not None

    def reset(self, angle_rad: float, rate_rad_s: float, t_s: float) -> None:
        self.angle_rad, self.rate_rad_s = angle_rad, rate_rad_s
        self.p00, self.p01, self.p11 = self.r_angle, 0.0, self.r_rate
        self.t_s = self.t_measured_s = t_s
        self._rejects_in_row = 0

    def _predicted(self, t_s: float) -> tuple[float, float, float, float, float]:
        dt = t_s - self.t_s if self.t_s is not None else 0.0
        if dt <= 0.0:
            return self.angle_rad, self.rate_rad_s, self.p00, self.p01, self.p11
        q, dt2 = self.q, dt * dt
        angle = self.angle_rad + self.rate_rad_s * dt
        p00 = self.p00 + 2.0 * dt * self.p01 + dt2 * self.p11 + q * dt2 * dt2 / 4.0
        p01 = self.p01 + dt * self.p11 + q * dt2 * dt / 2.0
        p11 = self.p11 + q * dt2
        return angle, self.rate_rad_s, p00, p01, p11

    def predict_to(self, t_s: float) -> None:
        if self.t_s is None or t_s <= self.t_s:
            return
        self.angle_rad, self.rate_rad_s, self.p00, self.p01, self.p11 = self._predicted(t_s)
        self.t_s = t_s

    def update(self, angle_rad: float, rate_rad_s: float | None, t_sample_s: float) -> bool:
        """Apply a measurement taken at `t_sample_s`; False when the gate rejected it.
        A sample older than the state is applied at the state's time (it is late by at most
        a period, far below the joint's time constants)."""
        if self.t_s is None:
            self.reset(angle_rad, rate_rad_s or 0.0, t_sample_s)
            self.updates += 1
            return True
        self.predict_to(t_sample_s)
        y0 = angle_rad - self.angle_rad
        if self.continuous:
            y0 = math.remainder(y0, 2.0 * math.pi)
        p00, p01, p11 = self.p00, self.p01, self.p11
        r_angle = self.r_angle + self.rate_rad_s * self.rate_rad_s * self.jitter2
        if rate_rad_s is None:
            s = p00 + r_angle
            nis = y0 * y0 / s
            if nis > CHI2_1DOF_999 * self.gate / CHI2_2DOF_999:
                return self._reject(angle_rad, 0.0, t_sample_s)
            k0, k1 = p00 / s, p01 / s
            self.angle_rad += k0 * y0
            self.rate_rad_s += k1 * y0
            self.p00, self.p01, self.p11 = p00 - k0 * p00, p01 - k0 * p01, p11 - k1 * p01
        else:
            y1 = rate_rad_s - self.rate_rad_s
            s00, s01, s11 = p00 + r_angle, p01, p11 + self.r_rate
            det = s00 * s11 - s01 * s01
            i00, i01, i11 = s11 / det, -s01 / det, s00 / det
            nis = y0 * (i00 * y0 + i01 * y1) + y1 * (i01 * y0 + i11 * y1)
            if nis > self.gate:
                return self._reject(angle_rad, rate_rad_s, t_sample_s)
            k00, k01 = p00 * i00 + p01 * i01, p00 * i01 + p01 * i11
            k10, k11 = p01 * i00 + p11 * i01, p01 * i01 + p11 * i11
            self.angle_rad += k00 * y0 + k01 * y1
            self.rate_rad_s += k10 * y0 + k11 * y1
            self.p00 = p00 - (k00 * p00 + k01 * p01)
            self.p01 = p01 - (k00 * p01 + k01 * p11)
            self.p11 = p11 - (k10 * p01 + k11 * p11)
        self.t_measured_s = t_sample_s
        self._last_z = (angle_rad, t_sample_s)
        self.updates += 1
        self._rejects_in_row = 0
        return True

    def _reject(self, angle_rad: float, rate_rad_s: float, t_sample_s: float) -> bool:
        self.rejected += 1
        self._rejects_in_row += 1
        if self._rejects_in_row >= self.max_rejects:
            self.resets += 1
            if self._last_z is not None:
                last, t_last = self._last_z
                jump = abs(math.remainder(angle_rad - last, 2.0 * math.pi)) if self.continuous else abs(angle_rad - last)
                # time stamps may each be off by the jitter: allow for it in the elapsed time
                elapsed = max(0.0, t_sample_s - t_last) + 2.0 * math.sqrt(self.jitter2)
                if jump > 1.5 * self.max_rate_rad_s * elapsed + 0.01:
                    self.implausible_resets += 1
            unwrapped = self.angle_rad + math.remainder(angle_rad - self.angle_rad, 2.0 * math.pi) if self.continuous else angle_rad
            self.reset(unwrapped, rate_rad_s, t_sample_s)
            self._last_z = (angle_rad, t_sample_s)
        return False

    def estimate_at(self, t_s: float, offset_rad: float | None = None) -> JointEstimate:
        """The state predicted to `t_s` (the filter itself is not changed), with `offset_rad`
        added to the angle when given (the boom's, turned into the body frame)."""
        angle, rate, p00, _, _ = self._predicted(t_s)
        age = t_s - self.t_measured_s if self.t_measured_s is not None else math.inf
        if offset_rad is not None:
            angle += offset_rad
        return JointEstimate(angle, rate, math.sqrt(max(p00, 0.0)), age)


class SlowAngleFilter:
    """A scalar random-walk filter for an angle that changes slowly (upper-structure pitch
    and roll from the SSI2 inclinometer)."""

    def __init__(self, drift_rad_per_sqrt_s: float, noise_rad: float, gate: float = CHI2_1DOF_999):
        self.q = drift_rad_per_sqrt_s**2
        self.r = noise_rad**2
        self.gate = gate
        self.angle_rad = 0.0
        self.p = 0.0
        self.t_s: float | None = None
        self.rejected = 0
        self._rejects_in_row = 0

    def update(self, angle_rad: float, t_sample_s: float) -> bool:
        if self.t_s is None:
            self.angle_rad, self.p, self.t_s = angle_rad, self.r, t_sample_s
            return True
        dt = max(0.0, t_sample_s - self.t_s)
        p = self.p + self.q * dt
        s = p + self.r
        y = angle_rad - self.angle_rad
        if y * y / s > self.gate and self._rejects_in_row < 5:
            self.rejected += 1
            self._rejects_in_row += 1
            return False
        k = p / s
        self.angle_rad += k * y
        self.p = (1.0 - k) * p
        self.t_s = max(self.t_s, t_sample_s)
        self._rejects_in_row = 0
        return True
