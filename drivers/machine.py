"""The codec configured for one machine: its source addresses and encoder calibration, read
from the machine settings (`daemon.shared.settings.Settings`, passed in; drivers import nothing of
the daemon but its shared layer). The daemon and the simulator both build their codec here, so they agree by construction.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

from drivers.address_claim import Name
from drivers.codec import Addresses, Codec, EncoderScale
from drivers.dbc import load_dbc


@functools.cache
def shipped_dbc():
    """The shipped DBC, parsed once per process (cantools takes about 0.1 s to parse it);
    the database is only read by the codecs built from it."""
    return load_dbc()


def codec_for(settings: Any) -> Codec:
    a, j = settings.can.addresses, settings.joints
    addresses = Addresses(
        controller=a.controller,
        valve_block=a.valve_block,
        inclinometer=a.inclinometer,
        gnss=a.gnss,
        estop=a.estop,
        boom_encoder=j.boom.encoder_node,
        arm_encoder=j.arm.encoder_node,
        bucket_encoder=j.bucket.encoder_node,
        swing_encoder=j.swing.encoder_node,
    )
    encoders = {
        joint.encoder_node: EncoderScale(counts_per_rev=joint.encoder_counts_per_rev, zero_offset_rad=joint.encoder_zero_rad)
        for _, joint in j.items()
    }
    return Codec(shipped_dbc(), addresses=addresses, encoders=encoders)


def name_for(table: Any) -> Name:
    """The NAME of a settings table of NAME fields (`daemon.shared.settings.J1939Name`)."""
    return Name(**dataclasses.asdict(table))
