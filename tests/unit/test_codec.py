"""The pure codec: golden frames both ways, round trips, drops, and agreement with cantools."""

from __future__ import annotations

import ast
import dataclasses
import datetime
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers import heartbeat
from drivers.codec import SID_MAX, Addresses, Codec, EncoderScale, wrap_to_pi
from drivers.dbc import load_dbc
from drivers.frames import Frame, format_candump, parse_candump
from drivers.readings import (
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
    GnssRapidPosition,
    GnssType,
    HeadingReference,
    LimitStatus,
    NmtCommand,
    NmtCommandReading,
    NmtState,
    RadioLink,
    SlopeReading,
    ValveCommand,
    ValveCommandReading,
    ValveFlowEstimate,
    ValveState,
)

GOLDEN = Path(__file__).resolve().parent / "golden"
DRIVERS = Path(__file__).resolve().parents[2] / "drivers"
TAU = 2.0 * math.pi
DB = load_dbc()

ENCODER_LSB_RAD = TAU / 262144
ENCODER_RATE_LSB_RAD_S = 10 * TAU / 262144
SSI2_LSB_RAD = math.radians(1 / 32768)


@pytest.fixture
def codec() -> Codec:
    return Codec(DB)


def assert_reading(actual: Any, expected: Any, tol: dict[str, float] | None = None) -> None:
    """Field-by-field equality; floats within `tol[field]` (default 1e-9), NaN equals NaN."""
    tol = tol or {}
    assert type(actual) is type(expected), actual
    for f in dataclasses.fields(expected):
        a, e = getattr(actual, f.name), getattr(expected, f.name)
        if isinstance(e, float):
            if math.isnan(e):
                assert math.isnan(a), f.name
            else:
                assert a == pytest.approx(e, abs=tol.get(f.name, 1e-9)), f.name
        else:
            assert a == e, f.name


def angle_diff(a: float, b: float) -> float:
    return abs(wrap_to_pi(a - b))


# ----------------------------------------------------------------------------- golden frames


class Golden(NamedTuple):
    file: str
    hand: list[tuple[int, bool, str]]  # (id, extended, payload hex) worked out by hand
    encode: Callable[[Codec], Frame | list[Frame]]
    expected: Any
    tol: dict[str, float]


# PGN 129029 payload, field by field (little-endian):
POSITION_DATA_HAND = bytes.fromhex(
    "07"  # SID 7
    "204E"  # date 20000 days = 0x4E20
    "00CCBF19"  # time 43200.0000 s = 432000000 = 0x19BFCC00
    "00201C05F66A0305"  # latitude 36.125 deg = 361250000000000000 = 0x05036AF6051C2000
    "00E006D703CE7013"  # longitude 140.0846 deg = 1400846000000000000 = 0x1370CE03D706E000
    "C069E60300000000"  # altitude 65.432 m = 65432000 = 0x03E669C0
    "42"  # GNSS type 2 (GPS+GLONASS) in bits 0-3, method 4 (RTK fixed) in bits 4-7
    "FD"  # integrity 1 (safe) in bits 0-1, reserved bits 2-7 = 1
    "0E"  # 14 satellites
    "5000"  # HDOP 0.80 = 80
    "9600"  # PDOP 1.50 = 150
    "930F0000"  # geoidal separation 39.87 m = 3987 = 0x0F93
    "01"  # one reference station
    "224D"  # station type 2 in bits 0-3, station id 1234 = 0x4D2 in bits 4-15 -> 0x4D22
    "9600"  # age of corrections 1.50 s = 150
)
assert len(POSITION_DATA_HAND) == 47

# Fast packet sequence 2: frame 0 = 0x40 (2 << 5 | 0), 47, bytes 0-5; frame k = 0x40 | k and
# the next 7 bytes; 6 + 5 * 7 + 6 = 47, so the last frame has one 0xFF pad byte.
POSITION_DATA_FRAMES_HAND = [bytes([0x40, 47]) + POSITION_DATA_HAND[:6]] + [
    bytes([0x40 | k]) + POSITION_DATA_HAND[6 + 7 * (k - 1) : 13 + 7 * (k - 1)] for k in range(1, 7)
]
POSITION_DATA_FRAMES_HAND[-1] += b"\xff"

POSITION_DATA = GnssPositionData(
    sid=7,
    date_days=20000,
    time_of_day_s=43200.0,
    lat_deg=36.125,
    lon_deg=140.0846,
    altitude_m=65.432,
    gnss_type=2,
    method=GnssMethod.RTK_FIXED,
    integrity=1,
    satellites=14,
    hdop=0.8,
    pdop=1.5,
    geoid_separation_m=39.87,
    reference_stations=1,
    reference_station_type=GnssType.GPS_GLONASS,
    reference_station_id=1234,
    correction_age_s=1.5,
    t_sample_s=0.0,
    t_rx_s=0.006,
)
# The same fix made without corrections (method 1, GNSS fix: byte 31 = 0x12): no reference
# station, so the payload ends with the count, 0, at byte 42.
POSITION_DATA_NO_STATION_HAND = POSITION_DATA_HAND[:31] + bytes([0x12]) + POSITION_DATA_HAND[32:42] + bytes([0])
assert len(POSITION_DATA_NO_STATION_HAND) == 43
# Fast packet sequence 3: 43 = 6 + 5 * 7 + 2, so the last frame has five 0xFF pad bytes.
POSITION_DATA_NO_STATION_FRAMES_HAND = [bytes([0x60, 43]) + POSITION_DATA_NO_STATION_HAND[:6]] + [
    bytes([0x60 | k]) + POSITION_DATA_NO_STATION_HAND[6 + 7 * (k - 1) : 13 + 7 * (k - 1)] for k in range(1, 7)
]
POSITION_DATA_NO_STATION_FRAMES_HAND[-1] += b"\xff" * 5
POSITION_DATA_NO_STATION = dataclasses.replace(
    POSITION_DATA,
    method=GnssMethod.GNSS_FIX,
    reference_stations=0,
    reference_station_type=None,
    reference_station_id=None,
    correction_age_s=math.nan,
)

