"""The work cycle's pure parts: phases and roles (seed Table 1), job validation, unloading
positions, the machine's site model, the plan clock and the PID's gains per motion."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from daemon.control.pid import JointPid
from daemon.cycle.clock import PlanClock
from daemon.cycle.cycle import WorkCycle
from daemon.cycle.job import JobError, JobRequest, load_job_file
from daemon.cycle.loading import TruckApproach
from daemon.cycle.machine import rotate_tilt
from daemon.cycle.phases import OPERATOR_DECISIONS, PHASE_NUMBERS, ROLES, Phase
from daemon.cycle.site import SiteModel
from daemon.shared.geometry.truck import TruckSpec
from daemon.shared.product_model.terrain import TerrainGrid
from daemon.shared.settings import CONFIG_DIR, load_file


def test_six_phases_numbered_as_the_seed_with_table_1_roles():
    assert sorted(PHASE_NUMBERS.values()) == [1, 2, 3, 4, 5, 6]
    assert set(ROLES) == set(PHASE_NUMBERS)
    man = {p for p, (m, _) in ROLES.items() if m}
    # Table 1: the operator decides in phases 1 (pattern, start point), 3 (depth) and 6 (speed)
    assert man == {Phase.SELECT, Phase.EXCAVATE, Phase.UNLOAD}
    assert all(ROLES[p][1] for p in PHASE_NUMBERS if p is not Phase.SELECT)
    assert OPERATOR_DECISIONS["select_pattern"] is Phase.SELECT
    assert OPERATOR_DECISIONS["set_depth"] is Phase.EXCAVATE
    assert Phase.DONE.number is None


@pytest.mark.parametrize("kwargs, code", [
    ({"mode": "loading"}, "BAD_MODE"),
    ({"mode": "sideways"}, "BAD_MODE"),
    ({"soil": "granite"}, "BAD_SOIL"),
    ({"depth_m": 5.0}, "OUT_OF_RANGE"),
    ({"depth_m": float("nan")}, "BAD_VALUE"),
    ({"x_m": float("inf")}, "BAD_VALUE"),
    ({"tip_angle_rad": 1.2}, "OUT_OF_RANGE"),  # beyond the planner's 10..50 deg (seed 3.8)
    ({"extent_m": 0.1}, "OUT_OF_RANGE"),
])
def test_a_bad_job_request_is_refused_with_a_stable_code(kwargs, code):
    args = {"mode": "trench", "x_m": 10.0, "y_m": 20.0, **kwargs}
    with pytest.raises(JobError) as err:
        JobRequest(**args)
    assert err.value.code == code


def test_unloading_points_spread_front_to_rear_by_load_count():
    truck = TruckSpec(x_m=100.0, y_m=200.0, heading_rad=math.radians(30.0), ground_h_m=25.0, length_m=5.0)
    points = [truck.unloading_point(k, 3) for k in range(6)]
    along = [(x - 100.0) * math.cos(math.radians(30.0)) + (y - 200.0) * math.sin(math.radians(30.0)) for x, y in points]
    assert along[:3] == pytest.approx([-1.5, 0.0, 1.5])
    assert along[3:] == pytest.approx(along[:3])  # the fourth load starts again at the front
    for x, y in points:  # on the bed's middle line
        assert -(x - 100.0) * math.sin(math.radians(30.0)) + (y - 200.0) * math.cos(math.radians(30.0)) == pytest.approx(0.0, abs=1e-9)
    assert truck.unloading_point(5, 1) == pytest.approx((100.0, 200.0))
    assert truck.top_h_m == pytest.approx(25.0 + 1.2 + 0.5)


def test_the_shipped_demo_job_file_loads():
    job = load_job_file(CONFIG_DIR / "demo-job.toml")
    assert job.job.mode in ("trench", "upward", "downward", "floor", "cut-slope", "embankment-slope")
    assert job.job.advance
    assert job.design_path.exists() and job.terrain_path.exists()


def _flat_site(cut_m: float = 0.5) -> SiteModel:
    """A level terrain 10 x 10 m over a design `cut_m` lower, everywhere."""
    terrain = TerrainGrid(0.0, 0.0, 0.1, np.full((100, 100), 10.0))
    design = SimpleNamespace(heights_at=lambda x, y: np.where((np.asarray(x) >= 0) & (np.asarray(x) <= 10), 10.0 - cut_m, np.nan)
                             + 0.0 * np.asarray(y))
    return SiteModel(design, terrain, half_width_m=0.5)


def test_site_model_counts_the_region_and_lowers_it_along_a_pass():
    site = _flat_site(0.5)
    region = site.set_region(0.0, 5.0, 0.0, 9.88)  # along grid north from (0, 5)
    assert region.s0_m == pytest.approx(0.0) and region.s1_m == pytest.approx(10.0, abs=0.1)
    before = site.remaining_m3()
    assert before == pytest.approx(10.0 * 1.0 * 0.5, rel=0.05)
    # a cutting edge 1 m wide dragged 2 m along the strip at the design's height
    xs = np.linspace(6.0, 4.0, 21)
    left = np.column_stack([xs, np.full_like(xs, 5.5), np.full_like(xs, 9.5)])
    right = np.column_stack([xs, np.full_like(xs, 4.5), np.full_like(xs, 9.5)])
    cut = site.record_pass(left, right)
    assert cut.volume_m3 == pytest.approx(2.0 * 1.0 * 0.5, rel=0.1)
    assert site.cut_m3 == pytest.approx(cut.volume_m3)
    assert site.remaining_m3() == pytest.approx(before - cut.volume_m3, rel=0.05)
    grade = site.grade()
    assert grade["overdig_m"] == pytest.approx(0.0, abs=1e-9)
    assert grade["max_m"] == pytest.approx(0.5)


def test_start_candidates_deepest_first_and_none_when_finished():
    site = _flat_site(0.5)
    site.terrain.h_m[70:, :] = 9.6  # far part nearly done: 0.1 m left
    frame = SimpleNamespace(to_site_array=lambda b: np.column_stack([b[:, 0], np.full(len(b), 5.0), b[:, 2]]))
    cands = site.start_candidates(frame, 0.05, 9.88)
    assert cands and cands[0][1] == pytest.approx(0.5)
    assert all(c[1] <= cands[0][1] + 1e-6 for c in cands)
    assert cands[0][0] == pytest.approx(max(c[0] for c in cands if c[1] > 0.45))  # farther first on a tie
    site.terrain.h_m[:, :] = 9.52
    assert site.start_candidates(frame, 0.05, 9.88) == []


def test_tilt_turns_with_the_swing():
    p, r = rotate_tilt(0.01, 0.0, math.pi / 2)
    assert (p, r) == pytest.approx((0.0, -0.01), abs=1e-12)
    assert rotate_tilt(0.01, 0.02, 0.0) == pytest.approx((0.01, 0.02))


def test_plan_clock_slows_with_the_tracking_error_and_stops():
    settings = load_file()
    clock = PlanClock(settings.cycle, settings.geometry)
    cfg = settings.cycle
    refs = {"swing": (0.0, 0.0)}
    assert clock.speed({"swing": 0.0}, None, refs, {}, None)[0] == 1.0
    half = 0.5 * (cfg.slow_error_rad + cfg.stop_error_rad)
    assert clock.speed({"swing": half}, None, refs, {}, None) == (pytest.approx(0.5), "swing")
    assert clock.speed({"swing": cfg.stop_error_rad + 0.01}, None, refs, {}, None)[0] == 0.0


def _tip(geometry, angles):
    from daemon.shared.geometry import kinematics as kin

    return kin.forward(angles["boom"], angles["arm"], angles["bucket"], geometry)


def test_in_free_air_the_plan_clock_waits_for_a_joint_behind_not_for_one_ahead():
    """A joint that overshot a reference the clock slowed is met by the reference when the
    clock goes on; waiting for it held the front still (the PID pulling back against the
    reference's rate) and the clock ran stop-and-go. In the pass a joint ahead still counts."""
    settings = load_file()
    clock, geometry = PlanClock(settings.cycle, settings.geometry), settings.geometry
    cfg = settings.cycle
    refs = {"boom": -0.2, "arm": -1.5, "bucket": -1.0, "swing": 0.0}
    references = {n: (a, 0.0) for n, a in refs.items()}
    ways = {"boom": 0.0, "arm": -0.4, "bucket": 0.0, "swing": 0.0}  # the arm reference is going down
    half = 0.5 * (cfg.slow_error_rad + cfg.stop_error_rad)
    ahead = dict(refs, arm=refs["arm"] - half)  # further down than its reference
    behind = dict(refs, arm=refs["arm"] + half)
    assert clock.speed(ahead, _tip(geometry, ahead), references, ways, "approach")[0] == 1.0
    speed, cause = clock.speed(behind, _tip(geometry, behind), references, ways, "approach")
    assert speed < 0.5 and cause in ("arm", "tip")  # the tip lags by the arm's error times its reach
    # no plan (a joint move, a swing): the whole error counts
    assert clock.speed(ahead, _tip(geometry, ahead), references, ways, None)[0] < 0.5
    for segment in ("cutting", "to_loading"):  # in the pass, and with the load on the way to the truck
        assert clock.speed(ahead, _tip(geometry, ahead), references, ways, segment)[0] < 0.5


def test_in_free_air_a_joint_s_own_error_counts_when_it_lags_whichever_way_its_reference_goes():
    """The joints' own errors, the tip aside: a joint behind its reference in the way the
    reference goes slows the clock, one ahead of it does not, for a reference going up and
    one going down alike. (It took the error's magnitude with the rate's sign: a joint whose
    reference went up counted ahead and behind, one whose reference went down never counted.)"""
    settings = load_file()
    clock, cfg = PlanClock(settings.cycle, settings.geometry), settings.cycle
    half = 0.5 * (cfg.slow_error_rad + cfg.stop_error_rad)
    references = {"swing": (0.3, 0.0)}
    for way in (0.4, -0.4):
        ahead, behind = 0.3 + math.copysign(half, way), 0.3 - math.copysign(half, way)
        assert clock.speed({"swing": ahead}, None, references, {"swing": way}, "approach") == (1.0, ""), way
        assert clock.speed({"swing": behind}, None, references, {"swing": way}, "approach") == (pytest.approx(0.5), "swing"), way


def test_in_free_air_the_tip_off_the_plan_s_path_slows_the_clock_whichever_way_it_is_ahead():
    from daemon.shared.geometry import kinematics as kin

    settings = load_file()
    clock, geometry = PlanClock(settings.cycle, settings.geometry), settings.geometry
    cfg = settings.cycle
    refs = {"boom": -0.2, "arm": -1.5, "bucket": -1.0, "swing": 0.0}
    references = {n: (a, 0.0) for n, a in refs.items()}
    ways = {"boom": 0.3, "arm": 0.0, "bucket": 0.0, "swing": 0.0}  # the boom rising: the tip goes up and round
    want = kin.forward(refs["boom"], refs["arm"], refs["bucket"], geometry)
    step = kin.forward(refs["boom"] + 1e-4, refs["arm"], refs["bucket"], geometry)
    tx, tz = step.x_m - want.x_m, step.z_m - want.z_m
    norm = math.hypot(tx, tz)
    tx, tz = tx / norm, tz / norm
    off = 0.5 * (cfg.slow_error_m + cfg.stop_error_m)
    joints_ok = dict(refs)  # the joints' own errors are not what is judged here

    def speed_at(dx, dz):  # the tip off the plan's tip by (dx, dz), on the way to the standby pose
        return clock.speed(joints_ok, SimpleNamespace(x_m=want.x_m + dx, z_m=want.z_m + dz), references, ways, "to_standby")

    assert speed_at(off * tx, off * tz)[0] == 1.0  # ahead along the path
    assert speed_at(-off * tx, -off * tz) == (pytest.approx(0.5, abs=1e-4), "tip")  # behind
    assert speed_at(-off * tz, off * tx) == (pytest.approx(0.5, abs=1e-4), "tip")  # beside the path


def test_a_plan_held_at_a_limit_gives_references_that_stand_still():
    """The approach may not go past its end before the swing has arrived: its clock stands
    there, and so must the references' rates (a rate fed forward at a reference that does not
    move drove the joints past it, and the error held the clock)."""
    cycle = WorkCycle(load_file(), _flat_site())
    segments = [("approach", 0.0, 1.0), ("cutting", 1.0, 3.0)]
    q, r = np.array([-0.2, -1.5, -1.0]), np.array([-0.1, -0.3, 0.2])
    plan = SimpleNamespace(duration_s=3.0, segments=lambda: segments, segment_at=lambda t: "approach" if t <= 1.0 else "cutting",
                           joints_and_rates_at=lambda t: (q, r), mode="trench", request=None)
    cycle.plan, cycle.phase = plan, Phase.TRAVEL
    cycle.swing.target, cycle.swing.gate_z, cycle.loading.sector = 0.5, None, None  # still swinging back
    cycle.swing.ref.reset(0.0)
    state = SimpleNamespace(tip_body=None, joints={"swing": SimpleNamespace(rate_rad_s=0.0, angle_rad=0.0)})
    measured = {"boom": -0.2, "arm": -1.5, "bucket": -1.0, "swing": 0.0}
    cycle.plan_t = 0.5
    cycle._advance(state, measured, 0.01, 1.0, 0.0)
    moving = cycle._output(state, measured, 1.0).references
    assert cycle.plan_t == pytest.approx(0.51)
    assert [moving[n][1] for n in ("boom", "arm", "bucket")] == pytest.approx(list(r))
    cycle.plan_t = 0.995
    cycle._advance(state, measured, 0.01, 1.0, 0.0)
    held = cycle._output(state, measured, 1.0).references
    assert cycle.plan_t == pytest.approx(1.0) and cycle.phase is Phase.TRAVEL  # at the approach's end, waiting
    assert [held[n][1] for n in ("boom", "arm", "bucket")] == [0.0, 0.0, 0.0]
    assert cycle.ref_ways["arm"] == 0.0  # and it is not going anywhere: its whole error counts


def test_operator_commands_wait_for_a_machine_state():
    cycle = WorkCycle(load_file(), _flat_site())
    with pytest.raises(JobError) as err:
        cycle.select_pattern(JobRequest("trench", 5.0, 5.0))
    assert err.value.code == "NO_STATE"
    with pytest.raises(JobError) as err:
        cycle.start()
    assert err.value.code == "NO_PATTERN"
    with pytest.raises(JobError):
        cycle.set_unload_speed(1.5)
    with pytest.raises(JobError):
        cycle.set_depth(-0.2)
    assert cycle.set_depth(0.4) == {"depth_m": 0.4, "regenerated": False}


def test_mode_gains_scale_the_pid():
    settings = load_file()
    joint = settings.joints.boom
    pid = JointPid(settings.control.pid.boom, joint, settings.valves)
    base = pid.step(0.02, 0.0, 0.0, 0.01)
    pid.reset()
    pid.scale(2.0, 1.0)
    doubled = pid.step(0.02, 0.0, 0.0, 0.01)
    db = settings.valves.deadband_pct
    # past the deadband compensation, the proportional part doubles
    assert (doubled - db) == pytest.approx(2.0 * (base - db), rel=0.05)


def test_anti_windup_holds_the_integral_when_saturated():
    settings = load_file()
    pid = JointPid(settings.control.pid.arm, settings.joints.arm, settings.valves)
    for _ in range(1000):  # 10 s with a large error: the output saturates
        out = pid.step(1.0, 0.0, 0.0, 0.01)
    assert out == pytest.approx(settings.valves.max_flow_pct)
    assert abs(pid.integral_pct) <= settings.control.pid.arm.integral_limit_pct + 1e-9
    # as soon as the error reverses, the output follows at once (no wound-up integral to undo)
    assert pid.step(-0.05, 0.0, 0.0, 0.01) < 0.0


@pytest.mark.parametrize("segment", ["scooping", "lift"])
def test_no_depth_change_once_the_pass_comes_up_out_of_its_cut(segment):
    cycle = WorkCycle(load_file(), _flat_site())
    cycle.set_depth(0.4)
    cycle.plan, cycle.phase = SimpleNamespace(segment_at=lambda t: segment), Phase.EXCAVATE
    with pytest.raises(JobError) as err:
        cycle.set_depth(0.3)
    assert err.value.code == "BAD_PHASE" and "end_pass" in str(err.value)
    assert cycle.depth_m == 0.4  # refused: nothing changed


def test_a_jobs_extent_keeps_its_region_and_its_next_starts_to_that_stretch_of_the_line():
    site = _flat_site(0.5)
    region = site.use_region(site.region_from(0.0, 5.0, 0.0, 9.88, (5.0, 7.0)))  # extent_m 2, centred 6 m out
    assert region.s0_m == pytest.approx(5.0) and region.s1_m == pytest.approx(7.0, abs=0.06)
    assert site.remaining_m3() == pytest.approx(2.0 * 1.0 * 0.5, rel=0.1)
    frame = SimpleNamespace(to_site_array=lambda b: np.column_stack([b[:, 0], np.full(len(b), 5.0), b[:, 2]]))
    cands = site.start_candidates(frame, 0.05, 9.88)
    assert cands and all(4.95 <= x <= 7.05 for x, _ in cands)
    site.terrain.h_m[45:75, :] = 9.52  # the stretch down to the design; the rest of the line is not
    assert site.start_candidates(frame, 0.05, 9.88) == []
    site.region = None
    assert site.start_candidates(frame, 0.05, 9.88)  # the whole line has soil left


def test_start_candidates_take_the_region_down_a_layer_at_a_time_from_the_far_side():
    site = _flat_site(0.5)
    site.terrain.h_m[70:, :] -= 0.3  # the far part one shallow pass down already
    frame = SimpleNamespace(to_site_array=lambda b: np.column_stack([b[:, 0], np.full(len(b), 5.0), b[:, 2]]))
    deepest = site.start_candidates(frame, 0.05, 9.88)
    assert deepest[0][1] == pytest.approx(0.5)  # no layer: the highest soil first, wherever it is
    layered = site.start_candidates(frame, 0.05, 9.88, layer_m=0.4)
    assert layered[0][0] == pytest.approx(max(c[0] for c in layered))  # within a layer: the far side first
    assert layered[0][1] == pytest.approx(0.2)
    assert site.start_candidates(frame, 0.05, 9.88, layer_m=0.1)[0][1] > 0.4  # more than a layer apart: the higher soil


def test_over_dig_is_measured_normal_to_the_design():
    from daemon.cycle.site import depth_below

    wall = SimpleNamespace(heights_at=lambda x, y: 4.0 * np.asarray(x) + 0.0 * np.asarray(y))  # a 1:0.25 wall
    assert depth_below(wall, 0.0, 0.0, -1.0, 1.0) == pytest.approx(1.0 / math.sqrt(17.0), abs=0.01)
    floor = SimpleNamespace(heights_at=lambda x, y: 0.0 * np.asarray(x) + 0.0 * np.asarray(y))
    assert depth_below(floor, 0.0, 0.0, -0.03, 0.03) == pytest.approx(0.03)
    assert depth_below(floor, 0.0, 0.0, 0.1, 0.0) == 0.0


def test_below_the_truck_sides_the_swing_stops_at_the_edge_of_the_truck_sector():
    approach = TruckApproach(load_file(), _flat_site())
    approach.swing, approach.sector = 1.5, (-0.3, 0.2)
    assert approach.fence(0.0) == pytest.approx(1.2)  # coming from below: the low edge
    assert approach.fence(2.5) == pytest.approx(1.7)  # from above: the high edge
    assert approach.fence(1.4) is None  # already over the truck: it waits where it is
    approach.sector = None
    assert approach.fence(0.0) is None


def test_the_contour_error_is_the_distance_to_the_planned_path_not_the_lag_along_it():
    from daemon.cycle.records import path_distance_m

    path = SimpleNamespace(x_m=np.linspace(6.0, 4.0, 201), z_m=np.full(201, -2.0))  # a level pull
    assert path_distance_m(path, 100, 5.5, -2.0) == pytest.approx(0.0)  # on the path, 0.5 m behind the clock
    assert path_distance_m(path, 100, 5.0, -1.97) == pytest.approx(0.03)  # 3 cm above it
    assert path_distance_m(path, 0, 3.0, -2.0, window=20) == pytest.approx(2.8)  # only the window near the clock counts


def test_a_swing_that_coasts_past_the_truck_fence_keeps_its_ramp_held_to_it():
    from daemon.cycle.swing import SWING_LEAD_SHARE, SwingMotion

    settings = load_file()
    approach = TruckApproach(settings, _flat_site())
    approach.swing, approach.sector = 1.5, (-0.3, 0.2)
    swing = SwingMotion(settings)
    swing.target, swing.gate_z = 1.5, 10.0  # gate shut: the bucket is below the truck's sides
    swing.ref.reset(1.2)  # the ramp stopped at the fence ...
    state = SimpleNamespace(tip_body=SimpleNamespace(z_m=0.0), joints={"swing": SimpleNamespace(rate_rad_s=0.8)})
    swing.step(state, 1.45, 0.01, None, approach.fence)  # ... and the swing coasted into the sector
    lead = SWING_LEAD_SHARE * settings.cycle.stop_error_rad
    assert abs(swing.ref.angle_rad - 1.45) <= lead + 1e-9  # not left 0.25 rad behind (TRACKING_ERROR)


def test_a_swing_held_fast_low_down_backs_out_the_way_it_came_and_goes_round_above_the_truck():
    from daemon.cycle.swing import SwingMotion

    settings = load_file()
    approach = TruckApproach(settings, _flat_site())
    approach.swing, approach.sector = 1.5, (-0.3, 0.2)
    dig_swing = 0.0
    swing = SwingMotion(settings)
    swing.target, swing.gate_z = 1.5, 2.0  # the truck's sides 2 m up (body z)
    swing.backing_off = True  # the stall branch of `WorkCycle.step` set it: held fast at 0.8 rad
    swing.ref.reset(0.8)
    low = SimpleNamespace(tip_body=SimpleNamespace(z_m=-1.0), joints={"swing": SimpleNamespace(rate_rad_s=0.0)})
    for _ in range(50):
        swing.step(low, swing.ref.angle_rad, 0.01, dig_swing, approach.fence)
    assert swing.ref.angle_rad < 0.8 - 0.01 and swing.backing_off  # back toward the dig azimuth
    back = swing.ref.angle_rad
    high = SimpleNamespace(tip_body=SimpleNamespace(z_m=2.5), joints={"swing": SimpleNamespace(rate_rad_s=0.0)})
    for _ in range(200):
        swing.step(high, swing.ref.angle_rad, 0.01, dig_swing, approach.fence)
    assert not swing.backing_off and swing.gate_z is None
    assert swing.ref.angle_rad > back + 0.3  # above the sides: round to the truck


def test_over_the_truck_the_way_back_goes_on_only_while_the_bucket_stays_above_its_sides():
    from daemon.shared.geometry import kinematics as kin

    approach = TruckApproach(load_file(), _flat_site())
    n = 31
    path = SimpleNamespace(x_m=np.full(n, 6.0), z_m=np.linspace(3.0, 0.0, n), phi_rad=np.full(n, -1.2))
    plan = SimpleNamespace(path=path, t_s=np.linspace(0.0, 3.0, n), duration_s=3.0)
    approach.top_z = 1.5
    until = approach.above_until(plan)
    _, oz = kin.bucket_outline_array(path.x_m, path.z_m, path.phi_rad, approach.geometry)
    bottom = oz.min(axis=1)
    i = int(np.searchsorted(plan.t_s, until))
    assert 0.0 < until < 3.0
    assert bottom[i] >= 1.5 and bottom[i + 1] < 1.5  # up to the last sample above the sides
    path.z_m = np.linspace(6.0, 5.0, n)  # a way back that stays high: no limit
    assert approach.above_until(SimpleNamespace(path=path, t_s=plan.t_s, duration_s=3.0)) == 3.0
    approach.top_z = None  # no truck height known: nothing moves over the truck
    assert approach.above_until(plan) == 0.0


def test_the_dump_begins_once_the_bucket_is_over_the_bed_while_the_swing_still_brakes_into_place():
    truck = TruckSpec(x_m=100.0, y_m=50.0, heading_rad=0.3, ground_h_m=10.0)
    assert truck.inside_bed(*truck.to_site(2.0, 0.5), margin_m=0.5)
    assert not truck.inside_bed(*truck.to_site(2.3, 0.0), margin_m=0.5)  # within the margin of the rear board
    assert not truck.inside_bed(*truck.to_site(0.0, -0.7), margin_m=0.5)
    assert truck.to_bed(*truck.to_site(-1.2, 0.4)) == pytest.approx((-1.2, 0.4))

    def at_dump_pose(over_bed: bool, swing_now: float):
        cycle = WorkCycle(load_file(), _flat_site())
        cycle.loading.truck = truck
        segments = [("to_loading", 0.0, 1.0), ("dumping", 1.0, 3.0), ("to_standby", 3.0, 5.0)]
        cycle.plan = SimpleNamespace(duration_s=5.0, segments=lambda: segments, segment_at=lambda t: "dumping")
        cycle.phase, cycle.plan_t = Phase.SWING_TO_TRUCK, 1.0  # the bucket is at the dump pose
        cycle.swing.target, cycle.swing.gate_z, cycle.loading.sector = 1.5, None, None
        cycle.swing.ref.reset(swing_now)
        cycle.loading.over_bed = lambda state: over_bed
        state = SimpleNamespace(tip_body=SimpleNamespace(z_m=2.0), joints={"swing": SimpleNamespace(rate_rad_s=0.4, angle_rad=swing_now)})
        cycle._advance(state, {"swing": swing_now}, 0.01, 1.0, 0.0)
        return cycle

    early = at_dump_pose(True, 1.3)
    assert early.phase is Phase.UNLOAD and early.swing.target == 1.5  # dumping; the swing goes on to its place
    assert [e["phase"] for e in early.events if e["event"] == "phase"] == ["to_unload", "unload"]
    assert at_dump_pose(False, 1.3).phase is Phase.SWING_TO_TRUCK  # not over the bed yet: no dump
    assert at_dump_pose(False, 1.5).phase is Phase.UNLOAD  # arrived: the dump begins as it did


def test_a_job_that_can_plan_no_further_pass_says_where_the_soil_left_lies():
    """The operator chooses the next pattern and start point (Table 1): when no pass along the
    design can be planned from here, the job's end says where the soil above the design is."""
    from daemon.cycle.start import search_next_pass, why_no_pass
    from daemon.shared.geometry import frames
    from daemon.planning import PlanningError

    settings = load_file()
    site = _flat_site(0.5)
    site.terrain.h_m[:, :] = 9.5 + 0.01  # done, but for one deep patch
    site.terrain.h_m[60:64, 40:60] = 10.0  # 0.5 m above the design at X 6.0-6.4 m
    cycle = WorkCycle(settings, site)
    machine = frames.MachinePose(0.0, 5.0, 10.0, 0.0, 0.0, 0.0, 0.0)
    frame = frames.BodyFrame(machine, settings.geometry)  # the dig line along grid north from (0, 5)

    def refuse(x):
        raise PlanningError("the design rises across the pull")

    candidates = site.start_candidates(frame, settings.cycle.min_cut_m, cycle.starts.reach_m, layer_m=0.3)  # a pass 0.3 m deep
    found, refused, left_at = search_next_pass(frame, candidates, refuse)
    assert found is None
    assert left_at, refused
    deepest = max(left_at, key=lambda c: c["excess_m"])
    assert deepest["excess_m"] == pytest.approx(0.5, abs=0.005)
    assert 6.0 - 0.15 <= deepest["x_m"] <= 6.4 + 0.15 and deepest["y_m"] == pytest.approx(5.0, abs=0.01)
    why = why_no_pass(refused, left_at, cycle.remaining_m3, settings.cycle.min_cut_m)
    assert why.startswith("no further pass can be planned from here") and "the design rises across the pull" in why
    assert f"X={deepest['x_m']:.2f} Y={deepest['y_m']:.2f}" in why
    cycle._end_job(1.0, why, left_at)
    done = [e for e in cycle.events if e["event"] == "job_done"]
    assert done and done[-1]["left_at"] == left_at


def _swing_ground_case(mound_from_rad: float = 0.45, mound_to_rad: float = 0.7):
    """A level site with a mound 1.5 m high between two swing angles of the machine (at the
    origin, facing grid north), the machine's `SwingGround`, and a state with the bucket tip
    `tip` (body frame) and the swing at `swing`."""
    from daemon.cycle.arc import SwingGround
    from daemon.shared.product_model.tin import grid_tin

    settings = load_file()
    terrain = TerrainGrid.covering((-12.0, 12.0, -12.0, 12.0), 0.1, fill_m=0.0)
    xx, yy = np.meshgrid(terrain.x_centres(), terrain.y_centres(), indexing="ij")
    azimuth = np.arctan2(yy, xx)  # azimuth = heading - swing: the swing angle is -azimuth
    terrain.h_m[:] = np.where((-azimuth > mound_from_rad) & (-azimuth < mound_to_rad) & (np.hypot(xx, yy) > 2.0), 1.5, 0.0)
    design = grid_tin(np.array([-12.0, 12.0]), np.array([-12.0, 12.0]), np.full((2, 2), -3.0))
    arc = SwingGround(settings, SiteModel(design, terrain))

    def state(tip, swing):
        return SimpleNamespace(pose=SimpleNamespace(x_m=0.0, y_m=0.0, h_m=0.0, heading_rad=0.0), pitch_rad=0.0, roll_rad=0.0,
                               tip_body=tip, joints={"swing": SimpleNamespace(angle_rad=swing, rate_rad_s=0.0)})

    return settings, arc, state


def test_the_swing_stops_short_of_a_mound_with_the_bucket_low_and_goes_over_it_lifted():
    """`SwingGround.fence`: the bucket low over the ground stops short of a mound on the
    swing's way (its outline kept half `cycle.clearance_m` from it); lifted above the mound it
    goes all the way; within the arrival tolerance of its target it is never fenced."""
    from daemon.shared.geometry.kinematics import CARRY_PHI_RAD, Pose

    settings, arc, state = _swing_ground_case()
    g = settings.geometry
    ground_z = -g.boom_foot_height_m  # the ground in the body frame
    low = Pose(5.5, ground_z + 1.0, CARRY_PHI_RAD)  # its outline 0.2-1.0 m above the ground
    arc.use(arc.make(state(low, 0.0), 0.0, 1.2, None), 1.2, None)
    stop = arc.fence(low, 0.0)
    # short of the mound's edge (0.45 rad) by at least the bucket's half width at its outline's
    # far end (about 0.07 rad): its side plate stays off the mound
    half_width_rad = 0.5 * g.bucket_width_m / (6.9 + g.boom_foot_forward_m)
    assert stop is not None and 0.2 < stop <= 0.45 - half_width_rad, stop
    high = Pose(5.5, ground_z + 1.5 + 1.2, CARRY_PHI_RAD)
    arc.use(arc.make(state(high, 0.0), 0.0, 1.2, None), 1.2, None)
    assert arc.fence(high, 0.0) is None
    arc.use(arc.make(state(low, 1.19), 1.19, 1.2, None), 1.2, None)
    assert arc.fence(low, 1.19) is None  # at the target already: the dig's own plane


def test_the_plan_goes_down_only_as_far_as_the_ground_still_to_come_under_the_swing_allows():
    """`SwingGround.plan_until`: a plan that goes straight down at x = 5.5 m while the swing
    still has a mound to cross is held where the bucket keeps the margin above the mound; once
    the swing is past the mound, on toward the ground at the target."""
    from daemon.shared.geometry.kinematics import CARRY_PHI_RAD, Pose

    settings, arc, state = _swing_ground_case()
    g = settings.geometry
    ground_z = -g.boom_foot_height_m
    z = np.linspace(ground_z + 3.5, ground_z + 0.3, 321)
    t = np.linspace(0.0, 4.0, z.size)
    path = SimpleNamespace(x_m=np.full(z.size, 5.5), z_m=z, phi_rad=np.full(z.size, CARRY_PHI_RAD))
    plan = SimpleNamespace(path=path, t_s=t, duration_s=4.0, index_at=lambda ts: int(np.searchsorted(t, ts, side="right") - 1))
    top = Pose(5.5, z[0], CARRY_PHI_RAD)
    arc.use(arc.make(state(top, 0.0), 0.0, 1.2, plan), 1.2, plan)
    held = arc.plan_until(plan, 0.0, 0.0, 4.0)
    i = plan.index_at(held)
    from daemon.shared.geometry.kinematics import bucket_outline_array

    _, oz = bucket_outline_array(path.x_m[i:i + 1], path.z_m[i:i + 1], path.phi_rad[i:i + 1], g)
    assert 0.0 < held < 4.0
    assert oz.min() >= ground_z + 1.5 + arc.margin_m - 0.01  # above the mound by the margin
    assert oz.min() < ground_z + 1.5 + arc.margin_m + 0.05  # and no higher than it needs
    # past the mound: on down to the ground's margin at the target
    assert arc.plan_until(plan, held, 0.9, 4.0) > held + 1.0


def test_the_c_build_and_numpy_fence_the_swing_and_hold_the_plan_alike():
    """`SwingGround.fence` and `plan_until` (every tick of a travel and a swing) run in C where
    it was built and in numpy otherwise: over a rough site with a hole without data, mounds
    and tables reaching beyond the grid, bucket attitudes low and high, in and out of the
    table's x, and swings from everywhere on the way, the same stops and holds, exactly, and
    both fence and hold somewhere and not everywhere."""
    from daemon.cycle import arc as arc_mod
    from daemon.shared.geometry.kinematics import Pose

    if arc_mod._native is None:
        pytest.skip("the C build is absent (no C compiler at install): the swing's ground is read in numpy")
    settings, arc, state = _swing_ground_case()
    rng = np.random.default_rng(5)
    t = arc.site.terrain
    t.h_m[:] += rng.normal(0.0, 0.2, t.h_m.shape)
    t.h_m[150:170, 60:90] = np.nan
    arc.site.revision += 1
    g = settings.geometry
    ground_z = -g.boom_foot_height_m
    numpy_ = arc_mod.SwingGround(settings, arc.site)
    numpy_.use_native = False
    seen = {"fenced": 0, "clear": 0, "held": 0, "free": 0}
    for _ in range(60):
        start, target = rng.uniform(-1.0, 1.0), rng.uniform(-2.5, 2.5)
        tip = Pose(rng.uniform(3.0, 9.0), ground_z + rng.uniform(-0.5, 3.0), rng.uniform(-3.0, 0.5))
        n = 80
        z = np.linspace(tip.z_m, ground_z + rng.uniform(-1.0, 1.0), n)
        x = np.linspace(tip.x_m, rng.uniform(2.0, 10.0), n)
        ts = np.linspace(0.0, 3.0, n)
        path = SimpleNamespace(x_m=x, z_m=z, phi_rad=np.linspace(tip.phi_rad, rng.uniform(-3.0, 0.5), n))
        plan = SimpleNamespace(path=path, t_s=ts, duration_s=3.0, index_at=lambda v, ts=ts: int(np.searchsorted(ts, v, side="right") - 1))
        table = arc.make(state(tip, start), start, target, plan)
        for sg in (arc, numpy_):
            sg.use(table, target, plan)
        for swing in np.linspace(start, start + math.remainder(target - start, 2 * math.pi), 7):
            stop = arc.fence(tip, swing)
            assert stop == numpy_.fence(tip, swing)
            seen["clear" if stop is None else "fenced"] += 1
            for plan_t in (0.0, 1.3):
                held = arc.plan_until(plan, plan_t, swing, 3.0)
                assert held == numpy_.plan_until(plan, plan_t, swing, 3.0)
                seen["free" if held == 3.0 else "held"] += 1
    assert min(seen.values()) > 20, seen


def test_an_approach_that_starts_low_rises_first_above_the_ground_along_the_swing():
    """`SwingGround.envelope` and `plan_pass(rise_over=...)`: the bucket low at 0.0 rad with a
    mound on the swing's way to the dig at 1.2 rad; the approach planned in the dig's plane
    (level ground there) rises straight up first, above the mound by the clearance, so that
    the swing's fence lets the swing go at once. Planned without it, the approach would stay
    low in the dig's plane and the fence would hold the swing there: a deadlock."""
    from daemon.planning import plan_pass
    from daemon.shared.geometry.kinematics import CARRY_PHI_RAD, Pose
    from daemon.shared.geometry.profile import Polyline

    settings, arc, state = _swing_ground_case()
    g = settings.geometry
    ground_z = -g.boom_foot_height_m
    low = Pose(5.5, ground_z + 0.8, CARRY_PHI_RAD)
    envelope = arc.envelope(state(low, 0.0), 0.0, 1.2)
    assert envelope is not None and envelope.z_at(5.5) == pytest.approx(ground_z + 1.5)
    level = Polyline.flat(ground_z)
    plain = plan_pass("upward", 7.0, 0.3, None, level, None, settings, from_pose=low, clearance_m=settings.cycle.clearance_m)
    risen = plan_pass("upward", 7.0, 0.3, None, level, None, settings, from_pose=low, clearance_m=settings.cycle.clearance_m,
                      rise_over=envelope)

    def top_of_first_rise(plan):  # where the path first leaves x = 5.5 m
        p = plan.path
        i = int(np.flatnonzero(np.abs(p.x_m - 5.5) > 1e-6)[0])
        return Pose(float(p.x_m[i - 1]), float(p.z_m[i - 1]), float(p.phi_rad[i - 1]))

    top = top_of_first_rise(risen)
    from daemon.shared.geometry.kinematics import bucket_outline_array

    _, oz = bucket_outline_array([top.x_m], [top.z_m], [top.phi_rad], g)
    assert oz.min() >= ground_z + 1.5 + settings.cycle.clearance_m - 1e-6  # the whole bucket above the mound
    arc.use(arc.make(state(top, 0.0), 0.0, 1.2, risen), 1.2, risen)
    assert arc.fence(top, 0.0) is None  # the swing may go at once
    plain_top = top_of_first_rise(plain) if abs(plain.path.x_m[1] - 5.5) < 1e-6 else low
    arc.use(arc.make(state(plain_top, 0.0), 0.0, 1.2, plain), 1.2, plain)
    assert plain.path.z_m.max() < ground_z + 1.5 and arc.fence(plain_top, 0.0) is not None


def test_the_c_build_reads_the_swing_s_ground_as_numpy_interp_does_on_its_nodes_and_holes():
    """`_native.arc_plan_until` reads a row of the swing's ground as `numpy.interp` does
    (SwingGround.plan_until's numpy twin), hand-made cases the random test seldom meets: an
    outline point exactly on a node next to a cell without ground (-inf: numpy gives the
    node's value, not -inf * 0), between two cells without ground, beyond the row, and on the
    last node."""
    from daemon.cycle import arc as arc_mod

    native = arc_mod._native
    if native is None:
        pytest.skip("the C build is absent (no C compiler at install): the swing's ground is read in numpy")
    xs = np.array([0.0, 0.5, 1.0, 1.5])
    row = np.array([0.0, 5.0, -np.inf, -np.inf])
    for ox, oz in (([[0.2], [0.5]], [[3.0], [5.2]]),  # on the node at 0.5 beside -inf: held at sample 1
                   ([[0.2], [1.2]], [[3.0], [0.1]]),  # between two holes: nothing under it
                   ([[0.2], [2.0]], [[3.0], [0.1]]),  # beyond the row
                   ([[0.2], [1.5]], [[3.0], [0.1]]),  # on the last node, a hole
                   ([[0.2, 0.5], [0.0, 0.25]], [[3.0, 6.0], [0.2, 2.4]])):  # two points an outline
        ox, oz = np.array(ox), np.array(oz)
        c = (oz - np.interp(ox.ravel(), xs, row, left=-np.inf, right=-np.inf).reshape(ox.shape)).min(axis=1)
        need = min(0.25, float(c[0])) - arc_mod.NEARER_M
        low = np.flatnonzero(c < need)
        expected = int(low[0]) if len(low) else -1
        assert native.arc_plan_until(row, xs, ox, oz, ox.shape[0], ox.shape[1], 0.25, arc_mod.NEARER_M) == expected, (ox, oz)
    assert native.arc_plan_until(row, xs, np.array([[0.2], [0.5]]), np.array([[3.0], [5.2]]), 2, 1, 0.25, arc_mod.NEARER_M) == 1
