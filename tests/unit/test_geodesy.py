"""Geodesy against published references: zone origins, GSI conversion examples, geoid heights,
round trips in every zone, refusals, and the `backhoe geo` command."""

from __future__ import annotations

import json
import math

import pytest

from daemon.cli import main
from daemon.shared.geometry import geodesy as g

# ----------------------------------------------------------------------------------------
# References

# The origins of zones I-XIX as published in MLIT Notice No. 9 of 10 January 2002
# (平成14年国土交通省告示第9号「平面直角座標系」, last amended by Notice No. 289 of 31 March
# 2010), text on GSI's site: https://www.gsi.go.jp/LAW/heimencho.html
# (zone: (latitude N, longitude E) as degrees, minutes).
NOTICE_ORIGINS_DM = {
    1: ((33, 0), (129, 30)),
    2: ((33, 0), (131, 0)),
    3: ((36, 0), (132, 10)),
    4: ((33, 0), (133, 30)),
    5: ((36, 0), (134, 20)),
    6: ((36, 0), (136, 0)),
    7: ((36, 0), (137, 10)),
    8: ((36, 0), (138, 30)),
    9: ((36, 0), (139, 50)),
    10: ((40, 0), (140, 50)),
    11: ((44, 0), (140, 15)),
    12: ((44, 0), (142, 15)),
    13: ((44, 0), (144, 15)),
    14: ((26, 0), (142, 0)),
    15: ((26, 0), (127, 30)),
    16: ((26, 0), (124, 0)),
    17: ((26, 0), (131, 0)),
    18: ((20, 0), (136, 0)),
    19: ((26, 0), (154, 0)),
}


def _dm(d: int, m: int) -> float:
    return d + m / 60.0


def _dms(d: int, m: int, s: float) -> float:
    return d + m / 60.0 + s / 3600.0


# GSI's worked example: the survey calculation site's "平面直角座標への換算" (bl2xy,
# https://vldb.gsi.go.jp/sokuchi/surveycalc/surveycalc/bl2xyf.html) shows the input example
# latitude 36°06'13.58925" longitude 140°05'16.27815" (GSI headquarters, Tsukuba); in zone IX
# the site gives X = 11543.6883 m, Y = 22916.2436 m (the result as reproduced, with the same
# input, in the public test suites of dash14/japan-plane-rectangular
# src/test/java/org/dash14/gis/JapanPlaneRectangularTest.java and
# dash14/ruby-japan-plane-rectangular test/japan_plane_rectangular_test.rb; the GSI page
# itself could not be read from here).
GSI_EXAMPLE = (9, _dms(36, 6, 13.58925), _dms(140, 5, 16.27815), 11543.6883, 22916.2436)

# Further results of the same GSI calculator, as recorded by those two test suites (each says
# "calculate at vldb.gsi.go.jp/sokuchi/surveycalc/surveycalc/bl2xyf.html"): secondary sources.
GSI_CALCULATOR_RESULTS = [
    (9, 35.658596, 139.745403, -37873.4184, -7961.3583),  # Tokyo Tower (ruby suite)
    (1, 32.890270, 129.013751, -12063.3920, -45493.3744),  # Nagasaki (ruby suite)
    (13, 44.005905, 144.270721, 656.2613, 1661.6215),  # Abashiri (ruby suite)
    (1, 33.190977, 129.917483, 21256.0449, 38927.1043),  # (java suite)
    (15, 26.160347222222224, 127.70422777777777, 17779.0104, 20416.9652),  # Naha (java suite)
]
# The calculator prints 4 decimals: a result within one unit of the last digit agrees.
PRINTED_M = 1e-4


# ----------------------------------------------------------------------------------------
# Zones


