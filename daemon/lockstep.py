"""The controller and the simulated machine in one process on a simulated clock: the lockstep
runners and what they return. Wiring, like `daemon.app`: it drives the simulator (`sim`).

- `run_lockstep`: controller and plant stepped together at the physics step, frames passing
  through the codec (directly or over python-can's virtual bus), faster than real time and
  deterministic for a given seed (`backhoe demo --lockstep`, the tests); a `LockstepResult`.
- `run_job_lockstep`: the job of a job file dug that way by the work cycle and the scripted
  job operator; a `JobRun`, whose summary (`job_summary`) puts the cycle's own account beside
  the simulator's truth (`JobTruth`: the true bucket against the design).
"""

from __future__ import annotations

import collections
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from daemon.app import job_cycle, load_protection
from daemon.cycle.report import cycle_report, write_view_inputs
from daemon.cycle.site import depth_below
from daemon.shared.geometry.frames import BodyFrame, BoomFoot, MachinePose
from daemon.loop import CommandSource, Controller, TickSchedule
from daemon.shared.settings import JOINT_NAMES, Settings, SiteSettings, load_site_file
from drivers.frames import Frame
from drivers.machine import codec_for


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
    bus_load_pct: dict[str, tuple[float, float]] = field(default_factory=dict)  # transport "virtual": per bus (nominal, stuffed)

    @property
    def realtime_factor(self) -> float:
        return self.sim_seconds / self.wall_seconds if self.wall_seconds > 0 else float("inf")