GOLDENS = [
    Golden(
        "avc_boom_extend_50",
        # flow 50 / 0.4 = 125 = 0x7D; byte 1 reserved; byte 2 = Extend 1 | reserved bits 4-5
        # (0x30) | fail-safe Block 0 << 6 = 0x31; bytes 3-7 reserved.
        [(0x0CFE3180, True, "7D FF 31 FF FF FF FF FF")],
        lambda c: c.encode_valve_command(ValveCommand(1, 50.0, ValveState.EXTEND)),
        ValveCommandReading(1, 50.0, ValveState.EXTEND, FailSafeMode.BLOCK, 0.0, 0.0),
        {},
    ),
    Golden(
        "avc_bucket_block",
        [(0x0CFE3380, True, "00 FF 30 FF FF FF FF FF")],
        lambda c: c.encode_valve_command(ValveCommand.block(3)),
        ValveCommandReading(3, 0.0, ValveState.BLOCK, FailSafeMode.BLOCK, 0.0, 0.0),
        {},
    ),
    Golden(
        "avc_swing_retract_12p5_float",
        # 12.5 / 0.4 = 31.25 -> 31 = 0x1F, which decodes as 12.4 %; byte 2 = Retract 2 | 0x30 |
        # Float 1 << 6 = 0x72.
        [(0x0CFE3480, True, "1F FF 72 FF FF FF FF FF")],
        lambda c: c.encode_valve_command(ValveCommand.from_signed(4, -12.5, FailSafeMode.FLOAT)),
        ValveCommandReading(4, 12.4, ValveState.RETRACT, FailSafeMode.FLOAT, 0.0, 0.0),
        {},
    ),
    Golden(
        "avef_arm_extend_40",
        # 1 %/bit, offset -125 %: 40 % out of the extend port = 165 = 0xA5, the 40 % returning
        # through the retract port -40 % = 85 = 0x55; byte 2 = 0x31 as above; byte 3 = reason
        # 31 (not used) | not limited 0 << 5 = 0x1F.
        [(0x0CFE1290, True, "A5 55 31 1F FF FF FF FF")],
        lambda c: c.encode_valve_flow(2, 40.0, -40.0, ValveState.EXTEND, FailSafeMode.BLOCK, LimitStatus.NOT_LIMITED),
        ValveFlowEstimate(2, 40.0, -40.0, ValveState.EXTEND, FailSafeMode.BLOCK, LimitStatus.NOT_LIMITED, 31, 0.0, 0.0),
        {},
    ),
    Golden(
        "heartbeat_initial",
        [(0x0CF0E480, True, "FB FF FF FF FF FF FF FF")],
        lambda c: c.encode_heartbeat(251),
        ControllerHeartbeat(251, 0.0, 0.0),
        {},
    ),
    Golden(
        "nmt_start_all",
        [(0x000, False, "01 00")],
        lambda c: c.encode_nmt(NmtCommand.START, 0),
        NmtCommandReading(NmtCommand.START, 0, 0.0, 0.0),
        {},
    ),
    Golden(
        "encoder_boom_quarter_turn",
        # pi/2 of 262144 counts = 65536 = 0x00010000; -1 rad/s = -262144 / (2 pi * 10)
        # = -4172.1 -> -4172 counts/100 ms = 0xEFB4.
        [(0x191, False, "00 00 01 00 B4 EF")],
        lambda c: c.encode_encoder(0x11, math.pi / 2, -1.0),
        EncoderReading(0x11, math.pi / 2, -4172 * 10 * TAU / 262144, 65536, 0.0, 0.0),
        {},
    ),
    Golden(
        "encoder_bucket_minus_quarter",
        # -pi/2 mod 2 pi = 3 pi / 2 = 196608 counts = 0x00030000; decodes back to -pi/2.
        [(0x193, False, "00 00 03 00 00 00")],
        lambda c: c.encode_encoder(0x13, -math.pi / 2, 0.0),
        EncoderReading(0x13, -math.pi / 2, 0.0, 196608, 0.0, 0.0),
        {},
    ),
    Golden(
        "encoder_heartbeat_arm_operational",
        [(0x712, False, "05")],
        lambda c: c.encode_encoder_heartbeat(0x12, NmtState.OPERATIONAL),
        EncoderHeartbeat(0x12, NmtState.OPERATIONAL, 0.0, 0.0),
        {},
    ),
    Golden(
        "ssi2_pitch_1p5_roll_m2_latency_5ms",
        # pitch (1.5 + 250) * 32768 = 8241152 = 0x7DC000; roll 248 * 32768 = 0x7C0000;
        # byte 6: compensations not available (3) in bits 0-1 and 4-5, figures of merit 0
        # -> 0x33; latency 5 / 0.5 = 10 = 0x0A.
        [(0x0CF029E2, True, "00 C0 7D 00 00 7C 33 0A")],
        lambda c: c.encode_slope(math.radians(1.5), math.radians(-2.0), latency_s=0.005),
        SlopeReading(
            math.radians(1.5),
            math.radians(-2.0),
            FigureOfMerit.FULLY_FUNCTIONAL,
            FigureOfMerit.FULLY_FUNCTIONAL,
            0.005,
            -0.005,
            0.0,
        ),
        {},
    ),
    Golden(
        "gnss_rapid_tsukuba",
        # 36.1037 deg N = 361037000 = 0x1584FCC8; 140.0846 deg E = 1400846000 = 0x537F36B0.
        [(0x09F8011C, True, "C8 FC 84 15 B0 36 7F 53")],
        lambda c: c.encode_gnss_rapid(36.1037, 140.0846),
        GnssRapidPosition(36.1037, 140.0846, 0.0, 0.0),
        {},
    ),
    Golden(
        "gnss_heading_1p2345",
        # SID 7; 1.2345 rad = 12345 = 0x3039; deviation and variation not available
        # (0x7FFF); reference true 0 in bits 0-1 and the reserved bits 1 -> 0xFC.
        [(0x09F1121C, True, "07 39 30 FF 7F FF 7F FC")],
        lambda c: c.encode_gnss_heading(1.2345, 7),
        GnssHeading(1.2345, HeadingReference.TRUE, 7, 0.0, 0.0, math.nan, math.nan),
        {},
    ),
    Golden(
        "estop_pressed_link_ok",
        # byte 0: pressed 1 | link ok 1 << 2 | reserved 0xF0 = 0xF5; byte 1: counter 9 | 0xF0.
        [(0x04FF10E0, True, "F5 F9 FF FF FF FF FF FF")],
        lambda c: c.encode_estop(EstopState.PRESSED, RadioLink.OK, 9),
        EstopStatus(EstopState.PRESSED, RadioLink.OK, 9, 0.0, 0.0),
        {},
    ),
    Golden(
        "gnss_position_data_fast_packet",
        [(0x0DF8051C, True, f.hex()) for f in POSITION_DATA_FRAMES_HAND],
        lambda c: c.encode_gnss_position_data(POSITION_DATA, 2),
        POSITION_DATA,
        {"lat_deg": 1e-14, "lon_deg": 1e-13},
    ),
    Golden(
        "gnss_position_data_no_reference_station",
        [(0x0DF8051C, True, f.hex()) for f in POSITION_DATA_NO_STATION_FRAMES_HAND],
        lambda c: c.encode_gnss_position_data(POSITION_DATA_NO_STATION, 3),
        POSITION_DATA_NO_STATION,
        {"lat_deg": 1e-14, "lon_deg": 1e-13},
    ),
]
FAST_PACKETS = {
    "gnss_position_data_fast_packet": (POSITION_DATA, POSITION_DATA_HAND),
    "gnss_position_data_no_reference_station": (POSITION_DATA_NO_STATION, POSITION_DATA_NO_STATION_HAND),
}


def golden_lines(name: str) -> list[tuple[float, Frame]]:
    out = []
    for line in (GOLDEN / f"{name}.log").read_text().splitlines():
        t_s, channel, frame = parse_candump(line)
        assert channel == "vcan0"
        out.append((t_s, frame))
    return out


