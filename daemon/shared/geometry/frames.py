"""Site frame <-> body frame of the machine (DESIGN.md "Coordinate systems", seed 3.1).

Frames (all right angles, metres, radians):

- site frame: Japan Plane Rectangular CS, X = grid northing, Y = grid easting, H = orthometric
  height (`geodesy` turns GNSS latitude/longitude/height into it). Note that (X, Y, H) in that
  order is a left-handed triple; every rotation here is written with named axes, never with a
  cross product of site vectors, so the handedness cannot bite.
- upper-structure frame: origin at the swing centre on the ground (the swing axis meets the
  track ground contact plane), f forward (the boom side, perpendicular to the swing axis), l to
  the left (along the boom foot pin), u up along the swing axis. It turns with the swing and
  tilts with the machine; antenna lever arms are given in it.
- body frame: the boom plane (the plane through the swing axis perpendicular to the boom foot
  pin, in which the boom/arm/bucket chain moves), origin at the boom foot pin
  (`boom_foot_forward_m` ahead of and `boom_foot_height_m` above the swing centre, measured on
  the upper structure):
  x forward along the plane's horizontal line, z up along the plane's line of steepest ascent,
  y to the left, normal to the plane (lateral; 0 for every point of the chain). So the chain is
  exactly planar in x-z, x is exactly horizontal, and with no roll the plane is vertical and z
  is the plumb line: the seed's Fig. 3 frame. Joint angles in it are gravity-referenced: the
  boom angle measured on the upper structure plus `boom_plane_pitch_rad(pitch, roll)`, the
  angle of the upper structure's forward axis above the horizontal line of the plane (equal to
  the pitch when there is no roll; the arm and bucket angles are relative and unchanged).

        side view (level machine)                       plan view
                   z
                   ^  boom foot pin = body origin      grid north (+X)
    _______        o-------------> x                    ^   boom plane azimuth
   |  cab  |_______|  . boom_foot_height_m              |  /  = heading - swing
   |_______|_______|  .                                 | /
 ========+================ ground                       |/)
         ^ swing centre   (MachinePose x_m, y_m, h_m)   +----> +Y (grid east)
         |<------->| boom_foot_forward_m

Pose inputs (`MachinePose`): the swing centre in site X/Y/H; `heading_rad`, the grid azimuth
(clockwise from grid north) of the body x axis at swing 0; `swing_rad`, counterclockwise
positive seen from above, so the boom plane's azimuth is heading - swing; `pitch_rad` and
`roll_rad`, the upper structure's attitude, in the senses of aircraft attitude: pitch > 0 when
the boom side is up, roll > 0 when the right side is down. The attitude of the upper structure
is the yaw-pitch-roll (Z-Y-X) rotation with yaw = heading - swing: the horizontal projection of
its forward axis (along which a dual-antenna baseline would lie) has the azimuth heading -
swing however the machine tilts. On a level machine that is the body x axis; when pitch and
roll are both non-zero the boom plane is inclined and its horizontal line, the body x axis,
turns from it by atan(sin(pitch) tan(roll)) to the left (0.44 deg at 5 and 5 deg), which
`BodyFrame` accounts for exactly.

An inclinometer that reports the tilt of its lateral axis from the horizontal (rather than an
Euler roll) reads asin(cos(pitch) sin(roll)); `roll_from_lateral_tilt` undoes that.

Grid and ground: the site frame is a conformal grid whose scale differs from the ground by at
most about 1e-4 inside a zone (and by h/6.4e6 for the height); over a machine's reach of 10 m
that is under 1.5 mm, so machine dimensions are used as grid lengths unscaled.

Pure and fast: plain floats and `math`; `BodyFrame` holds the rotation of one pose so that
many points (a design section) convert at the cost of a few multiplications each, and its
`*_array` methods take numpy arrays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from daemon.shared.errors import BackhoeError

TWO_PI = 2.0 * math.pi
# A point closer than this to the swing axis defines no boom plane.
ON_AXIS_M = 1e-3
# Bounds of a site point: a Japan Plane Rectangular zone spans well under +-1000 km; heights
# of work sites lie between the Dead Sea and the high passes.
SITE_XY_LIMIT_M = 1.0e6
SITE_H_MIN_M, SITE_H_MAX_M = -500.0, 5000.0


class FramesError(BackhoeError):
    """A frame conversion that has no answer (e.g. a point on the swing axis)."""


# ----------------------------------------------------------------------------------------
# Values


@dataclass(frozen=True, slots=True)
class SitePoint:
    """A point in the site frame: X grid northing, Y grid easting, H orthometric height [m]."""

    x_m: float
    y_m: float
    h_m: float


@dataclass(frozen=True, slots=True)
class BodyPoint:
    """A point in the body frame: x forward along the boom plane, y left, z up [m]; origin at
    the boom foot pin."""

    x_m: float
    y_m: float
    z_m: float


@dataclass(frozen=True, slots=True)
class MachinePose:
    """Where the machine stands and how its upper structure is turned and tilted.

    x_m, y_m, h_m: the swing centre on the ground, site frame. heading_rad: grid azimuth of
    the upper structure's forward axis (horizontal projection) at swing 0, clockwise from
    grid north: the body x axis of a level machine. swing_rad: counterclockwise seen from
    above. pitch_rad (boom side up > 0), roll_rad (right side down > 0): the upper
    structure's attitude (yaw-pitch-roll, yaw = heading - swing)."""

    x_m: float
    y_m: float
    h_m: float
    heading_rad: float
    swing_rad: float = 0.0
    pitch_rad: float = 0.0
    roll_rad: float = 0.0

    @property
    def centre(self) -> SitePoint:
        return SitePoint(self.x_m, self.y_m, self.h_m)

    @property
    def boom_azimuth_rad(self) -> float:
        """heading - swing in [0, 2 pi): the grid azimuth of the upper structure's forward axis
        (horizontal projection), and of the body x axis unless the machine is both pitched and
        rolled (then see `BodyFrame.x_azimuth_rad`)."""
        return (self.heading_rad - self.swing_rad) % TWO_PI


