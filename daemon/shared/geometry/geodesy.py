"""Geodesy of the site frame: JGD2011 geodetic coordinates <-> Japan Plane Rectangular CS.

Owns:

- the 19 zones (I-XIX, EPSG:6669-6687) with their origins, and `parse_zone` for the forms an
  integrator types ("9", "IX", "ix");
- `project` / `unproject`: JGD2011 latitude/longitude (EPSG:6668) <-> plane X/Y, in the
  Japanese axis order: X = northing, Y = easting, metres, (0, 0) at the zone origin; pyproj
  does the Gauss-Krueger projection and its Transformers are built once per zone and kept;
- `geoid_height_m`: the geoid height N from the GSI geoid model (japan-geoid, embedded grid,
  no network), so that orthometric H = h - N for an ellipsoidal height h;
- `to_site` / `to_llh`: the two together, lat/lon/h <-> site X/Y/H;
- `grid_factors`: the grid (meridian) convergence and the point scale factor of the
  projection at a point, and `grid_azimuth_rad` / `true_azimuth_rad` to turn a GNSS true
  heading into a grid azimuth in the site frame and back.

Nothing here returns a guess. A point outside the geoid model's grid (at sea, abroad, some
remote islands), a zone that does not exist, a coordinate that is not a finite number in range,
or a projection that PROJ cannot carry out exactly (an infinite result, a missing grid, a
"ballpark" operation) raises a `GeodesyError` with one line naming the point and the reason.

Sign convention of the grid convergence (`GridFactors.convergence_rad`, gamma): the angle from
true north to grid north, clockwise positive, as PROJ reports it. East of a zone's central
meridian gamma > 0 (grid north lies clockwise of true north; the meridian through the point
leans toward the central meridian as it goes north). Hence

    grid azimuth = true azimuth - gamma            (both clockwise from their north)

GSI's "真北方向角" (the angle at the point from the grid X axis to true north, clockwise) is
-gamma: negative east of the central meridian, as Japanese survey practice has it.

Pure: no clock, no I/O beyond loading the embedded geoid grid once, no asyncio.
"""

from __future__ import annotations

import functools
import math
import threading
from dataclasses import dataclass

from daemon.shared.errors import BackhoeError
from daemon.shared.geometry.frames import SitePoint

# ----------------------------------------------------------------------------------------
# Zones

ROMAN = ("I", "II", "III", "IV", "V", "VI", "VII", "VIII", "IX", "X",
         "XI", "XII", "XIII", "XIV", "XV", "XVI", "XVII", "XVIII", "XIX")

# Origins of the zones (latitude, longitude of the origin; the longitude is the central
# meridian), degrees, as fixed by MLIT Notice No. 9 of 2002 (平成14年国土交通省告示第9号,
# 平面直角座標系). The scale factor on the central meridian is 0.9999 in every zone.
ZONE_ORIGINS_DEG: dict[int, tuple[float, float]] = {
    1: (33.0, 129.5),
    2: (33.0, 131.0),
    3: (36.0, 132.0 + 10.0 / 60.0),
    4: (33.0, 133.5),
    5: (36.0, 134.0 + 20.0 / 60.0),
    6: (36.0, 136.0),
    7: (36.0, 137.0 + 10.0 / 60.0),
    8: (36.0, 138.5),
    9: (36.0, 139.0 + 50.0 / 60.0),
    10: (40.0, 140.0 + 50.0 / 60.0),
    11: (44.0, 140.25),
    12: (44.0, 142.25),
    13: (44.0, 144.25),
    14: (26.0, 142.0),
    15: (26.0, 127.5),
    16: (26.0, 124.0),
    17: (26.0, 131.0),
    18: (20.0, 136.0),
    19: (26.0, 154.0),
}
CENTRAL_SCALE = 0.9999
GEOGRAPHIC_EPSG = 6668  # JGD2011 geographic 2D (latitude, longitude)

# Geoid models this module can use. "gsigeo2011": 日本のジオイド2011 (GSIGEO2011) Ver.2.2, the
# model of 測地成果2011 heights. "jpgeo2024": ジオイド2024日本とその周辺 plus GSI's 基準面補正
# parameters for the islands with their own mean sea level (Hrefconv2024): the heights of
# 測地成果2024, GSI's height results since 1 April 2025. Both ship inside japan-geoid.
GEOID_MODELS = ("gsigeo2011", "jpgeo2024")
_GEOID_LOADERS = {"gsigeo2011": "load_embedded_gsigeo2011", "jpgeo2024": "load_embedded_jpgeo2024_hrefconv2024"}
_GEOID_NAMES = {"gsigeo2011": "GSIGEO2011", "jpgeo2024": "JPGEO2024+Hrefconv2024"}


