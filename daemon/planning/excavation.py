"""Excavating mode (seed 3.4(2)-3.6): the tip path and bucket attitude of one digging pass for
the upward, downward and trench modes of Fig. 4.

A pass runs toward the machine (x decreasing) from the start point. With xi the horizontal
distance travelled from the start and S the present terrain shifted to pass through the start
(the start itself when it lies on the terrain), its roughness smoothed out over the bucket's
length (ridges, dips and low steps that earlier passes left are cut through; walls and faces
stay: `guide_surface`), the tip runs at a depth delta(xi) below S:

- cutting (3.5(1)): from the surface down to the depth, entering along the bucket's bottom
  plate (`ENTRY_CLEARANCE_RAD` steeper than it) and levelling out, as wide as and sweeping the
  same area as a quarter ellipse; the bucket cylinder turns the bucket from the entry angle
  to the pull angle;
- horizontal pull (3.5(2)): at the depth, parallel to S, the tip angle held;
- scooping (3.5(3)): a quarter ellipse back up to S while the bucket curls until its top face
  is horizontal; the tip is raised where needed so that the curling bucket stays on or above
  the pull's floor (it never digs deeper than the pass);
- lift: the boom raises the full bucket straight up until it clears the terrain.

The geometric rule of 3.6: with the ellipses' horizontal radius equal to the depth and no pull,
the path is the shortest, semicircular one (Fig. 6, left; its entering quarter bent so that the
bucket goes in along its bottom, same depth and area); a shallower pass (harder soil) gets
a horizontal pull long enough that the swept area, and so the volume per pass, stays the same
(Fig. 6, middle and right). The pull length is solved numerically on the final path (with the
design and floor constraints applied), so the area holds to a fraction of a percent. A pass
deeper than the semicircle narrows its ellipses instead. Nothing is planned below the design:
every point of the bucket outline stays on or above it.

Soil holding (3.3(1)), the part that differs between modes:

- upward: cutting a face above the scooping position; the cut soil falls to the foot of the
  face, so the bucket stays open (tip angle held, relative to the face) while it scrapes the
  soil down, and holds it only at the end (scooping);
- downward: digging below, where spilled soil is lost; the bucket curls progressively during
  the pull (the tip angle falls toward `DOWNWARD_HOLD_TIP_ANGLE_RAD`, at most
  `DOWNWARD_CURL_RAD_PER_M` per metre of pull, turning the mouth up) so that it keeps what it
  has cut while it goes on cutting;
- trench: between trench walls, with steep entry and exit (corner radius at most
  `TRENCH_CORNER_M`) so that the pass keeps to the trench's ends; the pull length follows
  from the area rule unless given; the walls hold the soil ahead of the bucket, which curls
  at the end.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from daemon.shared.geometry import kinematics as kin
from daemon.planning import shape
from daemon.planning.errors import PlanningError
from daemon.planning.path import SAMPLE_SPACING_M, Path, densify, smoothstep
from daemon.shared.geometry.profile import Polyline

EXCAVATION_MODES = ("upward", "downward", "trench")

# The bucket enters steeper than it pulls: entry tip angle = pull angle + this, at most the max.
ENTRY_EXTRA_TIP_ANGLE_RAD = math.radians(25.0)
ENTRY_MAX_TIP_ANGLE_RAD = math.radians(70.0)
# The cutting edge leads the bottom plate by this clearance angle as the bucket enters, and the
# plate keeps at least PLATE_CLEARANCE_RAD above the ground behind the tip.
ENTRY_CLEARANCE_RAD = math.radians(5.0)
PLATE_CLEARANCE_RAD = math.radians(2.0)
GROUND_CHORD_M = 0.1
# ... and turns by at most this much tip angle per metre of tip travel to keep it clear (the
# entry's own turn is about 1 rad/m; a joint step of MAX_JOINT_STEP_RAD per sample is 20).
PLATE_TURN_RAD_PER_M = 3.0
PLATE_TURN_MAX_STEP_RAD = 0.06
# Downward mode: tip angle at the end of the pull (bottom about level, just clear of the floor
# behind: the mouth turned up by the pull angle, the heel not below the tip so the pass keeps
# its depth).
DOWNWARD_HOLD_TIP_ANGLE_RAD = math.radians(2.0)
# ... reached at most at this rate of tip angle per metre of pull.
DOWNWARD_CURL_RAD_PER_M = 0.6
# Trench mode: largest horizontal radius of entry and exit.
TRENCH_CORNER_M = 0.25
# Narrowest pass (ellipse radius / depth) for depths beyond the semicircle's.
MIN_RADIUS_SCALE = 0.35
# Clearance between the lifted bucket and the terrain at the end of the lift.
LIFT_CLEARANCE_M = 0.3
# Area solve: relative tolerance and iteration cap.
AREA_TOLERANCE = 0.002
AREA_ITERATIONS = 12
MIN_DEPTH_M = 0.05
SCOOP_OVERSAMPLING = 3
# Regeneration: the depth changes over BLEND_PER_DEPTH times the change, within these bounds.
BLEND_PER_DEPTH = 6.0
BLEND_MIN_M = 0.5
BLEND_MAX_M = 2.0
# ... and the bucket turns to the new tip angle over at least this many metres per radian.
BLEND_PER_RAD = 2.0
# A regenerated pass may end this much over one bucket load (the soil already in the bucket
# cannot be undone); beyond it the change is refused.
RESUME_OVERFILL = 1.10
# The depth is measured from the terrain smoothed over this share of the bucket length (pin to
# tip): ridges and dips shorter than the bucket, which earlier passes leave, are cut through
# and not followed (following them turns the bucket to and fro and slows the pass by a
# third); sampled this fine; heights this far apart count for exp(-1) toward each other's
# mean (a step of 0.4 m that a pass left counts for 0.85, a trench's side of 1.5 m for 0.1).
GUIDE_WINDOW_SHARE = 1.0
GUIDE_STEP_M = 0.05
GUIDE_STEP_HEIGHT_M = 1.0
# Steepest terrain gradient the bucket attitude follows.
MAX_FOLLOWED_SLOPE_RAD = math.radians(35.0)


@dataclass(frozen=True)
class Resume:
    """Where a regenerated pass picks up: the current tip pose and the area already swept."""

    x_m: float
    z_m: float
    phi_rad: float
    area_done_m2: float
    depth_slope: float = 0.0  # d(depth)/d(xi) of the motion now, so the new path starts tangent to it
    tip_angle_slope_per_m: float = 0.0  # d(tip angle)/d(xi) now
    behind: tuple | None = None  # (x, z) arrays of the tip path dug so far, from the start


@dataclass(frozen=True)
class ExcavationSpec:
    mode: str
    x_start_m: float
    z_start_m: float
    depth_m: float
    tip_angle_rad: float
    target_area_m2: float
    pull_m: float | None = None  # None: from the area rule


@dataclass(frozen=True)
class ExcavationResult:
    path: Path
    area_m2: float
    pull_m: float
    radius_scale: float
    entry_phi_rad: float
    limited_by_design: bool = False  # the design ended the pull before a full bucket


def reference_surface(terrain, x_start_m: float, z_start_m: float):
    """The terrain shifted to pass through the start: the surface the area is measured under."""
    dz = z_start_m - terrain.z_at(x_start_m)
    return terrain if abs(dz) < 1e-12 else terrain.shifted(dz, "terrain through the start")


def depth_reference(terrain, x_start_m: float, z_start_m: float, geometry):
    """The line a pass's depth is measured from: the terrain through the start, its
    roughness smoothed out over the bucket's length (`guide_surface`)."""
    surface = reference_surface(terrain, x_start_m, z_start_m)
    return guide_surface(surface, x_start_m, z_start_m, GUIDE_WINDOW_SHARE * geometry.bucket_length_m)


