"""A new survey taken into the work cycle's present terrain during a job, beside the tick.

The operator's `load_survey` (`WorkCycle.load_survey`) names a survey file on the machine's
computer (LAS/LAZ, a LandXML TIN, a grid file: `daemon.shared.product_model.survey`). Reading
and fitting it takes tens of milliseconds to seconds, so it is never done in the tick: the
`SurveyLoader` hands the work to the cycle's planner (`daemon.cycle.planner`: inline and at
once in lockstep, on the planner's thread in the service) and takes the result in the first
tick after it is made in which no plan is being made (a plan beside the tick reads the
terrain; the survey changes it only between plans) and no swing is under way with its table of
the ground along the way (`daemon.cycle.arc`: made again in the tick when the terrain changes,
a few milliseconds), so in the excavation, at the truck or before the job starts. Taking it sets every cell the survey
covers to the survey's height, in place (the grid's layout, the design's heights and a pass's
sweep refer to that grid); cells it does not cover keep the machine's. The next pass planned
after that plans on it; a pass already planned, or under way, goes on as planned (its cut
still lowers the new terrain where the edge goes below it).

The work cycle does not wait for it: the joints go on as they were, and the operator's reply
comes in the tick that takes it. `SurveyTaken` is what the as-built record is told
(`WorkCycle.on_survey`). Pure: no clock, no bus, no thread here.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from daemon.cycle.job import JobError
from daemon.cycle.planner import PLANNING, Planner, PlanTicket, Reply
from daemon.shared.product_model.survey import SurveyError, SurveyFit, fit_survey
from daemon.shared.product_model.terrain import LAS_AXES



@dataclass(frozen=True)
class SurveyRequest:
    """`load_survey`'s arguments: the file (on the machine's computer), the name the record
    gives it (default the file's name), the LAS file's axis order ("EN": x easting)."""

    file: str
    name: str | None = None
    las_axes: str = "EN"


@dataclass(frozen=True)
class SurveyTaken:
    """A survey the present terrain now follows: the fit (its heights on the grid, NaN where
    it says nothing), when it was taken (the tick's clock), the cells whose height it changed
    by more than a millimetre, and the volume it added (+) or took (-) over them [m3]."""

    fit: SurveyFit
    t_s: float
    changed_cells: int
    volume_change_m3: float


class SurveyLoader:
    """One survey at a time, read beside the tick and taken in on it (module docstring)."""

    def __init__(self, site, planner: Callable[[], Planner], zone: Callable[[], int | None]):
        """`planner()`: the cycle's planner now (the service sets its own after the cycle is
        made); `zone()`: the site's plane rectangular zone, or None."""
        self.site = site
        self.planner = planner
        self.zone = zone
        self.taken: list[SurveyTaken] = []
        # the survey being read: its request, ticket, planner, what the tick does with it, who waits
        self._asked: tuple[SurveyRequest, PlanTicket, Planner, Callable[[SurveyTaken], dict], Reply | None] | None = None

    @property
    def current(self) -> SurveyTaken | None:
        """The last survey taken in, or None (the terrain the cycle started on)."""
        return self.taken[-1] if self.taken else None

    def load(self, request: SurveyRequest, take: Callable[[SurveyTaken], dict], on_reply: Reply | None = None):
        """Have the survey read and fitted beside the tick; `take(taken)` on the tick once it
        is taken in gives the reply, to `on_reply`. Returns PLANNING: even with the inline
        planner, which reads it at once, it is taken in by the next `step`."""
        if self._asked is not None:
            raise JobError("BUSY", f"load_survey: the survey {self._asked[0].file} is being read; ask again when it is")
        if request.las_axes not in LAS_AXES:
            raise JobError("BAD_VALUE", f"las_axes must be one of {', '.join(LAS_AXES)}, got {request.las_axes!r}")
        grid, zone = self.site.terrain, self.zone()

        def work() -> SurveyFit:  # reads the grid's layout only, never its heights
            return fit_survey(request.file, grid, zone, request.las_axes, request.name)

        runner = self.planner()
        self._asked = (request, runner.submit("load_survey", work), runner, take, on_reply)
        return PLANNING

    def step(self, t_s: float, busy: bool) -> None:
        """In the tick: take the survey in once it is read and `busy` is false: no plan is
        being made (it reads the terrain) and no swing's table of the ground is in use (the
        terrain changed under it would be made again inside the tick, a few milliseconds:
        the survey waits for the excavation or the truck)."""
        if self._asked is None or busy:
            return
        request, ticket, runner, take, on_reply = self._asked
        if not runner.poll(ticket):
            return
        self._asked = None
        try:
            fit = ticket.result()
        except SurveyError as exc:
            error = JobError(exc.code, str(exc))
        except Exception as exc:  # noqa: BLE001 - whatever the reading raised is a refusal, not the tick's
            error = JobError("SURVEY_UNREADABLE", f"{request.file}: {type(exc).__name__}: {exc}")
        else:
            result = take(self._apply(fit, t_s))
            if on_reply is not None:
                on_reply(result, None)
            return
        if on_reply is not None:
            on_reply(None, error)

    def _apply(self, fit: SurveyFit, t_s: float) -> SurveyTaken:
        h = self.site.terrain.h_m
        cover = np.isfinite(fit.h_m)
        delta = fit.h_m[cover] - h[cover]
        changed = int(np.sum(~(np.abs(delta) <= 1e-3)))  # NaN before: a height the grid did not have
        volume = float(np.nansum(delta) * self.site.terrain.cell_area_m2)
        h[cover] = fit.h_m[cover]
        self.site.terrain_changed()
        done = SurveyTaken(fit, t_s, changed, volume)
        self.taken.append(done)
        return done
