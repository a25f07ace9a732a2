"""Issue 25's matrix as a test: every pattern of the work cycle on both shipped machine
classes and three designs of the bench's own at an angle to the machine (`bench matrix`, whose
figures BENCHMARKS.md tabulates), short lockstep jobs (a 2 m stretch of the dig line each, run
until they end), two at once. What must hold on every one: no point of the true front goes
more than 5 cm below the machine's terrain outside the excavation while the bucket moves in
free air (the issue measured 0.35-0.66 m below on the trench at 60 deg), the true whole bucket
never more than 3 cm below the design, and each job ends done, with the region down to the
design or saying where the soil left is and why no pass takes it; a pattern refused at select
says why."""

from __future__ import annotations

import pytest

from bench.bench_matrix import (DESIGNS, MACHINES, OVERDIG_BOUND_M, TOLERANCE_M, cases, ending, refused_at_select,
                                run_cases)


@pytest.fixture(scope="module")
def matrix() -> dict[tuple[str, str], list[dict]]:
    """Every case's result, by machine and design."""
    out: dict[tuple[str, str], list[dict]] = {}
    for r in run_cases(cases(), 2):
        out.setdefault((r["machine"], r["design"]), []).append(r)
    return out


@pytest.mark.timeout(1500)
@pytest.mark.parametrize("design", list(DESIGNS))
@pytest.mark.parametrize("machine", list(MACHINES))
def test_every_pattern_ends_without_ploughing_or_over_dig_on_either_machine_and_any_design(matrix, machine, design):
    ran = 0
    for r in matrix[(machine, design)]:
        mode = r["mode"]
        if refused_at_select(r):
            assert "UNREACHABLE" in r["reason"] and " pass" in r["reason"], (mode, r["reason"])  # refused, with why
            continue
        ran += 1
        assert r["below_ground_cm"] <= 100.0 * TOLERANCE_M, (mode, r["below_ground_cm"])
        assert r["overdig_cm"] <= 100.0 * OVERDIG_BOUND_M, (mode, r["overdig_cm"])
        assert ending(r) is not None, (mode, r["state"], r["reason"])  # done, or says where the soil left is and why
    assert ran >= 3, "the digging patterns at least ran"
