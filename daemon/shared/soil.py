"""Seed Table 2: the classes of workability and their dipper coefficient K_d (the bucket fill
factor: the share of the heaped capacity one pass really brings up), shared by the planner
(`daemon.planning.soil`, which adds each class's depth and tip angle) and the simulator's
soil (`sim.soil`, which adds its mechanics).

The ranges are the table's exactly: note its gap between 0.90 and 0.95 and between 0.80 and
0.85, and that 0.70 closes one range and opens the next.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Table2Class:
    name: str
    severity: str
    soils: str
    kd_min: float
    kd_max: float

    @property
    def kd(self) -> float:
        """Representative K_d: the middle of the class's range."""
        return 0.5 * (self.kd_min + self.kd_max)


TABLE_2: tuple[Table2Class, ...] = (
    Table2Class(
        "easy",
        "Easy to excavate",
        "Packed soil, dry and fine earth and sand, loose soil, sandy clay, finely crushed rock",
        0.95,
        1.0,
    ),
    Table2Class(
        "relatively-easy",
        "Relatively easy to excavate",
        "Material that can be crushed without blasting but becomes porous when it is crushed, "
        "clay, small granulated gravel, compact soil",
        0.85,
        0.90,
    ),
    Table2Class(
        "slightly-difficult",
        "Slightly difficult to excavate",
        "Material that can be crushed with light blasting, finely cracked limestone and sandstone, "
        "damp clay, conglomerate with cobblestones",
        0.70,
        0.80,
    ),
    Table2Class(
        "difficult",
        "Difficult to excavate",
        "Blasted rock, bulky porous material, hard shale, limestone, granite, sandstone, "
        "conglomerate, till (stiff clay)",
        0.50,
        0.70,
    ),
)

TABLE_2_BY_NAME: dict[str, Table2Class] = {c.name: c for c in TABLE_2}
