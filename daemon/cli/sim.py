"""`backhoe sim`: the simulated machine on the CAN bus, standing in for the excavator.

Valve nodes obey the ISO 11783-7 valve commands and Block on their own when commands stop for
3 periods or the heartbeat for 300 ms; the boom, arm, bucket and swing follow the valves through the
hydraulics (spool lag, deadband, pump sharing, relief, gravity, soil); CiA 406 encoders start on the NMT start command;
the inclinometer, the GNSS receiver (a fixed pose in a Japanese plane rectangular zone) and the
e-stop receiver transmit at their periods. The machine comes from the machine file, the plant
and sensors from the simulator file (config/sim.toml).

With --trace DIR the run on the bus is recorded for the 3D view (10 Hz) and, when the
simulator stops (SIGTERM, SIGINT or --duration), written to DIR/trace.json, DIR/replay.html
and DIR/snapshot.png (after --report), drawing DIR/planned.json and DIR/design.json when the
controller left them there; `backhoe view DIR` redraws it.

With --lockstep the plant runs alone (hydraulics, soil, terrain, truck; no bus), faster than
real time, through a scripted truck-loading cycle, and writes DIR/run.json, DIR/replay.html
and DIR/snapshot.png:

    backhoe sim --lockstep --duration 60 --out runs/dig --soil difficult --seed 3

With --survey FILE it surveys its ground as a drone or a scanner would (a LAS 1.4 point cloud,
the point density and noise of the sim file's [survey]; docs/simulator.md): the ground it
powers on with, then exits; with --lockstep, the ground at the end of the run.

    backhoe sim --survey runs/survey.las
"""

from __future__ import annotations

import argparse
import asyncio

from daemon.cli._common import add_machine_options, add_site_option, load_settings, load_site


