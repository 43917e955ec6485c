"""Life-stage table q(j | l, c) (eq. 4.9 over a behaviour's members of about the pack's age),
the HMM filter that uses it, and the PIT recalibration of the nested protocol."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from onboard.health.calibration import coverage, pit, pit_map, pit_recalibrate
from onboard.health.filters import LifeModel, hmm_filter
from onboard.health.stages import StageTable


def _table(sigma_age: float = 1.0) -> tuple[LifeModel, StageTable]:
    # behaviour 0: young members far from death and old members near death (pooled stages)
    z = np.array([0, 0, 0, 0, 1, 1, 1])
    age = np.array([1, 1, 6, 6, 1, 3, 6])
    rem = np.array([5, 6, 0, 1, 2, 3, 4])
    g = 8
    st = StageTable(z, age, rem, n_behaviours=2, alpha=0.5, size=g, sigma_l=1.0,
                    sigma_age=sigma_age)
    rng = np.random.default_rng(5)
    life = rng.random((3, g)) + 0.05
    life /= life.sum(axis=1, keepdims=True)
    w = np.array([4, 3, 0.5]) / 7.5
    total = rng.random(g) + 0.05
    return LifeModel(life, w, total / total.sum()), st


def test_stage_table_separates_life_stages() -> None:
    _, st = _table()
    young, old = st.behaviour_given_life(1), st.behaviour_given_life(6)
    assert young.shape == (3, 8)
    np.testing.assert_allclose(young.sum(axis=0), 1.0)
    # behaviour 0 at l = 5: its young members; at age 6 nobody of behaviour 0 has l = 5
    assert young[0, 5] > 0.9 and old[0, 5] < young[0, 5] / 10
    assert old[0, 0] > 0.5


def test_wide_age_kernel_is_the_age_free_table() -> None:
    """σ_c → ∞: q(j | l, c) → w_j p(l | j) / Σ_k w_k p(l | k) (eq. 4.9, no age)."""
    z = np.repeat([0, 1], 50)
    rng = np.random.default_rng(0)
    rem = np.concatenate([rng.integers(60, 90, 50), rng.integers(110, 140, 50)])
    age = rng.integers(0, 300, 100)
    g, alpha = 200, 0.7
    st = StageTable(z, age, rem, n_behaviours=2, alpha=alpha, size=g, sigma_l=5.0,
                    sigma_age=1e7)
    hist = np.zeros((3, g))
    np.add.at(hist, (z, rem), 1.0)
    hist[2] = hist[:2].sum(axis=0)
    kern = np.exp(-0.5 * ((np.arange(g)[:, None] - np.arange(g)[None, :]) / 5.0) ** 2)
    pmf = hist @ kern
    pmf /= pmf.sum(axis=1, keepdims=True)
    w = np.array([50, 50, alpha]) / (100 + alpha)
    want = LifeModel(pmf, w, np.full(g, 1.0 / g)).behaviour_given_life()
    got = st.behaviour_given_life(150)
    np.testing.assert_allclose(got[:, 40:160], want[:, 40:160], atol=2e-3)  # 4σ-truncated kernel


def _brute_force(lm: LifeModel, st: StageTable, post: np.ndarray, cycles: list[int],
                 lam: float) -> np.ndarray:
    """p(l_n | x_{1:n}) by enumerating l_1 and every behaviour path, redraws from q(j | l, c)."""
    g, m = lm.size, lm.life_pmf.shape[0]
    lik = post / lm.weights[None, :]
    qs = [st.behaviour_given_life(c) for c in cycles]
    out = np.zeros(g)
    c1 = cycles[0]
    for l1 in range(g):
        ls = [l1 - (c - c1) for c in cycles]
        if c1 + l1 >= g or min(ls) < 0:
            continue
        for path in itertools.product(range(m), repeat=len(cycles)):
            p = lm.total_pmf[c1 + l1] * qs[0][path[0], l1] * lik[0, path[0]]
            for t in range(1, len(cycles)):
                stay = lam ** (cycles[t] - cycles[t - 1])
                p *= stay * (path[t] == path[t - 1]) + (1 - stay) * qs[t][path[t], ls[t]]
                p *= lik[t, path[t]]
            out[ls[-1]] += p
    return out / out.sum()


@pytest.mark.parametrize("lam", [0.0, 0.7])
def test_stage_hmm_matches_enumeration(lam: float) -> None:
    lm, st = _table()
    cycles = [1, 2, 4]
    post = np.random.default_rng(4).dirichlet(np.ones(3), size=len(cycles))
    got = hmm_filter(lm, post, cycles, lam, mixing=0.0, stages=st)
    for t in range(1, len(cycles) + 1):
        np.testing.assert_allclose(got[t - 1], _brute_force(lm, st, post[:t], cycles[:t], lam),
                                   atol=1e-12)
    # and it is not the age-free filter
    assert np.abs(got - hmm_filter(lm, post, cycles, lam, mixing=0.0)).max() > 1e-3


def test_pit_recalibration_widens_overconfident_forecasts() -> None:
    rng = np.random.default_rng(0)
    g, n = 400, 3000
    grid = np.arange(g)
    centre = rng.uniform(100, 300, n)
    true = np.rint(centre + rng.normal(0, 20, n))    # truth sd 20 ...
    pmfs = np.exp(-0.5 * ((grid[None, :] - centre[:, None]) / 6.0) ** 2)  # ... forecast sd 6
    pmfs /= pmfs.sum(axis=1, keepdims=True)
    assert coverage(pmfs, true, 0.9) < 0.5
    half = n // 2
    knots = pit_map(pit(pmfs[:half], true[:half]))      # fitted on one half ...
    fixed = pit_recalibrate(pmfs[half:], knots)         # ... applied to the other
    np.testing.assert_allclose(fixed.sum(axis=1), 1.0)
    assert 0.86 < coverage(fixed, true[half:], 0.9) < 0.94
    # uniform PIT values leave a forecast (almost) unchanged
    ident = pit_recalibrate(pmfs[:5], pit_map(np.linspace(0, 1, 2001)))
    np.testing.assert_allclose(ident, pmfs[:5], atol=2e-3)


def _dense_q(st: StageTable, cycle: int) -> np.ndarray:
    """q(j | l, c) built whole, as the table did before it computed rows on demand."""
    c = round(cycle / st.age_step) * st.age_step
    near = np.abs(c - st._pair_age) <= 5 * st.sigma_age
    wi = np.exp(-0.5 * ((c - st._pair_age) / st.sigma_age) ** 2)
    joint = np.empty((st.n_behaviours + 1, st.size))
    joint[:-1] = st._by_behaviour(near, wi[near]) + st._floor
    joint[-1] = joint[:-1].sum(axis=0) * (st.alpha / st._n)
    joint += 1e-300
    return joint / joint.sum(axis=0, keepdims=True)


def test_rows_on_demand_equal_the_whole_table() -> None:
    rng = np.random.default_rng(3)
    n, m, g = 400, 6, 120
    z = rng.integers(0, m, n)
    age = rng.integers(0, 300, n)
    st = StageTable(z, age, rng.integers(0, g, n), n_behaviours=m, alpha=1.3, size=g,
                    sigma_l=4.0, sigma_age=10.0)
    for cycle in (0, 7, 151, 299, 340, 2000):        # 340, 2000: past every member's age
        want = _dense_q(st, cycle)
        rows = np.array([m, 2, 0])
        np.testing.assert_allclose(st.at(cycle)[rows], want[rows], rtol=1e-12, atol=1e-300)
        np.testing.assert_allclose(st.behaviour_given_life(cycle), want, rtol=1e-12,
                                   atol=1e-300)
    assert st.at(151)[np.array([], np.int64)].shape == (0, g)
    with pytest.raises(IndexError):
        st.at(0)[np.array([m + 1])]
