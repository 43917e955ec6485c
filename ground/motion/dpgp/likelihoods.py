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
likelihood is then the GP prior predictive, computed without conditioning; those of all such
patterns are evaluated together (:func:`logliks`, the same numbers bit for bit).

Query cap (deviation, cost bound on long trajectories). A trajectory with more than
``QUERY_CAP`` = 50 flow tuples enters eqs. 3.3 and 3.9 through every k-th tuple,
``k = ⌈m / QUERY_CAP⌉``, and the log-likelihood is multiplied by k::

    log l(b_j; t) ≈ k · log p(y_t[::k] | pattern j)

(the pseudo-likelihood :func:`cluster_logml` already uses for split–merge). The cost of one
likelihood is then bounded by the caps on both sides, ``O(n² q + n q² + q³)`` with
``n ≤ max_cond_points`` and ``q ≤ QUERY_CAP``, instead of growing with the cube of the
trajectory's length; trajectories of at most 50 tuples are unchanged. Resampled AIS tracks
(``dt="auto"``: 20 s on New York Harbor, a third of the fix interval) carry three or four
interpolated tuples per chord between fixes, so every k-th tuple keeps most of what a track
says about its pattern. The kept tuples are the same in every path (far, cached
leave-self-out, N_max nearest) and in eq. 3.9, so eqs. 3.8–3.9 compare like with like.

Every function takes the resolved :class:`~ground.motion.dpgp.options.Settings` and the
model's :class:`~ground.motion.dpgp.state.DPGPState`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.linalg import LinAlgError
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
    prior_log_predictive_stack,
    se_from_d2,
    sq_diffs,
    track_effect_factor,
)
from ground.motion.gp_lapack import add_to_diagonal, chol, tsolve

FAR_W = 7.0   # kernel values below e^(−FAR_W²/2) ≈ 2e-11 of σ² are treated as zero
ALL_POINTS = 10 ** 9   # "no cap" for StateData.gather_groups
QUERY_CAP = 50         # query points per likelihood (every k-th point above it, × k)


