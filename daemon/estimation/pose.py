"""The machine pose on the site from GNSS: where the swing centre stands and where the body x
axis points at swing 0, with the fix quality that says whether design-relative work may go on.

Measurements: NMEA 2000 129025 (antenna latitude/longitude, 10 Hz), 129029 (the same with
the ellipsoidal height, fix method and correction age, 1 Hz), 127250 (dual-antenna true
heading of the upper structure, 10 Hz). The antennas ride on the upper structure, so each
position is turned into the swing centre through the lever arm with the swing angle, pitch
and roll at the sample's time (`daemon.shared.geometry.frames`), heights into orthometric H with the
site's geoid, and the true heading into the grid azimuth of the site's plane rectangular zone
(`daemon.shared.geometry.geodesy`), plus the swing angle (the heading turns with the upper
structure; the machine heading does not).

The state (X, Y, H of the swing centre, machine heading) is a random walk: the machine does
not travel while it excavates and loads (seed 2.2). `RandomWalkKalman` runs it: filterpy's
`KalmanFilter` arithmetic without its bookkeeping (copies of every intermediate, a deep copy
of each measurement: 22 instead of 27 us a prediction and update) and without importing
filterpy, which imports scipy.stats (0.9 s at every start of the daemon). Outliers are gated;
the fix method and the age of the last Position Data decide `design_ok`: no design-relative
work on a float or absent fix.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from daemon.shared.geometry import frames, geodesy
from daemon.shared.settings import FIX_NAMES, Settings, SiteSettings
from drivers.readings import FIX_RANK, GnssHeading, GnssMethod, GnssPositionData, GnssRapidPosition

CHI2_3DOF_999 = 16.266
CHI2_1DOF_999 = 10.828
TWO_PI = 2.0 * math.pi
_EYE4 = np.eye(4)


def settled_height_std_m(settings: Settings, period_s: float) -> float:
    """The pose filter's height deviation (1 sigma) once settled, just before a fix: the
    steady state of the random walk (`pose_drift_m_per_sqrt_s`) measured every `period_s`
    (NMEA 2000 Position Data, 129029, the only message with the height: once a second) with
    `gnss_vertical_noise_m`. The prior variance M solves M = P + Q with
    P = M R / (M + R): M = (Q + sqrt(Q^2 + 4 Q R)) / 2. With the shipped figures 6.5 mm
    (6.2 mm just after a fix); design protection takes its allowance off the tolerance."""
    est = settings.estimation
    q = est.pose_drift_m_per_sqrt_s ** 2 * period_s
    r = est.gnss_vertical_noise_m ** 2
    return math.sqrt(0.5 * (q + math.sqrt(q * q + 4.0 * q * r)))


@dataclass(frozen=True)
class PoseEstimate:
    x_m: float  # swing centre at the ground, site frame (X northing)
    y_m: float  # Y easting
    h_m: float  # orthometric height
    heading_rad: float  # grid azimuth of the body x axis at swing 0
    std_xy_m: float
    std_h_m: float
    std_heading_rad: float
    fix: str  # one of settings.FIX_NAMES
    design_ok: bool
    reason: str  # why design-relative work is not allowed, or ""
    age_s: float  # since the last accepted position


class RandomWalkKalman:
    """The pose's Kalman filter: the state `x` (4) and its covariance `P` (4 x 4), the state
    transition the identity. `predict` and `update` are filterpy's `KalmanFilter.predict` (no
    control input, fading memory 1) and `update` (H and R given), numpy operation for numpy
    operation, so that they give the same numbers bit for bit (tests/unit/test_estimation.py)."""

    __slots__ = ("x", "P")

    def __init__(self, x: np.ndarray, p: np.ndarray):
        self.x = x
        self.P = p

    def predict(self, q: np.ndarray) -> None:
        """The random walk over a step whose process noise is `q`: x = F x, P = F P F' + Q."""
        f = _EYE4
        self.x = np.dot(f, self.x)
        self.P = 1.0 * np.dot(np.dot(f, self.P), f.T) + q

    def update(self, z: np.ndarray, r: np.ndarray, h: np.ndarray) -> None:
        """A measurement `z` with noise `r` through `h`, in Joseph form."""
        y = z - np.dot(h, self.x)
        pht = np.dot(self.P, h.T)
        k = np.dot(pht, np.linalg.inv(np.dot(h, pht) + r))
        self.x = self.x + np.dot(k, y)
        i_kh = _EYE4 - np.dot(k, h)
        self.P = np.dot(np.dot(i_kh, self.P), i_kh.T) + np.dot(np.dot(k, r), k.T)


