"""Every pattern on both machine classes and three designs at an angle to the machine (issue 25): short lockstep jobs (a 2 m stretch of the dig line each, run until they end), each a process of its own, as many at once as there are cores; a start no pass plans from is run again from the start the refusal proposes. `python -m bench.bench_matrix` prints BENCHMARKS.md's table of them too."""

from __future__ import annotations

import math
import os
import re
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from bench import Figure

# The designs: a section across the boom plane at an azimuth (u forward from the swing centre
# along it, m; depth below the natural ground, m), 16 m long across it, and the start point
# (u, m) on it. Written here, not taken from the example design.
DESIGNS = {
    # a 1.6 m trench: near side 1:0.25, floor 3.4-5.4 m, far side about 1:1
    "trench 1.6 m at 60 deg": (60.0, ((2.0, 0.0), (3.0, 0.0), (3.4, 1.6), (5.4, 1.6), (7.0, 0.0), (8.0, 0.0)), 6.0),
    # a 0.5 m floor 2.5-7.5 m with 1:1 sides
    "floor 0.5 m at 330 deg": (330.0, ((1.5, 0.0), (2.0, 0.0), (2.5, 0.5), (7.5, 0.5), (8.0, 0.0), (9.0, 0.0)), 6.0),
    # a 1:1.5 cut slope from a 1.2 m deep bench (2.5-3.0 m) up to the ground at 4.8 m
    "cut slope 1:1.5 at 20 deg": (20.0, ((1.0, 0.0), (1.9, 0.0), (2.5, 1.2), (3.0, 1.2), (4.8, 0.0), (9.0, 0.0)), 4.0),
}
MACHINES = {"20 t": ("machine.toml", "demo-job.toml"), "13 t": ("machine-13t.toml", "demo-job-13t.toml")}
# Each job takes this long a stretch of the dig line down to the design, centred on its start
# (the job's `extent_m`): a short job, that ends within DURATION_S.
EXTENT_M = 2.0
DURATION_S = 300.0
# A point of the true front counts as in the ground outside the excavation when it is deeper
# than this below the machine's terrain (the grid's cells, the estimate against the truth).
TOLERANCE_M = 0.05


def _write_case(out: Path, machine: str, design: str, mode: str, start: tuple[float, float] | None,
                extent_m: float | None = EXTENT_M) -> Path:
    """The job file of one case (and its design beside it): the machine's demo job with the
    design, the mode and the start point replaced, and the job's `extent_m` (None: the whole
    design along the dig line); no finishing after the pattern's passes."""
    from daemon.shared.product_model import example
    from daemon.shared.settings import CONFIG_DIR

    azimuth_deg, section, u_start = DESIGNS[design]
    az = math.radians(azimuth_deg)
    path = out / "design.xml"
    example.write_section_design(path, azimuth_deg, section, design)
    if start is None:
        start = (example.MACHINE_X_M + u_start * math.cos(az), example.MACHINE_Y_M + u_start * math.sin(az))
    text = (CONFIG_DIR / MACHINES[machine][1]).read_text()
    text = re.sub(r'(?m)^design = ".*"$', f'design = "{path}"', text)
    text = re.sub(r'(?m)^terrain = ".*"$', f'terrain = "{CONFIG_DIR / "example-terrain.xml"}"', text)
    text = re.sub(r'(?m)^mode = ".*?"', f'mode = "{mode}"', text)
    text = re.sub(r"(?m)^start_x_m = [-0-9.]+", f"start_x_m = {start[0]:.3f}", text)
    text = re.sub(r"(?m)^start_y_m = [-0-9.]+", f"start_y_m = {start[1]:.3f}", text)
    if extent_m is not None:
        text = re.sub(r"(?m)^(advance = .*)$", rf"\1\nextent_m = {extent_m:g}", text)
    # the pattern's own passes: no finishing after them (the demo job's `finish`)
    text = re.sub(r"(?m)^finish = .*$", "finish = false", text)
    job = out / "job.toml"
    job.write_text(text)
    return job


