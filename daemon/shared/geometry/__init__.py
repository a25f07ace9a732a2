"""Geometry of the machine and the site (seed 3.1-3.2): the boom/arm/bucket kinematics in the
body frame (`kinematics`, re-exported here), site <-> body frames (`frames`), geodesy
(`geodesy`) and the dump truck the machine loads (`truck`). Pure maths: no I/O, no clock."""

from daemon.shared.geometry.kinematics import (
    JointAngles,
    JointLimitError,
    KinematicsError,
    Pose,
    UnreachableError,
    forward,
    inverse,
    jacobian,
    joint_rates,
    reach_envelope,
)

__all__ = [
    "JointAngles",
    "JointLimitError",
    "KinematicsError",
    "Pose",
    "UnreachableError",
    "forward",
    "inverse",
    "jacobian",
    "joint_rates",
    "reach_envelope",
]