@dataclass(frozen=True, slots=True)
class BoomFoot:
    """The boom foot pin on the upper structure, with the machine file's key names so that
    `settings.Geometry` serves wherever a BoomFoot is asked for."""

    boom_foot_forward_m: float
    boom_foot_height_m: float


@dataclass(frozen=True, slots=True)
class LeverArm:
    """An antenna's phase centre on the upper structure, from the swing centre on the ground:
    forward, left, up [m] in the upper-structure frame."""

    forward_m: float
    left_m: float
    up_m: float


@dataclass(frozen=True, slots=True)
class TipSitePose:
    """The bucket tip in the site frame, and the direction of the bucket pin -> tip line:
    azimuth_rad clockwise from grid north in [0, 2 pi), elevation_rad above the horizontal
    (equal to the body frame's phi when the boom plane is vertical, i.e. without roll)."""

    x_m: float
    y_m: float
    h_m: float
    azimuth_rad: float
    elevation_rad: float

    @property
    def point(self) -> SitePoint:
        return SitePoint(self.x_m, self.y_m, self.h_m)


@dataclass(frozen=True, slots=True)
class Bearing:
    """A site point seen from the swing centre: azimuth_rad clockwise from grid north in
    [0, 2 pi), horizontal distance_m, and dh_m, its height above the swing centre."""

    azimuth_rad: float
    distance_m: float
    dh_m: float


# ----------------------------------------------------------------------------------------
# Rotation

Vec = tuple[float, float, float]  # site order (X, Y, H)


def attitude_axes(boom_azimuth_rad: float, pitch_rad: float, roll_rad: float) -> tuple[Vec, Vec, Vec]:
    """Unit vectors of the upper structure's axes (f forward, l left, u up the swing axis) in
    site components (X, Y, H) for the yaw-pitch-roll attitude: yaw = the boom plane's grid
    azimuth."""
    sa, ca = math.sin(boom_azimuth_rad), math.cos(boom_azimuth_rad)
    sp, cp = math.sin(pitch_rad), math.cos(pitch_rad)
    sr, cr = math.sin(roll_rad), math.cos(roll_rad)
    # Level forward and level left (a quarter turn counterclockwise from forward), site X/Y.
    fx, fy = ca, sa
    lx, ly = sa, -ca
    # Pitch about the left axis (boom side up), then roll about the pitched forward axis
    # (right side down), each in the upper structure's own axes.
    a_f, a_l, a_u = -sp * sr, cr, cp * sr
    b_f, b_l, b_u = -sp * cr, -sr, cp * cr
    ex = (cp * fx, cp * fy, sp)
    ey = (a_f * fx + a_l * lx, a_f * fy + a_l * ly, a_u)
    ez = (b_f * fx + b_l * lx, b_f * fy + b_l * ly, b_u)
    return ex, ey, ez


