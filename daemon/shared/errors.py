"""The project's one exception tree.

Every error a user can cause or meet derives from `BackhoeError` and carries one line that
names the file, key, message or device at fault. Boundaries translate foreign exceptions
into these with ``raise ... from exc``; the CLI prints the line (a traceback only with
``--debug``) and exits with the error's `exit_status`.
"""

from __future__ import annotations


class BackhoeError(Exception):
    """Root of every error backhoe raises on purpose."""

    exit_status = 1


class ConfigError(BackhoeError):
    """Configuration that cannot be used. `problems` holds one line per error found."""

    exit_status = 2

    def __init__(self, problems: list[str] | str):
        self.problems = [problems] if isinstance(problems, str) else list(problems)
        super().__init__("\n".join(self.problems))


class UsageError(BackhoeError):
    """A command-line argument that cannot be used."""

    exit_status = 2