class _VirtualLink:
    """Two ends of a python-can virtual channel per bus of [can.buses], so frames really cross
    python-can buses, each on the bus `drivers.routing` gives it; the bits each bus carried
    are counted (nominal, worst-case stuffed) for its load."""

    def __init__(self, settings: Settings, channel: str):
        import can

        from drivers.machine import routes_for

        self.routes = routes_for(settings)
        self.bitrates = {name: bus.bitrate for name, bus in settings.can.buses.items()}
        self.a = {name: can.Bus(interface="virtual", channel=f"{channel}-{name}", receive_own_messages=False) for name in self.bitrates}
        self.b = {name: can.Bus(interface="virtual", channel=f"{channel}-{name}", receive_own_messages=False) for name in self.bitrates}
        self.bits = {name: [0, 0] for name in self.bitrates}

    def send(self, end: dict[str, Any], frames: list[Frame]) -> None:
        from drivers.bus import to_message
        from drivers.frames import frame_bits

        for frame in frames:
            nominal, stuffed = frame_bits(frame.is_extended_id, len(frame.data))
            for name in self.routes.route(frame):
                end[name].send(to_message(frame))
                self.bits[name][0] += nominal
                self.bits[name][1] += stuffed

    @staticmethod
    def poll(end: dict[str, Any]) -> list[Frame]:
        from drivers.bus import from_message

        out = []
        for bus in end.values():
            while (msg := bus.recv(0)) is not None:
                frame = from_message(msg)
                if frame is not None:
                    out.append(frame)
        return out

    def loads(self, seconds: float) -> dict[str, tuple[float, float]]:
        """Per bus, the share of its time its frames took (nominal, worst-case stuffed), %."""
        return {name: (100.0 * n / (seconds * self.bitrates[name]), 100.0 * w / (seconds * self.bitrates[name]))
                for name, (n, w) in self.bits.items()} if seconds > 0 else {}

    def close(self) -> None:
        for bus in (*self.a.values(), *self.b.values()):
            bus.shutdown()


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
    on_step_due: Callable[[], float] | None = None,
) -> LockstepResult:
    """Controller and plant on one simulated clock, stepped at the physics step.

    `transport` "direct" hands frames from one to the other; "virtual" sends them over
    python-can virtual buses, one a bus of [can.buses] (plant on one end, controller on the
    other), and gives each bus's load in `bus_load_pct`. The controller ticks
    on the tick schedule (`daemon.loop.TickSchedule`): when its sensor set completes near the
    tick's due time, else at the due time, exactly as the service does.
    `frame_delay_s` (to the controller, to the machine) holds the frames back that long, in
    whole physics steps, as a slower bus, a gateway or a busy host would; the controller
    stamps them when they reach it (its clock, not the sample's), as the service does.

    The run stops only on the physics steps at which something can happen (the machine sends,
    a tick is due, a held-back frame arrives, `on_step` has work) and the plant takes the steps
    between in one call: the same steps, in the same order, with the same floats as a step at
    a time. `on_step(t_s, controller, sim)` is called on every physics step, unless
    `on_step_due` is given: then on the steps the run stops on, which include every step at
    or after the time `on_step_due()` returns (asked after each stop), so a hook that has
    work only now and then says when. `until(controller)` is asked on the steps the run stops
    on (the controller changes on no other).
    """
    from sim.machine import SimMachine

    period = settings.control.period_s
    site = site or load_site_file()
    sim = SimMachine(settings, sim_settings, codec_for(settings), site, start_time_s=0.0)
    controller = Controller(settings, codec_for(settings), operator, site, protection, cycle)
    link = _VirtualLink(settings, f"lockstep-{id(sim)}") if transport == "virtual" else None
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
            link.send(link.b, frames)
            for frame in link.poll(link.a):
                sim.receive(frame, t_s)

    def to_controller(frames: list[Frame], t_s: float) -> bool:
        if link is not None:
            link.send(link.a, frames)
            frames = link.poll(link.b)
        trigger = False
        for frame in frames:
            trigger = controller.on_frame(frame, t_s) or trigger
        return trigger

    wall0 = time.perf_counter()
    schedule = TickSchedule(period)
    schedule.start(0.0)
    to_sim(controller.startup_frames(0.0), 0.0)
    tick_at: float | None = None  # a tick called for, to run then (host_delay_s)
    every_step = on_step is not None and on_step_due is None
    k = 0
    try:
        while k < n_steps:
            # The next step at which anything can happen; the steps before it change only the
            # plant, which takes them in one call.
            if every_step:
                k += 1
            else:
                k = _next_event_step(k, n_steps, step_s, sim, schedule, tick_at, to_sim_late, to_controller_late,
                                     on_step_due() if on_step is not None else math.inf)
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
            # most physics steps bring no frame: no call for them on the direct transport
            trigger = to_controller(frames, t) if frames or link is not None else False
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
    result = LockstepResult(trace_t, angles, flows, states, controller, sim, sim.t_s, wall)
    if link is not None:
        result.bus_load_pct = link.loads(sim.t_s)
    return result


def _next_event_step(k: int, n_steps: int, step_s: float, sim: Any, schedule: TickSchedule, tick_at: float | None,
                     to_sim_late: collections.deque, to_controller_late: collections.deque, hook_s: float) -> int:
    """The first physics step after step `k` (at most `n_steps`) at which `run_lockstep` has
    anything to do: the machine may send (`SimMachine.next_send_step`), the tick is due (its
    schedule's wake-up, or `tick_at` when a tick waits for the host), a held-back frame is due,
    or the `on_step` hook has work (`hook_s`). Each test is the loop's own, on the same float
    step time, so the step found is the one a step at a time would act on."""
    last = min(n_steps, sim.next_send_step())
    if tick_at is not None:
        last = min(last, _first_step(k, last, step_s, tick_at - 1e-9))
    elif schedule.due_s is not None:
        last = min(last, _first_step(k, last, step_s, schedule.wakeup_s() - 1e-9))
    for late in (to_sim_late, to_controller_late):
        if late:
            due = late[0][0]
            c = max(k + 1, int(due / step_s) - 1)
            while c < last and not due <= c * step_s + 1e-9:
                c += 1
            last = min(last, c)
    if hook_s < math.inf:
        last = min(last, _first_step(k, last, step_s, hook_s))
    return max(last, k + 1)


