"""The plant in lockstep: real-time factor of hydraulics + soil + terrain at the 1 ms physics
step with the scripted operator's 10 ms control tick (`sim.lockstep.run_dig`, no bus, no
recording), on one core; and whether the same seed gives the same run."""

from __future__ import annotations

from bench import Figure


def run(quick: bool) -> list[Figure]:
    from daemon.shared import settings as machine_settings
    from sim import settings as sim_config
    from sim.lockstep import run_dig

    settings, sim = machine_settings.load_file(), sim_config.load_file()
    duration = 20.0 if quick else 120.0
    a = run_dig(settings, sim, duration, record=False)
    recorded = run_dig(settings, sim, duration / 4, record=True)
    b = run_dig(settings, sim, duration, record=False)
    same = a.summary["final_angles_rad"] == b.summary["final_angles_rad"] and a.summary["volume_removed_m3"] == b.summary["volume_removed_m3"]
    return [
        Figure(f"lockstep plant + soil, 1 ms physics, 10 ms tick ({duration:.0f} s dig)", a.summary["realtime_factor"], "x real time", ">= 50x"),
        Figure("  the same while recording the trace for the view", recorded.summary["realtime_factor"], "x real time"),
        Figure("  conservation error (removed vs bucket + truck + spilled)", a.summary["conservation_error"], "", "< 0.01"),
        Figure("  same seed, same run (1 = identical)", 1.0 if same else 0.0, "", "1"),
    ]
