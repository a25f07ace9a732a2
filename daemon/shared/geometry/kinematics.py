"""Kinematics of the planar boom/arm/bucket chain (seed 3.2, Fig. 3) and the bucket's shape.

Owns, in the body frame (origin at the boom foot pin, x forward along the boom plane, z up):

- `forward`: joint angles -> bucket tip pose (x_m, z_m, phi_rad), the seed's equations
  x = L1 cos t1 + L2 cos(t1+t2) + L3 cos(t1+t2+t3), z likewise with sin, phi = t1+t2+t3;
- `inverse`: tip pose -> joint angles, analytic, on the branch a real excavator uses, with the
  joint limits of the machine file enforced: a target that cannot be reached or that needs a
  joint beyond its limit raises an error saying why and by how much, never a silent clamp;
- `jacobian` / `joint_rates` / `tip_rates`: tip velocity <-> joint rates (feedforward, time
  scaling);
- vectorised `forward_array` / `inverse_array` for whole paths (numpy);
- `reach_envelope`: the tip's working range for the joint limits;
- `front_points_body`: the boom, the arm and the bucket as points, for the exclusion zones;
- the bucket model (`bucket_outline`, `tip_angle_rad`, `phi_for_tip_angle`, `mouth_angle_rad`):
  the seed's "angle of the bucket tip" (3.3(1)) is the angle between the bucket bottom plane
  and the x axis; the chain only knows phi, the direction of the bucket pin -> tip line. The
  two differ by a fixed angle of the bucket's shape, `BUCKET_BOTTOM_OFFSET_RAD`.

The scalar functions use plain floats and `math` (an IK call is a few microseconds); nothing
here reads a clock or does I/O.

Branch: the arm of a backhoe folds *under* the boom (the arm pin above the line from the boom
foot to the bucket pin), so theta2 lies in (-pi, 0). The mirror branch (theta2 > 0) would need
the arm to bend up across the boom, which its cylinder cannot do; `inverse` never returns it.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from daemon.shared.errors import BackhoeError

TWO_PI = 2.0 * math.pi
# Floating-point round-off allowed at a joint limit (a pose computed from angles exactly at a
# limit comes back a few ulp beyond it); not a tolerance on the limit itself.
LIMIT_ROUNDOFF_RAD = 1e-9

# ----------------------------------------------------------------------------------------
# The bucket's shape, in the bucket frame: origin at the bucket pin, u along pin -> tip, v = u
# turned +90 deg; coordinates in units of the bucket length L3 (so one profile fits any size).
# The cutting edge (tip) is at (1, 0). The shell (bottom plate, heel, back) lies on the +v side,
# the opening on the -v side: with the bucket hanging for a dig toward the machine, +v points
# away from the machine. The figures are the project's, for a generic 20 t class digging bucket
# (the seed gives no bucket drawing); the machine file need not carry them.

# Angle at the tip between the tip -> pin line and the bucket bottom plate (tip -> heel).
# tip angle (seed 3.3(1)) = phi + pi - BUCKET_BOTTOM_OFFSET_RAD.
BUCKET_BOTTOM_OFFSET_RAD = 0.65
# Angle at the tip between the tip -> pin line and the opening (tip -> rim), on the other side.
BUCKET_MOUTH_OFFSET_RAD = 0.25
# Length of the flat bottom plate from the tip to the heel, and of the opening from the tip to
# the rim, in units of L3.
BUCKET_BOTTOM_LENGTH = 0.55
BUCKET_MOUTH_LENGTH = 0.85


def _bucket_profile() -> tuple[tuple[float, float], ...]:
    b, m = BUCKET_BOTTOM_OFFSET_RAD, BUCKET_MOUTH_OFFSET_RAD
    heel = (1.0 - BUCKET_BOTTOM_LENGTH * math.cos(b), BUCKET_BOTTOM_LENGTH * math.sin(b))
    rim = (1.0 - BUCKET_MOUTH_LENGTH * math.cos(m), -BUCKET_MOUTH_LENGTH * math.sin(m))
    # tip, heel, the rounded back up to the pin, the pin, the rim: a closed outline.
    return ((1.0, 0.0), heel, (0.42, 0.40), (0.22, 0.36), (0.06, 0.22), (0.0, 0.0), rim)


BUCKET_PROFILE = _bucket_profile()
# Index of the heel in BUCKET_PROFILE (the bottom plate is tip -> heel).
HEEL = 1

# ----------------------------------------------------------------------------------------
# Errors


class KinematicsError(BackhoeError):
    """A tip pose the machine cannot take."""


class UnreachableError(KinematicsError):
    """The pose is outside what the boom, arm and bucket lengths can reach."""


class JointLimitError(KinematicsError):
    """The pose needs a joint beyond its limit in the machine file."""

    def __init__(self, message: str, joint: str, angle_rad: float, limit_rad: float):
        super().__init__(message)
        self.joint = joint
        self.angle_rad = angle_rad
        self.limit_rad = limit_rad


# ----------------------------------------------------------------------------------------
# Poses


class Pose(NamedTuple):
    """Bucket tip pose in the body frame."""

    x_m: float
    z_m: float
    phi_rad: float


class JointAngles(NamedTuple):
    """theta1 boom (from the x axis), theta2 arm (relative to the boom), theta3 bucket
    (relative to the arm), seed Fig. 3."""

    boom_rad: float
    arm_rad: float
    bucket_rad: float


FRONT_JOINTS = ("boom", "arm", "bucket")  # the front's joints, foot to tip


def forward(theta1: float, theta2: float, theta3: float, geometry) -> Pose:
    """Tip pose (x_m, z_m, phi_rad) for the joint angles; phi = theta1 + theta2 + theta3
    (not wrapped, so that it is continuous along a motion)."""
    a12 = theta1 + theta2
    phi = a12 + theta3
    l1, l2, l3 = geometry.boom_length_m, geometry.arm_length_m, geometry.bucket_length_m
    x = l1 * math.cos(theta1) + l2 * math.cos(a12) + l3 * math.cos(phi)
    z = l1 * math.sin(theta1) + l2 * math.sin(a12) + l3 * math.sin(phi)
    return Pose(x, z, phi)


def bucket_pin(theta1: float, theta2: float, geometry) -> tuple[float, float]:
    """Bucket pin (arm tip) position in the body frame."""
    a12 = theta1 + theta2
    l1, l2 = geometry.boom_length_m, geometry.arm_length_m
    return (l1 * math.cos(theta1) + l2 * math.cos(a12), l1 * math.sin(theta1) + l2 * math.sin(a12))


def arm_pin(theta1: float, geometry) -> tuple[float, float]:
    """Arm pin (boom tip) position in the body frame."""
    return (geometry.boom_length_m * math.cos(theta1), geometry.boom_length_m * math.sin(theta1))


def _fmt(x_m: float, z_m: float, phi_rad: float) -> str:
    return f"tip x={x_m:.2f} m z={z_m:.2f} m phi={phi_rad:.3f} rad"


def _in_range(angle: float, lo: float, hi: float) -> float:
    """The representative of `angle` (mod 2 pi) inside [lo, hi] if there is one, else the one
    nearest the middle of the range (which the limit check then refuses)."""
    if lo <= angle <= hi:
        return angle
    mid = 0.5 * (lo + hi)
    return angle + TWO_PI * round((mid - angle) / TWO_PI)


def inverse(x_m: float, z_m: float, phi_rad: float, geometry, joints=None) -> JointAngles:
    """Joint angles that put the tip at (x_m, z_m) with phi = phi_rad.

    The branch is the excavator's (theta2 < 0, see the module docstring). With `joints` (the
    machine file's `[joints]`), each of boom, arm and bucket must lie within its
    [min_rad, max_rad]; theta3 is taken modulo 2 pi into its range. Raises UnreachableError or
    JointLimitError with a one-line reason and the amount by which the target is out.
    """
    l1 = geometry.boom_length_m
    l2 = geometry.arm_length_m
    l3 = geometry.bucket_length_m
    wx = x_m - l3 * math.cos(phi_rad)
    wz = z_m - l3 * math.sin(phi_rad)
    r2 = wx * wx + wz * wz
    c2 = (r2 - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)
    if c2 > 1.0:
        if c2 > 1.0 + 1e-12:
            raise UnreachableError(_too_far(x_m, z_m, phi_rad, math.sqrt(r2), geometry, joints))
        c2 = 1.0
    elif c2 < -1.0:
        if c2 < -1.0 - 1e-12:
            raise UnreachableError(_too_near(x_m, z_m, phi_rad, math.sqrt(r2), geometry))
        c2 = -1.0
    theta2 = -math.acos(c2)
    theta1 = math.atan2(wz, wx) - math.atan2(l2 * math.sin(theta2), l1 + l2 * c2)
    if theta1 > math.pi:
        theta1 -= TWO_PI
    elif theta1 <= -math.pi:
        theta1 += TWO_PI
    theta3 = phi_rad - theta1 - theta2
    if joints is not None:
        b, a, k = joints.boom, joints.arm, joints.bucket
        e = LIMIT_ROUNDOFF_RAD
        theta3 = _in_range(theta3, k.min_rad - e, k.max_rad + e)
        if not (
            b.min_rad - e <= theta1 <= b.max_rad + e
            and a.min_rad - e <= theta2 <= a.max_rad + e
            and k.min_rad - e <= theta3 <= k.max_rad + e
        ):
            _raise_limit(x_m, z_m, phi_rad, (theta1, theta2, theta3), joints)
    else:
        theta3 = math.remainder(theta3, TWO_PI)
    return JointAngles(theta1, theta2, theta3)


def _too_far(x_m, z_m, phi_rad, pin_m, geometry, joints) -> str:
    where = _fmt(x_m, z_m, phi_rad)
    tip_m = math.hypot(x_m, z_m)
    reach = max_reach_m(geometry, joints)
    if tip_m > reach:
        return f"{where}: tip {tip_m:.2f} m from the boom foot; reach is {reach:.2f} m (out by {tip_m - reach:.2f} m)"
    arm_reach = geometry.boom_length_m + geometry.arm_length_m
    return (
        f"{where}: at this bucket angle the bucket pin would be {pin_m:.2f} m from the boom foot; "
        f"boom and arm reach {arm_reach:.2f} m (out by {pin_m - arm_reach:.2f} m); point the bucket further out"
    )


def _too_near(x_m, z_m, phi_rad, pin_m, geometry) -> str:
    near = abs(geometry.boom_length_m - geometry.arm_length_m)
    return (
        f"{_fmt(x_m, z_m, phi_rad)}: the bucket pin would be {pin_m:.2f} m from the boom foot; "
        f"the folded arm comes no closer than {near:.2f} m (short by {near - pin_m:.2f} m)"
    )


def _raise_limit(x_m, z_m, phi_rad, angles, joints) -> None:
    worst = None
    for name, angle in zip(FRONT_JOINTS, angles):
        joint = getattr(joints, name)
        if angle < joint.min_rad - LIMIT_ROUNDOFF_RAD:
            over, side, limit = joint.min_rad - angle, "min", joint.min_rad
        elif angle > joint.max_rad + LIMIT_ROUNDOFF_RAD:
            over, side, limit = angle - joint.max_rad, "max", joint.max_rad
        else:
            continue
        if worst is None or over > worst[0]:
            worst = (over, name, angle, side, limit)
    assert worst is not None
    over, name, angle, side, limit = worst
    raise JointLimitError(
        f"{_fmt(x_m, z_m, phi_rad)}: needs {name} {angle:.3f} rad, beyond its {side}_rad {limit:.3f} "
        f"by {over:.3f} rad ({math.degrees(over):.1f} deg)",
        name,
        angle,
        limit,
    )


def within_limits(angles, joints, tolerance_rad: float = LIMIT_ROUNDOFF_RAD) -> bool:
    for name, angle in zip(FRONT_JOINTS, angles):
        joint = getattr(joints, name)
        if not joint.min_rad - tolerance_rad <= angle <= joint.max_rad + tolerance_rad:
            return False
    return True


# ----------------------------------------------------------------------------------------
# Velocities


def jacobian(theta1: float, theta2: float, theta3: float, geometry) -> tuple[tuple[float, float, float], ...]:
    """d(x_m, z_m, phi_rad) / d(theta1, theta2, theta3) as three rows. Its determinant is
    L1 L2 sin(theta2): singular only with the arm straight along the boom."""
    l1, l2, l3 = geometry.boom_length_m, geometry.arm_length_m, geometry.bucket_length_m
    a12 = theta1 + theta2
    phi = a12 + theta3
    s3, c3 = l3 * math.sin(phi), l3 * math.cos(phi)
    s2, c2 = l2 * math.sin(a12) + s3, l2 * math.cos(a12) + c3
    s1, c1 = l1 * math.sin(theta1) + s2, l1 * math.cos(theta1) + c2
    return ((-s1, -s2, -s3), (c1, c2, c3), (1.0, 1.0, 1.0))


def tip_rates(angles, rates_rad_s, geometry) -> tuple[float, float, float]:
    """(x_m/s, z_m/s, phi_rad/s) of the tip for joint rates at the given joint angles."""
    j = jacobian(*angles, geometry)
    return tuple(sum(j[r][c] * rates_rad_s[c] for c in range(3)) for r in range(3))  # type: ignore[return-value]


def joint_rates(angles, x_rate_m_s: float, z_rate_m_s: float, phi_rate_rad_s: float, geometry) -> JointAngles:
    """Joint rates (rad/s) that move the tip at the given rates: the inverse of `jacobian`.
    Raises KinematicsError near the straight-arm singularity."""
    theta1, theta2, theta3 = angles
    l1, l2, l3 = geometry.boom_length_m, geometry.arm_length_m, geometry.bucket_length_m
    a12 = theta1 + theta2
    phi = a12 + theta3
    det = l1 * l2 * math.sin(theta2)
    if abs(det) < 1e-6 * l1 * l2:
        raise KinematicsError(f"arm {theta2:.3f} rad is straight along the boom: joint rates undefined")
    # With A = rate1, B = rate1 + rate2, C = phi rate, the tip velocity minus the bucket's
    # part is A * d(boom tip) + B * d(arm): two equations in A and B.
    vx = x_rate_m_s + phi_rate_rad_s * l3 * math.sin(phi)
    vz = z_rate_m_s - phi_rate_rad_s * l3 * math.cos(phi)
    ax, az = -l1 * math.sin(theta1), l1 * math.cos(theta1)
    bx, bz = -l2 * math.sin(a12), l2 * math.cos(a12)
    big_a = (vx * bz - vz * bx) / det
    big_b = (ax * vz - az * vx) / det
    return JointAngles(big_a, big_b - big_a, phi_rate_rad_s - big_b)


# ----------------------------------------------------------------------------------------
# Vectorised paths


def forward_array(theta1, theta2, theta3, geometry) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`forward` over arrays: (x_m, z_m, phi_rad) arrays."""
    t1 = np.asarray(theta1, dtype=float)
    a12 = t1 + np.asarray(theta2, dtype=float)
    phi = a12 + np.asarray(theta3, dtype=float)
    l1, l2, l3 = geometry.boom_length_m, geometry.arm_length_m, geometry.bucket_length_m
    x = l1 * np.cos(t1) + l2 * np.cos(a12) + l3 * np.cos(phi)
    z = l1 * np.sin(t1) + l2 * np.sin(a12) + l3 * np.sin(phi)
    return x, z, phi


