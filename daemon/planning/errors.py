"""Errors of the planner: one line each, saying what was refused and why."""

from __future__ import annotations

from daemon.shared.errors import BackhoeError


class PlanningError(BackhoeError):
    """A pass that cannot be planned as asked (out of reach, a joint limit, the design in the
    way, parameters that contradict each other). Exit status 1."""
