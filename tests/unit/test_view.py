"""The 3D view: the PNG and the offline HTML replay contain the machine, terrain and
trajectories (sim.view), and `backhoe sim --lockstep` / `backhoe view` write them."""

from __future__ import annotations

import json
import re
import subprocess
import sys

import pytest

from sim.lockstep import run_dig
from sim.view import render_run, write_run
from sim.view.machine import machine_lines

import os
BACKHOE = os.path.join(os.path.dirname(sys.executable), "backhoe")


@pytest.fixture(scope="module")
def dig():
    from daemon.shared import settings as machine_settings
    from sim import settings as sim_config

    return run_dig(machine_settings.load_file(), sim_config.load_file(), 8.0)


def test_png_and_html_are_written(dig, tmp_path):
    paths = write_run(tmp_path, dig.summary, dig.trace)
    png = paths["png"].read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000
    html = paths["html"].read_text(encoding="utf-8")
    assert "<canvas" in html and 'type="range"' in html  # the view and its time slider
    assert not re.search(r"""(src|href)=["']https?:""", html)  # nothing fetched: works offline
    data = json.loads(re.search(r'<script id="data" type="application/json">(.*?)</script>', html, re.S).group(1))
    assert data["terrain"]["h0"] and len(data["terrain"]["h0"]) == len(data["terrain"]["e"]) * len(data["terrain"]["n"])  # terrain
    assert len(data["tip"]) == len(data["planned"]) == 3 * len(data["t"]) and len(data["t"]) > 100  # both trajectories
    assert set(data["joints"]) == {"boom", "arm", "bucket", "swing"} and data["model"]["faces"]  # the machine
    assert data["design"]["tris"] and data["truck"]["faces"]  # design surface, truck
    for word in ("machineFaces", "terrainFaces", "loadFaces", "D.tip", "D.planned", "D.passes"):  # what the page draws
        assert word in html


def test_machine_is_drawn_from_its_parts(dig):
    lines = machine_lines(dig.trace, 0)
    assert any(k.startswith("undercarriage") for k in lines) and any(k.startswith("upper") for k in lines)
    assert {"boom", "arm", "bucket"} <= set(lines)
    boom = lines["boom"]
    length = sum((a - b) ** 2 for a, b in zip(boom[0], boom[1])) ** 0.5
    assert length == pytest.approx(dig.trace["machine"]["boom_length_m"], rel=1e-6)


def test_view_rewrites_from_the_recorded_trace(dig, tmp_path):
    write_run(tmp_path, dig.summary, dig.trace)
    (tmp_path / "snapshot.png").unlink()
    (tmp_path / "replay.html").unlink()
    paths = render_run(tmp_path)
    assert paths["png"].exists() and paths["html"].exists()


def test_lockstep_command_writes_run_json(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.run([BACKHOE, "sim", "--lockstep", "--duration", "6", "--out", str(out),
                           "--soil", "difficult", "--seed", "3"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    run = json.loads((out / "run.json").read_text())
    for key in ("realtime_factor", "volume_removed_m3", "bucket_m3", "truck_m3", "spilled_m3", "conservation_error"):
        assert key in run
    assert run["soil_class"] == "difficult" and run["seed"] == 3
    assert (out / "replay.html").exists() and (out / "snapshot.png").exists()
    assert "sim: 100%" in proc.stderr  # the progress bar (not a terminal: a line per 10 %)
    proc = subprocess.run([BACKHOE, "view", str(out)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