def inverse_array(x_m, z_m, phi_rad, geometry, joints=None) -> np.ndarray:
    """`inverse` over arrays: an (n, 3) array of (boom, arm, bucket) angles. If any pose is
    refused, raises the error `inverse` gives for the first refused pose, with its index."""
    x = np.asarray(x_m, dtype=float)
    z = np.asarray(z_m, dtype=float)
    phi = np.asarray(phi_rad, dtype=float)
    l1, l2, l3 = geometry.boom_length_m, geometry.arm_length_m, geometry.bucket_length_m
    wx = x - l3 * np.cos(phi)
    wz = z - l3 * np.sin(phi)
    c2 = (wx * wx + wz * wz - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)
    bad = np.abs(c2) > 1.0 + 1e-12
    c2 = np.clip(c2, -1.0, 1.0)
    t2 = -np.arccos(c2)
    t1 = np.arctan2(wz, wx) - np.arctan2(l2 * np.sin(t2), l1 + l2 * c2)
    t1 = np.where(t1 > math.pi, t1 - TWO_PI, np.where(t1 <= -math.pi, t1 + TWO_PI, t1))
    t3 = phi - t1 - t2
    if joints is not None:
        e = LIMIT_ROUNDOFF_RAD
        lo, hi = joints.bucket.min_rad, joints.bucket.max_rad
        outside = (t3 < lo - e) | (t3 > hi + e)
        t3 = np.where(outside, t3 + TWO_PI * np.round((0.5 * (lo + hi) - t3) / TWO_PI), t3)
        for angle, joint in ((t1, joints.boom), (t2, joints.arm), (t3, joints.bucket)):
            bad |= (angle < joint.min_rad - e) | (angle > joint.max_rad + e)
    else:
        t3 = np.remainder(t3 + math.pi, TWO_PI) - math.pi
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        try:
            inverse(float(x.flat[i]), float(z.flat[i]), float(phi.flat[i]), geometry, joints)
        except KinematicsError as exc:
            exc.index = i  # type: ignore[attr-defined]
            raise
        raise KinematicsError(f"{_fmt(float(x.flat[i]), float(z.flat[i]), float(phi.flat[i]))}: refused")
    return np.stack([t1, t2, t3], axis=-1)


