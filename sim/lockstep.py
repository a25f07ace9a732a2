"""The plant alone, faster than real time: a scripted digging cycle by valve commands.

`run_dig(machine, sim, duration_s, ...)` steps `ExcavatorPlant` (hydraulics, soil, terrain,
truck) at the simulator's physics step and a small scripted operator at a 10 ms control tick:
it works through a truck-loading cycle (seed Fig. 5 patterns: cut, horizontal pull, scoop,
then lift, swing to the truck, dump, swing back), each phase a list of bucket-tip waypoints in
the body frame turned into joint targets by the daemon's pure inverse kinematics and followed
with a proportional valve law (no daemon runtime, no CAN). Where the soil is hard the
cylinders reach relief and the drag slows; a phase that cannot finish in its time moves on,
as an operator would. The dig depth follows the soil class (seed 3.7: shallower in harder
soil); where the dig starts follows the machine's reach (`dig_start_m`), so the same script
fits any machine file. Seeded: the dig start moves a little from cycle to cycle, from the seed.

Returns a `DigRun` with the figures of run.json and the recorded trace that `sim.view`
renders (and `backhoe view` re-renders). Only the wall-clock measurement of the real-time
factor reads a clock, outside the physics.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from daemon.shared.geometry import kinematics
from daemon.shared.settings import JOINT_NAMES
from sim.linkage import pins_record
from sim.machine import make_plant
from sim.plant import ExcavatorPlant

CONTROL_PERIOD_S = 0.010
RECORD_PERIOD_S = 0.05
TERRAIN_PERIOD_S = 1.0
VIEW_CELL_M = 0.25
VIEW_HALF_M = 10.0
# dig depth below the surface per soil class (seed 3.7, Table 2; [E])
DIG_DEPTH_M = {"easy": 0.55, "relatively-easy": 0.45, "slightly-difficult": 0.32, "difficult": 0.22}
GAIN_PER_RAD = 4.0  # valve share per rad of error (proportional law of the scripted operator)
DEADBAND_LEAD = 0.10  # added to a non-zero command to get past the spool overlap
TOLERANCE_RAD = 0.03
# Where the scripted dig starts, as shares of the machine's reach (boom + arm + bucket from the
# boom foot pin) [E]: the approach point above the dig start lies at DIG_REACH_SHARE of it, the
# dig area's surface is sampled at GROUND_SAMPLE_SHARE ahead of the foot, and each cycle
# starts up to START_JITTER_SHARE nearer or farther (seeded) and, over three cycles, steps
# back by START_STEP_SHARE. On the 20 t class machine (reach 10.08 m) these give the dig start
# of about 7.2 m the script was written for; on any other the same pattern within its reach.
DIG_REACH_SHARE = 0.80
GROUND_SAMPLE_SHARE = 0.60
START_JITTER_SHARE = 0.025
START_STEP_SHARE = 0.035
APPROACH_BACK_M = 0.3  # the approach point lies this far beyond the dig start ...
APPROACH_UP_M = 0.4  # ... and this far above the surface


@dataclass
class Phase:
    name: str
    targets: list[dict[str, float]]  # joint targets in order
    tips: list[tuple[float, float]]  # the planned tip (body x, z) of each target
    timeout_s: float


@dataclass
class DigRun:
    summary: dict
    trace: dict = field(repr=False)
    plant: ExcavatorPlant = field(repr=False)


class ProgressBar:
    """A progress bar on stderr: redrawn in place on a terminal, a line per 10 % otherwise."""

    def __init__(self, total: float, label: str = "sim", stream=None, enabled: bool = True):
        self.total = total
        self.label = label
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.last = -1

    def update(self, done: float, extra: str = "") -> None:
        if not self.enabled or self.total <= 0:
            return
        frac = min(max(done / self.total, 0.0), 1.0)
        if self.tty:
            pct = int(frac * 100)
            if pct == self.last:
                return
            self.last = pct
            width = 30
            fill = int(frac * width)
            self.stream.write(f"\r{self.label} [{'#' * fill}{'.' * (width - fill)}] {pct:3d}% {extra}")
            self.stream.flush()
        else:
            decile = int(frac * 10)
            if decile > self.last:
                self.last = decile
                self.stream.write(f"{self.label}: {decile * 10}% {extra}\n")
                self.stream.flush()

    def close(self) -> None:
        if self.enabled and self.tty:
            self.stream.write("\n")
            self.stream.flush()


def _ik(x: float, z: float, phi: float, machine) -> dict[str, float]:
    """Joint targets for the tip at (x, z) with phi, or with the nearest phi the joint limits
    allow (a scripted operator keeps the edge where asked and gives way on the angle)."""
    last = None
    for k in range(0, 25):
        for sign in ((1,) if k == 0 else (1, -1)):
            try:
                a = kinematics.inverse(x, z, phi + sign * 0.05 * k, machine.geometry, machine.joints)
            except kinematics.KinematicsError as exc:
                last = exc
                continue
            return {"boom": a.boom_rad, "arm": a.arm_rad, "bucket": a.bucket_rad}
    raise last


def dig_start_m(reach_m: float, surface_z_m: float) -> float:
    """The farthest dig start (m from the boom foot, body x) for a machine of reach `reach_m`
    digging a surface at `surface_z_m` (body z): the approach point above it at
    DIG_REACH_SHARE of the reach."""
    up = surface_z_m + APPROACH_UP_M
    return math.sqrt(max((DIG_REACH_SHARE * reach_m) ** 2 - up * up, 0.0)) - APPROACH_BACK_M


def cycle_phases(machine, plant: ExcavatorPlant, surface_z: float, depth_m: float, x_start: float, truck_swing: float,
                 truck_x: float, truck_top_z: float) -> list[Phase]:
    """The waypoints of one truck-loading cycle, in the body frame."""
    dig_phi = kinematics.phi_for_tip_angle(0.45, near_phi_rad=-2.0)  # heel above the edge: biting
    open_phi = dig_phi + 0.35
    carry = kinematics.CARRY_PHI_RAD + 0.15
    bottom = surface_z - depth_m
    # pull just long enough to fill the bucket (heaped capacity x dipper coefficient, in bank m^3)
    soil = plant.soil.soil if plant.soil is not None else None
    fill_bank = machine.geometry.bucket_capacity_m3 * (soil.dipper / soil.swell if soil else 0.8)
    pull = min(max(0.75 * fill_bank / (machine.geometry.bucket_width_m * depth_m), 0.6), 2.5)
    x_end = x_start - 0.3 - pull

    def pts(points, swing):
        targets, tips = [], []
        for x, z, phi in points:
            t = _ik(x, z, phi, machine)
            t["swing"] = swing
            targets.append(t)
            tips.append((x, z))
        return targets, tips

    phases = []
    for name, points, swing, timeout in (
        ("approach", [(x_start + APPROACH_BACK_M, surface_z + APPROACH_UP_M, open_phi)], 0.0, 8.0),
        ("cut", [(x_start, surface_z - 0.5 * depth_m, dig_phi), (x_start - 0.3, bottom, dig_phi)], 0.0, 4.0),
        ("pull", [(x_start - 0.3 - f * (x_start - 0.3 - x_end), bottom, dig_phi) for f in (0.25, 0.5, 0.75, 1.0)], 0.0, 6.0),
        ("scoop", [(x_end - 0.2, bottom + 0.25, (dig_phi + carry) / 2), (x_end - 0.1, surface_z + 0.3, carry)], 0.0, 4.0),
        ("lift", [(truck_x, truck_top_z + 0.8, carry)], 0.0, 6.0),
        ("swing", [(truck_x, truck_top_z + 0.8, carry)], truck_swing, 8.0),
        ("dump", [(truck_x + 0.3, truck_top_z + 0.9, -0.7)], truck_swing, 4.0),
        ("return", [(truck_x, truck_top_z + 0.9, open_phi)], 0.0, 8.0),
    ):
        targets, tips = pts(points, swing)
        phases.append(Phase(name, targets, tips, timeout))
    return phases


def run_dig(machine, sim, duration_s: float, *, progress: Callable[[float, str], None] | None = None,
            record: bool = True) -> DigRun:
    """Run the scripted digging for `duration_s` simulated seconds."""
    plant = make_plant(machine, sim, 0.0, 0.0, 0.0, 0.0)
    g = machine.geometry
    terrain = plant.terrain
    rng = np.random.default_rng([sim.sim.seed, 0xD16])
    step_s = plant.step_s
    steps_per_tick = max(1, round(CONTROL_PERIOD_S / step_s))
    record_every = max(1, round(RECORD_PERIOD_S / step_s))
    terrain_every = max(1, round(TERRAIN_PERIOD_S / step_s))
    n_steps = int(round(duration_s / step_s))
    soil_name = sim.soil.soil_class
    depth = DIG_DEPTH_M.get(soil_name, 0.4)
    reach = g.boom_length_m + g.arm_length_m + g.bucket_length_m
    ground_h = terrain.height(g.boom_foot_forward_m + GROUND_SAMPLE_SHARE * reach, 0.0)  # dig area in front (x north, heading 0)
    surface_z = ground_h - g.boom_foot_height_m
    x_far = dig_start_m(reach, surface_z)
    truck = plant.truck
    if truck is not None:
        # body frame at the truck's swing: distance from the swing axis, minus the foot offset
        truck_swing = -math.atan2(truck.y_m, truck.x_m)  # counterclockwise positive, heading 0
        truck_swing = math.remainder(truck_swing, 2 * math.pi)
        truck_x = math.hypot(truck.x_m, truck.y_m) - g.boom_foot_forward_m
        truck_top_z = truck.floor_h_m + truck.wall_m - g.boom_foot_height_m
    else:
        truck_swing, truck_x, truck_top_z = math.pi / 2, 0.55 * reach, -0.2
    initial_volume = terrain.volume_m3()
    trace: dict = {"t_s": [], "joints": {n: [] for n in JOINT_NAMES}, "tip": [], "planned": [],
                   "phase": [], "soil_force_n": [], "bucket_m3": [], "truck_m3": [], "spilled_m3": [], "removed_m3": [],
                   "pump_factor": [], "pressure_mpa": {n: [] for n in kinematics.FRONT_JOINTS}, "terrain": []}
    commands = {"boom": 0.0, "arm": 0.0, "bucket": 0.0, "swing": 0.0}
    cycle = 0
    phases: list[Phase] = []
    phase_i = waypoint = 0
    t_phase = 0.0
    planned_tip = (0.0, 0.0)
    events: list[dict] = []

    def new_cycle():
        nonlocal phases, phase_i, waypoint, t_phase, cycle
        x_start = x_far + reach * (START_JITTER_SHARE * float(rng.uniform(-1.0, 1.0)) - START_STEP_SHARE * (cycle % 3))
        phases = cycle_phases(machine, plant, surface_z, depth, x_start, truck_swing, truck_x, truck_top_z)
        phase_i, waypoint, t_phase = 0, 0, 0.0
        cycle += 1

    new_cycle()
    stalls = 0
    wall0 = time.perf_counter()
    joints = plant.joints

    def looked_at(k: int) -> bool:
        """Whether the run looks at the plant after step `k` (a record, a terrain view, a
        progress report) or ticks before the next one."""
        return (k % steps_per_tick == 0 or (record and (k % record_every == 0 or k % terrain_every == 0 or k == 1))
                or (progress is not None and k % 1000 == 0))

    k = 0
    while k < n_steps:
        k += 1
        if (k - 1) % steps_per_tick == 0:
            phase = phases[phase_i]
            target = phase.targets[waypoint]
            planned_tip = phase.tips[waypoint]
            worst = 0.0
            for name, goal in target.items():
                err = goal - joints[name].angle_rad
                if name == "swing":
                    err = math.remainder(err, 2 * math.pi)
                worst = max(worst, abs(err))
                u = GAIN_PER_RAD * err
                if name == "swing":
                    # brake in time: the swing decelerates at most at its torque limit
                    brake = math.sqrt(2.0 * 0.7 * plant.swing.accel_limit(0.0) * abs(err)) / plant.swing.max_rate_rad_s
                    u = math.copysign(min(abs(u), brake), err)
                if abs(err) > 0.25 * TOLERANCE_RAD:
                    u += math.copysign(DEADBAND_LEAD, err)
                else:
                    u = 0.0
                commands[name] = max(-1.0, min(1.0, u))
            t_phase += CONTROL_PERIOD_S
            if worst < TOLERANCE_RAD or t_phase > phase.timeout_s:
                if worst >= TOLERANCE_RAD:
                    stalls += 1
                    events.append({"t_s": round(plant.t_s, 3), "cycle": cycle, "phase": phase.name, "timed_out": True})
                waypoint += 1
                if waypoint >= len(phase.targets):
                    waypoint = 0
                    phase_i += 1
                    t_phase = 0.0
                    if phase_i >= len(phases):
                        new_cycle()
        # the steps up to the next one the run looks at, in one call: the commands hold
        last = k
        while last < n_steps and not looked_at(last):
            last += 1
        plant.run(commands, last - k + 1)
        k = last
        if record and k % record_every == 0:
            trace["t_s"].append(round(plant.t_s, 4))
            for name in trace["joints"]:
                trace["joints"][name].append(round(joints[name].angle_rad, 5))
            trace["tip"].append([round(v, 4) for v in plant.tip_site()])
            trace["planned"].append([round(v, 4) for v in plant.body_to_site(*planned_tip)])
            trace["phase"].append(phases[phase_i].name)
            trace["soil_force_n"].append(round(plant.soil_force_n, 1))
            led = plant.ledger
            trace["bucket_m3"].append(round(led.bucket_m3, 5))
            trace["truck_m3"].append(round(led.truck_m3, 5))
            trace["spilled_m3"].append(round(led.spilled_m3, 5))
            trace["removed_m3"].append(round(led.removed_m3, 5))
            trace["pump_factor"].append(round(plant.pump_factor, 4))
            for name in kinematics.FRONT_JOINTS:
                trace["pressure_mpa"][name].append(round(plant.functions[name].state.inlet_pa / 1e6, 3))
        if record and (k % terrain_every == 0 or k == 1):
            trace["terrain"].append({"t_s": round(plant.t_s, 3), "h": terrain_view(terrain)})
        if progress is not None and k % 1000 == 0:
            progress(plant.t_s, f"cycle {cycle} {phases[phase_i].name}")
    wall = time.perf_counter() - wall0
    if record and trace["terrain"][-1]["t_s"] != round(plant.t_s, 3):
        trace["terrain"].append({"t_s": round(plant.t_s, 3), "h": terrain_view(terrain)})
    led = plant.ledger
    xs, ys = terrain_axes(terrain)
    trace["terrain_axes"] = {"x": xs, "y": ys}
    trace["machine"] = {
        "boom_length_m": g.boom_length_m, "arm_length_m": g.arm_length_m, "bucket_length_m": g.bucket_length_m,
        "foot_forward_m": g.boom_foot_forward_m, "foot_height_m": g.boom_foot_height_m, "bucket_width_m": g.bucket_width_m,
        "pins": pins_record(plant.front.pins), "x_m": 0.0, "y_m": 0.0, "h_m": 0.0, "heading_rad": 0.0,
    }
    trace["truck"] = truck.summary() if truck is not None else None
    trace["truck_corners"] = truck.corners() if truck is not None else None
    # the design surface: the dig area's floor one dig depth below the surface, where it is cut
    trace["design"] = {"h_m": round(ground_h - depth, 3), "x": [g.boom_foot_forward_m + x_far - 3.7, g.boom_foot_forward_m + x_far + 0.4],
                       "y": [-0.6 * g.bucket_width_m - 0.4, 0.6 * g.bucket_width_m + 0.4]}
    summary = {
        "duration_s": round(plant.t_s, 6),
        "wall_s": wall,
        "realtime_factor": plant.t_s / wall if wall > 0 else float("inf"),
        "physics_step_s": step_s,
        "control_period_s": CONTROL_PERIOD_S,
        "seed": sim.sim.seed,
        "soil_class": soil_name,
        "dig_depth_m": depth,
        "cycles_started": cycle,
        "phases_timed_out": stalls,
        "volume_removed_m3": led.removed_m3,
        "bucket_m3": led.bucket_m3,
        "truck_m3": led.truck_m3,
        "spilled_m3": led.spilled_m3,
        "conservation_error": led.conservation_error(),
        "grid_conservation_error": plant.grid_conservation_error(initial_volume),
        "volumes_are": "bank (in situ) m^3; loose = bank x swell",
        "swell": plant.soil.soil.swell if plant.soil is not None else None,
        "truck": truck.summary() if truck is not None else None,
        "final_angles_rad": {n: joints[n].angle_rad for n in joints},
        "events": events[:200],
    }
    return DigRun(summary, trace, plant)


def terrain_view(terrain) -> list[list[float]]:
    """The terrain resampled to VIEW_CELL_M around the machine, for the view (rounded to mm)."""
    step = max(1, round(VIEW_CELL_M / terrain.cell_m))
    xs, ys = terrain.axes()
    ix = np.where(np.abs(xs - (terrain.x0_m + 0.5 * terrain.shape[0] * terrain.cell_m)) <= VIEW_HALF_M)[0]
    iy = np.where(np.abs(ys - (terrain.y0_m + 0.5 * terrain.shape[1] * terrain.cell_m)) <= VIEW_HALF_M)[0]
    # the lowest cell of each block: a trench narrower than a view cell still shows
    h = terrain.heights_m[ix[0]: ix[-1] + 1, iy[0]: iy[-1] + 1]
    nx, ny = h.shape[0] // step, h.shape[1] // step
    blocks = h[: nx * step, : ny * step].reshape(nx, step, ny, step).min(axis=(1, 3))
    return np.round(blocks, 3).tolist()


def terrain_axes(terrain) -> tuple[list[float], list[float]]:
    step = max(1, round(VIEW_CELL_M / terrain.cell_m))
    xs, ys = terrain.axes()
    cx = terrain.x0_m + 0.5 * terrain.shape[0] * terrain.cell_m
    cy = terrain.y0_m + 0.5 * terrain.shape[1] * terrain.cell_m
    ix = np.where(np.abs(xs - cx) <= VIEW_HALF_M)[0]
    iy = np.where(np.abs(ys - cy) <= VIEW_HALF_M)[0]
    nx, ny = len(ix) // step, len(iy) // step
    bx = xs[ix[: nx * step]].reshape(nx, step).mean(axis=1)
    by = ys[iy[: ny * step]].reshape(ny, step).mean(axis=1)
    return np.round(bx, 3).tolist(), np.round(by, 3).tolist()
