"""Constraints shared by the trajectory rules: the bucket kept above a line, its attitude kept
inside the bucket joint's range (and, curling at the edge of the reach, the arm's), and the area
a tip path sweeps under a surface."""

from __future__ import annotations

import numpy as np

from daemon.shared.geometry import kinematics as kin

# Margin kept from the bucket joint's end stops when a planned attitude must give way to them.
BUCKET_STOP_MARGIN_RAD = 0.03


# Outline points of the cutting edge and the bottom plate (tip, heel).
BOTTOM_PLATE = (0, kin.HEEL)


def lift_above(x, z, phi, bound, geometry, points=None) -> np.ndarray:
    """Tip heights raised just enough that every point of the bucket outline (or the listed
    `points` of kinematics.BUCKET_PROFILE) is on or above `bound(x)` (a callable on arrays).
    The tip's x and the attitude are kept."""
    ox, oz = kin.bucket_outline_array(x, z, phi, geometry)
    if points is not None:
        ox, oz = ox[:, list(points)], oz[:, list(points)]
    need = bound(ox) - oz
    return np.asarray(z, dtype=float) + np.maximum(0.0, need.max(axis=1))


def lowest_clearance(x, z, phi, bound, geometry) -> np.ndarray:
    """Per pose, the smallest height of the bucket outline above `bound` (negative: below)."""
    ox, oz = kin.bucket_outline_array(x, z, phi, geometry)
    return (oz - bound(ox)).min(axis=1)


def clip_attitude(x, z, phi, geometry, joints, margin_rad: float = BUCKET_STOP_MARGIN_RAD) -> np.ndarray:
    """phi moved, where needed, so that the bucket joint stays `margin_rad` inside its range
    (a bucket that cannot curl further curls as far as it can). Two fixed-point rounds: the
    bucket joint depends on phi through the wrist position."""
    phi = np.array(phi, dtype=float)
    lo = joints.bucket.min_rad + margin_rad
    hi = joints.bucket.max_rad - margin_rad
    for _ in range(3):
        t3 = kin.bucket_joint_array(x, z, phi, geometry)
        t3 = np.where(t3 > hi + 0.5 * (2 * np.pi - (hi - lo)), t3 - 2 * np.pi, t3)
        below = np.minimum(0.0, t3 - lo)
        above = np.maximum(0.0, t3 - hi)
        if not (below.any() or above.any()):
            break
        phi = phi - below - above
    return phi


def curl_within_reach(x, z, phi, phi_from, geometry, joints, rounds: int = 30) -> np.ndarray:
    """phi moved back toward `phi_from` (per sample), where needed, as far as it takes to
    keep the arm joint inside its range: the wrist (the tip less the bucket's length along
    phi) sets the arm's angle, and at the edge of the reach a bucket curled further than the
    arm allows is curled less (it curls as far as the reach lets it). Samples that need no
    change keep their attitude; a sample out of reach even at `phi_from` gets `phi_from`
    (the plan's joint solve then says why it is out of reach)."""
    x = np.asarray(x, dtype=float)
    z = np.asarray(z, dtype=float)
    phi = np.array(phi, dtype=float)
    phi_from = np.broadcast_to(np.asarray(phi_from, dtype=float), phi.shape)

    def arm_ok(p):
        t2 = kin.arm_joint_array(x, z, p, geometry)
        return (t2 >= joints.arm.min_rad) & (t2 <= joints.arm.max_rad)

    bad = ~arm_ok(phi)
    if not bad.any():
        return phi
    lo = np.zeros(phi.shape)  # fraction of the way back to phi_from known bad (0: phi)
    hi = np.ones(phi.shape)  # ... and the fraction taken (1: phi_from)
    for _ in range(rounds):
        mid = 0.5 * (lo + hi)
        ok = arm_ok(phi + mid * (phi_from - phi))
        hi = np.where(bad & ok, mid, hi)
        lo = np.where(bad & ~ok, mid, lo)
    return np.where(bad, phi + hi * (phi_from - phi), phi)


def plate_angles_over(x, z, line, geometry) -> np.ndarray:
    """Per tip position: the smallest tip angle at which the bottom plate (tip -> heel, on the
    +x side) passes on or above every point of `line` (a Polyline) within its length: the
    highest direction, seen from the tip, of the line's vertices inside the half disc of the
    plate's length and of its crossings of the disc's rim. Exact and continuous in the tip
    position; -inf where nothing of the line is within reach."""
    length = kin.BUCKET_BOTTOM_LENGTH * geometry.bucket_length_m
    x = np.asarray(x, dtype=float)
    z = np.asarray(z, dtype=float)
    vx, vz = line.x_m[None, :], line.z_m[None, :]
    dx = vx - x[:, None]
    dz = vz - z[:, None]
    inside = (dx > 1e-9) & (dx * dx + dz * dz <= length * length)
    worst = np.where(inside, np.arctan2(dz, np.where(dx > 0, dx, 1.0)), -np.inf).max(axis=1)
    ax, az = line.x_m[:-1][None, :], line.z_m[:-1][None, :]
    ex, ez = np.diff(line.x_m)[None, :], np.diff(line.z_m)[None, :]
    fx, fz = ax - x[:, None], az - z[:, None]
    qa = ex * ex + ez * ez
    qb = 2.0 * (fx * ex + fz * ez)
    qc = fx * fx + fz * fz - length * length
    disc = qb * qb - 4.0 * qa * qc
    root = np.sqrt(np.maximum(disc, 0.0))
    for sign in (-1.0, 1.0):
        t = (-qb + sign * root) / (2.0 * qa)
        px, pz = fx + t * ex, fz + t * ez
        ok = (disc >= 0) & (t >= 0.0) & (t <= 1.0) & (px > 1e-9)
        worst = np.maximum(worst, np.where(ok, np.arctan2(pz, np.where(px > 0, px, 1.0)), -np.inf).max(axis=1))
    return worst


def swept_area(x, z, surface) -> float:
    """Area between `surface` and the tip path where the tip is below it, for a path whose x
    never increases (a pass toward the machine); vertical pieces add nothing."""
    x = np.asarray(x, dtype=float)
    depth = np.maximum(0.0, surface.z_at(x) - np.asarray(z, dtype=float))
    return float(np.sum(0.5 * (depth[1:] + depth[:-1]) * np.abs(np.diff(x))))
