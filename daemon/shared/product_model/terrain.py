"""The present terrain: a height grid in the site frame, kept up to date as the bucket cuts.

`TerrainGrid` holds one height per square cell, at the cell's centre:
``h_m[i, j]`` at X = x0_m + (i + 0.5) cell_m (northing), Y = y0_m + (j + 0.5) cell_m (easting).
NaN marks a cell with no data. Between centres the height is bilinear; within half a cell of the
grid's edge the edge values hold; outside the grid it is NaN.

Sources: a TIN (`from_tin`: the TIN's height at every cell centre), a point cloud (`from_points`,
`from_las` with laspy: the mean, lowest or highest point per cell, empty cells optionally filled
from the nearest cell with data), or the grid file written by `save` (``.npz``: x0_m, y0_m,
cell_m, h_m, zone, format = "backhoe-terrain-grid-1").

Work updates it: `cut_swept_edge` takes the executed path of the bucket's cutting edge (its two
ends, site frame, one row per sample) and lowers every cell whose centre lies in the plan area
the edge swept between consecutive samples to the edge's height there (the swept quad is split
into two triangles; heights are linear over each); `EdgeSweep` does it a sample at a time,
as the bucket moves. Cells are only ever lowered by a cut: soil
that the bucket carries away is gone from the terrain; dumping (raising) is not modelled. The
returned `Cut` lists the cells changed, old and new heights: the pass's as-built points.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

try:  # the C build of EdgeSweep's rasters (pyproject.toml: optional)
    from daemon.shared.product_model import _native
except ImportError:  # pragma: no cover - a machine without a C compiler at install
    _native = None

from daemon.shared.product_model import DesignFileError, ProductModelError

GRID_FORMAT = "backhoe-terrain-grid-1"


@dataclass(frozen=True)
class Cut:
    """Cells lowered by one cut: flat indices into the grid, heights before and after [m]."""

    cells: np.ndarray
    h_before_m: np.ndarray
    h_after_m: np.ndarray
    cell_area_m2: float

    @property
    def volume_m3(self) -> float:
        """Bank volume removed [m^3] (cells with no data before count as nothing)."""
        d = self.h_before_m - self.h_after_m
        return float(np.nansum(d) * self.cell_area_m2)


class TerrainGrid:
    """Heights at cell centres; see the module docstring for the layout."""

    def __init__(self, x0_m: float, y0_m: float, cell_m: float, h_m: np.ndarray, name: str = "terrain"):
        h = np.array(h_m, dtype=float)
        if h.ndim != 2 or h.shape[0] < 1 or h.shape[1] < 1:
            raise ProductModelError(f"{name}: a height grid needs a 2-D array of heights")
        if not cell_m > 0:
            raise ProductModelError(f"{name}: cell size must be > 0 m, got {cell_m}")
        self.x0_m, self.y0_m, self.cell_m = float(x0_m), float(y0_m), float(cell_m)
        self.h_m = h
        self.name = name

    # ------------------------------------------------------------------------------------
    # Layout

    @property
    def shape(self) -> tuple[int, int]:
        return self.h_m.shape

    @property
    def cell_area_m2(self) -> float:
        return self.cell_m * self.cell_m

    def x_centres(self) -> np.ndarray:
        return self.x0_m + (np.arange(self.shape[0]) + 0.5) * self.cell_m

    def y_centres(self) -> np.ndarray:
        return self.y0_m + (np.arange(self.shape[1]) + 0.5) * self.cell_m

    def centres(self) -> tuple[np.ndarray, np.ndarray]:
        """(X, Y) of every cell centre, each shaped like h_m."""
        return np.meshgrid(self.x_centres(), self.y_centres(), indexing="ij")

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(X min, X max, Y min, Y max) of the grid's outer edges [m]."""
        ni, nj = self.shape
        return (self.x0_m, self.x0_m + ni * self.cell_m, self.y0_m, self.y0_m + nj * self.cell_m)

    def copy(self) -> TerrainGrid:
        return TerrainGrid(self.x0_m, self.y0_m, self.cell_m, self.h_m.copy(), self.name)

    def same_layout(self, other: TerrainGrid) -> bool:
        return (self.shape == other.shape and self.cell_m == other.cell_m
                and self.x0_m == other.x0_m and self.y0_m == other.y0_m)

    # ------------------------------------------------------------------------------------
    # Queries

    def _corners(self, x_m, y_m):
        """The four cell centres around each point (i0, i1, j0, j1), the point's fractions
        between them (fu, fv), and which points lie outside the grid."""
        x = np.atleast_1d(np.asarray(x_m, dtype=float))
        y = np.atleast_1d(np.asarray(y_m, dtype=float))
        ni, nj = self.shape
        u = (x - self.x0_m) / self.cell_m - 0.5
        v = (y - self.y0_m) / self.cell_m - 0.5
        outside = (u < -0.5) | (u > ni - 0.5) | (v < -0.5) | (v > nj - 0.5) | ~np.isfinite(u) | ~np.isfinite(v)
        u = np.clip(np.nan_to_num(u), 0.0, ni - 1.0)
        v = np.clip(np.nan_to_num(v), 0.0, nj - 1.0)
        i0 = np.minimum(np.floor(u).astype(np.int64), max(ni - 2, 0))
        j0 = np.minimum(np.floor(v).astype(np.int64), max(nj - 2, 0))
        i1, j1 = np.minimum(i0 + 1, ni - 1), np.minimum(j0 + 1, nj - 1)
        return i0, i1, j0, j1, u - i0, v - j0, outside

    def heights_at(self, x_m, y_m) -> np.ndarray:
        """Bilinear height between cell centres [m]; NaN outside the grid or next to a cell
        without data."""
        i0, i1, j0, j1, fu, fv, outside = self._corners(x_m, y_m)
        h = self.h_m
        out = ((1 - fu) * (1 - fv) * h[i0, j0] + fu * (1 - fv) * h[i1, j0]
               + (1 - fu) * fv * h[i0, j1] + fu * fv * h[i1, j1])
        out[outside] = np.nan
        return out

    def lowest_at(self, x_m, y_m) -> np.ndarray:
        """The lowest of the four cell centres around each point [m] (NaN outside the grid or
        next to a cell without data): the ground a point is surely below when it is below this,
        where a bilinear height across a steep wall (a trench's side, one cell wide) reads a
        point beside its foot as deep in the ground."""
        i0, i1, j0, j1, _, _, outside = self._corners(x_m, y_m)
        h = self.h_m
        out = np.minimum(np.minimum(h[i0, j0], h[i1, j0]), np.minimum(h[i0, j1], h[i1, j1]))
        out[outside] = np.nan
        return out

    def least_height_above(self, frame, x_m: np.ndarray, y_m: np.ndarray, z_m: np.ndarray,
                           use_native: bool = True) -> float | None:
        """The least height of body-frame points (x_m, y_m, z_m: float64 arrays of one length)
        above the ground under them, placed in the site by `frame` (a `BodyFrame`, or anything
        with `pin`, `ex`, `ey` and `ez`): each point's height above `lowest_at` there, the
        least of them; None when no point has ground under it. In the C build
        (`_native.lowest_clearance`), else in numpy: the same arithmetic in the same order."""
        pin, ex, ey, ez = frame.pin, frame.ex, frame.ey, frame.ez
        if use_native and _native is not None:
            ni, nj = self.shape
            placed = np.array([pin.x_m, pin.y_m, pin.h_m, *ex, *ey, *ez], dtype=float)
            least = _native.lowest_clearance(np.ascontiguousarray(self.h_m), ni, nj, self.x0_m, self.y0_m, self.cell_m, placed,
                                             np.ascontiguousarray(x_m, dtype=float), np.ascontiguousarray(y_m, dtype=float),
                                             np.ascontiguousarray(z_m, dtype=float))
            return None if math.isnan(least) else least
        sx = pin.x_m + x_m * ex[0] + y_m * ey[0] + z_m * ez[0]
        sy = pin.y_m + x_m * ex[1] + y_m * ey[1] + z_m * ez[1]
        sh = pin.h_m + x_m * ex[2] + y_m * ey[2] + z_m * ez[2]
        above = sh - self.lowest_at(sx, sy)
        return float(np.nanmin(above)) if np.isfinite(above).any() else None

    def height_at(self, x_m: float, y_m: float) -> float:
        return float(self.heights_at(x_m, y_m)[0])

    def section(self, x0_m: float, y0_m: float, azimuth_rad: float, s0_m: float, s1_m: float,
                step_m: float | None = None) -> list[tuple[np.ndarray, np.ndarray]]:
        """Vertical section along a line (as `Tin.section`), sampled every `step_m` (default
        half a cell); pieces split where there are no data."""
        if not s1_m > s0_m:
            raise ProductModelError(f"{self.name}: section from s={s0_m:g} m to s={s1_m:g} m is empty")
        step = step_m or 0.5 * self.cell_m
        n = max(int(math.ceil((s1_m - s0_m) / step)), 1) + 1
        s = np.linspace(s0_m, s1_m, n)
        h = self.heights_at(x0_m + s * math.cos(azimuth_rad), y0_m + s * math.sin(azimuth_rad))
        return _split_finite(s, h)

    # ------------------------------------------------------------------------------------
    # Work

    def cut_swept_edge(self, left_xyh: np.ndarray, right_xyh: np.ndarray) -> Cut:
        """Lower the terrain under the plan area swept by the cutting edge.

        left_xyh, right_xyh: (K, 3) site X, Y, H of the edge's two ends at K successive
        samples of the executed path. Cells whose centres lie in the swept area get
        min(their height, the edge's height there), and so do the cells under the edge at
        each sample (a bucket plunging straight down sweeps no plan area, but cuts the cells
        it stands in). Returns the cells changed. `EdgeSweep` does the same a sample at a time."""
        left = np.asarray(left_xyh, dtype=float).reshape(-1, 3)
        right = np.asarray(right_xyh, dtype=float).reshape(-1, 3)
        if left.shape != right.shape:
            raise ProductModelError("cutting edge path: left and right ends need the same number of samples")
        sweep = EdgeSweep(self)
        for a, b in zip(left, right):
            sweep.add(a, b)
        return sweep.cut()

    def _lower_to(self, lowest: np.ndarray) -> Cut:
        """Cells lowered to `lowest` (flat, a height per cell, +inf where none) where they are
        higher."""
        cells = np.flatnonzero(lowest < np.inf)
        if not len(cells):
            return Cut(np.empty(0, np.int64), np.empty(0), np.empty(0), self.cell_area_m2)
        h_edge = lowest[cells]
        flat = self.h_m.reshape(-1)
        before = flat[cells].copy()
        lower = ~(before <= h_edge)  # NaN cells: the edge's height becomes the first datum
        cells, before, after = cells[lower], before[lower], h_edge[lower]
        order = np.argsort(cells)
        cells, before, after = cells[order], before[order], after[order]
        flat[cells] = after
        return Cut(cells, before, after, self.cell_area_m2)

    def _raster_edge(self, a, b, lowest: np.ndarray, ni: int, nj: int, c: float) -> None:
        """The cells whose centres lie less than half a cell from the edge a-b (and within its
        length), at its height there, into `lowest` (flat, the lowest height per cell)."""
        ex, ey = b[0] - a[0], b[1] - a[1]
        length2 = ex * ex + ey * ey
        if length2 < 1e-18:
            return
        i0 = max(int(math.floor((min(a[0], b[0]) - self.x0_m) / c - 1.0)), 0)
        i1 = min(int(math.ceil((max(a[0], b[0]) - self.x0_m) / c)), ni - 1)
        j0 = max(int(math.floor((min(a[1], b[1]) - self.y0_m) / c - 1.0)), 0)
        j1 = min(int(math.ceil((max(a[1], b[1]) - self.y0_m) / c)), nj - 1)
        if i1 < i0 or j1 < j0:
            return
        ii, jj = np.meshgrid(np.arange(i0, i1 + 1), np.arange(j0, j1 + 1), indexing="ij")
        px = self.x0_m + (ii + 0.5) * c - a[0]
        py = self.y0_m + (jj + 0.5) * c - a[1]
        t = (px * ex + py * ey) / length2
        dist = np.abs(px * ey - py * ex) / math.sqrt(length2)
        inside = (t >= 0.0) & (t <= 1.0) & (dist < 0.5 * c - 1e-9)
        if not inside.any():
            return
        cells = ii[inside] * nj + jj[inside]
        lowest[cells] = np.minimum(lowest[cells], (a[2] + t * (b[2] - a[2]))[inside])

    def _raster_triangle(self, a, b, d, lowest: np.ndarray, ni: int, nj: int, c: float) -> None:
        det = (b[0] - a[0]) * (d[1] - a[1]) - (d[0] - a[0]) * (b[1] - a[1])
        if abs(det) < 1e-12:
            return
        xs, ys = (a[0], b[0], d[0]), (a[1], b[1], d[1])
        i0 = max(int(math.ceil((min(xs) - self.x0_m) / c - 0.5)), 0)
        i1 = min(int(math.floor((max(xs) - self.x0_m) / c - 0.5)), ni - 1)
        j0 = max(int(math.ceil((min(ys) - self.y0_m) / c - 0.5)), 0)
        j1 = min(int(math.floor((max(ys) - self.y0_m) / c - 0.5)), nj - 1)
        if i1 < i0 or j1 < j0:
            return
        ii, jj = np.meshgrid(np.arange(i0, i1 + 1), np.arange(j0, j1 + 1), indexing="ij")
        px = self.x0_m + (ii + 0.5) * c - a[0]
        py = self.y0_m + (jj + 0.5) * c - a[1]
        l1 = ((d[1] - a[1]) * px - (d[0] - a[0]) * py) / det
        l2 = (-(b[1] - a[1]) * px + (b[0] - a[0]) * py) / det
        inside = (l1 >= -1e-12) & (l2 >= -1e-12) & (l1 + l2 <= 1 + 1e-12)
        if not inside.any():
            return
        cells = ii[inside] * nj + jj[inside]
        lowest[cells] = np.minimum(lowest[cells], (a[2] + l1 * (b[2] - a[2]) + l2 * (d[2] - a[2]))[inside])

    def apply(self, cells: np.ndarray, h_m: np.ndarray) -> None:
        """Set cells (flat indices) to heights: replaying stored as-built points."""
        self.h_m.reshape(-1)[np.asarray(cells, dtype=np.int64)] = np.asarray(h_m, dtype=float)

    # ------------------------------------------------------------------------------------
    # Sources and the grid file

    @classmethod
    def covering(cls, extent: tuple[float, float, float, float], cell_m: float, fill_m: float = np.nan,
                 name: str = "terrain") -> TerrainGrid:
        """An empty (or level) grid whose cells cover the plan extent (X min, X max, Y min, Y max),
        aligned to multiples of cell_m."""
        x_min, x_max, y_min, y_max = extent
        x0 = math.floor(x_min / cell_m) * cell_m
        y0 = math.floor(y_min / cell_m) * cell_m
        ni = max(int(math.ceil((x_max - x0) / cell_m - 1e-9)), 1)
        nj = max(int(math.ceil((y_max - y0) / cell_m - 1e-9)), 1)
        return cls(x0, y0, cell_m, np.full((ni, nj), fill_m), name)

    @classmethod
    def from_tin(cls, tin, cell_m: float, extent=None, name: str | None = None) -> TerrainGrid:
        """The TIN's heights at the cell centres of a grid over `extent` (default the TIN's)."""
        grid = cls.covering(extent or tin.extent, cell_m, name=name or tin.name)
        xx, yy = grid.centres()
        grid.h_m[:] = tin.heights_at(xx.ravel(), yy.ravel()).reshape(grid.shape)
        return grid

    @classmethod
    def from_points(cls, x_m, y_m, h_m, cell_m: float, extent=None, statistic: str = "mean",
                    fill_nearest: bool = False, name: str = "point cloud") -> TerrainGrid:
        """A grid from scattered site points: per cell the mean, lowest ("min") or highest
        ("max") point; empty cells NaN, or with `fill_nearest` the value of the nearest cell
        with data (scipy)."""
        x = np.asarray(x_m, dtype=float).ravel()
        y = np.asarray(y_m, dtype=float).ravel()
        h = np.asarray(h_m, dtype=float).ravel()
        if x.size == 0:
            raise ProductModelError(f"{name}: no points")
        grid = cls.covering(extent or (x.min(), x.max(), y.min(), y.max()), cell_m, name=name)
        ni, nj = grid.shape
        i = np.floor((x - grid.x0_m) / cell_m).astype(np.int64)
        j = np.floor((y - grid.y0_m) / cell_m).astype(np.int64)
        ok = (i >= 0) & (i < ni) & (j >= 0) & (j < nj) & np.isfinite(h)
        cell = i[ok] * nj + j[ok]
        flat = np.full(ni * nj, np.nan)
        if statistic == "mean":
            n = np.bincount(cell, minlength=ni * nj)
            s = np.bincount(cell, weights=h[ok], minlength=ni * nj)
            with np.errstate(invalid="ignore", divide="ignore"):
                flat = np.where(n > 0, s / n, np.nan)
        elif statistic in ("min", "max"):
            fn = np.fmin if statistic == "min" else np.fmax
            fn.at(flat, cell, h[ok])
        else:
            raise ProductModelError(f"{name}: statistic must be mean, min or max, got {statistic!r}")
        grid.h_m[:] = flat.reshape(ni, nj)
        if fill_nearest and np.isnan(grid.h_m).any() and np.isfinite(grid.h_m).any():
            from scipy import ndimage

            idx = ndimage.distance_transform_edt(np.isnan(grid.h_m), return_distances=False, return_indices=True)
            grid.h_m[:] = grid.h_m[tuple(idx)]
        return grid

    @classmethod
    def from_las(cls, path: str | Path, cell_m: float, axes: str = "EN", classes=None, statistic: str = "mean",
                 fill_nearest: bool = True) -> TerrainGrid:
        """A grid from a LAS/LAZ point cloud, its points read by `read_las_points` (axes and
        classes as there)."""
        north, east, h = read_las_points(path, axes, classes)
        return cls.from_points(north, east, h, cell_m, statistic=statistic, fill_nearest=fill_nearest,
                               name=Path(path).name)

    def save(self, path: str | Path, zone: int) -> None:
        """Write the grid file (.npz, see the module docstring)."""
        with open(path, "wb") as fh:
            np.savez_compressed(fh, format=np.array(GRID_FORMAT), x0_m=self.x0_m, y0_m=self.y0_m,
                                cell_m=self.cell_m, h_m=self.h_m, zone=zone)

    @classmethod
    def load(cls, path: str | Path, site_zone: int | None = None) -> TerrainGrid:
        """Read a grid file; `DesignFileError` if it is not one or its zone is not the site's."""
        try:
            with np.load(str(path), allow_pickle=False) as data:
                if str(data["format"]) != GRID_FORMAT:
                    raise DesignFileError(f"{path}: not a {GRID_FORMAT} file")
                zone = int(data["zone"])
                grid = cls(float(data["x0_m"]), float(data["y0_m"]), float(data["cell_m"]), data["h_m"], Path(path).name)
        except (OSError, KeyError, ValueError) as exc:
            raise DesignFileError(f"{path}: not a terrain grid file ({GRID_FORMAT}): {exc}") from exc
        if site_zone is not None and zone != site_zone:
            raise DesignFileError(f"{path}: terrain grid is in zone {zone} but the site file says zone {site_zone}")
        return grid


