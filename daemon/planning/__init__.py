"""The seed's trajectory rules (sections 3.3-3.8), per operation mode of Fig. 4: from the
operator's pattern, start point and depth to a timed expected tip trajectory with the joint
targets that follow it. Pure maths: no I/O, no clock, no bus.

Entry points: `plan_pass` (one pass of a mode) -> `Plan`; `regenerate` (the operator changed
the depth mid-pass); `finish_here` (the operator ended the pass: curl and lift from here). Modules: `soil` (Table 2),
`excavation`, `shaping`, `traveling`, `loading` (the rules), `timing` (rate/acceleration
limits), `plan` (putting them together). The terrain and design polylines (`Polyline`) are
the shared layer's (`daemon.shared.geometry.profile`): the product model's sections make them too.
"""

from daemon.planning.errors import PlanningError
from daemon.planning.plan import MODES, Plan, PassRequest, Sample, finish_here, plan_pass, regenerate, remainder
from daemon.planning.soil import SOIL_CLASSES, SoilClass, soil_class
from daemon.shared.geometry.profile import Polyline, ProfileError, parse_polyline

__all__ = [
    "MODES",
    "Plan",
    "PassRequest",
    "PlanningError",
    "Polyline",
    "ProfileError",
    "SOIL_CLASSES",
    "Sample",
    "SoilClass",
    "finish_here",
    "parse_polyline",
    "plan_pass",
    "regenerate",
    "remainder",
    "soil_class",
]