def euler_from_axes(ex: Vec, ey: Vec, ez: Vec) -> tuple[float, float, float]:
    """(boom azimuth in [0, 2 pi), pitch, roll) of upper-structure axes given in site
    components: the inverse of `attitude_axes`."""
    pitch = math.asin(max(-1.0, min(1.0, ex[2])))
    azimuth = math.atan2(ex[1], ex[0]) % TWO_PI
    roll = math.atan2(ey[2], ez[2])
    return azimuth, pitch, roll


def roll_from_lateral_tilt(pitch_rad: float, lateral_tilt_rad: float) -> float:
    """Euler roll for an inclinometer whose second reading is the tilt of the lateral (y) axis
    from the horizontal, asin(cos(pitch) sin(roll))."""
    s = math.sin(lateral_tilt_rad) / math.cos(pitch_rad)
    if abs(s) > 1.0:
        raise FramesError(f"lateral tilt {lateral_tilt_rad:.4f} rad is impossible at pitch {pitch_rad:.4f} rad")
    return math.asin(s)


def boom_plane_pitch_rad(pitch_rad: float, roll_rad: float) -> float:
    """Angle, in the boom plane, from the plane's horizontal line up to the upper structure's
    forward axis: what turns a boom angle measured on the upper structure into the body
    frame's theta1 (add it). Equals the pitch when the roll is 0; differs at second order."""
    return math.atan2(math.sin(pitch_rad), math.cos(pitch_rad) * math.cos(roll_rad))


def boom_plane_lean_rad(pitch_rad: float, roll_rad: float) -> float:
    """Angle of the boom plane from the vertical, positive when its top leans to the right
    (roll > 0): asin(cos(pitch) sin(roll))."""
    return math.asin(max(-1.0, min(1.0, math.cos(pitch_rad) * math.sin(roll_rad))))


def wrap_pi(angle_rad: float) -> float:
    """The angle in [-pi, pi)."""
    return (angle_rad + math.pi) % TWO_PI - math.pi


# ----------------------------------------------------------------------------------------
# The body frame of one pose


