"""The operator schema's input rules (daemon/operator/schema.py, issue 23): a payload bounded
before it is parsed (size, strict UTF-8, no byte order mark, nesting depth) and parsed
strictly (duplicate keys, NaN and Infinity, long integers, floats beyond range), ids matched
whole, the operator of the key, the session of `enable`, the e-stop's reason; every refusal a
`CommandError` naming its field, never another exception, also for arbitrary input
(hypothesis) and for the fuzz generator's payloads (tests.fuzzing)."""

from __future__ import annotations

import itertools
import json
import random

import pytest
from hypothesis import given, settings as hsettings, strategies as st

from daemon.operator import schema
from daemon.operator.schema import CommandError, Limits
from daemon.shared.settings_schema import scalar_problem
from tests import fuzzing

LIMITS = Limits(max_reach_m=9.88, boom_foot_forward_m=0.15, boom_foot_height_m=1.9, max_depth_m=7.06)
MAX = schema.MAX_PAYLOAD_BYTES


def refusal(verb: str, payload, operator_id: str | None = "alice") -> CommandError:
    with pytest.raises(CommandError) as info:
        schema.parse_request(verb, payload, LIMITS, operator_id=operator_id)
    return info.value


def invalid(verb: str, payload, operator_id: str | None = "alice") -> str:
    """The message of an E_INVALID refusal."""
    exc = refusal(verb, payload, operator_id)
    assert exc.code == schema.E_INVALID, exc
    return exc.message


def request(verb: str, payload, operator_id: str | None = "alice") -> schema.Request:
    return schema.parse_request(verb, payload, LIMITS, operator_id=operator_id)


def test_the_new_error_codes_are_codes():
    assert schema.E_TOO_LARGE in schema.ERROR_CODES
    assert schema.E_RATE_LIMITED in schema.ERROR_CODES
    assert len(set(schema.ERROR_CODES)) == len(schema.ERROR_CODES)


# ----------------------------------------------------------------------------------------
# Size, encoding and depth, before parsing


def padded(text: str, size: int) -> bytes:
    data = text.encode("utf-8")
    return data + b" " * (size - len(data))


def test_a_payload_of_exactly_the_limit_is_taken_and_one_byte_more_is_too_large():
    assert request("stop", padded('{"v":1}', MAX)).verb == "stop"
    exc = refusal("stop", padded('{"v":1}', MAX + 1))
    assert exc.code == schema.E_TOO_LARGE
    assert f"{MAX + 1} bytes" in exc.message and f"at most {MAX}" in exc.message


def test_a_text_payload_is_measured_in_utf8_bytes_not_characters():
    reason = "é" * 100  # 200 bytes
    text = json.dumps({"v": 1, "reason": reason}, ensure_ascii=False)
    fits = text + " " * (MAX - len(text.encode("utf-8")))
    assert request("estop", fits).args["reason"] == reason
    over = fits + " "
    assert len(over) < MAX  # in characters it would fit
    assert refusal("estop", over).code == schema.E_TOO_LARGE


@pytest.mark.parametrize("bad", [b"\xff", b"\x80", b"\xc0\xaf", b"\xed\xa0\x80", b"\xc3"])  # \xed\xa0\x80: a surrogate's bytes
def test_bytes_that_are_not_utf8_are_refused_with_their_offset(bad):
    prefix = b'{"v":1,"reason":"'
    assert f"not UTF-8 at byte {len(prefix)}" in invalid("estop", prefix + bad + b'"}')
    assert "not UTF-8 at byte 0" in invalid("estop", bad + b'{"v":1}')


def test_a_text_payload_with_a_lone_surrogate_is_refused_as_not_utf8():
    assert "not UTF-8 at byte 17" in invalid("estop", '{"v":1,"reason":"\ud800"}')


@pytest.mark.parametrize("encoding", ["utf-16", "utf-16-le", "utf-16-be", "utf-32", "utf-32-le"])
def test_utf16_and_utf32_payloads_are_refused(encoding):
    payload = json.dumps({"v": 1, "reason": "x"}).encode(encoding)
    assert json.loads(payload) == {"v": 1, "reason": "x"}  # what json.loads alone took
    message = invalid("estop", payload)
    assert "not UTF-8" in message or "not JSON" in message


