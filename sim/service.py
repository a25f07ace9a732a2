"""`backhoe sim` as a service: the simulated machine on a real bus, in real time.

Every 10 ms (the sensors' base period) the plant catches up with the monotonic clock in 1 ms
physics steps and its nodes' frames go out; frames from the controller are applied at the
moment they arrive. Uses the drivers' bus port and the pure `SimMachine`; nothing of the
daemon's runtime.

With `trace_dir` the run is recorded for the 3D view (`sim.trace.TraceRecorder`, at 10 Hz of
the plant's clock, checked once per 10 ms wake, outside the physics step) and, when the
service stops (SIGTERM, SIGINT, `stop`, `duration_s`, or a failed bus), written to
trace_dir/trace.json, replay.html and snapshot.png, after the report (`report_path`), so that
a supervisor that stops the process waits for the report first.
"""

from __future__ import annotations

import asyncio
import gc
import json
import logging
import signal
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

# gc threshold2: full collections only after this many middle-generation ones (never, in a run)
SIM_GC_FULL_THRESHOLD = 1_000_000

from daemon.shared.settings import Settings, SiteSettings, bus_kwargs
from drivers.bus import CanPorts
from drivers.machine import codec_for, routes_for
from sim.machine import SimMachine
from sim.settings import SimSettings

log = logging.getLogger("backhoe.sim")

WAKE_PERIOD_S = 0.010


@dataclass
class SimReport:
    frames_sent: int = 0
    bits_sent: int = 0
    bits_sent_stuffed: int = 0
    frames_received: int = 0
    buses: dict[str, Any] = field(default_factory=dict)  # per bus: frames and bits the simulator sent
    commands_received: int = 0
    fail_safe_events: int = 0
    loop_latency: dict[str, float] = field(default_factory=dict)
    final_angles_rad: dict[str, float] = field(default_factory=dict)  # truth, body frame
    final_valve_outputs: dict[str, float] = field(default_factory=dict)
    sim_seconds: float = 0.0
    ledger: dict[str, Any] = field(default_factory=dict)  # where the soil went (sim.soil.Ledger.to_dict)


