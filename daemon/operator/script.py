"""A scripted operator: joint-space moves, one after the other.

A move file (TOML) holds ``[[move]]`` tables with any of ``boom_rad``, ``arm_rad``,
``bucket_rad``, ``swing_rad`` (joints not named hold), ``hold_s`` (time to hold once
reached), ``timeout_s`` (time allowed to reach it) and ``tolerance_rad``. The script enables
the machine, sends each move's setpoints, waits until every named joint is within tolerance,
holds, and goes on; when a move times out or the machine faults, the script fails and
disables the machine. Setpoints outside the machine's joint ranges are refused at load time.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

from daemon.shared.errors import ConfigError
from daemon.loop import Commands, TickResult
from daemon.safety.lifecycle import Lifecycle
from daemon.shared.settings import JOINT_NAMES, Settings
from daemon.shared.settings_schema import load_schema, parse_toml, read_toml, setting


@dataclass(frozen=True, kw_only=True)
class Move:
    boom_rad: float | None = None
    arm_rad: float | None = None
    bucket_rad: float | None = None
    swing_rad: float | None = None
    hold_s: float = 1.0
    timeout_s: float = 30.0
    tolerance_rad: float = 0.01

    def setpoints(self) -> dict[str, float]:
        return {name: v for name in JOINT_NAMES if (v := getattr(self, f"{name}_rad")) is not None}


@dataclass(frozen=True, kw_only=True)
class _MoveSchema:
    boom_rad: float = setting(math.nan, unit="rad")
    arm_rad: float = setting(math.nan, unit="rad")
    bucket_rad: float = setting(math.nan, unit="rad")
    swing_rad: float = setting(math.nan, unit="rad")
    hold_s: float = setting(1.0, unit="s", doc="hold once reached", ge=0.0, le=3600.0)
    timeout_s: float = setting(30.0, unit="s", doc="time allowed to reach the setpoints", gt=0.0, le=3600.0)
    tolerance_rad: float = setting(0.01, unit="rad", doc="reached when every named joint is this close", gt=0.0, le=0.5)


def check_moves(moves: list[Move], settings: Settings, source: str) -> list[Move]:
    problems = []
    for i, move in enumerate(moves, start=1):
        if not move.setpoints():
            problems.append(f"{source}: move {i}: names no joint (boom_rad, arm_rad, bucket_rad, swing_rad)")
        for name, value in move.setpoints().items():
            joint = getattr(settings.joints, name)
            if not joint.min_rad <= value <= joint.max_rad:
                problems.append(
                    f"{source}: move {i}: {name}_rad = {value} is outside [{joint.min_rad}, {joint.max_rad}] rad"
                )
    if problems:
        raise ConfigError(problems)
    return moves


def moves_from_data(data: dict, source: str, settings: Settings) -> list[Move]:
    unknown = set(data) - {"move"}
    if unknown:
        raise ConfigError(f"{source}: unknown key {sorted(unknown)[0]} (a move file holds [[move]] tables)")
    tables = data.get("move", [])
    if not isinstance(tables, list) or not tables:
        raise ConfigError(f"{source}: no [[move]] tables")
    moves = []
    problems: list[str] = []
    for i, table in enumerate(tables, start=1):
        try:
            raw = load_schema(_MoveSchema, table, f"{source}: move {i}")
        except ConfigError as exc:
            problems.extend(exc.problems)
            continue
        values = {f.name: getattr(raw, f.name) for f in dataclasses.fields(raw)}
        for name in JOINT_NAMES:
            if math.isnan(values[f"{name}_rad"]):
                values[f"{name}_rad"] = None
        moves.append(Move(**values))
    if problems:
        raise ConfigError(problems)
    return check_moves(moves, settings, source)


def load_moves(path: Path | str, settings: Settings) -> list[Move]:
    return moves_from_data(read_toml(path), str(path), settings)


def load_moves_string(text: str, settings: Settings, source: str = "<string>") -> list[Move]:
    return moves_from_data(parse_toml(text, source), source, settings)


def parse_setpoint(text: str, settings: Settings, hold_s: float = 1.0) -> Move:
    """``"boom=0.3,arm=-1.2"`` -> a move (angles in radians)."""
    values: dict[str, float] = {}
    for part in text.split(","):
        name, sep, raw = part.partition("=")
        name = name.strip().removesuffix("_rad")
        if not sep or name not in JOINT_NAMES:
            raise ConfigError(f"--setpoint {text!r}: expected JOINT=RAD[,JOINT=RAD...] with JOINT in {', '.join(JOINT_NAMES)}")
        try:
            values[f"{name}_rad"] = float(raw)
        except ValueError as exc:
            raise ConfigError(f"--setpoint {text!r}: {raw!r} is not a number of radians") from exc
        if not math.isfinite(values[f"{name}_rad"]):
            raise ConfigError(f"--setpoint {text!r}: {name} must be finite")
    return check_moves([Move(**values, hold_s=hold_s)], settings, "--setpoint")[0]


@dataclass
class ScriptProgress:
    index: int = 0  # move being executed (0-based)
    state: str = "waiting"  # waiting | moving | holding | done | failed
    t_move_start_s: float | None = None
    t_reached_s: float | None = None
    reached_s: list[float] = field(default_factory=list)  # time each move took to reach
    reason: str = ""


class ScriptedOperator:
    """Feeds `Commands` to the controller tick by tick, following the moves."""

    def __init__(self, moves: list[Move], keep_holding: bool = True):
        self.moves = moves
        self.keep_holding = keep_holding  # after the last move: hold the pose (else disable)
        self.progress = ScriptProgress()

    @property
    def finished(self) -> bool:
        return self.progress.state in ("done", "failed")

    def commands(self, result: TickResult | None, t_s: float) -> Commands:
        p = self.progress
        if p.state == "failed":
            return Commands()
        if p.state == "done":
            final = self.moves[-1].setpoints() if self.moves else {}
            return Commands(enable=self.keep_holding, setpoints=final if self.keep_holding else {})
        if result is not None and result.lifecycle.latched and p.state != "waiting":
            p.state, p.reason = "failed", f"machine went to {result.lifecycle.value}: {result.alarm or ''}".strip()
            return Commands()
        move = self.moves[p.index]
        if p.state == "waiting":
            if result is None or result.lifecycle not in (Lifecycle.READY, Lifecycle.ACTIVE):
                # Enable once every sensor is fresh; the tick goes INACTIVE -> READY.
                return Commands(enable=result is not None and not result.faults)
            p.state, p.t_move_start_s = "moving", t_s
        if p.state == "moving":
            if all(abs(result.measured_rad.get(n, math.inf) - v) <= move.tolerance_rad for n, v in move.setpoints().items()):
                p.state, p.t_reached_s = "holding", t_s
                p.reached_s.append(t_s - (p.t_move_start_s or t_s))
            elif t_s - (p.t_move_start_s or t_s) > move.timeout_s:
                p.state = "failed"
                p.reason = f"move {p.index + 1} not reached within {move.timeout_s:g} s"
                return Commands()
        if p.state == "holding" and t_s - (p.t_reached_s or t_s) >= move.hold_s:
            if p.index + 1 < len(self.moves):
                p.index += 1
                p.state, p.t_move_start_s, p.t_reached_s = "moving", t_s, None
                move = self.moves[p.index]
            else:
                p.state = "done"
        return Commands(enable=True, setpoints=move.setpoints())