@pytest.mark.parametrize("case", GOLDENS, ids=[g.file for g in GOLDENS])
def test_golden_file_holds_the_hand_computed_bytes(case: Golden) -> None:
    frames = [frame for _, frame in golden_lines(case.file)]
    assert frames == [Frame(i, bytes.fromhex(h), ext) for i, ext, h in case.hand]


@pytest.mark.parametrize("case", GOLDENS, ids=[g.file for g in GOLDENS])
def test_golden_encode(case: Golden, codec: Codec) -> None:
    encoded = case.encode(codec)
    encoded = encoded if isinstance(encoded, list) else [encoded]
    text = (GOLDEN / f"{case.file}.log").read_text().splitlines()
    assert [format_candump(f, t) for f, (t, _) in zip(encoded, golden_lines(case.file), strict=True)] == text


@pytest.mark.parametrize("case", GOLDENS, ids=[g.file for g in GOLDENS])
def test_golden_decode(case: Golden, codec: Codec) -> None:
    readings = [codec.decode(frame, t_s) for t_s, frame in golden_lines(case.file)]
    assert all(r is None for r in readings[:-1])
    assert_reading(readings[-1], case.expected, case.tol)
    assert not codec.drops


@pytest.mark.parametrize("case", GOLDENS, ids=[g.file for g in GOLDENS])
def test_golden_agrees_with_cantools(case: Golden, codec: Codec) -> None:
    # cantools, fed the same bytes, finds the same fields and re-encodes the same bytes with
    # unused bits padded as 1.
    if case.file in FAST_PACKETS:
        # the reassembled payload, padded to the DBC's 47 bytes when it holds no station
        data, hand = FAST_PACKETS[case.file]
        message = DB.get_message_by_name("N2K_GnssPositionData")
        payload = codec.position_data_payload(data)
        assert payload == hand
        padded = payload + b"\xff" * (47 - len(payload))
        assert message.encode(message.decode(padded, decode_choices=False), padding=True, strict=False) == padded
        return
    for _, frame in golden_lines(case.file):
        message = DB.get_message_by_frame_id(frame.arbitration_id, force_extended_id=frame.is_extended_id)
        assert message.encode(message.decode(frame.data, decode_choices=False), padding=True, strict=False) == frame.data


# ----------------------------------------------------------------------------- valve commands


@pytest.mark.parametrize(
    ("signed", "state", "flow"),
    [
        (50.0, ValveState.EXTEND, 50.0),
        (-30.0, ValveState.RETRACT, 30.0),
        (0.0, ValveState.BLOCK, 0.0),
        (-0.0, ValveState.BLOCK, 0.0),
        (150.0, ValveState.EXTEND, 100.0),
        (-1e9, ValveState.RETRACT, 100.0),
        (math.nan, ValveState.BLOCK, 0.0),
        (math.inf, ValveState.BLOCK, 0.0),
        (-math.inf, ValveState.BLOCK, 0.0),
    ],
)
def test_from_signed(signed: float, state: ValveState, flow: float) -> None:
    cmd = ValveCommand.from_signed(2, signed)
    assert (cmd.valve, cmd.state, cmd.flow_pct, cmd.fail_safe) == (2, state, flow, FailSafeMode.BLOCK)


@pytest.mark.parametrize(
    "args",
    [(0, 10.0, ValveState.EXTEND), (5, 10.0, ValveState.EXTEND), (1, -1.0, ValveState.EXTEND),
     (1, 100.5, ValveState.EXTEND), (1, math.nan, ValveState.EXTEND), (1, 10.0, 7)],
)  # fmt: skip
def test_valve_command_rejects_nonsense(args: tuple) -> None:
    with pytest.raises(ValueError):
        ValveCommand(*args)


@given(st.integers(1, 4), st.floats(allow_nan=True, allow_infinity=True), st.sampled_from(FailSafeMode))
def test_valve_command_round_trip(valve: int, signed: float, fail_safe: FailSafeMode) -> None:
    codec = Codec(DB)
    cmd = ValveCommand.from_signed(valve, signed, fail_safe)
    reading = codec.decode(codec.encode_valve_command(cmd), 1.0)
    assert isinstance(reading, ValveCommandReading)
    assert (reading.valve, reading.state, reading.fail_safe) == (valve, cmd.state, fail_safe)
    assert abs(reading.flow_pct - cmd.flow_pct) <= 0.4 / 2 + 1e-12
    assert 0.0 <= reading.flow_pct <= 100.0
    if not math.isfinite(signed) or signed == 0.0:
        assert reading.state is ValveState.BLOCK and reading.flow_pct == 0.0


@given(st.integers(1, 4), st.floats(allow_nan=True, allow_infinity=True), st.sampled_from(FailSafeMode))
def test_every_valve_command_has_its_reserved_bits_all_one(valve: int, signed: float, fail_safe: FailSafeMode) -> None:
    # ISO 11783-7: byte 1, bits 4-5 of byte 2 and bytes 3-7 are reserved and sent as 1
    data = Codec(DB).encode_valve_command(ValveCommand.from_signed(valve, signed, fail_safe)).data
    assert len(data) == 8
    assert data[1] == 0xFF and data[3:] == b"\xff" * 5
    assert data[2] & 0x30 == 0x30


@given(st.integers(0, 250), st.sampled_from(ValveState), st.sampled_from(FailSafeMode), st.binary(min_size=6, max_size=6))
def test_the_reserved_bytes_of_a_valve_command_are_not_read(port: int, state: ValveState, fail_safe: FailSafeMode, garbage: bytes) -> None:
    # a 16-bit flow (or anything else) in bytes 3-4, as the controller once sent, changes nothing
    clean = Frame(0x0CFE3180, bytes([port, 0xFF, 0x30 | state | fail_safe << 6]) + b"\xff" * 5, True)
    dirty = Frame(0x0CFE3180, bytes([port, garbage[0], 0x30 | state | fail_safe << 6]) + garbage[1:], True)
    assert Codec(DB).decode(dirty, 0.0) == Codec(DB).decode(clean, 0.0)
    assert Codec(DB).decode(clean, 0.0).flow_pct == pytest.approx(port * 0.4)


def test_valve_command_without_any_flow_is_not_available(codec: Codec) -> None:
    assert codec.decode(Frame(0x0CFE3180, bytes.fromhex("FFFF31FFFFFFFFFF"), True), 0.0) is None
    assert codec.drops == {"not available": 1}


def test_valve_command_above_100_percent_is_not_available(codec: Codec) -> None:
    # 250 * 0.4 = 100 % is the highest flow; 251-255 are reserved or not available
    assert codec.decode(Frame(0x0CFE3180, bytes.fromhex("FAFF31FFFFFFFFFF"), True), 0.0).flow_pct == 100.0
    assert codec.decode(Frame(0x0CFE3180, bytes.fromhex("FBFF31FFFFFFFFFF"), True), 0.0) is None
    assert codec.drops == {"not available": 1}


