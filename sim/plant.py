"""The plant: how boom, arm, bucket and swing answer their valves, and what the bucket does
to the ground.

`ExcavatorPlant` is the machine's physics on one fixed step (1 ms): the four valve spools
(`sim.hydraulics.Spool`), the cylinders moving their joints through the linkage
(`sim.linkage`), one pump shared among them, load pressures from gravity, payload and soil
with the relief limit, the swing drive, and the bucket cutting the terrain (`sim.terrain`),
filling with the class's swell (`sim.soil`), spilling and dumping into the truck
(`sim.truck`). The valve command sign follows the joint angle (+ raises the angle, as the
controller and the machine file define it); which cylinder side that feeds is the linkage's
business. Unloaded, a joint's rate is its flow share times at most its `max_rate_rad_s`.

Order of one step: spools -> soil resistance (against the tip's free direction of motion)
-> joint torques (gravity, payload, soil) -> per-function flow demand with the pressure
compensator and relief -> pump limit and flow sharing -> joint rates -> angles and end stops;
every `carve_every` steps (10 ms) the edge carves the terrain along the path it swept and the
bucket's content is updated. Terrain work at 10 ms keeps the step cheap; the edge moves
under a centimetre in that time, less than a cell.

The step runs in C where the optional extension `sim._native` is built (pyproject.toml,
sim/_native.c): the same arithmetic in the same order, so the same floats to the bit; the
Python here is the reference and the fallback. The C core keeps the spools' delay lines
(`Spool.delay` is not advanced under it); it writes everything the plant's readers see
(joints, spools' positions, function states, swing drive, pump factor and power, soil force,
cut depth, clock) back onto these objects after each call, and takes from them at the next
whatever the Python step would read there (a joint put elsewhere, a stuck spool, the payload,
the bucket's content, the terrain). `run` takes many steps with the same valve outputs in one
call.

Pure: state in, state out, `dt_s` given; no clock, no bus.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from daemon.shared.settings import JOINT_NAMES
from sim.hydraulics import (
    CylinderFunction,
    CylinderSpec,
    Figures,
    FrontMasses,
    FrontWeights,
    Spool,
    SwingDrive,
    demand,
    tip_force_torques_at,
)
from sim.linkage import FourBarPins, TrianglePins, front_linkages
from sim.soil import Ledger, SoilModel, retained_share
from sim.terrain import Terrain
from sim.truck import TruckBed

try:  # the C build of the step (pyproject.toml: optional)
    from sim import _native
except ImportError:  # pragma: no cover - a machine without a C compiler at install
    _native = None

FRONT = ("boom", "arm", "bucket")
# kinematics' bucket shape: phi -> the opening's angle (mouth) and the bottom plate's (rake)
BUCKET_MOUTH_OFFSET_RAD = 0.25
BUCKET_BOTTOM_OFFSET_RAD = 0.65
TWO_PI = 2.0 * math.pi
# [E] A bucket holds its load while the ground this far beside its tip (along the boom plane,
# toward and away from the machine) is higher than the tip: it is still inside its cut.
ENCLOSURE_M = 0.5
ENCLOSURE_OFFSETS_M = (-ENCLOSURE_M, -0.5 * ENCLOSURE_M, 0.5 * ENCLOSURE_M, ENCLOSURE_M)


class Joint:
    """One joint's state as the rest of the simulator reads it."""

    __slots__ = ("name", "angle_rad", "rate_rad_s", "min_rad", "max_rad", "continuous", "_spool")

    def __init__(self, name: str, angle_rad: float, min_rad: float, max_rad: float, continuous: bool, spool: Spool):
        self.name = name
        self.angle_rad = angle_rad
        self.rate_rad_s = 0.0
        self.min_rad, self.max_rad = min_rad, max_rad
        self.continuous = continuous
        self._spool = spool

    @property
    def spool(self) -> float:
        """-1..1, the lagged spool position."""
        return self._spool.position

    @property
    def at_end_stop(self) -> int:
        if self.continuous:
            return 0
        if self.angle_rad <= self.min_rad:
            return -1
        if self.angle_rad >= self.max_rad:
            return 1
        return 0


