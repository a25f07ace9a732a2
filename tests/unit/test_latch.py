"""The e-stop/fault latch kept across a restart (daemon.service.latch): what a restart
recovers, fail safe (only a missing file means no latch), and the writer that keeps the disk
off the control tick (newest wins, flushed on close, errors counted and never raised)."""

from __future__ import annotations

import json
import logging
import os
import threading

import pytest

from daemon.service.latch import LATCH_FILE, MAX_FILE_BYTES, MAX_REASON_CHARS, LatchStore, LatchWriter

ESTOP = {"kind": "estop", "reason": "operator e-stop: person in the swing radius", "since_unix_s": 1797580000.25,
         "by": "alice"}
FAULT = {"kind": "fault", "reason": "SENSOR_SILENT: encoder arm", "since_unix_s": 1797580100.5, "by": "safety supervisor"}
T_NOW = 1797590000.0


def _store(path) -> LatchStore:
    return LatchStore(path, "ex01", clock=lambda: T_NOW)


def _saved(**changes) -> str:
    data = {**ESTOP, "version": 1, "machine_id": "ex01", "saved_at_utc": "2026-12-18T08:00:00Z"}
    data.update(changes)
    return json.dumps(data)


def test_a_saved_latch_is_what_a_restart_recovers(tmp_path):
    _store(tmp_path / "state").save(ESTOP)
    # ... the process is killed; a new one starts
    record, notes = _store(tmp_path / "state").recover()
    assert record == ESTOP
    assert notes == [f"{tmp_path / 'state' / LATCH_FILE}: estop latched since 2026-12-18T07:46:40Z by alice "
                     f"(operator e-stop: person in the swing radius)"]
    path = tmp_path / "state" / LATCH_FILE
    assert oct(path.stat().st_mode & 0o777) == "0o640"
    data = json.loads(path.read_text())
    assert data["version"] == 1 and data["machine_id"] == "ex01" and "saved_at_utc" in data
    assert _store(tmp_path / "state").recover()[0] == ESTOP  # recovering leaves the latch in place


def test_a_fault_latch_round_trips_and_a_later_save_replaces_it(tmp_path):
    store = _store(tmp_path)
    store.save(ESTOP)
    store.save(FAULT)
    assert _store(tmp_path).recover()[0] == FAULT and store.writes == 2


def test_no_file_means_no_latch(tmp_path):
    record, notes = _store(tmp_path).recover()
    assert record is None and notes == [f"{tmp_path / LATCH_FILE}: no latch saved"]
    assert list(tmp_path.iterdir()) == []
    assert _store(tmp_path / "not-yet-made").recover()[0] is None  # a state directory never made


def test_clear_removes_the_latch(tmp_path):
    store = _store(tmp_path)
    store.save(ESTOP)
    assert store.clear() and not (tmp_path / LATCH_FILE).exists()
    assert not store.clear() and store.clears == 1
    assert _store(tmp_path).recover()[0] is None


@pytest.mark.parametrize(
    "content,why",
    [
        (b"{not json", "Expecting property name"),
        (b"[]", "not a JSON object"),
        (_saved(machine_id="ex02").encode(), "saved by machine 'ex02', this is 'ex01'"),
        (_saved(version=2).encode(), "schema version 2, this daemon reads 1"),
        (_saved(kind="stop").encode(), "kind 'stop' is not one of estop, fault"),
        (_saved(kind=None).encode(), "kind None is not one of estop, fault"),
        (_saved(reason="x" * (MAX_REASON_CHARS + 1)).encode(), f"reason is longer than {MAX_REASON_CHARS} characters"),
        (_saved(by=7).encode(), "by is not a string"),
        (_saved(since_unix_s="yesterday").encode(), "since_unix_s is not a finite number"),
        (_saved(since_unix_s=True).encode(), "since_unix_s is not a finite number"),
        (_saved().replace("1797580000.25", "NaN").encode(), "since_unix_s is not a finite number"),
        (_saved().replace("1797580000.25", "1e999").encode(), "since_unix_s is not a finite number"),
        (b"\xff\xfe{}", "codec can't decode"),
        (b"[" * 5000 + b"]" * 5000, "nested too deep"),
        (b" " * (MAX_FILE_BYTES + 1), f"larger than {MAX_FILE_BYTES} bytes"),
        (b"", "Expecting value"),
    ],
    ids=["not-json", "array", "other-machine", "version", "kind", "no-kind", "long-reason", "by-number",
         "since-string", "since-bool", "since-nan", "since-inf", "not-utf8", "deep", "huge", "empty"],
)
def test_an_unusable_file_is_moved_aside_and_the_machine_comes_up_latched(tmp_path, content, why):
    (tmp_path / LATCH_FILE).write_bytes(content)
    record, notes = _store(tmp_path).recover()
    assert record is not None and record["kind"] == "estop" and record["by"] == "restart"
    assert record["reason"].startswith("latch file unusable: ") and why in record["reason"], record["reason"]
    assert record["since_unix_s"] == T_NOW
    assert (tmp_path / (LATCH_FILE + ".bad")).read_bytes() == content
    assert "moved to latch.json.bad; the machine comes up latched all the same" in notes[0] and why in notes[0]
    # the stand-in latch is on disk: a second restart before the reset is latched too
    again, notes = _store(tmp_path).recover()
    assert again == record and "estop latched since" in notes[0]