class EdgeSweep:
    """The cells a cutting edge sweeps over a terrain grid, gathered a sample at a time.

    `add` takes the edge's two ends (site X, Y, H) at the next sample of the executed path
    and rasters what it swept since the last one (two triangles) and the cells under it into
    `lowest`, the lowest edge height per cell (flat, +inf where nothing was swept); `cut`
    lowers the terrain to it and returns the `Cut`, as `TerrainGrid.cut_swept_edge` does for
    the whole path at once. The work cycle adds a sample every control tick, so that the end
    of a pass is not one long tick rastering the whole pass. A sample takes a few microseconds
    in the C build (`_native.sweep_sample`), a hundred or more in numpy (the same arithmetic,
    the reference). The terrain is not touched until `cut`."""

    def __init__(self, terrain: TerrainGrid, use_native: bool = True):
        self.terrain = terrain
        self.use_native = use_native and _native is not None
        self.lowest = np.full(terrain.h_m.size, np.inf)
        self.samples = 0
        self._last: np.ndarray | None = None  # the previous sample: left and right end, (2, 3)

    def add(self, left_xyh, right_xyh) -> None:
        t = self.terrain
        sample = np.empty((2, 3))
        sample[0], sample[1] = left_xyh, right_xyh
        ni, nj = t.shape
        c = t.cell_m
        if self.use_native:
            _native.sweep_sample(self.lowest, ni, nj, t.x0_m, t.y0_m, c, self._last, sample)
        else:
            left, right = sample
            if self._last is not None:
                pl, pr = self._last
                for a, b, d in ((pl, pr, right), (pl, right, left)):
                    t._raster_triangle(a, b, d, self.lowest, ni, nj, c)
            t._raster_edge(left, right, self.lowest, ni, nj, c)
        self._last = sample
        self.samples += 1

    def cut(self) -> Cut:
        """Lower the terrain along what was swept; the sweep starts again empty."""
        cut = self.terrain._lower_to(self.lowest)
        self.clear()
        return cut

    def clear(self) -> None:
        self.lowest.fill(np.inf)
        self.samples = 0
        self._last = None


