"""Shaping operation (seed 3.3(2), 3.8): cut-slope, embankment-slope and floor shaping.

The tip traces the design line toward the machine from the start point; the tip angle is
preset so that the bucket bottom plate lies parallel to the design gradient under the tip. At a
gradient inflection point the bottom must not cut into the design:

- concave (e.g. the toe of a cut slope, the floor meeting the slope behind the tip): the
  bottom may not dip into the slope behind it, so the tip angle is the smallest one at which
  the whole bottom plate (tip to heel) lies on or above the design; leaving the toe the bucket
  rides on its heel along the slope and settles onto the floor;
- convex (e.g. the crest of an embankment): the tip stops on the crest line's vertex and the
  bucket turns about its tip onto the new gradient before going on.

Each mode shapes its own kind of design (seed Fig. 4: cut-slope, embankment-slope and floor
shaping are motions of their own): a floor is a part of the design line within 1:10 of level
(`FLOOR_GRADIENT_MAX`), a cut slope one rising away from the machine more steeply, an
embankment slope one falling away from it. The design under the start (on the machine's
side of it, where the pass goes) must be the mode's kind, else the pass is refused with what
lies there; the pass ends where the design turns into a slope of another kind (a slope's pass
goes on onto a floor below its toe or beyond its crest: the bucket settles there, and ending
on the toe itself left the scoop to curl over it, 2.9-3.8 cm into the design). So on one
design the three modes start on three different parts, and a floor pass stops at the foot of
a wall instead of climbing it.

Along a design the design is shaped a layer at a time (`layer_m`, the pass's depth): where the
terrain stands more than that above the design, the tip follows a line that far below the
terrain instead, the bottom plate along it and the whole bucket still on or above the design
(a pass along the design under the whole depth of the soil stalled, and its bucket was held
fast lifting out).

The pass ends when the bucket is full (the swept area reaches one bucket load), after
`SHAPING_RUN_M` of horizontal travel, where its part of the design ends (above), or where the
design line ends; the bucket then curls over the design and the boom lifts it out, as in
excavating.

Without a design line, each mode has a textbook section through the start (the project's
choice, documented in docs/planning.md): floor level `depth` below the start; a cut slope of
gradient 1:`CUT_SLOPE_RUN` whose top edge is the start and whose toe is `depth` down; an
embankment slope of gradient 1:`EMBANKMENT_SLOPE_RUN` falling away from the machine, `depth`
below the start at the start, its crest `EMBANKMENT_CREST_SHARE` * depth below the start level.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from daemon.shared.geometry import kinematics as kin
from daemon.planning import shape
from daemon.planning.errors import PlanningError
from daemon.planning.excavation import LIFT_CLEARANCE_M, _clear_height
from daemon.planning.path import SAMPLE_SPACING_M, Path, PathBuilder, insert_pivots, smoothstep
from daemon.shared.geometry.profile import Polyline

SHAPING_MODES = ("cut-slope", "embankment-slope", "floor")

CUT_SLOPE_RUN = 1.0  # 1:1.0, a common cut-slope gradient in soil
EMBANKMENT_SLOPE_RUN = 1.5  # 1:1.5, the usual embankment gradient
EMBANKMENT_CREST_SHARE = 0.25
SHAPING_RUN_M = 3.0
DEFAULT_SECTION_HALF_WIDTH_M = 30.0
# A part of the design line within this gradient of level is a floor (1:10, project's choice:
# a drainage fall of a few per cent is still a floor); steeper, a slope.
FLOOR_GRADIENT_MAX = 0.1
KIND_WORDS = {"floor": "a floor (within 1:10 of level)",
              "cut-slope": "a cut slope (rising away from the machine)",
              "embankment-slope": "an embankment slope (falling away from the machine)"}


def design_kind(slope: float) -> str:
    """The shaping mode a part of the design line with gradient `slope` (dz/dx, x away from
    the machine) is shaped by."""
    if abs(slope) <= FLOOR_GRADIENT_MAX:
        return "floor"
    return "cut-slope" if slope > 0.0 else "embankment-slope"


def part_end(design: Polyline, x0: float, mode: str) -> float:
    """Where a `mode` pass from `x0` toward the machine leaves its part of the design: the
    first vertex below `x0` past which the design is a slope of another kind (a slope's pass
    goes on onto a floor below its toe or beyond its crest, where the bucket settles and the
    floor is finished with it); the design's first x where its part runs to the end."""
    below = design.x_m[design.x_m < x0 - 1e-9][::-1]
    for x in below:
        nxt = design_kind(design.slope_at(x, side=-1.0))
        if nxt != mode and nxt != "floor" and x > design.x_m[0] + 1e-9:
            return float(x)
    return float(design.x_m[0])


