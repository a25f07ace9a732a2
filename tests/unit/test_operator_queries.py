"""The product model's query answers (daemon/operator/queries.py; docs/operator-api.md
"Queries"): the design, the terrain snapshot and the as-built records, and the refusal of
parameters they do not take."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest

from daemon.cycle.site import SiteModel
from daemon.operator import queries, schema
from daemon.operator.schema import CommandError
from daemon.shared.product_model.asbuilt import AsBuiltStore
from daemon.shared.product_model.terrain import Cut, TerrainGrid
from daemon.shared.product_model.tin import Tin


def plane_design(h_m: float = 9.0) -> Tin:
    """A flat design 9 m high over 0..10 m x 0..10 m (two triangles)."""
    pts = np.array([[0.0, 0.0, h_m], [10.0, 0.0, h_m], [10.0, 10.0, h_m], [0.0, 10.0, h_m]])
    return Tin(pts, np.array([[0, 1, 2], [0, 2, 3]]), "grade")


def cycle_of(site: SiteModel, passes: int = 0, remaining_m3: float | None = None):
    """What `TerrainSnapshot.of` reads of a work cycle."""
    return SimpleNamespace(site=site, passes=passes, remaining_m3=remaining_m3)


def site_model(shape=(20, 10), cell_m: float = 0.5) -> SiteModel:
    h = np.full(shape, 10.0)
    h[3, 4] = np.nan  # a cell the survey did not cover
    return SiteModel(plane_design(), TerrainGrid(1.0, 2.0, cell_m, h, "survey"))


def test_the_terrain_answer_is_a_copy_taken_when_asked_not_the_grid_the_passes_lower():
    site = site_model()
    snap = queries.TerrainSnapshot.of(cycle_of(site), 3.5)
    site.terrain.h_m[0, 0] = 8.0  # a cut after the snapshot
    site.terrain_changed()
    a = queries.terrain_answer(snap, {})
    assert a["revision"] == 0 and a["t_s"] == 3.5 and a["passes"] == 0
    assert a["grid"] == {"x0_m": 1.0, "y0_m": 2.0, "cell_m": 0.5, "ni": 20, "nj": 10}
    assert a["known_cells"] == 199 and a["h_min_m"] == 10.0
    s = a["sample"]
    assert (s["x_first_m"], s["y_first_m"], s["spacing_m"], s["ni"], s["nj"]) == (1.25, 2.25, 0.5, 20, 10)
    h = queries.unpacked(s["h_m"])
    assert s["h_m"]["dtype"] == "<f4" and h.shape == (20, 10)
    assert h[0, 0] == 10.0, "the snapshot kept the heights it was taken with"
    assert np.isnan(h[3, 4]) and np.isfinite(np.delete(h.ravel(), 3 * 10 + 4)).all(), "an unknown height is NaN"
    with pytest.raises(ValueError):
        snap.h_m[1, 1] = 0.0  # nobody writes into a snapshot
    later = queries.terrain_answer(queries.TerrainSnapshot.of(cycle_of(site, passes=1), 4.0), {})
    assert later["revision"] == 1 and queries.unpacked(later["sample"]["h_m"])[0, 0] == 8.0 and later["h_min_m"] == 8.0
    json.dumps(later, allow_nan=False)  # valid JSON as it stands


def test_the_terrain_answer_samples_every_step_th_cell_and_gives_the_height_above_design():
    site = site_model()
    site.terrain.h_m[4, 2] = 9.25
    a = queries.terrain_answer(queries.TerrainSnapshot.of(cycle_of(site), None), {"step": 2, "relative": True})
    s = a["sample"]
    assert (s["ni"], s["nj"], s["spacing_m"], s["relative"]) == (10, 5, 1.0, True)
    h = queries.unpacked(s["h_m"])
    assert h[2, 1] == 0.25, "row 2, column 1 at step 2 is cell (4, 2): 0.25 m above the design"
    assert h[0, 0] == 1.0
    summary = queries.terrain_answer(queries.TerrainSnapshot.of(cycle_of(site), None), {"heights": False})
    assert "sample" not in summary and summary["known_cells"] == 199


def test_a_terrain_too_large_for_one_answer_is_refused_with_the_step_that_fits():
    site = site_model(shape=(600, 600), cell_m=0.1)
    snap = queries.TerrainSnapshot.of(cycle_of(site), None)
    with pytest.raises(CommandError) as exc:
        queries.terrain_answer(snap, {})
    assert exc.value.code == schema.E_INVALID and '"step": 2' in exc.value.message
    assert queries.terrain_answer(snap, {"step": 2})["sample"]["ni"] == 300


@pytest.mark.parametrize("params, word", [({"step": 0}, "step"), ({"step": 1.5}, "step"), ({"step": True}, "step"),
                                          ({"relative": "yes"}, "relative"), ({"heights": 1}, "heights")])
def test_bad_terrain_parameters_are_refused(params, word):
    snap = queries.TerrainSnapshot.of(cycle_of(site_model()), None)
    with pytest.raises(CommandError) as exc:
        queries.terrain_answer(snap, params)
    assert exc.value.code == schema.E_INVALID and word in exc.value.message


def test_query_parameters_are_checked_by_name():
    assert schema.parse_query("terrain", json.dumps({"v": 1, "step": 4})) == {"step": 4}
    assert schema.parse_query("records", None) == {}
    for name, payload, code in (("terrain", {"v": 1, "stride": 4}, schema.E_INVALID),
                                ("design", {"v": 1, "step": 4}, schema.E_INVALID),
                                ("records", {"since_pass_id": 2}, schema.E_VERSION)):
        with pytest.raises(CommandError) as exc:
            schema.parse_query(name, json.dumps(payload))
        assert exc.value.code == code, (name, payload)


def test_the_design_answer_carries_its_surface_unless_asked_for_the_summary():
    tin = plane_design()
    a = queries.design_answer(tin, "/site/grade.xml", 9, {})
    assert (a["name"], a["source"], a["zone"], a["points"], a["triangles"]) == ("grade", "/site/grade.xml", 9, 4, 2)
    assert a["extent"] == {"x_min_m": 0.0, "x_max_m": 10.0, "y_min_m": 0.0, "y_max_m": 10.0}
    assert queries.unpacked(a["tin"]["triangles"]).tolist() == [[0, 1, 2], [0, 2, 3]]
    assert queries.unpacked(a["tin"]["points_xyh"])[2].tolist() == [10.0, 10.0, 9.0]
    assert "tin" not in queries.design_answer(tin, None, 9, {"tin": False})


def _store_with_passes(path, n: int) -> TerrainGrid:
    base = TerrainGrid(0.0, 0.0, 0.5, np.full((4, 4), 10.0), "survey")
    with AsBuiltStore.create(path, base, 9, created_s=0.0) as store:
        for k in range(n):
            cells = np.array([k, k + 4])
            cut = Cut(cells, np.full(2, 10.0), np.full(2, 9.5 - 0.1 * k), base.cell_area_m2)
            store.record_pass(cut, 10.0 * k, 10.0 * k + 8.0, "trench", "ex01", {"cycle": k + 1}, min_clearance_m=0.02)
    return base


def test_the_records_answer_lists_the_committed_passes_after_the_one_asked_from(tmp_path):
    path = tmp_path / "asbuilt.sqlite"
    _store_with_passes(path, 3)
    report = {"passes_written": 3, "pending": 0, "errors": 0}
    a = queries.records_answer(path, {}, lambda: report)
    assert a["passes_total"] == 3 and a["zone"] == 9 and a["writer"] == report
    assert a["grid"] == {"x0_m": 0.0, "y0_m": 0.0, "cell_m": 0.5, "ni": 4, "nj": 4}
    assert a["cut_m3_total"] == pytest.approx(0.25 * 2 * (0.5 + 0.6 + 0.7))
    assert [p["pass_id"] for p in a["passes"]] == [1, 2, 3]
    first = a["passes"][0]
    assert (first["t_start_s"], first["t_end_s"], first["mode"], first["points"], first["meta"]) == (0.0, 8.0, "trench", 2, {"cycle": 1})
    assert first["min_clearance_m"] == 0.02
    later = queries.records_answer(path, {"since_pass_id": 2})
    assert [p["pass_id"] for p in later["passes"]] == [3] and later["passes_total"] == 3
    with pytest.raises(CommandError) as exc:
        queries.records_answer(path, {"since_pass_id": -1})
    assert exc.value.code == schema.E_INVALID


def test_the_records_of_a_missing_or_broken_store_are_not_available(tmp_path):
    with pytest.raises(CommandError) as exc:
        queries.records_answer(tmp_path / "none.sqlite", {})
    assert exc.value.code == schema.E_NOT_AVAILABLE and "does not exist" in exc.value.message
    junk = tmp_path / "junk.sqlite"
    junk.write_bytes(b"not a database" * 100)
    with pytest.raises(CommandError) as exc:
        queries.records_answer(junk, {})
    assert exc.value.code == schema.E_NOT_AVAILABLE and "cannot be read" in exc.value.message


def test_the_records_query_opens_the_store_read_only(tmp_path):
    path = tmp_path / "asbuilt.sqlite"
    _store_with_passes(path, 1)
    before = path.read_bytes()
    queries.records_answer(path, {})
    assert path.read_bytes() == before


def test_the_records_are_read_beside_an_open_writer_and_show_only_committed_passes(tmp_path):
    """As in the daemon: the writer's connection open (WAL), a pass being written; the query
    sees the committed passes, and its totals agree with its list."""
    path = tmp_path / "asbuilt.sqlite"
    base = TerrainGrid(0.0, 0.0, 0.5, np.full((4, 4), 10.0), "survey")
    store = AsBuiltStore.create(path, base, 9, created_s=0.0)
    try:
        cut = Cut(np.array([0, 1]), np.full(2, 10.0), np.full(2, 9.5), base.cell_area_m2)
        store.record_pass(cut, 0.0, 8.0, "trench", "ex01")
        open_pass = store.begin_pass(10.0, "trench", "ex01")
        open_pass.add_cut(cut)  # not committed
        a = queries.records_answer(path, {})
        assert a["passes_total"] == 1 and [p["pass_id"] for p in a["passes"]] == [1]
        assert a["cut_m3_total"] == pytest.approx(sum(p["cut_m3"] for p in a["passes"]))
        open_pass.commit(18.0)
        assert queries.records_answer(path, {})["passes_total"] == 2
    finally:
        store.close()
