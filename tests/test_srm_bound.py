"""Eq. 6.7's terms against hand-computed values, the Rademacher estimate against its closed
form (eq. 6.8), and the one-line errors for bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ground.batch.srm import (
    PolicyStructure,
    RBFBasis,
    bound_terms,
    rademacher_eq69,
    rademacher_exact,
    rademacher_finite,
)
from ground.batch.srm.bound import check_delta
from ground.batch.srm.rademacher import normalised_loss, sign_draws
from kestrel.cli import InputError


def test_bound_terms_by_hand():
    t = bound_terms(v_mfmc=-3.0, dispersion=0.5, rademacher_normalised=0.2, n_episodes=25,
                    delta=0.05, return_range=(-10.0, 0.0))
    # 2(B-A) sqrt(-ln δ / 2N) = 20 sqrt(ln 20 / 50)
    assert t.hoeffding == pytest.approx(4.89549, abs=1e-4)
    # (B-A) sqrt(-8 ln δ / N) = 10 sqrt(8 ln 20 / 25)    (eq. 2.19)
    assert t.estimation == pytest.approx(9.79098, abs=1e-4)
    # (B-A) sqrt(8 ln(2/δ) / N) = 10 sqrt(8 ln 40 / 25) (eq. 2.17, Bartlett & Mendelson)
    assert t.confidence == pytest.approx(10.86481, abs=1e-4)
    assert t.rademacher == pytest.approx(2.0)
    assert t.omega == pytest.approx(2.0 + 9.79098 + 10.86481, abs=1e-4)
    assert t.bound == pytest.approx(-3.0 - 0.5 - 4.89549 - 22.65579, abs=1e-4)
    assert t.as_dict()["bound"] == t.bound


def test_rademacher_monte_carlo_matches_enumeration():
    rng = np.random.default_rng(4)
    losses = rng.uniform(0, 1, size=(6, 9))
    exact = rademacher_exact(losses)
    # closed form for one member: E|Σσℓ| by hand over all 512 sign vectors
    one = np.mean([abs(np.dot(s, losses[0])) for s in
                   np.array(np.meshgrid(*[[-1, 1]] * 9)).reshape(9, -1).T]) * 2 / 9
    assert rademacher_exact(losses[:1]) == pytest.approx(one)
    mc = sign_draws(40000, 9, np.random.default_rng(5))
    per = (2 / 9) * np.abs(mc @ losses.T).max(axis=1)
    se = per.std() / math.sqrt(len(per))
    assert abs(rademacher_finite(losses, mc) - exact) < 4 * se
    # a larger class never has a smaller complexity
    assert rademacher_exact(losses) >= rademacher_exact(losses[:3])


def test_eq69_variant_by_hand():
    signs = np.array([[1.0, 1.0, -1.0, 1.0], [1.0, -1.0, 1.0, -1.0]])
    values = np.array([-0.2, -0.6])
    slack = 2 * math.sqrt(-math.log(0.1) / 8)
    inner = max(abs(-0.2 - slack), abs(-0.6 - slack))
    expect = -2 + np.mean([2 / 4 * 2 * inner, 0.0])
    assert rademacher_eq69(values, np.zeros(2), signs, 0.1) == pytest.approx(expect)


def test_loss_normalisation_and_range_check():
    np.testing.assert_allclose(normalised_loss(np.array([0.0, -5.0, -10.0]), (-10, 0)),
                               [0.0, 0.5, 1.0])
    with pytest.raises(InputError, match="outside the declared return range"):
        normalised_loss(np.array([-11.0]), (-10, 0))


@pytest.mark.parametrize("delta", [0.0, 1.0, -0.1, 1.5, float("nan")])
def test_delta_outside_unit_interval_is_refused(delta):
    with pytest.raises(InputError, match="delta must lie in"):
        check_delta(delta)


@pytest.mark.parametrize("caps", [[0.0, 0.5, 0.25], [0.1, 0.1], [-0.1, 0.2]])
def test_caps_must_increase(caps):
    basis = RBFBasis.grid([-1], [1], [4])
    with pytest.raises(InputError, match="caps must"):
        PolicyStructure.capped(basis, caps, [-0.5], [0.5])
