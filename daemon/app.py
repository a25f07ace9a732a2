"""Composition root: the only module that picks concrete parts and wires them together.

- `serve`: the field controller as an asyncio service on a real bus (`backhoe run`).
- `run_lockstep`: controller and simulated plant in one process on a simulated clock,
  frames passing through the codec (directly or over python-can's virtual bus), faster than
  real time and deterministic for a given seed (`backhoe demo --lockstep`, the tests).
"""

from __future__ import annotations

import asyncio
import collections
import faulthandler
import gc
import json
import logging
import math
import os
import signal
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from daemon.cycle.phases import MOVING_PHASES
from daemon.cycle.site import depth_below
from daemon.loop import LATE_PERIODS, CommandSource, Controller, TickSchedule, TimingStats
from daemon.safety.lifecycle import Lifecycle
from daemon.service.gcwatch import GcPauses
from daemon.settings import JOINT_NAMES, Settings, SiteSettings, can_bus_kwargs, load_site_file
from drivers.machine import codec_for
from drivers.frames import Frame

log = logging.getLogger("backhoe.run")

SHUTDOWN_BLOCK_CYCLES = 5
SOURCE_CHECK_S = 0.5  # how often source staleness is logged (edges only)
# How often the service's slow loop looks around (watchdog, lifecycle, sources, status): the
# ticks run on their own timer and on the sensor frames, never from here.
HOUSEKEEPING_S = 0.02
# A tick that computes this long is kept in the run report with what the work cycle was doing,
# whether a garbage collection ran in it and how much of it the thread had the processor (the
# budget: p99 under 1 ms, none over 3 ms that is not a host stall) ...
SLOW_TICK_S = 0.003
SLOW_TICK_LOG_S = 0.03  # ... and one this long is logged too (it leaves the frames queued behind it old)
SLOW_TICKS_KEPT = 50
LATE_LOG_EVERY_S = 1.0  # late ticks are logged at most once a second (each counted in the report)


# ----------------------------------------------------------------------------------------
# The service


@dataclass
class ServiceReport:
    """What `serve` leaves behind: for the log, the demo and the benchmarks."""

    lifecycle: str = Lifecycle.INACTIVE.value
    timing: dict[str, Any] = field(default_factory=dict)
    slow_ticks: list[dict[str, Any]] = field(default_factory=list)  # ticks over SLOW_TICK_S: when, how long, in what
    late_ticks: list[dict[str, Any]] = field(default_factory=list)  # ticks that missed their schedule: when, how late
    gc: dict[str, Any] = field(default_factory=dict)  # the garbage collector's pauses by generation
    frames_sent: int = 0
    frames_received: int = 0
    bits_sent: int = 0
    bits_sent_stuffed: int = 0
    drops: dict[str, int] = field(default_factory=dict)
    alarms: list[str] = field(default_factory=list)
    stale_sources: list[str] = field(default_factory=list)
    error: str | None = None  # why the service stopped, when it was not asked to
    overdig_max_m: float = 0.0  # deepest the bucket went below the design (design protection on)
    final_angles_rad: dict[str, float] = field(default_factory=dict)  # estimated, body frame
    script: dict[str, Any] = field(default_factory=dict)
    job: dict[str, Any] = field(default_factory=dict)  # the work cycle's status, cycles and tracking (a job ran)
    asbuilt: dict[str, Any] = field(default_factory=dict)  # the as-built writer's report (a work cycle ran)
    planner: dict[str, Any] = field(default_factory=dict)  # the planner thread's report (a work cycle ran)
    realtime: dict[str, Any] = field(default_factory=dict)  # the control thread's scheduling (daemon.service.realtime)
    shutdown_s: float = 0.0
    duration_s: float = 0.0
    process_cpu_s: float = 0.0  # CPU of the whole process over the run
    handler_cpu_s: float = 0.0  # CPU spent decoding frames, running ticks and sending
    send_cpu_s: float = 0.0  # of which in python-can's send (the interface's own cost)

    def to_json(self) -> str:
        return json.dumps(self.__dict__, indent=2, sort_keys=True)


