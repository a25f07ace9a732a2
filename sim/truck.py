"""A dump truck's bed standing by the excavator, with what it carries and where in the bed
the load lies.

The truck itself (where it stands, its bed's size and heights, the bed's frame) is the
controller's description, `daemon.shared.geometry.truck.TruckSpec`; this module adds its load, kept
on a grid of `cell_m` cells over the bed floor, in bank m^3, so that the centroid and the
heap's shape can be reported (a loader aims at the middle of the bed; a load off to one side is
a load a truck should not drive off with). Heaped capacity about 6 m^3 [E, 10 t class]. Pure:
no clock, no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from daemon.shared.geometry.truck import TruckSpec


@dataclass
class TruckBed:
    spec: TruckSpec
    capacity_m3: float = 6.0  # heaped, loose
    cell_m: float = 0.25
    load: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.load = np.zeros((max(1, round(self.length_m / self.cell_m)), max(1, round(self.width_m / self.cell_m))))

    @property
    def x_m(self) -> float:
        """Bed centre, site X (northing)."""
        return self.spec.x_m

    @property
    def y_m(self) -> float:
        return self.spec.y_m

    @property
    def heading_rad(self) -> float:
        """Grid azimuth of the bed's long axis (toward the cab)."""
        return self.spec.heading_rad

    @property
    def floor_h_m(self) -> float:
        """Bed floor height, site H."""
        return self.spec.floor_h_m

    @property
    def length_m(self) -> float:
        return self.spec.length_m

    @property
    def width_m(self) -> float:
        return self.spec.width_m

    @property
    def wall_m(self) -> float:
        """The side boards above the floor."""
        return self.spec.side_height_m

    def to_bed(self, x_m: float, y_m: float) -> tuple[float, float]:
        """Site (X, Y) -> bed coordinates (u along the bed toward the cab, v to its left)."""
        return self.spec.to_bed(x_m, y_m)

    def to_site(self, u_m: float, v_m: float) -> tuple[float, float]:
        return self.spec.to_site(u_m, v_m)

    def contains(self, x_m: float, y_m: float) -> bool:
        return self.spec.inside_bed(x_m, y_m)

    def receive(self, x_m: float, y_m: float, bank_m3: float) -> bool:
        """Soil falling at (x, y): into the bed (True) or not (False, the caller spills it)."""
        if bank_m3 <= 0.0:
            return True
        u, v = self.to_bed(x_m, y_m)
        if abs(u) > 0.5 * self.length_m or abs(v) > 0.5 * self.width_m:
            return False
        nu, nv = self.load.shape
        i = min(max(int((u + 0.5 * self.length_m) / self.cell_m), 0), nu - 1)
        j = min(max(int((v + 0.5 * self.width_m) / self.cell_m), 0), nv - 1)
        self.load[i, j] += bank_m3
        return True

    @property
    def load_m3(self) -> float:
        return float(self.load.sum())

    def centroid(self) -> tuple[float, float] | None:
        """Where the load's centre lies in bed coordinates (u, v), None when empty."""
        total = self.load.sum()
        if total <= 0.0:
            return None
        nu, nv = self.load.shape
        us = (np.arange(nu) + 0.5) * self.cell_m - 0.5 * self.length_m
        vs = (np.arange(nv) + 0.5) * self.cell_m - 0.5 * self.width_m
        return float((self.load.sum(axis=1) * us).sum() / total), float((self.load.sum(axis=0) * vs).sum() / total)

    def corners(self) -> list[tuple[float, float]]:
        """The bed's corners in the site frame, front left first (the order of the traces)."""
        rear_right, front_right, front_left, rear_left = self.spec.corners()
        return [front_left, front_right, rear_right, rear_left]

    def summary(self) -> dict:
        c = self.centroid()
        return {
            "x_m": self.x_m, "y_m": self.y_m, "heading_rad": self.heading_rad, "floor_h_m": self.floor_h_m,
            "length_m": self.length_m, "width_m": self.width_m, "load_m3": self.load_m3,
            "centroid_u_m": None if c is None else c[0], "centroid_v_m": None if c is None else c[1],
        }
