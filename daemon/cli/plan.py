"""`backhoe plan MODE --start X[,Z] --depth D ...`: plan one pass and print, save or plot it.

Everything is in the body frame (origin at the boom foot pin, x forward, z up; metres). Without
--terrain the ground is flat at the tracks' level (z = -boom_foot_height_m); a start given as X
alone lies on the terrain. --terrain and --design take a polyline file: CSV lines ``x_m,z_m``
(optional header, ``#`` comments) or JSON ``{"points": [[x_m, z_m], ...]}`` (docs/planning.md).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from daemon.cli._common import add_machine_options, load_settings

MODES = ("upward", "downward", "trench", "cut-slope", "embankment-slope", "floor", "loading")
SEGMENT_COLOURS = {
    "approach": "#7f7f7f",
    "cutting": "#d62728",
    "blend": "#e377c2",
    "pull": "#ff7f0e",
    "shaping": "#9467bd",
    "scooping": "#2ca02c",
    "lift": "#1f77b4",
    "to_loading": "#7f7f7f",
    "dumping": "#8c564b",
    "to_standby": "#17becf",
}


def register(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "plan",
        help="plan one pass of an operation mode (seed 3.3-3.8)",
        description="Plan the expected bucket-tip trajectory of one pass and the boom/arm/bucket "
        "angles that follow it, timed within the joints' rate and acceleration limits. MODE is one of "
        + ", ".join(MODES) + ". Coordinates are in the body frame (metres; origin at the boom foot "
        "pin, x forward, z up).",
        epilog="--depth: excavating modes: depth below the terrain at the start ('auto': the soil "
        "class's approximate depth); shaping modes: depth of the default design section below the "
        "start when no --design is given; loading: the truck body's depth (side-board height), the "
        "truck standing at --start. See docs/planning.md.",
    )
    parser.add_argument("mode", metavar="MODE", help="operation mode: " + ", ".join(MODES))
    parser.add_argument("--start", required=True, metavar="X[,Z]",
                        help="excavation start point (loading: the truck's position) [m]; X alone lies on the terrain")
    parser.add_argument("--depth", required=True, metavar="D", help="depth [m] (see below), or 'auto'")
    parser.add_argument("--soil", metavar="CLASS", default=None,
                        help="Table 2 class: easy, relatively-easy (default), slightly-difficult, difficult; or a K_d value")
    parser.add_argument("--terrain", metavar="FILE", help="present terrain polyline (CSV or JSON)")
    parser.add_argument("--design", metavar="FILE", help="design line polyline (CSV or JSON); never planned below")
    parser.add_argument("--json", action="store_true", help="print the plan as JSON")
    parser.add_argument("--plot", metavar="PNG", help="draw terrain, design, trajectory and bucket outlines to this file")
    add_machine_options(parser)
    parser.set_defaults(func=_run)


def parse_start(text: str) -> tuple[float, float | None]:
    from daemon.shared.errors import UsageError

    parts = [p.strip() for p in text.split(",")]
    try:
        if len(parts) not in (1, 2):
            raise ValueError
        values = [float(p) for p in parts]
    except ValueError:
        raise UsageError(f"--start {text!r}: expected X or X,Z in metres, e.g. --start 7.0 or --start 7.0,-1.95") from None
    if not all(math.isfinite(v) for v in values):
        raise UsageError(f"--start {text!r}: values must be finite")
    return values[0], (values[1] if len(values) == 2 else None)


def parse_depth(text: str) -> float | None:
    from daemon.shared.errors import UsageError

    if text.strip().lower() == "auto":
        return None
    try:
        value = float(text)
    except ValueError:
        raise UsageError(f"--depth {text!r}: expected a depth in metres or 'auto'") from None
    if not math.isfinite(value) or value <= 0:
        raise UsageError(f"--depth {text!r}: must be a number > 0")
    return value


def read_polyline(path: str, option: str):
    from daemon.shared.errors import UsageError
    from daemon.shared.geometry.profile import ProfileError
    from daemon.shared.geometry.profile import parse_polyline

    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise UsageError(f"{option} {path}: cannot read: {exc.strerror or exc}") from exc
    except UnicodeDecodeError as exc:
        raise UsageError(f"{option} {path}: not a text file") from exc
    try:
        return parse_polyline(text, path)
    except ProfileError as exc:
        raise UsageError(f"{option} {exc}") from exc


def _run(args: argparse.Namespace) -> int:
    from daemon.shared.errors import UsageError
    from daemon.planning import plan_pass, soil_class
    from daemon.planning.errors import PlanningError

    if args.mode not in MODES:
        raise UsageError(f"unknown mode {args.mode!r} (known: {', '.join(MODES)})")
    x, z = parse_start(args.start)
    depth = parse_depth(args.depth)
    if args.soil is not None:
        try:
            soil_class(args.soil)
        except PlanningError as exc:
            raise UsageError(f"--soil: {exc}") from exc
    terrain = read_polyline(args.terrain, "--terrain") if args.terrain else None
    design = read_polyline(args.design, "--design") if args.design else None
    machine = load_settings(args)
    start = (x,) if z is None else (x, z)
    plan = plan_pass(args.mode, start, depth, args.soil, terrain, design, machine)
    if args.plot:
        plot_plan(plan, args.plot)
    if args.json:
        json.dump(plan.to_dict(), sys.stdout)
        sys.stdout.write("\n")
    else:
        _summary(plan, args.plot)
    return 0


def _summary(plan, plot_file) -> None:
    r = plan.request
    info = plan.info
    lines = [f"{plan.mode}: start x={r.start_x_m:.2f} m z={r.start_z_m:.2f} m, depth {r.depth_m:.3f} m, "
             f"soil {r.soil.name} (K_d {r.kd:g})"]
    if "tip_angle_rad" in info:
        lines.append(f"  tip angle {math.degrees(info['tip_angle_rad']):.1f} deg, horizontal pull {info['pull_m']:.2f} m")
    if plan.mode != "loading":
        lines.append(f"  swept area {plan.area_m2:.3f} m2 (one bucket load {info['target_area_m2']:.3f} m2)")
    if info.get("limited_by_design"):
        lines.append("  note: the design ends the pull before the bucket is full")
    lines.append(f"  duration {plan.duration_s:.2f} s, {len(plan)} samples")
    for name, t0, t1 in plan.segments():
        lines.append(f"    {name:<11} {t0:7.2f} -> {t1:7.2f} s")
    if plot_file:
        lines.append(f"  plot: {plot_file}")
    print("\n".join(lines))


def plot_plan(plan, out_file: str, outline_every_s: float = 0.5) -> None:
    """Terrain, design, the trajectory coloured by segment and bucket outlines at intervals
    (as seed Figs. 5-6): the whole machine above, the work zoomed in below."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from daemon.shared.errors import UsageError

    fig, (top, bottom) = plt.subplots(2, 1, figsize=(12, 11), gridspec_kw={"height_ratios": [1.0, 1.25]})
    _draw(top, plan, outline_every_s * 2, zoom=False)
    _draw(bottom, plan, outline_every_s, zoom=True)
    r, info = plan.request, plan.info
    title = f"backhoe plan {plan.mode}: depth {r.depth_m:.2f} m, soil {r.soil.name} (K_d {r.kd:g})"
    detail = f"duration {plan.duration_s:.2f} s"
    if plan.mode != "loading":
        detail += f", swept area {plan.area_m2:.3f} m² (one bucket load {info['target_area_m2']:.3f} m²)"
    if "tip_angle_rad" in info:
        detail += f", tip angle {math.degrees(info['tip_angle_rad']):.0f}°, horizontal pull {info['pull_m']:.2f} m"
    top.set_title(title + "\n" + detail, fontsize=10)
    bottom.set_title("the work, zoomed; bucket outlines every %.1f s (bottom plate drawn thick)" % outline_every_s, fontsize=9)
    fig.tight_layout()
    try:
        fig.savefig(out_file, dpi=100)
    except OSError as exc:
        raise UsageError(f"--plot {out_file}: cannot write: {exc.strerror or exc}") from exc
    finally:
        plt.close(fig)


