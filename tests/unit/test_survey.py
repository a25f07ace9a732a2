"""Surveys: the simulator's LAS survey of its ground (density, noise, bounds, the file), read
back by the product model's one LAS reader and fitted onto the machine's grid; the fit's
refusals; the work cycle taking a survey in beside the tick; the as-built store keeping it as
the next reference terrain."""

from __future__ import annotations

import sqlite3
from types import SimpleNamespace

import laspy
import numpy as np
import pytest

from daemon.cycle.cycle import WorkCycle
from daemon.cycle.planner import PLANNING, InlinePlanner
from daemon.cycle.site import SiteModel
from daemon.operator import work
from daemon.shared.product_model.asbuilt import AsBuiltStore
from daemon.shared.product_model.landxml import TinSurface, write_landxml
from daemon.shared.product_model.survey import FILL_M, SurveyError, fit_survey
from daemon.shared.product_model.terrain import Cut, TerrainGrid, read_las_points
from daemon.shared.settings import load_file
from sim.settings import SurveySettings
from sim.survey import survey_points, write_las, write_survey
from sim.terrain import Terrain

X0, Y0 = 11530.0, 22620.0  # a corner on the example site (zone IX)


def ground() -> Terrain:
    """8 x 6 m of 10 cm cells at 25 m, with a heap of 0.5 m3 spilled at its middle."""
    t = Terrain(X0, Y0, 0.1, np.full((80, 60), 25.0))
    t.deposit(X0 + 4.0, Y0 + 3.0, 0.5, radius_m=0.6)
    return t


def machine_grid(shape=(80, 60), x0_m: float = X0) -> TerrainGrid:
    return TerrainGrid(x0_m, Y0, 0.1, np.full(shape, 25.0), "survey at the start")


def test_the_survey_has_the_density_the_noise_and_the_bounds_of_the_sim_file(tmp_path):
    t = ground()
    cfg = SurveySettings(density_per_m2=200.0, noise_m=0.02, seed=4)
    path = tmp_path / "s.las"
    points = write_survey(path, t, cfg, seed=7, zone=9)
    assert points.x_m.size == round(200.0 * 8.0 * 6.0)  # 9,600 points over 48 m2
    las = laspy.read(str(path))
    assert (las.header.version.major, las.header.version.minor, las.header.point_format.id) == (1, 4, 6)
    assert set(np.unique(las.classification)) == {2}  # ground
    assert las.header.parse_crs().to_epsg() == 6677  # JGD2011 / Japan Plane Rectangular CS IX
    x, y, h = read_las_points(path)  # x of the file is the easting: read back as site X, Y
    assert x.min() >= X0 and x.max() < X0 + 8.0 and y.min() >= Y0 and y.max() < Y0 + 6.0
    assert np.abs(x - points.x_m).max() <= 5e-4 and np.abs(h - points.h_m).max() <= 5e-4  # millimetre scale
    residual = h - t.heights_at(x, y)
    assert abs(residual.mean()) < 0.002 and residual.std() == pytest.approx(0.02, rel=0.05)
    # points spread over the ground: every square metre holds about its share
    counts, _, _ = np.histogram2d(x, y, bins=(8, 6), range=((X0, X0 + 8.0), (Y0, Y0 + 6.0)))
    assert counts.min() > 0.75 * 200.0 and counts.max() < 1.25 * 200.0
    again = survey_points(t, cfg, seed=7)
    assert np.array_equal(again.x_m, points.x_m) and np.array_equal(again.h_m, points.h_m)  # same seeds, same survey
    other = survey_points(t, SurveySettings(density_per_m2=200.0, noise_m=0.02, seed=5), seed=7)
    assert not np.array_equal(other.x_m, points.x_m)
    part = survey_points(t, cfg, seed=7, extent=(X0 + 1.0, X0 + 3.0, Y0 - 5.0, Y0 + 2.0))  # clipped to the grid
    assert part.extent == (X0 + 1.0, X0 + 3.0, Y0, Y0 + 2.0) and part.x_m.size == 800


def test_a_survey_read_back_onto_the_machine_s_grid_gives_the_ground_and_its_heap(tmp_path):
    t = ground()
    path = tmp_path / "s.las"
    write_survey(path, t, SurveySettings(density_per_m2=400.0, noise_m=0.01, seed=1), seed=1)
    fit = fit_survey(path, machine_grid(), zone=9)
    assert (fit.kind, fit.points, fit.cells) == ("point cloud", 19200, 80 * 60)  # every cell, the empty ones filled
    err = np.abs(fit.h_m - t.heights_m)
    # a cell with no point takes a neighbour's height, across the heap's edge too (0.44 m)
    assert np.mean(err < 0.04) > 0.99 and np.median(err) < 0.005
    heap = t.heights_m > 25.05
    assert heap.sum() > 50 and np.all(fit.h_m[heap] > 25.03)
    assert fit.name == "s.las" and fit.source == str(path.resolve()) and len(fit.sha256) == 64
    # a survey of part of the grid says nothing farther than FILL_M from its points
    wider = machine_grid((120, 60), x0_m=X0 - 4.0)
    part = fit_survey(path, wider, zone=9)
    xs = wider.x_centres()
    assert np.isnan(part.h_m[xs < X0 - FILL_M - 0.05]).all() and np.isfinite(part.h_m[xs > X0 + 0.05]).all()


