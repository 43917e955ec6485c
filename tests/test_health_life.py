"""Tests of the running remaining-life distribution (thesis §4.1.2, eq. 4.10 + shift by −1)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from kestrel.cli import InputError
from onboard.health.dpmixture import CoolingBehaviourModel
from onboard.health.filters import LifeModel, hmm_filter, survival_prior
from onboard.health.life import RemainingLifeTracker, pmf_quantile
from onboard.health.stages import StageTable
from onboard.health.synthetic import DEFAULT_BEHAVIOURS, sample_mixture


@pytest.fixture(scope="module")
def model() -> CoolingBehaviourModel:
    labels = np.repeat([0, 2], [60, 30])
    cycles = sample_mixture(np.random.default_rng(0), DEFAULT_BEHAVIOURS, labels,
                            duration_s=1200, mean_dt_s=30)
    rem = np.concatenate([np.arange(300, 240, -1), np.arange(30, 0, -1)])
    return CoolingBehaviourModel(n_sweeps=3, random_state=0).fit(cycles, rem)


def test_tracker_is_the_hmm_filter(model) -> None:
    rng = np.random.default_rng(4)
    post = rng.dirichlet(np.ones(model.n_behaviours_ + 1), size=6)
    cycles = [3, 4, 5, 8, 9, 12]
    tr = RemainingLifeTracker(model, persistence=0.9)
    got = np.array([tr.update_posterior(p, c).pmf for p, c in zip(post, cycles, strict=True)])
    want = hmm_filter(LifeModel.of(model), post, cycles, 0.9, stages=StageTable.of(model))
    np.testing.assert_allclose(got, want, atol=1e-12)
    # a model file keeps the training ages, so a loaded model tracks the same way
    back = CoolingBehaviourModel.from_dict(json.loads(json.dumps(model.to_dict())))
    tr2 = RemainingLifeTracker(back, persistence=0.9)
    got2 = [tr2.update_posterior(p, c).pmf for p, c in zip(post, cycles, strict=True)]
    np.testing.assert_allclose(got2, want, atol=1e-12)


def test_survived_cycles_bound_the_remaining_life(model) -> None:
    """A pack alive at cycle c has l ≤ (longest training life on the grid) − c, never l < 0."""
    tr = RemainingLifeTracker(model, mixing=0.0)
    post = np.eye(model.n_behaviours_ + 1)[-1]
    c = int(model.train_lives_.max())
    est = tr.update_posterior(post, c)
    g = len(model.life_grid_)
    assert est.pmf[g - c:].sum() == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(est.pmf.sum(), 1.0)


def test_evidence_moves_towards_behaviour_life(model) -> None:
    near_death = sample_mixture(np.random.default_rng(1), DEFAULT_BEHAVIOURS, np.array([2] * 20),
                                duration_s=1200, mean_dt_s=30)
    tr = RemainingLifeTracker(model, threshold_w=50, alert_probability=0.5)
    ests = [tr.update(c.t, c.v, c.e, 200 + k) for k, c in enumerate(near_death)]
    assert ests[-1].behaviour_id == model.n_behaviours_ - 1 or ests[-1].behaviour_id >= 0
    assert ests[-1].median < 60
    # one training life: p_T keeps 1/(n+1) = 1/2 uniform, yet the evidence lifts P(l < w)
    # far above the survival prior's
    prior = survival_prior(LifeModel.of(model).total_pmf, 219)
    assert ests[-1].prob_below_w > 1.5 * prior[:50].sum()
    assert np.all(np.isfinite(ests[-1].pmf)) and ests[-1].pmf.sum() == pytest.approx(1.0)
    assert ests[-1].p10 <= ests[-1].median


def test_state_round_trip_and_validation(model) -> None:
    tr = RemainingLifeTracker(model)
    post = np.eye(model.n_behaviours_ + 1)[0]
    for c in range(3, 40):
        tr.update_posterior(post, c)
    text = json.dumps(tr.to_state())
    assert len(text) < 4000          # the joint on its support, not the full (M+1) x G table
    state = json.loads(text)
    back = RemainingLifeTracker.from_state(model, state)
    a = tr.update_posterior(post, 40)
    b = back.update_posterior(post, 40)
    np.testing.assert_allclose(a.pmf, b.pmf, atol=1e-6)
    assert back.persistence == tr.persistence
    old = {"version": 1, "last_cycle": 3, "pmf": list(tr.pmf), "threshold_w": 50.0,
           "alert_probability": 0.5, "mixing": 1e-3, "evidence_weight": 1.0, "floor": 1e-6}
    v1 = RemainingLifeTracker.from_state(model, old)
    np.testing.assert_allclose(v1.pmf, tr.pmf, atol=1e-12)
    v2 = RemainingLifeTracker.from_state(model, dict(old, version=2, joint=tr.joint.tolist()))
    np.testing.assert_allclose(v2.joint, tr.joint)
    for joint in (dict(state["joint"], rows=[model.n_behaviours_ + 1]),
                  dict(state["joint"], l_stop=state["joint"]["l_stop"] - 1)):
        with pytest.raises(InputError, match="does not match"):
            RemainingLifeTracker.from_state(model, dict(state, joint=joint))
    with pytest.raises(InputError, match="bad tracker state"):
        RemainingLifeTracker.from_state(model, dict(state, joint=dict(state["joint"],
                                                                       f32_zlib_b64="@@")))
    with pytest.raises(InputError, match="version"):
        RemainingLifeTracker.from_state(model, dict(state, version=7))
    with pytest.raises(ValueError, match="before the last update"):
        tr.update_posterior(post, 1)


def test_quantile() -> None:
    pmf = np.array([0.1, 0.3, 0.2, 0.4])
    assert pmf_quantile(pmf, 0.1) == 0 and pmf_quantile(pmf, 0.5) == 2
    assert pmf_quantile(pmf, 0.41) == 2 and pmf_quantile(pmf, 1.0) == 3
