"""`backhoe asbuilt info | export`: the as-built store's passes, and its exports.

export formats: landxml (the latest terrain as a TIN surface, or with --points the as-built
points as CgPoints), csv (the as-built points; with --design also the design height and the
deviation in cm), png (heat map of terrain - design in cm; needs --design). A store or design that
cannot be used prints one line and exits with status 2.
"""

from __future__ import annotations

import argparse
import time

from daemon.cli._common import add_site_option, load_site
from daemon.shared.errors import UsageError


def register(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser("asbuilt", help="as-built records: passes and exports",
                            description="Read the as-built store (SQLite) the daemon writes, one transaction per pass.")
    actions = parser.add_subparsers(dest="asbuilt_action", metavar="ACTION", required=True)
    info = actions.add_parser("info", help="list the committed passes")
    info.add_argument("--store", required=True, metavar="FILE", help="as-built store (SQLite)")
    info.set_defaults(func=_info)
    exp = actions.add_parser("export", help="export the as-built surface or points")
    exp.add_argument("--store", required=True, metavar="FILE", help="as-built store (SQLite)")
    exp.add_argument("--format", required=True, choices=("landxml", "csv", "png"))
    exp.add_argument("--out", required=True, metavar="FILE", help="output file")
    exp.add_argument("--design", default=None, metavar="FILE", help="J-LandXML design (needed for png)")
    exp.add_argument("--surface", default=None, metavar="NAME", help="design surface (default the first TIN)")
    exp.add_argument("--points", action="store_true", help="landxml: write the as-built points, not the terrain TIN")
    exp.add_argument("--clip-cm", type=float, default=None, metavar="CM",
                     help="png: colour range +-CM (default: the 98th percentile of |deviation|)")
    add_site_option(exp)
    exp.set_defaults(func=_export)


def _info(args: argparse.Namespace) -> int:
    from daemon.shared.product_model.asbuilt import AsBuiltStore

    with AsBuiltStore.open(args.store) as store:
        passes = store.passes()
        ni, nj = store.base_grid.shape
        print(f"{args.store}: zone {store.zone}, grid {ni} x {nj} cells of {store.base_grid.cell_m:g} m, "
              f"{len(passes)} committed passes")
        surveys: dict[int, list] = {}  # by the pass they came after
        for s in store.surveys():
            surveys.setdefault(s.after_pass_id, []).append(s)
        print(f"  the terrain it began with: {store.base_name}")
        for s in surveys.get(0, []):
            print(_survey_line(s))
        for p in passes:
            clearance = "" if p.min_clearance_m is None else f", min clearance {p.min_clearance_m:+.3f} m"
            print(f"  pass {p.pass_id}: {p.mode} by {p.machine_id}, t {p.t_start_s:.1f}..{p.t_end_s:.1f} s, "
                  f"{p.n_points} points, cut {p.cut_m3:.3f} m3{clearance}")
            for s in surveys.get(p.pass_id, []):
                print(_survey_line(s))
    return 0


def _survey_line(s) -> str:
    return (f"  survey {s.survey_id}: {s.name}, t {s.t_s:.1f} s, {s.kind} of {s.points} points over {s.cells} cells "
            f"({s.source}, sha256 {s.sha256[:12]}): the terrain the passes after it were measured against")


def _export(args: argparse.Namespace) -> int:
    from daemon.shared.product_model import asbuilt
    from daemon.shared.product_model.landxml import read_landxml
    from daemon.shared.product_model.tin import Tin

    if args.format == "png" and not args.design:
        raise UsageError("--format png needs --design FILE (the deviation is measured from the design)")
    site = load_site(args)
    design = None
    if args.design:
        surface = read_landxml(args.design, site.site.zone).surface(args.surface)
        design = Tin(surface.points_xyh, surface.triangles, surface.name)
    with asbuilt.AsBuiltStore.open(args.store) as store:
        if store.zone != site.site.zone:
            raise UsageError(f"{args.store}: store is in zone {store.zone} but the site file says zone {site.site.zone}")
        if args.format == "csv":
            n = asbuilt.export_csv(store, args.out, design)
            print(f"{args.out}: {n} as-built points")
        elif args.format == "landxml":
            now = time.localtime()  # the CLI is the I/O shell: the file's date is the export's
            n = asbuilt.export_landxml(store, args.out, time.strftime("%Y-%m-%d", now), time.strftime("%H:%M:%S", now),
                                       what="points" if args.points else "tin")
            print(f"{args.out}: {n} {'points' if args.points else 'triangles'}")
        else:
            if args.clip_cm is not None and not args.clip_cm > 0:
                raise UsageError(f"--clip-cm {args.clip_cm:g}: must be > 0")
            stats = asbuilt.export_png(store, args.out, design, clip_cm=args.clip_cm)
            print(f"{args.out}: deviation {stats['min_cm']:+.1f} .. {stats['max_cm']:+.1f} cm, "
                  f"to dig {stats['cut_m3']:.2f} m3, over-dig {stats['fill_m3']:.2f} m3")
    return 0
