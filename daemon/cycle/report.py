"""The work cycle's account of a job, from what the controller knows (no simulator truth).

- `cycle_report`: status, cycles and their times, volumes, tracking, stalls, the phases'
  median times, the plan clock and the events: the `job` of the service's run report
  (`daemon.service.field.ServiceReport`) and the base of the lockstep job's summary
  (`daemon.lockstep.job_summary`).
- `write_view_inputs`: the passes the cycle planned and the design around them, the files the
  3D view (`backhoe view`) reads beside a run's trace.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from daemon.cycle.phases import MOVING_PHASES
from daemon.shared.files import write_text_atomic


def cycle_report(cycle: Any) -> dict:
    """The work cycle's own account of a job (what the controller knows, no simulator truth)."""
    durations = [c.duration_s for c in cycle.cycles]
    return {
        "status": cycle.status(),
        "cycles": [c.to_dict() for c in cycle.cycles],
        "mean_cycle_s": float(np.mean(durations)) if durations else None,
        "best_cycle_s": float(np.min(durations)) if durations else None,
        "volume_m3": float(sum(c.cut_m3 for c in cycle.cycles)),
        "remaining_m3": cycle.remaining_m3,
        "as_built_grade": cycle.site.grade(),
        "tracking": cycle.tracking.to_dict(),
        "stalls": cycle.stalls,
        "phase_median_s": phase_medians(cycle.events),
        "clock": cycle.clock_report(),
        "events": [e for e in cycle.events if e["event"] != "phase"],
    }


def phase_medians(events: list[dict]) -> dict[str, float]:
    """Median time spent in each moving phase of the work cycle (s), from its phase events:
    where a cycle's time goes (travel, excavate, swing_to_truck, to_unload, unload)."""
    phases = [e for e in events if e["event"] == "phase"]
    spans: dict[str, list[float]] = {}
    for a, b in zip(phases, phases[1:]):
        spans.setdefault(a["phase"], []).append(b["t_s"] - a["t_s"])
    return {p.value: float(np.median(spans[p.value])) for p in MOVING_PHASES if p.value in spans}


def write_view_inputs(cycle: Any, directory: Path | str, clock: str = "monotonic", margin_m: float = 6.0) -> list[Path]:
    """For the 3D view (`backhoe view`): `planned.json`, the passes the work cycle planned in
    the site frame, and `design.json`, the design's triangles within `margin_m` of them (or
    of the region). Both versioned (`"v": 1`); `clock` says what the passes' times count:
    "monotonic" (the service: the host's monotonic clock) or "sim" (lockstep: simulated
    seconds). Returns the files written."""
    if clock not in ("monotonic", "sim"):
        raise ValueError(f"clock {clock!r}: 'monotonic' or 'sim'")
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    passes = [{"t_s": p["t_s"], "kind": p["kind"], "cycle": p["cycle"], "points": p["points"]} for p in cycle.planned]
    planned = out / "planned.json"
    write_text_atomic(planned, json.dumps({"v": 1, "clock": clock, "passes": passes}) + "\n")
    written = [planned]
    design = getattr(cycle.site, "design", None)
    if design is not None:
        pts = [np.asarray(p["points"])[:, :2] for p in passes]
        if cycle.site.region is not None:
            pts.append(cycle.site.region.polygon())
        tri = design.triangles
        if pts:
            xy = np.concatenate(pts)
            lo, hi = xy.min(axis=0) - margin_m, xy.max(axis=0) + margin_m
            ids = design.triangles_near(lo[0], hi[0], lo[1], hi[1])
            tri = tri[ids]
        corners = design.points_xyh[tri]
        path = out / "design.json"
        write_text_atomic(path, json.dumps({"v": 1, "name": design.name, "triangles": np.round(corners, 3).tolist()}) + "\n")
        written.append(path)
    return written