class GeodesyError(BackhoeError):
    """A conversion between geodetic and site coordinates that cannot be done exactly."""


class ZoneError(GeodesyError):
    """A plane rectangular zone that does not exist."""


class CoordinateError(GeodesyError):
    """A coordinate that is not a finite number in its range."""


class OutsideGeoidError(GeodesyError):
    """A point where the geoid model has no geoid height."""


class ProjectionError(GeodesyError):
    """PROJ could not project the point exactly."""


def parse_zone(value: int | str) -> int:
    """The zone number 1..19 for 9, "9", "IX" or "ix"; `ZoneError` for anything else."""
    if isinstance(value, bool):
        raise ZoneError(f"zone {value!r}: expected 1-19 or I-XIX")
    if isinstance(value, int):
        number = value
    else:
        text = str(value).strip().upper()
        if text.isdigit():
            number = int(text)
        elif text in ROMAN:
            number = ROMAN.index(text) + 1
        else:
            raise ZoneError(f"zone {value!r}: expected 1-19 or I-XIX (Japan Plane Rectangular CS)")
    if number not in ZONE_ORIGINS_DEG:
        raise ZoneError(f"zone {value!r}: expected 1-19 or I-XIX (Japan Plane Rectangular CS)")
    return number


def zone_epsg(zone: int | str) -> int:
    """EPSG code of the zone's projected CRS: 6669 for I ... 6687 for XIX."""
    return GEOGRAPHIC_EPSG + parse_zone(zone)


def zone_name(zone: int | str) -> str:
    """'IX' for zone 9."""
    return ROMAN[parse_zone(zone) - 1]


# ----------------------------------------------------------------------------------------
# Checks

def _where(lat_deg: float, lon_deg: float) -> str:
    return f"lat {lat_deg:.9f} lon {lon_deg:.9f}"


def _check_latlon(lat_deg: float, lon_deg: float) -> None:
    if not (math.isfinite(lat_deg) and math.isfinite(lon_deg)):
        raise CoordinateError(f"point lat {lat_deg!r} lon {lon_deg!r}: latitude and longitude must be finite numbers")
    if not -90.0 <= lat_deg <= 90.0:
        raise CoordinateError(f"point {_where(lat_deg, lon_deg)}: latitude must be within -90..90 degrees")
    if not -180.0 <= lon_deg <= 180.0:
        raise CoordinateError(f"point {_where(lat_deg, lon_deg)}: longitude must be within -180..180 degrees")


def _check_finite(names_values: tuple[tuple[str, float], ...], what: str) -> None:
    for name, value in names_values:
        if not math.isfinite(value):
            raise CoordinateError(f"{what}: {name} must be a finite number, got {value!r}")


# ----------------------------------------------------------------------------------------
# Projection (pyproj)

@functools.lru_cache(maxsize=None)
def _transformers(zone: int):
    """(forward, inverse) Transformers for one zone, built once: building one costs
    milliseconds, using one microseconds. pyproj (>= 3.1) makes each usable from any thread."""
    from pyproj import Transformer
    from pyproj.exceptions import ProjError

    target = GEOGRAPHIC_EPSG + zone
    try:
        # No ballpark operation and only the best one: should PROJ ever route this through
        # something other than the exact zone conversion, building fails instead.
        forward = Transformer.from_crs(GEOGRAPHIC_EPSG, target, allow_ballpark=False, only_best=True)
        inverse = Transformer.from_crs(target, GEOGRAPHIC_EPSG, allow_ballpark=False, only_best=True)
    except ProjError as exc:
        raise ProjectionError(f"zone {ROMAN[zone - 1]} (EPSG:{target}): PROJ has no exact operation: {exc}") from exc
    expected = f"Japan Plane Rectangular CS zone {ROMAN[zone - 1]}"
    for op, name in ((forward, expected), (inverse, f"Inverse of {expected}")):
        if op.description != name or (op.accuracy not in (0.0, -1.0)):
            raise ProjectionError(f"zone {ROMAN[zone - 1]} (EPSG:{target}): PROJ chose {op.description!r}, "
                                  f"not the zone's conversion")
    return forward, inverse


