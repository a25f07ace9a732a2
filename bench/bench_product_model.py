"""Product model: sections and design protection on 100 000 triangles, loading 1 000 000.

Section of a 100 000-triangle TIN along the boom plane, design protection per tick, and loading
a 1 000 000-triangle J-LandXML file (time and peak memory, in a child process).

The TINs are a bumpy grid of about 0.45 m triangles over 100 m x 110 m (100 000 triangles) and
over 316 m x 316 m (1 000 000), generated in a temporary directory. The section is 16 m of the
boom plane (x -2..14 m), design and terrain are the same TIN here; protection samples 15 points
(5 across the cutting edge and bottom, 3 along). quick=True loads the 100 000-triangle file
instead of the 1 000 000 one.
"""

from __future__ import annotations

import math
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from bench import Figure

LOADER = """
import resource, sys, time
t0 = time.perf_counter()
from daemon.shared.product_model.landxml import read_landxml
from daemon.shared.product_model.tin import Tin
t1 = time.perf_counter()
s = read_landxml(sys.argv[1], 9).surface()
t2 = time.perf_counter()
Tin(s.points_xyh, s.triangles)
t3 = time.perf_counter()
print(t2 - t1, t3 - t2, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, len(s.triangles))
"""


def _bumpy(n_side_i: int, n_side_j: int, spacing_m: float = 0.45):
    from daemon.shared.product_model.tin import grid_triangles

    x = 11500.0 + np.arange(n_side_i) * spacing_m
    y = 22600.0 + np.arange(n_side_j) * spacing_m
    h = 25.0 + 0.4 * np.sin(0.3 * (x[:, None] - x[0])) * np.cos(0.2 * (y[None, :] - y[0]))
    return grid_triangles(x, y, h)


def _median_us(fn, calls: int) -> float:
    fn()
    samples = []
    for _ in range(calls):
        t0 = time.perf_counter_ns()
        fn()
        samples.append((time.perf_counter_ns() - t0) / 1000.0)
    return statistics.median(samples)


def run(quick: bool) -> list[Figure]:
    from daemon.shared.geometry.frames import BodyFrame, BoomFoot, MachinePose
    from daemon.shared.product_model.landxml import TinSurface, write_landxml
    from daemon.shared.product_model.protection import DesignProtection
    from daemon.shared.product_model.section import boom_plane_section
    from daemon.shared.product_model.tin import Tin

    calls = 200 if quick else 2000
    pts, tri = _bumpy(224, 224)  # 2 * 223 * 223 = 99 458 triangles
    t0 = time.perf_counter()
    tin = Tin(pts, tri, "bench")
    build_ms = (time.perf_counter() - t0) * 1e3
    foot = BoomFoot(0.15, 1.95)
    pose = MachinePose(11550.0, 22650.0, 25.0, heading_rad=math.radians(37.0))
    frame = BodyFrame(pose, foot)
    section_us = _median_us(lambda: tin.section(frame.pin.x_m, frame.pin.y_m, frame.x_azimuth_rad, -2.0, 14.0), calls)
    plane_us = _median_us(lambda: boom_plane_section(frame, tin, tin, -2.0, 14.0), calls)
    prot = DesignProtection(tin, 1.045, 0.8)
    protect_us = _median_us(lambda: prot.clearance(frame, 6.0, -2.2, -2.0), calls)

    side = 224 if quick else 708  # 2 * 707^2 = 999 698 triangles
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "big.xml"
        p, t = _bumpy(side, side)
        t0 = time.perf_counter()
        write_landxml(path, [TinSurface("big", p, t)], 9, date_iso="2025-01-01", time_iso="00:00:00")
        write_s = time.perf_counter() - t0
        size_mb = path.stat().st_size / 1e6
        del p, t
        out = subprocess.run([sys.executable, "-c", LOADER, str(path)], capture_output=True, text=True, check=True)
        parse_s, index_s, rss_mb, n_tri = out.stdout.split()
    label = f"{int(n_tri):,}-triangle file ({size_mb:.0f} MB)"
    return [
        Figure("TIN build with index, 99 458 triangles", build_ms, "ms"),
        Figure("section along 16 m of a 99 458-triangle TIN (median)", section_us, "us", "< 1000 us"),
        Figure("boom-plane section, design + terrain -> Polylines", plane_us, "us"),
        Figure("design protection, 15 bucket samples (median)", protect_us, "us", "well under 1000 us"),
        Figure(f"write {label}", write_s, "s"),
        Figure(f"read_landxml {label}", float(parse_s), "s"),
        Figure(f"index that TIN", float(index_s), "s"),
        Figure("peak RSS of the loading process (maxrss)", float(rss_mb), "MB"),
    ]
