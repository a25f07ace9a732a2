"""`backhoe design info | section`: what a J-LandXML design holds, and its vertical sections.

Errors: a design file that cannot be used (not well-formed, missing or duplicate point ids,
degenerate faces, a zone other than the site's, no TIN) prints one line naming the file, line
and element, exit status 2; so does a bad argument.
"""

from __future__ import annotations

import argparse
import json
import math

from daemon.cli._common import add_site_option, load_site
from daemon.shared.errors import UsageError


def register(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser("design", help="inspect a J-LandXML design: surfaces, extent, sections",
                            description="Read a J-LandXML (LandXML 1.2) design file: its TIN surfaces, checked "
                            "against the site file's plane rectangular zone.")
    actions = parser.add_subparsers(dest="design_action", metavar="ACTION", required=True)
    info = actions.add_parser("info", help="surfaces, extent, zone, point and triangle counts")
    info.add_argument("file", metavar="FILE", help="J-LandXML design file")
    info.add_argument("--json", action="store_true", help="print JSON instead of text")
    add_site_option(info)
    info.set_defaults(func=_info)
    sec = actions.add_parser("section", help="vertical section of the design (and terrain) along a line",
                             description="Vertical section along the line through X,Y (site frame: X northing, "
                             "Y easting) with a grid azimuth (degrees clockwise from grid north). s is the distance "
                             "along the line from X,Y, negative behind it.")
    sec.add_argument("file", metavar="FILE", help="J-LandXML design file")
    sec.add_argument("--at", required=True, metavar="X,Y", help="a point of the line, site X,Y [m]")
    sec.add_argument("--azimuth", required=True, type=float, metavar="DEG", help="grid azimuth of the line [deg]")
    sec.add_argument("--from", dest="s_from", type=float, default=-5.0, metavar="M", help="start, m along the line (default -5)")
    sec.add_argument("--to", dest="s_to", type=float, default=15.0, metavar="M", help="end, m along the line (default 15)")
    sec.add_argument("--surface", default=None, metavar="NAME", help="the design surface (default the first TIN)")
    sec.add_argument("--terrain", default=None, metavar="FILE",
                     help="present terrain: LandXML TIN (.xml), grid (.npz) or point cloud (.las/.laz)")
    sec.add_argument("--plot", default=None, metavar="PNG", help="also draw the section into a PNG")
    sec.add_argument("--json", action="store_true", help="print JSON instead of text")
    add_site_option(sec)
    sec.set_defaults(func=_section)


def _info(args: argparse.Namespace) -> int:
    from daemon.shared.product_model.landxml import read_landxml

    site = load_site(args)
    model = read_landxml(args.file, site.site.zone)
    surfaces = []
    for s in model.surfaces:
        x0, x1, y0, y1 = s.extent
        h0, h1 = s.height_range
        surfaces.append({"name": s.name, "points": int(len(s.points_xyh)), "triangles": int(len(s.triangles)),
                         "invisible_faces": s.invisible_faces, "x_m": [x0, x1], "y_m": [y0, y1], "h_m": [h0, h1]})
    out = {"file": args.file, "zone": model.zone, "site_zone": site.site.zone, "surfaces": surfaces,
           "coordinate_system": model.coordinate_system, "warnings": model.warnings, "ignored": model.ignored}
    if args.json:
        print(json.dumps(out, indent=2, ensure_ascii=False))
        return 0
    zone = f"zone {model.zone}" if model.zone is not None else f"no zone in file (site zone {site.site.zone} assumed)"
    print(f"{args.file}: {len(surfaces)} TIN surface(s), {zone}")
    for s in surfaces:
        print(f"  {s['name']!r}: {s['points']} points, {s['triangles']} triangles"
              + (f" ({s['invisible_faces']} invisible faces skipped)" if s["invisible_faces"] else ""))
        print(f"    X {s['x_m'][0]:.3f} .. {s['x_m'][1]:.3f} m, Y {s['y_m'][0]:.3f} .. {s['y_m'][1]:.3f} m, "
              f"H {s['h_m'][0]:.3f} .. {s['h_m'][1]:.3f} m")
    for w in model.warnings:
        print(f"  warning: {w}")
    if model.ignored:
        print(f"  not read: {', '.join(model.ignored)}")
    return 0


def _parse_at(text: str) -> tuple[float, float]:
    parts = text.split(",")
    try:
        if len(parts) != 2:
            raise ValueError
        x, y = float(parts[0]), float(parts[1])
    except ValueError as exc:
        raise UsageError(f"--at {text!r}: expected X,Y in metres, e.g. --at 11540.0,22620.0") from exc
    if not (math.isfinite(x) and math.isfinite(y)):
        raise UsageError(f"--at {text!r}: X and Y must be finite")
    return x, y


def _section(args: argparse.Namespace) -> int:
    import numpy as np

    from daemon.shared.product_model.landxml import read_landxml
    from daemon.shared.product_model.terrain import load_terrain
    from daemon.shared.product_model.tin import Tin

    x, y = _parse_at(args.at)
    if not math.isfinite(args.azimuth):
        raise UsageError("--azimuth must be a finite number of degrees")
    if not args.s_to > args.s_from:
        raise UsageError(f"--from {args.s_from:g} must be less than --to {args.s_to:g}")
    site = load_site(args)
    surface = read_landxml(args.file, site.site.zone).surface(args.surface)
    design = Tin(surface.points_xyh, surface.triangles, surface.name)
    az = math.radians(args.azimuth)
    design_pieces = design.section(x, y, az, args.s_from, args.s_to)
    terrain_pieces = []
    if args.terrain:
        terrain_pieces = load_terrain(args.terrain, site.site.zone).section(x, y, az, args.s_from, args.s_to)
    if not design_pieces:
        print(f"{args.file}: the line through X {x:.3f} Y {y:.3f} at {args.azimuth:g} deg misses surface {surface.name!r}")
    out = {"at_m": [x, y], "azimuth_deg": args.azimuth, "surface": surface.name,
           "design": [{"s_m": s.round(4).tolist(), "h_m": h.round(4).tolist()} for s, h in design_pieces],
           "terrain": [{"s_m": s.round(4).tolist(), "h_m": h.round(4).tolist()} for s, h in terrain_pieces]}
    if args.json:
        print(json.dumps(out, indent=1))
    elif design_pieces:
        print(f"design {surface.name!r} along azimuth {args.azimuth:g} deg through X {x:.3f} Y {y:.3f}")
        print(f"{'s_m':>9} {'X_m':>12} {'Y_m':>12} {'H_design_m':>11}" + (f" {'H_terrain_m':>12}" if args.terrain else ""))
        for s, h in design_pieces:
            for sk, hk in zip(s, h):
                line = f"{sk:9.3f} {x + sk * math.cos(az):12.3f} {y + sk * math.sin(az):12.3f} {hk:11.3f}"
                if args.terrain:
                    ht = [np.interp(sk, ts, th, left=np.nan, right=np.nan) for ts, th in terrain_pieces]
                    ht = [v for v in ht if np.isfinite(v)]
                    line += f" {ht[0]:12.3f}" if ht else f" {'-':>12}"
                print(line)
    if args.plot:
        _plot(args.plot, design_pieces, terrain_pieces, surface.name, x, y, args.azimuth)
        if not args.json:
            print(f"plot: {args.plot}")
    return 0


def _plot(path: str, design_pieces, terrain_pieces, name: str, x: float, y: float, azimuth_deg: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 4.2), dpi=110)
    for k, (s, h) in enumerate(terrain_pieces):
        ax.plot(s, h, color="saddlebrown", lw=1.4, label="present terrain" if k == 0 else None)
    for k, (s, h) in enumerate(design_pieces):
        ax.plot(s, h, color="tab:blue", lw=2.0, marker=".", ms=5, label=f"design ({name})" if k == 0 else None)
    ax.axvline(0.0, color="grey", lw=0.8, ls=":")
    ax.set_xlabel(f"s along azimuth {azimuth_deg:g} deg from X {x:.2f} Y {y:.2f} [m]")
    ax.set_ylabel("H [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(loc="lower left", fontsize=8)
    ax.set_title("vertical section", fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