class FieldService:
    """The controller as an asyncio service on a real bus: `run()` until stopped.

    Ticks run on the tick schedule (`daemon.loop.TickSchedule`): as soon as a complete set of
    joint readings has arrived, once the frames waiting with it are all taken in (`CanPort`'s
    batch), when that is near the tick's due time; else on a timer at the due time (a set came
    early) or a little after it (no set: valve commands keep their period, Block when the
    readings go stale). Around the ticks, on a slow loop of their own: systemd notification
    (READY, STATUS, WATCHDOG only while the loop is healthy, STOPPING), the CAN recording,
    staleness logging, and on the way out Block on every valve for several cycles before the
    bus closes.
    """

    def __init__(self, settings: Settings, site: SiteSettings, operator: CommandSource,
                 stop: asyncio.Event | None = None, exit_when: Callable[[], bool] | None = None,
                 on_status: Callable[[Controller], None] | None = None, protection: Any = None, cycle: Any = None,
                 view_dir: Path | str | None = None, asbuilt: Any = None):
        """`view_dir`: where the work cycle's planned passes and the design go for the 3D view
        on the way out (`write_view_inputs`), when a cycle runs. `asbuilt`: the started
        `AsBuiltWriter` of the cycle's passes, closed once the valves are Blocked."""
        from daemon.service import service_settings
        from daemon.service.notify import ServiceNotifier
        from daemon.service.watchdog import LoopHealth, Watchdog

        self.settings, self.site, self.operator = settings, site, operator
        self.stop = stop or asyncio.Event()
        self.exit_when, self.on_status = exit_when, on_status
        self.clock = time.monotonic
        self.period = settings.control.period_s
        self.codec = codec_for(settings)
        self.cycle = cycle
        self.planner = None
        if cycle is not None:
            # the work cycle's plans are made beside the tick, never in it
            from daemon.service.planner import ThreadPlanner
            from daemon.service.realtime import normal_thread

            self.planner = ThreadPlanner(on_thread_start=normal_thread)
            cycle.plan_runner = self.planner
        self.view_dir = Path(view_dir) if view_dir is not None else None
        self.asbuilt = asbuilt
        self.controller = Controller(settings, self.codec, operator, site, protection, cycle)
        self.controller.stage_clock = time.perf_counter  # a slow tick says where its time went
        self.stats = TimingStats(self.period)
        self.schedule = TickSchedule(self.period)
        self._timer: asyncio.TimerHandle | None = None
        self._timer_at: float | None = None
        self.report = ServiceReport()
        svc = service_settings(settings)
        self.notifier = ServiceNotifier.from_environ()
        self.health = LoopHealth(self.period, svc.watchdog_stall_periods)
        self.watchdog = Watchdog(self.notifier, self.health)
        self.recorder = None
        self.port = None
        self.t_last_tick = self.clock()
        self.handler_cpu_s = 0.0  # decoding, ticks and sending, on the loop thread
        self.send_cpu_s = 0.0  # of which handing frames to python-can
        self.stale_sources: set[str] = set()
        self.gc_pauses = GcPauses()
        self.t_set_complete: float | None = None  # a set of joint frames completed in this batch, received then
        self._t_set_waiting: float | None = None  # a set that came early for its tick, received then
        self._stage_totals_s: dict[str, float] = {}  # where the ticks' time went, summed by stage
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stopping = False  # the shutdown's Block frames are the last: no tick after them
        self._t_late_logged, self._late_unlogged = -math.inf, 0
        # BACKHOE_TICK_STACKS=MS: a tick that takes longer prints every thread's stack to stderr
        # (the journal), where the time went; for finding a slow path, not for the machine's work
        self._stack_after_s = _tick_stacks_s()

    # -- the hot path --------------------------------------------------------------------

    def _send(self, frames: list[Frame], t_s: float) -> None:
        self.port.send_all(frames)
        if self.recorder is not None:
            self.recorder.sent_all(frames, t_s)

    def _tick(self, t_set_s: float | None) -> None:
        """One tick now; `t_set_s`: when the sensor set it runs on completed (None: none came)."""
        if self._stack_after_s:
            faulthandler.dump_traceback_later(self._stack_after_s, repeat=False)
        t0, c0 = time.perf_counter(), time.thread_time()
        t_start = self.clock()
        lateness = self.schedule.ticked(t_start)
        self.controller.tick_fn.supervisor.note_tick_lateness(lateness, self.period)
        if lateness > LATE_PERIODS * self.period:
            self._late_tick(t_start, lateness)
        frames = self.controller.tick(t_start)  # never raises: a failing stage yields Block
        c_send, t_send = time.thread_time(), time.perf_counter()
        try:
            self._send(frames, t_start)
            self.send_cpu_s += time.thread_time() - c_send
        except Exception as exc:
            log.error("%s", exc)
            self.report.error = str(exc)
            self.controller.bus.failed = str(exc)
            self.stop.set()
        t_send_done = time.perf_counter()
        self.health.tick(t_start)
        self.t_last_tick = t_start
        compute, cpu = time.perf_counter() - t0, time.thread_time() - c0
        for stage, dt in self.controller.stages_s.items():
            self._stage_totals_s[stage] = self._stage_totals_s.get(stage, 0.0) + dt
        self._stage_totals_s["send"] = self._stage_totals_s.get("send", 0.0) + (t_send_done - t_send)
        self.stats.record(t_start, None if t_set_s is None else self.clock() - t_set_s, compute, cpu, t_set_s is None,
                          lateness)
        if compute > SLOW_TICK_S:
            self._slow_tick(t_start, t0, compute, cpu)
        self.handler_cpu_s += time.thread_time() - c0
        if self._stack_after_s:
            faulthandler.cancel_dump_traceback_later()
        self._arm()

    def _arm(self) -> None:
        """The timer for the next tick the sensors do not trigger (set again when that moves)."""
        if self._loop is None or self.stop.is_set() or self._stopping:
            return
        when = self.schedule.wakeup_s()
        if self._timer is not None:
            if self._timer_at == when:
                return
            self._timer.cancel()
        self._timer_at = when
        self._timer = self._loop.call_at(when, self._on_timer)

    def _on_timer(self) -> None:
        self._timer = self._timer_at = None
        if self._stopping:
            return
        if self.schedule.due(self.clock()):
            self._tick(self._t_set_waiting)
            self._t_set_waiting = None
        else:
            self._arm()  # woken a little early (the loop's clock resolution): again

    def _late_tick(self, t_s: float, lateness_s: float) -> None:
        """A tick that started more than half a period after its due time: the host (or this
        process) held the control thread up; logged with how long since the last tick."""
        since = t_s - self.t_last_tick
        self._late_unlogged += 1
        if t_s - self._t_late_logged >= LATE_LOG_EVERY_S:  # a line a second at most, with how many it stands for
            more = f"; {self._late_unlogged - 1} more since the last such line" if self._late_unlogged > 1 else ""
            log.warning("tick %.0f ms late (%.0f ms since the last one): the control thread was held up%s", 1e3 * lateness_s,
                        1e3 * since, more)
            self._t_late_logged, self._late_unlogged = t_s, 0
        if len(self.report.late_ticks) < SLOW_TICKS_KEPT:
            self.report.late_ticks.append({"t_s": round(t_s, 3), "late_ms": round(1e3 * lateness_s, 2),
                                           "since_last_ms": round(1e3 * since, 2)})

    def _slow_tick(self, t_s: float, t0_perf: float, compute_s: float, cpu_s: float) -> None:
        gc_pause = self.gc_pauses.during(t0_perf)
        where = ""
        if self.cycle is not None:
            status = self.cycle.status()
            where = f" in {status['phase']}" + (f"/{status['segment']}" if status.get("segment") else "")
        collected = f", a generation-{gc_pause[0]} collection of {1e3 * gc_pause[1]:.0f} ms in it" if gc_pause else ""
        if compute_s > SLOW_TICK_LOG_S:
            log.warning("slow tick: %.0f ms (cpu %.0f ms)%s%s", 1e3 * compute_s, 1e3 * cpu_s, where, collected)
        if len(self.report.slow_ticks) < SLOW_TICKS_KEPT:
            self.report.slow_ticks.append({"t_s": round(t_s, 3), "compute_ms": round(1e3 * compute_s, 2), "cpu_ms": round(1e3 * cpu_s, 2),
                                           "where": where.strip(), "gc_ms": round(1e3 * gc_pause[1], 2) if gc_pause else None,
                                           "stages_ms": {k: round(1e3 * v, 2) for k, v in self.controller.stages_s.items()}})

    def _on_frame(self, frame: Frame, t_rx_s: float) -> None:
        c0 = time.thread_time()
        if self.recorder is not None:
            self.recorder.received(frame, t_rx_s)
        if self.controller.on_frame(frame, t_rx_s) and self.t_set_complete is None:
            self.t_set_complete = t_rx_s
        self.handler_cpu_s += time.thread_time() - c0

    def _on_batch(self) -> None:
        """The frames that were waiting are all in: a set completed among them ticks now, on
        the freshest of every source (not on the first set, with the rest still queued), when
        the schedule says it is its tick's time; else it waits for its due time."""
        t_set, self.t_set_complete = self.t_set_complete, None
        if t_set is None or self._stopping:  # on the way out only the Block frames go
            return
        if self.schedule.on_set(t_set):
            self._t_set_waiting = None
            self._tick(t_set)
        else:
            self._t_set_waiting = t_set
            self._arm()

    # -- the slow loop -------------------------------------------------------------------

    def _log_sources(self, t_s: float, t_begin: float) -> None:
        sensors, periods = self.controller.sensors, self.settings.control.stale_after_periods
        stale = set(sensors.stale(t_s, periods, t_begin))
        ages = sensors.ages(t_s)
        for name in sorted(stale - self.stale_sources):
            age, source_period = ages[name]
            if age is None:
                log.warning("%s: not heard since start", name)
            else:
                log.warning("%s: stale, silent for %.0f ms (period %.0f ms)", name, 1e3 * age, 1e3 * source_period)
        for name in sorted(self.stale_sources - stale):
            log.info("%s: heard again", name)
        self.stale_sources = stale

    async def run(self) -> ServiceReport:
        from daemon.service import service_settings
        from daemon.service.recording import CanRecorder
        from drivers.bus import CanPort, open_bus

        loop = asyncio.get_running_loop()
        settings, clock, controller, report = self.settings, self.clock, self.controller, self.report
        self.port = CanPort(open_bus(can_bus_kwargs(settings.can)), "can", clock)
        self.recorder = CanRecorder.from_settings(settings)
        if self.recorder is not None:
            try:
                self.recorder.start()
            except OSError as exc:
                log.warning("CAN recording off: %s", exc)
                self.recorder = None
        installed = []
        for sig in (signal.SIGTERM, signal.SIGINT):
            try:
                loop.add_signal_handler(sig, self.stop.set)
                installed.append(sig)
            except (NotImplementedError, RuntimeError, ValueError):
                pass  # not the main thread (tests): the caller sets `stop`
        # Threads at the host's normal priority are started before the control thread gets its
        # real-time policy (those it starts later inherit it): the planner and the log writer.
        from daemon.service.realtime import QueuedLogging, apply as apply_realtime

        if self.planner is not None:
            self.planner.start()
        queued_logging = QueuedLogging().start()
        rt = apply_realtime(service_settings(settings))
        report.realtime = rt.report()
        # Everything allocated so far lives for the whole run: keep it out of the collector's
        # generations so that a full collection never walks it inside a tick.
        gc.collect()
        gc.freeze()
        self.gc_pauses.install()
        t_begin, cpu_begin = clock(), time.process_time()
        self._loop = loop
        self._send(controller.startup_frames(t_begin), t_begin)
        self.schedule.start(clock())
        self.port.start(self._on_frame, self._on_batch)
        self.t_last_tick = clock()
        self._arm()
        log.info("bus %s:%s open; INACTIVE, valves Block", settings.can.interface, settings.can.channel)
        self.notifier.ready(status="INACTIVE, valves Block")
        last_state = None
        t_sources = clock()
        try:
            while not self.stop.is_set():
                try:
                    await asyncio.wait_for(self.stop.wait(), timeout=HOUSEKEEPING_S)
                    break
                except asyncio.TimeoutError:
                    pass
                if self.port.reader_error is not None:
                    report.error = f"CAN receive failed: {self.port.reader_error}"
                    controller.bus.failed = report.error
                    log.error("%s; stopping", report.error)
                    break
                controller.bus.error_frames = self.port.error_frames
                now = clock()
                if now - t_sources >= SOURCE_CHECK_S:
                    t_sources = now
                    self._log_sources(now, t_begin)
                self.watchdog.poll(now)
                state = controller.tick_fn.lifecycle
                if state is not last_state:
                    cause = controller.tick_fn.fault_cause
                    log.info("lifecycle %s%s", state.value, f" ({cause})" if cause else "")
                    self.notifier.status(state.value + (f": {cause}" if cause else ""))
                    last_state = state
                if self.on_status is not None:
                    self.on_status(controller)
                if self.exit_when is not None and self.exit_when():
                    break
        finally:
            t_stop = clock()
            self._stopping = True
            self.notifier.stopping("stopping: valves Block")
            if self._timer is not None:
                self._timer.cancel()
                self._timer = None
            self.port.stop()
            try:
                for i in range(SHUTDOWN_BLOCK_CYCLES):
                    self._send(controller.safe_frames(clock(), final=i == SHUTDOWN_BLOCK_CYCLES - 1), clock())
                    await asyncio.sleep(self.period)
            except Exception as exc:
                log.error("sending the final Block frames failed: %s", exc)
            for sig in installed:
                loop.remove_signal_handler(sig)
            port = self.port
            report.frames_sent, report.frames_received = port.frames_sent, port.frames_received
            report.bits_sent, report.bits_sent_stuffed = port.bits_sent, port.bits_sent_stuffed
            port.close()
            if self.recorder is not None:
                self.recorder.close()
            self.notifier.close()
            report.shutdown_s = clock() - t_stop
            if self.planner is not None:
                report.planner = self.planner.close()
            if self.cycle is not None:
                self.cycle.flush_pass(t_stop)  # a pass under way: recorded as far as it went
            if self.asbuilt is not None:
                # after the Block frames and outside shutdown_s: the last pass's commit may
                # wait for the disk, and the valves must not wait for it
                report.asbuilt = self.asbuilt.close()
            rt.restore()
            queued_logging.stop()
            report.duration_s = t_stop - t_begin
            report.process_cpu_s = time.process_time() - cpu_begin
            report.handler_cpu_s = self.handler_cpu_s
            report.send_cpu_s = self.send_cpu_s
            report.lifecycle = controller.tick_fn.lifecycle.value
            report.timing = self.stats.summary()
            ticks = max(1, self.stats.ticks)
            report.timing["stages_mean_ms"] = {k: round(1e3 * v / ticks, 4) for k, v in self._stage_totals_s.items()}
            self.gc_pauses.remove()
            report.gc = self.gc_pauses.summary()
            report.drops = dict(self.codec.drops)
            report.alarms = [f"{t:.3f} {text}" for t, text in controller.alarms]
            report.final_angles_rad = dict(controller.last.measured_rad) if controller.last else {}
            report.overdig_max_m = controller.overdig_max_m
            report.stale_sources = controller.sensors.stale(t_stop, settings.control.stale_after_periods, t_begin)
            progress = getattr(self.operator, "progress", None)
            if progress is not None:
                report.script = dict(progress.__dict__)
            if self.cycle is not None:
                report.job = cycle_report(self.cycle)
                if self.view_dir is not None:
                    try:
                        write_view_inputs(self.cycle, self.view_dir)
                    except OSError as exc:
                        log.error("the 3D view's inputs were not written to %s: %s", self.view_dir, exc)
            log.info("stopped: valves Blocked for %d cycles, bus closed (%.0f ms)", SHUTDOWN_BLOCK_CYCLES, 1e3 * report.shutdown_s)
        return report


