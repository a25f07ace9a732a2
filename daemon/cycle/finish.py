"""The finishing passes: after the excavation, shaping passes that take the last layer along
the design and clean the floor of what spilled (seed 3.3(2), 3.8; Table 1: the operator
confirms them).

The excavation passes end a job when the region is down to within `cycle.min_cut_m` of the
design, or when no further pass can be planned; what is left is a layer of a few centimetres
and the heaps of soil spilled in the scooping and on the way to the truck, which the
machine's terrain knows only after a survey (`load_survey`). The finishing looks along the dig
line for the terrain standing more than `cycle.finish_tolerance_m` above the design, normal to
it (`SiteModel.start_candidates` with that bound: the deepest first, the far side first on a
tie; on the trench's 1:0.25 wall a vertical excess four times the bound, where a 10 cm cell
of a survey spans 40 cm of the design's height), across the region's width, not only in the
boom plane (a heap spilled beside the plane is under the bucket's width all the same: the
pass plans on the highest terrain across it, `Finishing.under_bucket`), and plans from there the shaping pass of the design's kind under it (a floor, a cut
slope rising away from the machine, an embankment slope falling away from it:
`daemon.planning.shaping.design_kind`): the tip follows the design toward the machine, the
whole bucket on or above it, and each pass's scrapings go to the truck like any load. A start
whose pass cut less than FINISH_MIN_CUT_M3 is not tried again in the same finishing (soil the
bucket cannot reach from there: without it the same pass would be planned again and again).
Pure: no clock, no bus; the searches run in the planner beside the tick.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from daemon.cycle.job import MIN_AHEAD_OF_FOOT_M, JobRequest
from daemon.cycle.machine import body_frame
from daemon.cycle.site import SECTION_STEP_M
from daemon.cycle.start import StartPoints, left_at
from daemon.shared.geometry import kinematics as kin
from daemon.planning import Plan, PlanningError, Polyline
from daemon.planning.shaping import design_kind

# A finishing pass sweeping less than this (m2, in the boom plane) is not worth the cycle: a
# layer 2 cm thick over half a metre.
FINISH_MIN_AREA_M2 = 0.01
# A finishing pass that cut less than this (bank m3, the machine's measure) from its start
# leaves the start out of the rest of the finishing (module docstring) ...
FINISH_MIN_CUT_M3 = 0.005
# ... and so does every start within this of it (m along the dig line: the candidates' spacing).
FINISH_TRIED_M = 0.3
# At most this many places along the dig line are looked at (the candidates lie 0.3 m apart) ...
FINISH_PLACES = 40
# ... each judged by the terrain at these shares of the region's half width to either side of
# the boom plane (0.3 m of 0.45 at most: a survey's cell at the cut's edge may take its height
# from a point on the ground beside the cut, 2 m higher on the demo's trench, and planned on,
# every pass from there was refused).
ACROSS_SHARES = (-2.0 / 3.0, -1.0 / 3.0, 0.0, 1.0 / 3.0, 2.0 / 3.0)
# A finishing pass refused (its way toward the machine beyond a joint's range near the tracks,
# most often) is tried again with these shorter runs along the design (m).
SHORTER_RUNS_M = (1.5, 0.8)
# The finishing ends after this many passes even where the terrain still stands above the
# tolerance (each is a whole cycle to the truck and back).
FINISH_PASSES_MAX = 20


def finishing_job(job: JobRequest, mode: str) -> JobRequest:
    """The job's request for one finishing pass: its soil, depth (the most a pass takes below
    the terrain) and tip angle, the shaping `mode` of the design under the start."""
    return dataclasses.replace(job, mode=mode)


class Finishing:
    """The finishing passes of a job from where the machine stands (module docstring)."""

    def __init__(self, starts: StartPoints, tolerance_m: float):
        self.starts = starts
        self.site = starts.site
        self.tolerance_m = tolerance_m

    def under_bucket(self, frame):
        """Along the dig line of `frame` (body x from where the front ends to the reach,
        within the region's stretch of it): the highest terrain across the region's width
        (at ACROSS_SHARES of it; body z, NaN where none is known) and the most it stands above the design there (m;
        NaN off the design)."""
        site = self.site
        x = np.arange(MIN_AHEAD_OF_FOOT_M, self.starts.reach_m, SECTION_STEP_M)
        z_top = np.full(x.size, -np.inf)
        excess = np.full(x.size, -np.inf)
        for share in ACROSS_SHARES:
            body = np.column_stack([x, np.full(x.size, share * site.half_width_m), np.zeros(x.size)])
            pts = frame.to_site_array(body)
            t = site.terrain.heights_at(pts[:, 0], pts[:, 1])
            d = site.design.heights_at(pts[:, 0], pts[:, 1])
            top = frame.to_body_array(np.column_stack([pts[:, 0], pts[:, 1], t]))[:, 2]
            z_top = np.where(np.isfinite(t), np.maximum(z_top, top), z_top)
            excess = np.where(np.isfinite(t) & np.isfinite(d), np.maximum(excess, t - d), excess)
        r = site.region
        if r is not None:  # within the region's stretch of the line (as `SiteModel.excess_along`)
            pts = frame.to_site_array(np.column_stack([x, np.zeros(x.size), np.zeros(x.size)]))
            s = (pts[:, 0] - r.x0_m) * math.cos(r.azimuth_rad) + (pts[:, 1] - r.y0_m) * math.sin(r.azimuth_rad)
            excess = np.where((s >= r.s0_m - SECTION_STEP_M) & (s <= r.s1_m + SECTION_STEP_M), excess, -np.inf)
        return x, np.where(np.isfinite(z_top), z_top, np.nan), np.where(np.isfinite(excess), excess, np.nan)

    def terrain_line(self, frame, section: Polyline | None) -> Polyline | None:
        """The terrain a finishing pass plans on: the boom plane's section, raised to the
        highest terrain across the region's width along the dig line (`under_bucket`)."""
        if section is None:
            return None
        x, z, _ = self.under_bucket(frame)
        ok = np.isfinite(z)
        if not ok.any():
            return section
        x, z = x[ok], np.maximum(z[ok], section.z_at(x[ok]))
        keep = (section.x_m < x[0] - 1e-9) | (section.x_m > x[-1] + 1e-9)
        xs = np.concatenate([section.x_m[keep], x])
        zs = np.concatenate([section.z_m[keep], z])
        order = np.argsort(xs)
        return Polyline(xs[order], zs[order], f"{section.name}, the highest across the bucket")

    def candidates(self, state, dig_swing: float, layer_m: float, tried: list[float]):
        """The dig line's body frame, where the terrain stands more than the tolerance above
        the design, normal to it, across the region's width (body x, the height above the
        design there), best first (the deepest, soil within one layer `layer_m` of it a tie,
        the far side first on a tie, as `SiteModel.start_candidates`; 0.3 m apart), and those
        of them a finishing pass may start from (the starts `tried` left out)."""
        frame = body_frame(state, dig_swing, self.starts.geometry)
        x, _, excess = self.under_bucket(frame)
        _, design = self.site.section(frame)
        slope = design.slope_at(x, side=-1.0) if design is not None else np.zeros(x.size)
        keep = np.isfinite(excess) & (excess / np.sqrt(1.0 + slope * slope) > self.tolerance_m)
        found: list[tuple[float, float]] = []
        if keep.any():
            x, excess = x[keep], excess[keep]
            rank = np.floor((excess.max() - excess) / layer_m) if layer_m > 0.0 else -np.round(excess, 2)
            for i in np.lexsort((-x, rank)):
                if all(abs(x[i] - xo) > 0.3 for xo, _ in found):
                    found.append((float(x[i]), float(excess[i])))
                if len(found) >= FINISH_PLACES:
                    break
        return frame, found, [(x, e) for x, e in found if all(abs(x - t) > FINISH_TRIED_M for t in tried)]

    def plan_at(self, state, job: JobRequest, x: float, depth, dig_swing: float) -> Plan:
        """The finishing pass from body x: the shaping mode of the design there, along it
        toward the machine as far as a shaping pass goes, or, refused, SHORTER_RUNS_M."""
        frame = body_frame(state, dig_swing, self.starts.geometry)
        section, design = self.site.section(frame)
        if design is None or not design.x_m[0] < x <= design.x_m[-1]:
            raise PlanningError(f"no design under x={x:.2f} m on the dig line")
        mode = design_kind(float(design.slope_at(x, side=-1.0)))
        request, terrain = finishing_job(job, mode), self.terrain_line(frame, section)
        try:
            return self.starts.plan_at(state, request, x, None, depth, dig_swing, terrain)
        except (PlanningError, kin.KinematicsError) as exc:
            refused = exc
        for run in SHORTER_RUNS_M:  # the whole run toward the machine refused: a shorter one
            try:
                return self.starts.plan_at(state, request, x, None, depth, dig_swing, terrain, run)
            except (PlanningError, kin.KinematicsError):
                continue
        raise refused

    def next_pass(self, state, job: JobRequest, depth, dig_swing: float, layer_m: float, tried: list[float]):
        """The next finishing pass: (plan, 0.0, start x) or None, why each start was refused,
        and where the terrain still stands above the tolerance (`left_at`) when none plans."""
        frame, above, candidates = self.candidates(state, dig_swing, layer_m, tried)
        refused = [f"x={x:.2f} m: a finishing pass from there cut less than {FINISH_MIN_CUT_M3:g} m3"
                   for x, _ in above if (x, _) not in candidates]
        for x, _ in candidates:
            try:
                plan = self.plan_at(state, job, x, depth, dig_swing)
            except (PlanningError, kin.KinematicsError) as exc:
                refused.append(f"x={x:.2f} m: {exc}")
                continue
            if plan.area_m2 < FINISH_MIN_AREA_M2:
                refused.append(f"x={x:.2f} m: the {plan.mode} pass would sweep only {plan.area_m2:.3f} m2")
                continue
            return (plan, 0.0, x), refused, left_at(frame, above)
        return None, refused, left_at(frame, above)

    def why_done(self, refused: list[str], left: list[dict]) -> str:
        """Why the finishing ends: the dig line is within the tolerance of the design, or no
        finishing pass can be planned from here (the first refusal, where the soil is left)."""
        tol = f"{self.tolerance_m:g} m"
        above = self.site.excess_m3(self.tolerance_m)
        if not left:
            return f"finished: the terrain along the dig line is within {tol} of the design ({above:.3f} m3 above it by more in the region)"
        deepest = max(left, key=lambda c: c["excess_m"])
        first = f": {refused[0]}" if refused else ""
        return (f"finished as far as it can be from here: no finishing pass plans from the {len(left)} places more than {tol} "
                f"above the design{first}; up to {deepest['excess_m']:.2f} m above it at X={deepest['x_m']:.2f} "
                f"Y={deepest['y_m']:.2f} (`left_at`)")
