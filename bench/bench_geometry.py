"""Geodesy and frame conversions: cost per call (medians of batches, one core).

Geodesy: GNSS lat/lon/h -> site X/Y/H with the zone's Transformer already built (pyproj
projection plus the GSIGEO2011 geoid height), its inverse, the projection alone, the grid
factors (convergence and scale, for the heading), and the one-off cost of building a zone's
Transformers. Frames: one site -> body conversion with the pose's rotation built each time, the
conversion alone with the rotation reused, the bucket tip's site pose, the swing angle through
a point and the antenna lever arm. A 10 ms tick does one GNSS conversion (at most) and a few
frame conversions.
"""

from __future__ import annotations

import statistics
import time

from bench import Figure


def _median_us(fn, calls: int, batch: int = 50) -> float:
    fn()
    samples = []
    for _ in range(max(1, calls // batch)):
        t0 = time.perf_counter_ns()
        for _ in range(batch):
            fn()
        samples.append((time.perf_counter_ns() - t0) / batch / 1000.0)
    return statistics.median(samples)


def run(quick: bool) -> list[Figure]:
    from daemon.shared.geometry import frames as fr
    from daemon.shared.geometry import geodesy as geo

    calls = 2_000 if quick else 50_000
    lat, lon, h = 36.103774791666666, 140.08785504166664, 100.0  # GSI's example point, zone IX
    geo.to_site(lat, lon, h, 9)  # loads the geoid grid once
    builds = []
    for zone in (9, 1, 12):
        geo._transformers.cache_clear()
        t0 = time.perf_counter()
        geo._transformers(zone)
        builds.append((time.perf_counter() - t0) * 1e3)
    geo._transformers(9)
    site = geo.to_site(lat, lon, h, 9)
    foot = fr.BoomFoot(boom_foot_forward_m=0.15, boom_foot_height_m=1.95)
    pose = fr.MachinePose(site.x_m, site.y_m, site.h_m, heading_rad=0.7, swing_rad=0.3, pitch_rad=0.03, roll_rad=-0.02)
    frame = fr.BodyFrame(pose, foot)
    point = fr.SitePoint(site.x_m + 5.0, site.y_m - 2.0, site.h_m - 1.0)
    arm = fr.LeverArm(forward_m=-1.0, left_m=1.0, up_m=3.0)

    return [
        Figure("geodesy: to_site (projection + geoid), cached Transformer", _median_us(lambda: geo.to_site(lat, lon, h, 9), calls), "us"),
        Figure("geodesy: to_llh (inverse projection + geoid)", _median_us(lambda: geo.to_llh(site.x_m, site.y_m, site.h_m, 9), calls), "us"),
        Figure("geodesy: projection alone", _median_us(lambda: geo.project(lat, lon, 9), calls), "us"),
        Figure("geodesy: grid convergence and scale factor", _median_us(lambda: geo.grid_factors(lat, lon, 9), calls), "us"),
        Figure("geodesy: build one zone's Transformers (once per zone)", statistics.median(builds), "ms"),
        Figure("frames: site -> body, rotation built each call", _median_us(lambda: fr.site_to_body(point, pose, foot), calls), "us"),
        Figure("frames: site -> body, rotation reused (BodyFrame)", _median_us(lambda: frame.to_body(point), calls), "us"),
        Figure("frames: bucket tip site pose", _median_us(lambda: fr.tip_pose(6.0, -1.0, -1.2, pose, foot), calls), "us"),
        Figure("frames: swing angle through a point", _median_us(lambda: fr.swing_to_point(point, pose), calls), "us"),
        Figure("frames: swing centre from antenna (lever arm)",
               _median_us(lambda: fr.swing_centre_from_antenna(point, arm, 0.7, 0.3, 0.03, -0.02), calls), "us"),
    ]
