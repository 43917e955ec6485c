"""The new-pattern prediction that continues the target's own velocity
(ground.motion.dpgp.fallback) and its place in DPGP.predict."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.special import logsumexp
from scipy.stats import multivariate_normal
from test_dpgp_model import _brute_loglik, _line, crossing_flows, make  # noqa: I001

from ground.motion.baselines.kinematic import ConstantVelocity
from ground.motion.dpgp.fallback import (
    constant_mean,
    propagate_velocity_prior,
    window_log_evidence,
)
from ground.motion.dpgp.options import PredictionOptions
from ground.motion.dpgp.recent import own_motion_hyp, own_tuples, recent_log_weights
from ground.motion.gp import se_kernel
from kestrel.tracks.trajectory import Trajectory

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


def _brute_window_evidence(ctx, win, hyp, big=1e8):
    """Eq. F.1 by brute force: β's posterior from the context by conditioning the explicit
    joint Gaussian of (β, y_c) with a huge prior variance, then the window's density
    integrated over β on a grid (trapezoid)."""
    (Xc, Yc), (Xw, Yw) = ctx, win
    tot = 0.0
    for a in range(2):
        h = hyp[a]
        Kc = se_kernel(Xc, Xc, h) + h[1] ** 2 * np.eye(len(Xc))
        J = np.block([[np.array([[big]]), np.full((1, len(Xc)), big)],
                      [np.full((len(Xc), 1), big), Kc + big]])      # cov of (β, y_c)
        gain = np.linalg.solve(J[1:, 1:], J[1:, :1])[:, 0]
        b, v = gain @ Yc[:, a], big - J[:1, 1:] @ gain
        Kw = se_kernel(Xw, Xw, h) + h[1] ** 2 * np.eye(len(Xw))
        grid = b + np.sqrt(v) * np.linspace(-12, 12, 2001)
        r = Yw[:, a][None, :] - grid[:, None]                      # (G, m)
        dens = (-0.5 * np.einsum("gi,gi->g", r, np.linalg.solve(Kw, r.T).T)
                - 0.5 * np.linalg.slogdet(2 * np.pi * Kw)[1])
        prior = -0.5 * (grid - b) ** 2 / v - 0.5 * np.log(2 * np.pi * v)
        tot += float(logsumexp(dens + prior) + np.log(grid[1] - grid[0]))
    return tot


def test_window_evidence_matches_brute_force() -> None:
    rng = np.random.default_rng(3)
    Xc, Yc = rng.uniform(0, 60, (4, 2)), rng.normal([3.0, 1.0], 0.5, (4, 2))
    Xw, Yw = rng.uniform(40, 100, (3, 2)), rng.normal([2.0, 1.5], 0.5, (3, 2))
    got = window_log_evidence((Xc, Yc), (Xw, Yw), HYP)
    assert got == pytest.approx(_brute_window_evidence((Xc, Yc), (Xw, Yw), HYP), abs=1e-4)
    # no context: the coefficient's prior N(0, σ_f²), i.e. a GP with covariance K + σ_f²
    none = window_log_evidence((np.zeros((0, 2)), np.zeros((0, 2))), (Xw, Yw), HYP)
    want = sum(multivariate_normal(np.zeros(3), se_kernel(Xw, Xw, HYP[a]) + HYP[a, 1] ** 2
                                   * np.eye(3) + HYP[a, 0] ** 2).logpdf(Yw[:, a])
               for a in range(2))
    assert none == pytest.approx(want, rel=1e-10)
    assert window_log_evidence((Xc, Yc), (Xw[:0], Yw[:0]), HYP) == 0.0


def test_own_tuples_count_observed_fixes() -> None:
    t = np.arange(10.0) * 10.0
    xy = np.column_stack([t, 0 * t])
    obs = np.ones(10, bool)
    obs[7] = False
    tr = Trajectory("a", t, xy, obs)
    X, _ = own_tuples(tr, 4, None)               # fixes 4, 5, 6, [7 unseen], 8, 9
    np.testing.assert_array_equal(X[:, 0], [50.0, 80.0])   # no chord across the gap
    Xc, _ = own_tuples(tr, 3, None, skip=3)      # the 3 fixes up to the window's first (5)
    np.testing.assert_array_equal(Xc[:, 0], [30.0, 40.0])
    assert len(own_tuples(tr, 1, None)[0]) == 0


def test_recent_weights_match_brute_force() -> None:
    trajs, _ = crossing_flows(3, seed=1, n=6)
    m = make(n_sweeps=1, random_state=0).fit(trajs)
    cfg, st = m.settings(), m.state_
    rng = np.random.default_rng(5)
    q = _line("q", (-60.0, 3.0), (4.0, 1.0), 9, rng)
    lw = recent_log_weights(cfg, st, q)
    Xw, Yw = own_tuples(q, cfg.prediction.weight_window, cfg.dt)
    want = []
    for lab in st.order:
        p = st.patterns[lab]
        Xc = np.concatenate([st.X[k] for k in p.members])
        Yc = np.concatenate([st.Y[k] for k in p.members])
        gc = np.concatenate([np.full(len(st.X[k]), k) for k in p.members])
        want.append(np.log(len(p.members)) + _brute_loglik(
            Xw, Yw, Xc, Yc, np.exp(p.log_hyp), "joint", gc, cfg.rho))
    ctx = own_tuples(q, cfg.prediction.velocity_fixes, cfg.dt,
                     skip=cfg.prediction.weight_window - 1)
    hyp = own_motion_hyp(cfg, st)
    speed = np.median(np.hypot(*np.concatenate(st.Y).T))
    assert hyp[0, 2] == pytest.approx(5 * np.median(np.concatenate(st.dts)) * speed)
    np.testing.assert_array_equal(hyp[:, :2], st.prior_median[:, :2])
    want.append(np.log(st.alpha) + _brute_window_evidence(ctx, (Xw, Yw), hyp))
    np.testing.assert_allclose(lw, want, atol=1e-3)


def _leaving_target():
    # along the eastbound lane, then off it to the south, where no learned flow goes
    rng = np.random.default_rng(11)
    east = _line("x", (-150.0, 0.0), (5.0, 0.0), 12, rng, noise=0.2)
    south = _line("x", east.xy[-1] + [0.0, -20.0], (0.0, -4.0), 6, rng, noise=0.2)
    return Trajectory("x", np.r_[east.t, east.t[-1] + 5.0 + south.t],
                      np.vstack([east.xy, south.xy]))


def test_a_target_leaving_its_lane_is_predicted_as_its_own_motion() -> None:
    trajs, _ = crossing_flows(6, seed=0)
    m = make(n_sweeps=1, random_state=0).fit(trajs)
    x = _leaving_target()
    h = np.array([30.0, 60.0])
    w = m.prediction_weights(x)
    assert w[-1] > 0.9                       # eq. R.2: nearly all weight on its own motion
    cv = ConstantVelocity().predict(x, h).mean - x.xy[-1]
    got = m.predict(x, h).mean - x.xy[-1]
    err = np.linalg.norm(got - cv, axis=1) / np.linalg.norm(cv, axis=1)
    assert np.all(err < 0.05)
    # had the weights stayed with the lanes, the prediction would be far from it
    lanes = m.predict(x, h, include_new=False).mean - x.xy[-1]
    assert np.all(np.linalg.norm(lanes - cv, axis=1) > 0.15 * np.linalg.norm(cv, axis=1))


def test_recent_weights_keep_a_target_on_its_lane() -> None:
    trajs, _ = crossing_flows(6, seed=0)
    m = make(n_sweeps=1, random_state=0).fit(trajs)
    rng = np.random.default_rng(9)
    east = _line("q", (-140, 2.0), (5.0, 0.0), 8, rng)
    w = m.prediction_weights(east)
    lane = int(np.argmax(w[:-1]))
    assert w[lane] > 0.8
    assert m.patterns_[lane]["members"].size > 0
