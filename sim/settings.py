"""The simulator's own configuration (`config/sim.toml`): the simulated machine's valve spools,
hydraulics, cylinders, pins and link masses, then soil, terrain, its survey, truck, faults, start
pose, sensor noise and the machine's place on the site. The machine's geometry, joints and CAN
come from the machine file, so the daemon and the simulator agree on them; the figures of
its hydraulic front are required here, table by table, so that a sim file never runs one
machine's geometry on another's hydraulics (every missing key is named at once).

Validated with the schema machinery of `daemon.shared.settings_schema` (a pure module).
"""

from __future__ import annotations

import math
import typing
from dataclasses import dataclass
from pathlib import Path

from daemon.shared.geometry.truck import TruckSpec
from daemon.shared.settings import CONFIG_DIR, FIX_NAMES, J1939Name
from daemon.shared.soil import TABLE_2
from daemon.shared.settings_schema import apply_overrides, like, load_schema, parse_toml, read_toml, setting

DEFAULT_SIM_FILE = CONFIG_DIR / "sim.toml"


@dataclass(frozen=True, kw_only=True)
class SimCore:
    seed: int = setting(1, doc="seed of every random source: same seed, same run", ge=0)
    physics_step_s: float = setting(0.001, unit="s", doc="plant integration step", gt=0.0, le=0.01)


@dataclass(frozen=True, kw_only=True)
class Plant:
    """The valve spools (sim.hydraulics.Spool): figures of the machine's main valve, required."""

    valve_lag_s: float = setting(unit="s", doc="spool first-order time constant", ge=0.0, le=2.0)
    deadband_pct: float = setting(unit="%", doc="flow command below which the spool passes no flow", ge=0.0, le=50.0)
    transport_delay_s: float = setting(unit="s", doc="dead time from valve command to spool motion (pilot line, solenoid)", ge=0.0, le=0.2)


@dataclass(frozen=True, kw_only=True)
class Hydraulics:
    """Pump, relief and swing figures of the simulated machine (sim/hydraulics.py), required:
    the sim file names the source of each."""

    pump_max_flow_l_min: float = setting(unit="L/min", doc="main pumps' maximum flow, all pumps together", gt=0.0, le=2000.0)
    engine_power_kw: float = setting(unit="kW", doc="engine net power", gt=0.0, le=1000.0)
    pump_efficiency: float = setting(doc="overall efficiency of the pumps and their drive", gt=0.0, le=1.0)
    relief_mpa: float = setting(unit="MPa", doc="implement circuit relief setting", gt=0.0, le=60.0)
    swing_relief_mpa: float = setting(unit="MPa", doc="swing circuit relief setting", gt=0.0, le=60.0)
    ls_margin_mpa: float = setting(unit="MPa", doc="load-sensing differential: flow falls over this band below relief", gt=0.0, le=10.0)
    overrun_max: float = setting(doc="largest speed-up of an overrunning load, e.g. boom down", ge=1.0, le=3.0)
    overrun_ref_mpa: float = setting(unit="MPa", doc="outlet pressure at which an overrunning load runs sqrt(2) times faster", gt=0.0, le=60.0)
    swing_torque_knm: float = setting(unit="kN m", doc="swing torque at relief (motor and reduction gear)", gt=0.0, le=1000.0)
    swing_inertia_t_m2: float = setting(unit="t m^2", doc="upper structure and empty front about the swing axis", gt=0.0, le=1000.0)
    swing_flow_l_min: float = setting(unit="L/min", doc="swing motor flow at full speed", gt=0.0, le=1000.0)


