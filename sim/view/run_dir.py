"""A run directory's view: replay.html and snapshot.png drawn from its trace.json and, when
present, planned.json and design.json, and the trace and run.json written beside them."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Callable

from daemon.shared.files import write_text_atomic
from sim.view.files import ViewError, load_design, load_planned, load_trace
from sim.view.replay import replay_html
from sim.view.scene import build_scene
from sim.view.snapshot import snapshot_png


def write_run(run_dir: Path | str, summary: dict, trace: dict, progress: Callable[[float], None] | None = None) -> dict[str, Path]:
    """run.json, trace.json, snapshot.png and replay.html into `run_dir`."""
    out = Path(run_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out / "run.json", json.dumps(summary, indent=2, sort_keys=True) + "\n")
    return write_replay(out, trace, progress=progress)


def write_replay(run_dir: Path | str, trace: dict, progress: Callable[[float], None] | None = None,
                 t_s: float | None = None) -> dict[str, Path]:
    """trace.json, then replay.html and snapshot.png, into `run_dir` (the run's planned.json and
    design.json drawn when present)."""
    out = Path(run_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out / "trace.json", json.dumps(trace, separators=(",", ":")))
    paths = {"trace": out / "trace.json"}
    paths.update(render_run(out, trace, t_s=t_s, progress=progress))
    return paths


def render_run(run_dir: Path | str, trace: dict | None = None, t_s: float | None = None,
               progress: Callable[[float], None] | None = None) -> dict[str, Path]:
    """(Re)draw replay.html and snapshot.png of a run directory from its trace.json and, when
    present, planned.json and design.json. `progress(fraction)` is told how far it is."""
    out = Path(run_dir)
    if not out.is_dir():
        raise ViewError(f"{out}: no such run directory")
    if trace is None:
        trace = load_trace(out / "trace.json")
    planned = load_planned(out / "planned.json") if (out / "planned.json").is_file() else None
    design = load_design(out / "design.json") if (out / "design.json").is_file() else None
    scene = build_scene(trace, planned, design, progress=progress)
    html = replay_html(scene, out / "replay.html", t_start=t_s)
    if progress is not None:
        progress(0.55)
    png = snapshot_png(scene, out / "snapshot.png", t_s=t_s, progress=progress)
    if progress is not None:
        progress(1.0)
    return {"html": html, "png": png}