def _tick_stacks_s() -> float:
    """BACKHOE_TICK_STACKS (milliseconds) as seconds; 0: off, also when it is not a number."""
    try:
        return max(0.0, float(os.environ.get("BACKHOE_TICK_STACKS", "0")) / 1e3)
    except ValueError:
        return 0.0


async def serve(
    settings: Settings,
    site: SiteSettings,
    operator: CommandSource,
    stop: asyncio.Event | None = None,
    exit_when: Callable[[], bool] | None = None,
    on_status: Callable[[Controller], None] | None = None,
    protection: Any = None,
    cycle: Any = None,
    view_dir: Path | str | None = None,
    asbuilt: Any = None,
) -> ServiceReport:
    """Run the controller on the configured bus until `stop` is set (SIGTERM/SIGINT set it
    too) or `exit_when()` turns true; then Block every valve for several cycles and close.
    `view_dir`: the work cycle's planned passes and the design go there for the 3D view;
    `asbuilt`: the cycle's `AsBuiltWriter`, closed after the Block frames (its report in
    the service's)."""
    return await FieldService(settings, site, operator, stop, exit_when, on_status, protection, cycle, view_dir,
                              asbuilt).run()


def load_design(site: SiteSettings, design_path: Path | str):
    """The design surface of a J-LandXML file as a `Tin` (its zone checked against the site)."""
    from daemon.product_model.landxml import read_landxml
    from daemon.product_model.tin import Tin

    surface = read_landxml(design_path, site.site.zone).surface()
    return Tin(surface.points_xyh, surface.triangles, surface.name)


