"""The child-process helper the demo, the tests and the benchmarks share: a child that exits
by itself, one that stops on SIGTERM, one that ignores it (killed after the timeout), the
ready line, and the log file closed whichever way the child ended."""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import time

import pytest

from daemon.cli._processes import Child, backhoe_command, free_port

# Ignores SIGTERM, says so, then waits to be killed.
STUBBORN = "import signal, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); print('ready', flush=True); time.sleep(60)"
# Says it is ready, then waits for a signal.
WAITER = "import time; print('ready', flush=True); time.sleep(60)"


def python(code: str) -> list[str]:
    return [sys.executable, "-c", code]


def test_a_child_that_exits_by_itself_keeps_its_status_and_its_output_in_the_log(tmp_path):
    child = Child("quick", python("import sys; print('out'); print('err', file=sys.stderr); sys.exit(3)"), tmp_path / "q.log")
    child.proc.wait(30)
    assert not child.running
    assert child.stop() == 3
    assert child.closed
    assert (tmp_path / "q.log").read_text().split() == ["out", "err"]
    assert child.tail(1) == "err"


def test_a_child_that_stops_on_sigterm_is_not_killed(tmp_path):
    child = Child("waiter", python(WAITER), tmp_path / "w.log", stdout=subprocess.PIPE)
    assert child.ready_line(30.0) == "ready"
    t0 = time.monotonic()
    assert child.stop(timeout_s=20.0) == -signal.SIGTERM
    assert time.monotonic() - t0 < 10.0
    assert child.closed and child.proc.stdout.closed


def test_a_child_that_ignores_sigterm_is_killed_after_the_timeout(tmp_path):
    child = Child("stubborn", python(STUBBORN), tmp_path / "s.log", stdout=subprocess.PIPE)
    assert child.ready_line(30.0) == "ready"  # its handler is in place
    t0 = time.monotonic()
    assert child.stop(timeout_s=0.5) == -signal.SIGKILL
    assert time.monotonic() - t0 >= 0.5
    assert child.closed and child.proc.stdout.closed


def test_a_signal_before_the_kill_reaches_the_child(tmp_path):
    code = ("import signal, sys, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); "
            "signal.signal(signal.SIGUSR1, lambda *a: print('dump', file=sys.stderr, flush=True)); "
            "print('ready', flush=True); time.sleep(60)")
    child = Child("dumper", python(code), tmp_path / "d.log", stdout=subprocess.PIPE)
    assert child.ready_line(30.0) == "ready"
    assert child.stop(timeout_s=0.2, before_kill=signal.SIGUSR1) == -signal.SIGKILL
    assert child.tail() == "dump"


def test_the_stop_signal_can_be_another(tmp_path):
    child = Child("interrupted", python(WAITER), tmp_path / "i.log", stdout=subprocess.PIPE, stop_signal=signal.SIGINT)
    assert child.ready_line(30.0) == "ready"
    assert child.stop(timeout_s=20.0) == -signal.SIGINT  # Python ends on an unhandled KeyboardInterrupt so
    assert "KeyboardInterrupt" in child.tail(10)


def test_the_context_manager_stops_the_child_and_closes_the_log(tmp_path):
    with Child("waiter", python(WAITER), tmp_path / "w.log", stdout=subprocess.PIPE) as child:
        assert child.ready_line(30.0) == "ready"
        assert child.running
    assert not child.running and child.closed


def test_a_child_that_says_nothing_gives_an_empty_ready_line_after_the_timeout(tmp_path):
    with Child("silent", python("import time; time.sleep(60)"), tmp_path / "n.log", stdout=subprocess.PIPE) as child:
        t0 = time.monotonic()
        assert child.ready_line(0.3) == ""
        assert time.monotonic() - t0 >= 0.3


def test_a_child_that_exits_before_its_ready_line_gives_an_empty_one(tmp_path):
    with Child("gone", python("pass"), tmp_path / "g.log", stdout=subprocess.PIPE) as child:
        assert child.ready_line(30.0) == ""


def test_the_log_is_closed_when_the_child_cannot_be_started(tmp_path, monkeypatch):
    opened = []
    real_open = open

    def recording_open(*args, **kwargs):
        fh = real_open(*args, **kwargs)
        opened.append(fh)
        return fh

    monkeypatch.setattr("builtins.open", recording_open)
    with pytest.raises(OSError):
        Child("missing", [str(tmp_path / "no-such-program")], tmp_path / "m.log")
    assert opened and all(fh.closed for fh in opened)


def test_a_ready_line_needs_a_piped_stdout(tmp_path):
    with Child("quiet", python("pass"), tmp_path / "q.log") as child:
        with pytest.raises(ValueError):
            child.ready_line(1.0)


def test_free_port_is_free_on_loopback():
    port = free_port()
    assert 0 < port < 65536
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", port))  # nobody holds it


def test_backhoe_command_starts_this_installation():
    out = subprocess.run(backhoe_command() + ["--version"], capture_output=True, text=True, timeout=60, check=True).stdout
    assert out.startswith("backhoe")
