"""Composition root: the module that picks concrete parts and builds them from the settings.

- `serve`: the field controller as an asyncio service on the configured bus (`backhoe run`;
  the service itself is `daemon.service.field.FieldService`).
- `load_design`, `load_protection`: the design surface of a J-LandXML file and design
  protection for it.
- `build_work_cycle`, `job_cycle`: the work cycle for a design and a terrain file, and for a
  job file with its scripted operator.

The lockstep runners, which wire the controller to the simulator, are `daemon.lockstep`.
"""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any, Callable

from daemon.loop import CommandSource, Controller
from daemon.service.field import FieldService, ServiceReport
from daemon.shared.settings import Settings, SiteSettings


async def serve(
    settings: Settings,
    site: SiteSettings,
    operator: CommandSource,
    stop: asyncio.Event | None = None,
    exit_when: Callable[[], bool] | None = None,
    on_status: Callable[[Controller], None] | None = None,
    protection: Any = None,
    cycle: Any = None,
    view_dir: Path | str | None = None,
    asbuilt: Any = None,
) -> ServiceReport:
    """Run the controller on the configured bus until `stop` is set (SIGTERM/SIGINT set it
    too) or `exit_when()` turns true; then Block every valve for several cycles and close.
    `view_dir`: the work cycle's planned passes and the design go there for the 3D view;
    `asbuilt`: the cycle's `AsBuiltWriter`, closed after the Block frames (its report in
    the service's)."""
    return await FieldService(settings, site, operator, stop, exit_when, on_status, protection, cycle, view_dir,
                              asbuilt).run()


def load_design(site: SiteSettings, design_path: Path | str):
    """The design surface of a J-LandXML file as a `Tin` (its zone checked against the site)."""
    from daemon.shared.product_model.landxml import read_landxml
    from daemon.shared.product_model.tin import Tin

    surface = read_landxml(design_path, site.site.zone).surface()
    return Tin(surface.points_xyh, surface.triangles, surface.name)


def load_protection(settings: Settings, site: SiteSettings, design):
    """Design protection for a design: a J-LandXML file, or a `Tin` already read."""
    from daemon.shared.product_model.protection import DesignProtection

    tin = load_design(site, design) if isinstance(design, (str, Path)) else design
    return DesignProtection.from_geometry(tin, settings.geometry)


def build_work_cycle(settings: Settings, site: SiteSettings, design, terrain_path: Path | str,
                     centre_xy: tuple[float, float] | None = None, cell_m: float = 0.1):
    """The work cycle for a design (a `Tin`, `load_design`) and a present terrain file: the
    terrain as a grid of `cell_m` (around `centre_xy` within 12 m, else the whole file)."""
    from daemon.cycle.cycle import WorkCycle
    from daemon.cycle.site import SiteModel
    from daemon.shared.product_model.terrain import TerrainGrid, load_terrain

    ground = load_terrain(terrain_path, site.site.zone)
    if isinstance(ground, TerrainGrid):
        terrain = ground.copy()
    else:
        extent = None
        if centre_xy is not None:
            x, y = centre_xy
            extent = (x - 12.0, x + 12.0, y - 12.0, y + 12.0)
        terrain = TerrainGrid.from_tin(ground, cell_m, extent)
    return WorkCycle(settings, SiteModel(design, terrain, settings.cycle.region_half_width_m, site.site.zone))


def job_cycle(settings: Settings, site: SiteSettings, job_file: Any, depth_changes: list[tuple[int, float]] | None = None):
    """The work cycle and its scripted operator for a job file (`daemon.cycle.job.JobFile`):
    the design read once, the terrain grid around the work (the truck and the start point
    bound where the machine stands)."""
    from daemon.cycle.operator import JobScript

    design = load_design(site, job_file.design_path)
    cycle = build_work_cycle(settings, site, design, job_file.terrain_path, (job_file.truck.x_m, job_file.job.y_m))
    cycle.unload_speed = job_file.unload_speed
    return cycle, JobScript(cycle, job_file.job, job_file.truck, depth_changes, finish=job_file.finish)
