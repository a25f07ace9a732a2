"""The plan's clock and stall detection.

The cycle reads its plan at its own clock, which runs at real time while every joint and the
bucket tip follow their references; it slows linearly from `cycle.slow_error_rad` (or
`slow_error_m` of the tip from the plan's tip) and stops at `cycle.stop_error_rad`
(`stop_error_m`), so a pass through hard soil takes longer (the slowdown of seed 3.4(2), 3.6)
instead of tripping the supervisor's tracking-error fault. `PlanClock` works out that speed
(`speed`), keeps its account per moving phase (`run`, `report`) and of the pass under way in
the excavate phase (`pass_speed`: the automatic depth's signal, `daemon.cycle.depth`), and says when a pass has
stalled: a clock creeping below `STALL_SPEED` of real time, or a swing standing still short of
its target, for `cycle.stall_s` (`watch`). Pure: no clock, no bus; times come
in as arguments.
"""

from __future__ import annotations

import math

from daemon.shared.geometry import kinematics as kin

# The plan's clock slower than this share of real time counts toward a stall (and so does a
# swing standing still short of its target: `daemon.cycle.swing.SwingMotion.stuck`).
STALL_SPEED = 0.05
# The plan's clock in free air with an empty bucket (the segments below) waits for a joint
# behind its reference, not for one ahead of it in the way the reference is going. In the pass
# every error counts, and on the way to the truck too: a loaded bucket whose joints are off in
# opposite senses tilts and spills (tried: 0.4 m3 more spilled on the way over a job).
FREE_AIR_SEGMENTS = ("approach", "dumping", "to_standby")
# A reference slower than this is going nowhere: its whole error counts (rad/s) ...
MOVING_RATE_RAD_S = 1e-3
# ... and so does the tip's, where the plan's tip moves slower than this (m/s); its direction
# of travel is found over this step of the plan's joint rates.
MOVING_TIP_M_S = 1e-3
DIRECTION_STEP_S = 0.01
TWO_PI = 2 * math.pi


