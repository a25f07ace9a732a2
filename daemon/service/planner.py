"""The work cycle's planner on a thread of its own, so that the service's tick never waits
for a plan (`daemon.cycle.planner` says what is planned and how the cycle waits).

`ThreadPlanner.submit` puts the work on a queue and returns at once; one worker thread does
the work in order, one piece at a time, and marks the ticket done; the tick polls the ticket.
The work reads the cycle's state as it was when it was asked for (the cycle changes nothing
the work reads while a plan is pending) and writes nothing: the tick takes the result.

The worker runs at the host's normal priority: where the control thread has a real-time
policy (`daemon.service.realtime`), a plan never delays the tick's processor, only its own
result. Python runs one thread at a time, so the service also shortens the interpreter's
switch interval: a plan holds the interpreter at most that long when the tick wants it.
`report()` says how many plans were made, how long they ran (median, longest) and how
long they waited in the queue.
"""

from __future__ import annotations

import logging
import queue
import statistics
import threading
import time
from typing import Any, Callable

from daemon.cycle.planner import PlanTicket

log = logging.getLogger("backhoe.planner")

CLOSE_TIMEOUT_S = 5.0
_STOP = object()


class ThreadPlanner:
    """Plans on a worker thread: `start`, `submit`/`poll`/`cancel` from the tick, `close`."""

    def __init__(self, name: str = "planner", clock: Callable[[], float] = time.perf_counter,
                 on_thread_start: Callable[[], None] | None = None):
        """`on_thread_start`: called first on the worker thread (the service gives it the
        host's normal scheduling there, whatever the thread that started it has)."""
        self.name = name
        self.clock = clock
        self.on_thread_start = on_thread_start
        self._queue: queue.SimpleQueue = queue.SimpleQueue()  # put never blocks: safe in the tick
        self._thread: threading.Thread | None = None
        self.submitted = 0
        self.made = 0
        self.failed = 0  # works that raised (the asker decides what that means)
        self.cancelled = 0
        self._run_s: list[float] = []
        self._queued_s: list[float] = []

    def start(self) -> ThreadPlanner:
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name=self.name, daemon=True)
            self._thread.start()
        return self

    def submit(self, kind: str, work: Callable[[], Any]) -> PlanTicket:
        if self._thread is None:
            self.start()
        ticket = PlanTicket(kind, work)
        self.submitted += 1
        self._queue.put((ticket, self.clock()))
        return ticket

    def poll(self, ticket: PlanTicket) -> bool:
        ticket.polls += 1
        return ticket.done

    def cancel(self, ticket: PlanTicket) -> None:
        ticket.cancelled = True
        self.cancelled += 1

    def _run(self) -> None:
        if self.on_thread_start is not None:
            try:
                self.on_thread_start()
            except Exception as exc:  # a scheduling call refused: plan anyway
                log.warning("planner thread: %s", exc)
        while True:
            item = self._queue.get()
            if item is _STOP:
                return
            ticket, t_put = item
            t0 = self.clock()
            self._queued_s.append(t0 - t_put)
            if not ticket.cancelled:
                ticket.run()
                ticket.run_s = self.clock() - t0
                self._run_s.append(ticket.run_s)
                self.made += 1
                if ticket.error is not None:
                    self.failed += 1
            ticket.done = True  # last: the tick reads the value only after this

    def close(self, timeout_s: float = CLOSE_TIMEOUT_S) -> dict[str, Any]:
        """Stop the worker (a plan under way is finished first); the report."""
        thread, self._thread = self._thread, None
        if thread is not None:
            self._queue.put(_STOP)
            thread.join(timeout_s)
            if thread.is_alive():
                log.warning("planner: a plan still running after %.0f s; left behind", timeout_s)
        return self.report()

    def report(self) -> dict[str, Any]:
        run, queued = list(self._run_s), list(self._queued_s)

        def ms(values: list[float], fn) -> float | None:
            return round(1e3 * fn(values), 3) if values else None

        return {"submitted": self.submitted, "made": self.made, "failed": self.failed, "cancelled": self.cancelled,
                "run_median_ms": ms(run, statistics.median), "run_max_ms": ms(run, max),
                "queued_max_ms": ms(queued, max)}