@pytest.mark.parametrize("zone", range(1, 20))
def test_each_zone_origin_maps_to_0_0(zone):
    (lat_d, lat_m), (lon_d, lon_m) = NOTICE_ORIGINS_DM[zone]
    lat, lon = _dm(lat_d, lat_m), _dm(lon_d, lon_m)
    assert g.ZONE_ORIGINS_DEG[zone] == pytest.approx((lat, lon), abs=1e-12)
    x, y = g.project(lat, lon, zone)
    assert abs(x) < 1e-6 and abs(y) < 1e-6
    back = g.unproject(0.0, 0.0, zone)
    assert back == pytest.approx((lat, lon), abs=1e-11)


@pytest.mark.parametrize("zone", range(1, 20))
def test_epsg_definition_matches_the_notice(zone):
    from pyproj import CRS

    crs = CRS.from_epsg(g.zone_epsg(zone))
    assert g.zone_epsg(zone) == 6668 + zone
    assert crs.name == f"JGD2011 / Japan Plane Rectangular CS {g.ROMAN[zone - 1]}"
    params = {p.name: p.value for p in crs.coordinate_operation.params}
    (lat_d, lat_m), (lon_d, lon_m) = NOTICE_ORIGINS_DM[zone]
    assert params["Latitude of natural origin"] == pytest.approx(_dm(lat_d, lat_m), abs=1e-12)
    assert params["Longitude of natural origin"] == pytest.approx(_dm(lon_d, lon_m), abs=1e-12)
    assert params["Scale factor at natural origin"] == g.CENTRAL_SCALE
    # Japanese axis order: first axis X to the north, second Y to the east.
    assert [(a.abbrev, a.direction) for a in crs.axis_info] == [("X", "north"), ("Y", "east")]


def test_parse_zone_accepts_numbers_and_roman_numerals():
    assert g.parse_zone(9) == 9
    assert g.parse_zone("9") == 9
    assert g.parse_zone("IX") == 9
    assert g.parse_zone(" ix ") == 9
    assert g.parse_zone("XIX") == 19
    assert [g.parse_zone(r) for r in g.ROMAN] == list(range(1, 20))
    assert g.zone_name(14) == "XIV"


@pytest.mark.parametrize("bad", [0, 20, -9, "0", "XX", "IIII", "", "nine", True, "9.5"])
def test_a_zone_out_of_range_is_refused(bad):
    with pytest.raises(g.ZoneError) as info:
        g.parse_zone(bad)
    assert "expected 1-19 or I-XIX" in str(info.value) and "\n" not in str(info.value)
    with pytest.raises(g.ZoneError):
        g.project(36.0, 140.0, bad)


# ----------------------------------------------------------------------------------------
# Published conversion examples


def test_gsi_worked_example_zone_ix():
    zone, lat, lon, x_ref, y_ref = GSI_EXAMPLE
    x, y = g.project(lat, lon, zone)
    assert abs(x - x_ref) <= PRINTED_M / 2 + 1e-9
    assert abs(y - y_ref) <= PRINTED_M / 2 + 1e-9
    # and back: the printed X/Y (rounded to 0.1 mm) land within 0.1 mm of the input point
    lat2, lon2 = g.unproject(x_ref, y_ref, zone)
    assert abs(lat2 - lat) * 111_000 < 1e-4 and abs(lon2 - lon) * 90_000 < 1e-4


@pytest.mark.parametrize("zone,lat,lon,x_ref,y_ref", GSI_CALCULATOR_RESULTS)
def test_gsi_calculator_results(zone, lat, lon, x_ref, y_ref):
    x, y = g.project(lat, lon, zone)
    assert abs(x - x_ref) <= PRINTED_M
    assert abs(y - y_ref) <= PRINTED_M


def test_axis_order_x_is_north_y_is_east():
    x0, y0 = g.project(36.0, 139.0 + 50 / 60, 9)
    x_north, y_north = g.project(36.01, 139.0 + 50 / 60, 9)
    x_east, y_east = g.project(36.0, 139.0 + 50 / 60 + 0.01, 9)
    assert x_north - x0 == pytest.approx(1109.5, abs=1.0) and abs(y_north - y0) < 1e-6
    assert y_east - y0 == pytest.approx(901.2, abs=1.0) and abs(x_east - x0) < 0.1


# ----------------------------------------------------------------------------------------
# Round trips


