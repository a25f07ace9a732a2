"""The tick schedule (`daemon.loop.TickSchedule`) and what it makes of lateness: a tick due
every period, triggered by the sensor set near its due time, run on its own without one; the
supervisor's overrun streak counted against it. Times made up by hand."""

from __future__ import annotations

import pytest

from daemon.loop import GRACE_PERIODS, TickSchedule, TimingStats
from daemon.safety.supervisor import Supervisor

P = 0.010


def test_sets_on_time_trigger_their_ticks_at_once_and_the_schedule_stays_on_their_period():
    s = TickSchedule(P)
    s.start(0.0)
    for k in range(1, 50):
        assert s.on_set(0.0043 + k * P)  # the first set sets the phase; every later one is on time
        assert s.ticked(0.0043 + k * P) == pytest.approx(0.0, abs=1e-12)
    assert s.due_s == pytest.approx(0.0043 + 50 * P)


def test_without_sets_the_ticks_run_a_grace_after_their_due_time_on_the_period():
    s = TickSchedule(P)
    s.start(0.0)
    assert s.on_set(0.002) and s.ticked(0.002) == 0.0
    times = []
    for _ in range(20):
        t = s.wakeup_s()
        assert s.due(t) and not s.due(t - 0.0005)
        times.append(t)
        assert s.ticked(t) == pytest.approx(GRACE_PERIODS * P)  # late by the grace: not an overrun
    assert times[0] == pytest.approx(0.002 + P + GRACE_PERIODS * P)
    assert all(b - a == pytest.approx(P) for a, b in zip(times, times[1:]))


def test_a_set_that_comes_early_waits_for_its_due_time():
    s = TickSchedule(P)
    s.start(0.0)
    s.on_set(0.005)
    s.ticked(0.005)
    assert not s.on_set(0.0085), "3.5 ms after the last tick: early for the next"
    assert s.set_waiting and s.wakeup_s() == pytest.approx(0.015)
    assert s.ticked(0.015) == 0.0


def test_the_schedule_follows_the_sets_phase_slowly_and_never_their_rate():
    s = TickSchedule(P)
    s.start(0.0)
    s.on_set(0.0)
    s.ticked(0.0)
    t, ticks = 0.0, []
    # encoders 5 % slow (a sluggish simulator): their sets drift later and later
    for _ in range(400):
        t_set = t + 1.05 * P
        t = t_set
        while s.due(s.wakeup_s()) and s.wakeup_s() < t_set:
            ticks.append(s.wakeup_s())
            s.ticked(s.wakeup_s())
        if s.on_set(t_set):
            ticks.append(t_set)
            s.ticked(t_set)
    gaps = [b - a for a, b in zip(ticks, ticks[1:])]
    mean = sum(gaps) / len(gaps)
    assert mean == pytest.approx(P, rel=0.01), "the valve commands keep their period"
    assert max(gaps) <= (1.0 + GRACE_PERIODS) * P + 1e-9


def test_after_a_stall_the_schedule_goes_on_from_the_next_due_time_without_a_burst():
    s = TickSchedule(P)
    s.start(0.0)
    s.on_set(0.0)
    s.ticked(0.0)
    s.on_set(0.010)
    assert s.ticked(0.092) == pytest.approx(0.082)  # the host held the tick up 82 ms
    assert s.missed == 8 and s.due_s == pytest.approx(0.100)
    assert s.on_set(0.100) and s.ticked(0.1001) == pytest.approx(0.0001)


def test_the_overrun_streak_counts_late_ticks_and_ends_with_one_on_time(settings):
    sup = Supervisor(settings)
    for lateness in (0.008, 0.007, 0.0081):
        sup.note_tick_lateness(lateness, P)
    assert sup.overrun_streak == 3
    sup.note_tick_lateness(GRACE_PERIODS * P, P)  # a tick run on its schedule without a set
    assert sup.overrun_streak == 0
    for _ in range(settings.safety.overrun_streak):
        sup.note_tick_lateness(0.006, P)
    assert sup.overrun_streak == settings.safety.overrun_streak


def test_timing_stats_count_overruns_slow_ticks_and_host_stalls():
    st = TimingStats(P)
    st.record(0.00, 0.0002, 0.0004, 0.0004, False, 0.0)
    st.record(0.01, None, 0.0045, 0.0044, True, 0.003)  # slow: its own work
    st.record(0.03, 0.0002, 0.0060, 0.0008, False, 0.011)  # slow and late: the host ran something else
    out = st.summary()
    assert (out["ticks"], out["deadline_ticks"], out["overruns"], out["slow_ticks"], out["host_stalls"]) == (3, 1, 1, 2, 1)
    assert out["interval"]["max_ms"] == pytest.approx(20.0)
