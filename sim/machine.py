"""The simulated machine as a whole: valve block, joints and sensors on one schedule.

`SimMachine` is pure and driven from outside: ``receive(frame, t_s)`` hands it a frame seen
on the bus, ``advance_to(t_s)`` integrates the plant in fixed physics steps up to `t_s`, and
``take_frames()`` returns what its nodes put on the bus meanwhile, in order. The asyncio
service (`sim.service`) calls these with the monotonic clock; lockstep runs call them with
simulated time, faster than real time and, for a given seed, identically every time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from daemon.shared.errors import ConfigError
from daemon.shared.geometry import frames, geodesy
from daemon.shared.geometry.truck import TruckSpec
from daemon.shared.settings import JOINT_NAMES, Settings, SiteSettings
from drivers import address_claim
from drivers.address_claim import Claimer
from drivers.codec import Codec
from drivers.frames import Frame
from drivers.machine import name_for
from drivers.readings import (
    ControllerHeartbeat,
    EncoderHeartbeat,
    EncoderReading,
    EstopStatus,
    FigureOfMerit,
    GnssHeading,
    GnssPositionData,
    GnssRapidPosition,
    NmtCommandReading,
    SlopeReading,
    ValveCommandReading,
    ValveFlowEstimate,
)
from sim.faults import ADDRESS_NODES, FaultSet, parse_specs
from sim.hydraulics import L_MIN, MPA, CylinderSpec, Figures, FrontMasses
from sim.linkage import FRONT, CylinderLinkage, FourBarPins, LinkageError, TrianglePins, stroke_problems
from sim.nodes import ValveNode
from sim.plant import ExcavatorPlant, Front, Placement
from sim.sensors import FIX_NOISE_M, EncoderNode, EstopNode, GnssNode, Noise
from sim.settings import SimSettings
from sim.soil import SoilModel, soil_class
from sim.terrain import Terrain
from sim.truck import TruckBed

# What the simulated nodes send, each by the kind of reading it decodes to.
SENT = (
    EncoderReading,
    EncoderHeartbeat,
    SlopeReading,
    GnssRapidPosition,
    GnssHeading,
    GnssPositionData,
    ValveFlowEstimate,
    EstopStatus,
)
SLOPE_LATENCY_S = 0.005
# The UTC at simulator time 0 of a run on simulated time (lockstep, replay, the tests):
# 2026-12-14T00:00:00Z, fixed so that such a run's 129029 dates and times are the same every
# time. The service on a real bus gives the wall clock's UTC instead (`sim.service`).
LOCKSTEP_UTC_EPOCH_S = 1_797_206_400.0


@dataclass
class LoopLatency:
    """Time from the end of an encoder burst to the first valve command after it, as the
    machine sees it: the controller's whole sensor-to-valve path including the bus."""

    samples_s: list[float] = field(default_factory=list)
    t_burst_s: float | None = None

    def burst(self, t_s: float) -> None:
        self.t_burst_s = t_s

    def command(self, t_s: float) -> None:
        if self.t_burst_s is not None:
            self.samples_s.append(t_s - self.t_burst_s)
            self.t_burst_s = None


