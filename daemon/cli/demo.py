"""`backhoe demo`: the controller and the simulated machine, as separate processes on a CAN bus.

By default a whole job (config/demo-job.toml): the simulator stands on the shipped example
site, and the daemon (`backhoe run --job FILE --zenoh`) serves the operator interface from
an embedded Zenoh router on 127.0.0.1 (a free port, multicast scouting off); the demo's
scripted operator, a real Zenoh client of that interface (docs/operator-api.md), enables the
machine, sets the truck, selects the pattern and starts, and eases the depth of a stalled
pass. The work cycle digs the example trench's stretch in front of the machine (seed 2.3:
travel to the start point, excavate, swing to the truck, bring the bucket to the unloading
position, unload; again along the design until the region reaches it), under closed-loop
control through ISO 11783-7 valve commands. A live line (from the machine's telemetry) shows
the phase, the cycle, m3 moved and m3 remaining; then a summary: cycles, mean and best cycle
time, m3/h, grade error (the machine's as-built record against the design), over-dig, and
where the logs and reports were written. ``--report FILE`` writes the summary as JSON.
``--lockstep`` runs the same job in one process on a simulated clock, faster than real
time, with the scripted operator in the control tick; its grade figures are the
simulator's true terrain against the design.

``--moves FILE`` runs joint-space moves instead (config/demo-moves.toml: the boom, arm,
bucket and swing brought to each pose and held), with the final pose error and latency.
Everything is stopped in order (controller first, which Blocks every valve) and the valve
state after the controller stopped is reported.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

from daemon.cli._common import add_machine_options, load_settings

# The simulator's time to write the 3D replay (trace, HTML, PNG) after SIGTERM.
SIM_STOP_S = 30.0
DEFAULT_MOVES = "demo-moves.toml"
BUS_CAPTURE = "bus.log"  # in the run directory: the bus as a listener on the hub saw it
DEFAULT_JOB = "demo-job.toml"


def register(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser("demo", help="run the controller against the simulator (CAN hub, sim, run)",
                            description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_machine_options(parser)
    parser.add_argument("--moves", nargs="?", const="", metavar="FILE",
                        help="joint moves instead of the job (default file: the shipped config/demo-moves.toml)")
    parser.add_argument("--job", metavar="FILE", help="job file (default: the shipped config/demo-job.toml)")
    parser.add_argument("--report", metavar="FILE", help="write the job's summary as JSON to FILE")
    parser.add_argument("--out", metavar="DIR", help="run directory for logs and reports (default: runs/demo-<time>)")
    parser.add_argument("--lockstep", action="store_true", help="one process, simulated clock, faster than real time")
    parser.add_argument("--seed", type=int, default=None, help="simulator seed")
    parser.add_argument("--timeout", type=float, default=None, metavar="S",
                        help="give up after S seconds (default 120 for moves, 1800 for a job)")
    parser.set_defaults(func=_demo)


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def backhoe_command() -> list[str]:
    """How to start another `backhoe` process with this same installation."""
    script = Path(sys.executable).with_name("backhoe")
    if script.exists():
        return [str(script)]
    return [sys.executable, "-c", "import sys; from daemon.cli import main; sys.exit(main())"]


class Child:
    """A child process with its output in a log file, stopped with SIGTERM (or `stop_signal`)
    then SIGKILL."""

    def __init__(self, name: str, argv: list[str], log_path: Path, stdout=None, stop_signal: int = signal.SIGTERM):
        self.name = name
        self.log_path = log_path
        self.stop_signal = stop_signal
        self._log = open(log_path, "w", encoding="utf-8")
        self.proc = subprocess.Popen(
            argv,
            stdout=stdout if stdout is not None else self._log,
            stderr=self._log,
            stdin=subprocess.DEVNULL,
            text=True,
        )

    def stop(self, timeout_s: float = 3.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(self.stop_signal)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._log.close()
        return self.proc.returncode

    def tail(self, lines: int = 5) -> str:
        try:
            return "\n".join(self.log_path.read_text(encoding="utf-8").splitlines()[-lines:])
        except OSError:
            return ""


class DemoProcesses:
    """The demo's processes on one loopback CAN hub: the hub first, then `backhoe sim` and
    `backhoe run` with the bus, recording and state options of the run directory; `wait`
    keeps a live line while `run` works; `stop` stops run first (it Blocks every valve),
    then sim, and `close` whatever is left."""

    def __init__(self, args: argparse.Namespace, out: Path):
        from daemon.settings import HUB_TOLERANCE_OVERRIDES

        self.out = out
        self.cmd = backhoe_command()
        self.port = free_port()
        self.url = f"ws://127.0.0.1:{self.port}/"
        bus = ["--set", "can.interface=remote", "--set", f"can.channel={self.url}"]
        bus += [x for o in HUB_TOLERANCE_OVERRIDES for x in ("--set", o)]
        bus += ["--set", f"service.recording_dir={out / 'can'}", "--set", f"service.state_dir={out / 'state'}"]
        machine = ["--machine", args.machine] if args.machine else []
        self.common = machine + [x for o in args.overrides for x in ("--set", o)] + bus
        self.seed = ["--seed", str(args.seed)] if args.seed is not None else []
        self.children: list[Child] = []

    def start_hub(self) -> Child:
        from daemon.errors import BackhoeError

        hub = self._child("hub", ["can", "hub", "--port", str(self.port)], stdout=subprocess.PIPE)
        ready = hub.proc.stdout.readline().strip()
        if ready != self.url:
            raise BackhoeError(f"the CAN hub did not start: {hub.tail() or ready}")
        return hub

    def start(self, name: str, options: list[str]) -> Child:
        """`backhoe NAME` with the common options, then `options`."""
        return self._child(name, [name] + self.common + options)

    def start_capture(self) -> Child:
        """A passive listener on the hub, recording every frame with its own clock to
        bus.log (`python -m can.logger`, candump format): what `backhoe can timing` reads."""
        argv = [sys.executable, "-m", "can.logger", "-i", "remote", "-c", self.url, "-f", str(self.out / BUS_CAPTURE)]
        child = Child("capture", argv, self.out / "capture.log", stop_signal=signal.SIGINT)
        self.children.append(child)
        return child

    def bus_timing(self, settings) -> dict | None:
        """The capture's valve-command and heartbeat periods (`drivers.timing`), or None."""
        from daemon.cli.can import bus_timing
        from drivers.timing import read_capture

        try:
            periods = bus_timing(settings, read_capture(self.out / BUS_CAPTURE))
        except (OSError, ValueError):
            return None
        return {k: p.to_dict() for k, p in periods.items() if not k.startswith("encoder")}

    def _child(self, name: str, argv: list[str], stdout=None) -> Child:
        child = Child(name, self.cmd + argv, self.out / f"{name}.log", stdout=stdout)
        self.children.append(child)
        return child

    def wait(self, run: Child, line, timeout_s: float, what: str, print_every_s: float, poll_s: float,
             done=None) -> bool:
        """Until `run` exits (or `done()` turns true): `line()` redrawn on a terminal (a line
        every `print_every_s` otherwise); an error when another child exits. When `timeout_s`
        passes: an error, or, with `done` given, False (the caller reports how far it got)."""
        from daemon.errors import BackhoeError

        tty = sys.stdout.isatty()
        t0 = time.monotonic()
        last_print = 0.0
        while run.proc.poll() is None and not (done is not None and done()):
            now = time.monotonic() - t0
            if now > timeout_s:
                if done is not None:
                    if tty:
                        print()
                    return False
                raise BackhoeError(f"the {what} did not finish within {timeout_s:g} s; see {self.out}/run.log")
            for child in self.children:
                if child is not run and child.proc.poll() is not None:
                    raise BackhoeError(f"{child.name} exited early (status {child.proc.returncode}): {child.tail()}")
            text = f"  t={now:6.1f} s  {line()}"
            if tty:
                print(f"\r{text}", end="", flush=True)
            elif now - last_print >= print_every_s:
                print(text, flush=True)
                last_print = now
            time.sleep(poll_s)
        if tty:
            print()
        return True

    def stop(self, run: Child, sim: Child) -> int:
        """Stop the controller, let the valve nodes report what they do with no controller,
        then stop the simulator and the bus capture; the controller's exit status."""
        run_rc = run.stop()
        time.sleep(0.5)
        sim.stop(timeout_s=SIM_STOP_S)  # it writes the 3D replay on the way out
        for child in self.children:
            if child.name == "capture":
                child.stop()
        return run_rc

    def close(self) -> None:
        for child in reversed(self.children):
            child.stop()


