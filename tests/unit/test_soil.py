"""Soil resistance by depth and class, bucket fill, conservation, determinism (sim.soil)."""

from __future__ import annotations

import dataclasses
import math

import pytest

from sim.soil import SOIL_CLASSES, SoilModel, soil_class, wedge_factors
from sim.terrain import Terrain

ORDER = ["easy", "relatively-easy", "slightly-difficult", "difficult"]


def test_classes_follow_seed_table_2():
    ranges = [SOIL_CLASSES[n].dipper_range for n in ORDER]
    assert ranges == [(0.95, 1.0), (0.85, 0.90), (0.70, 0.80), (0.50, 0.70)]
    assert soil_class(4).name == "difficult" and soil_class("easy").number == 1
    with pytest.raises(ValueError):
        soil_class("mud")


def test_resistance_grows_with_depth_and_hardness():
    models = [SoilModel(SOIL_CLASSES[n], 1.045) for n in ORDER]
    for m in models:
        forces = [m.resistance_n(d) for d in (0.0, 0.1, 0.2, 0.4)]
        assert forces[0] == 0.0 and forces[1] < forces[2] < forces[3]
    at = [m.resistance_n(0.3) for m in models]
    assert at == sorted(at) and at[-1] > 5 * at[0]


def test_fundamental_earthmoving_equation_by_hand():
    # cohesionless, no adhesion, no surcharge: P = w gamma g d^2 N_gamma
    soil = dataclasses.replace(SOIL_CLASSES["easy"], cohesion_pa=0.0, adhesion_pa=0.0)
    m = SoilModel(soil, 1.0)
    f = m.factors(math.radians(45))
    assert m.resistance_n(0.5, math.radians(45)) == pytest.approx(soil.density_kg_m3 * 9.80665 * 0.25 * f.n_gamma)
    # McKyes' factors: N_q = 2 N_gamma by construction
    w = wedge_factors(math.radians(60), math.radians(30), math.radians(20))
    assert w.n_q == pytest.approx(2 * w.n_gamma) and 0 < w.beta_rad < math.pi / 2


def _dig(settings, sim_settings, soil, seconds=40.0, seed=1):
    from sim.lockstep import run_dig

    sim = dataclasses.replace(sim_settings, soil=dataclasses.replace(sim_settings.soil, soil_class=soil),
                              sim=dataclasses.replace(sim_settings.sim, seed=seed))
    return run_dig(settings, sim, seconds)


def test_material_is_conserved_within_one_percent(settings, sim_settings):
    s = _dig(settings, sim_settings, "relatively-easy").summary
    assert s["volume_removed_m3"] > 0.5
    assert s["truck_m3"] > 0.2
    assert s["conservation_error"] < 0.01
    assert s["grid_conservation_error"] < 0.01  # checked against the terrain grid itself
    total = s["bucket_m3"] + s["truck_m3"] + s["spilled_m3"]
    assert total == pytest.approx(s["volume_removed_m3"], rel=0.01)


def test_hard_soil_loads_the_cylinders_more(settings, sim_settings, monkeypatch):
    import sim.lockstep

    # the same cut in both (the scripted operator otherwise cuts shallower in hard soil, seed 3.7)
    monkeypatch.setattr(sim.lockstep, "DIG_DEPTH_M", {"easy": 0.35, "difficult": 0.35})
    easy = _dig(settings, sim_settings, "easy", 20.0).trace
    hard = _dig(settings, sim_settings, "difficult", 20.0).trace
    assert max(hard["soil_force_n"]) > max(easy["soil_force_n"])

    def pull_pressure(trace):  # the arm drives the horizontal pull (seed 3.5(2))
        p = [v for v, ph in zip(trace["pressure_mpa"]["arm"], trace["phase"]) if ph == "pull"]
        return sum(p) / len(p)

    assert pull_pressure(hard) > 1.2 * pull_pressure(easy)


def test_same_seed_same_run(settings, sim_settings):
    a = _dig(settings, sim_settings, "relatively-easy", 12.0, seed=5)
    b = _dig(settings, sim_settings, "relatively-easy", 12.0, seed=5)
    c = _dig(settings, sim_settings, "relatively-easy", 12.0, seed=6)
    assert a.trace["tip"] == b.trace["tip"] and a.summary["volume_removed_m3"] == b.summary["volume_removed_m3"]
    assert a.trace["tip"] != c.trace["tip"]


def test_terrain_carve_and_deposit_keep_volume():
    t = Terrain.flat(0.0, 0.0, 0.0, half_size_m=2.0, cell_m=0.1)
    v0 = t.volume_m3()
    cut = t.carve_edge(-0.5, 0.05, 0.5, 0.05, -0.2)
    assert cut == pytest.approx(10 * 0.01 * 0.2, rel=0.15)
    assert v0 - t.volume_m3() == pytest.approx(cut)
    t.deposit(1.0, 1.0, cut)
    assert t.volume_m3() == pytest.approx(v0)


def test_the_terrain_ceiling_bounds_the_ground_nearby_after_cuts_and_deposits():
    import numpy as np

    t = Terrain.flat(0.0, 0.0, 10.0, half_size_m=5.0, cell_m=0.1)
    t.heights_m[60:62, 40:42] = 13.0  # a pillar, then the ceiling refreshed
    t.refresh_ceiling()
    xs, ys = t.axes()
    near = [(x, y) for x in np.linspace(-4.9, 4.9, 60) for y in np.linspace(-4.9, 4.9, 60)]

    def bound_holds():
        for x, y in near:
            i0, i1 = max(int((x + 5.0) / 0.1) - 8, 0), int((x + 5.0) / 0.1) + 9
            j0, j1 = max(int((y + 5.0) / 0.1) - 8, 0), int((y + 5.0) / 0.1) + 9
            if t.ceiling(x, y) < t.heights_m[i0:i1, j0:j1].max():
                return False
        return True

    assert bound_holds()
    assert t.ceiling(-4.0, -4.0) == 10.0  # far from the pillar: the flat ground, not the top
    t.deposit(-3.0, 3.0, 0.5)  # a heap raises it where it lies
    assert bound_holds() and t.ceiling(-3.0, 3.0) > 10.0
    t.carve_edge(1.0, -1.0, 1.0, 1.0, 9.0)  # a cut leaves it an upper bound
    assert bound_holds()


def test_the_simulator_and_the_planner_have_table_2s_classes_and_ranges():
    from daemon.planning.soil import SOIL_CLASSES as PLANNED
    from daemon.shared.soil import TABLE_2

    assert list(SOIL_CLASSES) == [c.name for c in TABLE_2] == [c.name for c in PLANNED]
    for row, planned in zip(TABLE_2, PLANNED):
        assert SOIL_CLASSES[row.name].dipper_range == (row.kd_min, row.kd_max) == (planned.kd_min, planned.kd_max)
