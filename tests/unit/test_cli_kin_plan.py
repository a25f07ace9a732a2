"""`backhoe kin` and `backhoe plan`: outputs, JSON schemas, refusals with their exit status and
one-line reasons, the polyline file formats and the plot."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys

import pytest

from daemon.shared import settings
from daemon.cli import main
from daemon.cli._processes import backhoe_command
from daemon.shared.geometry import kinematics as kin

MACHINE = settings.load_file()
GROUND = -MACHINE.geometry.boom_foot_height_m


def run(capsys, *argv):
    status = main(list(argv))
    out, err = capsys.readouterr()
    return status, out, err


def one_error_line(err: str) -> str:
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith("backhoe: error: ")
    return lines[0]


# ---------------------------------------------------------------------------------------
# backhoe kin


def test_kin_fk_json(capsys):
    status, out, err = run(capsys, "kin", "fk", "0.3", "-1.5", "-1.0", "--json")
    assert status == 0 and err == ""
    data = json.loads(out)
    assert set(data) == {"x_m", "z_m", "phi_rad"}
    assert (data["x_m"], data["z_m"], data["phi_rad"]) == pytest.approx(tuple(kin.forward(0.3, -1.5, -1.0, MACHINE.geometry)))


def test_kin_fk_text_and_a_note_outside_the_ranges(capsys):
    status, out, err = run(capsys, "kin", "fk", "0", "0", "0")
    assert status == 0
    assert "x_m=10.0750" in out and "z_m=0.0000" in out
    assert "arm 0.000 rad is outside its range" in err  # fk computes, but says so


def test_kin_ik_json_round_trips(capsys):
    x, z, phi = kin.forward(0.2, -1.6, -0.8, MACHINE.geometry)
    status, out, _ = run(capsys, "kin", "ik", repr(x), repr(z), repr(phi), "--json")
    assert status == 0
    data = json.loads(out)
    assert set(data) == {"boom_rad", "arm_rad", "bucket_rad"}
    assert (data["boom_rad"], data["arm_rad"], data["bucket_rad"]) == pytest.approx((0.2, -1.6, -0.8))


def test_kin_ik_negative_arguments_and_text(capsys):
    status, out, _ = run(capsys, "kin", "ik", "6", "-3", "-2")
    assert status == 0
    assert out.startswith("boom_rad=") and "arm_rad=-" in out


def test_kin_ik_refuses_an_unreachable_target(capsys):
    status, out, err = run(capsys, "kin", "ik", "12.4", "0", "0", "--json")
    assert status == 1 and out == ""
    line = one_error_line(err)
    assert "tip 12.40 m from the boom foot; reach is" in line


def test_kin_ik_refuses_a_joint_limit(capsys):
    x, z, phi = kin.forward(0.0, MACHINE.joints.arm.max_rad + 0.1, -1.0, MACHINE.geometry)
    status, _, err = run(capsys, "kin", "ik", repr(x), repr(z), repr(phi))
    assert status == 1
    line = one_error_line(err)
    assert "arm" in line and "max_rad" in line and "by 0.100 rad" in line


def test_kin_uses_the_machine_file(capsys, tmp_path):
    text = settings.DEFAULT_MACHINE_FILE.read_text().replace("boom_length_m = 5.70", "boom_length_m = 6.20")
    machine = tmp_path / "machine.toml"
    machine.write_text(text)
    _, out, _ = run(capsys, "kin", "fk", "0", "0", "0", "--json", "--machine", str(machine))
    assert json.loads(out)["x_m"] == pytest.approx(6.20 + 2.925 + 1.45)


def test_kin_bad_machine_file_exits_2(capsys, tmp_path):
    machine = tmp_path / "bad.toml"
    machine.write_text("[geometry]\nboom_length_m = -1\n")
    status, _, err = run(capsys, "kin", "fk", "0", "0", "0", "--machine", str(machine))
    assert status == 2
    assert "boom_length_m" in err


def test_kin_non_finite_argument_is_a_usage_error(capsys):
    status, _, err = run(capsys, "kin", "ik", "nan", "0", "0")
    assert status == 2
    assert "X must be a finite number" in one_error_line(err)


# ---------------------------------------------------------------------------------------
# backhoe plan


SAMPLE_KEYS = {"t_s", "x_m", "z_m", "phi_rad", "boom_rad", "arm_rad", "bucket_rad", "segment"}


@pytest.mark.parametrize(
    "mode, start, depth",
    [("upward", "7", "0.4"), ("downward", "7.0", "0.3"), ("trench", "6.5", "0.5"), ("cut-slope", "6.5", "0.5"),
     ("embankment-slope", "6.0", "0.5"), ("floor", "7.0", "0.3"), ("loading", "6.5", "0.6")],
)
def test_plan_json_schema_for_every_mode(capsys, mode, start, depth):
    status, out, err = run(capsys, "plan", mode, "--start", start, "--depth", depth, "--json")
    assert status == 0, err
    data = json.loads(out)
    assert data["mode"] == mode
    assert isinstance(data["duration_s"], float) and data["duration_s"] > 1.0
    assert isinstance(data["area_m2"], float)
    samples = data["samples"]
    assert len(samples) > 50
    assert all(set(s) == SAMPLE_KEYS for s in samples)
    assert samples[0]["t_s"] == 0.0 and samples[-1]["t_s"] == pytest.approx(data["duration_s"])
    times = [s["t_s"] for s in samples]
    assert times == sorted(times)
    if mode in ("upward", "downward", "trench"):
        assert data["area_m2"] == pytest.approx(data["target_area_m2"], rel=0.02)
    elif mode != "loading":  # shaping: up to one bucket load (or the end of the run)
        assert 0.0 < data["area_m2"] <= data["target_area_m2"] * 1.02
    # every sample's joints put the tip where the sample says
    for s in samples[:: max(1, len(samples) // 20)]:
        x, z, _ = kin.forward(s["boom_rad"], s["arm_rad"], s["bucket_rad"], MACHINE.geometry)
        assert (x, z) == pytest.approx((s["x_m"], s["z_m"]), abs=1e-9)


def test_plan_start_x_alone_lies_on_the_terrain(capsys, tmp_path):
    terrain = tmp_path / "terrain.csv"
    terrain.write_text("x_m,z_m\n0,-1.95\n6,-1.95\n9,-0.95\n")
    _, out, _ = run(capsys, "plan", "upward", "--start", "7.5", "--depth", "0.3", "--terrain", str(terrain), "--json")
    data = json.loads(out)
    assert data["start"] == {"x_m": 7.5, "z_m": pytest.approx(-1.95 + 0.5)}
    last_approach = [s for s in data["samples"] if s["segment"] == "approach"][-1]
    assert (last_approach["x_m"], last_approach["z_m"]) == pytest.approx((7.5, -1.45))


def test_plan_flat_ground_by_default_and_start_with_z(capsys):
    _, out, _ = run(capsys, "plan", "floor", "--start", "7.0", "--depth", "0.3", "--json")
    assert json.loads(out)["start"]["z_m"] == pytest.approx(GROUND)
    _, out, _ = run(capsys, "plan", "upward", "--start", f"7.0,{GROUND}", "--depth", "0.3", "--json")
    assert json.loads(out)["start"] == {"x_m": 7.0, "z_m": GROUND}


def test_plan_text_summary(capsys):
    status, out, _ = run(capsys, "plan", "upward", "--start", "7", "--depth", "0.4", "--soil", "easy")
    assert status == 0
    assert out.startswith("upward: start x=7.00 m")
    assert "soil easy (K_d 0.975)" in out
    assert "swept area" in out and "duration" in out
    for segment in ("approach", "cutting", "scooping", "lift"):
        assert segment in out


def test_plan_soil_by_kd_and_auto_depth(capsys):
    _, out, _ = run(capsys, "plan", "upward", "--start", "7", "--depth", "auto", "--soil", "0.6", "--json")
    data = json.loads(out)
    assert data["soil"] == "difficult" and data["kd"] == 0.6
    from daemon.planning import soil

    assert data["depth_m"] == pytest.approx(soil.approximate_depth_m(soil.soil_class("difficult"), MACHINE.geometry, 0.6))


def test_plan_design_file_json_and_csv(capsys, tmp_path):
    design_json = tmp_path / "design.json"
    design_json.write_text(json.dumps({"points": [[-5, -2.2], [20, -2.2]]}))
    design_csv = tmp_path / "design.csv"
    design_csv.write_text("# floor 0.25 m down\n-5,-2.2\n20,-2.2\n")
    for design in (design_json, design_csv):
        status, out, err = run(capsys, "plan", "upward", "--start", "7", "--depth", "0.4", "--design", str(design), "--json")
        assert status == 0, err
        zs = [s["z_m"] for s in json.loads(out)["samples"]]
        assert min(zs) >= -2.2 - 1e-9


def test_plan_plot_writes_a_png(capsys, tmp_path):
    png = tmp_path / "plan.png"
    status, out, _ = run(capsys, "plan", "cut-slope", "--start", "6.5", "--depth", "0.5", "--plot", str(png))
    assert status == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert png.stat().st_size > 20_000
    assert f"plot: {png}" in out


@pytest.mark.parametrize(
    "argv, message",
    [
        (["plan", "sideways", "--start", "7", "--depth", "0.4"], "unknown mode 'sideways'"),
        (["plan", "upward", "--start", "seven", "--depth", "0.4"], "--start 'seven': expected X or X,Z"),
        (["plan", "upward", "--start", "7,1,2", "--depth", "0.4"], "expected X or X,Z"),
        (["plan", "upward", "--start", "7", "--depth", "-0.4"], "--depth '-0.4': must be a number > 0"),
        (["plan", "upward", "--start", "7", "--depth", "deep"], "expected a depth in metres or 'auto'"),
        (["plan", "upward", "--start", "7", "--depth", "0.4", "--soil", "mud"], "--soil: unknown soil class 'mud'"),
        (["plan", "upward", "--start", "7", "--depth", "0.4", "--soil", "0.92"], "between Table 2's classes"),
        (["plan", "upward", "--start", "7", "--depth", "0.4", "--terrain", "/nonexistent/t.csv"], "cannot read"),
    ],
)
def test_plan_bad_arguments_get_one_line_and_status_2(capsys, argv, message):
    status, out, err = run(capsys, *argv)
    assert status == 2 and out == ""
    assert message in one_error_line(err)


def test_plan_bad_polyline_file_is_a_usage_error(capsys, tmp_path):
    bad = tmp_path / "terrain.csv"
    bad.write_text("0,-1.95\n5,-1.95\n4,-1.95\n")
    status, _, err = run(capsys, "plan", "upward", "--start", "7", "--depth", "0.4", "--terrain", str(bad))
    assert status == 2
    line = one_error_line(err)
    assert "--terrain" in line and "increase strictly" in line


def test_plan_refused_pass_exits_1_with_the_reason(capsys):
    status, out, err = run(capsys, "plan", "upward", "--start", "11", "--depth", "0.4", "--json")
    assert status == 1 and out == ""
    assert "upward pass refused" in one_error_line(err)
    status, _, err = run(capsys, "plan", "upward", "--start", "7", "--depth", "2.0", "--soil", "difficult")
    assert status == 1
    assert "more than one bucket load" in one_error_line(err)


def test_plan_missing_depth_is_an_argparse_error():
    with pytest.raises(SystemExit) as info:
        main(["plan", "upward", "--start", "7"])
    assert info.value.code == 2


# ---------------------------------------------------------------------------------------
# As separate processes: the console script


def test_console_script_kin_ik_refusal():
    proc = subprocess.run(backhoe_command() + ["kin", "ik", "12.4", "0", "0"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1
    assert proc.stdout == ""
    assert proc.stderr.strip().startswith("backhoe: error: ") and len(proc.stderr.strip().splitlines()) == 1


def test_console_script_plan_json_and_plot(tmp_path):
    png = tmp_path / "p.png"
    env = dict(os.environ, MPLBACKEND="")  # the plot chooses Agg itself
    proc = subprocess.run(
        backhoe_command() + ["plan", "trench", "--start", "6.5", "--depth", "0.5", "--json", "--plot", str(png)],
        capture_output=True, text=True, timeout=120, env=env,
    )
    assert proc.returncode == 0, proc.stderr
    data = json.loads(proc.stdout)
    assert data["mode"] == "trench" and data["samples"] and math.isfinite(data["duration_s"])
    assert png.exists()


def test_a_reader_that_goes_away_ends_the_command_quietly(monkeypatch, capsys):
    class Gone:
        def write(self, text):
            raise BrokenPipeError(32, "Broken pipe")

        def flush(self):
            pass

    monkeypatch.setattr(sys, "stdout", Gone())
    assert main(["kin", "fk", "0.3", "-1.2", "-1.0"]) == 141  # 128 + SIGPIPE, as a shell reports it
    assert "Traceback" not in capsys.readouterr().err