class PoseFilter:
    def __init__(self, settings: Settings, site: SiteSettings):
        est, gnss = settings.estimation, settings.gnss
        self.zone = site.site.zone
        self.geoid = site.site.geoid_model
        geodesy.prepare(self.zone, self.geoid)  # not in the tick of the first fix
        self.arm = frames.LeverArm(gnss.antenna_forward_m, gnss.antenna_left_m, gnss.antenna_up_m)
        self.design_rank = FIX_NAMES.index(gnss.design_fix)
        self.position_timeout_s = gnss.position_timeout_s
        self.r_xy = est.gnss_horizontal_noise_m**2
        self.r_h = est.gnss_vertical_noise_m**2
        self.r_heading = est.heading_noise_rad**2
        self.q_pos = est.pose_drift_m_per_sqrt_s**2
        self.q_heading = (est.pose_drift_m_per_sqrt_s / 5.0) ** 2  # rad^2/s: a 5 m lever
        self.kf: RandomWalkKalman | None = None
        self.t_s: float | None = None
        self.t_position_s: float | None = None
        self.method: GnssMethod = GnssMethod.NO_GNSS
        self.correction_age_s = math.nan
        self.last_height_m: float | None = None  # ellipsoidal, from the last 129029
        self.last_heading_rad: float | None = None  # grid heading of the machine
        self.convergence_rad: float | None = None
        self.rejected = 0
        self.updates = 0
        # the filter's state and its covariance's diagonal as floats, read once after each
        # prediction and update (`estimate`, every tick); None: not read since the last
        self._read: tuple[float, ...] | None = None

    # -- measurements --------------------------------------------------------------------

    def _predict_to(self, t_s: float) -> None:
        assert self.kf is not None and self.t_s is not None
        dt = t_s - self.t_s
        if dt <= 0.0:
            return
        self.kf.predict(np.diag([self.q_pos * dt, self.q_pos * dt, self.q_pos * dt, self.q_heading * dt]))
        self._read = None
        self.t_s = t_s

    def _convergence(self, lat_deg: float, lon_deg: float) -> float:
        if self.convergence_rad is None:  # the machine does not travel far while it works
            self.convergence_rad = geodesy.grid_factors(lat_deg, lon_deg, self.zone).convergence_rad
        return self.convergence_rad

    def on_heading(self, reading: GnssHeading, swing_rad: float) -> None:
        if not math.isfinite(reading.heading_rad) or self.convergence_rad is None:
            return  # no grid convergence until a first position fixes where we are
        grid = (reading.heading_rad - self.convergence_rad) % TWO_PI
        self.last_heading_rad = (grid + swing_rad) % TWO_PI
        if self.kf is None:
            return
        self._predict_to(reading.t_sample_s)
        x = self.kf.x
        z = np.array([x[3] + math.remainder(self.last_heading_rad - x[3], TWO_PI)])
        self._update(z, np.array([[0.0, 0.0, 0.0, 1.0]]), np.array([[self.r_heading]]), CHI2_1DOF_999)

    def on_position(self, reading: GnssPositionData, swing_rad: float, pitch_rad: float, roll_rad: float) -> None:
        self.method = reading.method
        self.correction_age_s = reading.correction_age_s
        if FIX_RANK.get(reading.method, 0) == 0 or not math.isfinite(reading.altitude_m):
            return
        self.last_height_m = reading.altitude_m
        self.t_position_s = reading.t_sample_s
        self._position(reading.lat_deg, reading.lon_deg, reading.altitude_m, reading.t_sample_s, swing_rad, pitch_rad, roll_rad, with_height=True)

    def on_rapid(self, reading: GnssRapidPosition, swing_rad: float, pitch_rad: float, roll_rad: float) -> None:
        if self.last_height_m is None or FIX_RANK.get(self.method, 0) == 0:
            return  # no height and no fix quality yet: wait for a Position Data packet
        self._position(reading.lat_deg, reading.lon_deg, self.last_height_m, reading.t_sample_s, swing_rad, pitch_rad, roll_rad, with_height=False)

    def _position(self, lat: float, lon: float, h: float, t_s: float, swing: float, pitch: float, roll: float, with_height: bool) -> None:
        self._convergence(lat, lon)
        if self.last_heading_rad is None:
            return  # the lever arm needs the heading
        antenna = geodesy.to_site(lat, lon, h, self.zone, self.geoid)
        heading = self.kf.x[3] if self.kf is not None else self.last_heading_rad
        centre = frames.swing_centre_from_antenna(antenna, self.arm, float(heading), swing, pitch, roll)
        if self.kf is None:
            self._start(centre, t_s)
            return
        self._predict_to(t_s)
        if with_height:
            self._update(np.array([centre.x_m, centre.y_m, centre.h_m]), np.eye(3, 4), np.diag([self.r_xy, self.r_xy, self.r_h]), CHI2_3DOF_999)
        else:
            self._update(np.array([centre.x_m, centre.y_m]), np.eye(2, 4), np.diag([self.r_xy, self.r_xy]), CHI2_3DOF_999)

    def _start(self, centre: frames.SitePoint, t_s: float) -> None:
        self._read = None
        self.kf = RandomWalkKalman(np.array([centre.x_m, centre.y_m, centre.h_m, self.last_heading_rad]),
                                   np.diag([self.r_xy, self.r_xy, self.r_h, self.r_heading]))
        self.t_s = t_s
        self.updates += 1

    def _update(self, z: np.ndarray, h: np.ndarray, r: np.ndarray, gate: float) -> None:
        assert self.kf is not None
        y = z - h @ self.kf.x
        s = h @ self.kf.P @ h.T + r
        if float(y @ np.linalg.solve(s, y)) > gate:
            self.rejected += 1
            return
        self.kf.update(z, r, h)
        self.kf.x[3] %= TWO_PI
        self._read = None
        self.updates += 1

    # -- the estimate --------------------------------------------------------------------

    def fix_name(self) -> str:
        return FIX_NAMES[FIX_RANK.get(self.method, 0)]

    def estimate(self, t_s: float) -> PoseEstimate | None:
        if self.kf is None or self.t_s is None:
            return None
        age = t_s - self.t_position_s if self.t_position_s is not None else math.inf
        rank = FIX_RANK.get(self.method, 0)
        fix = FIX_NAMES[rank]
        reason = ""
        if age > self.position_timeout_s:
            fix, reason = "none", f"no GNSS Position Data for {age:.1f} s"
        elif rank < self.design_rank:
            reason = f"GNSS fix is {fix}; design-relative work needs {FIX_NAMES[self.design_rank]}"
        # Predicted to t_s: the covariance grows while no measurement comes (its diagonal is
        # all that is read, added to on floats: numpy's 4 x 4 set-up would cost more).
        dt = max(0.0, t_s - self.t_s)
        grow, grow_heading = self.q_pos * dt, self.q_heading * dt
        read = self._read
        if read is None:
            p = self.kf.P
            read = self._read = (*self.kf.x.tolist(), float(p[0, 0]), float(p[1, 1]), float(p[2, 2]), float(p[3, 3]))
        x_m, y_m, h_m, heading, p00, p11, p22, p33 = read
        return PoseEstimate(x_m, y_m, h_m, heading % TWO_PI, math.sqrt(max(p00 + grow, p11 + grow)), math.sqrt(p22 + grow),
                            math.sqrt(p33 + grow_heading), fix, not reason, reason, age)
