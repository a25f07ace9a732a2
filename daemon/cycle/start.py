"""Where a pass starts: the job's pass planned from a start point on the dig line
(`StartPoints.plan_at`), the search for the next start point along the design when the
operator asked for ``advance`` (`StartPoints.next_pass`, `search_next_pass`), and, when none
can be planned, where the soil left above the design lies (`left_at`) and why the job ends
there (`why_no_pass`). Pure: no clock, no bus; the searches run in the planner."""

from __future__ import annotations

import math
from typing import Callable

from daemon.cycle.job import MIN_AHEAD_OF_FOOT_M, JobRequest
from daemon.cycle.machine import body_frame, scaled_machine
from daemon.cycle.site import SiteModel
from daemon.shared.geometry import frames
from daemon.shared.geometry import kinematics as kin
from daemon.planning import Plan, PlanningError, plan_pass
from daemon.shared.settings import Settings


# A start point the cycle cannot plan a pass from is answered with the nearest one it can, for
# the operator to select (`StartPoints.propose`): tried along the dig line first, nearest
# first (nearer the machine, then farther), then across it at the point asked for; at most
# PROPOSALS_TRIED plans (each some 20-30 ms, in the planner beside the tick).
PROPOSAL_ALONG_M = (0.25, 0.5, 0.75, 1.0, 1.5, 2.0)
PROPOSAL_ACROSS_M = (0.5, 1.0)
PROPOSALS_TRIED = 16
PROPOSAL_SLACK_M = 0.02


class StartPoints:
    """The job's passes from a start point, and the search for the next one along the design."""

    def __init__(self, settings: Settings, site: SiteModel, swing_ground=None):
        """`swing_ground`: the ground along the swing (`arc.SwingGround`), which an approach
        first rises above where it starts (None: the boom plane's ground only)."""
        self.swing_ground = swing_ground
        self.cfg = settings.cycle
        self.geometry = settings.geometry
        self.site = site
        self.machine = scaled_machine(settings, self.cfg.plan_rate_share)
        self.reach_m = kin.max_reach_m(settings.geometry, settings.joints)  # the tip from the boom foot pin

    def plan_at(self, state, job: JobRequest, x: float, z: float | None, depth, swing: float, terrain=None,
                pull_m: float | None = None) -> Plan:
        """The job's pass (its pattern, soil and tip angle) from body x (and z) at `swing`;
        `terrain`: the terrain line it plans on (default the boom plane's section); `pull_m`:
        `plan_pass`'s (a shaping pass's longest run)."""
        frame = body_frame(state, swing, self.geometry)
        section, design = self.site.section(frame)
        terrain = section if terrain is None else terrain
        start = (x, z) if z is not None else x
        rise_over = None
        if self.swing_ground is not None and "swing" in state.joints:
            rise_over = self.swing_ground.envelope(state, state.joints["swing"].angle_rad, swing)
        return plan_pass(job.mode, start, depth, job.soil, terrain, design, self.machine, from_pose=state.tip_body,
                         clearance_m=self.cfg.clearance_m, tip_angle_rad=job.tip_angle_rad, rise_over=rise_over, pull_m=pull_m)

    def propose(self, state, job: JobRequest, depth, swing: float, x: float, here_too: bool = False) -> dict | None:
        """The nearest start point to body x `x` on the dig line at `swing` from which the
        job's pass plans (on the terrain, sweeping at least 0.02 m2), as the reply's
        `proposed_start`: site X, Y, the terrain's height there and how far it is from the
        point asked for (m); None when none of the PROPOSALS_TRIED nearest does. `here_too`:
        `x` itself is tried first (a point moved into the reach)."""
        offsets = [(0.0, 0.0)] if here_too else []
        offsets += [(sign * a, 0.0) for a in PROPOSAL_ALONG_M for sign in (-1.0, 1.0)]
        offsets += [(0.0, sign * c) for c in PROPOSAL_ACROSS_M for sign in (-1.0, 1.0)]
        tried = 0
        for along, across in offsets:
            bx = x + along
            if not MIN_AHEAD_OF_FOOT_M < bx < self.reach_m:
                continue
            if tried >= PROPOSALS_TRIED:
                break
            tried += 1
            # across the plane: the swing turned by the angle that moves a point at this radius
            # from the swing centre sideways by `across`
            turn = swing + across / max(bx + self.geometry.boom_foot_forward_m, 1.0)
            frame = body_frame(state, turn, self.geometry)
            p = frame.to_site(frames.BodyPoint(bx, 0.0, 0.0))
            x_m, y_m = round(p.x_m, 3), round(p.y_m, 3)
            h = self.site.terrain.height_at(x_m, y_m)
            if not math.isfinite(h):
                continue
            # the point as the reply gives it (to the millimetre) must plan, and still plan
            # PROPOSAL_SLACK_M either way along the line (the machine's own position moves by
            # centimetres before the operator selects it): one on the edge of a design's part
            # was refused when selected
            back = frame.to_body(frames.SitePoint(x_m, y_m, float(h))).x_m
            if not all(self._plans(state, job, back + d, depth, turn) for d in (0.0, -PROPOSAL_SLACK_M, PROPOSAL_SLACK_M)):
                continue
            return {"x_m": x_m, "y_m": y_m, "h_m": round(float(h), 3), "moved_m": round(math.hypot(along, across), 2)}
        return None

    def _plans(self, state, job: JobRequest, x: float, depth, swing: float) -> bool:
        try:
            return self.plan_at(state, job, x, None, depth, swing).area_m2 >= 0.02
        except (PlanningError, kin.KinematicsError):
            return False

    def candidates(self, state, dig_swing: float, layer_m: float):
        """The dig line's body frame and where a next pass may start on it, best first
        (`SiteModel.start_candidates`, a pass's depth `layer_m` counted as one layer)."""
        frame = body_frame(state, dig_swing, self.geometry)
        return frame, self.site.start_candidates(frame, self.cfg.min_cut_m, self.reach_m, layer_m=layer_m)

    def next_pass(self, state, job: JobRequest, depth, dig_swing: float, layer_m: float):
        """The next pass along the design from the machine in `state`: `search_next_pass` over
        the region's start candidates on the dig line at `dig_swing`."""
        frame, candidates = self.candidates(state, dig_swing, layer_m)
        return search_next_pass(frame, candidates, lambda x: self.plan_at(state, job, x, None, depth, dig_swing))


