"""The shipped demo keeps working when the plant, the controller or the supervisor change:
the demo moves complete, and the demo job runs its cycles and writes the summary the issue
asks for (lockstep, shipped machine, simulator and job)."""

from __future__ import annotations

import json

import pytest

from daemon.cli import main
from daemon.cli._demo_job import SUMMARY_KEYS
from daemon.cycle.job import load_job_file
from daemon.shared.product_model.asbuilt import AsBuiltStore
from daemon.shared.settings import CONFIG_DIR, load_file
from sim import settings as sim_config
from sim.soil import soil_class


def test_the_demo_moves_complete_in_lockstep(tmp_path, capsys):
    assert main(["demo", "--lockstep", "--moves", "--out", str(tmp_path)]) == 0, capsys.readouterr().out
    report = json.loads((tmp_path / "lockstep.json").read_text())
    assert report["moves"]["state"] == "done"
    assert len(report["moves"]["reached_s"]) == 4


def test_the_demo_job_reports_its_summary(tmp_path, capsys):
    report = tmp_path / "report.json"
    # 30 s of the job: still working, so not finished (status 1: 0 is for a job done), but
    # cycles done and every figure reported
    rc = main(["demo", "--lockstep", "--timeout", "30", "--out", str(tmp_path / "run"), "--report", str(report)])
    out = capsys.readouterr().out
    summary = json.loads(report.read_text())
    assert summary["state"] == "working", summary["reason"]
    assert rc == 1
    assert set(SUMMARY_KEYS) <= set(summary)
    assert summary["cycles"] >= 1 and summary["volume_m3"] > 0.2
    assert summary["mean_cycle_s"] > 0 and summary["m3_per_h"] > 0
    assert summary["run_dir"] == str(tmp_path / "run")
    assert "phase" in out and "cycles" in out
    # where the cycles' time goes: each moving phase a full cycle passes through, in seconds
    phases = summary["phase_median_s"]
    assert {"travel", "excavate", "swing_to_truck", "unload"} <= set(phases)
    assert all(0.0 <= v < summary["mean_cycle_s"] for v in phases.values())  # to_unload may be 0: over the bed already
    assert all(phases[name] > 0.0 for name in ("travel", "excavate", "swing_to_truck", "unload"))
    assert sum(phases.values()) < 1.2 * max(summary["cycle_times_s"])
    assert "phase medians: travel " in out
    # and how fast the plan's clock ran there, and what held it back
    clock = summary["clock"]
    assert {"travel", "excavate"} <= set(clock)
    for phase in clock.values():
        assert phase["s"] > 0.0 and 0.0 <= phase["mean_speed"] <= 1.0
        assert sum(phase["slowed_by_s"].values()) <= phase["s"] + 1e-9
        assert set(phase["slowed_by_s"]) <= {"tip", "boom", "arm", "bucket", "swing"}
    assert "plan clock, mean speed: travel " in out
    # the simulator's ledger beside the machine's measure, every volume in bank m3: what was
    # removed is in the truck, on the ground or in the bucket; the two measures of the cut agree
    ledger = summary["ledger"]
    assert summary["volume_unit"] == ledger["unit"] == "m3 bank"
    assert summary["spilled_m3"] == ledger["spilled_m3"] >= 0.0 and summary["truck_m3"] == pytest.approx(ledger["truck_m3"], abs=1e-9)
    assert ledger["removed_m3"] == pytest.approx(ledger["truck_m3"] + ledger["spilled_m3"] + ledger["bucket_m3"], rel=1e-6)
    assert 0.7 < ledger["removed_m3"] / summary["volume_m3"] < 1.3
    assert "the simulator's ledger (bank m3): removed " in out
    # the fill factor: the load when each scoop ends over the heaped capacity, both loose
    fill = summary["fill_factor"]
    swell = soil_class(sim_config.load_file().soil.soil_class).swell
    assert fill["capacity_m3"] == load_file().geometry.bucket_capacity_m3
    assert len(fill["per_cycle"]) >= summary["cycles"]
    for scoop in fill["per_cycle"]:
        assert scoop["load_m3"] == pytest.approx(scoop["bucket_m3"] * swell)
        assert scoop["fill_factor"] == pytest.approx(scoop["load_m3"] / fill["capacity_m3"])
        assert 0.05 < scoop["fill_factor"] <= 1.0 + 1e-9  # in the ground the bucket holds its heaped capacity at most
    assert fill["mean"] == pytest.approx(sum(f["fill_factor"] for f in fill["per_cycle"]) / len(fill["per_cycle"]))
    assert f"fill factor (load at the end of the scoop / heaped capacity {fill['capacity_m3']:g} m3, loose): mean {fill['mean']:.2f}" in out
    assert json.loads((tmp_path / "run" / "summary.json").read_text()) == summary
    store = tmp_path / "run" / "asbuilt.sqlite"
    written = summary["asbuilt"]["passes_written"]
    # every finished pass, and the one under way when the timeout stopped the run (if any)
    cut_short = 1 if summary["phase"] == "excavate" else 0
    assert summary["asbuilt"]["path"] == str(store) and written == summary["passes"] + cut_short
    with AsBuiltStore.open(store) as asbuilt:
        assert len(asbuilt.passes()) == written
    assert f"as-built record: {store}, {written} passes (backhoe asbuilt info --store {store})" in out


