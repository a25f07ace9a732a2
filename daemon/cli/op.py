"""`backhoe op`: the operator's client of the Zenoh interface (docs/operator-api.md).

One subcommand per verb (``backhoe op enable``, ``backhoe op select_pattern trench --x ...``),
``backhoe op status``, ``backhoe op query NAME`` and ``backhoe op watch``, a live terminal
view of one machine (lifecycle, phase, joints, tip, alarms). A command prints its reply
(``--json`` for the raw JSON) and exits 0; a refused one prints ``backhoe: error: CODE:
message`` on stderr and exits 3 (4 when no machine answered).

The deadman: every command runs an operator session (its liveliness token and its
heartbeat) for as long as it runs, so the machine sees a live session of the operator who
sends it. A one-shot command exits at once, and with it its session: keep ``backhoe op watch
--operator-id ID`` running in a terminal of its own; a one-shot ``backhoe op enable`` then
binds control to the watch's session (the longest-live other session of the operator), and
without one to its own, so that the machine holds when the command exits.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

EXIT_REFUSED = 3
EXIT_NO_REPLY = 4


def register(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser("op", help="operate a machine over Zenoh (commands, status, live view)",
                            description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    conn = argparse.ArgumentParser(add_help=False)
    g = conn.add_argument_group("connection")
    g.add_argument("--connect", metavar="ENDPOINT", action="append", default=None,
                   help="Zenoh endpoint of the router (default tcp/127.0.0.1:7447; repeatable)")
    g.add_argument("--config", metavar="FILE", help="Zenoh client config (JSON5), e.g. config/zenoh-client.json5")
    g.add_argument("--machine-id", default="ex01", help="machine id: key space backhoe/<id>/ (default ex01)")
    g.add_argument("--operator-id", default=None,
                   help="your operator id (your keys backhoe/<machine>/op/<id>/; a site's ACL binds it to your --user); "
                        "default: your user name")
    g.add_argument("--user", help="Zenoh user name (user/password authentication)")
    g.add_argument("--password", help="Zenoh password (prefer --password-file)")
    g.add_argument("--password-file", metavar="FILE", help="file whose first line is the password")
    g.add_argument("--timeout", type=float, default=5.0, metavar="S", help="reply timeout (default 5 s)")
    g.add_argument("--json", action="store_true", help="print the raw JSON reply")
    verbs = parser.add_subparsers(dest="verb", metavar="VERB", required=True)

    def add(name: str, help_text: str, **kw) -> argparse.ArgumentParser:
        p = verbs.add_parser(name, parents=[conn], help=help_text, aliases=[name.replace("_", "-")] if "_" in name else [], **kw)
        p.set_defaults(func=_run, verb_name=name)
        return p

    p = add("enable", "take control, bound to the session that holds the deadman (a backhoe op watch of yours, "
                       "else this command's), and enable the machine")
    p.add_argument("--takeover", action="store_true", help="take control from the operator who holds it")
    add("disable", "disable the machine (valves Block)")
    p = add("select_pattern", "select the operation mode and the excavation start point (site frame)")
    from daemon.operator.schema import LAS_AXES, MODES, SOIL_CLASSES

    p.add_argument("mode", choices=MODES)
    p.add_argument("--x", type=float, required=True, metavar="M", help="start point X (northing), m")
    p.add_argument("--y", type=float, required=True, metavar="M", help="start point Y (easting), m")
    p.add_argument("--h", type=float, metavar="M", help="start point H (orthometric height), m (default: on the present terrain)")
    p.add_argument("--depth", type=float, metavar="M", help="depth of excavation, m")
    p.add_argument("--soil", choices=SOIL_CLASSES, help="soil class of seed Table 2 (default relatively-easy)")
    p.add_argument("--tip-angle", type=float, metavar="RAD", help="bucket tip angle, rad")
    p.add_argument("--advance", action="store_true",
                   help="let the machine go on to the next start point along the design by itself until the region reaches it")
    p.add_argument("--extent", type=float, metavar="M",
                   help="dig only this length of the dig line (0.5-30 m), centred on the start point (default: all the design in reach)")
    _auto_depth_options(p)
    p = add("set_depth", "change the depth of excavation (seed 2.3 (3))")
    p.add_argument("depth", type=float, metavar="M")
    _auto_depth_options(p)
    p = add("set_truck", "the dump truck: position, heading and bed")
    for k in ("x", "y", "h"):
        p.add_argument(f"--{k}", type=float, required=True, metavar="M",
                       help=f"truck bed centre {k.upper()}, m" if k != "h" else "ground height under the truck (site H), m")
    p.add_argument("--heading", type=float, required=True, metavar="RAD", help="truck heading, grid azimuth, rad")
    p.add_argument("--bed-length", type=float, required=True, metavar="M")
    p.add_argument("--bed-width", type=float, required=True, metavar="M")
    p.add_argument("--bed-height", type=float, required=True, metavar="M", help="bed floor above the ground, m")
    p.add_argument("--side-height", type=float, metavar="M", help="side boards above the bed floor, m (default 0.5)")
    p = add("set_unload_speed", "unloading speed (seed 2.3 (6))")
    p.add_argument("speed", type=float, metavar="PCT", help="10-100 %%")
    p = add("load_survey", "replace the present terrain, where a new survey covers it, by the survey (LAS/LAZ, "
                           "J-LandXML TIN or terrain grid file on the machine's computer): the next pass plans on it")
    p.add_argument("file", help="the survey file's name in the daemon's survey directory ([service] survey_dir), "
                                "or a relative path below it")
    p.add_argument("--name", help="the survey's name in the as-built record (default: the file's name)")
    p.add_argument("--las-axes", choices=LAS_AXES, help="a LAS file's x and y: EN (x easting, the default) or NE")
    add("end_pass", "end a stalled pass where the bucket is: on to the truck with what it holds")
    p = add("finish", "after the job's excavation: where the present terrain stands above the design, and the finishing "
                      "passes that would shape it; --confirm begins them")
    p.add_argument("--confirm", action="store_true", help="begin the finishing passes (without it nothing moves)")
    add("start", "start the work cycle")
    add("pause", "pause: HOLD, plan kept")
    add("resume", "resume after pause, takeover or deadman")
    add("stop", "stop the work (valves Block); with a work cycle the plan is dropped: select_pattern again")
    p = add("estop", "emergency stop (latched until reset); any operator may send it")
    p.add_argument("--reason", default="", help="free text")
    add("reset", "clear ESTOP / FAULT; the machine comes back INACTIVE")
    p = verbs.add_parser("status", parents=[conn], help="the machine's status (query/status)")
    p.set_defaults(func=_query, name="status")
    p = verbs.add_parser("query", parents=[conn], help="one query: config, design, terrain, records, status")
    p.add_argument("name")
    p.add_argument("--args", metavar="JSON", default=None,
                   help="the query's parameters as a JSON object (docs/operator-api.md \"Queries\"), e.g. "
                        "'{\"step\": 4, \"relative\": true}' for terrain, '{\"tin\": false}' for design, "
                        "'{\"since_pass_id\": 12}' for records")
    p.set_defaults(func=_query)
    p = verbs.add_parser("watch", parents=[conn], help="live view: lifecycle, phase, joints, tip, alarms")
    p.add_argument("--count", type=int, default=0, help="stop after N refreshes (default: until Ctrl-C)")
    p.add_argument("--interval", type=float, default=0.2, metavar="S", help="refresh period (default 0.2 s)")
    p.set_defaults(func=_watch)


def _client(args, operator: bool):
    import getpass

    from daemon.operator.client import OperatorClient
    from daemon.operator.session import OPERATOR_LEASE_MS, session_config

    password = args.password
    if args.password_file:
        with open(args.password_file, encoding="utf-8") as fh:
            password = fh.readline().rstrip("\n")
    connect = args.connect or ([] if args.config else ["tcp/127.0.0.1:7447"])
    conf = session_config("client", connect=connect, config_file=args.config, user=args.user, password=password,
                          lease_ms=OPERATOR_LEASE_MS)
    operator_id = (args.operator_id or args.user or getpass.getuser()) if operator else args.operator_id
    return OperatorClient(conf, args.machine_id, operator_id, timeout_s=args.timeout)


def _fail(exc) -> int:
    from daemon.operator.client import E_NO_REPLY
    from daemon.operator.session import OperatorLinkError

    if isinstance(exc, OperatorLinkError):
        print(f"backhoe: error: E_NO_REPLY: {exc}", file=sys.stderr)
        return EXIT_NO_REPLY
    print(f"backhoe: error: {exc.code}: {exc.message}", file=sys.stderr)
    return EXIT_NO_REPLY if exc.code == E_NO_REPLY else EXIT_REFUSED


def _auto_depth_options(p: argparse.ArgumentParser) -> None:
    """select_pattern's and set_depth's automatic depth (docs/work-cycle.md, "Automatic depth")."""
    p.add_argument("--auto-depth", action=argparse.BooleanOptionalAction, default=None,
                   help="let the machine change the depth itself from the excavation speed and stalls (set_depth: "
                        "absent leaves it as it is)")
    p.add_argument("--depth-min", type=float, metavar="M", help="the shallowest depth the machine may set, m")
    p.add_argument("--depth-max", type=float, metavar="M", help="the deepest depth the machine may set, m")


def _auto_depth_args(args) -> dict:
    out: dict = {}
    if args.auto_depth is not None:
        out["auto_depth"] = args.auto_depth
    if args.depth_min is not None:
        out["depth_min_m"] = args.depth_min
    if args.depth_max is not None:
        out["depth_max_m"] = args.depth_max
    return out


def _arguments(args) -> dict:
    v = args.verb_name
    if v == "enable":
        return {"takeover": args.takeover}
    if v == "select_pattern":
        start = {"x_m": args.x, "y_m": args.y}
        if args.h is not None:
            start["h_m"] = args.h
        out = {"mode": args.mode, "start": start}
        if args.advance:
            out["advance"] = True
        if args.depth is not None:
            out["depth_m"] = args.depth
        if args.soil:
            out["soil"] = args.soil
        if args.tip_angle is not None:
            out["tip_angle_rad"] = args.tip_angle
        if args.extent is not None:
            out["extent_m"] = args.extent
        return {**out, **_auto_depth_args(args)}
    if v == "set_depth":
        return {"depth_m": args.depth, **_auto_depth_args(args)}
    if v == "set_truck":
        bed = {"length_m": args.bed_length, "width_m": args.bed_width, "height_m": args.bed_height}
        if args.side_height is not None:
            bed["side_height_m"] = args.side_height
        return {"position": {"x_m": args.x, "y_m": args.y, "h_m": args.h}, "heading_rad": args.heading, "bed": bed}
    if v == "set_unload_speed":
        return {"speed_pct": args.speed}
    if v == "load_survey":
        out = {"file": args.file}
        if args.name:
            out["name"] = args.name
        if args.las_axes:
            out["las_axes"] = args.las_axes
        return out
    if v == "finish":
        return {"confirm": True} if args.confirm else {}
    if v == "estop":
        return {"reason": args.reason} if args.reason else {}
    return {}


def _run(args) -> int:
    from daemon.operator.schema import CommandError
    from daemon.operator.session import OperatorLinkError

    try:
        with _client(args, operator=True) as client:
            arguments = _arguments(args)
            if args.verb_name == "enable":
                arguments["session"] = _deadman_session(client)
            reply = client.command(args.verb_name, **arguments)
    except (CommandError, OperatorLinkError) as exc:
        return _fail(exc)
    if args.json:
        print(json.dumps(reply, indent=2))
    else:
        s = reply["state"]
        print(f"{args.verb_name}: ok ({reply['effect']}) {reply['note']}")
        print(f"  lifecycle {s['lifecycle']}  run {s['run']}  controller {s['controller']}  "
              f"hold {s['hold']}{' (' + s['hold_reason'] + ')' if s['hold_reason'] else ''}  estop {s['estop']}")
        cycle = s.get("cycle")
        if cycle:
            print(f"  work cycle: phase {cycle['phase']}  cycle {cycle['cycle']}  loads {cycle['loads']}  "
                  f"moved {_fmt(cycle['moved_m3'], '.2f')} m3  remaining {_fmt(cycle['remaining_m3'], '.2f')} m3"
                  + (f"  ({cycle['message']})" if cycle.get("message") else ""))
    return 0


def _deadman_session(client) -> str:
    """The session a one-shot `enable` binds control to: the operator's longest-live other
    session (a `backhoe op watch` holding the deadman), else this one, which ends with the
    command (the machine then holds: said on stderr)."""
    sessions = client.query("status")["data"].get("sessions", {}).get(client.operator_id, [])
    others = [s for s in sessions if s != client.session_id]
    if others:
        print(f"backhoe: the deadman is held by session {others[0]} of {client.operator_id} (backhoe op watch)", file=sys.stderr)
        return others[0]
    print(f"backhoe: no other live session of {client.operator_id}: the deadman ends with this command and the "
          "machine holds; run `backhoe op watch` to hold it", file=sys.stderr)
    return client.session_id


def _query(args) -> int:
    from daemon.shared.errors import UsageError
    from daemon.operator.schema import CommandError
    from daemon.operator.session import OperatorLinkError

    params = {}
    if getattr(args, "args", None):
        try:
            params = json.loads(args.args)
        except ValueError as exc:
            raise UsageError(f"--args: not JSON ({exc})") from exc
        if not isinstance(params, dict):
            raise UsageError("--args must be a JSON object, e.g. '{\"step\": 4}'")
    try:
        with _client(args, operator=False) as client:
            reply = client.query(args.name, params=params)
    except (CommandError, OperatorLinkError) as exc:
        return _fail(exc)
    print(json.dumps(reply if args.json else reply["data"], indent=2))
    return 0


def _fmt(x, spec: str = ".3f") -> str:
    return "-" if x is None else format(x, spec)


def render(state: dict, events: list[dict]) -> str:
    """The watch view of one telemetry sample (plain text, one screen)."""
    op = state.get("operator", {})
    lines = [
        f"backhoe/{state.get('machine')}  seq {state.get('seq')}  {time.strftime('%H:%M:%S', time.localtime(state.get('stamp_unix_s', 0)))}",
        f"lifecycle {state.get('lifecycle')}  phase {state.get('phase')}  controller {op.get('controller')}  "
        f"operators {','.join(op.get('operators', [])) or '-'}",
        f"hold {op.get('hold')} {op.get('hold_reason') or ''}  estop {op.get('estop')}",
    ]
    joints = state.get("joints") or {}
    for name, j in joints.items():
        lines.append(f"  {name:<7} {_fmt(j.get('angle_rad'), '+.4f')} rad  {_fmt(j.get('rate_rad_s'), '+.3f')} rad/s")
    tb, ts = state.get("tip_body"), state.get("tip_site")
    if tb:
        lines.append(f"tip body  x {_fmt(tb['x_m'])}  z {_fmt(tb['z_m'])}  phi {_fmt(tb['phi_rad'])}")
    if ts:
        lines.append(f"tip site  X {_fmt(ts['x_m'])}  Y {_fmt(ts['y_m'])}  H {_fmt(ts['h_m'])}")
    gnss = state.get("gnss")
    if gnss:
        lines.append(f"gnss {gnss.get('fix')}  design_ok {gnss.get('design_ok')} {gnss.get('reason') or ''}")
    cycle, loads = state.get("cycle"), state.get("loads")
    if cycle:
        lines.append(f"work cycle: phase {cycle.get('phase_number') or '-'} {cycle.get('phase')}  cycle {cycle.get('cycle')}  "
                     f"segment {cycle.get('segment') or '-'}  clock {_fmt(cycle.get('clock_speed'), '.2f')}"
                     + ("  STALLED" if cycle.get("stalled") else "") + (f"  {cycle['message']}" if cycle.get("message") else ""))
    if loads:
        lines.append(f"loads {loads.get('truck_loads')}  moved {_fmt(loads.get('moved_m3'), '.2f')} m3  "
                     f"remaining {_fmt(loads.get('remaining_m3'), '.2f')} m3")
    intent = state.get("intent") or {}
    pattern = intent.get("pattern") or {}
    lines.append(f"pattern {pattern.get('mode', '-')}  depth {_fmt(intent.get('depth_m'), '.2f')} m  "
                 f"unload {_fmt(intent.get('unload_speed_pct'), '.0f')} %  truck {'set' if intent.get('truck') else '-'}")
    faults = state.get("faults") or []
    lines.append("alarms: " + ("; ".join(faults[:3]) if faults else (state.get("alarm") or "none")))
    for e in events[-5:]:
        lines.append(f"  event {e.get('kind')} {json.dumps({k: v for k, v in e.items() if k not in ('v', 'machine', 'kind', 'stamp_unix_s')})}")
    return "\n".join(lines)


def _watch(args) -> int:
    import collections
    import threading

    from daemon.operator.schema import CommandError
    from daemon.operator.session import OperatorLinkError

    latest: list[dict] = []
    events: collections.deque = collections.deque(maxlen=20)
    fresh = threading.Event()

    def on_state(sample: dict) -> None:
        latest[:] = [sample]
        fresh.set()

    try:
        with _client(args, operator=args.operator_id is not None) as client:
            client.subscribe("state", on_state)
            client.subscribe("events", events.append)
            n = 0
            tty = sys.stdout.isatty()
            while args.count <= 0 or n < args.count:
                if not fresh.wait(max(args.timeout, 1.0)):
                    print(f"(no telemetry from backhoe/{args.machine_id}/state for {args.timeout:g} s)", flush=True)
                    continue
                fresh.clear()
                text = render(latest[0], list(events))
                print(("\x1b[H\x1b[2J" if tty else "") + text + ("" if tty else "\n"), flush=True)
                n += 1
                time.sleep(args.interval)
    except (CommandError, OperatorLinkError) as exc:
        return _fail(exc)
    except KeyboardInterrupt:
        return 0
    return 0
