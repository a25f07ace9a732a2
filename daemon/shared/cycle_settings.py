"""The machine file's ``[cycle]`` table: how the work cycle runs (docs/work-cycle.md)."""

from __future__ import annotations

from dataclasses import dataclass

from daemon.shared.settings_schema import setting


@dataclass(frozen=True, kw_only=True)
class CycleSettings:
    plan_rate_share: float = setting(
        0.7, doc="share of each joint's full-flow rate a planned pass is timed for: the rest is for feedback and the shared pump", gt=0.05, le=1.0)
    load_rate_share: float = setting(
        0.9, doc="... and the way to the truck and the dump (out of the ground: no soil to leave a margin for)", gt=0.05, le=1.0)
    swing_rate_share: float = setting(0.85, doc="share of the swing's full-flow rate a swing is planned for", gt=0.05, le=1.0)
    loaded_brake_share: float = setting(
        0.6, doc="share of the swing's max acceleration the loaded swing to the truck is planned to brake at: its motor turns "
                 "the payload's inertia too, and the loop needs the rest to catch up (the empty swing brakes at the full figure)",
        gt=0.05, le=1.0)
    slow_error_rad: float = setting(
        0.04, unit="rad", doc="a joint this far behind its reference slows the plan's clock ...", gt=0.0, le=1.0)
    stop_error_rad: float = setting(
        0.10, unit="rad", doc="... and this far behind stops it until the joint catches up (below safety.tracking_error_rad)", gt=0.0, le=1.0)
    slow_error_m: float = setting(0.02, unit="m", doc="the bucket tip this far from the plan's tip slows the plan's clock ...", gt=0.0, le=1.0)
    stop_error_m: float = setting(0.05, unit="m", doc="... and this far stops it", gt=0.0, le=2.0)
    stall_s: float = setting(1.5, unit="s", doc="a pass whose clock has stood this long is stalled: the operator is told (to change the depth)", gt=0.0, le=60.0)
    plan_late_s: float = setting(
        0.5, unit="s", doc="a plan the planner (beside the tick) has not made this long after it was asked for is late: the "
                           "cycle says so (event plan_late) and goes on waiting, the joints held where they are", gt=0.0, le=60.0)
    arrive_tolerance_rad: float = setting(0.02, unit="rad", doc="a swing or a pose is reached within this", gt=0.0, le=0.5)
    clearance_m: float = setting(0.3, unit="m", doc="the bucket keeps this far above the truck's sides and the terrain when it travels", ge=0.05, le=3.0)
    unload_positions: int = setting(3, doc="dump points spread front to rear over the truck bed", ge=1, le=9)
    unload_speed: float = setting(1.0, doc="default unloading speed, share of the planned dump rate (the operator sets it)", ge=0.1, le=1.0)
    min_cut_m: float = setting(0.05, unit="m", doc="terrain less than this above the design is finished (no further pass)", gt=0.0, le=1.0)
    finish_tolerance_m: float = setting(
        0.02, unit="m", doc="after the excavation, the finishing passes shape the terrain standing more than this above the design "
                            "(the operator confirms them: finish)", gt=0.0, le=0.5)
    region_half_width_m: float = setting(0.45, unit="m", doc="half width of the region dug from one standing point (about half the bucket width)", gt=0.05, le=5.0)
    max_passes: int = setting(60, doc="a job ends after this many passes even if the region is not finished", ge=1, le=10000)
