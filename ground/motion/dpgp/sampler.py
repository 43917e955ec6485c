"""Inference: the Gibbs sampler of Algorithm 1 (§3.2.2) with split–merge moves, and the
online assignment of §3.2.3.

A sweep resamples every assignment ``z_i`` from eq. 3.8 (an existing pattern, weight ∝ its
size × eq. 3.3) or eq. 3.9 (a new pattern, weight ∝ α × the new-pattern integral, Monte
Carlo over the hyperparameter prior); a new pattern's hyperparameters are drawn from those
prior samples weighted by their likelihood (importance resampling: the posterior given that
trajectory). With ``sampler.assignment="mh"`` (the default) each ``z_i`` is instead updated
by a Metropolis–Hastings step with that conditional as its target
(:mod:`~ground.motion.dpgp.mh`). Then ``sampler.n_split_merge`` split–merge moves
(:func:`split_merge`), every pattern's hyperparameters set to maximum likelihood
(:mod:`~ground.motion.dpgp.hyperparameters`), σ_n pooled (§3.2.3) and α resampled by the
auxiliary-variable method of Escobar & West (1995, §6, eqs. 13–14), the "standard Gibbs
sampling technique" of Rasmussen (2000) the thesis cites
(:func:`kestrel.dirichlet.resample_concentration`).

Online (§3.2.3, :func:`assign_sequential`): a new trajectory goes to its most likely pattern
(eqs. 3.8–3.9; possibly a new one); a pattern's hyperparameters are refitted when its size
reaches a power of two (amortised O(1) refits per trajectory).
"""

from __future__ import annotations

import numpy as np
from scipy.special import gammaln

from ground.motion.dpgp.hyperparameters import fit_hyper, pool_noise
from ground.motion.dpgp.likelihoods import (
    cluster_logml,
    log_weights,
    lp,
    query_stride,
    self_hyp,
)
from ground.motion.dpgp.mh import candidate_assign, mh_scan
from ground.motion.dpgp.moves import move, new_pattern
from ground.motion.dpgp.options import Settings
from ground.motion.dpgp.proposal import SummaryStack
from ground.motion.dpgp.state import DPGPState, Pattern
from ground.motion.gp import OutputFactor
from ground.motion.gp_threads import single_threaded
from kestrel.dirichlet import resample_concentration

SM_CAP = 600      # points per marginal likelihood in a split–merge move (thinning above)
SM_EPS = 0.02     # anchor-proposal probabilities are kept in [ε, 1 − ε]


def gibbs_step(cfg: Settings, st: DPGPState, i: int) -> None:
    """Resample z_i from eqs. 3.8–3.9."""
    if len(st.X[i]) == 0:
        return
    labels, lw = log_weights(cfg, st, st.X[i], st.Y[i], st.desc[i], i, float(st.lnew[i]))
    w = np.exp(lw - lw.max())
    k = int(st.rng.choice(len(w), p=w / w.sum()))
    if k == len(labels):
        cur = st.z[i]
        if cur >= 0 and len(st.patterns[cur].members) == 1:
            return  # already alone: the new-pattern option is its own singleton
        lab = new_pattern(cfg, st, i, "sample")
    else:
        lab = labels[k]
    move(st, i, lab)


def resample_alpha(cfg: Settings, st: DPGPState) -> None:
    """α | K patterns among N usable trajectories (Escobar & West 1995; thesis Algorithm 1)
    under the Gamma(shape, rate) prior ``alpha_prior``."""
    n = sum(1 for z in st.z if z >= 0)
    st.alpha = resample_concentration(st.alpha, len(st.patterns), n, cfg.alpha_prior, st.rng)


def needs_fit(p: Pattern, before: frozenset[int] | None, change: float = 0.0) -> bool:
    """Whether a pattern's hyperparameters are refitted after a sweep. ``change`` = 0: its
    members changed during the sweep (``before``: the members at its start, None for a
    pattern the sweep created) or since its last fit (``fitted_size``; a changed trajectory
    sets it to −1). ``change`` > 0 (``sampler.refit_change``): it was never fitted or a
    member's data changed, or at least that fraction of its members (and at least one)
    differ from those of its last fit; without a record of those, the rule of 0."""
    members = frozenset(p.members)
    if change <= 0 or p.fitted_members is None:
        return before != members or p.fitted_size != len(members)
    if p.fitted_size <= 0:
        return True
    return len(p.fitted_members ^ members) >= max(1.0, change * len(members))


