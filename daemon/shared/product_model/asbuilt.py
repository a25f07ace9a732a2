"""The as-built store: every completed pass, durably, and the terrain it leaves.

SQLite in WAL mode with ``synchronous=FULL``: a pass is one transaction (its metadata row and
its as-built points) and is on disk when `PassWriter.commit` returns; a process killed at any
moment (kill -9) or a power cut loses at most the pass that was being written, never a committed
one, and never leaves half a pass (SQLite's atomic commit). On restart `AsBuiltStore.terrain()`
rebuilds the latest terrain: the base grid stored when the store was created, with every
committed pass's points and every later survey applied in the order they came.

A survey taken during the work (`record_survey`: the operator's `load_survey`) is the new
reference terrain: the passes after it were dug in, and measured against, the terrain it
gave. The writer names it in each pass's meta (``survey``: its id and name; id 0, the base
terrain's name before any survey).

Schema (version 2; a store of version 1, which has no surveys, is read as it is and becomes
version 2 with its first survey):

- ``meta(key TEXT PRIMARY KEY, value TEXT)``: schema_version, zone, created_s, base_name
  (the name of the terrain the store began with; none in older stores);
- ``base_terrain(id = 1, x0_m, y0_m, cell_m, ni, nj, h_blob)``: the initial terrain grid,
  float64 little-endian, row-major (i along X);
- ``passes(pass_id INTEGER PRIMARY KEY, t_start_s, t_end_s, mode, machine_id, n_points,
  cut_m3, min_clearance_m, meta_json)``: one row per committed pass; times are the caller's
  clock (seconds), nothing here reads one;
- ``points(pass_id, cell, x_m, y_m, h_m, PRIMARY KEY (pass_id, cell))``: the as-built surface
  points of the pass: the grid cells it changed (flat index) with their centre and new height;
- ``surveys(survey_id INTEGER PRIMARY KEY, after_pass_id, t_s, name, source, kind, sha256,
  points, cells, h_blob)``: one row per survey taken in, after the passes up to
  `after_pass_id`: its file (`source`, absolute, and its SHA-256), what it held (`kind`, its
  `points`), the cells of the base grid it gave a height (`cells`) and those heights
  (float64 as the base's, NaN where it said nothing).

Exports: `export_csv` (points), `export_landxml` (the latest terrain as a TIN surface, or the
as-built points as CgPoints), `export_png` (heat map of terrain - design in centimetres).
"""

from __future__ import annotations

import json
import math
import sqlite3
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from daemon.shared.errors import ConfigError
from daemon.shared.product_model.terrain import Cut, TerrainGrid

SCHEMA_VERSION = 2
READ_VERSIONS = ("1", "2")  # version 1: a store before surveys (no surveys table)

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS base_terrain (
    id INTEGER PRIMARY KEY CHECK (id = 1),
    x0_m REAL NOT NULL, y0_m REAL NOT NULL, cell_m REAL NOT NULL,
    ni INTEGER NOT NULL, nj INTEGER NOT NULL, h_blob BLOB NOT NULL);
