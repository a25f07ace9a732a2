"""The job half of `backhoe demo` (see daemon/cli/demo.py for the command's description)."""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import threading
from pathlib import Path

from daemon.cli._common import load_settings, load_site
from daemon.cli._demo_processes import DemoProcesses, print_bus_loads, print_bus_timing, run_dir, tick_figures
from daemon.cli._processes import free_port
from daemon.cycle.phases import MOVING_PHASES

# The summary's keys (docs/work-cycle.md): what `--report` writes at least.
SUMMARY_KEYS = ("cycles", "mean_cycle_s", "best_cycle_s", "volume_m3", "m3_per_h", "truck_m3", "spilled_m3", "volume_unit",
                "ledger", "grade_rms_m", "grade_max_m", "overdig_max_m", "run_dir")
ASBUILT_FILE = "asbuilt.sqlite"  # in the run directory: the as-built store of the demo's passes (a rerun's: asbuilt-N.sqlite)
RUN_JOB_FILE = "job.toml"  # in the run directory: the job as run, its design and terrain resolved
DEFAULT_JOB = "demo-job.toml"
# The simulator's placement on the shipped example site, for the shipped sim file: its [pose]
# faces grid north, level (sim.settings.EXAMPLE_SITE_OVERRIDES less the terrain, which is the job's).
EXAMPLE_POSE_OVERRIDES = ("pose.heading_reference=grid", "pose.heading_rad=0.0", "pose.pitch_deg=0.0", "pose.roll_deg=0.0")


def _job_path(args: argparse.Namespace) -> Path:
    from daemon.shared.settings import CONFIG_DIR

    return Path(args.job) if args.job else CONFIG_DIR / DEFAULT_JOB


def run_job_file(job_path: Path, out: Path, design: str | None, terrain: str | None) -> Path:
    """The job to run, written to the run directory (RUN_JOB_FILE): the job file's with its
    design and terrain as absolute paths, `design` and `terrain` (paths as given on the command
    line) in their place when given. Raises ConfigError for a job file that does not load."""
    import tomllib

    from daemon.cycle.job import load_job_file
    from daemon.shared.errors import UsageError
    from daemon.shared.settings_schema import toml_value

    job = load_job_file(job_path)  # validated whole, its paths resolved from its folder
    paths = {"design": Path(design).resolve() if design else job.design_path.resolve(),
             "terrain": Path(terrain).resolve() if terrain else job.terrain_path.resolve()}
    for key, path in paths.items():
        if not path.is_file():
            raise UsageError(f"--{key} {path}: no such file")
    raw = tomllib.loads(job_path.read_text(encoding="utf-8"))
    raw.update({key: str(path) for key, path in paths.items()})
    lines = [f"# the job of {job_path.resolve()}, as `backhoe demo` ran it"]
    lines += [f"{k} = {toml_value(v)}" for k, v in raw.items() if not isinstance(v, dict)]
    for table, values in raw.items():
        if isinstance(values, dict):
            lines += ["", f"[{table}]"] + [f"{k} = {toml_value(v)}" for k, v in values.items()]
    path = out / RUN_JOB_FILE
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    load_job_file(path)  # the copy loads as the original did
    return path


def sim_overrides(args: argparse.Namespace, terrain: Path) -> list[str]:
    """The simulator file's overrides for the demo: the ground made from the job's `terrain`,
    the shipped file placed on the example site (a sim file of the user's stands where its
    [pose] says), and the seed."""
    placed = [] if args.sim else list(EXAMPLE_POSE_OVERRIDES)
    return [f'terrain.file="{terrain}"'] + placed + ([f"sim.seed={args.seed}"] if args.seed is not None else [])


def asbuilt_store(out: Path, continue_latest: bool) -> Path:
    """The run's as-built store in the run directory: a new one (ASBUILT_FILE, or asbuilt-2.sqlite,
    asbuilt-3.sqlite, ... when earlier runs left theirs), or the latest existing one when
    `continue_latest` (ASBUILT_FILE when there is none yet)."""
    stem, suffix = ASBUILT_FILE.rsplit(".", 1)
    names = [out / ASBUILT_FILE] + [out / f"{stem}-{n}.{suffix}" for n in range(2, 10000)]
    taken = [p for p in names if p.exists()]
    if continue_latest:
        return taken[-1] if taken else names[0]
    return next(p for p in names if not p.exists())


def _fmt(value, spec: str, unit: str = "") -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "--"
    return f"{value:{spec}}{unit}"


