"""The machine's estimated state, fed reading by reading and asked at the tick's time.

Joint angles come from per-joint Kalman filters on the CiA 406 encoders; the boom angle is
turned from the upper structure's frame into the body frame (seed Fig. 3: the boom plane,
x along its horizontal line) by adding the upper structure's pitch seen in the boom plane,
from the SSI2 inclinometer (the arm and bucket angles are relative and need no correction);
the swing angle is unwrapped; the machine pose comes from GNSS (`pose`). The noise figures come from
the machine file's [estimation] table (documented there with their sources).
"""

from __future__ import annotations

import math
from array import array
from dataclasses import dataclass

import numpy as np

from daemon.estimation.joint import JointEstimate, JointFilter, SlowAngleFilter
from daemon.estimation.pose import PoseEstimate, PoseFilter
from daemon.shared.geometry import frames
from daemon.shared.geometry.frames import boom_plane_pitch_rad
from daemon.shared.geometry.kinematics import Pose, bucket_outline_layout, bucket_points_body_many, forward, front_points_body_many
from daemon.shared.settings import JOINT_NAMES, Settings, SiteSettings, stopping_times_s
from drivers.readings import (
    EncoderReading,
    FigureOfMerit,
    GnssHeading,
    GnssPositionData,
    GnssRapidPosition,
    SlopeReading,
)

try:  # the C build of the terrain's judgement of the bucket (pyproject.toml: optional)
    from daemon.shared.product_model import _native
except ImportError:  # pragma: no cover - a machine without a C compiler at install
    _native = None
# (None too from a build older than the function: the numpy twin answers, never an error in the tick)
_bucket_clearances = getattr(_native, "bucket_clearances", None)


def stopping_distance_rad(rate_rad_s: float, run_on_s: float, brake_rad_s2: float) -> float:
    """How far a joint moving at `rate_rad_s` goes (rad, signed as the rate) when it runs on
    `run_on_s` at that rate and then brakes at `brake_rad_s2` to rest."""
    return rate_rad_s * run_on_s + rate_rad_s * abs(rate_rad_s) / (2.0 * brake_rad_s2)


@dataclass(frozen=True)
class MachineState:
    t_s: float
    joints: dict[str, JointEstimate]  # body-frame angles (boom from the boom plane's horizontal)
    pitch_rad: float  # upper structure, boom side up > 0
    roll_rad: float  # upper structure, right side down > 0
    tilt_known: bool
    pose: PoseEstimate | None
    tip_body: Pose | None = None  # bucket tip (x_m, z_m, phi_rad) in the body frame
    tip_site: frames.TipSitePose | None = None  # ... in the site frame, when the pose is known
    clearance_m: float | None = None  # bucket (edge and bottom, over its width) above the design
    # The machine's pose and its body frame this estimate stands on (None without a pose or a
    # swing angle): what `Estimator.clearances_after` and `fronts_after` predict from.
    machine: frames.MachinePose | None = None
    frame: frames.BodyFrame | None = None


