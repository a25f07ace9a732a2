"""Zenoh sessions of the operator interface: their configuration, opening one, and the key
space of one machine (docs/operator-api.md "Key space" and "Sessions and the deadman").

The daemon's side (`daemon.operator.server`) and the operators' (`daemon.operator.client`)
both open their sessions here. Multicast scouting is always off: the endpoints are explicit
(DESIGN.md), e.g. tcp/127.0.0.1:7447. The deadman is the session's heartbeat, which the
machine times (`daemon.operator.presence`); an operator's session has a lease of
OPERATOR_LEASE_MS, so that its token goes soon after a cut link.
"""

from __future__ import annotations

import json
from pathlib import Path

import zenoh

from daemon.shared.errors import BackhoeError, ConfigError

OPERATOR_KEEP_ALIVE = 4  # keep-alives per lease (one every quarter of it)
# The Zenoh lease an operator's session announces: not the deadman (the heartbeat is), short
# enough that a cut link drops the session and its token within a second, long enough that a
# busy computer does not drop a live one (300 ms did, under load).
OPERATOR_LEASE_MS = 1000


def keys(machine_id: str) -> dict[str, str]:
    """The key expressions of one machine (docs/operator-api.md "Key space"): the machine's
    own (`state`, `events`, `query`), and the operators' under ``op/<operator_id>/``, where
    the router's ACL binds an operator id to its login: `op_cmd` (commands as that operator),
    `op_sessions` (each session's liveliness token), `op_heartbeats` (each session's
    heartbeat); `legacy_cmd` is revision 6's command key (only `estop` is still taken there)."""
    base = f"backhoe/{machine_id}"
    return {
        "base": base,
        "state": f"{base}/state",
        "events": f"{base}/events",
        "query": f"{base}/query/*",
        "op_cmd": f"{base}/op/*/cmd/*",
        "op_sessions": f"{base}/op/*/session/*",
        "op_heartbeats": f"{base}/op/*/heartbeat/*",
        "legacy_cmd": f"{base}/cmd/*",
    }


def operator_keys(machine_id: str, operator_id: str, session_id: str) -> dict[str, str]:
    """One operator session's own keys: `cmd` (the prefix of its commands, ``cmd/<verb>``
    after it), `session` (its liveliness token) and `heartbeat` (its heartbeat puts)."""
    base = f"backhoe/{machine_id}/op/{operator_id}"
    return {"cmd": f"{base}/cmd", "session": f"{base}/session/{session_id}", "heartbeat": f"{base}/heartbeat/{session_id}"}


def parse_operator_key(key: str) -> tuple[str, str, str] | None:
    """(operator id, kind, last chunk) of a key ``backhoe/<m>/op/<operator_id>/<kind>/<x>``
    (kind: cmd, session or heartbeat), or None for any other shape."""
    parts = key.split("/")
    if len(parts) != 6 or parts[0] != "backhoe" or parts[2] != "op":
        return None
    return parts[3], parts[4], parts[5]


def session_config(
    mode: str = "client",
    connect: list[str] | tuple[str, ...] = (),
    listen: list[str] | tuple[str, ...] = (),
    config_file: str | Path | None = None,
    user: str | None = None,
    password: str | None = None,
    lease_ms: int | None = None,
) -> zenoh.Config:
    """A Zenoh configuration: from `config_file` (JSON5) if given, then the arguments on top.
    Multicast scouting is always switched off: endpoints are explicit (DESIGN.md)."""
    try:
        conf = zenoh.Config.from_file(str(config_file)) if config_file else zenoh.Config()
        if mode and (config_file is None or mode != "client" or not connect):
            conf.insert_json5("mode", json.dumps(mode))
        if connect:
            conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
        if listen:
            conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
        conf.insert_json5("scouting/multicast/enabled", "false")
        if user is not None:
            conf.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
            conf.insert_json5("transport/auth/usrpwd/password", json.dumps(password or ""))
        if lease_ms is not None:
            conf.insert_json5("transport/link/tx/lease", str(int(lease_ms)))
            conf.insert_json5("transport/link/tx/keep_alive", str(OPERATOR_KEEP_ALIVE))
    except Exception as exc:  # zenoh.ZError and OSError: one line for the user
        raise ConfigError(f"zenoh config {config_file or '<arguments>'}: {exc}") from exc
    return conf


def open_session(conf: zenoh.Config) -> zenoh.Session:
    try:
        return zenoh.open(conf)
    except Exception as exc:
        raise OperatorLinkError(f"zenoh: cannot open the session: {exc}") from exc


class OperatorLinkError(BackhoeError):
    """No Zenoh session, or no reply where one was due (client side)."""
