"""What a restart recovers from the state directory; atomic writes; always INACTIVE."""

from __future__ import annotations

import json
import os

import pytest

from daemon.loop import Controller
from daemon.safety.lifecycle import Lifecycle
from daemon.shared.service_settings import ServiceSettings
from daemon.service import state_directory
from daemon.service.state_dir import STATE_FILE, ServiceState, StateStore, Truck
from drivers.machine import codec_for


def _state(tmp_path, **kw) -> ServiceState:
    design = tmp_path / "design.xml"
    design.write_text("<LandXML/>")
    store = tmp_path / "as-built"
    store.mkdir(exist_ok=True)
    base = dict(
        machine_id="ex01",
        design_path=str(design),
        truck=Truck(x_m=12.5, y_m=-3.25, h_m=40.1, heading_rad=1.2, name="truck 7"),
        job={"cycles_done": 14, "volume_m3": 11.2, "step": "loading"},
        as_built_path=str(store),
        lifecycle_at_save="ACTIVE",
    )
    base.update(kw)
    return ServiceState(**base)


def test_restart_recovers_design_truck_job_and_store_and_comes_up_inactive(tmp_path, settings):
    saved = _state(tmp_path)
    assert StateStore(tmp_path / "state", "ex01").save(saved)
    # ... the process dies; a new one starts
    recovery = StateStore(tmp_path / "state", "ex01").recover()
    assert recovery.from_file
    assert recovery.state == saved
    assert recovery.lifecycle is Lifecycle.INACTIVE  # whatever the file says (ACTIVE here)
    assert any("starting INACTIVE" in note for note in recovery.notes)
    controller = Controller(settings, codec_for(settings))
    controller.tick(0.0)
    assert controller.tick_fn.lifecycle is Lifecycle.INACTIVE
    assert all(cmd.state.name == "BLOCK" for cmd in controller.last.valve_commands)


def test_missing_files_are_not_recovered(tmp_path):
    saved = _state(tmp_path)
    store = StateStore(tmp_path / "state", "ex01")
    store.save(saved)
    os.unlink(saved.design_path)
    os.rmdir(saved.as_built_path)
    recovery = StateStore(tmp_path / "state", "ex01").recover()
    assert recovery.state.design_path is None and recovery.state.as_built_path is None
    assert recovery.state.truck == saved.truck and recovery.state.job == saved.job
    assert any("no longer exists" in n for n in recovery.notes)


def test_no_file_starts_fresh(tmp_path):
    recovery = StateStore(tmp_path, "ex01").recover()
    assert not recovery.from_file and recovery.state == ServiceState(machine_id="ex01")
    assert recovery.lifecycle is Lifecycle.INACTIVE


@pytest.mark.parametrize(
    "content",
    ["{not json", json.dumps({"version": 99, "machine_id": "ex01"}), json.dumps({"version": 1, "machine_id": "ex02"}),
     json.dumps({"version": 1, "machine_id": "ex01", "truck": {"x_m": "north"}}), "[]"],
)
def test_an_unusable_file_is_moved_aside(tmp_path, content):
    (tmp_path / STATE_FILE).write_text(content)
    recovery = StateStore(tmp_path, "ex01").recover()
    assert not recovery.from_file and recovery.lifecycle is Lifecycle.INACTIVE
    assert (tmp_path / (STATE_FILE + ".bad")).read_text() == content
    assert not (tmp_path / STATE_FILE).exists()
    assert "unusable" in recovery.notes[0]


def test_atomic_write_leaves_old_or_new_never_torn(tmp_path, monkeypatch):
    store = StateStore(tmp_path, "ex01")
    first = _state(tmp_path)
    store.save(first)
    before = (tmp_path / STATE_FILE).read_text()

    def crash(*args):
        raise OSError(5, "I/O error")

    monkeypatch.setattr(os, "replace", crash)
    with pytest.raises(OSError):
        store.save(_state(tmp_path, job={"cycles_done": 15}))
    monkeypatch.undo()
    assert (tmp_path / STATE_FILE).read_text() == before  # the old file, whole
    assert [p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp")] == []  # no temporary left
    assert StateStore(tmp_path, "ex01").recover().state == first


def test_a_leftover_temporary_is_cleaned_and_ignored(tmp_path):
    (tmp_path / f".{STATE_FILE}.abc123.tmp").write_text('{"torn": ')
    StateStore(tmp_path, "ex01").recover()
    assert not (tmp_path / f".{STATE_FILE}.abc123.tmp").exists()


def test_save_writes_only_changes(tmp_path):
    store = StateStore(tmp_path, "ex01")
    state = _state(tmp_path)
    assert store.save(state) and not store.save(state) and store.writes == 1
    assert store.save(_state(tmp_path, job={"cycles_done": 15}))
    with pytest.raises(ValueError):
        store.save(ServiceState(machine_id="other"))
    data = json.loads((tmp_path / STATE_FILE).read_text())
    assert data["version"] == 1 and data["job"] == {"cycles_done": 15} and "saved_at_utc" in data
    assert oct((tmp_path / STATE_FILE).stat().st_mode & 0o777) == "0o640"



def test_state_dir_defaults():
    assert state_directory(ServiceSettings(), {"STATE_DIRECTORY": "/var/lib/backhoe"}).as_posix() == "/var/lib/backhoe"
    assert state_directory(ServiceSettings(), {"XDG_STATE_HOME": "/x"}).as_posix() == "/x/backhoe"


def test_store_for_settings(settings):
    store = StateStore.for_settings(settings, {"STATE_DIRECTORY": "/var/lib/backhoe"})
    assert store.path.as_posix() == "/var/lib/backhoe/state.json" and store.machine_id == settings.machine.id
