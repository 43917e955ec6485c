"""SRM and MR on estimators whose answer is known, and once end to end with MFMC."""

from __future__ import annotations

import itertools
from types import SimpleNamespace

import numpy as np
import pytest

from firmware_sim.rigs.toy1d import Toy1DEnv
from ground.batch.collect import collect
from ground.batch.mfmc import MFMC, MFMCConfig
from ground.batch.srm import MR, SRM, PolicyStructure, RBFBasis, SearchConfig

# one basis function at 0 with a = θ there: the policy's value at s = 0 reveals θ
BASIS = RBFBasis(np.zeros((1, 1)), np.ones(1), 0.5)
FAST = SearchConfig(n_restarts=12, n_local=1, local_rounds=12, local_moves=2, sup_rounds=8,
                    sup_moves=2)


class LinearLoss:
    """ℓ_n(θ) = c_n + x_n·θ, returns G = −ℓ in [−1, 0]: sup_θ∈box |σ·ℓ − σ·ℓ(0)| is
    cap·‖Xᵀσ‖₁ in closed form."""

    def __init__(self, n: int, dim: int, seed: int):
        rng = np.random.default_rng(seed)
        self.c = rng.uniform(0.4, 0.6, n)
        self.x = rng.uniform(-0.1, 0.1, (n, dim))
        self.basis = RBFBasis(np.eye(dim) * 50, np.ones(dim), 0.5)  # far apart: a_j = θ_j

    def evaluate(self, policy, start_states):
        theta = np.array([policy(self.basis.centres[j:j + 1])[0, j]
                          for j in range(self.x.shape[1])])
        return SimpleNamespace(episode_returns=-(self.c + self.x @ theta), dispersion=None)


def test_searched_supremum_reaches_the_closed_form():
    est = LinearLoss(n=10, dim=2, seed=1)
    st = PolicyStructure.capped(est.basis, [0.0, 1.0], -np.ones(2), np.ones(2))
    search = SearchConfig(n_restarts=12, n_local=1, local_rounds=12, local_moves=4,
                          sup_rounds=12, sup_moves=4)
    srm = SRM(st, (-1.0, 0.0), n_sign_draws=8, search=search, seed=3)
    srm.fit(est, np.zeros((10, 2)))
    n = 10
    closed = (2 / n) * np.abs(srm.signs_ @ est.x).sum(axis=1)  # cap = 1
    found = srm.classes_[1].rademacher_per_draw
    assert np.all(found <= closed + 1e-9)
    np.testing.assert_allclose(found, closed, rtol=0.05)
    assert srm.classes_[0].terms.rademacher_normalised == 0.0  # centred on θ = 0
    # exact expectation over all 2^10 signs vs the 8-draw Monte Carlo: same order
    exact = np.mean([(2 / n) * np.abs(np.array(s) @ est.x).sum()
                     for s in itertools.product((-1, 1), repeat=n)])
    assert abs(found.mean() - exact) < 0.5 * exact


class NoisyReturns:
    """G_n(θ) = −0.5 + 0.2θ + 0.25 sin(8θ + φ_n): the best policy of the large class (θ = 1)
    is 0.2 better than the small class's (θ = 0), and the per-episode wiggle lets a large
    class fit noise when there are few episodes."""

    def __init__(self, n: int, seed: int):
        self.phase = np.random.default_rng(seed).uniform(0, 2 * np.pi, n)

    def evaluate(self, policy, start_states):
        theta = float(policy(np.zeros((1, 1)))[0, 0])
        g = -0.5 + 0.2 * theta + 0.25 * np.sin(8 * theta + self.phase)
        return SimpleNamespace(episode_returns=g, dispersion=None)


@pytest.mark.parametrize(("n", "expect_k"), [(3, 0), (3000, 1)])
def test_srm_picks_small_class_on_tiny_data_and_large_class_on_large_data(n, expect_k):
    st = PolicyStructure.capped(BASIS, [0.0, 1.0], [-1.0], [1.0])
    srm = SRM(st, (-1.0, 0.0), n_sign_draws=10, search=FAST, seed=0)
    srm.fit(NoisyReturns(n, seed=7), np.zeros((n, 1)))
    assert srm.k_ == expect_k
    r = [c.terms.rademacher_normalised for c in srm.classes_]
    assert r[1] > r[0]
    bounds = [c.terms.bound for c in srm.classes_]
    assert bounds[srm.k_] == max(bounds)


def test_mr_maximises_the_estimate_over_the_largest_class():
    st = PolicyStructure.capped(BASIS, [0.0, 1.0], [-1.0], [1.0])
    est = NoisyReturns(3, seed=7)
    mr = MR(st, (-1.0, 0.0), search=FAST, seed=0).fit(est, np.zeros((3, 1)))
    grid = np.linspace(-1, 1, 2001)
    best = max(est.evaluate(st[1].policy([t]), None).episode_returns.mean() for t in grid)
    assert mr.value_ >= best - 0.01
    assert mr.value_ > est.evaluate(st[1].policy([0.0]), None).episode_returns.mean()


def test_srm_end_to_end_on_the_toy_with_mfmc():
    env = Toy1DEnv()
    data = collect(env, None, 60, seed=2)
    cfg = MFMCConfig(state_low=[-1.0], state_high=[1.0], action_low=[-0.5], action_high=[0.5])
    mfmc = MFMC(data, 6, env.horizon, config=cfg)
    st = PolicyStructure.capped(RBFBasis.grid([-1], [1], [4]), [0, 0.25, 0.5], [-0.5], [0.5])
    small = SearchConfig(n_restarts=6, n_local=1, local_rounds=2, local_moves=4, sup_rounds=1,
                         sup_moves=4)
    srm = SRM(st, env.return_range, n_sign_draws=4, search=small, seed=1)
    srm.fit(mfmc, np.zeros((6, 1)))
    r = [c.terms.rademacher_normalised for c in srm.classes_]
    assert r == sorted(r) and r[0] == 0.0
    for c in srm.classes_:
        assert c.terms.bound < c.terms.v_mfmc
        assert np.abs(c.theta).max() <= st[c.k].cap
    assert srm.policy_(np.zeros((3, 1))).shape == (3, 1)