def status_line(status: dict) -> str:
    phase = status.get("phase", "?")
    number = status.get("phase_number")
    rem = status.get("remaining_m3")
    slow = "" if status.get("clock_speed", 1.0) >= 0.999 else f"  slowed to {100 * status['clock_speed']:.0f} %"
    stalled = "  STALLED" if status.get("stalled") else ""
    return (f"phase {number or '-'} {phase:<14s} cycle {status.get('cycle', 0):>2d}  loads {status.get('loads', 0):>2d}  "
            f"moved {status.get('moved_m3', 0.0):5.2f} m3  remaining {_fmt(rem, '5.2f', ' m3')}{slow}{stalled}")


def print_summary(summary: dict) -> None:
    print(f"  job {summary.get('state')}: {summary.get('reason') or ''}".rstrip())
    print(f"  cycles {summary['cycles']} ({summary.get('passes', summary['cycles'])} passes); cycle time mean "
          f"{_fmt(summary['mean_cycle_s'], '.1f', ' s')}, best {_fmt(summary['best_cycle_s'], '.1f', ' s')}")
    print(f"  moved {summary['volume_m3']:.2f} m3 (bank, the machine's measure), {_fmt(summary['m3_per_h'], '.0f', ' m3/h')}; "
          f"remaining above the design {_fmt(summary.get('remaining_m3'), '.2f', ' m3')}")
    ledger = summary.get("ledger") or {}
    if ledger:
        print(f"  the simulator's ledger (bank m3): removed {ledger['removed_m3']:.3f} = truck {ledger['truck_m3']:.3f} "
              f"+ spilled {ledger['spilled_m3']:.3f} + in the bucket {ledger['bucket_m3']:.3f} "
              f"(conservation error {ledger['conservation_error']:.1e})")
    fill = summary.get("fill_factor") or {}
    if fill.get("per_cycle"):
        print(f"  fill factor (load at the end of the scoop / heaped capacity {fill['capacity_m3']:g} m3, loose): mean "
              f"{fill['mean']:.2f}, per cycle " + " ".join(f"{f['fill_factor']:.2f}" for f in fill["per_cycle"]))
    print(f"  grade error against the design ({summary.get('grade_source', '')}): RMS {_fmt(summary['grade_rms_m'], '.3f', ' m')}, "
          f"max {_fmt(summary['grade_max_m'], '.3f', ' m')}; over-dig max {_fmt(summary['overdig_max_m'], '.3f', ' m')}")
    parts = summary.get("grade_parts") or {}
    if parts:
        print(f"  grade error normal to the design: RMS {_fmt(summary.get('grade_normal_rms_m'), '.3f', ' m')}; on the floor "
              f"RMS {_fmt(parts['floor']['rms_m'], '.3f', ' m')}, on the slopes {_fmt(parts['slopes']['normal_rms_m'], '.3f', ' m')} "
              f"normal ({_fmt(parts['slopes']['rms_m'], '.3f', ' m')} vertical)")
    order = [p.value for p in MOVING_PHASES]
    phases = summary.get("phase_median_s") or {}
    if phases:
        print("  phase medians: " + ", ".join(f"{name} {phases[name]:.1f} s" for name in order if name in phases))
    clock = summary.get("clock") or {}
    if clock:
        parts = []
        for name in order:
            a = clock.get(name)
            if a and a["s"] > 0:
                cause = max(a["slowed_by_s"], key=a["slowed_by_s"].get) if a["slowed_by_s"] else None
                parts.append(f"{name} {100 * a['mean_speed']:.0f} %" + (f" (mostly {cause})" if cause else ""))
        print("  plan clock, mean speed: " + ", ".join(parts))
    stalls = summary.get("stalls")
    if stalls:
        print(f"  stalled passes: {stalls} (the scripted operator eased the depth or ended the pass)")
    for line in summary.get("alarms", [])[:5]:
        print(f"  alarm: {line}")
    replay = Path(summary["run_dir"]) / "replay.html"
    if replay.exists():
        print(f"  3D replay: {replay} (offline; snapshot.png beside it; backhoe view {summary['run_dir']} redraws it)")
    asbuilt = summary.get("asbuilt") or {}
    if asbuilt.get("path"):
        trouble = ""
        if asbuilt.get("errors") or asbuilt.get("pending"):
            trouble = f", {asbuilt.get('pending', 0)} NOT recorded ({asbuilt.get('last_error')})"
        print(f"  as-built record: {asbuilt['path']}, {asbuilt.get('passes_written', 0)} passes{trouble} "
              f"(backhoe asbuilt info --store {asbuilt['path']})")
    print(f"  logs and reports: {summary['run_dir']}/")