@pytest.mark.parametrize("payload", [b'\xef\xbb\xbf{"v":1}', '\ufeff{"v":1}'])
def test_a_byte_order_mark_is_refused(payload):
    assert "byte order mark" in invalid("stop", payload)


def test_utf8_text_beyond_ascii_is_taken():
    assert request("estop", '{"v":1,"reason":"arrêt d\'urgence: 人"}'.encode("utf-8")).args["reason"] == "arrêt d'urgence: 人"


def nested(depth: int) -> str:
    """A payload whose arrays and objects nest `depth` deep, its own object included."""
    return '{"v":1,"x":' + "[" * (depth - 1) + "1" + "]" * (depth - 1) + "}"


def test_nesting_to_the_limit_is_parsed_and_one_level_more_is_refused():
    assert schema.parse_json(nested(schema.MAX_JSON_DEPTH), "t")["v"] == 1
    with pytest.raises(CommandError) as info:
        schema.parse_json(nested(schema.MAX_JSON_DEPTH + 1), "t")
    assert info.value.code == schema.E_INVALID
    assert f"nested deeper than {schema.MAX_JSON_DEPTH}" in info.value.message


@pytest.mark.parametrize("body", ["[" * 10_000, '{"a":' * 3000, "[" * 5000 + "]" * 5000, '[{"a":' * 2000])
def test_ten_thousand_levels_are_refused_before_json_loads_recurses(body):
    payload = '{"v":1,"x":' + body + "}"
    assert len(payload.encode()) <= MAX  # the depth refuses it, not the size
    assert "nested deeper than 8" in invalid("stop", payload)


def test_brackets_inside_strings_are_not_nesting():
    assert schema.parse_json('{"v":1,"x":"[[[[[[[[[[{{{{{{{{{"}', "t")["x"] == "[[[[[[[[[[{{{{{{{{{"
    escaped = r'{"v":1,"x":"\"[[[[[[[[[[\"","y":"\\"}'
    assert schema.parse_json(escaped, "t") == {"v": 1, "x": '"[[[[[[[[[["', "y": "\\"}
    # after an escaped backslash the string ends: the brackets that follow do nest
    with pytest.raises(CommandError, match="nested deeper"):
        schema.parse_json(r'{"v":1,"x":"\\","y":' + "[" * 9 + "]" * 9 + "}", "t")


def test_an_unterminated_string_is_not_json_whatever_brackets_follow():
    message = invalid("stop", '{"v":1,"x":"' + "[" * 20)
    assert "not JSON" in message


# ----------------------------------------------------------------------------------------
# The parse: keys and numbers


def test_duplicate_keys_are_refused_naming_the_key():
    assert "duplicate key 'v'" in invalid("stop", '{"v":1,"v":1}')
    assert "duplicate key 'depth_m'" in invalid("set_depth", '{"v":1,"depth_m":1.0,"depth_m":2.0}')
    payload = '{"v":1,"bed":{"length_m":5,"length_m":6,"width_m":2,"height_m":1},"position":{"x_m":1,"y_m":2,"h_m":3},"heading_rad":0}'
    assert "duplicate key 'length_m'" in invalid("set_truck", payload)


@pytest.mark.parametrize("literal", ["NaN", "Infinity", "-Infinity"])
def test_nan_and_infinity_literals_are_refused_naming_the_key(literal):
    message = invalid("set_depth", f'{{"v":1,"depth_m":{literal}}}')
    assert "cmd/set_depth: depth_m:" in message and literal in message
    assert "x_m:" in invalid("set_truck", f'{{"v":1,"position":{{"x_m":[{literal}]}}}}')


@pytest.mark.parametrize("literal", ["1e999", "-1e999", "2e308", "1" + "0" * 400 + ".5"])
def test_floats_beyond_the_float_range_are_refused_naming_the_key(literal):
    message = invalid("set_unload_speed", f'{{"v":1,"speed_pct":{literal}}}')
    assert "speed_pct:" in message and "beyond the range of a number" in message


def test_the_largest_float_parses_and_is_refused_by_its_range():
    message = invalid("set_unload_speed", '{"v":1,"speed_pct":1e308}')
    assert message.startswith("set_unload_speed: speed_pct: must be <= 100 %")


