"""The control tick's CPU time by work-cycle phase and stage, the demo job in lockstep.

The demo job's first 120 s (30 s with --quick): the thread's CPU time of each
`Controller.tick` and of its stages (operator, estimate, cycle, control), median and p99 per
phase. Lockstep has no bus and no other thread,
so these are the tick's own costs; the processes demo's run report gives them in real time."""

from __future__ import annotations

import time

import numpy as np

from bench import Figure

STAGES = ("operator", "estimate", "cycle", "control")


def tick_costs(duration_s: float) -> dict[str, dict[str, list[float]]]:
    """Per phase, the tick's and each stage's thread CPU time [s] of every tick."""
    from daemon.lockstep import run_job_lockstep
    from daemon.shared.settings import CONFIG_DIR, load_file
    from sim import settings as sim_config

    rows: dict[str, dict[str, list[float]]] = {}

    def on_tick(controller, spent_s: float) -> None:
        phase = controller.cycle.phase.value if controller.cycle is not None else "-"
        row = rows.setdefault(phase, {"tick": [], **{s: [] for s in STAGES}})
        row["tick"].append(spent_s)
        for stage in STAGES:
            row[stage].append(controller.stages_s.get(stage, 0.0))

    from daemon import loop

    tick = loop.Controller.tick

    def timed(self, t_s):
        self.stage_clock = time.thread_time
        c0 = time.thread_time()
        out = tick(self, t_s)
        on_tick(self, time.thread_time() - c0)
        return out

    loop.Controller.tick = timed
    try:
        run_job_lockstep(load_file(), sim_config.load_file(None, sim_config.EXAMPLE_SITE_OVERRIDES),
                         CONFIG_DIR / "demo-job.toml", duration_s=duration_s)
    finally:
        loop.Controller.tick = tick
    return rows


def run(quick: bool) -> list[Figure]:
    rows = tick_costs(30.0 if quick else 120.0)
    out: list[Figure] = []
    for phase, row in rows.items():
        t = np.array(row["tick"]) * 1e6
        out.append(Figure(f"{phase}: tick CPU median ({t.size} ticks)", float(np.median(t)), "us"))
        out.append(Figure("  p99", float(np.percentile(t, 99)), "us"))
        for stage in STAGES:
            v = np.array(row[stage]) * 1e6
            out.append(Figure(f"  {stage} median / p99", float(np.median(v)), f"us / {np.percentile(v, 99):.0f} us"))
    return out
