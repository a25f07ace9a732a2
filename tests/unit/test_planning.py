"""The seed's trajectory rules (3.3-3.8): Table 2, the invariants every mode's plan must keep
(continuity, rate and acceleration limits, never below the design, constant swept area,
bucket bottom parallel to the slope, soil holding), traveling, loading, the operator's depth
fine-tuning, the polyline formats and the time parametrisation."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from daemon.shared import settings
from daemon.shared.geometry import kinematics as kin
from daemon.planning import (
    MODES,
    SOIL_CLASSES,
    PlanningError,
    Polyline,
    ProfileError,
    parse_polyline,
    plan_pass,
    regenerate,
    soil_class,
)
from daemon.planning import excavation, shape, shaping, soil, timing, traveling
from daemon.planning.loading import Truck
from daemon.planning.shape import lowest_clearance

MACHINE = settings.load_file()
G, J = MACHINE.geometry, MACHINE.joints
GROUND = -G.boom_foot_height_m
VMAX = np.array([J.boom.max_rate_rad_s, J.arm.max_rate_rad_s, J.bucket.max_rate_rad_s])
AMAX = np.array([J.boom.max_accel_rad_s2, J.arm.max_accel_rad_s2, J.bucket.max_accel_rad_s2])

BANK = Polyline([-5, 5.5, 8.0, 12], [GROUND, GROUND, GROUND + 2.5 * math.tan(math.radians(30)), GROUND + 2.5 * math.tan(math.radians(30))], "bank")
FALL = Polyline([-5, 5.0, 9.0, 14], [GROUND, GROUND, GROUND - 4 * math.tan(math.radians(20)), GROUND - 4 * math.tan(math.radians(20))], "fall")
TRENCH_TERRAIN = Polyline([-5, 4.8, 4.801, 7.6, 7.601, 14], [GROUND, GROUND, -3.2, -3.2, GROUND, GROUND], "trench")
TRENCH_DESIGN = Polyline([-5, 4.8, 4.801, 7.6, 7.601, 14], [GROUND, GROUND, -3.6, -3.6, GROUND, GROUND], "trench design")
FLOOR_DESIGN = Polyline([-10, 20], [GROUND - 0.25, GROUND - 0.25], "floor 0.25 m down")

# (id, mode, start, depth, terrain, design)
CASES = [
    ("upward-flat", "upward", 7.0, 0.4, None, None),
    ("upward-bank", "upward", 7.5, 0.4, BANK, None),
    ("downward-flat", "downward", 7.0, 0.3, None, None),
    ("downward-fall", "downward", 7.0, 0.4, FALL, None),
    ("trench-flat", "trench", 6.5, 0.5, None, None),
    ("trench-walls", "trench", 6.8, 0.3, TRENCH_TERRAIN, TRENCH_DESIGN),
    ("upward-design-floor", "upward", 7.0, 0.4, None, FLOOR_DESIGN),
    ("cut-slope", "cut-slope", 6.5, 0.5, None, None),
    ("embankment-slope", "embankment-slope", 6.0, 0.5, None, None),
    ("floor", "floor", 7.0, 0.3, None, None),
    ("loading", "loading", 6.5, 0.6, None, None),
]

_PLANS: dict[str, object] = {}


def planned(case_id):
    if case_id not in _PLANS:
        _, mode, start, depth, terrain, design = next(c for c in CASES if c[0] == case_id)
        _PLANS[case_id] = plan_pass(mode, start, depth, None, terrain, design, MACHINE)
    return _PLANS[case_id]


CASE_IDS = [c[0] for c in CASES]


def indices(plan, name):
    return np.array([i for i, s in enumerate(plan.segment) if s == name], dtype=int)


# ---------------------------------------------------------------------------------------
# Table 2


def test_table2_classes_and_ranges_are_exact():
    table = [(c.severity, c.kd_min, c.kd_max) for c in SOIL_CLASSES]
    assert table == [
        ("Easy to excavate", 0.95, 1.0),
        ("Relatively easy to excavate", 0.85, 0.90),
        ("Slightly difficult to excavate", 0.70, 0.80),
        ("Difficult to excavate", 0.50, 0.70),
    ]
    assert [c.name for c in SOIL_CLASSES] == ["easy", "relatively-easy", "slightly-difficult", "difficult"]
    assert "sandy clay" in SOIL_CLASSES[0].soils
    assert "till (stiff clay)" in SOIL_CLASSES[3].soils


@pytest.mark.parametrize(
    "kd, name",
    [(1.0, "easy"), (0.95, "easy"), (0.88, "relatively-easy"), (0.85, "relatively-easy"), (0.80, "slightly-difficult"),
     (0.75, "slightly-difficult"), (0.70, "difficult"), (0.6, "difficult"), (0.5, "difficult")],
)
def test_kd_classifies_by_table2(kd, name):
    assert soil.classify_kd(kd).name == name
    assert soil_class(str(kd)).name == name


@pytest.mark.parametrize("kd", [0.92, 0.82, 0.45, 1.05])
def test_kd_outside_the_table_or_in_its_gaps_is_refused(kd):
    with pytest.raises(PlanningError, match="K_d"):
        soil.classify_kd(kd)


def test_unknown_soil_name_is_refused():
    with pytest.raises(PlanningError, match="unknown soil class"):
        soil_class("mud")


def test_soil_sets_area_depth_and_tip_angle():
    areas = [soil.pass_area_m2(c, G) for c in SOIL_CLASSES]
    depths = [soil.approximate_depth_m(c, G) for c in SOIL_CLASSES]
    assert areas == sorted(areas, reverse=True)  # harder soil fills the bucket less
    assert depths == sorted(depths, reverse=True)  # and is dug shallower (3.6)
    easy = SOIL_CLASSES[0]
    # easy soil: the semicircle of Fig. 6 (left)
    assert depths[0] == pytest.approx(soil.semicircle_depth_m(areas[0]))
    assert soil.pass_area_m2(easy, G) == pytest.approx(0.975 * 0.80 / (1.045 * 1.12))
    # tip angle: larger for soft soil than for harder (3.8), and it follows the depth
    angles = [soil.tip_angle_for_depth(c, d, G) for c, d in zip(SOIL_CLASSES, depths)]
    assert angles[0] > angles[1] > angles[2]
    assert [a for a in angles] == pytest.approx([c.tip_angle_rad for c in SOIL_CLASSES])
    rel = SOIL_CLASSES[1]
    assert soil.tip_angle_for_depth(rel, 0.2, G) < soil.tip_angle_for_depth(rel, 0.4, G)


# ---------------------------------------------------------------------------------------
# Invariants of every mode


@pytest.mark.parametrize("case_id", CASE_IDS)
def test_continuity(case_id):
    plan = planned(case_id)
    p = plan.path
    step = np.hypot(np.diff(p.x_m), np.diff(p.z_m))
    assert step.max() < 2.5 * 0.03 + 1e-9
    assert np.abs(np.diff(p.phi_rad)).max() < 0.06
    assert np.abs(np.diff(plan.q, axis=0)).max() < 0.1
    assert np.all(np.diff(plan.t_s) > 0)
    # the joint targets read at the loop's period move continuously
    ts = np.arange(0.0, plan.duration_s + 0.01, 0.01)
    qs = np.array([plan.joints_at(t) for t in ts])
    assert np.all(np.abs(np.diff(qs, axis=0)) <= VMAX * 0.01 * (1 + 1e-6) + 1e-12)
    # samples are hit at their times
    for i in range(0, len(plan), 17):
        assert tuple(plan.joints_at(float(plan.t_s[i]))) == pytest.approx(tuple(plan.q[i]), abs=1e-9)


@pytest.mark.parametrize("case_id", CASE_IDS)
def test_joint_rate_and_acceleration_limits(case_id):
    plan = planned(case_id)
    dt = np.diff(plan.t_s)
    rates = np.diff(plan.q, axis=0) / dt[:, None]
    assert np.all(np.abs(rates) <= VMAX * (1 + 1e-9))
    # something runs at full rate: the limits are used, not just respected by crawling
    assert (np.abs(rates) / VMAX).max() > 0.99
    middles = 0.5 * (plan.t_s[1:] + plan.t_s[:-1])
    accel = np.diff(rates, axis=0) / np.diff(middles)[:, None]
    assert np.all(np.abs(accel) <= AMAX * (1 + 1e-9))
    # the feedforward rates, read at the loop's period
    ts = np.arange(0.0, plan.duration_s, 0.01)
    ff = np.array([plan.rates_at(t) for t in ts])
    assert np.all(np.abs(ff) <= VMAX * (1 + 1e-9))
    assert np.all(np.abs(np.diff(ff, axis=0)) <= AMAX * 0.01 * (1 + 1e-6))
    # and they agree with the targets' own motion
    q = np.array([plan.joints_at(t) for t in ts])
    integrated = q[0] + np.concatenate([[np.zeros(3)], np.cumsum(0.5 * (ff[1:] + ff[:-1]) * 0.01, axis=0)])
    assert np.abs(integrated - q).max() < 0.02


@pytest.mark.parametrize("case_id", CASE_IDS)
def test_every_sample_is_reachable_within_the_joint_limits(case_id):
    plan = planned(case_id)
    for i in range(len(plan)):
        assert kin.within_limits(plan.q[i], J)
        x, z, phi = kin.forward(*plan.q[i], G)
        assert (x, z) == pytest.approx((plan.path.x_m[i], plan.path.z_m[i]), abs=1e-9)


@pytest.mark.parametrize("case_id", [c for c in CASE_IDS if planned(c).request.design is not None])
def test_never_below_the_design(case_id):
    plan = planned(case_id)
    p, design = plan.path, plan.request.design
    assert np.all(p.z_m >= design.z_at(p.x_m) - 1e-9)  # the tip
    low = lowest_clearance(p.x_m, p.z_m, p.phi_rad, design.z_at, G)  # the whole bucket
    assert low.min() >= -0.005


def test_a_design_floor_above_the_pass_depth_clips_the_pass():
    plan = planned("upward-design-floor")
    pull = indices(plan, "pull")
    assert plan.path.z_m[pull] == pytest.approx(np.full(pull.size, FLOOR_DESIGN.z_at(7.0)), abs=1e-9)
    assert plan.area_m2 == pytest.approx(plan.info["target_area_m2"], rel=0.02)


@pytest.mark.parametrize("case_id", [c for c in CASE_IDS if planned(c).mode in excavation.EXCAVATION_MODES])
def test_excavation_stays_within_the_pass_depth(case_id):
    plan = planned(case_id)
    r = plan.request
    surface = excavation.depth_reference(r.terrain, r.start_x_m, r.start_z_m, G)
    dig = np.array([s != "approach" for s in plan.segment])
    x, z, phi = plan.path.x_m[dig], plan.path.z_m[dig], plan.path.phi_rad[dig]
    assert np.all(z >= surface.z_at(x) - r.depth_m - 1e-9)
    # while curling, the whole bucket stays above the pull's floor
    scoop = indices(plan, "scooping")
    floor = lambda xs: surface.z_at(xs) - r.depth_m  # noqa: E731
    assert lowest_clearance(plan.path.x_m[scoop], plan.path.z_m[scoop], plan.path.phi_rad[scoop], floor, G).min() >= -1e-6


# ---------------------------------------------------------------------------------------
# The geometric rule of 3.6: constant swept area


@pytest.mark.parametrize("mode", excavation.EXCAVATION_MODES)
def test_constant_swept_area_across_depths(mode):
    target = soil.pass_area_m2(soil_class("relatively-easy"), G)
    pulls = []
    for depth in (0.2, 0.3, 0.4, 0.5, 0.58):
        plan = plan_pass(mode, 7.0, depth, "relatively-easy", None, None, MACHINE)
        assert plan.area_m2 == pytest.approx(target, rel=0.02), depth
        # measured independently of the planner's own figure
        dig = np.array([s not in ("approach", "lift") for s in plan.segment])
        depth_below = np.maximum(0.0, GROUND - plan.path.z_m[dig])
        area = float(np.sum(0.5 * (depth_below[1:] + depth_below[:-1]) * np.abs(np.diff(plan.path.x_m[dig]))))
        assert area == pytest.approx(target, rel=0.02), depth
        pulls.append(plan.info["pull_m"])
    assert pulls == sorted(pulls, reverse=True)  # shallower: longer horizontal pull
    assert pulls[0] > 1.5 * pulls[2]


def test_constant_swept_area_on_sloping_terrain():
    target = soil.pass_area_m2(soil_class("relatively-easy"), G)
    for depth in (0.3, 0.45):
        assert plan_pass("upward", 7.5, depth, None, BANK, None, MACHINE).area_m2 == pytest.approx(target, rel=0.02)
        assert plan_pass("downward", 7.0, depth, None, FALL, None, MACHINE).area_m2 == pytest.approx(target, rel=0.02)


@pytest.mark.parametrize("cls", SOIL_CLASSES, ids=lambda c: c.name)
def test_each_soil_class_at_its_approximate_depth(cls):
    plan = plan_pass("upward", 7.0, None, cls.name, None, None, MACHINE)
    assert plan.request.depth_m == pytest.approx(soil.approximate_depth_m(cls, G))
    assert plan.info["tip_angle_rad"] == pytest.approx(cls.tip_angle_rad)
    assert plan.area_m2 == pytest.approx(soil.pass_area_m2(cls, G), rel=0.02)


def test_easy_soil_gives_the_shortest_semicircular_pass():
    plan = plan_pass("upward", 7.0, None, "easy", None, None, MACHINE)
    d = plan.request.depth_m
    # the curling bucket keeps above the pull's floor, so the way out is a little flatter than
    # the quarter circle: a pull of a few centimetres makes up the area
    assert plan.info["pull_m"] < 0.1 * d
    cut = np.concatenate([[indices(plan, "cutting")[0] - 1], indices(plan, "cutting")])
    x, z = plan.path.x_m[cut], plan.path.z_m[cut]
    # the entering half: from the start down to the depth, sweeping a quarter circle's area,
    # entering along the bucket's bottom plate rather than straight down
    assert (x[0], z[0]) == pytest.approx((7.0, GROUND)) and z[-1] == pytest.approx(GROUND - d)
    quarter = float(np.sum(0.5 * ((GROUND - z[1:]) + (GROUND - z[:-1])) * -np.diff(x)))
    assert quarter == pytest.approx(math.pi * d * d / 4, rel=0.01)
    entry = math.atan2(z[0] - z[1], x[0] - x[1])
    assert entry == pytest.approx(excavation.entry_tip_angle(plan.info["tip_angle_rad"]) - excavation.ENTRY_CLEARANCE_RAD, abs=0.02)
    assert plan.area_m2 == pytest.approx(soil.pass_area_m2(SOIL_CLASSES[0], G), rel=0.02)


def test_depth_beyond_the_semicircle_narrows_the_pass_or_is_refused():
    d0 = soil.semicircle_depth_m(soil.pass_area_m2(SOIL_CLASSES[1], G))
    plan = plan_pass("upward", 7.0, 1.3 * d0, "relatively-easy", None, None, MACHINE)
    assert plan.info["radius_scale"] < 1.0
    assert plan.area_m2 == pytest.approx(plan.info["target_area_m2"], rel=0.02)
    with pytest.raises(PlanningError, match="more than one bucket load"):
        plan_pass("upward", 7.0, 2.0, "difficult", None, None, MACHINE)


# ---------------------------------------------------------------------------------------
# Excavating patterns and soil holding (3.3, 3.5)


def test_cutting_turns_the_bucket_and_the_pull_holds_the_tip_angle():
    plan = plan_pass("upward", 7.0, 0.25, "relatively-easy", None, None, MACHINE)
    cut, pull = indices(plan, "cutting"), indices(plan, "pull")
    angles = np.array([kin.tip_angle_rad(p) for p in plan.path.phi_rad])
    # (the entry may be eased by a few mrad to keep the bucket joint off its stop)
    assert angles[cut[0]] == pytest.approx(excavation.entry_tip_angle(plan.info["tip_angle_rad"]), abs=0.01)
    # held once the bottom plate is clear of the entry behind it
    plate = kin.BUCKET_BOTTOM_LENGTH * G.bucket_length_m
    clear = pull[plan.path.x_m[pull] < plan.path.x_m[cut[-1]] - plate]
    assert clear.size > 5
    assert angles[clear] == pytest.approx(np.full(clear.size, plan.info["tip_angle_rad"]))
    assert np.all(angles[pull] >= plan.info["tip_angle_rad"] - 1e-9)
    assert plan.path.z_m[pull] == pytest.approx(np.full(pull.size, GROUND - 0.25))  # horizontal


# What earlier passes leave: low ridges between their cuts and a step down where the last one
# started.
_X = np.arange(-5.0, 14.0, 0.05)
ROUGH = Polyline(_X, GROUND - 0.4 * (_X < 6.0) + 0.15 * np.exp(-(((_X - 5.2) / 0.1) ** 2))
                 + 0.12 * np.exp(-(((_X - 4.4) / 0.12) ** 2)), "rough")


@pytest.mark.parametrize("mode", excavation.EXCAVATION_MODES)
def test_a_pass_cuts_through_the_ridges_earlier_passes_left_without_turning_the_bucket_to_and_fro(mode):
    plan = plan_pass(mode, 6.5, 0.4, "relatively-easy", ROUGH, None, MACHINE)
    dig = np.array([s in ("cutting", "pull") for s in plan.segment])
    bucket = plan.q[dig, 2]
    # the bucket joint turns about as far as its attitude has to change, not back and forth
    # over each ridge (following the ridges: 1.5-1.9 rad more)
    assert np.abs(np.diff(bucket)).sum() - abs(bucket[-1] - bucket[0]) < 0.8
    guide = excavation.depth_reference(ROUGH, 6.5, ROUGH.z_at(6.5), G)
    bump = lambda line: line.z_at(5.2) - 0.5 * (line.z_at(4.9) + line.z_at(5.5))  # noqa: E731
    assert bump(ROUGH) == pytest.approx(0.15, abs=0.01) and abs(bump(guide)) < 0.04  # the ridge smoothed away
    assert plan.area_m2 == pytest.approx(plan.info["target_area_m2"], rel=0.02)


def test_the_depth_reference_keeps_walls_and_straight_slopes():
    trench = excavation.depth_reference(TRENCH_TERRAIN, 6.8, TRENCH_TERRAIN.z_at(6.8), G)
    assert trench.z_at(6.8) == pytest.approx(-3.2, abs=1e-9)  # through the start
    assert trench.z_at(6.0) == pytest.approx(-3.2, abs=0.02)  # the floor, 0.8 m from the walls
    bank = excavation.depth_reference(BANK, 6.75, BANK.z_at(6.75), G)
    xs = np.linspace(6.3, 7.2, 10)
    assert bank.z_at(xs) == pytest.approx(BANK.z_at(xs), abs=1e-6)  # the face's middle, straight


@pytest.mark.parametrize("case_id", [c for c in CASE_IDS if planned(c).mode in excavation.EXCAVATION_MODES])
def test_the_bottom_plate_trails_above_the_ground_behind_the_tip(case_id):
    plan = planned(case_id)
    r = plan.request
    surface = excavation.reference_surface(r.terrain, r.start_x_m, r.start_z_m)
    dig = np.array([s in ("cutting", "pull") for s in plan.segment])
    x, z, phi = plan.path.x_m[dig], plan.path.z_m[dig], plan.path.phi_rad[dig]
    ox, oz = kin.bucket_outline_array(x, z, phi, G)
    f = np.linspace(0.02, 1.0, 50)
    px = ox[:, :1] + f[None, :] * (ox[:, 1:2] - ox[:, :1])
    pz = oz[:, :1] + f[None, :] * (oz[:, 1:2] - oz[:, :1])
    # ground behind a tip position: the path already cut there, or the surface beyond the start
    order = np.argsort(x)
    cut_z = np.interp(px, x[order], z[order])
    ground = np.where(px > r.start_x_m, surface.z_at(px), cut_z)
    assert (pz - ground).min() >= -0.003  # the planner follows the cut by 10 cm chords


def test_upward_keeps_the_bucket_open_along_the_face():
    plan = planned("upward-bank")
    pull = indices(plan, "pull")
    x = plan.path.x_m[pull]
    # tip angle = pull angle + the face's gradient: open, not curling, all along the face
    rel = np.array([kin.tip_angle_rad(p) for p in plan.path.phi_rad[pull]]) - math.radians(30)
    # away from the face's ends: by half the smoothing of the surface the depth follows, and at
    # the upper end also by the way behind the tip the gradient is taken over
    half = 0.5 * excavation.GUIDE_WINDOW_SHARE * G.bucket_length_m + 0.05
    inner = (x > 5.5 + half) & (x < 8.0 - half - 0.5 * G.bucket_length_m)
    assert inner.sum() >= 5
    assert rel[inner] == pytest.approx(np.full(inner.sum(), plan.info["tip_angle_rad"]), abs=1e-6)
    # the pull runs down the face
    assert np.all(np.diff(plan.path.z_m[pull]) <= 1e-12)


@pytest.mark.parametrize("case_id", ["downward-flat", "downward-fall"])
def test_downward_curls_progressively_to_hold_the_soil(case_id):
    plan = planned(case_id)
    pull = indices(plan, "pull")
    mouth = np.array([kin.mouth_angle_rad(p) for p in plan.path.phi_rad[pull]])
    slope = np.array([plan.request.terrain.slope_at(x) for x in plan.path.x_m[pull]])
    if np.allclose(slope, 0.0):
        assert np.all(np.diff(mouth) <= 1e-9)  # the top face turns up monotonically
    alpha = plan.info["tip_angle_rad"]
    curl = min(alpha - excavation.DOWNWARD_HOLD_TIP_ANGLE_RAD, excavation.DOWNWARD_CURL_RAD_PER_M * plan.info["pull_m"])
    assert curl > 0.3
    # (the start of the pull may be steeper: the plate clears the entry behind it)
    assert mouth.max() - mouth[-1] >= curl - 0.05


def test_downward_curls_where_upward_does_not():
    up = plan_pass("upward", 7.0, 0.25, "relatively-easy", None, None, MACHINE)
    down = plan_pass("downward", 7.0, 0.25, "relatively-easy", None, None, MACHINE)
    plate = kin.BUCKET_BOTTOM_LENGTH * G.bucket_length_m

    def spread(plan):
        pull = indices(plan, "pull")
        clear = pull[plan.path.x_m[pull] < plan.path.x_m[pull[0]] - plate]
        return np.ptp(plan.path.phi_rad[clear])

    assert spread(up) < 1e-9
    assert spread(down) > 0.2


def test_trench_enters_and_leaves_steeply():
    plan = planned("trench-flat")
    d = plan.request.depth_m
    cut = np.concatenate([[indices(plan, "cutting")[0] - 1], indices(plan, "cutting")])
    ctx_slope = math.tan(excavation.entry_tip_angle(plan.info["tip_angle_rad"]) - excavation.ENTRY_CLEARANCE_RAD)
    width = excavation.entry_length_m(d, excavation.TRENCH_CORNER_M, ctx_slope)
    assert np.ptp(plan.path.x_m[cut]) == pytest.approx(width)
    assert width < 0.7 * d  # steep: the trench's end wall
    flat = plan_pass("upward", 6.5, d, None, None, None, MACHINE)
    flat_cut = indices(flat, "cutting")
    assert np.ptp(flat.path.x_m[flat_cut]) > 1.5 * width
    scoop = indices(plan, "scooping")
    assert np.ptp(plan.path.x_m[scoop]) <= excavation.TRENCH_CORNER_M + 1e-9


def test_trench_pull_stops_at_the_trench_end():
    plan = planned("trench-walls")
    assert plan.path.x_m[indices(plan, "pull")].min() > 4.8
    lift = indices(plan, "lift")
    assert plan.path.x_m[lift].min() > 4.8


@pytest.mark.parametrize("case_id", [c for c in CASE_IDS if planned(c).mode not in ("loading",)])
def test_scooping_ends_with_the_top_face_level_then_the_boom_lifts(case_id):
    plan = planned(case_id)
    scoop, lift = indices(plan, "scooping"), indices(plan, "lift")
    mouth = kin.mouth_angle_rad(plan.path.phi_rad[scoop[-1]])
    curled_out = plan.q[scoop[-1], 2] <= J.bucket.min_rad + 0.035  # the bucket at its curl stop
    assert mouth == pytest.approx(0.0, abs=0.005) or (curled_out and 0 < mouth < 0.15)
    assert lift.size > 0 and lift[0] == scoop[-1] + 1
    x, z, phi = plan.path.x_m[lift], plan.path.z_m[lift], plan.path.phi_rad[lift]
    assert np.ptp(x) == 0.0 and np.all(np.diff(z) > 0)
    held = np.abs(phi - plan.path.phi_rad[scoop[-1]]) < 1e-9
    at_stop = plan.q[lift, 2] <= J.bucket.min_rad + 0.035  # lifting further needs more curl than it has
    assert np.all(held | at_stop)
    # lifted clear of the terrain
    low = lowest_clearance(x[-1:], z[-1:], phi[-1:], plan.request.terrain.z_at, G)
    assert low[0] >= excavation.LIFT_CLEARANCE_M - 1e-6


# ---------------------------------------------------------------------------------------
# Shaping (3.3(2), 3.8)


@pytest.mark.parametrize("case_id", ["cut-slope", "embankment-slope", "floor"])
def test_shaping_tip_traces_the_design(case_id):
    plan = planned(case_id)
    design = plan.request.design
    shaped = indices(plan, "shaping")
    assert shaped.size > 20
    assert plan.path.z_m[shaped] == pytest.approx(design.z_at(plan.path.x_m[shaped]), abs=1e-9)


LONG_CUT = Polyline([-5, 4.5, 7.5, 14], [GROUND - 1.5, GROUND - 1.5, GROUND + 0.5, GROUND + 0.5], "cut slope 1:1.5")
LONG_EMBANKMENT = Polyline([-5, 4.0, 8.0, 14], [GROUND - 0.3, GROUND - 0.3, GROUND - 2.3, GROUND - 2.3], "embankment 1:2")


@pytest.mark.parametrize(
    "mode, start, design",
    [("cut-slope", 7.0, LONG_CUT), ("embankment-slope", 6.2, LONG_EMBANKMENT), ("floor", 7.0, FLOOR_DESIGN)],
)
def test_shaping_keeps_the_bucket_bottom_parallel_to_the_slope(mode, start, design):
    # a thin layer left over the design, as for a finishing pass
    plan = plan_pass(mode, start, 0.1, None, design.shifted(0.1), design, MACHINE)
    plate = kin.BUCKET_BOTTOM_LENGTH * G.bucket_length_m
    checked = 0
    for i in indices(plan, "shaping"):
        x = plan.path.x_m[i]
        near = design.x_m[(design.x_m >= x - 1e-6) & (design.x_m <= x + plate + 0.05)]
        if near.size:  # an inflection point under the bottom plate: tested below
            continue
        slope = math.atan(design.slope_at(x))
        assert kin.tip_angle_rad(plan.path.phi_rad[i]) == pytest.approx(slope, abs=1e-9)
        checked += 1
    assert checked > 30


def test_shaping_takes_a_layer_at_a_time_where_the_soil_stands_deep_over_the_design():
    """Issue 25: a cut-slope pass on a slope with up to 1.5 m of soil over it went along the
    design buried in all of it (stalled, and held fast lifting out on the way to the truck).
    It goes at most its depth below the terrain, on the design where the soil over it is
    thinner than that, the whole bucket never below the design; without a depth, the soil's
    approximate depth is the layer."""
    terrain = Polyline.flat(GROUND)
    for depth in (0.4, None):
        plan = plan_pass("cut-slope", 6.6, depth, None, terrain, LONG_CUT, MACHINE)
        layer = plan.request.depth_m
        if depth is None:
            assert layer == pytest.approx(soil.approximate_depth_m(soil.soil_class("relatively-easy"), G))
        shaped = indices(plan, "shaping")
        x, z = plan.path.x_m[shaped], plan.path.z_m[shaped]
        d = LONG_CUT.z_at(x)
        assert np.all(z >= d - 1e-9) and np.all(z >= GROUND - layer - 1e-9)
        on_design = np.abs(z - d) < 1e-9
        assert on_design.any() and (~on_design).any()  # the thin soil near the start to the design, then a layer
        assert np.all(z[~on_design] == pytest.approx(GROUND - layer, abs=1e-9))
        p = plan.path
        assert lowest_clearance(p.x_m, p.z_m, p.phi_rad, LONG_CUT.z_at, G).min() >= -1e-6


@pytest.mark.parametrize("case_id", ["cut-slope", "embankment-slope"])
def test_shaping_does_not_cut_into_the_design_at_inflection_points(case_id):
    plan = planned(case_id)
    design = plan.request.design
    p = plan.path
    low = lowest_clearance(p.x_m, p.z_m, p.phi_rad, design.z_at, G)
    assert low.min() >= -1e-6
    # and the attitude changes continuously across the inflection point
    shaped = indices(plan, "shaping")
    assert np.abs(np.diff(p.phi_rad[shaped])).max() <= 0.031


def test_past_the_toe_of_a_cut_slope_the_bucket_rides_on_the_slope():
    plan = planned("cut-slope")
    design = plan.request.design
    toe = design.x_m[1]
    checked = 0
    for i in indices(plan, "shaping"):
        x = plan.path.x_m[i]
        if toe - 0.35 < x < toe - 0.05:  # just past the toe, on the floor
            assert kin.tip_angle_rad(plan.path.phi_rad[i]) > 0.05  # not yet flat
            outline = kin.bucket_outline(x, plan.path.z_m[i], plan.path.phi_rad[i], G)
            (tx, tz), (hx, hz) = outline[0], outline[kin.HEEL]
            f = np.linspace(0.05, 1.0, 200)  # along the bottom plate, off the tip
            plate = np.min(tz + f * (hz - tz) - design.z_at(tx + f * (hx - tx)))
            gap = min([plate] + [oz - design.z_at(ox) for ox, oz in outline[1:]])
            assert -1e-9 <= gap <= 0.015  # touching the slope behind, not cutting into it
            checked += 1
    assert checked >= 5


def test_shaping_needs_a_start_on_the_design():
    with pytest.raises(PlanningError, match="outside the design line"):
        plan_pass("floor", 30.0, 0.3, None, None, Polyline([0, 8], [GROUND - 0.3, GROUND - 0.3]), MACHINE)


def test_default_shaping_sections():
    cut = shaping.default_design("cut-slope", 6.5, GROUND, 0.5)
    assert cut.z_at(6.5) == pytest.approx(GROUND) and cut.z_at(6.0) == pytest.approx(GROUND - 0.5)
    emb = shaping.default_design("embankment-slope", 6.0, GROUND, 0.5)
    assert emb.z_at(6.0) == pytest.approx(GROUND - 0.5)
    assert emb.slope_at(6.5) == pytest.approx(-1 / shaping.EMBANKMENT_SLOPE_RUN)


# ---------------------------------------------------------------------------------------
# Traveling (3.4(1))


def test_travel_is_a_straight_line_when_nothing_is_in_the_way():
    a = kin.Pose(4.0, 0.0, kin.CARRY_PHI_RAD)
    b = kin.Pose(7.0, -0.6, kin.CARRY_PHI_RAD + 0.5)
    path = traveling.travel(a, b, [Polyline.flat(GROUND)], G, "to_loading")
    x, z = path.x_m, path.z_m
    assert (x[0], z[0]) == pytest.approx((4.0, 0.0)) and (x[-1], z[-1]) == pytest.approx((7.0, -0.6))
    assert np.abs((x - 4.0) * -0.6 - (z - 0.0) * 3.0).max() < 1e-9  # on the line a-b
    assert path.phi_rad[0] == pytest.approx(a.phi_rad) and path.phi_rad[-1] == pytest.approx(b.phi_rad)


def test_approach_starts_at_standby_and_ends_on_the_start_point():
    plan = planned("upward-flat")
    assert tuple(plan.path.start[:2]) == pytest.approx(tuple(traveling.standby_pose(G)[:2]))
    last = indices(plan, "approach")[-1]
    assert (plan.path.x_m[last], plan.path.z_m[last]) == pytest.approx((7.0, GROUND))
    # and it comes down onto it from straight above, the final piece
    assert plan.path.x_m[last - 3 : last + 1] == pytest.approx(np.full(4, 7.0))


def test_travel_keeps_clearance_over_an_obstacle():
    mound = Polyline([-5, 5.7, 6.1, 6.5, 14], [GROUND, GROUND, GROUND + 1.2, GROUND, GROUND], "mound")
    plan = plan_pass("upward", 8.0, 0.3, None, mound, None, MACHINE)
    idx = indices(plan, "approach")
    p = plan.path
    # the final descent onto the start point: below its corner (drawn FILLET_CUT_M above the
    # clearance) and the rounded corner into it
    corner = traveling.clearance_profile(np.array([8.0]), [mound], [p.phi_rad[idx[-1]]], G)[0] + traveling.FILLET_CUT_M
    ends_low = (p.x_m[idx] > 8.0 - 0.5) & (p.z_m[idx] < corner - 1e-9)
    keep = idx[~ends_low]
    assert ends_low.sum() > 5 and keep.size > 20
    low = lowest_clearance(p.x_m[keep], p.z_m[keep], p.phi_rad[keep], mound.z_at, G)
    assert low.min() >= traveling.CLEARANCE_M - 0.05
    # it bends over the mound: not the straight line
    assert np.ptp(np.diff(p.z_m[keep]) / np.maximum(np.diff(p.x_m[keep]), 1e-9)) > 0.1


def test_taut_string_is_the_upper_hull():
    xs = np.linspace(0.1, 3.9, 39)
    zs = np.where(np.abs(xs - 2.0) < 0.5, 1.0, 0.0)
    corners = traveling.taut_string((0.0, 0.2), (4.0, 0.2), xs, zs)
    assert corners[0] == (0.0, 0.2) and corners[-1] == (4.0, 0.2)
    assert len(corners) == 4  # up to the bump's near corner, across, down
    path = np.interp(xs, [c[0] for c in corners], [c[1] for c in corners])
    assert np.all(path >= zs - 1e-12)
    back = traveling.taut_string((4.0, 0.2), (0.0, 0.2), xs, zs)
    assert back == corners[::-1]


# ---------------------------------------------------------------------------------------
# Loading


def test_loading_dumps_over_the_truck_with_clearance():
    plan = planned("loading")
    truck = plan.info["truck"]
    dump = indices(plan, "dumping")
    p = plan.path
    l3 = G.bucket_length_m
    pins = np.stack([p.x_m[dump] - l3 * np.cos(p.phi_rad[dump]), p.z_m[dump] - l3 * np.sin(p.phi_rad[dump])], axis=1)
    assert np.ptp(pins, axis=0) == pytest.approx([0.0, 0.0], abs=1e-9)  # the bucket cylinder alone
    ox, oz = kin.bucket_outline_array(p.x_m[dump], p.z_m[dump], p.phi_rad[dump], G)
    assert oz.min() >= truck["top_z_m"] + traveling.CLEARANCE_M - 1e-9
    assert abs(0.5 * (ox.min() + ox.max()) - truck["x_m"]) < 1e-6  # centred over the body
    assert p.phi_rad[dump[-1]] - p.phi_rad[dump[0]] > math.radians(90)  # opened
    # to and from the truck, the bucket clears its side boards
    # (standby may lie inside the truck's outline in the boom plane: the swing keeps them apart;
    # the bucket rises straight from it / comes straight down to it, and is clear in between)
    body = Truck(truck["x_m"], truck["ground_z_m"], 0.6).obstacle()
    for name in ("to_loading", "to_standby"):
        i = indices(plan, name)
        standby_x = traveling.standby_pose(G).x_m
        i = i[np.abs(p.x_m[i] - standby_x) > 1e-9]
        low = lowest_clearance(p.x_m[i], p.z_m[i], p.phi_rad[i], body.z_at, G)
        assert low.min() >= traveling.CLEARANCE_M - 0.05, name
    assert plan.segment[0] == "to_loading" and plan.segment[-1] == "to_standby"


# ---------------------------------------------------------------------------------------
# The operator's depth fine-tuning (3.7(2)): regenerated without a jump


@pytest.mark.parametrize(
    "segment, fraction, depth, rate_step",
    [
        # digging: no step larger than one 10 ms tick of the bucket's acceleration (0.03 rad/s)
        ("cutting", 0.3, 0.3, 0.035),
        ("cutting", 0.3, 0.5, 0.035),
        ("cutting", 0.6, 0.3, 0.035),
        ("pull", 0.3, 0.3, 0.035),
        ("pull", 0.3, 0.25, 0.035),
        # on the way to the start the bucket may have less to turn, so the rest may be slower
        ("approach", 0.2, 0.5, 0.06),
        ("approach", 0.6, 0.3, 0.15),
    ],
)
def test_regeneration_continues_without_a_jump(segment, fraction, depth, rate_step):
    plan = plan_pass("upward", 7.0, 0.4, "relatively-easy", None, None, MACHINE)
    t0, t1 = next((a, b) for n, a, b in plan.segments() if n == segment)
    t = t0 + fraction * (t1 - t0)
    new = regenerate(plan, t, depth)
    assert tuple(new.joints_at(0.0)) == pytest.approx(tuple(plan.joints_at(t)), abs=1e-9)
    assert tuple(new.pose_at(0.0)) == pytest.approx(tuple(plan.pose_at(t)), abs=1e-9)
    # the rates carry on (the feedforward does not step)
    step = np.abs(np.array(new.rates_at(0.0)) - np.array(plan.rates_at(t)))
    assert np.all(step <= rate_step), step
    assert new.request.depth_m == depth
    assert new.area_m2 == pytest.approx(plan.info["target_area_m2"], rel=0.02)
    # and the new plan keeps every limit
    rates = np.diff(new.q, axis=0) / np.diff(new.t_s)[:, None]
    assert np.all(np.abs(rates) <= VMAX * (1 + 1e-9))
    if segment != "approach":
        pull = indices(new, "pull")
        if pull.size:
            assert new.path.z_m[pull[-1]] == pytest.approx(GROUND - depth, abs=1e-9)


def test_regeneration_while_scooping_keeps_the_rest_of_the_pass():
    plan = plan_pass("upward", 7.0, 0.4, "relatively-easy", None, None, MACHINE)
    t0, t1 = next((a, b) for n, a, b in plan.segments() if n == "scooping")
    new = regenerate(plan, 0.5 * (t0 + t1), 0.2)
    assert new.path.end == pytest.approx(plan.path.end)
    assert new.duration_s < plan.duration_s - t0


def test_deepening_too_late_is_refused():
    plan = plan_pass("upward", 7.0, 0.3, "relatively-easy", None, None, MACHINE)
    t0, t1 = next((a, b) for n, a, b in plan.segments() if n == "pull")
    with pytest.raises(PlanningError, match="over one bucket load"):
        regenerate(plan, t0 + 0.8 * (t1 - t0), 0.5)


def test_regeneration_is_for_excavating_modes():
    with pytest.raises(PlanningError, match="excavating modes"):
        regenerate(planned("floor"), 1.0, 0.2)


# ---------------------------------------------------------------------------------------
# Refusals


def test_a_start_out_of_reach_is_refused_with_the_reason():
    with pytest.raises(PlanningError) as info:
        plan_pass("upward", 11.0, 0.4, None, None, None, MACHINE)
    assert "upward pass refused" in str(info.value)
    assert "reach" in str(info.value) or "beyond" in str(info.value)


def test_a_start_below_the_design_is_refused():
    with pytest.raises(PlanningError, match="below the design"):
        plan_pass("upward", (7.0, GROUND - 0.5), 0.3, None, None, FLOOR_DESIGN, MACHINE)


def test_a_design_wall_in_the_bucket_s_way_is_refused():
    with pytest.raises(PlanningError, match="below the design"):
        plan_pass("trench", 7.4, 0.3, None, TRENCH_TERRAIN, TRENCH_DESIGN, MACHINE)


def test_unknown_mode_and_bad_depth_are_refused():
    with pytest.raises(PlanningError, match="unknown mode"):
        plan_pass("sideways", 7.0, 0.4, None, None, None, MACHINE)
    with pytest.raises(PlanningError, match="at least"):
        plan_pass("upward", 7.0, 0.01, None, None, None, MACHINE)


def test_modes_are_those_of_fig4():
    assert set(MODES) == {"upward", "downward", "trench", "cut-slope", "embankment-slope", "floor", "loading"}


# ---------------------------------------------------------------------------------------
# Polylines


def test_parse_csv_with_header_and_comments():
    line = parse_polyline("# terrain\nx_m,z_m\n0,-1.95\n\n5.5, -1.95\n8,-0.5\n", "t.csv")
    assert line.x_m.tolist() == [0, 5.5, 8] and line.z_m.tolist() == [-1.95, -1.95, -0.5]
    assert line.z_at(-10.0) == -1.95 and line.z_at(20.0) == -0.5  # flat beyond the ends
    assert line.z_at(6.75) == pytest.approx(-1.225)


@pytest.mark.parametrize(
    "text",
    ['{"points": [[0, -1.95], [8, -2.0]]}', "[[0, -1.95], [8, -2.0]]", '{"x_m": [0, 8], "z_m": [-1.95, -2.0]}'],
)
def test_parse_json_forms(text):
    line = parse_polyline(text, "d.json")
    assert line.x_m.tolist() == [0, 8] and line.z_m.tolist() == [-1.95, -2.0]


@pytest.mark.parametrize(
    "text, message",
    [
        ("0,1\n0,2\n", "increase strictly"),
        ("0,1\n", "at least 2 points"),
        ("0,1\n1,a\n", "two numbers"),
        ("0,1,2\n1,2\n", "expected x_m,z_m"),
        ('{"points": [[0, 1], [1]]}', "expected \\[x_m, z_m\\]"),
        ("{bad json", "not valid JSON"),
        ('{"points": [[0, 1], [1, NaN]]}', "finite"),
    ],
)
def test_bad_polylines_are_refused(text, message):
    with pytest.raises(ProfileError, match=message):
        parse_polyline(text, "bad")


def test_polyline_slope_at_vertices_takes_the_machine_side():
    line = Polyline([0, 1, 2], [0, 1, 1])
    assert line.slope_at(1.0) == pytest.approx(1.0)
    assert line.slope_at(1.0, side=1.0) == pytest.approx(0.0)
    assert line.slope_at(-5.0) == 0.0


# ---------------------------------------------------------------------------------------
# Time parametrisation


def test_single_joint_move_has_the_trapezoid_duration():
    # the arm alone moves 1 rad: nothing bends, so it accelerates at the whole share of its
    # limit, cruises, brakes
    n = 2001
    q = np.zeros((n, 3))
    q[:, 1] = np.linspace(0.0, 1.0, n)
    tm = timing.parametrise(q, J)
    v, a = J.arm.max_rate_rad_s, timing.ACCEL_SHARE * J.arm.max_accel_rad_s2
    expected = 1.0 / v + v / a
    assert tm.duration_s == pytest.approx(expected, rel=0.01)
    assert tm.speed.max() == pytest.approx(1.0)
    assert tm.speed[0] == 0.0 and tm.speed[-1] == 0.0


def test_a_bend_is_taken_at_the_speed_its_turn_allows():
    # boom and arm on a circle of 0.2 rad (the bucket held): at a steady speed v along it the
    # joints' acceleration is v^2 / r, turning only; the profile goes round at the speed that
    # puts the tighter joint at its limit, not at a share kept back for speeding up
    r = 0.2
    th = np.linspace(0.0, 2.0 * math.pi, 1201)
    q = np.zeros((th.size, 3))
    q[:, 0], q[:, 1] = r * np.cos(th), r * np.sin(th)
    tm = timing.parametrise(q, J)
    dt = np.diff(tm.t_s)
    rates = np.diff(q, axis=0) / dt[:, None]
    middles = 0.5 * (tm.t_s[1:] + tm.t_s[:-1])
    accel = np.diff(rates, axis=0) / np.diff(middles)[:, None]
    assert np.all(np.abs(accel) <= AMAX * (1 + 1e-9))
    # half way round, the rate in joint space against the circle's bound for the boom, the
    # tighter joint (where the arm's share of the turn is small the speed may be higher)
    speed = np.hypot(rates[:, 0], rates[:, 1])
    bound = math.sqrt(timing.ACCEL_SHARE * J.boom.max_accel_rad_s2 * r)
    assert 0.95 * bound <= np.median(speed[300:900]) <= 1.2 * bound  # 0.53 rad/s against 0.52 (a split
    # keeping half the limit back for speeding up went round at 0.39)


def test_a_reversal_is_timed_within_the_limits():
    # the bucket turns 0.5 rad one way and straight back: the path stops dead at the cusp
    q = np.zeros((201, 3))
    q[:, 2] = np.concatenate([np.linspace(0.0, 0.5, 101), np.linspace(0.5, 0.0, 101)[1:]])
    tm = timing.parametrise(q, J)
    rates = np.diff(q, axis=0) / np.diff(tm.t_s)[:, None]
    middles = 0.5 * (tm.t_s[1:] + tm.t_s[:-1])
    accel = np.diff(rates, axis=0) / np.diff(middles)[:, None]
    assert np.all(np.abs(accel) <= AMAX * (1 + 1e-9))
    assert tm.speed[100] < 0.05  # at rest, or nearly, at the turn
    assert tm.speed.max() > 0.5


def test_the_last_bit_of_a_plan_resumed_at_rest_takes_a_moment_not_ages():
    # 50 ms before the end of a pass, from rest: one segment to go. Timed as it stood (no sample
    # between two at rest to speed up to), it took 5e9 s.
    from daemon.planning.plan import remainder

    p = plan_pass("upward", 7.0, 0.4, None, None, None, MACHINE)
    rest = remainder(p, p.duration_s - 0.05, rates=np.zeros(3))
    assert 0.0 < rest.duration_s < 0.5
    assert tuple(rest.joints_at(rest.duration_s)) == pytest.approx(tuple(p.joints_at(p.duration_s)), abs=1e-9)


def test_start_speed_is_kept_when_the_limits_allow():
    q = np.zeros((501, 3))
    q[:, 0] = np.linspace(0.0, 0.5, 501)
    tm = timing.parametrise(q, J, start_speed=0.6)
    assert tm.speed[0] == pytest.approx(0.6)


# ---------------------------------------------------------------------------------------
# Purity


def test_geometry_and_planning_import_no_runtime_and_read_no_clock():
    code = (
        "import sys, daemon.shared.geometry, daemon.planning, daemon.planning.plan; "
        "print(','.join(m for m in ('asyncio', 'can', 'zenoh', 'matplotlib') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""
    root = Path(__file__).resolve().parents[2] / "daemon"
    for folder in ("geometry", "planning"):
        for source in (root / folder).glob("*.py"):
            text = source.read_text()
            for banned in ("import time", "from time", "datetime", "perf_counter", "monotonic("):
                assert banned not in text, f"{source.name}: {banned}"


def test_the_plate_clearance_turns_the_bucket_smoothly_over_a_step():
    from daemon.planning.excavation import turn_limited

    x = np.linspace(6.0, 5.0, 101)  # 1 cm samples toward the machine
    z = np.full_like(x, -2.0)
    alpha = np.where(x < 5.5, 0.9, 0.6)  # a face in the ground behind: the clearance jumps
    out = turn_limited(x, z, alpha, 3.0)
    assert np.all(out >= alpha - 1e-12)  # the clearance holds everywhere
    assert np.abs(np.diff(out)).max() <= 3.0 * 0.01 + 1e-9  # at most 3 rad/m
    assert out[0] == pytest.approx(0.6) and out[-1] == pytest.approx(0.9)  # unchanged away from it


def test_the_approach_ends_in_the_attitude_the_cut_starts_with(settings):
    terrain = Polyline(np.array([-5.0, 5.3, 5.31, 20.0]), np.array([-1.9, -1.9, -2.6, -2.6]))  # a face just behind the start
    p = plan_pass("trench", 5.25, None, "relatively-easy", terrain, None, settings)
    seg = list(p.path.segment)
    i = seg.index("cutting")
    assert abs(p.path.phi_rad[i] - p.path.phi_rad[i - 1]) < 0.1


def test_the_operators_tip_angle_is_honoured_kept_on_regeneration_and_bounded(settings):
    flat = Polyline.flat(GROUND)
    p = plan_pass("upward", 6.5, 0.4, "relatively-easy", flat, None, settings, tip_angle_rad=math.radians(20.0))
    assert p.info["tip_angle_rad"] == pytest.approx(math.radians(20.0))
    default = plan_pass("upward", 6.5, 0.4, "relatively-easy", flat, None, settings)
    assert default.info["tip_angle_rad"] != pytest.approx(math.radians(20.0))  # the soil's own differs
    t = p.segments()[[n for n, _, _ in p.segments()].index("pull")][1] + 0.2
    again = regenerate(p, t, 0.3)
    assert again.info["tip_angle_rad"] == pytest.approx(math.radians(20.0))  # the depth changed, not the angle
    with pytest.raises(PlanningError, match="tip angle"):
        plan_pass("upward", 6.5, 0.4, "relatively-easy", flat, None, settings, tip_angle_rad=math.radians(80.0))


def test_densify_puts_samples_in_where_the_path_is_stretched():
    from daemon.planning.path import Path, densify

    p = Path(np.array([0.0, 0.01, 0.31]), np.array([0.0, 0.0, 0.0]), np.array([0.0, 0.0, -0.3]), ["pull", "pull", "scooping"])
    q = densify(p, spacing_m=0.03, step_rad=0.03)
    assert len(q) == 12  # 0.3 m and 0.3 rad between the last two: 10 steps
    assert np.max(np.hypot(np.diff(q.x_m), np.diff(q.z_m))) <= 0.03 + 1e-12
    assert np.max(np.abs(np.diff(q.phi_rad))) <= 0.03 + 1e-12
    assert q.segment[:2] == ["pull", "pull"] and set(q.segment[2:]) == {"scooping"}
    assert densify(q, 0.03, 0.03) is q  # already dense: unchanged


@pytest.mark.parametrize("case_id", ["trench-walls", "upward-flat", "downward-fall"])
def test_an_ended_pass_backs_out_curls_up_its_own_cut_and_lifts_clear(case_id):
    from daemon.planning import finish_here
    from daemon.planning.plan import BACK_OUT_M

    plan = planned(case_id)
    t = 0.5 * sum(plan.segments()[[n for n, _, _ in plan.segments()].index("pull")][1:])  # mid-pull, held fast
    here = plan.pose_at(t)
    done = finish_here(plan, t)
    p = done.path
    assert set(p.segment) == {"scooping", "lift"} and p.segment[-1] == "lift"
    assert (p.x_m[0], p.z_m[0]) == pytest.approx((here.x_m, here.z_m), abs=1e-9)
    # back along its own way (away from the machine), then straight up the column it has cut
    back = int(np.argmax(p.x_m))
    assert p.x_m[back] > here.x_m and np.hypot(p.x_m[back] - here.x_m, p.z_m[back] - here.z_m) <= BACK_OUT_M + 0.01
    assert np.ptp(p.x_m[back:]) < 1e-9 and np.all(np.diff(p.z_m[back:]) >= -1e-9)
    # curled to carry, or as far as the bucket joint goes there
    carried = abs(kin.tip_angle_rad(p.phi_rad[-1]) - kin.tip_angle_rad(kin.CARRY_PHI_RAD)) < 0.05
    assert carried or done.q[-1, 2] <= J.bucket.min_rad + shape.BUCKET_STOP_MARGIN_RAD + 0.01
    # rising, never lower than the bucket stood once backed out, never below the design, clear
    # of the terrain at the end
    _, oz = kin.bucket_outline_array(p.x_m[back:back + 1], p.z_m[back:back + 1], p.phi_rad[back:back + 1], G)
    _, all_z = kin.bucket_outline_array(p.x_m[back:], p.z_m[back:], p.phi_rad[back:], G)
    assert all_z.min() >= oz.min() - 1e-6
    if plan.request.design is not None:
        assert lowest_clearance(p.x_m, p.z_m, p.phi_rad, plan.request.design.z_at, G).min() >= -0.005
    terrain = plan.request.terrain or Polyline.flat(GROUND)
    assert lowest_clearance(p.x_m[-1:], p.z_m[-1:], p.phi_rad[-1:], terrain.z_at, G).min() > 0.0
    assert done.duration_s < 6.0 and done.area_m2 == plan.area_m2


def test_travel_corners_are_rounded_within_the_fillet_cut_and_the_travel_does_not_stop_at_them():
    from daemon.planning.path import Path, polyline_points
    from daemon.planning.plan import solve_joints

    pts = [(7.0, -2.0), (7.0, 0.0), (5.5, 0.5), (4.5, -1.0)]
    x, z = traveling.filleted(pts, 0.03)
    assert (x[0], z[0]) == pytest.approx(pts[0]) and (x[-1], z[-1]) == pytest.approx(pts[-1])
    # the corners are cut by the fillet's depth (to the sampling), no more
    for cx, cz in pts[1:-1]:
        near = np.hypot(x - cx, z - cz)
        assert 0.5 * traveling.FILLET_CUT_M < near.min() <= traveling.FILLET_CUT_M + 0.005
    heading = np.unwrap(np.arctan2(np.diff(z), np.diff(x)))
    assert np.abs(np.diff(heading)).max() < 0.35  # the way turns in steps, not at once

    def timed(px, pz):
        path = Path(px, pz, np.full(px.size, -1.6), ["approach"] * px.size)
        return timing.parametrise(solve_joints(path, G, J), J).duration_s

    sharp = timed(*polyline_points(pts, 0.03))
    assert timed(x, z) < 0.93 * sharp  # it goes round the corners instead of stopping at each (4.08 -> 3.70 s)


@pytest.mark.parametrize("case_id", ["trench-walls", "upward-flat", "downward-fall"])
@pytest.mark.parametrize("fraction", [0.2, 0.5, 0.8])
def test_a_pass_can_be_ended_anywhere_in_its_pull(case_id, fraction):
    # Late in the pull the bucket is curled far: held at that attitude while the boom lifts
    # it, the bucket joint would have to go past its stop (the lift was refused, and the pass
    # could not be ended there). The lift holds the attitude as far as the joint goes.
    from daemon.planning import finish_here

    plan = planned(case_id)
    a, b = plan.segments()[[n for n, _, _ in plan.segments()].index("pull")][1:]
    done = finish_here(plan, a + fraction * (b - a))
    assert done.path.segment[-1] == "lift"
    assert all(kin.within_limits(q, J) for q in done.q)
    if plan.request.design is not None:
        p = done.path
        assert lowest_clearance(p.x_m, p.z_m, p.phi_rad, plan.request.design.z_at, G).min() >= -0.005


def test_a_scoop_at_the_edge_of_the_reach_curls_as_far_as_the_arm_lets_it():
    """The demo's short job left its last sliver undug: a scooping pose needed the arm 0.006 rad
    beyond its range at the carrying attitude, and the pass was refused."""
    g, joints = MACHINE.geometry, MACHINE.joints
    arm_max = joints.arm.max_rad
    z, curled, open_ = -1.77, -2.765, -2.0
    x = 6.0  # out along the floor until the curled bucket's wrist is past the arm's reach
    while float(kin.arm_joint_array(x, z, curled, g)) <= arm_max + 0.005:
        x += 0.01
    assert float(kin.arm_joint_array(x, z, open_, g)) < arm_max  # less curled, it is within reach
    with pytest.raises(kin.KinematicsError):
        kin.inverse(x, z, curled, g, joints)
    xs, zs = np.array([x, 5.0]), np.array([z, -1.0])
    out = shape.curl_within_reach(xs, zs, np.array([curled, curled]), open_, g, joints)
    t2 = kin.arm_joint_array(xs, zs, out, g)
    assert t2[0] <= arm_max and t2[0] == pytest.approx(arm_max, abs=1e-4)  # as curled as the arm allows
    assert curled < out[0] < open_
    assert out[1] == curled  # a pose well within reach keeps its attitude
    kin.inverse(float(xs[0]), float(zs[0]), float(out[0]), g, joints)  # and the joint solve takes it


def test_the_feedforward_rates_read_on_floats_are_numpy_s_interpolation_to_the_bit():
    """`timing.rates_at` (read every tick) is `np.interp` written out on floats: the same
    figures to the bit for times anywhere in a planned pass, on its knots and off them."""
    import numpy as np

    from daemon.planning import timing as tm

    rng = np.random.default_rng(5)
    for _ in range(20):
        q = np.cumsum(rng.normal(0.0, 0.02, (rng.integers(3, 120), 3)), axis=0)
        t = tm.parametrise(q, MACHINE.joints)
        times = np.concatenate([rng.uniform(-0.1, t.duration_s + 0.1, 300), t.rate_t_s, [0.0, t.duration_s]])
        for x in times:
            want = [float(np.interp(x, t.rate_t_s, t.rate_rad_s[:, c])) for c in range(3)]
            assert tm.rates_at(t, float(x)) == want


# a wall down 1:0.4 to a bench 1.2 m down (2.0-3.5 m), a 1:1.5 cut slope up to the ground at
# 5.3 m and its crest: floor and cut slope on one design; LONG_EMBANKMENT's crest and slope
BENCH_AND_CUT = Polyline([-5, 1.5, 2.0, 3.5, 5.3, 14], [GROUND, GROUND, GROUND - 1.2, GROUND - 1.2, GROUND, GROUND],
                         "wall, bench, cut slope, crest")


@pytest.mark.parametrize("mode, start, design, wall, refused", [
    ("floor", 3.4, BENCH_AND_CUT, 2.0, (("cut-slope", 3.0), ("embankment-slope", 3.0))),
    ("cut-slope", 4.6, BENCH_AND_CUT, 2.0, (("floor", 5.0), ("embankment-slope", 5.0))),
    ("embankment-slope", 6.2, LONG_EMBANKMENT, None, (("floor", 6.2), ("cut-slope", 6.2))),
])
def test_each_shaping_mode_shapes_its_own_part_of_the_design(mode, start, design, wall, refused):
    """Seed Fig. 4: cut-slope, embankment-slope and floor shaping are motions of their own.
    Each starts on its own kind of design and is refused on another kind with what lies there;
    a pass stops at the foot of a wall of another kind (the floor pass on the bench, and the
    cut-slope pass, which goes on past its toe along the bench, both stop at the wall at 2.0 m
    instead of climbing it); the embankment pass goes on over its crest onto the level."""
    terrain = design.shifted(0.1)  # a thin layer left, as for a finishing pass
    plan = plan_pass(mode, start, 0.1, None, terrain, design, MACHINE)
    x = plan.path.x_m[indices(plan, "shaping")]
    assert x.max() == pytest.approx(start, abs=0.05)
    if wall is not None:
        assert wall - 1e-6 <= x.min() < wall + 0.05, x.min()
    else:
        assert x.min() < 4.0 - 0.5, x.min()  # past the crest (4.0 m) onto the level
    for other, x_other in refused:
        with pytest.raises(PlanningError, match=f"pass shapes .*; the design at the start x={x_other:.2f} m is"):
            plan_pass(other, x_other, 0.1, None, terrain, design, MACHINE)