@pytest.mark.parametrize("digits", [21, 401, 5000])
def test_integers_of_more_than_twenty_digits_are_refused_naming_the_key(digits):
    message = invalid("set_depth", f'{{"v":1,"depth_m":-{"9" * digits}}}')
    assert f"depth_m: an integer of {digits} digits (at most 20)" in message


def test_an_integer_of_twenty_digits_parses_and_is_refused_by_its_range():
    assert schema.parse_json('{"v":1,"x":-99999999999999999999}', "t")["x"] == -(10**20 - 1)
    assert "must be <= 3 m" in invalid("set_depth", '{"v":1,"depth_m":99999999999999999999}')


def test_a_huge_integer_made_in_code_is_refused_as_a_number_without_overflow():
    with pytest.raises(CommandError) as info:
        schema.validate_args("set_depth", {"depth_m": 10**400}, LIMITS)
    assert info.value.code == schema.E_INVALID and info.value.message.startswith("set_depth: depth_m: must be finite")
    kind, why, _ = scalar_problem(-(10**400), float, {})
    assert kind == "type" and "1329 bits" in why


@pytest.mark.parametrize("value", [True, False, None, "1", [1.0], {"depth_m": 1.0}, [[[[1]]]]])
def test_a_number_of_another_type_is_refused_naming_the_field(value):
    with pytest.raises(CommandError) as info:
        schema.validate_args("set_depth", {"depth_m": value}, LIMITS)
    assert info.value.code == schema.E_INVALID and info.value.message.startswith("set_depth: depth_m: expected a number")


def test_the_version_is_checked_as_before():
    assert refusal("stop", b"").code == schema.E_VERSION
    assert refusal("stop", None).code == schema.E_VERSION
    assert refusal("stop", "{}").code == schema.E_VERSION
    for v in ("2", "0", "true", '"1"', "null"):
        assert refusal("stop", f'{{"v":{v}}}').code == schema.E_VERSION, v
    assert refusal("stop", "[1]").code == schema.E_INVALID
    assert refusal("stop", '{"v":1').code == schema.E_INVALID


# ----------------------------------------------------------------------------------------
# Ids, the operator of the key, the session


@pytest.mark.parametrize("bad", ["alice\n", "alice\r\n", "\nalice", "al ice", "alice\x00", "", "a" * 65, "a/b", "*", "alicé", 7, None])
def test_ids_are_matched_whole(bad):
    assert not schema.is_id(bad)
    if isinstance(bad, str):
        assert schema.OPERATOR_ID.match(bad) is None and schema.SESSION_ID.search(bad) is None


def test_the_legacy_path_still_takes_the_operator_from_the_payload_matched_whole():
    assert request("stop", '{"v":1,"operator":"alice"}', operator_id=None).operator_id == "alice"
    assert '"operator" must be the operator id' in invalid("estop", '{"v":1,"operator":"alice\\n"}', operator_id=None)
    assert '"operator"' in invalid("stop", '{"v":1}', operator_id=None)


def test_a_command_acts_as_the_operator_of_its_key():
    assert request("stop", '{"v":1}').operator_id == "alice"
    assert request("stop", '{"v":1,"operator":"alice"}').operator_id == "alice"
    assert request("estop", '{"v":1}', operator_id="a" * 64).operator_id == "a" * 64


@pytest.mark.parametrize("other", ['"bob"', '"alice\\n"', '"Alice"', '""', "1", "null", "true", '["alice"]'])
def test_a_payload_operator_other_than_the_key_s_is_refused_naming_operator(other):
    message = invalid("estop", f'{{"v":1,"operator":{other}}}')
    assert message.startswith('cmd/estop: "operator" = ') and "is not alice, the operator of the key" in message


@pytest.mark.parametrize("key_id", ["alice\n", "", "a" * 65, "a/b", "al*"])
def test_a_key_operator_that_is_not_an_id_is_refused(key_id):
    assert "the key's operator id" in invalid("stop", '{"v":1}', operator_id=key_id)


def test_enable_takes_a_session_id():
    assert request("enable", '{"v":1,"session":"0f3a9c5e1b"}').args == {"takeover": False, "session": "0f3a9c5e1b"}
    assert "session" not in request("enable", '{"v":1}').args
    assert request("enable", json.dumps({"v": 1, "session": "s" * 64})).args["session"] == "s" * 64


