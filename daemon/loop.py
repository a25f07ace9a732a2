"""The control tick and its timing statistics.

`ControlTick.step(sensors, state, commands, t_s, ...)` is the tick itself: a plain function of
the latest readings, their estimate, the operator's commands and the time, returning the four valve commands,
the lifecycle state and the alarms. `Controller` adds the CAN side around it without touching
a bus: it decodes frames and hands each reading, by one lookup of its type, to the sensor
cache and the estimator, says when a complete set of joint readings has arrived (the tick's
trigger), claims the controller's address and tracks the other nodes' claims
(`drivers.address_claim`: nothing J1939 goes out before the claim has stood 250 ms, no valve
command to a valve node that does not hold its address), and encodes the tick's output, the
ISO 11783-7 heartbeat and the CANopen NMT commands as frames. The asyncio service
(`daemon.service.field`) and the lockstep runner (`daemon.lockstep`) both drive this same
code, with the monotonic clock or with simulated time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import partial
from typing import Any, Callable, Mapping, Protocol

import numpy as np

from daemon.control.pid import JointPid
from daemon.control.reference import RampReference
from daemon.estimation.state import Estimator, MachineState
from daemon.shared.geometry.frames import boom_plane_pitch_rad
from daemon.safety.lifecycle import Lifecycle
from daemon.safety.supervisor import Alarm, BusHealth, Reaction, Supervisor
from daemon.shared.settings import JOINT_NAMES, Settings, SiteSettings
from drivers import address_claim, heartbeat
from drivers.address_claim import AddressTable, Claimer
from drivers.codec import Codec
from drivers.frames import Frame
from drivers.machine import name_for
from drivers.readings import (
    EncoderHeartbeat,
    EncoderReading,
    EstopStatus,
    GnssHeading,
    GnssPositionData,
    GnssRapidPosition,
    NmtCommand,
    NmtState,
    SlopeReading,
    ValveCommand,
    ValveFlowEstimate,
)

NMT_RETRY_S = 1.0
# A joint-move ramp runs at most this share of safety.tracking_error_rad ahead of its joint.
RAMP_LEAD_SHARE = 0.5


# ----------------------------------------------------------------------------------------
# Inputs


# The sources other than the joints' and the valves', by the attribute of the sensor cache that
# holds their latest reading, and the kind of reading each sends.
SOURCES: dict[str, type] = {
    "slope": SlopeReading,
    "gnss_rapid": GnssRapidPosition,
    "gnss_heading": GnssHeading,
    "gnss_position": GnssPositionData,
    "estop": EstopStatus,
}


class SensorCache:
    """The latest reading of every source, by joint where a reading belongs to one, and the
    period each kind of reading is sent at (`Codec.periods_s`: the DBC's)."""

    def __init__(self, settings: Settings, periods_s: Mapping[type, float]):
        self.periods_s = periods_s
        self.joint_of_node = {joint.encoder_node: name for name, joint in settings.joints.items()}
        self.valve_flows_expected = {joint.valve for _, joint in settings.joints.items()}
        self.encoders: dict[str, EncoderReading] = {}
        self.encoder_states: dict[str, EncoderHeartbeat] = {}
        self.slope: SlopeReading | None = None
        self.gnss_rapid: GnssRapidPosition | None = None
        self.gnss_heading: GnssHeading | None = None
        self.gnss_position: GnssPositionData | None = None
        self.valve_flows: dict[int, ValveFlowEstimate] = {}
        self.estop: EstopStatus | None = None
        # the address claims heard on the bus, and what keeps the controller's own from being
        # good (None: claimed, its 250 ms over)
        self.claims = AddressTable()
        self.own_claim_problem: str | None = "address not claimed yet"

    def ages(self, t_s: float) -> dict[str, tuple[float | None, float]]:
        """Per source: (seconds since its last frame or None if never heard, its period)."""
        out: dict[str, tuple[float | None, float]] = {}
        periods = self.periods_s
        for name in self.joint_of_node.values():
            r = self.encoders.get(name)
            out[f"{name} encoder"] = (None if r is None else t_s - r.t_rx_s, periods[EncoderReading])
            h = self.encoder_states.get(name)
            out[f"{name} encoder heartbeat"] = (None if h is None else t_s - h.t_rx_s, periods[EncoderHeartbeat])
        for name, kind in SOURCES.items():
            r = getattr(self, name)
            out[name] = (None if r is None else t_s - r.t_rx_s, periods[kind])
        for valve in sorted(self.valve_flows_expected):
            r = self.valve_flows.get(valve)
            out[f"valve {valve} flow"] = (None if r is None else t_s - r.t_rx_s, periods[ValveFlowEstimate])
        return out

    def stale(self, t_s: float, periods: int, t_start_s: float = -math.inf) -> list[str]:
        """The sources silent for more than `periods` of their periods; one never heard counts
        as silent since `t_start_s` (so a 1 Hz source is not stale 0.5 s after start)."""
        out = []
        for name, (age, period) in self.ages(t_s).items():
            silent = age if age is not None else t_s - t_start_s
            if silent > periods * period:
                out.append(name)
        return out

@dataclass
class Commands:
    """What the operator (over Zenoh, or a script) asks of the machine this tick."""

    enable: bool = False
    setpoints: dict[str, float] = field(default_factory=dict)  # joint -> rad; others hold
    reset: bool = False  # leave FAULT / ESTOP (their cause gone) to INACTIVE
    hold: bool = False  # pause: ACTIVE -> HOLD, valves Block, plan kept
    resume: bool = False  # HOLD -> ACTIVE
    deadman: bool = True  # the controlling operator is present (Zenoh liveliness)
    estop: bool = False  # an operator's e-stop (Zenoh): latches ESTOP like the radio e-stop
    idle: bool = False  # the operator's work is idle (stopped, done): READY, nothing followed, valves Block
    design_relative: bool = False  # the work needs the design: GNSS RTK fixed required
    # A planned trajectory's reference this tick (the work cycle): joint -> (angle rad, rate
    # rad/s), followed as it stands (no ramp); it takes the place of a setpoint.
    references: dict[str, tuple[float, float]] = field(default_factory=dict)
    motion: str | None = None  # the kind of motion whose gains apply (control.modes), None: 1.0
    # The work's own exclusion zones this tick (the truck's cab, from the work cycle): judged
    # on the whole front with the supervisor's fixed ones.
    work_zones: tuple = ()
    # The ground the work keeps the bucket out of this tick (the work cycle's terrain while it
    # travels, swings and loads; None in the cut): judged by the supervisor with the design.
    work_ground: Any = None


def _copy_of(commands: Commands) -> Commands:
    """A shallow copy of `commands`, of its own class (an operator's subclass keeps its own
    fields), for the tick to fill in its parts: what `dataclasses.replace` gives, for a quarter
    of its cost (it reads the class's fields and calls `__init__` anew every time)."""
    out = object.__new__(type(commands))
    out.__dict__.update(commands.__dict__)
    return out


@dataclass
class TickResult:
    lifecycle: Lifecycle
    valve_commands: list[ValveCommand]
    flow_pct: dict[str, float]  # signed command per joint
    targets_rad: dict[str, float]
    measured_rad: dict[str, float]
    faults: list[str]
    alarm: str | None = None  # set on the tick the lifecycle enters FAULT, ESTOP or HOLD
    state: MachineState | None = None
    alarms: list[Alarm] = field(default_factory=list)  # everything the supervisor found this tick


# ----------------------------------------------------------------------------------------
# The tick


def reference_accel(rate_rad_s: float, previous_rad_s: float, dt_s: float, period_s: float, limit_rad_s2: float) -> float:
    """A planned reference's acceleration for the feedforward's lead, from its rates at two
    ticks: over at least a period, and within what the joint can do. Ticks come irregularly
    (frames late by a few milliseconds, a deadline tick), and the plan's clock steps the rate
    when it slows or speeds up; the plain difference over dt asked +-100 % of a valve from
    one tick to the next (lockstep with the sensor frames 2-6 ms late and the valve frames 3 ms
    late: the travel phase 8.9 s, the front shaking to a stop; 3.7 s with this)."""
    accel = (rate_rad_s - previous_rad_s) / max(dt_s, period_s)
    return max(-limit_rad_s2, min(limit_rad_s2, accel))


class ControlTick:
    """Lifecycle, the safety supervisor and the four joint loops."""

    def __init__(self, settings: Settings):
        self.settings = settings
        self.period_s = settings.control.period_s
        self.lifecycle = Lifecycle.INACTIVE
        self.fault_cause: str | None = None
        self.supervisor = Supervisor(settings)
        self.pids = {name: JointPid(getattr(settings.control.pid, name), joint, settings.valves) for name, joint in settings.joints.items()}
        share = settings.control.reference_rate_share
        self.refs = {name: RampReference(share * j.max_rate_rad_s, j.max_accel_rad_s2, j.continuous) for name, j in settings.joints.items()}
        self._max_accel = {name: j.max_accel_rad_s2 for name, j in settings.joints.items()}
        self._valves = [(name, j.valve) for name, j in settings.joints.items()]
        self.targets: dict[str, float] = {}
        self.lead_s = settings.control.feedforward_lead_s
        # the joint-move ramps run at most this far ahead of their joints (half the tracking
        # error the supervisor faults on)
        self.ramp_lead_rad = RAMP_LEAD_SHARE * settings.safety.tracking_error_rad
        self.t_last_s: float | None = None
        self._ref_rate: dict[str, float] = {}

    def _transition(self, lifecycle: Lifecycle, worst: Reaction | None, alarms: list[Alarm], commands: Commands, measured: dict[str, float]) -> Lifecycle:
        """The lifecycle of DESIGN.md. Latched states leave only on an operator reset with
        their cause gone; nothing here ever resumes motion by itself."""
        if worst is Reaction.ESTOP and (lifecycle is not Lifecycle.INACTIVE or any(a.code in ("ESTOP_PRESSED", "ESTOP_OPERATOR") for a in alarms)):
            return Lifecycle.ESTOP
        if lifecycle.latched:
            if commands.reset and (worst is None or worst < Reaction.FAULT):
                return Lifecycle.INACTIVE
            return lifecycle
        if worst is Reaction.FAULT and lifecycle is not Lifecycle.INACTIVE:
            return Lifecycle.FAULT
        if lifecycle is Lifecycle.INACTIVE:
            if commands.enable and (worst is None or worst < Reaction.HOLD):
                self._hold_here(measured)
                return Lifecycle.READY
            return lifecycle
        if not commands.enable:
            return Lifecycle.INACTIVE
        if worst is Reaction.HOLD or commands.hold:
            return Lifecycle.HOLD
        moving = bool(commands.setpoints or commands.references) and not commands.idle
        if lifecycle is Lifecycle.HOLD:
            if commands.resume:
                self._hold_here(measured)  # the plan's reference restarts from where the joints are
                return Lifecycle.ACTIVE if moving else Lifecycle.READY
            return lifecycle
        if lifecycle is Lifecycle.READY and moving:
            return Lifecycle.ACTIVE
        if lifecycle is Lifecycle.ACTIVE and commands.idle:
            self._hold_here(measured)
            return Lifecycle.READY  # the operator stopped the work (or it is done): nothing moves
        return lifecycle

    def step(self, sensors: SensorCache, state: MachineState, commands: Commands, t_s: float,
             bus: BusHealth | None = None, filter_resets: dict[str, int] | None = None,
             predict_clearance: Callable[[list[dict[str, float]]], list[float | None]] | None = None,
             predict_front: Callable[[list[dict[str, float] | None]], list[Any]] | None = None,
             predict_ground: Callable[[list[dict[str, float] | None]], list[float | None]] | None = None) -> TickResult:
        """One tick: `sensors` says what was heard when (staleness), `state` is the filtered
        estimate at `t_s` (body-frame joint angles). The supervisor's findings are applied
        before any valve command is encoded."""
        dt_s = self.period_s if self.t_last_s is None else min(max(t_s - self.t_last_s, 0.0), 5.0 * self.period_s)
        self.t_last_s = t_s
        measured, rates = {}, {}
        for name, e in state.joints.items():
            measured[name] = e.angle_rad
            rates[name] = e.rate_rad_s
        zones = self.supervisor.exclusion_zones + list(commands.work_zones)
        if (predict_clearance is not None or zones or commands.work_ground is not None) and not commands.design_relative:
            # A design is loaded, zones are fenced off or a terrain is kept clear of in the site
            # frame: the work is site-relative, so nothing moves without the machine's pose.
            commands = _copy_of(commands)
            commands.design_relative = True
        alarms = self.supervisor.before_control(sensors, state, commands, bus or BusHealth(), filter_resets or {}, t_s)
        worst = max((a.reaction for a in alarms), default=None)
        before = self.lifecycle
        lifecycle = self._transition(before, worst, alarms, commands, measured)

        flows = {name: 0.0 for name in JOINT_NAMES}
        references: dict[str, float] = {}
        if lifecycle.may_move:
            for name, setpoint in commands.setpoints.items():
                self.targets[name] = setpoint
            gains = getattr(self.settings.control.modes, commands.motion) if commands.motion else None
            for name in JOINT_NAMES:
                ref = self.refs[name]
                planned = commands.references.get(name)
                if planned is not None:
                    # the work cycle's trajectory: followed as it stands; the ramp waits there
                    ref_rad, ref_rate = planned
                    accel = reference_accel(ref_rate, self._ref_rate.get(name, ref_rate), dt_s, self.period_s,
                                            self._max_accel[name])
                    ref.reset(ref_rad)
                    self.targets[name] = ref_rad
                else:
                    ref_rad, ref_rate = ref.step(self.targets[name], dt_s)
                    # a joint slower than its ramp (the pump shared among functions moving
                    # together, a load) holds the ramp back instead of falling behind it
                    if ref.hold_within(measured[name], rates[name], self.ramp_lead_rad):
                        ref_rad, ref_rate = ref.angle_rad, ref.rate_rad_s
                    accel = ref.accel_rad_s2
                self._ref_rate[name] = ref_rate
                references[name] = ref_rad
                # Lead the feedforward by the valve's response time, so that the joint's rate
                # (which lags the spool) follows the reference's rate instead of trailing it.
                ff_rate = ref_rate + self.lead_s * accel
                pid = self.pids[name]
                if gains is not None:
                    pid.scale(gains.kp_scale, gains.ki_scale)
                else:
                    pid.scale(1.0, 1.0)
                flows[name] = pid.step(ref_rad, ff_rate, measured[name], dt_s)
        # Joint ranges are the joints' own (the boom's against the upper structure, not the
        # body frame's horizontal): the limit check takes the boom's tilt back out.
        in_joint_frame = dict(measured)
        if "boom" in in_joint_frame:
            in_joint_frame["boom"] -= boom_plane_pitch_rad(state.pitch_rad, state.roll_rad)
        late = self.supervisor.after_control(measured, in_joint_frame, references, flows, sensors, lifecycle.may_move, t_s, state,
                                             predict_clearance, predict_front, zones, predict_ground)
        for alarm in late:
            if alarm.reaction is Reaction.INHIBIT:
                for name in ([alarm.joint] if alarm.joint is not None else JOINT_NAMES):
                    flows[name] = 0.0
                    if (alarm.joint is None or alarm.code in ("DESIGN_SURFACE", "TERRAIN_SURFACE")) and name in measured:
                        # stopped at the design or a zone: the reference waits where the joint
                        # is, so that it does not run away from it (and read as a tracking error)
                        self.refs[name].reset(measured[name])
        late_worst = max((a.reaction for a in late), default=None)
        if late_worst is not None and late_worst >= Reaction.FAULT and lifecycle is not Lifecycle.INACTIVE:
            lifecycle = Lifecycle.FAULT
        alarms.extend(late)
        if not lifecycle.may_move:
            flows = {name: 0.0 for name in JOINT_NAMES}
            for pid in self.pids.values():
                pid.reset()
            self._ref_rate.clear()
            if lifecycle is not Lifecycle.READY:
                self._hold_here(measured)
        self.lifecycle = lifecycle
        new_alarm = None
        if lifecycle is not before and lifecycle in (Lifecycle.FAULT, Lifecycle.ESTOP, Lifecycle.HOLD):
            causes = [a for a in alarms if a.reaction >= Reaction.HOLD]
            self.fault_cause = causes[0].line() if causes else None
            new_alarm = "; ".join(a.line() for a in causes) or lifecycle.value
        elif lifecycle is Lifecycle.INACTIVE:
            self.fault_cause = None
        valve_commands = [ValveCommand.from_signed(valve, flows[name]) for name, valve in self._valves]
        self.supervisor.note_sent(flows)
        faults = [a.line() for a in alarms if a.reaction >= Reaction.HOLD]
        return TickResult(lifecycle, valve_commands, flows, dict(self.targets), measured, faults, new_alarm, state, alarms)

    def _hold_here(self, measured: dict[str, float]) -> None:
        for name in JOINT_NAMES:
            if name in measured:
                self.targets[name] = measured[name]
                self.refs[name].reset(measured[name])


# ----------------------------------------------------------------------------------------
# The CAN side, still without a bus


class CommandSource(Protocol):
    def commands(self, result: TickResult | None, t_s: float) -> Commands: ...


class HoldStill:
    """No operator: the machine stays INACTIVE."""

    def commands(self, result: TickResult | None, t_s: float) -> Commands:
        return Commands()


class Controller:
    def __init__(self, settings: Settings, codec: Codec, operator: CommandSource | None = None, site: SiteSettings | None = None,
                 protection=None, cycle=None):
        """`cycle`: a `daemon.cycle.cycle.WorkCycle` whose references the tick follows (the
        work cycle stage between the estimate and the control loops), or None."""
        self.settings = settings
        self.cycle = cycle
        self.codec = codec
        self.operator = operator or HoldStill()
        self.sensors = SensorCache(settings, codec.periods_s)
        self.estimator = Estimator(settings, site or SiteSettings(), protection)
        self._take = self._dispatch()
        self.overdig_max_m = 0.0  # deepest the bucket has been below the design
        self.bus = BusHealth()  # the service updates it
        self.tick_fn = ControlTick(settings)
        self.valves = [joint.valve for _, joint in settings.joints.items()]
        self.fresh: set[str] = set()
        self.t_heartbeat_due_s: float | None = None  # when the next heartbeat is due (its own 100 ms schedule)
        self.heartbeat_sequence = heartbeat.INITIAL
        self.nmt_sent_s: dict[int, float] = {}
        self.claimer = Claimer(name_for(settings.can.name), settings.can.addresses.controller)
        self.valve_block_address = settings.can.addresses.valve_block
        self.claim_out: list[Frame] = []  # answers to claims and requests, sent with the next tick
        self.last: TickResult | None = None
        self.ticks = 0
        self.alarms: list[tuple[float, str]] = []
        self.errors: list[BaseException] = []  # exceptions a tick turned into FAULT
        # Where the last tick's time went, by stage, when the service hands in its clock (a
        # slow tick is reported with it); None: not measured (lockstep, tests).
        self.stage_clock: Callable[[], float] | None = None
        self.stages_s: dict[str, float] = {}

    def _dispatch(self) -> dict[type, Callable[[Any], str | None]]:
        """What takes each kind of reading, looked up once per reading by its type: the sensor
        cache keeps the latest of every kind (what the supervisor judges and the ages), the
        estimator filters those the state is estimated from. An encoder sample of a configured
        joint gives the joint's name, every other reading None. The controller's own frames
        (valve commands, heartbeat, NMT), heard back on the bus, are not in it."""
        s, e = self.sensors, self.estimator

        def encoder(r: EncoderReading) -> str | None:
            name = s.joint_of_node.get(r.node_id)
            if name is not None:
                e.on_encoder(name, r)
                s.encoders[name] = r
            return name

        def encoder_state(r: EncoderHeartbeat) -> None:
            name = s.joint_of_node.get(r.node_id)
            if name is not None:
                s.encoder_states[name] = r

        def slope(r: SlopeReading) -> None:
            e.on_slope(r)
            s.slope = r

        def gnss_rapid(r: GnssRapidPosition) -> None:
            e.on_gnss_rapid(r)
            s.gnss_rapid = r

        def gnss_position(r: GnssPositionData) -> None:
            e.on_gnss_position(r)
            s.gnss_position = r

        def gnss_heading(r: GnssHeading) -> None:
            e.on_gnss_heading(r)
            s.gnss_heading = r

        def valve_flow(r: ValveFlowEstimate) -> None:
            s.valve_flows[r.valve] = r

        def estop(r: EstopStatus) -> None:
            s.estop = r

        return {
            EncoderReading: encoder,
            EncoderHeartbeat: encoder_state,
            SlopeReading: slope,
            GnssRapidPosition: gnss_rapid,
            GnssPositionData: gnss_position,
            GnssHeading: gnss_heading,
            ValveFlowEstimate: valve_flow,
            EstopStatus: estop,
        }

    def on_frame(self, frame: Frame, t_rx_s: float) -> bool:
        """Take a received frame; True when it completes a fresh set of joint readings."""
        if frame.is_extended_id:
            message = address_claim.parse(frame)
            if message is not None:
                if isinstance(message, address_claim.Claim):
                    self.sensors.claims.on_claim(message)
                self.claim_out.extend(self.claimer.on_message(message, t_rx_s))
                return False
        reading = self.codec.decode(frame, t_rx_s)
        if reading is None:
            return False
        take = self._take.get(type(reading))
        joint = take(reading) if take is not None else None
        if joint is None:
            return False
        self.fresh.add(joint)
        return len(self.fresh) == len(JOINT_NAMES)

    def startup_frames(self, t_s: float) -> list[Frame]:
        """The controller's address claim, a request for every node's, and NMT start for every
        encoder (CANopen: no address to claim). The valve commands and the heartbeat wait
        for the claim's 250 ms (`address_claim.CLAIM_WAIT_S`)."""
        frames = self.claimer.start(t_s)
        frames.append(address_claim.request_frame(self.settings.can.addresses.controller))
        frames.append(self.codec.encode_nmt(NmtCommand.START, 0))
        for _, joint in self.settings.joints.items():
            self.nmt_sent_s[joint.encoder_node] = t_s
        return frames

    def tick(self, t_s: float) -> list[Frame]:
        """One control tick at `t_s`: the valve frames, then heartbeat and NMT as due.

        Fail-safe by construction: if any stage raises (operator, estimation, planning,
        control, supervisor, encoding), the frames are Block for every valve, the lifecycle
        goes to FAULT and the exception is kept as the alarm."""
        self.fresh.clear()
        clock = self.stage_clock
        try:
            c0 = clock() if clock else 0.0
            self.codec.expire(t_s)  # count a fast packet whose rest never came
            commands = self.operator.commands(self.last, t_s)
            resets = {name: f.implausible_resets for name, f in self.estimator.filters.items()}
            c1 = clock() if clock else 0.0
            state = self.estimator.state_at(t_s)
            # what the supervisor predicts from: this tick's estimate, handed on with it
            predict = partial(self.estimator.clearances_after, state) if self.estimator.protection is not None else None
            fronts = partial(self.estimator.fronts_after, state)
            c2 = clock() if clock else 0.0
            if self.cycle is not None:
                out = self.cycle.step(state, self.tick_fn.lifecycle, t_s)
                commands = _copy_of(commands)
                commands.references, commands.motion = out.references, out.motion
                commands.work_zones, commands.work_ground = tuple(self.cycle.exclusion_zones), self.cycle.free_ground
            c3 = clock() if clock else 0.0
            self.sensors.own_claim_problem = self._claim_problem(t_s)
            ground = (partial(self.estimator.ground_clearances_after, state, commands.work_ground)
                      if commands.work_ground is not None else None)
            result = self.tick_fn.step(self.sensors, state, commands, t_s, self.bus, resets, predict, fronts, ground)
            frames = self._claim_answers()
            if self._may_command(t_s):
                frames.extend(self.codec.encode_valve_command(cmd) for cmd in result.valve_commands)
            if clock:
                c4 = clock()
                self.stages_s = {"operator": c1 - c0, "estimate": c2 - c1, "cycle": c3 - c2, "control": c4 - c3}
        except Exception as exc:  # noqa: BLE001 - any failure must end in Block
            self.tick_fn.lifecycle = Lifecycle.FAULT
            text = f"INTERNAL_ERROR: {type(exc).__name__}: {exc}"
            self.tick_fn.fault_cause = text
            self.alarms.append((t_s, text))
            self.errors.append(exc)
            self.ticks += 1
            return self.safe_frames(t_s)
        if result.alarm:
            self.alarms.append((t_s, result.alarm))
        if result.state is not None and result.state.clearance_m is not None:
            self.overdig_max_m = max(self.overdig_max_m, -result.state.clearance_m)
        self.last = result
        self.ticks += 1
        if self._claimed(t_s):
            frames.extend(self._heartbeat(t_s))
        frames.extend(self._nmt_restarts(t_s))
        return frames

    def safe_frames(self, t_s: float, final: bool = False) -> list[Frame]:
        """Block on every valve (and, when `final`, the heartbeat's shutdown value), as far as
        the address claims allow: nothing J1939 before the controller's claim is good, no
        valve command to a valve node that does not hold its address."""
        frames = self._claim_answers()
        if not self._claimed(t_s):
            return frames
        if self._may_command(t_s):
            frames.extend(self._block_frames())
        if final:
            frames.append(self.codec.encode_heartbeat(heartbeat.SHUTDOWN))
        else:
            frames.extend(self._heartbeat(t_s))
        return frames

    def _claim_answers(self) -> list[Frame]:
        frames, self.claim_out = self.claim_out, []
        return frames

    def _claim_problem(self, t_s: float) -> str | None:
        """What keeps the controller from sending J1939 messages now; None: nothing."""
        claimer = self.claimer
        if claimer.address is None:
            return f"cannot claim an address: {self.sensors.claims.describe(claimer.preferred_address)}"
        if claimer.address != claimer.preferred_address:
            return f"lost address {claimer.preferred_address:#04x}, which the valve nodes listen to, and claimed {claimer.address:#04x}"
        if not claimer.ready(t_s):
            return f"claiming address {claimer.address:#04x} (the standard's {1e3 * address_claim.CLAIM_WAIT_S:.0f} ms)"
        return None

    def _claimed(self, t_s: float) -> bool:
        """Whether the controller holds its configured address, claimed 250 ms ago or more."""
        return self.claimer.ready(t_s) and self.claimer.address == self.claimer.preferred_address

    def _may_command(self, t_s: float) -> bool:
        """Whether valve commands go out: the controller's claim is good and the valve node
        holds its address by its own claim (ISO 11783-5: a node that has not claimed is not
        addressed)."""
        return self._claimed(t_s) and self.sensors.claims.status(self.valve_block_address) is address_claim.ClaimStatus.CLAIMED

    def _block_frames(self) -> list[Frame]:
        return [self.codec.encode_valve_command(ValveCommand.block(valve)) for valve in self.valves]

    def _heartbeat(self, t_s: float, force: bool = False) -> list[Frame]:
        """The ISO 11783-7 heartbeat, on a schedule of its own: due every heartbeat period from
        the first, it goes with the tick nearest its due time (within half a tick period), so
        that its mean period is the heartbeat period whatever the ticks' phase; after a stall
        the schedule starts again from the tick that sends it."""
        period = self.settings.valves.heartbeat_period_s
        due = self.t_heartbeat_due_s
        if not force and due is not None and t_s < due - 0.5 * self.tick_fn.period_s:
            return []
        due = t_s + period if force or due is None else due + period
        self.t_heartbeat_due_s = due if due > t_s else t_s + period
        frame = self.codec.encode_heartbeat(self.heartbeat_sequence)
        self.heartbeat_sequence = heartbeat.next_sequence(self.heartbeat_sequence)
        return [frame]

    def _nmt_restarts(self, t_s: float) -> list[Frame]:
        """Start an encoder that reports itself not operational (after a reboot, say)."""
        frames = []
        for name, status in self.sensors.encoder_states.items():
            if status.state == NmtState.OPERATIONAL:
                continue
            node = status.node_id
            if t_s - self.nmt_sent_s.get(node, -math.inf) >= NMT_RETRY_S:
                self.nmt_sent_s[node] = t_s
                frames.append(self.codec.encode_nmt(NmtCommand.START, node))
        return frames


# ----------------------------------------------------------------------------------------
# When the tick runs

# The tick schedule's defaults, in periods: a set may trigger its tick this early, the tick runs
# this late without one, and the schedule follows the sets' phase by at most this a tick.
SET_EARLY_PERIODS = 0.5
GRACE_PERIODS = 0.3
PHASE_SLEW_PERIODS = 0.005
# A tick that starts more than this after its due time has missed its own schedule (overrun).
LATE_PERIODS = 0.5


class TickSchedule:
    """When the control tick runs: on its own schedule, a tick due every period.

    A complete set of joint readings triggers its tick as soon as it is taken in, when it comes
    no earlier than `early_s` before the tick's due time, so that the valve commands follow
    the encoders by the frames' own latency; one that comes earlier waits for the due time. With
    no set, the tick runs `grace_s` after its due time all the same (valve commands on their
    period whatever the sensors do: the valve nodes Block after 3 silent periods). The schedule
    follows the sets' phase, by at most `slew` of a period a tick, never their rate: encoders
    whose frames come late (a busy bus, a sluggish simulator) do not slow the valve commands,
    and a set a few milliseconds off its time moves the schedule toward it over many ticks.
    After a stall the schedule goes on from the first due time ahead (no burst of catch-up
    ticks), and `missed` counts the ticks skipped. Pure: times in, decisions out.

    The service asks `on_set(t)` when a set completes and runs the tick at once when it says
    so; else it wakes at `wakeup_s()` and asks `due(t)`. Either way it calls `ticked(t)` with
    the tick's start, which says how late the tick was against its due time."""

    def __init__(self, period_s: float, early_s: float | None = None, grace_s: float | None = None,
                 slew: float = PHASE_SLEW_PERIODS):
        if period_s <= 0.0:
            raise ValueError(f"period_s must be > 0, got {period_s}")
        self.period_s = period_s
        self.early_s = SET_EARLY_PERIODS * period_s if early_s is None else early_s
        self.grace_s = GRACE_PERIODS * period_s if grace_s is None else grace_s
        self.slew_s = slew * period_s
        self.due_s: float | None = None  # the next tick's due time
        self.anchored = False  # a set has set the schedule's phase
        self.missed = 0  # due times skipped after stalls
        self._set_s: float | None = None  # a set taken in for the next tick, and when

    def start(self, t_s: float) -> None:
        """The schedule starts at `t_s`: a tick is due a period later (the first set to come
        triggers its tick at once and sets the phase)."""
        self.due_s = t_s + self.period_s
        self.anchored = False
        self._set_s = None

    def on_set(self, t_s: float) -> bool:
        """A complete set of joint readings at `t_s`: whether its tick runs now."""
        if self.due_s is None or not self.anchored:
            self.due_s, self.anchored = t_s, True
        self._set_s = t_s
        return t_s >= self.due_s - self.early_s

    @property
    def set_waiting(self) -> bool:
        return self._set_s is not None

    def wakeup_s(self) -> float:
        """When the tick is due without a trigger: its due time with a set waiting for it, else
        the due time and the grace."""
        assert self.due_s is not None, "start() the schedule first"
        return self.due_s if self._set_s is not None else self.due_s + self.grace_s

    def due(self, t_s: float) -> bool:
        """Whether the tick is due at `t_s` without a set triggering it."""
        return self.due_s is not None and t_s >= self.wakeup_s() - 1e-9

    def ticked(self, t_s: float) -> float:
        """The tick ran at `t_s`; its lateness against its due time (0 when on time or early).
        The schedule moves on a period, toward the phase of the set it ran on."""
        assert self.due_s is not None, "start() the schedule first"
        due = self.due_s
        step = self.period_s
        if self._set_s is not None:
            step += min(self.slew_s, max(-self.slew_s, self._set_s - due))
        self._set_s = None
        nxt = due + step
        if t_s > nxt + self.grace_s:
            skipped = math.floor((t_s - nxt) / self.period_s) + 1
            nxt += skipped * self.period_s
            self.missed += skipped
        self.due_s = nxt
        return max(0.0, t_s - due)


# ----------------------------------------------------------------------------------------
# Timing statistics


class TimingStats:
    """Per-tick timing: sensor-set-to-valve-frame latency, lateness (how long after its due
    time on the tick schedule it started), compute time and CPU time per tick, the period
    between valve commands. Values are given in seconds by the caller; nothing here reads a
    clock. An overrun is a tick more than half a period late; a slow tick one whose compute
    took more than `slow_s`, and of those a host stall one whose thread had the processor for
    less than half of it (the host ran something else: the tick's own work was not slow)."""

    def __init__(self, period_s: float, capacity: int = 1_000_000, slow_s: float = 0.003):
        self.period_s = period_s
        self.capacity = capacity
        self.slow_s = slow_s
        self.latency_s: list[float] = []
        self.lateness_s: list[float] = []
        self.compute_s: list[float] = []
        self.cpu_s: list[float] = []
        self.interval_s: list[float] = []
        self.ticks = 0
        self.deadline_ticks = 0  # ticks run on the schedule with no fresh sensor set
        self.overruns = 0  # ticks that started more than half a period after their due time
        self.slow_ticks = 0  # compute over slow_s
        self.host_stalls = 0  # ... with the thread off the processor for more than half of it
        self._t_prev_s: float | None = None

    def record(self, t_start_s: float, latency_s: float | None, compute_s: float, cpu_s: float, by_deadline: bool,
               lateness_s: float = 0.0) -> None:
        self.ticks += 1
        if by_deadline:
            self.deadline_ticks += 1
        if lateness_s > LATE_PERIODS * self.period_s:
            self.overruns += 1
        if compute_s > self.slow_s:
            self.slow_ticks += 1
            if cpu_s < 0.5 * compute_s:
                self.host_stalls += 1
        if len(self.compute_s) < self.capacity:
            self.lateness_s.append(lateness_s)
            self.compute_s.append(compute_s)
            self.cpu_s.append(cpu_s)
            if latency_s is not None:
                self.latency_s.append(latency_s)
            if self._t_prev_s is not None:
                self.interval_s.append(t_start_s - self._t_prev_s)
        self._t_prev_s = t_start_s

    @staticmethod
    def _summary(values: list[float]) -> dict[str, float]:
        if not values:
            return {"n": 0}
        arr = np.asarray(values)
        return {
            "n": int(arr.size),
            "mean_ms": float(arr.mean() * 1e3),
            "median_ms": float(np.median(arr) * 1e3),
            "p99_ms": float(np.percentile(arr, 99) * 1e3),
            "max_ms": float(arr.max() * 1e3),
        }

    def summary(self) -> dict[str, object]:
        return {
            "ticks": self.ticks,
            "deadline_ticks": self.deadline_ticks,
            "overruns": self.overruns,
            "slow_ticks": self.slow_ticks,
            "host_stalls": self.host_stalls,
            "latency": self._summary(self.latency_s),
            "lateness": self._summary(self.lateness_s),
            "compute": self._summary(self.compute_s),
            "cpu": self._summary(self.cpu_s),
            "interval": self._summary(self.interval_s),
        }
