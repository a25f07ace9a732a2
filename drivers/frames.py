"""The project's CAN frame value type, J1939 identifier arithmetic and candump text.

`Frame` is what the pure codec consumes and produces; the bus shell converts it to and from
python-can messages, so nothing here imports python-can. The candump helpers read and write
the `candump -L` log line format (``(1.000000) can0 0CFE3180#7DFF3120...``) used by the
golden files, by `cantools decode` and by can-utils' `canplayer`.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

MAX_STANDARD_ID = 0x7FF
MAX_EXTENDED_ID = 0x1FFFFFFF
MAX_DATA_BYTES = 64  # CAN FD; classic frames carry at most 8


@dataclass(frozen=True, slots=True)
class Frame:
    """One CAN data frame: identifier, payload, and whether the identifier is 29-bit."""

    arbitration_id: int
    data: bytes
    is_extended_id: bool

    def __init__(self, arbitration_id: int, data: bytes, is_extended_id: bool) -> None:
        # written out, not generated with a __post_init__: every frame either way passes here
        if not 0 <= arbitration_id <= (MAX_EXTENDED_ID if is_extended_id else MAX_STANDARD_ID):
            kind = "extended" if is_extended_id else "standard"
            raise ValueError(f"{kind} CAN id 0x{arbitration_id:X} out of range")
        if type(data) is not bytes:
            data = bytes(data)
        if len(data) > MAX_DATA_BYTES:
            raise ValueError(f"CAN payload of {len(data)} bytes is too long")
        _set(self, "arbitration_id", arbitration_id)
        _set(self, "data", data)
        _set(self, "is_extended_id", is_extended_id)


_set = object.__setattr__  # the frozen dataclass's own way of setting a field


def j1939_id(priority: int, pgn: int, source_address: int) -> int:
    """29-bit identifier of a PDU2 (broadcast) J1939 / NMEA 2000 frame."""
    if not 0 <= priority <= 7:
        raise ValueError(f"priority {priority} not in 0..7")
    if not 0 <= pgn <= 0x3FFFF:
        raise ValueError(f"PGN {pgn} not in 0..0x3FFFF")
    if not 0 <= source_address <= 0xFF:
        raise ValueError(f"source address {source_address} not in 0..255")
    return (priority << 26) | (pgn << 8) | source_address


def j1939_pgn(arbitration_id: int) -> int:
    """PGN of a 29-bit identifier; for PDU1 formats (PF < 0xF0) the destination byte is cleared."""
    pgn = (arbitration_id >> 8) & 0x3FFFF
    if (pgn >> 8) & 0xFF < 0xF0:
        pgn &= 0x3FF00
    return pgn


def j1939_priority(arbitration_id: int) -> int:
    """Priority (0 highest .. 7) of a 29-bit identifier."""
    return (arbitration_id >> 26) & 0x7


def j1939_source_address(arbitration_id: int) -> int:
    """Source address (low byte) of a 29-bit identifier."""
    return arbitration_id & 0xFF


def format_candump(frame: Frame, timestamp_s: float = 0.0, channel: str = "vcan0") -> str:
    """One `candump -L` line for `frame` (extended ids as 8 hex digits, standard as 3)."""
    width = 8 if frame.is_extended_id else 3
    return f"({timestamp_s:.6f}) {channel} {frame.arbitration_id:0{width}X}#{frame.data.hex().upper()}"


_CANDUMP_LINE = re.compile(
    r"^\s*\((?P<t>\d+(?:\.\d*)?)\)\s+(?P<channel>\S+)\s+(?P<id>[0-9A-Fa-f]{3}|[0-9A-Fa-f]{8})#(?P<data>(?:[0-9A-Fa-f]{2})*)\s*$"
)


def parse_candump(line: str) -> tuple[float, str, Frame]:
    """(timestamp_s, channel, frame) from one `candump -L` line; ValueError if it is not one.

    An 8-digit identifier is extended and a 3-digit one standard, as candump writes them.
    """
    match = _CANDUMP_LINE.match(line)
    if match is None:
        raise ValueError(f"not a candump -L data frame line: {line.strip()!r}")
    ident = match["id"]
    frame = Frame(int(ident, 16), bytes.fromhex(match["data"]), len(ident) == 8)
    return float(match["t"]), match["channel"], frame


def frame_bits(is_extended_id: bool, dlc: int) -> tuple[int, int]:
    """Bits a classic CAN data frame occupies on the bus, interframe space included:
    (nominal, worst case with bit stuffing). For bus-load figures."""
    if is_extended_id:
        nominal, stuffable = 67 + 8 * dlc, 54 + 8 * dlc
    else:
        nominal, stuffable = 47 + 8 * dlc, 34 + 8 * dlc
    return nominal, nominal + (stuffable - 1) // 4
