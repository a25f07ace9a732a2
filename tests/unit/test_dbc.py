"""config/backhoe.dbc: the message table of docs/can-bus.md, its conventions, and the tools."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cantools
import pytest

from drivers import readings
from drivers.codec import Codec
from drivers.dbc import DEFAULT_DBC_PATH, load_dbc, load_dbc_string
from drivers.errors import DbcError, DriverError

REPO = Path(__file__).resolve().parents[2]
DBC = REPO / "config" / "backhoe.dbc"
GOLDEN = Path(__file__).resolve().parent / "golden"


def j1939(priority: int, pgn: int, sa: int) -> int:
    return priority << 26 | pgn << 8 | sa


# name, frame id, length, cycle time ms (None = on demand), extended
EXPECTED = [
    ("AuxValveCmd_Boom", j1939(3, 65073, 0x80), 8, 10, True),
    ("AuxValveCmd_Arm", j1939(3, 65074, 0x80), 8, 10, True),
    ("AuxValveCmd_Bucket", j1939(3, 65075, 0x80), 8, 10, True),
    ("AuxValveCmd_Swing", j1939(3, 65076, 0x80), 8, 10, True),
    ("AuxValveEstFlow_Boom", j1939(3, 65041, 0x90), 8, 50, True),
    ("AuxValveEstFlow_Arm", j1939(3, 65042, 0x90), 8, 50, True),
    ("AuxValveEstFlow_Bucket", j1939(3, 65043, 0x90), 8, 50, True),
    ("AuxValveEstFlow_Swing", j1939(3, 65044, 0x90), 8, 50, True),
    ("ControllerHeartbeat", j1939(3, 61668, 0x80), 8, 100, True),
    ("NMT_Command", 0x000, 2, None, False),
    ("EncBoom_TPDO1", 0x191, 6, 10, False),
    ("EncArm_TPDO1", 0x192, 6, 10, False),
    ("EncBucket_TPDO1", 0x193, 6, 10, False),
    ("EncSwing_TPDO1", 0x194, 6, 10, False),
    ("EncBoom_Heartbeat", 0x711, 1, 100, False),
    ("EncArm_Heartbeat", 0x712, 1, 100, False),
    ("EncBucket_Heartbeat", 0x713, 1, 100, False),
    ("EncSwing_Heartbeat", 0x714, 1, 100, False),
    ("SSI2", j1939(3, 61481, 0xE2), 8, 10, True),
    ("N2K_PositionRapid", j1939(2, 129025, 0x1C), 8, 100, True),
    ("N2K_VesselHeading", j1939(2, 127250, 0x1C), 8, 100, True),
    ("N2K_GnssPositionData", j1939(3, 129029, 0x1C), 47, 1000, True),
    ("EstopStatus", j1939(1, 65296, 0xE0), 8, 50, True),
]

STANDARD_WORDS = {
    "AuxValveCmd": "ISO 11783-7",
    "AuxValveEstFlow": "ISO 11783-7",
    "ControllerHeartbeat": "ISO 11783-7",
    "NMT_Command": "CiA 301",
    "TPDO1": "CiA 406",
    "Heartbeat": "CiA 301",
    "SSI2": "J1939-71",
    "N2K_": "NMEA 2000",
    "EstopStatus": "Proprietary B",
}


@pytest.fixture(scope="module")
def db() -> cantools.database.can.Database:
    return load_dbc()


def test_default_path_is_the_shipped_file() -> None:
    assert DEFAULT_DBC_PATH == DBC
    assert DBC.is_file()


def test_loads_with_cantools_directly() -> None:
    db = cantools.database.load_file(str(DBC), strict=True)
    assert len(db.messages) == len(EXPECTED)


def test_bus_is_500_kbit(db) -> None:
    assert [bus.baudrate for bus in db.buses] == [500000]


@pytest.mark.parametrize(("name", "frame_id", "length", "cycle_ms", "extended"), EXPECTED)
def test_message_table(db, name: str, frame_id: int, length: int, cycle_ms: int | None, extended: bool) -> None:
    message = db.get_message_by_name(name)
    assert message.frame_id == frame_id
    assert message.length == length
    assert message.cycle_time == cycle_ms
    assert message.is_extended_frame is extended
    assert (message.protocol == "j1939") is extended


def test_no_unexpected_messages(db) -> None:
    assert sorted(m.name for m in db.messages) == sorted(e[0] for e in EXPECTED)


@pytest.mark.parametrize("name", [e[0] for e in EXPECTED])
def test_every_message_names_its_standard(db, name: str) -> None:
    message = db.get_message_by_name(name)
    words = [std for key, std in STANDARD_WORDS.items() if key in name]
    assert words, name
    assert message.comment and words[0] in message.comment, message.comment


@pytest.mark.parametrize("name", [e[0] for e in EXPECTED])
def test_every_signal_is_intel_integer_and_commented(db, name: str) -> None:
    for signal in db.get_message_by_name(name).signals:
        assert signal.byte_order == "little_endian", signal.name
        assert not signal.is_float
        assert signal.comment, f"{name}.{signal.name} has no comment"


def test_29_bit_messages_are_pdu2(db) -> None:
    for message in db.messages:
        if message.is_extended_frame:
            pf = (message.frame_id >> 16) & 0xFF
            assert pf >= 0xF0, message.name


def test_fast_packet_comment_says_reassembled(db) -> None:
    assert "reassembled" in db.get_message_by_name("N2K_GnssPositionData").comment.lower()


ENUM_SIGNALS = [
    ("AuxValveCmd_Boom", "ValveState", readings.ValveState),
    ("AuxValveCmd_Boom", "FailSafeMode", readings.FailSafeMode),
    ("AuxValveEstFlow_Swing", "ValveState", readings.ValveState),
    ("AuxValveEstFlow_Swing", "FailSafeMode", readings.FailSafeMode),
    ("AuxValveEstFlow_Swing", "LimitStatus", readings.LimitStatus),
    ("NMT_Command", "CommandSpecifier", readings.NmtCommand),
    ("EncSwing_Heartbeat", "NmtState", readings.NmtState),
    ("SSI2", "PitchFigureOfMerit", readings.FigureOfMerit),
    ("SSI2", "RollFigureOfMerit", readings.FigureOfMerit),
    ("SSI2", "PitchCompensation", readings.SlopeCompensation),
    ("N2K_GnssPositionData", "Method", readings.GnssMethod),
    ("N2K_GnssPositionData", "GnssType", readings.GnssType),
    ("N2K_GnssPositionData", "RefStationType", readings.GnssType),
    ("EstopStatus", "StopState", readings.EstopState),
    ("EstopStatus", "RadioLink", readings.RadioLink),
]


@pytest.mark.parametrize(("message", "signal", "enum"), ENUM_SIGNALS)
def test_value_tables_match_the_codec_enums(db, message: str, signal: str, enum) -> None:
    choices = db.get_message_by_name(message).get_signal_by_name(signal).choices
    assert choices is not None
    assert set(choices) == {member.value for member in enum}


def test_heading_reference_table_covers_codec_enum(db) -> None:
    choices = db.get_message_by_name("N2K_VesselHeading").get_signal_by_name("Reference").choices
    assert {m.value for m in readings.HeadingReference} <= set(choices)


def test_named_value_tables_are_declared(db) -> None:
    assert {"ValveState", "FailSafeMode", "LimitStatus", "NmtState", "NmtCommand", "FigureOfMerit", "GnssMethod"} <= set(
        db.dbc.value_tables
    )


def test_unused_bits_are_ones_in_cantools_padding(db) -> None:
    # cantools pads unused bits with 1 when asked: check the DBC leaves exactly the reserved
    # bits of the AVC unused (byte 1, bits 4-5 of byte 2, bytes 3-7), as ISO 11783-7 reserves them.
    message = db.get_message_by_name("AuxValveCmd_Boom")
    data = message.encode({"PortFlowCommand": 0, "ValveState": 0, "FailSafeMode": 0}, padding=True)
    assert data == bytes.fromhex("00FF30FFFFFFFFFF")


def test_cantools_dump_command() -> None:
    result = subprocess.run(
        [sys.executable, "-m", "cantools", "dump", str(DBC)], capture_output=True, text=True, cwd=REPO
    )
    assert result.returncode == 0, result.stderr
    for name, *_ in EXPECTED:
        assert name in result.stdout


def test_cantools_decode_command_on_a_candump_log(tmp_path: Path) -> None:
    log = "".join(
        (GOLDEN / f"{name}.log").read_text()
        for name in (
            "avc_boom_extend_50",
            "heartbeat_initial",
            "nmt_start_all",
            "encoder_boom_quarter_turn",
            "ssi2_pitch_1p5_roll_m2_latency_5ms",
            "gnss_rapid_tsukuba",
            "estop_pressed_link_ok",
        )
    )
    result = subprocess.run(
        [sys.executable, "-m", "cantools", "decode", "--single-line", str(DBC)],
        input=log,
        capture_output=True,
        text=True,
        cwd=REPO,
    )
    assert result.returncode == 0, result.stderr
    out = result.stdout.splitlines()
    assert len(out) == 7
    assert "AuxValveCmd_Boom(PortFlowCommand: 50.0 %, ValveState: Extend, FailSafeMode: Block" in out[0]
    assert "ControllerHeartbeat(SequenceNumber: Initial)" in out[1]
    assert "NMT_Command(CommandSpecifier: Start, NodeId: AllNodes)" in out[2]
    assert "EncBoom_TPDO1(Position: 65536 counts, Speed: -4172 counts/100ms)" in out[3]
    assert "SSI2(PitchAngle: 1.5 deg, RollAngle: -2.0 deg" in out[4] and "PitchRollLatency: 5.0 ms" in out[4]
    assert "N2K_PositionRapid(Latitude: 36.1036" in out[5] or "N2K_PositionRapid(Latitude: 36.1037" in out[5]
    assert "EstopStatus(StopState: Pressed, RadioLink: Ok, RollingCounter: 9)" in out[6]


def test_cantools_logreader_reads_golden_fast_packet() -> None:
    with (GOLDEN / "gnss_position_data_fast_packet.log").open() as stream:
        frames = list(cantools.logreader.Parser(stream))
    assert [f.frame_id for f in frames] == [0x0DF8051C] * 7
    assert all(len(f.data) == 8 for f in frames)


# ----------------------------------------------------------------------------- load errors


def test_missing_file_is_one_line_dbc_error(tmp_path: Path) -> None:
    path = tmp_path / "nope.dbc"
    with pytest.raises(DbcError) as info:
        load_dbc(path)
    message = str(info.value)
    assert message.startswith(str(path))
    assert "\n" not in message
    assert isinstance(info.value.__cause__, OSError)
    assert isinstance(info.value, DriverError)


@pytest.mark.parametrize(
    ("text", "complaint"),
    [
        ('VERSION ""\nBO_ abc Broken: 8 Nobody\n', "Invalid syntax at line 2"),
        (
            'VERSION ""\nBO_ 123 Broken: 8 Nobody\n SG_ X : 0|8@1+ (1,0) [0|1] "" Nobody\n'
            ' SG_ Y : 4|8@1+ (1,0) [0|1] "" Nobody\n',
            "overlapping",
        ),
    ],
)
def test_bad_dbc_is_one_line_dbc_error(tmp_path: Path, text: str, complaint: str) -> None:
    path = tmp_path / "bad.dbc"
    path.write_text(text)
    with pytest.raises(DbcError) as info:
        load_dbc(path)
    assert str(info.value).startswith(f"{path}: ")
    assert complaint in str(info.value)
    assert "\n" not in str(info.value)
    assert isinstance(info.value.__cause__, cantools.database.errors.Error)


def test_load_dbc_string_round_trip() -> None:
    db = load_dbc_string(DBC.read_text())
    assert len(db.messages) == len(EXPECTED)
    with pytest.raises(DbcError, match="^<string>: "):
        load_dbc_string("this is not a dbc")


def _edited(old: str, new: str) -> str:
    text = DBC.read_text()
    assert old in text
    return text.replace(old, new, 1)


@pytest.mark.parametrize(
    ("old", "new", "complaint"),
    [
        ("BO_ 2364549602 SSI2: 8", "BO_ 2364549602 SlopeSensor: 8", "no message SSI2"),
        (
            ' SG_ PitchAngle : 0|24@1+ (3.0517578125e-05,-250) [-250|251.999969482421875] "deg"',
            ' SG_ PitchAngle : 0|24@1+ (3.0517578125e-05,-250) [-250|251.999969482421875] "rad"',
            "unit must be 'deg'",
        ),
        (
            ' SG_ Latitude : 0|32@1- (1e-07,0) [-90|90] "deg"',
            ' SG_ Latitude : 7|32@0- (1e-07,0) [-90|90] "deg"',
            "Intel",
        ),
        ("BO_ 401 EncBoom_TPDO1: 6", "BO_ 401 EncBoom_TPDO1: 8", "length must be 6"),
    ],
)
def test_codec_rejects_a_dbc_it_cannot_honour(old: str, new: str, complaint: str) -> None:
    db = load_dbc_string(_edited(old, new))
    with pytest.raises(DbcError, match=complaint):
        Codec(db)


def test_codec_follows_the_dbc_layout() -> None:
    # The DBC is the single source: moving a signal in the DBC moves it in the codec's frames.
    db = load_dbc_string(
        _edited(
            ' SG_ RollingCounter : 8|4@1+ (1,0) [0|15] "" Controller',
            ' SG_ RollingCounter : 16|4@1+ (1,0) [0|15] "" Controller',
        )
    )
    frame = Codec(db).encode_estop(readings.EstopState.RELEASED, readings.RadioLink.OK, 3)
    assert frame.data == bytes.fromhex("F4FFF3FFFFFFFFFF")


def test_codec_periods_are_the_dbc_cycle_times() -> None:
    r = readings
    assert dict(Codec(load_dbc()).periods_s) == {
        r.ValveCommandReading: 0.010,
        r.ValveFlowEstimate: 0.050,
        r.ControllerHeartbeat: 0.100,
        r.EncoderReading: 0.010,
        r.EncoderHeartbeat: 0.100,
        r.SlopeReading: 0.010,
        r.GnssRapidPosition: 0.100,
        r.GnssHeading: 0.100,
        r.GnssPositionData: 1.000,
        r.EstopStatus: 0.050,
    }


@pytest.mark.parametrize(
    ("old", "new", "complaint"),
    [
        ('BA_ "GenMsgCycleTime" BO_ 2364549602 10;\n', "", "SSI2: no GenMsgCycleTime"),
        ('BA_ "GenMsgCycleTime" BO_ 402 10;', 'BA_ "GenMsgCycleTime" BO_ 402 20;', "EncArm_TPDO1: period 0.02 s, other EncoderReading"),
    ],
)
def test_codec_rejects_a_dbc_whose_periods_it_cannot_honour(old: str, new: str, complaint: str) -> None:
    with pytest.raises(DbcError, match=complaint):
        Codec(load_dbc_string(_edited(old, new)))


def _reference_read(fields, data: bytes) -> list[int]:
    # the loop the compiled reader replaces: shift, mask, sign-extend, a signal at a time
    word = int.from_bytes(data, "little")
    out = []
    for f in fields:
        value = (word >> f.shift) & f.mask
        if value & f.sign_bit:
            value -= f.sign_bit << 1
        out.append(value)
    return out


def _reference_pack(layout, fields, raws) -> bytes:
    word = (1 << (8 * layout.length)) - 1
    for f in fields:
        word &= ~(f.mask << f.shift)
    for f, raw in zip(fields, raws):
        word |= (raw & f.mask) << f.shift
    return word.to_bytes(layout.length, "little")


@pytest.mark.parametrize("name", [row[0] for row in EXPECTED])
def test_compiled_reader_and_writer_are_the_shift_and_mask_loop(db, name: str) -> None:
    """Every message's compiled `Reader.read` and `Writer.pack`, over all its signals and over
    every other one (the gaps of 1s between), give the loop's raw values and payloads on
    random payloads and random raw values, the signed ones negative too and every raw value
    also past its signal's bits (masked off, as the loop does)."""
    import random

    from drivers.dbc import Layout

    layout = Layout(db.get_message_by_name(name))
    rng = random.Random(name)
    names = [(f.name, layout.units[f.name]) for f in layout.fields.values()]
    for chosen in (names, names[::2], names[1::2][::-1]):
        if not chosen:
            continue
        reader, writer = layout.reader(*chosen), layout.writer(*chosen)
        for _ in range(200):
            data = rng.getrandbits(8 * layout.length).to_bytes(layout.length, "little")
            assert list(reader.read(data)) == _reference_read(reader.fields, data)
            raws = [rng.randrange(-(f.mask + 1), 2 * (f.mask + 1)) for f in writer.fields]
            packed = writer.pack(*raws)
            assert packed == _reference_pack(layout, writer.fields, raws)
            assert list(reader.read(packed)) == _reference_read(reader.fields, packed)
    with pytest.raises(TypeError):
        layout.writer(*names).pack(*range(len(names) + 1))