@dataclass(frozen=True)
class ShapingResult:
    path: Path
    area_m2: float
    run_m: float
    design: Polyline
    start_phi_rad: float


def default_design(mode: str, x_start_m: float, z_start_m: float, depth_m: float) -> Polyline:
    """The section used when no design line is given (module docstring)."""
    w = DEFAULT_SECTION_HALF_WIDTH_M
    x0, z0, d = x_start_m, z_start_m, depth_m
    if mode == "floor":
        return Polyline([x0 - w, x0 + w], [z0 - d, z0 - d], "design (floor)")
    if mode == "cut-slope":
        toe = x0 - CUT_SLOPE_RUN * d
        return Polyline([toe - w, toe, x0, x0 + w], [z0 - d, z0 - d, z0, z0], "design (cut slope 1:%g)" % CUT_SLOPE_RUN)
    if mode == "embankment-slope":
        crest_z = z0 - EMBANKMENT_CREST_SHARE * d
        crest_x = x0 - EMBANKMENT_SLOPE_RUN * (d - EMBANKMENT_CREST_SHARE * d)
        far_x = x0 + w
        far_z = z0 - d - (far_x - x0) / EMBANKMENT_SLOPE_RUN
        return Polyline([crest_x - w, crest_x, far_x], [crest_z, crest_z, far_z], "design (embankment slope 1:%g)" % EMBANKMENT_SLOPE_RUN)
    raise PlanningError(f"unknown shaping mode {mode!r} (known: {', '.join(SHAPING_MODES)})")


def bottom_tip_angles(x, z, design: Polyline, geometry) -> np.ndarray:
    """Per tip position on the design: the tip angle that lays the bottom plate parallel to the
    design under the tip, raised where a concave inflection point behind the tip would cut into
    the plate (the smallest angle at which the plate, tip to heel, is on or above the design)."""
    wanted = np.arctan(design.slope_at(np.asarray(x, dtype=float), side=-1.0))
    worst = shape.plate_angles_over(x, z, design, geometry)
    return np.maximum(wanted, worst)


def clear_tip_angles(x, z, alpha, design: Polyline, geometry, step_rad: float = math.radians(0.5),
                     most_rad: float = math.radians(45.0)) -> np.ndarray:
    """The tip angles raised, where needed, until the whole bucket outline (not only the bottom
    plate) is on or above the design: turning the bucket about its tip lifts its back off a
    steep slope behind it. Poses already clear keep their angle."""
    x = np.asarray(x, dtype=float)
    z = np.asarray(z, dtype=float)
    alpha = np.array(alpha, dtype=float)
    bad = shape.lowest_clearance(x, z, kin.phi_for_tip_angle(alpha), design.z_at, geometry) < -1e-6
    if not bad.any():
        return alpha
    idx = np.flatnonzero(bad)
    extra = np.arange(step_rad, most_rad + 0.5 * step_rad, step_rad)
    tries = alpha[idx][:, None] + extra[None, :]
    xx = np.repeat(x[idx], extra.size)
    zz = np.repeat(z[idx], extra.size)
    ok = (shape.lowest_clearance(xx, zz, kin.phi_for_tip_angle(tries.ravel()), design.z_at, geometry) >= -1e-6)
    ok = ok.reshape(idx.size, extra.size)
    first = np.where(ok.any(axis=1), ok.argmax(axis=1), extra.size - 1)
    alpha[idx] = tries[np.arange(idx.size), first]
    return alpha


def _layer_line(xs: np.ndarray, design: Polyline, terrain: Polyline, layer_m: float | None) -> Polyline:
    """The line a shaping pass's tip follows over `xs` (descending): the design, raised where
    the terrain stands more than `layer_m` above it to that far below the terrain (a layer at
    a time down to the design, never a pass buried in the whole depth of the soil above it)."""
    if layer_m is None:
        return design
    x = np.union1d(xs, terrain.vertices_between(float(xs.min()), float(xs.max())))
    z = np.maximum(design.z_at(x), terrain.z_at(x) - layer_m)
    return Polyline(x, z, f"{design.name}, {layer_m:.2f} m below the terrain at most")