class BodyFrame:
    """Site <-> body conversions for one machine pose and boom foot; build once per tick.

    `foot` is anything with `boom_foot_forward_m` and `boom_foot_height_m` (the machine file's
    `geometry`, or a `BoomFoot`). `ex`, `ey`, `ez` are the body axes in site components
    (X, Y, H); `pin` is the body origin in the site frame; `plane_pitch_rad` is
    `boom_plane_pitch_rad` of the pose."""

    __slots__ = ("pose", "ex", "ey", "ez", "pin", "plane_pitch_rad")

    def __init__(self, pose: MachinePose, foot):
        self.pose = pose
        uf, ul, uu = attitude_axes(pose.heading_rad - pose.swing_rad, pose.pitch_rad, pose.roll_rad)
        f, h = foot.boom_foot_forward_m, foot.boom_foot_height_m
        self.pin = SitePoint(
            pose.x_m + f * uf[0] + h * uu[0],
            pose.y_m + f * uf[1] + h * uu[1],
            pose.h_m + f * uf[2] + h * uu[2],
        )
        # The boom plane is spanned by uf and uu. Its horizontal line: the combination of the two
        # with no height; its steepest ascent: the one perpendicular to that. Both have the
        # length sqrt(uf_H^2 + uu_H^2) = sqrt(1 - ul_H^2) > 0 for any tilt below 90 degrees.
        a, b = uf[2], uu[2]
        n = math.hypot(a, b)
        self.ex = ((b * uf[0] - a * uu[0]) / n, (b * uf[1] - a * uu[1]) / n, 0.0)
        self.ey = ul
        self.ez = ((a * uf[0] + b * uu[0]) / n, (a * uf[1] + b * uu[1]) / n, n)
        self.plane_pitch_rad = math.atan2(a, b)

    @property
    def x_azimuth_rad(self) -> float:
        """Grid azimuth of the body x axis (the boom plane's horizontal line) in [0, 2 pi)."""
        return math.atan2(self.ex[1], self.ex[0]) % TWO_PI

    def to_body(self, point: SitePoint) -> BodyPoint:
        """The site point in body coordinates."""
        dx, dy, dh = point.x_m - self.pin.x_m, point.y_m - self.pin.y_m, point.h_m - self.pin.h_m
        ex, ey, ez = self.ex, self.ey, self.ez
        return BodyPoint(
            ex[0] * dx + ex[1] * dy + ex[2] * dh,
            ey[0] * dx + ey[1] * dy + ey[2] * dh,
            ez[0] * dx + ez[1] * dy + ez[2] * dh,
        )

    def to_site(self, point: BodyPoint) -> SitePoint:
        """The body point in site coordinates."""
        bx, by, bz = point.x_m, point.y_m, point.z_m
        ex, ey, ez = self.ex, self.ey, self.ez
        pin = self.pin
        return SitePoint(
            pin.x_m + bx * ex[0] + by * ey[0] + bz * ez[0],
            pin.y_m + bx * ex[1] + by * ey[1] + bz * ez[1],
            pin.h_m + bx * ex[2] + by * ey[2] + bz * ez[2],
        )

    def matrix(self) -> np.ndarray:
        """3x3 rotation whose columns are the body axes in site components (body -> site)."""
        return np.array([self.ex, self.ey, self.ez]).T

    def to_body_array(self, site_xyh: np.ndarray) -> np.ndarray:
        """(N, 3) site points (X, Y, H) -> (N, 3) body points (x, y, z)."""
        pts = np.asarray(site_xyh, dtype=float)
        return (pts - np.array((self.pin.x_m, self.pin.y_m, self.pin.h_m))) @ self.matrix()

    def to_site_array(self, body_xyz: np.ndarray) -> np.ndarray:
        """(N, 3) body points (x, y, z) -> (N, 3) site points (X, Y, H)."""
        pts = np.asarray(body_xyz, dtype=float)
        return pts @ self.matrix().T + np.array((self.pin.x_m, self.pin.y_m, self.pin.h_m))

    def tip_pose(self, x_m: float, z_m: float, phi_rad: float) -> TipSitePose:
        """Site pose of a bucket tip at (x_m, z_m) with pin -> tip angle phi_rad in the body
        frame (`kinematics.forward` of the body-frame joint angles)."""
        ex, ez, pin = self.ex, self.ez, self.pin
        c, s = math.cos(phi_rad), math.sin(phi_rad)
        dx, dy, dh = c * ex[0] + s * ez[0], c * ex[1] + s * ez[1], c * ex[2] + s * ez[2]
        return TipSitePose(
            pin.x_m + x_m * ex[0] + z_m * ez[0],
            pin.y_m + x_m * ex[1] + z_m * ez[1],
            pin.h_m + x_m * ex[2] + z_m * ez[2],
            math.atan2(dy, dx) % TWO_PI,
            math.asin(max(-1.0, min(1.0, dh))),
        )


def site_to_body(point: SitePoint, pose: MachinePose, foot) -> BodyPoint:
    """A site point in the body frame of `pose` (one-off; use `BodyFrame` for many points)."""
    return BodyFrame(pose, foot).to_body(point)


def body_to_site(point: BodyPoint, pose: MachinePose, foot) -> SitePoint:
    """A body point in the site frame."""
    return BodyFrame(pose, foot).to_site(point)


def tip_pose(x_m: float, z_m: float, phi_rad: float, pose: MachinePose, foot) -> TipSitePose:
    """Site pose of the bucket tip for a body-frame tip (x_m, z_m, phi_rad)."""
    return BodyFrame(pose, foot).tip_pose(x_m, z_m, phi_rad)


# ----------------------------------------------------------------------------------------
# Swing targets


def bearing(point: SitePoint, centre: SitePoint | MachinePose) -> Bearing:
    """Azimuth (clockwise from grid north), horizontal distance and height difference of a
    site point from the swing centre."""
    dx, dy = point.x_m - centre.x_m, point.y_m - centre.y_m
    return Bearing(math.atan2(dy, dx) % TWO_PI, math.hypot(dx, dy), point.h_m - centre.h_m)


