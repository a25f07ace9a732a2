"""The as-built writer: the tick only queues a pass, a thread of its own writes it; every pass is
in the store after `close`; a failing store is counted and logged, never raised; an existing
store of another grid is refused; one of the same grid gives the cycle its terrain back."""

from __future__ import annotations

import logging
import shutil
import threading
from types import SimpleNamespace

import numpy as np
import pytest

from daemon.cycle.records import PassDone
from daemon.shared.errors import ConfigError
from daemon.shared.product_model.asbuilt import AsBuiltStore
from daemon.shared.product_model.terrain import Cut, TerrainGrid
from daemon.service.asbuilt_writer import AsBuiltWriter, StoreMismatchError

SHAPE = (20, 30)


def grid(x0_m: float = 100.0, cell_m: float = 0.5, shape=SHAPE) -> TerrainGrid:
    return TerrainGrid(x0_m, 200.0, cell_m, np.full(shape, 10.0), "survey")


def done(k: int, n: int = 4) -> PassDone:
    """Pass k lowers cells [k n, (k + 1) n) from 10 m to 10 - 0.1 (k + 1) m."""
    cells = np.arange(k * n, (k + 1) * n, dtype=np.int64)
    cut = Cut(cells, np.full(n, 10.0), np.full(n, 10.0 - 0.1 * (k + 1)), 0.25)
    return PassDone(cut, t_start_s=10.0 * k, t_end_s=10.0 * k + 7.5, mode="trench", min_clearance_m=0.01 * k, cycle=k + 1)


def test_submit_only_queues_while_the_thread_writes_and_close_leaves_every_pass_in_the_store(tmp_path, monkeypatch):
    path = tmp_path / "asbuilt.sqlite"
    writer = AsBuiltWriter(path, "ex01", 9, t_offset_s=1000.0)
    assert writer.start(grid(), created_s=5.0) is None  # created: nothing to recover
    # Hold the writer thread inside its first commit: the tick's submits must not wait for it.
    entered, release = threading.Event(), threading.Event()
    writers: set[int] = set()
    record = AsBuiltStore.record_pass

    def held(store, *args, **kwargs):
        writers.add(threading.get_ident())
        entered.set()
        release.wait(10.0)
        return record(store, *args, **kwargs)

    monkeypatch.setattr(AsBuiltStore, "record_pass", held)
    writer.submit(done(0))
    assert entered.wait(10.0)
    for k in (1, 2, 3):
        writer.submit(done(k))  # would hang here if submit waited for the disk
    assert writer.report()["pending"] == 4 and writer.passes_written == 0
    release.set()
    report = writer.close()
    assert writers and threading.get_ident() not in writers  # written on the writer's own thread
    assert report["passes_written"] == 4 and report["pending"] == 0 and report["errors"] == 0
    assert report["path"] == str(path) and report["created"] is True
    with AsBuiltStore.open(path) as store:
        passes = store.passes()
        assert [p.meta for p in passes] == [{"cycle": k + 1, "survey": {"id": 0, "name": "survey"}} for k in range(4)]
        for k, p in enumerate(passes):
            assert (p.mode, p.machine_id, p.n_points) == ("trench", "ex01", 4)
            assert (p.t_start_s, p.t_end_s) == (1000.0 + 10.0 * k, 1000.0 + 10.0 * k + 7.5)
            assert p.min_clearance_m == pytest.approx(0.01 * k)
            assert p.cut_m3 == pytest.approx(4 * 0.25 * 0.1 * (k + 1))
        flat = store.terrain().h_m.reshape(-1)
        np.testing.assert_allclose(flat[:16], np.repeat(10.0 - 0.1 * np.arange(1, 5), 4))
        np.testing.assert_allclose(flat[16:], 10.0)
    assert writer.close() == report  # idempotent


def test_a_store_gone_while_open_is_counted_and_logged_once_never_raised(tmp_path, caplog):
    folder = tmp_path / "record"
    path = folder / "asbuilt.sqlite"
    writer = AsBuiltWriter(path, "ex01", 9)
    writer.start(grid(), created_s=0.0)  # makes the folder
    shutil.rmtree(folder)  # SQLite would go on writing into the deleted file
    with caplog.at_level(logging.ERROR, logger="backhoe.asbuilt"):
        writer.submit(done(0))
        writer.submit(done(1))
        report = writer.close()
    assert report["passes_written"] == 0 and report["pending"] == 2
    assert report["errors"] >= 2 and "gone" in report["last_error"]
    not_written = [r.getMessage() for r in caplog.records if "pass not written" in r.getMessage()]
    assert len(not_written) == 1 and str(path) in not_written[0], not_written
    assert any("2 passes not recorded" in r.getMessage() for r in caplog.records)
    writer.submit(done(2))  # after close: still no exception
    assert writer.report()["pending"] == 3


