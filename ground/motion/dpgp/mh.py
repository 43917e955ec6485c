"""Metropolis–Hastings within Gibbs for the assignments of Algorithm 1 (§3.2.2), with a cheap
approximate conditional as the proposal (Neal 2000, "Markov chain sampling methods for
Dirichlet process mixture models", §5–7: Metropolis–Hastings updates of c_i with a proposal
other than the conditional itself).

Target. For trajectory i, with the other assignments z_−i fixed, the conditional of
eqs. 3.8–3.9 over its options (every pattern with a member other than i, and a new pattern;
a trajectory alone in its pattern is in the "new" state, as in the Gibbs step)::

    π(k) ∝ n_−i,k · l(b_k; tⁱ)        (eq. 3.3, n_−i,k members other than i)
    π(new) ∝ α · l(b_new; tⁱ)         (eq. 3.9).

Proposal (:mod:`ground.motion.dpgp.proposal`). ``q(k) = (1 − ε) q̃(k) + ε q₀(k)`` with
``q̃(k) ∝ n_−i,k L̃(i | k)^β`` from the stacked subset-of-data approximations of every pattern
(the new-pattern term approximated the same way) and ``q₀(k) ∝ n_−i,k`` (``q₀(new) ∝ α``), the
DP prior: a defensive mixture (Hesterberg 1995) that keeps ``q(z)/q(k')`` bounded when the
approximation is poor. ``q`` depends on z_−i only (the summary of i's own pattern is rebuilt
without i), not on z_i: it is an independence proposal within the conditional.

Acceptance. Draw k' ~ q; the move z → k' is accepted with probability::

    a = min(1, π(k') q(z) / (π(z) q(k')))
      = min(1, [n_k' l(b_k'; tⁱ) q(z)] / [n_z l(b_z; tⁱ) q(k')])

(with α l(b_new; tⁱ) for a new or singleton state), which satisfies detailed balance
``π(z) q(k') a(z → k') = π(k') q(z) a(k' → z)``; so the step leaves the conditional, and with
it the joint posterior the Gibbs sampler targets, invariant. Only two eq. 3.3 likelihoods are
evaluated per step (the current and the proposed pattern), so the exact part of a sweep costs
O(N) likelihoods instead of O(N · K); the approximation costs O(N · K) flops of a few
thousand each, vectorised. A new pattern gets hyperparameters drawn as in the Gibbs step
(:func:`~ground.motion.dpgp.moves.new_pattern`). Mixing per sweep may be slower than the Gibbs
step's (the acceptance rate is counted in ``DPGPState.sampler_stats``); the stationary
distribution is the same.

Initialisation (:func:`candidate_assign`). Algorithm 1 starts from the online rule of §3.2.3,
every trajectory in turn to its most likely pattern. With the MH step it evaluates eq. 3.3
only for the ``N_CANDIDATES`` patterns that the approximation ranks first (and compares them
with the new-pattern term of eq. 3.9): an approximation of the starting point only, which the
sweeps' chain does not depend on for validity.

Kestrel's choices (the thesis has no MH step): β = 1, ε = 0.05, ``N_CANDIDATES`` = 3.
"""

from __future__ import annotations

import numpy as np
from scipy.special import logsumexp

from ground.motion.dpgp.likelihoods import log_weights, logliks
from ground.motion.dpgp.moves import move, new_pattern
from ground.motion.dpgp.options import Settings
from ground.motion.dpgp.proposal import (
    SummaryStack,
    approx_logliks,
    build_summary,
)
from ground.motion.dpgp.state import DPGPState

TEMPERATURE = 1.0     # β: exponent of the approximate likelihood in the proposal
DEFENSIVE = 0.05      # ε: weight of the DP-prior proposal in the mixture
N_CANDIDATES = 3      # initialisation: patterns whose exact eq. 3.3 is evaluated


def _options(st: DPGPState, exclude: int | None) -> tuple[list[int], np.ndarray]:
    """Labels of the patterns with a member other than ``exclude`` and those member counts."""
    labels, counts = [], []
    for lab, p in st.patterns.items():
        n = len(p.members) - (1 if exclude is not None and st.z[exclude] == lab else 0)
        if n > 0:
            labels.append(lab)
            counts.append(n)
    return labels, np.asarray(counts, float)


