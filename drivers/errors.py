"""Exception tree of the CAN drivers, under the project's `BackhoeError`.

Each error carries one line naming the file, message or bus concerned, and is raised
``from`` the library error it translates.
"""

from __future__ import annotations

from daemon.shared.errors import BackhoeError


class DriverError(BackhoeError):
    """Root of the driver errors."""


class DbcError(DriverError):
    """The DBC file failed to load or lacks a message/signal the codec needs."""


class BusError(DriverError):
    """A CAN bus could not be opened, read or written."""
