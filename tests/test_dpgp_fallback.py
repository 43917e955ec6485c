"""The new-pattern prediction that continues the target's own velocity
(ground.motion.dpgp.fallback) and its place in DPGP.predict."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from test_dpgp_model import _line, crossing_flows, make  # noqa: I001  (sibling test module)

from ground.motion.dpgp.fallback import constant_mean, propagate_velocity_prior
from ground.motion.dpgp.options import PredictionOptions
from ground.motion.gp import se_kernel

HYP = np.array([[3.0, 0.5, 40.0, 40.0], [2.0, 0.4, 30.0, 50.0]])


def test_constant_mean_is_the_gls_estimate() -> None:
    rng = np.random.default_rng(0)
    X = rng.uniform(0, 100, (7, 2))
    Y = rng.normal([4.0, -1.0], 1.0, (7, 2))
    beta, var = constant_mean(X, Y, HYP)
    for a in range(2):
        Ky = se_kernel(X, X, HYP[a]) + HYP[a, 1] ** 2 * np.eye(7)
        H = np.ones((1, 7))
        A = H @ np.linalg.inv(Ky) @ H.T                      # R&W eq. 2.42, B⁻¹ → 0
        assert var[a] == pytest.approx(1.0 / A[0, 0], rel=1e-9)
        assert beta[a] == pytest.approx((np.linalg.solve(A, H @ np.linalg.solve(Ky, Y[:, a])))
                                        [0], rel=1e-9)


def test_constant_mean_of_independent_tuples_is_their_average() -> None:
    # tuples many length scales apart are independent: β̄ = mean, Var = (σ_f² + σ_n²)/n
    X = np.array([[0.0, 0.0], [1e4, 0.0], [2e4, 0.0], [3e4, 0.0]])
    Y = np.array([[1.0, 2.0], [3.0, 2.0], [5.0, 0.0], [7.0, 4.0]])
    beta, var = constant_mean(X, Y, HYP)
    np.testing.assert_allclose(beta, Y.mean(0), rtol=1e-9)
    np.testing.assert_allclose(var, (HYP[:, 0] ** 2 + HYP[:, 1] ** 2) / 4, rtol=1e-9)
    b0, v0 = constant_mean(np.zeros((0, 2)), np.zeros((0, 2)), HYP)
    np.testing.assert_array_equal(b0, 0.0)
    np.testing.assert_allclose(v0, HYP[:, 0] ** 2)


def test_velocity_prior_continues_the_velocity_with_persistent_uncertainty() -> None:
    v = np.array([4.0, -3.0])
    X = np.array([[-40.0, 30.0], [-20.0, 15.0]])
    Y = np.tile(v, (2, 1))
    dts = np.full(30, 10.0)
    means, covs = propagate_velocity_prior(np.zeros(2), X, Y, HYP, dts, include_noise=True)
    t = np.cumsum(dts)
    beta, vbeta = constant_mean(X, Y, HYP)
    # far from the history the flow is the constant β̄: x(t) ≈ β̄ t
    np.testing.assert_allclose(means[-1], beta * t[-1], rtol=0.02)
    assert np.allclose(beta, v, atol=0.2)
    # the variance grows at least like t² (Var β̄ + σ_n²)
    floor = t[-1] ** 2 * (vbeta + HYP[:, 1] ** 2)
    assert np.all(np.diag(covs[-1]) >= floor)
    assert np.all(np.diff(covs[:, 0, 0]) > 0)


def _far_target(velocity=(3.0, -2.0)):
    rng = np.random.default_rng(4)
    return _line("far", (3000.0, 3000.0), velocity, 8, rng, noise=0.1)


def test_target_no_pattern_explains_continues_instead_of_stopping() -> None:
    trajs, _ = crossing_flows(6, seed=0)
    m = make(n_sweeps=1, random_state=0).fit(trajs)
    far = _far_target()
    post = m.pattern_posterior(far)
    assert post[-1] > 0.5                       # eq. 3.9: no learned pattern explains it
    h = np.array([60.0, 300.0])
    pred = m.predict(far, h)
    truth = np.array([3.0, -2.0]) * 300.0
    err = np.linalg.norm(pred.mean[1] - far.xy[-1] - truth)
    assert err < 0.1 * np.linalg.norm(truth)
    # the thesis's zero-mean new pattern drifts towards a stop; the learned patterns alone,
    # far from their data, do not follow the target's heading either
    m.prediction = dataclasses.replace(m.prediction, new_pattern_mean="zero")
    stop = m.predict(far, h).mean[1] - far.xy[-1]
    assert np.linalg.norm(stop - truth) > 3 * err
    old = m.predict(far, h, include_new=False).mean[1] - far.xy[-1]
    assert np.linalg.norm(old - truth) > 3 * err


def test_a_target_on_a_pattern_is_predicted_as_before() -> None:
    trajs, _ = crossing_flows(8, seed=0)
    m = make(n_sweeps=1, random_state=0).fit(trajs)
    rng = np.random.default_rng(9)
    east = _line("q", (-140, 2.0), (5.0, 0.0), 6, rng)
    h = np.array([10.0, 40.0])
    new = m.predict(east, h)
    old = m.predict(east, h, include_new=False)
    np.testing.assert_allclose(new.mean, old.mean, atol=0.5)
    np.testing.assert_allclose(new.cov, old.cov, rtol=0.05, atol=1.0)


def test_prediction_options_are_validated() -> None:
    with pytest.raises(ValueError, match="new_pattern_mean"):
        PredictionOptions(new_pattern_mean="mean")
    with pytest.raises(ValueError, match="include_new"):
        PredictionOptions(include_new=1)  # type: ignore[arg-type]
