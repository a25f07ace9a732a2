"""The automatic depth against the scripted operator's easing over simulator seeds (the demo job's first 300 s in lockstep per seed, in the shipped soil and in difficult soil under a job that still says relatively easy: its start depth too deep), as many at once as there are cores."""

from __future__ import annotations

import os
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from bench import Figure
from bench.bench_cycle_seeds import _job

SEEDS = tuple(range(1, 17))
DURATION_S = 300.0
# (case, the simulator's overrides)
SOILS = (("shipped soil", ()), ("difficult soil", ("soil.soil_class=difficult",)))
# (variant, the demo job's [job] keys)
VARIANTS = (("scripted operator", {}), ("automatic depth", {"auto_depth": True}))


def _one(args: tuple) -> dict:
    seed, overrides, keys, duration = args
    return _job(seed, duration, overrides, keys)


def run(quick: bool) -> list[Figure]:
    seeds = SEEDS[:1] if quick else SEEDS
    duration = 60.0 if quick else DURATION_S
    cases = [(soil, variant, seed, overrides, keys) for soil, overrides in SOILS for variant, keys in VARIANTS
             for seed in seeds]
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=min(len(cases), os.cpu_count() or 1)) as pool:
        summaries = list(pool.map(_one, [(seed, overrides, keys, duration) for _, _, seed, overrides, keys in cases]))
    wall_s = time.perf_counter() - t0
    by: dict[tuple[str, str], list[dict]] = {}
    for (soil, variant, *_), s in zip(cases, summaries):
        by.setdefault((soil, variant), []).append(s)
    figures: list[Figure] = []
    for soil, _ in SOILS:
        for variant, _ in VARIANTS:
            runs = by[(soil, variant)]
            cycles = [t for s in runs for t in s["cycle_times_s"]]
            rates = [s["m3_per_h"] or 0.0 for s in runs]
            figures += [
                Figure(f"{soil}, {variant}: stalls per job, mean", float(np.mean([s["stalls"] for s in runs])), ""),
                Figure("  stalls, most in one job", max(s["stalls"] for s in runs), ""),
                Figure("  stalled passes eased by the scripted operator, mean", float(np.mean([s["depth_eased"] for s in runs])), ""),
                Figure("  stalled passes it ended, mean", float(np.mean([s["passes_ended"] for s in runs])), ""),
                Figure("  the machine's depth changes, mean", float(np.mean([s["depth_changes"] for s in runs])), ""),
                Figure("  cycle time, mean of every cycle", float(np.mean(cycles)) if cycles else float("nan"), "s"),
                Figure("  m3/h, mean / worst seed", float(np.mean(rates)), "m3/h"),
                Figure("  worst", min(rates), "m3/h"),
                Figure("  m3 moved in the job's time, mean", float(np.mean([s["volume_m3"] for s in runs])), "m3"),
                Figure("  worst whole-bucket over-dig", 100.0 * max(s["overdig_bucket_m"] for s in runs), "cm", "<= 3 cm"),
            ]
    figures.append(Figure(f"wall time for the {len(cases)} jobs ({len(seeds)} seeds, {DURATION_S if not quick else duration:g} s each), "
                          f"{min(len(cases), os.cpu_count() or 1)} at once", wall_s, "s"))
    return figures
