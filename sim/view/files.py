"""The view's files: the run directory's trace.json, planned.json and design.json read and
checked (the outputs are written whole, `daemon.shared.files.write_atomic`)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from daemon.shared.errors import BackhoeError


class ViewError(BackhoeError):
    """A run that cannot be drawn: a missing or malformed trace, planned.json or design.json."""


def _read_json(path: Path, what: str) -> dict:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ViewError(f"{path}: cannot read the {what} ({exc.strerror or exc})") from exc
    except ValueError as exc:
        raise ViewError(f"{path}: the {what} is not valid JSON ({exc})") from exc
    if not isinstance(data, dict):
        raise ViewError(f"{path}: the {what} must be a JSON object")
    return data


def _points(value, where: str, k: int | None = None) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        a = None
    if a is None or a.ndim != 2 or a.shape[1] != 3 or (k is not None and a.shape[0] != k) or not np.all(np.isfinite(a)):
        n = f"{k} " if k is not None else ""
        raise ViewError(f"{where}: expected a list of {n}[X, Y, H] points (numbers, m)")
    return a


def _versioned_list(path: Path, what: str, key: str) -> tuple[dict, list]:
    """A v 1 JSON file of the view's inputs and its list under `key`, checked."""
    data = _read_json(path, what)
    if data.get("v") != 1:
        raise ViewError(f"{path}: unknown version {data.get('v')!r} (this view reads v 1)")
    items = data.get(key)
    if not isinstance(items, list):
        raise ViewError(f"{path}: '{key}' must be a list")
    return data, items


def load_planned(path: Path | str) -> dict:
    """planned.json, checked: {"v": 1, ["clock": "monotonic" | "sim",] "passes": [{"t_s", "kind",
    "points"}]}."""
    path = Path(path)
    data, passes = _versioned_list(path, "planned trajectory", "passes")
    clock = data.get("clock")
    if clock not in (None, "monotonic", "sim"):
        raise ViewError(f"{path}: 'clock' must be \"monotonic\" or \"sim\", got {clock!r}")
    out = []
    for k, p in enumerate(passes):
        where = f"{path}: passes[{k}]"
        if not isinstance(p, dict):
            raise ViewError(f"{where}: must be an object with t_s, kind and points")
        t = p.get("t_s")
        if not isinstance(t, (int, float)) or isinstance(t, bool) or not math.isfinite(t):
            raise ViewError(f"{where}.t_s: expected a number of seconds, got {t!r}")
        pts = _points(p.get("points"), f"{where}.points")
        if len(pts) < 2:
            raise ViewError(f"{where}.points: a trajectory needs at least 2 points")
        out.append({"t_s": float(t), "kind": str(p.get("kind", "")), "points": pts})
    out.sort(key=lambda p: p["t_s"])
    return {"clock": clock, "passes": out}


def load_design(path: Path | str) -> np.ndarray:
    """design.json, checked: {"v": 1, "triangles": [[[X, Y, H] x 3], ...]} -> (m, 3, 3) site."""
    path = Path(path)
    _, tris = _versioned_list(path, "design surface", "triangles")
    out = np.zeros((len(tris), 3, 3))
    for k, tri in enumerate(tris):
        out[k] = _points(tri, f"{path}: triangles[{k}]", 3)
    return out


def load_trace(path: Path | str) -> dict:
    path = Path(path)
    if not path.is_file():
        raise ViewError(f"{path}: no recorded trace (`backhoe sim --lockstep --out DIR` or `backhoe sim --trace DIR` write one)")
    trace = _read_json(path, "trace")
    for key in ("t_s", "joints", "tip", "machine"):
        if key not in trace:
            raise ViewError(f"{path}: not a run trace (no '{key}')")
    return trace
