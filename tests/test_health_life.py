"""Tests of the running remaining-life distribution (thesis §4.1.2, eq. 4.10 + shift by −1)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from kestrel.cli import InputError
from onboard.health.dpmixture import CoolingBehaviourModel
from onboard.health.life import RemainingLifeTracker, pmf_quantile
from onboard.health.synthetic import DEFAULT_BEHAVIOURS, sample_mixture


@pytest.fixture(scope="module")
def model() -> CoolingBehaviourModel:
    labels = np.repeat([0, 2], [60, 30])
    cycles = sample_mixture(np.random.default_rng(0), DEFAULT_BEHAVIOURS, labels,
                            duration_s=1200, mean_dt_s=30)
    rem = np.concatenate([np.arange(300, 240, -1), np.arange(30, 0, -1)])
    return CoolingBehaviourModel(n_sweeps=3, random_state=0).fit(cycles, rem)


def _new_only(m: CoolingBehaviourModel) -> np.ndarray:
    post = np.zeros(m.n_behaviours_ + 1)
    post[-1] = 1.0  # new behaviour: p(l|x) = pooled → likelihood ratio ≡ 1
    return post


def test_uninformative_cycle_only_shifts(model) -> None:
    tr = RemainingLifeTracker(model, mixing=0.0)
    first = tr.update_posterior(_new_only(model), 0)
    np.testing.assert_allclose(first.pmf, model.initial_pmf_, atol=1e-12)
    before = tr.pmf.copy()
    est = tr.update_posterior(_new_only(model), 1)
    want = np.zeros_like(before)
    want[:-1] = before[1:]
    want[0] += before[0]
    np.testing.assert_allclose(est.pmf, want, atol=1e-12)
    est3 = tr.update_posterior(_new_only(model), 4)  # missed cycles: shift by 3
    np.testing.assert_allclose(est3.pmf[1:-3], want[4:], atol=1e-12)
    assert est3.median == pytest.approx(first.median - 4, abs=1)


def test_mass_accumulates_at_zero(model) -> None:
    tr = RemainingLifeTracker(model, mixing=0.0)
    tr.update_posterior(_new_only(model), 0)
    est = tr.update_posterior(_new_only(model), len(model.life_grid_) + 5)
    assert est.pmf[0] == pytest.approx(1.0)
    assert est.median == 0 and est.prob_below_w == pytest.approx(1.0) and est.alert


def test_evidence_moves_towards_behaviour_life(model) -> None:
    near_death = sample_mixture(np.random.default_rng(1), DEFAULT_BEHAVIOURS, np.array([2] * 5),
                                duration_s=1200, mean_dt_s=30)
    tr = RemainingLifeTracker(model, threshold_w=50, alert_probability=0.5)
    ests = [tr.update(c.t, c.v, c.e, 200 + k) for k, c in enumerate(near_death)]
    assert ests[-1].behaviour_id == model.n_behaviours_ - 1 or ests[-1].behaviour_id >= 0
    assert ests[-1].median < 60
    assert ests[-1].prob_below_w > 0.5 and ests[-1].alert
    assert np.all(np.isfinite(ests[-1].pmf)) and ests[-1].pmf.sum() == pytest.approx(1.0)
    assert ests[-1].p10 <= ests[-1].median


def test_bayes_update_formula(model) -> None:
    post = np.full(model.n_behaviours_ + 1, 1.0 / (model.n_behaviours_ + 1))
    tr = RemainingLifeTracker(model, mixing=0.0, floor=1e-9)
    prior = tr.predict(10)
    est = tr.update_posterior(post, 10)
    want = prior * (post @ model.life_pmf_ + 1e-9) / (model.life_pmf_[-1] + 1e-9)
    np.testing.assert_allclose(est.pmf, want / want.sum(), atol=1e-12)


def test_state_round_trip_and_validation(model) -> None:
    tr = RemainingLifeTracker(model)
    post = np.eye(model.n_behaviours_ + 1)[0]
    tr.update_posterior(post, 3)
    state = json.loads(json.dumps(tr.to_state()))
    back = RemainingLifeTracker.from_state(model, state)
    a = tr.update_posterior(post, 4)
    b = back.update_posterior(post, 4)
    np.testing.assert_allclose(a.pmf, b.pmf)
    bad = dict(state, pmf=state["pmf"][:-1])
    with pytest.raises(InputError, match="does not match"):
        RemainingLifeTracker.from_state(model, bad)
    with pytest.raises(InputError, match="version"):
        RemainingLifeTracker.from_state(model, dict(state, version=7))
    with pytest.raises(ValueError, match="before the last update"):
        tr.update_posterior(post, 1)


def test_quantile() -> None:
    pmf = np.array([0.1, 0.3, 0.2, 0.4])
    assert pmf_quantile(pmf, 0.1) == 0 and pmf_quantile(pmf, 0.5) == 2
    assert pmf_quantile(pmf, 0.41) == 2 and pmf_quantile(pmf, 1.0) == 3