def test_a_survey_that_cannot_replace_the_terrain_is_refused_with_its_code(tmp_path):
    t = ground()
    cfg = SurveySettings(density_per_m2=20.0, noise_m=0.0, seed=0)
    grid = machine_grid()

    def code(path, **kw) -> str:
        with pytest.raises(SurveyError) as err:
            fit_survey(path, grid, zone=9, **kw)
        assert str(path) in str(err.value)
        return err.value.code

    assert code(tmp_path / "none.las") == "SURVEY_MISSING"
    (tmp_path / "notes.txt").write_text("X Y H\n")
    assert code(tmp_path / "notes.txt") == "SURVEY_UNREADABLE"
    (tmp_path / "broken.las").write_bytes(b"LASF" + bytes(40))
    assert code(tmp_path / "broken.las") == "SURVEY_UNREADABLE"
    good = tmp_path / "good.las"
    write_survey(good, t, cfg)
    assert code(good, las_axes="NE") == "SURVEY_NO_OVERLAP"  # X and Y the other way round: beside the site
    pts = survey_points(t, cfg)
    write_las(tmp_path / "utm.las", SimpleNamespace(x_m=pts.x_m + 4.0e6, y_m=pts.y_m, h_m=pts.h_m))
    assert code(tmp_path / "utm.las") == "SURVEY_OUTSIDE_SITE"  # a UTM northing, not a zone's X
    elsewhere = Terrain(X0 + 50.0, Y0, 0.1, np.full((20, 20), 25.0))
    write_survey(tmp_path / "elsewhere.las", elsewhere, cfg)
    assert code(tmp_path / "elsewhere.las") == "SURVEY_NO_OVERLAP"
    machine_grid((40, 60)).save(tmp_path / "half.npz", zone=9)
    assert code(tmp_path / "half.npz") == "SURVEY_LAYOUT"
    tin = TinSurface("tin", np.array([[X0, Y0, 25.0], [X0 + 9, Y0, 25.0], [X0, Y0 + 9, 25.0]]), np.array([[0, 1, 2]]))
    write_landxml(tmp_path / "zone10.xml", [tin], 10, date_iso="2026-12-18", time_iso="10:00:00")
    assert code(tmp_path / "zone10.xml") == "SURVEY_OUTSIDE_SITE"
    write_landxml(tmp_path / "tin.xml", [tin], 9, date_iso="2026-12-18", time_iso="10:00:00")
    fit = fit_survey(tmp_path / "tin.xml", grid, zone=9)
    assert fit.kind == "TIN" and 0 < fit.cells < 80 * 60 and np.nanmax(np.abs(fit.h_m - 25.0)) < 1e-9
    # a file over the bound is not read at all (a sparse file: nothing written to the disk)
    from daemon.shared.product_model.survey import SURVEY_MAX_BYTES

    with open(tmp_path / "huge.las", "wb") as fh:
        fh.truncate(SURVEY_MAX_BYTES + 1)
    assert code(tmp_path / "huge.las") == "SURVEY_TOO_LARGE"
    with open(tmp_path / "huge.las", "r+b") as fh:
        fh.truncate(SURVEY_MAX_BYTES)
    assert code(tmp_path / "huge.las") == "SURVEY_UNREADABLE"  # at the bound: read, and found to be no LAS file


def _cycle(planner) -> WorkCycle:
    design = SimpleNamespace(heights_at=lambda x, y: np.full(np.shape(x), 24.5))
    return WorkCycle(load_file(), SiteModel(design, machine_grid(), 0.5, zone=9), planner)


class _LaterPlanner(InlinePlanner):
    """The inline planner, its work seen done at the second poll."""

    def __init__(self):
        super().__init__(latency_polls=2)


