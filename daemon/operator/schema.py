"""Payload schemas of the operator interface (docs/operator-api.md) and their validation.

Pure: JSON text in, typed values or a `CommandError` with a stable code out; no Zenoh, no
clock, no threads. Every payload is a JSON object with ``"v": 1`` (the schema version); a
command acts as the operator of its key (``backhoe/<machine_id>/op/<operator_id>/cmd/<verb>``),
and its payload's ``"operator"``, optional, must name that operator when it is sent. A payload
is bounded before it is parsed (`parse_json`: its size, strict UTF-8 without a byte order
mark, its nesting depth) and parsed strictly (duplicate keys, NaN and Infinity, integers of
more than 20 digits and floats beyond the float range refused), so that whatever a client
sends ends in a `CommandError` and nothing else. Validation checks types, ranges (joint
ranges and reach from the machine file; every figure's bounds those the work cycle declares
for it, in `daemon.cycle.job`, `daemon.shared.geometry.truck` and the ``[cycle]`` table), the seed's
operation modes (Fig. 4) and soil classes (Table 2); a payload's problems are reported
together; `validate_command` never changes anything, so an invalid command changes nothing.
"""

from __future__ import annotations

import itertools
import json
import math
import re
import unicodedata
from dataclasses import dataclass, field
from typing import Any

from daemon.cycle.job import DIG_MODES, MIN_AHEAD_OF_FOOT_M, JobRequest
from daemon.shared.cycle_settings import CycleSettings
from daemon.shared.product_model.terrain import LAS_AXES
from daemon.shared.geometry.frames import SITE_H_MAX_M, SITE_H_MIN_M, SITE_XY_LIMIT_M
from daemon.shared.geometry.truck import TruckSpec
from daemon.planning.soil import soil_names
from daemon.shared.settings_schema import closed_range, scalar_problem

VERSION = 1
# Backward-compatible additions within "v": 1 (docs/operator-api.md "Revisions"): a client
# reads it from query/config (`api.revision`). 2: the job verbs act on the work cycle;
# select_pattern takes `advance` and a start without `h_m`; set_truck's bed takes
# `side_height_m`; the verb `end_pass`; the error code E_NO_TICK. 3: query/design, terrain
# and records answer from the product model (with their parameters, QUERY_KEYS). 4: the
# event job_done carries `left_at`. 5: plans beside the tick (planning verbs reply once their
# plan is made; cycle.planning; the events plan_late, plan_made, plan_dropped; CANCELLED).
# 6: the figures' bounds are the work cycle's, checked here (depth_m at most 3 m; heading_rad
# from -2pi; a start 0.5 m ahead of the boom foot); a payload's problems refused together.
# 7: the operator is the key's (op/<operator_id>/cmd/<verb>), sessions with a token and a
# heartbeat the machine times (the deadman), enable's `session`, E_TOO_LARGE and
# E_RATE_LIMITED, strict input, reset by any live operator once no live session holds
# control, latches kept over a restart (the legacy cmd/<verb> takes estop only). 8: the verb
# load_survey (a new survey replaces the present terrain during a job), telemetry's
# cycle.survey, the event survey_loaded, query/records' surveys and each pass's meta.survey.
# 9: the automatic depth (select_pattern's and set_depth's auto_depth, depth_min_m,
# depth_max_m; the event depth_changed; the stalled event's auto_depth_m). 10: the verb finish
# (the finishing passes after the excavation, asked and confirmed), the events
# finishing_started and job_done's finishing and excess_m3, telemetry's cycle.finishing.
REVISION = 10

# The seed's operation modes (Fig. 4): three excavating, three shaping, and loading.
# The patterns an operator selects: the work cycle's (`daemon.cycle.job.DIG_MODES`, seed Fig. 4),
# declared there once; loading (phases 4-6) is the cycle's own and no pattern.
MODES = DIG_MODES
SOIL_CLASSES = tuple(soil_names())  # easy, relatively-easy, slightly-difficult, difficult

VERBS = (
    "enable",
    "disable",
    "select_pattern",
    "set_depth",
    "set_truck",
    "set_unload_speed",
    "load_survey",
    "end_pass",
    "finish",
    "start",
    "pause",
    "resume",
    "stop",
    "estop",
    "reset",
)
QUERIES = ("config", "design", "terrain", "records", "status")
# A query's parameters besides the envelope (docs/operator-api.md "Queries"); "operator" may be
# sent and is not needed: anyone who may read the key space may ask.
QUERY_KEYS: dict[str, tuple[str, ...]] = {
    "config": (),
    "status": (),
    "design": ("tin",),
    "terrain": ("step", "relative", "heights"),
    "records": ("since_pass_id",),
}

