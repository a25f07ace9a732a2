"""The product model's answers to ``query/design``, ``query/terrain`` and ``query/records``
(docs/operator-api.md, "Queries").

Seed 2.3 (1) and Table 1 give the operator the confirmation of the present terrain before a
pattern and a start point are chosen; these answers are what an operator's client shows for
it: the design surface, the terrain as the machine knows it now (the survey it started on,
lowered by every pass it has dug, or recovered from the as-built store), and the passes on
record.

Each answer is built on a Zenoh thread while the control tick goes on, so it reads only what
the tick does not change under it:

- the design: a `Tin` is not changed once it is read;
- the terrain: a `TerrainSnapshot`, its heights copied on the tick's thread each time the
  work cycle's terrain changed (`SiteModel.revision`: once a pass), never the grid the
  passes lower;
- the records: the as-built store's file, opened read-only for the one query (SQLite's
  write-ahead log lets the reader see every committed pass while the writer's thread commits
  the next).

Pure but for that file: numpy and the product model; no Zenoh, no clock, no threads.
"""

from __future__ import annotations

import base64
import math
import sqlite3
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from daemon.operator import schema
from daemon.operator.schema import CommandError, query_flag, query_int

# Arrays go as base64 of their little-endian bytes (`packed`): a JSON list of 58 000 numbers
# took the encoder 24 ms with the interpreter lock held, on the Zenoh thread beside the 10 ms
# control tick (its ticks came up to 28 ms late); the packed heights take about a millisecond.
# The most cells a terrain answer sends (a grid larger than this needs a `step`): 500 x 500,
# 1 MB of float32 heights, 1.3 MB of base64.
MAX_CELLS = 250_000
STEP_MAX = 100


def packed(array: np.ndarray, dtype: str) -> dict[str, Any]:
    """An array as JSON: {"dtype", "shape", "base64"} (numpy's dtype string, little-endian;
    C order: the last index varies fastest). NaN stands for a value not known."""
    a = np.ascontiguousarray(array, dtype=dtype)
    return {"dtype": dtype, "shape": list(a.shape), "base64": base64.b64encode(a.tobytes()).decode("ascii")}


def unpacked(obj: dict[str, Any]) -> np.ndarray:
    """The array of a `packed` object (what a Python client does with it)."""
    return np.frombuffer(base64.b64decode(obj["base64"]), dtype=obj["dtype"]).reshape(obj["shape"])


def _extent(x: np.ndarray, y: np.ndarray) -> dict[str, float]:
    return {"x_min_m": float(x.min()), "x_max_m": float(x.max()), "y_min_m": float(y.min()), "y_max_m": float(y.max())}


def design_answer(tin: Any, source: str | None, zone: int, params: dict[str, Any]) -> dict[str, Any]:
    """`query/design`: the design surface (a `Tin`) with its points and triangles, packed
    (``"tin": false``: the summary only)."""
    with_tin = query_flag(params, "tin", True, "query/design")
    pts = tin.points_xyh
    out: dict[str, Any] = {
        "name": tin.name,
        "source": source,
        "zone": zone,
        "points": int(len(pts)),
        "triangles": int(len(tin.triangles)),
        "extent": _extent(pts[:, 0], pts[:, 1]),
        "h_min_m": float(pts[:, 2].min()),
        "h_max_m": float(pts[:, 2].max()),
    }
    if with_tin:
        out["tin"] = {"points_xyh": packed(pts, "<f8"), "triangles": packed(tin.triangles, "<i4")}
    return out


@dataclass(frozen=True)
class TerrainSnapshot:
    """The work cycle's terrain at one moment: a copy of the heights, and what goes with them."""

    name: str
    x0_m: float  # the grid's outer corner (site X, Y)
    y0_m: float
    cell_m: float
    h_m: np.ndarray  # (ni, nj), read-only; NaN: no height known
    design_h_m: np.ndarray  # the design's height at each cell centre (not copied: never changed)
    revision: int  # SiteModel.revision: changes of the heights since the work cycle was built
    cut_m3: float  # removed by the passes since then (the machine's measure)
    remaining_m3: float | None  # above the design in the region (None: no region yet)
    region: list[list[float]] | None  # the region's corners (X, Y), None before a pattern
    passes: int  # passes dug by this work cycle
    t_s: float | None  # the tick's clock when it was taken

    @classmethod
    def of(cls, cycle: Any, t_s: float | None) -> TerrainSnapshot:
        """The snapshot of a `WorkCycle`'s terrain; on the thread that runs the cycle."""
        site = cycle.site
        grid = site.terrain
        h = grid.h_m.copy()
        h.flags.writeable = False
        region = site.region.polygon().tolist() if site.region is not None else None
        return cls(grid.name, grid.x0_m, grid.y0_m, grid.cell_m, h, site.design_heights, site.revision, float(site.cut_m3),
                   cycle.remaining_m3, region, int(cycle.passes), t_s)