CREATE TABLE IF NOT EXISTS passes (
    pass_id INTEGER PRIMARY KEY,
    t_start_s REAL NOT NULL, t_end_s REAL NOT NULL,
    mode TEXT NOT NULL, machine_id TEXT NOT NULL,
    n_points INTEGER NOT NULL, cut_m3 REAL NOT NULL, min_clearance_m REAL,
    meta_json TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS points (
    pass_id INTEGER NOT NULL REFERENCES passes(pass_id),
    cell INTEGER NOT NULL, x_m REAL NOT NULL, y_m REAL NOT NULL, h_m REAL NOT NULL,
    PRIMARY KEY (pass_id, cell)) WITHOUT ROWID;
"""
_SURVEYS = """
CREATE TABLE IF NOT EXISTS surveys (
    survey_id INTEGER PRIMARY KEY, after_pass_id INTEGER NOT NULL, t_s REAL NOT NULL,
    name TEXT NOT NULL, source TEXT NOT NULL, kind TEXT NOT NULL, sha256 TEXT NOT NULL,
    points INTEGER NOT NULL, cells INTEGER NOT NULL, h_blob BLOB NOT NULL);
"""


class StoreError(ConfigError):
    """An as-built store that cannot be opened or used (exit 2); the line names the file."""


@dataclass(frozen=True)
class PassRecord:
    pass_id: int
    t_start_s: float
    t_end_s: float
    mode: str
    machine_id: str
    n_points: int
    cut_m3: float
    min_clearance_m: float | None
    meta: dict


@dataclass(frozen=True)
class SurveyRecord:
    """A survey taken in (its heights are `AsBuiltStore.survey_heights`)."""

    survey_id: int
    after_pass_id: int
    t_s: float
    name: str
    source: str
    kind: str
    sha256: str
    points: int
    cells: int

    def to_dict(self) -> dict:
        return {"survey_id": self.survey_id, "after_pass_id": self.after_pass_id, "t_s": self.t_s, "name": self.name,
                "source": self.source, "kind": self.kind, "sha256": self.sha256, "points": self.points,
                "cells": self.cells}


class PassWriter:
    """One pass being written: add points as the pass goes, then `commit` (or `abort`).
    Nothing is visible to readers, or survives a crash, before `commit` returns."""

    def __init__(self, store: AsBuiltStore, pass_id: int):
        self._store, self.pass_id = store, pass_id
        self._cut_m3 = 0.0
        self._n = 0
        self._done = False

    def add_cut(self, cut: Cut) -> None:
        """Record the cells a cut changed (their latest height wins within the pass)."""
        grid = self._store.base_grid
        nj = grid.shape[1]
        i, j = np.divmod(cut.cells, nj)
        x = grid.x0_m + (i + 0.5) * grid.cell_m
        y = grid.y0_m + (j + 0.5) * grid.cell_m
        self._store._conn.executemany(
            "INSERT OR REPLACE INTO points (pass_id, cell, x_m, y_m, h_m) VALUES (?, ?, ?, ?, ?)",
            zip([self.pass_id] * len(cut.cells), cut.cells.tolist(), x.tolist(), y.tolist(), cut.h_after_m.tolist()))
        self._cut_m3 += cut.volume_m3
        self._n += len(cut.cells)

    def commit(self, t_end_s: float, min_clearance_m: float | None = None) -> PassRecord:
        conn = self._store._conn
        n = conn.execute("SELECT COUNT(*) FROM points WHERE pass_id = ?", (self.pass_id,)).fetchone()[0]
        conn.execute("UPDATE passes SET t_end_s = ?, n_points = ?, cut_m3 = ?, min_clearance_m = ? WHERE pass_id = ?",
                     (t_end_s, n, self._cut_m3, min_clearance_m, self.pass_id))
        conn.execute("COMMIT")
        self._done = True
        self._store._writer = None
        return self._store.pass_record(self.pass_id)

    def abort(self) -> None:
        if self._done:
            return
        self._done = True
        self._store._writer = None
        conn = self._store._conn
        # SQLite may have rolled the transaction back itself (SQLITE_FULL, SQLITE_IOERR): a
        # ROLLBACK then fails, and must not leave the store believing a pass is still open.
        if conn.in_transaction:
            conn.execute("ROLLBACK")


class AsBuiltStore:
    """The store file; `create` a new one from the initial terrain, `open` an existing one."""

    def __init__(self, path: str | Path, conn: sqlite3.Connection):
        self.path = str(path)
        self._conn = conn
        self._writer: PassWriter | None = None
        row = conn.execute("SELECT x0_m, y0_m, cell_m, ni, nj, h_blob FROM base_terrain WHERE id = 1").fetchone()
        if row is None:
            raise StoreError(f"{path}: as-built store has no base terrain")
        x0, y0, cell, ni, nj, blob = row
        h = np.frombuffer(blob, dtype="<f8")
        if h.size != ni * nj:
            raise StoreError(f"{path}: base terrain holds {h.size} heights, expected {ni} x {nj}")
        self.base_grid = TerrainGrid(x0, y0, cell, h.reshape(ni, nj).copy(), "base terrain")
        meta = dict(conn.execute("SELECT key, value FROM meta").fetchall())
        self.zone = int(meta.get("zone", "0"))
        self.version = meta.get("schema_version", "")
        self.base_name = meta.get("base_name", "base terrain")

    @staticmethod
    def _connect(path: str | Path) -> sqlite3.Connection:
        conn = sqlite3.connect(str(path), isolation_level=None, timeout=5.0)
        conn.execute("PRAGMA journal_mode=WAL")
        conn.execute("PRAGMA synchronous=FULL")
        conn.execute("PRAGMA foreign_keys=ON")
        return conn

    @classmethod
    def create(cls, path: str | Path, base: TerrainGrid, zone: int, created_s: float) -> AsBuiltStore:
        """A new store holding the initial terrain; refuses to overwrite an existing file."""
        if Path(path).exists():
            raise StoreError(f"{path}: already exists; open it, or choose a new file")
        try:
            conn = cls._connect(path)
            conn.executescript(_SCHEMA + _SURVEYS)
            conn.execute("BEGIN")
            conn.executemany("INSERT INTO meta (key, value) VALUES (?, ?)",
                             [("schema_version", str(SCHEMA_VERSION)), ("zone", str(int(zone))),
                              ("created_s", repr(float(created_s))), ("base_name", base.name)])
            ni, nj = base.shape
            conn.execute("INSERT INTO base_terrain VALUES (1, ?, ?, ?, ?, ?, ?)",
                         (base.x0_m, base.y0_m, base.cell_m, ni, nj, np.ascontiguousarray(base.h_m, dtype="<f8").tobytes()))
            conn.execute("COMMIT")
        except sqlite3.Error as exc:
            raise StoreError(f"{path}: cannot create as-built store: {exc}") from exc
        return cls(path, conn)

    @classmethod
    def open(cls, path: str | Path) -> AsBuiltStore:
        if not Path(path).is_file():
            raise StoreError(f"{path}: no such as-built store")
        try:
            conn = cls._connect(path)
            version = conn.execute("SELECT value FROM meta WHERE key = 'schema_version'").fetchone()
        except sqlite3.Error as exc:
            raise StoreError(f"{path}: not an as-built store: {exc}") from exc
        if version is None or version[0] not in READ_VERSIONS:
            raise StoreError(f"{path}: as-built store schema {version and version[0]!r}, expected one of "
                             f"{', '.join(READ_VERSIONS)}")
        return cls(path, conn)

    def close(self) -> None:
        if self._writer is not None:
            self._writer.abort()
        self._conn.close()

    def __enter__(self) -> AsBuiltStore:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------------------------

    def begin_pass(self, t_start_s: float, mode: str, machine_id: str, meta: dict | None = None) -> PassWriter:
        """Start a pass's transaction; one at a time."""
        if self._writer is not None:
            raise StoreError(f"{self.path}: pass {self._writer.pass_id} is still open")
        conn = self._conn
        conn.execute("BEGIN IMMEDIATE")
        try:
            cur = conn.execute(
                "INSERT INTO passes (t_start_s, t_end_s, mode, machine_id, n_points, cut_m3, meta_json) "
                "VALUES (?, ?, ?, ?, 0, 0.0, ?)", (t_start_s, t_start_s, mode, machine_id, json.dumps(meta or {}, sort_keys=True)))
        except BaseException:
            # a full disk here would leave the transaction open: every later BEGIN would fail
            if conn.in_transaction:
                conn.execute("ROLLBACK")
            raise
        self._writer = PassWriter(self, int(cur.lastrowid))
        return self._writer

    def record_pass(self, cut: Cut, t_start_s: float, t_end_s: float, mode: str, machine_id: str,
                    meta: dict | None = None, min_clearance_m: float | None = None) -> PassRecord:
        """A whole pass in one call."""
        writer = self.begin_pass(t_start_s, mode, machine_id, meta)
        try:
            writer.add_cut(cut)
            return writer.commit(t_end_s, min_clearance_m)
        except BaseException:
            writer.abort()
            raise

    def pass_record(self, pass_id: int) -> PassRecord:
        row = self._conn.execute(
            "SELECT pass_id, t_start_s, t_end_s, mode, machine_id, n_points, cut_m3, min_clearance_m, meta_json "
            "FROM passes WHERE pass_id = ?", (pass_id,)).fetchone()
        if row is None:
            raise StoreError(f"{self.path}: no pass {pass_id}")
        return PassRecord(*row[:8], json.loads(row[8]))

    def passes(self) -> list[PassRecord]:
        rows = self._conn.execute("SELECT pass_id FROM passes ORDER BY pass_id").fetchall()
        return [self.pass_record(r[0]) for r in rows]

    def points(self, pass_id: int | None = None) -> np.ndarray:
        """(N, 5) rows pass_id, cell, X, Y, H of the committed points (of one pass, or all,
        in pass order)."""
        sql = "SELECT pass_id, cell, x_m, y_m, h_m FROM points"
        args: tuple = ()
        if pass_id is not None:
            sql += " WHERE pass_id = ?"
            args = (pass_id,)
        rows = self._conn.execute(sql + " ORDER BY pass_id, cell", args).fetchall()
        return np.array(rows, dtype=float).reshape(-1, 5)

    def record_survey(self, t_s: float, name: str, source: str, kind: str, sha256: str, points: int,
                      h_m: np.ndarray) -> SurveyRecord:
        """A survey taken in after the passes committed so far, in one transaction: `h_m`
        its heights on the base grid (NaN where it said nothing). A store of version 1
        becomes version 2."""
        h = np.ascontiguousarray(h_m, dtype="<f8")
        if h.shape != self.base_grid.shape:
            raise StoreError(f"{self.path}: a survey of {h.shape[0]} x {h.shape[1]} cells for a base grid of "
                             f"{self.base_grid.shape[0]} x {self.base_grid.shape[1]}")
        if self._writer is not None:
            raise StoreError(f"{self.path}: pass {self._writer.pass_id} is still open")
        conn = self._conn
        conn.execute("BEGIN IMMEDIATE")
        try:
            conn.execute(_SURVEYS)
            conn.execute("INSERT OR REPLACE INTO meta (key, value) VALUES ('schema_version', ?)", (str(SCHEMA_VERSION),))
            after = conn.execute("SELECT COALESCE(MAX(pass_id), 0) FROM passes").fetchone()[0]
            cur = conn.execute(
                "INSERT INTO surveys (after_pass_id, t_s, name, source, kind, sha256, points, cells, h_blob) "
                "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (after, t_s, name, source, kind, sha256, int(points), int(np.isfinite(h).sum()), h.tobytes()))
            conn.execute("COMMIT")
        except BaseException:
            if conn.in_transaction:
                conn.execute("ROLLBACK")
            raise
        self.version = str(SCHEMA_VERSION)
        return self.survey_record(int(cur.lastrowid))

    def _has_surveys(self) -> bool:
        return self._conn.execute("SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = 'surveys'").fetchone() is not None

    def survey_record(self, survey_id: int) -> SurveyRecord:
        row = self._conn.execute("SELECT survey_id, after_pass_id, t_s, name, source, kind, sha256, points, cells "
                                 "FROM surveys WHERE survey_id = ?", (survey_id,)).fetchone() if self._has_surveys() else None
        if row is None:
            raise StoreError(f"{self.path}: no survey {survey_id}")
        return SurveyRecord(*row)

    def surveys(self) -> list[SurveyRecord]:
        """The surveys taken in, in order (none in a store of version 1)."""
        if not self._has_surveys():
            return []
        rows = self._conn.execute("SELECT survey_id FROM surveys ORDER BY survey_id").fetchall()
        return [self.survey_record(r[0]) for r in rows]

    def survey_heights(self, survey_id: int) -> np.ndarray:
        """A survey's heights on the base grid (NaN where it said nothing)."""
        self.survey_record(survey_id)
        row = self._conn.execute("SELECT h_blob FROM surveys WHERE survey_id = ?", (survey_id,)).fetchone()
        return np.frombuffer(row[0], dtype="<f8").reshape(self.base_grid.shape).copy()

    def terrain(self) -> TerrainGrid:
        """The latest terrain: the base grid with every committed pass and survey applied in
        the order they came (a survey after the passes up to its `after_pass_id`)."""
        grid = self.base_grid.copy()
        grid.name = "as-built terrain"
        rows = self.points()
        done = 0  # rows applied
        for survey in [*self.surveys(), None]:
            upto = len(rows) if survey is None else int(np.searchsorted(rows[:, 0], survey.after_pass_id, side="right"))
            _apply_rows(grid, rows[done:upto])
            done = upto
            if survey is not None:
                h = self.survey_heights(survey.survey_id)
                known = np.isfinite(h)
                grid.h_m[known] = h[known]
        return grid


def _apply_rows(grid: TerrainGrid, rows: np.ndarray) -> None:
    """Set the cells of point rows (pass_id, cell, X, Y, H; in pass order) to their heights,
    the last write of a cell winning (each cell's last occurrence kept)."""
    if not len(rows):
        return
    cells = rows[:, 1].astype(np.int64)
    rev_unique, rev_first = np.unique(cells[::-1], return_index=True)
    last = len(cells) - 1 - rev_first
    grid.apply(rev_unique, rows[last, 4])


# ----------------------------------------------------------------------------------------
# Exports


def export_csv(store: AsBuiltStore, out: str | Path, design=None) -> int:
    """The committed as-built points as CSV; with a design, its height and the deviation
    (terrain - design) in cm. Returns the number of points written."""
    rows = store.points()
    dh = design.heights_at(rows[:, 2], rows[:, 3]) if design is not None and len(rows) else None
    with open(out, "w", encoding="utf-8", newline="\n") as fh:
        fh.write("pass_id,x_m,y_m,h_m" + (",design_h_m,deviation_cm" if design is not None else "") + "\n")
        for k, r in enumerate(rows):
            line = f"{int(r[0])},{r[2]:.3f},{r[3]:.3f},{r[4]:.3f}"
            if dh is not None:
                line += f",{dh[k]:.3f},{(r[4] - dh[k]) * 100:.1f}" if math.isfinite(dh[k]) else ",,"
            fh.write(line + "\n")
    return len(rows)


def export_landxml(store: AsBuiltStore, out: str | Path, date_iso: str, time_iso: str, what: str = "tin") -> int:
    """The latest terrain as a LandXML TIN surface "as-built" (what="tin"), or the committed
    as-built points as CgPoints (what="points"). Returns the number of triangles or points."""
    from daemon.shared.product_model.landxml import TinSurface, write_landxml
    from daemon.shared.product_model.tin import grid_triangles

    comment = f"as-built record from {store.path}: {len(store.passes())} committed passes"
    if what == "points":
        rows = store.points()
        write_landxml(out, [], store.zone, date_iso=date_iso, time_iso=time_iso, comment=comment,
                      cg_points_xyh=rows[:, 2:5])
        return len(rows)
    if what != "tin":
        raise StoreError(f"export: what must be 'tin' or 'points', got {what!r}")
    grid = store.terrain()
    pts, tri = grid_triangles(grid.x_centres(), grid.y_centres(), grid.h_m)
    write_landxml(out, [TinSurface("as-built", pts, tri)], store.zone, date_iso=date_iso, time_iso=time_iso,
                  comment=comment)
    return len(tri)


def export_png(store: AsBuiltStore, out: str | Path, design, clip_cm: float | None = None) -> dict:
    """Heat map (map view, north up) of terrain - design in cm over the store's grid:
    red still to dig, blue below the design (over-dig), white on grade. Returns statistics."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import TwoSlopeNorm

    from daemon.shared.product_model.volumes import cut_fill, design_heights

    grid = store.terrain()
    dh = design_heights(grid, design)
    dev_cm = (grid.h_m - dh) * 100.0
    finite = dev_cm[np.isfinite(dev_cm)]
    if finite.size == 0:
        raise StoreError(f"{store.path}: the design covers none of the as-built grid")
    lim = clip_cm or max(float(np.percentile(np.abs(finite), 98)), 1.0)
    x_min, x_max, y_min, y_max = grid.extent
    fig, ax = plt.subplots(figsize=(8, 6.5), dpi=110)
    img = ax.imshow(np.clip(dev_cm, -lim, lim), origin="lower", extent=(y_min, y_max, x_min, x_max),
                    cmap="RdBu_r", norm=TwoSlopeNorm(vmin=-lim, vcenter=0.0, vmax=lim), interpolation="nearest")
    bar = fig.colorbar(img, ax=ax, shrink=0.85)
    bar.set_label("terrain - design [cm]  (+ still to dig, - over-dig)")
    vol = cut_fill(grid, design, design_h=dh)
    ax.set_title(f"as-built deviation from design: {len(store.passes())} passes\n"
                 f"to dig {vol.cut_m3:.2f} m3, over-dig {vol.fill_m3:.2f} m3 (max {vol.max_fill_m * 100:.1f} cm)",
                 fontsize=10)
    ax.set_xlabel("Y easting [m]")
    ax.set_ylabel("X northing [m]")
    ax.set_aspect("equal")
    ax.ticklabel_format(useOffset=False, style="plain")
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)
    return {"max_cm": float(finite.max()), "min_cm": float(finite.min()), "cut_m3": vol.cut_m3, "fill_m3": vol.fill_m3}