# Stable error codes: a client may branch on them; the message is for people.
E_INVALID = "E_INVALID"  # malformed JSON, wrong type, out of range, unknown key or mode
E_VERSION = "E_VERSION"  # missing or unsupported "v"
E_UNKNOWN_VERB = "E_UNKNOWN_VERB"  # cmd/<verb> that does not exist
E_UNKNOWN_QUERY = "E_UNKNOWN_QUERY"  # query/<name> that does not exist
E_NOT_CONTROLLER = "E_NOT_CONTROLLER"  # another operator holds control (or nobody: enable first)
E_NO_DEADMAN = "E_NO_DEADMAN"  # no live session (token and heartbeat) of the sender seen by the machine
E_STATE = "E_STATE"  # valid command, wrong moment (e.g. start before select_pattern)
E_UNREACHABLE = "E_UNREACHABLE"  # a point outside the machine's reach from where it stands
E_NOT_AVAILABLE = "E_NOT_AVAILABLE"  # a query whose data the daemon does not have yet
E_NO_TICK = "E_NO_TICK"  # the control loop did not take a job command in time; nothing changed
E_TOO_LARGE = "E_TOO_LARGE"  # a payload over MAX_PAYLOAD_BYTES, refused before it is read
E_RATE_LIMITED = "E_RATE_LIMITED"  # more commands (or queries) a second than the machine takes; nothing changed
E_INTERNAL = "E_INTERNAL"  # a bug in the daemon; the command changed nothing
ERROR_CODES = (
    E_INVALID,
    E_VERSION,
    E_UNKNOWN_VERB,
    E_UNKNOWN_QUERY,
    E_NOT_CONTROLLER,
    E_NO_DEADMAN,
    E_STATE,
    E_UNREACHABLE,
    E_NOT_AVAILABLE,
    E_NO_TICK,
    E_TOO_LARGE,
    E_RATE_LIMITED,
    E_INTERNAL,
)

# One Zenoh key chunk, no wildcards, matched whole: \A and \Z, not ^ and $ (which let a
# trailing newline through with `re.match`); the code matches them with `fullmatch`.
OPERATOR_ID = re.compile(r"\A[A-Za-z0-9_-]{1,64}\Z")
MACHINE_ID = OPERATOR_ID
SESSION_ID = OPERATOR_ID  # a client's name for one of its sessions (the Python client: its Zenoh id)
ID_FORM = "1-64 of A-Z a-z 0-9 _ -"

# What a payload may be before it is parsed: its size in bytes and how deep its arrays and
# objects nest (the deepest request, set_truck's bed, nests 2 deep), so that json.loads never
# recurses far and nothing large is held; an integer literal's digits, so that no number
# needs more than a float's range.
MAX_PAYLOAD_BYTES = 16384
MAX_JSON_DEPTH = 8
MAX_INT_DIGITS = 20
ESTOP_REASON_MAX_CHARS = 200
SURVEY_FILE_MAX_CHARS = 4096  # a path on the machine's computer (PATH_MAX)
SURVEY_NAME_MAX_CHARS = 200
# What an e-stop's reason may not hold, since it is logged and shown on one line: control and
# format characters, lone surrogates (not text), line and paragraph separators.
_CONTROL_CATEGORIES = frozenset(("Cc", "Cf", "Cs", "Zl", "Zp"))

# The deadman's budget (issue 9): HOLD within 0.5 s of the token going. An operator's Zenoh
# lease must leave room for the router and the daemon inside it.
DEADMAN_BUDGET_S = 0.5
MAX_OPERATOR_LEASE_MS = 300

# The bounds of the figures, as the work cycle declares them (site points: daemon.shared.geometry.frames).
DEPTH_MIN_M, DEPTH_MAX_M, _ = closed_range(JobRequest, "depth_m")  # and no deeper than the machine digs
# The cycle takes a share of the planned dump rate; the operator sends it in per cent.
UNLOAD_SPEED_MIN_PCT, UNLOAD_SPEED_MAX_PCT = (round(100.0 * b, 9) for b in closed_range(CycleSettings, "unload_speed")[:2])
# set_truck's bed keys -> the `TruckSpec` fields they set (height_m: the floor above the ground);
# side_height_m may be left out (then the truck's default).
BED_FIELDS = {"length_m": "length_m", "width_m": "width_m", "height_m": "floor_height_m", "side_height_m": "side_height_m"}
BED_OPTIONAL = ("side_height_m",)


