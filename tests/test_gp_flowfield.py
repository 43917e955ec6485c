"""GP flow field (eqs. 3.4–3.5) and moment matching checked against brute force."""

from __future__ import annotations

import numpy as np
import pytest

from ground.motion.gp import (
    FlowFieldGP,
    OutputFactor,
    joint_log_predictive,
    log_marginal_likelihood,
    marginal_log_predictive,
    track_effect_factor,
)
from ground.motion.moment_matching import (
    PatternSupport,
    StackedSupports,
    mix_gaussians,
    output_moments,
    propagate_pattern,
    propagate_stacked,
)


def _data(n: int = 40, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    X = rng.uniform(0, 100, (n, 2))
    Y = np.column_stack([np.sin(X[:, 0] / 20), np.cos(X[:, 1] / 15)])
    return X, Y + 0.05 * rng.normal(size=Y.shape)


HYP = np.array([[1.2, 0.1, 25.0, 40.0], [0.8, 0.07, 30.0, 18.0]])


def _dense_kernel(A, B, h):
    d = A[:, None, :] - B[None, :, :]
    return h[0] ** 2 * np.exp(-0.5 * ((d[..., 0] / h[2]) ** 2 + (d[..., 1] / h[3]) ** 2))


def test_predictive_matches_dense_solve() -> None:
    X, Y = _data()
    Xs = np.random.default_rng(1).uniform(0, 100, (7, 2))
    gp = FlowFieldGP(optimize=False).condition(X, Y, HYP)
    mean, var = gp.predict(Xs)
    _, var_n = gp.predict(Xs, include_noise=True)
    for d in range(2):
        K = _dense_kernel(X, X, HYP[d]) + (HYP[d, 1] ** 2 + 1e-8) * np.eye(len(X))
        ks = _dense_kernel(X, Xs, HYP[d])
        mu = ks.T @ np.linalg.solve(K, Y[:, d])
        v = HYP[d, 0] ** 2 - np.sum(ks * np.linalg.solve(K, ks), axis=0)
        np.testing.assert_allclose(mean[:, d], mu, rtol=1e-7, atol=1e-9)
        np.testing.assert_allclose(var[:, d], v, rtol=1e-6, atol=1e-9)
        np.testing.assert_allclose(var_n[:, d], v + HYP[d, 1] ** 2, rtol=1e-6)


def test_log_predictives_match_dense() -> None:
    X, Y = _data()
    Xq, Yq = _data(6, seed=3)
    for d in range(2):
        h = HYP[d]
        fac = OutputFactor.build(X, Y[:, d], h)
        K = _dense_kernel(X, X, h) + (h[1] ** 2 + 1e-8) * np.eye(len(X))
        ks = _dense_kernel(X, Xq, h)
        mu = ks.T @ np.linalg.solve(K, Y[:, d])
        S = _dense_kernel(Xq, Xq, h) + (h[1] ** 2 + 1e-8) * np.eye(6) - ks.T @ np.linalg.solve(
            K, ks)
        r = Yq[:, d] - mu
        want = -0.5 * r @ np.linalg.solve(S, r) - 0.5 * np.linalg.slogdet(2 * np.pi * S)[1]
        assert joint_log_predictive(X, fac, h, Xq, Yq[:, d]) == pytest.approx(want, rel=1e-7)
        v = np.diag(S) - 1e-8
        want_m = np.sum(-0.5 * r * r / v - 0.5 * np.log(2 * np.pi * v))
        assert marginal_log_predictive(X, fac, h, Xq, Yq[:, d]) == pytest.approx(want_m,
                                                                                  rel=1e-6)


def test_analytic_gradient_matches_finite_differences() -> None:
    X, Y = _data(30)
    p = np.log(np.array([0.9, 0.2, 20.0, 35.0]))
    lml, g = log_marginal_likelihood(p, X, Y[:, 0], eval_gradient=True)
    eps = 1e-6
    fd = np.array([(log_marginal_likelihood(p + eps * e, X, Y[:, 0])
                    - log_marginal_likelihood(p - eps * e, X, Y[:, 0])) / (2 * eps)
                   for e in np.eye(4)])
    np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-6)
    K = _dense_kernel(X, X, np.exp(p)) + (np.exp(p[1]) ** 2 + 1e-8) * np.eye(len(X))
    want = (-0.5 * Y[:, 0] @ np.linalg.solve(K, Y[:, 0])
            - 0.5 * np.linalg.slogdet(2 * np.pi * K)[1])
    assert lml == pytest.approx(want, rel=1e-8)