def _first_step(k: int, last: int, step_s: float, t_s: float) -> int:
    """The first step after `k` whose time (step * step_s) is not before `t_s`, or `last` if
    none before it is."""
    c = max(k + 1, int(t_s / step_s) - 1) if t_s > 0.0 else k + 1
    while c < last and c * step_s < t_s:
        c += 1
    return min(c, last)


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
    surveyed = _SimulatorSurvey(script, cycle, view_dir)

    recorder: list[Any] = []
    extra = on_step

    def on_step(t_s: float, controller: Controller, sim: Any) -> None:
        truth.sample(t_s, controller, sim)
        if surveyed.sim is None:
            surveyed.sim = sim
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

    def on_step_due() -> float:
        # the hooks' own next sample; the recorder's a little early (it reads the plant's clock)
        due = truth.next_s
        if view_dir is not None:
            due = min(due, recorder[0].next_sample_s - 1e-6 if recorder else -math.inf)
        if progress is not None:
            due = min(due, next_report[0])
        return due

    try:
        result = run_lockstep(settings, sim_settings, operator, duration_s, site, transport, protection,
                              until=lambda _: script.finished, on_step=on_step, cycle=cycle, frame_delay_s=frame_delay_s,
                              on_step_due=on_step_due if extra is None else None)
    finally:
        cycle.flush_pass(cycle.t_last_s or 0.0)  # a pass under way when the run ends: as far as it went
        asbuilt_report = writer.close() if writer is not None else None
        surveyed.close()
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


class _SimulatorSurvey:
    """The scripted operator's survey source in lockstep (`JobScript.survey`, for a job that
    asks for the finishing): the simulator's ground as it is, written as a LAS file (in the
    view directory, or a folder of its own removed at the end), and the grade of that ground
    against the design in the region kept with the finishing's round (`grade_before`)."""

    def __init__(self, script: Any, cycle: Any, where: Path | str | None):
        self.sim: Any = None
        self.script, self.cycle = script, cycle
        self._own = where is None
        self._dir = Path(where) if where is not None else None
        if script.finish and script.survey is None:
            script.survey = self

    def __call__(self, n: int) -> str:
        import tempfile

        from sim.survey import survey_of

        if self._dir is None:
            self._dir = Path(tempfile.mkdtemp(prefix="backhoe-survey-"))
        path = self._dir / f"survey-{n}.las"
        survey_of(self.sim, path)
        self.script.progress.finishing[-1]["grade_before"] = self.cycle.site.grade(self.sim.plant.terrain.heights_at)
        return str(path)

    def close(self) -> None:
        if self._own and self._dir is not None:
            import shutil

            shutil.rmtree(self._dir, ignore_errors=True)


# The true whole bucket is checked against the design while the tip is this close above it.
BUCKET_TRUTH_NEAR_M = 0.5


