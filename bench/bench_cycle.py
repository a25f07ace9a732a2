"""Work cycle quality on the example job (lockstep, simulator truth): tracking, over-dig, grade, cycle time, m3/h, the passes' fill factor and the simulator's spill."""

from __future__ import annotations

import numpy as np

from bench import Figure

PHASES = ("travel", "excavate", "swing_to_truck", "to_unload", "unload")


def run(quick: bool) -> list[Figure]:
    from daemon.lockstep import run_job_lockstep
    from daemon.shared.settings import CONFIG_DIR, load_file
    from sim import settings as sim_config

    from bench.bench_cycle_seeds import PassLoads

    sim = sim_config.load_file(None, sim_config.EXAMPLE_SITE_OVERRIDES)
    duration = 60.0 if quick else 900.0  # the whole job: it ends when the region is done
    loads = PassLoads()
    run = run_job_lockstep(load_file(), sim, CONFIG_DIR / "demo-job.toml", duration_s=duration, on_step=loads)
    s = run.summary
    plant = run.lockstep.sim.plant
    fills = [v * plant.soil.soil.swell / plant.geometry.bucket_capacity_m3 for v in loads.loads]
    holding = sum(v for k, v in loads.spilled.items() if k in ("scooping", "lift"))
    phases = [e for e in run.cycle.events if e["event"] == "phase"]
    spans: dict[str, list[float]] = {}
    for a, b in zip(phases, phases[1:]):
        spans.setdefault(a["phase"], []).append(b["t_s"] - a["t_s"])
    tracking = s["tracking"]

    def rms(kind: str) -> float:
        t = tracking.get(kind)
        return 100.0 * t["rms_m"] if t else float("nan")

    along = tracking.get("along_design")
    path = tracking.get("along_design_path")
    figures = [
        Figure(f"job: cycles in {s['sim_seconds']:.0f} s simulated (state {s['state']})", s["cycles"], ""),
        Figure("cycle time, mean (90 deg swing to the truck)", s["mean_cycle_s"] or float("nan"), "s", "<= 15 s"),
        Figure("cycle time, best", s["best_cycle_s"] or float("nan"), "s"),
        *[Figure(f"  phase {name}, median", float(np.median(v)), "s") for name, v in spans.items() if name in PHASES],
        Figure("productivity (machine's measure of the cut)", s["m3_per_h"] or float("nan"), "m3/h"),
        Figure("tip tracking RMS where the plan follows the design: off the path", 100.0 * path["rms_m"] if path else float("nan"), "cm", "<= 2 cm"),
        Figure("  the same against the plan's tip at the plan's clock (lag counted)", 100.0 * along["rms_m"] if along else float("nan"), "cm"),
        Figure("tip tracking RMS, cutting", rms("cutting"), "cm"),
        Figure("tip tracking RMS, pull", rms("pull"), "cm"),
        Figure("tip tracking RMS, scooping", rms("scooping"), "cm"),
        Figure("fill factor, mean of the passes (load at the pass's end, loose, over heaped)",
               float(np.mean(fills)) if fills else float("nan"), "", "0.9-1.1"),
        Figure("  passes filled 0.9-1.1", sum(0.9 <= f <= 1.1 for f in fills), ""),
        Figure("  passes under half a bucket", sum(f < 0.5 for f in fills), ""),
        Figure("soil spilled (simulator's ledger)", plant.ledger.spilled_m3, "m3", "<= 3 % of the moved"),
        Figure("  of it while scooping and lifting", holding, "m3"),
        Figure("m3 moved / remaining above the design in the region", s["volume_m3"], "m3"),
        Figure("  remaining", s["remaining_m3"] if s["remaining_m3"] is not None else float("nan"), "m3"),
        Figure("over-dig max (true tip below the design, normal to it)", 100.0 * s["overdig_max_m"], "cm", "<= 3 cm"),
        Figure("  the true whole bucket (cutting edge and bottom plate across the width), normal", 100.0 * s["overdig_bucket_m"], "cm", "<= 3 cm"),
        Figure("  the controller's estimate (whole bucket, design protection)", 100.0 * s["overdig_estimated_m"], "cm"),
        Figure("  the simulator's 10 cm terrain cells, normal / vertical", 100.0 * s["overdig_cells_m"], "cm"),
        Figure("  (vertical)", 100.0 * s["overdig_cells_vertical_m"], "cm"),
        Figure("grade error of the region vs design, RMS (sim terrain)", 100.0 * (s["grade_rms_m"] or float("nan")), "cm"),
        Figure("stalled passes", s["stalls"], ""),
        Figure("lockstep real-time factor (with design protection)", s["realtime_factor"], "x"),
    ]
    # about what the real-time demo's CAN hub adds; the test asks for the travel within 5 % of the above
    late = run_job_lockstep(load_file(), sim, CONFIG_DIR / "demo-job.toml", duration_s=62.0, frame_delay_s=(0.003, 0.003))
    figures.append(Figure("  phase travel, median, the frames 3 ms late each way (62 s)",
                          late.summary["phase_median_s"].get("travel", float("nan")), "s"))
    return figures
