"""The automatic depth in lockstep (issue 26): the demo job in soil harder than the job says,
from a start depth too deep for it. With the job's auto_depth the machine eases the stalled
pass itself, at once, and the job goes on with fewer stalls than the scripted operator's
easing gives it, and more soil moved; the scripted operator eases nothing."""

from __future__ import annotations

import pytest

from bench.bench_cycle_seeds import write_job
from daemon.cycle.depth import STALL_DEPTH_FACTOR
from daemon.lockstep import run_job_lockstep
from daemon.shared.settings import load_file
from sim import settings as sim_config

pytestmark = pytest.mark.timeout(900)  # two jobs of 100 s in lockstep: 1-2 min each on a busy machine

DURATION_S = 100.0
START_DEPTH_M = 0.5  # the soil stalls a pass 22 cm deep (BENCHMARKS.md, the automatic depth)


def _run(tmp_path, auto: bool):
    sim = sim_config.load_file(None, [*sim_config.EXAMPLE_SITE_OVERRIDES, "soil.soil_class=difficult"])
    keys = {"depth_m": START_DEPTH_M, **({"auto_depth": True, "depth_min_m": 0.08} if auto else {})}
    out = tmp_path / ("auto" if auto else "scripted")
    out.mkdir()
    return run_job_lockstep(load_file(), sim, write_job(out, **keys), duration_s=DURATION_S)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("auto_depth")
    return _run(tmp, False), _run(tmp, True)


def test_the_machine_eases_a_stalling_pass_itself_and_stalls_less_than_the_scripted_operator(runs):
    scripted, auto = runs
    s, a = scripted.summary, auto.summary
    assert s["state"] == a["state"] == "working", (s["reason"], a["reason"])
    assert s["depth_eased"] >= 2 and s["stalls"] >= 3, "the start depth is too deep: the scripted operator eases it"
    assert a["depth_eased"] == 0, "with the automatic depth the scripted operator eases nothing"
    assert a["stalls"] < s["stalls"], (a["stalls"], s["stalls"])
    assert a["volume_m3"] > s["volume_m3"] and a["cycles"] >= s["cycles"]
    assert a["overdig_bucket_m"] <= 0.03


def test_each_change_is_an_event_the_first_the_stall_s_easing_at_once(runs):
    _, auto = runs
    events = auto.cycle.events
    kinds = [e["event"] for e in events]
    first_stall = kinds.index("stalled")
    changes = [e for e in events if e["event"] == "depth_changed"]
    first = changes[0]
    assert events[first_stall]["auto_depth_m"] == pytest.approx(START_DEPTH_M * STALL_DEPTH_FACTOR)
    # at once: in the same tick as the stall, the rest of the pass regenerated from the bucket's pose
    assert kinds.index("depth_changed") == first_stall + 1 and first["t_s"] == events[first_stall]["t_s"]
    assert (first["why"], first["old_m"], first["regenerated"]) == ("stalled", START_DEPTH_M, True)
    assert first["new_m"] == pytest.approx(START_DEPTH_M * STALL_DEPTH_FACTOR) and 0.0 < first["speed"] < 1.0
    # every change within the operator's bounds, reported in the job's summary too
    assert all(0.08 <= c["new_m"] <= 3.0 for c in changes)
    assert [e for e in auto.summary["events"] if e["event"] == "depth_changed"] == changes
    # a pass that ran near full speed with the bucket not full deepened the next ones
    fast = [c for c in changes if c["why"] == "fast"]
    assert fast and all(c["new_m"] > c["old_m"] and c["speed"] >= 0.9 and c["fill"] < 0.9 for c in fast)
    assert auto.cycle.status()["auto_depth"]["changes"] == len(changes)


def test_with_the_automatic_depth_off_the_machine_changes_no_depth(runs):
    scripted, _ = runs
    assert not [e for e in scripted.cycle.events if e["event"] == "depth_changed"]
    assert all(e["auto_depth_m"] is None for e in scripted.cycle.events if e["event"] == "stalled")
    assert scripted.cycle.status()["auto_depth"] is None
