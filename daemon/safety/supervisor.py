"""The fail-safe supervisor: every detected fault becomes Blocked valves within the tick that
detects it.

`Supervisor.before_control(...)` looks at what the tick starts from (sensor ages and states,
the e-stop receiver, the address claims of the controller and the valve node, the valve nodes' status, the bus, the operator's deadman, the GNSS fix
when the work is design-relative, the filters' jump resets, tick overruns) and
`Supervisor.after_control(...)` at what the control stage asks for (tracking error, valves that
do not do what they are told, joints driven into their end zones). Each finding is an `Alarm`
with a stable code, its cause, the readings that triggered it and the time; its `reaction`
says what the lifecycle does: ESTOP and FAULT latch until an operator reset, HOLD pauses,
INHIBIT Blocks one joint's valve for this tick only (a joint at the edge of its range may
still be driven away from it). The tick applies the reactions before it encodes a single
valve command, so detection and Block happen in the same tick.

Pure: readings and times in, alarms out. See docs/safety.md for each hazard and its
measured reaction time.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from daemon.shared.geometry.kinematics import FRONT_PARTS
from daemon.shared.settings import JOINT_NAMES, Settings
from drivers.address_claim import ClaimStatus
from drivers.readings import EncoderHeartbeat, EncoderReading, EstopState, LimitStatus, NmtState, RadioLink, SlopeReading, ValveState


class Reaction(enum.IntEnum):
    """Ordered by severity: the worst one found in a tick wins."""

    INHIBIT = 1  # Block the named joint's valve this tick
    HOLD = 2  # pause: every valve Blocked, plan kept, not latched
    FAULT = 3  # every valve Blocked, latched until an operator reset
    ESTOP = 4  # every valve Blocked, latched until an operator reset


@dataclass(frozen=True)
class Alarm:
    code: str  # stable, for operators' tools: e.g. "SENSOR_SILENT", "ESTOP_PRESSED"
    reaction: Reaction
    message: str  # one line, names the device or joint
    t_s: float
    readings: dict[str, Any] = field(default_factory=dict)
    joint: str | None = None  # for INHIBIT

    def line(self) -> str:
        return f"{self.code}: {self.message}"


@dataclass(frozen=True)
class ExclusionZone:
    """A vertical cylinder in the site frame the bucket must stay out of (a truck's cab,
    a wall, a person's work area): centre X/Y, radius and the height of its top."""

    name: str
    x_m: float
    y_m: float
    radius_m: float
    top_h_m: float

    def intrusion_array(self, points_xyh: np.ndarray, margin_m: float) -> np.ndarray:
        """How deep each site point of an (N, 3) array is inside the zone grown by
        `margin_m`; <= 0 outside."""
        p = np.asarray(points_xyh, dtype=float).reshape(-1, 3)
        horizontal = self.radius_m + margin_m - np.hypot(p[:, 0] - self.x_m, p[:, 1] - self.y_m)
        return np.minimum(horizontal, self.top_h_m + margin_m - p[:, 2])


@dataclass
class BusHealth:
    """What the service knows of the bus, handed to the tick."""

    error_frames: int = 0
    failed: str | None = None  # the receive or send error that stopped the bus


# `Supervisor._design_alarms` without the commanded motion's prediction: it asks for it itself.
_ASKED_HERE = object()

# Below the design allowance, a joint whose own motion brings the bucket this much closer to
# (deeper under) the design in the lookahead is stopped (m; a rounding floor, not a margin).
DEEPER_M = 1e-4


def design_allowance_m(safety: Any, std_h_m: float) -> float:
    """How far below the design the bucket's estimate may be driven (`[safety]`): the
    tolerance, less `design_height_sigmas` standard deviations `std_h_m` of the pose's height
    (the GNSS fix is the clearance's largest error, about 6 mm at 1 sigma with RTK fixed,
    against 0.2 mrad of the joints), so that the true bucket stays within the tolerance with
    that confidence. Below zero when the height is that uncertain: the bucket is then held
    above the design by the excess, and a job that has to reach the design stalls rather than
    digs deeper than the tolerance. The deviation is the pose filter's, which takes the fixes'
    errors as independent; a receiver whose height error wanders over minutes (multipath, a
    base far away) is better than that figure says only on paper: raise the sigmas or the
    filter's `gnss_vertical_noise_m` for it (docs/safety.md)."""
    return safety.design_tolerance_m - safety.design_height_sigmas * std_h_m


class Supervisor:
    def __init__(self, settings: Settings):
        self.settings = settings
        self.safety = settings.safety
        self.periods = settings.control.stale_after_periods
        self._resets_seen: dict[str, int] = {name: 0 for name in JOINT_NAMES}
        self._error_frames_seen = 0
        # the bucket has been out of the ground since the work handed its terrain over: only
        # then is the terrain judged (a bucket leaving a cut, or resting on the ground at the
        # start, is in the ground by its work, and the cycle does not swing it there)
        self._out_of_ground = False
        self._tracking_since: dict[str, float] = {}
        self._disagree_since: dict[int, float] = {}
        # what the valves were last sent (after every inhibit): the valve node's report is
        # compared with that, not with this tick's controller output before the inhibits
        self._sent: dict[str, float] = {}
        self.overrun_streak = 0
        self.deadband_pct = settings.valves.deadband_pct
        self._joints = settings.joints.items()  # (name, joint) in JOINT_NAMES' order, read every tick
        # each encoder as its alarms name it, formed once rather than every tick
        self._encoder_labels = {name: f"{name} encoder (node {joint.encoder_node:#04x})" for name, joint in settings.joints.items()}
        # Fixed zones, set at run time by whoever knows them; the work's own (the work cycle's,
        # from the operator's truck: its cab) come with each tick's commands (`work_zones`).
        self.exclusion_zones: list[ExclusionZone] = []

    # -- inputs the service hands over -----------------------------------------------------

    def note_sent(self, flows: dict[str, float]) -> None:
        """The flows (%) the valve commands of this tick carry, inhibits and Block applied."""
        self._sent = dict(flows)

    def note_tick_lateness(self, lateness_s: float, period_s: float) -> None:
        """Every tick's lateness against its own due time on the tick schedule
        (`daemon.loop.TickSchedule`): one more than half a period late extends the overrun
        streak, one on time ends it."""
        self.overrun_streak = self.overrun_streak + 1 if lateness_s > 0.5 * period_s else 0

    # -- before the control stage ----------------------------------------------------------

    def before_control(self, sensors: Any, state: Any, commands: Any, bus: BusHealth, filter_resets: dict[str, int], t_s: float) -> list[Alarm]:
        alarms: list[Alarm] = []
        add = alarms.append
        s = self.safety
        # the sources' periods are the DBC's, which the sensor cache has from the codec
        encoder_period_s, heartbeat_period_s = sensors.periods_s[EncoderReading], sensors.periods_s[EncoderHeartbeat]
        for name, node in self._encoder_labels.items():
            reading = sensors.encoders.get(name)
            if reading is None:
                add(Alarm("SENSOR_MISSING", Reaction.FAULT, f"{node}: no reading yet", t_s))
            elif t_s - reading.t_rx_s > self.periods * encoder_period_s:
                add(Alarm("SENSOR_SILENT", Reaction.FAULT, f"{node}: silent for {1e3 * (t_s - reading.t_rx_s):.0f} ms", t_s,
                          {"last_angle_rad": reading.angle_rad, "last_rx_s": reading.t_rx_s}))
            heartbeat = sensors.encoder_states.get(name)
            if heartbeat is None:
                add(Alarm("SENSOR_MISSING", Reaction.FAULT, f"{node}: no heartbeat yet", t_s))
            elif t_s - heartbeat.t_rx_s > self.periods * heartbeat_period_s:
                add(Alarm("SENSOR_SILENT", Reaction.FAULT, f"{node}: heartbeat silent for {1e3 * (t_s - heartbeat.t_rx_s):.0f} ms", t_s))
            elif heartbeat.state != NmtState.OPERATIONAL:
                add(Alarm("SENSOR_NOT_OPERATIONAL", Reaction.FAULT, f"{node}: NMT state {heartbeat.state.name}, not OPERATIONAL", t_s))
            resets = filter_resets.get(name, 0)
            if resets > self._resets_seen[name]:
                self._resets_seen[name] = resets
                add(Alarm("IMPLAUSIBLE_JUMP", Reaction.FAULT, f"{node}: angle jumped further than the joint can move; the filter rejected 5 samples in a row and re-initialised", t_s,
                          {"angle_rad": reading.angle_rad if reading else math.nan}))
        slope = sensors.slope
        if slope is None:
            add(Alarm("SENSOR_MISSING", Reaction.FAULT, "inclinometer (SSI2): no reading yet", t_s))
        elif t_s - slope.t_rx_s > self.periods * sensors.periods_s[SlopeReading]:
            add(Alarm("SENSOR_SILENT", Reaction.FAULT, f"inclinometer (SSI2): silent for {1e3 * (t_s - slope.t_rx_s):.0f} ms (or its figure of merit is bad)", t_s))
        if sensors.own_claim_problem is not None:
            add(Alarm("ADDRESS_NOT_CLAIMED", Reaction.FAULT, f"controller: {sensors.own_claim_problem}; no valve command goes out", t_s))
        valve_block = self.settings.can.addresses.valve_block
        claim = sensors.claims.status(valve_block)
        if claim is not ClaimStatus.CLAIMED:
            code = "VALVE_NOT_CLAIMED" if claim is ClaimStatus.UNCLAIMED else "VALVE_ADDRESS_LOST"
            add(Alarm(code, Reaction.FAULT, f"valve node {valve_block:#04x}: {sensors.claims.describe(valve_block)}; "
                                            "no valve command goes to it", t_s))
        for valve in sorted(sensors.valve_flows_expected):
            flow = sensors.valve_flows.get(valve)
            if flow is None:
                add(Alarm("VALVE_SILENT", Reaction.FAULT, f"valve {valve}: no estimated flow yet", t_s))
            elif t_s - flow.t_rx_s > s.valve_flow_timeout_s:
                add(Alarm("VALVE_SILENT", Reaction.FAULT, f"valve {valve}: estimated flow silent for {1e3 * (t_s - flow.t_rx_s):.0f} ms", t_s))
            elif flow.limit == LimitStatus.NON_RECOVERABLE_FAULT or flow.state == ValveState.ERROR:
                add(Alarm("VALVE_FAULT", Reaction.FAULT, f"valve {valve}: reports {flow.state.name} / {flow.limit.name}", t_s,
                          {"reason_code": flow.reason_code}))
        estop = sensors.estop
        if estop is None:
            add(Alarm("ESTOP_MISSING", Reaction.ESTOP, "e-stop receiver: not heard yet", t_s))
        elif t_s - estop.t_rx_s > s.estop_timeout_s:
            add(Alarm("ESTOP_MISSING", Reaction.ESTOP, f"e-stop receiver: silent for {1e3 * (t_s - estop.t_rx_s):.0f} ms", t_s))
        elif estop.state != EstopState.RELEASED:
            add(Alarm("ESTOP_PRESSED", Reaction.ESTOP, f"e-stop: {estop.state.name}", t_s, {"counter": estop.counter}))
        elif estop.link != RadioLink.OK:
            add(Alarm("ESTOP_LINK", Reaction.ESTOP, f"e-stop radio link: {estop.link.name}", t_s))
        if bus.failed:
            add(Alarm("BUS_FAILED", Reaction.FAULT, f"CAN bus: {bus.failed}", t_s))
        if bus.error_frames > self._error_frames_seen:
            n = bus.error_frames - self._error_frames_seen
            self._error_frames_seen = bus.error_frames
            add(Alarm("BUS_ERRORS", Reaction.FAULT, f"CAN bus: {n} error frame(s)", t_s, {"error_frames": bus.error_frames}))
        if getattr(commands, "estop", False):
            add(Alarm("ESTOP_OPERATOR", Reaction.ESTOP, "e-stop from the operator interface", t_s))
        if not commands.deadman:
            add(Alarm("DEADMAN_LOST", Reaction.HOLD, "operator deadman lost", t_s))
        if commands.design_relative:
            pose = state.pose
            if pose is None:
                add(Alarm("GNSS_NO_POSE", Reaction.FAULT, "design-relative work without a machine pose from GNSS", t_s))
            elif not pose.design_ok:
                add(Alarm("GNSS_FIX", Reaction.FAULT, pose.reason, t_s, {"fix": pose.fix}))
        if self.overrun_streak >= s.overrun_streak:
            add(Alarm("TICK_OVERRUN", Reaction.FAULT, f"{self.overrun_streak} ticks in a row started more than half a period "
                                                       "after their due time", t_s, {"streak": self.overrun_streak}))
        return alarms

    # -- after the control stage -----------------------------------------------------------

    def _commanded_rates(self, flows: dict[str, float], stopped: set[str | None] | None = None) -> dict[str, float]:
        """The joint rates the valve commands ask for (the deadband taken out); a joint in
        `stopped` asks for none."""
        rates = {}
        deadband = self.deadband_pct
        span = 100.0 - deadband
        for name, joint in self._joints:
            flow = 0.0 if stopped and name in stopped else flows.get(name, 0.0)
            opening = abs(flow) - deadband
            share = (opening if opening > 0.0 else 0.0) / span  # max(0.0, opening), NaN to 0 as max() takes it
            rates[name] = math.copysign(share * joint.max_rate_rad_s, flow)
        return rates

    def _deepening_joints(self, commanded: dict[str, float], predict_clearance: Any) -> list[tuple[str, float]]:
        """The joints whose own commanded motion takes the bucket closer to (deeper under) the
        design than coasting to a stop would, each with the clearance it alone leads to."""
        moving = [name for name in JOINT_NAMES if commanded.get(name, 0.0) != 0.0]
        # where the present rates coast to with every valve closed, then each joint alone
        base, *alone = predict_clearance([{}] + [{name: commanded[name]} for name in moving])
        if base is None:
            return []
        return [(name, a) for name, a in zip(moving, alone) if a is not None and a < base - DEEPER_M]

    def _design_alarms(self, now: float, allowance: float, commanded: dict[str, float], predict_clearance: Any, t_s: float,
                       code: str = "DESIGN_SURFACE", surface: str = "the design", ahead: Any = _ASKED_HERE) -> list[Alarm]:
        """Design protection, on the motion the valves are about to command (and, with `code`
        TERRAIN_SURFACE and `surface` the terrain, the same judgement of the bucket against the
        machine's terrain outside the cut).

        A motion that as a whole takes the bucket deeper than `allowance` below the design
        (`design_allowance_m`) is not made: the joints whose own motion goes deeper are
        stopped, and the others go on when what they do together is not deeper (a boom lifting
        the bucket out while the swing would turn it into a trench wall); else every joint
        stops.

        Below the allowance already, with a motion that as a whole would lift the bucket out,
        each joint whose own motion takes it deeper is stopped all the same: the whole
        motion's prediction assumes every joint moves as commanded, and a joint held back (the
        pump shared with the others, soil on the bucket, a stuck valve) does not. A curling
        bucket whose boom lags presses its plate on into a slope while the prediction reads
        "leaving"; judged a joint at a time, the bucket only leaves the design by motions that
        each leave it or do not go deeper.

        `ahead`: the commanded motion's prediction when the caller has it already (None: no
        result), else it is asked for here."""
        s = self.safety
        if ahead is _ASKED_HERE:
            ahead = predict_clearance([commanded])[0]
        if ahead is None:
            return []
        deeper_as_a_whole = ahead < -allowance and ahead < now
        if not deeper_as_a_whole and now >= -allowance:
            return []
        deepening = self._deepening_joints(commanded, predict_clearance)
        if deeper_as_a_whole:
            rest = {n: r for n, r in commanded.items() if n not in {j for j, _ in deepening}}
            rest_ahead = predict_clearance([rest])[0] if deepening else None
            if rest_ahead is None or (rest_ahead < -allowance and rest_ahead < now):
                return [Alarm(code, Reaction.INHIBIT,
                              f"bucket {now:+.3f} m from {surface}, {ahead:+.3f} m in {s.design_lookahead_s:g} s "
                              f"(allowed {-allowance:+.3f} m): every joint stopped", t_s,
                              {"clearance_m": now, "clearance_ahead_m": ahead, "allowance_m": allowance}, joint=None)]
        return [Alarm(code, Reaction.INHIBIT,
                      f"bucket {now:+.3f} m from {surface} (allowed {-allowance:+.3f} m): {name} alone would take it to "
                      f"{alone:+.3f} m; stopped, the others go on", t_s,
                      {"clearance_m": now, "clearance_ahead_m": alone, "allowance_m": allowance}, joint=name) for name, alone in deepening]

    def after_control(self, measured: dict[str, float], joint_angles: dict[str, float], references: dict[str, float], flows: dict[str, float],
                      sensors: Any, moving: bool, t_s: float, state: Any = None,
                      predict_clearance: Any = None, predict_front: Any = None,
                      zones: list[ExclusionZone] | None = None, predict_ground: Any = None) -> list[Alarm]:
        """`measured` and `references` in the body frame (tracking); `joint_angles` in each
        joint's own frame (its range in the machine file). `predict_front(rates, zones,
        margin)`: for a list of joint-rate sets, the front's site points and their parts where
        each takes them (None: now), or Nones when the front cannot come near any of the zones,
        as `Estimator.fronts_after`. `predict_clearance(rates)`: for a list of joint-rate sets,
        the bucket's clearance above the design where each takes it, as
        `Estimator.clearances_after`. `zones`: the exclusion zones this tick judges (the
        fixed ones and the work's; None: the fixed ones alone). `predict_ground(rates)`: for a
        list of joint-rate sets (None: now), the bucket's height above the machine's terrain
        where each takes it, as `Estimator.ground_clearances_after`; given only while the work
        keeps the bucket out of the ground (travelling, swinging, loading: not in the cut), and
        judged once the bucket has been within the tolerance of the terrain or above it since."""
        alarms: list[Alarm] = []
        s = self.safety
        for name, joint in self._joints:
            angle = measured.get(name)
            if angle is None:
                continue
            if moving and name in references:
                error = references[name] - angle
                if joint.continuous:
                    error = math.remainder(error, 2.0 * math.pi)
                if abs(error) > s.tracking_error_rad:
                    since = self._tracking_since.setdefault(name, t_s)
                    if t_s - since >= s.tracking_error_time_s:
                        alarms.append(Alarm("TRACKING_ERROR", Reaction.FAULT,
                                            f"{name}: {abs(error):.3f} rad from its reference for {t_s - since:.2f} s", t_s,
                                            {"reference_rad": references[name], "angle_rad": angle}))
                else:
                    self._tracking_since.pop(name, None)
            else:
                self._tracking_since.pop(name, None)
            angle = joint_angles.get(name, angle)
            if not joint.continuous:
                flow = flows.get(name, 0.0)
                low, high = joint.min_rad + s.joint_limit_margin_rad, joint.max_rad - s.joint_limit_margin_rad
                if (angle <= low and flow < 0.0) or (angle >= high and flow > 0.0):
                    alarms.append(Alarm("JOINT_LIMIT", Reaction.INHIBIT,
                                        f"{name}: {angle:.3f} rad, within {s.joint_limit_margin_rad} rad of its end stop; not driven further", t_s,
                                        {"angle_rad": angle}, joint=name))
            else:
                angle_w = math.remainder(angle, 2.0 * math.pi)
                flow = flows.get(name, 0.0)
                if (angle_w <= joint.min_rad and flow < 0.0) or (angle_w >= joint.max_rad and flow > 0.0):
                    alarms.append(Alarm("SWING_FENCE", Reaction.INHIBIT, f"swing at {angle_w:.3f} rad: outside the fenced range", t_s, joint=name))
            estimate = sensors.valve_flows.get(joint.valve)
            if estimate is not None:
                commanded = self._sent.get(name, 0.0)
                # each port's flow is signed (out positive, returning negative); a valve may
                # give the returning flow or leave it at 0, so the larger of the two tells
                extend = 0.0 if math.isnan(estimate.extend_flow_pct) else estimate.extend_flow_pct
                retract = 0.0 if math.isnan(estimate.retract_flow_pct) else estimate.retract_flow_pct
                reported = extend if abs(extend) >= abs(retract) else -retract
                if abs(commanded - reported) > s.valve_disagreement_pct:
                    since = self._disagree_since.setdefault(joint.valve, t_s)
                    if t_s - since >= s.valve_disagreement_time_s:
                        alarms.append(Alarm("VALVE_DISAGREES", Reaction.FAULT,
                                            f"valve {joint.valve} ({name}): commanded {commanded:+.0f} %, reports {reported:+.0f} % for {t_s - since:.2f} s", t_s,
                                            {"commanded_pct": commanded, "reported_pct": reported}))
                else:
                    self._disagree_since.pop(joint.valve, None)
        if predict_ground is None:
            self._out_of_ground = False
        if not moving:
            return alarms
        stopped = {a.joint for a in alarms if a.reaction is Reaction.INHIBIT and a.joint is not None}
        commanded = self._commanded_rates(flows, stopped)
        now = getattr(state, "clearance_m", None)
        if now is not None and predict_clearance is not None:
            # Design protection: judged on the motion the valves are about to command (a joint
            # this tick stops at its end stop's margin counted as standing), so a motion that
            # takes the bucket deeper below the design than the allowance is not made, and one
            # that lifts it out is.
            design = self._design_alarms(now, design_allowance_m(s, state.pose.std_h_m), commanded, predict_clearance, t_s)
            alarms.extend(design)
            held = {a.joint for a in design if a.reaction is Reaction.INHIBIT}
            # the zones are judged on the motion left after design protection's stops: a
            # joint it stops this tick (None: every joint) counts as standing
            commanded = {n: (0.0 if None in held or n in held else r) for n, r in commanded.items()}
        if predict_ground is not None:
            # The terrain, outside the cut: a motion that takes the bucket deeper below the
            # machine's terrain than the tolerance (and deeper than it is) is not made, judged
            # as design protection judges the design, the swing's stopping distance included:
            # a bucket swung into the soil beside a cut or a mound on the way stops short of it.
            # Judged once the bucket has been out of the ground since the terrain was handed over.
            # (now and the commanded motion in one query: the motion's is judged nearly always)
            ground_now, ground_ahead = predict_ground([None, commanded])
            if ground_now is not None and ground_now >= -s.ground_tolerance_m:
                self._out_of_ground = True
            if ground_now is not None and self._out_of_ground:
                ground = self._design_alarms(ground_now, s.ground_tolerance_m, commanded,
                                             predict_ground, t_s, "TERRAIN_SURFACE", "the terrain", ground_ahead)
                alarms.extend(ground)
                held = {a.joint for a in ground if a.reaction is Reaction.INHIBIT}
                commanded = {n: (0.0 if None in held or n in held else r) for n, r in commanded.items()}
        if zones is None:
            zones = self.exclusion_zones
        if zones and predict_front is not None:
            margin = self.safety.exclusion_margin_m
            alarm = self._zone_alarm(zones, *predict_front([None, commanded], zones, margin), t_s)
            if alarm is not None:
                alarms.append(alarm)
        return alarms

    def _zone_alarm(self, zones: list[ExclusionZone], now: Any, ahead: Any, t_s: float) -> Alarm | None:
        """Exclusion zones, judged on the whole front (boom, arm, both sides of the bucket),
        not the tip alone: a motion that takes any of its points into a zone (grown by the
        margin), or deeper into it than that point is now, is not made; one that takes
        every point out, or no deeper, is."""
        if now is None or ahead is None:
            return None
        (pts_now, parts), (pts_ahead, _) = now, ahead
        margin = self.safety.exclusion_margin_m
        for zone in zones:
            before, after = zone.intrusion_array(pts_now, margin), zone.intrusion_array(pts_ahead, margin)
            deeper = (after > 0.0) & (after > before + DEEPER_M)
            if deeper.any():
                k = int(np.argmax(np.where(deeper, after, -np.inf)))
                part = FRONT_PARTS[int(parts[k])]
                return Alarm("EXCLUSION_ZONE", Reaction.INHIBIT,
                             f"the {part} would enter exclusion zone {zone.name!r} (by {after[k]:.2f} m with the "
                             f"{margin:g} m margin): stopped", t_s,
                             {"part": part, "point_xyh": [float(v) for v in pts_now[k]], "zone": zone.name}, joint=None)
        return None