def load_protection(settings: Settings, site: SiteSettings, design):
    """Design protection for a design: a J-LandXML file, or a `Tin` already read."""
    from daemon.product_model.protection import DesignProtection

    tin = load_design(site, design) if isinstance(design, (str, Path)) else design
    return DesignProtection.from_geometry(tin, settings.geometry)


def write_report(report: ServiceReport, path: Path | str) -> None:
    Path(path).write_text(report.to_json() + "\n", encoding="utf-8")


# ----------------------------------------------------------------------------------------
# Lockstep


@dataclass
class LockstepResult:
    t_s: list[float]
    angles_rad: dict[str, list[float]]  # truth in the body frame, every control period
    flows_pct: dict[str, list[float]]
    lifecycle: list[str]
    controller: Controller
    sim: Any
    sim_seconds: float
    wall_seconds: float

    @property
    def realtime_factor(self) -> float:
        return self.sim_seconds / self.wall_seconds if self.wall_seconds > 0 else float("inf")


class _VirtualLink:
    """Two ends of one python-can virtual channel, so frames really cross a python-can bus."""

    def __init__(self, channel: str):
        import can

        self.a = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
        self.b = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)

    @staticmethod
    def _send(bus: Any, frames: list[Frame]) -> None:
        from drivers.bus import to_message

        for frame in frames:
            bus.send(to_message(frame))

    @staticmethod
    def _poll(bus: Any) -> list[Frame]:
        from drivers.bus import from_message

        out = []
        while (msg := bus.recv(0)) is not None:
            frame = from_message(msg)
            if frame is not None:
                out.append(frame)
        return out

    def close(self) -> None:
        self.a.shutdown()
        self.b.shutdown()