def _split_finite(s: np.ndarray, h: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    ok = np.isfinite(h)
    pieces = []
    edges = np.flatnonzero(np.diff(np.concatenate([[0], ok.astype(np.int8), [0]])))
    for a, b in zip(edges[::2], edges[1::2]):
        if b - a >= 2:
            pieces.append((s[a:b], h[a:b]))
    return pieces


# A LAS file's x and y: easting and northing (as GIS tools and drones write them), or the other way round.
LAS_AXES = ("EN", "NE")


def read_las_points(path: str | Path, axes: str = "EN", classes=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The points of a LAS/LAZ file (laspy; LAZ needs lazrs or laszip installed) as site X
    (northing), Y (easting) and H [m], float64. axes: "EN" when the file's x is easting and y
    northing (the GIS order most LAS writers use), "NE" when x is the Japanese X. classes: keep
    only these ASPRS classifications (e.g. (2,) ground). `DesignFileError` for a file laspy
    cannot read."""
    import laspy

    if axes.upper() not in LAS_AXES:
        raise ProductModelError(f"axes must be one of {', '.join(LAS_AXES)}, got {axes!r}")
    try:
        las = laspy.read(str(path))
    except Exception as exc:  # laspy raises its own errors and OSError
        raise DesignFileError(f"{path}: not a readable LAS/LAZ file: {exc}") from exc
    px, py, pz = (np.asarray(v, dtype=float) for v in (las.x, las.y, las.z))
    if classes is not None:
        keep = np.isin(np.asarray(las.classification), list(classes))
        px, py, pz = px[keep], py[keep], pz[keep]
    return (py, px, pz) if axes.upper() == "EN" else (px, py, pz)


def load_terrain(path: str | Path, site_zone: int | None = None, cell_m: float = 0.25, las_axes: str = "EN"):
    """Present terrain from a file, by its suffix: .xml (a LandXML TIN: the first TIN surface,
    returned as a `Tin`), .npz (the grid file), .las/.laz (a point cloud, gridded at cell_m)."""
    suffix = Path(path).suffix.lower()
    if suffix == ".xml":
        from daemon.shared.product_model.landxml import read_landxml
        from daemon.shared.product_model.tin import Tin

        surface = read_landxml(path, site_zone).surface()
        return Tin(surface.points_xyh, surface.triangles, surface.name)
    if suffix == ".npz":
        return TerrainGrid.load(path, site_zone)
    if suffix in (".las", ".laz"):
        return TerrainGrid.from_las(path, cell_m, axes=las_axes)
    raise DesignFileError(f"{path}: unknown terrain file type {suffix!r} (expected .xml, .npz, .las or .laz)")