@given(
    st.integers(1, 4),
    st.one_of(st.floats(-125.0, 125.0), st.just(math.nan)),
    st.one_of(st.floats(-125.0, 125.0), st.just(math.nan)),
    st.sampled_from(ValveState),
    st.sampled_from(FailSafeMode),
    st.sampled_from(LimitStatus),
    st.integers(0, 31),
)
def test_valve_flow_round_trip(valve, extend, retract, state, fail_safe, limit, reason) -> None:
    codec = Codec(DB)
    frame = codec.encode_valve_flow(valve, extend, retract, state, fail_safe, limit, reason)
    reading = codec.decode(frame, 2.0)
    expected = ValveFlowEstimate(valve, extend, retract, state, fail_safe, limit, reason, 2.0, 2.0)
    assert_reading(reading, expected, {"extend_flow_pct": 0.5 + 1e-9, "retract_flow_pct": 0.5 + 1e-9})


# ----------------------------------------------------------------------------- heartbeats, NMT


def test_heartbeat_sequence(codec: Codec) -> None:
    sequence = [251] + list(range(251)) + [0, 1]
    readings = [codec.decode(codec.encode_heartbeat(s), i * 0.1) for i, s in enumerate(sequence)]
    assert [r.sequence for r in readings if r is not None] == sequence
    assert not codec.drops


def test_heartbeat_sequence_rules() -> None:
    assert [heartbeat.next_sequence(s) for s in (251, 0, 249, 250)] == [0, 1, 250, 0]
    assert [s for s in range(256) if not heartbeat.is_sequence(s)] == [252, 253]


def test_heartbeat_repeat_or_jump_is_stale_then_resyncs(codec: Codec) -> None:
    got = [codec.decode(codec.encode_heartbeat(s), 0.0) for s in (251, 0, 1, 1, 2, 7, 8)]
    assert [g.sequence if g else None for g in got] == [251, 0, 1, None, 2, None, 8]
    assert codec.drops == {"stale counter": 2}


def test_heartbeat_error_and_shutdown_restart_the_count(codec: Codec) -> None:
    got = [codec.decode(codec.encode_heartbeat(s), 0.0) for s in (10, 11, 254, 40, 41, 255, 251, 0)]
    assert all(isinstance(g, ControllerHeartbeat) for g in got)


def test_heartbeat_reserved_values(codec: Codec) -> None:
    assert codec.decode(Frame(0x0CF0E480, bytes([252]) + b"\xff" * 7, True), 0.0) is None
    assert codec.drops == {"out of range": 1}
    with pytest.raises(ValueError):
        codec.encode_heartbeat(252)


@given(st.sampled_from(NmtCommand), st.integers(0, 127))
def test_nmt_round_trip(command: NmtCommand, node_id: int) -> None:
    codec = Codec(DB)
    assert_reading(codec.decode(codec.encode_nmt(command, node_id), 3.0), NmtCommandReading(command, node_id, 3.0, 3.0))


@pytest.mark.parametrize("state", list(NmtState))
def test_encoder_heartbeat_round_trip(codec: Codec, state: NmtState) -> None:
    for node in (0x11, 0x12, 0x13, 0x14):
        reading = codec.decode(codec.encode_encoder_heartbeat(node, state), 1.5)
        assert_reading(reading, EncoderHeartbeat(node, state, 1.5, 1.5))


def test_unknown_nmt_state_is_out_of_range(codec: Codec) -> None:
    assert codec.decode(Frame(0x711, b"\x06", False), 0.0) is None
    assert codec.drops == {"out of range": 1}


# ----------------------------------------------------------------------------- encoders


@given(
    st.floats(-20.0, 20.0),
    st.floats(-1.0, 1.0),
    st.floats(-math.pi, math.pi),
    st.sampled_from([4096, 65536, 262144, 1 << 20]),
)
def test_encoder_round_trip(angle: float, rate_fraction: float, zero: float, counts_per_rev: int) -> None:
    scale = EncoderScale(counts_per_rev, zero)
    codec = Codec(DB, encoders={0x14: scale})
    rate_lsb = 10 * TAU / counts_per_rev
    rate = rate_fraction * 32767 * rate_lsb  # the whole int16 speed range
    reading = codec.decode(codec.encode_encoder(0x14, angle, rate), 0.5)
    assert isinstance(reading, EncoderReading)
    assert -math.pi <= reading.angle_rad < math.pi
    assert angle_diff(reading.angle_rad, angle) <= TAU / counts_per_rev / 2 + 1e-9
    assert abs(reading.rate_rad_s - rate) <= rate_lsb / 2 + 1e-9
    assert 0 <= reading.position_counts < counts_per_rev


@pytest.mark.parametrize("angle", [math.pi - 1e-6, math.pi, math.pi + 1e-6, -math.pi + 1e-6, -math.pi - 1e-6, 3 * math.pi])
def test_encoder_angle_wraps_across_pi(codec: Codec, angle: float) -> None:
    reading = codec.decode(codec.encode_encoder(0x11, angle, 0.0), 0.0)
    assert -math.pi <= reading.angle_rad < math.pi
    assert angle_diff(reading.angle_rad, angle) <= ENCODER_LSB_RAD


def test_encoder_zero_offset_by_hand() -> None:
    codec = Codec(DB, encoders={0x12: EncoderScale(262144, zero_offset_rad=math.pi / 2)})
    # At the zero offset the joint reads 0 rad: 65536 counts.
    frame = codec.encode_encoder(0x12, 0.0, 0.0)
    assert frame == Frame(0x192, bytes.fromhex("000001000000"), False)
    # 0 counts is 0 - pi/2.
    reading = codec.decode(Frame(0x192, bytes(6), False), 0.0)
    assert reading.angle_rad == pytest.approx(-math.pi / 2)
    # 240000 counts = 5.7524 rad - pi/2 = 4.1816 -> wrapped to -2.1016 rad
    reading = codec.decode(Frame(0x192, (240000).to_bytes(4, "little") + bytes(2), False), 0.0)
    assert reading.angle_rad == pytest.approx(240000 * TAU / 262144 - math.pi / 2 - TAU)


def test_encoder_position_beyond_a_turn_is_out_of_range(codec: Codec) -> None:
    assert codec.decode(Frame(0x191, (262144).to_bytes(4, "little") + bytes(2), False), 0.0) is None
    assert codec.drops == {"out of range": 1}


def test_encoder_rate_beyond_int16_is_refused(codec: Codec) -> None:
    with pytest.raises(ValueError, match="Speed"):
        codec.encode_encoder(0x11, 0.0, 8.0)  # 33381 counts/100 ms
    with pytest.raises(ValueError):
        codec.encode_encoder(0x11, math.nan, 0.0)
    with pytest.raises(ValueError, match="not configured"):
        codec.encode_encoder(0x15, 0.0, 0.0)


