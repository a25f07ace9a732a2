"""config/backhoe.service: `systemd-analyze verify` prints nothing, and the unit says what
DESIGN.md and issue 10 ask of it.

What the verify test does, exactly: it copies the unit into a temporary directory, replacing
only the ExecStart binary /opt/backhoe/venv/bin/backhoe by an executable that exists here
(this venv's `backhoe` script, else the Python interpreter), because verify insists that
the binary exists; every other line is verified as shipped. It runs
``systemd-analyze verify --man=no <copy>`` and fails on a non-zero exit status or on any line
of output at all (verify prints only warnings and errors). Skipped only when systemd-analyze
is not installed (Debian package: systemd).
"""

from __future__ import annotations

import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from daemon.cli import build_parser

UNIT = Path(__file__).resolve().parents[2] / "config" / "backhoe.service"
SHIPPED_BINARY = "/opt/backhoe/venv/bin/backhoe"


def _analyze() -> str | None:
    return shutil.which("systemd-analyze") or ("/usr/bin/systemd-analyze" if Path("/usr/bin/systemd-analyze").exists() else None)


def _local_binary() -> str:
    script = Path(sys.executable).with_name("backhoe")
    return str(script if script.exists() else Path(sys.executable))


def _directives(text: str) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for line in text.splitlines():
        line = line.strip()
        if not line or line.startswith(("#", ";", "[")):
            continue
        key, _, value = line.partition("=")
        out.setdefault(key.strip(), []).append(value.strip())
    return out


def _verify(tmp_path: Path, text: str, name: str = "backhoe.service") -> None:
    analyze = _analyze()
    if analyze is None:
        pytest.skip("systemd-analyze not installed (Debian package: systemd); the unit file is not verified")
    assert SHIPPED_BINARY in text
    copy = tmp_path / name
    copy.write_text(text.replace(f"ExecStart={SHIPPED_BINARY}", f"ExecStart={_local_binary()}"), encoding="utf-8")
    proc = subprocess.run([analyze, "verify", "--man=no", str(copy)], capture_output=True, text=True, timeout=60)
    output = [line for line in (proc.stdout + proc.stderr).splitlines() if line.strip()]
    assert proc.returncode == 0 and not output, f"systemd-analyze verify {name}: rc {proc.returncode}\n" + "\n".join(output)


def test_systemd_analyze_verify_prints_nothing(tmp_path):
    _verify(tmp_path, UNIT.read_text(encoding="utf-8"))


def test_the_unit_lets_the_daemon_give_its_control_thread_the_machine_file_s_priority():
    """The daemon asks for SCHED_FIFO for its control thread itself (daemon.service.realtime):
    the unit's RLIMIT_RTPRIO covers the shipped priority, nothing refuses real-time
    scheduling, and the system call filter lets the scheduling calls through."""
    from daemon.shared.settings import load_file

    d = _directives(UNIT.read_text(encoding="utf-8"))
    svc = load_file().service
    assert svc.realtime == "fifo" and int(d["LimitRTPRIO"][0]) >= svc.realtime_priority
    assert d.get("RestrictRealtime", ["no"]) == ["no"]
    assert "CPUSchedulingPolicy" not in d, "the daemon sets its control thread's policy; the rest of it stays normal"
    filters = d["SystemCallFilter"]
    assert filters[0] == "@system-service" and "@resources" in filters[1] and filters[1].startswith("~")
    assert {"sched_setscheduler", "sched_setaffinity"} <= set(filters[2].split()), "allowed again after ~@resources"


def test_the_unit_asks_for_what_the_issue_lists():
    d = _directives(UNIT.read_text(encoding="utf-8"))
    assert d["Type"] == ["notify"]
    assert d["Restart"] == ["on-failure"]
    assert d["WatchdogSec"] and d["WatchdogSec"][0] != "0"
    assert d["DynamicUser"] == ["yes"]
    assert d["CapabilityBoundingSet"] == [""]
    assert set(d["RestrictAddressFamilies"][0].split()) == {"AF_UNIX", "AF_INET", "AF_INET6", "AF_CAN", "AF_NETLINK"}
    for key, value in {"ProtectSystem": "strict", "NoNewPrivileges": "yes", "PrivateTmp": "yes", "ProtectHome": "yes",
                       "StateDirectory": "backhoe", "ConfigurationDirectory": "backhoe", "LogsDirectory": "backhoe"}.items():
        assert d[key] == [value], key


def test_execstart_uses_real_options_of_backhoe_run():
    argv = shlex.split(_directives(UNIT.read_text(encoding="utf-8"))["ExecStart"][0])
    assert argv[0] == SHIPPED_BINARY and argv[1] == "run"
    args = build_parser().parse_args(argv[1:])  # SystemExit on an unknown option
    assert args.machine == "/etc/backhoe/machine.toml" and args.site == "/etc/backhoe/site.toml"
