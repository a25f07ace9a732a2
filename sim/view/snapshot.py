"""The snapshot: the scene at one moment drawn into a PNG with matplotlib's mplot3d (Agg)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Callable

import numpy as np

from daemon.shared.files import write_atomic
from sim.view.machine import COLOURS, machine_faces
from sim.view.scene import (
    DESIGN_RGBA,
    TRAIL_S,
    Scene,
    build_scene,
    default_time,
    focus_box,
    load_faces,
    shade,
    terrain_faces,
    truck_model,
)

PLANNED_COLOUR = "#1f4fd8"  # dashed blue
EXECUTED_COLOUR = "#e3121b"  # solid red


def _trail(scene: Scene, i: int, trail_s: float = TRAIL_S) -> tuple[np.ndarray, np.ndarray | None, str]:
    t = scene.t[i]
    k0 = int(np.searchsorted(scene.t, t - trail_s))
    executed = scene.tip[k0: i + 1]
    kind = ""
    if scene.passes:
        p = scene.active_pass(t)
        planned = p[2] if p is not None else None
        kind = p[1] if p is not None else ""
    elif scene.planned_series is not None:
        planned = scene.planned_series[k0: i + 1]
        keep = np.ones(len(planned), dtype=bool)
        keep[1:] = np.any(np.abs(np.diff(planned, axis=0)) > 1e-6, axis=1)
        planned = planned[keep]
    else:
        planned = None
    return executed, planned, kind


def snapshot_png(trace: dict | Scene, path: Path | str, t_s: float | None = None, title: str | None = None,
                 planned: dict | None = None, design: np.ndarray | None = None,
                 progress: Callable[[float], None] | None = None) -> Path:
    """Draw the machine, terrain, design surface, truck and trajectories at `t_s` (default:
    `default_time`) into a PNG."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch
    from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection

    scene = trace if isinstance(trace, Scene) else build_scene(trace, planned, design)
    t = default_time(scene) if t_s is None else float(t_s)
    i = scene.index_at(t)
    t = float(scene.t[i])
    joints = {k: float(v[i]) for k, v in scene.joints.items()}
    layers: list[tuple[list, list, list, list]] = [([], [], [], []) for _ in range(3)]  # terrain, design, solids

    def add(layer, verts, rgba, edge=(0, 0, 0, 0), width=0.0):
        for store, value in zip(layers[layer], (verts, rgba, edge, width)):
            store.append(value)

    executed, planned_pts, kind = _trail(scene, i)
    e0, e1, n0, n1 = focus_box(scene, executed, planned_pts)
    h = scene.terrain_at(t)
    if h is not None:
        for verts, rgb in terrain_faces(scene, h, (e0, e1, n0, n1)):
            colour = shade(verts, rgb) + (1.0,)
            add(0, verts, colour, colour, 0.6)  # edges in the face's colour: no seams between cells
    if scene.design is not None:
        for tri in scene.design:
            c = tri.mean(axis=0)
            if e0 - 1 <= c[0] <= e1 + 1 and n0 - 1 <= c[1] <= n1 + 1:
                add(1, tri, DESIGN_RGBA, (0.05, 0.45, 0.65, 0.6), 0.4)
    if scene.truck is not None:
        tr_faces = truck_model(scene.truck) + load_faces(scene.truck, scene.heap_at(t))
        for verts, colour in tr_faces:
            c = shade(verts, COLOURS[colour])
            edge = c if colour == "soil" else tuple(0.7 * v for v in c)  # the heap without cell lines
            add(2, verts, c + (1.0,), edge + (1.0,), 0.3)
    bucket_m3 = float(scene.volumes["bucket_m3"][i])
    for verts, rgb in machine_faces(scene.machine, joints, bucket_m3):
        c = shade(verts, rgb)
        add(2, verts, c + (1.0,), tuple(0.7 * v for v in c) + (1.0,), 0.4)
    if progress is not None:
        progress(0.7)

    fig = plt.figure(figsize=(12, 8.5), dpi=110)
    ax = fig.add_subplot(111, projection="3d", computed_zorder=False)
    # layers drawn in order, each sorted far to near: the ground, the design over it (seen
    # through the ground where it lies below), then the machine and the truck standing on it
    for z, (polys, faces, edges, widths) in enumerate(layers):
        if polys:
            ax.add_collection3d(Poly3DCollection(polys, facecolors=faces, edgecolors=edges, linewidths=widths, zorder=1 + z))
    if len(executed) > 1:
        ax.add_collection3d(Line3DCollection([executed], colors=EXECUTED_COLOUR, linewidths=3.0, zorder=5))
        ax.scatter(*executed[-1], color=EXECUTED_COLOUR, s=22, zorder=7, depthshade=False)
    if planned_pts is not None and len(planned_pts) > 1:  # over the executed one, where they coincide
        ax.add_collection3d(Line3DCollection([planned_pts], colors=PLANNED_COLOUR, linewidths=1.8, linestyles=(0, (4, 3)), zorder=6))
    span = max(e1 - e0, n1 - n0)
    zs = np.concatenate([np.asarray(p)[:, 2] for layer in layers for p in layer[0]] or [np.array([0.0, 5.0])])
    z0 = float(zs.min()) - 0.3
    zspan = max(float(zs.max()) + 0.5 - z0, 0.25 * span)
    ax.set_xlim(e0, e0 + span)
    ax.set_ylim(n0, n0 + span)
    ax.set_zlim(z0, z0 + zspan)
    ax.set_box_aspect((1, 1, zspan / span), zoom=1.15)
    # the camera behind the machine's right shoulder (the dig ahead, the truck beyond)
    heading = scene.machine["heading_rad"]
    behind = math.degrees(math.atan2(-math.cos(heading), -math.sin(heading)))
    ax.view_init(elev=30, azim=behind + 38)
    X0, Y0, H0 = scene.origin
    ax.set_xlabel(f"east (m from Y {Y0:.1f})")
    ax.set_ylabel(f"north (m from X {X0:.1f})")
    ax.set_zlabel(f"height (m from H {H0:.2f})")
    ax.xaxis.pane.set_alpha(0.15), ax.yaxis.pane.set_alpha(0.15), ax.zaxis.pane.set_alpha(0.15)
    phase = (scene.phase[i] if scene.phase else None) or kind
    vols = scene.volumes
    head = title or f"backhoe simulation  t = {t:.1f} s" + (f"  ({phase})" if phase else "") + (f"  {scene.title}" if scene.title else "")
    ax.set_title(head + f"\nbucket {vols['bucket_m3'][i]:.2f}  truck {vols['truck_m3'][i]:.2f}  spilled "
                 f"{vols['spilled_m3'][i]:.2f}  removed {vols['removed_m3'][i]:.2f} m3 (bank)", fontsize=11)
    handles = [Patch(facecolor=COLOURS["yellow"], edgecolor="k", label="machine")]
    if h is not None:
        handles += [Patch(facecolor=(0.70, 0.62, 0.46), label="present terrain (by height)"),
                    Patch(facecolor=(0.45, 0.22, 0.62), label="cut below the start")]
    if scene.design is not None and len(scene.design):
        handles.append(Patch(facecolor=DESIGN_RGBA, edgecolor=(0.05, 0.45, 0.65), label="design surface"))
    if scene.truck is not None:
        handles.append(Patch(facecolor=COLOURS["truck_body"], label="truck and its load"))
    if scene.passes or scene.planned_series is not None:
        handles.append(Line2D([], [], color=PLANNED_COLOUR, linestyle="--", linewidth=2, label="planned tip trajectory"))
    handles.append(Line2D([], [], color=EXECUTED_COLOUR, linewidth=2.2, label=f"executed tip trajectory (last {TRAIL_S:.0f} s)"))
    ax.legend(handles=handles, loc="upper left", fontsize=9, framealpha=0.85)
    path = Path(path)
    write_atomic(path, lambda tmp: fig.savefig(tmp, format="png", bbox_inches="tight"))
    plt.close(fig)
    return path