def _grid(zone):
    lat0, lon0 = g.ZONE_ORIGINS_DEG[zone]
    # offsets off the geoid grid's nodes (1' x 1.5'), so that a coastal point is not on the
    # edge between a cell with data and one without
    for dlat in (-1.5123, -0.7031, 0.0017, 0.3519, 1.4987):
        for dlon in (-1.2077, -0.5013, 0.0011, 0.2543, 1.1969):
            yield lat0 + dlat, lon0 + dlon


@pytest.mark.parametrize("zone", range(1, 20))
def test_round_trips_under_a_millimetre_in_every_zone(zone):
    worst_m = 0.0
    for lat, lon in _grid(zone):
        x, y = g.project(lat, lon, zone)
        lat2, lon2 = g.unproject(x, y, zone)
        err_m = math.hypot((lat2 - lat) * 111_320.0, (lon2 - lon) * 111_320.0 * math.cos(math.radians(lat)))
        x3, y3 = g.project(lat2, lon2, zone)
        worst_m = max(worst_m, err_m, math.hypot(x3 - x, y3 - y))
    for x, y in ((0.0, 0.0), (-120_000.0, 95_000.0), (150_000.0, -130_000.0), (12_345.678, -9_876.543)):
        lat, lon = g.unproject(x, y, zone)
        x2, y2 = g.project(lat, lon, zone)
        worst_m = max(worst_m, math.hypot(x2 - x, y2 - y))
    assert worst_m < 1e-3
    assert worst_m < 1e-6  # in fact PROJ's exact Gauss-Krueger does far better


def test_site_round_trips_with_heights_under_a_millimetre():
    done = 0
    for zone in range(1, 20):
        for lat, lon in _grid(zone):
            try:
                site = g.to_site(lat, lon, 123.456, zone)
            except g.OutsideGeoidError:
                continue  # at sea: the refusal itself is tested below
            back = g.to_llh(site.x_m, site.y_m, site.h_m, zone)
            assert abs(back.h_m - 123.456) < 1e-3
            assert math.hypot((back.lat_deg - lat) * 111_320.0, (back.lon_deg - lon) * 91_000.0) < 1e-3
            again = g.to_site(back.lat_deg, back.lon_deg, back.h_m, zone)
            assert math.dist((again.x_m, again.y_m, again.h_m), (site.x_m, site.y_m, site.h_m)) < 1e-3
            done += 1
    assert done > 150  # most of the grid points of the main islands' zones are on land


# ----------------------------------------------------------------------------------------
# Geoid heights

# GSIGEO2011 geoid heights from sources independent of japan-geoid's interpolation code:
# - PROJ with its own copy of the GSI grid (proj-data jp_gsi_gsigeo2011.tif), as recorded in
#   japan-geoid's test suite (ciscorn/japan-geoid japan-geoid-py/tests/test_simple.py,
#   "calculated with proj");
# - GSI's online geoid calculator (vldb.gsi.go.jp/sokuchi/surveycalc/geoid/calcgh/), as
#   recorded in ciscorn/japan-geoid src/gsi.rs ("Compare with the result of GSI's online
#   calculator"), printed to 4 decimals.
# No geoid height published by GSI for a named reference point could be found from here.
GSIGEO2011_PROJ = [
    (37.12378643088312, 138.2839817085188, 39.473870927576634),
    (43.06539278249951, 141.36199967724426, 31.900711175124826),
]
GSIGEO2011_GSI_CALCULATOR = [
    (43.12345, 141.12345, 32.8389),
    (26.212208125371717, 127.6791822004209, 31.4807),
]
# JPGEO2024 ("ジオイド2024日本とその周辺") against GSI's own geoid program, as recorded in
# ciscorn/japan-geoid src/gsi.rs; at these points GSI's 基準面補正量 is 0.
JPGEO2024_GSI = [
    (36.104394, 140.085365, 40.2920),
    (35.160410123, 139.615526456, 36.7434),
    (36.832842854, 138.215695342, 41.5903),
]