class BusMonitor:
    """A passive listener on the hub: the joint angles and valve commands seen on the bus."""

    def __init__(self, settings, url: str, interface: str = "remote"):
        import can

        from drivers.bus import from_message
        from drivers.codec import EncoderReading, ValveCommandReading
        from drivers.machine import codec_for

        self._from_message = from_message
        self._types = (EncoderReading, ValveCommandReading)
        self.codec = codec_for(settings)
        self.joint_of_node = {j.encoder_node: n for n, j in settings.joints.items()}
        self.joint_of_valve = {j.valve: n for n, j in settings.joints.items()}
        self.angles: dict[str, float] = {}
        self.flows: dict[str, float] = {}
        self.frames = 0
        self.bus = can.Bus(interface=interface, channel=url)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="monitor", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        encoder_type, command_type = self._types
        while not self._stop.is_set():
            msg = self.bus.recv(0.1)
            if msg is None:
                continue
            frame = self._from_message(msg)
            if frame is None:
                continue
            self.frames += 1
            reading = self.codec.decode(frame, time.monotonic())
            if isinstance(reading, encoder_type) and reading.node_id in self.joint_of_node:
                self.angles[self.joint_of_node[reading.node_id]] = reading.angle_rad
            elif isinstance(reading, command_type) and reading.valve in self.joint_of_valve:
                sign = {1: 1.0, 2: -1.0}.get(int(reading.state), 0.0)
                self.flows[self.joint_of_valve[reading.valve]] = sign * reading.flow_pct

    def line(self) -> str:
        from daemon.settings import JOINT_NAMES

        parts = []
        for name in JOINT_NAMES:
            angle = self.angles.get(name)
            flow = self.flows.get(name, 0.0)
            text = f"{name} {angle:+.3f}" if angle is not None else f"{name}   --  "
            parts.append(f"{text} ({flow:+4.0f}%)")
        return "  ".join(parts)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
        self.bus.shutdown()


