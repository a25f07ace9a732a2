"""Simulated sensor nodes: CiA 406 joint and swing encoders, the SSI2 inclinometer, the
NMEA 2000 GNSS receiver and the remote e-stop receiver.

Each node is told the truth and the time and returns the frames it would put on the bus at
that moment, with its resolution (through the codec) and its noise (from one seeded random
generator, so a run is reproducible). Encoders follow the CANopen NMT state machine: they
boot pre-operational, announce themselves with a boot-up heartbeat and send process data only
once started. Pure: no clock, no bus.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drivers.codec import Codec
from drivers.frames import Frame
from drivers.readings import FIX_METHOD, EstopState, GnssMethod, NmtCommand, NmtState, RadioLink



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
