"""The ISO 11783-7 heartbeat's sequence numbers: their values and how one follows another.

The controller counts 0, 1, ..., 250 and wraps to 0; it sends 251 first, after start-up, and
0 after it; 254 says the sender has an error and 255 that it shuts down, and after either
the count starts again. 252 and 253 are reserved. The controller sends by these rules
(`daemon.loop`), the codec checks received heartbeats by them (`drivers.codec`) and the
simulated valve node obeys them (`sim.nodes`).
"""

from __future__ import annotations

LAST = 250  # the count runs 0..LAST and wraps
INITIAL = 251
ERROR = 254
SHUTDOWN = 255
RESTARTS = (ERROR, SHUTDOWN)  # after these the count starts again


def is_sequence(sequence: int) -> bool:
    """Whether `sequence` is a value the heartbeat may carry: 0..251, 254 or 255."""
    return 0 <= sequence <= INITIAL or sequence in RESTARTS


def next_sequence(sequence: int) -> int:
    """The sequence number that follows `sequence` (0..251): one more, 0 after 250 and after 251."""
    return 0 if sequence >= LAST else sequence + 1