@dataclass(frozen=True)
class Placement:
    """Where the machine stands on the terrain: the swing centre on the ground (site frame),
    the grid heading of the body x axis at swing 0, and the boom foot's offsets."""

    x_m: float
    y_m: float
    h_m: float
    heading_rad: float
    foot_forward_m: float
    foot_height_m: float


@dataclass(frozen=True)
class Front:
    """The simulated machine's hydraulic front, SI: per joint (boom, arm, bucket) its cylinder
    and its pins, and the links' masses (`sim.machine.front_of` makes it from the sim file)."""

    cylinders: dict[str, CylinderSpec]
    pins: dict[str, TrianglePins | FourBarPins]
    masses: FrontMasses


class ExcavatorPlant:
    def __init__(
        self,
        machine,
        initial: dict[str, float],
        *,
        lag_s: float,
        deadband: float,
        delay_s: float,
        step_s: float,
        figures: Figures,
        front: Front,
        soil: SoilModel | None = None,
        terrain: Terrain | None = None,
        truck: TruckBed | None = None,
        placement: Placement | None = None,
        carve_every: int = 10,
    ):
        self.machine = machine
        self.geometry = machine.geometry
        self.figures = figures
        self.front = front
        self.step_s = step_s
        delay_steps = int(round(delay_s / step_s))
        self.linkages = front_linkages(machine.joints, front.pins)
        self.functions: dict[str, CylinderFunction] = {}
        self.joints: dict[str, Joint] = {}
        for name in JOINT_NAMES:
            spec = getattr(machine.joints, name)
            spool = Spool(lag_s, deadband, delay_steps)
            angle = initial[name]
            if not spec.continuous:
                angle = min(max(angle, spec.min_rad), spec.max_rad)
            self.joints[name] = Joint(name, angle, spec.min_rad, spec.max_rad, spec.continuous, spool)
            if name in FRONT:
                self.functions[name] = CylinderFunction(name, spool, front.cylinders[name], self.linkages[name], spec.max_rate_rad_s)
        self.swing = SwingDrive(self.joints["swing"]._spool, machine.joints.swing.max_rate_rad_s, self.figures)
        self._fns = [self.functions[n] for n in FRONT]
        self._front_joints = [self.joints[n] for n in FRONT]
        self._swing_joint = self.joints["swing"]
        self._available_w = self.figures.engine_power_w * self.figures.pump_efficiency
        self._weights = FrontWeights(self.geometry, front.masses)
        self.soil = soil
        self.terrain = terrain
        self.truck = truck
        self.placement = placement
        self.ledger = Ledger()
        self.carve_every = max(1, carve_every)
        self.steps = 0
        self.t_s = 0.0
        self.pump_factor = 1.0
        self.pump_power_w = 0.0
        self.soil_force_n = 0.0
        self.cut_depth_m = 0.0
        self._edge_prev: tuple[float, float, float] | None = None
        self._payload_kg = 0.0
        self._extra_inertia = 0.0
        self.spill_site: tuple[float, float] | None = None
        # the C step (sim/_native.c) where it is built; made last, from the parts above
        self._core = _native.Core(self) if _native is not None else None

    # -- the step --------------------------------------------------------------------------

    def step(self, commands: dict[str, float]) -> None:
        """Advance one physics step with the valve outputs `commands` (-1..1 per joint)."""
        if self._core is not None:
            self._core.run(commands, 1)
        else:
            self._step(commands)

    def run(self, commands: dict[str, float], n: int) -> None:
        """Advance `n` physics steps with the same valve outputs `commands` (in one call to
        the C step where it is built)."""
        if self._core is not None:
            self._core.run(commands, n)
        else:
            for _ in range(n):
                self._step(commands)

    def _step(self, commands: dict[str, float]) -> None:
        """`step` in Python: the reference the C step is tested against."""
        # The step runs 1,000 times per simulated second: the three front functions are
        # written out rather than looped over, and the pose's sines and cosines are taken
        # once and shared by gravity, the soil test, the soil force and its torques.
        dt = self.step_s
        fig = self.figures
        fb, fa, fk = self._fns
        jb, ja, jk = self._front_joints
        sw = self._swing_joint
        swing = self.swing
        get = commands.get
        share_b = fb.spool.step(get("boom", 0.0) if fb.stuck is None else fb.stuck, dt)
        share_a = fa.spool.step(get("arm", 0.0) if fa.stuck is None else fa.stuck, dt)
        share_k = fk.spool.step(get("bucket", 0.0) if fk.stuck is None else fk.stuck, dt)
        swing_share = swing.spool.step(get("swing", 0.0) if swing.stuck is None else swing.stuck, dt)
        t1, t2, t3 = jb.angle_rad, ja.angle_rad, jk.angle_rad
        a12 = t1 + t2
        phi = a12 + t3
        c1, c12, c3 = math.cos(t1), math.cos(a12), math.cos(phi)
        tau_b, tau_a, tau_k = self._weights.torques(c1, c12, c3, self._payload_kg)
        self.soil_force_n = 0.0
        terrain = self.terrain
        if self.soil is not None and self.placement is not None and terrain is not None:
            # cheap tests first: a tip above the highest ground within a block of it cannot
            # cut, and the tip's height alone tells when it is above what any block holds
            g = self.geometry
            p = self.placement
            s1, s12, s3 = math.sin(t1), math.sin(a12), math.sin(phi)
            z1 = g.boom_length_m * s1
            z2 = z1 + g.arm_length_m * s12
            z = z2 + g.bucket_length_m * s3
            H = p.h_m + p.foot_height_m + z  # as _to_site
            below = False
            if H < terrain.ceiling_bound_m + 0.05:
                x1 = g.boom_length_m * c1
                x2 = x1 + g.arm_length_m * c12
                x = x2 + g.bucket_length_m * c3
                azimuth = p.heading_rad - sw.angle_rad
                cos_az, sin_az = math.cos(azimuth), math.sin(azimuth)
                X, Y, H = self._to_site(x, z, cos_az, sin_az)
                below = H < terrain.ceiling(X, Y) + 0.05
            if below:
                fx, fz = self._soil_force(x, z, X, Y, H, phi, c1, s1, c3, s3, cos_az, sin_az, share_b, share_a, share_k)
                if fx or fz:
                    s_b, s_a, s_k = tip_force_torques_at(x1, z1, x2, z2, x, z, fx, fz)
                    tau_b += s_b
                    tau_a += s_a
                    tau_k += s_k
            else:
                self.cut_depth_m = 0.0
        plan_b = demand(fb, share_b, t1, tau_b, fig)
        plan_a = demand(fa, share_a, t2, tau_a, fig)
        plan_k = demand(fk, share_k, t3, tau_k, fig)
        margin = fig.ls_margin_pa
        total_q = plan_b[1] + plan_a[1] + plan_k[1]
        power_w = plan_b[1] * (plan_b[2] + margin) + plan_a[1] * (plan_a[2] + margin) + plan_k[1] * (plan_k[2] + margin)
        swing_q = abs(swing_share) * fig.swing_flow_m3_s
        if swing_q > 0.0:
            total_q += swing_q
            # the motor passes flow in proportion to its speed; the rest of the commanded flow
            # is what it will take as it speeds up
            motor_q = abs(sw.rate_rad_s) / swing.max_rate_rad_s * fig.swing_flow_m3_s
            power_w += motor_q * (swing.pressure_pa + margin)
        factor = 1.0
        if total_q > fig.pump_max_flow_m3_s:
            factor = fig.pump_max_flow_m3_s / total_q
        available_w = self._available_w
        if power_w * factor > available_w:
            factor = available_w / power_w
        self.pump_factor = factor
        self.pump_power_w = power_w * factor
        for fn, joint, (d, q, p_in, overrun, lever, a_in) in ((fb, jb, plan_b), (fa, ja, plan_a), (fk, jk, plan_k)):
            state = fn.state
            if d == 0:
                rate = 0.0
                state.flow_m3_s, state.stalled = 0.0, False
            else:
                q *= factor
                state.flow_m3_s = q
                state.stalled = q <= 0.0
                rate = d * q * overrun / (a_in * abs(lever))
            angle = joint.angle_rad + rate * dt
            if angle <= joint.min_rad:
                angle, rate = joint.min_rad, 0.0
            elif angle >= joint.max_rad:
                angle, rate = joint.max_rad, 0.0
            joint.angle_rad, joint.rate_rad_s = angle, rate
        rate = swing.step_rate(swing_share, factor, self._extra_inertia, dt)
        sw.rate_rad_s = rate
        angle = sw.angle_rad + rate * dt
        if angle > math.pi or angle <= -math.pi:
            angle = math.remainder(angle, TWO_PI)
        sw.angle_rad = angle
        self.steps += 1
        self.t_s += dt
        if self.steps % self.carve_every == 0 and self.terrain is not None and self.placement is not None:
            self._earthwork()

    def _swing_extra_inertia(self, x_m: float) -> float:
        """Payload (kg m^2) about the swing axis with the tip at body `x_m`."""
        # payload at the bucket's horizontal distance from the swing axis
        if self._payload_kg <= 0.0:
            return 0.0
        r = x_m + self.placement.foot_forward_m if self.placement else x_m
        return self._payload_kg * r * r

    # -- geometry --------------------------------------------------------------------------

    def tip_body(self) -> tuple[float, float, float]:
        """Bucket tip (x, z, phi) in the body frame (level machine)."""
        g = self.geometry
        t1, t2, t3 = self.joints["boom"].angle_rad, self.joints["arm"].angle_rad, self.joints["bucket"].angle_rad
        a12, phi = t1 + t2, t1 + t2 + t3
        x = g.boom_length_m * math.cos(t1) + g.arm_length_m * math.cos(a12) + g.bucket_length_m * math.cos(phi)
        z = g.boom_length_m * math.sin(t1) + g.arm_length_m * math.sin(a12) + g.bucket_length_m * math.sin(phi)
        return x, z, phi

    def body_to_site(self, x_m: float, z_m: float) -> tuple[float, float, float]:
        """A boom-plane point to the site frame (X, Y, H); the machine's tilt is neglected
        here (under 1 cm over the reach for the few tenths of a degree of a levelled machine)."""
        azimuth = self.placement.heading_rad - self.joints["swing"].angle_rad
        return self._to_site(x_m, z_m, math.cos(azimuth), math.sin(azimuth))

    def _to_site(self, x_m: float, z_m: float, cos_az: float, sin_az: float) -> tuple[float, float, float]:
        """`body_to_site` with the cosine and sine of the boom plane's azimuth already taken."""
        p = self.placement
        r = p.foot_forward_m + x_m
        return p.x_m + r * cos_az, p.y_m + r * sin_az, p.h_m + p.foot_height_m + z_m

    def tip_site(self) -> tuple[float, float, float]:
        x, z, _ = self.tip_body()
        return self.body_to_site(x, z)

    # -- soil --------------------------------------------------------------------------------

    def _soil_force(self, x: float, z: float, X: float, Y: float, H: float, phi: float, c1: float, s1: float,
                    c3: float, s3: float, cos_az: float, sin_az: float, share_b: float, share_a: float,
                    share_k: float) -> tuple[float, float]:
        """(fx, fz) (N) of the soil on the tip at body (x, z), site (X, Y, H), bucket angle
        `phi`, with the step's spool shares; sets `cut_depth_m` and `soil_force_n`."""
        g = self.geometry
        ground = self.terrain.height(X, Y)
        # free tip velocity from the spools (unloaded rates) for the direction of the cut
        fb, fa, fk = self._fns
        w1 = share_b * fb.max_rate_rad_s
        w2 = share_a * fa.max_rate_rad_s
        w3 = share_k * fk.max_rate_rad_s
        vx = -z * w1 - (z - g.boom_length_m * s1) * w2 - g.bucket_length_m * s3 * w3
        vz = x * w1 + (x - g.boom_length_m * c1) * w2 + g.bucket_length_m * c3 * w3
        speed = math.hypot(vx, vz)
        if speed < 1e-6:
            self.cut_depth_m = max(ground - H, 0.0)
            return 0.0, 0.0
        ux, uz = vx / speed, vz / speed
        # depth of the uncut soil in front of the edge (10 cm ahead along the motion)
        ahead = self._to_site(x + 0.10 * ux, z, cos_az, sin_az)
        ground_ahead = self.terrain.height(ahead[0], ahead[1])
        depth = (ground_ahead if ground_ahead > ground else ground) - H  # max(ground, ground_ahead)
        self.cut_depth_m = depth if depth > 0.0 else 0.0
        if depth <= 0.0:
            return 0.0, 0.0
        # rake: the bottom plate's angle to the direction of travel, within the wedge's range
        plate = phi + math.pi - BUCKET_BOTTOM_OFFSET_RAD
        rake = abs(math.remainder(plate - math.atan2(uz, ux) - math.pi, math.pi))
        soil = self.soil
        heap = self.ledger.bucket_m3 / (g.bucket_width_m * g.bucket_length_m)
        surcharge = soil.unit_weight * (1.0 if 1.0 < heap else heap)  # min(heap, 1.0)
        force = soil.resistance_n(depth, rake, surcharge)
        self.soil_force_n = force
        return -force * ux, -force * uz

    def _earthwork(self) -> None:
        """Carve along the edge's path, fill the bucket, spill, dump."""
        g = self.geometry
        x, z, phi = self.tip_body()
        azimuth = self.placement.heading_rad - self.joints["swing"].angle_rad
        cos_az, sin_az = math.cos(azimuth), math.sin(azimuth)
        X, Y, H = self._to_site(x, z, cos_az, sin_az)
        hw = 0.5 * g.bucket_width_m
        lx, ly = -sin_az * hw, cos_az * hw  # along the edge (to the left)
        cut = 0.0
        if self.soil is not None and H < self.terrain.max_height_m:
            cut = self.terrain.carve_edge(X - lx, Y - ly, X + lx, Y + ly, H)
        led = self.ledger
        if cut > 0.0:
            led.removed_m3 += cut
            led.bucket_m3 += cut
        swell = self.soil.soil.swell if self.soil is not None else 1.25
        capacity_loose = g.bucket_capacity_m3  # heaped (the class's dipper coefficient is the planner's fill)
        led = self.ledger
        if led.bucket_m3 <= 0.0:
            self._payload_kg = self._extra_inertia = 0.0
            return
        in_soil = self.cut_depth_m > 0.0 or H < self._enclosing_ground(x, z, X, Y, cos_az, sin_az) + 0.05
        mouth = math.remainder(phi + math.pi + BUCKET_MOUTH_OFFSET_RAD, TWO_PI)
        hold = capacity_loose if in_soil else capacity_loose * retained_share(mouth)
        excess_bank = led.bucket_m3 - hold / swell
        if excess_bank > 1e-12:
            # falls from under the bucket's centre (between pin and tip)
            cx, cz = x - 0.5 * g.bucket_length_m * math.cos(phi), z - 0.5 * g.bucket_length_m * math.sin(phi)
            fx, fy, _ = self._to_site(cx, cz, cos_az, sin_az)
            led.bucket_m3 -= excess_bank
            if self.truck is not None and not in_soil and self.truck.receive(fx, fy, excess_bank):
                led.truck_m3 += excess_bank
            else:
                led.spilled_m3 += excess_bank
                self.terrain.deposit(fx, fy, excess_bank)
                self.spill_site = (fx, fy)
        self._payload_kg = led.bucket_m3 * (self.soil.soil.density_kg_m3 if self.soil is not None else 1800.0)
        self._extra_inertia = self._swing_extra_inertia(x)  # payload about the swing axis, per 10 ms

    def _enclosing_ground(self, x: float, z: float, X: float, Y: float, cos_az: float, sin_az: float) -> float:
        """The ground the bucket is still inside of: the highest of the ground under the tip
        and `ENCLOSURE_M` to either side of it along the boom plane. A bucket curling up out
        of its cut keeps its load while the uncut face beside it stands higher than its tip;
        only a bucket above the ground around it spills what its mouth angle cannot hold."""
        ground = self.terrain.height(X, Y)
        for dx in ENCLOSURE_OFFSETS_M:
            a = self._to_site(x + dx, z, cos_az, sin_az)
            h = self.terrain.height(a[0], a[1])
            if h > ground:
                ground = h
        return ground

    @property
    def payload_kg(self) -> float:
        return self._payload_kg

    def grid_conservation_error(self, initial_volume_m3: float) -> float:
        """Conservation checked against the terrain grid itself: the grid lost what was cut
        and gained what was spilled back onto it."""
        led = self.ledger
        if led.removed_m3 <= 0.0:
            return 0.0
        grid_removed = initial_volume_m3 - self.terrain.volume_m3() + led.spilled_m3
        return abs(grid_removed - (led.bucket_m3 + led.truck_m3 + led.spilled_m3)) / led.removed_m3
