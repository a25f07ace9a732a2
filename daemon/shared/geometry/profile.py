"""Terrain and design lines in the boom plane: polylines z(x) in the body frame.

A `Polyline` is a function z(x): points with strictly increasing x, linear between them and
level beyond the ends (the line is extended flat, so a short survey still bounds a pass). A
vertical wall is written as two points a little apart in x (e.g. 1 mm).

Text formats (`parse_polyline`), both in the body frame (metres, x forward from the boom foot
pin, z up from it; the ground under the tracks is z = -boom_foot_height_m):

- CSV: one point per line, ``x_m,z_m``; an optional header line ``x_m,z_m``; blank lines and
  lines starting with ``#`` are ignored.
- JSON: ``{"points": [[x_m, z_m], ...]}``, or a bare list of pairs, or
  ``{"x_m": [...], "z_m": [...]}``.

Parsing takes text, not a path: reading the file is the caller's (the CLI's) business.
"""

from __future__ import annotations

import json
import math

import numpy as np

from daemon.shared.errors import BackhoeError

FLAT_HALF_WIDTH_M = 60.0


class ProfileError(BackhoeError):
    """A terrain or design polyline that cannot be used (bad file, x not increasing)."""

    exit_status = 2


class Polyline:
    """z(x) through points with strictly increasing x; flat beyond the ends."""

    __slots__ = ("x_m", "z_m", "name")

    def __init__(self, x_m, z_m, name: str = "line"):
        x = np.asarray(x_m, dtype=float).ravel()
        z = np.asarray(z_m, dtype=float).ravel()
        if x.size != z.size:
            raise ProfileError(f"{name}: {x.size} x values but {z.size} z values")
        if x.size < 2:
            raise ProfileError(f"{name}: needs at least 2 points, got {x.size}")
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(z))):
            raise ProfileError(f"{name}: values must be finite numbers")
        steps = np.diff(x)
        if np.any(steps <= 0):
            i = int(np.flatnonzero(steps <= 0)[0])
            raise ProfileError(
                f"{name}: x must increase strictly (point {i + 2} x={x[i + 1]:g} m follows x={x[i]:g} m); "
                "write a vertical wall as two points a little apart"
            )
        self.x_m = x
        self.z_m = z
        self.name = name

    @classmethod
    def flat(cls, z_m: float, name: str = "flat") -> Polyline:
        return cls([-FLAT_HALF_WIDTH_M, FLAT_HALF_WIDTH_M], [z_m, z_m], name)

    def __repr__(self) -> str:
        return f"Polyline({self.name!r}, {len(self.x_m)} points, x {self.x_m[0]:g}..{self.x_m[-1]:g} m)"

    def z_at(self, x):
        """Height at x (a float for a float, an array for an array)."""
        z = np.interp(x, self.x_m, self.z_m)
        return float(z) if np.ndim(z) == 0 else z

    def slope_at(self, x, side: float = -1.0):
        """dz/dx of the segment containing x; at a vertex, of the segment on `side` (-1: the
        machine side, smaller x). Zero beyond the ends."""
        x = np.asarray(x, dtype=float)
        xs = self.x_m
        slopes = np.concatenate([[0.0], np.diff(self.z_m) / np.diff(xs), [0.0]])
        index = np.searchsorted(xs, x, side="left" if side < 0 else "right")
        s = slopes[index]
        return float(s) if s.ndim == 0 else s

    def mean_slope(self, x, window_m: float):
        """Slope averaged over [x - w/2, x + w/2]: continuous in x, for attitudes that follow a
        line without jumping at its vertices."""
        h = 0.5 * window_m
        return (self.z_at(np.asarray(x) + h) - self.z_at(np.asarray(x) - h)) / window_m

    def shifted(self, dz_m: float, name: str | None = None) -> Polyline:
        return Polyline(self.x_m, self.z_m + dz_m, name or self.name)

    def vertices_between(self, x0: float, x1: float) -> np.ndarray:
        """x of the vertices strictly inside (min, max) of x0, x1."""
        lo, hi = min(x0, x1), max(x0, x1)
        return self.x_m[(self.x_m > lo) & (self.x_m < hi)]

    def to_pairs(self) -> list[list[float]]:
        return [[float(a), float(b)] for a, b in zip(self.x_m, self.z_m)]


def upper_envelope(lines, x_m: np.ndarray) -> np.ndarray:
    """The highest of the lines (None entries skipped) at each x."""
    z = np.full(np.shape(x_m), -np.inf)
    for line in lines:
        if line is not None:
            z = np.maximum(z, line.z_at(x_m))
    return z


def parse_polyline(text: str, source: str = "<text>") -> Polyline:
    """A polyline from CSV or JSON text (see the module docstring); JSON if the first
    non-blank character is ``{`` or ``[``."""
    stripped = text.lstrip()
    if stripped.startswith(("{", "[")):
        return _parse_json(stripped, source)
    return _parse_csv(text, source)


def _parse_json(text: str, source: str) -> Polyline:
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ProfileError(f"{source}: not valid JSON: {exc}") from exc
    if isinstance(data, dict) and "points" in data:
        data = data["points"]
    if isinstance(data, dict):
        if set(data) - {"x_m", "z_m", "name"} or "x_m" not in data or "z_m" not in data:
            raise ProfileError(f"{source}: expected {{\"points\": [[x_m, z_m], ...]}} or {{\"x_m\": [...], \"z_m\": [...]}}")
        xs, zs = data["x_m"], data["z_m"]
    elif isinstance(data, list):
        xs, zs = [], []
        for i, point in enumerate(data):
            if not (isinstance(point, (list, tuple)) and len(point) == 2):
                raise ProfileError(f"{source}: point {i + 1}: expected [x_m, z_m], got {point!r}")
            xs.append(point[0])
            zs.append(point[1])
    else:
        raise ProfileError(f"{source}: expected a list of [x_m, z_m] pairs")
    for i, value in enumerate(list(xs) + list(zs)):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ProfileError(f"{source}: expected finite numbers, got {value!r}")
    return Polyline(xs, zs, source)


def _parse_csv(text: str, source: str) -> Polyline:
    xs: list[float] = []
    zs: list[float] = []
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        fields = [f.strip() for f in line.split(",")]
        if not xs and [f.lower() for f in fields] == ["x_m", "z_m"]:
            continue
        if len(fields) != 2:
            raise ProfileError(f"{source}:{number}: expected x_m,z_m, got {line!r}")
        try:
            x, z = float(fields[0]), float(fields[1])
        except ValueError as exc:
            raise ProfileError(f"{source}:{number}: expected two numbers x_m,z_m, got {line!r}") from exc
        if not (math.isfinite(x) and math.isfinite(z)):
            raise ProfileError(f"{source}:{number}: values must be finite, got {line!r}")
        xs.append(x)
        zs.append(z)
    return Polyline(xs, zs, source)
