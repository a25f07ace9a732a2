"""The simulated GNSS receiver's numbering, clock and corrections (`sim.sensors.GnssNode`),
read back through the codec as a controller would."""

from __future__ import annotations

import datetime
import math

import pytest

from drivers.codec import SID_MAX, Codec
from drivers.dbc import load_dbc
from drivers.readings import GnssHeading, GnssMethod, GnssPositionData, GnssType
from sim.sensors import RECEIVER_GNSS_TYPE, GnssNode

# 2026-12-18T23:59:58.5Z: an epoch near midnight, so that the run below crosses into the next day
EPOCH_S = datetime.datetime(2026, 12, 18, 23, 59, 58, 500000, tzinfo=datetime.timezone.utc).timestamp()
T0_S = 5000.0  # the simulator's clock (monotonic in the service) at that UTC


@pytest.fixture
def codec() -> Codec:
    return Codec(load_dbc())


def node() -> GnssNode:
    return GnssNode(EPOCH_S, T0_S, reference_station_id=2047, correction_age_s=1.25)


def decode_position(codec: Codec, frames: list, t_s: float) -> GnssPositionData:
    readings = [codec.decode(f, t_s) for f in frames]
    assert readings[:-1] == [None] * (len(frames) - 1)
    assert isinstance(readings[-1], GnssPositionData)
    return readings[-1]


def position(receiver: GnssNode, codec: Codec, t_s: float, fix: str = "rtk-fixed") -> GnssPositionData:
    frames = receiver.position_frames(codec, t_s, 36.1037, 140.0846, 65.0, fix, 18, 0.7, 40.0)
    return decode_position(codec, frames, t_s)


def test_successive_headings_never_share_a_sid_and_the_sid_wraps_after_252(codec: Codec) -> None:
    receiver = node()
    sids = []
    for k in range(2 * (SID_MAX + 1) + 5):
        receiver.next_instant()
        reading = codec.decode(receiver.heading_frame(codec, 0.5 + 1e-3 * k), T0_S + 0.1 * k)
        assert isinstance(reading, GnssHeading)
        sids.append(reading.sid)
    assert sids[:3] == [0, 1, 2]
    assert all(a != b for a, b in zip(sids, sids[1:]))
    assert sids[SID_MAX - 1 : SID_MAX + 3] == [251, 252, 0, 1]
    assert max(sids) == SID_MAX and min(sids) == 0


def test_the_position_data_of_an_instant_carries_its_headings_sid(codec: Codec) -> None:
    receiver = node()
    for k in range(25):
        receiver.next_instant()
        heading = codec.decode(receiver.heading_frame(codec, 1.0), T0_S + 0.1 * k)
        if k % 10 == 0:
            assert position(receiver, codec, T0_S + 0.1 * k).sid == heading.sid == k


def test_without_a_fix_the_position_data_has_no_sid(codec: Codec) -> None:
    receiver = node()
    receiver.next_instant()
    reading = position(receiver, codec, T0_S, fix="none")
    assert reading.method == GnssMethod.NO_GNSS and reading.sid is None


@pytest.mark.parametrize("dt_s", [0.0, 1.0, 1.4999, 1.5, 2.0, 3600.1234])
def test_date_and_time_decode_to_the_utc_of_the_sample(codec: Codec, dt_s: float) -> None:
    receiver = node()
    receiver.next_instant()
    reading = position(receiver, codec, T0_S + dt_s)
    assert reading.utc_s == pytest.approx(EPOCH_S + dt_s, abs=0.5e-4)  # the Time field's resolution
    utc = datetime.datetime.fromtimestamp(reading.utc_s, datetime.timezone.utc)
    assert utc.date() == (datetime.date(2026, 12, 18) if dt_s < 1.5 else datetime.date(2026, 12, 19))
    assert 0.0 <= reading.time_of_day_s < 86400.0


def test_a_corrected_fix_names_its_reference_station(codec: Codec) -> None:
    receiver = node()
    receiver.next_instant()
    for fix in ("rtk-fixed", "rtk-float", "dgnss"):
        frames = receiver.position_frames(codec, T0_S, 36.1037, 140.0846, 65.0, fix, 18, 0.7, 40.0)
        assert frames[0].data[1] == 47  # the fast packet's declared length: one station
        reading = decode_position(codec, frames, T0_S)
        assert reading.reference_stations == 1
        assert reading.reference_station_type in set(GnssType)  # 0..8, as NMEA 2000 defines them
        assert reading.reference_station_type == RECEIVER_GNSS_TYPE == reading.gnss_type
        assert reading.reference_station_id == 2047
        assert reading.correction_age_s == pytest.approx(1.25)


@pytest.mark.parametrize("fix", ["gnss", "none"])
def test_a_fix_without_corrections_has_no_reference_station_and_43_bytes(codec: Codec, fix: str) -> None:
    receiver = node()
    receiver.next_instant()
    frames = receiver.position_frames(codec, T0_S, 36.1037, 140.0846, 65.0, fix, 18, 0.7, 40.0)
    assert frames[0].data[1] == 43
    reading = decode_position(codec, frames, T0_S)
    assert reading.reference_stations == 0
    assert reading.reference_station_type is None and reading.reference_station_id is None
    assert math.isnan(reading.correction_age_s)


def test_successive_packets_take_successive_fast_packet_sequences(codec: Codec) -> None:
    receiver = node()
    receiver.next_instant()
    firsts = [receiver.position_frames(codec, T0_S, 36.1037, 140.0846, 65.0, "rtk-fixed", 18, 0.7, 40.0)[0] for _ in range(10)]
    assert [f.data[0] >> 5 for f in firsts] == [0, 1, 2, 3, 4, 5, 6, 7, 0, 1]