def run_lockstep(
    settings: Settings,
    sim_settings: Any,
    operator: CommandSource,
    duration_s: float,
    site: SiteSettings | None = None,
    transport: str = "direct",
    protection: Any = None,
    until: Callable[[Controller], bool] | None = None,
    on_step: Callable[[float, Controller, Any], None] | None = None,
    cycle: Any = None,
    frame_delay_s: tuple[float, float] = (0.0, 0.0),
    host_delay_s: Callable[[float], float] | None = None,
) -> LockstepResult:
    """Controller and plant on one simulated clock, stepped at the physics step.

    `transport` "direct" hands frames from one to the other; "virtual" sends them over a
    python-can virtual bus (plant on one end, controller on the other). The controller ticks
    on the tick schedule (`daemon.loop.TickSchedule`): when its sensor set completes near the
    tick's due time, else at the due time, exactly as the service does.
    `frame_delay_s` (to the controller, to the machine) holds the frames back that long, in
    whole physics steps, as a slower bus, a gateway or a busy host would; the controller
    stamps them when they reach it (its clock, not the sample's), as the service does.
    """
    from sim.machine import SimMachine

    period = settings.control.period_s
    site = site or load_site_file()
    sim = SimMachine(settings, sim_settings, codec_for(settings), site, start_time_s=0.0)
    controller = Controller(settings, codec_for(settings), operator, site, protection, cycle)
    link = _VirtualLink(f"lockstep-{id(sim)}") if transport == "virtual" else None
    step_s = sim.step_s
    n_steps = int(round(duration_s / step_s))
    trace_t: list[float] = []
    angles: dict[str, list[float]] = {n: [] for n in JOINT_NAMES}
    flows: dict[str, list[float]] = {n: [] for n in JOINT_NAMES}
    states: list[str] = []

    to_controller_late: collections.deque = collections.deque()  # (due, frames)
    to_sim_late: collections.deque = collections.deque()
    delay_up, delay_down = (max(0.0, d) for d in frame_delay_s)

    def to_sim(frames: list[Frame], t_s: float) -> None:
        if link is None:
            for frame in frames:
                sim.receive(frame, t_s)
        else:
            _VirtualLink._send(link.b, frames)
            for frame in _VirtualLink._poll(link.a):
                sim.receive(frame, t_s)

    def to_controller(frames: list[Frame], t_s: float) -> bool:
        if link is not None:
            _VirtualLink._send(link.a, frames)
            frames = _VirtualLink._poll(link.b)
        trigger = False
        for frame in frames:
            trigger = controller.on_frame(frame, t_s) or trigger
        return trigger

    wall0 = time.perf_counter()
    schedule = TickSchedule(period)
    schedule.start(0.0)
    to_sim(controller.startup_frames(0.0), 0.0)
    tick_at: float | None = None  # a tick called for, to run then (host_delay_s)
    try:
        for k in range(1, n_steps + 1):
            t = k * step_s
            sim.advance_to(t)
            while to_sim_late and to_sim_late[0][0] <= t + 1e-9:
                to_sim(to_sim_late.popleft()[1], t)
            frames = sim.take_frames()
            if delay_up > 0.0:
                if frames:
                    to_controller_late.append((t + delay_up, frames))
                frames = []
                while to_controller_late and to_controller_late[0][0] <= t + 1e-9:
                    frames.extend(to_controller_late.popleft()[1])
            trigger = to_controller(frames, t)
            if tick_at is None and ((trigger and schedule.on_set(t)) or schedule.due(t)):
                tick_at = t + (host_delay_s(t) if host_delay_s is not None else 0.0)
            elif trigger and tick_at is not None:
                schedule.on_set(t)  # a fresher set for the tick that waits for the host
            if tick_at is not None and t >= tick_at - 1e-9:
                tick_at = None
                controller.tick_fn.supervisor.note_tick_lateness(schedule.ticked(t), period)
                if delay_down > 0.0:
                    to_sim_late.append((t + delay_down, controller.tick(t)))
                else:
                    to_sim(controller.tick(t), t)
                trace_t.append(t)
                truth = sim.body_angles()
                for name in JOINT_NAMES:
                    angles[name].append(truth[name])
                    flows[name].append(controller.last.flow_pct[name] if controller.last else 0.0)
                states.append(controller.tick_fn.lifecycle.value)
            if on_step is not None:
                on_step(t, controller, sim)
            if until is not None and until(controller):
                break
    finally:
        if link is not None:
            link.close()
    wall = time.perf_counter() - wall0
    return LockstepResult(trace_t, angles, flows, states, controller, sim, sim.t_s, wall)


