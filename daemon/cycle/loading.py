"""The way to the truck: where over the bed the bucket dumps, kept clear of the exclusion
zones, and where the swing may turn while the bucket is near the truck.

`TruckApproach` holds the truck the operator set and its exclusion zones (its cab, which the
supervisor keeps the bucket out of), plans the way to the truck and the dump (`find_unloading`:
the unloading point moved along the bed until the planned bucket keeps `ZONE_CLEARANCE_M`
beyond the supervisor's margin from every zone, `zone_shift`), remembers each position's dump
found clear (until the truck moves), and, for the dump under way, the swing sector over the
truck (`sector`), its edge the swing stops at while the bucket is below the truck's sides
(`fence`), how far the way back may run while the bucket is over the truck (`above_until`)
and whether the bucket is over the bed (`over_bed`). Pure: no clock, no bus.
"""

from __future__ import annotations

import math

import numpy as np

from daemon.cycle.machine import body_frame, scaled_machine, swing_for
from daemon.cycle.site import SiteModel
from daemon.shared.geometry import frames
from daemon.shared.geometry import kinematics as kin
from daemon.shared.geometry.truck import TruckSpec
from daemon.planning import Plan, PlanningError, plan_pass
from daemon.planning.loading import Truck
from daemon.safety.supervisor import ExclusionZone
from daemon.shared.settings import Settings

# The unloading point keeps the bucket this much farther from an exclusion zone than the
# supervisor's margin (m), moved along the bed by the bucket's depth in the zone and
# ZONE_STEP_M more at a time, at most ZONE_TRIES plans, within UNLOAD_SPAN of the bed's
# length either side of its centre.
ZONE_CLEARANCE_M = 0.15
ZONE_STEP_M = 0.1
ZONE_TRIES = 4
UNLOAD_SPAN = 0.35


