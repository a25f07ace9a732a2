"""The operator's job verbs and the work cycle: payloads <-> `daemon.cycle` requests, the
cycle's refusals as the interface's error codes, and what telemetry and events show of it.

Pure: no Zenoh, no threads, no clock. `daemon.operator.inbox` calls the `WorkCycle`
on the control tick with what `cycle_input` makes of a validated request; a client (the
demo's scripted operator, `daemon.operator.job_client`) builds its payloads from a job file
with `select_pattern_args` and `set_truck_args`, the inverse mapping.
"""

from __future__ import annotations

import math
from pathlib import Path, PurePosixPath
from typing import Any

from daemon.cycle.job import JobError, JobRequest, check_request
from daemon.cycle.planner import PLANNING
from daemon.cycle.survey import SurveyRequest
from daemon.shared.geometry.truck import TruckSpec
from daemon.operator import schema
from daemon.operator.schema import CommandError

# The verbs that act on the work cycle when one is wired (applied in the control tick).
CYCLE_VERBS = ("select_pattern", "set_depth", "set_truck", "set_unload_speed", "load_survey", "end_pass", "finish", "start",
               "stop")

# `daemon.cycle.job.JobError` codes -> the interface's stable codes; the cycle's own code is
# kept in the reply as `error.cycle_code`.
CYCLE_ERROR_CODES = {
    "BUSY": schema.E_STATE,  # select_pattern while a pass is under way
    "BAD_PHASE": schema.E_STATE,  # end_pass outside excavate, finish before the job's excavation is done
    "NO_PATTERN": schema.E_STATE,
    "NO_TRUCK": schema.E_STATE,  # start before set_truck
    "DONE": schema.E_STATE,  # start after the job is done: select a new pattern
    "NO_STATE": schema.E_STATE,  # no machine state (sensors) yet
    "NO_POSE": schema.E_STATE,  # no machine position (GNSS) yet
    "UNREACHABLE": schema.E_UNREACHABLE,
    "OUTSIDE_TERRAIN": schema.E_UNREACHABLE,
    "OUT_OF_RANGE": schema.E_INVALID,
    "BAD_VALUE": schema.E_INVALID,
    "BAD_MODE": schema.E_INVALID,  # e.g. "loading": not an excavation pattern
    "BAD_SOIL": schema.E_INVALID,
    "CANCELLED": schema.E_STATE,  # the plan being made was dropped (stop, a fault): nothing changed
    # load_survey's (daemon.shared.product_model.survey): the file, and where it lies
    "SURVEY_MISSING": schema.E_INVALID,
    "SURVEY_UNREADABLE": schema.E_INVALID,
    "SURVEY_OUTSIDE_SITE": schema.E_INVALID,
    "SURVEY_NO_OVERLAP": schema.E_INVALID,
    "SURVEY_LAYOUT": schema.E_INVALID,
    "SURVEY_TOO_LARGE": schema.E_INVALID,
    "SURVEY_OUTSIDE_DIR": schema.E_INVALID,  # a file that is not in the daemon's survey directory
    "NO_SURVEY_DIR": schema.E_STATE,  # a daemon without a survey directory
}


def refusal(verb: str, exc: JobError) -> CommandError:
    """The work cycle's refusal of `verb` as a coded CommandError (nothing was changed)."""
    return CommandError(CYCLE_ERROR_CODES.get(exc.code, schema.E_STATE), f"{verb}: {exc}", cycle_code=exc.code,
                        **getattr(exc, "detail", {}))


def job_request(args: dict[str, Any]) -> JobRequest:
    """select_pattern's validated arguments as the cycle's `JobRequest`."""
    start = args["start"]
    return JobRequest(args["mode"], start["x_m"], start["y_m"], start.get("h_m"), args.get("depth_m"), args["soil"],
                      args.get("tip_angle_rad"), args["advance"], args.get("extent_m"), args.get("auto_depth", False),
                      args.get("depth_min_m"), args.get("depth_max_m"))


