"""The supervisor's stuck-valve check (`VALVE_DISAGREES`) on the Auxiliary Valve Estimated
Flow as ISO 11783-7 signs it: each port's flow out positive, returning negative."""

from __future__ import annotations

import math
from types import SimpleNamespace

import pytest

from daemon.safety.supervisor import Supervisor
from drivers.readings import FailSafeMode, LimitStatus, ValveFlowEstimate, ValveState


def disagreements(settings, commanded_pct: float, extend_pct: float, retract_pct: float) -> list[str]:
    """The VALVE_DISAGREES alarms of the boom's valve after it has reported
    (`extend_pct`, `retract_pct`) for 1 s against `commanded_pct` sent."""
    sup = Supervisor(settings)
    joints = settings.joints
    middle = {name: (getattr(joints, name).min_rad + getattr(joints, name).max_rad) / 2.0 for name, _ in joints.items()}
    sup.note_sent({name: (commanded_pct if name == "boom" else 0.0) for name in middle})
    state = ValveState.EXTEND if extend_pct > 0.0 else ValveState.RETRACT if retract_pct > 0.0 else ValveState.BLOCK
    estimate = ValveFlowEstimate(joints.boom.valve, extend_pct, retract_pct, state, FailSafeMode.BLOCK,
                                 LimitStatus.NOT_LIMITED, 31, 0.0, 0.0)  # fmt: skip
    sensors = SimpleNamespace(valve_flows={joints.boom.valve: estimate})
    codes = []
    for t_s in (0.0, 0.5, 1.0):
        alarms = sup.after_control(middle, middle, {}, {name: 0.0 for name in middle}, sensors, False, t_s)
        codes = [a.code for a in alarms if a.code == "VALVE_DISAGREES"]
    return codes


@pytest.mark.parametrize(
    ("commanded", "extend", "retract"),
    [
        (40.0, 40.0, -40.0),  # the flow out of the extend port returns through the retract port
        (40.0, 40.0, 0.0),  # a valve that leaves the returning flow at 0
        (-40.0, -40.0, 40.0),
        (-40.0, math.nan, 40.0),
        (0.0, 0.0, 0.0),
    ],
)
def test_a_valve_that_does_as_commanded_agrees(settings, commanded, extend, retract) -> None:
    assert disagreements(settings, commanded, extend, retract) == []


@pytest.mark.parametrize(
    ("commanded", "extend", "retract"),
    [(40.0, 0.0, 0.0), (40.0, -40.0, 40.0), (0.0, 60.0, -60.0), (-40.0, 0.0, math.nan)],
)
def test_a_valve_that_does_otherwise_disagrees(settings, commanded, extend, retract) -> None:
    assert disagreements(settings, commanded, extend, retract) == ["VALVE_DISAGREES"]