def register(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser("sim", help="run the hydraulic-plant simulator on the CAN bus", description=__doc__,
                            formatter_class=argparse.RawDescriptionHelpFormatter)
    add_machine_options(parser)
    add_site_option(parser)
    parser.add_argument("--sim-config", metavar="FILE", help="simulator file (default: the shipped config/sim.toml)")
    parser.add_argument("--sim-set", metavar="KEY=VALUE", action="append", default=[],
                        help="override one key of the simulator file, e.g. --sim-set sim.seed=7 (repeatable)")
    parser.add_argument("--seed", type=int, help="seed of the simulator's random sources (same seed, same noise)")
    parser.add_argument("--duration", type=float, metavar="S", help="stop after S seconds (default: run until SIGTERM)")
    parser.add_argument("--report", metavar="FILE", help="write the run's figures as JSON on exit")
    parser.add_argument("--trace", metavar="DIR", help="record the run (10 Hz) and on exit write DIR/trace.json, "
                        "DIR/replay.html and DIR/snapshot.png, the 3D view (docs/simulator.md)")
    parser.add_argument("--check", action="store_true", help="validate the machine and simulator files and exit")
    parser.add_argument("--lockstep", action="store_true",
                        help="run the plant alone, faster than real time, through a scripted digging cycle (no bus); needs --out")
    parser.add_argument("--out", metavar="DIR", help="with --lockstep: write run.json, trace.json, replay.html and snapshot.png here")
    parser.add_argument("--soil", metavar="CLASS", help="with --lockstep: seed Table 2 soil class "
                        "(easy | relatively-easy | slightly-difficult | difficult, or 1-4)")
    parser.add_argument("--inject", metavar="SPEC", action="append", default=[],
                        help="inject a fault, e.g. encoder.boom.silent@2 or frames.lost=0.1 (repeatable; docs/simulator.md)")
    parser.add_argument("--survey", metavar="FILE", help="write a survey of the simulator's ground to FILE (LAS 1.4, "
                        "the sim file's [survey]) and exit; with --lockstep, of the ground at the end of the run")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    from daemon.service.realtime import add_options as add_realtime_options

    add_realtime_options(parser, "the machine's sensors and valve nodes")
    parser.set_defaults(func=_sim)


def load_sim_settings(args: argparse.Namespace):
    from sim import settings as sim_settings

    overrides = list(args.sim_set)
    if args.seed is not None:
        overrides.append(f"sim.seed={args.seed}")
    if getattr(args, "soil", None):
        from sim.soil import soil_class

        try:
            overrides.append(f'soil.soil_class="{soil_class(args.soil).name}"')
        except ValueError as exc:
            from daemon.shared.errors import UsageError

            raise UsageError(f"--soil: {exc}") from exc
    if getattr(args, "inject", None):
        overrides.append('faults.inject="' + "; ".join(args.inject) + '"')
    return sim_settings.load_file(args.sim_config, overrides)


def _sim(args: argparse.Namespace) -> int:
    from daemon.shared.errors import UsageError

    from daemon.shared.errors import ConfigError
    from daemon.shared.settings import DEFAULT_MACHINE_FILE
    from sim.machine import front_problems
    from sim.settings import DEFAULT_SIM_FILE

    settings = load_settings(args)
    sim_settings = load_sim_settings(args)
    site = load_site(args)
    problems = front_problems(settings, sim_settings)
    if problems:
        machine_file, sim_file = args.machine or DEFAULT_MACHINE_FILE, args.sim_config or DEFAULT_SIM_FILE
        raise ConfigError([f"{sim_file}: {line} (machine file {machine_file})" for line in problems])
    if args.check:
        print("machine and simulator configuration: ok")
        return 0
    if args.duration is not None and args.duration <= 0:
        raise UsageError(f"--duration must be > 0 s, got {args.duration}")
    if args.lockstep:
        if args.trace:
            raise UsageError("--trace records the simulator on the bus; with --lockstep the view goes to --out DIR")
        return _lockstep(args, settings, sim_settings)
    if args.survey:
        from drivers.machine import codec_for
        from sim.machine import SimMachine

        from sim.survey import survey_of

        points = survey_of(SimMachine(settings, sim_settings, codec_for(settings), site, start_time_s=0.0), args.survey)
        _said(args.survey, points, sim_settings)
        return 0
    from pathlib import Path

    from sim.service import serve

    if args.trace:
        trace_dir = Path(args.trace)
        if trace_dir.exists() and not trace_dir.is_dir():
            raise UsageError(f"--trace {trace_dir}: not a directory")
        try:
            trace_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise UsageError(f"--trace {trace_dir}: cannot create the directory ({exc.strerror or exc})") from exc
    from daemon.service.realtime import apply_options as apply_realtime

    apply_realtime(args, "simulator")  # before any thread starts: they inherit it
    asyncio.run(serve(settings, sim_settings, site, duration_s=args.duration, report_path=args.report, trace_dir=args.trace))
    return 0


def _lockstep(args: argparse.Namespace, settings, sim_settings) -> int:
    from daemon.shared.errors import UsageError

    if not args.out:
        raise UsageError("--lockstep needs --out DIR")
    from sim.lockstep import ProgressBar, run_dig
    from sim.view import write_run

    duration = args.duration if args.duration is not None else 60.0
    bar = ProgressBar(duration, "sim", enabled=not args.no_progress)
    run = run_dig(settings, sim_settings, duration, progress=bar.update)
    bar.update(duration)
    bar.close()
    s = run.summary
    run.trace["summary_line"] = f"{s['soil_class']}, truck {s['truck_m3']:.2f} m3"
    view_bar = ProgressBar(1.0, "view", enabled=not args.no_progress)
    paths = write_run(args.out, s, run.trace, progress=view_bar.update)
    view_bar.close()
    print(f"{s['duration_s']:.1f} s simulated at {s['realtime_factor']:.0f}x real time; removed {s['volume_removed_m3']:.3f} m3 "
          f"(bank): bucket {s['bucket_m3']:.3f}, truck {s['truck_m3']:.3f}, spilled {s['spilled_m3']:.3f}; "
          f"conservation error {s['conservation_error']:.2e}")
    for kind, path in paths.items():
        print(f"{kind}: {path}")
    if args.survey:
        from sim.survey import write_survey

        # the plant alone stands at the site's origin, in no zone
        _said(args.survey, write_survey(args.survey, run.plant.terrain, sim_settings.survey, sim_settings.sim.seed),
              sim_settings)
    return 0


def _said(path: str, points, sim_settings) -> None:
    """What a survey wrote."""
    cfg = sim_settings.survey
    x0, x1, y0, y1 = points.extent
    print(f"survey: {path}: {points.x_m.size} points over X {x0:.2f}..{x1:.2f} Y {y0:.2f}..{y1:.2f} m "
          f"({cfg.density_per_m2:g} per m2, vertical noise {cfg.noise_m:g} m)")