# ----------------------------------------------------------------------------------------
# The bucket


def tip_angle_rad(phi_rad: float) -> float:
    """The seed's angle of the bucket tip (3.3(1)): direction of the bucket bottom plate from
    the tip toward the heel, from the x axis, in (-pi, pi]. Positive: the heel is above the
    tip, the edge biting down (digging toward the machine with the heel trailing behind)."""
    return math.remainder(phi_rad + math.pi - BUCKET_BOTTOM_OFFSET_RAD, TWO_PI)


def phi_for_tip_angle(tip_angle: float, near_phi_rad: float | None = None) -> float:
    """The phi that gives the bucket bottom the tip angle `tip_angle`; with `near_phi_rad`,
    the representative (mod 2 pi) nearest it, else the one in (-3 pi / 2, pi / 2]: the bucket
    ahead of a digging arm."""
    phi = tip_angle + BUCKET_BOTTOM_OFFSET_RAD - math.pi
    if near_phi_rad is not None:
        return phi + TWO_PI * round((near_phi_rad - phi) / TWO_PI)
    return phi


def mouth_angle_rad(phi_rad: float) -> float:
    """Direction of the bucket's opening (top face) from the tip toward the rim, from the
    x axis, in (-pi, pi]. 0: the top face is horizontal with the opening up (seed 3.5(3),
    the moment the boom takes over in scooping)."""
    return math.remainder(phi_rad + math.pi + BUCKET_MOUTH_OFFSET_RAD, TWO_PI)