def test_a_file_that_cannot_be_read_is_a_latch(tmp_path):
    (tmp_path / LATCH_FILE).mkdir()  # EISDIR on reading
    record, notes = _store(tmp_path).recover()
    assert record is not None and record["reason"].startswith("latch file unusable: cannot read it (Is a directory)")
    assert (tmp_path / (LATCH_FILE + ".bad")).is_dir() and _store(tmp_path).recover()[0] == record


def test_a_latch_is_kept_even_when_the_stand_in_cannot_be_written(tmp_path, monkeypatch):
    (tmp_path / LATCH_FILE).write_text("{torn")
    monkeypatch.setattr(LatchStore, "save", lambda self, record: (_ for _ in ()).throw(OSError(28, "No space left on device")))
    record, notes = _store(tmp_path).recover()
    assert record is not None and record["reason"].startswith("latch file unusable: ")
    assert notes[1] == f"{tmp_path / LATCH_FILE}: the latch standing for it cannot be written (No space left on device)"


def test_leftover_temporaries_are_removed_and_are_no_latch(tmp_path):
    (tmp_path / f".{LATCH_FILE}.4242.abcd1234.tmp").write_text('{"kind": "estop", ')
    (tmp_path / "state.json").write_text("{}")  # not the latch's to remove
    assert _store(tmp_path).recover()[0] is None
    assert sorted(p.name for p in tmp_path.iterdir()) == ["state.json"]


def test_save_refuses_what_is_not_a_latch_and_cuts_a_long_reason(tmp_path):
    store = _store(tmp_path)
    for bad in ({**ESTOP, "kind": "hold"}, {**ESTOP, "since_unix_s": float("nan")}, {**ESTOP, "by": None}, "estop"):
        with pytest.raises(ValueError):
            store.save(bad)
    assert not (tmp_path / LATCH_FILE).exists()
    store.save({**ESTOP, "reason": "r" * 5000, "by": "b" * 500})
    record = _store(tmp_path).recover()[0]
    assert len(record["reason"]) == MAX_REASON_CHARS and record["reason"].endswith("rrr...")
    assert record["by"].endswith("b...") and len(record["by"]) == 200


# -- the writer -----------------------------------------------------------------------------


class GatedStore(LatchStore):
    """A store whose first save waits until the test lets it go: the writer's thread is then
    busy, and what the test hands over meanwhile waits."""

    def __init__(self, *args, **kw):
        super().__init__(*args, **kw)
        self.entered = threading.Event()
        self.go = threading.Event()
        self.done: list = []

    def save(self, record):
        if not self.entered.is_set():
            self.entered.set()
            assert self.go.wait(10.0)
        super().save(record)
        self.done.append(record["reason"])

    def clear(self):
        self.done.append(None)
        return super().clear()


def test_synchronous_writer_writes_at_once_in_the_callers_thread(tmp_path):
    writer = LatchWriter(_store(tmp_path), threaded=False)
    writer(ESTOP)
    assert _store(tmp_path).recover()[0] == ESTOP
    writer(None)
    assert not (tmp_path / LATCH_FILE).exists()
    writer(FAULT)
    assert writer.close() == {"path": str(tmp_path / LATCH_FILE), "written": 3, "errors": 0, "pending": 0,
                              "last_error": None}
    assert _store(tmp_path).recover()[0] == FAULT


@pytest.mark.parametrize("last", [FAULT, None], ids=["save", "clear"])
def test_threaded_writer_newest_wins_while_a_write_is_under_way(tmp_path, last):
    store = GatedStore(tmp_path, "ex01")
    writer = LatchWriter(store)
    try:
        writer(ESTOP)
        assert store.entered.wait(10.0)  # the thread is in the first write
        writer({**ESTOP, "reason": "second"})
        writer({**ESTOP, "reason": "third"})
        writer(last)  # replaces the two that wait
        assert writer.pending == 1
        store.go.set()
    finally:
        store.go.set()
        report = writer.close()
    assert store.done == [ESTOP["reason"], last["reason"] if last else None]
    assert report["written"] == 2 and report["pending"] == 0 and report["errors"] == 0
    assert _store(tmp_path).recover()[0] == last


