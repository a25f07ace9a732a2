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

This module holds the resolution of the `[service]` table's (`daemon.shared.service_settings`)
empty directory defaults against systemd's `$LOGS_DIRECTORY` and
`$STATE_DIRECTORY` (set by LogsDirectory= and StateDirectory= in the unit).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Mapping

from daemon.shared.service_settings import ServiceSettings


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


def survey_directory(svc: ServiceSettings, environ: Mapping[str, str] = os.environ) -> Path:
    """The directory the operator's surveys are read from (see `ServiceSettings.survey_dir`)."""
    if svc.survey_dir:
        return Path(svc.survey_dir)
    return state_directory(svc, environ) / "surveys"


def state_directory(svc: ServiceSettings, environ: Mapping[str, str] = os.environ) -> Path:
    """The directory the state file lives in (see `ServiceSettings.state_dir`)."""
    if svc.state_dir:
        return Path(svc.state_dir)
    state = _first_dir(environ.get("STATE_DIRECTORY"))
    if state is not None:
        return state
    return _xdg_state_home(environ) / "backhoe"
