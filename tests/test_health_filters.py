"""Tests of the remaining-life filters and calibration scores (thesis §4.1.2, eqs. 4.9/4.10)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from onboard.health.calibration import coverage, crps, pit, quantiles, residual_pmfs
from onboard.health.filters import (
    LifeModel,
    hmm_filter,
    learn_persistence,
    per_cycle,
    survival_prior,
    tempered_filter,
)


def _tiny(rng: np.random.Generator, g: int = 7, m: int = 3) -> LifeModel:
    life = rng.random((m, g)) + 0.05
    life /= life.sum(axis=1, keepdims=True)
    w = rng.random(m) + 0.1
    total = rng.random(g) + 0.05
    return LifeModel(life, w / w.sum(), total / total.sum())


def _brute_force(lm: LifeModel, post: np.ndarray, cycles: list[int], lam: float
                 ) -> np.ndarray:
    """p(l_n | x_{1:n}) by enumerating l_1 and every behaviour path (the HMM's definition)."""
    g, m = lm.size, lm.life_pmf.shape[0]
    q = lm.weights[:, None] * lm.life_pmf
    q = q / q.sum(axis=0, keepdims=True)
    lik = post / lm.weights[None, :]
    out = np.zeros(g)
    c1 = cycles[0]
    for l1 in range(g):
        if c1 + l1 >= g:
            continue
        ls = [l1 - (c - c1) for c in cycles]
        if min(ls) < 0:
            continue
        for path in itertools.product(range(m), repeat=len(cycles)):
            p = lm.total_pmf[c1 + l1] * q[path[0], l1] * lik[0, path[0]]
            for t in range(1, len(cycles)):
                stay = lam ** (cycles[t] - cycles[t - 1])
                p *= (stay * (path[t] == path[t - 1]) + (1 - stay) * q[path[t], ls[t]])
                p *= lik[t, path[t]]
            out[ls[-1]] += p
    return out / out.sum()


@pytest.mark.parametrize("lam", [0.0, 0.6, 0.95])
def test_hmm_filter_matches_enumeration(lam: float) -> None:
    rng = np.random.default_rng(3)
    lm = _tiny(rng)
    cycles = [1, 2, 4, 5]
    post = rng.dirichlet(np.ones(3), size=len(cycles))
    got = hmm_filter(lm, post, cycles, lam, mixing=0.0)
    for t in range(1, len(cycles) + 1):
        np.testing.assert_allclose(got[t - 1], _brute_force(lm, post[:t], cycles[:t], lam),
                                   atol=1e-12)


def test_persistence_tempers_the_evidence() -> None:
    """The same confident behaviour for many cycles: higher λ keeps the pmf wider."""
    rng = np.random.default_rng(0)
    lm = _tiny(rng, g=60, m=3)
    post = np.tile([0.98, 0.01, 0.01], (30, 1))
    cyc = np.arange(30)
    sd = []
    for lam in (0.0, 0.9, 0.99):
        pmf = hmm_filter(lm, post, cyc, lam, mixing=0.0)[-1]
        mean = pmf @ np.arange(60)
        sd.append(np.sqrt(pmf @ (np.arange(60) - mean) ** 2))
    assert sd[0] < sd[1] < sd[2]


def test_survival_prior_and_shift_drop_dead_mass() -> None:
    total = np.array([0.0, 0.5, 0.0, 0.5, 0.0])
    np.testing.assert_allclose(survival_prior(total, 2), [0, 1, 0, 0, 0])
    np.testing.assert_allclose(survival_prior(total, 0), total)
    np.testing.assert_allclose(survival_prior(total, 9), np.full(5, 0.2))
    lm = LifeModel(np.full((2, 5), 0.2), np.array([0.5, 0.5]), total)
    got = hmm_filter(lm, np.full((2, 2), 0.5), [0, 2], 0.5, mixing=0.0)
    np.testing.assert_allclose(got[0], total)
    np.testing.assert_allclose(got[1], [0, 1, 0, 0, 0])  # l=1 at c=0 died before c=2


def test_tempered_filter_formula() -> None:
    rng = np.random.default_rng(1)
    lm = _tiny(rng, g=8)
    post = rng.dirichlet(np.ones(3), size=2)
    k, eps = 0.3, 1e-6
    got = tempered_filter(lm, post, [0, 1], k, mixing=0.0, floor=eps)
    ratio = ((per_cycle(lm, post) + eps) / (lm.life_pmf[-1] + eps)) ** k
    first = lm.total_pmf * ratio[0]
    first /= first.sum()
    np.testing.assert_allclose(got[0], first, atol=1e-12)
    second = np.append(first[1:], 0.0) * ratio[1]
    np.testing.assert_allclose(got[1], second / second.sum(), atol=1e-12)
    with pytest.raises(ValueError, match="kappa"):
        tempered_filter(lm, post, [0, 1], 0.0)
    with pytest.raises(ValueError, match="non-decreasing"):
        hmm_filter(lm, post, [3, 1], 0.5)


def test_learn_persistence_recovers_lambda() -> None:
    rng = np.random.default_rng(2)
    g, m, lam = 300, 3, 0.8
    lm = LifeModel(np.full((m, g), 1.0 / g), np.full(m, 1.0 / m), np.full(g, 1.0 / g))
    pid, cyc, z, rem = [], [], [], []
    for p in range(30):
        j = rng.integers(m)
        for c in range(200):
            if c and rng.random() > lam:
                j = rng.integers(m)
            pid.append(str(p))
            cyc.append(c)
            z.append(j)
            rem.append(250 - c)
    est = learn_persistence(pid, cyc, np.array(z), np.array(rem), lm)
    assert est == pytest.approx(lam, abs=0.03)
    # thinned training cycles (every 2nd) give the per-cycle λ back
    keep = np.array(cyc) % 2 == 0
    est2 = learn_persistence(np.array(pid)[keep], np.array(cyc)[keep], np.array(z)[keep],
                             np.array(rem)[keep], lm)
    assert est2 == pytest.approx(lam, abs=0.04)


def test_calibration_scores() -> None:
    g = 20
    onehot = np.zeros((3, g))
    onehot[[0, 1, 2], [5, 5, 10]] = 1.0
    np.testing.assert_allclose(crps(onehot, np.array([5, 8, 4])), [0, 3, 6])
    uniform = np.full((2, g), 1.0 / g)
    np.testing.assert_allclose(pit(uniform, np.array([0, 19])), [0.025, 0.975])
    many = np.full((g, g), 1.0 / g)
    assert coverage(many, np.arange(g), 0.5) == pytest.approx(0.5, abs=0.06)
    assert coverage(many, np.arange(g), 0.9) == pytest.approx(0.9, abs=0.06)
    np.testing.assert_allclose(quantiles(uniform, 0.5), [9, 9])
    pm = residual_pmfs(np.array([10.0]), np.array([-2.0, 0.0, 0.0, 3.0]), g)
    want = np.zeros(g)
    want[[8, 10, 13]] = [0.25, 0.5, 0.25]
    np.testing.assert_allclose(pm[0], want)