def test_threaded_writer_returns_at_once_and_close_flushes(tmp_path):
    store = GatedStore(tmp_path, "ex01")
    writer = LatchWriter(store)
    try:
        writer(ESTOP)  # returns while the thread waits in the save
        assert store.entered.wait(10.0) and not (tmp_path / LATCH_FILE).exists()
        writer(FAULT)
    finally:
        store.go.set()
        writer.close()
    assert _store(tmp_path).recover()[0] == FAULT
    assert writer.close()["written"] == 2  # idempotent
    writer(None)  # after close: written at once in the caller's thread
    assert not (tmp_path / LATCH_FILE).exists() and writer.report()["written"] == 3


@pytest.mark.parametrize("threaded", [False, True], ids=["synchronous", "threaded"])
def test_a_failed_write_is_counted_logged_once_never_raised_and_tried_again_on_close(tmp_path, caplog, threaded):
    blocker = tmp_path / "blocker"
    blocker.write_text("a regular file where the state directory should be")
    writer = LatchWriter(LatchStore(blocker / "state", "ex01"), threaded=threaded)
    caplog.set_level(logging.ERROR, logger="backhoe.state")
    writer(ESTOP)  # no exception, whichever thread writes
    report = writer.close()
    assert report["errors"] == 2 and report["pending"] == 1 and report["written"] == 0  # the write, and again on close
    assert "Not a directory" in report["last_error"] and str(blocker) in report["last_error"]
    lines = [r.getMessage() for r in caplog.records if "not saved" in r.getMessage()]
    assert len(lines) == 1 and str(blocker / "state" / LATCH_FILE) in lines[0], lines


def test_a_write_failed_for_a_while_is_written_on_close(tmp_path):
    blocker = tmp_path / "state"
    blocker.write_text("not a directory yet")
    writer = LatchWriter(LatchStore(blocker, "ex01"), threaded=False)
    writer(ESTOP)
    assert writer.errors == 1 and writer.pending == 1
    blocker.unlink()  # the directory can be made now
    report = writer.close()
    assert report["pending"] == 0 and report["written"] == 1
    assert LatchStore(blocker, "ex01").recover()[0] == ESTOP


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes in a read-only directory: chmod cannot make it fail")
def test_a_read_only_directory_is_an_error_not_an_exception(tmp_path):
    writer = LatchWriter(LatchStore(tmp_path, "ex01"), threaded=False)
    tmp_path.chmod(0o500)
    try:
        writer(ESTOP)
    finally:
        tmp_path.chmod(0o700)
    assert writer.errors == 1 and "Permission denied" in writer.last_error
    writer.close()


def test_a_record_that_is_not_one_is_an_error_not_retried(tmp_path):
    writer = LatchWriter(_store(tmp_path), threaded=False)
    writer({"kind": "reboot", "reason": "", "since_unix_s": 0.0, "by": "x"})
    assert writer.errors == 1 and writer.pending == 0 and writer.last_error.startswith("ValueError: kind 'reboot'")
    assert writer.close()["written"] == 0 and not (tmp_path / LATCH_FILE).exists()


def test_backhoe_run_recovers_the_latch_for_the_operator_interface_only(tmp_path, settings, caplog):
    from argparse import Namespace

    from daemon.cli.run import _recover_latch
    from daemon.service.state_dir import StateStore

    state = StateStore(tmp_path, settings.machine.id)
    (tmp_path / LATCH_FILE).write_text("{torn")
    caplog.set_level(logging.INFO, logger="backhoe.run")
    latch_store, restored = _recover_latch(Namespace(zenoh=None), settings, state)
    assert restored is None and latch_store.path == tmp_path / LATCH_FILE
    assert (tmp_path / LATCH_FILE).read_text() == "{torn"  # neither read nor moved by a run without the interface
    assert any("neither reads nor clears it" in r.getMessage() for r in caplog.records if r.levelno == logging.WARNING)

    caplog.clear()
    latch_store, restored = _recover_latch(Namespace(zenoh="config/zenoh-router.json5"), settings, state)
    assert restored["kind"] == "estop" and restored["reason"].startswith("latch file unusable: ")
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert warnings == [f"state: ESTOP latched before the restart ({restored['reason']}; by restart): the machine "
                        "stays latched until an operator resets it"], warnings
    assert any("moved to latch.json.bad" in r.getMessage() for r in caplog.records if r.levelno == logging.INFO)
