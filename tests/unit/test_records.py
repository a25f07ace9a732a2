"""The work cycle's records (`daemon.cycle.records`) on made-up paths."""

from __future__ import annotations

import types

import numpy as np

from daemon.cycle.records import path_distance_m, path_steps


def test_the_contour_error_from_the_path_s_steps_kept_is_the_one_worked_out_each_time():
    """The tracking's contour error (`path_distance_m`, every tick of a pass along the design)
    reads the path's steps kept for the plan (`path_steps`) where the caller has them: for
    random paths (one sample, a repeated sample, windows at both ends) and tips, the same
    figure to the bit as the steps worked out from the window itself."""
    rng = np.random.default_rng(3)
    for _ in range(300):
        n = int(rng.integers(1, 600))
        x, z = np.cumsum(rng.uniform(0.0, 0.03, n)), np.cumsum(rng.normal(0.0, 0.01, n))
        if n > 5:
            x[3], z[3] = x[2], z[2]  # a step of no length
        path = types.SimpleNamespace(x_m=x, z_m=z)
        steps = path_steps(path)
        for _ in range(20):
            i, tip_x, tip_z = int(rng.integers(0, n)), rng.uniform(0.0, 10.0), rng.normal(0.0, 0.3)
            assert path_distance_m(path, i, tip_x, tip_z, steps=steps) == path_distance_m(path, i, tip_x, tip_z)
