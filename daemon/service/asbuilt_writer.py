"""The as-built record of a running work cycle: every pass it finishes, in the durable store.

`WorkCycle.on_pass` is called inside the 10 ms control tick, and a commit with
``synchronous=FULL`` waits for the disk (an fsync: a few milliseconds on a good SSD, far more
on a worn SD card or a disk that is busy), so `AsBuiltWriter.submit` only puts the pass on a
queue; a thread of the writer's own writes it, one transaction per pass
(`AsBuiltStore.record_pass`). The store is opened, used and closed on that thread: a sqlite3
connection belongs to the thread that made it. With ``threaded=False`` `submit` writes at
once, in the caller's thread: the lockstep runs, whose results must not depend on when a
thread gets the processor.

Opening (`for_cycle`, before the first tick). An existing file is the record of earlier work
on this terrain: its base grid must have the work cycle's grid layout (shape, origin, cell
size) and the site's zone, or it is refused (`StoreMismatchError`, exit 2, naming both
grids); when it matches, the cycle's terrain becomes the store's latest terrain (the base with
every committed pass applied), so that after a restart the machine goes on from the surface it
left, not from the original survey. A missing file is created with the cycle's terrain as its
base.

Nothing that goes wrong while writing reaches the tick. A pass that cannot be written (disk
full, the store's file removed or replaced while open, a broken database) counts as an error,
each distinct error is logged once with the file's path, and the pass stays first in line:
it is tried again before the next pass and once more on `close`, so that the store keeps the
passes in the order they were dug (a later pass's heights win over an earlier one's).
`report()` says how many passes were written, how many errors there were and how many
passes are still not in the store (`pending`).

Surveys. A survey the work cycle's terrain takes in (`WorkCycle.on_survey`, the operator's
`load_survey`) comes the same way, in order with the passes, and is written as the store's
next reference terrain (`AsBuiltStore.record_survey`); every pass written after it names it in
its meta (``survey``: id and name), every pass before any survey the terrain the store began
with (id 0).

Times: the store records the pass's start and end on the tick's clock plus `t_offset_s`; the
service passes the offset of the wall clock from its monotonic clock, so that a record that
outlives a reboot still has its passes in order in UTC seconds; lockstep passes 0 (simulated
seconds).
"""

from __future__ import annotations

import logging
import os
import queue
import sqlite3
import threading
import time
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np

from daemon.shared.product_model.asbuilt import AsBuiltStore, StoreError
from daemon.shared.product_model.survey import layout_text as grid_text
from daemon.shared.product_model.terrain import TerrainGrid

log = logging.getLogger("backhoe.asbuilt")

DEFAULT_NAME = "asbuilt.sqlite"  # in the state directory, when `backhoe run` is given no --asbuilt
OPEN_TIMEOUT_S = 30.0
CLOSE_TIMEOUT_S = 5.0
_STOP = object()


class StoreMismatchError(StoreError):
    """An existing store that records another grid (or zone) than the work cycle's (exit 2)."""


class _Surveyed:
    """A survey on the writer's queue, among the passes."""

    __slots__ = ("taken",)

    def __init__(self, taken: Any):
        self.taken = taken


class _FileGone(Exception):
    """The store's file is no longer the one that was opened."""