class SimMachine:
    def __init__(
        self,
        machine: Settings,
        sim: SimSettings,
        codec: Codec,
        site: SiteSettings,
        start_time_s: float = 0.0,
        utc_epoch_s: float = LOCKSTEP_UTC_EPOCH_S,
    ):
        self.machine = machine
        self.sim = sim
        self.site = site
        pose = sim.pose
        # Where the machine stands, in the site frame, and its grid heading: the simulator's
        # pose is given as GNSS would see it (JGD2011, true north).
        self.centre = geodesy.to_site(pose.latitude_deg, pose.longitude_deg, pose.ellipsoidal_height_m, site.site.zone, site.site.geoid_model)
        self.convergence_rad = geodesy.grid_factors(pose.latitude_deg, pose.longitude_deg, site.site.zone).convergence_rad
        if pose.heading_reference == "grid":
            self.grid_heading_rad = pose.heading_rad % (2.0 * math.pi)
            self.true_heading_rad = (pose.heading_rad + self.convergence_rad) % (2.0 * math.pi)
        else:
            self.true_heading_rad = pose.heading_rad
            self.grid_heading_rad = (pose.heading_rad - self.convergence_rad) % (2.0 * math.pi)
        ground = load_ground(sim.terrain.file, site.site.zone) if sim.terrain.file else None
        if ground is not None:
            # the machine stands on the file's terrain
            h = float(ground.heights_at(np.array([self.centre.x_m]), np.array([self.centre.y_m]))[0])
            if not math.isfinite(h):
                raise ValueError(f"terrain.file {sim.terrain.file}: no terrain under the machine at X={self.centre.x_m:.2f} Y={self.centre.y_m:.2f}")
            self.centre = frames.SitePoint(self.centre.x_m, self.centre.y_m, h)
        gnss = machine.gnss
        self.antenna_arm = frames.LeverArm(gnss.antenna_forward_m, gnss.antenna_left_m, gnss.antenna_up_m)
        self.codec = codec
        self.step_s = sim.sim.physics_step_s
        self.noise = Noise(sim.sim.seed)
        self.t_s = start_time_s
        self.t0_s = start_time_s
        self.steps = 0
        self.plant = make_plant(machine, sim, self.centre.x_m, self.centre.y_m, self.centre.h_m, self.grid_heading_rad, ground)
        self.joints = self.plant.joints
        self.valve_of: dict[int, str] = {}
        self.encoders: dict[int, tuple[str, EncoderNode]] = {}
        for name, joint in machine.joints.items():
            self.valve_of[joint.valve] = name
            self.encoders[joint.encoder_node] = (name, EncoderNode(joint.encoder_node))
        self.valves = ValveNode(
            sorted(self.valve_of),
            period_s=machine.control.period_s,
            command_timeout_periods=machine.valves.command_timeout_periods,
            heartbeat_timeout_s=machine.valves.heartbeat_timeout_s,
            flow_step_pct=codec.valve_flow_step_pct,
        )
        # Per encoder, what `_emit` reads every period: its joint's name, its node, the joint,
        # and the noise on its angle (1 sigma, rad: the sim file's counts of its resolution).
        counts = sim.noise.encoder_counts
        self._encoder_sources = tuple(
            (name, node, self.joints[name], counts * (2.0 * math.pi / getattr(machine.joints, name).encoder_counts_per_rev))
            for name, node in self.encoders.values()
        )
        self.estop = EstopNode()
        # Each kind of frame the nodes send, every so many physics steps: its period is the DBC's.
        self.period_steps = {kind: max(1, round(codec.periods_s[kind] / self.step_s)) for kind in SENT}
        # no source is due on a step that is not a multiple of all their periods' divisor
        self._emit_every = math.gcd(*self.period_steps.values())
        self.outbox: list[Frame] = []
        # utc_epoch_s: the UTC (POSIX seconds) at start_time_s, for 129029's date and time
        self.gnss_receiver = GnssNode(utc_epoch_s, start_time_s, pose.reference_station_id, pose.correction_age_s)
        self.latency = LoopLatency()
        self.commands_received = 0
        self.frames_received = 0
        # Sources silenced by fault injection: "slope", "gnss", "estop", "valve_flow".
        self.silenced: set[str] = set()
        self.faults = FaultSet(sim.sim.seed, parse_specs(sim.faults.inject))
        self._fault_silenced: set[str] = set()
        self._estop_by_fault = False
        self._commands = {name: 0.0 for name in JOINT_NAMES}
        # The J1939 / ISO 11783 / NMEA 2000 nodes, each with its NAME and address: each sends
        # its messages from its claim's 250 ms on, and none while it has no address.
        addresses = machine.can.addresses
        self.claimers = {node: Claimer(name_for(getattr(sim.names, node)), getattr(addresses, node)) for node in ADDRESS_NODES}
        self._conflicts_made: set[str] = set()
        # Boot: every node announces itself at power-on.
        for node, claimer in self.claimers.items():
            if self.faults.find(0.0, "address", "never_claims", node) is None:
                self.outbox.extend(claimer.start(start_time_s))
        for _, node in self.encoders.values():
            self.outbox.extend(node.boot_frames(codec))

    # -- the bus side ----------------------------------------------------------------------

    def receive(self, frame: Frame, t_s: float) -> None:
        """A frame seen on the bus at `t_s` (the plant first catches up to `t_s`)."""
        self.advance_to(t_s)
        if frame.is_extended_id:
            message = address_claim.parse(frame)
            if message is not None:
                self._on_claim_message(message, t_s)
                return
        reading = self.codec.decode(frame, t_s)
        if reading is None:
            return
        self.frames_received += 1
        if isinstance(reading, ValveCommandReading):
            self.commands_received += 1
            if not self.speaks("valve_block", t_s):
                return  # a node without an address takes no commands: its valves stay Blocked
            self.valves.on_command(reading.valve, reading.flow_pct, reading.state, reading.fail_safe, t_s)
            self.latency.command(t_s)
        elif isinstance(reading, ControllerHeartbeat):
            self.valves.on_heartbeat(reading.sequence, t_s)
        elif isinstance(reading, NmtCommandReading):
            for _, node in self.encoders.values():
                node.on_nmt(reading.command, reading.node_id)
                self.outbox.extend(node.boot_frames(self.codec))

    def _on_claim_message(self, message: address_claim.Claim | address_claim.ClaimRequest, t_s: float) -> None:
        for node, claimer in self.claimers.items():
            if not claimer.started:
                continue  # a node that never claims answers no request either
            was = claimer.address
            self.outbox.extend(claimer.on_message(message, t_s))
            if node == "valve_block" and was == claimer.preferred_address != claimer.address:
                self.valves.lose_address()

    def speaks(self, node: str, t_s: float) -> bool:
        """Whether `node` sends its messages (and the valve node obeys commands) at `t_s`: from
        its claim's 250 ms on while it holds its address (the machine file's: the others
        listen to that one); always when it never claims (a node that does not follow the
        standard)."""
        claimer = self.claimers[node]
        if not claimer.started:
            return True
        return claimer.ready(t_s) and claimer.address == claimer.preferred_address

    def take_frames(self) -> list[Frame]:
        frames, self.outbox = self.outbox, []
        if self.faults.faults:
            frames = self.faults.filter_frames(frames, self.t_s - self.t0_s)
        return frames

    # -- time ------------------------------------------------------------------------------

    def next_step_time_s(self) -> float:
        return self.t0_s + (self.steps + 1) * self.step_s

    def next_send_step(self) -> int:
        """The first physics step (counted as `steps` is) at which the machine may put a frame
        on the bus of its own accord: the next step when frames wait in the outbox or faults
        are injected (a fault may begin on any step), else the next step its nodes send on
        (a multiple of `_emit_every`). Until then, only a received frame puts one there."""
        if self.outbox or self.faults.faults:
            return self.steps + 1
        return (self.steps // self._emit_every + 1) * self._emit_every

    def advance_to(self, t_s: float) -> None:
        """Integrate in physics steps while the next step's time is not after `t_s`.

        The plant takes in one call (`ExcavatorPlant.run`) a step and the steps after it that
        put no frame on the bus and before which no valve timeout can fall, all with that
        step's valve outputs: what a step at a time would do, in fewer calls. With faults
        injected it takes a step at a time (a fault may begin on any step)."""
        limit_s = t_s + 1e-12
        t0_s, step_s = self.t0_s, self.step_s
        # next_step_time_s, inline: most calls (every received frame makes one) take no step
        if t0_s + (self.steps + 1) * step_s > limit_s:
            return
        valves, commands, plant, faults = self.valves, self._commands, self.plant, self.faults
        outputs = tuple(self.valve_of.items())
        emit_every = self._emit_every
        while t0_s + (self.steps + 1) * step_s <= limit_s:
            self.steps += 1
            self.t_s = t0_s + self.steps * step_s
            if valves.update(self.t_s):
                for valve, name in outputs:
                    commands[name] = valves.output(valve)
            last = self.steps
            if faults.faults:
                self._apply_faults()
            else:
                # `update` changes nothing before settled_until_s (the outputs hold)
                settled_s = valves.settled_until_s
                while last % emit_every and t0_s + (last + 1) * step_s <= limit_s and t0_s + (last + 1) * step_s < settled_s:
                    last += 1
            plant.run(commands, last - self.steps + 1)
            if last != self.steps:
                self.steps = last
                self.t_s = t0_s + last * step_s
            if last % emit_every == 0:
                self._emit(last)

    def _apply_faults(self) -> None:
        """Put the faults active now into effect (and lift those that ended)."""
        t, faults = self.t_s - self.t0_s, self.faults  # fault times count from the simulator's start
        for name in JOINT_NAMES:
            stuck_open = faults.find(t, "valve", "stuck_open", name)
            stuck_closed = faults.find(t, "valve", "stuck_closed", name)
            value = stuck_open.value if stuck_open is not None else 0.0 if stuck_closed is not None else None
            if name == "swing":
                self.plant.swing.stuck = value
            else:
                self.plant.functions[name].stuck = value
        for node_id, (name, node) in self.encoders.items():
            if faults.find(t, "encoder", "silent", name) is not None:
                node.silent = True
                self._fault_silenced.add(name)
            elif name in self._fault_silenced:
                node.silent = False
                self._fault_silenced.discard(name)
        for source in ("slope", "gnss", "estop", "valve_flow"):
            if faults.find(t, source, "silent") is not None:
                self.silenced.add(source)
                self._fault_silenced.add(source)
            elif source in self._fault_silenced:
                self.silenced.discard(source)
                self._fault_silenced.discard(source)
        for node, claimer in self.claimers.items():
            conflict = faults.find(t, "address", "conflict", node)
            if conflict is not None and node not in self._conflicts_made:
                # another device claims the node's address: by default with the next lower NAME, which wins
                self._conflicts_made.add(node)
                name = int(conflict.value) if conflict.value is not None else claimer.name_value - 1
                frame = address_claim.claim_frame(name, claimer.preferred_address)
                self.outbox.append(frame)
                self._on_claim_message(address_claim.parse(frame), self.t_s)
        from drivers.readings import EstopState

        pressed = faults.find(t, "estop", "pressed") is not None
        if pressed:
            self.estop.state = EstopState.PRESSED
        elif self.estop.state == EstopState.PRESSED and self._estop_by_fault:
            self.estop.state = EstopState.RELEASED
        self._estop_by_fault = pressed

    def _emit(self, step: int) -> None:
        """Put on the outbox what the nodes send at physics step `step` (advance_to calls it
        only on steps that are a multiple of `_emit_every`)."""
        codec, out, periods = self.codec, self.outbox, self.period_steps
        if step % periods[EncoderReading] == 0:
            sent = False
            faults = self.faults if self.faults.faults else None
            gauss = self.noise.gauss
            for name, node, joint, sigma in self._encoder_sources:
                angle = joint.angle_rad + gauss(sigma)
                rate = joint.rate_rad_s
                if faults is not None:
                    stuck = faults.find(self.t_s - self.t0_s, "encoder", "stuck", name)
                    if stuck is not None:
                        angle = faults.latch(f"encoder.{name}", lambda: stuck.value if stuck.value is not None else joint.angle_rad)
                        rate = 0.0
                    else:
                        faults.unlatch(f"encoder.{name}")
                    noisy = faults.find(self.t_s - self.t0_s, "encoder", "noisy", name)
                    if noisy is not None:
                        angle += faults.rng.normal(0.0, noisy.value)
                frames = node.pdo(codec, angle, rate)
                if frames:
                    out.extend(frames)
                    sent = True
            if sent:
                self.latency.burst(self.t_s)
        if step % periods[EncoderHeartbeat] == 0:
            for _, node in self.encoders.values():
                out.extend(node.heartbeat(codec))
        silenced = self.silenced
        t_s = self.t_s
        if step % periods[SlopeReading] == 0 and "slope" not in silenced and self.speaks("inclinometer", t_s):
            out.append(self._slope_frame())
        if step % periods[ValveFlowEstimate] == 0 and "valve_flow" not in silenced and self.speaks("valve_block", t_s):
            for valve, name in self.valve_of.items():
                joint = self.joints[name]
                extend, retract, state, fail_safe, limit = self.valves.status(valve, joint.spool, joint.at_end_stop)
                out.append(codec.encode_valve_flow(valve, extend, retract, state, fail_safe, limit))
        if step % periods[EstopStatus] == 0 and "estop" not in silenced and self.speaks("estop", t_s):
            out.append(self.estop.frame(codec))
        if "gnss" in silenced or not self.speaks("gnss", t_s):
            return
        rapid = step % periods[GnssRapidPosition] == 0
        heading_due = step % periods[GnssHeading] == 0
        position = step % periods[GnssPositionData] == 0
        if rapid or heading_due or position:
            receiver = self.gnss_receiver
            receiver.next_instant()
            lat, lon, h, azimuth = self._antenna()
            fix = self.fix()
            if rapid and fix != "none":
                out.append(codec.encode_gnss_rapid(lat, lon))
            if heading_due and fix != "none":
                heading = (azimuth + self.noise.gauss(self.sim.noise.heading_rad)) % (2.0 * math.pi)
                out.append(receiver.heading_frame(codec, heading))
            if position:
                pose = self.sim.pose
                out.extend(receiver.position_frames(codec, self.t_s, lat, lon, h, fix, pose.satellites, pose.hdop, pose.geoid_separation_m))

    # -- sensors ---------------------------------------------------------------------------

    def azimuth_rad(self) -> float:
        """True azimuth of the upper structure's forward axis (clockwise from north), as the
        dual-antenna receiver reports it; swing is counterclockwise positive."""
        return (self.true_heading_rad - self.joints["swing"].angle_rad) % (2.0 * math.pi)

    def attitude(self) -> tuple[float, float]:
        """(pitch, roll) of the upper structure: the undercarriage's tilt seen along the boom
        plane as it swings (small-angle rotation of the tilt vector)."""
        pose, swing = self.sim.pose, self.joints["swing"].angle_rad
        base_pitch, base_roll = math.radians(pose.pitch_deg), math.radians(pose.roll_deg)
        pitch = base_pitch * math.cos(swing) + base_roll * math.sin(swing)
        roll = -base_pitch * math.sin(swing) + base_roll * math.cos(swing)
        return pitch, roll

    def machine_pose(self) -> frames.MachinePose:
        """The true pose, in the site frame, with the grid heading."""
        pitch, roll = self.attitude()
        c = self.centre
        return frames.MachinePose(c.x_m, c.y_m, c.h_m, self.grid_heading_rad, self.joints["swing"].angle_rad, pitch, roll)

    def fix(self) -> str:
        """The fix the receiver reports now (the pose's, or a fault's)."""
        if self.faults.faults:
            fault = self.faults.find(self.t_s - self.t0_s, "gnss", "fix")
            if fault is not None:
                return fault.value
        return self.sim.pose.fix

    def _slope_frame(self) -> Frame:
        pitch, roll = self.attitude()
        sigma = math.radians(self.sim.noise.inclinometer_deg)
        if self.faults.faults:
            if self.faults.find(self.t_s - self.t0_s, "slope", "stuck") is not None:
                pitch, roll = self.faults.latch("slope", lambda: (pitch, roll))
            else:
                self.faults.unlatch("slope")
            noisy = self.faults.find(self.t_s - self.t0_s, "slope", "noisy")
            if noisy is not None:
                sigma = math.hypot(sigma, math.radians(noisy.value))
        return self.codec.encode_slope(
            pitch + self.noise.gauss(sigma),
            roll + self.noise.gauss(sigma),
            pitch_fom=FigureOfMerit.FULLY_FUNCTIONAL,
            roll_fom=FigureOfMerit.FULLY_FUNCTIONAL,
            latency_s=SLOPE_LATENCY_S,
        )

    def _antenna(self) -> tuple[float, float, float, float]:
        """Antenna latitude, longitude, ellipsoidal height (with RTK noise) and the true azimuth
        of the upper structure: the lever arm turned with the swing and tilted with the upper
        structure, in the site frame, then back to JGD2011."""
        antenna = frames.antenna_position(self.machine_pose(), self.antenna_arm)
        noise = self.sim.noise
        sigma_h, sigma_v = noise.gnss_horizontal_m, noise.gnss_vertical_m
        fix = self.fix()
        if fix != "rtk-fixed":
            sigma_h, sigma_v = max(sigma_h, FIX_NOISE_M[fix][0]), max(sigma_v, FIX_NOISE_M[fix][1])
        if self.faults.faults:
            noisy = self.faults.find(self.t_s - self.t0_s, "gnss", "noisy")
            if noisy is not None:
                sigma_h, sigma_v = math.hypot(sigma_h, noisy.value), math.hypot(sigma_v, noisy.value)
        point = geodesy.to_llh(
            antenna.x_m + self.noise.gauss(sigma_h),
            antenna.y_m + self.noise.gauss(sigma_h),
            antenna.h_m + self.noise.gauss(sigma_v),
            self.site.site.zone,
            self.site.site.geoid_model,
        )
        return point.lat_deg, point.lon_deg, point.h_m, self.azimuth_rad()

    # -- truth -----------------------------------------------------------------------------

    def angles(self) -> dict[str, float]:
        """Joint angles as the joints turn (boom relative to the upper structure)."""
        return {name: self.joints[name].angle_rad for name in JOINT_NAMES}

    def body_angles(self) -> dict[str, float]:
        """The truth in the body frame (seed Fig. 3): the boom from the boom plane's horizontal."""
        angles = self.angles()
        angles["boom"] += frames.boom_plane_pitch_rad(*self.attitude())
        return angles

    def valve_outputs(self) -> dict[str, float]:
        return {name: self.valves.output(valve) for valve, name in self.valve_of.items()}


def load_ground(path: str, zone: int):
    """The present terrain of `terrain.file` (a `Tin` or a `TerrainGrid`: both answer
    heights_at); a relative path is looked up in config/ when it is not found as given."""
    from pathlib import Path

    from daemon.shared.product_model.terrain import load_terrain
    from daemon.shared.settings import CONFIG_DIR

    p = Path(path)
    if not p.is_absolute() and not p.exists():
        p = CONFIG_DIR / p
    return load_terrain(p, zone)


LINK_LENGTH_TOLERANCE_M = 0.001  # the sim file's [links] lengths and the machine file's agree to a millimetre


def figures_of(sim: SimSettings) -> Figures:
    """The sim file's [hydraulics] in SI units."""
    hyd = sim.hydraulics
    return Figures(
        pump_max_flow_m3_s=hyd.pump_max_flow_l_min * L_MIN,
        engine_power_w=hyd.engine_power_kw * 1e3,
        pump_efficiency=hyd.pump_efficiency,
        relief_pa=hyd.relief_mpa * MPA,
        swing_relief_pa=hyd.swing_relief_mpa * MPA,
        ls_margin_pa=hyd.ls_margin_mpa * MPA,
        overrun_max=hyd.overrun_max,
        overrun_ref_pa=hyd.overrun_ref_mpa * MPA,
        swing_torque_nm=hyd.swing_torque_knm * 1e3,
        swing_inertia_kg_m2=hyd.swing_inertia_t_m2 * 1e3,
        swing_flow_m3_s=hyd.swing_flow_l_min * L_MIN,
    )


def front_of(sim: SimSettings) -> Front:
    """The sim file's [cylinders], [pins] and [links] in SI units."""
    cylinders = {}
    for name in FRONT:
        c = getattr(sim.cylinders, name)
        cylinders[name] = CylinderSpec(c.bore_mm / 1000.0, c.rod_mm / 1000.0, c.stroke_mm / 1000.0, count=c.count)
    boom, arm, b = sim.pins.boom, sim.pins.arm, sim.pins.bucket
    pins = {
        "boom": TrianglePins(boom.a_m, boom.b_m, boom.alpha_rad, boom.sign),
        "arm": TrianglePins(arm.a_m, arm.b_m, arm.alpha_rad, arm.sign),
        "bucket": FourBarPins(
            d_m=(b.side_pivot_x_m, b.side_pivot_y_m), e_m=b.bucket_pin_radius_m, e_offset_rad=b.bucket_pin_angle_rad,
            side_m=b.side_link_m, bucket_link_m=b.bucket_link_m, base_m=(b.cylinder_base_x_m, b.cylinder_base_y_m),
            branch=b.branch,
        ),
    }
    k = sim.links
    masses = FrontMasses(k.boom_mass_kg, k.arm_mass_kg, k.bucket_mass_kg, k.boom_com_share, k.arm_com_share,
                         k.bucket_com_share, k.payload_com_share)
    return Front(cylinders, pins, masses)


def front_problems(machine: Settings, sim: SimSettings) -> list[str]:
    """Why the sim file's front is not the machine file's machine, or its cylinders and pins
    cannot move the machine file's joints over their ranges, one line each (the links it is
    figured for are others, the four-bar does not assemble, a length is not monotonic, a
    stroke is too short): nothing when it is and they can."""
    front = front_of(sim)
    problems = []
    for link in ("boom_length_m", "arm_length_m", "bucket_length_m"):
        figured, actual = getattr(sim.links, link), getattr(machine.geometry, link)
        if abs(figured - actual) > LINK_LENGTH_TOLERANCE_M:
            problems.append(f"[links] {link} = {figured:g} m, but the machine file's [geometry] {link} is {actual:g} m: "
                            f"this sim file's front is another machine's (name the machine's own sim file)")
    for name in FRONT:
        joint = getattr(machine.joints, name)
        try:
            linkage = CylinderLinkage(front.pins[name], joint.min_rad, joint.max_rad)
        except LinkageError as exc:
            problems.append(f"[pins.{name}] over [joints.{name}] {joint.min_rad:g}..{joint.max_rad:g} rad: {exc}")
            continue
        for line in stroke_problems(name, linkage, front.cylinders[name].stroke_m):
            problems.append(f"[cylinders.{name}] and [pins.{name}]: {line}")
    return problems


def make_plant(machine: Settings, sim: SimSettings, x_m: float, y_m: float, h_m: float, grid_heading_rad: float,
               ground=None) -> ExcavatorPlant:
    """The plant of `sim`'s configuration for a machine whose swing centre stands at (x, y, h)
    on the site with the body x axis at grid azimuth `grid_heading_rad` at swing 0: the
    terrain grid around it (from `ground`, anything with heights_at, when given; else flat
    with the configured bench), the soil and the truck bed beside it. Raises ConfigError, one
    line a problem, when the sim file's front is not the machine file's (`front_problems`)."""
    problems = front_problems(machine, sim)
    if problems:
        raise ConfigError(problems)
    g = machine.geometry
    ground_h = h_m + sim.terrain.ground_offset_m
    terrain = Terrain.flat(x_m, y_m, ground_h, sim.terrain.half_size_m, sim.terrain.cell_m)
    if ground is not None:
        terrain.take_heights(ground)
    else:
        terrain.cut_bench(x_m, y_m, grid_heading_rad, sim.terrain.bench_edge_m, sim.terrain.bench_depth_m)
    soil = SoilModel(soil_class(sim.soil.soil_class), g.bucket_width_m) if sim.soil.enabled else None
    truck = None
    if sim.truck.enabled:
        t = sim.truck
        c, s = math.cos(grid_heading_rad), math.sin(grid_heading_rad)
        # forward = (cos, sin) in (X, Y); left = (sin, -cos)
        truck = TruckBed(TruckSpec(
            x_m=x_m + t.forward_m * c + t.left_m * s,
            y_m=y_m + t.forward_m * s - t.left_m * c,
            heading_rad=(grid_heading_rad + t.heading_offset_rad) % (2.0 * math.pi),
            ground_h_m=h_m,
            length_m=t.length_m,
            width_m=t.width_m,
            floor_height_m=t.floor_height_m,
            side_height_m=t.side_height_m,
        ))
    placement = Placement(x_m, y_m, h_m, grid_heading_rad, g.boom_foot_forward_m, g.boom_foot_height_m)
    initial = {name: getattr(sim.initial, f"{name}_rad") for name in JOINT_NAMES}
    step_s = sim.sim.physics_step_s
    return ExcavatorPlant(
        machine,
        initial,
        lag_s=sim.plant.valve_lag_s,
        deadband=sim.plant.deadband_pct / 100.0,
        delay_s=sim.plant.transport_delay_s,
        step_s=step_s,
        figures=figures_of(sim),
        front=front_of(sim),
        soil=soil,
        terrain=terrain,
        truck=truck,
        placement=placement,
        carve_every=max(1, round(0.010 / step_s)),
    )
