"""GP-per-action model and RBMS by data removal (§5.4): moves only keep improvements."""

from __future__ import annotations

import numpy as np
from threadpoolctl import threadpool_limits

from ground.batch.bnp_rbms import DataRemovalRBMS, RemovalConfig
from ground.batch.gp_model import fit_gp_model
from ground.batch.mfmc import MFMC
from ground.batch.transitions import Transitions


def _data():
    """A 1-D world: action 1 moves +0.1, except for x > 0.5 where the data say it moves back."""
    rng = np.random.default_rng(0)
    s = rng.uniform(0, 1, (80, 1))
    a = rng.integers(0, 2, 80)
    step = np.where(a == 1, np.where(s[:, 0] > 0.5, -0.1, 0.1), 0.0)
    nxt = s + step[:, None]
    rew = np.where(nxt[:, 0] > 0.45, 1.0, 0.0)
    return Transitions(s, a, rew, nxt, np.zeros(80, bool), True)


def test_gp_model_fits_each_action_and_predicts_displacements():
    data = _data()
    with threadpool_limits(1):
        m = fit_gp_model(data, 2)
        mean, sd = m.predict(np.array([[0.2]]), 1)
    assert abs(mean[0, 0] - 0.1) < 0.02 and np.all(sd < 0.05)
    assert sum(len(r) for r in m.rows) == 80


def test_data_removal_keeps_only_improving_moves():
    data = _data()

    def planner(model):
        def policy(states):  # go right while the model says right increases x
            return (model.successor(states, 1)[:, 0] > states[:, 0]).astype(int)
        return policy

    with threadpool_limits(1):
        m = fit_gp_model(data, 2)
        mf = MFMC(data, 4, 5)
        rb = DataRemovalRBMS(data, 2, planner, mf, np.full((4, 1), 0.3),
                             RemovalConfig(n_moves=8, seed=1, min_kept=5)).fit(m)
    accepted = [t["value"] for t in rb.trace_ if t["accepted"]]
    assert accepted == sorted(accepted) and rb.estimate_.value == accepted[-1]
    kept = [t["kept"] for t in rb.trace_ if t["accepted"]]
    assert kept == sorted(kept, reverse=True) and rb.keep_.sum() == kept[-1]
