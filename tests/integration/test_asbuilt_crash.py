"""The as-built store survives kill -9: a writer process commits passes, is killed with SIGKILL in
the middle of the next one, and the store keeps every committed pass whole, nothing of the
killed one, and rebuilds the latest terrain on reopening. Also the exports."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from daemon.cli._processes import Child
from daemon.shared.product_model.asbuilt import AsBuiltStore, StoreError, export_csv, export_landxml, export_png
from daemon.shared.product_model.terrain import Cut, TerrainGrid

REPO = Path(__file__).resolve().parents[2]
SHAPE = (400, 500)  # 200 000 cells: a big uncommitted pass spills pages into the WAL before the kill


def base_grid() -> TerrainGrid:
    return TerrainGrid(1000.0, 2000.0, 0.1, np.full(SHAPE, 10.0), "base")


def pass_cut(k: int, n_cells: int) -> Cut:
    """Pass k lowers cells [k * n, (k + 1) * n) to 10 - 0.1 (k + 1)."""
    cells = np.arange(k * n_cells, (k + 1) * n_cells, dtype=np.int64)
    return Cut(cells, np.full(n_cells, 10.0), np.full(n_cells, 10.0 - 0.1 * (k + 1)), 0.01)


WRITER = textwrap.dedent("""
    import sys, time
    import numpy as np
    sys.path.insert(0, {repo!r})
    from tests.integration.test_asbuilt_crash import pass_cut
    from daemon.shared.product_model.asbuilt import AsBuiltStore
    store = AsBuiltStore.open({path!r})
    for k in range(3):
        store.record_pass(pass_cut(k, 1000), t_start_s=10.0 * k, t_end_s=10.0 * k + 8.0, mode="excavation",
                          machine_id="ex01", meta={{"k": k}}, min_clearance_m=0.05 * k)
        print("committed", k, flush=True)
    writer = store.begin_pass(t_start_s=30.0, mode="excavation", machine_id="ex01", meta={{"k": 3}})
    for part in range(10):
        cut = pass_cut(3, 19000)
        writer.add_cut(cut)
    print("mid-pass", flush=True)
    time.sleep(60)