def test_track_effect_kernel_gradient_and_value() -> None:
    """With the per-trajectory deviation (signal kernel × (1 + ρ δ_ij)) the marginal
    likelihood equals a dense solve of that kernel and its gradient the finite differences."""
    X, Y = _data(30, seed=4)
    groups = np.repeat(np.arange(5), 6)
    mult = track_effect_factor(groups, groups, 0.3)
    assert mult.shape == (30, 30) and mult[0, 0] == pytest.approx(1.3) and mult[0, 6] == 1.0
    p = np.log(np.array([0.9, 0.2, 20.0, 35.0]))
    lml, g = log_marginal_likelihood(p, X, Y[:, 1], eval_gradient=True, mult=mult)
    eps = 1e-6
    fd = np.array([(log_marginal_likelihood(p + eps * e, X, Y[:, 1], mult=mult)
                    - log_marginal_likelihood(p - eps * e, X, Y[:, 1], mult=mult)) / (2 * eps)
                   for e in np.eye(4)])
    np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-6)
    K = _dense_kernel(X, X, np.exp(p)) * mult + (np.exp(p[1]) ** 2 + 1e-8) * np.eye(len(X))
    want = (-0.5 * Y[:, 1] @ np.linalg.solve(K, Y[:, 1])
            - 0.5 * np.linalg.slogdet(2 * np.pi * K)[1])
    assert lml == pytest.approx(want, rel=1e-8)
    # ρ = 0 is the thesis's kernel
    assert log_marginal_likelihood(p, X, Y[:, 1], mult=track_effect_factor(
        groups, groups, 0.0)) == pytest.approx(log_marginal_likelihood(p, X, Y[:, 1]))


def test_fit_increases_likelihood_and_add_points_matches_refactorisation() -> None:
    X, Y = _data(50)
    start = FlowFieldGP(optimize=False).condition(X, Y, HYP)
    gp = FlowFieldGP(n_restarts=2).fit(X, Y)
    assert gp.log_marginal_likelihood_ >= start.log_marginal_likelihood() - 1e-6
    assert gp.log_marginal_likelihood() == pytest.approx(gp.log_marginal_likelihood_, rel=1e-6)
    inc = FlowFieldGP(optimize=False).condition(X[:30], Y[:30], HYP).add_points(X[30:], Y[30:])
    full = FlowFieldGP(optimize=False).condition(X, Y, HYP)
    Xs = np.random.default_rng(5).uniform(0, 100, (9, 2))
    for a, b in zip(inc.predict(Xs), full.predict(Xs), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-8, atol=1e-10)


def test_moment_matching_agrees_with_monte_carlo() -> None:
    X, Y = _data(60)
    sup = PatternSupport.build(X, Y, HYP)
    mu = np.array([50.0, 40.0])
    S = np.array([[30.0, 8.0], [8.0, 20.0]])
    m, V, C = output_moments(mu, S, sup, include_noise=True)
    rng = np.random.default_rng(0)
    n = 40_000
    xs = rng.multivariate_normal(mu, S, n)
    fm, fv = sup.predict(xs, include_noise=True)
    f = fm + np.sqrt(fv) * rng.standard_normal(fm.shape)
    se_mean = f.std(axis=0) / np.sqrt(n)
    assert np.all(np.abs(m - f.mean(axis=0)) < 5 * se_mean)
    cov = np.cov(np.hstack([xs, f]).T)
    # variances/covariances: MC standard error ≈ sqrt(2/n)·scale; allow 5 standard errors
    tol_v = 5 * np.sqrt(2.0 / n) * np.sqrt(np.outer(np.diag(V), np.diag(V)))
    assert np.all(np.abs(V - cov[2:, 2:]) < tol_v)
    tol_c = 5 * np.sqrt(1.0 / n) * np.sqrt(np.outer(np.diag(S), np.diag(V)))
    assert np.all(np.abs(C - cov[:2, 2:]) < tol_c)


