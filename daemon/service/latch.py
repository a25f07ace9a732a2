"""The operator interface's e-stop or fault latch, kept across a restart: `LatchStore` (the
file) and `LatchWriter` (the sink the operator's inbox calls, which keeps the disk off the
control tick).

A latch is set when an operator sends `estop` or when the lifecycle enters FAULT or ESTOP,
and cleared by `reset`. Until then it lives in ``latch.json`` in the state directory, beside
``state.json`` (`daemon.service.state_dir`), so that a machine killed while latched (kill -9,
a watchdog restart, a power cut) comes up latched again and says so, instead of coming up
INACTIVE as if nothing had happened, ready to be enabled without a reset.

The record, as the inbox hands it over and `recover` gives it back: ``{"kind": "estop" |
"fault", "reason": str, "since_unix_s": float, "by": str}``. The file adds the schema
version, the machine's id and the time it was saved.

Fail safe on reading: only a missing file means no latch. A file that cannot be used
(unreadable, not JSON, another schema version, another machine, a field out of range) is
moved aside to ``latch.json.bad`` and the machine comes up latched anyway (kind "estop",
the reason saying the file was unusable and why); that latch is written in its place, so a
second restart before the reset is latched too. Writes are atomic and durable (a temporary
file, fsync'ed, renamed, the directory fsync'ed), mode 0640 as the state file; clearing
removes the file and fsyncs the directory.

Why a module of its own and not part of `StateStore`: the state file is read once and
written by the main thread at start and at the end, and an unusable one means "start
fresh"; the latch is written from any thread while the daemon runs, on a thread of its own,
and an unusable one means "latched".
"""

from __future__ import annotations

import json
import logging
import math
import os
import threading
import time
from pathlib import Path
from typing import Any, Callable

from daemon.shared.files import write_text_atomic

log = logging.getLogger("backhoe.state")

LATCH_FILE = "latch.json"
LATCH_VERSION = 1
KINDS = ("estop", "fault")
MAX_REASON_CHARS = 1000  # an operator's e-stop reason is at most 200 (schema); a fault's names its alarms
MAX_BY_CHARS = 200
MAX_FILE_BYTES = 16384  # a saved latch is well under 4 KiB; anything larger is not one
CLOSE_TIMEOUT_S = 5.0
UNUSABLE_BY = "restart"  # who set the latch a file that could not be used stands for
_NOTHING = object()  # no write waiting (None is a write: the clearing of the latch)


def check_record(data: Any) -> dict[str, Any]:
    """The latch record of `data` (kind, reason, since_unix_s, by), checked; ValueError
    naming the first unusable field."""
    if not isinstance(data, dict):
        raise ValueError("not a JSON object")
    kind = data.get("kind")
    if kind not in KINDS:
        raise ValueError(f"kind {kind!r} is not one of {', '.join(KINDS)}")
    for key, limit in (("reason", MAX_REASON_CHARS), ("by", MAX_BY_CHARS)):
        value = data.get(key)
        if not isinstance(value, str):
            raise ValueError(f"{key} is not a string")
        if len(value) > limit:
            raise ValueError(f"{key} is longer than {limit} characters")
    since = data.get("since_unix_s")
    if isinstance(since, bool) or not isinstance(since, (int, float)) or not math.isfinite(since):
        raise ValueError("since_unix_s is not a finite number")
    return {"kind": kind, "reason": data["reason"], "since_unix_s": float(since), "by": data["by"]}


def _cut(text: str, limit: int) -> str:
    return text if len(text) <= limit else text[: limit - 3] + "..."