# ----------------------------------------------------------------------------------------
# A whole job (the work cycle)


def build_work_cycle(settings: Settings, site: SiteSettings, design, terrain_path: Path | str,
                     centre_xy: tuple[float, float] | None = None, cell_m: float = 0.1):
    """The work cycle for a design (a `Tin`, `load_design`) and a present terrain file: the
    terrain as a grid of `cell_m` (around `centre_xy` within 12 m, else the whole file)."""
    from daemon.cycle.cycle import WorkCycle
    from daemon.cycle.site import SiteModel
    from daemon.product_model.terrain import TerrainGrid, load_terrain

    ground = load_terrain(terrain_path, site.site.zone)
    if isinstance(ground, TerrainGrid):
        terrain = ground.copy()
    else:
        extent = None
        if centre_xy is not None:
            x, y = centre_xy
            extent = (x - 12.0, x + 12.0, y - 12.0, y + 12.0)
        terrain = TerrainGrid.from_tin(ground, cell_m, extent)
    return WorkCycle(settings, SiteModel(design, terrain, settings.cycle.region_half_width_m))


def job_cycle(settings: Settings, site: SiteSettings, job_file: Any, depth_changes: list[tuple[int, float]] | None = None):
    """The work cycle and its scripted operator for a job file (`daemon.cycle.job.JobFile`):
    the design read once, the terrain grid around the work (the truck and the start point
    bound where the machine stands)."""
    from daemon.cycle.operator import JobScript

    design = load_design(site, job_file.design_path)
    cycle = build_work_cycle(settings, site, design, job_file.terrain_path, (job_file.truck.x_m, job_file.job.y_m))
    cycle.unload_speed = job_file.unload_speed
    return cycle, JobScript(cycle, job_file.job, job_file.truck, depth_changes)


@dataclass
class JobRun:
    summary: dict
    cycle: Any
    lockstep: LockstepResult


