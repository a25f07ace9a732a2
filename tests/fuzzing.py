"""A deterministic generator of malformed and borderline operator requests (issue 23): for the
schema's unit tests, the fuzz test of the operator interface and the bench's longer run.

Every payload it yields is one `daemon.operator.schema` refuses: a command's with
`parse_request(verb, payload, limits, operator_id=FUZZ_OPERATOR)`, a query's with
`parse_query(name, payload)`, each raising `CommandError` (E_INVALID, E_VERSION or
E_TOO_LARGE) and nothing else; none is valid, so a daemon that accepts one has a bug. A payload
starts from a valid request of its verb (`VALID_ARGS`, made from the figures' bounds the schema
declares, `FIELDS`) or query, and takes one fault (`FAULTS`): malformed text or encoding, a
wrong size, depth, number, key, type, range or operator. Now and then a payload below the size
limit is padded with spaces to exactly MAX_PAYLOAD_BYTES, the borderline size. Only
`random.Random(seed)` chooses, so a seed gives the same payloads on every run.
"""

from __future__ import annotations

import copy
import json
import math
import random
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

from daemon.cycle.job import JobRequest
from daemon.operator import schema
from daemon.shared.geometry.truck import TruckSpec
from daemon.shared.settings_schema import closed_range

FUZZ_OPERATOR = "fuzz"  # the operator of the key the fuzzed commands are sent on


@dataclass(frozen=True)
class Field:
    """What a request's key holds, as the schema checks it: kind "number" (in [lo, hi]),
    "flag", "choice", "id", "reason", "text" (1 to `hi` characters, none a control character) or "object" (of `keys`, those in `required` needed, those
    in `null_ok` absent when null)."""

    kind: str
    lo: float = 0.0
    hi: float = 0.0
    choices: tuple[str, ...] = ()
    keys: dict[str, "Field"] = field(default_factory=dict)
    required: tuple[str, ...] = ()
    null_ok: tuple[str, ...] = ()


def _number(lo: float, hi: float) -> Field:
    return Field("number", lo, hi)


def _field_range(cls: type, name: str) -> Field:
    lo, hi, _ = closed_range(cls, name)
    return _number(lo, hi)


def _point(h_required: bool) -> Field:
    xy = _number(-schema.SITE_XY_LIMIT_M, schema.SITE_XY_LIMIT_M)
    keys = {"x_m": xy, "y_m": xy, "h_m": _number(schema.SITE_H_MIN_M, schema.SITE_H_MAX_M)}
    if h_required:
        return Field("object", keys=keys, required=("x_m", "y_m", "h_m"))
    return Field("object", keys=keys, required=("x_m", "y_m"), null_ok=("h_m",))  # h_m absent: on the present terrain


_DEPTH = _number(schema.DEPTH_MIN_M, schema.DEPTH_MAX_M)  # and no deeper than the machine digs
_AUTO_DEPTH = {"auto_depth": Field("flag"), "depth_min_m": _DEPTH, "depth_max_m": _DEPTH}
_BED = Field("object", keys={key: _field_range(TruckSpec, name) for key, name in schema.BED_FIELDS.items()},
             required=tuple(k for k in schema.BED_FIELDS if k not in schema.BED_OPTIONAL))

# Each verb's arguments (schema.ARG_KEYS) and their required ones.
FIELDS: dict[str, Field] = {verb: Field("object") for verb in schema.VERBS}
FIELDS.update({
    "enable": Field("object", keys={"takeover": Field("flag"), "lease_ms": _number(1, schema.MAX_OPERATOR_LEASE_MS),
                                    "session": Field("id")}),
    "select_pattern": Field("object", keys={
        "mode": Field("choice", choices=schema.MODES), "start": _point(h_required=False), "depth_m": _DEPTH,
        "soil": Field("choice", choices=schema.SOIL_CLASSES), "tip_angle_rad": _field_range(JobRequest, "tip_angle_rad"),
        "advance": Field("flag"), "extent_m": _field_range(JobRequest, "extent_m"), **_AUTO_DEPTH}, required=("mode", "start")),
    "set_depth": Field("object", keys={"depth_m": _DEPTH, **_AUTO_DEPTH}, required=("depth_m",)),
    "set_truck": Field("object", keys={"position": _point(h_required=True), "heading_rad": _field_range(TruckSpec, "heading_rad"),
                                       "bed": _BED}, required=("position", "heading_rad", "bed")),
    "set_unload_speed": Field("object", keys={"speed_pct": _number(schema.UNLOAD_SPEED_MIN_PCT, schema.UNLOAD_SPEED_MAX_PCT)},
                              required=("speed_pct",)),
    "load_survey": Field("object", keys={"file": Field("text", hi=schema.SURVEY_FILE_MAX_CHARS),
                                         "name": Field("text", hi=schema.SURVEY_NAME_MAX_CHARS),
                                         "las_axes": Field("choice", choices=schema.LAS_AXES)}, required=("file",)),
    "finish": Field("object", keys={"confirm": Field("flag")}),
    "estop": Field("object", keys={"reason": Field("reason")}),
})