# phi with the top face horizontal, the bucket curled (carrying).
CARRY_PHI_RAD = -math.pi - BUCKET_MOUTH_OFFSET_RAD


def bucket_outline(x_m: float, z_m: float, phi_rad: float, geometry) -> list[tuple[float, float]]:
    """The bucket's outline (closed polygon, body frame) for the tip pose; starts at the tip,
    then the heel."""
    l3 = geometry.bucket_length_m
    ux, uz = math.cos(phi_rad), math.sin(phi_rad)
    px, pz = x_m - l3 * ux, z_m - l3 * uz
    return [(px + l3 * (a * ux - c * uz), pz + l3 * (a * uz + c * ux)) for a, c in BUCKET_PROFILE]


# `BUCKET_PROFILE`'s coefficients as `bucket_outline_array` takes them, (1, k): a from the tip
# (u - 1), c across (v)
_PROFILE_A = np.array([p[0] for p in BUCKET_PROFILE])[None, :] - 1.0
_PROFILE_C = np.array([p[1] for p in BUCKET_PROFILE])[None, :]
_PROFILE_A.setflags(write=False)
_PROFILE_C.setflags(write=False)


def bucket_outline_array(x_m, z_m, phi_rad, geometry) -> tuple[np.ndarray, np.ndarray]:
    """Outlines for n poses: two (n, k) arrays of x and z, k the profile's points."""
    l3 = geometry.bucket_length_m
    a, c = _PROFILE_A, _PROFILE_C
    if type(x_m) is list and len(x_m) == 1:
        # one pose as lists (the tick's bucket where it is): its cosine and sine on floats,
        # libm's as numpy's, without numpy's set-up for arrays of one
        x, z, phi = float(x_m[0]), float(z_m[0]), float(phi_rad[0])
        ux, uz = math.cos(phi), math.sin(phi)
        return x + l3 * (a * ux - c * uz), z + l3 * (a * uz + c * ux)
    x = np.asarray(x_m, dtype=float)[:, None]
    z = np.asarray(z_m, dtype=float)[:, None]
    phi = np.asarray(phi_rad, dtype=float)[:, None]
    ux, uz = np.cos(phi), np.sin(phi)
    return x + l3 * (a * ux - c * uz), z + l3 * (a * uz + c * ux)