def query_stride(m: int) -> int:
    """Stride ``k`` that thins a query of ``m`` flow tuples to at most ``QUERY_CAP``."""
    return max(1, -(-int(m) // QUERY_CAP))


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
    k = query_stride(len(X))
    Xq, Yq = X[::k], Y[::k]
    for d in range(2):
        out += prior_log_predictive_batch(Xq, Yq[:, d], st.mc_hyp[:, d], s, cfg.joint)
    return k * out if k > 1 else out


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
        p = st.patterns[st.z[i]]
        p.invalidate()
        p.fitted_size = -1   # its data changed: refit after the next sweep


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


def bbox(st: DPGPState, p: Pattern) -> np.ndarray:
    """(4,) ``x0, y0, x1, y1`` of all of a pattern's points (cached on the pattern)."""
    if p.bbox is None:
        pts = np.concatenate([st.X[k] for k in p.members])
        p.bbox = np.r_[pts.min(0), pts.max(0)]
    return p.bbox


def far_mask(X: np.ndarray, boxes: np.ndarray, hyps: np.ndarray) -> np.ndarray:
    """For patterns with bounding boxes ``boxes (P, 4)`` and hyperparameters ``hyps
    (P, 2, 4)``: True where every query point is more than ``FAR_W`` length scales (per axis,
    the larger of the two outputs') from the box, (P,). Such a pattern's data cannot influence
    the query, and its likelihood is the GP prior predictive (exact to ~1e-11)."""
    wx, wy = FAR_W * hyps[:, :, 2].max(1), FAR_W * hyps[:, :, 3].max(1)
    lo, hi = X.min(0), X.max(0)
    return ((lo[0] > boxes[:, 2] + wx) | (hi[0] < boxes[:, 0] - wx)
            | (lo[1] > boxes[:, 3] + wy) | (hi[1] < boxes[:, 1] - wy))


def far(st: DPGPState, X: np.ndarray, p: Pattern, hyp: np.ndarray) -> bool:
    """:func:`far_mask` of one pattern."""
    return bool(far_mask(X, bbox(st, p)[None], hyp[None])[0])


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
    return float(logliks(cfg, st, X, Y, desc, [p], exclude)[0])


@dataclass(frozen=True)
class Query:
    """A likelihood query: flow tuples ``X, Y (m, 2)`` (already thinned to every ``stride``-th
    tuple of the trajectory, :data:`QUERY_CAP`), the trajectory's descriptor (for N_max) and
    :func:`~ground.motion.gp.sq_diffs` ``(X, X)``."""

    X: np.ndarray
    Y: np.ndarray
    desc: np.ndarray
    d2: tuple[np.ndarray, np.ndarray]
    stride: int = 1


def conditioned_loglik(cfg: Settings, st: DPGPState, q: Query, p: Pattern,
                       exclude: int | None) -> float:
    """:func:`loglik` (before the × ``stride`` of a thinned query) of a pattern with data
    near the query: conditioned on all its other members (a small pattern, from its cached
    factorisation) or on the N_max nearest of them."""
    X, Y, desc, dqq = q.X, q.Y, q.desc, q.d2
    hyp = np.exp(p.log_hyp)
    others = [k for k in p.members if k != exclude]
    small = len(p.members) <= cfg.approx.n_max + (1 if exclude in p.members else 0)
    if small:
        if p.cache is None:
            p.cache = build_cache(cfg, st, p)
        c = p.cache
        if c is not None:
            if exclude is not None and exclude in c.offsets:
                return loo(cfg, st, c, exclude, hyp, q.stride)
            return sum(lp(cfg, c.X, c.facs[d], hyp[d], X, Y[:, d]) for d in range(2))
    near = nearest(cfg, st, desc, others)
    Xc, Yc, gc = st.gather_groups(near, cfg.approx.max_cond_points)
    m = mult(cfg, gc)
    # squared differences shared by both outputs
    dcc, dcq = sq_diffs(Xc, Xc), sq_diffs(Xc, X)
    tot = 0.0
    for d in range(2):
        Kcc = se_from_d2(dcc, hyp[d])
        if m is not None:
            Kcc *= m
        add_to_diagonal(Kcc, hyp[d, 1] ** 2 + JITTER)
        fac = OutputFactor.from_kernel(Kcc, Yc[:, d], hyp[d])
        tot += log_predictive_from_kernels(fac, se_from_d2(dcq, hyp[d]),
                                           se_from_d2(dqq, self_hyp(cfg, hyp[d]),
                                                      noise=True), Y[:, d], cfg.joint)
    return tot


def logliks(cfg: Settings, st: DPGPState, X: np.ndarray, Y: np.ndarray, desc: np.ndarray,
            pats: Sequence[Pattern], exclude: int | None) -> np.ndarray:
    """:func:`loglik` of one query under every pattern of ``pats`` at once, (P,): the same
    numbers, with the patterns that cannot condition on the query (no other member, or all
    their data more than ``FAR_W`` length scales away) evaluated together by
    :func:`~ground.motion.gp.prior_log_predictive_stack` and the far test vectorised."""
    out = np.zeros(len(pats))
    if len(X) == 0 or not pats:
        return out
    k = query_stride(len(X))
    X, Y = X[::k], Y[::k]
    log_hyps = np.stack([p.log_hyp for p in pats])
    hyps = np.exp(log_hyps)
    alone = np.array([all(t == exclude for t in p.members) for p in pats])
    boxes = np.stack([bbox(st, p) for p in pats])
    prior = alone | far_mask(X, boxes, hyps)
    if prior.any():
        h = hyps[prior]
        s = 1.0 + cfg.rho
        # the GP prior predictive of eq. 3.3 with the pattern's hyperparameters
        out[prior] = (prior_log_predictive_stack(X, Y[:, 0], h[:, 0], s, cfg.joint)
                      + prior_log_predictive_stack(X, Y[:, 1], h[:, 1], s, cfg.joint))
    q = Query(X, Y, desc, sq_diffs(X, X), k)
    for j in np.flatnonzero(~prior):
        out[j] = conditioned_loglik(cfg, st, q, pats[j], exclude)
    return k * out if k > 1 else out


def loo(cfg: Settings, st: DPGPState, c: Cache, i: int, hyp: np.ndarray,
        stride: int = 1) -> float:
    """Block leave-one-out log p(y_i | y_−i) from the cached inverse (module docstring); with
    ``stride`` > 1 of every ``stride``-th tuple of ``y_i`` (the marginal of the conditional:
    the sub-block of ``Σ = P_ii⁻¹`` and of the residual ``Σ α_i``)."""
    a, b = c.offsets[i]
    m = b - a
    tot = 0.0
    for d in range(2):
        Pii = c.P[d][a:b, a:b]
        al = c.facs[d].alpha[a:b]
        try:
            Lp = chol(Pii)
        except LinAlgError:
            others = [k for k in c.offsets if k != i]
            Xc, Yc, gc = st.gather_groups(others, ALL_POINTS)
            fac = OutputFactor.build(Xc, Yc[:, d], hyp[d], mult(cfg, gc))
            tot += lp(cfg, Xc, fac, hyp[d], st.X[i][::stride], st.Y[i][::stride, d])
            continue
        if cfg.joint and stride == 1:
            # α_iᵀ P_ii⁻¹ α_i = |L_p⁻¹ α_i|²,  log|P_ii| = 2 Σ log diag L_p
            u = tsolve(Lp, al)
            tot += float(-0.5 * u @ u + np.log(np.diag(Lp)).sum() - 0.5 * m * LOG_2PI)
            continue
        # Σ = P_ii⁻¹ (conditional covariance), residual y_i − μ = Σ α_i
        Li = tsolve(Lp, np.eye(m))
        Sig = Li.T @ Li
        r = (Sig @ al)[::stride]
        Sig = Sig[::stride, ::stride]
        tot += gauss_logpdf(r, Sig, cfg.joint)
    return tot


def gauss_logpdf(r: np.ndarray, S: np.ndarray, joint: bool) -> float:
    """log N(r; 0, S) (``joint``) or the sum of the pointwise log N(r_t; 0, S_tt)."""
    q = len(r)
    if not joint:
        var = np.diag(S)
        return float(-0.5 * np.sum(r * r / var + np.log(var)) - 0.5 * q * LOG_2PI)
    Ls = chol(S)
    z = tsolve(Ls, r)
    return float(-0.5 * z @ z - np.log(np.diag(Ls)).sum() - 0.5 * q * LOG_2PI)


def log_weights(cfg: Settings, st: DPGPState, X: np.ndarray, Y: np.ndarray,
                desc: np.ndarray, exclude: int | None, lnew: float
                ) -> tuple[list[int], np.ndarray]:
    """Unnormalised log posterior of eqs. 3.8–3.9: (pattern labels, (K'+1,) with the new
    pattern last). Counts exclude ``exclude``; its singleton pattern is omitted (it is the
    new-pattern option)."""
    labels, counts, pats = [], [], []
    for lab, p in st.patterns.items():
        n = len(p.members) - (1 if exclude in p.members else 0)
        if n == 0:
            continue
        labels.append(lab)
        counts.append(n)
        pats.append(p)
    ll = logliks(cfg, st, X, Y, desc, pats, exclude)
    lw = np.log(np.asarray(counts, float)) + ll
    return labels, np.append(lw, np.log(st.alpha) + lnew)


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
