"""Remaining-life filters over one pack's cooling cycles (thesis §4.1.2, eqs. 4.9, 4.10).

All filters work on the integer grid l = 0, 1, ..., G−1 of ``model.life_grid_`` and take
arrays, so that one trained model serves every variant (the evaluation trains once per fold
and runs all filters on the same behaviour posteriors).

Shared pieces
-------------
*Cycles already survived.* A pack whose total life T has the training distribution p_T
(``initial_pmf_``: eq. 4.9 smoothing of the training packs' cycles-to-death) and that is still
being observed at cycle c has remaining life l = T − c with::

    p(l | alive at c) ∝ p_T(c + l),  l ≥ 0                                    (survival prior)

Moving from cycle c to c + Δ shifts l by −Δ (the thesis's "shift by −1"); mass that would fall
below 0 is *dropped*, not piled at l = 0: a pack still sending cooling curves has not died.

*Behaviour given life.* Eq. 4.9 gives p(l | j); with the DP weights w_j = n_j / (N + α) and
w_new = α / (N + α) (p(l | new) = pooled training distribution, as in
:mod:`~onboard.health.dpmixture.lifetimes`), Bayes' rule gives::

    q(j | l) = w_j p(l | j) / Σ_k w_k p(l | k)

The HMM filter can instead take q(j | l, c) of :mod:`~onboard.health.stages`, the same
construction over the behaviour's members of about the pack's age c (the default of the
tracker and the evaluation); every formula below then reads q(j | l_t, c_t).

*Evidence.* The model's posterior over behaviours for one curve is p(j | x) ∝ w_j p(x | j)
(eqs. 4.7/4.8), so p(x | j) ∝ p(j | x) / w_j.

Filters
-------
:func:`hmm_filter` -- the default. Consecutive cooling curves of one pack are strongly
correlated: they come from the same behaviour for long runs. The thesis's model has no time
structure, so multiplying eq. 4.10 over cycles treats hundreds of near-identical curves as
independent evidence about l, and the posterior becomes far too sure. kestrel makes the
behaviour a hidden Markov chain over (j_t, l_t)::

    T ~ p_T,  l_t = T − c_t
    j_1 | l_1 ~ q(· | l_1)
    j_t = j_{t−1}            with probability λ^{Δ_t}    (persistence, learned from training)
    j_t | l_t ~ q(· | l_t)   otherwise                     (a fresh draw given the life stage)
    x_t | j_t ~ p(x | j_t)

Forward recursion on a_t(j, l) = p(j_t = j, l_t = l | x_{1:t}, alive at c_t)::

    predict:  ã(j, l) = a_{t−1}(j, l + Δ)                       (shift; l + Δ off-grid → 0)
              â(j, l) = λ^Δ ã(j, l) + (1 − λ^Δ) q(j | l) Σ_k ã(k, l)
    update:   a_t(j, l) ∝ â(j, l) · p(x_t | j)

and p(l_t | x_{1:t}) = Σ_j a_t(j, l). A run of curves in one behaviour then carries the evidence
of roughly one fresh draw per 1/(1 − λ) cycles, not one per cycle. Cost O(n (M+1) G) for n
cycles, M behaviours. A small restart probability ρ (``mixing``) replaces the state by the
survival prior × q with probability ρ per update, so that an early mistake can be left.

:func:`tempered_filter` -- the running filter of earlier kestrel releases with the survival
prior: π_t(l) ∝ π⁻_t(l) [(p(l | x_t) + ε) / (p(l) + ε)]^κ, Bayes' rule on eq. 4.10 with the
evidence tempered by κ ∈ (0, 1]. If successive log-likelihood ratios were an AR(1) sequence with
lag-one correlation r, the n-cycle sum carries the information of about n (1 − r)/(1 + r)
independent cycles, so κ ≈ (1 − r)/(1 + r); kestrel fits κ on the training packs (nested
cross-validation) rather than assuming r.

:func:`per_cycle` -- eq. 4.10 alone, p(l | x_t) = Σ_j p(j | x_t) p(l | j) (the thesis's
per-cycle estimate, reported as a variant).

:func:`learn_persistence` -- λ from the training packs' Gibbs assignments.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from onboard.health.stages import AgeRows, StageTable

DEFAULT_MIXING = 1e-3
"""Restart probability ρ per update (the thesis gives none; small, so the filter can recover)."""
EPS = 1e-300


@dataclass(frozen=True)
class LifeModel:
    """What every filter needs from a trained model, as arrays.

    ``life_pmf`` [M+1, G] (eq. 4.9 rows, last = new behaviour / pooled), ``weights`` [M+1]
    (n_j/(N+α), last α/(N+α)), ``total_pmf`` [G] (p_T, smoothed training cycles-to-death).
    """

    life_pmf: np.ndarray
    weights: np.ndarray
    total_pmf: np.ndarray

    @classmethod
    def of(cls, model: object) -> LifeModel:
        """From a fitted :class:`~onboard.health.dpmixture.CoolingBehaviourModel`; p_T is
        :func:`new_pack_life_prior` of its smoothed training lives."""
        counts = np.asarray(model.counts_, float)  # type: ignore[attr-defined]
        alpha = float(model.alpha_)  # type: ignore[attr-defined]
        w = np.append(counts, alpha) / (counts.sum() + alpha)
        n_lives = len(model.train_lives_)  # type: ignore[attr-defined]
        return cls(np.asarray(model.life_pmf_, float), w,  # type: ignore[attr-defined]
                   new_pack_life_prior(np.asarray(model.initial_pmf_, float),  # type: ignore
                                       n_lives))

    @property
    def size(self) -> int:
        return self.life_pmf.shape[1]

    def behaviour_given_life(self) -> np.ndarray:
        """q(j | l) [M+1, G] = w_j p(l | j) / Σ_k w_k p(l | k)."""
        joint = self.weights[:, None] * self.life_pmf + EPS
        return joint / joint.sum(axis=0, keepdims=True)


def new_pack_life_prior(smoothed: np.ndarray, n_lives: int) -> np.ndarray:
    """p_T of a pack not seen in training: the Chinese-restaurant predictive of its life.

    The n training lives, smoothed as in eq. 4.9 (``smoothed``), give the pack's life with
    probability n / (n + 1); with probability 1 / (n + 1) (a DP over pack lives with
    concentration 1, kestrel's choice: the thesis gives no prior over lives) it is unlike all
    of them, uniform on the grid::

        p_T(T) = n/(n+1) · smoothed(T) + 1/(n+1) · 1/G

    Without the second term a pack that dies earlier than every training pack could never be
    predicted to (p(l | alive at c) would be 0 there), whatever its cooling curves say."""
    g = len(smoothed)
    n = max(int(n_lives), 0)
    return (n * np.asarray(smoothed, float) + 1.0 / g) / (n + 1)


def survival_prior(total_pmf: np.ndarray, cycle: int) -> np.ndarray:
    """p(l | alive at ``cycle``) ∝ p_T(cycle + l) on the grid; uniform if p_T has no mass left."""
    g = len(total_pmf)
    out = np.zeros(g)
    c = max(int(cycle), 0)
    if c < g:
        out[: g - c] = total_pmf[c:]
    tot = out.sum()
    return out / tot if tot > 0 else np.full(g, 1.0 / g)


def shift_survivors(pmf: np.ndarray, delta: int) -> np.ndarray:
    """π(l) ← π(l + Δ) along the last axis; mass below l = 0 is dropped (not renormalised)."""
    if delta <= 0:
        return pmf
    out = np.zeros_like(pmf)
    if delta < pmf.shape[-1]:
        out[..., :-delta] = pmf[..., delta:]
    return out


def evidence_from_posteriors(posteriors: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """p(x_t | j) ∝ p(j | x_t) / w_j, each row scaled to max 1 → [n, M+1]."""
    lik = np.asarray(posteriors, float) / weights[None, :]
    return lik / np.maximum(lik.max(axis=1, keepdims=True), EPS)


def _checked_cycles(cycles: Sequence[int] | np.ndarray) -> np.ndarray:
    cyc = np.asarray(cycles, dtype=np.int64)
    if cyc.ndim != 1 or np.any(np.diff(cyc) < 0):
        raise ValueError("cycles must be a non-decreasing 1-D sequence")
    return cyc


EVIDENCE_FLOOR = 1e-12
"""Behaviours whose evidence p(x_t | j) is below this fraction of the best one's are given none
(kestrel's choice: their posterior share would be below ~1e-12 anyway). The joint then lives on
a few behaviours per cycle, which makes one step cost O(k G) for k behaviours in play instead
of O((M+1) G)."""


@dataclass(frozen=True)
class HmmState:
    """a_t(j, l) on the behaviours ``rows`` (sorted) that hold mass: ``block`` [len(rows), G],
    summing to 1; every other behaviour has a_t(j, ·) = 0."""

    rows: np.ndarray
    block: np.ndarray

    def dense(self, n_rows: int) -> np.ndarray:
        """The full joint [n_rows, G]."""
        out = np.zeros((n_rows, self.block.shape[1]))
        out[self.rows] = self.block
        return out

    @classmethod
    def from_dense(cls, joint: np.ndarray) -> HmmState:
        rows = np.flatnonzero(joint.any(axis=1))
        return cls(rows, np.array(joint[rows], float))

    def marginal(self) -> np.ndarray:
        """p(l_t | x_{1:t}) = Σ_j a_t(j, l)."""
        return self.block.sum(axis=0)


def hmm_step(lm: LifeModel, q: np.ndarray | AgeRows, state: HmmState | None, delta: int,
             cycle: int, evidence: np.ndarray, persistence: float,
             mixing: float = DEFAULT_MIXING) -> HmmState:
    """One predict + update of the behaviour HMM (module docstring) → normalised a_t.

    ``state`` is a_{t−1} (None at the first cycle), ``delta`` = c_t − c_{t−1}, ``evidence``
    p(x_t | j) [M+1] up to a constant; only the behaviours with evidence (``EVIDENCE_FLOOR``)
    are predicted, the update zeroes the others."""
    top = float(np.max(evidence))
    rows = np.flatnonzero(evidence >= EVIDENCE_FLOOR * top) if top > 0 \
        else np.arange(len(evidence))
    q_rows = q[rows]
    alive = survival_prior(lm.total_pmf, int(cycle))
    # restart: q(j | l) p(l | alive at c)
    restart = q_rows * alive[None, :]
    pred = restart
    if state is not None:
        shifted = shift_survivors(state.block, int(delta))
        tot = shifted.sum()
        if tot > 0:
            shifted = shifted / tot
            stay = persistence ** int(delta)
            # â(j, l) = λ^Δ ã(j, l) + (1 − λ^Δ) q(j | l) Σ_k ã(k, l)
            pred = (1 - stay) * q_rows * shifted.sum(axis=0, keepdims=True)
            pos = np.minimum(np.searchsorted(state.rows, rows), len(state.rows) - 1)
            hit = state.rows[pos] == rows
            pred[hit] += stay * shifted[pos[hit]]
            pred = (1 - mixing) * pred + mixing * restart
    ev = evidence[rows, None]
    for cand in (pred, restart):
        a = cand * ev
        tot = a.sum()
        if tot > 0 and np.isfinite(tot):
            return HmmState(rows, a / tot)
    full = q[np.arange(len(q))] * alive[None, :]
    return HmmState(np.arange(len(q)), full / full.sum())


def hmm_filters(lm: LifeModel, posteriors: np.ndarray, cycles: Sequence[int] | np.ndarray,
                lambdas: Sequence[float], stages: StageTable | None = None,
                mixing: float = DEFAULT_MIXING) -> np.ndarray:
    """p(l_t | x_{1:t}) [len(lambdas), n, G] of the behaviour HMM for each persistence λ.

    With ``stages`` the redraw uses q(j | l, c_t) of :mod:`~onboard.health.stages` (eq. 4.9
    restricted to the members of the pack's life stage), otherwise the age-free q(j | l). The
    λ variants share each cycle's q table."""
    cyc = _checked_cycles(cycles)
    if any(not 0 <= lam < 1 for lam in lambdas) or not 0 <= mixing < 1:
        raise ValueError("persistence and mixing must be in [0, 1)")
    q0 = lm.behaviour_given_life()
    obs = evidence_from_posteriors(posteriors, lm.weights)
    out = np.empty((len(lambdas), len(cyc), lm.size))
    states: list[HmmState | None] = [None] * len(lambdas)
    for t, c in enumerate(cyc):
        delta = 0 if t == 0 else int(c - cyc[t - 1])
        q = q0 if stages is None else stages.at(int(c))
        for i, lam in enumerate(lambdas):
            states[i] = a = hmm_step(lm, q, states[i], delta, int(c), obs[t], lam, mixing)
            out[i, t] = a.marginal()
    return out


def hmm_filter(lm: LifeModel, posteriors: np.ndarray, cycles: Sequence[int] | np.ndarray,
               persistence: float, mixing: float = DEFAULT_MIXING,
               stages: StageTable | None = None) -> np.ndarray:
    """p(l_t | x_{1:t}) [n, G] of the behaviour HMM (module docstring)."""
    return hmm_filters(lm, posteriors, cycles, [persistence], stages, mixing)[0]


def per_cycle(lm: LifeModel, posteriors: np.ndarray) -> np.ndarray:
    """Eq. 4.10 for each cycle alone: p(l | x_t) = Σ_j p(j | x_t) p(l | j) → [n, G]."""
    return np.asarray(posteriors, float) @ lm.life_pmf


def tempered_filter(lm: LifeModel, posteriors: np.ndarray, cycles: Sequence[int] | np.ndarray,
                    kappa: float, mixing: float = DEFAULT_MIXING, floor: float = 1e-6
                    ) -> np.ndarray:
    """π_t ∝ π⁻_t [(p(l|x_t) + ε)/(p(l) + ε)]^κ with the survival prior (module docstring)."""
    cyc = _checked_cycles(cycles)
    if not 0 < kappa <= 1:
        raise ValueError("kappa must be in (0, 1]")
    pooled = lm.life_pmf[-1]
    lr = kappa * (np.log(per_cycle(lm, posteriors) + floor) - np.log(pooled + floor))
    out = np.empty((len(cyc), lm.size))
    pi = None
    for t, c in enumerate(cyc):
        restart = survival_prior(lm.total_pmf, int(c))
        if pi is None:
            prior = restart
        else:
            prior = shift_survivors(pi, int(c - cyc[t - 1]))
            tot = prior.sum()
            prior = (1 - mixing) * (prior / tot if tot > 0 else restart) + mixing * restart
        post = prior * np.exp(lr[t] - lr[t].max())
        tot = post.sum()
        pi = post / tot if tot > 0 and np.isfinite(tot) else prior
        out[t] = pi
    return out


def learn_persistence(pack_ids: Sequence[str], cycles: Sequence[int], assignments: np.ndarray,
                      remaining: np.ndarray, lm: LifeModel, cap: float = 0.999) -> float:
    """λ per cycle from consecutive training cycles of each pack.

    Under the HMM, P(j_t = j_{t−1}) = λ^Δ + (1 − λ^Δ) q(j_{t−1} | l_t). With s the observed
    fraction of consecutive pairs in the same behaviour (Gibbs assignments) and q̄ the mean of
    q(j_{t−1} | l_t) over those pairs, λ^Δ̄ = (s − q̄)/(1 − q̄), Δ̄ the mean gap (> 1 when the
    training cycles are thinned); clipped to [0, ``cap``].
    """
    pid = np.asarray(pack_ids)
    cyc = np.asarray(cycles, np.int64)
    z = np.asarray(assignments, np.int64)
    rem = np.clip(np.asarray(remaining, np.int64), 0, lm.size - 1)
    order = np.lexsort((cyc, pid))
    pid, cyc, z, rem = pid[order], cyc[order], z[order], rem[order]
    pair = pid[1:] == pid[:-1]
    if not pair.any():
        return 0.0
    same = float(np.mean(z[1:][pair] == z[:-1][pair]))
    q = lm.behaviour_given_life()
    qbar = float(np.mean(q[z[:-1][pair], rem[1:][pair]]))
    gap = float(np.mean(cyc[1:][pair] - cyc[:-1][pair]))
    stay = (same - qbar) / max(1 - qbar, 1e-12)
    stay = min(max(stay, 0.0), cap)
    return float(min(stay ** (1.0 / max(gap, 1.0)), cap))