@single_threaded
def sweep(cfg: Settings, st: DPGPState) -> None:
    """One sweep of Algorithm 1: assignments, split–merge moves, hyperparameters, then α.

    The assignments are resampled by the Gibbs step (:func:`gibbs_step`,
    ``sampler.assignment="gibbs"``) or by the Metropolis–Hastings step with the same target
    (:func:`~ground.motion.dpgp.mh.mh_scan`, ``"mh"``).

    Approximation (cost): the ML-II fit of §3.2.2 after the sweep is rerun only for the
    patterns whose members changed since their last fit, by at least ``sampler.refit_change``
    of them when that is > 0 (:func:`needs_fit`). A pattern with the same members has the same data
    and the same maximum-likelihood hyperparameters as at its last fit (the pooled σ_n is
    fixed once pooled), so the thesis's "always set them to their maximum likelihood values"
    holds up to the optimiser's tolerance and, for a pattern above
    ``approximations.max_fit_points``, the random subset its last fit used; with
    ``refit_change`` = 0.2 a pattern of n members that gained or lost fewer than n/5 keeps
    hyperparameters fitted to most of its data (the amortisation the online rule of §3.2.3
    makes with its powers of two)."""
    before = {lab: frozenset(p.members) for lab, p in st.patterns.items()}
    order = st.rng.permutation(len(st.X))
    if cfg.sampler.assignment == "mh":
        mh_scan(cfg, st, order, SummaryStack.empty())
    else:
        for i in order:
            gibbs_step(cfg, st, int(i))
    for _ in range(cfg.sampler.n_split_merge):
        split_merge(cfg, st)
    for lab, p in st.patterns.items():
        if needs_fit(p, before.get(lab), cfg.sampler.refit_change):
            fit_hyper(cfg, st, p)
    if cfg.kernel.shared_noise:
        pool_noise(st)
    resample_alpha(cfg, st)


def assign_sequential(cfg: Settings, st: DPGPState, i: int,
                      bank: SummaryStack | None = None) -> None:
    """Online assignment (§3.2.3): most likely pattern by eqs. 3.8–3.9; with a ``bank`` of
    pattern summaries and ``sampler.assignment="mh"`` among the patterns the approximation
    ranks first (:func:`~ground.motion.dpgp.mh.candidate_assign`)."""
    if len(st.X[i]) == 0:
        return
    if bank is not None and cfg.sampler.assignment == "mh":
        best = candidate_assign(cfg, st, i, bank)
    else:
        labels, lw = log_weights(cfg, st, st.X[i], st.Y[i], st.desc[i], None,
                                 float(st.lnew[i]))
        k = int(np.argmax(lw))
        best = -1 if k == len(labels) else labels[k]
    lab = new_pattern(cfg, st, i, "max") if best < 0 else best
    move(st, i, lab)
    p = st.patterns[lab]
    n = len(p.members)
    if n >= 2 and (n & (n - 1)) == 0 and n > p.fitted_size:
        fit_hyper(cfg, st, p)


def _anchor_probabilities(cfg: Settings, st: DPGPState, i: int, j: int, S: list[int],
                          hyp: np.ndarray) -> np.ndarray:
    """p_k = P(k follows i's flow | anchors i, j) for k ∈ S, clipped to [ε, 1 − ε]: each
    anchor alone conditions a GP with θ (eq. 3.3 likelihoods). Anchors and members enter
    with at most ``QUERY_CAP`` tuples each (every k-th, :func:`query_stride`): this is only
    the proposal, a function of (i, j, k) alone, so the move stays exact."""
    sub = {a: slice(None, None, query_stride(len(st.X[a]))) for a in {i, j, *S}}
    facs = {a: [OutputFactor.build(st.X[a][sub[a]], st.Y[a][sub[a], d],
                                   self_hyp(cfg, hyp[d])) for d in range(2)] for a in (i, j)}
    p = np.empty(len(S))
    for n, k in enumerate(S):
        Xk, Yk = st.X[k][sub[k]], st.Y[k][sub[k]]
        ll = [sum(lp(cfg, st.X[a][sub[a]], facs[a][d], hyp[d], Xk, Yk[:, d])
                  for d in range(2)) for a in (i, j)]
        p[n] = 1.0 / (1.0 + np.exp(np.clip(ll[1] - ll[0], -700.0, 700.0)))
    return np.clip(p, SM_EPS, 1.0 - SM_EPS)


