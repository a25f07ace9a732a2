"""The automatic depth (issue 26): the rule of `daemon.cycle.depth` with made-up passes, the
job's keys and their bounds, the operator's arguments for them, and the work cycle's part
(the per-pass clock, a stall eased at once, nothing changed with it off)."""

from __future__ import annotations

import math
from types import SimpleNamespace

import pytest

from daemon.cycle import depth as d
from daemon.cycle.clock import PlanClock
from daemon.cycle.cycle import WorkCycle
from daemon.cycle.depth import AutoDepth
from daemon.cycle.job import DEPTH_MAX_M, DEPTH_MIN_M, JobError, JobRequest, load_job_file
from daemon.cycle.phases import Phase
from daemon.operator import schema, work
from daemon.operator.schema import CommandError
from daemon.planning.soil import approximate_depth_m, soil_class
from daemon.shared.settings import load_file

from tests.unit.test_cycle import _flat_site

GEOMETRY = load_file().geometry


def _rule(low=0.05, high=3.0, deepest=0.58) -> AutoDepth:
    return AutoDepth(low, high, deepest, 0.8, soil_class("relatively-easy").swell)


def _pass(rule: AutoDepth, depth: float, speed: float, fill: float):
    rule.pass_begins(depth)
    return rule.on_pass_done(depth, speed, fill)


def test_a_slow_pass_makes_the_next_ones_shallower_within_the_bounds():
    rule = _rule(low=0.3)
    change = _pass(rule, 0.4, 0.6, 0.9)
    assert (change.old_m, change.new_m, change.why) == (0.4, pytest.approx(0.34), "slow")
    assert change.speed == 0.6 and change.fill == 0.9
    change = _pass(rule, 0.34, 0.6, 0.9)
    assert change.new_m == pytest.approx(0.3), "no shallower than the operator's depth_min_m"
    assert _pass(rule, 0.3, 0.6, 0.9) is None, "at the bound: nothing left to change"


def test_a_fast_pass_with_the_bucket_not_full_deepens_by_what_it_lacked_within_the_bounds():
    rule = _rule(high=0.5)
    change = _pass(rule, 0.2, 0.97, 0.6)
    assert change.why == "fast" and change.new_m == pytest.approx(0.2 * 0.9 / 0.6)
    change = _pass(rule, 0.3, 0.97, 0.1)  # nearly empty: at most DEEPEN_MAX_FACTOR
    assert change.new_m == pytest.approx(0.3 * d.DEEPEN_MAX_FACTOR)
    assert _pass(rule, 0.45, 0.97, 0.1).new_m == pytest.approx(0.5), "no deeper than depth_max_m"
    # never deeper than one bucket load allows (the planner's semicircle for the soil)
    assert _pass(_rule(deepest=0.58), 0.5, 0.97, 0.1).new_m == pytest.approx(0.58)


def test_a_fast_pass_with_a_full_bucket_and_a_pass_in_the_dead_band_change_nothing():
    rule = _rule()
    assert _pass(rule, 0.4, 0.98, 0.95) is None  # the bucket is full: deep enough
    assert _pass(rule, 0.4, 0.85, 0.3) is None  # between SLOW_SPEED and FAST_SPEED
    assert rule.changes == []


def test_a_stall_eases_at_once_and_a_second_stall_in_the_pass_is_left_to_the_operator():
    rule = _rule()
    rule.pass_begins(0.44)
    first = rule.on_stall(0.44, 0.3)
    assert first.why == "stalled" and first.new_m == pytest.approx(0.44 * d.STALL_DEPTH_FACTOR) and first.fill is None
    again = rule.on_stall(first.new_m, 0.2)
    assert again.why == "stalled_again" and again.new_m == pytest.approx(first.new_m * d.STALL_DEPTH_FACTOR)
    assert rule.on_stall(first.new_m, 0.2) is None, "a pass left to the operator: its depth is set already"
    assert rule.on_pass_done(again.new_m, 0.4, 0.2) is None, "a stalled pass was eased already"
    low = _rule(low=0.3)
    low.pass_begins(0.32)
    assert low.on_stall(0.32, 0.3).new_m == 0.3, "no shallower than depth_min_m"
    assert low.on_stall(0.305, 0.3) is None, "within 1 cm of depth_min_m: the operator decides"