def run_job_lockstep(settings: Settings, sim_settings: Any, job_path: Path | str, site: SiteSettings | None = None,
                     duration_s: float = 900.0, progress: Callable[[float, Any], None] | None = None,
                     transport: str = "direct", protect: bool = True, depth_changes: list[tuple[int, float]] | None = None,
                     wrap_operator: Callable[[Any], CommandSource] | None = None,
                     view_dir: Path | str | None = None, asbuilt: Path | str | None = None,
                     frame_delay_s: tuple[float, float] = (0.0, 0.0),
                     on_step: Callable[[float, Any, Any], None] | None = None, planner: Any = None) -> JobRun:
    """The job of a job file, dug in lockstep against the simulator: the work cycle with the
    scripted job operator (`daemon.cycle.operator.JobScript`), design protection on (unless
    `protect` is false), until the job is done or fails or `duration_s` of simulated time.
    `progress(t_s, cycle)` is called every simulated second. `depth_changes`: the scripted
    operator's (pass, depth) changes; `wrap_operator(script)`: a command source around the
    script (tests use it to pause or e-stop mid-job). `view_dir`: the 3D replay of the run goes
    there (the simulator's trace at 10 Hz, the planned passes and the design: trace.json,
    replay.html, snapshot.png, planned.json, design.json). `asbuilt`: the as-built store the
    passes are recorded in, at once in the tick (`AsBuiltWriter`, threaded=False; times in
    simulated seconds); a store with earlier work gives the cycle its latest terrain to start
    from (the simulated ground starts as it always does). Its report is the summary's
    `asbuilt`. `frame_delay_s`: as `run_lockstep`'s (the frames to the controller and to the
    machine held back that long). `on_step(t_s, controller, sim)`: called every physics step
    after the job's own bookkeeping (tests read the simulator's truth with it). `planner`: who
    makes the cycle's plans (`daemon.cycle.planner`; default the inline one, at once, as
    deterministic as the rest of the run)."""
    from daemon.cycle.job import load_job_file

    site = site or load_site_file()
    cycle, script = job_cycle(settings, site, load_job_file(job_path), depth_changes)
    if planner is not None:
        cycle.plan_runner = planner
    writer = None
    if asbuilt is not None:
        from daemon.service.asbuilt_writer import AsBuiltWriter

        writer = AsBuiltWriter.for_cycle(cycle, asbuilt, settings.machine.id, site.site.zone, created_s=0.0,
                                         threaded=False)
    operator = wrap_operator(script) if wrap_operator is not None else script
    protection = load_protection(settings, site, cycle.site.design) if protect else None
    truth = JobTruth(cycle)
    next_report = [1.0]

    recorder: list[Any] = []
    extra = on_step

    def on_step(t_s: float, controller: Controller, sim: Any) -> None:
        truth.sample(t_s, controller, sim)
        if extra is not None:
            extra(t_s, controller, sim)
        if view_dir is not None:
            if not recorder:
                from sim.trace import TraceRecorder

                recorder.append(TraceRecorder(sim.plant, source="lockstep"))
            recorder[0].maybe_sample(cycle.phase.value)
        if progress is not None and t_s >= next_report[0]:
            next_report[0] += 1.0
            progress(t_s, cycle)

    try:
        result = run_lockstep(settings, sim_settings, operator, duration_s, site, transport, protection,
                              until=lambda _: script.finished, on_step=on_step, cycle=cycle, frame_delay_s=frame_delay_s)
    finally:
        cycle.flush_pass(cycle.t_last_s or 0.0)  # a pass under way when the run ends: as far as it went
        asbuilt_report = writer.close() if writer is not None else None
    summary = job_summary(cycle, script, result, truth)
    if asbuilt_report is not None:
        summary["asbuilt"] = asbuilt_report
    if view_dir is not None:
        from sim.view import write_replay

        write_view_inputs(cycle, view_dir, clock="sim")
        if recorder:
            paths = write_replay(view_dir, recorder[0].trace())
            summary["replay"] = {k: str(v) for k, v in paths.items()}
    return JobRun(summary, cycle, result)


# The true whole bucket is checked against the design while the tip is this close above it.
BUCKET_TRUTH_NEAR_M = 0.5


class JobTruth:
    """What the simulator knows and the controller does not: the true bucket tip against the
    design, sampled every control period (over-dig as it happens). Over-dig is the tip's
    distance below the design surface, normal to it (`depth_below`): on a floor that is the
    vertical depth, on the 1:0.25 wall of a trench a quarter of it."""

    def __init__(self, cycle: Any):
        from daemon.product_model.protection import DesignProtection

        self.cycle = cycle
        self.overdig_m = 0.0  # the tip, normal to the design
        self.overdig_vertical_m = 0.0
        self.overdig_bucket_m = 0.0  # the whole bucket (edge and bottom plate across the width), normal
        self._bucket = DesignProtection.from_geometry(cycle.site.design, cycle.geometry)
        self._next_s = 0.0

    def sample(self, t_s: float, controller: Controller, sim: Any) -> None:
        if t_s < self._next_s:
            return
        self._next_s = t_s + 0.01
        plant = sim.plant
        x, y, h = plant.tip_site()
        design = self.cycle.site.design
        d = design.height_at(x, y)
        if not math.isfinite(d):
            return
        if d - h > self.overdig_m:
            self.overdig_vertical_m = max(self.overdig_vertical_m, float(d - h))
            self.overdig_m = max(self.overdig_m, depth_below(design, x, y, h, float(d - h)))
        if h - d < BUCKET_TRUTH_NEAR_M:  # near the design: the whole bucket, as the simulator has it
            bx, bz, phi = plant.tip_body()
            body = self._bucket.samples_body(bx, bz, phi)
            p = plant.placement
            az = p.heading_rad - plant.joints["swing"].angle_rad
            c, s_ = math.cos(az), math.sin(az)
            r = p.foot_forward_m + body[:, 0]
            site = np.column_stack([p.x_m + r * c - body[:, 1] * s_, p.y_m + r * s_ + body[:, 1] * c,
                                    p.h_m + p.foot_height_m + body[:, 2]])
            clear = self._bucket.clearance_site(site).distance_m
            if math.isfinite(clear):
                self.overdig_bucket_m = max(self.overdig_bucket_m, -clear)