async def serve(
    settings: Settings,
    sim_settings: SimSettings,
    site: SiteSettings,
    stop: asyncio.Event | None = None,
    duration_s: float | None = None,
    on_status: Callable[[SimMachine], None] | None = None,
    report_path: Path | str | None = None,
    trace_dir: Path | str | None = None,
    trace_period_s: float = 0.1,
) -> SimReport:
    """Run the simulated machine until `stop` is set (or SIGTERM/SIGINT, or `duration_s`);
    write the report to `report_path` and the recorded run's view to `trace_dir` if given."""
    loop = asyncio.get_running_loop()
    stop = stop or asyncio.Event()
    clock = time.monotonic
    codec = codec_for(settings)
    port = CanPorts.open(bus_kwargs(settings.can), routes_for(settings, codec), "sim", clock)
    t0 = clock()
    # the receiver's UTC is the wall clock's (time.time() is POSIX time, that is UTC), read
    # at t0: a fixed date here would put 129029 days off the bus's real time
    machine = SimMachine(settings, sim_settings, codec, site, start_time_s=t0, utc_epoch_s=time.time())
    recorder = None
    if trace_dir is not None:
        from sim.trace import TraceRecorder

        recorder = TraceRecorder(machine.plant, period_s=trace_period_s, t0_monotonic_s=t0, source="sim service")
        recorder.sample()

    def on_frame(frame: Any, t_rx_s: float, bus: str) -> None:
        machine.receive(frame, t_rx_s)
        port.send_all(machine.take_frames())

    installed = []
    for sig in (signal.SIGTERM, signal.SIGINT):
        try:
            loop.add_signal_handler(sig, stop.set)
            installed.append(sig)
        except (NotImplementedError, RuntimeError, ValueError):
            pass
    # what is built so far lives as long as the run: out of the collector's way, so that a
    # full collection does not stall the 1 ms physics (the daemon does the same)
    gc.collect()
    gc.freeze()
    # and no full collections while it runs: the recorded trace grows by small objects the
    # whole run, and a full pass over them stalls the physics for tens of milliseconds
    young, middle, _ = gc.get_threshold()
    gc.set_threshold(young, middle, SIM_GC_FULL_THRESHOLD)
    port.start(on_frame)
    port.send_all(machine.take_frames())
    log.info("simulated machine on %s (seed %d)", ", ".join(f"{name} {b.interface}:{b.channel}" for name, b in settings.can.buses.items()),
             sim_settings.sim.seed)
    k = 0
    try:
        while not stop.is_set():
            k += 1
            wake = t0 + k * WAKE_PERIOD_S
            delay = wake - clock()
            if delay > 0:
                try:
                    await asyncio.wait_for(stop.wait(), timeout=delay)
                    break
                except asyncio.TimeoutError:
                    pass
            else:
                k = int((clock() - t0) / WAKE_PERIOD_S)  # fell behind: skip, do not burst
            t_wake = clock()
            machine.advance_to(t_wake)
            port.send_all(machine.take_frames())
            if recorder is not None:
                recorder.maybe_sample()
            busy_s = clock() - t_wake
            if busy_s > 0.02:
                log.warning("plant step took %.1f ms (at %.3f s)", busy_s * 1e3, t_wake - t0)
            if on_status is not None:
                on_status(machine)
            if duration_s is not None and clock() - t0 >= duration_s:
                break
            if port.reader_error is not None:
                log.error("CAN receive failed (%s); stopping", port.reader_error)
                break
    finally:
        for sig in installed:
            loop.remove_signal_handler(sig)
        port.close()
    lat = np.asarray(machine.latency.samples_s) * 1e3
    report = SimReport(
        frames_sent=port.frames_sent,
        bits_sent=port.bits_sent,
        bits_sent_stuffed=port.bits_sent_stuffed,
        frames_received=port.frames_received,
        buses={name: p.counters() for name, p in port.ports.items()},
        commands_received=machine.commands_received,
        fail_safe_events=machine.valves.fail_safe_events,
        loop_latency=(
            {"n": int(lat.size), "median_ms": float(np.median(lat)), "p99_ms": float(np.percentile(lat, 99)), "max_ms": float(lat.max())}
            if lat.size
            else {"n": 0}
        ),
        final_angles_rad=machine.body_angles(),
        final_valve_outputs=machine.valve_outputs(),
        sim_seconds=machine.t_s - t0,
        ledger=machine.plant.ledger.to_dict(),
    )
    log.info("simulator stopped after %.1f s", report.sim_seconds)
    if report_path is not None:
        write_report(report, report_path)
    if recorder is not None:
        write_view(recorder, trace_dir)
    return report


def write_report(report: SimReport, path: Path | str) -> None:
    with open(path, "w", encoding="utf-8") as fh:
        json.dump(report.__dict__, fh, indent=2, sort_keys=True)
        fh.write("\n")


def write_view(recorder, trace_dir: Path | str) -> None:
    """trace.json, replay.html and snapshot.png of the recorded run into `trace_dir` (a failure
    to draw is logged, not raised: the run itself is over and its trace kept)."""
    from sim.view import write_replay

    started = time.monotonic()
    trace = recorder.trace()
    try:
        paths = write_replay(trace_dir, trace)
    except Exception as exc:  # whatever the drawing does, the report and the trace are kept
        log.error("could not write the 3D view to %s: %s (redraw it with `backhoe view %s`)", trace_dir, exc, trace_dir)
        return
    log.info("3D view of %d samples written in %.1f s: %s", len(trace["t_s"]), time.monotonic() - started,
             ", ".join(str(p) for p in paths.values()))
