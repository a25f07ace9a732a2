"""A new survey of the present terrain, fitted onto the machine's terrain grid.

A site surveys its ground again during a job (a drone, a scanner, a rover) and the machine's
present terrain is replaced by it where it covers the grid. `fit_survey(path, layout, zone)`
reads the survey file and returns its heights on the layout of the machine's grid (a
`SurveyFit`): per cell the survey's height, NaN where the survey says nothing. The file, by its
suffix:

- ``.las`` / ``.laz``: a point cloud, read by `terrain.read_las_points` (the one LAS reader;
  axes "EN" by default: x easting, y northing). Each cell takes the mean of its points; a
  cell without a point of its own takes the nearest cell that has one within `FILL_M`
  (sparse clouds: 10 points per m2 leave most 10 cm cells empty), and stays NaN farther out,
  so that the survey's edge is not spread over ground it did not see;
- ``.xml``: a (J-)LandXML TIN surface (the first), its height at every cell centre it covers;
  a file naming another plane rectangular zone than the site's is outside the site;
- ``.npz``: the terrain grid file (`TerrainGrid.save`), which must have the grid's layout.

Refusals are `SurveyError`s with a code a client can branch on: ``SURVEY_MISSING`` (no such
file), ``SURVEY_UNREADABLE`` (not a survey this reads: suffix, format, no points),
``SURVEY_OUTSIDE_SITE`` (coordinates no site of the zone has: beyond the plane rectangular
frame's bounds, or another zone), ``SURVEY_NO_OVERLAP`` (on the site, but no cell of the
machine's grid under it), ``SURVEY_LAYOUT`` (a grid file of another layout),
``SURVEY_TOO_LARGE`` (a file over `SURVEY_MAX_BYTES`). Pure: numpy and
scipy, the file read and nothing written; no clock.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from daemon.shared.geometry.frames import SITE_H_MAX_M, SITE_H_MIN_M, SITE_XY_LIMIT_M
from daemon.shared.product_model import DesignFileError
from daemon.shared.product_model.terrain import TerrainGrid, read_las_points

SURVEY_SUFFIXES = (".las", ".laz", ".xml", ".npz")
# The largest survey file read: about 17 million LAS points (30 bytes each), read whole into
# memory on the planner's thread in a few seconds; plans wait behind it, so a larger file is
# refused rather than read (thin it, or crop it to the work's area, first).
SURVEY_MAX_BYTES = 512 * 1024 * 1024
# A cell with no point of its own takes the nearest cell with one within this distance [m].
FILL_M = 0.3


class SurveyError(DesignFileError):
    """A survey file that cannot replace the terrain; `code` says why (module docstring)."""

    def __init__(self, code: str, message: str):
        super().__init__(message)
        self.code = code


@dataclass(frozen=True)
class SurveyFit:
    """A survey on the machine's grid: `h_m` shaped like the grid, NaN where it says nothing.
    `points`: what the file held (cloud points, TIN vertices, grid cells); `cells`: the grid's
    cells it gives a height; `sha256`: of the file, so that a record names exactly which
    survey it was."""

    name: str
    source: str
    kind: str  # "point cloud", "TIN" or "grid"
    points: int
    cells: int
    h_m: np.ndarray
    sha256: str


def layout_text(grid: TerrainGrid) -> str:
    """A grid's layout in words: its cells, their size, its corner."""
    ni, nj = grid.shape
    return f"{ni} x {nj} cells of {grid.cell_m:g} m from X={grid.x0_m:.3f} Y={grid.y0_m:.3f}"


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _check_on_site(path: Path, x: np.ndarray, y: np.ndarray, h: np.ndarray) -> None:
    far = (np.abs(x) > SITE_XY_LIMIT_M) | (np.abs(y) > SITE_XY_LIMIT_M) | (h < SITE_H_MIN_M) | (h > SITE_H_MAX_M)
    if far.any():
        k = int(np.flatnonzero(far)[0])
        raise SurveyError("SURVEY_OUTSIDE_SITE", f"{path}: {int(far.sum())} of {far.size} points lie outside the site's "
                          f"frame (e.g. X={x[k]:.1f} Y={y[k]:.1f} H={h[k]:.1f} m; a plane rectangular zone's X and Y are "
                          f"within {SITE_XY_LIMIT_M:.0f} m, H within {SITE_H_MIN_M:g}..{SITE_H_MAX_M:g} m): "
                          "another coordinate system, or its axes the other way round")


