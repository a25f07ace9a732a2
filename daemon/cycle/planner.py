"""Planning beside the tick: the work cycle asks for a plan and goes on ticking until it is made.

A pass plan takes milliseconds (1.6-4.1 ms for one on the demo job, several of them for a
search along the design), the whole 10 ms tick's budget and more. The work cycle therefore
never plans inside its `step`: it hands the work (a function of what it knew when it asked)
to a planner, holds the joints where its references stand and waits in its phase, and takes
the result in the first tick after it is there. Two planners do the work:

- `InlinePlanner` (here): the work runs when it is asked for, in the caller's thread, and its
  result is seen `latency_polls` polls later (0: at once, in the same tick). Deterministic:
  the lockstep runs, whose results must not depend on when a thread gets the processor, and
  the tests, which set a latency to see the cycle wait for a plan.
- `daemon.service.planner.ThreadPlanner`: a thread of its own does the work, so that the
  service's tick never waits for it.

A `PlanTicket` is the handle on one piece of work: `done`, then `result()` (the work's value,
or the exception it raised, raised again). Pure: no clock, no bus, no thread here.
"""

from __future__ import annotations

from typing import Any, Callable, Protocol


class PlanTicket:
    """One piece of planning work and, once `done`, its value or the exception it raised."""

    __slots__ = ("kind", "work", "done", "value", "error", "cancelled", "polls", "run_s")

    def __init__(self, kind: str, work: Callable[[], Any]):
        self.kind = kind  # what is planned: select_pattern, next_pass, loading, ...
        self.work = work
        self.done = False
        self.value: Any = None
        self.error: BaseException | None = None
        self.cancelled = False  # the asker no longer wants it (its result is dropped)
        self.polls = 0
        self.run_s: float | None = None  # how long the work ran (the threaded planner's clock)

    def run(self) -> None:
        """Do the work now, keeping its value or its exception (whatever it is: the asker
        decides what an error means)."""
        try:
            self.value = self.work()
        except Exception as exc:  # noqa: BLE001 - handed to the asker, raised again by result()
            self.error = exc
        self.work = None  # nothing of the asker's state is kept once the work is done

    def result(self) -> Any:
        if not self.done:
            raise RuntimeError(f"plan {self.kind!r} is not made yet")
        if self.error is not None:
            raise self.error
        return self.value


class Planner(Protocol):
    def submit(self, kind: str, work: Callable[[], Any]) -> PlanTicket: ...

    def poll(self, ticket: PlanTicket) -> bool: ...

    def cancel(self, ticket: PlanTicket) -> None: ...


class InlinePlanner:
    """The work runs at once, in the caller's thread; its result is seen after
    `latency_polls` polls (0: at once). The same work in the same order gives the same
    results whatever the host does."""

    def __init__(self, latency_polls: int = 0):
        if latency_polls < 0:
            raise ValueError(f"latency_polls must be >= 0, got {latency_polls}")
        self.latency_polls = latency_polls
        self.submitted = 0

    def submit(self, kind: str, work: Callable[[], Any]) -> PlanTicket:
        ticket = PlanTicket(kind, work)
        ticket.run()
        ticket.done = self.latency_polls == 0
        self.submitted += 1
        return ticket

    def poll(self, ticket: PlanTicket) -> bool:
        if not ticket.done:
            ticket.polls += 1
            ticket.done = ticket.polls >= self.latency_polls
        return ticket.done

    def cancel(self, ticket: PlanTicket) -> None:
        ticket.cancelled = True
