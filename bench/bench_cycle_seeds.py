"""The work cycle over simulator seeds 1-16 (the demo job in lockstep, one whole job per seed, as many at once as there are cores): the job is chaotic, one seed is one sample. Per seed also the simulator's spill while scooping and lifting and the passes' fill factors (issue 26)."""

from __future__ import annotations

import os
import re
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from bench import Figure

SEEDS = tuple(range(1, 17))


class PassLoads:
    """An `on_step` of the job: the bucket's load (bank m3) at the end of each excavating pass
    and the simulator's spill by where the cycle stood (the pass's segment while it excavates,
    the phase otherwise), from the simulator's ledger."""

    def __init__(self):
        self.loads: list[float] = []
        self.spilled: dict[str, float] = {}
        self._phase = None
        self._last = 0.0

    def __call__(self, t_s, controller, sim) -> None:
        cycle, ledger = controller.cycle, sim.plant.ledger
        phase = cycle.phase.value
        where = cycle.plan.segment_at(cycle.plan_t) if phase == "excavate" and cycle.plan is not None else phase
        if ledger.spilled_m3 > self._last:
            self.spilled[where] = self.spilled.get(where, 0.0) + ledger.spilled_m3 - self._last
        self._last = ledger.spilled_m3
        if phase == "excavate":
            if self._phase != "excavate":
                self.loads.append(0.0)
            self.loads[-1] = ledger.bucket_m3
        self._phase = phase


def write_job(out: Path, **job_keys) -> Path:
    """The demo job with keys of its ``[job]`` table added or replaced (TOML values from
    Python's: `auto_depth=True`, `depth_m=0.6`), its design and terrain the shipped ones,
    written to `out`/job.toml."""
    from daemon.shared.settings import CONFIG_DIR
    from daemon.shared.settings_schema import toml_value

    text = (CONFIG_DIR / "demo-job.toml").read_text()
    for name in ("design", "terrain"):
        text = re.sub(rf'(?m)^{name} = "(.*)"$', lambda m: f'{name} = "{CONFIG_DIR / m.group(1)}"', text)
    for key, value in job_keys.items():
        line = f"{key} = {toml_value(value)}"
        text, n = re.subn(rf"(?m)^{key} = .*$", line, text)
        if not n:
            text = text.replace("[job]\n", f"[job]\n{line}\n", 1)
    path = Path(out) / "job.toml"
    path.write_text(text)
    return path


def _job(seed: int, duration_s: float, sim_overrides: tuple[str, ...] = (), job_keys: dict | None = None) -> dict:
    """One seed's job in a process of its own: its summary, the simulator's spill (by where
    the cycle stood), each pass's fill factor (the load at the pass's end, loosened by the
    soil's swell, over the bucket's heaped capacity) and how often the automatic depth changed
    the depth. `sim_overrides`: of the simulator's file (``soil.soil_class=difficult``);
    `job_keys`: of the demo job's ``[job]`` table."""
    import tempfile

    from daemon.lockstep import run_job_lockstep
    from daemon.shared.settings import CONFIG_DIR, load_file
    from sim import settings as sim_config

    sim = sim_config.load_file(None, [*sim_config.EXAMPLE_SITE_OVERRIDES, f"sim.seed={seed}", *sim_overrides])
    loads = PassLoads()
    with tempfile.TemporaryDirectory() as tmp:
        path = write_job(Path(tmp), **job_keys) if job_keys else CONFIG_DIR / "demo-job.toml"
        job = run_job_lockstep(load_file(), sim, path, duration_s=duration_s, on_step=loads)
    plant = job.lockstep.sim.plant
    fills = [v * plant.soil.soil.swell / plant.geometry.bucket_capacity_m3 for v in loads.loads]
    changes = [e for e in job.cycle.events if e["event"] == "depth_changed"]
    return {**job.summary, "spilled_m3": plant.ledger.spilled_m3, "spilled_by_m3": loads.spilled, "fills": fills,
            "depth_changes": len(changes)}


def _mean(values) -> float:
    return float(np.mean(values)) if len(values) else float("nan")


def _holding(summary: dict) -> float:
    """Soil spilled while the pass scooped and lifted (the load the bucket should keep)."""
    return sum(v for k, v in summary["spilled_by_m3"].items() if k in ("scooping", "lift"))


def run(quick: bool) -> list[Figure]:
    seeds = SEEDS[:1] if quick else SEEDS
    duration = 60.0 if quick else 900.0
    figures: list[Figure] = []
    cycles: list[float] = []
    fills: list[float] = []
    worst_bucket = worst_left = 0.0
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=min(len(seeds), os.cpu_count() or 1)) as pool:
        summaries = list(pool.map(_job, seeds, [duration] * len(seeds)))
    wall_s = time.perf_counter() - t0
    for seed, s in zip(seeds, summaries):
        times = list(s["cycle_times_s"])
        cycles += times
        figures += [
            Figure(f"seed {seed}: cycles (state {s['state']})", s["cycles"], ""),
            Figure(f"seed {seed}: cycle time, mean / median", s["mean_cycle_s"] or float("nan"), "s", "<= 15 s"),
            Figure("  median", float(np.median(times)) if times else float("nan"), "s"),
            Figure("  m3 left above the design in the region", s["remaining_m3"] if s["remaining_m3"] is not None else float("nan"), "m3"),
            Figure("  soil spilled (simulator)", s["spilled_m3"], "m3"),
            Figure("  ... of it while scooping and lifting", _holding(s), "m3"),
            Figure("  fill factor, mean of the passes (loose load over heaped capacity)", _mean(s["fills"]), "", "0.9-1.1"),
            Figure("  passes filled 0.9-1.1 / under half", sum(0.9 <= f <= 1.1 for f in s["fills"]), ""),
            Figure("  (under half)", sum(f < 0.5 for f in s["fills"]), ""),
            Figure("  productivity (machine's measure of the cut)", s["m3_per_h"] or float("nan"), "m3/h"),
            Figure("  real-time factor of its lockstep run", s["realtime_factor"], "x"),
            Figure("  over-dig max, the true whole bucket", 100.0 * s["overdig_bucket_m"], "cm", "<= 3 cm"),
        ]
        fills += s["fills"]
        worst_bucket = max(worst_bucket, s["overdig_bucket_m"])
        worst_left = max(worst_left, s["remaining_m3"] or 0.0)
    figures += [
        Figure(f"all {len(seeds)} seeds: cycle time, mean of every cycle", float(np.mean(cycles)) if cycles else float("nan"), "s", "<= 15 s"),
        Figure("  median of every cycle", float(np.median(cycles)) if cycles else float("nan"), "s"),
        Figure("  worst whole-bucket over-dig", 100.0 * worst_bucket, "cm", "<= 3 cm"),
        Figure("  fill factor, mean of every pass", _mean(fills), "", "0.9-1.1"),
        Figure("  spilled / moved (simulator / machine's measure), all jobs",
               sum(s["spilled_m3"] for s in summaries) / max(sum(s["volume_m3"] for s in summaries), 1e-9), "", "<= 0.03"),
        Figure("  most soil left", worst_left, "m3"),
        Figure(f"  wall time for the {len(seeds)} jobs, {min(len(seeds), os.cpu_count() or 1)} at once", wall_s, "s",
               "a few minutes"),
    ]
    return figures