def swing_to_point(point: SitePoint, pose: MachinePose) -> float:
    """The swing angle that puts the boom plane through a site point, the boom side toward it
    (seed 3.1: the plane through the excavation start point; seed 2 (4): swing targets).

    The upper structure turns about its swing axis, which is tilted with the machine, so the
    answer is exact for a tilted machine too: the point's offset from the axis, in the
    upper structure's current axes, gives the turn still needed. On level ground it is heading - azimuth.
    The result is the current swing plus a turn in [-pi, pi) (the shorter way round); add or
    subtract 2 pi for a machine whose swing range asks for it."""
    uf, ul, uu = attitude_axes(pose.heading_rad - pose.swing_rad, pose.pitch_rad, pose.roll_rad)
    dx, dy, dh = point.x_m - pose.x_m, point.y_m - pose.y_m, point.h_m - pose.h_m
    forward = uf[0] * dx + uf[1] * dy + uf[2] * dh
    left = ul[0] * dx + ul[1] * dy + ul[2] * dh
    if math.hypot(forward, left) < ON_AXIS_M:
        raise FramesError(f"site point X {point.x_m:.3f} Y {point.y_m:.3f} lies on the swing axis: no boom plane passes "
                          f"through it alone")
    return pose.swing_rad + wrap_pi(math.atan2(left, forward))


def pose_at_swing(pose: MachinePose, swing_rad: float) -> MachinePose:
    """The pose after the upper structure turns about its swing axis to `swing_rad`: same
    swing centre and swing axis; pitch and roll (the upper structure's) change when the axis
    is tilted, and so, at second order in the tilt, does the heading (the azimuth of the
    upper structure's forward axis plus the swing)."""
    turn = swing_rad - pose.swing_rad
    uf, ul, uu = attitude_axes(pose.heading_rad - pose.swing_rad, pose.pitch_rad, pose.roll_rad)
    c, s = math.cos(turn), math.sin(turn)
    # Counterclockwise about the up axis: forward turns toward left.
    nx = tuple(c * a + s * b for a, b in zip(uf, ul))
    ny = tuple(-s * a + c * b for a, b in zip(uf, ul))
    azimuth, pitch, roll = euler_from_axes(nx, ny, uu)
    # the heading that differs least from the old one (no jump by 2 pi)
    heading = pose.heading_rad + wrap_pi(azimuth + swing_rad - pose.heading_rad)
    return replace(pose, heading_rad=heading, swing_rad=swing_rad, pitch_rad=pitch, roll_rad=roll)


# ----------------------------------------------------------------------------------------
# GNSS antenna lever arm


def antenna_position(pose: MachinePose, arm: LeverArm) -> SitePoint:
    """Site position of an antenna on the upper structure for the machine pose."""
    uf, ul, uu = attitude_axes(pose.heading_rad - pose.swing_rad, pose.pitch_rad, pose.roll_rad)
    f, left, up = arm.forward_m, arm.left_m, arm.up_m
    return SitePoint(
        pose.x_m + f * uf[0] + left * ul[0] + up * uu[0],
        pose.y_m + f * uf[1] + left * ul[1] + up * uu[1],
        pose.h_m + f * uf[2] + left * ul[2] + up * uu[2],
    )


def swing_centre_from_antenna(antenna: SitePoint, arm: LeverArm, heading_rad: float, swing_rad: float,
                              pitch_rad: float = 0.0, roll_rad: float = 0.0) -> SitePoint:
    """The swing centre on the ground, site frame, from an antenna's site position, its lever
    arm and the attitude (heading, swing, pitch, roll as in `MachinePose`)."""
    uf, ul, uu = attitude_axes(heading_rad - swing_rad, pitch_rad, roll_rad)
    f, left, up = arm.forward_m, arm.left_m, arm.up_m
    return SitePoint(
        antenna.x_m - (f * uf[0] + left * ul[0] + up * uu[0]),
        antenna.y_m - (f * uf[1] + left * ul[1] + up * uu[1]),
        antenna.h_m - (f * uf[2] + left * ul[2] + up * uu[2]),
    )
