"""What a restart recovers from the state directory, and how it is kept safe on disk.

The daemon keeps one small JSON file, ``state.json``, in its StateDirectory
(``/var/lib/backhoe``): the design it was given, the truck being loaded, the job's
progress and where the as-built terrain store is. After a crash, a watchdog restart or a
power cut the new process reads it back, so the operator does not have to send the design
and the truck again, and the as-built record goes on growing in the same store.

What is never recovered is authority to move: `Recovery.lifecycle` is INACTIVE whatever
the file says (the saved lifecycle is kept for the log only). Valves stay Blocked until an
authenticated operator enables the machine again, exactly as after a cold start.

Writes are atomic: the new content goes to a temporary file in the same directory, is
fsync'ed, renamed over ``state.json`` and the directory fsync'ed, so a reader (or the next
boot) sees the old file or the new one, never a torn one. A file that cannot be used
(unreadable, not JSON, another schema version, another machine) is moved aside to
``state.json.bad`` and the daemon starts fresh, saying why in the log.
"""

from __future__ import annotations

import json
import logging
import math
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from daemon.safety.lifecycle import Lifecycle
from daemon.shared.files import write_text_atomic

log = logging.getLogger("backhoe.state")

STATE_FILE = "state.json"
STATE_VERSION = 1


@dataclass(frozen=True)
class Truck:
    """The dump truck being loaded, in the site frame (X northing, Y easting, H height)."""

    x_m: float
    y_m: float
    h_m: float
    heading_rad: float
    name: str = ""

    def problems(self) -> list[str]:
        bad = [n for n in ("x_m", "y_m", "h_m", "heading_rad") if not math.isfinite(getattr(self, n))]
        return [f"truck.{n} is not a finite number" for n in bad]


@dataclass(frozen=True)
class ServiceState:
    """The recoverable state. `job` is the work cycle's own progress record (a JSON object:
    cycles done, volume moved, the step reached); this module keeps it, never reads it."""

    machine_id: str
    design_path: str | None = None
    truck: Truck | None = None
    job: dict[str, Any] = field(default_factory=dict)
    as_built_path: str | None = None
    lifecycle_at_save: str = Lifecycle.INACTIVE.value  # for the log; never restored

    def to_json(self) -> dict[str, Any]:
        data = asdict(self)
        data["version"] = STATE_VERSION
        return data

    @classmethod
    def from_json(cls, data: Any) -> ServiceState:
        """The state a parsed file holds; ValueError naming the first unusable field."""
        if not isinstance(data, dict):
            raise ValueError("not a JSON object")
        if data.get("version") != STATE_VERSION:
            raise ValueError(f"schema version {data.get('version')!r}, this daemon reads {STATE_VERSION}")
        machine_id = data.get("machine_id")
        if not isinstance(machine_id, str) or not machine_id:
            raise ValueError("machine_id missing")
        for key in ("design_path", "as_built_path"):
            if data.get(key) is not None and not isinstance(data[key], str):
                raise ValueError(f"{key} is not a string")
        job = data.get("job", {})
        if not isinstance(job, dict):
            raise ValueError("job is not an object")
        truck = None
        if data.get("truck") is not None:
            raw = data["truck"]
            if not isinstance(raw, dict):
                raise ValueError("truck is not an object")
            try:
                truck = Truck(
                    float(raw["x_m"]), float(raw["y_m"]), float(raw["h_m"]), float(raw["heading_rad"]), str(raw.get("name", ""))
                )
            except (KeyError, TypeError, ValueError) as exc:
                raise ValueError(f"truck: {exc}") from exc
            if truck.problems():
                raise ValueError(truck.problems()[0])
        lifecycle = data.get("lifecycle_at_save", Lifecycle.INACTIVE.value)
        return cls(
            machine_id=machine_id,
            design_path=data.get("design_path"),
            truck=truck,
            job=job,
            as_built_path=data.get("as_built_path"),
            lifecycle_at_save=str(lifecycle),
        )


@dataclass(frozen=True)
class Recovery:
    """What start-up gets back: the state, one line per thing recovered or not, and the
    lifecycle to start in, which is always INACTIVE."""

    state: ServiceState
    notes: list[str]
    from_file: bool
    lifecycle: Lifecycle = Lifecycle.INACTIVE