def guide_surface(surface, x_start_m: float, z_start_m: float, window_m: float):
    """The reference surface with its roughness smoothed out, still through the start: the
    line the depth is measured from and the bucket's attitude follows. Each point is the mean
    of the surface within `window_m`, weighted by how near in height each part is
    (exp(-(dz / GUIDE_STEP_HEIGHT_M)^2)): ridges and dips a few decimetres high are averaged
    away, while a wall, a face or a trench's side, metres high, stays where it is, and a
    straight slope stays straight."""
    if window_m <= GUIDE_STEP_M:
        return surface
    x = np.arange(surface.x_m[0], surface.x_m[-1] + 0.5 * GUIDE_STEP_M, GUIDE_STEP_M)
    if x.size < 3:
        return surface
    half = int(round(0.5 * window_m / GUIDE_STEP_M))
    z = surface.z_at(x)
    pad = np.concatenate([np.full(half, z[0]), z, np.full(half, z[-1])])
    near = np.lib.stride_tricks.sliding_window_view(pad, 2 * half + 1)  # (n, window)
    w = np.exp(-(((near - z[:, None]) / GUIDE_STEP_HEIGHT_M) ** 2))
    line = Polyline(x, (w * near).sum(axis=1) / w.sum(axis=1), "terrain through the start, smoothed")
    return line.shifted(z_start_m - line.z_at(x_start_m), line.name)