def _case(machine: str, design: str, mode: str) -> dict:
    """One case in a process of its own: the job's summary, the spill, and the deepest any
    point of the true front went below the machine's terrain outside the excavation while the
    bucket moved in free air (`daemon.lockstep.FreeAirGround`, as
    tests/integration/test_cycle_clearance.py judges it)."""
    from daemon.lockstep import FreeAirGround, run_job_lockstep
    from daemon.shared.settings import CONFIG_DIR, load_file
    from sim import settings as sim_config

    machine_file = CONFIG_DIR / MACHINES[machine][0]
    settings = load_file(machine_file)
    sim_file = CONFIG_DIR / ("sim-13t.toml" if machine == "13 t" else "sim.toml")
    sim = sim_config.load_file(sim_file, list(sim_config.EXAMPLE_SITE_OVERRIDES))
    g = settings.geometry
    out: dict = {"machine": machine, "design": design, "mode": mode}
    start = None
    for attempt in range(2):
        ground = FreeAirGround(g, every=10)
        with tempfile.TemporaryDirectory(prefix="bench-matrix-") as tmp:
            job = _write_case(Path(tmp), machine, design, mode, start)
            run = run_job_lockstep(settings, sim, job, duration_s=DURATION_S, on_step=ground)
            s = run.summary
            spilled = run.lockstep.sim.plant.ledger.spilled_m3
        found = re.search(r"plans from X=([-0-9.]+) Y=([-0-9.]+) \(([0-9.]+) m from it\)", s.get("reason") or "")
        if attempt == 0 and s["state"] == "failed" and s["cycles"] == 0 and found:
            out["refused"] = (s["reason"] or "")[:160]
            out["proposed_moved_m"] = float(found.group(3))
            start = (float(found.group(1)), float(found.group(2)))
            continue
        break
    out.update(state=s["state"], reason=s.get("reason") or "", cycles=s["cycles"], m3=s["volume_m3"],
               remaining_m3=s["remaining_m3"], sim_s=s["sim_seconds"],
               spilled_m3=spilled, overdig_cm=100.0 * (s["overdig_bucket_m"] or 0.0),
               m3_per_h=s["m3_per_h"] or 0.0,
               grade_rms_cm=100.0 * s["grade_rms_m"] if s.get("grade_rms_m") is not None else float("nan"),
               below_ground_cm=100.0 * ground.worst_m if math.isfinite(ground.worst_m) else float("nan"),
               mean_cycle_s=s["mean_cycle_s"] or float("nan"), rtf=s["realtime_factor"])
    return out


OVERDIG_BOUND_M = 0.03  # issue 25: no whole-bucket over-dig beyond 3 cm of the design
REACHED = "the region reached the design"
LEFT_WHERE = re.compile(r"\(([0-9.]+) m3 remain above the design\): x=[0-9.]+ m: (.*?); the soil left is up to "
                        r"([0-9.]+) m above the design, deepest at X=([-0-9.]+) Y=([-0-9.]+)")
KIND_THERE = re.compile(r"the design at the start (x=[0-9.]+ m) is (an? [a-z ]+?) \(")


def refused_at_select(r: dict) -> bool:
    """The case's pattern was refused at select (even from the proposed start): no job ran."""
    return r["state"] == "failed" and r["cycles"] == 0


def ending(r: dict) -> str | None:
    """How a job that ran ended, in a few words: done with the region down to the design, or
    done with the soil left (how much, where and why no pass takes it); None when it did not
    end so (it failed, or was still working at DURATION_S)."""
    if r["state"] != "done":
        return None
    if r["reason"].startswith(REACHED):
        return "done"
    found = LEFT_WHERE.search(r["reason"])
    if found is None:
        return None
    why = found.group(2).split(": ")[-1] if "pass refused" in found.group(2) else found.group(2)
    other = KIND_THERE.search(why)
    why = f"the next start, {other.group(1)}, is on {other.group(2)}" if other else why.split("; ")[0].split(" (")[0]
    return (f"done, {float(found.group(1)):.2f} m3 left, up to {float(found.group(3)):.2f} m above the design at "
            f"X={found.group(4)} Y={found.group(5)}: {why}")


def cases(quick: bool = False) -> list[tuple[str, str, str]]:
    from daemon.cycle.job import DIG_MODES

    machines = list(MACHINES)[:1] if quick else list(MACHINES)
    designs = list(DESIGNS)[:1] if quick else list(DESIGNS)
    modes = DIG_MODES[:2] if quick else DIG_MODES
    return [(m, d, mode) for m in machines for d in designs for mode in modes]


def run_cases(todo: list[tuple[str, str, str]], workers: int) -> list[dict]:
    """`_case` of each, `workers` processes at once, in the order given."""
    with ProcessPoolExecutor(max_workers=workers) as pool:
        return list(pool.map(_case, *zip(*todo)))


