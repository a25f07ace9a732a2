"""Files written whole (daemon.shared.files)."""

from __future__ import annotations

import stat

import pytest

from daemon.shared.files import write_atomic, write_text_atomic


def test_write_creates_the_directory_and_replaces_the_file_whole(tmp_path):
    target = tmp_path / "a" / "b.json"
    write_text_atomic(target, "{}\n")
    assert target.read_text() == "{}\n"
    write_text_atomic(target, '{"x": 1}\n', mode=0o640, durable=True)
    assert target.read_text() == '{"x": 1}\n'
    assert stat.S_IMODE(target.stat().st_mode) == 0o640
    assert [p.name for p in target.parent.iterdir()] == ["b.json"]  # no temporary file left


def test_a_writer_that_fails_leaves_the_previous_file_and_no_temporary_one(tmp_path):
    target = tmp_path / "status.json"
    write_text_atomic(target, "old\n")

    def half(tmp: str) -> None:
        with open(tmp, "w") as fh:
            fh.write("ne")
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        write_atomic(target, half, durable=True)
    assert target.read_text() == "old\n"
    assert [p.name for p in tmp_path.iterdir()] == ["status.json"]