def _valid(spec: Field) -> Any:
    """A value the schema takes for `spec`: a number at the middle of its range."""
    if spec.kind == "number":
        return (spec.lo + spec.hi) / 2
    if spec.kind == "flag":
        return False
    if spec.kind == "choice":
        return spec.choices[-1]
    if spec.kind == "id":
        return "0f3a9c5e"
    if spec.kind == "reason":
        return "fuzz"
    if spec.kind == "text":
        return "fuzz.las"
    return {key: _valid(sub) for key, sub in spec.keys.items()}


VALID_ARGS: dict[str, dict[str, Any]] = {verb: _valid(spec) for verb, spec in FIELDS.items()}
VALID_QUERY_PARAMS: dict[str, dict[str, Any]] = {
    "config": {}, "status": {}, "design": {"tin": False}, "terrain": {"step": 2, "relative": True}, "records": {"since_pass_id": 0},
}


# ----------------------------------------------------------------------------------------
# JSON text with what json.dumps will not write


class Raw(str):
    """JSON text written as it is (NaN, 1e999, a 400-digit integer, unbalanced brackets)."""


class Pairs(list):
    """A JSON object as its (key, value) pairs, duplicate keys and all."""


def encode(value: Any, ascii_only: bool = True) -> str:
    """The JSON text of `value`, with `Raw` and `Pairs` anywhere in it."""
    if isinstance(value, Raw):
        return str(value)
    if isinstance(value, dict):
        value = Pairs(value.items())
    if isinstance(value, Pairs):
        return "{" + ",".join(f"{json.dumps(k, ensure_ascii=ascii_only)}:{encode(v, ascii_only)}" for k, v in value) + "}"
    if isinstance(value, list):
        return "[" + ",".join(encode(v, ascii_only) for v in value) + "]"
    return json.dumps(value, ensure_ascii=ascii_only)


# ----------------------------------------------------------------------------------------
# The faults: each (rng, kind, name) -> payload bytes, refused whatever the verb or query

_HUGE_DIGITS = (21, 22, 40, 401, 4301, 6000)  # 4301: past Python's int-to-text limit
_BAD_UTF8 = (b"\xff", b"\xfe", b"\x80", b"\xc3", b"\xc0\xaf", b"\xe0\x80\xaf", b"\xed\xa0\x80", b"\xf4\x90\x80\x80",
             b"\xf8\x88\x80\x80\x80")
_NOT_OBJECTS = ("[]", "[1]", '"v"', "1", "null", "true", " ", "\t\r\n", "{", '{"v":1', '{"v":1,}', "{'v':1}", "{v:1}",
                '{"v":1} {"v":1}', '{"v":1}x', '// note\n{"v":1}', '{"v" 1}', '{"v":01}', '{"v":1.}', '{"v":.5}', '{"v":+1}',
                '{"v":0x1}', '{"v":1,"x":"\\q"}', '{"v":1,"x":"\\u12"}', '{"v":1,"x":"a\tb"}', '{"v":1,"x":"open}',
                '{"v":1,"x":tru}', '{"v":1,"x":undefined}', '{"v":1,"x":[1,]}', '{"v":1,,}', '{"v":1}\x00')
_BAD_VERSIONS = (0, 2, -1, "1", "", True, False, None, [1], {"v": 1}, 1.5, 10**20, 2**63)
_WRONG_OPERATORS = ("alice", "FUZZ", "Fuzz", "fuzz2", "fuz", " fuzz", "fuzz ", "", "*", "**", "fuzz/cmd", "fu zz", "a" * 65,
                    1, 0, None, True, ["fuzz"], {"id": "fuzz"})