@pytest.mark.parametrize("bad", ["abc\n", "", "s" * 65, "a b", "a/b", "**", "$*", 7, None, True, ["abc"], {"id": "abc"}])
def test_enable_refuses_a_session_that_is_not_an_id_naming_it(bad):
    assert invalid("enable", json.dumps({"v": 1, "session": bad})).startswith("enable: session = ")


def test_lease_ms_is_still_checked():
    assert request("enable", '{"v":1,"lease_ms":300}').args["lease_ms"] == 300.0
    assert invalid("enable", '{"v":1,"lease_ms":301}').startswith("enable: lease_ms: must be <= 300 ms")


# ----------------------------------------------------------------------------------------
# The e-stop's reason


@pytest.mark.parametrize("reason", ["stop\n", "stop\r", "\x1b[2J", "a\x00b", "a\tb", "\x7f", "\x85", "\u2028", "\u2029", "\u202e", "\u200b",
                                    "\ufeff"])
def test_an_estop_reason_with_a_control_character_is_refused(reason):
    message = invalid("estop", json.dumps({"v": 1, "reason": reason}))
    assert message.startswith("estop: reason has a control character (U+")


def test_an_estop_reason_with_a_lone_surrogate_escape_is_refused():
    assert "U+D800" in invalid("estop", '{"v":1,"reason":"stop \\ud800"}')


def test_an_estop_reason_is_at_most_200_characters_of_text():
    assert request("estop", json.dumps({"v": 1, "reason": "x" * 200})).args["reason"] == "x" * 200
    assert invalid("estop", json.dumps({"v": 1, "reason": "x" * 201})).startswith("estop: reason must be a string of at most 200")
    assert invalid("estop", '{"v":1,"reason":7}').startswith("estop: reason must be a string")
    assert request("estop", '{"v":1}').args == {"reason": ""}


# ----------------------------------------------------------------------------------------
# Every verb's arguments, still taken when valid

POINT = {"x_m": 100.0, "y_m": 200.0, "h_m": 50.0}
BED = {"length_m": 5.1, "width_m": 2.2, "height_m": 1.2}
VALID = [
    ("enable", {"takeover": True, "lease_ms": 250, "session": "abc"}, {"takeover": True, "lease_ms": 250.0, "session": "abc"}),
    ("enable", {}, {"takeover": False}),
    ("disable", {}, {}),
    ("select_pattern", {"mode": "trench", "start": {"x_m": 100, "y_m": 200, "h_m": None}, "depth_m": 1.5, "soil": "difficult",
                        "tip_angle_rad": 0.5, "advance": True},
     {"mode": "trench", "start": {"x_m": 100.0, "y_m": 200.0}, "depth_m": 1.5, "soil": "difficult", "tip_angle_rad": 0.5, "advance": True}),
    ("select_pattern", {"mode": "floor", "start": POINT},
     {"mode": "floor", "start": POINT, "soil": "relatively-easy", "advance": False}),
    ("set_depth", {"depth_m": 3}, {"depth_m": 3.0}),
    ("set_truck", {"position": POINT, "heading_rad": -1.0, "bed": BED},
     {"position": POINT, "heading_rad": -1.0, "bed": {**BED, "side_height_m": schema.TruckSpec.side_height_m}}),
    ("set_unload_speed", {"speed_pct": 10}, {"speed_pct": 10.0}),
    ("load_survey", {"file": "/srv/surveys/drone 2026-12-18.las"}, {"file": "/srv/surveys/drone 2026-12-18.las", "las_axes": "EN"}),
    ("load_survey", {"file": "s.las", "name": "drone, 10:30", "las_axes": "NE"}, {"file": "s.las", "name": "drone, 10:30", "las_axes": "NE"}),
    ("end_pass", {}, {}),
    ("finish", {}, {"confirm": False}),
    ("finish", {"confirm": True}, {"confirm": True}),
    ("start", {}, {}),
    ("pause", {}, {}),
    ("resume", {}, {}),
    ("stop", {}, {}),
    ("estop", {"reason": "Person im Schwenkbereich"}, {"reason": "Person im Schwenkbereich"}),
    ("reset", {}, {}),
]