class LatchStore:
    """The latch file of one machine in one directory. `clock`: the wall clock (UTC seconds)
    that dates a latch standing for an unusable file."""

    def __init__(self, directory: Path | str, machine_id: str, clock: Callable[[], float] = time.time):
        self.directory = Path(directory)
        self.machine_id = machine_id
        self.path = self.directory / LATCH_FILE
        self.clock = clock
        self.writes = 0
        self.clears = 0

    def recover(self) -> tuple[dict[str, Any] | None, list[str]]:
        """The latch saved before the restart (None: no file, no latch) and one line per thing
        found. Never raises: an unusable file gives a latch (see the module's docstring)."""
        self._remove_stale_temporaries()
        try:
            with open(self.path, "rb") as fh:
                raw = fh.read(MAX_FILE_BYTES + 1)
        except FileNotFoundError:
            return None, [f"{self.path}: no latch saved"]
        except OSError as exc:
            return self._unusable(f"cannot read it ({exc.strerror or exc})")
        try:
            if len(raw) > MAX_FILE_BYTES:
                raise ValueError(f"larger than {MAX_FILE_BYTES} bytes")
            data = json.loads(raw.decode("utf-8"))
            if not isinstance(data, dict):
                raise ValueError("not a JSON object")
            if data.get("version") != LATCH_VERSION:
                raise ValueError(f"schema version {data.get('version')!r}, this daemon reads {LATCH_VERSION}")
            if data.get("machine_id") != self.machine_id:
                raise ValueError(f"saved by machine {data.get('machine_id')!r}, this is {self.machine_id!r}")
            record = check_record(data)
        except (ValueError, RecursionError) as exc:  # JSONDecodeError and UnicodeDecodeError are ValueErrors
            return self._unusable(str(exc) if isinstance(exc, ValueError) else "nested too deep")
        return record, [f"{self.path}: {record['kind']} latched since {_utc(record['since_unix_s'])} by "
                        f"{record['by']} ({record['reason']})"]

    def _unusable(self, why: str) -> tuple[dict[str, Any], list[str]]:
        record = {"kind": "estop", "reason": _cut(f"latch file unusable: {why}", MAX_REASON_CHARS),
                  "since_unix_s": float(self.clock()), "by": UNUSABLE_BY}
        bad = self.path.with_name(LATCH_FILE + ".bad")
        try:
            os.replace(self.path, bad)
            where = f"moved to {bad.name}"
        except OSError as exc:
            where = f"left in place ({exc.strerror or exc})"
        notes = [f"{self.path}: unusable ({why}); {where}; the machine comes up latched all the same"]
        try:
            self.save(record)
        except OSError as exc:
            notes.append(f"{self.path}: the latch standing for it cannot be written ({exc.strerror or exc})")
        return record, notes

    def save(self, record: dict[str, Any]) -> None:
        """Write the latch `record` atomically and durably. A reason or `by` too long for the
        file is cut (the latch matters more than its whole text); ValueError for a record
        that is not one; OSError (full disk, read-only directory) is the caller's."""
        if not isinstance(record, dict):
            raise ValueError(f"a latch record is a dict, not {type(record).__name__}")
        record = dict(record)
        for key, limit in (("reason", MAX_REASON_CHARS), ("by", MAX_BY_CHARS)):
            if isinstance(record.get(key), str):
                record[key] = _cut(record[key], limit)
        record = check_record(record)
        payload = {**record, "version": LATCH_VERSION, "machine_id": self.machine_id,
                   "saved_at_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
        text = json.dumps(payload, indent=2, sort_keys=True, allow_nan=False) + "\n"
        write_text_atomic(self.path, text, mode=0o640, durable=True)
        self.writes += 1

    def clear(self) -> bool:
        """Remove the latch file, durably; True if there was one. OSError is the caller's."""
        try:
            os.unlink(self.path)
        except FileNotFoundError:
            return False
        dir_fd = os.open(self.directory, os.O_RDONLY | os.O_DIRECTORY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)
        self.clears += 1
        return True

    def _remove_stale_temporaries(self) -> None:
        # A process killed between write and rename leaves its temporary behind; the latch
        # is the file it did not replace (or none).
        try:
            leftovers = list(self.directory.glob(f".{LATCH_FILE}.*.tmp"))
        except OSError:
            return  # no directory, or not ours to list: nothing of ours is in it
        for leftover in leftovers:
            try:
                leftover.unlink()
            except OSError:
                pass


class LatchWriter:
    """The inbox's `latch_sink`: `writer(record)` saves a latch, `writer(None)` clears it, and
    returns at once, from any thread; `close()` at the end.

    Threaded (the default), a thread of the writer's own does the writing: one write waits
    at a time, and a newer call replaces it (newest wins: what the file must say is the
    latest state, not the history). With ``threaded=False`` the call writes at once in the
    caller's thread (lockstep runs and tests, whose results must not depend on when a thread
    gets the processor). A write that fails (OSError) is counted, each distinct error logged
    once, and tried again on `close` unless a newer call replaced it; nothing is raised to
    the caller. A call after `close` writes at once in the caller's thread.
    """

    def __init__(self, store: LatchStore, *, threaded: bool = True):
        self.store = store
        self.threaded = threaded
        self.written = 0  # saves and clears done
        self.errors = 0
        self.last_error: str | None = None
        self._logged: set[str] = set()
        self._io = threading.Lock()  # one write at a time, whichever thread makes it
        self._cond = threading.Condition()
        self._waiting: Any = _NOTHING  # the newest call not yet taken by the thread; under _cond
        self._failed: Any = _NOTHING  # the last write, when it failed
        self._running = False  # the thread takes the calls; under _cond
        self._closing = False
        self._closed = False
        self._note = log.info if threaded else log.debug
        self._thread: threading.Thread | None = None
        if threaded:
            self._running = True
            self._thread = threading.Thread(target=self._run, name="latch-writer", daemon=True)
            self._thread.start()

    def __call__(self, record: dict[str, Any] | None) -> None:
        """Save `record` (a dict) or clear the latch (None); never raises, and never waits on
        the disk while the thread runs."""
        with self._cond:
            if self._running:
                self._waiting = record
                self._cond.notify()
                return
        self._write(record)

    def _run(self) -> None:
        retried = False
        while True:
            with self._cond:
                while self._waiting is _NOTHING and not self._closing:
                    self._cond.wait()
                item, self._waiting = self._waiting, _NOTHING
                if item is _NOTHING:  # closing, and nothing waits
                    if retried or self._failed is _NOTHING:
                        self._running = False
                        return
                    item, retried = self._failed, True
            self._write(item)

    def _write(self, record: dict[str, Any] | None) -> None:
        with self._io:
            self._failed = _NOTHING
            try:
                if record is None:
                    if self.store.clear():
                        self._note("latch cleared: %s removed", self.store.path)
                else:
                    self.store.save(record)
                    self._note("latch saved: %s (%s) in %s", record.get("kind"), record.get("reason"), self.store.path)
                self.written += 1
            except OSError as exc:
                self._failed = record
                self._error(f"{exc.strerror or exc}" + (f": {exc.filename}" if exc.filename else ""), record)
            except Exception as exc:  # noqa: BLE001 - a record that is not one: nothing reaches the caller
                self._error(f"{type(exc).__name__}: {exc}", record, retried=False)

    def _error(self, text: str, record: dict[str, Any] | None, retried: bool = True) -> None:
        self.errors += 1
        self.last_error = text
        if text not in self._logged:  # a read-only directory fails every write the same way: one line
            self._logged.add(text)
            again = " (tried again on close)" if retried else ""
            if record is None:
                log.error("latch %s: not cleared: %s; a restart now would come up latched%s", self.store.path, text, again)
            else:
                log.error("latch %s: not saved: %s; a restart now would not come up latched%s", self.store.path, text, again)

    @property
    def pending(self) -> int:
        """Writes handed over and not (yet) on disk: 0 or 1 (the newest)."""
        with self._cond:
            waiting = self._waiting is not _NOTHING
        return 1 if waiting or self._failed is not _NOTHING else 0

    def close(self, timeout_s: float = CLOSE_TIMEOUT_S) -> dict[str, Any]:
        """Write what waits (and a last failed write once more), stop the thread; the report.
        Idempotent."""
        if self._closed:
            return self.report()
        self._closed = True
        if self._thread is not None:
            with self._cond:
                self._closing = True
                self._cond.notify()
            self._thread.join(timeout_s)
            if self._thread.is_alive():
                log.error("latch %s: the writer did not finish within %g s", self.store.path, timeout_s)
        elif self._failed is not _NOTHING:
            self._write(self._failed)
        return self.report()

    def report(self) -> dict[str, Any]:
        return {"path": str(self.store.path), "written": self.written, "errors": self.errors,
                "pending": self.pending, "last_error": self.last_error}


def _utc(t_unix_s: float) -> str:
    try:
        return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(t_unix_s))
    except (OverflowError, OSError, ValueError):
        return f"{t_unix_s:g} s"
