"""Address claim (SAE J1939-81, ISO 11783-5): the 64-bit NAME, its frames, and the claim of
one node and the bus's table of claims, as state machines of frames and times.

A node claims its source address with Address Claimed (PGN 60928, 0xEE00: PDU1, priority 6,
to the global address 0xFF) carrying its NAME in the 8 data bytes, least significant byte
first. A Request (PGN 59904, 0xEA00) whose 3 data bytes name PGN 60928 asks the nodes it is
addressed to (the global address: every node) to claim again. Two NAMEs claiming one address
contend: the numerically lower NAME wins and claims again; the loser claims another address
when its NAME says it is arbitrary address capable, else it sends Cannot Claim (Address
Claimed from the null address 0xFE). A node sends nothing but these until `CLAIM_WAIT_S`
(250 ms) after its claim has gone out uncontested (ISO 11783-5 4.5.2 d), as the Linux
kernel's j1939 stack also waits; docs/can-bus.md gives the sources of every byte.

`Claimer` is one node's own claim (the controller's, each simulated node's); `AddressTable`
what the claims heard on the bus say of every address. Pure: frames and times in, frames out;
nothing reads a clock or touches a bus.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from .frames import Frame

PGN_ADDRESS_CLAIMED = 0xEE00  # 60928
PGN_REQUEST = 0xEA00  # 59904
PRIORITY = 6
GLOBAL_ADDRESS = 0xFF
NULL_ADDRESS = 0xFE  # the source address of Cannot Claim
# ISO 11783-5 and SAE J1939-81 give the self-configurable (arbitrary) addresses as 128-247.
ARBITRARY_ADDRESSES = range(128, 248)
CLAIM_WAIT_S = 0.250

# (field, width in bits), from bit 0 (the least significant bit of data byte 0) up; bit 48 is
# reserved and sent as 0.
_FIELDS = (
    ("identity_number", 21),
    ("manufacturer_code", 11),
    ("ecu_instance", 3),
    ("function_instance", 5),
    ("function", 8),
    ("reserved", 1),
    ("vehicle_system", 7),
    ("vehicle_system_instance", 4),
    ("industry_group", 3),
    ("arbitrary_address_capable", 1),
)


@dataclass(frozen=True, slots=True)
class Name:
    """A J1939 / ISO 11783 NAME, by its fields; `value` is the 64-bit number that contends."""

    identity_number: int = 0
    manufacturer_code: int = 0
    ecu_instance: int = 0
    function_instance: int = 0
    function: int = 0
    vehicle_system: int = 0
    vehicle_system_instance: int = 0
    industry_group: int = 0
    arbitrary_address_capable: bool = False

    def __post_init__(self) -> None:
        for field, bits in _FIELDS:
            if field == "reserved":
                continue
            value = int(getattr(self, field))
            if not 0 <= value < 1 << bits:
                raise ValueError(f"NAME {field} = {value} does not fit in {bits} bits")

    @property
    def value(self) -> int:
        out, shift = 0, 0
        for field, bits in _FIELDS:
            if field != "reserved":
                out |= int(getattr(self, field)) << shift
            shift += bits
        return out

    def data(self) -> bytes:
        """The 8 data bytes of Address Claimed: the NAME, least significant byte first."""
        return self.value.to_bytes(8, "little")

    @classmethod
    def from_value(cls, value: int) -> Name:
        fields, shift = {}, 0
        for field, bits in _FIELDS:
            if field != "reserved":
                fields[field] = (value >> shift) & ((1 << bits) - 1)
            shift += bits
        fields["arbitrary_address_capable"] = bool(fields["arbitrary_address_capable"])
        return cls(**fields)


def _pdu1_id(pgn: int, destination: int, source: int) -> int:
    return (PRIORITY << 26) | ((pgn & 0x3FF00) << 8) | (destination << 8) | source


def claim_frame(name_value: int, source_address: int) -> Frame:
    """Address Claimed of the NAME `name_value` for `source_address` (NULL_ADDRESS: Cannot Claim)."""
    return Frame(_pdu1_id(PGN_ADDRESS_CLAIMED, GLOBAL_ADDRESS, source_address), name_value.to_bytes(8, "little"), True)


def request_frame(source_address: int, destination: int = GLOBAL_ADDRESS) -> Frame:
    """A Request for Address Claimed, from `source_address` to `destination`."""
    return Frame(_pdu1_id(PGN_REQUEST, destination, source_address), PGN_ADDRESS_CLAIMED.to_bytes(3, "little"), True)


@dataclass(frozen=True, slots=True)
class Claim:
    """An Address Claimed heard: `source_address` NULL_ADDRESS is a Cannot Claim."""

    source_address: int
    name_value: int


@dataclass(frozen=True, slots=True)
class ClaimRequest:
    """A Request for Address Claimed heard, from `source_address` to `destination`."""

    source_address: int
    destination: int


def parse(frame: Frame) -> Claim | ClaimRequest | None:
    """The address-claim message `frame` is, or None (another message, or one of the wrong
    length: a Request of another PGN included)."""
    if not frame.is_extended_id:
        return None
    ident = frame.arbitration_id
    pf = (ident >> 16) & 0x3FF  # data page and PDU format
    if pf == PGN_ADDRESS_CLAIMED >> 8:
        if len(frame.data) != 8:
            return None
        return Claim(ident & 0xFF, int.from_bytes(frame.data, "little"))
    if pf == PGN_REQUEST >> 8:
        if len(frame.data) != 3 or int.from_bytes(frame.data, "little") != PGN_ADDRESS_CLAIMED:
            return None
        return ClaimRequest(ident & 0xFF, (ident >> 8) & 0xFF)
    return None


class ClaimStatus(enum.Enum):
    UNCLAIMED = "unclaimed"  # no claim heard for the address
    CLAIMED = "claimed"  # the address's first claimant holds it
    LOST = "lost"  # another NAME holds it, or its first claimant cannot claim


class AddressTable:
    """Who holds each address, by the claims heard: a claim for an address held by a lower
    NAME loses (its sender claims another or cannot claim) and changes nothing; any other
    takes the address and leaves the NAME's former one. Cannot Claim frees the NAME's address.
    Each address's first claimant is remembered, so that its loss can be told."""

    def __init__(self) -> None:
        self.holders: dict[int, int] = {}  # address -> NAME value
        self.first: dict[int, int] = {}  # address -> the first NAME that held it
        self.cannot_claim: set[int] = set()  # NAMEs heard in Cannot Claim

    def on_claim(self, claim: Claim) -> None:
        name, address = claim.name_value, claim.source_address
        if address == NULL_ADDRESS:
            self.cannot_claim.add(name)
            self._forget(name)
            return
        held = self.holders.get(address)
        if held is not None and held != name and held < name:
            return
        self._forget(name)
        self.holders[address] = name
        self.first.setdefault(address, name)
        self.cannot_claim.discard(name)

    def _forget(self, name: int) -> None:
        for address in [a for a, n in self.holders.items() if n == name]:
            del self.holders[address]

    def status(self, address: int) -> ClaimStatus:
        first = self.first.get(address)
        if first is None:
            return ClaimStatus.UNCLAIMED
        return ClaimStatus.CLAIMED if self.holders.get(address) == first else ClaimStatus.LOST

    def describe(self, address: int) -> str:
        """What became of `address`, one phrase: who holds it, or that it cannot claim."""
        first, held = self.first.get(address), self.holders.get(address)
        if first is None:
            return "no address claim heard"
        if held == first:
            return f"claimed by NAME {first:016X}"
        if held is not None:
            return f"NAME {held:016X} took it from NAME {first:016X}"
        if first in self.cannot_claim:
            return f"NAME {first:016X} cannot claim it"
        return f"NAME {first:016X} left it"