def test_hysteresis_a_depth_that_stalled_is_a_ceiling_the_depth_settles_below():
    """Fast passes deepen the depth back toward the one that stalled, but no deeper than 70 %
    of it: the depth settles instead of stalling again every few passes."""
    rule = _rule()
    rule.pass_begins(0.26)
    rule.on_stall(0.26, 0.5)
    depth, seen = 0.05, []
    for _ in range(12):
        change = _pass(rule, depth, 0.97, min(0.9, 2.0 * depth))  # the fill grows with the depth
        if change is not None:
            depth = change.new_m
        seen.append(depth)
    assert max(seen) == pytest.approx(0.26 * d.STALL_DEPTH_FACTOR)
    assert seen[-4:] == [seen[-1]] * 4, "settled: no more changes"
    # a slow pass at the ceiling lowers it again, and the depth goes back no deeper than that
    slow = _pass(rule, depth, 0.6, 0.4)
    assert slow.why == "slow"
    assert _pass(rule, slow.new_m, 0.97, 0.3) is None
    # until the operator sets a depth: it judged the soil anew
    rule.operator_set()
    assert _pass(rule, slow.new_m, 0.97, 0.3).why == "fast"


def test_the_rule_for_a_job_takes_the_operator_s_bounds_and_the_soil_s_deepest_pass():
    job = JobRequest("trench", 1.0, 2.0, auto_depth=True, depth_min_m=0.1, depth_max_m=1.2)
    rule = AutoDepth.for_job(job, GEOMETRY)
    assert (rule.low_m, rule.high_m) == (0.1, 1.2)
    soil = soil_class(job.soil)
    assert rule.deepest_m == pytest.approx(approximate_depth_m(soil, GEOMETRY) / soil.depth_fraction)
    assert rule.fill(0.64) == pytest.approx(0.64 * 1.25 / GEOMETRY.bucket_capacity_m3)
    assert AutoDepth.for_job(JobRequest("trench", 1.0, 2.0, auto_depth=True), GEOMETRY).high_m == DEPTH_MAX_M


@pytest.mark.parametrize("kwargs, message", [
    ({"depth_min_m": 0.6, "depth_max_m": 0.5}, "depth_min_m: 0.6 m is deeper than depth_max_m"),
    ({"depth_m": 0.7, "depth_max_m": 0.5}, "depth_m: 0.7 m lies outside depth_min_m..depth_max_m, 0.05..0.5 m"),
    ({"depth_min_m": 0.01}, "depth_min_m: must be >= 0.05 m"),
    ({"depth_max_m": 3.5}, "depth_max_m: must be <= 3 m"),
    ({"auto_depth": 1}, "auto_depth: expected true or false"),
])
def test_bad_bounds_are_refused_with_the_codes_of_the_other_keys(kwargs, message):
    with pytest.raises(JobError) as err:
        JobRequest("trench", 1.0, 2.0, **kwargs)
    assert err.value.code == ("BAD_VALUE" if "auto_depth" in kwargs else "OUT_OF_RANGE")
    assert message in str(err.value)
    assert JobRequest("trench", 1.0, 2.0).depth_bounds_m == (DEPTH_MIN_M, DEPTH_MAX_M)


def test_the_job_file_takes_the_automatic_depth_and_its_bounds(tmp_path):
    from bench.bench_cycle_seeds import write_job

    job = load_job_file(write_job(tmp_path, auto_depth=True, depth_min_m=0.1, depth_max_m=0.6, depth_m=0.5)).job
    assert (job.auto_depth, job.depth_min_m, job.depth_max_m, job.depth_m) == (True, 0.1, 0.6, 0.5)
    shipped = load_job_file(write_job(tmp_path)).job
    assert (shipped.auto_depth, shipped.depth_min_m, shipped.depth_max_m) == (False, None, None)


LIMITS = SimpleNamespace(max_depth_m=2.5)
START = {"x_m": 1.0, "y_m": 2.0}


