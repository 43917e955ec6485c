"""ML fits (eq. 2.6) recover the parameters of data drawn from the model class itself."""

from __future__ import annotations

import numpy as np
import pytest

from ground.batch.models import CartPoleModel, MountainCarModel, fit_cartpole, fit_mountain_car
from ground.batch.transitions import Transitions
from kestrel.cli import InputError


def _data(model, states, actions, noise, rng):
    nxt = np.empty_like(states)
    for k in np.unique(actions):
        sel = actions == k
        nxt[sel] = model.successor(states[sel], int(k))
    vel = slice(1, 2) if states.shape[1] == 2 else slice(1, 3)
    nxt[:, vel] += rng.normal(0, noise, nxt[:, vel].shape)
    return Transitions(states, actions, -np.ones(len(states)), nxt, np.zeros(len(states), bool),
                       True)


def test_mountain_car_ml_recovers_theta():
    rng = np.random.default_rng(0)
    s = np.column_stack([rng.uniform(-1.2, 0.5, 4000), rng.uniform(-0.05, 0.05, 4000)])
    a = rng.integers(0, 2, 4000)
    true = MountainCarModel((-0.004, 2.5))
    fit = fit_mountain_car(_data(true, s, a, 1e-5, rng))
    assert fit.theta[0] == pytest.approx(-0.004, rel=0.02)
    assert fit.theta[1] == pytest.approx(2.5, rel=0.01)


def test_cartpole_ml_recovers_masses_and_length():
    rng = np.random.default_rng(1)
    s = np.column_stack([rng.uniform(-0.2, 0.2, 3000), rng.uniform(-1, 1, 3000),
                         rng.uniform(-2, 2, 3000)])
    a = rng.integers(0, 2, 3000)
    true = CartPoleModel((1.5, 0.7, 0.8))
    fit = fit_cartpole(_data(true, s, a, 0.0, rng), CartPoleModel((1.0, 1.0, 1.0)))
    np.testing.assert_allclose(fit.theta, (1.5, 0.7, 0.8), rtol=1e-3)
    with pytest.raises(InputError, match="3-dimensional"):
        fit_cartpole(_data(MountainCarModel((-0.0025, 3.0)), s[:, :2], a,
                           0.0, rng), CartPoleModel((1.0, 1.0, 1.0)))