def search_next_pass(frame: frames.BodyFrame, candidates: list[tuple[float, float]], plan_at: Callable[[float], Plan]):
    """The next pass along the design (the operator asked for ``advance``): the start
    candidates (body x, height above the design) on the dig line of `frame`, best first; the
    first that `plan_at(x)` can plan, as (plan, 0.0, x), or None when none can; with why each
    was refused, and where the soil left lies when none can."""
    refused: list[str] = []
    for x, excess in candidates:
        try:
            plan = plan_at(x)
        except (PlanningError, kin.KinematicsError) as exc:
            refused.append(f"x={x:.2f} m: {exc}")
            continue
        if plan.area_m2 < 0.02:
            refused.append(f"x={x:.2f} m: the pass would sweep only {plan.area_m2:.3f} m2")
            continue
        return (plan, 0.0, x), refused, []
    return None, refused, left_at(frame, candidates)


def left_at(frame: frames.BodyFrame, candidates: list[tuple[float, float]]) -> list[dict]:
    """Where the soil still above the design lies (the start candidates along the dig
    line), in site coordinates, for the operator when no pass can be planned from here."""
    out = []
    for x, excess in candidates:
        p = frame.to_site(frames.BodyPoint(x, 0.0, 0.0))
        out.append({"x_m": round(p.x_m, 3), "y_m": round(p.y_m, 3), "excess_m": round(excess, 3)})
    return out


def why_no_pass(refused: list[str], left: list[dict], remaining_m3: float | None, min_cut_m: float) -> str:
    """Why the search found no next pass: the region reached the design (nothing `refused`),
    or the first refusal and where the soil `left` above the design is deepest."""
    remaining = remaining_m3 or 0.0
    if not refused:
        return f"the region reached the design ({remaining:.2f} m3 above it, none deeper than {min_cut_m:g} m)"
    where = ""
    if left:
        deepest = max(left, key=lambda c: c["excess_m"])
        where = (f"; the soil left is up to {deepest['excess_m']:.2f} m above the design, deepest at X={deepest['x_m']:.2f} "
                 f"Y={deepest['y_m']:.2f} (`left_at`): another pattern or start point may take it")
    return f"no further pass can be planned from here ({remaining:.2f} m3 remain above the design): {refused[0]}{where}"
