"""The dump truck the machine loads, as the work cycle, the operator interface and the simulator
all take it: `TruckSpec`, where it stands (its bed centre in the site frame, the grid azimuth
of the bed's long axis toward the cab, the ground under it), the bed's inner size and heights,
each figure with its unit and bounds (the one table of them: the job file, the operator's
`set_truck` and the simulator's file all read these), the bed's own frame (u along the long
axis toward the cab, v to its left) and the cab ahead of the bed.

Figures are [E] for a 10 t class dump truck: inner bed 5.1 x 2.2 m, its floor 1.2 m above the
ground, side boards 0.5 m above the floor. Pure: no clock, no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from daemon.shared.geometry.frames import SITE_H_MAX_M, SITE_H_MIN_M, SITE_XY_LIMIT_M
from daemon.shared.settings_schema import setting

# The cab of a 10 t class dump truck ahead of its bed [E]: 1.75 m long, 2.3 m wide, its roof
# 2.9 m above the ground, 0.2 m between the bed's front board and the cab.
CAB_LENGTH_M = 1.75
CAB_WIDTH_M = 2.3
CAB_HEIGHT_M = 2.9
CAB_GAP_M = 0.2


@dataclass(frozen=True, kw_only=True)
class TruckSpec:
    """A dump truck standing by. The bed's bounds are those of trucks a 20 t class machine
    loads: a bucket (about 1 m wide) fits between its side boards, and it is no longer than a
    trailer's."""

    x_m: float = setting(unit="m", doc="bed centre, site X (northing)", ge=-SITE_XY_LIMIT_M, le=SITE_XY_LIMIT_M)
    y_m: float = setting(unit="m", doc="bed centre, site Y (easting)", ge=-SITE_XY_LIMIT_M, le=SITE_XY_LIMIT_M)
    heading_rad: float = setting(0.0, unit="rad", doc="grid azimuth of the bed's long axis, toward the cab",
                                 ge=-2 * math.pi, le=2 * math.pi)
    ground_h_m: float = setting(unit="m", doc="ground under the truck, site H", ge=SITE_H_MIN_M, le=SITE_H_MAX_M)
    length_m: float = setting(5.1, unit="m", doc="inner bed length [E, 10 t class]", ge=1.0, le=12.0)
    width_m: float = setting(2.2, unit="m", doc="inner bed width [E]", ge=1.0, le=4.0)
    floor_height_m: float = setting(1.2, unit="m", doc="bed floor above the ground [E]", ge=0.5, le=5.0)
    side_height_m: float = setting(0.5, unit="m", doc="side boards above the bed floor [E]", ge=0.0, le=3.0)

    @property
    def floor_h_m(self) -> float:
        """The bed floor's height, site H."""
        return self.ground_h_m + self.floor_height_m

    @property
    def top_h_m(self) -> float:
        """The top of the side boards, site H."""
        return self.ground_h_m + self.floor_height_m + self.side_height_m

    def to_site(self, u_m: float, v_m: float) -> tuple[float, float]:
        """Bed coordinates (u along the long axis, v to its left) -> site (X, Y)."""
        c, s = math.cos(self.heading_rad), math.sin(self.heading_rad)
        # azimuth clockwise from north: forward = (cos, sin) in (X, Y); left = (sin, -cos)
        return self.x_m + u_m * c + v_m * s, self.y_m + u_m * s - v_m * c

    def to_bed(self, x_m: float, y_m: float) -> tuple[float, float]:
        """Site (X, Y) -> bed coordinates (u, v): the inverse of `to_site`."""
        dx, dy = x_m - self.x_m, y_m - self.y_m
        c, s = math.cos(self.heading_rad), math.sin(self.heading_rad)
        return dx * c + dy * s, dx * s - dy * c

    def inside_bed(self, x_m: float, y_m: float, margin_m: float = 0.0) -> bool:
        """Whether site (X, Y) lies over the bed, at least `margin_m` inside its side boards."""
        u, v = self.to_bed(x_m, y_m)
        return abs(u) <= 0.5 * self.length_m - margin_m and abs(v) <= 0.5 * self.width_m - margin_m

    def corners(self) -> list[tuple[float, float]]:
        """The bed's corners in the site frame, rear right first, counterclockwise seen from
        above in bed coordinates."""
        hl, hw = 0.5 * self.length_m, 0.5 * self.width_m
        return [self.to_site(u, v) for u, v in ((-hl, -hw), (hl, -hw), (hl, hw), (-hl, hw))]

    def cab(self) -> tuple[float, float, float, float]:
        """The cab ahead of the bed (+u) as a vertical cylinder round it: (X, Y) of its axis,
        its radius and the site H of the cab's roof (m)."""
        x, y = self.to_site(0.5 * self.length_m + CAB_GAP_M + 0.5 * CAB_LENGTH_M, 0.0)
        radius = math.hypot(0.5 * CAB_LENGTH_M, 0.5 * max(self.width_m, CAB_WIDTH_M))
        return x, y, radius, self.ground_h_m + CAB_HEIGHT_M

    def unloading_point(self, load_index: int, positions: int) -> tuple[float, float]:
        """Where the k-th load (from 0) is dumped: spread front to rear over the bed's middle
        60 %, in turn, so that the heap grows evenly along the bed (seed 2.3(5))."""
        if positions <= 1:
            u = 0.0
        else:
            k = load_index % positions
            u = self.length_m * (-0.3 + 0.6 * k / (positions - 1))
        return self.to_site(u, 0.0)
