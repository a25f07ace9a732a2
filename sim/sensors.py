"""Simulated sensor nodes: CiA 406 joint and swing encoders, the SSI2 inclinometer, the
NMEA 2000 GNSS receiver and the remote e-stop receiver.

Each node is told the truth and the time and returns the frames it would put on the bus at
that moment, with its resolution (through the codec) and its noise (from one seeded random
generator, so a run is reproducible). Encoders follow the CANopen NMT state machine: they
boot pre-operational, announce themselves with a boot-up heartbeat and send process data only
once started. The GNSS receiver numbers its measurement instants (the NMEA 2000 SID), stamps
its fixes with UTC and names the reference station its corrections come from. Pure: no
clock, no bus.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from drivers.codec import SID_MAX, Codec
from drivers.frames import Frame
from drivers.readings import (
    FIX_METHOD,
    SECONDS_PER_DAY,
    EstopState,
    GnssMethod,
    GnssPositionData,
    GnssType,
    NmtCommand,
    NmtState,
    RadioLink,
)



# Position noise (1 sigma, horizontal and vertical, m) of the receiver's fix types when the
# pose or a fault degrades the fix: [E] typical receiver data-sheet figures (RTK float about
# decimetres, DGNSS about half a metre, autonomous GNSS about 1.5 m); RTK fixed uses [noise].
FIX_NOISE_M = {
    "rtk-fixed": (0.01, 0.02),
    "rtk-float": (0.15, 0.30),
    "dgnss": (0.5, 1.0),
    "gnss": (1.5, 3.0),
    "none": (5.0, 10.0),
}


# The constellations the simulated receiver tracks, and its RTK base's (or DGNSS station's):
# a base of the same kind as the rover, as a site's own base or a network's usually is.
RECEIVER_GNSS_TYPE = GnssType.GPS_GLONASS
# The fixes made with corrections from a reference station; the others (autonomous, none)
# report no reference station.
CORRECTED_FIXES = frozenset({"dgnss", "rtk-float", "rtk-fixed"})

_OPERATIONAL = NmtState.OPERATIONAL  # looked up once: pdo asks for every burst


@dataclass
class EncoderNode:
    """A CiA 406 absolute encoder on one joint."""

    node_id: int
    state: NmtState = NmtState.BOOT_UP
    silent: bool = False  # fault injection: sends nothing at all
    _announced: bool = False

    def on_nmt(self, command: NmtCommand, node_id: int) -> None:
        if node_id not in (0, self.node_id):
            return
        if command == NmtCommand.START:
            self.state = NmtState.OPERATIONAL
        elif command == NmtCommand.STOP:
            self.state = NmtState.STOPPED
        elif command == NmtCommand.ENTER_PRE_OPERATIONAL:
            self.state = NmtState.PRE_OPERATIONAL
        elif command in (NmtCommand.RESET_NODE, NmtCommand.RESET_COMMUNICATION):
            self.state = NmtState.BOOT_UP
            self._announced = False

    def boot_frames(self, codec: Codec) -> list[Frame]:
        """The boot-up heartbeat, once, after which the node is pre-operational."""
        if self._announced or self.silent:
            return []
        self._announced = True
        self.state = NmtState.PRE_OPERATIONAL
        return [codec.encode_encoder_heartbeat(self.node_id, NmtState.BOOT_UP)]

    def pdo(self, codec: Codec, angle_rad: float, rate_rad_s: float) -> list[Frame]:
        if self.silent or self.state != _OPERATIONAL:
            return []
        return [codec.encode_encoder(self.node_id, angle_rad, rate_rad_s)]

    def heartbeat(self, codec: Codec) -> list[Frame]:
        if self.silent or not self._announced:
            return []
        return [codec.encode_encoder_heartbeat(self.node_id, self.state)]


@dataclass
class GnssNode:
    """The NMEA 2000 GNSS receiver's numbering, clock and corrections; `sim.machine` gives it
    what the antennas measure.

    Every measurement instant (each 100 ms, when 129025 and 127250 are due) takes the next
    sequence identifier, 0..252 and then 0 again, so successive headings never share one; the
    129029 of the same instant carries the same SID as its heading, because NMEA 2000 ties the
    PGNs of one instant together by it, and SID 255 (not available) without a fix. 129029's
    date and time are the UTC of the instant: `utc_epoch_s` (POSIX seconds) at simulator time
    `t0_s`. A corrected fix names one reference station: the base's id and the age of its
    corrections as configured, the receiver's own GNSS type; other fixes name none (the 43-byte
    payload).
    """

    utc_epoch_s: float
    t0_s: float
    reference_station_id: int
    correction_age_s: float
    sid: int = SID_MAX  # the last instant's; the first instant takes 0
    sequence: int = 0  # the next 129029's fast packet sequence (0..7)

    def next_instant(self) -> int:
        """The SID of a new measurement instant."""
        self.sid = (self.sid + 1) % (SID_MAX + 1)
        return self.sid

    def heading_frame(self, codec: Codec, heading_rad: float) -> Frame:
        """127250 of the current instant."""
        return codec.encode_gnss_heading(heading_rad, self.sid)

    def position_frames(
        self, codec: Codec, t_s: float, lat_deg: float, lon_deg: float, h_m: float, fix: str, satellites: int, hdop: float, geoid_separation_m: float
    ) -> list[Frame]:
        """129029 of the current instant (simulator time `t_s`), as the frames of one fast packet."""
        utc = self.utc_epoch_s + (t_s - self.t0_s)
        days = math.floor(utc / SECONDS_PER_DAY)
        corrected = fix in CORRECTED_FIXES
        data = GnssPositionData(
            sid=None if fix == "none" else self.sid,
            date_days=days,
            time_of_day_s=utc - days * SECONDS_PER_DAY,
            lat_deg=lat_deg,
            lon_deg=lon_deg,
            altitude_m=h_m,
            gnss_type=RECEIVER_GNSS_TYPE,
            method=gnss_method(fix),
            integrity=0,
            satellites=satellites,
            hdop=hdop,
            pdop=hdop * 1.4,
            geoid_separation_m=geoid_separation_m,
            reference_stations=1 if corrected else 0,
            reference_station_type=RECEIVER_GNSS_TYPE if corrected else None,
            reference_station_id=self.reference_station_id if corrected else None,
            correction_age_s=self.correction_age_s if corrected else math.nan,
            t_sample_s=t_s,
            t_rx_s=t_s,
        )
        frames = codec.encode_gnss_position_data(data, self.sequence)
        self.sequence = (self.sequence + 1) % 8
        return frames


@dataclass
class EstopNode:
    state: EstopState = EstopState.RELEASED
    link: RadioLink = RadioLink.OK
    counter: int = 0

    def frame(self, codec: Codec) -> Frame:
        frame = codec.encode_estop(self.state, self.link, self.counter)
        self.counter = (self.counter + 1) % 16
        return frame


class Noise:
    """Seeded Gaussian noise, one generator for the whole simulator.

    The generator's standard normals are drawn a block at a time and scaled one by one:
    numpy's ``normal(0, sigma)`` is ``0 + sigma * standard_normal()`` and a block is the
    same draws in the same order, so every value is what a draw per call gives, without
    numpy's cost per call. The generator runs up to a block ahead of `gauss`: draw from it
    only through `gauss`."""

    BLOCK = 1024

    def __init__(self, seed: int):
        self.rng = np.random.default_rng(seed)
        self._normals: list[float] = []
        self._next = 0

    def gauss(self, sigma: float) -> float:
        """One draw (1 sigma = `sigma`); 0.0, drawing nothing, when `sigma` is not positive."""
        if not sigma > 0.0:
            return 0.0
        k = self._next
        if k == len(self._normals):
            self._normals = self.rng.standard_normal(self.BLOCK).tolist()
            k = 0
        self._next = k + 1
        return 0.0 + sigma * self._normals[k]


def gnss_method(fix: str) -> GnssMethod:
    return FIX_METHOD[fix]