class TruckApproach:
    """The truck, its exclusion zones, the dumps found clear of them, and the swing's sector
    over the truck for the dump under way."""

    def __init__(self, settings: Settings, site: SiteModel):
        self.settings = settings
        self.cfg = settings.cycle
        self.geometry = settings.geometry
        self.site = site
        self.machine = scaled_machine(settings, self.cfg.load_rate_share)
        self.swing_joint = settings.joints.swing
        self.truck: TruckSpec | None = None
        # what the supervisor keeps the bucket out of for this work (the truck's cab)
        self.zones: list = []
        self.moved: dict[int, tuple[float, str]] = {}  # the dumps found clear of the zones: position -> (u, zone)
        # how far past the dump azimuth the supervisor's stopping judgement may see the swing
        # stop (rad): half the clearance the dump keeps beyond the supervisor's margin, at the
        # bucket's radius
        self.zone_slack_rad = 0.0
        self.swing: float | None = None  # the swing the dump under way is made at
        self.sector: tuple[float, float] | None = None  # swing offsets from `swing` the bucket is over the truck
        # the bucket's lowest point stays above this (body z) while it is over the truck
        self.top_z: float | None = None
        self._above: tuple[Plan, np.ndarray] | None = None  # a plan and its bucket's lowest point per sample

    def use(self, truck: TruckSpec) -> None:
        """The operator's truck: its cab is an exclusion zone, and the dumps are found clear
        again."""
        self.truck = truck
        # the cab, where the driver sits: the one zone a loading machine's operator must keep
        # the bucket out of (the bucket goes round over the bed's rear end)
        self.zones = [ExclusionZone("truck cab", *truck.cab())]
        self.moved = {}  # the truck moved: the dumps are found clear again

    def unloading_start(self, loads: int) -> tuple[float, int, tuple[float, str]]:
        """For the load after `loads`: the unloading point's place along the bed (u, m), its
        position among `cycle.unload_positions`, and where to try it first (u, zone): where
        this position's dump was found clear before (the truck has not moved; each try is a
        plan of a few milliseconds), else u itself."""
        truck = self.truck
        assert truck is not None
        u0, _ = truck.to_bed(*truck.unloading_point(loads, self.cfg.unload_positions))
        position = loads % max(1, self.cfg.unload_positions)
        start = self.moved.get(position, (u0, ""))
        return u0, position, start

    def find_unloading(self, state, measured, start: tuple[float, str]):
        """The loading plan and where along the bed (u, m) it dumps, moved clear of the
        exclusion zones: (plan, swing, frame, top, u, zone, None), or Nones and why not."""
        truck = self.truck
        u, zone = start
        for _ in range(ZONE_TRIES):
            try:
                plan, swing, frame, top = self.plan_to(state, measured, truck.to_site(u, 0.0))
            except (PlanningError, kin.KinematicsError) as exc:
                return None, None, None, None, u, zone, f"no way to the truck: {exc}"
            found = self.zone_shift(plan, frame, top, u)
            if found is None:
                return plan, swing, frame, top, u, zone, None
            shift, zone = found
            moved = u + shift
            if abs(moved) > UNLOAD_SPAN * truck.length_m + 1e-9:
                return None, None, None, None, u, zone, (f"no unloading point over the bed keeps the bucket out of the "
                                                         f"exclusion zone {zone!r}: move the truck")
            u = moved
        return None, None, None, None, u, zone, (f"no unloading point over the bed keeps the bucket out of the exclusion "
                                                 f"zones within {ZONE_TRIES} tries: move the truck")

    def dump_at(self, state, position: int, u0: float, u: float, zone: str, swing: float, top) -> float:
        """The dump found is the one under way: at `u` along the bed (kept for its position
        when it was moved from `u0`), at `swing`, the bed's top at `top` (body frame). The
        height (body z) the bucket rises to before the swing turns over the truck."""
        truck = self.truck
        if u != u0:
            self.moved[position] = (u, zone)
        point = truck.to_site(u, 0.0)
        reach = math.hypot(point[0] - state.pose.x_m, point[1] - state.pose.y_m) + self.geometry.bucket_length_m
        self.zone_slack_rad = 0.5 * ZONE_CLEARANCE_M / max(reach, 1.0)
        self.swing = swing
        self.sector = self.sector_at(state, swing)
        self.top_z = top.z_m + 0.5 * self.cfg.clearance_m
        return self.top_z

    def plan_to(self, state, measured, point: tuple[float, float]):
        """The way to the truck and the dump at site (X, Y) `point` over the bed: the plan,
        the swing it is dumped at, the body frame there and the bed's top in it."""
        truck = self.truck
        pose = state.pose
        azimuth = math.atan2(point[1] - pose.y_m, point[0] - pose.x_m) % (2 * math.pi)
        swing = swing_for(azimuth, measured["swing"], pose, self.swing_joint)
        frame = body_frame(state, swing, self.geometry)
        top = frame.to_body(frames.SitePoint(point[0], point[1], truck.top_h_m))
        ground = frame.to_body(frames.SitePoint(point[0], point[1], truck.ground_h_m))
        terrain, _ = self.site.section(frame)
        model = Truck(top.x_m, ground.z_m, body_depth_m=truck.side_height_m, bed_height_m=truck.floor_height_m,
                      width_m=min(truck.width_m, truck.length_m))
        plan = plan_pass("loading", (top.x_m, ground.z_m), truck.side_height_m, terrain=terrain, machine=self.machine,
                         from_pose=state.tip_body, truck=model, clearance_m=self.cfg.clearance_m)
        return plan, swing, frame, top

    def zone_shift(self, plan, frame, top, u_m: float) -> tuple[float, str] | None:
        """How far along the bed (m, + toward the cab) the unloading point must move for the
        bucket to stay out of the exclusion zones over the truck, and the zone's name; None
        when it is clear. The zones are the supervisor's, grown by its margin and
        `ZONE_CLEARANCE_M` more; the bucket is the plan's, at both side plates, where its tip
        is over the bed above the sides (`top`: the bed's top in the plan's frame) and in the
        dump. The supervisor stops a bucket that would enter a zone, so a dump planned into
        one would stall over the truck."""
        zones = self.zones
        if not zones:
            return None
        path = plan.path
        seg = np.array(path.segment)
        truck = self.truck
        over_bed = (path.z_m >= top.z_m) & (np.abs(path.x_m - top.x_m) <= 0.5 * min(truck.width_m, truck.length_m))
        keep = (seg == "dumping") | ((seg == "to_loading") & over_bed)
        if not keep.any():
            return None
        ox, oz = kin.bucket_outline_array(path.x_m[keep], path.z_m[keep], path.phi_rad[keep], self.geometry)
        site = frame.to_site_array(kin.at_side_plates(ox, oz, self.geometry.bucket_width_m))
        margin = self.settings.safety.exclusion_margin_m + ZONE_CLEARANCE_M
        worst, way, name = 0.0, 0.0, ""
        for zone in zones:
            depth = float(zone.intrusion_array(site, margin).max())
            if depth > worst:
                zone_u, _ = truck.to_bed(zone.x_m, zone.y_m)
                worst, way, name = depth, (-1.0 if zone_u > u_m else 1.0), zone.name
        if worst <= 0.0:
            return None
        return way * (worst + ZONE_STEP_M), name

    def sector_at(self, state, truck_swing: float) -> tuple[float, float]:
        """Swing offsets from `truck_swing` between which some part of the bucket is over the
        truck's bed (its corners' azimuths, widened by half the bucket width and the clearance)."""
        pose = state.pose
        offsets, dist = [], []
        for x, y in self.truck.corners():
            az = math.atan2(y - pose.y_m, x - pose.x_m)
            offsets.append(math.remainder(pose.heading_rad - az - truck_swing, 2 * math.pi))
            dist.append(math.hypot(x - pose.x_m, y - pose.y_m))
        margin = (0.5 * self.geometry.bucket_width_m + self.cfg.clearance_m) / max(min(dist), 1.0)
        return min(offsets) - margin, max(offsets) + margin

    def fence(self, swing_now: float) -> float | None:
        """The swing angle at the edge of the truck's sector on the way to it (None: the
        swing is inside the sector already, or no truck: it waits where it is)."""
        if self.sector is None or self.swing is None:
            return None
        lo, hi = self.sector
        off = math.remainder(swing_now - self.swing, 2 * math.pi)
        if lo <= off <= hi:
            return None
        edge = hi if off > hi else lo
        return math.remainder(self.swing + edge, 2 * math.pi)

    def above_until(self, plan: Plan, plan_t_s: float | None = None) -> float:
        """How far the plan's clock may run while the bucket is over the truck: to the last
        sample before the bucket's lowest point (its outline) comes down below the truck's
        sides and half the clearance, from where the clock stands (`plan_t_s`; None: from the
        plan's start) (0 without a truck height)."""
        if self.top_z is None:
            return 0.0
        if self._above is None or self._above[0] is not plan:
            path = plan.path
            _, oz = kin.bucket_outline_array(path.x_m, path.z_m, path.phi_rad, self.geometry)
            self._above = (plan, oz.min(axis=1))
        bottom = self._above[1]
        i0 = plan.index_at(plan_t_s) if plan_t_s is not None else 0
        below = np.flatnonzero(bottom[i0:] < self.top_z)
        if not len(below):
            return plan.duration_s
        i = i0 + int(below[0])
        return float(plan.t_s[i - 1]) if i > 0 else 0.0

    def over_bed(self, state) -> bool:
        """Whether the bucket (its centre, half its width inside the side boards) is over the
        truck's bed, where what falls from it lands in the bed."""
        tip = state.tip_body
        if tip is None or self.truck is None:
            return False
        half = 0.5 * self.geometry.bucket_length_m
        centre = (tip.x_m - half * math.cos(tip.phi_rad), 0.0, tip.z_m - half * math.sin(tip.phi_rad))
        site = body_frame(state, state.joints["swing"].angle_rad, self.geometry).to_site_array(np.array([centre]))[0]
        return self.truck.inside_bed(float(site[0]), float(site[1]), 0.5 * self.geometry.bucket_width_m)

    def over_truck(self, swing_now: float) -> bool:
        """Whether the swing is inside the truck's sector."""
        lo, hi = self.sector
        off = math.remainder(swing_now - self.swing, 2 * math.pi)
        return lo <= off <= hi