def _cloud_on(layout: TerrainGrid, x: np.ndarray, y: np.ndarray, h: np.ndarray) -> np.ndarray:
    """The points' mean per cell of the layout, empty cells filled from within FILL_M."""
    ni, nj = layout.shape
    i = np.floor((x - layout.x0_m) / layout.cell_m).astype(np.int64)
    j = np.floor((y - layout.y0_m) / layout.cell_m).astype(np.int64)
    ok = (i >= 0) & (i < ni) & (j >= 0) & (j < nj)
    cell = i[ok] * nj + j[ok]
    n = np.bincount(cell, minlength=ni * nj)
    s = np.bincount(cell, weights=h[ok], minlength=ni * nj)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.where(n > 0, s / n, np.nan).reshape(ni, nj)
    empty = np.isnan(out)
    if empty.any() and not empty.all():
        from scipy import ndimage

        dist, idx = ndimage.distance_transform_edt(empty, return_distances=True, return_indices=True)
        near = empty & (dist * layout.cell_m <= FILL_M)
        out[near] = out[tuple(idx)][near]
    return out


def fit_survey(path: str | Path, layout: TerrainGrid, zone: int | None = None, las_axes: str = "EN",
               name: str | None = None) -> SurveyFit:
    """The survey in `path` on `layout`'s grid (its heights are not read, only its cells);
    `zone`: the site's plane rectangular zone, which a LandXML survey must name (or none).
    Raises `SurveyError` (module docstring)."""
    path = Path(path)
    if not path.is_file():
        raise SurveyError("SURVEY_MISSING", f"{path}: no such file on the machine's computer")
    suffix = path.suffix.lower()
    if suffix not in SURVEY_SUFFIXES:
        raise SurveyError("SURVEY_UNREADABLE", f"{path}: not a survey file by its suffix {suffix!r} "
                          f"(expected {', '.join(SURVEY_SUFFIXES)})")
    size = path.stat().st_size
    if size > SURVEY_MAX_BYTES:
        raise SurveyError("SURVEY_TOO_LARGE", f"{path}: {size / 2**20:.0f} MiB, more than the {SURVEY_MAX_BYTES / 2**20:.0f} MiB "
                          "a survey may have (plans wait while it is read): thin it or crop it to the work's area")
    name = name or path.name
    try:
        if suffix in (".las", ".laz"):
            x, y, h = read_las_points(path, las_axes)
            kind, points = "point cloud", int(x.size)
            if not points:
                raise SurveyError("SURVEY_UNREADABLE", f"{path}: a point cloud with no points")
            _check_on_site(path, x, y, h)
            h_m = _cloud_on(layout, x, y, h)
        elif suffix == ".xml":
            from daemon.shared.product_model.landxml import read_landxml
            from daemon.shared.product_model.tin import Tin

            lx = read_landxml(path)
            if zone is not None and lx.zone is not None and lx.zone != zone:
                raise SurveyError("SURVEY_OUTSIDE_SITE", f"{path}: a survey in plane rectangular zone {lx.zone}; "
                                  f"the site is in zone {zone}")
            surface = lx.surface()
            xyh = surface.points_xyh
            kind, points = "TIN", int(len(xyh))
            _check_on_site(path, xyh[:, 0], xyh[:, 1], xyh[:, 2])
            xx, yy = layout.centres()
            h_m = Tin(xyh, surface.triangles, surface.name).heights_at(xx.ravel(), yy.ravel()).reshape(layout.shape)
        else:
            grid = TerrainGrid.load(path, zone)
            if not grid.same_layout(layout):
                raise SurveyError("SURVEY_LAYOUT", f"{path}: a grid of {layout_text(grid)}; the machine's terrain is "
                                  f"{layout_text(layout)} (a grid survey must have its layout; a point cloud or a TIN "
                                  "is fitted onto it)")
            kind, points = "grid", int(np.isfinite(grid.h_m).sum())
            h_m = grid.h_m
    except SurveyError:
        raise
    except DesignFileError as exc:
        raise SurveyError("SURVEY_UNREADABLE", str(exc)) from exc
    h_m = np.asarray(h_m, dtype=float)
    cells = int(np.isfinite(h_m).sum())
    if not cells:
        x0, x1, y0, y1 = layout.extent
        raise SurveyError("SURVEY_NO_OVERLAP", f"{path}: the survey ({kind}, {points} points) covers no cell of the "
                          f"machine's terrain (X {x0:.2f}..{x1:.2f}, Y {y0:.2f}..{y1:.2f} m)")
    return SurveyFit(name, str(path.resolve()), kind, points, cells, h_m, _sha256(path))