def tick_figures(timing: dict) -> dict:
    """The run report's tick figures a summary keeps: compute and lateness, overruns, stalls."""
    keep = ("ticks", "deadline_ticks", "overruns", "slow_ticks", "host_stalls", "compute", "lateness", "interval")
    return {k: timing.get(k) for k in keep}


def print_bus_timing(periods: dict | None, timing: dict) -> None:
    """Two lines: the controller's tick (compute per tick, lateness against its schedule) and
    the bus as the capture saw it (valve commands, heartbeat)."""
    c, late = timing.get("compute", {}), timing.get("lateness", {})
    if c.get("n"):
        print(f"  control tick: compute median {c['median_ms']:.2f} ms, p99 {c['p99_ms']:.2f}, max {c['max_ms']:.2f} of "
              f"{timing['ticks']} ticks; late (> half a period) {timing.get('overruns', 0)}, slow (> 3 ms) "
              f"{timing.get('slow_ticks', 0)} of which host stalls {timing.get('host_stalls', 0)}; lateness p99 "
              f"{late.get('p99_ms', 0.0):.2f} ms")
    if not periods:
        return
    valves = [p for k, p in periods.items() if k.startswith("valve command")]
    beat = periods.get("heartbeat")
    if valves and valves[0].get("mean_ms") is not None:
        worst = max(valves, key=lambda p: p["max_ms"])
        print(f"  on the bus (a listener on the hub): valve commands every {worst['mean_ms']:.3f} ms mean, p99 "
              f"{worst['p99_ms']:.2f}, max {worst['max_ms']:.2f} ms, {sum(p['gaps'] for p in valves)} gaps over 3 periods"
              + (f"; heartbeat every {beat['mean_ms']:.2f} ms mean, max {beat['max_ms']:.2f} ms" if beat and beat.get("mean_ms") else ""))


def _run_dir(args: argparse.Namespace) -> Path:
    path = Path(args.out) if args.out else Path("runs") / time.strftime("demo-%Y%m%d-%H%M%S")
    path.mkdir(parents=True, exist_ok=True)
    return path


def _moves_path(args: argparse.Namespace) -> Path:
    from daemon.settings import CONFIG_DIR

    return Path(args.moves) if args.moves else CONFIG_DIR / DEFAULT_MOVES


def _print_moves(moves, reached_s: list[float], final: dict[str, float]) -> None:
    for i, move in enumerate(moves, start=1):
        targets = ", ".join(f"{n} {v:+.3f}" for n, v in move.setpoints().items())
        took = f"reached in {reached_s[i - 1]:.2f} s" if i <= len(reached_s) else "NOT reached"
        print(f"  move {i}: {targets} rad: {took}")
    last = {}
    for move in moves:
        last.update(move.setpoints())
    errors = ", ".join(f"{n} {1e3 * abs(final.get(n, math.nan) - v):.1f} mrad" for n, v in last.items())
    print(f"  final pose error: {errors}")