def test_select_pattern_and_set_depth_take_the_automatic_depth_s_keys():
    args = schema.validate_args("select_pattern", {"mode": "trench", "start": START, "auto_depth": True,
                                                   "depth_min_m": 0.1, "depth_max_m": 0.8}, LIMITS)
    job = work.job_request(args)
    assert (job.auto_depth, job.depth_bounds_m) == (True, (0.1, 0.8))
    assert work.select_pattern_args(job)["depth_max_m"] == 0.8  # a job file as the client's payload
    plain = schema.validate_args("select_pattern", {"mode": "trench", "start": START}, LIMITS)
    assert "auto_depth" not in plain and work.job_request(plain).auto_depth is False
    args = schema.validate_args("set_depth", {"depth_m": 0.4, "auto_depth": False}, LIMITS)
    assert work.cycle_input("set_depth", args) == (0.4, {"auto_depth": False})
    assert work.cycle_input("set_depth", schema.validate_args("set_depth", {"depth_m": 0.4}, LIMITS)) == (0.4, {})


def test_the_operator_s_bad_bounds_are_invalid_every_one_named():
    with pytest.raises(CommandError) as err:
        schema.validate_args("set_depth", {"depth_m": 0.4, "auto_depth": "yes", "depth_max_m": 2.8}, LIMITS)
    assert err.value.code == schema.E_INVALID
    assert "auto_depth" in err.value.message and "depth_max_m" in err.value.message  # the machine's 2.5 m
    with pytest.raises(CommandError) as err:  # the bounds crossed: the cycle's own refusal, coded
        work.cycle_input("select_pattern", schema.validate_args(
            "select_pattern", {"mode": "trench", "start": START, "depth_min_m": 0.9, "depth_max_m": 0.5}, LIMITS))
    assert err.value.code == schema.E_INVALID and "deeper than depth_max_m" in err.value.message


def test_set_depth_with_new_bounds_turns_the_automatic_depth_on_and_refuses_a_depth_outside_them():
    cycle = WorkCycle(load_file(), _flat_site())
    with pytest.raises(JobError) as err:
        cycle.set_depth(0.4, auto_depth=True)
    assert err.value.code == "NO_PATTERN"
    cycle.job = JobRequest("trench", 1.0, 2.0)
    assert cycle.auto_depth is None
    cycle.set_depth(0.4, auto_depth=True, depth_min_m=0.2, depth_max_m=0.6)
    assert cycle.job.auto_depth and cycle.auto_depth.low_m == 0.2 and cycle.depth_m == 0.4
    assert cycle.status()["auto_depth"] == {"min_m": 0.2, "max_m": 0.6, "changes": 0}
    with pytest.raises(JobError) as err:
        cycle.set_depth(0.7)
    assert err.value.code == "OUT_OF_RANGE" and cycle.depth_m == 0.4  # refused: nothing changed
    cycle.set_depth(0.3, auto_depth=False)
    assert cycle.auto_depth is None and cycle.status()["auto_depth"] is None


def test_the_plan_clock_keeps_the_pass_s_own_mean_speed_in_excavate():
    clock = PlanClock(load_file().cycle, GEOMETRY)
    clock.run(1.0, 0.5, "tip", "excavate")
    clock.pass_begins()
    assert clock.pass_speed() is None
    clock.run(1.0, 1.0, "", "travel")  # not the excavate phase
    clock.run(1.0, 0.9, "", "excavate")
    clock.run(3.0, 0.5, "tip", "excavate")
    assert clock.pass_speed() == pytest.approx((0.9 + 1.5) / 4.0)


def _stalling_cycle(auto: bool, segment: str = "cutting", mode: str = "trench") -> WorkCycle:
    """A work cycle in the cut of a pass planned 0.44 m deep, its plan's clock about to have
    crept for cycle.stall_s (the regeneration recorded, not planned)."""
    cycle = WorkCycle(load_file(), _flat_site())
    cycle.job = JobRequest("trench", 1.0, 2.0, auto_depth=auto)
    cycle.auto_depth = AutoDepth.for_job(cycle.job, GEOMETRY) if auto else None
    cycle.plan = SimpleNamespace(segment_at=lambda t: segment, mode=mode, request=SimpleNamespace(depth_m=0.44))
    cycle.phase = Phase.EXCAVATE
    if auto:
        cycle.auto_depth.pass_begins(0.44)
    cycle.regenerated = []
    cycle._regenerate = lambda depth, then, on_reply: (cycle.regenerated.append(depth), then())[1]
    return cycle


