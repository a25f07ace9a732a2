"""Soil: the cutting resistance of the fundamental earthmoving equation, per soil class, and
what the bucket holds.

Resistance. The fundamental earthmoving equation (Reece 1964; McKyes, "Soil Cutting and
Tillage", 1985) for a wide blade of width w cutting at depth d with rake angle rho:

    P = w (gamma g d^2 N_gamma + c d N_c + q d N_q + c_a d N_ca)

with the soil's unit weight gamma g, cohesion c, surcharge q (here: the soil already heaped
in the bucket in front of the edge), adhesion c_a, and the dimensionless factors of the
McKyes-Ali wedge (soil friction phi, soil-metal friction delta, failure plane at beta, taken
where N_gamma is least, the passive failure):

    den     = cos(rho + delta) + sin(rho + delta) cot(beta + phi)
    N_gamma = (cot rho + cot beta) / (2 den)
    N_c     = (1 + cot beta cot(beta + phi)) / den
    N_q     = (cot rho + cot beta) / den
    N_ca    = (1 - cot rho cot(beta + phi)) / den

P grows with the square of the depth and with the class's cohesion, so a deep or hard cut
loads the cylinders until the pressures reach relief and the machine slows by itself (seed
3.4(2), 3.6). The plant applies P against the bucket tip's direction of motion.

Classes. Seed Table 2 sorts soils into four classes by the dipper coefficient K (its ranges
kept once, in the shared layer: `daemon.shared.soil.TABLE_2`). K is the bucket fill factor: the share of the heaped capacity a pass brings up,
a planning figure (the controller sizes each pass by it). The simulated bucket itself holds
its heaped capacity of loose soil (the rating's 1:1 heap) and spills the rest, so a pass
planned at K leaves the 1-K margin a real bucket has for a cut a little longer or deeper than
planned.
The mechanical parameters of each class are this project's estimates [E] for the materials
Table 2 lists (typical geotechnical ranges for loose sand and soil, compact sandy clay, damp
clay with cobbles, stiff clay or blasted rock); the swell factors (loose / bank volume) are
typical handbook values for such materials (e.g. the material tables of earthmoving
handbooks: sand about 1.12, earth 1.25, clay 1.3-1.4, blasted rock 1.5-1.65), also [E].

Volumes are kept in bank (in situ) m^3, so that removed = in bucket + in truck + spilled is a
plain sum; loose volume = bank x swell. Pure: no clock, no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from daemon.shared.soil import TABLE_2_BY_NAME
from sim.hydraulics import G_M_S2


@dataclass(frozen=True)
class SoilClass:
    name: str
    number: int
    density_kg_m3: float  # bank [E]
    friction_deg: float  # phi [E]
    cohesion_pa: float  # c [E]
    metal_friction_deg: float  # delta [E]
    adhesion_pa: float  # c_a [E]
    swell: float  # loose / bank [E]
    materials: str = ""

    @property
    def dipper_range(self) -> tuple[float, float]:
        """Seed Table 2's range of the dipper coefficient K_d (`daemon.shared.soil`)."""
        c = TABLE_2_BY_NAME[self.name]
        return c.kd_min, c.kd_max

    @property
    def dipper(self) -> float:
        """The representative K_d: the middle of the class's range."""
        return TABLE_2_BY_NAME[self.name].kd


SOIL_CLASSES: dict[str, SoilClass] = {
    c.name: c
    for c in (
        SoilClass("easy", 1, 1700.0, 32.0, 2.0e3, 20.0, 0.0, 1.12,
                  "dry and fine earth and sand, loose soil, sandy clay, finely crushed rock"),
        SoilClass("relatively-easy", 2, 1800.0, 30.0, 15.0e3, 20.0, 5.0e3, 1.25,
                  "packed soil, clay, small granulated gravel, compact soil"),
        SoilClass("slightly-difficult", 3, 1950.0, 28.0, 45.0e3, 18.0, 15.0e3, 1.35,
                  "material crushed with light blasting, damp clay, conglomerate with cobblestones"),
        SoilClass("difficult", 4, 2100.0, 35.0, 110.0e3, 22.0, 30.0e3, 1.55,
                  "blasted rock, hard shale, limestone, granite, till (stiff clay)"),
    )
}
SOIL_CHOICES = tuple(SOIL_CLASSES) + ("1", "2", "3", "4")


def soil_class(name: str | int) -> SoilClass:
    """A class by name or by its number 1-4 (Table 2, easy to difficult)."""
    key = str(name)
    for c in SOIL_CLASSES.values():
        if key in (c.name, str(c.number)):
            return c
    raise ValueError(f"unknown soil class {name!r}; one of {', '.join(SOIL_CHOICES)}")