def entry_length_m(depth_m: float, radius_m: float, slope: float) -> float:
    """Horizontal length of the cutting curve that enters at `slope` (d depth / d xi) and
    levels out at `depth_m`, sweeping the area of the quarter ellipse of horizontal radius
    `radius_m` (pi r d / 4): the root of d L / 2 + slope L^2 / 12 = pi r d / 4. At most
    3 depth / slope, so that the curve keeps going down."""
    area = 0.25 * math.pi * radius_m * depth_m
    a, b = slope / 12.0, 0.5 * depth_m
    length = (-b + math.sqrt(b * b + 4.0 * a * area)) / (2.0 * a)
    return min(length, 3.0 * depth_m / slope)


def _hermite5(f, start, start_slope_scaled, end):
    """Quintic Hermite on f in [0, 1]: value `start` with slope `start_slope_scaled` (per unit
    f) and no curvature at 0; value `end`, level and straight, at 1."""
    h00 = 1 - 10 * f**3 + 15 * f**4 - 6 * f**5
    h10 = f - 6 * f**3 + 8 * f**4 - 3 * f**5
    h01 = 10 * f**3 - 15 * f**4 + 6 * f**5
    return start * h00 + start_slope_scaled * h10 + end * h01


def blend_length_m(depth_change_m: float, depth_slope: float = 0.0) -> float:
    """Horizontal length over which a regenerated pass goes from the current depth to the new.
    Already heading that way (in the cutting), the length at which the current slope runs out
    just at the new depth (the blend is then monotonic); otherwise a gentle one."""
    gentle = min(BLEND_MAX_M, max(BLEND_MIN_M, BLEND_PER_DEPTH * abs(depth_change_m)))
    if depth_slope * depth_change_m > 0:
        return max(0.15, min(gentle, 2.0 * abs(depth_change_m) / abs(depth_slope)))
    return gentle


def entry_tip_angle(tip_angle_rad: float) -> float:
    return min(ENTRY_MAX_TIP_ANGLE_RAD, tip_angle_rad + ENTRY_EXTRA_TIP_ANGLE_RAD)