""")


def test_kill_9_mid_pass_keeps_committed_passes_and_drops_the_open_one(tmp_path):
    path = tmp_path / "asbuilt.sqlite"
    AsBuiltStore.create(path, base_grid(), zone=9, created_s=0.0).close()
    writer = Child("writer", [sys.executable, "-c", WRITER.format(repo=str(REPO), path=str(path))], tmp_path / "writer.log",
                   stdout=subprocess.PIPE, cwd=REPO)
    with writer:
        lines = []
        for line in writer.proc.stdout:
            lines.append(line.strip())
            if line.startswith("mid-pass"):
                break
        assert lines == ["committed 0", "committed 1", "committed 2", "mid-pass"], (lines, writer.tail())
        # the open pass has reached the disk (the WAL) but is not committed
        assert os.path.getsize(str(path) + "-wal") > 0
        writer.proc.send_signal(signal.SIGKILL)
        assert writer.proc.wait(timeout=10) == -signal.SIGKILL

    with AsBuiltStore.open(path) as store:
        passes = store.passes()
        assert [p.pass_id for p in passes] == [1, 2, 3]
        for k, p in enumerate(passes):
            assert p.meta == {"k": k} and p.n_points == 1000 and p.t_end_s == 10.0 * k + 8.0
            assert p.cut_m3 == pytest.approx(1000 * 0.01 * 0.1 * (k + 1))
            rows = store.points(p.pass_id)
            assert len(rows) == 1000
            assert np.array_equal(rows[:, 1].astype(int), np.arange(k * 1000, (k + 1) * 1000))
            np.testing.assert_allclose(rows[:, 4], 10.0 - 0.1 * (k + 1))
        assert len(store.points()) == 3000  # nothing of pass 4
        terrain = store.terrain()
        flat = terrain.h_m.reshape(-1)
        for k in range(3):
            np.testing.assert_allclose(flat[k * 1000:(k + 1) * 1000], 10.0 - 0.1 * (k + 1))
        np.testing.assert_allclose(flat[3000:], 10.0)
        # and work goes on in the recovered store
        rec = store.record_pass(pass_cut(3, 10), 40.0, 41.0, "shaping", "ex01")
        assert rec.pass_id == 4 and rec.n_points == 10


def test_later_pass_wins_and_exports(tmp_path):
    from daemon.shared.product_model.landxml import read_landxml
    from daemon.shared.product_model.tin import grid_tin

    grid = TerrainGrid(0.0, 0.0, 0.5, np.full((20, 20), 10.0))
    path = tmp_path / "s.sqlite"
    with AsBuiltStore.create(path, grid, zone=9, created_s=0.0) as store:
        store.record_pass(Cut(np.array([5, 6]), np.array([10.0, 10.0]), np.array([9.0, 9.2]), 0.25), 0.0, 1.0, "excavation", "ex01")
        store.record_pass(Cut(np.array([6]), np.array([9.2]), np.array([8.7]), 0.25), 2.0, 3.0, "excavation", "ex01")
        t = store.terrain()
        assert t.h_m[0, 5] == 9.0 and t.h_m[0, 6] == 8.7 and t.h_m[0, 7] == 10.0
        design = grid_tin(np.arange(0, 10.5, 0.5), np.arange(0, 10.5, 0.5), np.full((21, 21), 9.0))
        assert export_csv(store, tmp_path / "p.csv", design) == 3
        lines = (tmp_path / "p.csv").read_text().splitlines()
        assert lines[0] == "pass_id,x_m,y_m,h_m,design_h_m,deviation_cm" and lines[-1] == "2,0.250,3.250,8.700,9.000,-30.0"
        assert export_landxml(store, tmp_path / "t.xml", "2025-01-01", "00:00:00") == 2 * 19 * 19
        back = read_landxml(tmp_path / "t.xml", 9).surface()
        assert back.name == "as-built" and back.points_xyh[:, 2].min() == pytest.approx(8.7)
        assert export_landxml(store, tmp_path / "pts.xml", "2025-01-01", "00:00:00", what="points") == 3
        stats = export_png(store, tmp_path / "dev.png", design)
        assert stats["min_cm"] == pytest.approx(-30.0) and stats["max_cm"] == pytest.approx(100.0)
        assert (tmp_path / "dev.png").stat().st_size > 5000


def test_store_errors(tmp_path):
    with pytest.raises(StoreError, match="no such as-built store"):
        AsBuiltStore.open(tmp_path / "none.sqlite")
    (tmp_path / "junk.sqlite").write_text("not a database")
    with pytest.raises(StoreError, match="not an as-built store"):
        AsBuiltStore.open(tmp_path / "junk.sqlite")
    AsBuiltStore.create(tmp_path / "a.sqlite", base_grid(), 9, 0.0).close()
    with pytest.raises(StoreError, match="already exists"):
        AsBuiltStore.create(tmp_path / "a.sqlite", base_grid(), 9, 0.0)


def test_a_pass_the_database_rolled_back_itself_leaves_the_store_usable(tmp_path):
    """SQLite rolls a transaction back by itself on SQLITE_FULL or SQLITE_IOERR: the pass's
    abort must not fail on it and leave the store believing the pass is still open."""
    with AsBuiltStore.create(tmp_path / "s.sqlite", TerrainGrid(0.0, 0.0, 0.5, np.full((20, 20), 10.0)), 9, 0.0) as store:
        writer = store.begin_pass(0.0, "excavation", "ex01")
        store._conn.execute("ROLLBACK")  # as the database does on a full disk
        writer.abort()
        rec = store.record_pass(pass_cut(0, 10), 1.0, 2.0, "excavation", "ex01")
        assert rec.n_points == 10 and [p.pass_id for p in store.passes()] == [rec.pass_id]
        # a full disk in the middle of a pass: the transaction it opened does not outlive it
        pages = store._conn.execute("PRAGMA page_count").fetchone()[0]
        store._conn.execute(f"PRAGMA max_page_count = {pages}")
        with pytest.raises(Exception, match="full"):
            store.record_pass(pass_cut(1, 4000), 3.0, 4.0, "excavation", "ex01")
        assert not store._conn.in_transaction and store._writer is None
        store._conn.execute("PRAGMA max_page_count = 1000000")
        assert store.record_pass(pass_cut(1, 10), 5.0, 6.0, "excavation", "ex01").n_points == 10