@dataclass(frozen=True)
class Factors:
    n_gamma: float
    n_c: float
    n_q: float
    n_ca: float
    beta_rad: float


def wedge_factors(rho_rad: float, phi_rad: float, delta_rad: float) -> Factors:
    """McKyes-Ali factors at rake `rho_rad`, with the failure angle that minimises N_gamma."""
    best = None
    for k in range(1, 179):
        beta = math.radians(k * 0.5)
        s = beta + phi_rad
        if s >= math.pi - 1e-6:
            break
        cot_bp = 1.0 / math.tan(s)
        den = math.cos(rho_rad + delta_rad) + math.sin(rho_rad + delta_rad) * cot_bp
        if den <= 1e-6:
            continue
        cot_r, cot_b = 1.0 / math.tan(rho_rad), 1.0 / math.tan(beta)
        n_gamma = (cot_r + cot_b) / (2.0 * den)
        if n_gamma <= 0.0:
            continue
        if best is None or n_gamma < best.n_gamma:
            best = Factors(n_gamma, (1.0 + cot_b * cot_bp) / den, (cot_r + cot_b) / den, max((1.0 - cot_r * cot_bp) / den, 0.0), beta)
    if best is None:
        raise ValueError(f"no passive failure wedge at rake {math.degrees(rho_rad):.1f} deg")
    return best


RAKE_MIN_DEG, RAKE_MAX_DEG, RAKE_STEP_DEG = 15, 85, 5


class SoilModel:
    """Cutting resistance of one soil class, with the wedge factors tabulated over the rake."""

    def __init__(self, soil: SoilClass, width_m: float):
        self.soil = soil
        self.width_m = width_m
        phi, delta = math.radians(soil.friction_deg), math.radians(soil.metal_friction_deg)
        self.table = [wedge_factors(math.radians(r), phi, delta) for r in range(RAKE_MIN_DEG, RAKE_MAX_DEG + 1, RAKE_STEP_DEG)]
        self.unit_weight = soil.density_kg_m3 * G_M_S2

    def factors(self, rake_rad: float) -> Factors:
        deg = math.degrees(rake_rad)
        # min(max(deg, RAKE_MIN_DEG), RAKE_MAX_DEG), without the calls
        deg = RAKE_MIN_DEG if RAKE_MIN_DEG > deg else deg
        deg = RAKE_MAX_DEG if RAKE_MAX_DEG < deg else deg
        return self.table[int(round((deg - RAKE_MIN_DEG) / RAKE_STEP_DEG))]

    def resistance_n(self, depth_m: float, rake_rad: float = math.radians(45.0), surcharge_pa: float = 0.0) -> float:
        """P of the fundamental earthmoving equation (N) at cutting depth `depth_m`."""
        if depth_m <= 0.0:
            return 0.0
        f = self.factors(rake_rad)
        s = self.soil
        return self.width_m * (
            self.unit_weight * depth_m * depth_m * f.n_gamma
            + s.cohesion_pa * depth_m * f.n_c
            + surcharge_pa * depth_m * f.n_q
            + s.adhesion_pa * depth_m * f.n_ca
        )


@dataclass
class Ledger:
    """Where the removed soil went, in bank m^3."""

    removed_m3: float = 0.0  # cut from the terrain
    bucket_m3: float = 0.0
    truck_m3: float = 0.0
    spilled_m3: float = 0.0
    events: list[tuple[float, str, float]] = field(default_factory=list)  # (t_s, kind, bank m^3)

    def conservation_error(self) -> float:
        """|removed - (bucket + truck + spilled)| / removed (0 before any cut)."""
        if self.removed_m3 <= 0.0:
            return 0.0
        return abs(self.removed_m3 - (self.bucket_m3 + self.truck_m3 + self.spilled_m3)) / self.removed_m3

    def to_dict(self) -> dict[str, float | str]:
        """The ledger as reports carry it (bank m^3, said in `unit`)."""
        return {"unit": "m3 bank", "removed_m3": self.removed_m3, "bucket_m3": self.bucket_m3, "truck_m3": self.truck_m3,
                "spilled_m3": self.spilled_m3, "conservation_error": self.conservation_error()}


def retained_share(mouth_rad: float) -> float:
    """Share of the bucket's capacity it can hold with its top face at `mouth_rad` from the
    horizontal (kinematics.mouth_angle_rad: 0 level, opening up; positive as it opens to dump).
    [E] holds all up to 0.35 rad of opening, nothing past 1.9 rad; curled back it holds all."""
    if mouth_rad <= 0.35:
        return 1.0
    if mouth_rad >= 1.9:
        return 0.0
    return 1.0 - (mouth_rad - 0.35) / (1.9 - 0.35)
