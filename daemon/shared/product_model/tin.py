"""A TIN surface in the site frame with a uniform-grid spatial index.

Coordinates: X northing, Y easting, H height [m] (the site frame); azimuths clockwise from grid
north, so the unit direction of azimuth a is (cos a, sin a) in (X, Y).

The index is a uniform grid of square cells over the TIN's plan extent; each cell lists every
triangle whose plan bounding box touches it (compressed: `cell_start`, `cell_tris`). The cell
edge defaults to 1.5 times the side of a square of the mean triangle area, so a cell holds a
handful of triangles whatever the TIN's density. Queries:

- `heights_at(x, y)`: the TIN's height at plan points (NaN outside), vectorised;
- `section(x0, y0, azimuth, s0, s1)`: the exact vertical section along a line: the TIN is
  linear inside each triangle, so the section is the polyline through the points where the line
  crosses triangle edges; cells along the line are found exactly (the crossings of the line with
  the grid lines), so no triangle is missed;
- `triangles_near(x_min, x_max, y_min, y_max)`: candidate triangles for a plan box (used by
  design protection).

Per-triangle data are kept in local coordinates (from the TIN's south-west corner) so that the
barycentric arithmetic does not lose the millimetres of site coordinates of 10^5 m.
"""

from __future__ import annotations

import math

import numpy as np
# np.unique (`triangles_near`, each time design protection builds a patch) imports numpy.ma on
# its first call, 10-30 ms: imported with this module instead, so that it never falls in a tick.
import numpy.ma  # noqa: F401

from daemon.shared.product_model import ProductModelError

# Barycentric slack: a point this far outside a triangle (in barycentric units) still counts
# as inside, so that points on shared edges are never lost to round-off.
INSIDE_EPS = 1e-9
# Section breakpoints closer than this along the line are one point [m].
_MERGE_M = 1e-7