@pytest.mark.parametrize("lat,lon,n_ref", GSIGEO2011_PROJ)
def test_gsigeo2011_agrees_with_proj(lat, lon, n_ref):
    assert g.geoid_height_m(lat, lon) == pytest.approx(n_ref, abs=1e-5)


@pytest.mark.parametrize("lat,lon,n_ref", GSIGEO2011_GSI_CALCULATOR)
def test_gsigeo2011_agrees_with_gsi_calculator(lat, lon, n_ref):
    assert abs(g.geoid_height_m(lat, lon, "gsigeo2011") - n_ref) <= 0.5e-4 + 1e-9


@pytest.mark.parametrize("lat,lon,n_ref", JPGEO2024_GSI)
def test_jpgeo2024_agrees_with_gsi_program(lat, lon, n_ref):
    assert abs(g.geoid_height_m(lat, lon, "jpgeo2024") - n_ref) <= 0.5e-4 + 1e-9


def test_jpgeo2024_adds_the_island_datum_correction():
    # ciscorn/japan-geoid src/gsi.rs doc tests: JPGEO2024 29.3442 m and Hrefconv2024 0.6670 m at
    # this point of the Tokara islands; 測地成果2024 heights there use their sum.
    lat, lon = 28.314107779272373, 129.4724452614337
    assert g.geoid_height_m(lat, lon, "jpgeo2024") == pytest.approx(29.3442 + 0.6670, abs=1e-4)


def test_orthometric_height_is_ellipsoidal_minus_geoid():
    _, lat, lon, _, _ = GSI_EXAMPLE
    n = g.geoid_height_m(lat, lon)
    assert 40.0 < n < 40.4  # about 40.2 m at Tsukuba
    site = g.to_site(lat, lon, 100.0, 9)
    assert site.h_m == pytest.approx(100.0 - n, abs=1e-12)
    assert g.to_llh(site.x_m, site.y_m, site.h_m, 9).h_m == pytest.approx(100.0, abs=1e-6)


@pytest.mark.parametrize(
    "lat,lon,what",
    [
        (10.0, 10.0, "abroad, outside the grid"),
        (35.0, 141.5, "at sea off Chiba, a grid cell without data"),
        (24.2867, 153.9806, "Minamitorishima (zone XIX), east of the 150 E edge of GSIGEO2011"),
        (51.5, -0.12, "London"),
    ],
)
def test_points_outside_the_geoid_are_refused(lat, lon, what):
    with pytest.raises(g.OutsideGeoidError) as info:
        g.to_site(lat, lon, 50.0, 9)
    message = str(info.value)
    assert "\n" not in message and f"lat {lat:.9f} lon {lon:.9f}" in message and "GSIGEO2011" in message
    assert info.value.exit_status == 1


def test_to_llh_refuses_a_site_point_off_the_geoid():
    x, y = g.project(35.0, 141.5, 9)  # at sea
    with pytest.raises(g.OutsideGeoidError):
        g.to_llh(x, y, 0.0, 9)


def test_unknown_geoid_model_is_refused():
    with pytest.raises(g.GeodesyError, match="geoid model 'egm96'"):
        g.geoid_height_m(36.0, 140.0, "egm96")


@pytest.mark.parametrize("lat,lon", [(math.nan, 140.0), (36.0, math.inf), (91.0, 140.0), (36.0, 181.0)])
def test_bad_coordinates_are_refused(lat, lon):
    with pytest.raises(g.CoordinateError):
        g.project(lat, lon, 9)
    with pytest.raises(g.CoordinateError):
        g.to_site(lat, lon, 0.0, 9)


def test_non_finite_heights_and_plane_coordinates_are_refused():
    with pytest.raises(g.CoordinateError):
        g.to_site(36.1, 140.1, math.nan, 9)
    with pytest.raises(g.CoordinateError):
        g.to_llh(0.0, math.inf, 0.0, 9)
    with pytest.raises(g.CoordinateError):
        g.to_llh(0.0, 0.0, math.nan, 9)


