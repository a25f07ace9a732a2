"""The planners that make the work cycle's plans beside the tick (`daemon.cycle.planner`,
`daemon.service.planner`): the inline one, deterministic, with a latency in polls; the
threaded one, whose tick-side calls never wait."""

from __future__ import annotations

import threading
import time

import pytest

from daemon.cycle.planner import InlinePlanner
from daemon.service.planner import ThreadPlanner


def test_the_inline_planner_does_the_work_at_once_and_shows_it_after_its_latency():
    calls = []
    now = InlinePlanner()
    t = now.submit("next_pass", lambda: calls.append(1) or 42)
    assert calls == [1] and now.poll(t) and t.result() == 42
    later = InlinePlanner(latency_polls=3)
    t = later.submit("loading", lambda: 7)
    assert [later.poll(t) for _ in range(4)] == [False, False, True, True]
    assert t.result() == 7


def test_a_work_that_raises_gives_its_exception_to_the_asker():
    t = InlinePlanner().submit("select_pattern", lambda: 1 / 0)
    with pytest.raises(ZeroDivisionError):
        t.result()
    waiting = InlinePlanner(latency_polls=1).submit("x", lambda: 1)
    with pytest.raises(RuntimeError, match="not made yet"):
        waiting.result()


def test_the_thread_planner_never_makes_the_tick_wait():
    release = threading.Event()
    planner = ThreadPlanner().start()
    try:
        t0 = time.perf_counter()
        ticket = planner.submit("next_pass", lambda: release.wait(5.0) and "plan")
        polled = planner.poll(ticket)
        assert time.perf_counter() - t0 < 0.05 and not polled, "submit and poll return at once"
        release.set()
        deadline = time.monotonic() + 5.0
        while not planner.poll(ticket) and time.monotonic() < deadline:
            time.sleep(0.001)
        assert ticket.result() == "plan" and ticket.run_s is not None and ticket.work is None
        bad = planner.submit("loading", lambda: 1 / 0)
        dropped = planner.submit("loading", lambda: pytest.fail("a cancelled plan is not made"))
        planner.cancel(dropped)
        while not (planner.poll(bad) and planner.poll(dropped)) and time.monotonic() < deadline:
            time.sleep(0.001)
        with pytest.raises(ZeroDivisionError):
            bad.result()
    finally:
        report = planner.close()
    assert (report["submitted"], report["made"], report["failed"], report["cancelled"]) == (3, 2, 1, 1)
    assert report["run_max_ms"] >= report["run_median_ms"] > 0.0
    assert not any(th.name == "planner" for th in threading.enumerate()), "the worker thread ends on close"