class FreeAirGround:
    """An `on_step` of `run_job_lockstep`: the deepest any point of the true front (the
    simulator's joints: boom and arm every 0.5 m, the bucket's outline at both side plates)
    went below the machine's present terrain (the cycle's own grid, lowered by every pass)
    outside the excavation (the dig's boom-plane strip, the bucket's width and `strip_m` more)
    while the bucket moved in free air (travel, the way to the truck, the dump, parking), every
    `every` physics steps: `worst_m` (negative: the front stayed that far above) and `where`
    (time, phase, cycle). Judged from the first time the whole front is clear of the terrain
    (a bucket resting on the ground at the start is in it)."""

    def __init__(self, geometry, every: int = 5, strip_m: float = 0.1):
        self.geometry, self.every, self.strip_m = geometry, every, strip_m
        self.clear = False
        self.worst_m = -math.inf
        self.where: tuple | None = None

    def __call__(self, t_s: float, controller, sim) -> None:
        import numpy as np

        from daemon.shared.geometry import frames as fr
        from daemon.shared.geometry.kinematics import front_points_body

        cycle, g = controller.cycle, self.geometry
        if int(round(t_s / sim.step_s)) % self.every or cycle is None:
            return
        a = sim.body_angles()
        pts, _ = front_points_body(a["boom"], a["arm"], a["bucket"], g)
        m = sim.machine_pose()
        site = fr.BodyFrame(m, g).to_site_array(pts)
        below = cycle.site.terrain.heights_at(site[:, 0], site[:, 1]) - site[:, 2]
        if not self.clear:
            self.clear = bool(np.nanmax(below) < 0.0)
            return
        if cycle.phase.value in ("excavate", "select", "done") and not cycle.parking:
            return
        if cycle.dig_swing is not None:
            dig = fr.BodyFrame(fr.MachinePose(m.x_m, m.y_m, m.h_m, m.heading_rad, cycle.dig_swing, m.pitch_rad, m.roll_rad), g)
            across = ((site[:, 0] - dig.pin.x_m) * dig.ey[0] + (site[:, 1] - dig.pin.y_m) * dig.ey[1]
                      + (site[:, 2] - dig.pin.h_m) * dig.ey[2])
            below = np.where(np.abs(across) <= 0.5 * g.bucket_width_m + self.strip_m, -np.inf, below)
        k = int(np.nanargmax(below))
        if below[k] > self.worst_m:
            self.worst_m, self.where = float(below[k]), (round(t_s, 2), cycle.phase.value, cycle.cycle_index)


class JobTruth:
    """What the simulator knows and the controller does not: the true bucket tip against the
    design, sampled every control period (over-dig as it happens), and the bucket's fill at the
    end of each scoop. Over-dig is the tip's distance below the design surface, normal to it
    (`depth_below`): on a floor that is the vertical depth, on the 1:0.25 wall of a trench a
    quarter of it. The fill factor of a cycle is the bucket's load when the pass's scooping
    ends (the plan leaves its ``scooping`` segment), loose (the simulator's bank m^3 times the
    soil's swell), over the bucket's heaped capacity (the machine file's
    `geometry.bucket_capacity_m3`, loose): 1 is a heaped bucket."""

    def __init__(self, cycle: Any):
        from daemon.shared.product_model.protection import DesignProtection

        self.cycle = cycle
        self.overdig_m = 0.0  # the tip, normal to the design
        self.overdig_vertical_m = 0.0
        self.overdig_bucket_m = 0.0  # the whole bucket (edge and bottom plate across the width), normal
        self._bucket = DesignProtection.from_geometry(cycle.site.design, cycle.geometry)
        self._next_s = 0.0
        self.fills: list[dict] = []  # one per scoop: cycle, t_s, bucket_m3 (bank), load_m3 (loose), fill_factor
        self._scooping = False

    @property
    def next_s(self) -> float:
        """The simulated time of the next sample: `sample` does nothing before it."""
        return self._next_s

    def sample(self, t_s: float, controller: Controller, sim: Any) -> None:
        if t_s < self._next_s:
            return
        self._next_s = t_s + 0.01
        plant = sim.plant
        self._follow_scoop(t_s, plant)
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
            p = plant.placement  # its tilt neglected, as ExcavatorPlant.body_to_site does
            frame = BodyFrame(MachinePose(p.x_m, p.y_m, p.h_m, p.heading_rad, plant.joints["swing"].angle_rad),
                              BoomFoot(p.foot_forward_m, p.foot_height_m))
            clear = self._bucket.clearance_site(frame.to_site_array(body)).distance_m
            if math.isfinite(clear):
                self.overdig_bucket_m = max(self.overdig_bucket_m, -clear)

    def _follow_scoop(self, t_s: float, plant: Any) -> None:
        cycle = self.cycle
        plan = cycle.plan
        scooping = plan is not None and cycle.phase.value == "excavate" and plan.segment_at(cycle.plan_t) == "scooping"
        if self._scooping and not scooping and plant.soil is not None:
            bank = plant.ledger.bucket_m3
            loose = bank * plant.soil.soil.swell
            self.fills.append({"cycle": cycle.cycle_index, "t_s": round(t_s, 3), "bucket_m3": bank, "load_m3": loose,
                               "fill_factor": loose / cycle.geometry.bucket_capacity_m3})
        self._scooping = scooping

    def fill_factor(self) -> dict:
        """The fill factor per scoop and its mean (the class docstring), with the capacity."""
        factors = [f["fill_factor"] for f in self.fills]
        return {"per_cycle": self.fills, "mean": sum(factors) / len(factors) if factors else None,
                "capacity_m3": self.cycle.geometry.bucket_capacity_m3,
                "definition": "the bucket's load (loose m3) when the scooping ends over its heaped capacity (loose m3)"}