def plan_excavation(spec: ExcavationSpec, terrain, design, geometry, joints, resume: Resume | None = None,
                    spacing_m: float = SAMPLE_SPACING_M) -> ExcavationResult:
    """The pass's path (cutting/pull/scooping/lift, or blend/pull/... when resuming) with the
    pull length that sweeps the target area (or the given pull)."""
    if spec.mode not in EXCAVATION_MODES:
        raise PlanningError(f"unknown excavation mode {spec.mode!r} (known: {', '.join(EXCAVATION_MODES)})")
    if not spec.depth_m >= MIN_DEPTH_M:
        raise PlanningError(f"depth {spec.depth_m:g} m: must be at least {MIN_DEPTH_M:g} m")
    surface = reference_surface(terrain, spec.x_start_m, spec.z_start_m)
    ctx = _Context(spec, surface, terrain, design, geometry, joints, resume, spacing_m)
    done = resume.area_done_m2 if resume is not None else 0.0
    target = spec.target_area_m2 - done

    if spec.pull_m is not None:
        if spec.pull_m < 0:
            raise PlanningError(f"pull length {spec.pull_m:g} m: must be >= 0")
        return _result(ctx, ctx.build(spec.pull_m, 1.0)[0], spec.pull_m, 1.0, done)

    # The pass without a pull sweeps about a half ellipse; well short of the target (the usual
    # case), go straight to solving for the pull.
    r = spec.depth_m if spec.mode != "trench" else min(spec.depth_m, TRENCH_CORNER_M)
    estimate0 = 0.5 * math.pi * r * spec.depth_m
    if resume is None and estimate0 < 0.8 * target:
        return _solve_pull(ctx, spec, target, done, None, None)
    path0, area0 = ctx.build(0.0, 1.0)
    if area0 >= target * (1.0 - AREA_TOLERANCE):
        if resume is not None and done + area0 > spec.target_area_m2 * RESUME_OVERFILL:
            raise PlanningError(
                f"the depth {spec.depth_m:.2f} m from here would sweep {done + area0:.2f} m2, "
                f"{100 * ((done + area0) / spec.target_area_m2 - 1):.0f}% over one bucket load ({spec.target_area_m2:.2f} m2); "
                "keep the present depth for this pass"
            )
        if resume is not None or area0 <= target * (1.0 + AREA_TOLERANCE):
            # The semicircle (or, resuming, a bucket already nearly full): no pull.
            return _result(ctx, path0, 0.0, 1.0, done)
        # Deeper than the semicircle: narrow the ellipses.
        _, area_n = ctx.build(0.0, MIN_RADIUS_SCALE)
        if area_n > target:
            deepest = spec.depth_m * math.sqrt(target / area_n)
            raise PlanningError(
                f"depth {spec.depth_m:.2f} m sweeps at least {area_n:.2f} m2, more than one bucket load "
                f"({spec.target_area_m2:.2f} m2); dig no deeper than about {deepest:.2f} m for this soil"
            )
        k = _solve(lambda k: ctx.build(0.0, k)[1], MIN_RADIUS_SCALE, 1.0, area_n, area0, target)
        return _result(ctx, ctx.build(0.0, k)[0], 0.0, k, done)

    # The pull cannot run past the point where the design comes up to the terrain (nothing left
    # to dig: the trench's near end, the foot of a design slope); there the pass ends short of
    # a full bucket, and the plan says so.
    return _solve_pull(ctx, spec, target, done, path0, area0)


def _solve_pull(ctx, spec, target, done, path0, area0) -> ExcavationResult:
    """The pull length whose pass sweeps `target` (secant steps from the estimate that the pull
    adds depth x length, kept inside the bracket once there is one)."""
    if area0 is None:
        r = spec.depth_m if spec.mode != "trench" else min(spec.depth_m, TRENCH_CORNER_M)
        area0 = 0.5 * math.pi * r * spec.depth_m  # estimate only: never returned
    most = ctx.longest_pull()
    tried: dict[float, tuple[Path, float]] = {} if path0 is None else {0.0: (path0, area0)}
    below, above = (0.0, area0), None
    p = min(max(0.0, (target - area0) / spec.depth_m), most)
    prev = (0.0, area0)
    complete: set[float] = set()  # trial builds that are final paths
    for _ in range(AREA_ITERATIONS):
        tried[p] = ctx.build(p, 1.0, final=True)
        complete.add(p)
        a = tried[p][1]
        if abs(a - target) <= AREA_TOLERANCE * 0.25 * target:
            break
        if a < target and p >= most:
            return _result(ctx, tried[p][0], p, 1.0, done, limited=True, final=True)
        if a < target:
            below = (p, a)
        else:
            above = (p, a)
        # d(area)/d(pull) is about the depth; after the first step, the measured secant
        # (the pull-less pass can differ in shape, so it does not start the secant)
        slope = spec.depth_m if prev[0] == 0.0 or a == prev[1] else (a - prev[1]) / (p - prev[0])
        nxt = p + (target - a) / slope
        lo = below[0]
        hi = above[0] if above is not None else most
        if not lo < nxt < hi:
            nxt = 0.5 * (lo + hi) if above is not None else min(most, max(lo + 0.05, nxt))
        prev = (p, a)
        p = nxt
    else:
        p = min(tried, key=lambda k: abs(tried[k][1] - target))
    return _result(ctx, tried[p][0], p, 1.0, done, final=p in complete)