class PlanClock:
    """The plan clock's speed, its account per moving phase, and the pass's stall watch."""

    def __init__(self, cfg, geometry):
        """`cfg`: the machine file's ``[cycle]`` table; `geometry`: the machine's (the tip
        the plan's joints put the bucket at)."""
        self.cfg = cfg
        self.geometry = geometry
        self.speed_now = 1.0  # the clock's speed in the last tick (1: real time)
        self.slowed_s = 0.0  # time the plan's clock ran slower than real time, summed
        # per moving phase: seconds, the plan's clock's seconds in them, and the seconds each
        # cause (a joint's error, or the tip's) held the clock below real time
        self.account: dict[str, dict] = {}
        # the pass under way in the excavate phase: seconds, and the plan's clock's seconds in them
        self.pass_s = self.pass_clock_s = 0.0
        self.stopped_s = 0.0  # how long the clock has stood still in this pass
        self.stalled = False  # the pass has stalled (told once per pass)
        self.stalls = 0

    def speed(self, measured: dict[str, float], tip, refs: dict[str, tuple[float, float]], ways: dict[str, float],
              segment: str | None) -> tuple[float, str]:
        """1 while every joint and the tip follow the references; down to 0 as the worst of
        them falls behind (joint angle errors, and the tip's distance from the plan's tip,
        which weighs the boom's error by the reach), and what set it: the joint with the largest
        error, or "tip". `measured`: the joints' angles; `tip`: the estimated tip (body frame,
        or None); `refs`: the references of the last tick, angle and rate per joint; `ways`:
        the way each reference is going (rad/s); `segment`: the plan's segment at its clock
        (None without a plan).

        In free air with an empty bucket (`FREE_AIR_SEGMENTS`) only falling behind counts, not
        running ahead: a joint past its reference in the way the reference is going (it
        overshot a reference the clock had slowed) is met by the reference if the clock goes
        on; waiting for it held the front still, the PID pulling back against the reference's
        rate, and the clock ran stop-and-go. There the tip's error is its lag along the plan's
        direction of travel and its distance across it. Elsewhere every error counts,
        whichever its sign."""
        if not refs:
            return 1.0, ""
        free = segment is not None and segment in FREE_AIR_SEGMENTS
        ways = ways if free else {}
        way_of = ways.get
        err, cause = 0.0, ""
        for name, (angle, _) in refs.items():
            e = math.remainder(angle - measured[name], TWO_PI)
            way = way_of(name, 0.0)
            if abs(way) < MOVING_RATE_RAD_S:
                e = abs(e)
            else:
                e = e if way > 0.0 else -e  # > 0: the reference ahead of the joint in its way (it lags)
                e = e if e > 0.0 else 0.0  # max(0.0, e), NaN to 0 as max() takes it
            if e > err:
                err, cause = e, name
        cfg = self.cfg
        speed = (cfg.stop_error_rad - err) / (cfg.stop_error_rad - cfg.slow_error_rad)
        if tip is not None and "boom" in refs and "arm" in refs and "bucket" in refs:
            q = (refs["boom"][0], refs["arm"][0], refs["bucket"][0])  # the front, foot to tip (kin.FRONT_JOINTS)
            want = kin.forward(*q, self.geometry)
            ex, ez = tip.x_m - want.x_m, tip.z_m - want.z_m
            tip_err = math.hypot(ex, ez)
            if free:
                h = DIRECTION_STEP_S
                ahead = kin.forward(q[0] + h * way_of("boom", 0.0), q[1] + h * way_of("arm", 0.0), q[2] + h * way_of("bucket", 0.0),
                                    self.geometry)
                dx, dz = ahead.x_m - want.x_m, ahead.z_m - want.z_m
                norm = math.hypot(dx, dz)
                if norm > MOVING_TIP_M_S * h:
                    along = (ex * dx + ez * dz) / norm  # > 0: ahead of the plan's tip
                    across = (ex * dz - ez * dx) / norm
                    tip_err = math.hypot(max(0.0, -along), across)
            by_tip = (cfg.stop_error_m - tip_err) / (cfg.stop_error_m - cfg.slow_error_m)
            if by_tip < speed:
                speed, cause = by_tip, "tip"
        return min(1.0, max(0.0, speed)), cause

    def run(self, dt: float, speed: float, cause: str, phase: str | None) -> None:
        """The clock ran `dt` seconds at `speed` (held below real time by `cause`), in the
        moving phase `phase` under a plan (None: not counted per phase)."""
        self.speed_now = speed
        if speed < 0.999:
            self.slowed_s += dt
        if phase is not None:
            acct = self.account.setdefault(phase, {"s": 0.0, "clock_s": 0.0, "slowed_by_s": {}})
            acct["s"] += dt
            acct["clock_s"] += dt * speed
            if speed < 0.999:
                acct["slowed_by_s"][cause] = acct["slowed_by_s"].get(cause, 0.0) + dt
        if phase == "excavate":
            self.pass_s += dt
            self.pass_clock_s += dt * speed

    def pass_begins(self) -> None:
        """A pass enters the excavate phase: its own account of the clock begins."""
        self.pass_s = self.pass_clock_s = 0.0

    def pass_speed(self) -> float | None:
        """The plan clock's mean speed over the pass's excavate phase so far (1: real time;
        None before it has run)."""
        return self.pass_clock_s / self.pass_s if self.pass_s > 0 else None

    def watch(self, dt: float, held: bool) -> bool:
        """The stall watch for one tick: `held`, the clock standing (or creeping) or the swing
        stuck while a plan moves the machine. True once, when the pass has stood for
        `cycle.stall_s`: it has stalled (until `clear`)."""
        # a clock creeping at a few per cent is as stalled as one standing still
        self.stopped_s = self.stopped_s + dt if held else 0.0
        if self.stopped_s >= self.cfg.stall_s and not self.stalled:
            self.stalled = True
            self.stalls += 1
            return True
        return False

    def clear(self) -> None:
        """A new plan, or a pass that goes on another way: no stall under way."""
        self.stalled, self.stopped_s = False, 0.0

    def report(self) -> dict[str, dict]:
        """Per moving phase: the seconds spent in it, the plan clock's mean speed there (1:
        real time), and the seconds each cause held the clock below real time (`tip`: the
        bucket tip off the plan's tip by more than slow_error_m; a joint's name: its angle
        off its reference by more than slow_error_rad, the larger of the two counting)."""
        return {phase: {"s": a["s"], "mean_speed": a["clock_s"] / a["s"] if a["s"] > 0 else 1.0,
                        "slowed_by_s": dict(sorted(a["slowed_by_s"].items(), key=lambda kv: -kv[1]))}
                for phase, a in self.account.items()}