def test_moment_matching_tends_to_gp_posterior_as_input_covariance_vanishes() -> None:
    X, Y = _data(60)
    sup = PatternSupport.build(X, Y, HYP)
    gp = FlowFieldGP(optimize=False).condition(X, Y, HYP)
    mu = np.array([47.0, 52.0])
    mean, var = gp.predict(mu[None])
    prev_err = np.inf
    for s in (1.0, 1e-2, 1e-4, 0.0):
        m, V, C = output_moments(mu, s * np.eye(2), sup, include_noise=False)
        err = np.abs(m - mean[0]).max() + np.abs(np.diag(V) - var[0]).max()
        assert err <= prev_err + 1e-12
        prev_err = err
    assert prev_err < 1e-9
    assert abs(V[0, 1]) < 1e-9 and np.allclose(C, 0.0)


def _grouped_support(rho: float):
    """Three trajectories of a pattern plus the predicted trajectory's own history."""
    X, Y = _data(36, seed=8)
    groups = np.repeat([0, 1, 2], 12)
    sup = PatternSupport.build(X, Y, HYP, groups, rho)
    hx, hy = _data(4, seed=9)
    return X, Y, groups, hx, hy, sup.with_points(hx, hy)


@pytest.mark.parametrize("rho", [0.0, 0.4])
def test_track_effect_support_is_the_new_trajectorys_posterior(rho: float) -> None:
    """With the per-trajectory deviation, the support predicts f_* = f + g_* of the target
    whose history it holds: dense GP with cov(f_*, own history) = (1 + ρ) k, cov(f_*, other
    trajectories) = k, prior variance (1 + ρ) σ²; moment matching tends to it as Σ → 0
    and the stacked path equals the per-pattern path."""
    X, Y, groups, hx, hy, sup = _grouped_support(rho)
    Xa = np.vstack([X, hx])
    ga = np.r_[groups, np.full(len(hx), -1)]
    same = (ga[:, None] == ga[None, :]).astype(float)
    xq = np.array([[48.0, 51.0], [10.0, 90.0]])
    c = np.where(ga == -1, 1.0 + rho, 1.0)
    mean, var = sup.predict(xq)
    for a in range(2):
        h = HYP[a]
        K = _dense_kernel(Xa, Xa, h) * (1 + rho * same) + (h[1] ** 2 + 1e-8) * np.eye(len(Xa))
        ks = _dense_kernel(Xa, xq, h) * c[:, None]
        ya = np.r_[Y[:, a], hy[:, a]]
        np.testing.assert_allclose(mean[:, a], ks.T @ np.linalg.solve(K, ya), rtol=1e-8)
        want_v = (1 + rho) * h[0] ** 2 - np.sum(ks * np.linalg.solve(K, ks), axis=0)
        np.testing.assert_allclose(var[:, a], want_v, rtol=1e-7, atol=1e-10)
    m, V, _ = output_moments(xq[0], 1e-10 * np.eye(2), sup, include_noise=False)
    np.testing.assert_allclose(m, mean[0], rtol=1e-6)
    np.testing.assert_allclose(np.diag(V), var[0], rtol=1e-5, atol=1e-8)
    st = StackedSupports.build([sup])
    S0 = np.array([[30.0, 8.0], [8.0, 20.0]])
    ms, cs = propagate_stacked(xq[0], S0, st, np.full(6, 3.0))
    m1, c1 = propagate_pattern(xq[0], S0, sup, np.full(6, 3.0))
    np.testing.assert_allclose(ms[0], m1, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(cs[0], c1, rtol=1e-9, atol=1e-9 * np.abs(c1).max())


def test_multistep_moment_matching_agrees_with_sampling() -> None:
    """Several steps: the moment-matched Gaussian vs sampled trajectories (Joseph 2010)."""
    rng = np.random.default_rng(2)
    X = np.column_stack([rng.uniform(0, 300, 80), rng.uniform(-30, 30, 80)])
    Y = np.column_stack([np.full(80, 4.0), -0.02 * X[:, 1]]) + 0.1 * rng.normal(size=(80, 2))
    hyp = np.array([[3.0, 0.3, 60.0, 60.0], [1.0, 0.2, 60.0, 30.0]])
    sup = PatternSupport.build(X, Y, hyp)
    dts = np.full(8, 5.0)
    means, covs = propagate_pattern(np.array([20.0, 5.0]), np.zeros((2, 2)), sup, dts)
    n = 8000
    x = np.tile([20.0, 5.0], (n, 1))
    for dt in dts:
        fm, fv = sup.predict(x, include_noise=True)
        x = x + dt * (fm + np.sqrt(fv) * rng.standard_normal(fm.shape))
    np.testing.assert_allclose(means[-1], x.mean(axis=0), atol=0.05 * np.sqrt(covs[-1][0, 0])
                               + 5 * x.std(axis=0).max() / np.sqrt(n))
    np.testing.assert_allclose(np.diag(covs[-1]), x.var(axis=0), rtol=0.1)


@pytest.mark.parametrize("S0", [np.zeros((2, 2)), np.array([[30.0, 8.0], [8.0, 20.0]]),
                                1e4 * np.eye(2)])
def test_batched_propagation_equals_per_pattern_path(S0: np.ndarray) -> None:
    """The stacked path (all components in one pass) reproduces the per-pattern loop: supports
    of different sizes (padding), an empty one (new pattern), a far-away one (every point
    pruned), and a wide domain where most points are pruned (the compiled kernels gather the
    kept points of each component)."""
    rng = np.random.default_rng(5)
    sups = []
    for k, n in enumerate((60, 17, 33)):
        X, Y = _data(n, seed=10 + k)
        hyp = HYP * np.array([1.0, 1.0, 1.0 + 0.3 * k, 1.0 - 0.2 * k])   # per-pattern Λ
        sups.append(PatternSupport.build(X, Y, hyp))
    wide = np.column_stack([rng.uniform(0, 2000, 90), rng.uniform(0, 100, 90)])
    sups.append(PatternSupport.build(wide, np.column_stack([np.ones(90), 0.1 * np.ones(90)]),
                                     HYP))
    sups.append(PatternSupport.build(np.zeros((0, 2)), np.zeros((0, 2)), HYP))
    far = rng.uniform(1e5, 1e5 + 50, (12, 2))
    sups.append(PatternSupport.build(far, rng.normal(size=(12, 2)), HYP))
    st = StackedSupports.build(sups)
    assert st.matches(sups) and not st.matches(sups[:-1])
    dts = np.full(12, 4.0)
    mu0 = np.array([45.0, 50.0])
    for noise in (True, False):
        ms, cs = propagate_stacked(mu0, S0, st, dts, noise)
        assert ms.shape == (len(sups), 12, 2) and cs.shape == (len(sups), 12, 2, 2)
        for k, s in enumerate(sups):
            m1, c1 = propagate_pattern(mu0, S0, s, dts, noise)
            np.testing.assert_allclose(ms[k], m1, rtol=1e-9, atol=1e-9)
            np.testing.assert_allclose(cs[k], c1, rtol=1e-9, atol=1e-9 * np.abs(c1).max())


def test_dpgp_propagate_equals_per_pattern_mixture() -> None:
    """DPGP.propagate (batched, cached) = the moment-matched mixture of per-pattern
    propagations with the same components (weight floor applied, renormalised)."""
    from firmware_sim.world.scenarios import get_scenario
    from ground.motion.dpgp import DPGP
    from ground.motion.dpgp.prediction import WEIGHT_FLOOR, components

    trajs, _ = get_scenario("blocks").generate(24, seed=3)
    m = DPGP.from_preset("default", {"sampler.n_sweeps": 1}, random_state=0).fit(trajs)
    K = m.n_patterns_
    assert K >= 2
    w = np.linspace(1.0, 2.0, K + 1)
    w[0] = 0.5 * WEIGHT_FLOOR * w.sum()          # below the floor: dropped
    x0 = trajs[0].xy[3]
    S0 = np.array([[400.0, 50.0], [50.0, 900.0]])
    means, covs = m.propagate(x0, S0, w, m.dt_, 15)
    again = m.propagate(x0, S0, w, m.dt_, 15)      # served from the stacked cache
    np.testing.assert_array_equal(again[1], covs)
    comps = components(m.settings(), m.state_, w)
    assert len(comps) == K and abs(sum(c[0] for c in comps) - 1.0) < 1e-12
    dts = np.full(15, m.dt_)
    ref_m, ref_c = [], []
    for _, s in comps:
        a, b = propagate_pattern(x0, S0, s, dts, include_noise=False)     # persistent noise
        b = b + (np.cumsum(dts) ** 2)[:, None, None] * np.diag(s.hyp[:, 1] ** 2)[None]
        ref_m.append(a)
        ref_c.append(b)
    rm, rc = mix_gaussians(np.array([c[0] for c in comps]), np.stack(ref_m), np.stack(ref_c))
    np.testing.assert_allclose(means, rm, rtol=1e-9, atol=1e-6)
    np.testing.assert_allclose(covs, rc, rtol=1e-8, atol=1e-6)


@pytest.mark.parametrize("joint", [True, False])
@pytest.mark.parametrize("scale", [1.0, 1.3])
def test_batched_prior_predictive_equals_per_draw(joint: bool, scale: float,
                                                  monkeypatch) -> None:
    """Eq. 3.9's Monte Carlo terms, all draws at once, = the per-draw prior predictive
    (joint and pointwise), also through the per-draw fallback when the batch fails."""
    from ground.motion import gp as gpmod

    rng = np.random.default_rng(11)
    X = rng.normal(size=(9, 2)) * 30.0
    y = rng.normal(size=9)
    H = np.exp(rng.normal(size=(20, 4))) * np.array([1.0, 0.3, 40.0, 40.0])
    want = np.array([(gpmod.joint_log_predictive if joint else gpmod.marginal_log_predictive)(
        X, None, h, X, y, scale) for h in H])
    got = gpmod.prior_log_predictive_batch(X, y, H, scale, joint)
    np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-9)
    assert gpmod.prior_log_predictive_batch(X[:0], y[:0], H, scale, joint).shape == (20,)
    if joint:
        def fail(_):
            raise np.linalg.LinAlgError("forced")
        monkeypatch.setattr(gpmod.np.linalg, "cholesky", fail)
        np.testing.assert_allclose(gpmod.prior_log_predictive_batch(X, y, H, scale, joint),
                                   want, rtol=1e-10, atol=1e-9)