# The front's parts, by the index `front_points_body` gives each point.
FRONT_PARTS = ("boom", "arm", "bucket")
FRONT_STEP_M = 0.5  # the boom's and the arm's points are at most this far apart


def front_points_body(theta1: float, theta2: float, theta3: float, geometry,
                      step_m: float = FRONT_STEP_M) -> tuple[np.ndarray, np.ndarray]:
    """The front as points in the body frame, for what must stay out of a zone: (N, 3) rows
    (x, y, z) and the part of each (an index into FRONT_PARTS). The boom from its foot pin to
    the arm pin and the arm on to the bucket pin, on the boom plane (y = 0), at most `step_m`
    apart; the bucket's outline (`BUCKET_PROFILE`: tip, heel, back, pin, rim, then the middle
    of each edge) at both side plates (y = +-bucket_width_m / 2). A model, not the machine's
    shape: the boom is the straight line between its pins (a real boom's bend stands above
    it), the arm's rear end beyond the arm pin, the cylinders and the bucket linkage are left
    out, and so is the boom's and the arm's own width; the margin the caller grows the zone by
    has to cover them."""
    x, y, z, parts = front_points_body_many(np.array([theta1]), np.array([theta2]), np.array([theta3]), geometry, step_m)
    return np.column_stack([x[0], y, z[0]]), parts


