"""Run the chapter-5 methods on one data set and score each policy on the rig.

Methods (§5.3): ``ml`` (the model class fitted by ML, eq. 2.6), ``ml_trimmed`` (ML on the
data with the irrelevant region removed, mountain car only), ``rbms`` (Alg. 5 from θ_ML and
random restarts, scored by MFMC), ``tabular`` (ML counts on the planning grid) and ``true``
(the planner on the true, noise-free dynamics, where the rig has one). Every policy's true
return is the mean of real rollouts on the rig; its MFMC estimate from the same data is
recorded beside it.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np

from ground.batch.mfmc import MFMC
from ground.batch.planning import plan, value_iteration
from ground.batch.rbms import RBMS, RBMSConfig
from ground.batch.tabular import tabular_matrices
from ground.batch.transitions import Transitions
from harness.experiments.ch5_problems import Problem
from harness.experiments.ch5_stats import true_return

METHODS = ("ml", "ml_trimmed", "rbms", "tabular", "true")


@dataclass(frozen=True)
class Settings:
    """Sizes of one run. p = 10 is the thesis's (§5.3); the rest are our choices."""

    p: int = 10
    n_rollouts: int = 1000
    restarts: int = 4
    halvings: int = 6
    step_fraction: float = 0.25
    min_scale_fraction: float = 0.1
    patience: int = 30

    def as_dict(self) -> dict:
        return asdict(self)


def _score(problem: Problem, policy, mfmc: MFMC, starts: np.ndarray, n_rollouts: int,
           seed: int) -> dict:
    est = mfmc.evaluate(policy, starts)
    res = true_return(problem.truth, policy, n_rollouts, problem.task.horizon, seed,
                      problem.obs_map)
    res.update({"mfmc": est.value, "mfmc_se": est.standard_error})
    return res


def run_methods(problem: Problem, data: Transitions, seed: int, settings: Settings,
                methods: Sequence[str] = METHODS) -> dict:
    """Each method's θ (where it has one), true return, mean length and MFMC estimate."""
    rng = np.random.default_rng(seed + 7919)
    starts = problem.starts(settings.p, rng)
    mfmc = MFMC(data, settings.p, problem.task.horizon)
    roll_seed = seed + 104_729

    def planner(theta: np.ndarray):
        return problem.planner(theta, settings.patience)

    out: dict = {}
    theta_ml = problem.fit(data)
    for name in methods:
        t0 = time.perf_counter()
        theta = None
        extra: dict = {}
        if name == "ml":
            theta = theta_ml
            policy = planner(theta)
        elif name == "ml_trimmed":
            if problem.trim is None:
                continue
            theta = problem.fit(problem.trim(data))
            policy = planner(theta)
        elif name == "rbms":
            cfg = RBMSConfig(low=problem.box[0], high=problem.box[1],
                             step_fraction=settings.step_fraction, halvings=settings.halvings,
                             min_scale_fraction=settings.min_scale_fraction,
                             n_random_restarts=settings.restarts, seed=seed)
            rb = RBMS(planner, mfmc, starts, cfg).fit(theta_ml)
            theta, policy = rb.theta_, rb.policy_
            extra = {"n_plans": rb.n_plans_, "restarts": rb.restarts_}
        elif name == "tabular":
            policy = value_iteration(problem.task, tabular_matrices(problem.task, data),
                                     patience=settings.patience)
        elif name == "true":
            if problem.true_successor is None:
                continue
            policy = plan(problem.task, problem.true_successor, patience=settings.patience)
        else:
            raise ValueError(f"unknown method {name!r}")
        res = _score(problem, policy, mfmc, starts, settings.n_rollouts, roll_seed)
        res["theta"] = None if theta is None else [float(t) for t in theta]
        res["seconds"] = time.perf_counter() - t0
        res.update(extra)
        out[name] = res
    return out
