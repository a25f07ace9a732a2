"""A re-survey during a job, in lockstep on the example site: after the first pass the ground
changes (a heap of soil at the pass's start, in the simulator's ground only), the simulator is
surveyed (a LAS point cloud of its true ground), the survey is loaded with the operator's verb,
and the next pass plans on it: it starts elsewhere than the same job's next pass without the
survey, and the as-built record names the survey each pass was measured against."""

from __future__ import annotations

import hashlib
import json
import math

import pytest

from daemon.cycle.phases import Phase
from daemon.lockstep import run_job_lockstep
from daemon.operator import schema, work
from daemon.shared.product_model.asbuilt import AsBuiltStore
from daemon.shared.settings import CONFIG_DIR, load_file
from sim import settings as sim_config
from sim.survey import survey_of

JOB = CONFIG_DIR / "demo-job.toml"
HEAP_M3 = 0.4
SURVEY_NAME = "drone after cycle 1"


class ReSurvey:
    """An `on_step`: once the first cycle dumps, a heap at its pass's start in the simulator's
    ground and a survey of that ground; with `load`, the survey sent as `load_survey`'s payload
    through the interface's schema and applied to the cycle as the tick applies a job verb.
    Keeps each cycle's pass as planned when it sets out (start body x, first tip height)."""

    def __init__(self, settings, path, load: bool):
        self.settings, self.path, self.load = settings, path, load
        self.at: tuple[float, float, float] | None = None
        self.replies: list = []
        self.taken_with: tuple | None = None  # the plan asked, the swing's table and the phase when it was taken in
        self.starts: dict[int, tuple[float, float]] = {}

    def __call__(self, t_s: float, controller, sim) -> None:
        cycle = controller.cycle
        if cycle.phase is Phase.TRAVEL and cycle.plan is not None and cycle.cycle_index not in self.starts:
            self.starts[cycle.cycle_index] = (cycle.plan_start_x_m, float(cycle.plan.path.z_m[0]))
        if self.at is not None or cycle.phase is not Phase.UNLOAD:
            return
        pose = sim.machine_pose()
        azimuth = pose.heading_rad - cycle.dig_swing
        ahead = cycle.plan_start_x_m + self.settings.geometry.boom_foot_forward_m
        x, y = pose.x_m + ahead * math.cos(azimuth), pose.y_m + ahead * math.sin(azimuth)
        sim.plant.terrain.deposit(x, y, HEAP_M3, radius_m=0.5)
        survey_of(sim, self.path)
        self.at = (t_s, x, y)
        if self.load:
            payload = json.dumps({"v": 1, "file": self.path.name, "name": SURVEY_NAME})
            request = schema.parse_request("load_survey", payload, schema.Limits.from_settings(self.settings), "alice")
            value = work.cycle_input("load_survey", request.args, self.path.parent)
            def taken(result, error, cycle=cycle):  # in the tick that takes it in: what was under way then
                self.replies.append((result, error))
                self.taken_with = (cycle.asker.asked, cycle.arc.table, cycle.phase.value)

            assert work.apply(cycle, "load_survey", value, on_reply=taken) is work.PLANNING


def _run(tmp_path, load: bool):
    settings = load_file()
    sim = sim_config.load_file(None, sim_config.EXAMPLE_SITE_OVERRIDES)
    hook = ReSurvey(settings, tmp_path / "survey.las", load)
    store = tmp_path / "asbuilt.sqlite"
    run = run_job_lockstep(settings, sim, JOB, duration_s=24.0, asbuilt=store, on_step=hook)
    return run, hook, store


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    return _run(tmp_path_factory.mktemp("without"), False), _run(tmp_path_factory.mktemp("with"), True)


def test_the_next_pass_plans_on_the_survey(runs):
    (_, without, _), (run, hook, _) = runs
    assert hook.at is not None and hook.at == without.at  # the same job, the same heap, at the same moment
    (result, error), = hook.replies
    assert error is None and result["name"] == SURVEY_NAME and result["format"] == "point cloud"
    assert result["cells"] == run.cycle.site.terrain.h_m.size  # it covers the machine's whole grid
    assert result["volume_change_m3"] > 0.5 * HEAP_M3  # the heap, less the pass the simulator dug deeper
    loaded = next(e for e in run.cycle.events if e["event"] == "survey_loaded")
    assert hook.at[0] < loaded["t_s"] < run.cycle.cycles[0].t_end_s  # taken in before the next pass is planned
    # ... in a tick with no plan being made and no swing's table of the ground in use (made
    # again in the tick were the terrain to change under it)
    asked, table, phase = hook.taken_with
    assert asked is None and table is None, hook.taken_with
    # the first pass alike; the next one planned on the heap the survey found
    assert hook.starts[1] == without.starts[1] and set(hook.starts) >= {1, 2} and set(without.starts) >= {1, 2}
    moved = abs(hook.starts[2][0] - without.starts[2][0])
    assert moved > 0.5, (hook.starts, without.starts)
    assert run.cycle.status()["survey"] == SURVEY_NAME


def test_the_as_built_record_names_the_survey_each_pass_was_measured_against(runs):
    (_, _, store_without), (run, hook, store) = runs
    report = run.summary["asbuilt"]
    assert report["surveys_written"] == 1 and report["survey"] == {"id": 1, "name": SURVEY_NAME} and report["errors"] == 0
    with AsBuiltStore.open(store) as s:
        (survey,) = s.surveys()
        passes = s.passes()
        assert len(passes) >= 2
        assert survey.name == SURVEY_NAME and survey.source == str(hook.path.resolve()) and survey.after_pass_id == 1
        assert survey.sha256 == hashlib.sha256(hook.path.read_bytes()).hexdigest()
        start = s.base_name
        assert passes[0].meta["survey"] == {"id": 0, "name": start}
        assert all(p.meta["survey"] == {"id": 1, "name": SURVEY_NAME} for p in passes[1:])
        assert s.terrain().h_m.tolist() == run.cycle.site.terrain.h_m.tolist()  # the store rebuilds the machine's terrain
    with AsBuiltStore.open(store_without) as s:
        assert s.surveys() == [] and {p.meta["survey"]["id"] for p in s.passes()} == {0}
