"""CAN recording: rotation by size and by count, both formats, read back by python-can."""

from __future__ import annotations

import can
import pytest

from daemon.shared.service_settings import ServiceSettings
from daemon.service import recording_dir
from daemon.service.recording import CanRecorder, recording_files
from drivers.frames import Frame


def _frames(n: int) -> list[tuple[float, Frame, bool]]:
    out = []
    for i in range(n):
        if i % 3 == 0:
            frame = Frame(0x180 + (i % 4) + 0x11, bytes([i & 0xFF, 1, 2, 3, 4, 5, 6, 7]), False)
        else:
            frame = Frame(0x0CFE3080 | (i % 7), bytes([(i * 7) & 0xFF] * (1 + i % 8)), True)
        out.append((1_797_206_400.0 + i * 0.001, frame, i % 5 != 0))  # wall-clock times, as the daemon writes
    return out


def _read_back(files) -> list[tuple[float, Frame, bool]]:
    out = []
    for path in files:
        for msg in can.LogReader(str(path)):
            out.append((msg.timestamp, Frame(msg.arbitration_id, bytes(msg.data), msg.is_extended_id), msg.is_rx))
    return out


@pytest.mark.parametrize("fmt", ["log", "blf"])
def test_rotates_by_size_and_reads_back_identical(tmp_path, fmt):
    frames = _frames(6000)
    rec = CanRecorder(tmp_path, fmt, max_bytes=64 * 1024, max_files=1000, channel="can0", wall_offset_s=0.0, threaded=False)
    rec.start()
    for i, (t, frame, is_rx) in enumerate(frames):
        (rec.received if is_rx else rec.sent)(frame, t)
        if i % 200 == 199:
            rec.flush()  # the writer thread's flushes, made by hand
    rec.close()
    files = recording_files(tmp_path, fmt)
    assert len(files) >= 2 and rec.rotations == len(files) - 1
    assert files == rec.files_written
    for path in files[:-1]:
        assert path.stat().st_size < 64 * 1024 + 16 * 1024  # at most one flush past the bound
    back = _read_back(files)
    assert [(f, rx) for _, f, rx in back] == [(f, rx) for _, f, rx in frames]
    assert all(abs(a[0] - b[0]) < 2e-6 for a, b in zip(back, frames))
    assert rec.recorded == len(frames) and rec.dropped == 0


def test_keeps_only_the_newest_files(tmp_path):
    old = tmp_path / "backhoe-ex01-20260101T000000Z-0001.log"
    old.write_text("(1.000000) can0 123#00 R\n")
    unrelated = tmp_path / "notes.txt"
    unrelated.write_text("kept")
    rec = CanRecorder(tmp_path, "log", max_bytes=64 * 1024, max_files=3, wall_offset_s=0.0, threaded=False)
    rec.start()
    for i, (t, frame, _) in enumerate(_frames(12000)):
        rec.received(frame, t)
        if i % 200 == 199:
            rec.flush()
    rec.close()
    files = recording_files(tmp_path)
    assert len(files) == 3 and rec.rotations >= 4
    assert not old.exists() and unrelated.exists()
    assert files == rec.files_written[-3:]


def test_writer_thread_and_a_full_queue(tmp_path):
    rec = CanRecorder(tmp_path, "log", queue_frames=10, wall_offset_s=0.0, flush_every_s=10.0)
    rec.start()
    frame = Frame(0x123, b"\x01", False)
    for i in range(25):
        rec.sent(frame, float(i))
    assert rec.dropped == 15  # bounded: the disk never holds the loop up
    rec.close()
    rec.close()  # twice is fine
    assert len(_read_back(recording_files(tmp_path))) == 10


def test_a_failing_disk_stops_recording_not_the_caller(tmp_path):
    rec = CanRecorder(tmp_path, "log", wall_offset_s=0.0, threaded=False)
    rec.start()

    class Broken:
        def on_message_received(self, msg):
            raise OSError(28, "No space left on device")

        def stop(self):
            pass

    rec._writer = Broken()
    rec.received(Frame(0x123, b"", False), 0.0)
    rec.flush()
    assert rec.error and "No space left" in rec.error
    rec.received(Frame(0x123, b"", False), 0.1)  # ignored, no exception
    rec.close()


def test_directory_defaults():
    svc = ServiceSettings()
    assert recording_dir(svc, {"LOGS_DIRECTORY": "/var/log/backhoe"}).as_posix() == "/var/log/backhoe/can"
    assert recording_dir(svc, {"HOME": "/home/op"}).as_posix() == "/home/op/.local/state/backhoe/can"
    assert recording_dir(ServiceSettings(recording_dir="/data/can"), {"LOGS_DIRECTORY": "/x"}).as_posix() == "/data/can"


def test_from_settings_follows_the_service_table(settings, tmp_path):
    import dataclasses

    rec = CanRecorder.from_settings(settings, {"LOGS_DIRECTORY": str(tmp_path)})
    assert rec is not None and rec.directory == tmp_path / "can" and rec.fmt == "log"

    class WithService:
        machine = settings.machine
        can = settings.can
        service = dataclasses.replace(ServiceSettings(), recording=False)

    assert CanRecorder.from_settings(WithService()) is None