@dataclass(frozen=True, kw_only=True)
class Cylinder:
    """One front function's cylinder (or its identical pair), as the maker's sheet gives it."""

    count: int = setting(doc="cylinders working together on this joint (a boom has one or two)", ge=1, le=4)
    bore_mm: float = setting(unit="mm", doc="bore (piston) diameter", ge=30.0, le=400.0)
    rod_mm: float = setting(unit="mm", doc="rod diameter", ge=15.0, le=300.0)
    stroke_mm: float = setting(unit="mm", doc="stroke", ge=100.0, le=4000.0)

    def validate(self) -> list[str]:
        if self.rod_mm >= self.bore_mm:
            return [f"rod_mm must be < bore_mm ({self.bore_mm:g} mm), got {self.rod_mm:g}"]
        return []


@dataclass(frozen=True, kw_only=True)
class Cylinders:
    """The boom, arm and bucket cylinders (sim.hydraulics.CylinderSpec)."""

    boom: Cylinder = setting(doc="boom cylinder(s)")
    arm: Cylinder = setting(doc="arm cylinder")
    bucket: Cylinder = setting(doc="bucket cylinder")


@dataclass(frozen=True, kw_only=True)
class CylinderPins:
    """A cylinder between a pin on the parent link and one on the child (sim.linkage.TrianglePins):
    its length is sqrt(a^2 + b^2 - 2 a b cos(alpha + sign * theta)) at joint angle theta."""

    a_m: float = setting(unit="m", doc="distance from the joint pin to one cylinder pin", gt=0.0, le=6.0)
    b_m: float = setting(unit="m", doc="distance from the joint pin to the other cylinder pin", gt=0.0, le=6.0)
    alpha_rad: float = setting(unit="rad", doc="angle between the two pin rays at joint angle 0", ge=-math.pi, le=math.pi)
    sign: int = setting(doc="+1: the angle between the pin rays grows with the joint angle; -1: it shrinks", choices=(-1, 1))


@dataclass(frozen=True, kw_only=True)
class BucketFourBar:
    """The bucket's four-bar (sim.linkage.FourBarPins), in the arm frame: origin at the bucket
    pin, x along the arm from the arm pin toward the bucket pin, y turned +90 deg."""

    side_pivot_x_m: float = setting(unit="m", doc="side link's pivot on the arm, x", ge=-3.0, le=1.0)
    side_pivot_y_m: float = setting(unit="m", doc="side link's pivot on the arm, y", ge=-1.5, le=1.5)
    bucket_pin_radius_m: float = setting(unit="m", doc="bucket link's pin on the bucket: distance from the bucket pin", gt=0.0, le=1.5)
    bucket_pin_angle_rad: float = setting(unit="rad", doc="... its angle from the bucket's tip ray (theta3 + this)", ge=-math.pi, le=math.pi)
    side_link_m: float = setting(unit="m", doc="side link, pivot to the rod pin", gt=0.0, le=2.0)
    bucket_link_m: float = setting(unit="m", doc="bucket link, rod pin to its pin on the bucket", gt=0.0, le=2.0)
    cylinder_base_x_m: float = setting(unit="m", doc="bucket cylinder's base pin on the arm, x", ge=-6.0, le=0.0)
    cylinder_base_y_m: float = setting(unit="m", doc="bucket cylinder's base pin on the arm, y", ge=-1.5, le=1.5)
    branch: int = setting(doc="which of the two circle intersections is the rod pin", choices=(-1, 1))


@dataclass(frozen=True, kw_only=True)
class Pins:
    """Where the cylinders' pins are (sim.linkage): manufacturers do not publish them, the sim
    file says whose estimate they are."""

    boom: CylinderPins = setting(doc="boom cylinders: base on the upper structure, rod end under the boom")
    arm: CylinderPins = setting(doc="arm cylinder: head on the boom, rod end on the arm's tail")
    bucket: BucketFourBar = setting(doc="bucket cylinder and its four-bar")


