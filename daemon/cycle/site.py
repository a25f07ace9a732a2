"""The machine's model of the work: the design, the present terrain as the machine has cut it,
and the region it digs from where it stands.

The terrain is a `TerrainGrid` (site frame) that every pass lowers along the executed path of
the bucket's cutting edge (`record_pass`): the machine's own as-built knowledge, the terrain
the next pass is planned on (seed 2.3(1): the operator confirms the present terrain at the
start; after that the system keeps it). The region is a strip of the boom plane's width
(`cycle.region_half_width_m` to either side) from the swing centre out along the dig azimuth:
what one standing point digs without moving the tracks. Volumes are `product_model.volumes`
over the region's cells.

Pure: numpy only, no clock, no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from daemon.cycle.job import MIN_AHEAD_OF_FOOT_M
from daemon.shared.geometry import frames
from daemon.planning import Polyline
from daemon.shared.product_model import volumes
from daemon.shared.product_model.section import boom_plane_section
from daemon.shared.product_model.terrain import EdgeSweep

SECTION_STEP_M = 0.05
# The grade's over-dig normal to the design is looked for among this many deepest cells.
GRADE_NORMAL_CELLS = 50
# A cell whose design is within this gradient of level is on a floor (1:10, as
# `daemon.planning.shaping.FLOOR_GRADIENT_MAX`); steeper, on a slope.
GRADE_FLOOR_GRADIENT = 0.1


@dataclass(frozen=True)
class Region:
    """A strip from the swing centre (x0, y0) along grid azimuth `azimuth_rad`, from s0 to s1
    along it and `half_width_m` to either side."""

    x0_m: float
    y0_m: float
    azimuth_rad: float
    s0_m: float
    s1_m: float
    half_width_m: float

    def polygon(self) -> np.ndarray:
        c, s = math.cos(self.azimuth_rad), math.sin(self.azimuth_rad)
        # along = (c, s); left = (s, -c)
        pts = []
        for along, side in ((self.s0_m, -1.0), (self.s1_m, -1.0), (self.s1_m, 1.0), (self.s0_m, 1.0)):
            w = side * self.half_width_m
            pts.append((self.x0_m + along * c + w * s, self.y0_m + along * s - w * c))
        return np.array(pts)


class SiteModel:
    """Design (a `Tin`) and present terrain (a `TerrainGrid`, changed in place by the passes)."""

    def __init__(self, design, terrain, half_width_m: float = 0.45, zone: int | None = None):
        """`zone`: the site's plane rectangular zone, which a survey's file must name (or none)."""
        self.design = design
        self.terrain = terrain
        self.zone = zone
        self.half_width_m = half_width_m
        self.region: Region | None = None
        self._region_block: tuple[tuple[slice, slice], np.ndarray] | None = None  # the region's cells, worked out once
        self._design_h = volumes.design_heights(terrain, design)
        self.cut_m3 = 0.0  # removed by the passes so far (the machine's measure)
        # counts the changes of the terrain's heights (each pass's cut, a store's recovered
        # terrain): a reader on another thread copies the heights when it has moved
        self.revision = 0

    @property
    def design_heights(self) -> np.ndarray:
        """The design's height at each terrain cell's centre (NaN off the design); worked out
        once, never changed."""
        return self._design_h

    def terrain_changed(self) -> None:
        """The terrain's heights were changed in place (by a cut, or set from a store)."""
        self.revision += 1

    # -- the region ------------------------------------------------------------------------
    def set_region(self, x0_m: float, y0_m: float, azimuth_rad: float, reach_m: float) -> Region:
        """The region dug from a swing centre at (x0, y0) toward `azimuth_rad`: the stretch of
        the design along that line, looked for from the swing centre out to the machine's reach
        (`reach_m`) and 2 m more; set as the model's."""
        self.region, self._region_block = self.region_from(x0_m, y0_m, azimuth_rad, reach_m)
        return self.region

    def use_region(self, found: tuple[Region, Any]) -> Region:
        """Set a region worked out beside the tick (`region_from`)."""
        self.region, self._region_block = found
        return self.region

    def region_from(self, x0_m: float, y0_m: float, azimuth_rad: float, reach_m: float,
                    window_m: tuple[float, float] | None = None) -> tuple[Region, Any]:
        """`set_region`'s region and its cells, worked out without setting them (the planner
        does it: the region's mask over the grid takes milliseconds). `window_m`: the stretch
        of the line (from, to; m from the swing centre) the region is kept within (a job's
        `extent_m`)."""
        lo, hi = (0.0, reach_m + 2.0) if window_m is None else (max(0.0, window_m[0]), min(reach_m + 2.0, window_m[1]))
        s = np.arange(lo, hi, SECTION_STEP_M)
        c, si = math.cos(azimuth_rad), math.sin(azimuth_rad)
        h = self.design.heights_at(x0_m + s * c, y0_m + s * si)
        inside = np.isfinite(h)
        if inside.any():
            s0, s1 = float(s[inside][0]), float(s[inside][-1])
        else:
            s0, s1 = (0.0, reach_m) if window_m is None else (lo, hi)
        region = Region(x0_m, y0_m, azimuth_rad, s0, s1, self.half_width_m)
        return region, self._block_of(region)

    def _block_of(self, region: Region) -> tuple[tuple[slice, slice], np.ndarray]:
        """The rows and columns of the terrain holding the region's cells, and the region's
        mask over them: the region is a strip a few cells wide, and the volumes after every
        pass are summed over it alone (in the whole grid's cell order, so to the same figure)."""
        mask = volumes.region_mask(self.terrain, region.polygon())
        rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
        if not len(rows):
            block = (slice(0, 0), slice(0, 0))
        else:
            block = (slice(int(rows[0]), int(rows[-1]) + 1), slice(int(cols[0]), int(cols[-1]) + 1))
        return block, mask[block]

    def _block(self) -> tuple[tuple[slice, slice], np.ndarray]:
        if self._region_block is None:
            self._region_block = self._block_of(self.region)
        return self._region_block

    def volumes(self) -> volumes.CutFill:
        """Cut and fill in the region (all the terrain when no region is set)."""
        if self.region is None:
            return volumes.cut_fill(self.terrain, self.design, None, self._design_h)
        block, mask = self._block()
        return volumes.cut_fill_cells(self.terrain.h_m[block], self._design_h[block], mask, self.terrain.cell_area_m2)

    def remaining_m3(self) -> float:
        return self.volumes().cut_m3

    def excess_m3(self, above_m: float) -> float:
        """The volume of the terrain more than `above_m` above the design in the region (m3;
        all the terrain when no region is set): what the finishing passes are for."""
        if self.region is None:
            h, d, area = self.terrain.h_m, self._design_h, self.terrain.cell_area_m2
        else:
            block, mask = self._block()
            h, d = np.where(mask, self.terrain.h_m[block], np.nan), self._design_h[block]
            area = self.terrain.cell_area_m2
        over = h - d - above_m
        return float(np.sum(over[np.isfinite(over) & (over > 0.0)]) * area)

    def grade(self, heights_at=None) -> dict:
        """A surface against the design over the region's cells: the error (surface - design)
        RMS and largest magnitude, and the deepest over-dig (m). `heights_at(x, y)` gives the
        surface (default: the machine's own terrain, its as-built record). Besides, the error
        normal to the design (the vertical one times the cosine of the design's gradient at
        the cell: on the trench's 1:0.25 wall a quarter of it) as `normal_rms_m`, and both
        RMS over the cells on a floor (the design within 1:10 of level) and on the slopes
        (`parts`): on a steep wall a vertical error is mostly the cells' size, a cell 10 cm
        across spanning 40 cm of the design's height there."""
        empty = {"rms_m": None, "max_m": None, "overdig_m": 0.0, "overdig_vertical_m": 0.0, "cells": 0, "normal_rms_m": None,
                 "parts": {}}
        if self.region is None:
            return empty
        mask = volumes.region_mask(self.terrain, self.region.polygon())
        xx, yy = self.terrain.centres()
        d = self._design_h[mask]
        h = self.terrain.h_m[mask] if heights_at is None else np.asarray(heights_at(xx[mask], yy[mask]), dtype=float)
        ok = np.isfinite(d) & np.isfinite(h)
        if not ok.any():
            return empty
        err = h[ok] - d[ok]
        gx, gy = np.gradient(self._design_h, self.terrain.cell_m)
        gradient = np.hypot(gx, gy)[mask][ok]
        gradient = np.where(np.isfinite(gradient), gradient, 0.0)  # a cell at the design's edge: as a floor
        normal = err / np.sqrt(1.0 + gradient * gradient)
        floor = gradient <= GRADE_FLOOR_GRADIENT

        def rms(e: np.ndarray) -> float | None:
            return float(np.sqrt(np.mean(e * e))) if e.size else None

        parts = {name: {"rms_m": rms(err[k]), "normal_rms_m": rms(normal[k]), "cells": int(k.sum())}
                 for name, k in (("floor", floor), ("slopes", ~floor))}
        # over-dig normal to the design (a vertical measure on a 1:0.25 wall reads four times
        # the depth), for the cells below it
        deepest = 0.0
        cx, cy, ch = xx[mask][ok], yy[mask][ok], h[ok]
        below = np.flatnonzero(err < 0.0)
        for k in below[np.argsort(err[below])][:GRADE_NORMAL_CELLS]:
            if -err[k] <= deepest:
                break  # the normal depth is at most the vertical one: none deeper left
            deepest = max(deepest, depth_below(self.design, float(cx[k]), float(cy[k]), float(ch[k]), float(-err[k]), 0.02))
        return {"rms_m": float(np.sqrt(np.mean(err * err))), "max_m": float(np.max(np.abs(err))),
                "overdig_m": deepest, "overdig_vertical_m": float(max(0.0, -err.min())), "cells": int(ok.sum()),
                "normal_rms_m": rms(normal), "parts": parts}

    # -- sections --------------------------------------------------------------------------
    def section(self, frame: frames.BodyFrame) -> tuple[Polyline | None, Polyline | None]:
        """(terrain, design) in the boom plane of `frame`, as planning takes them."""
        sec = boom_plane_section(frame, self.design, self.terrain)
        return sec.terrain, sec.design

    def excess_along(self, frame: frames.BodyFrame, reach_m: float) -> tuple[np.ndarray, np.ndarray]:
        """Body x samples along the boom plane inside the design (and the region, when one is
        set), from where the machine's front ends out to its reach (`reach_m`, from the boom
        foot pin), and the terrain's height above the design there (m; negative: below)."""
        x = np.arange(MIN_AHEAD_OF_FOOT_M, reach_m, SECTION_STEP_M)
        pts = frame.to_site_array(np.column_stack([x, np.zeros_like(x), np.zeros_like(x)]))
        t = self.terrain.heights_at(pts[:, 0], pts[:, 1])
        d = self.design.heights_at(pts[:, 0], pts[:, 1])
        ok = np.isfinite(t) & np.isfinite(d)
        r = self.region
        if r is not None:
            # within the region's stretch of the line (a sample step of slack: the region's
            # ends are samples of the design along the line, these are others)
            s = (pts[:, 0] - r.x0_m) * math.cos(r.azimuth_rad) + (pts[:, 1] - r.y0_m) * math.sin(r.azimuth_rad)
            ok &= (s >= r.s0_m - SECTION_STEP_M) & (s <= r.s1_m + SECTION_STEP_M)
        return x[ok], (t - d)[ok]

    def start_candidates(self, frame: frames.BodyFrame, min_cut_m: float, reach_m: float, limit: int = 8,
                         layer_m: float = 0.0) -> list[tuple[float, float]]:
        """Where a next pass may start (body x) with the terrain's height above the design
        there, best first: the deepest soil still above the design, farther first on a tie
        (a pass pulls toward the machine, so the far side is dug first). With `layer_m` (a
        pass's depth), soil within one layer of the deepest counts as a tie: the region is
        taken down a layer at a time from the far side, instead of the next pass going
        wherever a previous one left the ground a few centimetres higher."""
        x, excess = self.excess_along(frame, reach_m)
        keep = excess > min_cut_m
        if not keep.any():
            return []
        x, excess = x[keep], excess[keep]
        if layer_m > 0.0:
            rank = np.floor((excess.max() - excess) / layer_m)
            order = np.lexsort((-x, rank))
        else:
            order = np.lexsort((-x, -np.round(excess, 2)))
        out: list[tuple[float, float]] = []
        for i in order:
            if all(abs(x[i] - xo) > 0.3 for xo, _ in out):
                out.append((float(x[i]), float(excess[i])))
            if len(out) >= limit:
                break
        return out

    # -- the work done ---------------------------------------------------------------------
    def sweep(self):
        """An empty `EdgeSweep` over the machine's terrain: a pass's cutting edge, added every
        tick (`record_sweep` at the pass's end lowers the terrain along it)."""
        return EdgeSweep(self.terrain)

    def record_sweep(self, sweep: EdgeSweep):
        """Lower the terrain along a pass's swept edge; the `Cut` it made (None: fewer than
        two samples, no pass)."""
        if sweep.samples < 2:
            sweep.clear()
            return None
        cut = sweep.cut()
        self.cut_m3 += cut.volume_m3
        self.terrain_changed()
        return cut

    def record_pass(self, left_xyh: np.ndarray, right_xyh: np.ndarray):
        """Lower the terrain along an executed cutting-edge path given whole; the `Cut` it made."""
        if len(left_xyh) < 2:
            return None
        cut = self.terrain.cut_swept_edge(np.asarray(left_xyh), np.asarray(right_xyh))
        self.cut_m3 += cut.volume_m3
        self.terrain_changed()
        return cut


def depth_below(surface: Any, x: float, y: float, h: float, vertical_m: float, step_m: float = 0.01) -> float:
    """Distance from a point `vertical_m` below a surface (anything with heights_at) up to
    the nearest point of it: the least distance to the surface sampled every `step_m` within
    `vertical_m` around the point (no nearer point can lie farther out than the one straight
    above)."""
    if vertical_m <= 0.0:
        return 0.0
    r = vertical_m
    n = int(math.ceil(r / step_m))
    k = np.arange(-n, n + 1) * (r / n)
    dx, dy = np.meshgrid(k, k, indexing="ij")
    inside = dx * dx + dy * dy <= r * r
    dx, dy = dx[inside], dy[inside]
    hs = np.asarray(surface.heights_at(x + dx, y + dy), dtype=float)
    ok = np.isfinite(hs)
    if not ok.any():
        return vertical_m
    dist = np.sqrt(dx[ok] ** 2 + dy[ok] ** 2 + (hs[ok] - h) ** 2)
    return float(min(vertical_m, dist.min()))