class Claimer:
    """One node's claim of its address: `start` sends the claim; `on_message` answers requests
    and contention; `ready(t)` says whether the node may send its other messages (its claim
    uncontested for CLAIM_WAIT_S). `address` is None while it has none (Cannot Claim sent)."""

    def __init__(self, name: Name, preferred_address: int):
        if not 0 <= preferred_address < NULL_ADDRESS:
            raise ValueError(f"preferred address {preferred_address} not in 0..253")
        self.name = name
        self.name_value = name.value
        self.preferred_address = preferred_address
        self.address: int | None = None
        self.t_claim_s: float | None = None
        self.table = AddressTable()  # what the node has heard of the others
        self.started = False

    def start(self, t_s: float) -> list[Frame]:
        """The claim of the preferred address at `t_s`."""
        self.started = True
        return self._claim(self.preferred_address, t_s)

    def _claim(self, address: int, t_s: float) -> list[Frame]:
        self.address, self.t_claim_s = address, t_s
        return [claim_frame(self.name_value, address)]

    def ready(self, t_s: float) -> bool:
        return self.address is not None and self.t_claim_s is not None and t_s - self.t_claim_s >= CLAIM_WAIT_S - 1e-9

    def frame(self) -> Frame:
        """What the node answers a request with: its claim, or Cannot Claim without an address."""
        return claim_frame(self.name_value, NULL_ADDRESS if self.address is None else self.address)

    def on_message(self, message: Claim | ClaimRequest, t_s: float) -> list[Frame]:
        """The frames the node sends in answer to `message` (from `parse`), heard at `t_s`."""
        if isinstance(message, ClaimRequest):
            if not self.started or message.destination not in (GLOBAL_ADDRESS, self.address):
                return []
            return [self.frame()]
        if message.name_value == self.name_value:
            return []  # its own claim, heard back
        self.table.on_claim(message)
        if self.address is None or message.source_address != self.address:
            return []
        if self.name_value < message.name_value:
            return [self.frame()]  # defended: the other NAME loses
        if self.name.arbitrary_address_capable:
            taken = set(self.table.holders)
            for address in ARBITRARY_ADDRESSES:
                if address not in taken and address != self.address:
                    return self._claim(address, t_s)
        self.address = None
        return [self.frame()]
