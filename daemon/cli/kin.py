"""`backhoe kin fk | ik`: the machine file's kinematics, for integrators checking it.

fk: joint angles (boom, arm, bucket; rad, seed Fig. 3) -> tip pose in the body frame.
ik: tip pose -> joint angles on the excavator's branch, within the joint limits; a target that
cannot be reached or needs a joint beyond its limit is refused (status 1) with the reason.
"""

from __future__ import annotations

import argparse
import json
import math
import sys

from daemon.cli._common import add_machine_options, load_settings


def register(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "kin",
        help="forward and inverse kinematics of the machine file",
        description="Forward and inverse kinematics of the boom/arm/bucket chain (seed 3.2) in the "
        "body frame: origin at the boom foot pin, x forward, z up; angles in radians, theta2 relative "
        "to the boom, theta3 relative to the arm, phi = theta1 + theta2 + theta3.",
    )
    actions = parser.add_subparsers(dest="kin_action", metavar="ACTION", required=True)
    fk = actions.add_parser("fk", help="joint angles -> tip pose", description="Tip pose for the joint angles.")
    fk.add_argument("theta1", type=float, metavar="THETA1", help="boom angle from the x axis [rad]")
    fk.add_argument("theta2", type=float, metavar="THETA2", help="arm angle relative to the boom [rad]")
    fk.add_argument("theta3", type=float, metavar="THETA3", help="bucket angle relative to the arm [rad]")
    fk.add_argument("--json", action="store_true", help="print {x_m, z_m, phi_rad} as JSON")
    add_machine_options(fk)
    fk.set_defaults(func=_fk)
    ik = actions.add_parser(
        "ik",
        help="tip pose -> joint angles",
        description="Joint angles for the tip pose, on the branch an excavator uses (arm folded under "
        "the boom), within the machine file's joint limits. A refused target exits with status 1 "
        "and the reason on stderr.",
    )
    ik.add_argument("x", type=float, metavar="X", help="tip x in the body frame [m]")
    ik.add_argument("z", type=float, metavar="Z", help="tip z in the body frame [m]")
    ik.add_argument("phi", type=float, metavar="PHI", help="phi = theta1 + theta2 + theta3 [rad]")
    ik.add_argument("--json", action="store_true", help="print {boom_rad, arm_rad, bucket_rad} as JSON")
    add_machine_options(ik)
    ik.set_defaults(func=_ik)


def _finite(values, names) -> None:
    from daemon.shared.errors import UsageError

    for value, name in zip(values, names):
        if not math.isfinite(value):
            raise UsageError(f"{name} must be a finite number, got {value!r}")


def _fk(args: argparse.Namespace) -> int:
    from daemon.shared.geometry import kinematics as kin

    _finite((args.theta1, args.theta2, args.theta3), ("THETA1", "THETA2", "THETA3"))
    machine = load_settings(args)
    angles = (args.theta1, args.theta2, args.theta3)
    pose = kin.forward(*angles, machine.geometry)
    for name, angle in zip(kin.FRONT_JOINTS, angles):
        joint = getattr(machine.joints, name)
        if not joint.min_rad <= angle <= joint.max_rad:
            print(f"backhoe: note: {name} {angle:.3f} rad is outside its range "
                  f"[{joint.min_rad:.3f}, {joint.max_rad:.3f}] rad", file=sys.stderr)
    if args.json:
        print(json.dumps({"x_m": pose.x_m, "z_m": pose.z_m, "phi_rad": pose.phi_rad}))
    else:
        ground = pose.z_m + machine.geometry.boom_foot_height_m
        print(f"x_m={pose.x_m:.4f} z_m={pose.z_m:.4f} phi_rad={pose.phi_rad:.4f}  "
              f"(tip {pose.x_m + machine.geometry.boom_foot_forward_m:.3f} m ahead of the swing axis, "
              f"{ground:.3f} m above the ground under the tracks; tip angle "
              f"{math.degrees(kin.tip_angle_rad(pose.phi_rad)):.1f} deg)")
    return 0


def _ik(args: argparse.Namespace) -> int:
    from daemon.shared.geometry import kinematics as kin

    _finite((args.x, args.z, args.phi), ("X", "Z", "PHI"))
    machine = load_settings(args)
    angles = kin.inverse(args.x, args.z, args.phi, machine.geometry, machine.joints)
    if args.json:
        print(json.dumps({"boom_rad": angles.boom_rad, "arm_rad": angles.arm_rad, "bucket_rad": angles.bucket_rad}))
    else:
        print(f"boom_rad={angles.boom_rad:.4f} arm_rad={angles.arm_rad:.4f} bucket_rad={angles.bucket_rad:.4f}")
    return 0