def _demo(args: argparse.Namespace) -> int:
    if args.moves is None:
        from daemon.cli._demo_job import demo_job

        return demo_job(args)
    return _demo_moves(args)


def _demo_moves(args: argparse.Namespace) -> int:
    from daemon.operator.script import load_moves

    if args.timeout is None:
        args.timeout = 120.0
    settings = load_settings(args)
    moves_path = _moves_path(args)
    moves = load_moves(moves_path, settings)
    out = _run_dir(args)
    if args.lockstep:
        return _demo_lockstep(settings, moves, out, args)

    procs = DemoProcesses(args, out)
    print(f"backhoe demo: {len(moves)} joint moves from {moves_path}")
    print(f"  CAN hub {procs.url} (python-can-remote, loopback), logs in {out}/")
    monitor = None
    rc = 1
    try:
        procs.start_hub()
        procs.start_capture()
        sim = procs.start("sim", procs.seed + ["--report", str(out / "sim-report.json"), "--trace", str(out)])
        monitor = BusMonitor(settings, procs.url)
        run = procs.start("run", ["--moves", str(moves_path), "--exit-when-done", "--report", str(out / "run-report.json")])
        procs.wait(run, monitor.line, args.timeout, "demo", print_every_s=2.0, poll_s=0.1)
        run_rc = procs.stop(run, sim)
        report = json.loads((out / "run-report.json").read_text())
        sim_report = json.loads((out / "sim-report.json").read_text())
        print(f"  controller exited with status {run_rc}; moves {report['script'].get('state')}")
        _print_moves(moves, report["script"].get("reached_s", []), report["final_angles_rad"])
        lat = report["timing"]["latency"]
        if lat.get("n"):
            print(f"  sensor-to-valve latency in the controller: median {lat['median_ms']:.3f} ms, p99 {lat['p99_ms']:.3f} ms "
                  f"over {report['timing']['ticks']} ticks")
        loop = sim_report["loop_latency"]
        if loop.get("n"):
            print(f"  encoder burst to first valve frame, seen by the machine (through the hub): median "
                  f"{loop['median_ms']:.2f} ms, p99 {loop['p99_ms']:.2f} ms")
        outputs = sim_report.get("final_valve_outputs", {})
        blocked = all(abs(v) == 0.0 for v in outputs.values()) and bool(outputs)
        print(f"  valves after the controller stopped: {'all Blocked' if blocked else outputs}")
        timing = procs.bus_timing(settings)
        print_bus_timing(timing, report["timing"])
        summary = {
            "moves": report["script"],
            "latency_ms": lat,
            "machine_loop_latency_ms": loop,
            "valves_blocked_after_stop": blocked,
            "bus_timing": timing,
            "tick": tick_figures(report["timing"]),
            "run_dir": str(out),
        }
        (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
        print(f"  reports: {out}/run-report.json, {out}/sim-report.json, {out}/summary.json")
        rc = 0 if run_rc == 0 and blocked and report["script"].get("state") == "done" else 1
    finally:
        if monitor is not None:
            monitor.close()
        procs.close()
    return rc


def _demo_lockstep(settings, moves, out: Path, args: argparse.Namespace) -> int:
    from daemon.lockstep import run_lockstep
    from daemon.operator.script import ScriptedOperator
    from sim import settings as sim_config

    overrides = [f"sim.seed={args.seed}"] if args.seed is not None else []
    sim_settings = sim_config.load_file(None, overrides)
    operator = ScriptedOperator(moves, keep_holding=False)
    budget = sum(m.timeout_s + m.hold_s for m in moves) + 5.0
    print(f"backhoe demo --lockstep: {len(moves)} joint moves, simulated clock")
    result = run_lockstep(settings, sim_settings, operator, budget, until=lambda _: operator.finished)
    final = result.sim.body_angles()
    _print_moves(moves, operator.progress.reached_s, final)
    print(f"  {result.sim_seconds:.1f} s simulated in {result.wall_seconds:.2f} s "
          f"({result.realtime_factor:.0f} x real time); moves {operator.progress.state}")
    (out / "lockstep.json").write_text(json.dumps({
        "moves": operator.progress.__dict__,
        "realtime_factor": result.realtime_factor,
        "final_angles_rad": final,
    }, indent=2) + "\n")
    return 0 if operator.progress.state == "done" else 1