@functools.lru_cache(maxsize=None)
def _factor_proj(zone: int):
    from pyproj import CRS, Proj

    return Proj(CRS.from_epsg(GEOGRAPHIC_EPSG + zone))


def prepare(zone: int | str, geoid_model: str = "gsigeo2011") -> None:
    """Load now what the conversions of a zone and geoid model load on first use (pyproj
    and its transformers, the geoid grid: tens of milliseconds), so that the first GNSS fix
    does not pay for it inside a control tick."""
    number = parse_zone(zone)
    _transformers(number)
    _factor_proj(number)
    _geoid(geoid_model)


def project(lat_deg: float, lon_deg: float, zone: int | str) -> tuple[float, float]:
    """(X northing, Y easting) [m] in the zone for JGD2011 latitude/longitude [deg]."""
    from pyproj.exceptions import ProjError

    number = parse_zone(zone)
    _check_latlon(lat_deg, lon_deg)
    forward, _ = _transformers(number)
    try:
        # EPSG axis order on both sides: (lat, lon) in, (X north, Y east) out.
        x_m, y_m = forward.transform(lat_deg, lon_deg, errcheck=True)
    except ProjError as exc:
        raise ProjectionError(f"point {_where(lat_deg, lon_deg)}: zone {ROMAN[number - 1]} projection failed: {exc}") from exc
    if not (math.isfinite(x_m) and math.isfinite(y_m)):
        raise ProjectionError(f"point {_where(lat_deg, lon_deg)}: zone {ROMAN[number - 1]} projection gave no finite result")
    return x_m, y_m


def unproject(x_m: float, y_m: float, zone: int | str) -> tuple[float, float]:
    """(latitude, longitude) [deg] JGD2011 for plane X northing / Y easting [m] in the zone."""
    from pyproj.exceptions import ProjError

    number = parse_zone(zone)
    _check_finite((("X", x_m), ("Y", y_m)), f"site point X {x_m!r} Y {y_m!r}")
    _, inverse = _transformers(number)
    try:
        lat_deg, lon_deg = inverse.transform(x_m, y_m, errcheck=True)
    except ProjError as exc:
        raise ProjectionError(f"site point X {x_m:.4f} Y {y_m:.4f}: zone {ROMAN[number - 1]} inverse projection failed: {exc}") from exc
    if not (math.isfinite(lat_deg) and math.isfinite(lon_deg)):
        raise ProjectionError(f"site point X {x_m:.4f} Y {y_m:.4f}: zone {ROMAN[number - 1]} inverse projection gave no finite result")
    return lat_deg, lon_deg


def in_zone_area(lat_deg: float, lon_deg: float, zone: int | str, margin_deg: float = 0.05) -> bool:
    """Whether the point lies in the bounding box of the zone's EPSG area of use (widened by
    `margin_deg`): a hint that the zone was chosen right, not a rule (a site on a prefecture
    border may use its neighbour's zone)."""
    west, south, east, north = _area_bounds(parse_zone(zone))
    return (south - margin_deg <= lat_deg <= north + margin_deg) and (west - margin_deg <= lon_deg <= east + margin_deg)


@functools.lru_cache(maxsize=None)
def _area_bounds(zone: int) -> tuple[float, float, float, float]:
    from pyproj import CRS

    return tuple(CRS.from_epsg(GEOGRAPHIC_EPSG + zone).area_of_use.bounds)


# ----------------------------------------------------------------------------------------
# Grid convergence and scale

@dataclass(frozen=True)
class GridFactors:
    """Projection factors at a point.

    convergence_rad: gamma, from true north to grid north, clockwise positive (> 0 east of the
    central meridian); grid azimuth = true azimuth - gamma.
    scale_factor: grid distance / ellipsoid distance at the point (0.9999 on the central
    meridian, about 1.0001 some 130 km east or west of it)."""

    convergence_rad: float
    scale_factor: float


