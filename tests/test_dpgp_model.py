"""DPGP (eqs. 3.3, 3.6–3.9, Algorithm 1) against brute force, and behaviour on synthetic data."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.special import logsumexp

from ground.motion.base import Prediction
from ground.motion.dpgp import DPGP
from ground.motion.gp_threads import blas_single_thread
from kestrel.tracks.trajectory import Trajectory


def _line(track: str, start, velocity, n: int, rng, dt: float = 5.0, noise: float = 0.5):
    t = np.cumsum(np.r_[0.0, dt * (1 + 0.2 * rng.uniform(-1, 1, n - 1))])
    xy = np.asarray(start, float) + t[:, None] * np.asarray(velocity, float)
    return Trajectory(track, t, xy + rng.normal(0, noise, xy.shape))


def crossing_flows(n_each: int = 8, seed: int = 0, n: int = 12):
    """Two straight flows crossing at the origin: eastbound and northbound."""
    rng = np.random.default_rng(seed)
    trajs, labels = [], []
    for k in range(n_each):
        trajs.append(_line(f"e{k}", (-150, rng.normal(0, 5)), (5.0, 0.0), n, rng))
        labels.append(0)
        trajs.append(_line(f"n{k}", (rng.normal(0, 5), -150), (0.0, 5.0), n, rng))
        labels.append(1)
    return trajs, np.array(labels)


def _dense_kernel(A, B, h):
    d = A[:, None, :] - B[None, :, :]
    return h[0] ** 2 * np.exp(-0.5 * ((d[..., 0] / h[2]) ** 2 + (d[..., 1] / h[3]) ** 2))


def _brute_loglik(X, Y, Xc, Yc, hyp, likelihood, gc=None, rho=0.0):
    """log l of eq. 3.3 by dense linear algebra (np.linalg.solve); ``gc`` = trajectory of
    each conditioning point, ``rho`` = per-trajectory flow deviation (kernel × (1 + ρ) within
    a trajectory, the query being one trajectory of its own)."""
    tot = 0.0
    gc = np.zeros(len(Xc)) if gc is None else np.asarray(gc)
    same = (gc[:, None] == gc[None, :]).astype(float)
    for d in range(2):
        h = hyp[d]
        Kqq = (1 + rho) * _dense_kernel(X, X, h) + (h[1] ** 2 + 1e-8) * np.eye(len(X))
        if len(Xc):
            K = (_dense_kernel(Xc, Xc, h) * (1 + rho * same)
                 + (h[1] ** 2 + 1e-8) * np.eye(len(Xc)))
            ks = _dense_kernel(Xc, X, h)
            mu = ks.T @ np.linalg.solve(K, Yc[:, d])
            S = Kqq - ks.T @ np.linalg.solve(K, ks)
        else:
            mu, S = np.zeros(len(X)), Kqq
        r = Y[:, d] - mu
        if likelihood == "joint":
            tot += -0.5 * r @ np.linalg.solve(S, r) - 0.5 * np.linalg.slogdet(2 * np.pi * S)[1]
        else:
            v = np.diag(S) - (1e-8 if likelihood == "marginal" else 0.0)
            tot += np.sum(-0.5 * r * r / v - 0.5 * np.log(2 * np.pi * v))
    return tot


@pytest.mark.parametrize("rho", [0.0, 0.3])
@pytest.mark.parametrize("likelihood", ["joint", "marginal"])
@pytest.mark.parametrize("n_max", [10, 1])
def test_gibbs_conditional_matches_enumeration(likelihood: str, n_max: int, rho: float
                                               ) -> None:
    """p(z_i | z_−i) used by the sampler equals eqs. 3.8–3.9 computed by brute force on a
    4-trajectory problem, for every trajectory, including the N_max-nearest path (n_max=1)
    and the cached leave-self-out path (n_max=10), with and without the per-trajectory
    flow deviation ``track_effect``."""
    trajs, _ = crossing_flows(2, seed=1, n=6)
    m = DPGP(n_sweeps=1, random_state=0, n_max=n_max, likelihood=likelihood, n_mc=7,
             track_effect=rho)
    m.fit(trajs)
    for i in range(len(trajs)):
        labels, lw = m._log_weights(m._X[i], m._Y[i], m._desc[i], i, float(m._lnew[i]))
        got = np.exp(lw - logsumexp(lw))
        want = []
        for lab in labels:
            p = m._patterns[lab]
            others = [k for k in p.members if k != i]
            if len(others) > n_max:   # N_max nearest, by the documented distance
                others = m._nearest(m._desc[i], others)
            Xc = np.concatenate([m._X[k] for k in others])
            Yc = np.concatenate([m._Y[k] for k in others])
            gc = np.concatenate([np.full(len(m._X[k]), k) for k in others])
            want.append(np.log(len([k for k in p.members if k != i]))
                        + _brute_loglik(m._X[i], m._Y[i], Xc, Yc, np.exp(p.log_hyp),
                                        likelihood, gc, rho))
        lnew = logsumexp([_brute_loglik(m._X[i], m._Y[i], np.zeros((0, 2)), np.zeros((0, 2)),
                                        m._mc_hyp[s], likelihood, rho=rho)
                          for s in range(m.n_mc)]) - np.log(m.n_mc)
        want.append(np.log(m.alpha_) + lnew)
        want = np.exp(np.array(want) - logsumexp(want))
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-10)


def test_alpha_update_targets_its_posterior() -> None:
    """Escobar–West chain for α with fixed K, N has the stationary law
    p(α | K, N) ∝ Gamma(α; a, b) α^K Γ(α)/Γ(α+N) (Antoniak 1974; E&W eq. 10)."""
    from scipy.special import gammaln

    m = DPGP(alpha_prior=(2.0, 1.0), random_state=3)
    m._reset()
    m._z = [0] * 6 + [1] * 4 + [2] * 2          # N = 12, K = 3
    m._patterns = {0: None, 1: None, 2: None}   # only len() is used
    draws = []
    for _ in range(20000):
        m._resample_alpha()
        draws.append(m.alpha_)
    grid = np.linspace(1e-3, 20, 20000)
    a, b, K, N = 2.0, 1.0, 3, 12
    logp = ((a - 1) * np.log(grid) - b * grid + K * np.log(grid)
            + gammaln(grid) - gammaln(grid + N))
    p = np.exp(logp - logp.max())
    mean = np.sum(grid * p) / np.sum(p)
    d = np.asarray(draws[1000:])
    assert abs(d.mean() - mean) < 0.05 * mean


def test_recovers_two_crossing_flows() -> None:
    trajs, labels = crossing_flows(8, seed=0)
    m = DPGP(n_sweeps=2, random_state=0).fit(trajs)
    z = m.assignments_
    assert m.n_patterns_ == 2
    # a perfect partition, up to relabelling
    assert len(set(zip(z, labels, strict=True))) == 2
    assert len(m.history_n_patterns_) == len(trajs)
    assert sorted(len(p["members"]) for p in m.patterns_) == [8, 8]
    assert m.alpha_ > 0


def test_deterministic_given_seed() -> None:
    trajs, _ = crossing_flows(4, seed=2)
    a = DPGP(n_sweeps=2, random_state=7).fit(trajs)
    b = DPGP(n_sweeps=2, random_state=7).fit(trajs)
    np.testing.assert_array_equal(a.assignments_, b.assignments_)
    assert a.alpha_ == b.alpha_
    for pa, pb in zip(a.patterns_, b.patterns_, strict=True):
        np.testing.assert_array_equal(pa["hyperparameters"], pb["hyperparameters"])


def test_classification_and_prediction_follow_the_right_flow() -> None:
    trajs, labels = crossing_flows(8, seed=0)
    m = DPGP(n_sweeps=1, random_state=0).fit(trajs)
    rng = np.random.default_rng(9)
    east = _line("q", (-140, 2.0), (5.0, 0.0), 6, rng)
    post = m.pattern_posterior(east)
    assert post.shape == (m.n_patterns_ + 1,)
    assert post.sum() == pytest.approx(1.0)
    east_pattern = int(m.assignments_[np.flatnonzero(labels == 0)[0]])
    assert int(np.argmax(post)) == east_pattern and post[east_pattern] > 0.99
    h = np.array([0.0, 10.0, 40.0])
    pred = m.predict(east, h)
    assert isinstance(pred, Prediction) and pred.mean.shape == (3, 2)
    assert pred.cov.shape == (3, 2, 2)
    np.testing.assert_allclose(pred.mean[0], east.xy[-1])
    # moves east at about 5 m/s
    assert 150 < pred.mean[2, 0] - east.xy[-1, 0] < 250
    assert abs(pred.mean[2, 1] - east.xy[-1, 1]) < 20
    assert np.all(np.linalg.eigvalsh(pred.cov[1:]) > 0)
    assert pred.cov[2, 0, 0] > pred.cov[1, 0, 0]
    pm = m.predict(east, h, mode="map")
    np.testing.assert_allclose(pm.mean, pred.mean, atol=1.0)
    # sampling reference (Joseph 2010) agrees with moment matching
    ps = m.predict_samples(east, h, n_samples=2000, random_state=1)
    sd = np.sqrt(pred.cov[2, 0, 0])
    assert abs(ps.mean[2, 0] - pred.mean[2, 0]) < 0.2 * sd + 5 * sd / np.sqrt(2000)
    assert ps.cov[2, 0, 0] == pytest.approx(pred.cov[2, 0, 0], rel=0.25)


def test_flow_and_propagate_shapes_and_mixture() -> None:
    trajs, _ = crossing_flows(6, seed=4)
    m = DPGP(n_sweeps=1, random_state=0).fit(trajs)
    K = m.n_patterns_
    pts = np.array([[-100.0, 0.0], [0.0, -100.0]])
    w = np.zeros(K + 1)
    w[0] = 1.0
    mean, var = m.flow(pts, w)
    assert mean.shape == (2, 2) and var.shape == (2, 2) and np.all(var >= 0)
    mixed, mvar = m.flow(pts, np.r_[np.ones(K), 0.0])
    m0, _ = m.flow(pts, np.eye(K)[0])
    m1, _ = m.flow(pts, np.eye(K)[1])
    np.testing.assert_allclose(mixed, 0.5 * (m0 + m1), atol=1e-10)
    means, covs = m.propagate(np.array([-100.0, 0.0]), np.eye(2), None, 5.0, 20)
    assert means.shape == (20, 2) and covs.shape == (20, 2, 2)
    assert np.all(np.linalg.eigvalsh(covs) > 0)
    with pytest.raises(ValueError):
        m.flow(pts, np.ones(K + 3))


def test_online_add_trajectory_counts_and_refits() -> None:
    trajs, labels = crossing_flows(6, seed=5)
    m = DPGP(n_sweeps=1, refit_every=4, random_state=0)
    for tr in trajs:
        m.add_trajectory(tr)
    assert len(m.history_n_patterns_) == len(trajs)
    assert m.history_n_patterns_[0] == 1
    assert m.n_patterns_ == 2
    assert len(set(zip(m.assignments_, labels, strict=True))) == 2


def test_bad_configuration_is_rejected() -> None:
    with pytest.raises(ValueError):
        DPGP(alpha_prior=(0.0, 1.0))
    with pytest.raises(ValueError):
        DPGP(n_max=0)
    with pytest.raises(ValueError):
        DPGP(likelihood="other")
    with pytest.raises(RuntimeError):
        DPGP().predict(Trajectory("a", [0, 1], [[0, 0], [1, 1]]), np.array([1.0]))


def test_irregular_timing_and_resampling() -> None:
    from ground.motion.dpgp import prepare

    t = np.array([0.0, 1.0, 4.0, 4.5, 9.0, 10.0])
    tr = Trajectory("a", t, np.column_stack([3.0 * t, -1.0 * t]))
    X, Y = prepare(tr, None)
    assert X.shape == (5, 2) and np.allclose(Y, [3.0, -1.0])
    X2, Y2 = prepare(tr, 2.0)
    assert X2.shape == (5, 2) and np.allclose(Y2, [3.0, -1.0])
    np.testing.assert_allclose(X2[:, 0], 3.0 * np.arange(0.0, 10.0, 2.0))
    m = DPGP(n_sweeps=0, random_state=0, dt=2.0).fit([tr, tr])
    assert m.dt_ == 2.0
    # horizons off the integration grid are hit exactly
    p = m.predict(tr.until(4.5), np.array([1.0, 3.0]))
    assert p.mean.shape == (2, 2) and np.all(np.diff(p.cov[:, 0, 0]) > 0)


def test_far_pattern_shortcut_matches_conditioning() -> None:
    """A pattern far (> 7 length scales) from the query: the shortcut (GP prior predictive)
    equals the conditioned likelihood computed by brute force."""
    from ground.motion.dpgp import descriptor

    trajs, _ = crossing_flows(3, seed=6, n=8)
    m = DPGP(n_sweeps=1, random_state=0).fit(trajs)
    p = m._patterns[m._order[0]]
    hyp = np.exp(p.log_hyp)
    shift = 8.0 * hyp[:, 2:].max() + 400.0
    X, Y = m._X[0] + shift, m._Y[0]
    assert m._far(X, p, hyp)
    got = m._loglik(X, Y, descriptor(X), p, None)
    Xc = np.concatenate([m._X[k] for k in p.members])
    Yc = np.concatenate([m._Y[k] for k in p.members])
    gc = np.concatenate([np.full(len(m._X[k]), k) for k in p.members])
    want = _brute_loglik(X, Y, Xc, Yc, hyp, m.likelihood, gc, m.track_effect)
    assert got == pytest.approx(want, abs=1e-6)


def test_persistent_noise_model_widens_long_horizons() -> None:
    trajs, _ = crossing_flows(4, seed=8)
    m = DPGP(n_sweeps=0, random_state=0, noise_model="white").fit(trajs)
    q = trajs[0].until(trajs[0].t[5])
    h = np.array([5.0, 50.0])
    white = m.predict(q, h)
    m.noise_model = "persistent"
    pers = m.predict(q, h)
    np.testing.assert_allclose(pers.mean, white.mean, atol=0.5)  # Σ feeds back into μ
    sn2 = np.exp(2 * m._patterns[m._order[0]].log_hyp[:, 1])
    assert np.trace(pers.cov[1]) > np.trace(white.cov[1])
    assert np.trace(pers.cov[1]) >= 50.0 ** 2 * sn2.min()
    ps = m.predict_samples(q, h, n_samples=3000, random_state=0)
    assert np.trace(ps.cov[1]) == pytest.approx(np.trace(pers.cov[1]), rel=0.15)
    with pytest.raises(ValueError):
        DPGP(noise_model="pink")


def test_prediction_conditions_on_the_histories_own_velocity() -> None:
    """eq. 3.3 conditions on x_{1:t}: a target moving faster than its pattern is predicted
    faster than the pattern alone would predict."""
    trajs, _ = crossing_flows(6, seed=0)
    m = DPGP(n_sweeps=0, random_state=0, history_points=0).fit(trajs)
    rng = np.random.default_rng(3)
    fast = _line("q", (-140, 0.0), (8.0, 0.0), 6, rng, noise=0.1)
    h = np.array([10.0])
    base = m.predict(fast, h, mode="map").mean[0, 0] - fast.xy[-1, 0]
    m.history_points = 5
    cond = m.predict(fast, h, mode="map").mean[0, 0] - fast.xy[-1, 0]
    assert 40 < base < 65          # pattern speed ~5 m/s
    assert base + 1.0 < cond < 80  # pulled towards the target's own 8 m/s


def _set_partitions(items: list[int]):
    if not items:
        yield []
        return
    first, rest = items[0], items[1:]
    for part in _set_partitions(rest):
        for k in range(len(part)):
            yield part[:k] + [[first] + part[k]] + part[k + 1:]
        yield [[first]] + part


def _brute_cluster_logml(X, Y, g, hyp, rho):
    """log p(Y | θ) of a set of trajectories as one pattern (points of trajectory g), with
    the per-trajectory deviation: signal kernel × (1 + ρ [same trajectory])."""
    same = (g[:, None] == g[None, :]).astype(float)
    tot = 0.0
    for d in range(2):
        h = hyp[d]
        K = _dense_kernel(X, X, h) * (1 + rho * same) + (h[1] ** 2 + 1e-8) * np.eye(len(X))
        tot += (-0.5 * Y[:, d] @ np.linalg.solve(K, Y[:, d])
                - 0.5 * np.linalg.slogdet(2 * np.pi * K)[1])
    return tot


def _canonical(z) -> tuple[int, ...]:
    seen: dict[int, int] = {}
    return tuple(seen.setdefault(int(v), len(seen)) for v in z)


def _shared_theta_model(trajs, hyp: np.ndarray, alpha: float) -> DPGP:
    """A DPGP whose patterns (and the single eq. 3.9 draw) all use the fixed ``hyp``: its
    target is then exactly the DP posterior over partitions with θ shared."""
    m = DPGP(n_sweeps=0, n_mc=1, refit_every=0, random_state=0, shared_noise=False).fit(trajs)
    m._mc_hyp = hyp[None].copy()
    m._lnew_s = np.array([m._new_loglik_samples(m._X[i], m._Y[i]) for i in range(len(trajs))])
    m._lnew = m._lnew_s[:, 0].copy()
    for p in m._patterns.values():
        p.log_hyp = np.log(hyp)
        p.invalidate()
    m.alpha_ = alpha
    return m


@pytest.mark.slow
@pytest.mark.parametrize("with_gibbs", [False, True])
def test_split_merge_chain_matches_enumerated_posterior(with_gibbs: bool) -> None:
    """Split–merge moves alone (and interleaved with Gibbs scans) sample the DP posterior
    over partitions, computed by enumerating all 15 partitions of 4 trajectories with
    dense-solve GP marginal likelihoods (α^K Π Γ(n_c) Π p(Y_c | θ))."""
    rng = np.random.default_rng(4)
    trajs = [_line("a0", (-30, 0), (3.0, 0.0), 5, rng, noise=1.5),
             _line("a1", (-25, 4), (3.0, 0.5), 5, rng, noise=1.5),
             _line("b0", (0, -30), (0.5, 3.0), 5, rng, noise=1.5),
             _line("b1", (-4, -25), (1.0, 2.5), 5, rng, noise=1.5)]
    hyp = np.array([[3.0, 2.0, 30.0, 30.0], [3.0, 2.0, 30.0, 30.0]])
    alpha = 1.0
    m = _shared_theta_model(trajs, hyp, alpha)
    logp = {}
    for part in _set_partitions([0, 1, 2, 3]):
        lp = len(part) * np.log(alpha)
        for c in part:
            X = np.concatenate([m._X[k] for k in c])
            Y = np.concatenate([m._Y[k] for k in c])
            g = np.concatenate([np.full(len(m._X[k]), k) for k in c])
            lp += float(np.sum(np.log(np.arange(1, len(c))))) + _brute_cluster_logml(
                X, Y, g, hyp, m.track_effect)
        z = np.empty(4, int)
        for ci, c in enumerate(part):
            z[c] = ci
        logp[_canonical(z)] = lp
    keys = list(logp)
    exact = np.exp(np.array([logp[k] for k in keys]) - logsumexp(list(logp.values())))
    assert exact.max() < 0.6   # the posterior is spread (0.51 / 0.29 / …): the test can fail
    counts = dict.fromkeys(keys, 0)
    n_iter = 2500 if with_gibbs else 5000
    with blas_single_thread():
        for _ in range(n_iter):
            if with_gibbs:
                for i in m._rng.permutation(4):
                    m._gibbs_step(int(i))
            m._split_merge()
            counts[_canonical(m._z)] += 1
    freq = np.array([counts[k] for k in keys]) / n_iter
    assert 0.5 * np.abs(freq - exact).sum() < 0.05, (freq.round(3), exact.round(3))


def test_split_merge_separates_two_flows_started_merged() -> None:
    """Two crossing flows forced into one pattern: single-trajectory Gibbs moves rarely
    undo that, a few split–merge moves do (to the true partition)."""
    trajs, labels = crossing_flows(8, seed=1)
    m = DPGP(n_sweeps=0, random_state=0, n_split_merge=5).fit(trajs)
    lab = m._z[0]
    for k in range(len(trajs)):
        m._move(k, lab)
    m._fit_hyper(m._patterns[lab])
    assert len(m._patterns) == 1
    for _ in range(40):
        if m._split_merge():
            break
    assert len(m._patterns) == 2                                # the first accepted move
    with blas_single_thread():
        for _ in range(2):
            m._sweep()                                          # Gibbs + split–merge + refits
    assert len(m._patterns) == 2
    assert len(set(zip(m._z, labels, strict=True))) == 2


def _same_route_two_speeds(n_each: int = 6, seed: int = 0):
    """One L-shaped route (east, then north), driven at 3 m/s by half the targets and at
    6 m/s by the others."""
    rng = np.random.default_rng(seed)
    way = np.array([[-300.0, 0.0], [0.0, 0.0], [0.0, 300.0]])
    seg = np.linalg.norm(np.diff(way, axis=0), axis=1)
    trajs = []
    for k in range(2 * n_each):
        v = 3.0 if k % 2 == 0 else 6.0
        t = np.arange(0.0, seg.sum() / v, 10.0)
        s = v * t
        xy = np.stack([np.interp(s, np.r_[0, np.cumsum(seg)], way[:, d]) for d in range(2)], 1)
        trajs.append(Trajectory(f"r{k}", t, xy + rng.normal(0, 1.0, xy.shape)))
    return trajs


def test_speed_normalised_patterns_are_speed_invariant() -> None:
    trajs = _same_route_two_speeds()
    m = DPGP(n_sweeps=2, random_state=0, track_effect=0.0, normalise_speed=True).fit(trajs)
    # both speed bands follow one relative flow field
    assert m.n_patterns_ == 1
    speeds = np.array(m._speeds)
    np.testing.assert_allclose(speeds[0::2], 3.0, rtol=0.1)
    np.testing.assert_allclose(speeds[1::2], 6.0, rtol=0.1)
    assert 3.0 < m.speed_ref_ < 6.0
    # a time-rescaled history has the same scaled tuples, hence the same likelihoods
    q = trajs[0].until(trajs[0].t[3])     # 90 m along the 300 m eastbound leg
    fast = Trajectory("f", q.t / 2.0, q.xy)
    np.testing.assert_allclose(m.log_likelihoods(fast), m.log_likelihoods(q), rtol=1e-10)
    assert m.history_speed(fast) == pytest.approx(2 * m.history_speed(q))
    # ... and prediction walks the route at the target's own speed
    for tr, v in ((q, 3.0), (fast, 6.0)):
        pred = m.predict(tr, np.array([30.0]))
        step = np.linalg.norm(pred.mean[0] - tr.xy[-1])
        assert step == pytest.approx(30.0 * v, rel=0.15)
    # the planner interface and the flow scale the relative field by the given speed
    x0 = q.xy[-1]
    m1, _ = m.propagate(x0, np.eye(2), None, 10.0, 3, speed=3.0)
    m2, _ = m.propagate(x0, np.eye(2), None, 5.0, 3, speed=6.0)   # the same 30 m steps
    assert np.linalg.norm(m2[-1] - m1[-1]) < 0.05 * np.linalg.norm(m1[-1] - x0)
    f3, _ = m.flow(x0[None], speed=3.0)
    f6, v6 = m.flow(x0[None], speed=6.0)
    np.testing.assert_allclose(f6, 2 * f3)
    with pytest.raises(ValueError, match="speed"):
        m.propagate(x0, np.eye(2), None, 10.0, 3, speed=-1.0)


def test_without_normalisation_speed_bands_split() -> None:
    """The contrast of the test above: the thesis's kernel on raw derivatives scores the
    second speed band as a different flow."""
    trajs = _same_route_two_speeds()
    m = DPGP(n_sweeps=2, random_state=0, track_effect=0.0).fit(trajs)
    assert m.n_patterns_ >= 2
    assert m.speed_ref_ == 1.0 and set(m._speeds) == {1.0}


def test_nearest_prediction_support_equals_the_full_pattern_when_nothing_is_dropped() -> None:
    """With N_max above every pattern's size and no thinning, the per-history support of
    ``prediction_support="nearest"`` conditions on the same points as an uncapped pattern
    support, so the two predictions agree to rounding."""
    trajs, _ = crossing_flows(4, seed=5, n=8)
    kw = dict(n_sweeps=1, random_state=0, n_max=50, max_support=10 ** 6,
              support_spacing=0.0, max_cond_points=10 ** 6)
    a = DPGP(**kw, prediction_support="pattern").fit(trajs)
    b = DPGP(**kw, prediction_support="nearest").fit(trajs)
    q = trajs[0].until(trajs[0].t[4])
    h = np.array([10.0, 30.0, 60.0])
    pa, pb = a.predict(q, h), b.predict(q, h)
    np.testing.assert_allclose(pb.mean, pa.mean, rtol=1e-7, atol=1e-6)
    np.testing.assert_allclose(pb.cov, pa.cov, rtol=1e-6, atol=1e-6)
    sa = a.predict_samples(q, h, n_samples=50, random_state=3)
    sb = b.predict_samples(q, h, n_samples=50, random_state=3)
    np.testing.assert_allclose(sb.mean, sa.mean, rtol=1e-7, atol=1e-6)


def test_prediction_support_is_validated() -> None:
    with pytest.raises(ValueError, match="prediction_support"):
        DPGP(prediction_support="local")


def test_length_scale_bound_is_the_data_resolution() -> None:
    """DataScale.resolution is the median nearest-neighbour distance between flow-tuple
    positions (brute force), and ML-II length scales are bounded below by it."""
    from ground.motion.dpgp_prior import DataScale

    rng = np.random.default_rng(4)
    X = rng.uniform(0, 100, (60, 2))
    d = np.linalg.norm(X[:, None] - X[None], axis=2)
    np.fill_diagonal(d, np.inf)
    sc = DataScale.from_data(X, rng.normal(size=(60, 2)))
    assert sc.resolution == pytest.approx(np.median(d.min(axis=1)), rel=1e-12)
    trajs, _ = crossing_flows(8, seed=0)
    m = DPGP(n_sweeps=1, random_state=0).fit(trajs)
    lo = np.exp(m._bounds(0)[2, 0])
    assert lo == pytest.approx(max(1e-3 * m.scale_.extent, m.scale_.resolution))
    for p in m.patterns_:
        assert np.all(p["hyperparameters"][:, 2:] >= lo * (1 - 1e-9))


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_crossing_flows_are_not_over_split(seed: int) -> None:
    """Without the resolution bound, seeds 0 and 3 split a straight flow into 3–4 patterns
    (length scales of 0.3–1.2 m used as extra noise); with it every seed finds 2."""
    trajs, labels = crossing_flows(8, seed=0)
    m = DPGP(n_sweeps=2, random_state=seed).fit(trajs)
    assert m.n_patterns_ == 2
    assert len(set(zip(m.assignments_, labels, strict=True))) == 2
