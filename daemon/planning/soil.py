"""Soil classes of seed Table 2 and what they set: the volume per pass, the approximate depth
of excavation (3.7(1)) and the angle of the bucket tip (3.8).

Table 2 gives, per class of workability, the dipper coefficient K_d (the bucket fill factor:
the share of the heaped capacity one pass really brings up); the table itself is the shared
layer's (`daemon.shared.soil`), and `SOIL_CLASSES` adds to each class the planner's depth
and tip angle.

The seed leaves the functions depth(K_d) and tip angle(K_d) "to be obtained in the future";
the rules below are this project's engineering choices (docs/planning.md):

- area of one pass in the boom plane: A = K_d * capacity / (width * swell), the bank
  (in-situ) area that fills the bucket to K_d of its heaped capacity once loosened, with the
  class's swell (loose / bank volume);
- the shortest pass is the semicircle of Fig. 6 (left), depth d0 = sqrt(2 A / pi); each class
  digs at a fraction of d0 (1.0 for easy soil, less for harder soil so that the resistance
  drops, the horizontal pull making up the area);
- the tip angle is set per class and follows the depth when the operator fine-tunes it:
  deeper (easier) passes take a larger angle, shallower ones a smaller angle (3.8).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from daemon.planning.errors import PlanningError
from daemon.shared.soil import TABLE_2

# Loose volume / bank volume of dug earth per class: typical handbook values for the materials
# Table 2 lists (the material tables of earthmoving handbooks: sand about 1.12, common earth
# 1.25, damp clay and lightly blasted material 1.35, blasted rock 1.5-1.65) [E].
_SWELL = {"easy": 1.12, "relatively-easy": 1.25, "slightly-difficult": 1.35, "difficult": 1.55}

# Tip angle change per unit of depth fraction (d / d0) when the operator fine-tunes the depth.
TIP_ANGLE_PER_DEPTH_FRACTION_RAD = math.radians(24.0)
TIP_ANGLE_MIN_RAD = math.radians(10.0)
TIP_ANGLE_MAX_RAD = math.radians(50.0)


@dataclass(frozen=True)
class SoilClass:
    name: str
    severity: str
    soils: str
    kd_min: float
    kd_max: float
    depth_fraction: float  # of the semicircle depth d0 (project's choice)
    tip_angle_rad: float  # at that depth (project's choice)
    swell: float  # loose / bank volume [E]

    @property
    def kd(self) -> float:
        """Representative K_d: the middle of the class's range."""
        return 0.5 * (self.kd_min + self.kd_max)

    def contains(self, kd: float) -> bool:
        return self.kd_min <= kd <= self.kd_max


# The project's choices per class (the seed leaves them "to be obtained in the future"): the
# depth as a fraction of the semicircle depth d0, and the tip angle at that depth.
_DEPTH_AND_TIP_ANGLE = {
    "easy": (1.00, math.radians(40.0)),
    "relatively-easy": (0.75, math.radians(34.0)),
    "slightly-difficult": (0.55, math.radians(27.0)),
    # Larger than the class before: 3.8 notes that a larger angle helps where the soil is too
    # hard for the edge to bite into.
    "difficult": (0.40, math.radians(31.0)),
}

SOIL_CLASSES: tuple[SoilClass, ...] = tuple(
    SoilClass(c.name, c.severity, c.soils, c.kd_min, c.kd_max, *_DEPTH_AND_TIP_ANGLE[c.name], _SWELL[c.name])
    for c in TABLE_2
)

DEFAULT_SOIL = "relatively-easy"

_BY_NAME = {c.name: c for c in SOIL_CLASSES}


def soil_names() -> list[str]:
    return [c.name for c in SOIL_CLASSES]


def classify_kd(kd: float) -> SoilClass:
    """The class whose Table 2 range holds K_d. 0.70 closes 'slightly-difficult' and opens
    'difficult': it is taken as 'difficult' (the shallower, safer pass). Values in the table's
    gaps or outside it are refused, naming the neighbours."""
    if not math.isfinite(kd):
        raise PlanningError(f"dipper coefficient K_d {kd!r} is not a number")
    matches = [c for c in SOIL_CLASSES if c.contains(kd)]
    if matches:
        return matches[-1]
    if kd > SOIL_CLASSES[0].kd_max or kd < SOIL_CLASSES[-1].kd_min:
        raise PlanningError(
            f"dipper coefficient K_d {kd:g} is outside Table 2 "
            f"({SOIL_CLASSES[-1].kd_min:g} to {SOIL_CLASSES[0].kd_max:g})"
        )
    above = min((c for c in SOIL_CLASSES if c.kd_min > kd), key=lambda c: c.kd_min)
    below = max((c for c in SOIL_CLASSES if c.kd_max < kd), key=lambda c: c.kd_max)
    raise PlanningError(
        f"dipper coefficient K_d {kd:g} lies between Table 2's classes {below.name} "
        f"({below.kd_min:g}-{below.kd_max:g}) and {above.name} ({above.kd_min:g}-{above.kd_max:g}); name a class"
    )


def soil_class(spec: str | float | SoilClass | None) -> SoilClass:
    """A class by name (``easy``, ``relatively-easy``, ``slightly-difficult``, ``difficult``),
    by a K_d value (number or numeric string), or the default class for None."""
    if isinstance(spec, SoilClass):
        return spec
    if spec is None:
        return _BY_NAME[DEFAULT_SOIL]
    if isinstance(spec, str):
        key = spec.strip().lower().replace("_", "-").replace(" ", "-")
        if key in _BY_NAME:
            return _BY_NAME[key]
        try:
            value = float(key)
        except ValueError:
            raise PlanningError(
                f"unknown soil class {spec!r} (known: {', '.join(soil_names())}, or a K_d value from Table 2)"
            ) from None
        return classify_kd(value)
    return classify_kd(float(spec))


def pass_area_m2(soil: SoilClass, geometry, kd: float | None = None) -> float:
    """Area the pass sweeps in the boom plane (bank measure) for one bucket load: K_d of
    the heaped capacity, loose, over the bucket's width and the class's swell."""
    k = soil.kd if kd is None else kd
    return k * geometry.bucket_capacity_m3 / (geometry.bucket_width_m * soil.swell)


def semicircle_depth_m(area_m2: float) -> float:
    """Depth of the semicircular pass (Fig. 6, left) of the given area."""
    return math.sqrt(2.0 * area_m2 / math.pi)


def approximate_depth_m(soil: SoilClass, geometry, kd: float | None = None) -> float:
    """3.7(1): the depth the class suggests, before the operator's fine-tuning."""
    return soil.depth_fraction * semicircle_depth_m(pass_area_m2(soil, geometry, kd))


def tip_angle_for_depth(soil: SoilClass, depth_m: float, geometry, kd: float | None = None) -> float:
    """3.6/3.8: the tip angle for the pass, the class's angle moved with the depth."""
    d0 = semicircle_depth_m(pass_area_m2(soil, geometry, kd))
    angle = soil.tip_angle_rad + TIP_ANGLE_PER_DEPTH_FRACTION_RAD * (depth_m / d0 - soil.depth_fraction)
    return min(TIP_ANGLE_MAX_RAD, max(TIP_ANGLE_MIN_RAD, angle))