def test_the_demo_runs_the_13t_machine_on_its_own_sim_file_job_and_terrain(tmp_path, capsys):
    terrain, design = tmp_path / "ground.xml", tmp_path / "design.xml"  # of one's own, named on the command line
    terrain.write_bytes((CONFIG_DIR / "example-terrain.xml").read_bytes())
    design.write_bytes((CONFIG_DIR / "example-design.xml").read_bytes())
    out = tmp_path / "run"
    rc = main(["demo", "--lockstep", "--machine", str(CONFIG_DIR / "machine-13t.toml"), "--sim", str(CONFIG_DIR / "sim-13t.toml"),
               "--job", str(CONFIG_DIR / "demo-job-13t.toml"), "--terrain", str(terrain), "--design", str(design),
               "--site", str(CONFIG_DIR / "site.toml"), "--timeout", "25", "--out", str(out)])
    text = capsys.readouterr().out
    summary = json.loads((out / "summary.json").read_text())
    assert rc == 1 and summary["state"] == "working", summary["reason"]  # 25 s: still working
    assert summary["cycles"] >= 1 and summary["alarms"] == []
    job = load_job_file(out / "job.toml")  # the job as run: the command line's terrain and design
    assert job.terrain_path == terrain.resolve() and job.design_path == design.resolve()
    assert f"(terrain {terrain.resolve()})" in text
    assert load_job_file(CONFIG_DIR / "demo-job-13t.toml").truck == job.truck  # the rest is the job file's


def test_the_demo_refuses_a_design_that_is_not_there_before_it_starts(tmp_path, capsys):
    assert main(["demo", "--lockstep", "--design", str(tmp_path / "none.xml"), "--out", str(tmp_path / "run")]) == 2
    assert f"--design {tmp_path / 'none.xml'}: no such file" in capsys.readouterr().err


def test_a_rerun_in_the_same_directory_records_in_a_store_of_its_own_unless_told_to_continue(tmp_path, capsys):
    out = tmp_path / "run"

    def demo(*extra):
        main(["demo", "--lockstep", "--timeout", "12", "--out", str(out), *extra])
        capsys.readouterr()
        return json.loads((out / "summary.json").read_text())["asbuilt"]

    first = demo()
    second = demo()
    assert first["path"] == str(out / "asbuilt.sqlite") and second["path"] == str(out / "asbuilt-2.sqlite")
    with AsBuiltStore.open(out / "asbuilt.sqlite") as store:
        assert len(store.passes()) == first["passes_written"] > 0  # the first run's record untouched
    with AsBuiltStore.open(out / "asbuilt-2.sqlite") as store:
        assert len(store.passes()) == second["passes_written"] > 0
    third = demo("--continue-asbuilt")
    assert third["path"] == second["path"]
    with AsBuiltStore.open(out / "asbuilt-2.sqlite") as store:
        assert len(store.passes()) == second["passes_written"] + third["passes_written"]
