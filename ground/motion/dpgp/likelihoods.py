"""Likelihood of a trajectory under a motion pattern (eq. 3.3) and under a new one (eq. 3.9).

Eq. 3.3 is the product over the trajectory's points of the predictive density of each
derivative given the pattern's *other* trajectories and the trajectory's own earlier points
``x_{1:t}``. By the chain rule this product is the *joint* GP predictive density of all the
trajectory's derivatives given the other trajectories, computed exactly
(:func:`ground.motion.gp.joint_log_predictive`); for a member of the pattern it is the
leave-self-out density, which for patterns small enough to be factorised once is read off
the cached inverse (block leave-one-out, R&W §5.4.2)::

    log p(y_i | y_−i) = −½ α_iᵀ P_ii⁻¹ α_i + ½ log|P_ii| − m/2 log 2π,  P = K⁻¹, α = K⁻¹ y.

N_max approximation (§3.2.2, footnote 7). For a pattern with more than ``n_max`` other
trajectories, only the ``n_max`` nearest to the query (:func:`~ground.motion.dpgp.tuples.
traj_distance`) are conditioned on, so one likelihood costs at most ``O((n_max·m)³)``.
Deviation (cost bound on long tracks): above ``max_cond_points`` points each of them is
thinned to every k-th point. A pattern whose points all lie more than ``FAR_W`` = 7 length
scales (per axis) from the query cannot influence it (kernel values < 2·10⁻¹¹ σ²); its
likelihood is then the GP prior predictive, computed without conditioning.

Every function takes the resolved :class:`~ground.motion.dpgp.options.Settings` and the
model's :class:`~ground.motion.dpgp.state.DPGPState`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.linalg import cholesky, solve_triangular
from scipy.special import logsumexp

from ground.motion.dpgp.options import Settings
from ground.motion.dpgp.state import Cache, DPGPState, Pattern
from ground.motion.dpgp.tuples import descriptor, traj_distance
from ground.motion.gp import (
    JITTER,
    LOG_2PI,
    OutputFactor,
    joint_log_predictive,
    log_marginal_likelihood,
    log_predictive_from_kernels,
    marginal_log_predictive,
    prior_log_predictive_batch,
    se_from_d2,
    sq_diffs,
    track_effect_factor,
)

FAR_W = 7.0   # kernel values below e^(−FAR_W²/2) ≈ 2e-11 of σ² are treated as zero
ALL_POINTS = 10 ** 9   # "no cap" for StateData.gather_groups


def mult(cfg: Settings, groups: np.ndarray) -> np.ndarray | None:
    """Signal-kernel multiplier of the per-trajectory flow deviation ρ:
    ``1 + ρ [same trajectory]``; None when ρ = 0 (the thesis's kernel)."""
    if cfg.kernel.track_effect == 0:
        return None
    return track_effect_factor(groups, groups, cfg.rho)


def self_hyp(cfg: Settings, hyp: np.ndarray) -> np.ndarray:
    """Hyperparameters (4,) of the kernel *within* one query trajectory: σ_x scaled by
    √(1 + ρ) (its own flow deviation)."""
    if cfg.kernel.track_effect == 0:
        return hyp
    h = np.array(hyp, float)
    h[0] *= np.sqrt(1.0 + cfg.kernel.track_effect)
    return h


def new_loglik_samples(cfg: Settings, st: DPGPState, X: np.ndarray, Y: np.ndarray
                       ) -> np.ndarray:
    """log l(b_new; t) for each prior draw (n_mc,): the GP prior predictive of eq. 3.9."""
    out = np.zeros(cfg.sampler.n_mc)
    if len(X) == 0:
        return out
    s = 1.0 + cfg.rho
    for d in range(2):
        out += prior_log_predictive_batch(X, Y[:, d], st.mc_hyp[:, d], s, cfg.joint)
    return out


def new_loglik(cfg: Settings, samples: np.ndarray) -> float:
    """The eq. 3.9 Monte Carlo estimate from :func:`new_loglik_samples`:
    log (1/n_mc) Σ_s l(b_s; t)."""
    return float(logsumexp(samples) - np.log(cfg.sampler.n_mc))


def set_track_data(cfg: Settings, st: DPGPState, i: int, X: np.ndarray, Y: np.ndarray
                   ) -> None:
    """Replace trajectory i's flow tuples (partial-trajectory completion, Algorithm 2) and
    its new-pattern likelihoods; its pattern's caches are dropped."""
    st.X[i], st.Y[i] = X, Y
    st.desc[i] = descriptor(X)
    ls = new_loglik_samples(cfg, st, X, Y)
    st.lnew_s[i] = ls
    st.lnew[i] = logsumexp(ls) - np.log(cfg.sampler.n_mc)
    if st.z[i] >= 0:
        st.patterns[st.z[i]].invalidate()


def build_cache(cfg: Settings, st: DPGPState, p: Pattern) -> Cache | None:
    """Factorise all of a small pattern's points (None when it is too large to)."""
    total = st.n_points(p.members)
    if (len(p.members) > cfg.approx.n_max + 1 or total > cfg.approx.max_cond_points
            or total == 0):
        return None
    X, Y, g = st.gather_groups(p.members, ALL_POINTS)
    hyp = np.exp(p.log_hyp)
    m = mult(cfg, g)
    facs = [OutputFactor.build(X, Y[:, d], hyp[d], m) for d in range(2)]
    offsets, o = {}, 0
    for k in p.members:
        offsets[k] = (o, o + len(st.X[k]))
        o += len(st.X[k])
    return Cache(X, facs, [f.inverse() for f in facs], offsets)


def far(st: DPGPState, X: np.ndarray, p: Pattern, hyp: np.ndarray) -> bool:
    """True if every query point is more than ``FAR_W`` length scales (per axis) from the
    bounding box of the pattern's points: the pattern's data cannot influence the query, and
    its likelihood is the GP prior predictive (exact to ~1e-11)."""
    if p.bbox is None:
        pts = np.concatenate([st.X[k] for k in p.members])
        p.bbox = np.r_[pts.min(0), pts.max(0)]
    wx, wy = FAR_W * hyp[:, 2].max(), FAR_W * hyp[:, 3].max()
    lo, hi = X.min(0), X.max(0)
    return bool(lo[0] > p.bbox[2] + wx or hi[0] < p.bbox[0] - wx
                or lo[1] > p.bbox[3] + wy or hi[1] < p.bbox[1] - wy)


def nearest(cfg: Settings, st: DPGPState, desc: np.ndarray, members: list[int],
            n: int | None = None) -> list[int]:
    """The ``n`` (default N_max) members nearest to a query descriptor (§3.2.2)."""
    n = cfg.approx.n_max if n is None else int(n)
    if len(members) <= n:
        return members
    d = traj_distance(desc, st.desc[members])
    order = np.argsort(d, kind="stable")[:n]
    return [members[j] for j in order]


def lp(cfg: Settings, X: np.ndarray, fac: OutputFactor | None, hyp: np.ndarray,
       Xq: np.ndarray, yq: np.ndarray) -> float:
    """log predictive of one query trajectory's output ``yq`` given conditioning data that
    does not include it (its within-trajectory kernel carries ``1 + ρ``)."""
    s = 1.0 + cfg.rho
    if cfg.joint:
        return joint_log_predictive(X, fac, hyp, Xq, yq, s)
    return marginal_log_predictive(X, fac, hyp, Xq, yq, s)


def loglik(cfg: Settings, st: DPGPState, X: np.ndarray, Y: np.ndarray, desc: np.ndarray,
           p: Pattern, exclude: int | None) -> float:
    """log l(b_j; t) of eq. 3.3 for query tuples (X, Y) under pattern ``p``, leaving
    trajectory ``exclude`` out of the conditioning set."""
    if len(X) == 0:
        return 0.0
    hyp = np.exp(p.log_hyp)
    others = [k for k in p.members if k != exclude]
    if not others or far(st, X, p, hyp):
        # no conditioning point within ~7 length scales: the GP prior predictive
        return sum(lp(cfg, X, None, hyp[d], X, Y[:, d]) for d in range(2))
    small = len(p.members) <= cfg.approx.n_max + (1 if exclude in p.members else 0)
    if small:
        if p.cache is None:
            p.cache = build_cache(cfg, st, p)
        c = p.cache
        if c is not None:
            if exclude is not None and exclude in c.offsets:
                return loo(cfg, st, c, exclude, hyp)
            return sum(lp(cfg, c.X, c.facs[d], hyp[d], X, Y[:, d]) for d in range(2))
    near = nearest(cfg, st, desc, others)
    Xc, Yc, gc = st.gather_groups(near, cfg.approx.max_cond_points)
    m = mult(cfg, gc)
    # squared differences shared by both outputs
    dcc, dcq, dqq = sq_diffs(Xc, Xc), sq_diffs(Xc, X), sq_diffs(X, X)
    tot = 0.0
    for d in range(2):
        Kcc = se_from_d2(dcc, hyp[d])
        if m is not None:
            Kcc *= m
        Kcc[np.diag_indices_from(Kcc)] += hyp[d, 1] ** 2 + JITTER
        fac = OutputFactor.from_kernel(Kcc, Yc[:, d], hyp[d])
        tot += log_predictive_from_kernels(fac, se_from_d2(dcq, hyp[d]),
                                           se_from_d2(dqq, self_hyp(cfg, hyp[d]),
                                                      noise=True), Y[:, d], cfg.joint)
    return tot


def loo(cfg: Settings, st: DPGPState, c: Cache, i: int, hyp: np.ndarray) -> float:
    """Block leave-one-out log p(y_i | y_−i) from the cached inverse (module docstring)."""
    a, b = c.offsets[i]
    m = b - a
    tot = 0.0
    for d in range(2):
        Pii = c.P[d][a:b, a:b]
        al = c.facs[d].alpha[a:b]
        try:
            Lp = cholesky(Pii, lower=True, check_finite=False)
        except np.linalg.LinAlgError:
            others = [k for k in c.offsets if k != i]
            Xc, Yc, gc = st.gather_groups(others, ALL_POINTS)
            fac = OutputFactor.build(Xc, Yc[:, d], hyp[d], mult(cfg, gc))
            tot += lp(cfg, Xc, fac, hyp[d], st.X[i], st.Y[i][:, d])
            continue
        if cfg.joint:
            # α_iᵀ P_ii⁻¹ α_i = |L_p⁻¹ α_i|²,  log|P_ii| = 2 Σ log diag L_p
            u = solve_triangular(Lp, al, lower=True, check_finite=False)
            tot += float(-0.5 * u @ u + np.log(np.diag(Lp)).sum() - 0.5 * m * LOG_2PI)
        else:
            # Σ = P_ii⁻¹ (conditional covariance), residual y_i − μ = Σ α_i
            Li = solve_triangular(Lp, np.eye(m), lower=True, check_finite=False)
            Sig = Li.T @ Li
            r = Sig @ al
            var = np.diag(Sig)
            tot += float(-0.5 * np.sum(r * r / var + np.log(var)) - 0.5 * m * LOG_2PI)
    return tot


def log_weights(cfg: Settings, st: DPGPState, X: np.ndarray, Y: np.ndarray,
                desc: np.ndarray, exclude: int | None, lnew: float
                ) -> tuple[list[int], np.ndarray]:
    """Unnormalised log posterior of eqs. 3.8–3.9: (pattern labels, (K'+1,) with the new
    pattern last). Counts exclude ``exclude``; its singleton pattern is omitted (it is the
    new-pattern option)."""
    labels, lw = [], []
    for lab, p in st.patterns.items():
        n = len(p.members) - (1 if exclude in p.members else 0)
        if n == 0:
            continue
        labels.append(lab)
        lw.append(np.log(n) + loglik(cfg, st, X, Y, desc, p, exclude))
    lw.append(np.log(st.alpha) + lnew)
    return labels, np.asarray(lw)


def cluster_logml(cfg: Settings, st: DPGPState, members: Sequence[int], log_hyp: np.ndarray,
                  stride: int) -> float:
    """log p(Y_c | θ) of a set of trajectories as one pattern: the joint GP marginal
    likelihood of all their flow tuples (both outputs), eq. 3.3's product over the
    trajectories by the chain rule. With ``stride`` > 1 every ``stride``-th point of each
    trajectory is used and the result multiplied by ``stride`` (deviation, cost bound: a
    pseudo-likelihood for large patterns)."""
    X = np.concatenate([st.X[k][::stride] for k in members])
    Y = np.concatenate([st.Y[k][::stride] for k in members])
    g = np.concatenate([np.full(len(st.X[k][::stride]), k) for k in members])
    m = mult(cfg, g)
    return stride * sum(float(log_marginal_likelihood(log_hyp[d], X, Y[:, d], mult=m))
                        for d in range(2))
