"""The CAN database: `config/backhoe.dbc` loaded, and its messages compiled for the codec.

`load_dbc(path)` and `load_dbc_string(text)` parse a DBC with cantools (strict) and raise
`DbcError` with one line naming the file on any fault. `Layout(message)` compiles one DBC
message (start bit, length, signedness, scale, offset, valid range, unit of every signal; its
period, `GenMsgCycleTime`) into `Field`s that a `Reader` unpacks from and a `Writer` packs into
a payload with shifts and masks, building no per-frame dictionaries. A message the compiled
form cannot honour (multiplexed, Motorola byte order, float signals) raises `DbcError`.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

import cantools
from cantools.database.can import Database, Message

from .errors import DbcError

DEFAULT_DBC_PATH = Path(__file__).resolve().parent.parent / "config" / "backhoe.dbc"


def _one_line(exc: BaseException) -> str:
    # cantools wraps the DBC parser's message in 'DBC: "..."'; the inner one is the news.
    inner = getattr(exc, "e_dbc", None)
    text = str(inner if inner is not None else exc)
    return re.sub(r"\s+", " ", text).strip() or type(exc).__name__


_LOAD_ERRORS = (cantools.database.errors.Error, cantools.errors.Error, OSError, UnicodeDecodeError, ValueError)


def load_dbc(path: str | Path | None = None) -> Database:
    """The CAN database from `path` (default: the shipped config/backhoe.dbc); DbcError if bad."""
    path = DEFAULT_DBC_PATH if path is None else Path(path)
    try:
        db = cantools.database.load_file(str(path), database_format="dbc", strict=True)
    except _LOAD_ERRORS as exc:
        raise DbcError(f"{path}: {_one_line(exc)}") from exc
    if not isinstance(db, Database):
        raise DbcError(f"{path}: not a CAN database")
    return db


def load_dbc_string(text: str, name: str = "<string>") -> Database:
    """The CAN database parsed from DBC `text`; DbcError naming `name` if bad."""
    try:
        db = cantools.database.load_string(text, database_format="dbc", strict=True)
    except _LOAD_ERRORS as exc:
        raise DbcError(f"{name}: {_one_line(exc)}") from exc
    if not isinstance(db, Database):
        raise DbcError(f"{name}: not a CAN database")
    return db


# --------------------------------------------------------------------------- compiled layouts


@dataclass(frozen=True, slots=True)
class Field:
    """One signal of a message, compiled for shift-and-mask access to the payload integer."""

    message: str
    name: str
    shift: int
    mask: int
    sign_bit: int  # 0 for unsigned signals
    scale: float
    divisor: float  # 1 / scale, rounded: raw / 1e7 is exact where raw * 1e-7 is not
    offset: float
    raw_min: int
    raw_max: int

    @property
    def not_available(self) -> int:
        """J1939 / NMEA 2000 "not available" raw value: all ones, or the largest positive."""
        return self.sign_bit - 1 if self.sign_bit else self.mask

    def to_raw(self, value: float) -> int:
        """Raw value for physical `value` in the DBC unit; ValueError outside the DBC range."""
        if not math.isfinite(value):
            raise ValueError(f"{self.message}.{self.name}: {value} is not a finite number")
        raw = round((value - self.offset) * self.divisor)
        if not self.raw_min <= raw <= self.raw_max:
            lo = self.raw_min / self.divisor + self.offset
            hi = self.raw_max / self.divisor + self.offset
            raise ValueError(f"{self.message}.{self.name}: {value} not in [{lo}, {hi}]")
        return raw


class Layout:
    """A DBC message compiled for fast packing and unpacking (Intel byte order only)."""

    def __init__(self, message: Message, *, is_extended: bool | None = None) -> None:
        self.name = message.name
        self.frame_id = message.frame_id
        self.length = message.length
        self.is_extended = message.is_extended_frame
        # GenMsgCycleTime in ms; 0 or none: sent on demand. Divided, not multiplied by 1e-3,
        # so that 10 ms is the float 0.01.
        self.period_s = message.cycle_time / 1000 if message.cycle_time else None
        if is_extended is not None and message.is_extended_frame != is_extended:
            kind = "29-bit" if is_extended else "11-bit"
            raise DbcError(f"DBC message {self.name} must be a {kind} frame")
        if message.is_multiplexed():
            raise DbcError(f"DBC message {self.name}: multiplexing is not supported")
        self.fields: dict[str, Field] = {}
        self.units: dict[str, str] = {}
        for signal in message.signals:
            if signal.byte_order != "little_endian":
                raise DbcError(f"DBC message {self.name}.{signal.name}: byte order must be Intel (little-endian)")
            if signal.is_float:
                raise DbcError(f"DBC message {self.name}.{signal.name}: float signals are not supported")
            if signal.start + signal.length > 8 * self.length:
                raise DbcError(f"DBC message {self.name}.{signal.name}: does not fit in {self.length} bytes")
            mask = (1 << signal.length) - 1
            sign_bit = 1 << (signal.length - 1) if signal.is_signed else 0
            lowest = -sign_bit if signal.is_signed else 0
            highest = sign_bit - 1 if signal.is_signed else mask
            scale = float(signal.scale)
            offset = float(signal.offset)
            raw_min, raw_max = lowest, highest
            # The DBC range is the valid range; raw values past it are error / not-available codes.
            if signal.minimum is not None:
                raw_min = max(lowest, math.ceil((signal.minimum - offset) / scale - 1e-6))
            if signal.maximum is not None:
                raw_max = min(highest, math.floor((signal.maximum - offset) / scale + 1e-6))
            divisor = float(f"{1.0 / scale:.12g}")
            self.fields[signal.name] = Field(
                self.name, signal.name, signal.start, mask, sign_bit, scale, divisor, offset, raw_min, raw_max
            )
            self.units[signal.name] = signal.unit or ""

    def field(self, name: str, unit: str = "") -> Field:
        """The compiled signal `name`; DbcError if missing or not in the `unit` the codec uses."""
        found = self.fields.get(name)
        if found is None:
            raise DbcError(f"DBC message {self.name} has no signal {name}")
        if self.units[name] != unit:
            raise DbcError(f"DBC message {self.name}.{name}: unit must be {unit!r}, is {self.units[name]!r}")
        return found

    def reader(self, *names: tuple[str, str]) -> Reader:
        """A reader of the signals (name, unit), in that order."""
        return Reader(tuple(self.field(n, u) for n, u in names))

    def writer(self, *names: tuple[str, str]) -> Writer:
        """A writer of the signals (name, unit); every other bit is sent as 1."""
        return Writer(self, tuple(self.field(n, u) for n, u in names))


class Reader:
    """Unpacks the raw values of some signals of a message, in a fixed order.

    `read` is compiled once per reader (`compile_function`): one expression of shifts and masks over
    the payload integer per signal, signed ones sign-extended, with no loop at run time."""

    __slots__ = ("fields", "_spec", "read")

    def __init__(self, fields: tuple[Field, ...]) -> None:
        self.fields = fields
        self._spec = tuple((f.shift, f.mask, f.sign_bit) for f in fields)
        terms = []
        for shift, mask, sign_bit in self._spec:
            term = f"(word >> {shift}) & {mask}"
            terms.append(f"((({term}) ^ {sign_bit}) - {sign_bit})" if sign_bit else f"({term})")
        body = ", ".join(terms)
        self.read = compile_function(
            "read", "data", f"word = _from_bytes(data, 'little')\n    return ({body},)",
            "Raw values of the reader's signals from `data`, in order.", {"_from_bytes": int.from_bytes},
        )


class Writer:
    """Packs the raw values of some signals of a message, in a fixed order, into a payload.

    `pack(*raws)` is compiled once per writer (`compile_function`): the other bits' ones and each
    raw value masked and shifted into place, in one expression; it takes exactly one raw
    value a signal (TypeError otherwise, as any function called with too few or too many)."""

    __slots__ = ("fields", "_spec", "_fill", "_length", "pack")

    def __init__(self, layout: Layout, fields: tuple[Field, ...]) -> None:
        self.fields = fields
        self._spec = tuple((f.shift, f.mask) for f in fields)
        self._length = layout.length
        fill = (1 << (8 * layout.length)) - 1
        for f in fields:
            fill &= ~(f.mask << f.shift)
        self._fill = fill
        names = [f"r{i}" for i in range(len(fields))]
        word = " | ".join([str(fill)] + [f"(({n} & {mask}) << {shift})" for n, (shift, mask) in zip(names, self._spec)])
        self.pack = compile_function(
            "pack", ", ".join(names), f"return ({word}).to_bytes({layout.length}, 'little')",
            "Payload holding the raw values for the writer's signals, in order, and 1 in all other bits.", {},
        )


def compile_function(name: str, args: str, body: str, doc: str, namespace: dict):
    """The function `name(args)` with `body` (its lines after the first indented by four),
    made from source once, with `namespace` for its globals: the codec's hot paths with their
    layouts' shifts, masks, lengths and field names written into them. Only integers and
    Python identifiers from the DBC's compiled layouts and the readings' own fields ever fill
    in the source."""
    scope = dict(namespace)
    exec(f"def {name}({args}):\n    {body}\n", scope)  # noqa: S102 - integers and identifiers only, as the docstring says
    function = scope[name]
    function.__doc__ = doc
    return function
