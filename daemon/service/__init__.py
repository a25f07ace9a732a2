"""Running as a systemd service: the service, notify and watchdog, CAN recording, the state
directory.

- `field`: `FieldService`, the controller as an asyncio service on a real bus, and its run
  report (`ServiceReport`).

The other modules are small seams that the service calls; none of them picks a bus, starts a
task or reads a clock on its own, so each is testable with made-up times:

- `notify`: the sd_notify datagram protocol (READY, WATCHDOG, STATUS, STOPPING).
- `watchdog`: `LoopHealth`, which says whether the control loop deserves a WATCHDOG=1.
- `recording`: `CanRecorder`, every frame received and sent to rotating python-can logs.
- `state_dir`: `StateStore`, what a restart recovers (design, truck, job, as-built store).
- `replay`: a recording fed back through the controller or into the simulator.

This module holds the `[service]` table of the machine file (`ServiceSettings`) and the
resolution of its empty directory defaults against systemd's `$LOGS_DIRECTORY` and
`$STATE_DIRECTORY` (set by LogsDirectory= and StateDirectory= in the unit).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

from daemon.settings_schema import setting

RECORDING_FORMATS = ("log", "blf")


@dataclass(frozen=True, kw_only=True)
class ServiceSettings:
    """The `[service]` table: recordings, state directory, the watchdog's stall limit and the
    control thread's scheduling (`daemon.service.realtime`)."""

    recording: bool = setting(True, doc="record every CAN frame received and sent (rotating files)")
    recording_dir: str = setting(
        "", doc="where recordings go; empty: $LOGS_DIRECTORY/can under systemd, else $XDG_STATE_HOME/backhoe/can"
    )
    recording_format: str = setting(
        "log", doc="log: candump -L text (survives a crash line by line); blf: Vector BLF, compressed", choices=RECORDING_FORMATS
    )
    recording_max_bytes: int = setting(
        16 * 1024 * 1024, unit="B", doc="a recording file is closed and a new one started at this size", ge=64 * 1024, le=2**31
    )
    recording_files: int = setting(16, doc="files kept, the current one included; the oldest is deleted", ge=2, le=10000)
    state_dir: str = setting("", doc="what a restart recovers; empty: $STATE_DIRECTORY under systemd, else $XDG_STATE_HOME/backhoe")
    watchdog_stall_periods: int = setting(
        10, doc="no control tick for this many periods: the loop is stalled and WATCHDOG=1 stops", ge=2, le=1000
    )
    realtime: str = setting(
        "fifo", doc="the control thread's scheduling: fifo or rr (a real-time policy, when the process may have it: root, "
                    "CAP_SYS_NICE or LimitRTPRIO; refused, it says so and runs at normal priority), or off",
        choices=("fifo", "rr", "off"))
    realtime_priority: int = setting(
        40, doc="its real-time priority: below the kernel's threaded interrupt handlers (50), which deliver the CAN frames",
        ge=1, le=98)
    cpus: str = setting(
        "", doc="the processors the control thread may run on, CPU numbers separated by commas (\"1\", \"2,3\"); "
                "empty: any", pattern=r"(\d+(,\d+)*)?")
    switch_interval_s: float = setting(
        0.001, unit="s", doc="the interpreter's thread switch interval: how long another Python thread (a plan, a Zenoh "
                             "callback) may hold the interpreter when the tick wants it; 0: Python's default (5 ms)",
        ge=0.0, le=0.1)


def cpu_list(svc: ServiceSettings) -> list[int]:
    """`[service] cpus` as CPU numbers (empty: any)."""
    return [int(c) for c in svc.cpus.split(",")] if svc.cpus else []


def service_settings(settings: Any) -> ServiceSettings:
    """The `[service]` table of resolved machine settings, or its defaults when the schema
    has none (before the table is added to `daemon.settings.Settings`)."""
    found = getattr(settings, "service", None)
    return found if isinstance(found, ServiceSettings) else ServiceSettings()


def _xdg_state_home(environ: Mapping[str, str]) -> Path:
    base = environ.get("XDG_STATE_HOME")
    return Path(base) if base else Path(environ.get("HOME", "~")).expanduser() / ".local" / "state"


def _first_dir(value: str | None) -> Path | None:
    # systemd joins several directories with ':'; the first is the unit's own.
    if not value:
        return None
    return Path(value.split(":", 1)[0])


def recording_dir(svc: ServiceSettings, environ: Mapping[str, str] = os.environ) -> Path:
    """The directory recordings are written to (see `ServiceSettings.recording_dir`)."""
    if svc.recording_dir:
        return Path(svc.recording_dir)
    logs = _first_dir(environ.get("LOGS_DIRECTORY"))
    if logs is not None:
        return logs / "can"
    return _xdg_state_home(environ) / "backhoe" / "can"


def state_directory(svc: ServiceSettings, environ: Mapping[str, str] = os.environ) -> Path:
    """The directory the state file lives in (see `ServiceSettings.state_dir`)."""
    if svc.state_dir:
        return Path(svc.state_dir)
    state = _first_dir(environ.get("STATE_DIRECTORY"))
    if state is not None:
        return state
    return _xdg_state_home(environ) / "backhoe"
