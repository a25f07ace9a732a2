"""The work cycle's passes in the durable as-built store, in lockstep on the example site: every
pass the machine's terrain took is in the store, the store rebuilds that terrain, and a run
opened on the same store (a restart) starts from the as-built surface, not the survey."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from daemon.lockstep import run_job_lockstep
from daemon.cycle.phases import Phase
from daemon.shared.product_model.asbuilt import AsBuiltStore
from daemon.shared.settings import CONFIG_DIR, load_file
from sim import settings as sim_config

JOB = CONFIG_DIR / "demo-job.toml"


def _run(store, duration_s: float):
    sim = sim_config.load_file(None, sim_config.EXAMPLE_SITE_OVERRIDES)
    return run_job_lockstep(load_file(), sim, JOB, duration_s=duration_s, asbuilt=store)


def _remaining_at_start(run) -> float:
    return next(e["remaining_m3"] for e in run.cycle.events if e["event"] == "pattern_selected")


@pytest.fixture(scope="module")
def first(tmp_path_factory):
    path = tmp_path_factory.mktemp("asbuilt") / "asbuilt.sqlite"
    return path, _run(path, 60.0)


def test_every_pass_is_in_the_store_and_the_store_rebuilds_the_machines_terrain(first):
    path, run = first
    cycle = run.cycle
    report = run.summary["asbuilt"]
    assert report["created"] is True and report["errors"] == 0 and report["pending"] == 0
    # the run ends where the clock stops: a pass under way then is recorded as far as it went
    cut_short = 1 if cycle.phase is Phase.EXCAVATE else 0
    assert cycle.passes >= 2 and report["passes_written"] == cycle.passes + cut_short
    with AsBuiltStore.open(path) as store:
        passes = store.passes()
        assert len(passes) == cycle.passes + cut_short
        assert sum(p.cut_m3 for p in passes) == pytest.approx(cycle.site.cut_m3, rel=1e-9)
        assert cycle.site.cut_m3 > 0.5
        for p in passes:
            assert p.machine_id == load_file().machine.id and p.mode == "trench" and p.n_points > 0
            assert 0.0 < p.t_start_s < p.t_end_s <= run.summary["sim_seconds"]
            assert p.min_clearance_m is not None  # design protection was on
        assert [p.meta["cycle"] for p in passes] == sorted(p.meta["cycle"] for p in passes)
        terrain = store.terrain()
    mine = cycle.site.terrain.h_m
    finite = np.isfinite(mine)
    assert np.array_equal(np.isfinite(terrain.h_m), finite)
    np.testing.assert_array_equal(terrain.h_m[finite], mine[finite])


def test_a_pass_under_way_when_the_run_ends_is_recorded_as_far_as_it_went(tmp_path):
    # 21 s of the demo job: the second pass (18-24 s) is still cutting
    path = tmp_path / "asbuilt.sqlite"
    run = _run(path, 21.0)
    assert run.cycle.phase is Phase.EXCAVATE and run.cycle.passes == 1
    with AsBuiltStore.open(path) as store:
        passes = store.passes()
    assert len(passes) == 2 and passes[1].cut_m3 > 0.0
    assert sum(p.cut_m3 for p in passes) == pytest.approx(run.cycle.site.cut_m3, rel=1e-9)
    assert passes[1].t_end_s == pytest.approx(run.summary["sim_seconds"], abs=0.05)


def test_a_run_on_the_same_store_starts_from_the_as_built_terrain(first, tmp_path):
    path, fresh = first
    again = tmp_path / "asbuilt.sqlite"
    shutil.copy(path, again)  # the store as a restart finds it (closed: no WAL left beside it)
    run = _run(again, 3.0)
    report = run.summary["asbuilt"]
    # every pass the first run wrote, the one cut short where its clock stopped included
    assert report["created"] is False and report["passes_before"] == fresh.summary["asbuilt"]["passes_written"]
    assert _remaining_at_start(run) < _remaining_at_start(fresh) - 0.5 * fresh.cycle.site.cut_m3
