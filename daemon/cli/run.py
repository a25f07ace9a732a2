"""`backhoe run`: the field controller daemon.

Opens the configured CAN bus, starts the encoders (CANopen NMT), reads every sensor and runs
the control tick each time a complete set of joint readings arrives (every 10 ms), writing the
four ISO 11783-7 valve commands and the heartbeat. It starts INACTIVE with every valve
Blocked and moves only when told: by the operator over Zenoh (``--zenoh``), or by a script
(``--setpoint``, a ``--moves`` file, a ``--job`` file's scripted operator). SIGTERM or Ctrl-C
sends Block to every valve for several cycles and stops within a second.

With ``--zenoh`` and a work cycle (a ``--job`` file's design and terrain, or ``--design``
with ``--terrain``), the operator's job verbs (select_pattern, set_truck, set_depth,
set_unload_speed, end_pass, start, stop) act on the work cycle (docs/operator-api.md); the
job file's own scripted operator is then not used: the operator decides.

A work cycle's passes go to the as-built store (``--asbuilt FILE``, by default
``asbuilt.sqlite`` in the state directory), one transaction per pass; the store's path is
kept in the state file, and a restart opens the same store and goes on from the terrain it
records (docs/work-cycle.md, "The as-built record").

With ``--zenoh``, the operator interface's e-stop or fault latch is kept in the state
directory too (``latch.json``, `daemon.service.latch`): a restart while latched (kill -9, a
watchdog restart, a power cut) comes up latched and says so, and only an operator's
``reset`` clears it.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging

from daemon.cli._common import add_machine_options, add_site_option, load_settings, load_site

log = logging.getLogger("backhoe.run")


def register(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser("run", help="run the field controller daemon", description=__doc__,
                            formatter_class=argparse.RawDescriptionHelpFormatter)
    add_machine_options(parser)
    add_site_option(parser)
    motion = parser.add_mutually_exclusive_group()
    motion.add_argument("--setpoint", metavar="JOINT=RAD[,...]",
                        help="enable and move to these joint angles (boom, arm, bucket, swing; radians), then hold")
    motion.add_argument("--moves", metavar="FILE", help="enable and run the joint moves of a TOML move file ([[move]] tables)")
    motion.add_argument("--job", metavar="FILE",
                        help="enable and dig the job of a job file (config/demo-job.toml; docs/work-cycle.md): the work cycle "
                        "with a scripted operator, design protection from the job's design")
    parser.add_argument("--design", metavar="FILE",
                        help="J-LandXML design surface: design protection stops the bucket at it (and the tick reports the clearance)")
    parser.add_argument("--terrain", metavar="FILE",
                        help="present terrain (LandXML TIN, .npz grid, LAS) for the work cycle, with --design: "
                        "with --zenoh the operator's job verbs then act on it (a --job file names its own)")
    parser.add_argument("--zenoh", metavar="CONFIG",
                        help="serve the operator interface (docs/operator-api.md) with this Zenoh JSON5 config, "
                        "e.g. config/zenoh-router.json5; the machine then moves only as an operator commands: "
                        "the job verbs act on the work cycle (--job, or --design with --terrain), and "
                        "--setpoint/--moves become the motion that `start` runs")
    parser.add_argument("--zenoh-listen", metavar="ENDPOINT", action="append", default=None,
                        help="with --zenoh: listen on this endpoint instead of the config's (e.g. tcp/127.0.0.1:7447; repeatable)")
    parser.add_argument("--exit-when-done", action="store_true",
                        help="stop (valves Blocked) once the moves are done or have failed, instead of holding the pose")
    parser.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    parser.add_argument("--report", metavar="FILE", help="write timing statistics and the final state as JSON on exit")
    parser.add_argument("--view", metavar="DIR",
                        help="with a work cycle: write its planned passes and the design (planned.json, design.json) "
                             "to DIR on exit, for the 3D view (backhoe view DIR)")
    parser.add_argument("--status", metavar="FILE", help="with --job: keep the work cycle's status in this JSON file (rewritten each second)")
    parser.add_argument("--asbuilt", metavar="FILE",
                        help="with a work cycle: record its passes in this as-built store (SQLite; created if missing, "
                        "else the work goes on from the terrain it records); default: the one recovered from the state "
                        "directory, else asbuilt.sqlite there (backhoe asbuilt info --store FILE)")
    parser.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from daemon.service.field import write_report
    from daemon.shared.errors import UsageError
    from daemon.loop import HoldStill
    from daemon.operator.script import ScriptedOperator, load_moves, parse_setpoint

    settings = load_settings(args)
    site = load_site(args)
    if args.duration is not None and args.duration <= 0:
        raise UsageError(f"--duration must be > 0 s, got {args.duration}")
    if args.zenoh_listen and not args.zenoh:
        raise UsageError("--zenoh-listen needs --zenoh CONFIG")
    if args.terrain and args.job:
        raise UsageError("--terrain is for --design without a job: a --job file names its own terrain")
    if args.design and args.job:
        raise UsageError("--design with --job: the job file names its design (the work cycle plans on it, design "
                         "protection and query/design answer it); give one of them")
    if args.terrain and not args.zenoh:
        raise UsageError("--terrain is for the operator's work cycle: it needs --zenoh CONFIG")
    if args.asbuilt and not (args.job or args.terrain):
        raise UsageError("--asbuilt records a work cycle's passes: it needs --job FILE, or --design FILE with --terrain FILE")
    if args.zenoh and args.exit_when_done:
        raise UsageError("--exit-when-done with --zenoh: the operator decides when the work ends; stop the daemon instead")
    if args.setpoint:
        operator = ScriptedOperator([parse_setpoint(args.setpoint, settings)])
    elif args.moves:
        operator = ScriptedOperator(load_moves(args.moves, settings))
    elif args.job:
        operator = None  # built below, with the design
    else:
        if args.exit_when_done:
            raise UsageError("--exit-when-done needs --setpoint, --moves or --job")
        operator = HoldStill()
    cycle = None
    job_design = None  # the job's design, read once: the work cycle's serves design protection too
    if args.job:
        from daemon.app import job_cycle
        from daemon.cycle.job import load_job_file

        job_file = load_job_file(args.job)
        cycle, operator = job_cycle(settings, site, job_file)
        args.design = str(job_file.design_path)  # the job's design (--design with --job is refused above)
        job_design = cycle.site.design
        if args.zenoh:
            operator = HoldStill()  # the operator over Zenoh decides, not the job's script
            log.info("job %s: the design and terrain for the operator's work cycle (its scripted operator is not used)",
                     args.job)
        else:
            log.info("job %s: %s from X=%.3f Y=%.3f, truck at X=%.3f Y=%.3f", args.job, job_file.job.mode,
                     job_file.job.x_m, job_file.job.y_m, job_file.truck.x_m, job_file.truck.y_m)

    # What a restart recovers from the state directory (the design; the truck, the job's
    # progress and the as-built store are kept for the work cycle). The daemon always
    # starts INACTIVE with every valve Blocked, whatever the saved lifecycle was.
    import dataclasses
    from pathlib import Path

    from daemon.service.state_dir import StateStore

    store = StateStore.for_settings(settings)
    recovery = store.recover()
    for line in recovery.notes:
        log.info("state: %s", line)
    latch_store, restored_latch = _recover_latch(args, settings, store)
    state = recovery.state
    design = args.design or state.design_path
    if args.design:
        state = dataclasses.replace(state, design_path=str(Path(args.design).resolve()))
    protection = None
    if design:
        from daemon.app import load_design, load_protection

        if job_design is None and args.terrain:
            # the operator's work cycle on this design and terrain (read once for both)
            from daemon.app import build_work_cycle

            job_design = load_design(site, design)
            cycle = build_work_cycle(settings, site, job_design, args.terrain)
            log.info("work cycle on design %s and terrain %s", design, args.terrain)
        if job_design is None:
            job_design = load_design(site, design)  # read once: protection and query/design
        protection = load_protection(settings, site, job_design)
        log.info("design protection on: %s", design)
    elif args.terrain:
        raise UsageError("--terrain needs a design (--design FILE, or one recovered from the state directory)")
    if args.zenoh and cycle is None:
        log.info("no work cycle (give --job, or --design with --terrain): the job verbs are stored, not acted on")
    # The as-built store opens before the operator interface does: the first pattern the
    # operator selects is planned on the terrain the store recovers.
    asbuilt = None
    if cycle is not None:
        asbuilt, state = _open_asbuilt(args, settings, site, cycle, store, state)
    try:
        store.save(state)
    except OSError as exc:
        log.warning("state directory %s: %s; a restart will not recover this run", store.path, exc)

    zenoh_operator = latch_writer = None
    try:
        if args.zenoh:
            from daemon.operator.server import ZenohOperator
            from daemon.operator.session import session_config

            motion = operator if not isinstance(operator, HoldStill) else None
            conf = session_config(mode=None, config_file=args.zenoh, listen=args.zenoh_listen or ())
            from daemon.operator.queries import product_model_queries

            provided = product_model_queries(design=job_design, design_source=str(Path(design).resolve()) if design else None,
                                             zone=site.site.zone, asbuilt=asbuilt)
            from daemon.service.latch import LatchWriter

            latch_writer = LatchWriter(latch_store)
            survey_dir = None
            if cycle is not None:
                from daemon.service import survey_directory
                from daemon.shared.service_settings import service_settings

                survey_dir = survey_directory(service_settings(settings))
                try:
                    survey_dir.mkdir(parents=True, exist_ok=True)
                    log.info("surveys: load_survey reads the files in %s", survey_dir)
                except OSError as exc:
                    log.warning("surveys: %s cannot be made (%s); load_survey will find nothing there", survey_dir, exc)
            zenoh_operator = ZenohOperator(settings, conf, motion=motion, cycle=cycle, queries=provided,
                                           restored_latch=restored_latch, latch_sink=latch_writer, survey_dir=survey_dir)
            operator = zenoh_operator
            zenoh_operator.start()
            log.info("operator interface on Zenoh (%s), key space backhoe/%s/", args.zenoh, settings.machine.id)
        report = _serve(args, settings, site, operator, protection, cycle, asbuilt)
    finally:
        if zenoh_operator is not None:
            zenoh_operator.close()
        if latch_writer is not None:
            latch_writer.close()  # after the interface: the last latch or reset it handed over is on disk
        if asbuilt is not None:
            asbuilt.close()  # the service closed it (no-op then), unless it never ran
    if args.report:
        write_report(report, args.report)
    lat = report.timing.get("latency", {})
    if lat.get("n"):
        log.info("sensor-to-valve latency median %.3f ms, p99 %.3f ms over %d ticks",
                 lat["median_ms"], lat["p99_ms"], report.timing["ticks"])
    try:
        store.save(dataclasses.replace(state, lifecycle_at_save=report.lifecycle))
    except OSError as exc:
        log.warning("state directory %s: %s", store.path, exc)
    if report.error:
        return 1
    script = report.script
    if script.get("state") == "failed":
        log.error("%s failed: %s", "job" if args.job else "moves", script.get("reason"))
        return 1
    return 0


def _recover_latch(args, settings, store):
    """The operator interface's latch store (beside the state file) and, with --zenoh, the
    e-stop or fault latch it kept before the restart (None: no latch). The interface comes up
    with that latch, and only an operator's reset clears it. Without --zenoh nothing latches
    or clears it: a latch saved is left for the next run that serves the operator."""
    from daemon.service.latch import LatchStore

    latch_store = LatchStore(store.directory, settings.machine.id)
    if not args.zenoh:
        if latch_store.path.exists():
            log.warning("state: %s: the operator interface's latch is saved there; this run without --zenoh neither "
                        "reads nor clears it", latch_store.path)
        return latch_store, None
    restored, notes = latch_store.recover()
    for line in notes:
        log.info("state: %s", line)
    if restored is not None:
        log.warning("state: %s latched before the restart (%s; by %s): the machine stays latched until an operator "
                    "resets it", restored["kind"].upper(), restored["reason"], restored["by"])
    return latch_store, restored


def _open_asbuilt(args, settings, site, cycle, store, state):
    """The work cycle's as-built writer, started (the cycle's terrain recovered from the store
    when it holds earlier work), and the state with the store's path. The store: --asbuilt,
    else the one the state file names, else asbuilt.sqlite in the state directory."""
    import dataclasses
    import time
    from pathlib import Path

    from daemon.service.asbuilt_writer import DEFAULT_NAME, AsBuiltWriter, StoreMismatchError

    if args.asbuilt:
        path, source = Path(args.asbuilt), "given by --asbuilt"
    elif state.as_built_path:
        path, source = Path(state.as_built_path), f"recovered from {store.path}"
    else:
        path, source = store.directory / DEFAULT_NAME, "the state directory's default"
    # The ticks' clock is the monotonic one; the store keeps wall-clock (UTC) seconds, which
    # stay in order across a reboot.
    offset_s = time.time() - time.monotonic()
    try:
        writer = AsBuiltWriter.for_cycle(cycle, path, settings.machine.id, site.site.zone, created_s=time.time(),
                                         t_offset_s=offset_s)
    except StoreMismatchError as exc:
        raise StoreMismatchError(f"{exc} (the store {source}; give --asbuilt NEW_FILE to start a new record "
                                 f"for this terrain)") from exc
    return writer, dataclasses.replace(state, as_built_path=str(path.resolve()))


def _serve(args, settings, site, operator, protection, cycle, asbuilt):
    """The service, until it stops; its report."""
    from daemon.app import serve

    async def main():
        stop = asyncio.Event()
        if args.duration is not None:
            asyncio.get_running_loop().call_later(args.duration, stop.set)
        finished = getattr(operator, "finished", None)
        exit_when = (lambda: operator.finished) if args.exit_when_done and finished is not None else None
        on_status = _job_status_writer(cycle, args.status) if cycle is not None and args.status else None
        return await serve(settings, site, operator, stop, exit_when=exit_when, protection=protection, cycle=cycle,
                           on_status=on_status, view_dir=args.view if cycle is not None else None, asbuilt=asbuilt)

    return asyncio.run(main())


def _job_status_writer(cycle, path: str):
    """An on_status hook that writes the cycle's status to `path` about once a second
    (atomically: a reader never sees half a file)."""
    import time

    from daemon.shared.files import write_text_atomic

    last = [0.0]

    def write(_controller) -> None:
        now = time.monotonic()
        if now - last[0] < 1.0:
            return
        last[0] = now
        write_text_atomic(path, json.dumps(cycle.status()))

    return write
