"""Planning: IK time per call and trajectory generation time per pass (medians)."""

from __future__ import annotations

import statistics
import time

from bench import Figure


def _median_time(fn, repeats: int, inner: int) -> float:
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(inner):
            fn()
        samples.append((time.perf_counter() - t0) / inner)
    return statistics.median(samples)


def run(quick: bool) -> list[Figure]:
    from daemon.shared import settings
    from daemon.shared.geometry import kinematics as kin
    from daemon.planning import plan_pass

    machine = settings.load_file()
    g, j = machine.geometry, machine.joints
    # A spread of reachable targets, so that the figure is not one lucky pose.
    targets = [kin.forward(b, a, k, g) for b in (-0.4, 0.0, 0.4) for a in (-2.2, -1.5, -0.9) for k in (-1.8, -0.9, 0.0)]

    def ik_all():
        for x, z, phi in targets:
            kin.inverse(x, z, phi, g, j)

    repeats = 5 if quick else 21
    ik_s = _median_time(ik_all, repeats, 40 if quick else 400) / len(targets)
    fk_s = _median_time(lambda: [kin.forward(-0.4, -1.5, -0.9, g) for _ in range(100)], repeats, 20 if quick else 200) / 100
    figures = [
        Figure("IK per call (analytic, limits checked), median", ik_s * 1e6, "us", "< 20 us"),
        Figure("FK per call, median", fk_s * 1e6, "us"),
    ]
    passes = [
        ("upward", 7.0, 0.4),
        ("downward", 7.0, 0.3),
        ("trench", 6.5, 0.5),
        ("cut-slope", 6.5, 0.5),
        ("embankment-slope", 6.0, 0.5),
        ("floor", 7.0, 0.3),
        ("loading", 6.5, 0.6),
    ]
    for mode, x, depth in passes:
        plan_pass(mode, x, depth, None, None, None, machine)  # warm up
        t = _median_time(lambda: plan_pass(mode, x, depth, None, None, None, machine), 5 if quick else 15, 1 if quick else 4)
        plan = plan_pass(mode, x, depth, None, None, None, machine)
        figures.append(Figure(f"plan {mode} pass ({len(plan)} samples, {plan.duration_s:.1f} s), median", t * 1e3, "ms", "< 5 ms"))
    plan = plan_pass("upward", 7.0, 0.4, None, None, None, machine)
    t0, t1 = next((a, b) for name, a, b in plan.segments() if name == "pull")
    from daemon.planning import regenerate

    t = _median_time(lambda: regenerate(plan, t0 + 0.3 * (t1 - t0), 0.3), 5 if quick else 15, 1 if quick else 4)
    figures.append(Figure("regenerate an upward pass mid-pull (depth 0.4 -> 0.3 m), median", t * 1e3, "ms", "< 5 ms"))
    return figures
