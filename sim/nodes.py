"""The simulated valve block: an ISO 11783-7 auxiliary valve node for valves 1-4.

It obeys Auxiliary Valve Command frames as a standard valve does, by the 0.4 % flow of
byte 0 alone (the codec reads no other flow), and goes to its fail-safe mode (Block) by itself
when a valve's commands stop for `command_timeout_periods` periods or the controller's
heartbeat stops for `heartbeat_timeout_s`, and at once when it loses its address (`lose_address`); a heartbeat whose sequence number does not advance
counts as no heartbeat, and so do the "sender error" and "shutdown" values. Until both a
command and a heartbeat have been heard it stays Blocked. It reports each valve's estimated
flow, the state its spool is actually in (Extend or Retract while a flow goes out, whatever
was commanded; Block or Float only with none) and its limit status.

Pure: frames come in already decoded with their receive time; nothing reads a clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from drivers import heartbeat
from drivers.readings import FailSafeMode, LimitStatus, ValveState

# The members the node compares with on every command and status, looked up once (an enum
# member's lookup through its class costs more than the rest of the comparison).
_BLOCK, _EXTEND, _RETRACT, _FLOAT = ValveState.BLOCK, ValveState.EXTEND, ValveState.RETRACT, ValveState.FLOAT
_ACTED_ON = (_BLOCK, _EXTEND, _RETRACT, _FLOAT)
_LIMITED_HIGH, _LIMITED_LOW, _NOT_LIMITED = LimitStatus.LIMITED_HIGH, LimitStatus.LIMITED_LOW, LimitStatus.NOT_LIMITED
# How far before a timeout `ValveNode.update` compares the ages again (s): far above the
# rounding of the times, far below the physics step.
SETTLED_MARGIN_S = 1e-6


@dataclass(slots=True)
class ValveChannel:
    valve: int
    command: float = 0.0  # -1..1 as last commanded
    t_command_s: float | None = None
    state: ValveState = ValveState.BLOCK
    fail_safe: FailSafeMode = FailSafeMode.BLOCK
    forced_block: bool = True  # in fail-safe Block


class ValveNode:
    def __init__(
        self,
        valves: list[int],
        period_s: float,
        command_timeout_periods: int,
        heartbeat_timeout_s: float,
        flow_step_pct: float,
    ):
        """`flow_step_pct`: the step of the estimated-flow message's flows (the codec's
        `valve_flow_step_pct`); a spool whose flow would be sent as none is reported closed."""
        self.channels = {v: ValveChannel(v) for v in valves}
        self.closed_below_pct = flow_step_pct / 2.0
        self.command_timeout_s = period_s * command_timeout_periods
        self.heartbeat_timeout_s = heartbeat_timeout_s
        self.t_heartbeat_s: float | None = None
        self.heartbeat_sequence: int | None = None
        self.fail_safe_events = 0  # transitions into fail-safe Block after having been live
        # `update` changes nothing before this time (a timeout is further off than a margin):
        # the physics step calls it 1,000 times a second, and the timeouts fall a few times a run
        self._settled_until_s = -math.inf

    def on_heartbeat(self, sequence: int, t_s: float) -> None:
        self._settled_until_s = -math.inf
        if sequence in heartbeat.RESTARTS:
            self.t_heartbeat_s = None
        elif sequence == heartbeat.INITIAL or self.heartbeat_sequence is None or sequence != self.heartbeat_sequence:
            self.t_heartbeat_s = t_s
        self.heartbeat_sequence = sequence

    def on_command(self, valve: int, flow_pct: float, state: ValveState, fail_safe: FailSafeMode, t_s: float) -> None:
        channel = self.channels.get(valve)
        if channel is None:
            return
        self._settled_until_s = -math.inf
        share = max(0.0, min(flow_pct, 100.0)) / 100.0
        if state == _EXTEND:
            channel.command = share
        elif state == _RETRACT:
            channel.command = -share
        else:  # Block, Float (no load-driven motion in this plant) and error/not-available
            channel.command = 0.0
        channel.state = state if state in _ACTED_ON else _BLOCK
        channel.fail_safe = fail_safe
        channel.t_command_s = t_s

    def lose_address(self) -> None:
        """The node lost its address (Cannot Claim): every valve to its fail-safe Block at once,
        and held there, since the commands it hears are no longer addressed to it."""
        self._settled_until_s = -math.inf
        for channel in self.channels.values():
            channel.t_command_s = None
            channel.command = 0.0

    @property
    def settled_until_s(self) -> float:
        """Before this time `update` changes nothing, until a frame or a lost address comes."""
        return self._settled_until_s

    def update(self, t_s: float) -> bool:
        """Apply the timeouts at time `t_s`; False when no output can have changed since the
        last call (nothing came and no timeout fell)."""
        if t_s < self._settled_until_s:
            return False
        heartbeat_ok = self.t_heartbeat_s is not None and t_s - self.t_heartbeat_s <= self.heartbeat_timeout_s
        timeout_s = self.command_timeout_s
        # the first timeout ahead (a command's or the heartbeat's), if any may come
        settled = self.t_heartbeat_s + self.heartbeat_timeout_s if heartbeat_ok else math.inf
        for channel in self.channels.values():
            # runs every physics step: the command's age is looked at only with a live heartbeat
            blocked = not (heartbeat_ok and channel.t_command_s is not None and t_s - channel.t_command_s <= timeout_s)
            if blocked and not channel.forced_block:
                self.fail_safe_events += 1
            channel.forced_block = blocked
            if not blocked:
                settled = min(settled, channel.t_command_s + timeout_s)
        # until then nothing changes without a frame (each one ends this); within the margin
        # the ages are compared as above, so that the result is the same at every step
        self._settled_until_s = settled - SETTLED_MARGIN_S
        return True

    def output(self, valve: int) -> float:
        """The signed flow command (-1..1) the spool of `valve` is driven to now."""
        channel = self.channels[valve]
        return 0.0 if channel.forced_block else channel.command

    def status(self, valve: int, spool: float, end_stop: int) -> tuple[float, float, ValveState, FailSafeMode, LimitStatus]:
        """(extend %, retract %, state, fail-safe mode, limit) for the estimated-flow message;
        the flows are signed, out of the port positive.

        The state is the spool's, not the command's: after a Block (commanded, or the fail-safe)
        the spool goes on opening for the transport delay and then closes over its lag, and
        while a flow is sent it is Extend or Retract by the side the flow goes out. A spool
        nearer its centre than half the message's flow step is sent as closed (no flow) and
        reported Block, or Float when Float is commanded and in force.
        """
        channel = self.channels[valve]
        # ISO 11783-7 signs each port's flow: out of the port positive, returning through it
        # negative, so the two ports report the same flow with opposite signs
        extend = spool * 100.0
        if extend >= self.closed_below_pct:
            state = _EXTEND
        elif extend <= -self.closed_below_pct:
            state = _RETRACT
        else:
            extend = 0.0
            state = _FLOAT if channel.state == _FLOAT and not channel.forced_block else _BLOCK
        retract = -extend
        if end_stop > 0:
            limit = _LIMITED_HIGH
        elif end_stop < 0:
            limit = _LIMITED_LOW
        else:
            limit = _NOT_LIMITED
        return extend, retract, state, channel.fail_safe, limit
