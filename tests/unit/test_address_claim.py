"""Address claim (drivers.address_claim): the NAME's bytes against the standard's field layout
written out by hand, contention by NAME, requests answered, the controller's and the simulated
nodes' claims at start against the golden capture, and the controller's refusal to command a
valve node that has not claimed."""

from __future__ import annotations

from pathlib import Path

import pytest

from daemon.loop import Controller, HoldStill
from daemon.shared.settings import load_file, load_site_file
from drivers.address_claim import (
    CLAIM_WAIT_S,
    NULL_ADDRESS,
    AddressTable,
    Claim,
    Claimer,
    ClaimRequest,
    ClaimStatus,
    Name,
    claim_frame,
    parse,
    request_frame,
)
from drivers.frames import Frame, format_candump, j1939_priority, parse_candump
from drivers.machine import codec_for
from drivers.readings import ControllerHeartbeat, ValveCommandReading
from sim.machine import SimMachine
from sim.settings import load_file as load_sim_file

GOLDEN = Path(__file__).resolve().parent / "golden"
SETTINGS = load_file()
SIM = load_sim_file()


def standard_name_fields(data: bytes) -> dict[str, int]:
    """The NAME's fields from Address Claimed's 8 bytes, by the byte layout of SAE J1939-81 as
    Open-SAE-J1939 (SAE_J1939_Read_Address_Not_Claimed) and the Linux kernel's
    include/uapi/linux/can/j1939.h give it: written out here, not taken from the encoder."""
    return {
        "identity_number": data[0] | data[1] << 8 | (data[2] & 0x1F) << 16,
        "manufacturer_code": data[2] >> 5 | data[3] << 3,
        "ecu_instance": data[4] & 0x07,
        "function_instance": data[4] >> 3,
        "function": data[5],
        "reserved": data[6] & 0x01,
        "vehicle_system": data[6] >> 1,
        "vehicle_system_instance": data[7] & 0x0F,
        "industry_group": (data[7] >> 4) & 0x07,
        "arbitrary_address_capable": data[7] >> 7,
    }


def test_a_name_with_every_field_set_has_the_bytes_worked_out_by_hand():
    name = Name(identity_number=0x12345, manufacturer_code=0x5A3, ecu_instance=5, function_instance=0x13, function=0xA7,
                vehicle_system=0x55, vehicle_system_instance=0xC, industry_group=6, arbitrary_address_capable=True)
    # byte 2: identity bits 16-20 (0x01) and the code's low 3 bits (3 << 5); byte 3: its high 8
    # (0x5A3 >> 3 = 0xB4); byte 4: ECU instance 5 and function instance 0x13 << 3; byte 6: the
    # vehicle system << 1 over the reserved bit; byte 7: 0xC | 6 << 4 | 1 << 7
    assert name.data() == bytes.fromhex("452361B49DA7AAEC")
    assert standard_name_fields(name.data()) == {
        "identity_number": 0x12345, "manufacturer_code": 0x5A3, "ecu_instance": 5, "function_instance": 0x13,
        "function": 0xA7, "reserved": 0, "vehicle_system": 0x55, "vehicle_system_instance": 0xC, "industry_group": 6,
        "arbitrary_address_capable": 1,
    }
    assert Name.from_value(name.value) == name
    with pytest.raises(ValueError, match="identity_number"):
        Name(identity_number=1 << 21)


def test_the_frames_have_the_standard_identifiers():
    claim = claim_frame(0x3000800000000080, 0x80)
    assert format_candump(claim) == "(0.000000) vcan0 18EEFF80#8000000000800030"
    assert j1939_priority(claim.arbitration_id) == 6
    assert format_candump(claim_frame(0x3000800000000080, NULL_ADDRESS)) == "(0.000000) vcan0 18EEFFFE#8000000000800030"
    assert format_candump(request_frame(0x80)) == "(0.000000) vcan0 18EAFF80#00EE00"
    assert format_candump(request_frame(0x80, 0x90)) == "(0.000000) vcan0 18EA9080#00EE00"
    assert parse(request_frame(0x80, 0x90)) == ClaimRequest(0x80, 0x90)
    # a request for another PGN (65262, engine temperature), and a claim of the wrong length, are not taken
    assert parse(Frame(0x18EAFF80, bytes.fromhex("EEFE00"), True)) is None
    assert parse(Frame(0x18EEFF80, bytes(7), True)) is None
    assert parse(Frame(0x0CFE3180, bytes(8), True)) is None


def _claimer(identity: int, address: int = 0x90, arbitrary: bool = False) -> Claimer:
    return Claimer(Name(identity_number=identity, function=129, industry_group=3, arbitrary_address_capable=arbitrary), address)