def test_an_infinite_projection_result_is_an_error_not_a_value(monkeypatch):
    class Infinite:
        def transform(self, a, b, errcheck=False):
            return math.inf, math.inf

    monkeypatch.setattr(g, "_transformers", lambda zone: (Infinite(), Infinite()))
    with pytest.raises(g.ProjectionError, match="no finite result"):
        g.project(36.0, 140.0, 9)
    with pytest.raises(g.ProjectionError, match="no finite result"):
        g.unproject(0.0, 0.0, 9)


def test_proj_errors_become_one_line_projection_errors(monkeypatch):
    from pyproj.exceptions import ProjError

    class Failing:
        def transform(self, a, b, errcheck=False):
            raise ProjError("grid not found")

    monkeypatch.setattr(g, "_transformers", lambda zone: (Failing(), Failing()))
    with pytest.raises(g.ProjectionError, match="grid not found"):
        g.project(36.0, 140.0, 9)


def test_the_transformers_are_the_exact_zone_conversions_and_cached():
    forward, inverse = g._transformers(9)
    assert g._transformers(9) is g._transformers(9)
    assert forward.description == "Japan Plane Rectangular CS zone IX"
    assert inverse.description == "Inverse of Japan Plane Rectangular CS zone IX"
    proj = forward.to_proj4()
    assert "+proj=tmerc" in proj and "+k=0.9999" in proj and "+ellps=GRS80" in proj and "+lat_0=36" in proj
    assert "ballpark" not in proj.lower() and "geoidgrids" not in proj


# ----------------------------------------------------------------------------------------
# Grid convergence, scale factor, heading


def _meridian_grid_azimuth(lat, lon, zone):
    """Grid azimuth of true north at the point, from the projection itself."""
    x1, y1 = g.project(lat - 1e-5, lon, zone)
    x2, y2 = g.project(lat + 1e-5, lon, zone)
    return math.atan2(y2 - y1, x2 - x1)


@pytest.mark.parametrize("zone,dlat,dlon", [(9, 0.1, 0.25), (9, -0.5, -0.9), (11, 0.3, 1.1), (15, 0.2, -0.4), (2, 0.0, 0.0)])
def test_convergence_is_the_angle_from_true_to_grid_north(zone, dlat, dlon):
    lat0, lon0 = g.ZONE_ORIGINS_DEG[zone]
    lat, lon = lat0 + dlat, lon0 + dlon
    gamma = g.grid_factors(lat, lon, zone).convergence_rad
    # true north lies at grid azimuth -gamma (GSI's 真北方向角 is -gamma)
    assert _meridian_grid_azimuth(lat, lon, zone) == pytest.approx(-gamma, abs=1e-8)
    # and gamma ~ dlon sin(lat) (Gauss-Krueger series, leading terms)
    dl = math.radians(dlon)
    phi = math.radians(lat)
    e2 = 0.0066943800229
    eta2 = e2 / (1 - e2) * math.cos(phi) ** 2
    series = dl * math.sin(phi) * (1 + dl**2 * math.cos(phi) ** 2 / 3 * (1 + 3 * eta2 + 2 * eta2**2))
    assert gamma == pytest.approx(series, abs=2e-9)


def test_convergence_sign_east_and_west_of_the_central_meridian():
    lat0, lon0 = g.ZONE_ORIGINS_DEG[9]
    assert g.grid_factors(36.1, lon0 + 0.5, 9).convergence_rad > 0
    assert g.grid_factors(36.1, lon0 - 0.5, 9).convergence_rad < 0
    assert abs(g.grid_factors(36.1, lon0, 9).convergence_rad) < 1e-12
    # GSI example point: 0.14998 deg east of the meridian's north -> true north 8'59.9" west of grid north
    _, lat, lon, _, _ = GSI_EXAMPLE
    assert math.degrees(g.grid_factors(lat, lon, 9).convergence_rad) == pytest.approx(0.149977, abs=1e-6)