@dataclass(frozen=True, kw_only=True)
class Links:
    """The front's masses (cylinders lumped into the links) and where their centres of mass lie,
    as a share of each link's length from its proximal pin (sim.hydraulics.FrontMasses), and
    the link lengths the sim file's front is figured for: a machine file of other links is
    another machine, refused rather than simulated on this one's hydraulics."""

    boom_length_m: float = setting(unit="m", doc="the boom length the pins and masses are figured for: the machine file's", gt=0.0, le=30.0)
    arm_length_m: float = setting(unit="m", doc="the arm length they are figured for: the machine file's", gt=0.0, le=30.0)
    bucket_length_m: float = setting(unit="m", doc="the bucket length they are figured for: the machine file's", gt=0.0, le=10.0)
    boom_mass_kg: float = setting(unit="kg", doc="boom with its cylinders", gt=0.0, le=50000.0)
    arm_mass_kg: float = setting(unit="kg", doc="arm with the bucket cylinder and links", gt=0.0, le=50000.0)
    bucket_mass_kg: float = setting(unit="kg", doc="empty bucket", gt=0.0, le=50000.0)
    boom_com_share: float = setting(doc="boom's centre of mass from the foot pin, share of the boom length", ge=0.0, le=1.0)
    arm_com_share: float = setting(doc="arm's centre of mass from the arm pin, share of the arm length", ge=0.0, le=1.0)
    bucket_com_share: float = setting(doc="bucket's centre of mass from the bucket pin, share of the bucket length", ge=0.0, le=1.0)
    payload_com_share: float = setting(doc="the load's centre of mass from the bucket pin, share of the bucket length", ge=0.0, le=1.0)


SOIL_NAMES = tuple(c.name for c in TABLE_2)


@dataclass(frozen=True, kw_only=True)
class Soil:
    """The ground the bucket cuts (seed Table 2 classes; sim/soil.py)."""

    enabled: bool = setting(True, doc="cut soil and feel its resistance (false: free air everywhere)")
    soil_class: str = setting("relatively-easy", doc="seed Table 2 class", choices=SOIL_NAMES)


@dataclass(frozen=True, kw_only=True)
class TerrainSettings:
    """The simulator's own height grid, around the machine (sim/terrain.py)."""

    half_size_m: float = setting(12.0, unit="m", doc="the grid reaches this far from the swing axis in X and Y", gt=1.0, le=100.0)
    cell_m: float = setting(0.1, unit="m", doc="cell size (10 cm or finer)", gt=0.005, le=0.1)
    ground_offset_m: float = setting(0.0, unit="m", doc="ground height relative to the ground under the tracks", ge=-20.0, le=20.0)
    bench_edge_m: float = setting(3.0, unit="m", doc="the dig area begins this far ahead of the swing axis (at swing 0)", ge=0.0, le=50.0)
    bench_depth_m: float = setting(1.5, unit="m", doc="the dig area lies this much below the bench the machine stands on (0: flat)", ge=0.0, le=20.0)
    file: str = setting("", doc="present terrain from a file (LandXML TIN, .npz grid or LAS; relative paths from config/): "
                        "the grid takes its heights, the machine stands on it, no bench is cut")


@dataclass(frozen=True, kw_only=True)
class SurveySettings:
    """A survey of the simulator's ground on request (sim/survey.py): a LAS point cloud, as a
    drone or a scanner gives the site."""

    density_per_m2: float = setting(100.0, unit="1/m^2", doc="points per square metre of ground (uniform at random)", gt=0.0, le=10000.0)
    noise_m: float = setting(0.01, unit="m", doc="vertical noise of each point, standard deviation", ge=0.0, le=1.0)
    seed: int = setting(0, doc="seed of the points' places and noise, with sim.seed (same seeds, same survey)", ge=0)