class CommandError(Exception):
    """A refused command or query: `code` is one of ERROR_CODES; `detail`, extra keys of the
    reply's error object."""

    def __init__(self, code: str, message: str, **detail: Any):
        super().__init__(f"{code}: {message}")
        self.code = code
        self.message = message
        self.detail = detail

    def reply(self) -> dict[str, Any]:
        return error_reply(self.code, self.message, **self.detail)


def ok_reply(result: dict[str, Any]) -> dict[str, Any]:
    return {"v": VERSION, "ok": True, **result}


def error_reply(code: str, message: str, **detail: Any) -> dict[str, Any]:
    """A refusal; `detail` adds keys to the error object (e.g. `cycle_code`, the work
    cycle's own code of the refusal)."""
    return {"v": VERSION, "ok": False, "error": {"code": code, "message": message, **detail}}


def dumps(obj: Any) -> str:
    return json.dumps(obj, separators=(",", ":"), allow_nan=False)


# ----------------------------------------------------------------------------------------
# Limits from the machine file


@dataclass(frozen=True)
class Limits:
    """What validation needs from the machine file: reach and joint ranges."""

    max_reach_m: float  # tip distance from the boom foot pin, any attitude
    boom_foot_forward_m: float
    boom_foot_height_m: float
    max_depth_m: float  # below the ground under the tracks
    joint_ranges_rad: dict[str, tuple[float, float]] = field(default_factory=dict)

    @classmethod
    def from_settings(cls, settings) -> "Limits":
        from daemon.shared.geometry.kinematics import reach_envelope

        g = settings.geometry
        envelope = reach_envelope(g, settings.joints)  # a few tens of ms, once at start
        ranges = {name: (j.min_rad, j.max_rad) for name, j in settings.joints.items()}
        return cls(envelope.max_reach_m, g.boom_foot_forward_m, g.boom_foot_height_m, envelope.max_depth_m, ranges)


@dataclass(frozen=True)
class MachinePosition:
    """Where the machine stands (swing centre on the ground, site frame), for reach checks."""

    x_m: float
    y_m: float
    h_m: float


def reach_problem(point: dict[str, float], at: MachinePosition, limits: Limits, slack_m: float = 0.0) -> str | None:
    """Why the tip cannot get to a site point from where the machine stands, or None.
    The swing can turn the boom plane to any azimuth, so only distance and height count."""
    r = math.hypot(point["x_m"] - at.x_m, point["y_m"] - at.y_m)
    x = r - limits.boom_foot_forward_m
    z = point["h_m"] - (at.h_m + limits.boom_foot_height_m)
    d = math.hypot(x, z)
    if d > limits.max_reach_m + slack_m:
        return f"{d:.2f} m from the boom foot pin; reach is {limits.max_reach_m:.2f} m (out by {d - limits.max_reach_m:.2f} m)"
    if x < MIN_AHEAD_OF_FOOT_M:
        return f"{r:.2f} m from the swing axis: under the machine (at least {MIN_AHEAD_OF_FOOT_M + limits.boom_foot_forward_m:.2f} m)"
    return None


# ----------------------------------------------------------------------------------------
# Field checks


def _where(verb: str, key: str) -> str:
    return f"{verb}: {key}"


def _number(obj: dict, key: str, verb: str, lo: float, hi: float, unit: str, required: bool = True) -> float | None:
    if key not in obj:
        if required:
            raise CommandError(E_INVALID, f"{_where(verb, key)} is required ({unit})")
        return None
    # the configuration schema's check of a value, as a file's (daemon.shared.settings_schema)
    kind, why, value = scalar_problem(obj[key], float, {"ge": lo, "le": hi, "unit": unit})
    if kind:
        raise CommandError(E_INVALID, f"{_where(verb, key)}: {why} (a number in [{lo:g}, {hi:g}] {unit})")
    return value


def _bounded(obj: dict, key: str, verb: str, cls: type, name: str, required: bool = True, high: float | None = None) -> float | None:
    """`_number` within the closed range of `cls`'s field `name` (and at most `high`)."""
    lo, hi, unit = closed_range(cls, name)
    return _number(obj, key, verb, lo, hi if high is None else min(hi, high), unit, required)


