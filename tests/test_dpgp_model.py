"""DPGP (eqs. 3.3, 3.6–3.9, Algorithm 1) against brute force, and behaviour on synthetic data."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.special import logsumexp

from ground.motion.base import Prediction
from ground.motion.dpgp import DPGP, DPGPState
from ground.motion.dpgp import hyperparameters as hp
from ground.motion.dpgp import likelihoods as lk
from ground.motion.dpgp import sampler as sm
from ground.motion.dpgp.presets import preset_params
from ground.motion.gp_threads import blas_single_thread
from kestrel.tracks.trajectory import Trajectory


def make(random_state: int | None = None, **options) -> DPGP:
    """A DPGP with the default preset and ``options`` by their (bare or dotted) names."""
    return DPGP(random_state=random_state, **preset_params("default", options))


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
    m = make(n_sweeps=1, random_state=0, n_max=n_max, likelihood=likelihood, n_mc=7,
             track_effect=rho)
    m.fit(trajs)
    for i in range(len(trajs)):
        st = m.state_
        labels, lw = lk.log_weights(m.settings(), st, st.X[i], st.Y[i], st.desc[i], i,
                                    float(st.lnew[i]))
        got = np.exp(lw - logsumexp(lw))
        want = []
        for lab in labels:
            p = m.state_.patterns[lab]
            others = [k for k in p.members if k != i]
            if len(others) > n_max:   # N_max nearest, by the documented distance
                others = lk.nearest(m.settings(), m.state_, m.state_.desc[i], others)
            Xc = np.concatenate([m.state_.X[k] for k in others])
            Yc = np.concatenate([m.state_.Y[k] for k in others])
            gc = np.concatenate([np.full(len(m.state_.X[k]), k) for k in others])
            want.append(np.log(len([k for k in p.members if k != i]))
                        + _brute_loglik(m.state_.X[i], m.state_.Y[i], Xc, Yc, np.exp(p.log_hyp),
                                        likelihood, gc, rho))
        lnew = logsumexp([_brute_loglik(st.X[i], st.Y[i], np.zeros((0, 2)), np.zeros((0, 2)),
                                        st.mc_hyp[s], likelihood, rho=rho)
                          for s in range(m.sampler.n_mc)]) - np.log(m.sampler.n_mc)
        want.append(np.log(m.alpha_) + lnew)
        want = np.exp(np.array(want) - logsumexp(want))
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-10)


def test_alpha_update_targets_its_posterior() -> None:
    """Escobar–West chain for α with fixed K, N has the stationary law
    p(α | K, N) ∝ Gamma(α; a, b) α^K Γ(α)/Γ(α+N) (Antoniak 1974; E&W eq. 10)."""
    from scipy.special import gammaln

    cfg = DPGP(alpha_prior=(2.0, 1.0)).settings()
    st = DPGPState.empty(random_state=3, alpha=2.0, dt=1.0, n_mc=cfg.sampler.n_mc)
    st.z = [0] * 6 + [1] * 4 + [2] * 2          # N = 12, K = 3
    st.patterns = {0: None, 1: None, 2: None}   # type: ignore[dict-item]  # only len() is used
    draws = []
    for _ in range(20000):
        sm.resample_alpha(cfg, st)
        draws.append(st.alpha)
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
    m = make(n_sweeps=2, random_state=0).fit(trajs)
    z = m.assignments_
    assert m.n_patterns_ == 2
    # a perfect partition, up to relabelling
    assert len(set(zip(z, labels, strict=True))) == 2
    assert len(m.history_n_patterns_) == len(trajs)
    assert sorted(len(p["members"]) for p in m.patterns_) == [8, 8]
    assert m.alpha_ > 0


def test_deterministic_given_seed() -> None:
    trajs, _ = crossing_flows(4, seed=2)
    a = make(n_sweeps=2, random_state=7).fit(trajs)
    b = make(n_sweeps=2, random_state=7).fit(trajs)
    np.testing.assert_array_equal(a.assignments_, b.assignments_)
    assert a.alpha_ == b.alpha_
    for pa, pb in zip(a.patterns_, b.patterns_, strict=True):
        np.testing.assert_array_equal(pa["hyperparameters"], pb["hyperparameters"])


def test_classification_and_prediction_follow_the_right_flow() -> None:
    trajs, labels = crossing_flows(8, seed=0)
    m = make(n_sweeps=1, random_state=0).fit(trajs)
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
    m = make(n_sweeps=1, random_state=0).fit(trajs)
    K = m.n_patterns_
    pts = np.array([[-100.0, 0.0], [0.0, -100.0]])
    w = np.zeros(K + 1)
    w[0] = 1.0
    mean, var = m.flow(pts, w)
    assert mean.shape == (2, 2) and var.shape == (2, 2) and np.all(var >= 0)
    mixed, _ = m.flow(pts, np.r_[np.ones(K), 0.0])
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
    m = make(n_sweeps=1, refit_every=4, random_state=0)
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
        make(n_max=0)
    with pytest.raises(ValueError):
        make(likelihood="other")
    with pytest.raises(RuntimeError):
        DPGP().predict(Trajectory("a", [0, 1], [[0, 0], [1, 1]]), np.array([1.0]))


def test_irregular_timing_and_resampling() -> None:
    from ground.motion.dpgp.tuples import prepare

    t = np.array([0.0, 1.0, 4.0, 4.5, 9.0, 10.0])
    tr = Trajectory("a", t, np.column_stack([3.0 * t, -1.0 * t]))
    X, Y = prepare(tr, None)
    assert X.shape == (5, 2) and np.allclose(Y, [3.0, -1.0])
    X2, Y2 = prepare(tr, 2.0)
    assert X2.shape == (5, 2) and np.allclose(Y2, [3.0, -1.0])
    np.testing.assert_allclose(X2[:, 0], 3.0 * np.arange(0.0, 10.0, 2.0))
    m = make(n_sweeps=0, random_state=0, dt=2.0).fit([tr, tr])
    assert m.dt_ == 2.0
    # horizons off the integration grid are hit exactly
    p = m.predict(tr.until(4.5), np.array([1.0, 3.0]))
    assert p.mean.shape == (2, 2) and np.all(np.diff(p.cov[:, 0, 0]) > 0)


def test_far_pattern_shortcut_matches_conditioning() -> None:
    """A pattern far (> 7 length scales) from the query: the shortcut (GP prior predictive)
    equals the conditioned likelihood computed by brute force."""
    from ground.motion.dpgp.tuples import descriptor

    trajs, _ = crossing_flows(3, seed=6, n=8)
    m = make(n_sweeps=1, random_state=0).fit(trajs)
    p = m.state_.patterns[m.state_.order[0]]
    hyp = np.exp(p.log_hyp)
    shift = 8.0 * hyp[:, 2:].max() + 400.0
    X, Y = m.state_.X[0] + shift, m.state_.Y[0]
    assert lk.far(m.state_, X, p, hyp)
    got = lk.loglik(m.settings(), m.state_, X, Y, descriptor(X), p, None)
    Xc = np.concatenate([m.state_.X[k] for k in p.members])
    Yc = np.concatenate([m.state_.Y[k] for k in p.members])
    gc = np.concatenate([np.full(len(m.state_.X[k]), k) for k in p.members])
    want = _brute_loglik(X, Y, Xc, Yc, hyp, m.approximations.likelihood, gc,
                         m.kernel.track_effect)
    assert got == pytest.approx(want, abs=1e-6)


def test_persistent_noise_adds_t2_sigma_n2() -> None:
    """With noise the predicted covariance is the noise-free flow's plus t² σ_n² (a
    persistent offset), the means unchanged; the sampling reference (one offset per path)
    agrees."""
    trajs, _ = crossing_flows(4, seed=8)
    m = make(n_sweeps=0, random_state=0).fit(trajs)
    q = trajs[0].until(trajs[0].t[5])
    h = np.array([5.0, 50.0])
    pers = m.predict(q, h, mode="map")
    quiet = make(n_sweeps=0, random_state=0, include_noise=False).fit(trajs)
    flow_only = quiet.predict(q, h, mode="map")
    np.testing.assert_allclose(pers.mean, flow_only.mean, rtol=1e-12)
    j = int(np.argmax(m.pattern_posterior(q)))
    sn2 = np.exp(2 * m.state_.patterns[m.state_.order[j]].log_hyp[:, 1])
    for k, t in enumerate(h):
        np.testing.assert_allclose(pers.cov[k] - flow_only.cov[k], np.diag(t * t * sn2),
                                   rtol=1e-9, atol=1e-9)
    ps = m.predict_samples(q, h, n_samples=3000, random_state=0, mode="map")
    assert np.trace(ps.cov[1]) == pytest.approx(np.trace(pers.cov[1]), rel=0.15)


def test_prediction_conditions_on_the_histories_own_velocity() -> None:
    """eq. 3.3 conditions on x_{1:t}: a target moving faster than its pattern is predicted
    faster than the pattern alone would predict."""
    trajs, _ = crossing_flows(6, seed=0)
    m = make(n_sweeps=0, random_state=0, history_points=0).fit(trajs)
    rng = np.random.default_rng(3)
    fast = _line("q", (-140, 0.0), (8.0, 0.0), 6, rng, noise=0.1)
    h = np.array([10.0])
    base = m.predict(fast, h, mode="map", include_new=False).mean[0, 0] - fast.xy[-1, 0]
    m.prediction = dataclasses.replace(m.prediction, history_points=5)
    cond = m.predict(fast, h, mode="map", include_new=False).mean[0, 0] - fast.xy[-1, 0]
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
    m = make(n_sweeps=0, n_mc=1, refit_every=0, random_state=0, shared_noise=False).fit(trajs)
    m.state_.mc_hyp = hyp[None].copy()
    cfg, st = m.settings(), m.state_
    st.lnew_s = np.array([lk.new_loglik_samples(cfg, st, st.X[i], st.Y[i])
                          for i in range(len(trajs))])
    m.state_.lnew = m.state_.lnew_s[:, 0].copy()
    for p in m.state_.patterns.values():
        p.log_hyp = np.log(hyp)
        p.invalidate()
    m.state_.alpha = alpha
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
            X = np.concatenate([m.state_.X[k] for k in c])
            Y = np.concatenate([m.state_.Y[k] for k in c])
            g = np.concatenate([np.full(len(m.state_.X[k]), k) for k in c])
            lp += float(np.sum(np.log(np.arange(1, len(c))))) + _brute_cluster_logml(
                X, Y, g, hyp, m.kernel.track_effect)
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
                for i in m.state_.rng.permutation(4):
                    sm.gibbs_step(m.settings(), m.state_, int(i))
            sm.split_merge(m.settings(), m.state_)
            counts[_canonical(m.state_.z)] += 1
    freq = np.array([counts[k] for k in keys]) / n_iter
    assert 0.5 * np.abs(freq - exact).sum() < 0.05, (freq.round(3), exact.round(3))


def test_split_merge_separates_two_flows_started_merged() -> None:
    """Two crossing flows forced into one pattern: single-trajectory Gibbs moves rarely
    undo that, a few split–merge moves do (to the true partition)."""
    trajs, labels = crossing_flows(8, seed=1)
    m = make(n_sweeps=0, random_state=0, n_split_merge=5).fit(trajs)
    lab = m.state_.z[0]
    for k in range(len(trajs)):
        sm.move(m.state_, k, lab)
    hp.fit_hyper(m.settings(), m.state_, m.state_.patterns[lab])
    assert len(m.state_.patterns) == 1
    for _ in range(40):
        if sm.split_merge(m.settings(), m.state_):
            break
    assert len(m.state_.patterns) == 2                                # the first accepted move
    with blas_single_thread():
        for _ in range(2):
            m.sweep()                                          # Gibbs + split–merge + refits
    assert len(m.state_.patterns) == 2
    assert len(set(zip(m.state_.z, labels, strict=True))) == 2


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


def test_thesis_kernel_splits_speed_bands() -> None:
    """With the thesis's kernel (ρ = 0) a steady speed difference on one route is scored as
    a different flow."""
    trajs = _same_route_two_speeds()
    m = make(n_sweeps=2, random_state=0, track_effect=0.0).fit(trajs)
    assert m.n_patterns_ >= 2


def test_nearest_member_support_equals_the_full_pattern_when_nothing_is_dropped() -> None:
    """With N_max above every pattern's size and no thinning, :meth:`predict`'s per-history
    support (the members nearest to the history) is the whole pattern, so without history
    points it predicts what :meth:`propagate` (cached supports of all members) does."""
    trajs, _ = crossing_flows(4, seed=5, n=8)
    m = make(n_sweeps=1, random_state=0, n_max=50, max_support=10 ** 6,
             support_spacing=0.0, max_cond_points=10 ** 6, history_points=0).fit(trajs)
    q = trajs[0].until(trajs[0].t[4])
    dt = m.dt_
    p = m.predict(q, dt * np.array([1.0, 2.0, 3.0]))
    w = m.pattern_posterior(q)[:m.n_patterns_]
    means, covs = m.propagate(q.xy[-1], np.zeros((2, 2)), w, dt, 3)
    np.testing.assert_allclose(p.mean, means, rtol=1e-7, atol=1e-6)
    np.testing.assert_allclose(p.cov, covs, rtol=1e-6, atol=1e-6)


def test_options_are_validated_and_named() -> None:
    for bad, name in (({"kernel.track_effect": -1.0}, "kernel.track_effect"),
                      ({"sampler.n_split_merge": -1}, "sampler.n_split_merge"),
                      ({"approximations.likelihood": "other"}, "approximations.likelihood"),
                      ({"prediction.n_nearest": 0}, "prediction.n_nearest"),
                      ({"warp": 1}, "unknown DPGP option")):
        with pytest.raises(ValueError, match=name):
            DPGP.from_preset("default", bad)
    with pytest.raises(ValueError, match="preset"):
        DPGP.from_preset("fast")
    with pytest.raises(ValueError, match="kernel must be a KernelOptions"):
        DPGP(kernel={"track_effect": 0.0})  # type: ignore[arg-type]


def test_mission_preset_is_rho_004_with_plain_gibbs() -> None:
    from ground.motion.dpgp import PRESETS

    m = DPGP.from_preset("mission", {"sampler.n_sweeps": 2}, random_state=4)
    assert m.kernel.track_effect == 0.04 and m.sampler.n_split_merge == 0
    assert m.sampler.assignment == "gibbs" and m.sampler.refit_change == 0.0
    assert m.sampler.n_sweeps == 2 and m.random_state == 4
    assert DPGP.from_preset("default").get_params() == DPGP().get_params()
    assert set(PRESETS) == {"default", "mission"}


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
    m = make(n_sweeps=1, random_state=0).fit(trajs)
    lo = np.exp(hp.bounds(m.settings(), m.state_.scale, 0)[2, 0])
    assert lo == pytest.approx(max(1e-3 * m.scale_.extent, m.scale_.resolution))
    for p in m.patterns_:
        assert np.all(p["hyperparameters"][:, 2:] >= lo * (1 - 1e-9))


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_crossing_flows_are_not_over_split(seed: int) -> None:
    """Without the resolution bound, seeds 0 and 3 split a straight flow into 3–4 patterns
    (length scales of 0.3–1.2 m used as extra noise); with it every seed finds 2."""
    trajs, labels = crossing_flows(8, seed=0)
    m = make(n_sweeps=2, random_state=seed).fit(trajs)
    assert m.n_patterns_ == 2
    assert len(set(zip(m.assignments_, labels, strict=True))) == 2


@pytest.mark.parametrize("n_max", [10, 1])
def test_long_query_is_thinned_to_the_cap_consistently(n_max: int, monkeypatch) -> None:
    """Above ``QUERY_CAP`` tuples a trajectory's likelihood (eq. 3.3, every path: cached
    leave-self-out, N_max nearest, far/prior) and its new-pattern terms (eq. 3.9) are k × those
    of every k-th tuple, computed here by brute force."""
    trajs, _ = crossing_flows(2, seed=1, n=13)
    m = make(n_sweeps=1, random_state=0, n_max=n_max, n_mc=5).fit(trajs)
    monkeypatch.setattr(lk, "QUERY_CAP", 4)
    cfg, st = m.settings(), m.state_
    rho = m.kernel.track_effect
    for i in range(len(trajs)):
        k = lk.query_stride(len(st.X[i]))
        assert k == 3
        Xq, Yq = st.X[i][::k], st.Y[i][::k]
        pats = list(st.patterns.values())
        got = lk.logliks(cfg, st, st.X[i], st.Y[i], st.desc[i], pats, i)
        for p, g in zip(pats, got, strict=True):
            others = [j for j in p.members if j != i]
            if not others:
                continue
            if len(others) > n_max:
                others = lk.nearest(cfg, st, st.desc[i], others)
            Xc = np.concatenate([st.X[j] for j in others])
            Yc = np.concatenate([st.Y[j] for j in others])
            gc = np.concatenate([np.full(len(st.X[j]), j) for j in others])
            want = k * _brute_loglik(Xq, Yq, Xc, Yc, np.exp(p.log_hyp), "joint", gc, rho)
            assert g == pytest.approx(want, rel=1e-6, abs=1e-6)
        ls = lk.new_loglik_samples(cfg, st, st.X[i], st.Y[i])
        want = [k * _brute_loglik(Xq, Yq, np.zeros((0, 2)), np.zeros((0, 2)), st.mc_hyp[s],
                                  "joint", rho=rho) for s in range(5)]
        np.testing.assert_allclose(ls, want, rtol=1e-6)


def test_a_sweep_refits_only_the_patterns_whose_members_changed(monkeypatch) -> None:
    """After a sweep the ML-II fit runs for a pattern iff it was never fitted or at least a
    fifth of its members (and one) differ from those of its last fit; a trajectory whose
    tuples change marks its pattern for a refit."""
    trajs, _ = crossing_flows(6, seed=3)
    m = make(n_sweeps=2, random_state=0).fit(trajs)
    st, cfg = m.state_, m.settings()
    fitted: list[int] = []
    real_fit = sm.fit_hyper
    monkeypatch.setattr(sm, "fit_hyper", lambda c, s, p: (fitted.append(id(p)),
                                                          real_fit(c, s, p)))
    for _ in range(3):
        last = {lab: (p.fitted_members, p.fitted_size) for lab, p in st.patterns.items()}
        fitted.clear()
        sm.sweep(cfg, st)
        for lab, p in st.patterns.items():
            fm, size = last.get(lab, (None, 0))
            now = frozenset(p.members)
            changed = (size <= 0 or fm is None
                       or len(fm ^ now) >= max(1.0, 0.2 * len(now)))
            assert (id(p) in fitted) == changed
    # the rule itself, on a pattern of 10 members fitted on members 0–9
    pat = dataclasses.replace(next(iter(st.patterns.values())), members=list(range(10)),
                              fitted_size=10, fitted_members=frozenset(range(10)))
    assert not sm.needs_fit(pat, None, 0.2)
    pat.members = list(range(9))                 # one of ten changed: kept
    assert not sm.needs_fit(pat, None, 0.2) and sm.needs_fit(pat, None, 0.0)
    pat.members = list(range(1, 9)) + [11, 12]   # 4 of 10 changed: refitted
    assert sm.needs_fit(pat, None, 0.2)
    pat.fitted_members = None                    # no record: any change refits
    assert sm.needs_fit(pat, None, 0.2) and not sm.needs_fit(pat, frozenset(pat.members), 0.2)
    lab = st.z[0]
    assert not sm.needs_fit(st.patterns[lab], frozenset(st.patterns[lab].members))
    lk.set_track_data(cfg, st, 0, st.X[0][:-1], st.Y[0][:-1])
    assert sm.needs_fit(st.patterns[lab], frozenset(st.patterns[lab].members))
