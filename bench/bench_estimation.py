"""Estimation: cost per control tick of all filters, and their error and lag against the
simulator's truth (lockstep, 20 s of joint moves and swings, shipped noise figures).

The lag of an estimate is the delay that best lines it up with the truth (the shift, in
1 ms steps up to 50 ms, that minimises the RMS difference); the RMS error is taken at zero
shift, at the tick's time, which is what the controller uses.
"""

from __future__ import annotations

import math
import time

import numpy as np

from bench import Figure


def run(quick: bool) -> list[Figure]:
    from daemon.shared import settings as machine
    from daemon.lockstep import run_lockstep
    from daemon.operator.script import Move, ScriptedOperator
    from sim import settings as sim_config

    st, sim_st = machine.load_file(), sim_config.load_file()
    moves = [
        Move(boom_rad=0.5, arm_rad=-1.3, bucket_rad=-0.6, swing_rad=1.2, hold_s=0.3),
        Move(boom_rad=0.1, arm_rad=-2.0, bucket_rad=-1.8, swing_rad=-0.8, hold_s=0.3),
    ] * (1 if quick else 3)
    op = ScriptedOperator(moves, keep_holding=True)
    cost = {"update_s": 0.0, "state_s": 0.0, "ticks": 0}
    truth_t: list[float] = []
    truth: dict[str, list[float]] = {n: [] for n in ("boom", "arm", "bucket", "swing")}
    est_t: list[float] = []
    est: dict[str, list[float]] = {n: [] for n in truth}
    pose_err: list[tuple[float, float]] = []
    wrapped = {}

    def on_step(t, ctl, sim):
        if not wrapped:
            estimator = ctl.estimator
            state_at = estimator.state_at

            def timed(update):
                def timed_update(*args):
                    t0 = time.perf_counter()
                    update(*args)
                    cost["update_s"] += time.perf_counter() - t0
                return timed_update

            def timed_state(t_s):
                t0 = time.perf_counter()
                out = state_at(t_s)
                cost["state_s"] += time.perf_counter() - t0
                cost["ticks"] += 1
                return out

            for name in ("on_encoder", "on_slope", "on_gnss_rapid", "on_gnss_position", "on_gnss_heading"):
                setattr(estimator, name, timed(getattr(estimator, name)))
            estimator.state_at = timed_state
            wrapped["done"] = True
        body = sim.body_angles()
        truth_t.append(t)
        for n in truth:
            truth[n].append(body[n])
        last = ctl.last
        if last is not None and last.state is not None and round(t * 1000) % 10 == 0 and len(last.state.joints) == 4:
            est_t.append(t)
            for n in est:
                est[n].append(last.state.joints[n].angle_rad)
            pose = last.state.pose
            if pose is not None:
                true_pose = sim.machine_pose()
                pose_err.append((math.hypot(pose.x_m - true_pose.x_m, pose.y_m - true_pose.y_m), math.remainder(pose.heading_rad - true_pose.heading_rad, 2 * math.pi)))

    run_lockstep(st, sim_st, op, 8.0 if quick else 20.0, on_step=on_step)
    figures = [
        Figure("all filters: cost per control tick (updates + estimate)", 1e6 * (cost["update_s"] + cost["state_s"]) / cost["ticks"], "us", "< 200 us"),
    ]
    tt = np.asarray(truth_t)
    te = np.asarray(est_t) - 0.0
    for n in ("boom", "arm", "bucket", "swing"):
        e = np.asarray(est[n])
        tr = np.asarray(truth[n])
        if n == "swing":
            e = np.unwrap(e)
            tr = np.unwrap(tr)
        rms = math.sqrt(float(np.mean((e - np.interp(te, tt, tr)) ** 2)))
        shifts = np.arange(0, 51) * 1e-3
        lag = shifts[int(np.argmin([np.mean((e - np.interp(te - s, tt, tr)) ** 2) for s in shifts]))]
        figures.append(Figure(f"{n}: RMS error against truth", rms * 1e3, "mrad"))
        figures.append(Figure(f"{n}: lag behind truth", lag * 1e3, "ms"))
    if pose_err:
        errs = np.asarray(pose_err[len(pose_err) // 4 :])
        figures.append(Figure("machine pose: horizontal RMS error (after 25 % of the run)", 1e3 * math.sqrt(float(np.mean(errs[:, 0] ** 2))), "mm"))
        figures.append(Figure("machine pose: heading RMS error", 1e3 * math.sqrt(float(np.mean(errs[:, 1] ** 2))), "mrad"))
    return figures