class Tin:
    """A triangulated surface; `points_xyh` (N, 3) site X, Y, H [m], `triangles` (M, 3)
    indices. Triangles must not be vertical (non-zero plan area): `landxml` refuses those."""

    def __init__(self, points_xyh: np.ndarray, triangles: np.ndarray, name: str = "surface",
                 cell_m: float | None = None):
        pts = np.ascontiguousarray(points_xyh, dtype=float)
        tri = np.ascontiguousarray(triangles, dtype=np.int64)
        if pts.ndim != 2 or pts.shape[1] != 3 or tri.ndim != 2 or tri.shape[1] != 3 or len(tri) == 0:
            raise ProductModelError(f"{name}: a TIN needs (N, 3) points and at least one (M, 3) triangle")
        self.name = name
        self.points_xyh = pts
        self.triangles = tri
        self.origin_xy = (float(pts[:, 0].min()), float(pts[:, 1].min()))
        lx = pts[:, 0] - self.origin_xy[0]
        ly = pts[:, 1] - self.origin_xy[1]
        i0, i1, i2 = tri[:, 0], tri[:, 1], tri[:, 2]
        ax, ay, bx, by, cx, cy = lx[i0], ly[i0], lx[i1], ly[i1], lx[i2], ly[i2]
        det = (bx - ax) * (cy - ay) - (cx - ax) * (by - ay)
        if np.any(np.abs(det) < 1e-12):
            k = int(np.flatnonzero(np.abs(det) < 1e-12)[0])
            raise ProductModelError(f"{name}: triangle {k} has no plan area")
        self.ax, self.ay = ax, ay
        # (l1, l2) = M (p - a): barycentric weights of vertices b and c.
        self.m00, self.m01 = (cy - ay) / det, -(cx - ax) / det
        self.m10, self.m11 = -(by - ay) / det, (bx - ax) / det
        self.ha = pts[i0, 2]
        self.dhb = pts[i1, 2] - self.ha
        self.dhc = pts[i2, 2] - self.ha
        self._build_index(lx, ly, cell_m)
        # the per-triangle figures as lists of floats, for `height_at`
        self._scalars = tuple(a.tolist() for a in (self.ax, self.ay, self.m00, self.m01, self.m10, self.m11))
        self._heights = tuple(a.tolist() for a in (self.ha, self.dhb, self.dhc))

    # ------------------------------------------------------------------------------------
    # Index

    def _build_index(self, lx: np.ndarray, ly: np.ndarray, cell_m: float | None) -> None:
        tri = self.triangles
        tx, ty = lx[tri], ly[tri]
        xmin, xmax = tx.min(axis=1), tx.max(axis=1)
        ymin, ymax = ty.min(axis=1), ty.max(axis=1)
        ext_x, ext_y = float(lx.max()), float(ly.max())
        if cell_m is None:
            mean_area = max(ext_x * ext_y, 1e-6) / len(tri)
            cell_m = 1.5 * math.sqrt(mean_area)
        self.cell_m = max(float(cell_m), 1e-3)
        self.ni = int(ext_x // self.cell_m) + 1
        self.nj = int(ext_y // self.cell_m) + 1
        c = self.cell_m
        i_lo = np.clip((xmin // c).astype(np.int64), 0, self.ni - 1)
        i_hi = np.clip((xmax // c).astype(np.int64), 0, self.ni - 1)
        j_lo = np.clip((ymin // c).astype(np.int64), 0, self.nj - 1)
        j_hi = np.clip((ymax // c).astype(np.int64), 0, self.nj - 1)
        wi, wj = i_hi - i_lo + 1, j_hi - j_lo + 1
        counts = wi * wj
        total = int(counts.sum())
        owner = np.repeat(np.arange(len(tri), dtype=np.int64), counts)
        first = np.cumsum(counts) - counts
        offset = np.arange(total, dtype=np.int64) - np.repeat(first, counts)
        wj_rep = np.repeat(wj, counts)
        cells = (np.repeat(i_lo, counts) + offset // wj_rep) * self.nj + np.repeat(j_lo, counts) + offset % wj_rep
        order = np.argsort(cells, kind="stable")
        self.cell_tris = owner[order]
        self.cell_start = np.zeros(self.ni * self.nj + 1, dtype=np.int64)
        np.cumsum(np.bincount(cells, minlength=self.ni * self.nj), out=self.cell_start[1:])

    def _gather(self, cells: np.ndarray) -> np.ndarray:
        """Triangle ids listed in the cells (with repeats)."""
        starts = self.cell_start[cells]
        lens = self.cell_start[cells + 1] - starts
        total = int(lens.sum())
        if total == 0:
            return np.empty(0, dtype=np.int64)
        first = np.cumsum(lens) - lens
        idx = np.repeat(starts - first, lens) + np.arange(total, dtype=np.int64)
        return self.cell_tris[idx]

    def triangles_near(self, x_min: float, x_max: float, y_min: float, y_max: float) -> np.ndarray:
        """Ids of the triangles whose cells touch the plan box (site X/Y) [unique, sorted]."""
        c = self.cell_m
        ox, oy = self.origin_xy
        i0 = max(int((x_min - ox) // c), 0)
        i1 = min(int((x_max - ox) // c), self.ni - 1)
        j0 = max(int((y_min - oy) // c), 0)
        j1 = min(int((y_max - oy) // c), self.nj - 1)
        if i1 < i0 or j1 < j0:
            return np.empty(0, dtype=np.int64)
        # a row's cells j0..j1 are one run of the index: one slice of it per row (design
        # protection asks every second or so, in the tick)
        start, nj = self.cell_start, self.nj
        return np.unique(np.concatenate([self.cell_tris[start[i * nj + j0]:start[i * nj + j1 + 1]] for i in range(i0, i1 + 1)]))

    # ------------------------------------------------------------------------------------
    # Queries

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(X min, X max, Y min, Y max) [m]."""
        used = self.points_xyh[np.unique(self.triangles)]
        return (float(used[:, 0].min()), float(used[:, 0].max()), float(used[:, 1].min()), float(used[:, 1].max()))

    def heights_at(self, x_m, y_m) -> np.ndarray:
        """Heights H [m] of the TIN at site points (X, Y); NaN where no triangle covers."""
        x = np.atleast_1d(np.asarray(x_m, dtype=float)) - self.origin_xy[0]
        y = np.atleast_1d(np.asarray(y_m, dtype=float)) - self.origin_xy[1]
        out = np.full(x.shape, np.nan)
        c = self.cell_m
        with np.errstate(invalid="ignore"):
            ci = np.floor(x / c)
            cj = np.floor(y / c)
        ok = (ci >= 0) & (ci < self.ni) & (cj >= 0) & (cj < self.nj)
        if not ok.any():
            return out
        where = np.flatnonzero(ok)
        cells = ci[ok].astype(np.int64) * self.nj + cj[ok].astype(np.int64)
        starts = self.cell_start[cells]
        lens = self.cell_start[cells + 1] - starts
        total = int(lens.sum())
        if total == 0:
            return out
        first = np.cumsum(lens) - lens
        tris = self.cell_tris[np.repeat(starts - first, lens) + np.arange(total)]
        owner = np.repeat(where, lens)
        dx = x[owner] - self.ax[tris]
        dy = y[owner] - self.ay[tris]
        l1 = self.m00[tris] * dx + self.m01[tris] * dy
        l2 = self.m10[tris] * dx + self.m11[tris] * dy
        inside = (l1 >= -INSIDE_EPS) & (l2 >= -INSIDE_EPS) & (l1 + l2 <= 1.0 + INSIDE_EPS)
        h = self.ha[tris] + l1 * self.dhb[tris] + l2 * self.dhc[tris]
        # Shared edges give equal heights; any inside triangle will do.
        out[owner[inside]] = h[inside]
        return out

    def height_at(self, x_m: float, y_m: float) -> float:
        """Height H [m] at one site point; NaN outside the TIN. The arithmetic of `heights_at`
        on plain floats (a few triangles of one cell: numpy's set-up would cost more)."""
        x, y = x_m - self.origin_xy[0], y_m - self.origin_xy[1]
        c = self.cell_m
        if not (math.isfinite(x) and math.isfinite(y)):
            return math.nan
        ci, cj = math.floor(x / c), math.floor(y / c)
        if not (0 <= ci < self.ni and 0 <= cj < self.nj):
            return math.nan
        cell = ci * self.nj + cj
        out = math.nan
        ax, ay, m00, m01, m10, m11 = self._scalars
        ha, dhb, dhc = self._heights
        for k in self.cell_tris[self.cell_start[cell]:self.cell_start[cell + 1]].tolist():
            dx, dy = x - ax[k], y - ay[k]
            l1 = m00[k] * dx + m01[k] * dy
            l2 = m10[k] * dx + m11[k] * dy
            if l1 >= -INSIDE_EPS and l2 >= -INSIDE_EPS and l1 + l2 <= 1.0 + INSIDE_EPS:
                out = ha[k] + l1 * dhb[k] + l2 * dhc[k]  # the last that covers it, as heights_at
        return out

    def section(self, x0_m: float, y0_m: float, azimuth_rad: float, s0_m: float, s1_m: float) -> list[tuple[np.ndarray, np.ndarray]]:
        """The vertical section along the line through (x0, y0) with grid azimuth
        `azimuth_rad`, from s0 to s1 metres along it (s0 < s1; s is the signed distance from
        (x0, y0)). Returns the covered pieces, in order, each (s_m, h_m) with s strictly
        increasing; exact (the breakpoints are the line's crossings of triangle edges)."""
        if not s1_m > s0_m:
            raise ProductModelError(f"{self.name}: section from s={s0_m:g} m to s={s1_m:g} m is empty")
        ux, uy = math.cos(azimuth_rad), math.sin(azimuth_rad)
        px = x0_m - self.origin_xy[0]
        py = y0_m - self.origin_xy[1]
        tris = self._tris_along(px + s0_m * ux, py + s0_m * uy, ux, uy, s1_m - s0_m)
        if tris.size == 0:
            return []
        # Barycentric weights along the line, l(t) = l0 + t dl, t in metres from s0.
        bx = px + s0_m * ux - self.ax[tris]
        by = py + s0_m * uy - self.ay[tris]
        m00, m01, m10, m11 = self.m00[tris], self.m01[tris], self.m10[tris], self.m11[tris]
        a1, b1 = m00 * bx + m01 * by, m00 * ux + m01 * uy
        a2, b2 = m10 * bx + m11 * by, m10 * ux + m11 * uy
        a = np.stack([a1, a2, 1.0 - a1 - a2])
        b = np.stack([b1, b2, -b1 - b2])
        length = s1_m - s0_m
        with np.errstate(divide="ignore", invalid="ignore"):
            root = -a / b
        lower = np.where(b > 0, root, -np.inf)
        upper = np.where(b < 0, root, np.inf)
        blocked = (b == 0) & (a < -INSIDE_EPS)
        lo = np.maximum(lower.max(axis=0), 0.0)
        hi = np.minimum(upper.min(axis=0), length)
        valid = (hi - lo > _MERGE_M) & ~blocked.any(axis=0)
        if not valid.any():
            return []
        tris, lo, hi = tris[valid], lo[valid], hi[valid]
        a1, b1, a2, b2 = a1[valid], b1[valid], a2[valid], b2[valid]
        h_lo = self.ha[tris] + (a1 + lo * b1) * self.dhb[tris] + (a2 + lo * b2) * self.dhc[tris]
        h_hi = self.ha[tris] + (a1 + hi * b1) * self.dhb[tris] + (a2 + hi * b2) * self.dhc[tris]
        order = np.argsort(lo, kind="stable")
        lo, hi, h_lo, h_hi = lo[order], hi[order], h_lo[order], h_hi[order]
        # Covered pieces: a gap opens where an interval starts after every earlier one ended.
        reach = np.maximum.accumulate(hi)
        breaks = np.flatnonzero(lo[1:] > reach[:-1] + 1e-6) + 1
        pieces = []
        for k0, k1 in zip(np.concatenate([[0], breaks]), np.concatenate([breaks, [len(lo)]])):
            t = np.concatenate([lo[k0:k1], hi[k0:k1]])
            h = np.concatenate([h_lo[k0:k1], h_hi[k0:k1]])
            o = np.argsort(t, kind="stable")
            t, h = t[o], h[o]
            keep = np.concatenate([[True], np.diff(t) > _MERGE_M])
            group = np.cumsum(keep) - 1
            ts = np.bincount(group, weights=t) / np.bincount(group)
            hs = np.bincount(group, weights=h) / np.bincount(group)
            if len(ts) >= 2:
                pieces.append((ts + s0_m, hs))
        return pieces

    def _tris_along(self, px: float, py: float, ux: float, uy: float, length: float) -> np.ndarray:
        """Triangles in the cells a segment (local coordinates) passes through."""
        c = self.cell_m
        ts = [np.array([0.0, length])]
        for p, u, n in ((px, ux, self.ni), (py, uy, self.nj)):
            if abs(u) > 1e-15:
                k0, k1 = sorted(((p) / c, (p + u * length) / c))
                ks = np.arange(max(math.ceil(k0), 0), min(math.floor(k1), n) + 1)
                ts.append((ks * c - p) / u)
        t = np.unique(np.clip(np.concatenate(ts), 0.0, length))
        mid = 0.5 * (t[1:] + t[:-1]) if len(t) > 1 else t
        ci = np.floor((px + mid * ux) / c)
        cj = np.floor((py + mid * uy) / c)
        ok = (ci >= 0) & (ci < self.ni) & (cj >= 0) & (cj < self.nj)
        cells = np.unique(ci[ok].astype(np.int64) * self.nj + cj[ok].astype(np.int64))
        return np.unique(self._gather(cells))


def grid_tin(x_m: np.ndarray, y_m: np.ndarray, h_m: np.ndarray, name: str = "grid") -> Tin:
    """A TIN from a regular grid of heights h_m[i, j] at (x_m[i], y_m[j]); each square split
    along its (i, j)-(i+1, j+1) diagonal; squares with a NaN corner are left out."""
    return Tin(*grid_triangles(x_m, y_m, h_m), name=name)


def grid_triangles(x_m, y_m, h_m) -> tuple[np.ndarray, np.ndarray]:
    """(points (N, 3), triangles (M, 3)) of `grid_tin`."""
    x = np.asarray(x_m, dtype=float)
    y = np.asarray(y_m, dtype=float)
    h = np.asarray(h_m, dtype=float)
    xx, yy = np.meshgrid(x, y, indexing="ij")
    good = np.isfinite(h)
    index = -np.ones(h.shape, dtype=np.int64)
    index[good] = np.arange(int(good.sum()))
    pts = np.column_stack([xx[good], yy[good], h[good]])
    a, b = index[:-1, :-1], index[1:, :-1]
    c, d = index[1:, 1:], index[:-1, 1:]
    quad = (a >= 0) & (b >= 0) & (c >= 0) & (d >= 0)
    t1 = np.column_stack([a[quad], b[quad], c[quad]])
    t2 = np.column_stack([a[quad], c[quad], d[quad]])
    return pts, np.concatenate([t1, t2])