def table(results: list[dict]) -> list[str]:
    """BENCHMARKS.md's table of the cases, a markdown line each."""
    lines = ["| machine | design | pattern | select | job (cycles, simulated s: how it ended) | cycle mean (s) | m3 moved "
             "| m3/h | m3 spilled | grade RMS (cm) | front nearest the ground outside the cut (cm; negative: above) "
             "| over-dig, whole bucket (cm) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        head = f"| {r['machine']} | {r['design']} | {r['mode']} |"
        if refused_at_select(r):
            why = r["reason"].split("; ")[0].split(": ")[-1]
            lines.append(f"{head} refused: {why[:90]} | - | - | - | - | - | - | - | - |")
            continue
        select = f"refused; proposal {r['proposed_moved_m']:g} m away taken" if "refused" in r else "taken"
        how = ending(r) or f"{r['state']}: {r['reason'][:90]}"
        lines.append(f"{head} {select} | {r['cycles']}, {r['sim_s']:.0f} s: {how} | {r['mean_cycle_s']:.1f} | {r['m3']:.2f} "
                     f"| {r['m3_per_h']:.0f} | {r['spilled_m3']:.2f} | {r['grade_rms_cm']:.1f} | {r['below_ground_cm']:.1f} "
                     f"| {r['overdig_cm']:.1f} |")
    return lines


def run(quick: bool) -> list[Figure]:
    return figures(*measure(quick))


def measure(quick: bool) -> tuple[list[dict], float]:
    """Every case (`cases`), as many at once as there are cores, and the wall time (s)."""
    todo = cases(quick)
    t0 = time.perf_counter()
    results = run_cases(todo, os.cpu_count() or 1)
    return results, time.perf_counter() - t0


def figures(results: list[dict], wall_s: float) -> list[Figure]:
    todo = results
    figures: list[Figure] = []
    worst_below = worst_overdig = -math.inf
    for r in results:
        name = f"{r['machine']}, {r['design']}, {r['mode']}"
        if "refused" in r:
            figures.append(Figure(f"{name}: refused at select, rerun from the proposed start", r["proposed_moved_m"], "m away"))
        if refused_at_select(r):
            continue
        figures += [
            Figure(f"{name}: cycles ({ending(r) or r['state'] + ': ' + r['reason'][:70]})", r["cycles"], ""),
            Figure("  simulated time to its end", r["sim_s"], "s", f"< {DURATION_S:g} s"),
            Figure("  cycle time, mean", r["mean_cycle_s"], "s"),
            Figure("  moved (the machine's measure)", r["m3"], "m3"),
            Figure("  left above the design in the region (the machine's measure)", r["remaining_m3"], "m3"),
            Figure("  productivity", r["m3_per_h"], "m3/h"),
            Figure("  grade RMS against the design in the region (the simulator's terrain)", r["grade_rms_cm"], "cm"),
            Figure("  spilled (the simulator's ledger)", r["spilled_m3"], "m3"),
            Figure("  the front below the terrain outside the excavation, deepest", r["below_ground_cm"], "cm",
                   f"<= {100 * TOLERANCE_M:g} cm"),
            Figure("  over-dig max, the true whole bucket", r["overdig_cm"], "cm", f"<= {100 * OVERDIG_BOUND_M:g} cm"),
        ]
        if math.isfinite(r["below_ground_cm"]):
            worst_below = max(worst_below, r["below_ground_cm"])
        worst_overdig = max(worst_overdig, r["overdig_cm"])
    figures += [
        Figure(f"all {len(todo)} cases: the front below the terrain outside the excavation, deepest", worst_below, "cm",
               f"<= {100 * TOLERANCE_M:g} cm"),
        Figure("  over-dig max, the true whole bucket", worst_overdig, "cm", f"<= {100 * OVERDIG_BOUND_M:g} cm"),
        Figure("  jobs ended as they should (done, or done saying where the soil left is and why)",
               sum(ending(r) is not None for r in results if not refused_at_select(r)), "",
               f"{sum(not refused_at_select(r) for r in results)}"),
        Figure(f"  wall time, {os.cpu_count() or 1} at once", wall_s, "s"),
    ]
    return figures


if __name__ == "__main__":  # `python -m bench.bench_matrix [--quick]`: BENCHMARKS.md's table, then the figures
    import sys

    done, wall = measure("--quick" in sys.argv[1:])
    print("\n".join(table(done)))
    for figure in figures(done, wall):
        print(figure.line())