@functools.lru_cache(maxsize=16)
def _front_layout(geometry, step_m: float):
    """Where `front_points_body`'s points sit, pose-free: the boom's and the arm's points as
    shares of their length, the outline's points as (a, c) profile coefficients times L3 (the
    middle of an edge: the mean of its ends'), each point's y and part."""
    l1, l2, l3 = geometry.boom_length_m, geometry.arm_length_m, geometry.bucket_length_m
    f_boom = np.linspace(0.0, 1.0, max(2, math.ceil(l1 / step_m) + 1))
    f_arm = np.linspace(0.0, 1.0, max(2, math.ceil(l2 / step_m) + 1))[1:]  # the arm pin is the boom's last point
    corners = np.array(BUCKET_PROFILE)
    profile = np.vstack([corners, 0.5 * (corners + np.roll(corners, -1, axis=0))])
    a = l3 * np.tile(profile[:, 0] - 1.0, 2)  # both side plates, from the tip
    c = l3 * np.tile(profile[:, 1], 2)
    k = len(profile)
    half = 0.5 * geometry.bucket_width_m
    y = np.concatenate([np.zeros(len(f_boom) + len(f_arm)), np.full(k, half), np.full(k, -half)])
    parts = np.concatenate([np.zeros(len(f_boom), dtype=np.int8), np.ones(len(f_arm), dtype=np.int8),
                            np.full(2 * k, 2, dtype=np.int8)])
    for arr in (f_boom, f_arm, a, c, y, parts):
        arr.setflags(write=False)
    return f_boom, f_arm, a, c, y, parts


def _front_many(theta1, theta2, theta3, geometry):
    """For n poses: the arm pin (x, z), and the bucket's outline at both side plates (x, z),
    each (n, 1) or (n, 2k), as `front_points_body_many` has them (the outline does not depend
    on the boom's and the arm's step). The chain is worked out pose by pose on floats (a few
    poses a tick: numpy's set-up per operation would cost more than the arithmetic), with the
    cosine and sine of `math` (libm's, as the C builds take them), and only the outline, the
    same for every pose, on arrays."""
    a, c = _front_layout(geometry, FRONT_STEP_M)[2:4]
    l1, l2, l3 = geometry.boom_length_m, geometry.arm_length_m, geometry.bucket_length_m
    cos, sin = math.cos, math.sin
    rows = []
    for t1, t2, t3 in zip(np.asarray(theta1, dtype=float).tolist(), np.asarray(theta2, dtype=float).tolist(),
                          np.asarray(theta3, dtype=float).tolist()):
        a12 = t1 + t2
        phi = a12 + t3
        arm_x, arm_z = l1 * cos(t1), l1 * sin(t1)
        pin_x, pin_z = arm_x + l2 * cos(a12), arm_z + l2 * sin(a12)
        ux, uz = cos(phi), sin(phi)
        rows.append((arm_x, arm_z, pin_x, pin_z, ux, uz, pin_x + l3 * ux, pin_z + l3 * uz))
    arm_x, arm_z, pin_x, pin_z, ux, uz, tip_x, tip_z = np.array(rows).reshape(-1, 8).T[:, :, None]
    # the tip is pin + L3 u; an outline point is tip + L3 ((a - 1) u + c v), v = u turned +90 deg
    return arm_x, arm_z, pin_x, pin_z, tip_x + (a * ux - c * uz), tip_z + (a * uz + c * ux)


