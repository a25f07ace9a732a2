"""The telemetry sample an operator interface publishes on ``backhoe/<m>/state``
(docs/operator-api.md "Telemetry"): `telemetry(inbox, settings, seq)`.

Zenoh-free: a JSON-able dict of the last tick and the operator's intent, built from an
`OperatorInbox`; `daemon.operator.server` publishes it at its telemetry rate.
"""

from __future__ import annotations

import time
from typing import Any

from daemon.shared.geometry import frames, kinematics
from daemon.operator import schema
from daemon.operator.inbox import OperatorInbox


def telemetry(inbox: OperatorInbox, settings, seq: int) -> dict[str, Any]:
    """The `state` sample: versioned JSON of the last tick and the operator's intent."""
    status = inbox.status()
    result = inbox.last_result()
    view = status["cycle"]
    out: dict[str, Any] = {
        "v": schema.VERSION,
        "machine": inbox.machine_id,
        "seq": seq,
        "stamp_unix_s": time.time(),
        "lifecycle": status["lifecycle"],
        # the work cycle's phase (select, travel, ..., done) when one is wired, else the run state
        "phase": view["phase"] if view is not None else status["run"],
        "operator": {k: status[k] for k in ("enabled", "run", "hold", "hold_reason", "estop", "estop_reason", "controller", "operators")},
        "intent": status["intent"],
        "cycle": view,  # the work cycle's state (work.cycle_view), null without one
        "joints": None,
        "targets_rad": None,
        "flow_pct": None,
        "tip_body": None,
        "tip_site": None,
        "machine_pose": None,
        "gnss": None,
        "trajectory": inbox.trajectory(),  # the pass under way (work.trajectory_view), null without
        "loads": inbox.loads(),  # truck loads and volumes (work.loads_view), null without a work cycle
        "faults": [],
        "alarm": None,
    }
    if result is None:
        return out
    out["t_s"] = result.state.t_s if result.state is not None else None
    out["targets_rad"] = dict(result.targets_rad)
    out["flow_pct"] = dict(result.flow_pct)
    out["faults"] = list(result.faults)
    out["alarm"] = result.alarm
    state = result.state
    if state is not None and state.joints:
        out["joints"] = {n: {"angle_rad": e.angle_rad, "rate_rad_s": e.rate_rad_s} for n, e in state.joints.items()}
        j = state.joints
        tip = getattr(state, "tip_body", None)  # the estimator's, when it gives one
        site = getattr(state, "tip_site", None)
        if tip is None and all(n in j for n in kinematics.FRONT_JOINTS) and settings is not None:
            tip = kinematics.forward(j["boom"].angle_rad, j["arm"].angle_rad, j["bucket"].angle_rad, settings.geometry)
        if tip is not None:
            out["tip_body"] = {"x_m": tip.x_m, "z_m": tip.z_m, "phi_rad": tip.phi_rad}
            pose = state.pose
            if site is None and pose is not None and settings is not None:
                mp = frames.MachinePose(pose.x_m, pose.y_m, pose.h_m, pose.heading_rad,
                                        j["swing"].angle_rad if "swing" in j else 0.0, state.pitch_rad, state.roll_rad)
                site = frames.tip_pose(tip.x_m, tip.z_m, tip.phi_rad, mp, settings.geometry)
        if site is not None:
            out["tip_site"] = {"x_m": site.x_m, "y_m": site.y_m, "h_m": site.h_m,
                               "azimuth_rad": site.azimuth_rad, "elevation_rad": site.elevation_rad}
        out["machine_pose"] = {"pitch_rad": state.pitch_rad, "roll_rad": state.roll_rad, "tilt_known": state.tilt_known}
        if state.pose is not None:
            p = state.pose
            out["machine_pose"].update({"x_m": p.x_m, "y_m": p.y_m, "h_m": p.h_m, "heading_rad": p.heading_rad})
            out["gnss"] = {"fix": p.fix, "design_ok": p.design_ok, "reason": p.reason, "age_s": p.age_s,
                           "std_xy_m": p.std_xy_m, "std_h_m": p.std_h_m}
    return out
