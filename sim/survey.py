"""A survey of the simulator's ground, as a site takes one with a drone or a scanner.

`survey_points(terrain, settings, seed)` samples the simulator's true height grid (`sim.terrain`:
the bench or the terrain file, every cut and every heap of spilled soil) at points placed
uniformly at random over the grid (or an `extent` of it), `survey.density_per_m2` of them a
square metre, each with Gaussian vertical noise of `survey.noise_m`; `write_las` writes them as
a LAS 1.4 point cloud (point format 6, millimetre scale, every point class 2 "ground"), x the
easting and y the northing as GIS tools and drone software write them, with the site's plane
rectangular zone (JGD2011, EPSG:6669-6687) as the file's coordinate system when it is given.
`write_survey` does both. Points are drawn on the file's millimetres. The controller reads it as any survey (`daemon.shared.product_model`'s
LAS reader). Seeded from the simulator's seed and `survey.seed`: the same seeds and the same
ground give the same file.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sim.terrain import Terrain

GROUND_CLASS = 2  # ASPRS classification: ground
LAS_SCALE_M = 0.001
JGD2011_ZONE_I_EPSG = 6669  # zone n is EPSG 6668 + n


@dataclass(frozen=True)
class SurveyPoints:
    """Surveyed points in the site frame: X northing, Y easting, H [m]."""

    x_m: np.ndarray
    y_m: np.ndarray
    h_m: np.ndarray
    extent: tuple[float, float, float, float]  # X min, X max, Y min, Y max surveyed [m]


def survey_points(terrain: Terrain, settings, seed: int = 0,
                  extent: tuple[float, float, float, float] | None = None) -> SurveyPoints:
    """Points of the true ground: `settings` is the sim file's `[survey]` (density, noise, its
    seed), `seed` the simulator's; `extent` (X min, X max, Y min, Y max) within the grid, by
    default the whole grid."""
    nx, ny = terrain.shape
    grid = (terrain.x0_m, terrain.x0_m + nx * terrain.cell_m, terrain.y0_m, terrain.y0_m + ny * terrain.cell_m)
    if extent is None:
        extent = grid
    x0, x1 = max(extent[0], grid[0]), min(extent[1], grid[1])
    y0, y1 = max(extent[2], grid[2]), min(extent[3], grid[3])
    if not (x1 > x0 and y1 > y0):
        raise ValueError(f"survey extent {extent} does not overlap the simulator's grid {grid}")
    rng = np.random.default_rng((int(seed), int(settings.seed)))
    n = max(1, int(round(settings.density_per_m2 * (x1 - x0) * (y1 - y0))))
    # on the file's millimetres, so that the points are what the file holds; one on the far
    # edge would belong to no cell: it is kept a millimetre inside
    x = np.clip(np.round(rng.uniform(x0, x1, n), 3), x0, x1 - LAS_SCALE_M)
    y = np.clip(np.round(rng.uniform(y0, y1, n), 3), y0, y1 - LAS_SCALE_M)
    h = np.round(terrain.heights_at(x, y) + rng.normal(0.0, settings.noise_m, n), 3)
    return SurveyPoints(x, y, h, (x0, x1, y0, y1))


def write_las(path: str | Path, points: SurveyPoints, zone: int | None = None) -> Path:
    """Write the points as a LAS 1.4 file (module docstring; compressed, LAZ, when the path
    ends in .laz, which needs lazrs or laszip); the path written."""
    import laspy

    path = Path(path)
    header = laspy.LasHeader(point_format=6, version="1.4")
    header.scales = np.full(3, LAS_SCALE_M)
    # offsets on whole metres below the points, so that every point fits the 32-bit integers
    header.offsets = np.array([math.floor(points.y_m.min()), math.floor(points.x_m.min()), math.floor(points.h_m.min())])
    if zone is not None:
        from pyproj import CRS

        header.add_crs(CRS.from_epsg(JGD2011_ZONE_I_EPSG + int(zone) - 1))
    las = laspy.LasData(header)
    las.x, las.y, las.z = points.y_m, points.x_m, points.h_m
    las.classification = np.full(points.x_m.size, GROUND_CLASS, dtype=np.uint8)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    las.write(str(tmp), do_compress=path.suffix.lower() == ".laz")
    tmp.replace(path)  # a reader never sees half a file
    return path


def write_survey(path: str | Path, terrain: Terrain, settings, seed: int = 0, zone: int | None = None,
                 extent: tuple[float, float, float, float] | None = None) -> SurveyPoints:
    """Survey the ground (`survey_points`) and write it to `path` (`write_las`); the points."""
    points = survey_points(terrain, settings, seed, extent)
    write_las(path, points, zone)
    return points


def survey_of(machine, path: str | Path, extent: tuple[float, float, float, float] | None = None) -> SurveyPoints:
    """A survey of a `sim.machine.SimMachine`'s ground as it is now, written to `path`: its sim
    file's `[survey]` and seed, its site's zone. The call of `backhoe sim --survey`, and of a
    lockstep run's `on_step` (`daemon.lockstep.run_job_lockstep`) that surveys mid-job."""
    return write_survey(path, machine.plant.terrain, machine.sim.survey, machine.sim.sim.seed, machine.site.site.zone,
                        extent)
