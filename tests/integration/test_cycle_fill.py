"""The first passes of the demo job against the simulated machine in lockstep (issue 26): a
pass fills the bucket (its load at the end of the scooping, loosened, over the heaped
capacity, 0.9-1.1) and the scooping and the lift keep it (the simulator's ledger)."""

from __future__ import annotations

from daemon.lockstep import run_job_lockstep
from daemon.shared.settings import CONFIG_DIR, load_file
from sim import settings as sim_config

JOB = CONFIG_DIR / "demo-job.toml"
# Soil spilled while scooping and lifting, as a share of the load the pass brought up: the
# issue's 3 % of the moved volume for a job, held by each of its first passes.
SPILL_SHARE = 0.03


class PassLedger:
    """An `on_step`: per excavating pass, the bucket's load (bank m3) when the pass ends and
    the soil spilled in its scooping and lift."""

    def __init__(self):
        self.passes: list[dict] = []
        self._prev_phase = None
        self._spilled = 0.0

    def __call__(self, t_s, controller, sim):
        cycle, led = controller.cycle, sim.plant.ledger
        phase = cycle.phase.value
        if phase == "excavate":
            if self._prev_phase != "excavate":
                self.passes.append({"spilled_holding_m3": 0.0, "load_m3": 0.0})
            segment = cycle.plan.segment_at(cycle.plan_t) if cycle.plan is not None else ""
            if segment in ("scooping", "lift"):
                self.passes[-1]["spilled_holding_m3"] += led.spilled_m3 - self._spilled
            self.passes[-1]["load_m3"] = led.bucket_m3
        self._spilled = led.spilled_m3
        self._prev_phase = phase


def test_the_first_passes_fill_the_bucket_and_keep_the_load():
    ledger = PassLedger()
    sim = sim_config.load_file(None, sim_config.EXAMPLE_SITE_OVERRIDES)
    run = run_job_lockstep(load_file(), sim, JOB, duration_s=32.0, on_step=ledger)
    plant = run.lockstep.sim.plant
    capacity, swell = plant.geometry.bucket_capacity_m3, plant.soil.soil.swell
    done = [p for p in ledger.passes[:-1]]  # the last one may be cut short by the run's end
    assert len(done) >= 2
    for p in done:
        fill = p["load_m3"] * swell / capacity
        assert 0.9 <= fill <= 1.1, p
        assert p["spilled_holding_m3"] <= SPILL_SHARE * p["load_m3"], p
