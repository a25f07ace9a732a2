"""The simulator's present topography: a height grid in the site frame, changed as it is dug.

Cells are squares of `cell_m` (10 cm by default, finer allowed) indexed [i, j] along site X
(northing) and Y (easting) from the corner (x0_m, y0_m); each holds the ground height H of
its centre. The bucket's cutting edge lowers the cells it passes below their height
(`carve_edge`, returning the bank volume it cut) and spilled soil raises them (`deposit`).
The grid can be seeded from any height array (e.g. the product model's terrain surface, when
that exists); `flat` makes level ground. Pure: numpy arrays, no clock, no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# The ceiling: the grid in blocks of CEILING_BLOCK x CEILING_BLOCK cells, each holding an upper
# bound of the ground within one block of it (so within at least CEILING_BLOCK cells of any
# point in it).
CEILING_BLOCK = 8


@dataclass
class Terrain:
    x0_m: float
    y0_m: float
    cell_m: float
    heights_m: np.ndarray  # shape (nx, ny), float64

    def __post_init__(self) -> None:
        self.max_height_m = float(self.heights_m.max())  # an upper bound, kept by deposit
        self.refresh_ceiling()

    def refresh_ceiling(self) -> None:
        """Recompute the block ceiling from the heights (carving only lowers the ground, so a
        ceiling left from before a cut is still an upper bound; deposits raise it in place)."""
        h = self.heights_m
        b = CEILING_BLOCK
        nx, ny = h.shape
        nbx, nby = -(-nx // b), -(-ny // b)
        padded = np.full((nbx * b, nby * b), -np.inf)
        padded[:nx, :ny] = h
        blocks = padded.reshape(nbx, b, nby, b).max(axis=(1, 3))
        grown = np.pad(blocks, 1, constant_values=-np.inf)
        ceiling = blocks.copy()
        for di in (0, 1, 2):
            for dj in (0, 1, 2):
                np.maximum(ceiling, grown[di:di + nbx, dj:dj + nby], out=ceiling)
        self._ceiling = ceiling
        self._ceiling_list = ceiling.tolist()  # plain floats for the per-step lookup
        self._ceiling_shape = (nbx, nby)
        self._block_m = b * self.cell_m
        # what `ceiling` can answer at most (inside the blocks or outside)
        self.ceiling_bound_m = max(float(ceiling.max()), self.max_height_m)

    def ceiling(self, x_m: float, y_m: float) -> float:
        """An upper bound of the ground height within `CEILING_BLOCK` cells of (x, y) (the
        highest ground anywhere outside the grid's blocks)."""
        bi = int((x_m - self.x0_m) // self._block_m)
        bj = int((y_m - self.y0_m) // self._block_m)
        nbx, nby = self._ceiling_shape
        if 0 <= bi < nbx and 0 <= bj < nby:
            return self._ceiling_list[bi][bj]
        return self.max_height_m

    @classmethod
    def flat(cls, centre_x_m: float, centre_y_m: float, height_m: float, half_size_m: float = 12.0, cell_m: float = 0.1) -> "Terrain":
        n = int(math.ceil(2.0 * half_size_m / cell_m))
        return cls(centre_x_m - half_size_m, centre_y_m - half_size_m, cell_m, np.full((n, n), float(height_m)))

    def cut_bench(self, centre_x_m: float, centre_y_m: float, heading_rad: float, edge_m: float, depth_m: float) -> None:
        """Lower by `depth_m` the ground lying more than `edge_m` ahead of (centre) along the
        grid azimuth `heading_rad`: the machine on a bench above the area it digs."""
        if depth_m <= 0.0:
            return
        xs, ys = self.axes()
        ahead = (xs[:, None] - centre_x_m) * math.cos(heading_rad) + (ys[None, :] - centre_y_m) * math.sin(heading_rad)
        self.heights_m[ahead > edge_m] -= depth_m
        self.max_height_m = float(self.heights_m.max())
        self.refresh_ceiling()

    def take_heights(self, surface) -> None:
        """Heights from a surface (anything with ``heights_at(x, y)``, e.g. a TIN or a terrain
        grid) at every cell centre; cells it does not cover keep theirs."""
        xs, ys = self.axes()
        xx, yy = np.meshgrid(xs, ys, indexing="ij")
        h = np.asarray(surface.heights_at(xx.ravel(), yy.ravel()), dtype=float).reshape(self.heights_m.shape)
        known = np.isfinite(h)
        self.heights_m[known] = h[known]
        self.max_height_m = float(self.heights_m.max())
        self.refresh_ceiling()

    @property
    def shape(self) -> tuple[int, int]:
        return self.heights_m.shape

    @property
    def cell_area_m2(self) -> float:
        return self.cell_m * self.cell_m

    def index(self, x_m: float, y_m: float) -> tuple[int, int] | None:
        i = int((x_m - self.x0_m) / self.cell_m)
        j = int((y_m - self.y0_m) / self.cell_m)
        nx, ny = self.heights_m.shape
        if 0 <= i < nx and 0 <= j < ny and x_m >= self.x0_m and y_m >= self.y0_m:
            return i, j
        return None

    def height(self, x_m: float, y_m: float) -> float:
        """Ground height at (x, y); -inf outside the grid (nothing to cut there)."""
        # `index`, inline: the plant asks several times a step
        i = int((x_m - self.x0_m) / self.cell_m)
        j = int((y_m - self.y0_m) / self.cell_m)
        nx, ny = self.heights_m.shape
        if 0 <= i < nx and 0 <= j < ny and x_m >= self.x0_m and y_m >= self.y0_m:
            return self.heights_m.item(i, j)
        return -math.inf

    def heights_at(self, x_m, y_m) -> np.ndarray:
        """Heights of the cells holding the points (vectorised); NaN outside the grid."""
        x, y = np.asarray(x_m, dtype=float), np.asarray(y_m, dtype=float)
        i = np.floor((x - self.x0_m) / self.cell_m).astype(int)
        j = np.floor((y - self.y0_m) / self.cell_m).astype(int)
        nx, ny = self.heights_m.shape
        ok = (i >= 0) & (i < nx) & (j >= 0) & (j < ny)
        out = np.full(x.shape, np.nan)
        out[ok] = self.heights_m[i[ok], j[ok]]
        return out

    def volume_m3(self, datum_m: float = 0.0) -> float:
        """Volume between the datum and the surface over the grid."""
        return float(np.sum(self.heights_m - datum_m)) * self.cell_area_m2

    def carve_edge(self, ax_m: float, ay_m: float, bx_m: float, by_m: float, h_m: float) -> float:
        """Lower every cell under the segment a-b (the cutting edge) to `h_m`; return the bank
        volume cut (m^3). The segment is taken half a cell in from each end, so that an edge
        of width w lowers about w / cell_m cells across, not one more."""
        length = math.hypot(bx_m - ax_m, by_m - ay_m)
        if length > self.cell_m:
            k = 0.5 * self.cell_m / length
            ax_m, ay_m, bx_m, by_m = ax_m + k * (bx_m - ax_m), ay_m + k * (by_m - ay_m), bx_m - k * (bx_m - ax_m), by_m - k * (by_m - ay_m)
            length -= self.cell_m
        n = max(2, int(length / (0.5 * self.cell_m)) + 2)
        # the cells of `index` at the n points, inline (this runs every 10 ms of a dig)
        x0, y0, cell = self.x0_m, self.y0_m, self.cell_m
        nx, ny = self.heights_m.shape
        dx, dy = bx_m - ax_m, by_m - ay_m
        cells = set()
        for k in range(n):
            f = k / (n - 1)
            x, y = ax_m + f * dx, ay_m + f * dy
            i, j = int((x - x0) / cell), int((y - y0) / cell)
            if 0 <= i < nx and 0 <= j < ny and x >= x0 and y >= y0:
                cells.add((i, j))
        heights = self.heights_m
        # most calls find nothing above the edge; the volume is summed by numpy, in the set's
        # order, as it always was
        if all(heights[c] <= h_m for c in cells):
            return 0.0
        old = np.array([heights[c] for c in cells])
        cut = np.maximum(old - h_m, 0.0)
        total = float(cut.sum())
        if total <= 0.0:
            return 0.0
        for c, h in zip(cells, (old - cut).tolist()):
            heights[c] = h
        return total * self.cell_area_m2

    def deposit(self, x_m: float, y_m: float, volume_m3: float, radius_m: float = 0.4) -> float:
        """Spread `volume_m3` evenly over the cells within `radius_m` of (x, y); return the
        volume placed (less than asked only where the disc leaves the grid)."""
        if volume_m3 <= 0.0:
            return 0.0
        r = max(radius_m, self.cell_m)
        nx, ny = self.heights_m.shape
        i0 = max(int((x_m - r - self.x0_m) / self.cell_m), 0)
        i1 = min(int((x_m + r - self.x0_m) / self.cell_m) + 1, nx)
        j0 = max(int((y_m - r - self.y0_m) / self.cell_m), 0)
        j1 = min(int((y_m + r - self.y0_m) / self.cell_m) + 1, ny)
        if i0 >= i1 or j0 >= j1:
            return 0.0
        xs = self.x0_m + (np.arange(i0, i1) + 0.5) * self.cell_m
        ys = self.y0_m + (np.arange(j0, j1) + 0.5) * self.cell_m
        mask = (xs[:, None] - x_m) ** 2 + (ys[None, :] - y_m) ** 2 <= r * r
        count = int(mask.sum())
        if count == 0:
            return 0.0
        block = self.heights_m[i0:i1, j0:j1]
        block[mask] += volume_m3 / (count * self.cell_area_m2)
        top = float(block.max())
        self.max_height_m = max(self.max_height_m, top)
        self._raise_ceiling(i0, i1, j0, j1, top)
        return volume_m3

    def _raise_ceiling(self, i0: int, i1: int, j0: int, j1: int, top_m: float) -> None:
        """Keep the ceiling an upper bound after cells [i0:i1, j0:j1] rose to at most `top_m`."""
        b = CEILING_BLOCK
        rows = self._ceiling_list
        nbx, nby = len(rows), len(rows[0])
        for bi in range(max(i0 // b - 1, 0), min((i1 - 1) // b + 2, nbx)):
            row = rows[bi]
            for bj in range(max(j0 // b - 1, 0), min((j1 - 1) // b + 2, nby)):
                if row[bj] < top_m:
                    row[bj] = top_m
                    self._ceiling[bi, bj] = top_m
        self.ceiling_bound_m = max(self.ceiling_bound_m, top_m, self.max_height_m)

    def axes(self) -> tuple[np.ndarray, np.ndarray]:
        """Cell-centre coordinates along X and Y."""
        nx, ny = self.heights_m.shape
        return self.x0_m + (np.arange(nx) + 0.5) * self.cell_m, self.y0_m + (np.arange(ny) + 0.5) * self.cell_m