class _Problems:
    """Runs a payload's field checks and keeps every E_INVALID one, to refuse them together."""

    def __init__(self) -> None:
        self.lines: list[str] = []

    def __call__(self, check, *args, **kwargs):
        try:
            return check(*args, **kwargs)
        except CommandError as exc:
            if exc.code != E_INVALID:
                raise
            self.lines.append(exc.message)
            return None

    def raise_any(self) -> None:
        if self.lines:
            raise CommandError(E_INVALID, "; ".join(self.lines))


def _bool(obj: dict, key: str, verb: str, default: bool) -> bool:
    value = obj.get(key, default)
    if not isinstance(value, bool):
        raise CommandError(E_INVALID, f"{_where(verb, key)} must be true or false")
    return value


def _choice(obj: dict, key: str, verb: str, choices: tuple[str, ...], default: str | None = None) -> str:
    if key not in obj:
        if default is None:
            raise CommandError(E_INVALID, f"{_where(verb, key)} is required, one of {', '.join(choices)}")
        return default
    value = obj[key]
    if not isinstance(value, str) or value not in choices:
        raise CommandError(E_INVALID, f"{_where(verb, key)} = {value!r}: not one of {', '.join(choices)}")
    return value


def _text(obj: dict, key: str, verb: str, max_chars: int) -> str:
    """A required string of 1 to `max_chars` characters, none of them a control character."""
    value = obj.get(key)
    if not isinstance(value, str) or not 1 <= len(value) <= max_chars:
        raise CommandError(E_INVALID, f"{_where(verb, key)} must be a string of 1 to {max_chars} characters")
    bad = next((i for i, c in enumerate(value) if unicodedata.category(c) in _CONTROL_CATEGORIES), None)
    if bad is not None:
        raise CommandError(E_INVALID, f"{_where(verb, key)} has a control character (U+{ord(value[bad]):04X} at character {bad})")
    return value


def _object(obj: dict, key: str, verb: str, keys: tuple[str, ...]) -> dict:
    value = obj.get(key)
    if not isinstance(value, dict):
        raise CommandError(E_INVALID, f"{_where(verb, key)} must be an object with {', '.join(keys)}")
    _no_unknown(value, keys, f"{verb}: {key}")
    return value


def _no_unknown(obj: dict, known: tuple[str, ...], where: str) -> None:
    unknown = sorted(set(obj) - set(known))
    if unknown:
        raise CommandError(E_INVALID, f"{where}: unknown key {unknown[0]!r} (known: {', '.join(known)})")


def _site_point(obj: dict, key: str, verb: str, h_required: bool = True) -> dict[str, float]:
    """A site point {x_m, y_m, h_m}; with `h_required` false, `h_m` may be absent or null
    (then left out: on the present terrain)."""
    p = _object(obj, key, verb, ("x_m", "y_m", "h_m"))
    point = {
        "x_m": _number(p, "x_m", f"{verb}: {key}", -SITE_XY_LIMIT_M, SITE_XY_LIMIT_M, "m"),
        "y_m": _number(p, "y_m", f"{verb}: {key}", -SITE_XY_LIMIT_M, SITE_XY_LIMIT_M, "m"),
    }
    if not h_required and p.get("h_m") is None:
        return point
    point["h_m"] = _number(p, "h_m", f"{verb}: {key}", SITE_H_MIN_M, SITE_H_MAX_M, "m")
    return point


# ----------------------------------------------------------------------------------------
# Envelope and per-verb arguments


@dataclass(frozen=True)
class Request:
    verb: str
    operator_id: str
    args: dict[str, Any]


ENVELOPE_KEYS = ("v", "operator")
ARG_KEYS: dict[str, tuple[str, ...]] = {
    "enable": ("takeover", "lease_ms", "session"),
    "disable": (),
    "select_pattern": ("mode", "start", "depth_m", "soil", "tip_angle_rad", "advance", "extent_m", "auto_depth", "depth_min_m",
                       "depth_max_m"),
    "set_depth": ("depth_m", "auto_depth", "depth_min_m", "depth_max_m"),
    "set_truck": ("position", "heading_rad", "bed"),
    "set_unload_speed": ("speed_pct",),
    "load_survey": ("file", "name", "las_axes"),
    "end_pass": (),
    "finish": ("confirm",),
    "start": (),
    "pause": (),
    "resume": (),
    "stop": (),
    "estop": ("reason",),
    "reset": (),
}