def approx_log_weights(cfg: Settings, st: DPGPState, bank: SummaryStack, i: int,
                       labels: list[int], counts: np.ndarray, leave_out: bool
                       ) -> np.ndarray:
    """``log n_k + β log L̃(i | k)`` for ``labels`` and ``log α + β log L̃(i | new)`` last,
    (K' + 1,); with ``leave_out`` the summary of i's own pattern is built without i."""
    X, Y = st.X[i], st.Y[i]
    bank.refresh(cfg, st)
    ll = bank.logliks(cfg, X, Y, labels) if labels else np.zeros(0)
    cur = st.z[i]
    if leave_out and cur in bank.slots and cur in labels:
        p = st.patterns[cur]
        if i in bank.held[cur].sources:   # else the summary without i is the same one
            s = build_summary(cfg, st, [k for k in p.members if k != i], p.log_hyp)
            ll[labels.index(cur)] = approx_logliks(cfg, X, Y, s)[0]
    lnew = bank.new_loglik(cfg, st, i)
    return np.append(np.log(counts) + TEMPERATURE * ll,
                     np.log(st.alpha) + TEMPERATURE * lnew)


def proposal_log_probs(cfg: Settings, st: DPGPState, bank: SummaryStack, i: int,
                       labels: list[int], counts: np.ndarray) -> np.ndarray:
    """log q (K' + 1,), normalised: the defensive mixture of the module docstring."""
    lw = approx_log_weights(cfg, st, bank, i, labels, counts, True)
    q_approx = np.exp(lw - logsumexp(lw))
    prior = np.append(counts, st.alpha)
    q = (1.0 - DEFENSIVE) * q_approx + DEFENSIVE * prior / prior.sum()
    return np.log(q)


def _log_target(cfg: Settings, st: DPGPState, i: int, labels: list[int], counts: np.ndarray,
                j: int) -> float:
    """log π(j) up to the common constant: eq. 3.8 (pattern ``labels[j]``) or eq. 3.9."""
    if j == len(labels):
        return float(np.log(st.alpha) + st.lnew[i])
    p = st.patterns[labels[j]]
    ll = logliks(cfg, st, st.X[i], st.Y[i], st.desc[i], [p], i)[0]
    return float(np.log(counts[j]) + ll)


def mh_step(cfg: Settings, st: DPGPState, i: int, bank: SummaryStack) -> bool | None:
    """One MH update of z_i (module docstring). Returns True (moved), False (rejected) or
    None (the proposal was the current state, or there was nothing to do)."""
    if len(st.X[i]) == 0 or st.z[i] < 0:
        return None
    labels, counts = _options(st, i)
    lq = proposal_log_probs(cfg, st, bank, i, labels, counts)
    cur = st.z[i]
    c = labels.index(cur) if cur in labels else len(labels)   # alone: the "new" state
    q = np.exp(lq)
    j = int(st.rng.choice(len(q), p=q / q.sum()))
    if j == c:
        return None
    # a = π(k') q(z) / (π(z) q(k'))
    log_a = (_log_target(cfg, st, i, labels, counts, j) - _log_target(cfg, st, i, labels,
                                                                        counts, c)
             + lq[c] - lq[j])
    if not np.log(st.rng.random()) < log_a:
        return False
    lab = new_pattern(cfg, st, i, "sample") if j == len(labels) else labels[j]
    move(st, i, lab)
    return True


def mh_scan(cfg: Settings, st: DPGPState, order: np.ndarray, bank: SummaryStack) -> None:
    """:func:`mh_step` for every trajectory of ``order``; counts proposals that left the
    current state and acceptances in ``st.sampler_stats``."""
    stats = st.sampler_stats
    for i in order:
        r = mh_step(cfg, st, int(i), bank)
        stats["steps"] = stats.get("steps", 0) + 1
        if r is not None:
            stats["proposed"] = stats.get("proposed", 0) + 1
            stats["accepted"] = stats.get("accepted", 0) + int(r)


def candidate_assign(cfg: Settings, st: DPGPState, i: int, bank: SummaryStack) -> int:
    """The label trajectory i joins in the initialisation (−1: a new pattern): the most likely
    by eqs. 3.8–3.9 among the new pattern and the ``N_CANDIDATES`` patterns ranked first by
    the approximation (all patterns, exactly, when there are no more than that)."""
    if len(st.patterns) <= N_CANDIDATES:
        labels, lw = log_weights(cfg, st, st.X[i], st.Y[i], st.desc[i], None,
                                 float(st.lnew[i]))
        k = int(np.argmax(lw))
        return -1 if k == len(labels) else labels[k]
    labels, counts = _options(st, None)
    approx = approx_log_weights(cfg, st, bank, i, labels, counts, False)[:-1]
    top = np.argsort(-approx, kind="stable")[:N_CANDIDATES]
    ll = logliks(cfg, st, st.X[i], st.Y[i], st.desc[i],
                 [st.patterns[labels[j]] for j in top], None)
    lw = np.log(counts[top]) + ll
    best = int(np.argmax(lw))
    if np.log(st.alpha) + st.lnew[i] >= lw[best]:
        return -1
    return labels[int(top[best])]