def _result(ctx, path: Path | None, pull_m: float, radius_scale: float, done_m2: float, limited: bool = False,
            final: bool = False) -> ExcavationResult:
    if path is None or not (final or ctx.exact):
        path, _ = ctx.build(pull_m, radius_scale, final=True)
    dig_area = shape.swept_area(path.x_m, path.z_m, ctx.surface)
    # the constraints (tip raised over the floor, plate clear of the ground) can stretch the
    # sampling: sampled densely again, so that no step between two samples is one the joints
    # cannot follow
    return ExcavationResult(ctx.settle(densify(ctx.add_lift(path))), done_m2 + dig_area, pull_m, radius_scale, ctx.entry_phi, limited)


def _solve(area, lo, hi, f_lo, f_hi, target) -> float:
    """Parameter in [lo, hi] at which area(p) is `target` (regula falsi, Illinois variant)."""
    side = 0
    p = hi
    for _ in range(AREA_ITERATIONS):
        if f_hi == f_lo:
            p = 0.5 * (lo + hi)
        else:
            p = lo + (target - f_lo) * (hi - lo) / (f_hi - f_lo)
        p = min(max(p, lo), hi)
        f = area(p)
        if abs(f - target) <= AREA_TOLERANCE * 0.25 * target:
            return p
        if f < target:
            lo, f_lo = p, f
            if side == -1:
                f_hi = target + 0.5 * (f_hi - target)
            side = -1
        else:
            hi, f_hi = p, f
            if side == 1:
                f_lo = target + 0.5 * (f_lo - target)
            side = 1
    return p


