"""A cheap approximation of eq. 3.3 under every pattern at once: the proposal distribution of
the Metropolis–Hastings assignment step (:mod:`ground.motion.dpgp.mh`).

The exact conditional of eqs. 3.8–3.9 needs eq. 3.3 for every (trajectory, pattern) pair, an
``O(n² q + n q² + q³)`` GP predictive each (``n ≤ max_cond_points`` conditioning points,
``q ≤ QUERY_CAP`` query tuples), so a sweep costs O(N · K) of them. Here each pattern is
summarised once by a *subset of data* (R&W §8.3.1; Quiñonero-Candela & Rasmussen 2005):
``SUMMARY_POINTS`` = r of its points, chosen by farthest-point selection in length-scale units
so that they cover its support (from every member's candidate points), and the exact GP
posterior given those r points alone::

    K_r = k(X_r, X_r) (1 + ρ δ) + σ_n² I = L Lᵀ,   W = L⁻¹,   a = K_r⁻¹ y_r.

A query trajectory enters through every k'-th of its tuples, at most ``PROPOSAL_QUERY`` = q'
(the pseudo-likelihood of the query cap, :data:`~ground.motion.dpgp.likelihoods.QUERY_CAP`,
with a coarser cap), and its approximate log-likelihood under a pattern is::

    log L̃(i | k) = k' · log N(y_q; K_qr a, (1 + ρ) K_qq + σ_n² I − (W K_rq)ᵀ (W K_rq)),

``O(r² q' + r q'² + q'³)`` flops per pair and evaluated for all patterns as one stack of
numpy operations. It is never used as a likelihood of the model: only as the proposal
``q(z_i = k) ∝ n_k L̃(i | k)^β``, whose errors the MH acceptance corrects. The summary of a
pattern depends only on its member set and hyperparameters (cached on the pattern, dropped
with its other caches by :meth:`~ground.motion.dpgp.state.Pattern.invalidate`); the summary of
trajectory i's own pattern is rebuilt without i, so that the proposal for z_i is a function of
the other assignments z_−i only (what makes the acceptance of :mod:`~ground.motion.dpgp.mh`
exact).

The candidates of the selection are every k-th point of each member, at most ``PER_TRACK`` = 8
per trajectory. The sizes r = 24, q' = 10 and 8 are kestrel's choices (the thesis has no such
approximation); a pattern of fewer than r points is padded with points at infinity, which
carry no weight.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ground.motion.dpgp.likelihoods import mult
from ground.motion.dpgp.options import Settings
from ground.motion.dpgp.state import DPGPState, Pattern
from ground.motion.gp import JITTER, LOG_2PI, prior_log_predictive_batch, se_from_d2, sq_diffs
from ground.motion.gp_lapack import add_to_diagonal, chol, tsolve

SUMMARY_POINTS = 24       # r: points per pattern summary
PROPOSAL_QUERY = 10       # q': query tuples per approximate likelihood
PER_TRACK = 8             # candidate points per member trajectory (every k-th)
FAR_AWAY = 1e15           # position of padding points (kernel values exactly 0)


def proposal_stride(m: int) -> int:
    """Stride ``k'`` that thins a query of ``m`` tuples to at most ``PROPOSAL_QUERY``."""
    return max(1, -(-int(m) // PROPOSAL_QUERY))


@dataclass(frozen=True)
class Summary:
    """Subset-of-data summary of one pattern: r points ``X (r, 2)``, per output the inverse
    Cholesky factor ``W (2, r, r)`` of their noisy kernel matrix and ``a = K_r⁻¹ y (2, r)``,
    the hyperparameters ``hyp (2, 4)``, and the trajectories the r points came from."""

    X: np.ndarray
    W: np.ndarray
    a: np.ndarray
    hyp: np.ndarray
    sources: frozenset[int]


def farthest_points(Z: np.ndarray, r: int) -> np.ndarray:
    """Indices of ``r`` rows of ``Z (n, 2)`` chosen greedily, each the farthest from those
    already chosen (the first occurrence on ties), starting from the row of smallest first
    coordinate. Deterministic, and unchanged by removing rows that were not chosen (no
    removed row was ever the maximiser), which :func:`build_summary` relies on."""
    n = len(Z)
    if n <= r:
        return np.arange(n)
    first = int(np.argmin(Z[:, 0]))
    sel = [first]
    d = ((Z - Z[first]) ** 2).sum(1)
    for _ in range(r - 1):
        j = int(np.argmax(d))
        sel.append(j)
        d = np.minimum(d, ((Z - Z[j]) ** 2).sum(1))
    return np.array(sel)


def _candidates(st: DPGPState, members: Sequence[int]
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every k-th point of each member (at most ``PER_TRACK`` per trajectory, k set by that
    trajectory's length alone), in sorted member order: positions, derivatives, trajectory."""
    idx = sorted(members)
    parts = [(st.X[k][::_track_stride(len(st.X[k]))], st.Y[k][::_track_stride(len(st.X[k]))],
              k) for k in idx]
    if not parts:
        return np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0, int)
    return (np.concatenate([x for x, _, _ in parts]), np.concatenate([y for _, y, _ in parts]),
            np.concatenate([np.full(len(x), k) for x, _, k in parts]))


def _track_stride(m: int) -> int:
    return max(1, -(-int(m) // PER_TRACK))


def build_summary(cfg: Settings, st: DPGPState, members: Sequence[int],
                  log_hyp: np.ndarray) -> Summary:
    """The :class:`Summary` of the trajectories ``members`` as one pattern with ``log_hyp``
    (a function of the member *set*). The candidates of a member depend on that member
    alone and the selection ignores candidates it does not choose, so the summary of
    ``members`` without a trajectory that none of the r points came from is this summary."""
    r = SUMMARY_POINTS
    X, Y, g = _candidates(st, members)
    hyp = np.exp(log_hyp)
    w = hyp[:, 2:].mean(0)
    sel = farthest_points(X / w, r)
    Xr, Yr, gr = X[sel], Y[sel], g[sel]
    n = len(sel)
    Xp = np.full((r, 2), FAR_AWAY)
    Xp[:n] = Xr
    W = np.zeros((2, r, r))
    a = np.zeros((2, r))
    d2 = sq_diffs(Xr, Xr)
    m = mult(cfg, gr)
    for d in range(2):
        K = se_from_d2(d2, hyp[d])
        if m is not None:
            K *= m
        add_to_diagonal(K, hyp[d, 1] ** 2 + JITTER)
        L = chol(K)
        Wd = tsolve(L, np.eye(n))
        W[d, :n, :n] = Wd
        W[d, n:, n:] = np.eye(r - n)
        a[d, :n] = Wd.T @ (Wd @ Yr[:, d])
    return Summary(Xp, W, a, hyp, frozenset(int(k) for k in gr))


def pattern_summary(cfg: Settings, st: DPGPState, p: Pattern) -> Summary:
    """The cached :class:`Summary` of pattern ``p`` (built on first use)."""
    if p.summary is None:
        p.summary = build_summary(cfg, st, p.members, p.log_hyp)
    return p.summary


def approx_logliks(cfg: Settings, X: np.ndarray, Y: np.ndarray, S: Summary | SummaryStack
                   ) -> np.ndarray:
    """log L̃(i | k) (module docstring) of one query of tuples ``X, Y (m, 2)`` under each of
    the P stacked summaries, (P,)."""
    k = proposal_stride(len(X))
    Xq, Yq = X[::k], Y[::k]
    q = len(Xq)
    Xr, W, A, H = S.X, S.W, S.a, S.hyp
    if Xr.ndim == 2:
        Xr, W, A, H = Xr[None], W[None], A[None], H[None]
    dx2 = (Xq[None, :, None, 0] - Xr[:, None, :, 0]) ** 2       # (P, q, r)
    dy2 = (Xq[None, :, None, 1] - Xr[:, None, :, 1]) ** 2
    qx2, qy2 = sq_diffs(Xq, Xq)
    s = 1.0 + cfg.rho
    out = np.zeros(len(Xr))
    eye = np.eye(q)
    for d in range(2):
        sf, sn, wx, wy = (H[:, d, j, None, None] for j in range(4))
        Kqr = sf * sf * np.exp(-0.5 * (dx2 / (wx * wx) + dy2 / (wy * wy)))
        mean = np.einsum("pqr,pr->pq", Kqr, A[:, d])
        V = W[:, d] @ Kqr.transpose(0, 2, 1)                     # (P, r, q)
        # C = (1 + ρ) K_qq + σ_n² I − Vᵀ V: the subset-of-data predictive covariance
        C = s * sf * sf * np.exp(-0.5 * (qx2[None] / (wx * wx) + qy2[None] / (wy * wy)))
        C += (sn * sn + JITTER) * eye
        C -= V.transpose(0, 2, 1) @ V
        res = Yq[None, :, d] - mean
        try:
            Lc = np.linalg.cholesky(C)
        except np.linalg.LinAlgError:
            var = np.maximum(np.diagonal(C, axis1=1, axis2=2), (sn[:, 0] ** 2))
            out += -0.5 * np.sum(res * res / var + np.log(var), axis=1) - 0.5 * q * LOG_2PI
            continue
        z = np.linalg.solve(Lc, res[..., None])[..., 0]
        logdet = np.log(np.diagonal(Lc, axis1=1, axis2=2)).sum(1)
        out += -0.5 * (z * z).sum(1) - logdet - 0.5 * q * LOG_2PI
    return k * out


def approx_new_loglik(cfg: Settings, st: DPGPState, X: np.ndarray, Y: np.ndarray) -> float:
    """log L̃ of the new-pattern term (eq. 3.9) on the same thinned query as
    :func:`approx_logliks`: the Monte Carlo average over the hyperparameter draws of the GP
    prior predictive, × k'."""
    k = proposal_stride(len(X))
    Xq, Yq = X[::k], Y[::k]
    ls = np.zeros(cfg.sampler.n_mc)
    for d in range(2):
        ls += prior_log_predictive_batch(Xq, Yq[:, d], st.mc_hyp[:, d], 1.0 + cfg.rho,
                                         cfg.joint)
    ls *= k
    top = ls.max()
    return float(top + np.log(np.mean(np.exp(ls - top))))


@dataclass
class SummaryStack:
    """The summaries of a set of patterns as stacked arrays, one slot per pattern label,
    kept in step with the state by :meth:`refresh` (only changed patterns are rewritten)."""

    X: np.ndarray
    W: np.ndarray
    a: np.ndarray
    hyp: np.ndarray
    slots: dict[int, int]
    held: dict[int, Summary]
    free: list[int]
    new_terms: dict[int, float]

    @classmethod
    def empty(cls, capacity: int = 8) -> SummaryStack:
        r = SUMMARY_POINTS
        return cls(np.full((capacity, r, 2), FAR_AWAY), np.zeros((capacity, 2, r, r)),
                   np.zeros((capacity, 2, r)), np.ones((capacity, 2, 4)), {}, {},
                   list(range(capacity - 1, -1, -1)), {})

    def _grow(self) -> None:
        n = len(self.X)
        self.X = np.concatenate([self.X, np.full_like(self.X, FAR_AWAY)])
        self.W = np.concatenate([self.W, np.zeros_like(self.W)])
        self.a = np.concatenate([self.a, np.zeros_like(self.a)])
        self.hyp = np.concatenate([self.hyp, np.ones_like(self.hyp)])
        self.free.extend(range(2 * n - 1, n - 1, -1))

    def refresh(self, cfg: Settings, st: DPGPState) -> None:
        """Bring every slot up to date with ``st.patterns`` (new, changed, removed)."""
        for lab in [lab for lab in self.slots if lab not in st.patterns]:
            self.free.append(self.slots.pop(lab))
            del self.held[lab]
        for lab, p in st.patterns.items():
            s = pattern_summary(cfg, st, p)
            if self.held.get(lab) is s:
                continue
            if lab not in self.slots:
                if not self.free:
                    self._grow()
                self.slots[lab] = self.free.pop()
            j = self.slots[lab]
            self.X[j], self.W[j], self.a[j], self.hyp[j] = s.X, s.W, s.a, s.hyp
            self.held[lab] = s

    def new_loglik(self, cfg: Settings, st: DPGPState, i: int) -> float:
        """:func:`approx_new_loglik` of trajectory i, cached (a stack lives for one sweep or
        one initialisation, within which the eq. 3.9 draws do not change)."""
        v = self.new_terms.get(i)
        if v is None:
            v = self.new_terms[i] = approx_new_loglik(cfg, st, st.X[i], st.Y[i])
        return v

    def logliks(self, cfg: Settings, X: np.ndarray, Y: np.ndarray, labels: Sequence[int]
                ) -> np.ndarray:
        """:func:`approx_logliks` of one query under the patterns ``labels`` (P,); every slot
        is evaluated as one stack (freed slots too, which is cheaper than gathering)."""
        all_slots = approx_logliks(cfg, X, Y, self)
        return all_slots[np.array([self.slots[lab] for lab in labels], int)]
