"""TIN heights and sections, volumes, terrain cuts, design protection and the boom-plane section,
against cases computed by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from daemon.shared.geometry.frames import BodyFrame, BodyPoint, BoomFoot, MachinePose
from daemon.shared.geometry.profile import Polyline
from daemon.shared.product_model import protection, section, volumes
from daemon.shared.product_model.terrain import EdgeSweep, TerrainGrid
from daemon.shared.product_model.tin import Tin, grid_tin

# A trench along Y: profile in X (northing) 0..8 m, floor 2 m down between X = 3 and 5.
TRENCH_X = np.array([0.0, 2.0, 3.0, 5.0, 6.0, 8.0])
TRENCH_H = np.array([10.0, 10.0, 8.0, 8.0, 10.0, 10.0])


def trench(y_max: float = 10.0) -> Tin:
    y = np.arange(0.0, y_max + 0.5, 1.0)
    return grid_tin(TRENCH_X, y, np.repeat(TRENCH_H[:, None], len(y), axis=1), "trench")


def test_heights_on_a_plane_are_exact_and_nan_outside():
    x, y = np.linspace(0, 10, 11), np.linspace(0, 20, 9)
    tin = grid_tin(x + 1000.0, y + 2000.0, 5.0 + 0.1 * x[:, None] + 0.2 * y[None, :])
    rng = np.random.default_rng(1)
    px, py = rng.uniform(0, 10, 500), rng.uniform(0, 20, 500)
    np.testing.assert_allclose(tin.heights_at(px + 1000.0, py + 2000.0), 5.0 + 0.1 * px + 0.2 * py, atol=1e-9)
    assert math.isnan(tin.height_at(999.0, 2005.0)) and math.isnan(tin.height_at(1005.0, 2020.5))
    assert tin.height_at(1010.0, 2020.0) == pytest.approx(5.0 + 1.0 + 4.0)  # on the corner


def test_section_along_north_has_the_profile_vertices():
    pieces = trench().section(0.0, 5.0, 0.0, -1.0, 9.0)
    assert len(pieces) == 1
    s, h = pieces[0]
    np.testing.assert_allclose(s, TRENCH_X, atol=1e-9)
    np.testing.assert_allclose(h, TRENCH_H, atol=1e-9)


def test_oblique_section_crosses_break_lines_where_hand_computed():
    az = math.radians(30.0)
    s, h = trench(20.0).section(0.0, 2.0, az, 0.0, 8.0 / math.cos(az))[0]
    # X = s cos 30: the break lines X = 2, 3, 5, 6 are crossed at s = X / cos 30
    for xb in (2.0, 3.0, 5.0, 6.0):
        assert np.min(np.abs(s - xb / math.cos(az))) < 1e-9
    np.testing.assert_allclose(h, np.interp(s * math.cos(az), TRENCH_X, TRENCH_H), atol=1e-9)
    assert np.all(np.diff(s) > 0)


def test_section_reports_separate_pieces_across_a_hole():
    x, y = np.arange(0.0, 11.0), np.arange(0.0, 3.0)
    h = np.full((len(x), len(y)), 4.0)
    h[4:7, :] = np.nan  # no triangles between X = 3 and 7
    s_pieces = grid_tin(x, y, h).section(0.0, 1.0, 0.0, 0.0, 10.0)
    assert [(p[0][0], p[0][-1]) for p in s_pieces] == [(0.0, 3.0), (7.0, 10.0)]


def flat_terrain(h_m: float = 10.0, cell_m: float = 0.5) -> TerrainGrid:
    return TerrainGrid(0.0, 0.0, cell_m, np.full((int(8 / cell_m), int(10 / cell_m)), h_m))


def test_cut_fill_of_the_trench_by_hand():
    design = trench()
    # trapezoid: floor 2 m + top 4 m, depth 2 m -> 6 m^2; times 10 m of trench
    vol = volumes.cut_fill(flat_terrain(), design)
    assert vol.cut_m3 == pytest.approx(60.0, abs=1e-9) and vol.fill_m3 == pytest.approx(0.0, abs=1e-12)
    assert vol.area_m2 == pytest.approx(80.0) and vol.max_cut_m == pytest.approx(2.0)
    # half of it in a box, and in a polygon
    assert volumes.volume_to_dig_m3(flat_terrain(), design, region=(0, 8, 0, 5)) == pytest.approx(30.0)
    square = np.array([[2.0, 0.0], [6.0, 0.0], [6.0, 4.0], [2.0, 4.0]])
    assert volumes.volume_to_dig_m3(flat_terrain(), design, region=square) == pytest.approx(24.0)
    # over-dig the floor by 0.5 m: 0.5 x 2 x 10 = 10 m^3 of fill, the floor's cut (2 x 2 x 10) gone
    t = flat_terrain()
    xx, _ = t.centres()
    t.h_m[(xx > 3) & (xx < 5)] = 7.5
    vol = volumes.cut_fill(t, design)
    assert vol.fill_m3 == pytest.approx(10.0) and vol.cut_m3 == pytest.approx(20.0)
    assert vol.max_fill_m == pytest.approx(0.5)


def test_cut_swept_edge_lowers_the_swept_cells_only():
    t = flat_terrain(cell_m=0.5)
    # edge from Y = 4 to 6 (2 m wide) at H 9.5, dragged from X = 1 to X = 3
    left = np.array([[1.0, 4.0, 9.5], [3.0, 4.0, 9.5]])
    right = np.array([[1.0, 6.0, 9.5], [3.0, 6.0, 9.5]])
    cut = t.cut_swept_edge(left, right)
    assert len(cut.cells) == 16 and cut.volume_m3 == pytest.approx(2.0)
    assert t.height_at(2.0, 5.0) == pytest.approx(9.5) and t.height_at(0.5, 5.0) == pytest.approx(10.0)
    # a second pass higher up cuts nothing; one sloping down from 9.5 to 8.5 lowers linearly
    assert len(t.cut_swept_edge(left + [0, 0, 0.2], right + [0, 0, 0.2]).cells) == 0
    left2 = np.array([[1.0, 4.0, 9.5], [3.0, 4.0, 8.5]])
    right2 = np.array([[1.0, 6.0, 9.5], [3.0, 6.0, 8.5]])
    t.cut_swept_edge(left2, right2)
    assert t.h_m[5, 9] == pytest.approx(9.5 - 0.5 * (2.75 - 1.0))


def test_an_edge_sweep_gathered_sample_by_sample_lowers_the_terrain_only_when_cut():
    t = flat_terrain(cell_m=0.5)
    sweep = EdgeSweep(t)
    before = t.h_m.copy()
    # the edge of the test above, dragged from X = 1 to X = 3 in ten ticks
    for x in np.linspace(1.0, 3.0, 10):
        sweep.add([x, 4.0, 9.5], [x, 6.0, 9.5])
    assert sweep.samples == 10 and np.array_equal(t.h_m, before)  # nothing lowered while the pass runs
    cut = sweep.cut()
    assert len(cut.cells) == 16 and cut.volume_m3 == pytest.approx(2.0)
    assert t.height_at(2.0, 5.0) == pytest.approx(9.5)
    # the sweep starts again empty: the next pass's first sample joins nothing of the last one
    assert sweep.samples == 0 and len(sweep.cut().cells) == 0
    sweep.add([3.0, 4.0, 9.0], [3.0, 6.0, 9.0])
    sweep.add([1.0, 4.0, 9.0], [1.0, 6.0, 9.0])
    assert sweep.cut().volume_m3 == pytest.approx(16 * 0.25 * 0.5)  # the same 16 cells, half a metre lower


def test_a_bucket_plunging_straight_down_cuts_the_cells_under_its_edge():
    t = flat_terrain(cell_m=0.5)
    # the edge from Y = 4 to 6 at X = 2.1 goes down from 10 to 9 without moving in plan
    left = np.array([[2.1, 4.0, 10.0], [2.1, 4.0, 9.5], [2.1, 4.0, 9.0]])
    right = np.array([[2.1, 6.0, 10.0], [2.1, 6.0, 9.5], [2.1, 6.0, 9.0]])
    cut = t.cut_swept_edge(left, right)
    assert len(cut.cells) == 4  # the four cells whose centres (X 2.25) lie under the edge
    assert t.h_m[4, 9] == pytest.approx(9.0) and t.h_m[3, 9] == pytest.approx(10.0)  # centre X 2.25 cut, 1.75 not


def test_terrain_from_points_and_grid_file(tmp_path):
    rng = np.random.default_rng(2)
    x, y = rng.uniform(0, 4, 4000), rng.uniform(0, 4, 4000)
    g = TerrainGrid.from_points(x, y, 3.0 + 0.5 * x, 0.5, extent=(0, 4, 0, 4))
    assert g.shape == (8, 8)
    np.testing.assert_allclose(g.h_m[:, 0], 3.0 + 0.5 * g.x_centres(), atol=0.05)
    g.save(tmp_path / "t.npz", zone=9)
    back = TerrainGrid.load(tmp_path / "t.npz", site_zone=9)
    assert back.same_layout(g) and np.array_equal(back.h_m, g.h_m)
    from daemon.shared.product_model import DesignFileError

    with pytest.raises(DesignFileError, match="zone 9 but the site file says zone 10"):
        TerrainGrid.load(tmp_path / "t.npz", site_zone=10)


def test_terrain_from_las(tmp_path):
    laspy = pytest.importorskip("laspy")
    header = laspy.LasHeader(point_format=3, version="1.2")
    header.scales = np.array([0.001, 0.001, 0.001])
    header.offsets = np.array([22000.0, 11000.0, 0.0])
    las = laspy.LasData(header)
    rng = np.random.default_rng(3)
    east, north = 22600.0 + rng.uniform(0, 5, 3000), 11530.0 + rng.uniform(0, 5, 3000)
    las.x, las.y, las.z = east, north, 25.0 + 0.1 * (north - 11530.0)
    las.write(str(tmp_path / "g.las"))
    g = TerrainGrid.from_las(tmp_path / "g.las", 0.5, axes="EN")
    # the Japanese X is the LAS y (northing): height rises along the grid's first axis
    assert g.x0_m == pytest.approx(11530.0) and g.y0_m == pytest.approx(22600.0)
    assert g.height_at(11534.0, 22602.0) == pytest.approx(25.4, abs=0.03)


# ----------------------------------------------------------------------------------------
# Design protection

def test_the_triangles_near_a_box_are_those_listed_in_the_cells_it_touches():
    """`Tin.triangles_near` (design protection's patches, in the tick) reads a run of the
    index per row of cells: for random boxes over a random TIN, partly or wholly off it, the
    same sorted ids as the cells' lists gathered cell by cell, and every triangle whose plan
    box meets the box among them."""
    rng = np.random.default_rng(4)
    pts = np.column_stack([rng.uniform(0, 60, 300), rng.uniform(0, 40, 300), rng.uniform(0, 3, 300)])
    tri = [(i, i + 1, i + 20) for i in range(279) if i % 20 != 19] + [(i + 1, i + 21, i + 20) for i in range(279) if i % 20 != 19]
    pts[:, 0] = np.repeat(np.arange(15) * 4.0, 20)[:300] + rng.uniform(0, 0.5, 300)
    pts[:, 1] = np.tile(np.arange(20) * 2.0, 15)[:300] + rng.uniform(0, 0.5, 300)
    tin = Tin(pts + (5000.0, 7000.0, 0.0), np.array(tri), cell_m=1.7)
    ox, oy = tin.origin_xy
    xy = tin.points_xyh[tin.triangles][:, :, :2]
    for _ in range(3000):
        x0, y0 = rng.uniform(4990, 5065), rng.uniform(6990, 7045)
        box = (x0, x0 + rng.uniform(0, 12), y0, y0 + rng.uniform(0, 12))
        near = tin.triangles_near(*box)
        c = tin.cell_m
        i0, i1 = max(int((box[0] - ox) // c), 0), min(int((box[1] - ox) // c), tin.ni - 1)
        j0, j1 = max(int((box[2] - oy) // c), 0), min(int((box[3] - oy) // c), tin.nj - 1)
        cells = [i * tin.nj + j for i in range(i0, i1 + 1) for j in range(j0, j1 + 1)]
        by_cell = np.unique(tin._gather(np.array(cells, dtype=np.int64))) if cells else np.empty(0, dtype=np.int64)
        assert near.dtype == np.int64 and np.array_equal(near, by_cell)
        meets = (xy[:, :, 0].min(axis=1) <= box[1]) & (xy[:, :, 0].max(axis=1) >= box[0]) \
            & (xy[:, :, 1].min(axis=1) <= box[3]) & (xy[:, :, 1].max(axis=1) >= box[2])
        assert set(np.flatnonzero(meets)) <= set(near.tolist())


FOOT = BoomFoot(boom_foot_forward_m=0.15, boom_foot_height_m=1.95)


def test_clearance_above_below_and_on_a_slope():
    flat = grid_tin(np.arange(0, 11.0), np.arange(0, 11.0), np.full((11, 11), 8.0))
    prot = protection.DesignProtection(flat, 1.0, 0.8)
    assert prot.clearance_site(np.array([[5.0, 5.0, 8.5]])).distance_m == pytest.approx(0.5)
    c = prot.clearance_site(np.array([[5.0, 5.0, 8.5], [5.0, 6.0, 7.7]]))
    assert c.distance_m == pytest.approx(-0.3) and c.overdig_m == pytest.approx(0.3) and c.sample == 1
    # 1:1 slope rising to the north: 1 m straight above it is 1/sqrt(2) m from it
    slope = grid_tin(np.arange(0, 11.0), np.arange(0, 11.0), np.repeat(np.arange(0, 11.0)[:, None], 11, axis=1))
    c = protection.DesignProtection(slope, 1.0, 0.8).clearance_site(np.array([[5.0, 5.0, 6.0]]))
    assert c.distance_m == pytest.approx(1.0 / math.sqrt(2.0)) and c.vertical_m == pytest.approx(1.0)
    # outside the design: uncovered, no constraint
    c = prot.clearance_site(np.array([[50.0, 5.0, 0.0]]))
    assert c.uncovered == 1 and math.isnan(c.distance_m)


@pytest.mark.parametrize("use_native", [True, False], ids=["c", "numpy"])
def test_distance_matches_brute_force_on_a_bumpy_tin(use_native):
    if use_native and protection._native is None:
        pytest.skip("design protection's C build is absent (no C compiler at install)")
    x, y = np.arange(0, 6.0, 0.5), np.arange(0, 6.0, 0.5)
    rng = np.random.default_rng(4)
    tin = grid_tin(x, y, 5.0 + 0.3 * rng.standard_normal((len(x), len(y))))
    prot = protection.DesignProtection(tin, 1.0, 0.8)
    prot.use_native = use_native
    u, v = np.meshgrid(np.linspace(0, 1, 41), np.linspace(0, 1, 41))
    keep = u + v <= 1
    u, v = u[keep], v[keep]
    dense = np.concatenate([tin.points_xyh[a] * (1 - uu - vv) + tin.points_xyh[b] * uu + tin.points_xyh[c] * vv
                            for (a, b, c) in tin.triangles for uu, vv in [(u[:, None], v[:, None])]])
    for p in rng.uniform([1.5, 1.5, 4.6], [4.5, 4.5, 5.6], (12, 3)):
        got = prot.clearance_site(p[None, :])
        brute = np.sqrt(((dense - p) ** 2).sum(axis=1)).min()
        assert abs(got.distance_m) <= brute + 1e-9 and abs(got.distance_m) == pytest.approx(brute, abs=0.01)


def ridge_design(ridge_y: float) -> Tin:
    x = np.arange(0.0, 12.0, 1.0)
    y = np.array([-6.0, ridge_y - 0.25, ridge_y, ridge_y + 0.25, 6.0])
    h = np.tile(np.array([8.0, 8.0, 9.0, 8.0, 8.0]), (len(x), 1))
    return grid_tin(x, y, h)


def test_ridge_under_one_corner_of_the_edge_is_seen():
    # facing grid north, the bucket's left (+y) is grid west (-Y): left corner at Y = -0.5
    frame = BodyFrame(MachinePose(0.0, 0.0, 10.0, heading_rad=0.0), FOOT)
    prot = protection.DesignProtection(ridge_design(-0.5), width_m=1.0, bottom_length_m=0.8)
    tip_x, phi = 6.0, -math.pi / 2  # bucket pointing down, heel above the tip
    tip_z = 9.3 - frame.pin.h_m
    c = prot.clearance(frame, tip_x, tip_z, phi)
    assert c.distance_m == pytest.approx(0.3, abs=1e-9)
    assert c.point_xyh[1] == pytest.approx(-0.5) and c.sample == 0  # the left corner of the cutting edge
    # the tip alone is 1.3 m above the flat part under it and sqrt(0.5^2 + 0.3^2) from the ridge's crest
    tip = frame.to_site(BodyPoint(tip_x, 0.0, tip_z))
    alone = prot.clearance_site(np.array([[tip.x_m, tip.y_m, tip.h_m]]))
    assert alone.vertical_m == pytest.approx(1.3) and alone.distance_m == pytest.approx(math.hypot(0.5, 0.3))


def test_rolled_machine_tilts_the_edge_and_the_low_corner_counts():
    roll = math.radians(5.0)
    frame = BodyFrame(MachinePose(0.0, 0.0, 10.0, heading_rad=0.0, roll_rad=roll), FOOT)
    flat = grid_tin(np.arange(0, 12.0), np.arange(-6, 7.0), np.full((12, 13), 8.0))
    prot = protection.DesignProtection(flat, width_m=1.2, bottom_length_m=0.8)
    tip_x, tip_z, phi = 6.0, -2.5, -math.pi / 2
    centre = frame.to_site(BodyPoint(tip_x, 0.0, tip_z)).h_m
    c = prot.clearance(frame, tip_x, tip_z, phi)
    # right side down: the right corner (y = -w/2) is 0.6 sin(5 deg) lower than the centre
    assert c.distance_m == pytest.approx(centre - 8.0 - 0.6 * math.sin(roll), abs=1e-9)
    assert c.sample == prot.n_across - 1


def test_overdig_is_negative():
    frame = BodyFrame(MachinePose(0.0, 0.0, 10.0, heading_rad=0.0), FOOT)
    flat = grid_tin(np.arange(0, 12.0), np.arange(-6, 7.0), np.full((12, 13), 8.0))
    c = protection.DesignProtection(flat, 1.0, 0.8).clearance(frame, 6.0, 7.9 - frame.pin.h_m, -math.pi / 2)
    assert c.distance_m == pytest.approx(-0.1) and c.overdig_m == pytest.approx(0.1)


def test_the_c_build_and_numpy_give_the_same_clearances():
    """Design protection's arithmetic runs in C (`_clearance.c`) where it was built and in numpy
    otherwise: the same figures, bit for bit, for bucket poses around a bumpy design and its
    edges (points outside it included), one at a time and several at once."""
    if protection._native is None:
        pytest.skip("design protection's C build is absent (no C compiler at install): it runs in numpy")
    x, y = np.arange(0.0, 12.0, 0.7), np.arange(0.0, 12.0, 0.9)
    rng = np.random.default_rng(7)
    tin = grid_tin(x + 11000.0, y + 22000.0, 5.0 + 0.4 * rng.standard_normal((len(x), len(y))))
    native, numpy_ = (protection.DesignProtection(tin, 1.2, 0.8) for _ in range(2))
    numpy_.use_native = False
    poses = []
    for _ in range(400):
        pose = MachinePose(11000.0 + rng.uniform(-2, 14), 22000.0 + rng.uniform(-2, 14), 8.0, rng.uniform(0, 6.3),
                           rng.uniform(-1, 1), rng.normal(0, 0.05), rng.normal(0, 0.05))
        poses.append((BodyFrame(pose, FOOT), rng.uniform(3, 9), rng.uniform(-6.5, -2), rng.uniform(-3.5, 0.0)))
    for pose in poses:
        assert native.clearance(*pose) == numpy_.clearance(*pose) or math.isnan(native.clearance(*pose).distance_m)
        pts = pose[0].to_site_array(native.samples_body(*pose[1:]))
        a, b = native.clearance_site(pts), numpy_.clearance_site(pts)
        assert (a == b) or (math.isnan(a.distance_m) and math.isnan(b.distance_m) and a.uncovered == b.uncovered)
    assert native.clearances(poses[:7]) == [native.clearance(*p) for p in poses[:7]]
    covered = [native.clearance(*p) for p in poses if math.isfinite(native.clearance(*p).distance_m)]
    assert len(covered) > 100 and min(c.distance_m for c in covered) < 0.0 < max(c.distance_m for c in covered)


@pytest.mark.parametrize("use_native", [True, False], ids=["c", "numpy"])
def test_clearance_agrees_with_the_samples_placed_by_hand(use_native):
    """`clearance` at a pose and `clearance_site` of the same samples placed with
    `BodyFrame.to_site_array` agree (to the rounding of the two ways of placing them)."""
    if use_native and protection._native is None:
        pytest.skip("design protection's C build is absent (no C compiler at install)")
    prot = protection.DesignProtection(ridge_design(0.3), width_m=1.0, bottom_length_m=0.8)
    prot.use_native = use_native
    frame = BodyFrame(MachinePose(0.0, 0.0, 10.0, heading_rad=0.1, swing_rad=0.05, roll_rad=0.02), FOOT)
    for tip_z in (-1.5, -1.2, -0.9):
        a = prot.clearance(frame, 6.0, tip_z, -2.0)
        b = prot.clearance_site(frame.to_site_array(prot.samples_body(6.0, tip_z, -2.0)))
        assert a.sample == b.sample and a.distance_m == pytest.approx(b.distance_m, abs=1e-12)


def test_the_patch_of_the_design_is_kept_while_the_bucket_stays_in_it():
    """The per-triangle arithmetic is done for a patch around the bucket and kept while the
    bucket moves within it: a bucket creeping along the design builds a patch about every
    PATCH_MARGIN_M, not every query; one far away gets its own, and the near one is kept."""
    flat = grid_tin(np.arange(0, 40.0), np.arange(-6, 7.0), np.full((40, 13), 8.0))
    prot = protection.DesignProtection(flat, 1.0, 0.8)
    frame = BodyFrame(MachinePose(0.0, 0.0, 10.0, heading_rad=0.0), FOOT)
    for i in range(301):  # 6 m along X in 2 cm steps
        # bucket pointing down: its tip is its lowest sample
        assert prot.clearance(frame, 3.0 + 0.02 * i, -2.5, -math.pi / 2).distance_m == pytest.approx(frame.pin.h_m - 2.5 - 8.0, abs=1e-9)
    assert 3 <= prot.patches_built <= 6
    built = prot.patches_built
    far = BodyFrame(MachinePose(25.0, 0.0, 10.0, heading_rad=0.0), FOOT)
    for _ in range(3):
        prot.clearance(frame, 9.0, -2.5, -math.pi / 2)
        prot.clearance(far, 6.0, -2.5, -math.pi / 2)
    assert prot.patches_built == built + 1


def test_the_c_build_and_numpy_sweep_the_same_cells_to_the_same_heights():
    """The cutting edge's sweep (`EdgeSweep.add`, every tick of a pass) runs in C where it was
    built and in numpy otherwise: a winding, tilted edge path over a grid sweeps the same
    cells to the same heights, bit for bit, and cuts the terrain alike."""
    from daemon.shared.product_model import terrain as terrain_mod

    if terrain_mod._native is None:
        pytest.skip("the C build is absent (no C compiler at install): the sweep runs in numpy")
    grids = [TerrainGrid(1000.0, 2000.0, 0.1, np.full((120, 120), 25.0)) for _ in range(2)]
    sweeps = [EdgeSweep(grids[0]), EdgeSweep(grids[1], use_native=False)]
    assert sweeps[0].use_native and not sweeps[1].use_native
    rng = np.random.default_rng(3)
    x, y, h = 1002.0, 2002.0, 24.7
    for k in range(900):
        az = 0.6 + 0.5 * math.sin(k / 150.0)
        x, y, h = x + 0.008 * math.cos(az), y + 0.008 * math.sin(az), h + rng.normal(0.0, 0.002)
        left = (x - 0.5 * math.sin(az), y + 0.5 * math.cos(az), h)
        right = (x + 0.5 * math.sin(az), y - 0.5 * math.cos(az), h - 0.02)
        for sweep in sweeps:
            sweep.add(left, right)
    assert np.array_equal(sweeps[0].lowest, sweeps[1].lowest) and np.isfinite(sweeps[0].lowest).sum() > 500
    cuts = [sweep.cut() for sweep in sweeps]
    assert np.array_equal(cuts[0].cells, cuts[1].cells) and cuts[0].volume_m3 == cuts[1].volume_m3 > 0.0
    assert np.array_equal(grids[0].h_m, grids[1].h_m)


def test_the_bucket_s_height_above_the_terrain_is_the_same_in_c_and_numpy_and_by_hand():
    """The bucket's height above the machine's terrain (`TerrainGrid.least_height_above`,
    judged twice a tick while the work keeps the bucket out of the ground) runs in C where it
    was built and in numpy otherwise: for tilted frames over a bumpy grid with holes without
    data, points off the grid and NaN points, the same figure bit for bit (None alike where no
    point has ground under it), and the figure a point-by-point reading of `lowest_at` gives."""
    from daemon.shared.product_model import terrain as terrain_mod

    if terrain_mod._native is None:
        pytest.skip("the C build is absent (no C compiler at install): the terrain is read in numpy")
    rng = np.random.default_rng(11)
    h = 20.0 + 0.3 * rng.standard_normal((70, 50))
    h[10:14, 20:26] = np.nan
    grid = TerrainGrid(5000.0, 7000.0, 0.2, h)
    seen = {"none": 0, "some": 0}
    for k in range(3000):
        pose = MachinePose(5000.0 + rng.uniform(2, 12), 7000.0 + rng.uniform(2, 8), 20.5, rng.uniform(0, 6.3),
                           rng.uniform(-1, 1), rng.normal(0, 0.05), rng.normal(0, 0.05))
        frame = BodyFrame(pose, FOOT)
        n = int(rng.integers(1, 25))
        x, y, z = rng.uniform(-2, 12, n), rng.uniform(-0.6, 0.6, n), rng.uniform(-3, 1, n)
        if k % 5 == 0:
            x[0] = np.nan
        c, py = grid.least_height_above(frame, x, y, z), grid.least_height_above(frame, x, y, z, use_native=False)
        assert c == py or (c is None and py is None)
        sites = [frame.to_site(BodyPoint(*p)) for p in zip(x, y, z)]
        by_hand = [s.h_m - grid.lowest_at(s.x_m, s.y_m)[0] for s in sites]
        by_hand = [a for a in by_hand if math.isfinite(a)]
        assert (c is None) == (not by_hand)
        if by_hand:
            assert c == pytest.approx(min(by_hand), abs=1e-12)
        seen["none" if c is None else "some"] += 1
    assert seen["none"] > 50 and seen["some"] > 1000


# ----------------------------------------------------------------------------------------
# Boom plane section


def test_boom_plane_section_of_the_example_trench_is_a_planning_polyline():
    from daemon.shared.product_model import example
    from daemon.shared.product_model.landxml import read_landxml

    s = read_landxml("config/example-design.xml", 9).surface()
    design = Tin(s.points_xyh, s.triangles)
    pose = MachinePose(example.MACHINE_X_M, example.MACHINE_Y_M, example.GROUND_H_M, example.MACHINE_HEADING_RAD)
    frame = BodyFrame(pose, FOOT)
    terrain = TerrainGrid.from_tin(design, 0.25)
    cut = section.boom_plane_section(frame, design, terrain, 0.0, 12.0)
    assert isinstance(cut.design, Polyline) and isinstance(cut.terrain, Polyline)
    pin_h = example.GROUND_H_M + FOOT.boom_foot_height_m
    # floor 2 m down from u = 3.5 to 5.5 ahead of the swing centre; x is from the boom foot pin
    assert cut.design.z_at(4.5 - 0.15) == pytest.approx(23.0 - pin_h, abs=1e-9)
    assert cut.design.z_at(3.25 - 0.15) == pytest.approx(24.0 - pin_h, abs=1e-9)
    assert cut.design.z_at(6.5 - 0.15) == pytest.approx(24.0 - pin_h, abs=1e-9)
    for xv in (3.35, 3.5 - 0.15, 5.5 - 0.15, 7.5 - 0.15):
        assert np.min(np.abs(cut.design.x_m - xv)) < 1e-9
    assert cut.terrain.z_at(4.5 - 0.15) == pytest.approx(23.0 - pin_h, abs=1e-6)


def test_boom_plane_section_with_roll_follows_the_leaning_plane():
    roll = math.radians(4.0)
    frame = BodyFrame(MachinePose(0.0, 0.0, 10.0, heading_rad=0.3, roll_rad=roll), FOOT)
    slope = grid_tin(np.arange(-10, 21.0), np.arange(-10, 21.0), 5.0 + 0.2 * np.arange(-10, 21.0)[None, :].repeat(31, 0))
    cut = section.boom_plane_section(frame, slope, None, 0.0, 8.0)
    for xv in (1.0, 4.0, 7.5):
        z = cut.design.z_at(xv)
        site = frame.to_site(BodyPoint(xv, 0.0, z))
        assert site.h_m == pytest.approx(slope.height_at(site.x_m, site.y_m), abs=1e-6)