@pytest.mark.parametrize("auto", [False, True])
def test_a_stall_in_the_cut_is_eased_by_the_machine_only_with_the_automatic_depth(auto):
    cycle = _stalling_cycle(auto)
    eased = cycle.auto_depth.on_stall(0.44, 0.3) if auto else None
    if eased is not None:
        cycle._auto_changed(eased, True)
    if not auto:
        assert cycle.regenerated == [] and cycle.depth_m is None and not cycle.events
        return
    assert cycle.regenerated == [pytest.approx(0.308)] and cycle.depth_m == pytest.approx(0.308)
    (event,) = cycle.events
    assert event["event"] == "depth_changed" and event["why"] == "stalled" and event["regenerated"] is True
    assert (event["old_m"], event["speed"]) == (0.44, 0.3)


def test_a_pass_done_fast_and_half_full_deepens_the_next_passes_and_says_so():
    cycle = _stalling_cycle(True)
    cycle.clock.pass_begins()
    cycle.clock.run(5.0, 0.96, "", "excavate")
    cycle.records.record_sweep = lambda: SimpleNamespace(volume_m3=0.3, cells=())
    cycle.site.remaining_m3 = lambda: 1.0
    cycle._finish_pass(10.0)
    change = [e for e in cycle.events if e["event"] == "depth_changed"]
    fill = 0.3 * 1.25 / GEOMETRY.bucket_capacity_m3
    assert len(change) == 1 and change[0]["why"] == "fast" and change[0]["fill"] == pytest.approx(fill)
    assert cycle.depth_m == pytest.approx(min(0.44 * 0.9 / fill, cycle.auto_depth.deepest_m))
    assert change[0]["regenerated"] is False and not cycle.regenerated  # for the next passes


@pytest.mark.parametrize("auto, mode", [(False, "trench"), (True, "floor")])
def test_with_the_automatic_depth_off_or_on_a_shaping_pass_a_pass_changes_no_depth(auto, mode):
    """A shaping pass follows the design, not a depth: the rule does not judge it."""
    cycle = _stalling_cycle(auto, mode=mode)
    cycle.clock.pass_begins()
    cycle.clock.run(5.0, 0.4, "tip", "excavate")  # a slow pass
    cycle.records.record_sweep = lambda: SimpleNamespace(volume_m3=0.1, cells=())
    cycle.site.remaining_m3 = lambda: 1.0
    cycle._finish_pass(10.0)
    assert cycle.depth_m is None and not [e for e in cycle.events if e["event"] == "depth_changed"]
    assert math.isinf(AutoDepth.for_job(cycle.job, GEOMETRY).ceiling_m)


@pytest.mark.parametrize("auto_depth, sent", [(None, ("set_depth", {"depth_m": pytest.approx(0.308)})),
                                              ({"min_m": 0.05, "max_m": 3.0, "changes": 1}, ("end_pass", {}))])
def test_the_zenoh_scripted_operator_leaves_a_stall_to_the_machine_s_automatic_depth(auto_depth, sent):
    """JobClient on a pass still stalled in excavate: it eases the depth itself only when the
    machine has no automatic depth; with one, the machine could not ease it: it ends the pass."""
    from daemon.operator.job_client import JobClient

    script = JobClient(SimpleNamespace(), JobRequest("trench", 1.0, 2.0), None)
    view = {"t_s": 5.0, "stalled": True, "phase": "excavate", "stalls": 1, "current_depth_m": 0.44, "auto_depth": auto_depth}
    script.latest = {"cycle": view}
    commands = []
    script._command = lambda verb, **args: commands.append((verb, args)) or {}
    script._stalled({"kind": "stalled", "t_s": 5.0})
    assert commands == [sent]