class AsBuiltWriter:
    """Writes a work cycle's finished passes (`daemon.cycle.records.PassDone`) to an
    `AsBuiltStore`: `start` (or `for_cycle`), `submit` from the tick, `close` at the end."""

    def __init__(self, path: str | Path, machine_id: str, zone: int, *, threaded: bool = True, t_offset_s: float = 0.0):
        self.path = Path(path)
        self.machine_id = machine_id
        self.zone = int(zone)
        self.threaded = threaded
        self.t_offset_s = float(t_offset_s)
        self.created: bool | None = None  # a new store (True) or one with earlier work (False)
        self.passes_before = 0  # passes the store held when it was opened
        self.passes_written = 0
        self.surveys_written = 0
        self.survey: dict[str, Any] | None = None  # the survey the passes are measured against: id, name
        self.errors = 0
        self.last_error: str | None = None
        self.close_s: float | None = None
        self._store: AsBuiltStore | None = None
        self._file_id: tuple[int, int] | None = None
        self._queue: queue.SimpleQueue = queue.SimpleQueue()  # put never blocks: safe in the tick
        self._waiting: deque = deque()  # taken from the queue, not yet in the store; oldest first
        self._dropped = 0  # handed over when no store could take them (after close)
        self._logged: set[str] = set()
        self._thread: threading.Thread | None = None
        self._closed = False
        # The service's journal wants the store's opening and closing; a lockstep run's caller
        # prints the store in its summary, and a log line would cut across its live line.
        self._note = log.info if threaded else log.debug

    # -- opening -------------------------------------------------------------------------

    @classmethod
    def for_cycle(cls, cycle: Any, path: str | Path, machine_id: str, zone: int, *, created_s: float,
                  threaded: bool = True, t_offset_s: float = 0.0) -> AsBuiltWriter:
        """The writer of a work cycle's passes, opened against its terrain and wired to
        `cycle.on_pass`. When the store holds earlier work the cycle's terrain is set, in place
        (the sweep and the design heights refer to that grid), to the store's latest terrain."""
        writer = cls(path, machine_id, zone, threaded=threaded, t_offset_s=t_offset_s)
        terrain = cycle.site.terrain
        recovered = writer.start(terrain, created_s)
        if recovered is not None:
            terrain.h_m[...] = recovered.h_m
            cycle.site.terrain_changed()
            log.info("as-built store %s: %d passes recorded before; the work cycle goes on from the as-built "
                     "terrain, not from the survey it started on (%s)", writer.path, writer.passes_before, terrain.name)
        else:
            writer._note("as-built store %s: created, its base the work cycle's terrain (%s)", writer.path, grid_text(terrain))
        cycle.on_pass = writer.submit
        cycle.on_survey = writer.submit_survey
        return writer

    def start(self, terrain: TerrainGrid, created_s: float, timeout_s: float = OPEN_TIMEOUT_S) -> TerrainGrid | None:
        """Open the store, or create it with `terrain` as its base (`created_s`: its creation
        time, the caller's clock). Returns the store's latest terrain when the file existed,
        None when it was created. `StoreError` (exit 2) when it cannot be used."""
        if not self.threaded:
            return self._open(terrain, created_s)
        result: dict[str, Any] = {}
        opened = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(terrain, created_s, result, opened),
                                        name="asbuilt-writer", daemon=True)
        self._thread.start()
        if not opened.wait(timeout_s):
            self._closed = True
            self._queue.put(_STOP)  # the thread ends once the open returns
            raise StoreError(f"{self.path}: the as-built store did not open within {timeout_s:g} s")
        if "error" in result:
            self._thread.join(timeout_s)
            self._closed = True
            raise result["error"]
        return result["terrain"]

    def _open(self, terrain: TerrainGrid, created_s: float) -> TerrainGrid | None:
        try:
            return self._open_store(terrain, created_s)
        except StoreError:
            raise
        except (sqlite3.Error, OSError) as exc:  # one line naming the file, not a traceback
            raise StoreError(f"{self.path}: cannot open the as-built store: {exc}") from exc

    def _open_store(self, terrain: TerrainGrid, created_s: float) -> TerrainGrid | None:
        path = self.path
        if path.exists():
            store = AsBuiltStore.open(path)
            try:
                self._check(store, terrain)
                latest = store.terrain()
                self.passes_before = len(store.passes())
                surveys = store.surveys()
                self.survey = ({"id": surveys[-1].survey_id, "name": surveys[-1].name} if surveys
                               else {"id": 0, "name": store.base_name})
            except BaseException:
                store.close()
                raise
            self.created = False
        else:
            try:
                path.parent.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise StoreError(f"{path}: cannot make the as-built store's directory: {exc.strerror or exc}") from exc
            store = AsBuiltStore.create(path, terrain, self.zone, created_s)
            self.survey = {"id": 0, "name": store.base_name}
            latest = None
            self.created = True
        st = os.stat(path)
        self._store, self._file_id = store, (st.st_dev, st.st_ino)
        return latest

    def _check(self, store: AsBuiltStore, terrain: TerrainGrid) -> None:
        base = store.base_grid
        if store.zone != self.zone:
            raise StoreMismatchError(f"{self.path}: as-built store in zone {store.zone}, the site is in zone {self.zone}")
        if not base.same_layout(terrain):
            raise StoreMismatchError(f"{self.path}: as-built store of another grid: it records {grid_text(base)}, "
                                     f"the work cycle's terrain {terrain.name} is {grid_text(terrain)}")
        same = (base.h_m == terrain.h_m) | (np.isnan(base.h_m) & np.isnan(terrain.h_m))
        if not same.all():
            # Same layout, other heights: another survey of the site, or the terrain the machine
            # was given after the record began. The record wins; the operator should know.
            log.warning("as-built store %s: its base terrain differs from %s in %d of %d cells; "
                        "the store's terrain is used", self.path, terrain.name, int((~same).sum()), same.size)

    # -- writing -------------------------------------------------------------------------

    def submit(self, done: Any) -> None:
        """Hand a finished pass over; called in the tick. No disk I/O and no waiting in the
        threaded writer; never raises."""
        try:
            if self._closed or (self.threaded and self._thread is None):
                self._dropped += 1
                self._error("handed over with no store open: the pass is not recorded", retried=False)
            elif self.threaded:
                self._queue.put(done)
            else:
                self._waiting.append(done)
                self._write_waiting()
        except Exception as exc:  # noqa: BLE001 - nothing may reach the tick
            self._error(f"{type(exc).__name__}: {exc}")

    def submit_survey(self, taken: Any) -> None:
        """Hand a survey the terrain took in over (`daemon.cycle.survey.SurveyTaken`); called in
        the tick, as `submit`."""
        self.submit(_Surveyed(taken))

    def _write_waiting(self) -> None:
        """Write the waiting passes and surveys oldest first; stop at the first that fails (it
        waits)."""
        store = self._store
        while self._waiting and store is not None:
            done = self._waiting[0]
            try:
                self._check_file()
                if isinstance(done, _Surveyed):
                    fit = done.taken.fit
                    record = store.record_survey(done.taken.t_s + self.t_offset_s, fit.name, fit.source, fit.kind,
                                                 fit.sha256, fit.points, fit.h_m)
                else:
                    store.record_pass(done.cut, done.t_start_s + self.t_offset_s, done.t_end_s + self.t_offset_s,
                                      done.mode, self.machine_id, meta={"cycle": done.cycle, "survey": self.survey},
                                      min_clearance_m=done.min_clearance_m)
            except Exception as exc:  # noqa: BLE001 - disk, database or file: counted, retried
                self._error(str(exc))
                return
            self._waiting.popleft()
            if isinstance(done, _Surveyed):
                self.survey = {"id": record.survey_id, "name": record.name}
                self.surveys_written += 1
            else:
                self.passes_written += 1

    def _check_file(self) -> None:
        # SQLite goes on writing to a file that was deleted or renamed while open (the
        # directory emptied, the disk swapped): the passes would vanish with the last handle.
        try:
            st = os.stat(self.path)
        except OSError as exc:
            raise _FileGone(f"the store file is gone ({exc.strerror or exc}); nothing more can be recorded in it") from exc
        if (st.st_dev, st.st_ino) != self._file_id:
            raise _FileGone("the store file was replaced since it was opened; nothing more is recorded in it")

    def _error(self, text: str, retried: bool = True) -> None:
        self.errors += 1
        self.last_error = text
        if text not in self._logged:  # a full disk fails every pass the same way: one line
            self._logged.add(text)
            again = " (tried again with the next pass and on close)" if retried else ""
            log.error("as-built store %s: pass not written: %s; %d passes not recorded%s", self.path, text,
                      self.pending, again)

    def _run(self, terrain: TerrainGrid, created_s: float, result: dict, opened: threading.Event) -> None:
        try:
            result["terrain"] = self._open(terrain, created_s)
        except BaseException as exc:  # noqa: BLE001 - handed to `start`, raised there
            result["error"] = exc
            opened.set()
            return
        opened.set()
        try:
            while True:
                item = self._queue.get()
                if item is _STOP:
                    break
                self._waiting.append(item)
                self._write_waiting()
            self._write_waiting()
        finally:
            self._close_store()

    def _close_store(self) -> None:
        if self._store is None:
            return
        try:
            self._store.close()
        except Exception as exc:  # noqa: BLE001
            self._error(f"closing: {exc}")
        self._store = None

    # -- the end -------------------------------------------------------------------------

    @property
    def pending(self) -> int:
        """Passes handed over and not (yet) in the store."""
        return self._queue.qsize() + len(self._waiting) + self._dropped

    def close(self, timeout_s: float = CLOSE_TIMEOUT_S) -> dict:
        """Write what is queued (up to `timeout_s`), close the store; the report. Idempotent."""
        if self._closed:
            return self.report()
        t0 = time.monotonic()
        self._closed = True
        if self._thread is not None:
            self._queue.put(_STOP)
            self._thread.join(timeout_s)
            if self._thread.is_alive():
                log.error("as-built store %s: the writer did not finish within %g s", self.path, timeout_s)
        elif not self.threaded:
            self._write_waiting()
            self._close_store()
        self.close_s = time.monotonic() - t0
        report = self.report()
        if report["pending"]:
            log.error("as-built store %s: %d passes not recorded (%d errors, the last: %s)", self.path,
                      report["pending"], self.errors, self.last_error)
        else:
            self._note("as-built store %s: %d passes recorded in this run, closed", self.path, self.passes_written)
        return report

    def report(self) -> dict:
        return {"path": str(self.path), "created": self.created, "passes_before": self.passes_before,
                "passes_written": self.passes_written, "surveys_written": self.surveys_written, "survey": self.survey,
                "errors": self.errors, "pending": self.pending,
                "last_error": self.last_error, "close_s": self.close_s}
