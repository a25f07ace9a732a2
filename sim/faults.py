"""Fault injection: what can go wrong on a machine, made to happen on the bus.

A fault is written as a spec, from the simulator file (`[faults] inject`, specs separated by
';') or at run time (`SimMachine.faults.inject(spec, t_s)`); all times count from the simulator's start:

    TARGET.KIND[=VALUE][@START_S[+DURATION_S]]

| spec | effect on the bus |
|---|---|
| `encoder.<joint>.silent` | that encoder sends nothing (no TPDO, no heartbeat) |
| `encoder.<joint>.stuck[=ANGLE_RAD]` | its TPDO reports a frozen angle (the angle at onset, or ANGLE) and speed 0 |
| `encoder.<joint>.noisy=SIGMA_RAD` | extra Gaussian noise of SIGMA on its angle |
| `slope.silent` / `gnss.silent` / `estop.silent` / `valve_flow.silent` | that source sends nothing |
| `slope.stuck` | SSI2 keeps reporting the attitude at onset |
| `slope.noisy=SIGMA_DEG` | extra noise on pitch and roll |
| `gnss.fix=FIX` | the receiver reports FIX (`rtk-float`, `dgnss`, `gnss`, `none`) with that fix's noise; with `none` no rapid position or heading goes out and 129029 says no GNSS |
| `gnss.noisy=SIGMA_M` | extra horizontal and vertical position noise |
| `frames.lost=SHARE` | that share of the simulator's frames never reaches the bus |
| `bus.errors=SHARE` | that share of frames is garbled (a byte cut off: a wrong length the receiver must count and ignore) |
| `valve.<joint>.stuck_open[=SHARE]` | that spool is driven to SHARE (signed, default 0.5) whatever is commanded |
| `valve.<joint>.stuck_closed` | that spool stays closed whatever is commanded |
| `estop.pressed` | the e-stop receiver reports the button pressed |
| `address.<node>.never_claims` | that node (`valve_block`, `inclinometer`, `gnss`, `estop`) sends no address claim and answers no request, from the start, and sends its messages all the same |
| `address.<node>.conflict[=NAME]` | another device claims that node's address with NAME (an integer; default: the node's NAME less 1, which wins); the node defends it against a higher NAME, and against a lower one sends Cannot Claim and falls silent (the valve node Blocks its valves) |

A fault is active from START (default: at once) for DURATION (default: for good). The random
draws of frame loss and garbling come from their own generator, seeded from the simulator's
seed, so a run with faults is as reproducible as one without. Pure: no clock, no bus.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from daemon.shared.settings import FIX_NAMES, JOINT_NAMES

SILENT_SOURCES = ("slope", "gnss", "estop", "valve_flow")
# The nodes that claim addresses (the encoders are CANopen), by their [can.addresses] key.
ADDRESS_NODES = ("valve_block", "inclinometer", "gnss", "estop")

_SPEC = re.compile(r"^(?P<what>[a-z_]+(?:\.[a-z_]+)*?)(?:=(?P<value>[^@]+))?(?:@(?P<start>[0-9.eE+-]+?)(?:\+(?P<dur>[0-9.eE+-]+))?)?$")


class FaultError(ValueError):
    """A fault spec that cannot be understood."""


@dataclass(frozen=True)
class Fault:
    target: str  # "encoder", "slope", "gnss", "estop", "valve_flow", "frames", "bus", "valve"
    joint: str | None  # the joint; for an address fault, the node
    kind: str
    value: float | str | None
    start_s: float = 0.0
    duration_s: float | None = None
    spec: str = ""

    def active(self, t_s: float) -> bool:
        if t_s < self.start_s:
            return False
        return self.duration_s is None or t_s < self.start_s + self.duration_s


def _number(text: str | None, spec: str, default: float | None = None) -> float | None:
    if text is None:
        return default
    try:
        return float(text)
    except ValueError:
        raise FaultError(f"{spec!r}: {text!r} is not a number") from None


def parse_spec(spec: str) -> Fault:
    """One spec -> a `Fault` (raises FaultError saying what is wrong)."""
    text = spec.strip()
    m = _SPEC.match(text.replace(" ", ""))
    if not m:
        raise FaultError(f"{spec!r}: expected TARGET.KIND[=VALUE][@START_S[+DURATION_S]]")
    parts = m["what"].split(".")
    raw = m["value"]
    start = _number(m["start"], spec, 0.0)
    duration = _number(m["dur"], spec)
    if start < 0.0 or (duration is not None and duration <= 0.0):
        raise FaultError(f"{spec!r}: start must be >= 0 and duration > 0")
    target = parts[0]
    joint = None
    if target in ("encoder", "valve"):
        if len(parts) != 3 or parts[1] not in JOINT_NAMES:
            raise FaultError(f"{spec!r}: expected {target}.<{'|'.join(JOINT_NAMES)}>.<kind>")
        joint, kind = parts[1], parts[2]
    elif target == "address":
        if len(parts) != 3 or parts[1] not in ADDRESS_NODES:
            raise FaultError(f"{spec!r}: expected address.<{'|'.join(ADDRESS_NODES)}>.<kind>")
        joint, kind = parts[1], parts[2]
    elif len(parts) == 2:
        kind = parts[1]
    elif len(parts) == 1 and target in ("frames", "bus"):
        kind = {"frames": "lost", "bus": "errors"}[target]
    else:
        raise FaultError(f"{spec!r}: unknown fault target")
    allowed = {
        "encoder": ("silent", "stuck", "noisy"),
        "valve": ("stuck_open", "stuck_closed"),
        "slope": ("silent", "stuck", "noisy"),
        "gnss": ("silent", "fix", "noisy"),
        "estop": ("silent", "pressed"),
        "valve_flow": ("silent",),
        "frames": ("lost",),
        "bus": ("errors",),
        "address": ("never_claims", "conflict"),
    }
    if target not in allowed or kind not in allowed[target]:
        known = ", ".join(f"{t}.{k}" for t, ks in allowed.items() for k in ks)
        raise FaultError(f"{spec!r}: unknown fault (known: {known})")
    value: float | str | None
    if target == "gnss" and kind == "fix":
        if raw not in FIX_NAMES:
            raise FaultError(f"{spec!r}: gnss.fix must be one of {', '.join(FIX_NAMES)}")
        value = raw
    elif kind in ("noisy", "lost", "errors"):
        value = _number(raw, spec)
        if value is None or value < 0.0 or (kind in ("lost", "errors") and value > 1.0):
            raise FaultError(f"{spec!r}: needs a value (a share 0..1 for lost/errors, a sigma >= 0 for noisy)")
    elif kind == "stuck_open":
        value = _number(raw, spec, 0.5)
        if not -1.0 <= value <= 1.0:
            raise FaultError(f"{spec!r}: stuck_open share must lie in -1..1")
    elif kind == "stuck":
        value = _number(raw, spec)
    elif kind == "conflict":
        try:
            value = None if raw is None else int(raw, 0)
        except ValueError:
            raise FaultError(f"{spec!r}: a NAME is an integer (0x... or decimal)") from None
        if value is not None and not 0 <= value < 1 << 64:
            raise FaultError(f"{spec!r}: a NAME is 64 bits")
    else:
        if raw is not None:
            raise FaultError(f"{spec!r}: {kind} takes no value")
        value = None
    return Fault(target, joint, kind, value, start, duration, text)


def parse_specs(text: str) -> list[Fault]:
    return [parse_spec(s) for s in text.split(";") if s.strip()]


class FaultSet:
    """The faults of one run and their effect, applied by `SimMachine` as time passes."""

    def __init__(self, seed: int, faults: list[Fault] | None = None):
        self.faults: list[Fault] = list(faults or [])
        self.rng = np.random.default_rng([seed, 0xFA017])
        self.frames_lost = 0
        self.frames_garbled = 0
        self._onset: dict[str, object] = {}  # value latched when a stuck fault began

    def inject(self, spec: str | Fault, t_s: float = 0.0) -> Fault:
        """Add a fault at run time; a spec without '@' starts at `t_s`."""
        fault = spec if isinstance(spec, Fault) else parse_spec(spec)
        if isinstance(spec, str) and "@" not in spec:
            fault = Fault(fault.target, fault.joint, fault.kind, fault.value, t_s, fault.duration_s, fault.spec)
        self.faults.append(fault)
        return fault

    def clear(self) -> None:
        self.faults.clear()
        self._onset.clear()

    def active(self, t_s: float) -> list[Fault]:
        return [f for f in self.faults if f.active(t_s)]

    def find(self, t_s: float, target: str, kind: str, joint: str | None = None) -> Fault | None:
        for f in self.faults:
            if f.target == target and f.kind == kind and f.joint == joint and f.active(t_s):
                return f
        return None

    def latch(self, key: str, value_fn):
        """The value latched at a stuck fault's onset (computed once by `value_fn`)."""
        if key not in self._onset:
            self._onset[key] = value_fn()
        return self._onset[key]

    def unlatch(self, key: str) -> None:
        self._onset.pop(key, None)

    def filter_frames(self, frames: list, t_s: float) -> list:
        """Apply frame loss and bus errors to frames leaving the simulator."""
        lost = self.find(t_s, "frames", "lost")
        errors = self.find(t_s, "bus", "errors")
        if lost is None and errors is None:
            return frames
        out = []
        for frame in frames:
            if lost is not None and self.rng.random() < lost.value:
                self.frames_lost += 1
                continue
            if errors is not None and self.rng.random() < errors.value and len(frame.data) > 0:
                self.frames_garbled += 1
                frame = type(frame)(frame.arbitration_id, frame.data[:-1], frame.is_extended_id)
            out.append(frame)
        return out