def test_kernel_warm_up_matches_the_real_call_types() -> None:
    """``warm_up`` compiles the same specialisation the propagation uses, so a mission's
    first timed decision does not compile another one."""
    from ground.motion import moment_matching_kernels as kernels

    kernels.warm_up()
    X, Y = _data(25, seed=3)
    st = StackedSupports.build([PatternSupport.build(X, Y, HYP)] * 2)
    propagate_stacked(X[0], np.eye(2), st, np.full(3, 2.0))
    assert len(kernels.fill_step.signatures) == 1
    assert len(kernels.finish_step.signatures) == 1


def test_lapack_helpers_equal_scipy_bit_for_bit() -> None:
    """The thin LAPACK calls return what scipy.linalg's validated functions return, bit for
    bit (F- and C-ordered factors), and reject a matrix that is not positive definite."""
    from scipy import linalg

    from ground.motion import gp_lapack as gl

    rng = np.random.default_rng(4)
    A = rng.normal(size=(40, 40))
    K = A @ A.T + 40 * np.eye(40)
    B = rng.normal(size=(40, 7))
    L = gl.chol(K)
    assert np.array_equal(L, linalg.cholesky(K, lower=True, check_finite=False))
    for LL in (L, np.ascontiguousarray(L)):
        assert np.array_equal(gl.tsolve(LL, B), linalg.solve_triangular(LL, B, lower=True))
        assert np.array_equal(gl.tsolve(LL, B[:, 0]),
                              linalg.solve_triangular(LL, B[:, 0], lower=True))
    assert np.array_equal(gl.cho_solve_lower(L, B[:, 0]), linalg.cho_solve((L, True), B[:, 0]))
    D = K.copy()
    gl.add_to_diagonal(D, 2.5)
    assert np.array_equal(D, K + 2.5 * np.eye(40))
    with pytest.raises(linalg.LinAlgError):
        gl.chol(-K)


@pytest.mark.parametrize("joint", [True, False])
def test_pattern_prior_stack_equals_per_pattern_bit_for_bit(joint: bool, monkeypatch) -> None:
    """The far patterns' prior predictives of one query, evaluated as one stack (in chunks),
    are the per-pattern values bit for bit, so the sampler's choices do not change."""
    from ground.motion import gp as gpmod

    monkeypatch.setattr(gpmod, "STACK_ELEMENTS", 3 * 31 * 31)   # chunks of 3 patterns
    rng = np.random.default_rng(5)
    X = rng.normal(size=(31, 2)) * 300.0
    y = rng.normal(size=31)
    H = np.exp(rng.normal(size=(8, 4))) * np.array([1.0, 0.3, 400.0, 400.0])
    for s in (1.0, 1.01):
        f = gpmod.joint_log_predictive if joint else gpmod.marginal_log_predictive
        want = np.array([f(X, None, h, X, y, s) for h in H])
        assert np.array_equal(gpmod.prior_log_predictive_stack(X, y, H, s, joint), want)
