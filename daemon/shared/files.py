"""Files written whole: a reader never sees half of one, and a writer stopped half-way leaves
the previous one in place. Used by the service's state directory, the job status file and the
3D view's outputs."""

from __future__ import annotations

import os
import secrets
from pathlib import Path
from typing import Callable


def write_atomic(path: Path | str, write: Callable[[str], None], *, mode: int | None = None,
                 durable: bool = False) -> None:
    """Replace `path` by what `write(tmp)` writes to a temporary file beside it, by a rename.
    The directory is created if needed. `mode`: the new file's permissions (else what
    `write` creates it with, the umask's); `durable`: the file and then the directory are fsynced, so the
    new content survives a power cut once this returns."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = str(path.parent / f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    try:
        if mode is not None:  # nobody reads the content before its mode is set
            os.close(os.open(tmp, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o600))
        write(tmp)
        if mode is not None:
            os.chmod(tmp, mode)
        if durable:
            with open(tmp, "rb") as fh:
                os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    if durable:
        dir_fd = os.open(path.parent, os.O_RDONLY | os.O_DIRECTORY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)


def write_text_atomic(path: Path | str, text: str, *, mode: int | None = None, durable: bool = False) -> None:
    """`write_atomic` of a UTF-8 text."""
    write_atomic(path, lambda tmp: Path(tmp).write_text(text, encoding="utf-8"), mode=mode, durable=durable)