# A JSON string, escapes and all; and how a bracket outside strings changes the depth.
_JSON_STRING = re.compile(r'"[^"\\]*(?:\\.[^"\\]*)*"', re.DOTALL)
_JSON_BRACKET = re.compile(r"[\[\]{}]")
_DEPTH_STEP = {"[": 1, "{": 1, "]": -1, "}": -1}


def _too_deep(text: str) -> bool:
    """Whether `text`'s arrays and objects nest deeper than MAX_JSON_DEPTH: one pass over
    its brackets outside strings, before json.loads recurses into them."""
    if text.count("[") + text.count("{") <= MAX_JSON_DEPTH:  # too few brackets to nest deeper
        return False
    outside = _JSON_STRING.sub("", text).split('"', 1)[0]  # after a string never closed: inside it
    depths = itertools.accumulate(map(_DEPTH_STEP.__getitem__, _JSON_BRACKET.findall(outside)))
    return max(depths, default=0) > MAX_JSON_DEPTH


class _Refused:
    """A number json.loads read that a request may not send, kept until the object holding
    it can name its key."""

    __slots__ = ("why",)

    def __init__(self, why: str):
        self.why = why


def _refused_in(value: Any) -> _Refused | None:
    """The refused number in `value`, itself or in its arrays (its objects were checked when
    they were made), or None."""
    if isinstance(value, _Refused):
        return value
    if isinstance(value, list):
        for item in value:
            found = _refused_in(item)
            if found is not None:
                return found
    return None


def _json_hooks(where: str) -> dict[str, Any]:
    """json.loads's hooks that refuse what JSON text may say but a request may not, each
    refusal naming the key."""

    def pairs(items: list[tuple[str, Any]]) -> dict[str, Any]:
        obj: dict[str, Any] = {}
        for key, value in items:
            if key in obj:
                raise CommandError(E_INVALID, f"{where}: duplicate key {key!r}")
            refused = _refused_in(value)
            if refused is not None:
                raise CommandError(E_INVALID, f"{where}: {key}: {refused.why}")
            obj[key] = value
        return obj

    def integer(literal: str) -> int | _Refused:
        digits = len(literal) - literal.startswith("-")
        if digits > MAX_INT_DIGITS:
            return _Refused(f"an integer of {digits} digits (at most {MAX_INT_DIGITS})")
        return int(literal)

    def real(literal: str) -> float | _Refused:
        value = float(literal)
        if not math.isfinite(value):
            return _Refused(f"{literal[:40]} is beyond the range of a number")
        return value

    def constant(name: str) -> _Refused:
        return _Refused(f"{name} is not a number a request may send")

    return {"object_pairs_hook": pairs, "parse_int": integer, "parse_float": real, "parse_constant": constant}


def parse_json(payload: bytes | str | None, where: str) -> dict[str, Any]:
    """The JSON object of a payload, with its version checked. Refused before parsing: more
    than MAX_PAYLOAD_BYTES (E_TOO_LARGE), anything but UTF-8 text, a byte order mark, nesting
    deeper than MAX_JSON_DEPTH; refused by the parse: duplicate keys, NaN and Infinity,
    integers of more than MAX_INT_DIGITS digits, floats beyond the float range (E_INVALID).
    Raises nothing but CommandError."""
    if payload is None or payload in (b"", ""):
        raise CommandError(E_VERSION, f'{where}: empty payload; send a JSON object with "v": {VERSION}')
    # a str's lone surrogates kept as bytes, for the decode below to refuse
    data = payload.encode("utf-8", "surrogatepass") if isinstance(payload, str) else bytes(payload)
    if len(data) > MAX_PAYLOAD_BYTES:
        raise CommandError(E_TOO_LARGE, f"{where}: payload of {len(data)} bytes; at most {MAX_PAYLOAD_BYTES}")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise CommandError(E_INVALID, f"{where}: payload is not UTF-8 at byte {exc.start}") from exc
    if text.startswith("\ufeff"):
        raise CommandError(E_INVALID, f"{where}: payload begins with a byte order mark; send UTF-8 without one")
    if _too_deep(text):
        raise CommandError(E_INVALID, f"{where}: payload nested deeper than {MAX_JSON_DEPTH}")
    try:
        obj = json.loads(text, **_json_hooks(where))
    except ValueError as exc:
        raise CommandError(E_INVALID, f"{where}: payload is not JSON ({exc})") from exc
    if not isinstance(obj, dict):  # (a refused number alone or in an array is not one either)
        raise CommandError(E_INVALID, f"{where}: payload must be a JSON object")
    if "v" not in obj:
        raise CommandError(E_VERSION, f'{where}: "v" missing; this machine speaks "v": {VERSION}')
    if obj["v"] != VERSION or isinstance(obj["v"], bool):
        raise CommandError(E_VERSION, f'{where}: "v": {obj["v"]!r} is not supported; this machine speaks "v": {VERSION}')
    return obj