def test_wrap_to_pi() -> None:
    assert wrap_to_pi(math.pi) == -math.pi
    assert wrap_to_pi(-math.pi) == -math.pi
    assert wrap_to_pi(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    assert wrap_to_pi(0.25) == 0.25


# ----------------------------------------------------------------------------- slope sensor


@given(
    st.floats(-math.pi / 2, math.pi / 2),
    st.floats(-math.pi / 2, math.pi / 2),
    st.sampled_from([FigureOfMerit.FULLY_FUNCTIONAL, FigureOfMerit.DEGRADED]),
    st.sampled_from([FigureOfMerit.FULLY_FUNCTIONAL, FigureOfMerit.DEGRADED]),
    st.floats(0.0, 0.125),
    st.floats(0.0, 1e6),
)
def test_slope_round_trip(pitch, roll, pitch_fom, roll_fom, latency, t_rx) -> None:
    codec = Codec(DB)
    reading = codec.decode(codec.encode_slope(pitch, roll, pitch_fom, roll_fom, latency), t_rx)
    expected = SlopeReading(pitch, roll, pitch_fom, roll_fom, latency, t_rx - latency, t_rx)
    lsb = SSI2_LSB_RAD / 2 + 1e-12
    assert_reading(reading, expected, {"pitch_rad": lsb, "roll_rad": lsb, "latency_s": 0.00025, "t_sample_s": 0.00025 + 1e-9})


def test_slope_latency_not_available(codec: Codec) -> None:
    reading = codec.decode(codec.encode_slope(0.01, 0.02, latency_s=math.nan), 4.0)
    assert math.isnan(reading.latency_s) and reading.t_sample_s == 4.0


def test_slope_degraded_is_delivered_and_flagged(codec: Codec) -> None:
    reading = codec.decode(codec.encode_slope(0.01, 0.02, roll_fom=FigureOfMerit.DEGRADED), 0.0)
    assert reading.roll_fom is FigureOfMerit.DEGRADED


@pytest.mark.parametrize("bad", [FigureOfMerit.ERROR, FigureOfMerit.NOT_AVAILABLE])
@pytest.mark.parametrize("axis", ["pitch_fom", "roll_fom"])
def test_slope_bad_figure_of_merit_is_dropped(codec: Codec, bad: FigureOfMerit, axis: str) -> None:
    assert codec.decode(codec.encode_slope(0.01, 0.02, **{axis: bad}), 0.0) is None
    assert codec.drops == {"bad figure of merit": 1}


def test_slope_angle_not_available(codec: Codec) -> None:
    assert codec.decode(Frame(0x0CF029E2, bytes.fromhex("FFFFFF00007C000A"), True), 0.0) is None
    assert codec.drops == {"not available": 1}


# ----------------------------------------------------------------------------- GNSS


@given(st.floats(-90.0, 90.0), st.floats(-180.0, 180.0))
def test_gnss_rapid_round_trip(lat: float, lon: float) -> None:
    codec = Codec(DB)
    reading = codec.decode(codec.encode_gnss_rapid(lat, lon), 1.0)
    assert_reading(reading, GnssRapidPosition(lat, lon, 1.0, 1.0), {"lat_deg": 0.5e-7 + 1e-12, "lon_deg": 0.5e-7 + 1e-12})


def test_gnss_rapid_not_available_and_out_of_range(codec: Codec) -> None:
    assert codec.decode(Frame(0x09F8011C, bytes.fromhex("FFFFFF7FB0367F53"), True), 0.0) is None
    assert codec.decode(Frame(0x09F8011C, (900000001).to_bytes(4, "little") + bytes(4), True), 0.0) is None
    assert codec.drops == {"not available": 1, "out of range": 1}


@given(
    st.floats(-20.0, 20.0),
    st.one_of(st.none(), st.integers(0, SID_MAX)),
    st.one_of(st.floats(-3.14, 3.14), st.just(math.nan)),
    st.sampled_from(HeadingReference),
)
def test_gnss_heading_round_trip(heading: float, sid: int | None, deviation: float, reference: HeadingReference) -> None:
    codec = Codec(DB)
    frame = codec.encode_gnss_heading(heading, sid, reference=reference, deviation_rad=deviation, variation_rad=-0.1)
    reading = codec.decode(frame, 1.0)
    assert isinstance(reading, GnssHeading)
    assert 0.0 <= reading.heading_rad < TAU
    assert angle_diff(reading.heading_rad, heading) <= 0.5e-4 + 1e-9
    assert (reading.sid, reading.reference) == (sid, reference)
    if math.isnan(deviation):
        assert math.isnan(reading.deviation_rad)
    else:
        assert reading.deviation_rad == pytest.approx(deviation, abs=0.5e-4 + 1e-12)
    assert reading.variation_rad == pytest.approx(-0.1)


def test_sid_is_0_to_252_and_the_rest_is_not_available(codec: Codec) -> None:
    # NMEA 2000 SIDs run 0..252; 253 and 254 are reserved, 255 is not available
    assert SID_MAX == 252
    assert codec.encode_gnss_heading(1.2345, None).data[0] == 0xFF
    for sid in (253, 254, 255, -1):
        with pytest.raises(ValueError, match="SID"):
            codec.encode_gnss_heading(1.2345, sid)
        with pytest.raises(ValueError, match="SID"):
            codec.position_data_payload(dataclasses.replace(POSITION_DATA, sid=sid))
    for raw in (252, 253, 254, 255):
        heading = codec.decode(Frame(0x09F1121C, bytes([raw]) + bytes.fromhex("3930FF7FFF7FFC"), True), 0.0)
        assert heading.sid == (252 if raw == 252 else None)
        payload = bytes([raw]) + POSITION_DATA_HAND[1:]
        assert codec.decode_position_data_payload(payload, 0.0, 0.0).sid == (252 if raw == 252 else None)
    assert not codec.drops


def test_gnss_heading_not_available(codec: Codec) -> None:
    assert codec.decode(Frame(0x09F1121C, bytes.fromhex("07FFFFFF7FFF7FFC"), True), 0.0) is None
    assert codec.decode(Frame(0x09F1121C, bytes.fromhex("073930FF7FFF7FFF"), True), 0.0) is None  # reference n/a
    assert codec.drops == {"not available": 2}


position_data = st.builds(
    GnssPositionData,
    sid=st.one_of(st.none(), st.integers(0, SID_MAX)),
    date_days=st.one_of(st.none(), st.integers(0, 65532)),
    time_of_day_s=st.one_of(st.just(math.nan), st.floats(0.0, 86400.0)),
    lat_deg=st.floats(-90.0, 90.0),
    lon_deg=st.floats(-180.0, 180.0),
    altitude_m=st.one_of(st.just(math.nan), st.floats(-1000.0, 10000.0)),
    gnss_type=st.integers(0, 15),
    method=st.sampled_from(GnssMethod),
    integrity=st.integers(0, 3),
    satellites=st.one_of(st.none(), st.integers(0, 254)),
    hdop=st.one_of(st.just(math.nan), st.floats(-327.68, 327.66)),
    pdop=st.one_of(st.just(math.nan), st.floats(0.0, 327.66)),
    geoid_separation_m=st.one_of(st.just(math.nan), st.floats(-200.0, 200.0)),
    reference_stations=st.just(1),
    reference_station_type=st.sampled_from(GnssType),
    reference_station_id=st.one_of(st.none(), st.integers(0, 4093)),
    correction_age_s=st.one_of(st.just(math.nan), st.floats(0.0, 655.34)),
    t_sample_s=st.just(0.0),
    t_rx_s=st.just(0.0),
)


@given(position_data, st.integers(0, 7))
def test_gnss_position_data_round_trip(data: GnssPositionData, sequence: int) -> None:
    codec = Codec(DB)
    frames = codec.encode_gnss_position_data(data, sequence)
    assert len(frames) == 7
    readings = [codec.decode(f, 10.0 + 0.001 * i) for i, f in enumerate(frames)]
    assert readings[:-1] == [None] * 6
    expected = dataclasses.replace(data, t_sample_s=10.0, t_rx_s=10.006)
    tol = {"time_of_day_s": 0.00005, "lat_deg": 1e-13, "lon_deg": 1e-13, "altitude_m": 0.5e-6 + 1e-9,
           "hdop": 0.005 + 1e-9, "pdop": 0.005 + 1e-9, "geoid_separation_m": 0.005 + 1e-9,
           "correction_age_s": 0.005 + 1e-9, "t_rx_s": 1e-9}  # fmt: skip
    assert_reading(readings[-1], expected, tol)
    assert not codec.drops


def test_gnss_position_data_without_reference_station(codec: Codec) -> None:
    payload = codec.position_data_payload(POSITION_DATA_NO_STATION)
    assert len(payload) == 43 and payload[42] == 0
    frames = codec.encode_gnss_position_data(POSITION_DATA_NO_STATION, 0)
    assert len(frames) == 7  # 43 = 6 + 5 * 7 + 2
    assert frames[0].data[1] == 43  # the fast packet's declared length
    reading = [codec.decode(f, 0.0) for f in frames][-1]
    assert reading.reference_stations == 0
    assert reading.reference_station_type is None and reading.reference_station_id is None
    assert math.isnan(reading.correction_age_s)
    assert reading.lat_deg == pytest.approx(36.125)
    # a station's fields are not sent without a station, whatever the caller holds
    assert codec.position_data_payload(dataclasses.replace(POSITION_DATA, reference_stations=0)) == POSITION_DATA_HAND[:42] + b"\x00"


def test_gnss_position_data_date_and_time_decode_to_utc(codec: Codec) -> None:
    # the golden packet: day 20000 since 1970-01-01 is 2024-10-04, 43200.0000 s is noon UTC
    reading = [codec.decode(frame, t_s) for t_s, frame in golden_lines("gnss_position_data_fast_packet")][-1]
    assert (reading.date_days, reading.time_of_day_s) == (20000, 43200.0)
    assert reading.utc_s == datetime.datetime(2024, 10, 4, 12, 0, 0, tzinfo=datetime.timezone.utc).timestamp()
    # a time of day with the field's full resolution, and no date: no UTC
    data = dataclasses.replace(POSITION_DATA, date_days=20805, time_of_day_s=3723.4567)
    reading = codec.decode_position_data_payload(codec.position_data_payload(data), 0.0, 0.0)
    assert reading.utc_s == pytest.approx(datetime.datetime(2026, 12, 18, 1, 2, 3, 456700, tzinfo=datetime.timezone.utc).timestamp(), abs=1e-6)
    reading = codec.decode_position_data_payload(codec.position_data_payload(dataclasses.replace(POSITION_DATA, date_days=None)), 0.0, 0.0)
    assert math.isnan(reading.utc_s)


def test_gnss_reference_station_type_is_a_gnss_type(codec: Codec) -> None:
    # 0..8 as NMEA 2000 defines the GNSS types; 15 (not available) is no station's type
    for bad in (9, 14, 15, None):
        with pytest.raises(ValueError, match="GnssType"):
            codec.position_data_payload(dataclasses.replace(POSITION_DATA, reference_station_type=bad))
    payload = bytearray(POSITION_DATA_HAND)
    payload[43] = (payload[43] & 0xF0) | 0x0F  # station type 15, id 1234 kept
    reading = codec.decode_position_data_payload(bytes(payload), 0.0, 0.0)
    assert reading.reference_station_type is None and reading.reference_station_id == 1234
    reading = codec.decode_position_data_payload(POSITION_DATA_HAND, 0.0, 0.0)
    assert reading.reference_station_type is GnssType.GPS_GLONASS


def test_gnss_position_data_lost_frame_is_counted(codec: Codec) -> None:
    first = codec.encode_gnss_position_data(POSITION_DATA, 0)
    second = codec.encode_gnss_position_data(POSITION_DATA, 1)
    got = [codec.decode(f, 0.0) for f in first[:3] + first[4:]]
    assert got == [None] * 6
    got = [codec.decode(f, 0.1) for f in second]
    assert isinstance(got[-1], GnssPositionData)
    assert codec.drops == {"fast packet incomplete": 1}


def test_gnss_position_data_timeout_by_expire(codec: Codec) -> None:
    for f in codec.encode_gnss_position_data(POSITION_DATA, 0)[:5]:
        codec.decode(f, 0.0)
    assert codec.expire(0.5) == 0
    assert codec.expire(0.8) == 1
    assert codec.drops == {"fast packet timeout": 1}


def test_gnss_position_data_wrong_total_length(codec: Codec) -> None:
    frames = codec.encode_gnss_position_data(POSITION_DATA, 0)
    frames[0] = Frame(frames[0].arbitration_id, frames[0].data[:1] + bytes([41]) + frames[0].data[2:], True)
    got = [codec.decode(f, 0.0) for f in frames]
    assert got == [None] * 7
    assert codec.drops == {"wrong length": 1, "fast packet index beyond length": 1}


# ----------------------------------------------------------------------------- e-stop


def test_estop_counter_sequence_wraps(codec: Codec) -> None:
    counters = [13, 14, 15, 0, 1, 2]
    got = [codec.decode(codec.encode_estop(EstopState.RELEASED, RadioLink.OK, c), 0.05 * i) for i, c in enumerate(counters)]
    assert [g.counter for g in got] == counters
    assert not codec.drops


def test_estop_stale_counter_repeat_and_jump_then_resync(codec: Codec) -> None:
    counters = [3, 4, 4, 5, 9, 10]
    got = [codec.decode(codec.encode_estop(EstopState.PRESSED, RadioLink.OK, c), 0.0) for c in counters]
    assert [g.counter if g else None for g in got] == [3, 4, None, 5, None, 10]
    assert codec.drops == {"stale counter": 2}


@pytest.mark.parametrize("state", list(EstopState))
@pytest.mark.parametrize("link", list(RadioLink))
def test_estop_round_trip(codec: Codec, state: EstopState, link: RadioLink) -> None:
    assert_reading(codec.decode(codec.encode_estop(state, link, 0), 2.0), EstopStatus(state, link, 0, 2.0, 2.0))


# ----------------------------------------------------------------------------- drops and routing


def test_wrong_length(codec: Codec) -> None:
    assert codec.decode(Frame(0x0CF029E2, bytes(7), True), 0.0) is None
    assert codec.decode(Frame(0x191, bytes(8), False), 0.0) is None
    assert codec.decode(Frame(0x000, b"\x01", False), 0.0) is None
    assert codec.drops == {"wrong length": 3}


def test_unknown_source(codec: Codec) -> None:
    good = codec.encode_slope(0.0, 0.0)
    assert codec.decode(Frame(good.arbitration_id & ~0xFF | 0xE3, good.data, True), 0.0) is None
    assert codec.decode(Frame(0x195, bytes(6), False), 0.0) is None  # TPDO1 of node 0x15
    assert codec.decode(Frame(0x715, b"\x05", False), 0.0) is None
    assert codec.drops == {"unknown source": 3}


def test_unknown_id(codec: Codec) -> None:
    assert codec.decode(Frame(0x18FEF100, bytes(8), True), 0.0) is None  # J1939 CCVS, not ours
    assert codec.decode(Frame(0x0CFE3580, bytes(8), True), 0.0) is None  # a fifth valve
    assert codec.decode(Frame(0x281, bytes(6), False), 0.0) is None  # TPDO2
    assert codec.decode(Frame(0x7E5, bytes(8), False), 0.0) is None  # LSS
    assert codec.drops == {"unknown id": 4}


def test_priority_is_ignored_when_matching(codec: Codec) -> None:
    frame = codec.encode_slope(0.1, 0.2)
    other_priority = Frame((frame.arbitration_id & ~(7 << 26)) | (6 << 26), frame.data, True)
    assert isinstance(codec.decode(other_priority, 0.0), SlopeReading)


def test_extended_flag_matters(codec: Codec) -> None:
    assert codec.decode(Frame(0x191, bytes(6), True), 0.0) is None
    assert codec.drops == {"unknown id": 1}


def test_configured_addresses_are_used_both_ways() -> None:
    codec = Codec(DB, addresses=Addresses(gnss=0x2A, controller=0x81, boom_encoder=0x21))
    rapid = codec.encode_gnss_rapid(36.0, 140.0)
    assert rapid.arbitration_id == 0x09F8012A
    assert isinstance(codec.decode(rapid, 0.0), GnssRapidPosition)
    assert codec.decode(Frame(0x09F8011C, rapid.data, True), 0.0) is None
    assert codec.encode_valve_command(ValveCommand.block(1)).arbitration_id == 0x0CFE3181
    assert codec.encode_heartbeat(251).arbitration_id == 0x0CF0E481
    assert codec.encode_encoder(0x21, 0.0, 0.0).arbitration_id == 0x1A1
    assert codec.encode_encoder_heartbeat(0x21, NmtState.OPERATIONAL).arbitration_id == 0x721
    assert codec.decode(Frame(0x191, bytes(6), False), 0.0) is None
    assert isinstance(codec.decode(Frame(0x1A1, bytes(6), False), 0.0), EncoderReading)
    assert codec.drops == {"unknown source": 2}


@pytest.mark.parametrize(
    "kwargs",
    [{"gnss": 0xFE}, {"gnss": 0x80}, {"boom_encoder": 0}, {"arm_encoder": 128}, {"arm_encoder": 0x11}],
)
def test_addresses_are_validated(kwargs: dict) -> None:
    with pytest.raises(ValueError):
        Addresses(**kwargs)


def test_encoder_scales_must_belong_to_configured_nodes() -> None:
    with pytest.raises(ValueError, match="unconfigured"):
        Codec(DB, encoders={0x30: EncoderScale()})
    with pytest.raises(ValueError):
        EncoderScale(counts_per_rev=0)
    with pytest.raises(ValueError):
        EncoderScale(zero_offset_rad=math.inf)


def test_codec_loads_the_shipped_dbc_by_default() -> None:
    assert isinstance(Codec().decode(Codec().encode_heartbeat(251), 0.0), ControllerHeartbeat)


# ----------------------------------------------------------------------------- agreement with cantools


def cantools_decode(frame: Frame) -> dict[str, float]:
    message = DB.get_message_by_frame_id(frame.arbitration_id, force_extended_id=frame.is_extended_id)
    return message.decode(frame.data, decode_choices=False, scaling=True)


@given(
    st.integers(1, 4),
    st.binary(min_size=8, max_size=8),
    st.integers(0, 255),
    st.sampled_from(ValveState),
    st.sampled_from(FailSafeMode),
)
def test_avc_agrees_with_cantools(valve, data, port, state, fail_safe) -> None:
    # random reserved bits; flows from valid to not available
    data = bytes([port, data[1], (data[2] & 0x30) | state | fail_safe << 6]) + data[3:]
    frame = Frame(0x0CFE3080 + (valve << 8), data, True)
    reading = Codec(DB).decode(frame, 0.0)
    ref = cantools_decode(frame)
    if port > 250:
        assert reading is None
        return
    assert reading.flow_pct == pytest.approx(ref["PortFlowCommand"])
    assert (reading.state, reading.fail_safe) == (ref["ValveState"], ref["FailSafeMode"])


@given(
    st.integers(1, 4),
    st.binary(min_size=8, max_size=8),
    st.sampled_from(ValveState),
    st.sampled_from(LimitStatus),
    st.integers(0, 31),
)
def test_avef_agrees_with_cantools(valve: int, data: bytes, state: ValveState, limit: LimitStatus, reason: int) -> None:
    # random flows and reserved bits; valid enumerations, except fail-safe 2 and 3 which drop
    data = data[:2] + bytes([(data[2] & 0xF0) | state, reason | limit << 5]) + data[4:]
    frame = Frame(0x0CFE1090 + (valve << 8), data, True)
    reading = Codec(DB).decode(frame, 0.0)
    ref = cantools_decode(frame)
    if ref["FailSafeMode"] > 1:
        assert reading is None
        return
    for ours, theirs in ((reading.extend_flow_pct, "ExtendPortEstFlow"), (reading.retract_flow_pct, "RetractPortEstFlow")):
        assert math.isnan(ours) if ref[theirs] > 125 else ours == pytest.approx(ref[theirs])
    assert (reading.state, reading.fail_safe, reading.limit, reading.reason_code) == (
        ref["ValveState"], ref["FailSafeMode"], ref["LimitStatus"], ref["ExitReasonCode"])  # fmt: skip


@given(st.binary(min_size=8, max_size=8), st.integers(0, 1), st.integers(0, 1))
def test_ssi2_agrees_with_cantools(data: bytes, pitch_fom: int, roll_fom: int) -> None:
    data = data[:6] + bytes([(data[6] & 0x33) | pitch_fom << 2 | roll_fom << 6]) + data[7:]
    frame = Frame(0x0CF029E2, data, True)
    reading = Codec(DB).decode(frame, 0.0)
    ref = cantools_decode(frame)
    if max(ref["PitchAngle"], ref["RollAngle"]) > 252:
        assert reading is None
        return
    assert math.degrees(reading.pitch_rad) == pytest.approx(ref["PitchAngle"], abs=1e-9)
    assert math.degrees(reading.roll_rad) == pytest.approx(ref["RollAngle"], abs=1e-9)
    assert (reading.pitch_fom, reading.roll_fom) == (ref["PitchFigureOfMerit"], ref["RollFigureOfMerit"])
    if ref["PitchRollLatency"] <= 125:
        assert reading.latency_s * 1e3 == pytest.approx(ref["PitchRollLatency"])


@given(st.integers(-900000000, 900000000), st.integers(-1800000000, 1800000000))
def test_rapid_agrees_with_cantools(lat_raw: int, lon_raw: int) -> None:
    frame = Frame(0x09F8011C, lat_raw.to_bytes(4, "little", signed=True) + lon_raw.to_bytes(4, "little", signed=True), True)
    reading = Codec(DB).decode(frame, 0.0)
    ref = cantools_decode(frame)
    assert reading.lat_deg == pytest.approx(ref["Latitude"], abs=1e-12)
    assert reading.lon_deg == pytest.approx(ref["Longitude"], abs=1e-12)


@given(st.binary(min_size=8, max_size=8), st.integers(0, 62832), st.sampled_from(HeadingReference))
def test_heading_agrees_with_cantools(data: bytes, heading: int, reference: HeadingReference) -> None:
    data = data[:1] + heading.to_bytes(2, "little") + data[3:7] + bytes([(data[7] & 0xFC) | reference])
    frame = Frame(0x09F1121C, data, True)
    reading = Codec(DB).decode(frame, 0.0)
    ref = cantools_decode(frame)
    assert reading.sid == (ref["SID"] if ref["SID"] <= SID_MAX else None) and reading.reference == ref["Reference"]
    assert angle_diff(reading.heading_rad, ref["Heading"]) < 1e-12
    if abs(ref["Deviation"]) <= math.pi:
        assert reading.deviation_rad == pytest.approx(ref["Deviation"])


@given(st.sampled_from([0x191, 0x192, 0x193, 0x194]), st.integers(0, 262143), st.integers(-32768, 32767))
def test_encoder_agrees_with_cantools(cob_id: int, position: int, speed: int) -> None:
    frame = Frame(cob_id, position.to_bytes(4, "little") + speed.to_bytes(2, "little", signed=True), False)
    reading = Codec(DB).decode(frame, 0.0)
    ref = cantools_decode(frame)
    assert reading.position_counts == ref["Position"]
    assert reading.rate_rad_s == pytest.approx(ref["Speed"] * 10 * TAU / 262144)


@given(st.binary(min_size=8, max_size=8))
def test_estop_agrees_with_cantools(data: bytes) -> None:
    frame = Frame(0x04FF10E0, data, True)
    reading = Codec(DB).decode(frame, 0.0)
    ref = cantools_decode(frame)
    assert (reading.state, reading.link, reading.counter) == (ref["StopState"], ref["RadioLink"], ref["RollingCounter"])


@given(
    st.binary(min_size=47, max_size=47),
    st.integers(-(90 * 10**16), 90 * 10**16),
    st.integers(-(180 * 10**16), 180 * 10**16),
    st.sampled_from(GnssMethod),
)
def test_position_data_payload_agrees_with_cantools(data: bytes, lat_raw: int, lon_raw: int, method: GnssMethod) -> None:
    position = lat_raw.to_bytes(8, "little", signed=True) + lon_raw.to_bytes(8, "little", signed=True)
    payload = data[:7] + position + data[23:31] + bytes([(data[31] & 0x0F) | method << 4]) + data[32:42] + b"\x01" + data[43:]
    reading = Codec(DB).decode_position_data_payload(payload, 0.0, 0.0)
    ref = DB.get_message_by_name("N2K_GnssPositionData").decode(payload, decode_choices=False)
    assert reading.lat_deg == pytest.approx(ref["Latitude"], abs=1e-12)
    assert reading.lon_deg == pytest.approx(ref["Longitude"], abs=1e-12)
    assert (reading.sid, reading.method, reading.gnss_type, reading.integrity) == (
        ref["SID"] if ref["SID"] <= SID_MAX else None, ref["Method"], ref["GnssType"], ref["Integrity"])  # fmt: skip
    if not math.isnan(reading.altitude_m):
        assert reading.altitude_m == pytest.approx(ref["Altitude"])
    if not math.isnan(reading.hdop):
        assert reading.hdop == pytest.approx(ref["HDOP"])
    if reading.reference_station_id is not None:
        assert reading.reference_station_id == ref["RefStationId"]


@given(st.integers(1, 4), st.floats(-100.0, 100.0), st.sampled_from(FailSafeMode))
def test_codec_frames_reencode_identically_in_cantools(valve: int, signed: float, fail_safe: FailSafeMode) -> None:
    codec = Codec(DB)
    frames = [
        codec.encode_valve_command(ValveCommand.from_signed(valve, signed, fail_safe)),
        codec.encode_valve_flow(valve, abs(signed), math.nan, ValveState.FLOAT, fail_safe, LimitStatus.LIMITED_LOW, 3),
        codec.encode_slope(signed / 100, -signed / 100, latency_s=abs(signed) / 1000),
        codec.encode_gnss_heading(signed, valve),
        codec.encode_estop(EstopState.ERROR, RadioLink.LOST, valve),
        codec.encode_encoder(0x10 + valve, signed, signed / 50),
    ]
    for frame in frames:
        message = DB.get_message_by_frame_id(frame.arbitration_id, force_extended_id=frame.is_extended_id)
        assert message.encode(message.decode(frame.data, decode_choices=False), padding=True, strict=False) == frame.data


# ----------------------------------------------------------------------------- purity


@pytest.mark.parametrize("module", ["frames.py", "codec.py", "dbc.py", "readings.py", "heartbeat.py", "fastpacket.py", "errors.py"])
def test_pure_modules_import_no_bus_loop_or_zenoh(module: str) -> None:
    tree = ast.parse((DRIVERS / module).read_text())
    imported = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            imported.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            imported.add(node.module.split(".")[0])
    assert not imported & {"asyncio", "can", "zenoh", "trio", "threading"}, imported


def test_the_readings_made_fast_are_the_readings_made_by_their_classes() -> None:
    """The codec makes its most frequent readings (`codec._maker`) without their dataclasses'
    __init__: the objects are the same, field for field, frozen as ever; a class it cannot
    make that way (not frozen, or with a __post_init__) is refused."""
    import random

    from drivers import codec as codec_module
    from drivers.readings import EncoderReading, SlopeReading, ValveCommand, ValveCommandReading, ValveFlowEstimate

    rng = random.Random(7)
    for cls in (EncoderReading, ValveCommandReading, SlopeReading, ValveFlowEstimate):
        make = codec_module._maker(cls)
        for _ in range(50):
            values = [rng.uniform(-10.0, 10.0) for _ in dataclasses.fields(cls)]
            made = make(*values)
            assert type(made) is cls and made == cls(*values)
            assert [getattr(made, f.name) for f in dataclasses.fields(cls)] == values
            with pytest.raises(dataclasses.FrozenInstanceError):
                made.t_rx_s = 0.0
    with pytest.raises(TypeError, match="ValveCommand"):
        codec_module._maker(ValveCommand)  # it checks its flow in __post_init__

    @dataclasses.dataclass(slots=True)
    class Loose:
        a: float

    with pytest.raises(TypeError, match="Loose"):
        codec_module._maker(Loose)