def grid_factors(lat_deg: float, lon_deg: float, zone: int | str) -> GridFactors:
    """Grid convergence and point scale factor of the zone's projection at lat/lon [deg]."""
    number = parse_zone(zone)
    _check_latlon(lat_deg, lon_deg)
    factors = _factor_proj(number).get_factors(lon_deg, lat_deg, errcheck=True)
    gamma_rad = math.radians(factors.meridian_convergence)
    scale = factors.meridional_scale  # conformal: equals the parallel scale
    if not (math.isfinite(gamma_rad) and math.isfinite(scale)):
        raise ProjectionError(f"point {_where(lat_deg, lon_deg)}: zone {ROMAN[number - 1]} has no finite grid factors there")
    return GridFactors(convergence_rad=gamma_rad, scale_factor=scale)


def grid_azimuth_rad(true_azimuth_rad: float, lat_deg: float, lon_deg: float, zone: int | str) -> float:
    """Grid azimuth in [0, 2 pi) (clockwise from grid north, the site +X axis) of a direction
    whose true azimuth (clockwise from true north, as a GNSS heading) is given, at lat/lon."""
    gamma = grid_factors(lat_deg, lon_deg, zone).convergence_rad
    return (true_azimuth_rad - gamma) % (2.0 * math.pi)


def true_azimuth_rad(grid_azimuth: float, lat_deg: float, lon_deg: float, zone: int | str) -> float:
    """Inverse of `grid_azimuth_rad`: true azimuth in [0, 2 pi) of a grid azimuth at lat/lon."""
    gamma = grid_factors(lat_deg, lon_deg, zone).convergence_rad
    return (grid_azimuth + gamma) % (2.0 * math.pi)


# ----------------------------------------------------------------------------------------
# Geoid (japan-geoid)

_geoid_lock = threading.Lock()
_geoids: dict[str, object] = {}


def _geoid(model: str):
    if model not in GEOID_MODELS:
        raise GeodesyError(f"geoid model {model!r}: expected one of {', '.join(GEOID_MODELS)}")
    grid = _geoids.get(model)
    if grid is None:
        with _geoid_lock:
            grid = _geoids.get(model)
            if grid is None:
                import japan_geoid

                grid = getattr(japan_geoid, _GEOID_LOADERS[model])()
                _geoids[model] = grid
    return grid


def geoid_height_m(lat_deg: float, lon_deg: float, model: str = "gsigeo2011") -> float:
    """Geoid height N [m] above the GRS80 ellipsoid at JGD2011 lat/lon [deg], bilinear in the
    model's grid as GSI's own program does it. `OutsideGeoidError` where the model has no value
    (outside its grid, or a grid cell without data: at sea and at some remote islands)."""
    _check_latlon(lat_deg, lon_deg)
    n_m = _geoid(model).get_height(lon_deg, lat_deg)  # japan-geoid takes (lon, lat)
    if not math.isfinite(n_m):
        raise OutsideGeoidError(f"point {_where(lat_deg, lon_deg)} is outside the {_GEOID_NAMES[model]} geoid "
                                f"coverage (no geoid height there, so no orthometric height)")
    return n_m


# ----------------------------------------------------------------------------------------
# Both together

@dataclass(frozen=True)
class GeodeticPoint:
    """JGD2011 latitude and longitude [deg] and ellipsoidal height h [m] (GRS80)."""

    lat_deg: float
    lon_deg: float
    h_m: float


def to_site(lat_deg: float, lon_deg: float, h_m: float, zone: int | str, geoid_model: str = "gsigeo2011") -> SitePoint:
    """Site point (X northing, Y easting, H = h - N orthometric) [m] for JGD2011 lat/lon [deg]
    and ellipsoidal height h [m]."""
    _check_finite((("h", h_m),), f"point {_where(lat_deg, lon_deg)}")
    x_m, y_m = project(lat_deg, lon_deg, zone)
    return SitePoint(x_m, y_m, h_m - geoid_height_m(lat_deg, lon_deg, geoid_model))


def to_llh(x_m: float, y_m: float, h_m: float, zone: int | str, geoid_model: str = "gsigeo2011") -> GeodeticPoint:
    """JGD2011 lat/lon [deg] and ellipsoidal height h = H + N [m] for a site point (X northing,
    Y easting, H orthometric) [m]."""
    _check_finite((("H", h_m),), f"site point X {x_m!r} Y {y_m!r}")
    lat_deg, lon_deg = unproject(x_m, y_m, zone)
    return GeodeticPoint(lat_deg, lon_deg, h_m + geoid_height_m(lat_deg, lon_deg, geoid_model))