class StateStore:
    """The state file of one machine in one directory."""

    def __init__(self, directory: Path | str, machine_id: str):
        self.directory = Path(directory)
        self.machine_id = machine_id
        self.path = self.directory / STATE_FILE
        self.writes = 0
        self._last_written: str | None = None

    @classmethod
    def for_settings(cls, settings: Any, environ: Any = None) -> StateStore:
        """The store the machine settings' `[service]` table names (see `daemon.service.state_directory`)."""
        from daemon.shared.service_settings import service_settings
        from daemon.service import state_directory

        env = os.environ if environ is None else environ
        return cls(state_directory(service_settings(settings), env), settings.machine.id)

    def recover(self) -> Recovery:
        """Read the state file at start-up. Never raises for a bad file: it is moved aside
        and a fresh state returned, the notes saying why."""
        self._remove_stale_temporaries()
        fresh = ServiceState(machine_id=self.machine_id)
        try:
            text = self.path.read_text(encoding="utf-8")
        except FileNotFoundError:
            return Recovery(fresh, [f"{self.path}: no saved state; starting fresh"], False)
        except OSError as exc:
            return Recovery(fresh, [f"{self.path}: cannot read ({exc.strerror or exc}); starting fresh"], False)
        try:
            state = ServiceState.from_json(json.loads(text))
            if state.machine_id != self.machine_id:
                raise ValueError(f"saved by machine {state.machine_id!r}, this is {self.machine_id!r}")
        except ValueError as exc:  # json.JSONDecodeError is a ValueError
            bad = self.path.with_name(STATE_FILE + ".bad")
            try:
                os.replace(self.path, bad)
                where = f"moved to {bad.name}"
            except OSError:
                where = "left in place"
            return Recovery(fresh, [f"{self.path}: unusable ({exc}); {where}, starting fresh"], False)

        notes = []
        design, as_built = state.design_path, state.as_built_path
        if design is not None:
            if Path(design).is_file():
                notes.append(f"design {design} recovered")
            else:
                notes.append(f"design {design} no longer exists; not recovered")
                design = None
        if as_built is not None:
            if Path(as_built).exists():
                notes.append(f"as-built store {as_built} recovered")
            else:
                notes.append(f"as-built store {as_built} no longer exists; a new one starts")
                as_built = None
        if state.truck is not None:
            notes.append(f"truck {state.truck.name or '(unnamed)'} recovered")
        if state.job:
            notes.append(f"job progress recovered ({', '.join(sorted(state.job))})")
        notes.append(f"lifecycle was {state.lifecycle_at_save} when saved; starting INACTIVE, valves Block")
        recovered = ServiceState(
            machine_id=state.machine_id,
            design_path=design,
            truck=state.truck,
            job=state.job,
            as_built_path=as_built,
            lifecycle_at_save=state.lifecycle_at_save,
        )
        self._last_written = _canonical(recovered) if recovered == state else None
        return Recovery(recovered, notes, True)

    def save(self, state: ServiceState) -> bool:
        """Write `state` atomically if it differs from what was last written; True if
        written. OSError (full disk, read-only directory) is the caller's to log."""
        if state.machine_id != self.machine_id:
            raise ValueError(f"state of machine {state.machine_id!r} given to the store of {self.machine_id!r}")
        text = _canonical(state)
        if text == self._last_written:
            return False
        payload = json.loads(text)
        payload["saved_at_utc"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
        write_text_atomic(self.path, json.dumps(payload, indent=2, sort_keys=True) + "\n", mode=0o640, durable=True)
        self._last_written = text
        self.writes += 1
        return True

    def _remove_stale_temporaries(self) -> None:
        # A process killed between write and rename leaves its temporary behind.
        if not self.directory.is_dir():
            return
        for leftover in self.directory.glob(f".{STATE_FILE}.*.tmp"):
            try:
                leftover.unlink()
            except OSError:
                pass


def _canonical(state: ServiceState) -> str:
    return json.dumps(state.to_json(), sort_keys=True, allow_nan=False)