class _Context:
    def __init__(self, spec, surface, terrain, design, geometry, joints, resume, spacing_m):
        self.spec = spec
        self.surface = surface
        # the line the depth is measured from; the area is measured under the surface
        self.guide = depth_reference(terrain, spec.x_start_m, spec.z_start_m, geometry)
        self.terrain = terrain
        self.design = design
        self.geometry = geometry
        self.joints = joints
        self.resume = resume
        self.spacing = spacing_m
        self.window = 0.5 * geometry.bucket_length_m
        self.entry_angle = entry_tip_angle(spec.tip_angle_rad)
        # d(depth)/d(xi) at the entry: the tip moves along the bottom plate (less the clearance
        # angle), in the body frame, over a surface that may slope
        theta = float(self._slope_angle(spec.x_start_m))
        dive = max(0.05, min(1.45, self.entry_angle + theta - ENTRY_CLEARANCE_RAD))
        self.entry_slope = max(0.05, math.tan(dive) - math.tan(theta))
        x0 = spec.x_start_m
        self.entry_phi = kin.phi_for_tip_angle(self.entry_angle + self._slope_angle(x0))

    def longest_pull(self) -> float:
        """Longest pull before the design reaches up to the surface ahead (toward the machine)
        or to within `MIN_DEPTH_M` of it (a few centimetres of terrain left above the design
        beyond a trench's end are no cut to pull on for), leaving room for the scooping arc;
        a long way when nothing stops it."""
        limit = 50.0
        if self.design is None:
            return limit
        spec = self.spec
        d = spec.depth_m
        r = d if spec.mode != "trench" else min(d, TRENCH_CORNER_M)
        x0 = self.resume.x_m if self.resume is not None else spec.x_start_m - entry_length_m(d, r, self.entry_slope)
        xs = np.arange(x0, x0 - limit, -0.02)
        blocked = self.design.z_at(xs) >= self.surface.z_at(xs) - MIN_DEPTH_M
        if not blocked.any():
            return limit
        x_wall = float(xs[int(np.argmax(blocked))])
        extra = 0.0 if self.resume is None else blend_length_m(d - (self.guide.z_at(x0) - self.resume.z_m), self.resume.depth_slope)  # at least
        return max(0.0, x0 - x_wall - extra - r - 0.1)

    def _slope_angle(self, x):
        """Gradient of the surface under the bucket (behind the tip, where its bottom lies),
        as an angle, at most MAX_FOLLOWED_SLOPE_RAD either way: the attitude follows slopes,
        not walls."""
        xs = np.asarray(x, dtype=float)
        w = self.window
        slope = (self.guide.z_at(xs + w) - self.guide.z_at(xs)) / w
        return np.clip(np.arctan(slope), -MAX_FOLLOWED_SLOPE_RAD, MAX_FOLLOWED_SLOPE_RAD)

    def _n(self, length_m: float) -> int:
        return max(2, int(math.ceil(length_m / self.spacing)) + 1)

    @property
    def exact(self) -> bool:
        """Whether the area solve's trial builds are the final paths: with a design the bottom
        plate's attitude moves the tip (the design clip), so every build is complete."""
        return self.design is not None

    def build(self, pull_m: float, radius_scale: float, final: bool = False) -> tuple[Path, float]:
        """The dig for a pull length and ellipse scale, and the area it sweeps under the
        reference surface. Trial builds (not `final`) skip keeping the bottom plate clear of
        the ground behind the tip where that changes only the attitude, not the tip path: the
        area is the same."""
        spec, g = self.spec, self.geometry
        d = spec.depth_m
        r = d * radius_scale
        if spec.mode == "trench":
            r = min(r, TRENCH_CORNER_M)
        x0 = spec.x_start_m
        alpha_pull = spec.tip_angle_rad
        hold = alpha_pull
        if spec.mode == "downward":
            # the curl is spread over the pull: a short pull curls less
            hold = max(DOWNWARD_HOLD_TIP_ANGLE_RAD, alpha_pull - DOWNWARD_CURL_RAD_PER_M * max(0.0, pull_m))
        quarter = 0.5 * math.pi
        names: list[str] = []
        xis: list[np.ndarray] = []
        deltas: list[np.ndarray] = []
        alphas: list[np.ndarray] = []  # relative to the surface's slope

        def piece(name, xi, delta, alpha):
            if xis:  # the first point repeats the previous piece's last
                xi, delta, alpha = xi[1:], delta[1:], alpha[1:]
            names.extend([name] * len(xi))
            xis.append(xi)
            deltas.append(delta)
            alphas.append(alpha)

        n_arc = self._n(quarter * math.sqrt(0.5 * (r * r + d * d)))
        if self.resume is None:
            # The bucket enters along its bottom plate (a bucket cannot plunge straight down with
            # its bottom inclined: the plate would press into the uncut ground behind the start),
            # then levels out at the depth: a cubic from the entry slope to level, as long as the
            # quarter ellipse it stands for would be wide and sweeping the same area.
            m0 = self.entry_slope
            length = entry_length_m(d, r, m0)
            n = self._n(length + d)
            f = np.linspace(0.0, 1.0, n)
            delta = d * (3 * f**2 - 2 * f**3) + length * m0 * (f**3 - 2 * f**2 + f)
            alpha = self.entry_angle + (alpha_pull - self.entry_angle) * smoothstep(f)
            piece("cutting", length * f, delta, alpha)
            xi_pull0 = length
        else:
            res = self.resume
            xi_c = x0 - res.x_m
            delta_c = self.guide.z_at(res.x_m) - res.z_m
            alpha_c = kin.tip_angle_rad(res.phi_rad) - float(self._slope_angle(res.x_m))
            blend_d = blend_length_m(d - delta_c, res.depth_slope)
            # the bucket turns to the new tip angle over a way of its own, at least the depth's
            blend = max(blend_d, BLEND_MIN_M, BLEND_PER_RAD * abs(alpha_pull - alpha_c))
            xi = np.linspace(xi_c, xi_c + blend, self._n(blend))
            # Quintic Hermite from the current depth and tip angle, with their current slopes
            # and no curvature, to the new ones, level and straight at the end: no step in the
            # tip's direction or speed, and the bend grows gradually.
            delta = _hermite5(np.clip((xi - xi_c) / blend_d, 0.0, 1.0), delta_c, blend_d * res.depth_slope, d)
            alpha = _hermite5((xi - xi_c) / blend, alpha_c, blend * res.tip_angle_slope_per_m, alpha_pull)
            piece("blend", xi, delta, alpha)
            xi_pull0 = xi_c + blend
        if pull_m > 0:
            xi = np.linspace(xi_pull0, xi_pull0 + pull_m, self._n(pull_m))
            f = smoothstep((xi - xi_pull0) / pull_m)
            piece("pull", xi, np.full(xi.size, d), alpha_pull + (hold - alpha_pull) * f)
        xi_e = xi_pull0 + max(0.0, pull_m)
        # denser: keeping the curling bucket above the floor raises the tip well above the arc
        n_scoop = SCOOP_OVERSAMPLING * n_arc
        th = np.linspace(0.0, quarter, n_scoop)
        piece("scooping", xi_e + r * np.sin(th), d * np.cos(th), np.full(n_scoop, np.nan))

        xi = np.concatenate(xis)
        x = x0 - xi
        z = self.guide.z_at(x) - np.concatenate(deltas)
        slope = self._slope_angle(x)
        alpha = np.concatenate(alphas) + slope
        # While entering and pulling, the bottom plate trails above the ground just cut and the
        # uncut ground behind the start, never pressing into either.
        cut = np.array([n in ("cutting", "blend", "pull") for n in names])
        if not (final or self.exact):
            cut[: int(np.flatnonzero(cut)[-1])] = False  # the last one sets the scooping's start
        behind = None if self.resume is None else self.resume.behind
        if behind is not None and not cut[0]:
            last = int(np.flatnonzero(cut)[-1])
            behind = (np.concatenate([behind[0], x[:last]]), np.concatenate([behind[1], z[:last]]))
        elif not cut[0]:
            last = int(np.flatnonzero(cut)[-1])
            behind = (x[:last], z[:last])
        alpha[cut] = _plate_clear(x[cut], z[cut], alpha[cut], self.surface, x0, g, behind)
        # Scooping: from the attitude at the end of the pull to the carrying one (absolute).
        k = n_scoop - 1
        a0 = alpha[-k - 1]
        alpha[-k:] = a0 + (kin.tip_angle_rad(kin.CARRY_PHI_RAD) - a0) * smoothstep(th[1:] / quarter)
        phi = kin.phi_for_tip_angle(alpha)

        # Constraints: the bucket inside its joint range; the cutting edge and the bottom plate
        # never below the design; while curling, the whole bucket above the pull's floor and
        # the design (it never digs deeper than the pass). Two rounds, since raising the tip
        # turns the arm and so the bucket joint.
        surface, design = self.surface, self.design
        phi = shape.clip_attitude(x, z, phi, g, self.joints)
        # at the edge of the reach the curl goes as far as the arm's range lets it (a scoop
        # curled further than that was refused, and the last sliver there left undug)
        phi[-k:] = shape.curl_within_reach(x[-k:], z[-k:], phi[-k:], phi[-k - 1], g, self.joints)
        for _ in range(2):
            before = z[-k:].copy()
            z[-k:] = shape.lift_above(x[-k:], z[-k:], phi[-k:], self.floor, g)
            if np.array_equal(z[-k:], before):
                break
            phi[-k:] = shape.clip_attitude(x[-k:], z[-k:], phi[-k:], g, self.joints)
            phi[-k:] = shape.curl_within_reach(x[-k:], z[-k:], phi[-k:], phi[-k - 1], g, self.joints)
        if design is not None:
            z = shape.lift_above(x, z, phi, design.z_at, g, points=shape.BOTTOM_PLATE)
            phi = shape.clip_attitude(x, z, phi, g, self.joints)
        return Path(x, z, phi, names), shape.swept_area(x, z, surface)

    def floor(self, xs):
        """The pull's floor (the pass's depth under the line it is measured from), never below
        the design: what the curling bucket stays above while scooping."""
        lower = self.guide.z_at(xs) - self.spec.depth_m
        return lower if self.design is None else np.maximum(lower, self.design.z_at(xs))

    def settle(self, path: Path) -> Path:
        """The floor and design constraints of `build` applied again to samples put in
        between constrained ones (straight lines between two poses that each keep the curling
        bucket above the pull's floor, or the plate above the design, may dip a fraction of a
        millimetre): the tip only ever goes up."""
        g, design = self.geometry, self.design
        x, z, phi = path.x_m, path.z_m.copy(), path.phi_rad
        scoop = np.array([n == "scooping" for n in path.segment])
        if scoop.any():
            z[scoop] = shape.lift_above(x[scoop], z[scoop], phi[scoop], self.floor, g)
        if design is not None:
            z = shape.lift_above(x, z, phi, design.z_at, g, points=shape.BOTTOM_PLATE)
        return Path(x, z, phi, list(path.segment))

    def add_lift(self, path: Path) -> Path:
        """The dig followed by the lift: the boom raises the bucket straight up until it is
        clear of the terrain (and the design)."""
        g = self.geometry
        x, z, phi, names = path.x_m, path.z_m, path.phi_rad, list(path.segment)
        xe, ze, pe = float(x[-1]), float(z[-1]), float(phi[-1])
        top = _clear_height(xe, pe, self.terrain, self.design, g)
        if top > ze:
            zl = np.linspace(ze, top, self._n(top - ze))[1:]
            xl = np.full(zl.size, xe)
            pl = shape.clip_attitude(xl, zl, np.full(zl.size, pe), g, self.joints)
            x = np.concatenate([x, xl])
            z = np.concatenate([z, zl])
            phi = np.concatenate([phi, pl])
            names = names + ["lift"] * zl.size
        return Path(x, z, phi, names)


