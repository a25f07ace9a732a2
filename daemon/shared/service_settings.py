"""The `[service]` table of the machine file: CAN recordings, the state directory, the
watchdog's stall limit and the control thread's scheduling. It is part of the machine file's
schema (`daemon.shared.settings`); `daemon.service` resolves its directories and applies it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from daemon.shared.settings_schema import setting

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
    survey_dir: str = setting(
        "", doc="where the operator's load_survey reads surveys from: it names a file in this directory (or below it), never "
                "a path outside; empty: the state directory's surveys/")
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
    has none (before the table is added to `daemon.shared.settings.Settings`)."""
    found = getattr(settings, "service", None)
    return found if isinstance(found, ServiceSettings) else ServiceSettings()
