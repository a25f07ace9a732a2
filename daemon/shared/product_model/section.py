"""The vertical section of design and terrain in the boom plane (seed 3.1), for planning.

Seed 3.1: the product model is defined in the site frame and cut by the vertical cross section
that contains the machine and the excavation start point; in that plane the design boundary
becomes a line the boom/arm control follows. Here that line is a
`daemon.shared.geometry.profile.Polyline` z(x) in the body frame (x forward from the boom foot pin along
the plane's horizontal, z up from it), the type `plan_pass(terrain=..., design=...)` takes.

`boom_plane_section(frame, design, terrain)` cuts the surfaces with the boom plane of a
`BodyFrame`: body point (x, 0, z) is at site pin + x ex + z ez. With the machine level (no roll)
that plane is vertical, z = H - H_pin, and the section is exact: its vertices are where the
plane crosses the TIN's triangle edges. With roll the plane leans, a point at depth z lies
z tan(lean) to the side of the vertical through the x axis; the section is then refined by a
fixed-point iteration on a 0.25 m spacing (it converges at the rate slope x tan(lean)).

`line_section` is the site-frame form used by the CLI: distance s along a line through a point
with a grid azimuth, height H.

A surface that the plane crosses in several separate pieces (holes, the design's outline) gives
all pieces in `*_pieces`; the `Polyline` is the longest piece (planning extends it level beyond
its ends).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from daemon.shared.geometry.profile import Polyline
from daemon.shared.product_model import ProductModelError

REFINE_STEP_M = 0.25


@dataclass(frozen=True)
class BoomPlaneSection:
    """Design and terrain in the boom plane, body frame; None where the plane misses a surface."""

    design: Polyline | None
    terrain: Polyline | None
    design_pieces: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)
    terrain_pieces: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)


def line_section(surface, x0_m: float, y0_m: float, azimuth_rad: float, s0_m: float, s1_m: float):
    """Pieces (s_m, h_m) of the vertical section of a `Tin` or `TerrainGrid` along the line
    through site (x0, y0) with grid azimuth `azimuth_rad` (clockwise from grid north)."""
    return surface.section(x0_m, y0_m, azimuth_rad, s0_m, s1_m)


def _plane_pieces(surface, frame, x_min_m: float, x_max_m: float):
    pin = frame.pin
    ex, ez = frame.ex, frame.ez
    azimuth = math.atan2(ex[1], ex[0])
    pieces = surface.section(pin.x_m, pin.y_m, azimuth, x_min_m, x_max_m)
    lean = math.hypot(ez[0], ez[1])
    out = []
    for s, h in pieces:
        if lean < 1e-9:
            out.append((s, (h - pin.h_m) / ez[2]))
            continue
        x = np.union1d(s, np.arange(s[0], s[-1], REFINE_STEP_M))
        z = (np.interp(x, s, h) - pin.h_m) / ez[2]
        for _ in range(6):
            gx = pin.x_m + x * ex[0] + z * ez[0]
            gy = pin.y_m + x * ex[1] + z * ez[1]
            hz = surface.heights_at(gx, gy)
            ok = np.isfinite(hz)
            z = np.where(ok, (hz - pin.h_m) / ez[2], z)
        out.append((x, z))
    return out


def _longest(pieces, name: str) -> Polyline | None:
    if not pieces:
        return None
    x, z = max(pieces, key=lambda p: p[0][-1] - p[0][0])
    keep = np.concatenate([[True], np.diff(x) > 1e-6])
    return Polyline(x[keep], z[keep], name)


def boom_plane_section(frame, design=None, terrain=None, x_min_m: float = -2.0, x_max_m: float = 14.0) -> BoomPlaneSection:
    """Sections of the design (`Tin`) and the terrain (`Tin` or `TerrainGrid`) in the boom
    plane of `frame` (`daemon.shared.geometry.frames.BodyFrame`), for body x from x_min_m to x_max_m."""
    if not x_max_m > x_min_m:
        raise ProductModelError(f"boom plane section: x from {x_min_m:g} m to {x_max_m:g} m is empty")
    dp = _plane_pieces(design, frame, x_min_m, x_max_m) if design is not None else []
    tp = _plane_pieces(terrain, frame, x_min_m, x_max_m) if terrain is not None else []
    return BoomPlaneSection(_longest(dp, "design section"), _longest(tp, "terrain section"), dp, tp)