def _plate_clear(x, z, alpha, surface, x_start: float, geometry, behind=None) -> np.ndarray:
    """Tip angles raised where needed so that the bottom plate (tip -> heel) keeps
    PLATE_CLEARANCE_RAD above the ground behind the tip within its length: the path cut so
    far (`behind`: earlier tip positions, then `x`, `z`), then the surface beyond the start."""
    length = kin.BUCKET_BOTTOM_LENGTH * geometry.bucket_length_m
    px = np.asarray(x, dtype=float)
    pz = np.asarray(z, dtype=float)
    if behind is not None:
        px = np.concatenate([behind[0], px])
        pz = np.concatenate([behind[1], pz])
    # The cut is smooth: sampled every GROUND_CHORD_M on a grid fixed to the start (so that a
    # regenerated pass sees the same ground behind it), it is followed to a few mm (the
    # clearance angle gives centimetres at the heel), and the check stays cheap.
    order = np.argsort(px)
    sx, sz = px[order], pz[order]
    grid = x_start - GROUND_CHORD_M * np.arange(int(math.ceil((x_start - sx[0]) / GROUND_CHORD_M)) + 1)[::-1]
    grid = grid[grid >= sx[0] - 1e-9]
    if grid.size == 0 or grid[0] > sx[0] + 1e-9:
        grid = np.concatenate([[sx[0]], grid])
    beyond = x_start + GROUND_CHORD_M * np.arange(1, int(math.ceil(2.0 * length / GROUND_CHORD_M)) + 1)
    gx = np.concatenate([grid, beyond])
    gz = np.concatenate([np.interp(grid, sx, sz), surface.z_at(beyond)])
    keep = np.concatenate([[True], np.diff(gx) > 1e-9])
    ground = Polyline(gx[keep], gz[keep], "ground cut so far")
    needed = np.maximum(alpha, shape.plate_angles_over(x, z, ground, geometry) + PLATE_CLEARANCE_RAD)
    return turn_limited(np.asarray(x, dtype=float), np.asarray(z, dtype=float), needed, PLATE_TURN_RAD_PER_M)