class Estimator:
    def __init__(self, settings: Settings, site: SiteSettings, protection=None):
        """`protection`: a `product_model.protection.DesignProtection` for the site's design,
        or None when the work is not design-relative."""
        self.geometry = g = settings.geometry
        # the front's reach from the boom foot and half the bucket's width (`_strip_clear`)
        self._reach_m = g.boom_length_m + g.arm_length_m + g.bucket_length_m
        self._half_width_m = 0.5 * g.bucket_width_m
        self.protection = protection
        self.lookahead_s, self.valve_response_s = stopping_times_s(settings)
        self.brake_rad_s2 = {name: joint.max_accel_rad_s2 for name, joint in settings.joints.items()}
        est = settings.estimation
        self.filters = {
            name: JointFilter(
                accel_noise_rad_s2=est.joint_accel_noise_rad_s2,
                angle_noise_rad=est.encoder_angle_noise_rad,
                rate_noise_rad_s=est.encoder_rate_noise_rad_s,
                continuous=joint.continuous,
                timestamp_jitter_s=est.timestamp_jitter_s,
                max_rate_rad_s=joint.max_rate_rad_s,
            )
            for name, joint in settings.joints.items()
        }
        tilt_noise = math.radians(est.inclinometer_noise_deg)
        drift = math.radians(est.tilt_drift_deg_per_sqrt_s)
        self.pitch = SlowAngleFilter(drift, tilt_noise)
        self.roll = SlowAngleFilter(drift, tilt_noise)
        self.pose = PoseFilter(settings, site)
        self._swung: tuple[frames.MachinePose, float, frames.BodyFrame] | None = None  # `_frame_swung`'s last
        self._coasting: tuple[MachineState, list[tuple[float, float]]] | None = None  # `_ahead`'s estimate and its terms
        self.use_native = True  # False: numpy even where the C build is there (tests compare both)

    def _attitude_at(self, t_s: float) -> tuple[float, float, float]:
        swing = self.filters["swing"]
        swing_rad = swing.estimate_at(t_s).angle_rad if swing.initialised else 0.0
        return swing_rad, self.pitch.angle_rad, self.roll.angle_rad

    # One method per kind of reading the estimate is made from; the controller's dispatch of
    # each reading by its type (`daemon.loop.Controller`) calls them.

    def on_encoder(self, joint: str, reading: EncoderReading) -> None:
        """A sample of `joint`'s encoder."""
        self.filters[joint].update(reading.angle_rad, reading.rate_rad_s, reading.t_sample_s)

    def on_slope(self, reading: SlopeReading) -> None:
        """The inclinometer's pitch and roll, each where its figure of merit allows."""
        if reading.pitch_fom in (FigureOfMerit.FULLY_FUNCTIONAL, FigureOfMerit.DEGRADED):
            self.pitch.update(reading.pitch_rad, reading.t_sample_s)
        if reading.roll_fom in (FigureOfMerit.FULLY_FUNCTIONAL, FigureOfMerit.DEGRADED):
            self.roll.update(reading.roll_rad, reading.t_sample_s)

    def on_gnss_rapid(self, reading: GnssRapidPosition) -> None:
        self.pose.on_rapid(reading, *self._attitude_at(reading.t_sample_s))

    def on_gnss_position(self, reading: GnssPositionData) -> None:
        self.pose.on_position(reading, *self._attitude_at(reading.t_sample_s))

    def on_gnss_heading(self, reading: GnssHeading) -> None:
        self.pose.on_heading(reading, self._attitude_at(reading.t_sample_s)[0])

    def state_at(self, t_s: float) -> MachineState:
        pitch = self.pitch.angle_rad if self.pitch.t_s is not None else 0.0
        roll = self.roll.angle_rad if self.roll.t_s is not None else 0.0
        plane_pitch = boom_plane_pitch_rad(pitch, roll)
        joints = {}
        for name, f in self.filters.items():
            if f.t_s is not None:
                joints[name] = f.estimate_at(t_s, plane_pitch) if name == "boom" else f.estimate_at(t_s)
        tilt_known = self.pitch.t_s is not None and self.roll.t_s is not None
        pose = self.pose.estimate(t_s)
        tip_body = tip_site = None
        if "boom" in joints and "arm" in joints and "bucket" in joints:
            tip_body = forward(joints["boom"].angle_rad, joints["arm"].angle_rad, joints["bucket"].angle_rad, self.geometry)
            if pose is not None and "swing" in joints:
                machine = frames.MachinePose(pose.x_m, pose.y_m, pose.h_m, pose.heading_rad, joints["swing"].angle_rad, pitch, roll)
                frame = frames.BodyFrame(machine, self.geometry)
                tip_site = frame.tip_pose(*tip_body)
                now = self.protection.distances([(frame, *tip_body)])[0] if self.protection is not None else None
                return MachineState(t_s, joints, pitch, roll, tilt_known, pose, tip_body, tip_site, now, machine, frame)
        return MachineState(t_s, joints, pitch, roll, tilt_known, pose, tip_body, tip_site)

    def _ahead(self, state: MachineState, rates_rad_s: dict[str, float]) -> list[float]:
        """Each joint's angle (`JOINT_NAMES`' order) where the commanded rate takes it in the
        lookahead, plus the way it needs to stop from its present rate: the valve's response
        time at that rate, then rate^2 / 2a at its acceleration limit (the swing of a 20 t
        machine coasts a long way after its valve closes). The estimate's own part (its angles
        and stopping distances) is worked out once per estimate: the supervisor asks about
        several motions from the same one in a tick."""
        memo = self._coasting
        if memo is None or memo[0] is not state:
            joints = state.joints
            response, brake = self.valve_response_s, self.brake_rad_s2
            terms = [(joints[n].angle_rad, stopping_distance_rad(joints[n].rate_rad_s, response, brake[n])) for n in JOINT_NAMES]
            memo = self._coasting = (state, terms)  # holding `state`: its identity is not taken by another
        lookahead, get = self.lookahead_s, rates_rad_s.get
        return [angle + get(n, 0.0) * lookahead + stop for n, (angle, stop) in zip(JOINT_NAMES, memo[1])]

    def _frame_swung(self, m: frames.MachinePose, swing_rad: float) -> frames.BodyFrame:
        """The body frame of the pose `m` with the swing at `swing_rad`. The last one made is
        kept: the supervisor's design protection and its exclusion zones ask for the same one
        in a tick (the commanded motion's)."""
        memo = self._swung
        if memo is not None and memo[0] is m and memo[1] == swing_rad:
            return memo[2]
        frame = frames.BodyFrame(frames.MachinePose(m.x_m, m.y_m, m.h_m, m.heading_rad, swing_rad, m.pitch_rad, m.roll_rad),
                                 self.geometry)
        self._swung = (m, swing_rad, frame)  # holding `m`: its identity is not taken by another pose
        return frame

    def fronts_after(self, state: MachineState, rates: list[dict[str, float] | None], zones=(), margin_m: float = 0.0
                     ) -> list[tuple[np.ndarray, np.ndarray] | None]:
        """Site X/Y/H of the front's points (`kinematics.front_points_body`: the boom, the arm,
        the bucket's outline at both side plates) and their parts, for each set of joint rates
        (swing included): where they take the front in the lookahead time and the stopping
        distance, from the estimate `state`; for None, where it is now. All None without a pose.
        The points are the same ones, in the same order, in every result.

        With `zones` (anything with x_m, y_m, radius_m): all None too when no point of the
        front can come within `margin_m` of any zone in plan at any of these poses: a bound
        from the boom plane's strip (reach and width, the tilt counted), worked out in a few
        dozen operations, so that the points are computed only when a zone is near."""
        m, joints = state.machine, state.joints
        if m is None:
            return [None] * len(rates)
        angles = [[joints[n].angle_rad for n in JOINT_NAMES] if r is None else self._ahead(state, r) for r in rates]
        # for None (now) the estimate's own frame: the same pose, the same swing angle
        bodies = [state.frame if r is None and state.frame is not None else self._frame_swung(m, a[3])
                  for r, a in zip(rates, angles)]
        if zones and all(self._strip_clear(f, zones, margin_m) for f in bodies):
            return [None] * len(rates)
        a = np.array(angles)
        x, y, z, parts = front_points_body_many(a[:, 0], a[:, 1], a[:, 2], self.geometry)
        out = []
        for i, f in enumerate(bodies):
            pin, ex, ey, ez = f.pin, f.ex, f.ey, f.ez
            site = np.empty((len(y), 3))
            for c, origin in enumerate((pin.x_m, pin.y_m, pin.h_m)):
                site[:, c] = origin + x[i] * ex[c] + y * ey[c] + z[i] * ez[c]
            out.append((site, parts))
        return out

    def _strip_clear(self, frame, zones, margin_m: float) -> bool:
        """Whether every zone is farther in plan than its radius and `margin_m` from the
        front at this frame, whatever its joints: every front point is within R = L1 + L2 + L3
        of the boom foot in the boom plane and within half the bucket's width of it, so in
        plan it lies in a rectangle along the plane's horizontal line, widened by the plane's
        tilt (its z and y axes' plan components)."""
        reach, half_w = self._reach_m, self._half_width_m
        ex, ey, ez, pin = frame.ex, frame.ey, frame.ez, frame.pin
        # ex is horizontal and of unit length: (ex0, ex1) along, (-ex1, ex0) across
        ux, uy = ex[0], ex[1]
        along_extra = reach * abs(ez[0] * ux + ez[1] * uy) + half_w * abs(ey[0] * ux + ey[1] * uy)
        across = reach * abs(-ez[0] * uy + ez[1] * ux) + half_w * abs(-ey[0] * uy + ey[1] * ux)
        length = reach + along_extra
        for zone in zones:
            dx, dy = zone.x_m - pin.x_m, zone.y_m - pin.y_m
            u, v = dx * ux + dy * uy, -dx * uy + dy * ux
            du = max(0.0, abs(u) - length)
            dv = max(0.0, abs(v) - across)
            if math.hypot(du, dv) <= zone.radius_m + margin_m:
                return False
        return True

    def ground_clearances_after(self, state: MachineState, ground, rates: list[dict[str, float] | None]) -> list[float | None]:
        """The bucket's height above the ground (`ground`: a `TerrainGrid`, the machine's own
        terrain) where each set of joint rates (the swing's included) takes it in the lookahead
        time and its stopping distance, from the estimate `state`; for None, where it is now:
        the least, over the bucket's outline at both side plates, of its height above the
        ground under it (`TerrainGrid.lowest_at`) (None without a pose, or with no ground under
        the bucket). In the C build (`_native.bucket_clearances`: the outline placed and judged
        in one call) where there is one, else with `kinematics.bucket_points_body_many` and
        `TerrainGrid.least_height_above`: the same arithmetic."""
        m, joints = state.machine, state.joints
        if m is None or ground is None:
            return [None] * len(rates)
        angles = [[joints[n].angle_rad for n in JOINT_NAMES] if r is None else self._ahead(state, r) for r in rates]
        # for None (now) the estimate's own frame: the same pose, the same swing angle
        bodies = [state.frame if r is None and state.frame is not None else self._frame_swung(m, ang[3])
                  for r, ang in zip(rates, angles)]
        if self.use_native and _bucket_clearances is not None:
            rows: list[float] = []
            for f, (boom, arm, bucket, _) in zip(bodies, angles):
                pin = f.pin
                rows += (pin.x_m, pin.y_m, pin.h_m, *f.ex, *f.ey, *f.ez, boom, arm, bucket)
            g = self.geometry
            a, c, y = bucket_outline_layout(g)
            ni, nj = ground.shape
            found = _bucket_clearances(np.ascontiguousarray(ground.h_m), ni, nj, ground.x0_m, ground.y0_m, ground.cell_m,
                                              array("d", rows), g.boom_length_m, g.arm_length_m, g.bucket_length_m, a, c, y)
            return [None if math.isnan(v) else v for v in found]
        a = np.array(angles)
        x, y, z = bucket_points_body_many(a[:, 0], a[:, 1], a[:, 2], self.geometry)
        # the lowest ground round each point: a point is judged in the ground only where it
        # is surely there (a bilinear height across a trench's steep side is not)
        return [ground.least_height_above(f, x[i], y, z[i], use_native=False) for i, f in enumerate(bodies)]

    def clearances_after(self, state: MachineState, rates: list[dict[str, float]]) -> list[float | None]:
        """Clearance above the design where each set of joint rates (the swing's included)
        takes the bucket in the lookahead time and its stopping distance, from the estimate
        `state`, all in one query of design protection (None without a design, pose or
        estimate)."""
        m = state.machine
        if self.protection is None or state.frame is None:
            return [None] * len(rates)
        poses = []
        for r in rates:
            boom, arm, bucket, swing = self._ahead(state, r)
            tip = forward(boom, arm, bucket, self.geometry)
            # the swing too: a bucket swung sideways out of a trench goes through its wall
            frame = state.frame if swing == m.swing_rad else self._frame_swung(m, swing)
            poses.append((frame, *tip))
        return self.protection.distances(poses)