_BAD_IDS = ("fuzz\n", "fuzz\r\n", "\nfuzz", "fuzz\x00", "fu\tzz", "fuzz\x1b[2J", "fuzz\u2028", "fuzz\u0085", "fuzzé", "fuzz\ufeff",
            "", "a" * 65, "*", "$*", "fuzz/x", "fu zz", 7, None, False, ["fuzz"])
_UNKNOWN_KEYS = ("x", "V", "v ", " v", "Operator", "operator\n", "", "\x00", "__proto__", "constructor", "takeover2", "depth",
                 "depth_M", "speed", "session_id", "lease", "reasons")


def _huge_number(rng: random.Random) -> Raw:
    """A number literal a request may not send: too many digits, beyond the float range, NaN
    or Infinity."""
    sign = rng.choice(("", "-"))
    choice = rng.randrange(4)
    if choice == 0:
        return Raw(sign + "9" * rng.choice(_HUGE_DIGITS))
    if choice == 1:
        return Raw(sign + rng.choice(("1e999", "1e309", "2e308", "1E+400", "1" + "0" * 400 + ".0", "179769313486231580793e300")))
    return Raw(rng.choice(("NaN", "Infinity", "-Infinity")))


def _deep(rng: random.Random, room: int) -> Raw:
    """Arrays or objects nested deeper than MAX_JSON_DEPTH, within `room` bytes or not."""
    depth = rng.choice((schema.MAX_JSON_DEPTH, schema.MAX_JSON_DEPTH + 1, 50, 1000, max(10, room // 2), 10_000))
    shape = rng.randrange(4)
    if shape == 0:
        return Raw("[" * depth + "]" * depth)
    if shape == 1:
        return Raw('{"a":' * depth + "1" + "}" * depth)
    if shape == 2:  # never closed
        return Raw("[" * depth)
    half = depth // 2 + 1
    return Raw('[{"a":' * half + '"[]{}"' + "}]" * half)


def _envelope(rng: random.Random, kind: str, name: str) -> dict[str, Any]:
    """A valid request of `name`, the payload's "operator" sent or not."""
    obj: dict[str, Any] = {"v": schema.VERSION}
    if rng.random() < 0.7:
        obj["operator"] = FUZZ_OPERATOR
    obj.update(copy.deepcopy(VALID_ARGS[name] if kind == "cmd" else VALID_QUERY_PARAMS[name]))
    return obj


def _unknown_key(rng: random.Random, kind: str, name: str) -> str:
    known = schema.ENVELOPE_KEYS + (schema.ARG_KEYS[name] if kind == "cmd" else schema.QUERY_KEYS[name])
    others = [k for k in (*_UNKNOWN_KEYS, *(k for keys in schema.ARG_KEYS.values() for k in keys),
                          *(k for keys in schema.QUERY_KEYS.values() for k in keys)) if k not in known]
    return rng.choice(others)


def _objects(obj: dict[str, Any]) -> list[dict[str, Any]]:
    """`obj` and the objects in it."""
    found = [obj]
    for value in obj.values():
        if isinstance(value, dict):
            found.extend(_objects(value))
    return found


def _put_anywhere(rng: random.Random, kind: str, name: str, value: Any) -> dict[str, Any]:
    """A valid request with `value` put in place of one of its values, or of "v", or under an
    unknown key."""
    obj = _envelope(rng, kind, name)
    target = rng.choice(_objects(obj))
    key = rng.choice([*target, _unknown_key(rng, kind, name)])
    target[key] = value
    return obj


def _text(obj: Any, rng: random.Random) -> bytes:
    """UTF-8 JSON text, escaped to ASCII or not (a lone surrogate always escaped, so that the
    schema sees it in a string: bad_utf8 sends its bytes)."""
    try:
        return encode(obj, ascii_only=rng.random() < 0.5).encode("utf-8")
    except UnicodeEncodeError:
        return encode(obj).encode("ascii")


def not_json(rng: random.Random, kind: str, name: str) -> bytes:
    return rng.choice(_NOT_OBJECTS).encode("utf-8")


def deep_nesting(rng: random.Random, kind: str, name: str) -> bytes:
    obj = _envelope(rng, kind, name)
    key = rng.choice([*obj, _unknown_key(rng, kind, name)])
    # at least MAX_JSON_DEPTH deep under the payload's own object
    obj[key] = _deep(rng, schema.MAX_PAYLOAD_BYTES - len(encode(obj)) - 10)
    return _text(obj, rng)


def huge_number(rng: random.Random, kind: str, name: str) -> bytes:
    number = _huge_number(rng)
    return _text(_put_anywhere(rng, kind, name, number if rng.random() < 0.8 else [1, number]), rng)


def duplicate_key(rng: random.Random, kind: str, name: str) -> bytes:
    obj = _envelope(rng, kind, name)
    target = rng.choice(_objects(obj))
    pairs = Pairs(target.items())
    key, value = rng.choice(pairs)
    pairs.insert(rng.randrange(len(pairs) + 1), (key, value if rng.random() < 0.5 else copy.deepcopy(rng.choice(pairs)[1])))
    if target is obj:
        return _text(pairs, rng)
    parent = next(o for o in _objects(obj) if any(v is target for v in o.values()))
    parent[next(k for k, v in parent.items() if v is target)] = pairs
    return _text(obj, rng)


def bad_utf8(rng: random.Random, kind: str, name: str) -> bytes:
    data = encode(_envelope(rng, kind, name)).encode("ascii")  # ASCII around it: the bad bytes stay bad
    at = rng.randrange(len(data) + 1)
    return data[:at] + rng.choice(_BAD_UTF8) + data[at:]


def byte_order_mark(rng: random.Random, kind: str, name: str) -> bytes:
    return b"\xef\xbb\xbf" + _text(_envelope(rng, kind, name), rng)


def not_utf8_encoding(rng: random.Random, kind: str, name: str) -> bytes:
    """A valid request in UTF-16 or UTF-32 (with a byte order mark or not)."""
    text = encode(_envelope(rng, kind, name))
    return text.encode(rng.choice(("utf-16", "utf-16-le", "utf-16-be", "utf-32", "utf-32-le", "utf-32-be")))


def oversized(rng: random.Random, kind: str, name: str) -> bytes:
    over = 1 + rng.choice((0, 0, rng.randrange(16), rng.randrange(3 * schema.MAX_PAYLOAD_BYTES)))
    data = _text(_envelope(rng, kind, name), rng)
    room = schema.MAX_PAYLOAD_BYTES + over - len(data)
    if rng.random() < 0.5:
        return data + b" " * room
    obj = _envelope(rng, kind, name)
    obj[_unknown_key(rng, kind, name)] = "a" * room
    data = _text(obj, rng)
    return data + b" " * max(0, schema.MAX_PAYLOAD_BYTES + 1 - len(data))


def bad_version(rng: random.Random, kind: str, name: str) -> bytes:
    obj = _envelope(rng, kind, name)
    if rng.random() < 0.2:
        del obj["v"]
    else:
        obj["v"] = rng.choice(_BAD_VERSIONS)
    return _text(obj, rng)


def unknown_key(rng: random.Random, kind: str, name: str) -> bytes:
    obj = _envelope(rng, kind, name)
    target = rng.choice(_objects(obj)) if kind == "cmd" else obj
    if target is obj:
        key = _unknown_key(rng, kind, name)
    else:  # an object's key its own object does not have
        key = rng.choice([k for k in ("x", "z_m", "h", "length", "X_m", "") if k not in target])
    target[key] = rng.choice((1, None, "x", True, [], {}))
    return _text(obj, rng)


def bad_operator(rng: random.Random, kind: str, name: str) -> bytes:
    """A payload's "operator" that is not an id; for a command, any that is not the key's."""
    obj = _envelope(rng, kind, name)
    obj["operator"] = rng.choice(_BAD_IDS + (_WRONG_OPERATORS if kind == "cmd" else ()))
    return _text(obj, rng)


def _wrong_type(rng: random.Random, spec: Field, optional_null: bool) -> Any:
    if spec.kind == "number":
        return rng.choice(("1", "", True, False, [], [1], {}, {"v": 1}, "NaN") + (() if optional_null else (None,)))
    if spec.kind == "flag":
        return rng.choice((0, 1, "true", "false", None, [], {}, 1.0))
    if spec.kind == "object":
        return rng.choice((None, 1, "", "x_m", [], [1, 2, 3], True))
    return rng.choice((None, 1, True, 0.5, [], {}, ["x"]))


def _out_of_range(rng: random.Random, spec: Field) -> Any:
    if spec.kind == "number":
        span = spec.hi - spec.lo
        return rng.choice((math.nextafter(spec.hi, math.inf), math.nextafter(spec.lo, -math.inf), spec.hi + span * rng.uniform(0.01, 10),
                           spec.lo - span * rng.uniform(0.01, 10), 1e308, -1e308, 10**19, -(10**19)))
    if spec.kind == "choice":
        value = rng.choice(spec.choices)
        near = (value.upper(), value + " ", " " + value, value + "\n", value.replace("-", "_"), "", "any", value[:-1], value + "\x00")
        return rng.choice([v for v in near if v not in spec.choices])
    if spec.kind == "id":
        return rng.choice(_BAD_IDS)
    if spec.kind == "text":
        return rng.choice(("", "x" * (int(spec.hi) + 1), "a.las\n", "\x00.las", "a\tb.las", "\u2028", "\u202e.las", "\ud800"))
    if spec.kind == "reason":
        return rng.choice(("x" * (schema.ESTOP_REASON_MAX_CHARS + 1), "stop\n", "stop\r", "\x1b[2J", "\x00", "a\tb", "\u2028", "\u2029",
                           "\u202e", "\u200b", "\x7f", "\x85", "\ud800", "stop" + "\n" * 196))
    return _wrong_type(rng, spec, False)


def _leaves(spec: Field, path: tuple[str, ...] = ()) -> list[tuple[tuple[str, ...], Field, Field]]:
    """(path, the field, the object holding it) of every field under `spec`."""
    found = []
    for key, sub in spec.keys.items():
        found.append(((*path, key), sub, spec))
        if sub.kind == "object":
            found.extend(_leaves(sub, (*path, key)))
    return found


def bad_argument(rng: random.Random, kind: str, name: str) -> bytes:
    """A valid request but for one argument of the wrong type or out of range, or a required
    one missing; a query, or a verb without arguments, gets an unknown key."""
    leaves = _leaves(FIELDS[name]) if kind == "cmd" else []
    if not leaves:
        return unknown_key(rng, kind, name)
    obj = _envelope(rng, kind, name)
    path, spec, holder = rng.choice(leaves)
    target = obj
    for key in path[:-1]:
        target = target[key]
    key = path[-1]
    how = rng.randrange(3)
    if how == 0 and key in holder.required:
        del target[key]
    elif how == 1:
        target[key] = _wrong_type(rng, spec, optional_null=key in holder.null_ok)
    else:
        target[key] = _out_of_range(rng, spec)
    return _text(obj, rng)


# The kinds of fault, each taken by every verb and every query.
FAULTS: dict[str, Callable[[random.Random, str, str], bytes]] = {
    "not_json": not_json,
    "deep_nesting": deep_nesting,
    "huge_number": huge_number,
    "duplicate_key": duplicate_key,
    "bad_utf8": bad_utf8,
    "byte_order_mark": byte_order_mark,
    "not_utf8_encoding": not_utf8_encoding,
    "oversized": oversized,
    "bad_version": bad_version,
    "unknown_key": unknown_key,
    "bad_operator": bad_operator,
    "bad_argument": bad_argument,
}
AT_THE_LIMIT_SHARE = 0.05  # of the payloads below the size limit, padded to exactly MAX_PAYLOAD_BYTES


def targets() -> list[tuple[str, str]]:
    """(kind, name) of every verb and every query."""
    return [("cmd", verb) for verb in schema.VERBS] + [("query", name) for name in schema.QUERIES]


def malformed_requests(seed: int, n: int) -> Iterator[tuple[str, str, bytes]]:
    """`n` malformed requests, (kind "cmd" or "query", the verb or query, the payload), the
    same for the same seed; commands are meant for the key of operator FUZZ_OPERATOR."""
    rng = random.Random(seed)
    names = targets()
    faults = list(FAULTS.values())
    for _ in range(n):
        kind, name = rng.choice(names)
        payload = rng.choice(faults)(rng, kind, name)
        if len(payload) < schema.MAX_PAYLOAD_BYTES and rng.random() < AT_THE_LIMIT_SHARE:
            payload = payload.ljust(schema.MAX_PAYLOAD_BYTES, b" ")
        yield kind, name, payload
