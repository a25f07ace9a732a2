"""The finished surface at the design where spill lay, in lockstep on the example site, on
simulated time: the demo job on a trench already dug to its design but for a layer at the
start point (so that its excavation is short), heaps of spilled soil put on the simulator's
ground only, and the scripted operator's finishing (the job file's ``finish``): the
simulator's ground surveyed, the survey loaded, the finishing confirmed, its shaping passes
along the design. Judged on the simulator's ground where the heaps lay, and against the same
job without the finishing."""

from __future__ import annotations

import math

import numpy as np
import pytest

from daemon.app import job_cycle
from daemon.cycle.job import load_job_file
from daemon.lockstep import run_job_lockstep
from daemon.shared.product_model.terrain import TerrainGrid
from daemon.shared.settings import CONFIG_DIR, load_file, load_site_file
from sim import settings as sim_config

JOB = CONFIG_DIR / "demo-job.toml"
# Heaps of spill on the simulator's ground: (along the dig line from the swing centre, across
# it to the left, m; bank m3): on the floor, at the far wall's toe, on the far wall.
HEAPS = ((4.4, 0.0, 0.10), (5.6, -0.15, 0.08), (6.6, 0.1, 0.06))
HEAP_RADIUS_M = 0.4
LAYER_M = 0.12  # left above the floor's design at the start point's end of it
BOUND_M = 0.03  # the floor and the slopes where the heaps lay: within this of the design (RMS, normal to it)


def _dug(tmp_path, settings, site):
    """The job's terrain dug to the design, a layer LAYER_M thick left on the floor near the
    far wall (where the excavation's first pass goes), as a grid file; the job file on it."""
    cycle, _ = job_cycle(settings, site, load_job_file(JOB))
    t, d = cycle.site.terrain, cycle.site.design_heights
    h = np.where(np.isfinite(d), np.minimum(t.h_m, d), t.h_m)
    xx, yy = t.centres()
    pose = (11534.628, 22623.192)  # the swing centre (config/demo-job.toml)
    along, across = xx - pose[0], yy - pose[1]
    h = np.where((along > 4.6) & (along < 5.5) & (np.abs(across) < 0.8), d + LAYER_M, h)
    TerrainGrid(t.x0_m, t.y0_m, t.cell_m, h, "dug").save(tmp_path / "dug.npz", site.site.zone)
    text = JOB.read_text(encoding="utf-8")
    text = text.replace('design = "example-design.xml"', f'design = "{CONFIG_DIR / "example-design.xml"}"')
    text = text.replace('terrain = "example-terrain.xml"', f'terrain = "{tmp_path / "dug.npz"}"')
    finished = tmp_path / "job.toml"
    finished.write_text(text, encoding="utf-8")
    plain = tmp_path / "job-plain.toml"
    plain.write_text(text.replace("finish = true", "finish = false"), encoding="utf-8")
    return finished, plain


class Heaps:
    """An `on_step`: at the first step, the heaps on the simulator's ground (the machine's
    terrain does not have them), and the cells they cover kept."""

    def __init__(self):
        self.cells: list[tuple[int, int]] | None = None

    def __call__(self, t_s, controller, sim) -> None:
        if self.cells is not None:
            return
        terrain = sim.plant.terrain
        pose = sim.machine_pose()
        c, s = math.cos(pose.heading_rad), math.sin(pose.heading_rad)
        cells = set()
        for along, left, m3 in HEAPS:
            x, y = pose.x_m + along * c + left * s, pose.y_m + along * s - left * c
            terrain.deposit(x, y, m3, radius_m=HEAP_RADIUS_M)
            i0, j0 = int((x - terrain.x0_m) / terrain.cell_m), int((y - terrain.y0_m) / terrain.cell_m)
            r = int(HEAP_RADIUS_M / terrain.cell_m)
            cells |= {(i, j) for i in range(i0 - r, i0 + r + 1) for j in range(j0 - r, j0 + r + 1)
                      if math.hypot((i - i0) * terrain.cell_m, (j - j0) * terrain.cell_m) <= HEAP_RADIUS_M}
        self.cells = sorted(cells)


