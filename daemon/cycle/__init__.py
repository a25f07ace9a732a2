"""The work cycle of seed section 2.3 and Table 1: six phases, the operator's decisions and
the machine's, run by a phase machine on the control tick.

- `phases`: the phases and Table 1's role assignment (who decides what in each);
- `job`: what the operator asks for (pattern, start point, depth, soil) with the bounds of
  each figure, and the check of a request against them (the truck it asks for is
  `daemon.shared.geometry.truck.TruckSpec`);
- `site`: the machine's model of the work: design, present terrain lowered by every pass,
  the region dug from this standing point, volumes and the next start point;
- `cycle`: `WorkCycle`, the phase machine: plans each pass (`daemon.planning`), swings in the
  site frame (seed 3.1), follows the plan on a clock that slows when the joints fall behind,
  and hands the control tick a joint reference (angle and rate) per joint; it composes:
  - `clock`: the plan's clock and the stall watch;
  - `swing`: the swing's target, its ramp toward it and the gate it waits behind near the
    truck;
  - `loading`: the truck, its exclusion zones, the way to the dump kept clear of them, and
    where the swing may turn near the truck;
  - `start`: the passes planned from a start point and the search for the next one, within
    the machine's reach;
  - `records`: the cycles done, the passes as planned, the tracking error, the swept cutting
    edge and the finished passes handed to the as-built record;
  - `machine`: the body frame at another swing and the joints the plans are timed for;
  - `survey`: a new survey of the present terrain (the operator's `load_survey`), read beside
    the tick and taken in on it;
- `planner`: planning beside the tick: the planners, the ticket, and the cycle's side of the
  hand-off (`PlanAsker`, `PLANNING`);
- `operator`: `CycleOperator`, the command source that puts an operator's commands and the
  work cycle's references together for `daemon.loop.Controller`, and `JobScript`, the demo's
  scripted operator for a whole job;
- `report`: the cycle's own account of a job for the run reports, and the planned passes and
  the design written for the 3D view;
The machine file's ``[cycle]`` table is the shared layer's (`daemon.shared.cycle_settings`).

Everything but `operator` and `report` is pure (no clock, no bus); `operator` only reads the
tick results, and `report.write_view_inputs` writes the 3D view's files.
docs/work-cycle.md is the reference.
"""