def test_scale_factor_is_0_9999_on_the_central_meridian_and_matches_ground_distances():
    from pyproj import Geod

    for zone in (1, 9, 13, 19):
        lat0, lon0 = g.ZONE_ORIGINS_DEG[zone]
        assert g.grid_factors(lat0 + 0.3, lon0, zone).scale_factor == pytest.approx(0.9999, abs=1e-9)
    geod = Geod(ellps="GRS80")
    lat, lon = 36.2, 139.0 + 50 / 60 + 1.1  # about 100 km east of the zone IX meridian
    k = g.grid_factors(lat, lon, 9).scale_factor
    d = 0.00005  # a step of about 7 m, centred on the point (k changes 2.5e-9 per metre here)
    x1, y1 = g.project(lat - d, lon - d, 9)
    x2, y2 = g.project(lat + d, lon + d, 9)
    _, _, ground_m = geod.inv(lon - d, lat - d, lon + d, lat + d)
    assert math.hypot(x2 - x1, y2 - y1) / ground_m == pytest.approx(k, abs=1e-8)
    assert 1.0 < k < 1.0002


def test_gnss_true_heading_to_grid_azimuth_and_back():
    lat, lon = 36.2, 140.6  # east of the zone IX meridian
    gamma = g.grid_factors(lat, lon, 9).convergence_rad
    assert gamma > 0
    assert g.grid_azimuth_rad(0.0, lat, lon, 9) == pytest.approx(2 * math.pi - gamma)
    assert g.grid_azimuth_rad(1.0, lat, lon, 9) == pytest.approx(1.0 - gamma)
    for az in (0.0, 0.5, 3.0, 6.2):
        grid = g.grid_azimuth_rad(az, lat, lon, 9)
        assert 0.0 <= grid < 2 * math.pi
        assert g.true_azimuth_rad(grid, lat, lon, 9) == pytest.approx(az % (2 * math.pi), abs=1e-12)
    # a heading measured toward a point 100 m away along the true azimuth lands on its grid bearing
    from pyproj import Geod

    lon2, lat2, _ = Geod(ellps="GRS80").fwd(lon, lat, 30.0, 100.0)
    x1, y1 = g.project(lat, lon, 9)
    x2, y2 = g.project(lat2, lon2, 9)
    assert math.atan2(y2 - y1, x2 - x1) == pytest.approx(g.grid_azimuth_rad(math.radians(30.0), lat, lon, 9), abs=2e-7)


def test_zone_area_hint():
    assert g.in_zone_area(36.1, 140.1, 9)
    assert not g.in_zone_area(43.0, 141.3, 9)  # Sapporo is zone XII
    assert g.in_zone_area(43.06, 141.35, 12)


# ----------------------------------------------------------------------------------------
# CLI


def _json(capsys):
    captured = capsys.readouterr()
    return json.loads(captured.out), captured.err


def test_cli_to_site_json(capsys):
    _, lat, lon, x_ref, y_ref = GSI_EXAMPLE
    assert main(["geo", "to-site", repr(lat), repr(lon), "100.0", "--zone", "IX", "--json"]) == 0
    out, err = _json(capsys)
    assert err == ""
    assert abs(out["x_m"] - x_ref) <= PRINTED_M and abs(out["y_m"] - y_ref) <= PRINTED_M
    assert out["geoid_m"] == pytest.approx(g.geoid_height_m(lat, lon), abs=1e-9)
    assert out["h_m"] == pytest.approx(100.0 - out["geoid_m"], abs=1e-9)
    assert out["zone"] == 9 and out["epsg"] == 6677 and out["geoid_model"] == "gsigeo2011"
    assert out["convergence_rad"] == pytest.approx(math.radians(0.149977), abs=1e-8)
    assert out["scale_factor"] == pytest.approx(0.99990647, abs=1e-8)