def _draw(ax, plan, outline_every_s: float, zoom: bool) -> None:
    import matplotlib.pyplot as plt
    import numpy as np

    from daemon.shared.geometry import kinematics as kin

    g = plan.geometry
    r = plan.request
    p = plan.path
    t = plan.t_s
    travel = ("approach", "to_loading", "to_standby")
    work = [i for i, s in enumerate(p.segment) if s not in travel] or list(range(len(p)))
    if plan.mode == "loading":
        work = list(range(len(p)))
    if zoom:
        ox_all, oz_all = kin.bucket_outline_array(p.x_m[work], p.z_m[work], p.phi_rad[work], g)
        x_lo, x_hi = float(ox_all.min()) - 0.6, float(ox_all.max()) + 0.6
        z_lo, z_hi = float(oz_all.min()) - 0.6, float(oz_all.max()) + 0.4
    else:
        x_lo = min(float(p.x_m.min()) - 1.0, -2.6)
        x_hi = float(p.x_m.max()) + 2.0
        pins = [kin.arm_pin(q[0], g)[1] for q in plan.q[[work[0], -1]]]
        z_hi = max(float(p.z_m.max()) + 1.5, max(pins) + 0.5, 1.0)
        z_lo = None
    grid = np.linspace(x_lo, x_hi, 1200)
    terrain = r.terrain.z_at(grid)
    if z_lo is None:
        z_lo = min(float(p.z_m.min()), float(terrain.min())) - 1.0
    ax.fill_between(grid, terrain, z_lo, color="#d9c7a7", alpha=0.6, lw=0)
    ax.plot(grid, terrain, color="#8b6d3f", lw=1.5, label="present terrain")
    if r.design is not None:
        ax.plot(grid, r.design.z_at(grid), color="#2f7d32", lw=1.5, ls="--", label="design")
    if "truck" in plan.info:
        truck = plan.info["truck"]
        h = 0.5 * truck["width_m"]
        tx = [truck["x_m"] - h, truck["x_m"] - h, truck["x_m"] + h, truck["x_m"] + h]
        tz = [truck["top_z_m"], truck["bed_z_m"], truck["bed_z_m"], truck["top_z_m"]]
        ax.plot(tx, tz, color="#444444", lw=2.5, label="truck body")
        ax.fill_between([tx[0], tx[3]], truck["ground_z_m"], truck["bed_z_m"], color="#bbbbbb", alpha=0.5, lw=0)
    if not zoom:
        ax.plot([0.0], [0.0], "ko", ms=5)
        ax.annotate("boom foot", (0.0, 0.0), textcoords="offset points", xytext=(6, 6), fontsize=8)
        swing_x = -g.boom_foot_forward_m
        ax.plot([swing_x, swing_x], [-g.boom_foot_height_m, 0.6], color="k", lw=0.8, ls=":")
        ax.add_patch(plt.Rectangle((swing_x - 2.4, -g.boom_foot_height_m), 4.8, 0.9, color="#555555", alpha=0.35, lw=0))
        for i in (work[0], len(p) - 1):
            q = plan.q[i]
            ax_, az_ = kin.arm_pin(q[0], g)
            bx, bz = kin.bucket_pin(q[0], q[1], g)
            ax.plot([0.0, ax_, bx, p.x_m[i]], [0.0, az_, bz, p.z_m[i]], color="#555555", lw=1.2, alpha=0.7,
                    marker="o", ms=3)
    seen: set[str] = set()
    for name, i0, i1 in _runs(p.segment):
        lo = max(i0 - 1, 0)
        colour = SEGMENT_COLOURS.get(name, "k")
        ax.plot(p.x_m[lo:i1], p.z_m[lo:i1], color=colour, lw=2.2, label=name if name not in seen else None)
        seen.add(name)
    marks = []
    next_t = 0.0
    for i in range(len(p)):
        if zoom and i not in work:
            continue
        step = outline_every_s if p.segment[i] not in travel else 3 * outline_every_s
        if t[i] >= next_t - 1e-9 or (i and p.segment[i] != p.segment[i - 1]) or i == len(p) - 1:
            marks.append(i)
            next_t = t[i] + step
    for i in marks:
        outline = kin.bucket_outline(p.x_m[i], p.z_m[i], p.phi_rad[i], g)
        ox = [a for a, _ in outline] + [outline[0][0]]
        oz = [b for _, b in outline] + [outline[0][1]]
        colour = SEGMENT_COLOURS.get(p.segment[i], "k")
        ax.plot(ox, oz, color=colour, lw=0.8, alpha=0.7)
        ax.plot(ox[:2], oz[:2], color=colour, lw=1.8, alpha=0.9)
    ax.set_xlabel("x [m] (body frame, from the boom foot)")
    ax.set_ylabel("z [m]")
    ax.set_aspect("equal")
    ax.set_xlim(x_lo, x_hi)
    ax.set_ylim(z_lo, z_hi)
    ax.grid(True, lw=0.3, alpha=0.6)
    ax.legend(loc="upper left", fontsize=8, ncol=2)


def _runs(labels):
    start = 0
    for i in range(1, len(labels) + 1):
        if i == len(labels) or labels[i] != labels[start]:
            yield labels[start], start, i
            start = i
