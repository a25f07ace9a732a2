"""Cut and fill between the present terrain and the design, over the terrain's cells.

For each cell of a `TerrainGrid` the design height is taken at the cell centre (the TIN's exact
height there); the difference terrain - design, times the cell area, is the cell's volume:
positive is cut (soil above the design, still to dig), negative is fill (below the design:
over-dig, or ground the design raises). This is the midpoint rule: exact for any surface that
is linear over each cell, so the error is confined to cells that a design break line or a terrain
step crosses; halve the cell to check it. Cells where either surface has no height are left out
and counted in `uncovered_m2`.

A region is None (the whole grid), a plan box (X min, X max, Y min, Y max) or a polygon, an
(K, 2) array of site (X, Y) vertices (even-odd rule, by cell centre).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from daemon.shared.product_model import ProductModelError


@dataclass(frozen=True)
class CutFill:
    """Volumes [m^3] and areas [m^2] in a region."""

    cut_m3: float
    fill_m3: float
    area_m2: float
    uncovered_m2: float
    max_cut_m: float
    max_fill_m: float

    @property
    def net_m3(self) -> float:
        return self.cut_m3 - self.fill_m3


def design_heights(terrain, design) -> np.ndarray:
    """The design's height at every cell centre of the terrain grid (NaN outside the
    design); compute once and pass as `design_h` while the layout stays the same."""
    xx, yy = terrain.centres()
    return design.heights_at(xx.ravel(), yy.ravel()).reshape(terrain.shape)


def region_mask(terrain, region) -> np.ndarray:
    """Boolean grid: cells whose centre is in the region."""
    if region is None:
        return np.ones(terrain.shape, dtype=bool)
    xx, yy = terrain.centres()
    r = np.asarray(region, dtype=float)
    if r.shape == (4,):
        x_min, x_max, y_min, y_max = r
        return (xx >= x_min) & (xx <= x_max) & (yy >= y_min) & (yy <= y_max)
    if r.ndim == 2 and r.shape[1] == 2 and len(r) >= 3:
        inside = np.zeros(terrain.shape, dtype=bool)
        px, py = r[:, 0], r[:, 1]
        qx, qy = np.roll(px, -1), np.roll(py, -1)
        for ax, ay, bx, by in zip(px, py, qx, qy):
            if ay == by:
                continue
            crosses = (ay > yy) != (by > yy)
            x_at = ax + (yy - ay) * (bx - ax) / (by - ay)
            inside ^= crosses & (xx < x_at)
        return inside
    raise ProductModelError("region: expected None, (X min, X max, Y min, Y max) or a polygon of (X, Y) vertices")


def cut_fill(terrain, design, region=None, design_h: np.ndarray | None = None) -> CutFill:
    """Cut and fill between terrain (a `TerrainGrid`) and design (a `Tin`) in a region."""
    dh = design_heights(terrain, design) if design_h is None else design_h
    return cut_fill_cells(terrain.h_m, dh, region_mask(terrain, region), terrain.cell_area_m2)


def cut_fill_cells(h_m: np.ndarray, design_h_m: np.ndarray, mask: np.ndarray, cell_area_m2: float) -> CutFill:
    """`cut_fill` over given cells: terrain and design heights and the region's mask, arrays
    of one shape (a block of the grid cut out around the region gives the figures of the
    whole grid: the same cells, summed in the same order)."""
    diff = h_m - design_h_m
    known = mask & np.isfinite(diff)
    d = diff[known]
    a = cell_area_m2
    cut = float(np.sum(d[d > 0]) * a)
    fill = float(-np.sum(d[d < 0]) * a)
    return CutFill(cut, fill, float(known.sum() * a), float((mask & ~known).sum() * a),
                   float(max(d.max(), 0.0)) if d.size else 0.0, float(max(-d.min(), 0.0)) if d.size else 0.0)


def volume_to_dig_m3(terrain, design, region=None, design_h: np.ndarray | None = None) -> float:
    """Soil still above the design in the region [m^3]: the cut of `cut_fill`."""
    return cut_fill(terrain, design, region, design_h).cut_m3