@dataclass(frozen=True, kw_only=True)
class Truck:
    """A dump truck bed standing by (sim/truck.py), placed relative to the machine at swing 0;
    the bed's figures, their defaults and bounds are the controller's truck description's
    (`daemon.shared.geometry.truck.TruckSpec`)."""

    enabled: bool = setting(True)
    forward_m: float = setting(0.0, unit="m", doc="bed centre ahead of the swing axis", ge=-30.0, le=30.0)
    left_m: float = setting(6.2, unit="m", doc="bed centre left of the swing axis", ge=-30.0, le=30.0)
    heading_offset_rad: float = setting(0.0, unit="rad", doc="bed axis from the machine's heading", ge=-math.pi, le=math.pi)
    floor_height_m: float = like(TruckSpec, "floor_height_m")
    length_m: float = like(TruckSpec, "length_m")
    width_m: float = like(TruckSpec, "width_m")
    side_height_m: float = like(TruckSpec, "side_height_m")


@dataclass(frozen=True, kw_only=True)
class Faults:
    """Faults injected from the start or on a schedule (sim/faults.py): specs separated by ';',
    e.g. "encoder.boom.silent@2.0; frames.lost=0.05; valve.arm.stuck_open=0.4@3+1.5"."""

    inject: str = setting("", doc="fault specs, ';'-separated (see docs/simulator.md)")

    def validate(self) -> list[str]:
        from sim.faults import FaultError, parse_specs

        try:
            parse_specs(self.inject)
        except FaultError as exc:
            return [f"inject: {exc}"]
        return []


@dataclass(frozen=True, kw_only=True)
class Initial:
    """Joint angles at power-on (seed Fig. 3 convention)."""

    boom_rad: float = setting(0.20, unit="rad", ge=-math.pi, le=math.pi)
    arm_rad: float = setting(-1.90, unit="rad", ge=-math.pi, le=math.pi)
    bucket_rad: float = setting(-1.60, unit="rad", ge=-math.pi, le=math.pi)
    swing_rad: float = setting(0.0, unit="rad", ge=-math.pi, le=math.pi)


@dataclass(frozen=True, kw_only=True)
class Noise:
    encoder_counts: float = setting(1.0, doc="encoder noise, standard deviation in counts", ge=0.0, le=1000.0)
    inclinometer_deg: float = setting(0.01, unit="deg", doc="pitch/roll noise, standard deviation", ge=0.0, le=5.0)
    gnss_horizontal_m: float = setting(0.01, unit="m", doc="RTK fixed horizontal noise, standard deviation", ge=0.0, le=10.0)
    gnss_vertical_m: float = setting(0.02, unit="m", doc="RTK fixed vertical noise, standard deviation", ge=0.0, le=10.0)
    heading_rad: float = setting(0.002, unit="rad", doc="dual-antenna heading noise, standard deviation", ge=0.0, le=0.5)


@dataclass(frozen=True, kw_only=True)
class Pose:
    """Where the machine stands. Defaults: a site in Tsukuba, Ibaraki (plane rectangular zone IX)."""

    latitude_deg: float = setting(36.1037, unit="deg", doc="swing axis at ground, JGD2011 latitude", ge=20.0, le=46.0)
    longitude_deg: float = setting(140.0846, unit="deg", doc="swing axis at ground, JGD2011 longitude", ge=122.0, le=154.0)
    ellipsoidal_height_m: float = setting(65.0, unit="m", doc="swing axis at ground, height above the GRS80 ellipsoid", ge=-100.0, le=4000.0)
    heading_rad: float = setting(0.5, unit="rad", doc="azimuth of the body x axis at swing 0, clockwise from north (true or grid: heading_reference)", ge=0.0, lt=2 * math.pi)
    heading_reference: str = setting("true", doc="north of heading_rad: true north, or the plane rectangular grid's north", choices=("true", "grid"))
    pitch_deg: float = setting(0.3, unit="deg", doc="upper-structure pitch (nose up positive)", ge=-30.0, le=30.0)
    roll_deg: float = setting(-0.2, unit="deg", doc="upper-structure roll (right side down positive)", ge=-30.0, le=30.0)
    fix: str = setting("rtk-fixed", doc="GNSS fix the receiver reports", choices=FIX_NAMES)
    satellites: int = setting(18, doc="satellites in use", ge=0, le=99)
    hdop: float = setting(0.7, doc="horizontal dilution of precision", ge=0.0, le=99.0)
    geoid_separation_m: float = setting(40.0, unit="m", doc="geoid height the receiver reports (informational)", ge=-200.0, le=200.0)
    reference_station_id: int = setting(100, doc="id of the RTK base (or DGNSS station) the corrections come from, as 129029 reports it (12 bits; 4094 and 4095 are the error and not-available values)", ge=0, le=4093)
    correction_age_s: float = setting(1.0, unit="s", doc="age of the corrections when a corrected fix is made (RTK or DGNSS)", ge=0.0, le=600.0)