def test_a_full_disk_keeps_the_pass_first_in_line_until_it_can_be_written(tmp_path, caplog):
    path = tmp_path / "asbuilt.sqlite"
    writer = AsBuiltWriter(path, "ex01", 9, threaded=False)
    writer.start(grid(), created_s=0.0)
    conn = writer._store._conn
    pages = conn.execute("PRAGMA page_count").fetchone()[0]
    conn.execute(f"PRAGMA max_page_count = {pages}")  # SQLITE_FULL, as a full disk gives
    with caplog.at_level(logging.ERROR, logger="backhoe.asbuilt"):
        writer.submit(done(0, n=300))
        writer.submit(done(1, n=300))
    assert writer.passes_written == 0 and writer.pending == 2 and writer.errors == 2
    assert "full" in writer.last_error
    assert sum("pass not written" in r.getMessage() for r in caplog.records) == 1
    conn.execute("PRAGMA max_page_count = 1000000")  # space again
    writer.submit(done(2, n=300))
    report = writer.close()
    assert report["passes_written"] == 3 and report["pending"] == 0
    with AsBuiltStore.open(path) as store:
        # in the order dug, whatever the order they reached the disk
        assert [(p.pass_id, p.meta["cycle"]) for p in store.passes()] == [(1, 1), (2, 2), (3, 3)]


def test_an_existing_store_of_another_grid_or_zone_is_refused_naming_both(tmp_path):
    path = tmp_path / "asbuilt.sqlite"
    AsBuiltStore.create(path, grid(x0_m=100.0), 9, 0.0).close()
    for other in (grid(x0_m=100.5), grid(cell_m=0.25), grid(shape=(20, 31))):
        writer = AsBuiltWriter(path, "ex01", 9)
        with pytest.raises(StoreMismatchError) as err:
            writer.start(other, created_s=0.0)
        text = str(err.value)
        assert str(path) in text and "20 x 30 cells of 0.5 m from X=100.000 Y=200.000" in text, text
        ni, nj = other.shape
        assert f"{ni} x {nj} cells of {other.cell_m:g} m from X={other.x0_m:.3f}" in text and "survey" in text
        assert isinstance(err.value, ConfigError) and err.value.exit_status == 2
        assert writer.close()["pending"] == 0  # nothing left open, no thread
    with pytest.raises(StoreMismatchError, match="zone 9, the site is in zone 10"):
        AsBuiltWriter(path, "ex01", 10, threaded=False).start(grid(), created_s=0.0)


def test_a_store_with_earlier_work_gives_the_cycle_its_terrain_and_takes_its_passes(tmp_path):
    path = tmp_path / "asbuilt.sqlite"
    with AsBuiltStore.create(path, grid(), 9, 0.0) as store:
        store.record_pass(done(0).cut, 0.0, 1.0, "trench", "ex01", meta={"cycle": 1})
    terrain = grid()
    sweep_terrain = terrain  # what the cycle's EdgeSweep and design heights refer to
    changes = []
    cycle = SimpleNamespace(site=SimpleNamespace(terrain=terrain, terrain_changed=lambda: changes.append(1)), on_pass=None)
    writer = AsBuiltWriter.for_cycle(cycle, path, "ex01", 9, created_s=0.0)
    assert cycle.site.terrain is sweep_terrain  # replaced in place, not rebound
    assert changes == [1], "the cycle is told its terrain changed (query/terrain copies it again)"
    np.testing.assert_allclose(terrain.h_m.reshape(-1)[:4], 9.9)
    np.testing.assert_allclose(terrain.h_m.reshape(-1)[4:], 10.0)
    assert cycle.on_pass == writer.submit
    cycle.on_pass(done(1))
    report = writer.close()
    assert (report["created"], report["passes_before"], report["passes_written"]) == (False, 1, 1)
    with AsBuiltStore.open(path) as store:
        assert len(store.passes()) == 2


def test_a_new_store_has_the_cycles_terrain_as_its_base(tmp_path):
    path = tmp_path / "new" / "asbuilt.sqlite"
    terrain = grid()
    terrain.h_m[3, 4] = np.nan
    cycle = SimpleNamespace(site=SimpleNamespace(terrain=terrain), on_pass=None)
    writer = AsBuiltWriter.for_cycle(cycle, path, "ex01", 9, created_s=0.0, threaded=False)
    assert writer.close()["created"] is True
    with AsBuiltStore.open(path) as store:
        assert store.zone == 9 and store.base_grid.same_layout(terrain)
        np.testing.assert_array_equal(store.base_grid.h_m, terrain.h_m)  # NaN where NaN