def test_every_verb_is_in_the_table():
    assert {verb for verb, _, _ in VALID} == set(schema.VERBS)


@pytest.mark.parametrize(("verb", "args", "expected"), VALID)
@pytest.mark.parametrize("operator_id", ["alice", None])
def test_every_verb_s_valid_arguments_are_taken(verb, args, expected, operator_id):
    got = request(verb, json.dumps({"v": 1, "operator": "alice", **args}).encode(), operator_id=operator_id)
    assert got == schema.Request(verb, "alice", expected)


# ----------------------------------------------------------------------------------------
# Queries


def test_a_query_goes_through_the_same_checks():
    assert schema.parse_query("terrain", '{"v":1,"step":4,"operator":"viewer-1"}') == {"step": 4}
    assert schema.parse_query("status", b"") == {}
    for payload, code, words in [
        (b'{"v":1,"step":1,"step":2}', schema.E_INVALID, "duplicate key 'step'"),
        (b'\xef\xbb\xbf{"v":1}', schema.E_INVALID, "byte order mark"),
        (padded('{"v":1}', MAX + 1), schema.E_TOO_LARGE, "at most"),
        ('{"v":1,"step":' + "[" * 9 + "]" * 9 + "}", schema.E_INVALID, "nested deeper"),
        ('{"v":1,"step":NaN}', schema.E_INVALID, "step: NaN"),
        ('{"v":1,"operator":"viewer\\n"}', schema.E_INVALID, '"operator" = '),
        ('{"v":1,"operator":5}', schema.E_INVALID, '"operator" = 5'),
    ]:
        with pytest.raises(CommandError) as info:
            schema.parse_query("terrain", payload)
        assert info.value.code == code and words in info.value.message, (payload, info.value)


# ----------------------------------------------------------------------------------------
# Arbitrary input: coded refusals, never another exception

CODES = {schema.E_INVALID, schema.E_VERSION, schema.E_TOO_LARGE, schema.E_UNKNOWN_VERB}
json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=20),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
    max_leaves=20,
)
JSONISH = '{}[]":,-+.0123456789eE \\ntrufalsNIy\x00\xe9'
payloads = st.one_of(
    st.binary(max_size=200),
    st.text(alphabet=JSONISH, max_size=200).map(lambda s: s.encode("utf-8")),
    json_values.map(lambda v: json.dumps(v).encode("utf-8")),
)


def outcome(verb: str, payload, operator_id: str | None):
    try:
        return schema.parse_request(verb, payload, LIMITS, operator_id=operator_id)
    except CommandError as exc:
        assert exc.code in CODES, exc
        return exc


@hsettings(max_examples=400, deadline=None, derandomize=True, database=None)
@given(verb=st.sampled_from(schema.VERBS + ("nope",)), payload=payloads, operator_id=st.sampled_from(["alice", None]))
def test_any_bytes_are_a_request_or_a_coded_refusal(verb, payload, operator_id):
    outcome(verb, payload, operator_id)


@st.composite
def requests(draw):
    verb = draw(st.sampled_from(schema.VERBS))
    keys = schema.ENVELOPE_KEYS + schema.ARG_KEYS[verb] + ("x",)
    obj = draw(st.dictionaries(st.sampled_from(keys), json_values, max_size=5))
    if draw(st.booleans()):
        obj["v"] = 1
    if draw(st.booleans()):
        obj["operator"] = "alice"
    return verb, json.dumps(obj).encode("utf-8")


@hsettings(max_examples=600, deadline=None, derandomize=True, database=None)
@given(req=requests(), operator_id=st.sampled_from(["alice", None]))
def test_any_json_values_of_a_verb_s_keys_are_a_request_or_a_coded_refusal(req, operator_id):
    verb, payload = req
    got = outcome(verb, payload, operator_id)
    if isinstance(got, schema.Request):
        assert got.verb == verb and got.operator_id == (operator_id or json.loads(payload)["operator"])
        assert set(got.args) <= set(schema.ARG_KEYS[verb])
        json.dumps(got.args, allow_nan=False)  # finite numbers and JSON values only


# ----------------------------------------------------------------------------------------
# The fuzz generator's payloads: every one refused, for the reason its fault makes


