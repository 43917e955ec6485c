"""The hydro stand-in is outside the cart-pole class in a way that hurts ML (thesis §5.3.3)."""

from __future__ import annotations

import numpy as np

from harness.experiments import ch5_problems
from harness.experiments.ch5_stats import true_return


def test_ml_cartpole_policy_drops_the_plate_but_another_cartpole_model_does_better():
    problem = ch5_problems.hydro((7, 11, 11, 11), seed=0)
    data = problem.collect(316, seed=0)  # the thesis's 316 poor-controller episodes

    def time_up(theta) -> float:
        policy = problem.planner(np.asarray(theta, dtype=float), patience=30)
        return true_return(problem.truth, policy, 10, problem.task.horizon, 5)["length"]

    ml = time_up(problem.fit(data))
    other = time_up((1.0, 5.0, 5.0))  # a heavier, longer pole than ML's (m_p ≈ 0.007)
    assert ml < 150 and other > 400