def test_the_work_cycle_takes_a_survey_in_on_a_tick_with_no_plan_being_made(tmp_path):
    t = ground()
    path = tmp_path / "drone.las"
    write_survey(path, t, SurveySettings(density_per_m2=400.0, noise_m=0.0, seed=0))
    cycle = _cycle(_LaterPlanner())
    told, replies = [], []
    cycle.on_survey = told.append
    request = work.cycle_input("load_survey", {"file": "drone.las", "name": "drone 10:30", "las_axes": "EN"}, tmp_path)
    assert work.apply(cycle, "load_survey", request, on_reply=lambda r, e: replies.append((r, e))) is PLANNING
    with pytest.raises(Exception) as busy:
        work.apply(cycle, "load_survey", request)
    assert busy.value.detail["cycle_code"] == "BUSY"
    before = cycle.site.terrain.h_m.copy()
    cycle.surveys.step(1.0, busy=False)  # not read yet (at the second poll)
    cycle.surveys.step(1.01, busy=True)  # read, but a plan is being made (or a swing's table in use): not now
    assert not replies and np.array_equal(cycle.site.terrain.h_m, before) and cycle.site.revision == 0
    cycle.surveys.step(1.02, busy=False)
    (result, error), = replies
    assert error is None and result["name"] == "drone 10:30" and result["cells"] == 80 * 60
    heap = t.heights_m > 25.05
    assert result["changed_cells"] == int((np.abs(t.heights_m - 25.0) > 1e-3).sum())
    assert result["volume_change_m3"] == pytest.approx(0.5, abs=0.02)  # the heap the survey found
    assert np.allclose(cycle.site.terrain.h_m, t.heights_m, atol=1e-3) and cycle.site.revision == 1
    assert cycle.site.terrain.h_m[heap].min() > 25.05
    assert told[0].fit.name == "drone 10:30" and told[0].t_s == 1.02 and cycle.status()["survey"] == "drone 10:30"
    assert [e for e in cycle.events if e["event"] == "survey_loaded"][0]["changed_cells"] == result["changed_cells"]
    # a refusal comes back the same way, and changes nothing
    work.apply(cycle, "load_survey", work.cycle_input("load_survey", {"file": "x.las", "las_axes": "EN"}, tmp_path),
               on_reply=lambda r, e: replies.append((r, e)))
    cycle.surveys.step(2.0, busy=False)
    assert replies[-1][1] is None
    cycle.surveys.step(2.01, busy=False)
    assert replies[-1][0] is None and replies[-1][1].code == "SURVEY_MISSING" and cycle.site.revision == 1
    assert work.refusal("load_survey", replies[-1][1]).code == "E_INVALID"


def _pass(cells, h_after) -> Cut:
    cells = np.asarray(cells, dtype=np.int64)
    return Cut(cells, np.full(len(cells), 25.0), np.asarray(h_after, dtype=float), 0.01)


def test_the_store_keeps_a_survey_as_the_next_reference_and_rebuilds_the_terrain_in_order(tmp_path):
    path = tmp_path / "asbuilt.sqlite"
    base = machine_grid((4, 5))
    with AsBuiltStore.create(path, base, 9, 0.0) as store:
        store.record_pass(_pass([0, 1, 2], [24.0, 24.0, 24.0]), 1.0, 2.0, "trench", "ex01")
        survey = np.full((4, 5), np.nan)
        survey.reshape(-1)[[1, 2, 7]] = [24.5, 24.6, 25.3]  # it saw cells 1, 2 and 7 only
        record = store.record_survey(3.0, "drone", "/srv/drone.las", "point cloud", "ab" * 32, 1000, survey)
        assert (record.survey_id, record.after_pass_id, record.cells) == (1, 1, 3)
        store.record_pass(_pass([2, 3], [24.1, 24.2]), 4.0, 5.0, "trench", "ex01")
        h = store.terrain().h_m.reshape(-1)
        assert h[:4].tolist() == [24.0, 24.5, 24.1, 24.2] and h[7] == 25.3 and h[8] == 25.0
        assert store.base_name == "survey at the start" and store.surveys()[0].to_dict()["name"] == "drone"
    # a store of schema 1 (before surveys) is read as it is and becomes 2 with its first survey
    old = tmp_path / "old.sqlite"
    AsBuiltStore.create(old, base, 9, 0.0).close()
    conn = sqlite3.connect(old)
    conn.execute("DROP TABLE surveys")
    conn.execute("UPDATE meta SET value = '1' WHERE key = 'schema_version'")
    conn.commit()
    conn.close()
    with AsBuiltStore.open(old) as store:
        assert store.version == "1" and store.surveys() == [] and store.terrain().h_m.tolist() == base.h_m.tolist()
        store.record_survey(1.0, "drone", "/srv/drone.las", "point cloud", "cd" * 32, 10, np.full((4, 5), 24.0))
    with AsBuiltStore.open(old) as store:
        assert store.version == "2" and len(store.surveys()) == 1 and np.all(store.terrain().h_m == 24.0)


def test_backhoe_sim_survey_writes_the_ground_the_simulator_powers_on_with(tmp_path, capsys):
    from daemon.cli import main
    from daemon.shared.product_model.terrain import load_terrain
    from daemon.shared.settings import CONFIG_DIR

    path = tmp_path / "ground.las"
    args = ["sim", "--survey", str(path), "--sim-set", 'terrain.file="example-terrain.xml"',
            "--sim-set", "survey.density_per_m2=20", "--sim-set", "survey.noise_m=0"]
    assert main(args) == 0
    out = capsys.readouterr().out
    x, y, h = read_las_points(path)
    assert x.size == round(20 * 24.0 * 24.0) and f"survey: {path}: {x.size} points" in out  # the 24 m grid
    truth = load_terrain(CONFIG_DIR / "example-terrain.xml", 9).heights_at(x, y)
    # the simulator's 10 cm cells hold the terrain at their centres; noise 0: the file's millimetres
    assert np.nanmax(np.abs(h - truth)) < 0.02 and np.isfinite(truth).mean() > 0.7  # the TIN covers 3/4 of the grid
    assert laspy.read(str(path)).header.parse_crs().to_epsg() == 6677