def plan_shaping(mode: str, x_start_m: float, z_start_m: float, depth_m: float, terrain: Polyline,
                 design: Polyline | None, geometry, joints, target_area_m2: float,
                 spacing_m: float = SAMPLE_SPACING_M, layer_m: float | None = None,
                 run_m: float | None = None) -> ShapingResult:
    """The shaping pass from the start x (module docstring). `depth_m`: the default section's
    depth when there is no design; `layer_m`: the most the pass takes below the terrain (None:
    down to the design wherever it goes); `run_m`: the longest run toward the machine (None:
    SHAPING_RUN_M)."""
    if mode not in SHAPING_MODES:
        raise PlanningError(f"unknown shaping mode {mode!r} (known: {', '.join(SHAPING_MODES)})")
    if design is None:
        if not depth_m > 0:
            raise PlanningError(f"depth {depth_m:g} m: must be > 0 for the default {mode} section")
        design = default_design(mode, x_start_m, z_start_m, depth_m)
    x0 = x_start_m
    if x0 <= design.x_m[0] or x0 > design.x_m[-1] + 1e-9:
        raise PlanningError(
            f"start x={x0:.2f} m is outside the design line ({design.x_m[0]:.2f} to {design.x_m[-1]:.2f} m)"
        )
    slope = float(design.slope_at(x0, side=-1.0))
    kind = design_kind(slope)
    a_pass = f"{'an' if mode[0] in 'aeiou' else 'a'} {mode} pass"
    if kind != mode:
        raise PlanningError(
            f"{a_pass} shapes {KIND_WORDS[mode]}; the design at the start x={x0:.2f} m is {KIND_WORDS[kind]}, "
            f"gradient {slope:+.2f}: start on {KIND_WORDS[mode].split(' (')[0]}, or choose {kind}"
        )
    run_max = min(SHAPING_RUN_M if run_m is None else run_m, x0 - part_end(design, x0, mode))
    if run_max <= 1e-3:
        raise PlanningError(f"{a_pass} from x={x0:.2f} m: no {mode} of the design on the machine's side of it")
    # Tip positions along the design, its vertices included so that corners are exact.
    n = max(2, int(math.ceil(run_max / spacing_m)) + 1)
    xs = np.union1d(np.linspace(x0 - run_max, x0, n), design.vertices_between(x0 - run_max, x0))[::-1]
    guide = _layer_line(xs, design, terrain, layer_m)
    zs = guide.z_at(xs)
    # Bucket full: stop where the swept area reaches one load.
    depth = np.maximum(0.0, terrain.z_at(xs) - zs)
    area = np.concatenate([[0.0], np.cumsum(0.5 * (depth[1:] + depth[:-1]) * -np.diff(xs))])
    if area[-1] > target_area_m2:
        k = int(np.searchsorted(area, target_area_m2))
        f = (target_area_m2 - area[k - 1]) / max(area[k] - area[k - 1], 1e-12)
        x_end = xs[k - 1] + f * (xs[k] - xs[k - 1])
        keep = xs > x_end + 1e-9
        xs = np.concatenate([xs[keep], [x_end]])
        zs = guide.z_at(xs)
    # the bottom plate along the line the tip follows (the design, or the layer above it), the
    # whole bucket on or above the design
    alpha = clear_tip_angles(xs, zs, bottom_tip_angles(xs, zs, guide, geometry), design, geometry)
    phi = kin.phi_for_tip_angle(alpha)
    x, z, phi = insert_pivots(xs, zs, phi)
    phi = shape.clip_attitude(x, z, phi, geometry, joints)
    z = shape.lift_above(x, z, phi, design.z_at, geometry)
    b = PathBuilder()
    b.add("shaping", x, z, phi)

    # Scooping at the end: curl over the design while rising to the terrain, then lift.
    xe, ze, pe = b.last  # type: ignore[misc]
    rise = max(0.15, terrain.z_at(xe) - ze)
    r = max(rise, 0.3)
    m = 3 * max(3, int(math.ceil(0.5 * math.pi * math.sqrt(0.5 * (r * r + rise * rise)) / spacing_m)) + 1)
    th = np.linspace(0.0, 0.5 * math.pi, m)
    sx = xe - r * np.sin(th)
    sz = ze + rise * (1.0 - np.cos(th))
    a0 = kin.tip_angle_rad(pe)
    sa = a0 + (kin.tip_angle_rad(kin.CARRY_PHI_RAD) - a0) * smoothstep(th / (0.5 * math.pi))
    sp = pe + (sa - a0)
    sp = shape.clip_attitude(sx, sz, sp, geometry, joints)
    sz = shape.lift_above(sx, sz, sp, design.z_at, geometry)
    b.add("scooping", sx, sz, sp)
    xe, ze, pe = b.last  # type: ignore[misc]
    top = _clear_height(xe, pe, terrain, design, geometry, LIFT_CLEARANCE_M)
    if top > ze:
        zl = np.linspace(ze, top, max(2, int(math.ceil((top - ze) / spacing_m)) + 1))
        pl = shape.clip_attitude(np.full(zl.size, xe), zl, np.full(zl.size, pe), geometry, joints)
        b.add("lift", np.full(zl.size, xe), zl, pl)
    path = b.build()
    shaped = np.array([s == "shaping" for s in path.segment])
    swept = shape.swept_area(path.x_m[shaped], path.z_m[shaped], terrain)
    return ShapingResult(path, swept, float(x0 - xs[-1]), design, float(phi[0]))