def turn_limited(x, z, alpha, rad_per_m: float) -> np.ndarray:
    """The least tip-angle sequence at or above `alpha` that turns by at most `rad_per_m`
    per metre of tip travel: the plate's clearance over a step in the ground (a face an
    earlier pass left) comes in as a jump the bucket could not follow; this raises the
    angle ahead of and after the jump instead, so the clearance holds and the bucket turns
    smoothly."""
    out = np.array(alpha, dtype=float)
    if out.size < 2:
        return out
    # per metre of travel, and at most PLATE_TURN_MAX_STEP_RAD from one sample to the next
    # (samples stretch where the tip rises fast: the joints still take it step by step)
    ds = np.minimum(np.hypot(np.diff(x), np.diff(z)) * rad_per_m, PLATE_TURN_MAX_STEP_RAD)
    for i in range(1, out.size):
        floor = out[i - 1] - ds[i - 1]
        if out[i] < floor:
            out[i] = floor
    for i in range(out.size - 2, -1, -1):
        floor = out[i + 1] - ds[i]
        if out[i] < floor:
            out[i] = floor
    return out


def _clear_height(x_m: float, phi_rad: float, terrain, design, geometry, clearance_m: float = LIFT_CLEARANCE_M) -> float:
    """Tip height at which the whole bucket (attitude phi) is `clearance_m` above the terrain
    (and the design) under it."""
    offsets = kin.bucket_outline(0.0, 0.0, phi_rad, geometry)
    top = -math.inf
    for dx, dz in offsets:
        ground = terrain.z_at(x_m + dx)
        if design is not None:
            ground = max(ground, design.z_at(x_m + dx))
        top = max(top, ground + clearance_m - dz)
    return top
