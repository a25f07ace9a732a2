"""`backhoe geo to-site | to-llh`: JGD2011 latitude/longitude/height <-> the site frame.

For integrators checking a GNSS setup against the site's control points: the plane
rectangular zone comes from the site file unless --zone is given; heights are orthometric on
the site side (H = h - N) and ellipsoidal on the GNSS side, N from the geoid model.
"""

from __future__ import annotations

import argparse
import json
import math
import sys

ZONE_HELP = ("Japan Plane Rectangular CS zone, 1-19 or I-XIX (EPSG:6669-6687); default: the "
             "site file's [site] zone")
GEOID_HELP = ("geoid model for N: gsigeo2011 (日本のジオイド2011, heights of 測地成果2011) or jpgeo2024 "
              "(ジオイド2024 with GSI's island datum corrections, heights of 測地成果2024, GSI's since "
              "April 2025); default: the site file's [site] geoid_model")


def register(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "geo",
        help="convert between GNSS latitude/longitude/height and site X/Y/H",
        description="Convert between JGD2011 geodetic coordinates (latitude, longitude in degrees, "
        "ellipsoidal height in metres, as an RTK receiver reports them on JGD2011) and the site "
        "frame: Japan Plane Rectangular CS with X = northing, Y = easting (Japanese axis order) "
        "and H = orthometric height = h - N, N the geoid height. Bad arguments exit with status 2; "
        "a point the geoid model does not cover exits with status 1. See docs/geodesy.md.",
    )
    actions = parser.add_subparsers(dest="geo_action", metavar="ACTION", required=True)

    to_site = actions.add_parser(
        "to-site",
        help="latitude, longitude, ellipsoidal height -> site X, Y, H",
        description="Site coordinates of a JGD2011 point: X northing and Y easting in metres in the "
        "zone, H = h - N orthometric height, with the geoid height N, the grid convergence gamma "
        "(from true north to grid north, clockwise; grid azimuth = true azimuth - gamma) and the "
        "point scale factor.",
    )
    to_site.add_argument("lat", type=float, metavar="LAT", help="latitude [deg], JGD2011, north positive")
    to_site.add_argument("lon", type=float, metavar="LON", help="longitude [deg], JGD2011, east positive")
    to_site.add_argument("h", type=float, metavar="H", help="ellipsoidal height h [m] above GRS80")
    _common(to_site, "print {x_m, y_m, h_m, geoid_m, convergence_rad, scale_factor, zone, epsg, geoid_model} as JSON")
    to_site.set_defaults(func=_to_site)

    to_llh = actions.add_parser(
        "to-llh",
        help="site X, Y, H -> latitude, longitude, ellipsoidal height",
        description="JGD2011 latitude and longitude in degrees and ellipsoidal height h = H + N of a "
        "site point given as X northing, Y easting and H orthometric height in metres.",
    )
    to_llh.add_argument("x", type=float, metavar="X", help="X [m], northing from the zone origin")
    to_llh.add_argument("y", type=float, metavar="Y", help="Y [m], easting from the zone origin")
    to_llh.add_argument("h", type=float, metavar="H", help="orthometric height H [m]")
    _common(to_llh, "print {lat_deg, lon_deg, h_m, geoid_m, convergence_rad, scale_factor, zone, epsg, geoid_model} as JSON")
    to_llh.set_defaults(func=_to_llh)


def _common(parser: argparse.ArgumentParser, json_help: str) -> None:
    parser.add_argument("--zone", metavar="N", default=None, help=ZONE_HELP)
    parser.add_argument("--geoid", metavar="MODEL", default=None, help=GEOID_HELP)
    parser.add_argument("--site", metavar="FILE", default=None,
                        help="site file for the default zone and geoid model (default: the shipped config/site.toml)")
    parser.add_argument("--json", action="store_true", help=json_help)