def parse(kind: str, name: str, payload: bytes):
    if kind == "cmd":
        return schema.parse_request(name, payload, LIMITS, operator_id=fuzzing.FUZZ_OPERATOR)
    return schema.parse_query(name, payload)


def refused(kind: str, name: str, payload: bytes) -> CommandError:
    try:
        got = parse(kind, name, payload)
    except CommandError as exc:
        return exc
    raise AssertionError(f"{kind}/{name} took {payload[:300]!r}: {got}")


REASONS = {
    "not_json": lambda e, name: e.code == schema.E_INVALID and ("not JSON" in e.message or "must be a JSON object" in e.message),
    "deep_nesting": lambda e, name: e.code == schema.E_TOO_LARGE or "nested deeper" in e.message,
    "huge_number": lambda e, name: e.code == schema.E_INVALID and any(
        w in e.message for w in ("digits (at most", "beyond the range", "is not a number a request may send")),
    "duplicate_key": lambda e, name: "duplicate key" in e.message,
    "bad_utf8": lambda e, name: "not UTF-8 at byte" in e.message,
    "byte_order_mark": lambda e, name: "byte order mark" in e.message,
    "not_utf8_encoding": lambda e, name: "not UTF-8" in e.message or "not JSON" in e.message,
    "oversized": lambda e, name: e.code == schema.E_TOO_LARGE,
    "bad_version": lambda e, name: e.code == schema.E_VERSION or "digits (at most" in e.message,
    "unknown_key": lambda e, name: "unknown key" in e.message,
    "bad_operator": lambda e, name: '"operator"' in e.message,
    "bad_argument": lambda e, name: e.code == schema.E_INVALID and (e.message.startswith(f"{name}: ") or "unknown key" in e.message),
}


def test_every_fault_has_its_reason():
    assert set(REASONS) == set(fuzzing.FAULTS)


@pytest.mark.parametrize("fault", sorted(fuzzing.FAULTS))
def test_every_fault_of_every_verb_and_query_is_refused_for_its_reason(fault):
    make = fuzzing.FAULTS[fault]
    for seed, (kind, name) in itertools.product(range(12), fuzzing.targets()):
        payload = make(random.Random(seed), kind, name)
        exc = refused(kind, name, payload)
        assert REASONS[fault](exc, name), (fault, kind, name, payload[:300], exc)


def test_thousands_of_generated_payloads_are_all_refused_with_coded_errors():
    counts = {schema.E_INVALID: 0, schema.E_VERSION: 0, schema.E_TOO_LARGE: 0}
    names = set()
    at_limit = 0
    for kind, name, payload in fuzzing.malformed_requests(seed=23, n=4000):
        exc = refused(kind, name, payload)
        counts[exc.code] += 1  # a KeyError: a code no malformed payload should get
        names.add((kind, name))
        at_limit += len(payload) == MAX
    assert names == set(fuzzing.targets())
    assert all(counts.values()), counts
    assert at_limit > 50


def test_the_generator_is_deterministic():
    first = list(fuzzing.malformed_requests(seed=7, n=300))
    assert first == list(fuzzing.malformed_requests(seed=7, n=300))
    assert first != list(fuzzing.malformed_requests(seed=8, n=300))


def test_the_generator_s_valid_requests_are_taken():
    assert {verb: set(args) for verb, args in fuzzing.VALID_ARGS.items()} == {v: set(k) for v, k in schema.ARG_KEYS.items()}
    assert set(fuzzing.VALID_QUERY_PARAMS) == set(schema.QUERIES)
    for verb, args in fuzzing.VALID_ARGS.items():
        payload = fuzzing.encode({"v": 1, "operator": fuzzing.FUZZ_OPERATOR, **args}).encode()
        assert parse("cmd", verb, payload).verb == verb
    for name, params in fuzzing.VALID_QUERY_PARAMS.items():
        assert parse("query", name, fuzzing.encode({"v": 1, **params}).encode()) == params