def write_view_inputs(cycle: Any, directory: Path | str, clock: str = "monotonic", margin_m: float = 6.0) -> list[Path]:
    """For the 3D view (`backhoe view`): `planned.json`, the passes the work cycle planned in
    the site frame, and `design.json`, the design's triangles within `margin_m` of them (or
    of the region). Both versioned (`"v": 1`); `clock` says what the passes' times count:
    "monotonic" (the service: the host's monotonic clock) or "sim" (lockstep: simulated
    seconds). Returns the files written."""
    if clock not in ("monotonic", "sim"):
        raise ValueError(f"clock {clock!r}: 'monotonic' or 'sim'")
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    passes = [{"t_s": p["t_s"], "kind": p["kind"], "cycle": p["cycle"], "points": p["points"]} for p in cycle.planned]
    planned = out / "planned.json"
    planned.write_text(json.dumps({"v": 1, "clock": clock, "passes": passes}) + "\n", encoding="utf-8")
    written = [planned]
    design = getattr(cycle.site, "design", None)
    if design is not None:
        pts = [np.asarray(p["points"])[:, :2] for p in passes]
        if cycle.site.region is not None:
            pts.append(cycle.site.region.polygon())
        tri = design.triangles
        if pts:
            xy = np.concatenate(pts)
            lo, hi = xy.min(axis=0) - margin_m, xy.max(axis=0) + margin_m
            ids = design.triangles_near(lo[0], hi[0], lo[1], hi[1])
            tri = tri[ids]
        corners = design.points_xyh[tri]
        path = out / "design.json"
        path.write_text(json.dumps({"v": 1, "name": design.name, "triangles": np.round(corners, 3).tolist()}) + "\n",
                        encoding="utf-8")
        written.append(path)
    return written


def cycle_report(cycle: Any) -> dict:
    """The work cycle's own account of a job (what the controller knows, no simulator truth)."""
    durations = [c.duration_s for c in cycle.cycles]
    return {
        "status": cycle.status(),
        "cycles": [c.to_dict() for c in cycle.cycles],
        "mean_cycle_s": float(np.mean(durations)) if durations else None,
        "best_cycle_s": float(np.min(durations)) if durations else None,
        "volume_m3": float(sum(c.cut_m3 for c in cycle.cycles)),
        "remaining_m3": cycle.remaining_m3,
        "as_built_grade": cycle.site.grade(),
        "tracking": cycle.tracking.to_dict(),
        "stalls": cycle.stalls,
        "phase_median_s": phase_medians(cycle.events),
        "clock": cycle.clock_report(),
        "events": [e for e in cycle.events if e["event"] != "phase"],
    }


def phase_medians(events: list[dict]) -> dict[str, float]:
    """Median time spent in each moving phase of the work cycle (s), from its phase events:
    where a cycle's time goes (travel, excavate, swing_to_truck, to_unload, unload)."""
    phases = [e for e in events if e["event"] == "phase"]
    spans: dict[str, list[float]] = {}
    for a, b in zip(phases, phases[1:]):
        spans.setdefault(a["phase"], []).append(b["t_s"] - a["t_s"])
    return {p.value: float(np.median(spans[p.value])) for p in MOVING_PHASES if p.value in spans}


def job_summary(cycle: Any, script: Any, result: LockstepResult, truth: JobTruth) -> dict:
    """The job's figures: cycles and their times, volumes, productivity, tracking, and the
    finished surface against the design in the region (the simulator's terrain: the truth),
    on top of the cycle's own account (`cycle_report`)."""
    own = cycle_report(cycle)
    durations = [c["duration_s"] for c in own["cycles"]]
    volume = own["volume_m3"]
    sim = result.sim
    grade = cycle.site.grade(sim.plant.terrain.heights_at)
    t_work = (script.progress.t_done_s or result.sim_seconds) - (script.progress.t_started_s or 0.0)
    plant = sim.plant
    truck_m3 = float(plant.truck.load.sum()) if getattr(plant, "truck", None) is not None else None
    return {
        "state": script.progress.state,
        "reason": script.progress.reason,
        "phase": cycle.phase.value,  # where the work cycle stood when the run ended
        "cycles": len(cycle.cycles),
        "passes": cycle.passes,
        "mean_cycle_s": own["mean_cycle_s"],
        "best_cycle_s": own["best_cycle_s"],
        "cycle_times_s": durations,
        "volume_m3": volume,
        "m3_per_h": volume / t_work * 3600.0 if t_work > 0 else None,
        "remaining_m3": own["remaining_m3"],
        "truck_m3": truck_m3,
        "grade_rms_m": grade["rms_m"],
        "grade_max_m": grade["max_m"],
        "grade_cells": grade["cells"],
        "overdig_max_m": truth.overdig_m,
        "overdig_vertical_m": truth.overdig_vertical_m,
        "overdig_bucket_m": truth.overdig_bucket_m,
        "overdig_cells_m": grade["overdig_m"],
        "overdig_cells_vertical_m": grade["overdig_vertical_m"],
        "overdig_estimated_m": result.controller.overdig_max_m,
        "tracking": own["tracking"],
        "stalls": own["stalls"],
        "phase_median_s": own["phase_median_s"],
        "clock": own["clock"],
        "slowed_s": cycle.slowed_s,
        "sim_seconds": result.sim_seconds,
        "wall_seconds": result.wall_seconds,
        "realtime_factor": result.realtime_factor,
        "alarms": [f"{t:.2f} s {a}" for t, a in result.controller.alarms],
        "events": [e for e in cycle.events if e["event"] in ("cycle_done", "job_done", "cycle_aborted", "pass_done")],
    }