@dataclass(frozen=True, kw_only=True)
class ValveBlockName(J1939Name):
    identity_number: int = like(J1939Name, "identity_number", 0x000090)
    function: int = like(J1939Name, "function", 129)


@dataclass(frozen=True, kw_only=True)
class InclinometerName(J1939Name):
    identity_number: int = like(J1939Name, "identity_number", 0x0000E2)
    function: int = like(J1939Name, "function", 131)


@dataclass(frozen=True, kw_only=True)
class GnssName(J1939Name):
    identity_number: int = like(J1939Name, "identity_number", 0x00001C)
    function: int = like(J1939Name, "function", 145)
    vehicle_system: int = like(J1939Name, "vehicle_system", 60)
    industry_group: int = like(J1939Name, "industry_group", 4)


@dataclass(frozen=True, kw_only=True)
class EstopName(J1939Name):
    identity_number: int = like(J1939Name, "identity_number", 0x0000E0)
    function: int = like(J1939Name, "function", 132)


@dataclass(frozen=True, kw_only=True)
class Names:
    """The simulated J1939 / ISO 11783 / NMEA 2000 nodes' NAMEs, each claimed at start for its
    address of the machine file's [can.addresses] (docs/can-bus.md)."""

    valve_block: ValveBlockName = setting(ValveBlockName)
    inclinometer: InclinometerName = setting(InclinometerName)
    gnss: GnssName = setting(GnssName)
    estop: EstopName = setting(EstopName)


@dataclass(frozen=True, kw_only=True)
class SimSettings:
    sim: SimCore = setting(SimCore)
    plant: Plant = setting(doc="the valve spools")
    initial: Initial = setting(Initial)
    noise: Noise = setting(Noise)
    pose: Pose = setting(Pose)
    hydraulics: Hydraulics = setting(doc="pump, relief and swing")
    cylinders: Cylinders = setting(doc="the front's cylinders")
    pins: Pins = setting(doc="the cylinders' pin geometry")
    links: Links = setting(doc="the front's masses")
    soil: Soil = setting(Soil)
    terrain: TerrainSettings = setting(TerrainSettings)
    survey: SurveySettings = setting(SurveySettings)
    truck: Truck = setting(Truck)
    faults: Faults = setting(Faults)
    names: Names = setting(Names)


def load_string(text: str, source: str = "<string>", overrides: typing.Iterable[str] = ()) -> SimSettings:
    return load_schema(SimSettings, apply_overrides(parse_toml(text, source), overrides), source)


def load_file(path: Path | str | None = None, overrides: typing.Iterable[str] = ()) -> SimSettings:
    path = Path(path) if path is not None else DEFAULT_SIM_FILE
    return load_schema(SimSettings, apply_overrides(read_toml(path), overrides), str(path))


# The simulator placed on the shipped example site (config/example-*.xml, docs/work-cycle.md):
# the machine at the site's swing centre facing grid north, standing on the example terrain.
EXAMPLE_SITE_OVERRIDES = (
    "terrain.file=example-terrain.xml",
    "pose.heading_reference=grid",
    "pose.heading_rad=0.0",
    "pose.pitch_deg=0.0",
    "pose.roll_deg=0.0",
)