def is_id(value: Any) -> bool:
    """Whether `value` is an operator, machine or session id (a string, matched whole)."""
    return isinstance(value, str) and OPERATOR_ID.fullmatch(value) is not None


def parse_request(verb: str, payload: bytes | str | None, limits: Limits, operator_id: str | None = None) -> Request:
    """Validate a command's envelope and arguments (not the machine state: see the inbox).

    `operator_id` is the operator of the command's key: the request acts as it, and the
    payload's "operator", optional, must name it when sent. None is the legacy path (the
    key without an operator, revision <= 6): the payload's "operator" is then required and
    taken as the sender's id."""
    if verb not in VERBS:
        raise CommandError(E_UNKNOWN_VERB, f"cmd/{verb}: unknown verb (known: {', '.join(VERBS)})")
    where = f"cmd/{verb}"
    if operator_id is not None and not is_id(operator_id):
        raise CommandError(E_INVALID, f"{where}: the key's operator id {operator_id!r} is not an id ({ID_FORM})")
    obj = parse_json(payload, where)
    operator = obj.get("operator")
    if operator_id is None:
        if not is_id(operator):
            raise CommandError(E_INVALID, f'{where}: "operator" must be the operator id ({ID_FORM})')
        operator_id = operator
    elif "operator" in obj and operator != operator_id:
        raise CommandError(E_INVALID, f'{where}: "operator" = {operator!r} is not {operator_id}, the operator of the key')
    _no_unknown(obj, ENVELOPE_KEYS + ARG_KEYS[verb], where)
    args = {k: v for k, v in obj.items() if k not in ENVELOPE_KEYS}
    return Request(verb, operator_id, validate_args(verb, args, limits))


AUTO_DEPTH_KEYS = ("auto_depth", "depth_min_m", "depth_max_m")


def _auto_depth_args(check: _Problems, args: dict[str, Any], verb: str, limits: Limits) -> dict[str, Any]:
    """The automatic depth's keys that `args` gives (`JobRequest`'s fields; the bounds within
    the depth's range and the machine's digging depth)."""
    out: dict[str, Any] = {}
    if "auto_depth" in args:
        out["auto_depth"] = check(_bool, args, "auto_depth", verb, False)
    for key in AUTO_DEPTH_KEYS[1:]:
        if key in args:
            out[key] = check(_bounded, args, key, verb, JobRequest, key, high=limits.max_depth_m)
    return out


