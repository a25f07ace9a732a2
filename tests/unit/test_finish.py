"""The finishing after the excavation over the operator's verb: `finish` through the
interface's schema, refused before the job's excavation is done, asked without `confirm` (the
places and the first pass, nothing changed) and confirmed (the passes begin); the finishing's
search for its passes on a floor with a heap of spill."""

from __future__ import annotations

import json
from types import SimpleNamespace  # a machine state: what the cycle reads of it

import numpy as np
import pytest

from daemon.cycle.cycle import WorkCycle
from daemon.cycle.finish import FINISH_TRIED_M
from daemon.cycle.job import JobRequest
from daemon.cycle.phases import Phase
from daemon.cycle.site import SiteModel
from daemon.operator import schema, work
from daemon.operator.schema import CommandError, Limits
from daemon.shared.geometry import kinematics as kin
from daemon.shared.geometry.truck import TruckSpec
from daemon.shared.product_model.terrain import TerrainGrid
from daemon.shared.product_model.tin import grid_tin
from daemon.shared.settings import load_file
from daemon.planning.traveling import standby_pose

LIMITS = Limits(max_reach_m=9.88, boom_foot_forward_m=0.15, boom_foot_height_m=1.9, max_depth_m=7.06)
GROUND_M, FLOOR_M = 10.0, 9.5
HEAP = (slice(80, 86), slice(45, 56))  # X 6.0-6.6 m, Y 4.5-5.6 m: spill on the finished floor
HEAP_M = 0.12


def _site() -> SiteModel:
    """Ground at 10 m where the machine stands, a floor dug to its design at 9.5 m from X 2 m
    (and half a metre short of it), but for a heap of spill 12 cm high on it."""
    terrain = TerrainGrid(-2.0, 0.0, 0.1, np.full((120, 100), GROUND_M))
    terrain.h_m[35:, :] = FLOOR_M + 0.005  # the excavation's passes left it within half a centimetre
    terrain.h_m[HEAP] = FLOOR_M + HEAP_M
    design = grid_tin(np.array([2.0, 10.0]), np.array([0.0, 10.0]), np.full((2, 2), FLOOR_M))
    return SiteModel(design, terrain, half_width_m=0.45)


def _done_cycle() -> WorkCycle:
    """A work cycle whose job's excavation is done: parked, the region along grid north from
    the machine at (0, 5), the truck set."""
    settings = load_file()
    g = settings.geometry
    cycle = WorkCycle(settings, _site())
    pose = standby_pose(g)
    q = kin.inverse(pose.x_m, pose.z_m, pose.phi_rad, g, settings.joints)
    joints = {name: SimpleNamespace(angle_rad=float(a), rate_rad_s=0.0) for name, a in zip(kin.FRONT_JOINTS, q)}
    joints["swing"] = SimpleNamespace(angle_rad=0.0, rate_rad_s=0.0)
    cycle.last_state = SimpleNamespace(pose=SimpleNamespace(x_m=0.0, y_m=5.0, h_m=GROUND_M, heading_rad=0.0), pitch_rad=0.0,
                                       roll_rad=0.0, tip_body=pose, joints=joints)
    cycle.t_last_s = 100.0
    cycle.loading.use(TruckSpec(x_m=0.0, y_m=-1.2, heading_rad=3.14159, ground_h_m=GROUND_M))
    cycle.job, cycle.dig_swing = JobRequest("trench", 6.0, 5.0, advance=True), 0.0
    cycle.site.set_region(0.0, 5.0, 0.0, cycle.starts.reach_m)
    cycle.phase = Phase.DONE
    return cycle


def finish(cycle: WorkCycle, payload: dict):
    """`finish` as the interface takes it: parsed by the schema, applied to the cycle."""
    req = schema.parse_request("finish", json.dumps({"v": 1, **payload}), LIMITS, operator_id="alice")
    return work.apply(cycle, "finish", work.cycle_input("finish", req.args))


def test_finish_takes_confirm_only_a_boolean():
    assert schema.parse_request("finish", '{"v": 1}', LIMITS, "alice").args == {"confirm": False}
    assert schema.parse_request("finish", '{"v": 1, "confirm": true}', LIMITS, "alice").args == {"confirm": True}
    for bad in ('{"v": 1, "confirm": 1}', '{"v": 1, "confirm": "yes"}', '{"v": 1, "now": true}'):
        with pytest.raises(CommandError) as err:
            schema.parse_request("finish", bad, LIMITS, "alice")
        assert err.value.code == schema.E_INVALID
    assert "finish" in work.CYCLE_VERBS and schema.REVISION >= 10


def test_finish_is_refused_before_the_job_s_excavation_is_done_and_nothing_changes():
    cycle = _done_cycle()
    for phase in (Phase.SELECT, Phase.EXCAVATE):
        cycle.phase = phase
        with pytest.raises(CommandError) as err:
            finish(cycle, {"confirm": True})
        assert err.value.code == schema.E_STATE and err.value.detail["cycle_code"] == "BAD_PHASE"
        assert not cycle.finishing and not cycle.started
    cycle.phase, cycle.parking = Phase.DONE, True  # the machine still on its way back over the dig
    with pytest.raises(CommandError) as err:
        finish(cycle, {"confirm": True})
    assert err.value.detail["cycle_code"] == "BAD_PHASE" and "parking" in err.value.message
    cycle.parking, cycle.job = False, None
    with pytest.raises(CommandError) as err:
        finish(cycle, {})
    assert err.value.detail["cycle_code"] == "NO_PATTERN"


