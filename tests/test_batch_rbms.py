"""RBMS (Alg. 5): finds the known optimum of a model class with a known return surface."""

from __future__ import annotations

import numpy as np
import pytest

from ground.batch.mfmc import MFMC
from ground.batch.rbms import RBMS, RBMSConfig
from ground.batch.transitions import Transitions
from kestrel.cli import InputError


def _surface_data() -> Transitions:
    """One state; action k (0..400) earns reward -(k - 270)² / 10⁴ and ends the episode.

    A "model" θ = (θ1, θ2) plans the action round(10 (1000 θ1 + θ2 / 3)) clipped to 0..400, so
    the MFMC return of π^θ is known and maximal (0) on the ridge 1000 θ1 + θ2 / 3 = 27.
    """
    k = np.repeat(np.arange(401), 3)
    return Transitions(np.zeros((k.size, 1)), k, -((k - 270.0) ** 2) / 1e4,
                       np.zeros((k.size, 1)), np.ones(k.size, bool), True)


def _planner(calls: list):
    def plan(theta):
        calls.append(tuple(theta))
        k = int(np.clip(np.rint(10 * (1000 * theta[0] + theta[1] / 3)), 0, 400))
        return lambda s: np.full(len(s), k)
    return plan


def test_rbms_climbs_to_the_known_optimum_from_a_poor_ml_start():
    calls: list = []
    mf = MFMC(_surface_data(), n_episodes=2, horizon=1)
    cfg = RBMSConfig(low=(0.0, 0.0), high=(0.04, 30.0), n_random_restarts=2, seed=1)
    rb = RBMS(_planner(calls), mf, np.zeros((2, 1)), cfg).fit(np.array([0.0025, 3.0]))
    assert rb.estimate_.value == 0.0  # on the ridge: action 270
    assert int(np.rint(10 * (1000 * rb.theta_[0] + rb.theta_[1] / 3))) == 270
    assert rb.restarts_[0]["start"] == [0.0025, 3.0]
    assert len(rb.restarts_) == 3
    # the cache plans each θ once
    assert len(calls) == len(set(calls)) == rb.n_plans_
    values = [t["value"] for t in rb.trace_ if t["restart"] == 0]
    assert max(values) == 0.0 and values[0] < -5


def test_margin_stops_small_improvements_and_bad_boxes_are_refused():
    calls: list = []
    mf = MFMC(_surface_data(), n_episodes=2, horizon=1)
    cfg = RBMSConfig(low=(0.0, 0.0), high=(0.04, 30.0), n_random_restarts=0, margin=10.0)
    rb = RBMS(_planner(calls), mf, np.zeros((2, 1)), cfg).fit(np.array([0.0025, 3.0]))
    np.testing.assert_allclose(rb.theta_, [0.0025, 3.0])  # no step gains more than 10
    assert rb.estimate_.value < -5
    with pytest.raises(InputError, match="one entry per parameter"):
        RBMS(_planner(calls), mf, np.zeros((2, 1)),
             RBMSConfig(low=(0.0,), high=(1.0,))).fit(np.array([0.1, 0.2]))


def test_steps_have_a_floor_so_an_ml_fit_at_a_bound_can_still_move():
    """θ_ML ≈ 0 in the dimension that matters: steps of 0.25 |θ_ML| could never leave it."""

    def plan(theta):
        k = int(np.clip(np.rint(10_000 * theta[0]), 0, 400))  # only θ1 matters: optimum 0.027
        return lambda s: np.full(len(s), k)

    mf = MFMC(_surface_data(), n_episodes=2, horizon=1)
    start = np.array([1e-6, 3.0])
    box = {"low": (0.0, 0.0), "high": (0.04, 30.0), "n_random_restarts": 0}
    rb = RBMS(plan, mf, np.zeros((2, 1)), RBMSConfig(**box)).fit(start)
    assert rb.estimate_.value == 0.0 and abs(rb.theta_[0] - 0.027) < 5e-5
    stuck = RBMS(plan, mf, np.zeros((2, 1)), RBMSConfig(**box, min_scale_fraction=0.0)).fit(start)
    assert stuck.estimate_.value < -5
