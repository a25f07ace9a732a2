"""The six phases of the work cycle (seed 2.3) and Table 1's role assignment.

Table 1 of the seed splits every phase between the man (the operator) and the system. The
system never takes a decision the table gives the operator: it does not pick the pattern or
the start point of a job, and it moves on to a next start point by itself only when the
operator asked it to (``advance``); the depth and the unloading speed are the operator's to
change at any time, the system regenerates the trajectory from them.
"""

from __future__ import annotations

from enum import Enum


class Phase(str, Enum):
    SELECT = "select"  # (1) waiting for the operator's pattern and start point
    TRAVEL = "travel"  # (2) bringing the bucket tip to the excavation start point
    EXCAVATE = "excavate"  # (3) from excavating to scooping
    SWING_TO_TRUCK = "swing_to_truck"  # (4) swiveling to the truck
    TO_UNLOAD = "to_unload"  # (5) bringing the bucket to the unloading position
    UNLOAD = "unload"  # (6) unloading
    DONE = "done"  # the job's region reached the design (or the operator stopped it)

    @property
    def number(self) -> int | None:
        """The phase's number in seed 2.3 / Table 1 (None for DONE)."""
        return PHASE_NUMBERS.get(self)


# The phases in which the machine moves under a plan, in the cycle's order.
MOVING_PHASES = (Phase.TRAVEL, Phase.EXCAVATE, Phase.SWING_TO_TRUCK, Phase.TO_UNLOAD, Phase.UNLOAD)

PHASE_NUMBERS = {
    Phase.SELECT: 1,
    Phase.TRAVEL: 2,
    Phase.EXCAVATE: 3,
    Phase.SWING_TO_TRUCK: 4,
    Phase.TO_UNLOAD: 5,
    Phase.UNLOAD: 6,
}

# Seed Table 1: (the man's part, the system's part) per phase.
ROLES: dict[Phase, tuple[tuple[str, ...], tuple[str, ...]]] = {
    Phase.SELECT: (
        ("decision on the finishing stake and excavating pattern", "confirmation of the present topography",
         "decision on the excavation start point"),
        (),
    ),
    Phase.TRAVEL: ((), ("generation of the excavation trajectory", "operation control", "setup of the bucket angle")),
    Phase.EXCAVATE: (("modification of the excavation parameters (depth)",),
                     ("generation and re-generation of the excavation trajectory", "operation control")),
    Phase.SWING_TO_TRUCK: ((), ("setup of the target swiveling motion", "operation control")),
    Phase.TO_UNLOAD: ((), ("setup of the unloading position", "operation control")),
    Phase.UNLOAD: (("modification of the unloading speed",), ("generation of the unloading operation", "operation control")),
}

# Operator decisions (Table 1's man column) as the commands that carry them.
OPERATOR_DECISIONS = {
    "select_pattern": Phase.SELECT,
    "confirm_terrain": Phase.SELECT,
    "set_depth": Phase.EXCAVATE,
    "set_unload_speed": Phase.UNLOAD,
}
