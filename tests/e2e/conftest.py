"""Fixtures for the end-to-end tests: a CAN transport that separate processes share.

`transport` is the python-can-remote hub on 127.0.0.1 always, and SocketCAN `vcan0` when the
kernel has it (the same tests run on both); the test report says which ones ran.
"""

from __future__ import annotations

import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

import pytest

from daemon.cli._processes import Child, backhoe_command

TRANSPORTS_USED: list[str] = []
# The processes' state directory: never the user's, so no earlier run's design is recovered.
STATE_DIR = tempfile.mkdtemp(prefix="backhoe-e2e-state-")


def has_vcan0() -> bool:
    return Path("/sys/class/net/vcan0").exists()


@dataclass
class Transport:
    name: str
    interface: str
    channel: str

    def set_args(self) -> list[str]:
        from daemon.shared.settings import HUB_TOLERANCE_OVERRIDES

        args = ["--set", f"can.interface={self.interface}", "--set", f"can.channel={self.channel}", "--set", "service.recording=false",
                "--set", f"service.state_dir={STATE_DIR}"]
        if self.interface == "remote":
            args += [x for o in HUB_TOLERANCE_OVERRIDES for x in ("--set", o)]
        return args

    def bus(self):
        import can

        return can.Bus(interface=self.interface, channel=self.channel)


@pytest.fixture(params=["hub", "vcan0"])
def transport(request, tmp_path):
    if request.param == "vcan0":
        if not has_vcan0():
            pytest.skip("no vcan0 on this kernel (CONFIG_CAN off): the hub transport covers this test")
        TRANSPORTS_USED.append("socketcan vcan0")
        yield Transport("vcan0", "socketcan", "vcan0")
        return
    with Child("hub", backhoe_command() + ["can", "hub", "--port", "0"], tmp_path / "hub.log", stdout=subprocess.PIPE) as hub:
        url = hub.ready_line()
        assert url.startswith("ws://127.0.0.1:"), f"hub did not start: {url!r}; {hub.tail()}"
        TRANSPORTS_USED.append(f"python-can-remote hub {url}")
        yield Transport("hub", "remote", url)


def pytest_terminal_summary(terminalreporter):
    if TRANSPORTS_USED:
        kinds = sorted({t.split(" ws://")[0] for t in TRANSPORTS_USED})
        terminalreporter.write_line(f"e2e CAN transports used: {', '.join(kinds)}" + ("" if has_vcan0() else " (no vcan0 here)"))
