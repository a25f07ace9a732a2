"""The pure CAN codec: typed readings and commands to and from `Frame`s.

This module owns the translation between the bus and the rest of the project: it turns
received frames into the typed readings of `drivers.readings`, in SI units (radians,
seconds, percent), each stamped with the time it was measured (`t_sample_s`) and received
(`t_rx_s`), and turns commands into frames. It never touches a bus, a clock or an event loop.

`config/backhoe.dbc` is the single source of the layouts and of the messages' periods. At
construction the codec compiles every message it handles from the DBC (`drivers.dbc`) into a
small shift-and-mask table. Decoding from that table keeps the raw values, which the
not-available and range checks need, costs a few microseconds per frame, and builds no
per-frame dictionaries; the unit tests check that it agrees with cantools'
`Message.decode`/`encode` on every message. A DBC the codec cannot honour (missing message or
signal, Motorola byte order, other unit or length, a periodic message without a period)
raises `DbcError` at construction, never later. `Codec.periods_s` gives each kind of reading's
period from the DBC's `GenMsgCycleTime`. Messages from J1939 / NMEA 2000 senders are matched by
PGN with the source address checked against `Addresses`; CANopen frames are matched by COB-ID
built from the configured node ids.

Anything received that will not be acted on makes `decode` return None and is counted in
`Codec.drops` under a short, stable reason (the `DROP_*` constants).
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass, fields
from enum import IntEnum
from types import MappingProxyType
from typing import Any

from cantools.database.can import Database

from . import heartbeat
from .dbc import Field, Layout, Reader, Writer, compile_function, load_dbc
from .errors import DbcError
from .fastpacket import DEFAULT_TIMEOUT_S, DROP_INCOMPLETE, DROP_TIMEOUT, Assembler, split
from .frames import Frame
from .readings import (
    NAN,
    ControllerHeartbeat,
    EncoderHeartbeat,
    EncoderReading,
    EstopState,
    EstopStatus,
    FailSafeMode,
    FigureOfMerit,
    GnssHeading,
    GnssMethod,
    GnssPositionData,
    GnssPositionFields,
    GnssRapidPosition,
    GnssType,
    HeadingReference,
    LimitStatus,
    NmtCommand,
    NmtCommandReading,
    NmtState,
    RadioLink,
    Reading,
    SlopeCompensation,
    SlopeReading,
    ValveCommand,
    ValveCommandReading,
    ValveFlowEstimate,
    ValveState,
)

TAU = 2.0 * math.pi

DROP_UNKNOWN_ID = "unknown id"
DROP_UNKNOWN_SOURCE = "unknown source"
DROP_WRONG_LENGTH = "wrong length"
DROP_STALE_COUNTER = "stale counter"
DROP_BAD_FOM = "bad figure of merit"
DROP_NOT_AVAILABLE = "not available"
DROP_OUT_OF_RANGE = "out of range"
DROP_FAST_PACKET_INCOMPLETE = DROP_INCOMPLETE
DROP_FAST_PACKET_TIMEOUT = DROP_TIMEOUT

PGN_POSITION_DATA = 129029
# NMEA 2000 sequence identifiers (127250, 129029) run 0..252; 253 and 254 are reserved and 255
# is not available. The DBC's SID range must say so.
SID_MAX = 252


def _members(enum: type[IntEnum]) -> dict[int, Any]:
    # dict.get is an order of magnitude faster than calling the enum on the hot path
    return {member.value: member for member in enum}


def _maker(cls: type) -> Callable[..., Any]:
    """A function that makes a `cls` (a frozen, slotted reading without __post_init__) from
    all its fields, positional and in order: the same object as `cls(...)`, in about half the
    time, its slots set through their descriptors rather than by name through
    object.__setattr__, as the frozen dataclass's own __init__ does. For the readings that come
    every few milliseconds."""
    params = cls.__dataclass_params__
    if not (params.frozen and "__slots__" in cls.__dict__) or hasattr(cls, "__post_init__"):
        raise TypeError(f"{cls.__name__}: not a frozen, slotted dataclass without __post_init__")
    names = [f.name for f in fields(cls)]
    namespace = {"_new": object.__new__, "_cls": cls, **{f"_set_{n}": getattr(cls, n).__set__ for n in names}}
    body = "o = _new(_cls)\n    " + "\n    ".join(f"_set_{n}(o, {n})" for n in names) + "\n    return o"
    return compile_function(cls.__name__, ", ".join(names), body, f"A {cls.__name__} of these fields.", namespace)


_ENCODER_READING = _maker(EncoderReading)
_VALVE_COMMAND_READING = _maker(ValveCommandReading)
_SLOPE_READING = _maker(SlopeReading)
_VALVE_FLOW_ESTIMATE = _maker(ValveFlowEstimate)

_VALVE_STATES = _members(ValveState)
_FAIL_SAFE_MODES = _members(FailSafeMode)
_LIMIT_STATUSES = _members(LimitStatus)
_NMT_STATES = _members(NmtState)
_NMT_COMMANDS = _members(NmtCommand)
_FOMS = _members(FigureOfMerit)
_HEADING_REFERENCES = _members(HeadingReference)
_GNSS_METHODS = _members(GnssMethod)
_GNSS_TYPES = _members(GnssType)
_ESTOP_STATES = _members(EstopState)
_RADIO_LINKS = _members(RadioLink)
_COMPENSATIONS = _members(SlopeCompensation)


# --------------------------------------------------------------------------- configuration


@dataclass(frozen=True, slots=True)
class Addresses:
    """J1939 source addresses and CANopen node ids of the devices on the bus."""

    controller: int = 0x80
    valve_block: int = 0x90
    inclinometer: int = 0xE2
    gnss: int = 0x1C
    estop: int = 0xE0
    boom_encoder: int = 0x11
    arm_encoder: int = 0x12
    bucket_encoder: int = 0x13
    swing_encoder: int = 0x14

    def __post_init__(self) -> None:
        sources = {
            "controller": self.controller,
            "valve_block": self.valve_block,
            "inclinometer": self.inclinometer,
            "gnss": self.gnss,
            "estop": self.estop,
        }
        for name, value in sources.items():
            if not 0 <= value <= 0xFD:  # 0xFE is the null address, 0xFF global
                raise ValueError(f"Addresses.{name} = {value} not a J1939 source address (0..253)")
        if len(set(sources.values())) != len(sources):
            raise ValueError(f"Addresses: source addresses must differ, got {sources}")
        nodes = self.encoder_nodes
        for joint, value in nodes.items():
            if not 1 <= value <= 127:
                raise ValueError(f"Addresses.{joint}_encoder = {value} not a CANopen node id (1..127)")
        if len(set(nodes.values())) != len(nodes):
            raise ValueError(f"Addresses: encoder node ids must differ, got {nodes}")

    @property
    def encoder_nodes(self) -> dict[str, int]:
        """Encoder node id per joint name: boom, arm, bucket, swing."""
        return {
            "boom": self.boom_encoder,
            "arm": self.arm_encoder,
            "bucket": self.bucket_encoder,
            "swing": self.swing_encoder,
        }


@dataclass(frozen=True, slots=True)
class EncoderScale:
    """Resolution and mounting offset of one absolute encoder."""

    counts_per_rev: int = 262144
    zero_offset_rad: float = 0.0

    def __post_init__(self) -> None:
        if not 2 <= self.counts_per_rev <= 1 << 32:
            raise ValueError(f"EncoderScale.counts_per_rev = {self.counts_per_rev} not in 2..2**32")
        if not math.isfinite(self.zero_offset_rad):
            raise ValueError(f"EncoderScale.zero_offset_rad = {self.zero_offset_rad} is not finite")


# --------------------------------------------------------------------------- the codec

_AVC_MESSAGES = ("AuxValveCmd_Boom", "AuxValveCmd_Arm", "AuxValveCmd_Bucket", "AuxValveCmd_Swing")
_AVEF_MESSAGES = ("AuxValveEstFlow_Boom", "AuxValveEstFlow_Arm", "AuxValveEstFlow_Bucket", "AuxValveEstFlow_Swing")
_ENCODER_MESSAGES = {
    "boom": ("EncBoom_TPDO1", "EncBoom_Heartbeat"),
    "arm": ("EncArm_TPDO1", "EncArm_Heartbeat"),
    "bucket": ("EncBucket_TPDO1", "EncBucket_Heartbeat"),
    "swing": ("EncSwing_TPDO1", "EncSwing_Heartbeat"),
}

_Handler = Callable[[bytes, Any, float], "Reading | None"]


def wrap_to_pi(angle_rad: float) -> float:
    """`angle_rad` wrapped to [-pi, pi)."""
    return (angle_rad + math.pi) % TAU - math.pi


def _pgn(frame_id: int) -> int:
    return (frame_id >> 8) & 0x3FFFF


def _sa(frame_id: int, sa: int) -> int:
    return (frame_id & ~0xFF) | sa


class Codec:
    """Encodes commands and decodes readings for the backhoe message set.

    Holds the small receive state the standards require (e-stop rolling counter, controller
    heartbeat sequence, fast-packet reassembly), the public `drops` counter, and `periods_s`:
    the period (s) of each kind of reading, by its type, read from the DBC's `GenMsgCycleTime`
    (the messages of one kind share it; NMT commands, sent on demand, have none).
    """

    def __init__(
        self,
        db: Database | None = None,
        addresses: Addresses = Addresses(),
        encoders: Mapping[int, EncoderScale] | None = None,
        fast_packet_timeout_s: float = DEFAULT_TIMEOUT_S,
    ) -> None:
        self.db = load_dbc() if db is None else db
        self.addresses = addresses
        self.drops: Counter[str] = Counter()
        self._periods_s: dict[type, float] = {}
        nodes = addresses.encoder_nodes
        unknown = sorted(set(encoders or {}) - set(nodes.values()))
        if unknown:
            raise ValueError(f"encoder scales given for unconfigured node ids {unknown}; configured: {nodes}")
        self.encoder_scales: dict[int, EncoderScale] = {
            node: (encoders or {}).get(node, EncoderScale()) for node in nodes.values()
        }
        self._assembler = Assembler(fast_packet_timeout_s, drops=self.drops)
        self._estop_counter: dict[int, int] = {}
        self._heartbeat_sequence: dict[int, int] = {}
        self._by_pgn: dict[int, tuple[int, int, _Handler, Any]] = {}
        self._by_cob_id: dict[int, tuple[int, _Handler, Any]] = {}
        self._canopen_functions: set[int] = set()
        self._build()
        self.periods_s: Mapping[type, float] = MappingProxyType(self._periods_s)

    # ---------------------------------------------------------------- construction

    def _layout(self, name: str, kind: type | None, *, length: int, extended: bool) -> Layout:
        """The DBC message `name` compiled; its period kept as that of the readings of `kind`
        (None: a message sent on demand)."""
        try:
            message = self.db.get_message_by_name(name)
        except KeyError:
            raise DbcError(f"DBC has no message {name}") from None
        layout = Layout(message, is_extended=extended)
        if layout.length != length:
            raise DbcError(f"DBC message {name}: length must be {length}, is {layout.length}")
        if kind is None:
            return layout
        if layout.period_s is None:
            raise DbcError(f"DBC message {name}: no GenMsgCycleTime (period)")
        period_s = self._periods_s.setdefault(kind, layout.period_s)
        if layout.period_s != period_s:
            raise DbcError(f"DBC message {name}: period {layout.period_s} s, other {kind.__name__} messages {period_s} s")
        return layout

    def _route_pgn(self, layout: Layout, sa: int, length: int, handler: _Handler, arg: Any) -> None:
        pgn = _pgn(layout.frame_id)
        if (pgn >> 8) & 0xFF < 0xF0:
            raise DbcError(f"DBC message {layout.name}: PGN 0x{pgn:X} is not PDU2 (broadcast)")
        if pgn in self._by_pgn:
            raise DbcError(f"DBC message {layout.name}: PGN 0x{pgn:X} is declared twice")
        self._by_pgn[pgn] = (sa, length, handler, arg)

    def _route_cob_id(self, cob_id: int, length: int, handler: _Handler, arg: Any) -> None:
        self._by_cob_id[cob_id] = (length, handler, arg)
        if cob_id & 0x7F:  # a per-node function code (PDO, heartbeat), not a broadcast one
            self._canopen_functions.add(cob_id & 0x780)

    def _build(self) -> None:
        a = self.addresses
        fields: tuple[tuple[str, str], ...]  # (signal, unit) as the codec expects them
        self._avc: dict[int, tuple[int, Writer]] = {}
        for valve, name in enumerate(_AVC_MESSAGES, start=1):
            layout = self._layout(name, ValveCommandReading, length=8, extended=True)
            fields = (("PortFlowCommand", "%"), ("ValveState", ""), ("FailSafeMode", ""))
            self._avc[valve] = (_sa(layout.frame_id, a.controller), layout.writer(*fields))
            self._route_pgn(layout, a.controller, 8, self._decode_avc, (valve, layout.reader(*fields)))

        self._avef: dict[int, tuple[int, Writer]] = {}
        for valve, name in enumerate(_AVEF_MESSAGES, start=1):
            layout = self._layout(name, ValveFlowEstimate, length=8, extended=True)
            fields = (
                ("ExtendPortEstFlow", "%"),
                ("RetractPortEstFlow", "%"),
                ("ValveState", ""),
                ("FailSafeMode", ""),
                ("ExitReasonCode", ""),
                ("LimitStatus", ""),
            )
            self._avef[valve] = (_sa(layout.frame_id, a.valve_block), layout.writer(*fields))
            self._route_pgn(layout, a.valve_block, 8, self._decode_avef, (valve, layout.reader(*fields)))

        layout = self._layout("ControllerHeartbeat", ControllerHeartbeat, length=8, extended=True)
        self._heartbeat = (_sa(layout.frame_id, a.controller), layout.writer(("SequenceNumber", "")))
        self._route_pgn(layout, a.controller, 8, self._decode_heartbeat, layout.reader(("SequenceNumber", "")))

        layout = self._layout("NMT_Command", None, length=2, extended=False)
        if layout.frame_id != 0:
            raise DbcError(f"DBC message NMT_Command: COB-ID must be 0x000, is 0x{layout.frame_id:X}")
        fields = (("CommandSpecifier", ""), ("NodeId", ""))
        self._nmt = layout.writer(*fields)
        self._route_cob_id(0, 2, self._decode_nmt, layout.reader(*fields))

        self._encoder: dict[int, tuple[int, Writer, float, float, int]] = {}
        self._encoder_heartbeat: dict[int, tuple[int, Writer]] = {}
        for joint, (tpdo_name, heartbeat_name) in _ENCODER_MESSAGES.items():
            node = a.encoder_nodes[joint]
            scale = self.encoder_scales[node]
            layout = self._layout(tpdo_name, EncoderReading, length=6, extended=False)
            fields = (("Position", "counts"), ("Speed", "counts/100ms"))
            cob_id = (layout.frame_id & 0x780) | node
            rad_per_count = TAU / scale.counts_per_rev
            self._encoder[node] = (cob_id, layout.writer(*fields), rad_per_count, scale.zero_offset_rad, scale.counts_per_rev)
            arg = (node, layout.reader(*fields), rad_per_count, scale.zero_offset_rad, scale.counts_per_rev)
            self._route_cob_id(cob_id, 6, self._decode_encoder, arg)

            layout = self._layout(heartbeat_name, EncoderHeartbeat, length=1, extended=False)
            cob_id = (layout.frame_id & 0x780) | node
            reader = layout.reader(("NmtState", ""))
            self._encoder_heartbeat[node] = (cob_id, layout.writer(("NmtState", "")))
            self._route_cob_id(cob_id, 1, self._decode_encoder_heartbeat, (node, reader))

        layout = self._layout("SSI2", SlopeReading, length=8, extended=True)
        fields = (
            ("PitchAngle", "deg"),
            ("RollAngle", "deg"),
            ("PitchCompensation", ""),
            ("PitchFigureOfMerit", ""),
            ("RollCompensation", ""),
            ("RollFigureOfMerit", ""),
            ("PitchRollLatency", "ms"),
        )
        self._ssi2 = (_sa(layout.frame_id, a.inclinometer), layout.writer(*fields))
        self._route_pgn(layout, a.inclinometer, 8, self._decode_ssi2, layout.reader(*fields))

        layout = self._layout("N2K_PositionRapid", GnssRapidPosition, length=8, extended=True)
        fields = (("Latitude", "deg"), ("Longitude", "deg"))
        self._rapid = (_sa(layout.frame_id, a.gnss), layout.writer(*fields))
        self._route_pgn(layout, a.gnss, 8, self._decode_rapid, layout.reader(*fields))

        layout = self._layout("N2K_VesselHeading", GnssHeading, length=8, extended=True)
        fields = (("SID", ""), ("Heading", "rad"), ("Deviation", "rad"), ("Variation", "rad"), ("Reference", ""))
        self._heading = (_sa(layout.frame_id, a.gnss), layout.writer(*fields))
        _check_sid(self._heading[1].fields[0])
        self._route_pgn(layout, a.gnss, 8, self._decode_heading, layout.reader(*fields))

        layout = self._layout("N2K_GnssPositionData", GnssPositionData, length=47, extended=True)
        if _pgn(layout.frame_id) != PGN_POSITION_DATA:
            raise DbcError(f"DBC message N2K_GnssPositionData: PGN must be {PGN_POSITION_DATA}")
        fields = (
            ("SID", ""),
            ("Date", "days"),
            ("Time", "s"),
            ("Latitude", "deg"),
            ("Longitude", "deg"),
            ("Altitude", "m"),
            ("GnssType", ""),
            ("Method", ""),
            ("Integrity", ""),
            ("NumberOfSvs", ""),
            ("HDOP", ""),
            ("PDOP", ""),
            ("GeoidalSeparation", "m"),
            ("ReferenceStations", ""),
            ("RefStationType", ""),
            ("RefStationId", ""),
            ("DgnssCorrectionAge", "s"),
        )
        self._position_data = (_sa(layout.frame_id, a.gnss), layout.writer(*fields))
        self._position_data_reader = layout.reader(*fields)
        _check_sid(self._position_data_reader.fields[0])
        self._route_pgn(layout, a.gnss, 8, self._decode_position_data_frame, PGN_POSITION_DATA)

        layout = self._layout("EstopStatus", EstopStatus, length=8, extended=True)
        fields = (("StopState", ""), ("RadioLink", ""), ("RollingCounter", ""))
        self._estop = (_sa(layout.frame_id, a.estop), layout.writer(*fields))
        self._route_pgn(layout, a.estop, 8, self._decode_estop, (a.estop, layout.reader(*fields)))

    # ---------------------------------------------------------------- decoding

    def decode(self, frame: Frame, t_rx_s: float) -> Reading | None:
        """The reading `frame` carries, received at `t_rx_s`; None if it is not acted on.

        Every None is counted in `drops`, except a fast-packet frame that was filed and
        awaits the rest of its packet.
        """
        ident = frame.arbitration_id
        data = frame.data
        if frame.is_extended_id:
            entry = self._by_pgn.get((ident >> 8) & 0x3FFFF)
            if entry is None:
                self.drops[DROP_UNKNOWN_ID] += 1
                return None
            sa, length, handler, arg = entry
            if ident & 0xFF != sa:
                self.drops[DROP_UNKNOWN_SOURCE] += 1
                return None
        else:
            standard = self._by_cob_id.get(ident)
            if standard is None:
                if ident & 0x7F and (ident & 0x780) in self._canopen_functions:
                    self.drops[DROP_UNKNOWN_SOURCE] += 1
                else:
                    self.drops[DROP_UNKNOWN_ID] += 1
                return None
            length, handler, arg = standard
        if len(data) != length:
            self.drops[DROP_WRONG_LENGTH] += 1
            return None
        return handler(data, arg, t_rx_s)

    def expire(self, now_s: float) -> int:
        """Abandon and count fast packets older than their timeout at `now_s`; how many."""
        return self._assembler.expire(now_s)

    def _drop(self, reason: str) -> None:
        self.drops[reason] += 1

    def _decode_avc(self, data: bytes, arg: tuple[int, Reader], t: float) -> ValveCommandReading | None:
        valve, reader = arg
        # byte 0 is the flow, as a standard valve reads it; the reserved bytes are not looked at
        port, state_raw, fail_safe_raw = reader.read(data)
        port_f = reader.fields[0]
        if port > port_f.raw_max:
            self._drop(DROP_NOT_AVAILABLE)
            return None
        state = _VALVE_STATES.get(state_raw)
        fail_safe = _FAIL_SAFE_MODES.get(fail_safe_raw)
        if state is None or fail_safe is None:
            self._drop(DROP_OUT_OF_RANGE)
            return None
        return _VALVE_COMMAND_READING(valve, port / port_f.divisor + port_f.offset, state, fail_safe, t, t)

    def _decode_avef(self, data: bytes, arg: tuple[int, Reader], t: float) -> ValveFlowEstimate | None:
        valve, reader = arg
        extend, retract, state_raw, fail_safe_raw, reason, limit_raw = reader.read(data)
        extend_f, retract_f = reader.fields[0], reader.fields[1]
        state = _VALVE_STATES.get(state_raw)
        fail_safe = _FAIL_SAFE_MODES.get(fail_safe_raw)
        limit = _LIMIT_STATUSES.get(limit_raw)
        if state is None or fail_safe is None or limit is None:
            self._drop(DROP_OUT_OF_RANGE)
            return None
        extend_pct = extend / extend_f.divisor + extend_f.offset if extend <= extend_f.raw_max else NAN
        retract_pct = retract / retract_f.divisor + retract_f.offset if retract <= retract_f.raw_max else NAN
        return _VALVE_FLOW_ESTIMATE(valve, extend_pct, retract_pct, state, fail_safe, limit, reason, t, t)

    def _decode_heartbeat(self, data: bytes, reader: Reader, t: float) -> ControllerHeartbeat | None:
        (sequence,) = reader.read(data)
        sa = self.addresses.controller
        if sequence <= heartbeat.LAST:
            previous = self._heartbeat_sequence.get(sa)
            self._heartbeat_sequence[sa] = sequence
            if previous is not None and sequence != heartbeat.next_sequence(previous):
                self._drop(DROP_STALE_COUNTER)
                return None
        elif sequence == heartbeat.INITIAL:
            self._heartbeat_sequence[sa] = sequence
        elif sequence in heartbeat.RESTARTS:
            # After an error or a shutdown the sender restarts its count: accept the next one.
            self._heartbeat_sequence.pop(sa, None)
        else:
            self._drop(DROP_OUT_OF_RANGE)
            return None
        return ControllerHeartbeat(sequence, t, t)

    def _decode_nmt(self, data: bytes, reader: Reader, t: float) -> NmtCommandReading | None:
        command_raw, node_id = reader.read(data)
        command = _NMT_COMMANDS.get(command_raw)
        if command is None or node_id > 127:
            self._drop(DROP_OUT_OF_RANGE)
            return None
        return NmtCommandReading(command, node_id, t, t)

    def _decode_encoder(self, data: bytes, arg: tuple[int, Reader, float, float, int], t: float) -> EncoderReading | None:
        node, reader, rad_per_count, zero_rad, counts_per_rev = arg
        position, speed = reader.read(data)
        if position >= counts_per_rev:
            self._drop(DROP_OUT_OF_RANGE)
            return None
        angle = (position * rad_per_count - zero_rad + math.pi) % TAU - math.pi
        return _ENCODER_READING(node, angle, speed * 10.0 * rad_per_count, position, t, t)

    def _decode_encoder_heartbeat(self, data: bytes, arg: tuple[int, Reader], t: float) -> EncoderHeartbeat | None:
        node, reader = arg
        (state_raw,) = reader.read(data)
        state = _NMT_STATES.get(state_raw)
        if state is None:
            self._drop(DROP_OUT_OF_RANGE)
            return None
        return EncoderHeartbeat(node, state, t, t)

    def _decode_ssi2(self, data: bytes, reader: Reader, t: float) -> SlopeReading | None:
        pitch, roll, _, pitch_fom, _, roll_fom, latency = reader.read(data)
        if pitch_fom >= FigureOfMerit.ERROR or roll_fom >= FigureOfMerit.ERROR:
            self._drop(DROP_BAD_FOM)
            return None
        pitch_f, roll_f = reader.fields[0], reader.fields[1]
        if pitch > pitch_f.raw_max or roll > roll_f.raw_max:
            self._drop(DROP_NOT_AVAILABLE)
            return None
        to_rad = math.pi / 180.0
        pitch_rad = (pitch / pitch_f.divisor + pitch_f.offset) * to_rad
        roll_rad = (roll / roll_f.divisor + roll_f.offset) * to_rad
        latency_f = reader.fields[6]
        if latency <= latency_f.raw_max:
            latency_s = (latency / latency_f.divisor + latency_f.offset) * 1e-3
            t_sample = t - latency_s
        else:
            latency_s = NAN
            t_sample = t
        return _SLOPE_READING(pitch_rad, roll_rad, _FOMS[pitch_fom], _FOMS[roll_fom], latency_s, t_sample, t)

    def _decode_rapid(self, data: bytes, reader: Reader, t: float) -> GnssRapidPosition | None:
        lat, lon = reader.read(data)
        lat_f, lon_f = reader.fields
        if lat == lat_f.not_available or lon == lon_f.not_available:
            self._drop(DROP_NOT_AVAILABLE)
            return None
        if not (lat_f.raw_min <= lat <= lat_f.raw_max and lon_f.raw_min <= lon <= lon_f.raw_max):
            self._drop(DROP_OUT_OF_RANGE)
            return None
        return GnssRapidPosition(lat / lat_f.divisor + lat_f.offset, lon / lon_f.divisor + lon_f.offset, t, t)

    def _decode_heading(self, data: bytes, reader: Reader, t: float) -> GnssHeading | None:
        sid, heading, deviation, variation, reference_raw = reader.read(data)
        _, heading_f, deviation_f, variation_f, _ = reader.fields
        if heading == heading_f.not_available:
            self._drop(DROP_NOT_AVAILABLE)
            return None
        reference = _HEADING_REFERENCES.get(reference_raw)
        if reference is None:
            self._drop(DROP_NOT_AVAILABLE)
            return None
        if heading > heading_f.raw_max:
            self._drop(DROP_OUT_OF_RANGE)
            return None
        heading_rad = heading / heading_f.divisor + heading_f.offset
        if heading_rad >= TAU:
            heading_rad -= TAU
        return GnssHeading(
            heading_rad,
            reference,
            sid if sid <= SID_MAX else None,
            t,
            t,
            _optional(deviation, deviation_f),
            _optional(variation, variation_f),
        )

    def _decode_position_data_frame(self, data: bytes, pgn: int, t: float) -> GnssPositionData | None:
        packet = self._assembler.feed(self.addresses.gnss, pgn, data, t)
        if packet is None:
            return None
        return self.decode_position_data_payload(packet.payload, packet.t_first_s, packet.t_last_s)

    def decode_position_data_payload(self, payload: bytes, t_sample_s: float, t_rx_s: float) -> GnssPositionData | None:
        """PGN 129029 from a reassembled payload of 43 + 4 * (reference stations) bytes."""
        if len(payload) < 43 or len(payload) != 43 + 4 * payload[42]:
            self._drop(DROP_WRONG_LENGTH)
            return None
        stations = payload[42]
        padded = payload[:47] if stations else payload + b"\xff\xff\xff\xff"
        (sid, date, time, lat, lon, alt, gnss_type, method_raw, integrity, svs,
         hdop, pdop, geoid, _, station_type, station_id, age) = self._position_data_reader.read(padded)  # fmt: skip
        f = self._position_data_reader.fields
        if lat == f[3].not_available or lon == f[4].not_available:
            self._drop(DROP_NOT_AVAILABLE)
            return None
        if not (f[3].raw_min <= lat <= f[3].raw_max and f[4].raw_min <= lon <= f[4].raw_max):
            self._drop(DROP_OUT_OF_RANGE)
            return None
        method = _GNSS_METHODS.get(method_raw)
        if method is None:
            self._drop(DROP_OUT_OF_RANGE)
            return None
        return GnssPositionData(
            sid=sid if sid <= SID_MAX else None,
            date_days=date if date <= f[1].raw_max else None,
            time_of_day_s=_optional(time, f[2]),
            lat_deg=lat / f[3].divisor + f[3].offset,
            lon_deg=lon / f[4].divisor + f[4].offset,
            altitude_m=_optional(alt, f[5]),
            gnss_type=gnss_type,
            method=method,
            integrity=integrity,
            satellites=svs if svs <= f[9].raw_max else None,
            hdop=_optional(hdop, f[10]),
            pdop=_optional(pdop, f[11]),
            geoid_separation_m=_optional(geoid, f[12]),
            reference_stations=stations,
            reference_station_type=_GNSS_TYPES.get(station_type) if stations else None,
            reference_station_id=station_id if stations and station_id <= f[15].raw_max else None,
            correction_age_s=_optional(age, f[16]) if stations else NAN,
            t_sample_s=t_sample_s,
            t_rx_s=t_rx_s,
        )

    def _decode_estop(self, data: bytes, arg: tuple[int, Reader], t: float) -> EstopStatus | None:
        sa, reader = arg
        state, link, counter = reader.read(data)
        previous = self._estop_counter.get(sa)
        # Resync on every frame so that one glitch costs one frame, not all that follow.
        self._estop_counter[sa] = counter
        if previous is not None and counter != (previous + 1) & 0x0F:
            self._drop(DROP_STALE_COUNTER)
            return None
        return EstopStatus(_ESTOP_STATES[state], _RADIO_LINKS[link], counter, t, t)

    # ---------------------------------------------------------------- encoding

    def encode_valve_command(self, cmd: ValveCommand) -> Frame:
        """Auxiliary Valve Command for `cmd.valve`: its flow to the nearest 0.4 % in byte 0, the
        reserved bits all 1 (bytes 1 and 3-7 0xFF)."""
        frame_id, writer = self._avc[cmd.valve]
        data = writer.pack(writer.fields[0].to_raw(cmd.flow_pct), int(cmd.state), int(cmd.fail_safe))
        return Frame(frame_id, data, True)

    def encode_valve_flow(
        self,
        valve: int,
        extend_flow_pct: float,
        retract_flow_pct: float,
        state: ValveState,
        fail_safe: FailSafeMode,
        limit: LimitStatus,
        reason_code: int = 31,
    ) -> Frame:
        """Auxiliary Valve Estimated Flow for `valve` (1..4), each port's flow signed (-125..125 %,
        out of the port positive); a NaN flow is sent as not available."""
        if valve not in self._avef:
            raise ValueError(f"valve {valve} not in 1..4")
        frame_id, writer = self._avef[valve]
        extend_f, retract_f, _, _, reason_f, _ = writer.fields
        data = writer.pack(
            _raw_or_na(extend_flow_pct, extend_f),
            _raw_or_na(retract_flow_pct, retract_f),
            _enum_raw(state, _VALVE_STATES, "ValveState"),
            _enum_raw(fail_safe, _FAIL_SAFE_MODES, "FailSafeMode"),
            reason_f.to_raw(reason_code),
            _enum_raw(limit, _LIMIT_STATUSES, "LimitStatus"),
        )
        return Frame(frame_id, data, True)

    @property
    def controller_pgns(self) -> frozenset[int]:
        """The PGNs the controller sends to the valve block: the Auxiliary Valve Commands and
        the heartbeat (`drivers.routing` puts them on the valves' bus)."""
        ids = [frame_id for frame_id, _ in self._avc.values()] + [self._heartbeat[0]]
        return frozenset(_pgn(i) for i in ids)

    @property
    def valve_flow_step_pct(self) -> float:
        """The step (%) of the flows in the Auxiliary Valve Estimated Flow: a flow below half of
        it is sent as no flow."""
        _, writer = self._avef[1]
        return writer.fields[0].scale

    def encode_heartbeat(self, sequence: int) -> Frame:
        """Controller heartbeat: `sequence` 0..250 cycling, 251 first, 254 error, 255 shutdown."""
        if not heartbeat.is_sequence(sequence):
            raise ValueError(f"heartbeat sequence {sequence} not in 0..251, 254, 255")
        frame_id, writer = self._heartbeat
        return Frame(frame_id, writer.pack(sequence), True)

    def encode_nmt(self, command: NmtCommand, node_id: int) -> Frame:
        """NMT node control `command` for `node_id` (0 = all nodes)."""
        if not 0 <= node_id <= 127:
            raise ValueError(f"NMT node id {node_id} not in 0..127")
        return Frame(0, self._nmt.pack(_enum_raw(command, _NMT_COMMANDS, "NmtCommand"), node_id), False)

    def encode_encoder(self, node_id: int, angle_rad: float, rate_rad_s: float) -> Frame:
        """TPDO1 of encoder `node_id` reading `angle_rad` (with its zero offset) and `rate_rad_s`."""
        entry = self._encoder.get(node_id)
        if entry is None:
            raise ValueError(f"encoder node id 0x{node_id:X} is not configured")
        cob_id, writer, rad_per_count, zero_rad, counts_per_rev = entry
        if not math.isfinite(angle_rad):
            raise ValueError(f"encoder 0x{node_id:X}: angle_rad {angle_rad} is not finite")
        counts = round(((angle_rad + zero_rad) % TAU) / rad_per_count) % counts_per_rev
        speed = writer.fields[1].to_raw(rate_rad_s / (10.0 * rad_per_count))
        return Frame(cob_id, writer.pack(counts, speed), False)

    def encode_encoder_heartbeat(self, node_id: int, state: NmtState) -> Frame:
        """CiA 301 heartbeat of encoder `node_id` in NMT `state`."""
        entry = self._encoder_heartbeat.get(node_id)
        if entry is None:
            raise ValueError(f"encoder node id 0x{node_id:X} is not configured")
        cob_id, writer = entry
        return Frame(cob_id, writer.pack(_enum_raw(state, _NMT_STATES, "NmtState")), False)

    def encode_slope(
        self,
        pitch_rad: float,
        roll_rad: float,
        pitch_fom: FigureOfMerit = FigureOfMerit.FULLY_FUNCTIONAL,
        roll_fom: FigureOfMerit = FigureOfMerit.FULLY_FUNCTIONAL,
        latency_s: float = 0.0,
        *,
        pitch_compensation: SlopeCompensation = SlopeCompensation.NOT_AVAILABLE,
        roll_compensation: SlopeCompensation = SlopeCompensation.NOT_AVAILABLE,
    ) -> Frame:
        """SSI2 from the inclinometer; a NaN `latency_s` is sent as not available."""
        frame_id, writer = self._ssi2
        pitch_f, roll_f, _, _, _, _, latency_f = writer.fields
        to_deg = 180.0 / math.pi
        data = writer.pack(
            pitch_f.to_raw(pitch_rad * to_deg),
            roll_f.to_raw(roll_rad * to_deg),
            _enum_raw(pitch_compensation, _COMPENSATIONS, "SlopeCompensation"),
            _enum_raw(pitch_fom, _FOMS, "FigureOfMerit"),
            _enum_raw(roll_compensation, _COMPENSATIONS, "SlopeCompensation"),
            _enum_raw(roll_fom, _FOMS, "FigureOfMerit"),
            _raw_or_na(latency_s * 1e3, latency_f),
        )
        return Frame(frame_id, data, True)

    def encode_gnss_rapid(self, lat_deg: float, lon_deg: float) -> Frame:
        """PGN 129025 Position, Rapid Update."""
        frame_id, writer = self._rapid
        lat_f, lon_f = writer.fields
        return Frame(frame_id, writer.pack(lat_f.to_raw(lat_deg), lon_f.to_raw(lon_deg)), True)

    def encode_gnss_heading(
        self,
        heading_rad: float,
        sid: int | None,
        *,
        reference: HeadingReference = HeadingReference.TRUE,
        deviation_rad: float = NAN,
        variation_rad: float = NAN,
    ) -> Frame:
        """PGN 127250 Vessel Heading; `heading_rad` is wrapped to [0, 2*pi); `sid` 0..252, or
        None for not available."""
        if not math.isfinite(heading_rad):
            raise ValueError(f"heading_rad {heading_rad} is not finite")
        frame_id, writer = self._heading
        sid_f, heading_f, deviation_f, variation_f, _ = writer.fields
        data = writer.pack(
            _sid_raw(sid, sid_f),
            heading_f.to_raw(heading_rad % TAU),
            _raw_or_na(deviation_rad, deviation_f),
            _raw_or_na(variation_rad, variation_f),
            _enum_raw(reference, _HEADING_REFERENCES, "HeadingReference"),
        )
        return Frame(frame_id, data, True)

    def encode_gnss_position_data(self, data: GnssPositionFields, sequence: int) -> list[Frame]:
        """PGN 129029 as the frames of fast packet `sequence` (0..7).

        None / NaN fields are sent as not available. With `reference_stations` 0 the payload
        is 43 bytes; otherwise it is 47 bytes with one reference station, whose type must be a
        `GnssType` (0..8).
        """
        return [Frame(self._position_data[0], part, True) for part in split(self.position_data_payload(data), sequence)]

    def position_data_payload(self, data: GnssPositionFields) -> bytes:
        """The 47-byte (or, without reference station, 43-byte) PGN 129029 payload."""
        _, writer = self._position_data
        f = writer.fields
        stations = data.reference_stations
        if stations not in (0, 1):
            raise ValueError(f"PGN 129029: reference_stations {stations} not 0 or 1")
        station_type = _enum_raw(data.reference_station_type, _GNSS_TYPES, "GnssType") if stations else f[14].not_available
        payload = writer.pack(
            _sid_raw(data.sid, f[0]),
            f[1].not_available if data.date_days is None else f[1].to_raw(data.date_days),
            _raw_or_na(data.time_of_day_s, f[2]),
            f[3].to_raw(data.lat_deg),
            f[4].to_raw(data.lon_deg),
            _raw_or_na(data.altitude_m, f[5]),
            f[6].to_raw(int(data.gnss_type)),
            _enum_raw(data.method, _GNSS_METHODS, "GnssMethod"),
            f[8].to_raw(int(data.integrity)),
            f[9].not_available if data.satellites is None else f[9].to_raw(data.satellites),
            _raw_or_na(data.hdop, f[10]),
            _raw_or_na(data.pdop, f[11]),
            _raw_or_na(data.geoid_separation_m, f[12]),
            stations,
            station_type,
            f[15].not_available if data.reference_station_id is None else f[15].to_raw(data.reference_station_id),
            _raw_or_na(data.correction_age_s, f[16]),
        )
        return payload if stations else payload[:43]

    def encode_estop(self, state: EstopState, link: RadioLink, counter: int) -> Frame:
        """Remote e-stop receiver status with rolling `counter` (0..15)."""
        if not 0 <= counter <= 15:
            raise ValueError(f"e-stop rolling counter {counter} not in 0..15")
        frame_id, writer = self._estop
        data = writer.pack(
            _enum_raw(state, _ESTOP_STATES, "EstopState"), _enum_raw(link, _RADIO_LINKS, "RadioLink"), counter
        )
        return Frame(frame_id, data, True)


def _optional(raw: int, f: Field) -> float:
    """Physical value of `raw`, or NaN if it is outside the DBC range (not available / error)."""
    if f.raw_min <= raw <= f.raw_max:
        return raw / f.divisor + f.offset
    return NAN


def _raw_or_na(value: float, f: Field) -> int:
    return f.not_available if math.isnan(value) else f.to_raw(value)


def _sid_raw(sid: int | None, f: Field) -> int:
    return f.not_available if sid is None else f.to_raw(sid)


def _check_sid(f: Field) -> None:
    if (f.raw_min, f.raw_max) != (0, SID_MAX):
        raise DbcError(f"DBC message {f.message}.{f.name}: range must be [0|{SID_MAX}] (NMEA 2000 sequence identifier)")


def _enum_raw(value: int, members: Mapping[int, Any], kind: str) -> int:
    if value not in members:
        raise ValueError(f"{value!r} is not a {kind}")
    return int(value)