def _resolve(args: argparse.Namespace) -> tuple[int, str]:
    """(zone, geoid model) from the options, else from the site file."""
    from daemon.shared.errors import UsageError
    from daemon.shared.geometry import geodesy

    zone, model = args.zone, args.geoid
    if zone is None or model is None:
        from daemon.shared import settings

        site = settings.load_site_file(args.site).site
        zone = site.zone if zone is None else zone
        model = site.geoid_model if model is None else model
    try:
        number = geodesy.parse_zone(zone)
    except geodesy.ZoneError as exc:
        raise UsageError(f"--zone: {exc}") from exc
    if model not in geodesy.GEOID_MODELS:
        raise UsageError(f"--geoid {model!r}: expected one of {', '.join(geodesy.GEOID_MODELS)}")
    return number, model


def _finite(values, names) -> None:
    from daemon.shared.errors import UsageError

    for value, name in zip(values, names):
        if not math.isfinite(value):
            raise UsageError(f"{name} must be a finite number, got {value!r}")


def _zone_note(lat: float, lon: float, zone: int) -> None:
    from daemon.shared.geometry import geodesy

    if not geodesy.in_zone_area(lat, lon, zone):
        print(f"backhoe: note: lat {lat:.6f} lon {lon:.6f} lies outside the area of use of zone "
              f"{geodesy.zone_name(zone)} (EPSG:{geodesy.zone_epsg(zone)}); check --zone", file=sys.stderr)


def _to_site(args: argparse.Namespace) -> int:
    from daemon.shared.errors import UsageError
    from daemon.shared.geometry import geodesy

    _finite((args.lat, args.lon, args.h), ("LAT", "LON", "H"))
    if not -90.0 <= args.lat <= 90.0:
        raise UsageError(f"LAT {args.lat!r} must be within -90..90 degrees")
    if not -180.0 <= args.lon <= 180.0:
        raise UsageError(f"LON {args.lon!r} must be within -180..180 degrees")
    zone, model = _resolve(args)
    point = geodesy.to_site(args.lat, args.lon, args.h, zone, model)
    geoid_m = args.h - point.h_m
    factors = geodesy.grid_factors(args.lat, args.lon, zone)
    _zone_note(args.lat, args.lon, zone)
    if args.json:
        print(json.dumps({
            "x_m": point.x_m, "y_m": point.y_m, "h_m": point.h_m, "geoid_m": geoid_m,
            "convergence_rad": factors.convergence_rad, "scale_factor": factors.scale_factor,
            "zone": zone, "epsg": geodesy.zone_epsg(zone), "geoid_model": model,
        }))
    else:
        print(f"x_m={point.x_m:.4f} y_m={point.y_m:.4f} h_m={point.h_m:.4f}  (zone {geodesy.zone_name(zone)}, "
              f"EPSG:{geodesy.zone_epsg(zone)}; geoid N={geoid_m:.4f} m {model}; convergence "
              f"{math.degrees(factors.convergence_rad):+.6f} deg; scale factor {factors.scale_factor:.8f})")
    return 0


def _to_llh(args: argparse.Namespace) -> int:
    from daemon.shared.geometry import geodesy

    _finite((args.x, args.y, args.h), ("X", "Y", "H"))
    zone, model = _resolve(args)
    point = geodesy.to_llh(args.x, args.y, args.h, zone, model)
    geoid_m = point.h_m - args.h
    factors = geodesy.grid_factors(point.lat_deg, point.lon_deg, zone)
    if args.json:
        print(json.dumps({
            "lat_deg": point.lat_deg, "lon_deg": point.lon_deg, "h_m": point.h_m, "geoid_m": geoid_m,
            "convergence_rad": factors.convergence_rad, "scale_factor": factors.scale_factor,
            "zone": zone, "epsg": geodesy.zone_epsg(zone), "geoid_model": model,
        }))
    else:
        print(f"lat_deg={point.lat_deg:.9f} lon_deg={point.lon_deg:.9f} h_m={point.h_m:.4f}  (ellipsoidal; "
              f"zone {geodesy.zone_name(zone)}, EPSG:{geodesy.zone_epsg(zone)}; geoid N={geoid_m:.4f} m {model}; "
              f"convergence {math.degrees(factors.convergence_rad):+.6f} deg)")
    return 0