def test_contention_the_lower_name_keeps_the_address_and_the_higher_cannot_claim():
    low, high = _claimer(0x10), _claimer(0x20)
    assert low.name_value < high.name_value
    (claim_low,) = low.start(0.0)
    (claim_high,) = high.start(0.0)
    # each hears the other's claim of 0x90
    assert high.on_message(parse(claim_low), 0.001) == [claim_frame(high.name_value, NULL_ADDRESS)]
    assert low.on_message(parse(claim_high), 0.001) == [claim_frame(low.name_value, 0x90)]  # defended
    assert (low.address, high.address) == (0x90, None)
    assert low.ready(CLAIM_WAIT_S) and not high.ready(CLAIM_WAIT_S)
    # a request answered with the claim, or with Cannot Claim by the node without an address
    assert high.on_message(ClaimRequest(0x80, 0xFF), 1.0) == [claim_frame(high.name_value, NULL_ADDRESS)]
    assert low.on_message(ClaimRequest(0x80, 0x90), 1.0) == [claim_frame(low.name_value, 0x90)]
    assert low.on_message(ClaimRequest(0x80, 0x91), 1.0) == []  # addressed to another node


def test_an_arbitrary_address_capable_loser_claims_a_free_address_and_waits_again():
    other = _claimer(0x10, 0x80)
    mover = _claimer(0x20, 0x80, arbitrary=True)
    mover.start(0.0)
    assert mover.on_message(Claim(0x81, 0x99), 0.05) == []  # 129 taken by a third node
    (moved,) = mover.on_message(Claim(0x80, other.name_value), 0.1)  # 128 by a lower NAME
    assert moved == claim_frame(mover.name_value, 0x82)
    assert mover.address == 0x82 and not mover.ready(0.1 + CLAIM_WAIT_S - 0.001) and mover.ready(0.1 + CLAIM_WAIT_S)


def test_the_address_table_resolves_contention_by_name_and_tells_a_lost_address():
    table = AddressTable()
    assert table.status(0x90) is ClaimStatus.UNCLAIMED
    table.on_claim(Claim(0x90, 0x30))
    table.on_claim(Claim(0x90, 0x31))  # a higher NAME's claim loses: nothing changes
    assert table.status(0x90) is ClaimStatus.CLAIMED and table.holders[0x90] == 0x30
    table.on_claim(Claim(0x90, 0x2F))  # a lower NAME takes it
    assert table.status(0x90) is ClaimStatus.LOST
    assert table.describe(0x90) == "NAME 000000000000002F took it from NAME 0000000000000030"
    table = AddressTable()
    table.on_claim(Claim(0x90, 0x30))
    table.on_claim(Claim(NULL_ADDRESS, 0x30))
    assert table.status(0x90) is ClaimStatus.LOST and "cannot claim" in table.describe(0x90)


def _start(inject: str = "", duration_s: float = 0.5):
    """Controller and simulator from power-on, frames passed at every millisecond and the
    controller ticked every 10 ms; every frame on the bus with its time."""
    import dataclasses

    sim_settings = dataclasses.replace(SIM, faults=dataclasses.replace(SIM.faults, inject=inject))
    sim = SimMachine(SETTINGS, sim_settings, codec_for(SETTINGS), load_site_file())
    ctl = Controller(SETTINGS, codec_for(SETTINGS), HoldStill())
    bus: list[tuple[float, Frame]] = []
    for f in ctl.startup_frames(0.0):
        bus.append((0.0, f))
        sim.receive(f, 0.0)
    for f in sim.take_frames():  # the nodes' claims at power-on, and their answers to the request
        bus.append((0.0, f))
        ctl.on_frame(f, 0.0)
    for k in range(1, int(round(duration_s / 0.001)) + 1):
        t = k * 0.001
        sim.advance_to(t)
        for f in sim.take_frames():
            bus.append((t, f))
            ctl.on_frame(f, t)
        if k % 10 == 0:
            for f in ctl.tick(t):
                bus.append((t, f))
                sim.receive(f, t)
    return ctl, sim, bus