def _write(summary: dict, out: Path, report: str | None) -> None:
    text = json.dumps(summary, indent=2, default=str) + "\n"
    (out / "summary.json").write_text(text)
    if report:
        Path(report).write_text(text)


def demo_job(args: argparse.Namespace) -> int:
    from daemon.cycle.job import load_job_file
    from sim import settings as sim_config

    settings = load_settings(args)
    out = run_dir(args)
    job_path = run_job_file(_job_path(args), out, args.design, args.terrain)
    terrain = load_job_file(job_path).terrain_path
    sim_config.load_file(args.sim, sim_overrides(args, terrain))  # the simulator file checked before anything starts
    if args.timeout is None:
        args.timeout = 1800.0
    asbuilt = asbuilt_store(out, args.continue_asbuilt)
    if args.lockstep:
        return _job_lockstep(settings, job_path, terrain, asbuilt, out, args)
    return _job_processes(settings, job_path, terrain, asbuilt, out, args)


def _job_lockstep(settings, job_path: Path, terrain: Path, asbuilt: Path, out: Path, args: argparse.Namespace) -> int:
    from daemon.lockstep import run_job_lockstep
    from sim import settings as sim_config

    sim_settings = sim_config.load_file(args.sim, sim_overrides(args, terrain))
    print(f"backhoe demo --lockstep: the job of {job_path} (terrain {terrain}), simulated clock")
    tty = sys.stdout.isatty()
    last = [0.0]

    def progress(t_s: float, cycle) -> None:
        line = f"  t={t_s:6.1f} s  {status_line(cycle.status())}"
        if tty:
            print(f"\r{line}", end="", flush=True)
        elif t_s - last[0] >= 10.0:
            last[0] = t_s
            print(line, flush=True)

    run = run_job_lockstep(settings, sim_settings, job_path, site=load_site(args), duration_s=args.timeout,
                           progress=progress, view_dir=out, asbuilt=asbuilt)
    if tty:
        print()
    summary = dict(run.summary, run_dir=str(out), grade_source="the simulator's terrain")
    print(f"  {summary['sim_seconds']:.0f} s simulated in {summary['wall_seconds']:.1f} s "
          f"({summary['realtime_factor']:.1f} x real time)")
    print_summary(summary)
    _write(summary, out, args.report)
    return 0 if summary["state"] == "done" else 1


DEMO_OPERATOR = "demo"  # the scripted operator's id (its deadman token backhoe/<m>/operator/demo)
CONNECT_TIMEOUT_S = 60.0  # for the daemon to load the job and open its operator interface
CONSOLE_PORT = 8080  # the demo's console, when the port is free (else any free one)
CONSOLE_OPERATOR = "console"  # the operator id of the console's login "operator"
CONSOLE_LOGINS = "console-login.txt"  # in the run directory, mode 0600: the console's passwords


def _start_console(procs: DemoProcesses, out: Path, endpoint: str, machine_id: str) -> str:
    """`backhoe console` beside the demo, a client of the daemon's router: a credentials file
    of its own in the run directory (an operator "operator", id CONSOLE_OPERATOR, and a
    "viewer", each with a new random password written to CONSOLE_LOGINS, mode 0600); the
    page's address."""
    import os
    import secrets
    import socket
    import subprocess

    from daemon.cli._processes import Child, backhoe_command
    from daemon.operator.console.auth import hash_password
    from daemon.shared.errors import BackhoeError

    passwords = {"operator": secrets.token_urlsafe(12), "viewer": secrets.token_urlsafe(12)}
    users = out / "console-users.toml"
    logins = out / CONSOLE_LOGINS
    for path, text in ((users, f'[users.operator]\nrole = "operator"\noperator_id = "{CONSOLE_OPERATOR}"\n'
                               f'password = "{hash_password(passwords["operator"])}"\n'
                               f'[users.viewer]\nrole = "viewer"\npassword = "{hash_password(passwords["viewer"])}"\n'),
                       (logins, "".join(f"{user} {password}\n" for user, password in passwords.items()))):
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
    with socket.socket() as probe:
        port = CONSOLE_PORT if probe.connect_ex(("127.0.0.1", CONSOLE_PORT)) != 0 else free_port()
    child = Child("console", backhoe_command() + ["console", "--credentials", str(users), "--connect", endpoint,
                                                  "--machine-id", machine_id, "--port", str(port)],
                  out / "console.log", stdout=subprocess.PIPE)
    procs.children.append(child)
    url = child.ready_line(CONNECT_TIMEOUT_S)
    if not url.startswith("http"):
        raise BackhoeError(f"the console did not start: {child.tail() or url}")
    return url


