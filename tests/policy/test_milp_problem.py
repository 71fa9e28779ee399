"""One checked CoverageProblem serves every coverage solver."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from policy.milp import CoverageProblem, solve, solve_max_coverage


def test_build_checks_once_and_is_frozen() -> None:
    nodes = np.random.default_rng(3).uniform(0.0, 100.0, size=(8, 2))
    problem = CoverageProblem.build(nodes, 3, 12.0, spacing_m=5.0)
    assert problem.weights.tolist() == [1.0] * 8 and problem.uav_xy0 is None and problem.alpha == 0.0
    assert problem.cover().shape == (problem.grid.shape[0], 8)
    with pytest.raises(dataclasses.FrozenInstanceError):
        problem.num_uavs = 4  # type: ignore[misc]
    with pytest.raises(ValueError, match="uav_xy0"):
        CoverageProblem.build(nodes, 3, alpha=0.1)


@pytest.mark.parametrize("alpha", [0.0, 0.05])
def test_solve_on_a_problem_is_solve_max_coverage(alpha: float) -> None:
    rng = np.random.default_rng(5)
    nodes, xy0 = rng.uniform(0.0, 100.0, size=(10, 2)), rng.uniform(0.0, 100.0, size=(3, 2))
    a = solve(CoverageProblem.build(nodes, 3, 12.0, spacing_m=4.0, alpha=alpha, uav_xy0=xy0))
    b = solve_max_coverage(nodes, 3, 12.0, spacing_m=4.0, alpha=alpha, uav_xy0=xy0)
    assert a.status == b.status == "optimal"
    assert a.objective == b.objective and np.array_equal(a.sites_xy, b.sites_xy)