def test_the_docs_list_the_patterns_and_the_depth_range_the_verbs_take():
    """docs/operator-api.md's `select_pattern` row names exactly the modes the schema takes (the
    work cycle's, declared once in daemon.cycle.job) and the work cycle's depth range; loading,
    the cycle's own phases, is refused."""
    import re
    from pathlib import Path

    from daemon.cycle.job import JobRequest
    from daemon.shared.settings_schema import closed_range

    doc = (Path(__file__).resolve().parents[2] / "docs" / "operator-api.md").read_text()
    row = next(line for line in doc.splitlines() if line.startswith("| `select_pattern` |"))
    modes = re.search(r"`mode` \(one of ([^;)]*)", row).group(1)
    assert tuple(re.findall(r"`([a-z-]+)`", modes)) == schema.MODES
    low, high, unit = closed_range(JobRequest, "depth_m")
    assert f"`depth_m` ({low:g}-{high:g} {unit}, the work cycle's range" in row
    assert "loading" not in schema.MODES
    assert invalid("select_pattern", json.dumps({"v": 1, "mode": "loading", "start": POINT})).startswith("select_pattern: mode")


def test_select_pattern_takes_a_job_s_stretch_of_the_dig_line_within_its_bounds():
    """`extent_m` (issue 25's short jobs): taken within the job's 0.5-30 m and handed to the
    cycle's JobRequest; outside them refused naming the key; and the Zenoh scripted operator
    sends a job file's stretch, so the processes demo digs what lockstep digs."""
    from daemon.cycle.job import JobRequest
    from daemon.operator import work

    start = {"x_m": 11540.0, "y_m": 22620.0}
    args = request("select_pattern", json.dumps({"v": 1, "mode": "trench", "start": start, "extent_m": 2.0})).args
    assert args["extent_m"] == 2.0 and work.job_request(args).extent_m == 2.0
    assert "extent_m" not in request("select_pattern", json.dumps({"v": 1, "mode": "trench", "start": start})).args
    assert work.job_request(request("select_pattern", json.dumps({"v": 1, "mode": "trench", "start": start})).args).extent_m is None
    for bad in (0.2, 31.0):
        assert "extent_m" in invalid("select_pattern", json.dumps({"v": 1, "mode": "trench", "start": start, "extent_m": bad}))
    sent = work.select_pattern_args(JobRequest("trench", 11540.0, 22620.0, extent_m=2.0))
    assert sent["extent_m"] == 2.0
    assert work.job_request(request("select_pattern", json.dumps({"v": 1, **sent})).args) == JobRequest("trench", 11540.0, 22620.0, extent_m=2.0)


def test_backhoe_op_sends_a_job_s_stretch_and_its_automatic_depth_as_the_schema_takes_them():
    """`backhoe op select_pattern ... --extent --auto-depth --depth-min --depth-max` and `backhoe
    op set_depth D --no-auto-depth`: the payloads carry the keys docs/operator-api.md gives,
    and the schema takes them as sent; without the options nothing of them is sent."""
    import argparse

    from daemon.cli import op

    parser = argparse.ArgumentParser()
    op.register(parser.add_subparsers())

    def sent(*argv):
        a = parser.parse_args(["op", *argv])
        return a.verb if hasattr(a, "verb") else argv[0], op._arguments(a)

    _, args = sent("select_pattern", "trench", "--x", "11540", "--y", "22620", "--extent", "2", "--auto-depth",
                   "--depth-min", "0.1", "--depth-max", "0.6")
    assert args == {"mode": "trench", "start": {"x_m": 11540.0, "y_m": 22620.0}, "extent_m": 2.0, "auto_depth": True,
                    "depth_min_m": 0.1, "depth_max_m": 0.6}
    taken = request("select_pattern", json.dumps({"v": 1, **args})).args
    assert {k: taken[k] for k in ("extent_m", "auto_depth", "depth_min_m", "depth_max_m")} == \
        {"extent_m": 2.0, "auto_depth": True, "depth_min_m": 0.1, "depth_max_m": 0.6}
    _, args = sent("set_depth", "0.5", "--no-auto-depth")
    assert args == {"depth_m": 0.5, "auto_depth": False}
    assert request("set_depth", json.dumps({"v": 1, **args})).args["auto_depth"] is False
    assert sent("set_depth", "0.5")[1] == {"depth_m": 0.5}
    assert sent("select_pattern", "trench", "--x", "1", "--y", "2")[1] == {"mode": "trench", "start": {"x_m": 1.0, "y_m": 2.0}}