def truck_spec(args: dict[str, Any]) -> TruckSpec:
    """set_truck's validated arguments as the cycle's `TruckSpec` (position: the bed centre
    and the ground under it; bed height_m: the floor above that ground)."""
    p, bed = args["position"], args["bed"]
    return TruckSpec(x_m=p["x_m"], y_m=p["y_m"], heading_rad=args["heading_rad"], ground_h_m=p["h_m"],
                     **{name: bed[key] for key, name in schema.BED_FIELDS.items()})


def survey_path(file: str, survey_dir: Path | None) -> Path:
    """load_survey's `file` as a path in the daemon's survey directory (`[service] survey_dir`):
    a file name or a relative path below it, never one that leads out of it (an absolute path,
    a `..`, a symbolic link pointing elsewhere); CommandError otherwise, or without a directory.
    Whether the file is there the reading says (SURVEY_MISSING)."""
    if survey_dir is None:
        raise CommandError(schema.E_STATE, "load_survey: this daemon has no survey directory to read from "
                                           "([service] survey_dir; `backhoe run` gives one)", cycle_code="NO_SURVEY_DIR")
    given = PurePosixPath(file)
    base = Path(survey_dir).resolve()
    if given.is_absolute() or ".." in given.parts:
        raise CommandError(schema.E_INVALID, f"load_survey: {file!r} is not a file name in the survey directory {base} "
                                             "(a name or a relative path below it; no absolute path, no ..)",
                           cycle_code="SURVEY_OUTSIDE_DIR")
    path = (base / given).resolve()
    if not path.is_relative_to(base):
        raise CommandError(schema.E_INVALID, f"load_survey: {file!r} leads out of the survey directory {base} (a symbolic "
                                             "link elsewhere)", cycle_code="SURVEY_OUTSIDE_DIR")
    return path


def cycle_input(verb: str, args: dict[str, Any], survey_dir: Path | None = None) -> Any:
    """What the cycle's method for `verb` takes, from the validated arguments; a request the
    cycle's own types refuse raises CommandError before anything is queued. `survey_dir`: where
    load_survey's files are (`survey_path`)."""
    try:
        if verb == "select_pattern":
            return job_request(args)
        if verb == "set_truck":
            truck = truck_spec(args)
            check_request(truck)
            return truck
    except JobError as exc:
        raise refusal(verb, exc) from exc
    if verb == "set_depth":  # the depth, and the automatic depth's keys given
        return args["depth_m"], {k: args[k] for k in schema.AUTO_DEPTH_KEYS if k in args}
    if verb == "set_unload_speed":
        return args["speed_pct"] / 100.0  # the cycle takes a share of the planned dump rate
    if verb == "load_survey":
        return SurveyRequest(str(survey_path(args["file"], survey_dir)), args.get("name"), args["las_axes"])
    if verb == "finish":
        return args["confirm"]
    return None


def apply(cycle, verb: str, value: Any, on_reply=None) -> dict[str, Any] | Any:
    """Call the work cycle's method for `verb` (on the control tick); its result dict, or
    CommandError with the cycle's refusal; or `PLANNING` when the verb's plan is being made
    beside the tick, the cycle then calling `on_reply(result, job_error)` on the tick once it
    is (see `daemon.cycle.cycle`)."""
    try:
        if verb == "select_pattern":
            return cycle.select_pattern(value, on_reply=on_reply)
        if verb == "set_truck":
            return cycle.set_truck(value)
        if verb == "set_depth":
            depth, job_changes = value
            return cycle.set_depth(depth, on_reply=on_reply, **job_changes)
        if verb == "set_unload_speed":
            return cycle.set_unload_speed(value)
        if verb == "load_survey":
            return cycle.load_survey(value, on_reply=on_reply)
        if verb == "end_pass":
            return cycle.end_pass(on_reply=on_reply)
        if verb == "finish":
            return cycle.finish(value, on_reply=on_reply)
        if verb == "start":
            return cycle.start()
        if verb == "stop":
            return cycle.stop()
    except JobError as exc:
        raise refusal(verb, exc) from exc
    raise CommandError(schema.E_UNKNOWN_VERB, f"cmd/{verb}: not a work-cycle verb")  # pragma: no cover


# ----------------------------------------------------------------------------------------
# A job file as a client's payloads (the inverse of job_request / truck_spec)


