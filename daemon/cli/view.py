"""`backhoe view RUN_DIR`: redraw a run's 3D view (snapshot.png, replay.html) from its
recorded data: RUN_DIR/trace.json (written by `backhoe sim --lockstep --out RUN_DIR` or by
`backhoe sim --trace RUN_DIR`, which `backhoe demo` runs), and, when present, the controller's
RUN_DIR/planned.json (the planned tip trajectories) and RUN_DIR/design.json (the design
surface). docs/simulator.md describes what is drawn and the files' formats."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser("view", help="redraw a simulation run's 3D view from its recorded data", description=__doc__)
    parser.add_argument("run_dir", metavar="RUN_DIR", help="a run directory holding trace.json")
    parser.add_argument("--at", type=float, metavar="S",
                        help="time of the PNG snapshot and of the replay's first frame, in seconds from the run's start "
                             "(default: a late moment of hard digging)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    parser.set_defaults(func=_view)


def _view(args: argparse.Namespace) -> int:
    from pathlib import Path

    from daemon.shared.errors import UsageError
    from sim.lockstep import ProgressBar
    from sim.view import load_trace, render_run

    run = Path(args.run_dir)
    if not run.is_dir():
        raise UsageError(f"{run}: no such run directory")
    trace = load_trace(run / "trace.json")
    bar = ProgressBar(1.0, "view", enabled=not args.no_progress)
    paths = render_run(run, trace, t_s=args.at, progress=bar.update)
    bar.close()
    print(f"png: {paths['png']}")
    print(f"html: {paths['html']}")
    return 0