def front_points_body_many(theta1, theta2, theta3, geometry, step_m: float = FRONT_STEP_M):
    """`front_points_body` for n poses at once (arrays of n joint angles): x and z, each
    (n, N); y (N,) and the parts (N,), the same for every pose."""
    f_boom, f_arm, _, _, y, parts = _front_layout(geometry, step_m)
    arm_x, arm_z, pin_x, pin_z, bucket_x, bucket_z = _front_many(theta1, theta2, theta3, geometry)
    x = np.concatenate([f_boom * arm_x, arm_x + f_arm * (pin_x - arm_x), bucket_x], axis=1)
    z = np.concatenate([f_boom * arm_z, arm_z + f_arm * (pin_z - arm_z), bucket_z], axis=1)
    return x, y, z, parts


def bucket_points_body_many(theta1, theta2, theta3, geometry):
    """The bucket's points of `front_points_body_many` alone (its outline at both side
    plates, the same numbers): x and z (n, 2k), y (2k,)."""
    *_, bucket_x, bucket_z = _front_many(theta1, theta2, theta3, geometry)
    return bucket_x, bucket_outline_layout(geometry)[2], bucket_z


def bucket_outline_layout(geometry) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where `bucket_points_body_many`'s points sit, pose-free, each (2k,) and read-only: a and
    c, the point being the tip + a u + c v in (x, z) with u = (cos phi, sin phi) and v = u
    turned +90 deg, and its y (the side plate's). For a C build that places the outline
    itself, as `_front_many` does."""
    _, _, a, c, y, _ = _front_layout(geometry, FRONT_STEP_M)
    return a, c, y[y.size - a.size:]


def at_side_plates(x_m, z_m, width_m: float) -> np.ndarray:
    """Body-frame points (x, y, z) of the bucket outline points (x, z) (any shape, flattened)
    at both side plates of a bucket `width_m` wide: (2 n, 3), the left plate (y = +w/2) first."""
    x, z = np.ravel(x_m), np.ravel(z_m)
    n = x.size
    out = np.empty((2 * n, 3))
    out[:n, 0], out[:n, 1], out[:n, 2] = x, 0.5 * width_m, z
    out[n:, 0], out[n:, 1], out[n:, 2] = x, -0.5 * width_m, z
    return out


def bucket_offsets(phi_rad: float, geometry) -> list[tuple[float, float]]:
    """Outline points relative to the tip (dx_m, dz_m) for the attitude phi_rad."""
    return bucket_outline(0.0, 0.0, phi_rad, geometry)


# ----------------------------------------------------------------------------------------
# Working range


@functools.lru_cache(maxsize=32)
def max_reach_m(geometry, joints=None) -> float:
    """Farthest tip distance from the boom foot the joint ranges allow (any attitude). The
    boom only turns the chain, so this is a search over the arm and bucket ranges."""
    l1, l2, l3 = geometry.boom_length_m, geometry.arm_length_m, geometry.bucket_length_m
    if joints is None:
        return l1 + l2 + l3
    t2 = np.linspace(joints.arm.min_rad, joints.arm.max_rad, 721)[:, None]
    t3 = np.linspace(joints.bucket.min_rad, joints.bucket.max_rad, 721)[None, :]
    x = l1 + l2 * np.cos(t2) + l3 * np.cos(t2 + t3)
    z = l2 * np.sin(t2) + l3 * np.sin(t2 + t3)
    return float(np.sqrt(x * x + z * z).max())


@dataclass(frozen=True)
class Envelope:
    """Working range of the tip (any bucket attitude), as the lowest and highest reachable
    tip height per column of x (body frame). Columns are `step_m` wide; a column lists the
    extremes over every reachable tip in it, so pockets under the machine are not resolved."""

    x_m: np.ndarray
    z_low_m: np.ndarray
    z_high_m: np.ndarray
    max_reach_m: float
    boom_foot_height_m: float
    boom_foot_forward_m: float

    @property
    def max_depth_m(self) -> float:
        """Deepest tip below the ground under the tracks."""
        return float(-(self.z_low_m.min() + self.boom_foot_height_m))

    @property
    def max_height_m(self) -> float:
        """Highest tip above the ground under the tracks."""
        return float(self.z_high_m.max() + self.boom_foot_height_m)

    @property
    def max_ground_reach_m(self) -> float:
        """Farthest tip on the ground under the tracks, measured from the swing axis."""
        ground = -self.boom_foot_height_m
        ok = (self.z_low_m <= ground) & (self.z_high_m >= ground)
        return float(self.x_m[ok].max() + self.boom_foot_forward_m)

    def outline(self) -> list[tuple[float, float]]:
        """Closed polygon: upper chain left to right, lower chain back."""
        upper = list(zip(self.x_m.tolist(), self.z_high_m.tolist()))
        lower = list(zip(self.x_m.tolist(), self.z_low_m.tolist()))
        return upper + lower[::-1] + upper[:1]


def reach_envelope(geometry, joints, samples: int = 90, step_m: float = 0.05) -> Envelope:
    """The tip's working range for the joint limits, by sampling the joint box (samples^3
    poses); a few tens of milliseconds, meant for checks and plots, not for the loop."""
    t1 = np.linspace(joints.boom.min_rad, joints.boom.max_rad, samples)[:, None, None]
    t2 = np.linspace(joints.arm.min_rad, joints.arm.max_rad, samples)[None, :, None]
    t3 = np.linspace(joints.bucket.min_rad, joints.bucket.max_rad, samples)[None, None, :]
    x, z, _ = forward_array(t1, t2, t3, geometry)
    x = x.ravel()
    z = z.ravel()
    column = np.floor(x / step_m).astype(int)
    first = column.min()
    column -= first
    n = column.max() + 1
    low = np.full(n, np.inf)
    high = np.full(n, -np.inf)
    np.minimum.at(low, column, z)
    np.maximum.at(high, column, z)
    keep = np.isfinite(low)
    xs = (np.arange(n) + first + 0.5) * step_m
    return Envelope(
        xs[keep], low[keep], high[keep], max_reach_m(geometry, joints), geometry.boom_foot_height_m, geometry.boom_foot_forward_m
    )


def _wrist_cos_arm_array(x_m, z_m, phi_rad, geometry):
    """(wrist x, wrist z, cos theta2) of tip poses, the cosine clipped to [-1, 1] (a pose out of
    reach gets the nearest reachable wrist distance)."""
    x = np.asarray(x_m, dtype=float)
    z = np.asarray(z_m, dtype=float)
    phi = np.asarray(phi_rad, dtype=float)
    l1, l2, l3 = geometry.boom_length_m, geometry.arm_length_m, geometry.bucket_length_m
    wx = x - l3 * np.cos(phi)
    wz = z - l3 * np.sin(phi)
    c2 = np.clip((wx * wx + wz * wz - l1 * l1 - l2 * l2) / (2.0 * l1 * l2), -1.0, 1.0)
    return wx, wz, c2


def arm_joint_array(x_m, z_m, phi_rad, geometry) -> np.ndarray:
    """theta2 (<= 0, the excavator's branch) that the tip poses need, without limit checks;
    poses out of reach get the value of the nearest reachable wrist distance (0 fully
    stretched, -pi folded). For keeping planned attitudes inside the arm's range."""
    return -np.arccos(_wrist_cos_arm_array(x_m, z_m, phi_rad, geometry)[2])


def bucket_joint_array(x_m, z_m, phi_rad, geometry) -> np.ndarray:
    """theta3 (in (-pi, pi]) that the tip poses need on the excavator's branch, without limit
    checks; poses out of reach get the value of the nearest reachable wrist distance. For
    keeping planned attitudes inside the bucket joint's range."""
    wx, wz, c2 = _wrist_cos_arm_array(x_m, z_m, phi_rad, geometry)
    l1, l2 = geometry.boom_length_m, geometry.arm_length_m
    t2 = -np.arccos(c2)
    t1 = np.arctan2(wz, wx) - np.arctan2(l2 * np.sin(t2), l1 + l2 * c2)
    return np.remainder(np.asarray(phi_rad, dtype=float) - t1 - t2 + math.pi, TWO_PI) - math.pi