def test_finish_asked_says_where_and_changes_nothing_and_confirmed_begins_the_passes():
    cycle = _done_cycle()
    before = cycle.site.terrain.h_m.copy()
    asked = finish(cycle, {})
    assert asked["confirmed"] is False and asked["first_pass"]["mode"] == "floor"
    # the heap, and only the heap, stands above the tolerance: the places are on it
    heap_x = (6.0 - 0.15 - 0.05, 6.6 - 0.15 + 0.05)  # body x of its cells (the boom foot 0.15 m ahead of the swing centre)
    assert asked["left_at"] and all(6.0 - 0.05 <= p["x_m"] <= 6.6 + 0.05 and p["excess_m"] == pytest.approx(HEAP_M, abs=0.006)
                                    for p in asked["left_at"])
    assert heap_x[0] <= asked["first_pass"]["start_body_x_m"] <= heap_x[1]
    assert asked["excess_m3"] == pytest.approx(((HEAP_M - 0.02) * 0.01 * 6 * 9), rel=0.2)  # the region's 9 columns of it
    assert cycle.phase is Phase.DONE and cycle.plan is None and not cycle.started and not cycle.finishing
    assert np.array_equal(cycle.site.terrain.h_m, before)
    assert not [e for e in cycle.events if e["event"] == "finishing_started"]
    done = finish(cycle, {"confirm": True})
    assert done["confirmed"] is True and done["first_pass"] == asked["first_pass"]
    assert cycle.finishing and cycle.started and cycle.phase is Phase.SELECT
    assert cycle.plan.mode == "floor" and cycle.status()["finishing"] is True
    started, = [e for e in cycle.events if e["event"] == "finishing_started"]
    assert started["mode"] == "floor" and started["left_at"] == asked["left_at"]
    # under way, it is not asked again
    with pytest.raises(CommandError) as err:
        finish(cycle, {"confirm": True})
    assert err.value.detail["cycle_code"] == "BAD_PHASE"


def test_a_heap_beside_the_boom_plane_is_finished_too():
    """Spill beside the plane, under the bucket's width but not under its middle: the
    finishing sees it across the region's width and plans its pass on it."""
    cycle = _done_cycle()
    cycle.site.terrain.h_m[HEAP] = FLOOR_M + 0.005
    cycle.site.terrain.h_m[80:86, 52:55] = FLOOR_M + HEAP_M  # Y 5.2-5.5 m: 0.2-0.5 m beside the plane at Y 5
    asked = finish(cycle, {})
    assert asked["first_pass"] is not None and asked["first_pass"]["mode"] == "floor", asked
    assert 6.0 - 0.15 - 0.05 <= asked["first_pass"]["start_body_x_m"] <= 6.6 - 0.15 + 0.05
    assert [round(p["y_m"], 1) for p in asked["left_at"]] == [5.0] * len(asked["left_at"])  # said on the dig line
    assert all(p["excess_m"] == pytest.approx(HEAP_M, abs=0.006) for p in asked["left_at"])


def test_nothing_to_finish_within_the_tolerance_and_a_start_that_cut_nothing_is_not_tried_again():
    cycle = _done_cycle()
    cycle.site.terrain.h_m[HEAP] = FLOOR_M + 0.015  # within the 2 cm tolerance
    nothing = finish(cycle, {"confirm": True})
    assert nothing["confirmed"] is False and nothing["first_pass"] is None and nothing["left_at"] == []
    assert nothing["reason"].startswith("finished: the terrain along the dig line is within 0.02 m")
    assert not cycle.finishing and not cycle.started and cycle.phase is Phase.DONE
    cycle.site.terrain.h_m[HEAP] = FLOOR_M + HEAP_M
    state, layer = cycle.last_state, 0.3
    found, _, _ = cycle.finisher.next_pass(state, cycle.job, None, 0.0, layer, [])
    x = found[2]
    again, refused, left = cycle.finisher.next_pass(state, cycle.job, None, 0.0, layer, [x])
    assert again is None or abs(again[2] - x) > FINISH_TRIED_M
    assert any("cut less than" in r for r in refused) and left


@pytest.mark.parametrize("confirmed", [True, False])
def test_the_zenoh_scripted_operator_confirms_the_finishing_once_the_excavation_s_work_has_ended(confirmed):
    """JobClient with the job file's finish: the excavation's job_done does not end the job;
    the work ending after it (the machine parked) is answered with finish and confirm; the
    job is done on the finishing's job_done, or at once when nothing was left to finish."""
    from daemon.operator.job_client import JobClient

    script = JobClient(SimpleNamespace(), JobRequest("trench", 1.0, 2.0, advance=True), None, finish=True)
    script.progress.state = "working"
    commands = []
    result = {"confirmed": confirmed, "reason": "finishing: shaping passes along the design" if confirmed else
              "finished: the terrain along the dig line is within 0.02 m of the design", "left_at": []}
    script._command = lambda verb, **args: commands.append((verb, args)) or {"result": result}
    script._on_event({"kind": "job_done", "t_s": 300.0, "reason": "the region reached the design"})
    assert not script.finished and commands == []
    script._on_event({"kind": "work_ended", "t_s": 304.0, "reason": "job done: the region reached the design"})
    assert commands == [("finish", {"confirm": True})]
    assert script.progress.t_excavated_s == 300.0 and script.progress.finishing[0]["finish"]["confirmed"] is confirmed
    if confirmed:
        assert not script.finished
        script._on_event({"kind": "job_done", "t_s": 350.0, "reason": "finished: within 0.02 m", "finishing": True})
    assert script.finished and script.progress.state == "done"
    assert script.progress.reason.startswith("the region reached the design; finishing: ")
    script._on_event({"kind": "work_ended", "t_s": 352.0, "reason": "job done"})  # the finishing's work ending
    assert script.progress.state == "done" and len(commands) == 1