def _split_log_ratio(cfg: Settings, st: DPGPState, side_i: list[int], side_j: list[int],
                     log_hyp: np.ndarray) -> float:
    """log [π(split) / π(merge)]: the DP prior (eqs. 3.6–3.7) times the marginal
    likelihoods of the two halves over that of their union."""
    merged = side_i + side_j
    stride = max(1, int(np.ceil(st.n_points(merged) / SM_CAP)))
    return float(np.log(st.alpha) + gammaln(len(side_i)) + gammaln(len(side_j))
                 - gammaln(len(merged))
                 + cluster_logml(cfg, st, side_i, log_hyp, stride)
                 + cluster_logml(cfg, st, side_j, log_hyp, stride)
                 - cluster_logml(cfg, st, merged, log_hyp, stride))


@single_threaded
def split_merge(cfg: Settings, st: DPGPState) -> bool:
    """One split–merge Metropolis–Hastings move (Jain & Neal 2004) on the assignments.

    Two distinct trajectories i, j are drawn uniformly; S = the other members of their
    pattern(s). If z_i = z_j a *split* is proposed: i starts a new pattern, j keeps its
    own, and every k ∈ S joins i's side with probability ``p_k`` (below); otherwise the
    *merge* of the two patterns is proposed. With the DP prior of eqs. 3.6–3.7 (partition
    probability ∝ α^K Π_c Γ(n_c)) and the pattern marginal likelihoods
    ``L(c) = log p(Y_c | θ)`` (:func:`~ground.motion.dpgp.likelihoods.cluster_logml`), the
    acceptance probability of a split of c into (c_i, c_j) is min(1, r) with

        log r = log α + log Γ(n_ci) + log Γ(n_cj) − log Γ(n_c)
                + L(c_i) + L(c_j) − L(c) − log q(split),

    q(split) = Π_{k∈S} p_k^{[k→i]} (1 − p_k)^{[k→j]}, and the merge is accepted with the
    reciprocal ratio, q evaluated at the current split (the merge proposal is
    deterministic). This leaves the DP posterior over partitions invariant.

    Proposal (deviation from Jain & Neal's restricted-Gibbs launch, same validity: any
    proposal whose probability can be evaluated in both directions gives a correct MH move):
    ``p_k`` = the posterior probability, clipped to [ε, 1 − ε], that trajectory k follows
    the flow of trajectory i rather than j, each anchor alone conditioning a GP with θ. It
    depends only on (i, j, k), so q of the reverse split is exact, and it costs two small GP
    solves per member instead of restricted-Gibbs scans over whole patterns.

    Hyperparameters. The move is conditional on one θ for the patterns involved: a split
    evaluates both halves under the parent's θ (the new pattern inherits it; the sweep's
    hyperparameter fit follows), a merge evaluates all three under the θ of the pattern
    with more points. When patterns share θ the move is exact for the DP posterior; with
    per-pattern maximum-likelihood θ it is the same empirical-Bayes approximation the Gibbs
    step makes. Returns True if accepted."""
    usable = [k for k, z in enumerate(st.z) if z >= 0]
    if len(usable) < 2:
        return False
    a, b = st.rng.choice(len(usable), size=2, replace=False)
    i, j = usable[int(a)], usable[int(b)]
    ci, cj = st.z[i], st.z[j]
    split = ci == cj
    if split:
        S = [k for k in st.patterns[ci].members if k != i and k != j]
        log_hyp = st.patterns[ci].log_hyp
    else:
        S = [k for k in st.patterns[ci].members + st.patterns[cj].members
             if k != i and k != j]
        pts = [st.n_points(st.patterns[c].members) for c in (ci, cj)]
        log_hyp = st.patterns[ci if pts[0] > pts[1] else cj].log_hyp
    p = _anchor_probabilities(cfg, st, i, j, S, np.exp(log_hyp))
    if split:
        to_i = st.rng.random(len(S)) < p
    else:
        to_i = np.array([st.z[k] == ci for k in S], bool)
    log_q = float(np.log(np.where(to_i, p, 1.0 - p)).sum())
    side_i = [i] + [k for k, t in zip(S, to_i, strict=True) if t]
    side_j = [j] + [k for k, t in zip(S, to_i, strict=True) if not t]
    log_ratio = _split_log_ratio(cfg, st, side_i, side_j, log_hyp)
    log_r = log_ratio - log_q if split else log_q - log_ratio
    if not np.log(st.rng.random()) < log_r:
        return False
    if split:
        lab = st.next_label
        st.next_label += 1
        st.patterns[lab] = Pattern([], log_hyp.copy())
        for k in side_i:
            move(st, k, lab)
    else:
        st.patterns[cj].log_hyp = log_hyp.copy()
        for k in list(st.patterns[ci].members):
            move(st, k, cj)
    return True