def _job_processes(settings, job_path: Path, terrain: Path, asbuilt: Path, out: Path, args: argparse.Namespace) -> int:
    from daemon.cycle.job import load_job_file
    from daemon.shared.errors import BackhoeError
    from daemon.operator.job_client import JobClient, connect_when_up
    from daemon.operator.client import OperatorClient
    from daemon.operator.session import OPERATOR_LEASE_MS, session_config
    from daemon.shared.settings import CONFIG_DIR

    job_file = load_job_file(job_path)  # the operator's decisions; the daemon reads the design and terrain
    procs = DemoProcesses(args, out, settings)
    sim_site = procs.sim_file + [x for o in sim_overrides(args, terrain) for x in ("--sim-set", o)]
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    print(f"backhoe demo: the job of {job_path} (terrain {terrain})")
    print(f"  CAN hubs (python-can-remote, loopback) {procs.hubs_line()}; logs in {out}/")
    print(f"  operator interface: Zenoh router in the daemon on {endpoint} (no scouting); "
          f"the scripted operator {DEMO_OPERATOR!r} is a client of it")

    def make_client() -> OperatorClient:
        conf = session_config("client", connect=[endpoint], config_file=CONFIG_DIR / "zenoh-client.json5",
                              lease_ms=OPERATOR_LEASE_MS)
        return OperatorClient(conf, settings.machine.id, DEMO_OPERATOR)

    script = client = None

    def line() -> str:
        sample = script.latest if script is not None else None
        if not sample:
            return "starting"
        if sample.get("cycle"):
            # the lifecycle and the controller when not the scripted operator's working ones: after
            # a takeover from the console, and a HOLD when its page closes
            lifecycle, controller = sample.get("lifecycle"), (sample.get("operator") or {}).get("controller")
            extra = "" if lifecycle == "ACTIVE" else f"  {lifecycle}"
            extra += "" if controller in (DEMO_OPERATOR, None) else f"  controller {controller}"
            return status_line(sample["cycle"]) + extra
        return f"lifecycle {sample.get('lifecycle')}"

    # the scripted operator's commands and replies go to its own log, not across the live line
    op_log = logging.getLogger("backhoe.operator.job")
    op_handler = logging.FileHandler(out / "operator.log", encoding="utf-8")
    op_handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))
    op_log.addHandler(op_handler)
    op_log.setLevel(logging.INFO)
    op_log.propagate = False
    rc = 1
    try:
        procs.start_hubs()
        procs.start_captures()
        sim = procs.start("sim", sim_site + ["--report", str(out / "sim-report.json"), "--trace", str(out)])
        run = procs.start("run", ["--job", str(job_path), "--zenoh", str(CONFIG_DIR / "zenoh-router.json5"),
                                  "--zenoh-listen", endpoint, "--report", str(out / "run-report.json"), "--view", str(out),
                                  "--asbuilt", str(asbuilt)])
        client = connect_when_up(make_client, CONNECT_TIMEOUT_S, alive=lambda: run.proc.poll() is None)
        console_url = _start_console(procs, out, endpoint, settings.machine.id)
        print(f"  console: {console_url} (in a browser; log in as 'operator' to direct the machine, with 'take over', "
              f"or as 'viewer'; the passwords are in {out / CONSOLE_LOGINS})", flush=True)
        taken_over = threading.Event()  # the console's operator took control: the demo goes on until --timeout or Ctrl-C
        client.subscribe("events", lambda ev: taken_over.set() if ev.get("kind") == "takeover" and ev.get("to") != DEMO_OPERATOR else None)
        script = JobClient(client, job_file.job, job_file.truck, job_file.unload_speed, finish=job_file.finish)
        script.start()
        finished = procs.wait(run, line, args.timeout, "job", print_every_s=10.0, poll_s=0.25,
                              done=lambda: script.finished and not taken_over.is_set())
        script.close()  # no further command; its token (the deadman) stays until the daemon has stopped
        records = _records_seen(client) if run.proc.poll() is None else None
        if run.proc.poll() is not None and not script.finished:
            raise BackhoeError(f"the daemon exited during the job (status {run.proc.returncode}): {run.tail()}")
        run_rc = procs.stop(run, sim)
        progress = script.report()
        if not finished:
            progress["reason"] = f"not finished within {args.timeout:g} s (--timeout)"
        report = json.loads((out / "run-report.json").read_text())
        sim_report = json.loads((out / "sim-report.json").read_text())
        outputs = sim_report.get("final_valve_outputs", {})
        blocked = all(abs(v) == 0.0 for v in outputs.values()) and bool(outputs)
        summary = _process_summary(report, progress, out, blocked, sim_report.get("ledger") or {})
        if (out / "replay.html").exists():
            summary["replay"] = {"html": str(out / "replay.html"), "png": str(out / "snapshot.png"), "trace": str(out / "trace.json")}
        summary["operator"] = {"endpoint": endpoint, "operator_id": DEMO_OPERATOR, "depth_eased": script.depth_eased,
                               "passes_ended": script.passes_ended, "design_confirmed": script.design_confirmed,
                               "terrain_confirmed": script.terrain_confirmed, "records_seen": records}
        summary["bus_timing"] = procs.bus_timing(settings)
        summary["bus_load"] = procs.bus_loads()
        summary["tick"] = tick_figures(report.get("timing", {}))
        print(f"  controller exited with status {run_rc}")
        print_summary(summary)
        print_bus_timing(summary["bus_timing"], report.get("timing", {}))
        print_bus_loads(summary["bus_load"])
        print(f"  valves after the controller stopped: {'all Blocked' if blocked else outputs}")
        _write(summary, out, args.report)
        rc = 0 if run_rc == 0 and blocked and summary["state"] == "done" else 1
    finally:
        if script is not None:
            script.close()
        if client is not None:
            client.close()
        procs.close()
        op_log.removeHandler(op_handler)
        op_log.propagate = True
        op_handler.close()
    return rc