def select_pattern_args(job: JobRequest) -> dict[str, Any]:
    start: dict[str, Any] = {"x_m": job.x_m, "y_m": job.y_m}
    if job.h_m is not None:
        start["h_m"] = job.h_m
    out: dict[str, Any] = {"mode": job.mode, "start": start, "soil": job.soil, "advance": job.advance}
    if job.depth_m is not None:
        out["depth_m"] = job.depth_m
    if job.tip_angle_rad is not None:
        out["tip_angle_rad"] = job.tip_angle_rad
    if job.extent_m is not None:
        out["extent_m"] = job.extent_m
    if job.auto_depth:
        out["auto_depth"] = True
    for key in ("depth_min_m", "depth_max_m"):
        if getattr(job, key) is not None:
            out[key] = getattr(job, key)
    return out


def set_truck_args(truck: TruckSpec) -> dict[str, Any]:
    return {
        "position": {"x_m": truck.x_m, "y_m": truck.y_m, "h_m": truck.ground_h_m},
        "heading_rad": truck.heading_rad,
        "bed": {key: getattr(truck, name) for key, name in schema.BED_FIELDS.items()},
    }


# ----------------------------------------------------------------------------------------
# What the interface shows of the cycle

TRAJECTORY_POINTS = 40  # the current pass's tip path in telemetry, decimated to about this many


def cycle_view(cycle, t_s: float | None) -> dict[str, Any]:
    """The cycle's state for telemetry, replies and status (read on the control tick):
    `WorkCycle.status()` plus whether the work is under way and the depth in force."""
    return {
        **cycle.status(),
        "t_s": t_s,
        "started": bool(cycle.started),
        "parking": bool(cycle.parking),
        "finished": bool(cycle.finished),
        "current_depth_m": cycle.current_depth_m(),
        "cycles_completed": len(cycle.cycles),
        "mode": cycle.job.mode if cycle.job is not None else None,
    }


def loads_view(view: dict[str, Any], last_cycle: dict[str, Any] | None) -> dict[str, Any]:
    """Telemetry's `loads`: truck loads, m3 moved and remaining, the last completed cycle."""
    return {
        "truck_loads": view["loads"],
        "cycles_completed": view["cycles_completed"],
        "passes": view["passes"],
        "moved_m3": view["moved_m3"],
        "remaining_m3": view["remaining_m3"],
        "last_cycle": last_cycle,
    }


def trajectory_view(plan) -> dict[str, Any] | None:
    """The plan under way as telemetry's `trajectory` (body frame of the pass's boom plane):
    its mode, segments and tip path, decimated; None without a plan."""
    if plan is None:
        return None
    path = plan.path
    n = len(path)
    step = max(1, math.ceil(n / TRAJECTORY_POINTS))
    idx = list(range(0, n, step))
    if idx and idx[-1] != n - 1:
        idx.append(n - 1)
    t = plan.t_s
    return {
        "mode": plan.mode,
        "frame": "body",
        "duration_s": plan.duration_s,
        "segments": [{"name": name, "t_start_s": a, "t_end_s": b} for name, a, b in plan.segments()],
        "t_s": [float(t[i]) for i in idx],
        "x_m": [float(path.x_m[i]) for i in idx],
        "z_m": [float(path.z_m[i]) for i in idx],
    }


def cycle_event(event: dict[str, Any], passes: int) -> tuple[str, dict[str, Any]]:
    """One `WorkCycle.events` entry as (kind, data) for `backhoe/<m>/events`: `phase`
    (phase, previous, cycle, passes), `cycle_completed` (duration_s, volume_m3 and the
    cycle's record), the others under their own names (stalled, pattern_selected,
    truck_set, depth_set, pass_done, pass_ended, unloading_moved, survey_loaded, finishing_started, cycle_aborted,
    job_done)."""
    data = {k: v for k, v in event.items() if k != "event"}
    kind = event["event"]
    if kind == "cycle_done":
        data["volume_m3"] = data.get("cut_m3")
        return "cycle_completed", data
    if kind == "phase":
        data["passes"] = passes
    return kind, data
