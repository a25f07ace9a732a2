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
or the exception it raised, raised again). `PlanAsker` is the work cycle's side: at most one
plan asked for at a time, taken in on the tick once it is made, told late when it is not made
within `cycle.plan_late_s`, or dropped when the work stopped; an operator's verb that waits
for it gets `PLANNING` and its reply later. Pure: no clock, no bus, no thread here.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Protocol

from daemon.cycle.job import JobError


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


class _Planning:
    """What an operator verb returns while its plan is being made: the reply goes to its
    `on_reply(result, error)` once the plan is taken in the tick."""

    def __repr__(self) -> str:
        return "PLANNING"


PLANNING = _Planning()
Reply = Callable[[dict | None, "JobError | None"], None]


@dataclass
class Asked:
    """A plan asked for and not yet taken in: the ticket, when it was asked (the tick's
    clock), what to do with it on the tick (`take(ticket)`: the reply dict, PLANNING when it
    asked for the next plan in turn, or JobError), who waits for the reply."""

    kind: str
    ticket: PlanTicket
    t_asked_s: float
    take: Callable[[PlanTicket], Any]
    on_reply: Reply | None = None
    late: bool = False


class PlanAsker:
    """The asking side of planning beside the tick: the plan asked for (one at a time), how
    many were asked for and were late, the longest wait. `event(kind, **data)` is told of a
    late plan made (``plan_made``) and of one dropped (``plan_dropped``); `on_late(asked,
    waited_s)` of a plan that has just become late."""

    def __init__(self, runner: Planner, late_s: float, event: Callable[..., None],
                 on_late: Callable[[Asked, float], None]):
        self.runner = runner
        self.late_s = late_s
        self.event = event
        self.on_late = on_late
        self.asked: Asked | None = None  # a plan being made beside the tick
        self.plans_asked = 0
        self.plans_late = 0  # plans not made within cycle.plan_late_s
        self.wait_max_s = 0.0  # the longest the cycle waited for one (tick clock)

    @property
    def kind(self) -> str | None:
        """What plan is waited for (its kind), or None."""
        return self.asked.kind if self.asked is not None else None

    def ask(self, kind: str, work: Callable[[], Any], take: Callable[[PlanTicket], Any], t_s: float,
            on_reply: Reply | None = None):
        """Have the planner do `work`, asked at `t_s` (the tick's clock); `take(ticket)` on the
        tick once it is done. Made at once (the inline planner): what `take` returns, or its
        JobError raised. Else PLANNING, and the reply goes to `on_reply` when the plan is taken."""
        if self.asked is not None:  # pragma: no cover - the callers refuse or wait first
            raise JobError("BUSY", f"a plan ({self.asked.kind}) is being made")
        self.plans_asked += 1
        ticket = self.runner.submit(kind, work)
        asked = Asked(kind, ticket, t_s, take, on_reply)
        if self.runner.poll(ticket):
            return take(ticket)
        self.asked = asked
        return PLANNING

    def take(self, t_s: float) -> bool:
        """The plan asked for, taken in when it is made (True); False while it is not."""
        asked = self.asked
        waited = t_s - asked.t_asked_s
        self.wait_max_s = max(self.wait_max_s, waited)
        if not self.runner.poll(asked.ticket):
            if waited >= self.late_s and not asked.late:
                asked.late = True
                self.plans_late += 1
                self.on_late(asked, waited)
            return False
        self.asked = None
        try:
            out = asked.take(asked.ticket)
        except JobError as exc:
            if asked.on_reply is not None:
                asked.on_reply(None, exc)
            return True
        if asked.late:
            self.event("plan_made", plan=asked.kind, waited_s=round(waited, 3))
        if out is PLANNING:
            if self.asked is not None and self.asked.on_reply is None:
                self.asked.on_reply = asked.on_reply  # the next plan in turn gives the reply
            return self.asked is None
        if asked.on_reply is not None:
            asked.on_reply(out, None)
        return True

    def drop(self, why: str) -> None:
        """The plan asked for is no longer wanted (the work stopped): its result is dropped
        and whoever waits for a reply is told why."""
        asked, self.asked = self.asked, None
        if asked is None:
            return
        self.runner.cancel(asked.ticket)
        self.event("plan_dropped", plan=asked.kind, reason=why)
        if asked.on_reply is not None:
            asked.on_reply(None, JobError("CANCELLED", f"{asked.kind}: not made, {why}"))

    def refuse_while_planning(self, verb: str) -> None:
        """An operator's `verb` is refused while a plan is being made."""
        if self.asked is not None:
            raise JobError("BUSY", f"{verb}: a plan ({self.asked.kind}) is being made; ask again when it is (status: planning)")