def terrain_answer(snap: TerrainSnapshot, params: dict[str, Any]) -> dict[str, Any]:
    """`query/terrain`: the terrain grid as the machine knows it. Parameters: ``step`` (every
    step-th cell each way, default 1), ``relative`` (heights above the design instead of site
    H: positive is still to dig), ``heights`` (false: the summary only)."""
    where = "query/terrain"
    step = query_int(params, "step", 1, 1, STEP_MAX, where)
    relative = query_flag(params, "relative", False, where)
    with_heights = query_flag(params, "heights", True, where)
    ni, nj = snap.h_m.shape
    h = snap.h_m - snap.design_h_m if relative else snap.h_m
    known = np.isfinite(snap.h_m)
    out: dict[str, Any] = {
        "name": snap.name,
        "revision": snap.revision,
        "passes": snap.passes,
        "t_s": snap.t_s,
        "grid": {"x0_m": snap.x0_m, "y0_m": snap.y0_m, "cell_m": snap.cell_m, "ni": ni, "nj": nj},
        "known_cells": int(known.sum()),
        "h_min_m": float(np.nanmin(snap.h_m)) if known.any() else None,
        "h_max_m": float(np.nanmax(snap.h_m)) if known.any() else None,
        "cut_m3": snap.cut_m3,
        "remaining_m3": snap.remaining_m3,
        "region": snap.region,
    }
    if not with_heights:
        return out
    sample = h[::step, ::step]
    si, sj = sample.shape
    if si * sj > MAX_CELLS:
        need = math.ceil(math.sqrt(ni * nj / MAX_CELLS))
        while math.ceil(ni / need) * math.ceil(nj / need) > MAX_CELLS:
            need += 1
        raise CommandError(schema.E_INVALID, f"{where}: {si} x {sj} cells at step {step} is more than one answer "
                           f"sends ({MAX_CELLS}); ask with \"step\": {need} or more, or \"heights\": false")
    out["sample"] = {
        "step": step,
        # cell centres: X of row i is x_first_m + i * spacing_m, Y of column j is y_first_m + j * spacing_m
        "x_first_m": snap.x0_m + 0.5 * snap.cell_m,
        "y_first_m": snap.y0_m + 0.5 * snap.cell_m,
        "spacing_m": step * snap.cell_m,
        "ni": si,
        "nj": sj,
        "relative": relative,
        "h_m": packed(sample, "<f4"),  # (ni, nj); float32 holds 25 m to a few micrometres
    }
    return out


def _read_only(path: Path) -> sqlite3.Connection:
    return sqlite3.connect(f"{path.resolve().as_uri()}?mode=ro", uri=True, timeout=2.0, isolation_level=None)


def records_answer(path: str | Path, params: dict[str, Any], writer_report: Any = None) -> dict[str, Any]:
    """`query/records`: the as-built store's passes (those after ``since_pass_id``, default
    all), its totals and the surveys taken in, read in one transaction (so that they agree while the writer commits
    the next pass), then the writer's account of this run (`writer_report()`:
    `AsBuiltWriter.report`)."""
    from daemon.shared.product_model.asbuilt import AsBuiltStore, StoreError

    since = query_int(params, "since_pass_id", 0, 0, 2**31 - 1, "query/records")
    path = Path(path)
    if not path.is_file():
        raise CommandError(schema.E_NOT_AVAILABLE, f"query/records: the as-built store {path} does not exist (yet)")
    try:
        conn = _read_only(path)
    except sqlite3.Error as exc:
        raise CommandError(schema.E_NOT_AVAILABLE, f"query/records: the as-built store {path} cannot be read: {exc}") from exc
    try:
        try:
            conn.execute("BEGIN")
            store = AsBuiltStore(path, conn)
            total = conn.execute("SELECT COUNT(*), COALESCE(SUM(cut_m3), 0.0) FROM passes").fetchone()
            rows = conn.execute("SELECT pass_id FROM passes WHERE pass_id > ? ORDER BY pass_id", (since,)).fetchall()
            passes = [store.pass_record(r[0]) for r in rows]
            surveys = [record.to_dict() for record in store.surveys()]
            conn.execute("COMMIT")
        except (sqlite3.Error, StoreError) as exc:
            raise CommandError(schema.E_NOT_AVAILABLE, f"query/records: the as-built store {path} cannot be read: {exc}") from exc
        grid = store.base_grid
        ni, nj = grid.shape
        return {
            "store": str(path),
            "zone": store.zone,
            "grid": {"x0_m": grid.x0_m, "y0_m": grid.y0_m, "cell_m": grid.cell_m, "ni": ni, "nj": nj},
            "passes_total": int(total[0]),
            "cut_m3_total": float(total[1]),
            "since_pass_id": since,
            "passes": [{"pass_id": p.pass_id, "t_start_s": p.t_start_s, "t_end_s": p.t_end_s, "mode": p.mode,
                        "machine_id": p.machine_id, "points": p.n_points, "cut_m3": p.cut_m3,
                        "min_clearance_m": p.min_clearance_m, "meta": p.meta} for p in passes],
            "base_name": store.base_name,
            "surveys": surveys,
            "writer": writer_report() if writer_report is not None else None,
        }
    finally:
        conn.close()


def product_model_queries(*, design: Any = None, design_source: str | None = None, zone: int = 0,
                          asbuilt: Any = None) -> dict[str, Any]:
    """The providers of `ZenohOperator(queries=...)` for a daemon's design (a `Tin`) and its
    work cycle's as-built writer (`AsBuiltWriter`: its store's path and report); each takes
    the query's parameters. The terrain's provider is the operator's own (the snapshot the
    tick keeps)."""
    out: dict[str, Any] = {}
    if design is not None:
        out["design"] = lambda params: design_answer(design, design_source, zone, params)
    if asbuilt is not None:
        out["records"] = lambda params: records_answer(asbuilt.path, params, asbuilt.report)
    return out


# Why a query has no answer in this daemon (E_NOT_AVAILABLE), by its name.
NOT_AVAILABLE = {
    "design": "no design loaded (backhoe run --design FILE, or --job FILE)",
    "terrain": "no work cycle, whose terrain it is (backhoe run --job FILE, or --design FILE with --terrain FILE)",
    "records": "no as-built store: the work cycle's passes are recorded in one (backhoe run --job FILE, or --design "
               "FILE with --terrain FILE)",
}
