"""The replay: one self-contained HTML file that works offline, the run inline as JSON
(`html_data`), drawn on a canvas by the page's own JavaScript.

The page is made of the package data in `sim/view/assets/`: `replay.html` (the page, with
`__STYLE__`, `__PAGE__`, `__DATA__`, `__LIB__` and `__START_T__` to fill in), `replay.css`,
`replay_lib.js` (pure, no DOM: it poses the model exactly as `sim.view.machine.pose_frames`
and `machine_faces`, `sim.view.scene.truck_model`/`load_faces` and `terrain_faces` do, so
that tests can run it outside a browser) and `replay_page.js` (the canvas, the time slider,
play/pause and speed, drag to turn, shift-drag to pan, wheel to zoom; it draws the first
frame at `__START_T__`)."""

from __future__ import annotations

import json
import math
from importlib import resources
from pathlib import Path

import numpy as np

from daemon.shared.files import write_text_atomic
from sim.view.machine import COLOUR_NAMES, COLOURS, fourbar_pins, machine_model, struts
from sim.view.scene import (
    DESIGN_RGBA,
    LIGHT,
    TRAIL_S,
    Scene,
    build_scene,
    default_time,
    focus_box,
    track_strips,
    truck_model,
)

MAX_HTML_SAMPLES = 6500  # a 10-minute run at 10 Hz (6,001 samples) kept whole; longer runs are decimated
MAX_HTML_TERRAIN_FRAMES = 300


def _r(values, nd: int) -> list:
    return [round(float(v), nd) for v in values]


def html_data(scene: Scene, max_samples: int = MAX_HTML_SAMPLES, max_terrain: int = MAX_HTML_TERRAIN_FRAMES) -> dict:
    """What the replay page draws, decimated and rounded (display coordinates)."""
    n = len(scene.t)
    stride = max(1, int(math.ceil(n / max_samples)))
    idx = np.arange(0, n, stride)
    if idx[-1] != n - 1:
        idx = np.append(idx, n - 1)
    m = scene.machine
    model = machine_model(m)
    d: dict = {
        "v": 1,
        "origin": list(scene.origin),
        "title": scene.title,
        "t": _r(scene.t[idx], 2),
        "joints": {k: _r(v[idx], 4) for k, v in scene.joints.items()},
        "tip": _r(scene.tip[idx].ravel(), 3),
        "vol": {k.replace("_m3", ""): _r(v[idx], 3) for k, v in scene.volumes.items()},
        "machine": {k: m[k] for k in ("boom_length_m", "arm_length_m", "bucket_length_m", "foot_forward_m", "foot_height_m",
                                      "heading_rad")},
        "model": {"faces": model.faces, "colours": [list(COLOURS[c]) for c in COLOUR_NAMES], "names": COLOUR_NAMES},
        "struts": struts(m),
        "fourbar": fourbar_pins(m),
        "light": LIGHT.tolist(),
        "focus": list(focus_box(scene, scene.tip, None)),
        "trail_s": TRAIL_S,
        "decimated": stride,
    }
    if scene.phase:
        names = sorted({p for p in scene.phase if p})
        d["phases"] = names
        d["phase"] = [names.index(scene.phase[k]) if scene.phase[k] else -1 for k in idx]
    if scene.h0 is not None:
        d["terrain"] = {"e": _r(scene.grid_e, 3), "n": _r(scene.grid_n, 3), "h0": _r(scene.h0.ravel(), 3), "frames": [],
                        "tracks": track_strips(m)}
        frames = scene.terrain_frames
        keep_every = max(1, int(math.ceil(len(frames) / max_terrain)))
        pending: dict[int, float] = {}
        for k, (t, fi, fv) in enumerate(frames):
            pending.update(zip(fi.tolist(), fv.tolist()))
            if (k + 1) % keep_every == 0 or k == len(frames) - 1:
                ii = sorted(pending)
                d["terrain"]["frames"].append({"t": round(t, 2), "i": ii, "h": _r([pending[j] for j in ii], 3)})
                pending = {}
    if scene.design is not None and len(scene.design):
        d["design"] = {"tris": _r(scene.design.ravel(), 3), "rgba": list(DESIGN_RGBA)}
    if scene.passes:
        d["passes"] = [{"t": round(t, 2), "kind": kind, "p": _r(pts.ravel(), 3)} for t, kind, pts in scene.passes]
    elif scene.planned_series is not None:
        d["planned"] = _r(scene.planned_series[idx].ravel(), 3)
    if scene.truck is not None:
        body = truck_model(scene.truck)
        d["truck"] = dict(scene.truck, faces=[[COLOUR_NAMES.index(c), _r(v.ravel(), 3)] for v, c in body],
                          heaps=[{"t": round(t, 2), "h": _r(h.ravel(), 3)} for t, h in scene.truck_heaps], swell=scene.swell)
    return d


def replay_html(trace: dict | Scene, path: Path | str, planned: dict | None = None, design: np.ndarray | None = None,
                t_start: float | None = None) -> Path:
    """Write the self-contained interactive replay (no network needed)."""
    scene = trace if isinstance(trace, Scene) else build_scene(trace, planned, design)
    data = json.dumps(html_data(scene), separators=(",", ":")).replace("</", "<\\/")
    start = scene.index_at(default_time(scene) if t_start is None else t_start)
    page = _asset("replay.html").replace("__STYLE__", _asset("replay.css")).replace("__PAGE__", _asset("replay_page.js"))
    html = page.replace("__DATA__", data).replace("__LIB__", _asset("replay_lib.js")).replace("__START_T__", repr(float(scene.t[start])))
    path = Path(path)
    write_text_atomic(path, html)
    return path


def _asset(name: str) -> str:
    """A file of the page, from the package data in sim/view/assets/."""
    return (resources.files("sim.view") / "assets" / name).read_text(encoding="utf-8")