def test_the_claims_at_start_are_the_golden_capture_and_nothing_else_goes_first():
    ctl, sim, bus = _start()
    claims = [format_candump(f, t) for t, f in bus if parse(f) is not None]
    golden = (GOLDEN / "address_claim_startup.log").read_text().splitlines()
    assert claims == golden
    expected = {  # by address, from each NAME's fields in machine.toml and sim.toml, by hand
        0x80: {"identity_number": 0x80, "function": 128, "vehicle_system": 0, "industry_group": 3},
        0x90: {"identity_number": 0x90, "function": 129, "vehicle_system": 0, "industry_group": 3},
        0xE2: {"identity_number": 0xE2, "function": 131, "vehicle_system": 0, "industry_group": 3},
        0x1C: {"identity_number": 0x1C, "function": 145, "vehicle_system": 60, "industry_group": 4},
        0xE0: {"identity_number": 0xE0, "function": 132, "vehicle_system": 0, "industry_group": 3},
    }
    for line in golden:
        _, _, frame = parse_candump(line)
        if (frame.arbitration_id >> 16) & 0xFF == 0xEA:
            assert frame.data == bytes.fromhex("00EE00")  # the PGN asked for, 60928, low byte first
            continue
        assert frame.arbitration_id >> 8 == 0x18EEFF  # priority 6, PGN 60928, to the global address
        fields = standard_name_fields(frame.data)
        want = expected[frame.arbitration_id & 0xFF]
        assert {k: fields[k] for k in want} == want
        assert fields["manufacturer_code"] == fields["ecu_instance"] == fields["arbitrary_address_capable"] == 0
    # every other J1939 frame of a claiming node, the controller's included, comes 250 ms after its claim or later
    first_claim = {}
    for t, f in bus:
        if not f.is_extended_id:
            continue
        sa = f.arbitration_id & 0xFF
        if parse(f) is not None:
            first_claim.setdefault(sa, t)
        else:
            assert t >= first_claim[sa] + CLAIM_WAIT_S - 1e-9, format_candump(f, t)
    assert any(f.arbitration_id & 0xFF == 0x80 and parse(f) is None for _, f in bus)  # the controller did go on


def test_a_valve_node_that_never_claims_gets_no_valve_command():
    ctl, sim, bus = _start("address.valve_block.never_claims", duration_s=1.0)
    assert not any(parse(f) is not None and f.arbitration_id & 0xFF == 0x90 for _, f in bus)
    assert sim.commands_received == 0
    decoder = codec_for(SETTINGS)
    assert not any(isinstance(decoder.decode(f, t), ValveCommandReading) for t, f in bus)
    assert any(isinstance(decoder.decode(f, t), ControllerHeartbeat) for t, f in bus)  # the controller speaks all the same
    assert "VALVE_NOT_CLAIMED: valve node 0x90: no address claim heard; no valve command goes to it" in ctl.last.faults
    # with the claim, the same run commands the valves (Block, the machine being INACTIVE)
    ctl, sim, _ = _start(duration_s=1.0)
    assert sim.commands_received > 0 and not any("CLAIM" in f for f in ctl.last.faults)


def test_a_name_out_of_its_fields_bits_is_reported_field_by_field_at_once():
    from daemon.shared.errors import ConfigError
    from daemon.shared.settings import DEFAULT_MACHINE_FILE, load_string
    from sim.settings import DEFAULT_SIM_FILE
    from sim.settings import load_string as load_sim_string

    text = DEFAULT_MACHINE_FILE.read_text()
    with pytest.raises(ConfigError) as err:
        load_string(text, "m.toml", ["can.name.identity_number=0x200000", "can.name.industry_group=8", "can.name.colour=1"])
    lines = str(err.value).splitlines()
    assert any("[can.name] identity_number: must be <= 2.09715e+06, got 2097152" in line for line in lines), lines
    assert any("[can.name] industry_group: must be <= 7" in line for line in lines), lines
    assert any("[can.name] colour: unknown key" in line for line in lines), lines
    with pytest.raises(ConfigError, match=r"\[names.gnss\] function: must be <= 255"):
        load_sim_string(DEFAULT_SIM_FILE.read_text(), "s.toml", ["names.gnss.function=256"])


def test_the_controller_that_loses_its_address_sends_cannot_claim_and_nothing_else():
    ctl, sim, bus = _start(duration_s=0.5)
    assert any(isinstance(codec_for(SETTINGS).decode(f, t), ValveCommandReading) for t, f in bus if t > 0.4)
    lower = ctl.claimer.name_value - 1
    ctl.on_frame(claim_frame(lower, 0x80), 0.5)
    assert ctl.claimer.address is None
    frames = ctl.tick(0.51)
    assert frames == [claim_frame(ctl.claimer.name_value, NULL_ADDRESS)]
    assert [f for f in ctl.tick(0.52) if f.is_extended_id] == []
    assert any(line.startswith("ADDRESS_NOT_CLAIMED: controller: cannot claim an address") for line in ctl.last.faults), ctl.last.faults
    # a request is answered with Cannot Claim
    ctl.on_frame(request_frame(0x90), 0.525)
    assert ctl.tick(0.53) == [claim_frame(ctl.claimer.name_value, NULL_ADDRESS)]
