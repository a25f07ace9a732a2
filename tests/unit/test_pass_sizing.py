"""How a pass is sized from what is left above the design (issue 26, `excavation.fit_depth`):
layers evened out down to the design, and a row ahead that holds a bucket load and a sliver
taken whole by one shallower pass; every pass still sweeps one bucket load."""

from __future__ import annotations

import math

import numpy as np
import pytest

from daemon.planning import excavation, plan_pass
from daemon.planning import soil as soils
from daemon.shared import settings
from daemon.shared.geometry.profile import Polyline

MACHINE = settings.load_file()
G = MACHINE.geometry
GROUND = -G.boom_foot_height_m
FLAT = Polyline([-5, 14], [GROUND, GROUND], "flat")
TARGET = soils.pass_area_m2(soils.soil_class(None), G)


def _wall(x_m: float, depth_m: float = 1.0) -> Polyline:
    """A design 1 m down from x_m on, with a vertical wall at x_m (toward the machine)."""
    return Polyline([-5, x_m, x_m + 0.001, 14], [GROUND, GROUND, GROUND - depth_m, GROUND - depth_m], "wall")


def _scoop_end_x(path) -> float:
    return float(path.x_m[np.flatnonzero(np.array(path.segment) == "scooping")[-1]])


def test_the_layers_down_to_the_design_are_even():
    # 0.62 m above the design at 0.4 m a pass: two layers of 0.31 m, not 0.4 m and a 0.22 m one
    floor = Polyline([-5, 14], [GROUND - 0.62, GROUND - 0.62], "floor")
    plan = plan_pass("upward", 7.0, 0.4, None, FLAT, floor, MACHINE)
    assert plan.info["pass_depth_m"] == pytest.approx(0.31)
    assert plan.request.depth_m == 0.4  # the asked depth stays the job's
    pull = np.array(plan.segment) == "pull"
    assert plan.path.z_m[pull] == pytest.approx(np.full(pull.sum(), GROUND - 0.31), abs=1e-6)
    assert plan.area_m2 == pytest.approx(TARGET, rel=0.02)


def test_a_layer_is_never_much_deeper_than_asked():
    # 0.43 m above the design at 0.3 m a pass: one layer would be 1.43 times as deep; two
    floor = Polyline([-5, 14], [GROUND - 0.43, GROUND - 0.43], "floor")
    plan = plan_pass("upward", 7.0, 0.3, None, FLAT, floor, MACHINE)
    assert plan.info["pass_depth_m"] == pytest.approx(0.215)
    assert plan.info["pass_depth_m"] <= excavation.LAYER_DEEPEST_SHARE * 0.3


@pytest.mark.parametrize("wall_x", [4.0, 4.3])
def test_a_row_with_a_bucket_load_and_a_sliver_is_taken_whole(wall_x):
    design = _wall(wall_x)
    plan = plan_pass("upward", 7.0, 0.25, None, FLAT, design, MACHINE)
    depth = plan.info["pass_depth_m"]
    # shallower than asked, still one bucket load, and on to the wall (the longest pull leaves
    # the scooping's radius and 0.1 m before it)
    assert excavation.FIT_SHALLOWEST_SHARE * 0.25 <= depth < 0.25
    assert plan.area_m2 == pytest.approx(TARGET, rel=0.02)
    assert not plan.info["limited_by_design"]
    assert _scoop_end_x(plan.path) - wall_x < 0.15
    # at the asked depth the row holds 1.2-1.35 bucket loads: a full pass would have left a
    # sliver of it to a pass of its own (the row: the pass pulled on up the wall)
    spec = excavation.ExcavationSpec("upward", 7.0, GROUND, 0.25, plan.info["tip_angle_rad"], TARGET, 7.0 - wall_x)
    row_m2 = excavation.plan_excavation(spec, FLAT, design, G, MACHINE.joints).area_m2
    assert 1.1 * TARGET < row_m2 < (1.0 + excavation.SLIVER_SHARE) * TARGET


def test_a_row_of_more_than_a_bucket_load_and_a_half_keeps_the_depth():
    design = _wall(2.5)
    plan = plan_pass("upward", 7.0, 0.25, None, FLAT, design, MACHINE)
    assert plan.info["pass_depth_m"] == pytest.approx(0.25)
    assert plan.area_m2 == pytest.approx(TARGET, rel=0.02)


def test_without_a_design_the_asked_depth_is_planned():
    plan = plan_pass("upward", 7.0, 0.3, None, FLAT, None, MACHINE)
    assert plan.info["pass_depth_m"] == 0.3
    assert math.isclose(plan.area_m2, TARGET, rel_tol=0.02)
