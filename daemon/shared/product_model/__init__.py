"""The product model (seed 3.1): the design the machine works toward and the ground it works in.

Owns, in the site frame (Japan Plane Rectangular CS, X northing, Y easting, H orthometric):

- `landxml`: a streaming J-LandXML / LandXML 1.2 TIN reader and writer (lxml);
- `tin`: a TIN with a uniform-grid spatial index: height at (X, Y), vertical sections;
- `terrain`: the present terrain as a height grid, from a TIN, a grid file or a LAS/LAZ point
  cloud, lowered as the bucket's cutting edge sweeps through it;
- `survey`: a new survey (LAS/LAZ cloud, TIN, grid file) fitted onto the machine's terrain grid,
  with coded refusals;
- `volumes`: cut and fill between terrain and design, the volume still to dig;
- `protection`: the signed distance from the bucket (cutting edge and bottom, over its width)
  to the design surface, every tick;
- `section`: the vertical section of design and terrain in the boom plane, as the
  `daemon.shared.geometry.profile.Polyline`s planning consumes;
- `asbuilt`: the durable as-built store (SQLite, WAL, one transaction per pass) and its exports;
- `example`: the generator of the shipped example site (config/example-*.xml).

Everything but `asbuilt` is pure: numpy/scipy/lxml, no clock, no asyncio, no bus.
docs/product-model.md is the reference.
"""

from __future__ import annotations

from daemon.shared.errors import BackhoeError, ConfigError


class ProductModelError(BackhoeError):
    """A product-model query that has no answer (e.g. a section that misses the surface)."""


class DesignFileError(ConfigError):
    """A design or terrain file that cannot be used; the line names the file, element and line."""
