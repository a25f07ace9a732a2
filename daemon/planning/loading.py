"""Loading operation (seed 2.3(5)-(6), Fig. 4): from the end of scooping to the truck, the
dump, and back to standby, in the boom plane (the swing between the dig and the truck is the
swing joint's, planned in the site frame; seed 3.1).

The truck is seen in the boom plane as a box: its body, `width_m` across, centred at `x_m`,
its side boards' top `bed_height_m + body_depth_m` above the truck's ground. The bucket holds
its pin still above the body while the bucket cylinder opens it (the dump, seed 2.3(6)); the
pin is placed so that the whole bucket, through the dump, stays `clearance_m` above the side
boards and is centred over the body. Travel to and from the truck keeps the clearance
(`traveling`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from daemon.shared.geometry import kinematics as kin
from daemon.planning import shape
from daemon.planning.errors import PlanningError
from daemon.planning.path import PIVOT_STEP_RAD, Path, PathBuilder
from daemon.shared.geometry.profile import Polyline
from daemon.planning.traveling import CLEARANCE_M, clearance_profile, standby_pose, travel

# Bucket opening for the dump: phi turned this far from the carrying attitude (the top face
# then faces down and forward, past the angle of repose of wet soil).
DUMP_OPENING_RAD = math.radians(120.0)
# A 10 t class dump truck, the default where the site gives none.
TRUCK_BED_HEIGHT_M = 1.9
TRUCK_WIDTH_M = 2.3


@dataclass(frozen=True)
class Truck:
    x_m: float  # body centre along the boom plane, body frame
    ground_z_m: float  # ground under the truck, body frame
    body_depth_m: float = 0.6  # side-board height above the bed
    bed_height_m: float = TRUCK_BED_HEIGHT_M
    width_m: float = TRUCK_WIDTH_M

    @property
    def top_z_m(self) -> float:
        return self.ground_z_m + self.bed_height_m + self.body_depth_m

    @property
    def bed_z_m(self) -> float:
        return self.ground_z_m + self.bed_height_m

    def obstacle(self) -> Polyline:
        """The body as an upper profile (walls 1 mm wide) over its ground."""
        h = 0.5 * self.width_m
        x0, x1 = self.x_m - h, self.x_m + h
        g, t = self.ground_z_m, self.top_z_m
        return Polyline([x0 - 0.001, x0, x1, x1 + 0.001], [g, t, t, g], "truck")

    def outline(self) -> list[tuple[float, float]]:
        """Side view of the body for plots: walls and bed."""
        h = 0.5 * self.width_m
        x0, x1 = self.x_m - h, self.x_m + h
        return [(x0, self.top_z_m), (x0, self.bed_z_m), (x1, self.bed_z_m), (x1, self.top_z_m)]


@dataclass(frozen=True)
class LoadingResult:
    path: Path
    dump_pin: tuple[float, float]
    standby_raised_m: float = 0.0


def dump_poses(truck: Truck, geometry, joints=None, clearance_m: float = CLEARANCE_M) -> tuple[float, float, np.ndarray]:
    """Pin position (x, z) for the dump and the attitudes phi the bucket turns through: from
    carrying (or as curled as the bucket joint allows at that pin) through DUMP_OPENING_RAD."""
    l3 = geometry.bucket_length_m
    first = kin.CARRY_PHI_RAD
    opening = DUMP_OPENING_RAD
    for _ in range(3):
        phis = np.linspace(first, first + opening, int(math.ceil(opening / PIVOT_STEP_RAD)) + 1)
        rx, rz = kin.bucket_outline_array(l3 * np.cos(phis), l3 * np.sin(phis), phis, geometry)
        pin_x = truck.x_m - 0.5 * (float(rx.min()) + float(rx.max()))
        pin_z = truck.top_z_m + clearance_m - float(rz.min())
        if joints is None:
            break
        # With the pin held, the arm's direction is fixed: the bucket joint alone turns phi.
        t12 = _arm_direction(pin_x, pin_z, geometry)
        lo = t12 + joints.bucket.min_rad + shape.BUCKET_STOP_MARGIN_RAD
        hi = t12 + joints.bucket.max_rad - shape.BUCKET_STOP_MARGIN_RAD
        new_first = max(kin.CARRY_PHI_RAD, lo)
        new_opening = min(DUMP_OPENING_RAD, hi - new_first)
        if abs(new_first - first) < 1e-6 and abs(new_opening - opening) < 1e-6:
            break
        first, opening = new_first, new_opening
    return pin_x, pin_z, phis


def _arm_direction(pin_x: float, pin_z: float, geometry) -> float:
    l1, l2 = geometry.boom_length_m, geometry.arm_length_m
    c2 = max(-1.0, min(1.0, (pin_x * pin_x + pin_z * pin_z - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)))
    t2 = -math.acos(c2)
    t1 = math.atan2(pin_z, pin_x) - math.atan2(l2 * math.sin(t2), l1 + l2 * c2)
    return t1 + t2


def plan_loading(truck: Truck, terrain: Polyline, geometry, joints, from_pose: kin.Pose | None = None,
                 clearance_m: float = CLEARANCE_M, design: Polyline | None = None) -> LoadingResult:
    start = from_pose if from_pose is not None else standby_pose(geometry)
    if truck.body_depth_m <= 0:
        raise PlanningError(f"truck body depth {truck.body_depth_m:g} m: must be > 0")
    pin_x, pin_z, phis = dump_poses(truck, geometry, joints, clearance_m)
    l3 = geometry.bucket_length_m
    tips_x = pin_x + l3 * np.cos(phis)
    tips_z = pin_z + l3 * np.sin(phis)
    obstacles = [terrain, truck.obstacle(), design]
    first = kin.Pose(float(tips_x[0]), float(tips_z[0]), float(phis[0]))
    b = PathBuilder()
    b.add_path(travel(start, first, obstacles, geometry, "to_loading", clearance_m, joints=joints))
    b.add("dumping", tips_x, tips_z, phis)
    last = kin.Pose(float(tips_x[-1]), float(tips_z[-1]), float(phis[-1]))
    # Standby in the boom plane may lie inside the truck's outline (the swing back to the dig
    # takes the bucket away from it): then the bucket waits at the standby attitude just clear
    # of the truck, and the swing comes next.
    standby = standby_pose(geometry)
    need = float(clearance_profile(np.array([standby.x_m]), obstacles, [standby.phi_rad], geometry, clearance_m)[0])
    raised = max(0.0, need - standby.z_m)
    end = kin.Pose(standby.x_m, standby.z_m + raised, standby.phi_rad)
    b.add_path(travel(last, end, obstacles, geometry, "to_standby", clearance_m, joints=joints))
    return LoadingResult(b.build(), (pin_x, pin_z), raised)