def job_summary(cycle: Any, script: Any, result: LockstepResult, truth: JobTruth) -> dict:
    """The job's figures: cycles and their times, volumes, productivity, tracking, and the
    finished surface against the design in the region (the simulator's terrain: the truth),
    on top of the cycle's own account (`cycle_report`); the simulator's ledger (where the soil
    went) and the bucket's fill factor. Volumes are bank (in situ) m^3, all of them:
    `volume_m3` (the machine's measure of what it cut from its terrain), `truck_m3` and
    `spilled_m3` (the simulator's), the `ledger`'s."""
    own = cycle_report(cycle)
    durations = [c["duration_s"] for c in own["cycles"]]
    volume = own["volume_m3"]
    sim = result.sim
    grade = cycle.site.grade(sim.plant.terrain.heights_at)
    t_work = (script.progress.t_done_s or result.sim_seconds) - (script.progress.t_started_s or 0.0)
    plant = sim.plant
    truck_m3 = float(plant.truck.load.sum()) if getattr(plant, "truck", None) is not None else None
    ledger = plant.ledger.to_dict()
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
        "spilled_m3": ledger["spilled_m3"],
        "volume_unit": "m3 bank",
        "ledger": ledger,
        "fill_factor": truth.fill_factor(),
        "grade_rms_m": grade["rms_m"],
        "grade_max_m": grade["max_m"],
        "grade_cells": grade["cells"],
        "grade_normal_rms_m": grade["normal_rms_m"],  # normal to the design: on the 1:0.25 wall a quarter of the vertical
        "grade_parts": grade["parts"],  # floor (within 1:10 of level) and slopes
        "overdig_max_m": truth.overdig_m,
        "overdig_vertical_m": truth.overdig_vertical_m,
        "overdig_bucket_m": truth.overdig_bucket_m,
        "overdig_cells_m": grade["overdig_m"],
        "overdig_cells_vertical_m": grade["overdig_vertical_m"],
        "overdig_estimated_m": result.controller.overdig_max_m,
        "tracking": own["tracking"],
        "stalls": own["stalls"],
        # the scripted operator's answers to stalled passes; the automatic depth's own are
        # the depth_changed events
        "depth_eased": script.depth_eased,
        "passes_ended": script.passes_ended,
        # the finishing after the excavation (the job file's finish): when the excavation
        # ended, and each round's survey and finish replies, with the grade before it
        "t_excavated_s": script.progress.t_excavated_s,
        "finishing": script.progress.finishing,
        "phase_median_s": own["phase_median_s"],
        "clock": own["clock"],
        "slowed_s": cycle.slowed_s,
        "sim_seconds": result.sim_seconds,
        "wall_seconds": result.wall_seconds,
        "realtime_factor": result.realtime_factor,
        "alarms": [f"{t:.2f} s {a}" for t, a in result.controller.alarms],
        "events": [e for e in cycle.events if e["event"] in ("cycle_done", "job_done", "cycle_aborted", "pass_done", "depth_changed",
                                                               "finishing_started", "survey_loaded")],
    }