def _records_seen(client) -> dict:
    """What the operator reads of the as-built record at the end of the work (query/records):
    the passes the store holds then (the writer may still have the last one in hand)."""
    from daemon.operator.schema import CommandError
    from daemon.operator.session import OperatorLinkError

    try:
        data = client.query("records", params={"since_pass_id": 2**31 - 1})["data"]
    except (CommandError, OperatorLinkError) as exc:
        return {"error": str(exc)}
    return {"passes_total": data["passes_total"], "cut_m3_total": data["cut_m3_total"], "store": data["store"]}


def _process_summary(report: dict, script: dict, out: Path, blocked: bool, ledger: dict) -> dict:
    """The summary from the daemon's report (the work cycle's account), the scripted
    operator's progress (`script`: state, reason, its start and end on the controller clock)
    and the simulator's ledger (its report's: where the soil went, bank m3)."""
    job = report.get("job", {})
    cycles = job.get("cycles", [])
    durations = [c["duration_s"] for c in cycles]
    volume = float(job.get("volume_m3", 0.0))
    t_work = (script.get("t_done_s") or script.get("t_last_s") or 0.0) - (script.get("t_started_s") or 0.0)
    grade = job.get("as_built_grade", {})
    return {
        "state": script.get("state"),
        "reason": script.get("reason"),
        "cycles": len(cycles),
        "passes": job.get("status", {}).get("passes"),
        "mean_cycle_s": job.get("mean_cycle_s"),
        "best_cycle_s": job.get("best_cycle_s"),
        "cycle_times_s": durations,
        "volume_m3": volume,
        "m3_per_h": volume / t_work * 3600.0 if t_work > 0 else None,
        "remaining_m3": job.get("remaining_m3"),
        "truck_m3": ledger.get("truck_m3"),
        "spilled_m3": ledger.get("spilled_m3"),
        "volume_unit": "m3 bank",
        "ledger": ledger,
        "grade_rms_m": grade.get("rms_m"),
        "grade_max_m": grade.get("max_m"),
        "grade_source": "the machine's as-built record",
        "overdig_max_m": report.get("overdig_max_m", 0.0),
        "tracking": job.get("tracking", {}),
        "stalls": job.get("stalls", 0),
        "phase_median_s": job.get("phase_median_s", {}),
        "clock": job.get("clock", {}),
        "alarms": report.get("alarms", []),
        "latency_ms": report.get("timing", {}).get("latency", {}),
        "valves_blocked_after_stop": blocked,
        "asbuilt": report.get("asbuilt", {}),
        "run_dir": str(out),
    }