def test_cli_to_llh_json_inverts_to_site(capsys):
    _, lat, lon, x_ref, y_ref = GSI_EXAMPLE
    site = g.to_site(lat, lon, 100.0, 9)
    assert main(["geo", "to-llh", repr(site.x_m), repr(site.y_m), repr(site.h_m), "--zone", "9", "--json"]) == 0
    out, _ = _json(capsys)
    assert out["lat_deg"] == pytest.approx(lat, abs=1e-10)
    assert out["lon_deg"] == pytest.approx(lon, abs=1e-10)
    assert out["h_m"] == pytest.approx(100.0, abs=1e-6)
    assert out["geoid_m"] == pytest.approx(g.geoid_height_m(lat, lon), abs=1e-6)


def test_cli_plain_output_and_negative_coordinates(capsys):
    assert main(["geo", "to-llh", "-37873.4184", "-7961.3583", "20", "--zone", "9"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("lat_deg=35.658596") and "lon_deg=139.745403" in out and "zone IX, EPSG:6677" in out


def test_cli_zone_defaults_to_the_site_file(tmp_path, capsys):
    site = tmp_path / "site.toml"
    site.write_text('[site]\nname = "Naha"\nzone = 15\n')
    assert main(["geo", "to-site", "26.160347222222224", "127.70422777777777", "50", "--site", str(site), "--json"]) == 0
    out, _ = _json(capsys)
    assert out["zone"] == 15
    assert abs(out["x_m"] - 17779.0104) <= PRINTED_M and abs(out["y_m"] - 20416.9652) <= PRINTED_M
    # the shipped site file says zone IX
    assert main(["geo", "to-site", "36.1", "140.1", "50", "--json"]) == 0
    assert _json(capsys)[0]["zone"] == 9


def test_cli_geoid_option(capsys):
    assert main(["geo", "to-site", "36.104394", "140.085365", "100", "--zone", "9", "--geoid", "jpgeo2024", "--json"]) == 0
    out, _ = _json(capsys)
    assert out["geoid_model"] == "jpgeo2024" and abs(out["geoid_m"] - 40.2920) <= 0.5e-4


@pytest.mark.parametrize(
    "argv,needle",
    [
        (["geo", "to-site", "36", "140", "0", "--zone", "20"], "--zone: zone '20': expected 1-19 or I-XIX"),
        (["geo", "to-site", "36", "140", "0", "--zone", "XX"], "--zone: zone 'XX'"),
        (["geo", "to-llh", "0", "0", "0", "--zone", "0"], "--zone: zone '0'"),
        (["geo", "to-site", "95", "140", "0", "--zone", "9"], "LAT 95.0 must be within -90..90"),
        (["geo", "to-site", "36", "140", "nan", "--zone", "9"], "H must be a finite number"),
        (["geo", "to-llh", "inf", "0", "0", "--zone", "9"], "X must be a finite number"),
        (["geo", "to-site", "36", "140", "0", "--zone", "9", "--geoid", "egm96"], "--geoid 'egm96'"),
    ],
)
def test_cli_bad_input_is_one_line_and_status_2(argv, needle, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("backhoe: error: ") and needle in err[0]


def test_cli_point_outside_the_geoid_is_one_line_and_status_1(capsys):
    assert main(["geo", "to-site", "35.0", "141.5", "10", "--zone", "9", "--json"]) == 1
    captured = capsys.readouterr()
    assert captured.out == ""
    err = captured.err.strip().splitlines()
    assert err == ["backhoe: error: point lat 35.000000000 lon 141.500000000 is outside the GSIGEO2011 geoid "
                   "coverage (no geoid height there, so no orthometric height)"]


def test_cli_wrong_zone_gets_a_note(capsys):
    assert main(["geo", "to-site", "43.06", "141.35", "20", "--zone", "9"]) == 0
    assert "outside the area of use of zone IX" in capsys.readouterr().err


def test_cli_help_is_complete(capsys):
    for argv in (["geo", "--help"], ["geo", "to-site", "--help"], ["geo", "to-llh", "--help"]):
        with pytest.raises(SystemExit) as info:
            main(argv)
        assert info.value.code == 0
    out = capsys.readouterr().out
    for word in ("to-site", "to-llh", "--zone", "--json", "--site", "--geoid", "northing", "easting", "orthometric",
                 "ellipsoidal", "convergence"):
        assert word in out
