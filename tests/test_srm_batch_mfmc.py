"""The batched multi-policy MFMC gives exactly the numbers of one MFMC call per policy."""

from __future__ import annotations

import numpy as np
import pytest

from firmware_sim.rigs.intruder import IntruderEnv
from firmware_sim.rigs.pendulum import PendulumEnv
from firmware_sim.rigs.toy1d import Toy1DEnv
from ground.batch.collect import collect
from ground.batch.mfmc import MFMC, Lipschitz, MFMCConfig
from ground.batch.srm import PolicyStructure, RBFBasis
from ground.batch.srm.batch_mfmc import PolicyBatchMFMC, supports_batch
from kestrel.cli import InputError


def _setup(env, basis, cap, n_data, n_tilde):
    data = collect(env, None, n_data, seed=4)
    obs, act = env.observation_space, env.action_space
    cfg = MFMCConfig(state_low=obs.low, state_high=obs.high, action_low=act.low,
                     action_high=act.high)
    mfmc = MFMC(data, n_tilde, env.horizon, config=cfg)
    cls = PolicyStructure.capped(basis, [0.0, cap], act.low, act.high)[1]
    starts = env.reset_batch(n_tilde, np.random.default_rng(5))
    return mfmc, cls, starts


@pytest.mark.parametrize("domain", ["toy", "pendulum", "intruder"])
def test_batch_equals_one_call_per_policy(domain):
    if domain == "toy":  # identical starts: every episode wants the same transitions
        mfmc, cls, starts = _setup(Toy1DEnv(), RBFBasis.grid([-1], [1], [4]), 0.5, 60, 6)
    elif domain == "pendulum":  # terminal transitions end stitched episodes early
        basis = RBFBasis.grid([-np.pi / 2, -3.0], [np.pi / 2, 3.0], [3, 3])
        mfmc, cls, starts = _setup(PendulumEnv(), basis, 50.0, 60, 6)
    else:
        basis = RBFBasis.grid([-1, -1], [1, 1], [2, 2],
                              projection=np.array([[-1.0, 0], [0, -1], [1, 0], [0, 1]]))
        mfmc, cls, starts = _setup(IntruderEnv(), basis, 0.1, 40, 4)
    thetas = np.vstack([np.zeros(cls.n_params), cls.sample(9, np.random.default_rng(6))])
    got = PolicyBatchMFMC(mfmc).returns(cls, thetas, starts)
    want = np.array([mfmc.evaluate(cls.policy(t), starts).episode_returns for t in thetas])
    np.testing.assert_array_equal(got, want)
    assert len(np.unique(got.sum(axis=1))) > 1  # the policies do differ


def test_batch_refuses_what_it_does_not_handle():
    mfmc, _, _ = _setup(Toy1DEnv(), RBFBasis.grid([-1], [1], [4]), 0.5, 20, 2)
    assert supports_batch(mfmc)
    lip = MFMC(mfmc.data, 2, 10, config=MFMCConfig(lipschitz=Lipschitz(1.0, 5.0, 1.0)))
    assert not supports_batch(lip)
    with pytest.raises(InputError):
        PolicyBatchMFMC(lip)
    assert not supports_batch(MFMC(mfmc.data, 2, 10, config=MFMCConfig(history=1)))