def validate_args(verb: str, args: dict[str, Any], limits: Limits) -> dict[str, Any]:
    """The typed, range-checked arguments of `verb` (defaults filled in)."""
    if verb == "enable":
        out: dict[str, Any] = {"takeover": _bool(args, "takeover", verb, False)}
        if "session" in args:  # a string that is an id; null is not one
            if not is_id(args["session"]):
                raise CommandError(E_INVALID, f"{_where(verb, 'session')} = {args['session']!r}: not a session id ({ID_FORM})")
            out["session"] = args["session"]
        # The client's declared Zenoh lease: a longer one would let the deadman take longer
        # than its budget. Optional because the daemon cannot see the lease itself.
        # Informational since revision 7: the machine times the operator's heartbeat itself.
        lease = _number(args, "lease_ms", verb, 1, MAX_OPERATOR_LEASE_MS, "ms", required=False)
        if lease is not None:
            out["lease_ms"] = lease
        return out
    if verb == "select_pattern":
        check = _Problems()
        out = {"mode": check(_choice, args, "mode", verb, MODES), "start": check(_site_point, args, "start", verb, h_required=False),
               "soil": check(_choice, args, "soil", verb, SOIL_CLASSES, "relatively-easy"),
               "advance": check(_bool, args, "advance", verb, False)}
        depth = check(_bounded, args, "depth_m", verb, JobRequest, "depth_m", required=False, high=limits.max_depth_m)
        tip = check(_bounded, args, "tip_angle_rad", verb, JobRequest, "tip_angle_rad", required=False)
        extent = check(_bounded, args, "extent_m", verb, JobRequest, "extent_m", required=False)
        auto = _auto_depth_args(check, args, verb, limits)
        check.raise_any()
        if depth is not None:
            out["depth_m"] = depth
        if tip is not None:
            out["tip_angle_rad"] = tip
        if extent is not None:
            out["extent_m"] = extent
        return {**out, **auto}
    if verb == "set_depth":
        check = _Problems()
        depth = check(_bounded, args, "depth_m", verb, JobRequest, "depth_m", high=limits.max_depth_m)
        auto = _auto_depth_args(check, args, verb, limits)
        check.raise_any()
        return {"depth_m": depth, **auto}
    if verb == "set_truck":
        check = _Problems()
        bed = check(_object, args, "bed", verb, tuple(BED_FIELDS))
        sizes = {} if bed is None else {
            key: check(_bounded, bed, key, f"{verb}: bed", TruckSpec, name, required=key not in BED_OPTIONAL)
            for key, name in BED_FIELDS.items()}
        out = {
            "position": check(_site_point, args, "position", verb),
            "heading_rad": check(_bounded, args, "heading_rad", verb, TruckSpec, "heading_rad"),
            "bed": sizes,
        }
        check.raise_any()
        for key in BED_OPTIONAL:
            if sizes[key] is None:
                sizes[key] = getattr(TruckSpec, BED_FIELDS[key])
        return out
    if verb == "set_unload_speed":
        return {"speed_pct": _number(args, "speed_pct", verb, UNLOAD_SPEED_MIN_PCT, UNLOAD_SPEED_MAX_PCT, "%")}
    if verb == "load_survey":
        check = _Problems()
        out = {"file": check(_text, args, "file", verb, SURVEY_FILE_MAX_CHARS),
               "las_axes": check(_choice, args, "las_axes", verb, LAS_AXES, "EN")}
        if "name" in args:
            out["name"] = check(_text, args, "name", verb, SURVEY_NAME_MAX_CHARS)
        check.raise_any()
        return out
    if verb == "finish":
        return {"confirm": _bool(args, "confirm", verb, False)}
    if verb == "estop":
        reason = args.get("reason", "")
        if not isinstance(reason, str) or len(reason) > ESTOP_REASON_MAX_CHARS:
            raise CommandError(E_INVALID, f"estop: reason must be a string of at most {ESTOP_REASON_MAX_CHARS} characters")
        bad = next((i for i, c in enumerate(reason) if unicodedata.category(c) in _CONTROL_CATEGORIES), None)
        if bad is not None:
            raise CommandError(E_INVALID, f"estop: reason has a control character (U+{ord(reason[bad]):04X} at character {bad})")
        return {"reason": reason}
    return {}


def parse_query(name: str, payload: bytes | str | None) -> dict[str, Any]:
    """A query's (optional) JSON parameters; an empty payload is allowed."""
    if name not in QUERIES:
        raise CommandError(E_UNKNOWN_QUERY, f"query/{name}: unknown query (known: {', '.join(QUERIES)})")
    if payload is None or payload in (b"", ""):
        return {}
    obj = parse_json(payload, f"query/{name}")
    if "operator" in obj and not is_id(obj["operator"]):
        raise CommandError(E_INVALID, f'query/{name}: "operator" = {obj["operator"]!r}: not an operator id ({ID_FORM})')
    _no_unknown(obj, ENVELOPE_KEYS + QUERY_KEYS[name], f"query/{name}")
    return {k: v for k, v in obj.items() if k not in ENVELOPE_KEYS}


def query_flag(params: dict[str, Any], key: str, default: bool, where: str) -> bool:
    """A query's boolean parameter (absent: `default`)."""
    value = params.get(key, default)
    if not isinstance(value, bool):
        raise CommandError(E_INVALID, f'{where}: "{key}" must be true or false, got {value!r}')
    return value


def query_int(params: dict[str, Any], key: str, default: int, low: int, high: int, where: str) -> int:
    """A query's integer parameter in [low, high] (absent: `default`)."""
    value = params.get(key, default)
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
        raise CommandError(E_INVALID, f'{where}: "{key}" must be an integer from {low} to {high}, got {value!r}')
    return value