def _run(job, settings):
    sim = sim_config.load_file(None, (*sim_config.EXAMPLE_SITE_OVERRIDES[1:], f'terrain.file="{job.parent / "dug.npz"}"'))
    heaps = Heaps()
    return run_job_lockstep(settings, sim, job, duration_s=400.0, on_step=heaps), heaps


def _where_heaps_lay(run, heaps) -> dict:
    """The simulator's ground against the design at the heaps' cells inside the region:
    the largest height above it and the RMS normal to it (m)."""
    plant, site = run.lockstep.sim.plant, run.cycle.site
    t = plant.terrain
    x = np.array([t.x0_m + (i + 0.5) * t.cell_m for i, _ in heaps.cells])
    y = np.array([t.y0_m + (j + 0.5) * t.cell_m for _, j in heaps.cells])
    r = site.region
    ca, sa = math.cos(r.azimuth_rad), math.sin(r.azimuth_rad)
    s, w = (x - r.x0_m) * ca + (y - r.y0_m) * sa, (x - r.x0_m) * sa - (y - r.y0_m) * ca
    inside = (s >= r.s0_m) & (s <= r.s1_m) & (np.abs(w) <= r.half_width_m)
    x, y = x[inside], y[inside]
    h = np.array([t.heights_m[i, j] for (i, j), k in zip(heaps.cells, inside) if k])
    d = site.design.heights_at(x, y)
    step = 0.02  # the design's gradient there, for the error normal to it
    gx = (site.design.heights_at(x + step, y) - site.design.heights_at(x - step, y)) / (2 * step)
    gy = (site.design.heights_at(x, y + step) - site.design.heights_at(x, y - step)) / (2 * step)
    ok = np.isfinite(d) & np.isfinite(gx) & np.isfinite(gy)
    err = (h - d)[ok] / np.sqrt(1.0 + gx[ok] ** 2 + gy[ok] ** 2)
    return {"cells": int(ok.sum()), "above_m": float(err.max()), "rms_m": float(np.sqrt(np.mean(err * err)))}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    settings, site = load_file(), load_site_file()
    tmp = tmp_path_factory.mktemp("finish")
    finished, plain = _dug(tmp, settings, site)
    return _run(finished, settings), _run(plain, settings)


def test_the_finishing_takes_the_spill_off_the_floor_and_the_slopes_down_to_the_design(runs):
    (run, heaps), (plain, plain_heaps) = runs
    s = run.summary
    assert s["state"] == "done", s["reason"]
    rounds = s["finishing"]
    assert rounds and "error" not in rounds[0]["load_survey"] and rounds[0]["finish"]["confirmed"] is True, rounds
    events = [e["event"] for e in run.cycle.events]
    assert "survey_loaded" in events and "finishing_started" in events
    done = [e for e in run.cycle.events if e["event"] == "job_done"]
    assert done[0]["finishing"] is False and done[-1]["finishing"] is True  # the excavation's end, then the finishing's
    # the same job without the finishing leaves the heaps where they lay ...
    before = _where_heaps_lay(plain, plain_heaps)
    assert plain.summary["state"] == "done" and plain.summary["finishing"] == []
    assert before["cells"] > 50 and before["above_m"] > 0.1 and before["rms_m"] > BOUND_M, before
    # ... the finishing takes them down to the design, the whole bucket never deeper than the bound below it
    after = _where_heaps_lay(run, heaps)
    assert after["cells"] == before["cells"]
    assert after["rms_m"] <= BOUND_M and after["above_m"] <= 2 * BOUND_M, (before, after)
    assert s["overdig_bucket_m"] <= BOUND_M
    # and the region's floor (its slopes' cells are judged where the heaps lay: on the 1:0.25
    # wall a 10 cm cell spans 40 cm of the design's height, whatever the bucket does)
    assert s["grade_parts"]["floor"]["rms_m"] <= BOUND_M, s["grade_parts"]
    assert s["grade_normal_rms_m"] < plain.summary["grade_normal_rms_m"]
