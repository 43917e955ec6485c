"""Disc statistics of a materialised level of the forward search (thesis §3.3.1–3.3.2).

For every (node, action, target) of a level the search needs the target's Gaussian mass
within ``r_obs`` and ``r_int`` of the helicopter's new position and the moments of the
seen (inside the disc) and unseen (outside: negative information) parts
(:mod:`ground.belief.disc`). Beliefs of one target repeat across nodes (an unseen target
far from every helicopter position keeps the same belief on many branches) and helicopter
positions repeat across move sequences, so the sample-point work (``S`` points each) is
done once per distinct (belief of target t, helicopter position) pair and gathered. A
belief here is (mean, covariance, P(not intercepted)), so that each pair also fixes the
children's P(not intercepted) (:func:`seen_q`).

With :math:`x_s = m + L z_s`, :math:`r = h - m`:

.. math:: \\|x_s - h\\|^2 = \\|L z_s\\|^2 - 2\\, r \\cdot L z_s + \\|r\\|^2

and sums of the 0/1 inside-indicator times :math:`(1, x, y, x^2, xy, y^2)` give the count,
first and second moments inside the disc; the outside part is the total minus the inside.
The sums run compiled (:func:`pair_sums`), in numpy's own summation order (eight running
sums, combined pairwise), so the values are those of the numpy expression
``(inside * x).sum(axis=1)`` bit for bit. Costs O(Q S) per target for Q distinct pairs
(Q <= N A).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from ground.belief.disc import MIN_VAR, chol2
from ground.planner.problem import PlanningProblem
from ground.planner.search_arrays import dense_unique, unique_rows


@dataclass
class DiscStats:
    """Per (node, action, target) disc statistics, each computed once per distinct
    (belief, helicopter position) pair and gathered.

    p_obs, p_int : (N, A, T) masses within r_obs and r_int; pair (N, A, T) the pair index
    (per target) of each (node, action, target); per target (lists of T): m_in / C_in the
    seen-branch mean (Q_t, 2) and covariance (Q_t, 2, 2) (or None) of its pairs, m_out /
    C_out the unseen branch's (None: the belief is unchanged), pair_p (Q_t, 2) the pair's
    (p_obs, p_int), pair_belief (m (Q_t, 2), P (Q_t, 2, 2), q (Q_t,)) the belief of the pair;
    hpos (H, 2) the distinct positions after the moves and hid (N, A) the position of each
    (node, action)."""

    p_obs: np.ndarray
    p_int: np.ndarray
    m_in: list
    C_in: list
    m_out: list
    C_out: list
    pair: np.ndarray
    pair_p: list
    pair_belief: list
    hpos: np.ndarray
    hid: np.ndarray


@njit(cache=True)
def _numpy_sum(x: np.ndarray) -> float:
    """Sum of a 1-D array in numpy's order for a contiguous reduction of 8 to 128 values
    (eight running sums over blocks of eight, combined pairwise, then the remainder), so
    the result equals ``x.sum()`` bit for bit; fewer than 8 values are added in order."""
    n = x.shape[0]
    if n < 8:
        res = 0.0
        for i in range(n):
            res += x[i]
        return res
    r0, r1, r2, r3 = x[0], x[1], x[2], x[3]
    r4, r5, r6, r7 = x[4], x[5], x[6], x[7]
    i = 8
    while i < n - (n % 8):
        r0 += x[i]
        r1 += x[i + 1]
        r2 += x[i + 2]
        r3 += x[i + 3]
        r4 += x[i + 4]
        r5 += x[i + 5]
        r6 += x[i + 6]
        r7 += x[i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += x[i]
        i += 1
    return res


@njit(cache=True, inline="always")
def _inside_disc(w: np.ndarray, cols: np.ndarray, g2: np.ndarray, u: int, rel: np.ndarray,
                 radii2: tuple[float, float]) -> int:
    """w[s] = 1 for belief ``u``'s points within r_obs of the position ``rel`` (relative to
    the belief's mean), else 0; returns how many lie within r_int. The squared distance is
    numpy's expression |g|² − 2 r·g + |r|², so each point's test is the same as there."""
    r0, r1 = rel[0], rel[1]
    rr = r0 * r0 + r1 * r1
    r_obs2, r_int2 = radii2
    n_int = 0
    for s in range(w.shape[0]):
        d2 = g2[u, s] - 2.0 * (r0 * cols[u, 0, s] + r1 * cols[u, 1, s]) + rr
        w[s] = 1.0 if d2 <= r_obs2 else 0.0
        n_int += 1 if d2 <= r_int2 else 0
    return n_int


@njit(cache=True)
def pair_sums(ub: np.ndarray, rel: np.ndarray, cols: np.ndarray, g2: np.ndarray,
              radii2: tuple[float, float]) -> np.ndarray:
    """(Q, 2 + n_cols) per pair: the number of points within r_int, then the sums over the
    points within r_obs of 1 and of each column (``cols`` (U, n_cols, S): x, y [, xx, xy,
    yy] of every belief's points relative to its mean; ``g2`` (U, S) their squared norms;
    ``ub`` (Q,) the belief of each pair and ``rel`` (Q, 2) its position minus the belief's
    mean). The distance is numpy's expression, so each point's inside test is the same."""
    Q = ub.shape[0]
    n_cols, S = cols.shape[1], cols.shape[2]
    out = np.zeros((Q, 2 + n_cols))
    w = np.empty(S)
    buf = np.empty(S)
    for k in range(Q):
        u = ub[k]
        n_int = _inside_disc(w, cols, g2, u, rel[k], radii2)
        out[k, 0] = n_int
        out[k, 1] = _numpy_sum(w)
        if out[k, 1] == 0.0:
            continue                      # nothing inside: every sum is 0 (moments unused)
        for c in range(n_cols):
            for s in range(S):
                buf[s] = w[s] * cols[u, c, s]
            out[k, 2 + c] = _numpy_sum(buf)
    return out


@njit(cache=True, inline="always")
def _moments_into(st: np.ndarray, mb: np.ndarray, Pb: np.ndarray, need_cov: bool,
                  out: np.ndarray, k: int, col: int) -> None:
    """out[k, col:col + 6] = mean (2) and covariance (4) from the sums ``st`` = (n, Σx, Σy[,
    Σxx, Σxy, Σyy]) of points relative to the belief mean ``mb`` (2,); no points: the belief
    (``mb``, ``Pb``) itself — :func:`~ground.planner.search_arrays.moments`, the same
    expressions in the same order."""
    n = st[0]
    ok = n > 0
    nn = n if ok else 1.0
    mu0 = st[1] / nn
    mu1 = st[2] / nn
    out[k, col] = mb[0] + mu0 if ok else mb[0]
    out[k, col + 1] = mb[1] + mu1 if ok else mb[1]
    if not need_cov:
        return
    if ok:
        c01 = st[4] / nn - mu0 * mu1
        out[k, col + 2] = (st[3] / nn - mu0 * mu0) + MIN_VAR
        out[k, col + 3] = c01 + 0.0
        out[k, col + 4] = c01 + 0.0
        out[k, col + 5] = (st[5] / nn - mu1 * mu1) + MIN_VAR
    else:
        out[k, col + 2] = Pb[0, 0] + MIN_VAR
        out[k, col + 3] = Pb[0, 1] + 0.0
        out[k, col + 4] = Pb[1, 0] + 0.0
        out[k, col + 5] = Pb[1, 1] + MIN_VAR


@njit(cache=True)
def pair_moments(ub: np.ndarray, rel: np.ndarray, belief: tuple, sums: tuple,
                 flags: tuple[bool, bool]) -> np.ndarray:
    """(Q, 14) per pair: p_obs, p_int, the seen part's mean (2) and covariance (4), the
    unseen part's mean (2) and covariance (4) (covariances only with ``need_cov``, the
    unseen part only with ``negative_information``: ``flags`` = (need_cov,
    negative_information)).

    ``belief`` = (means (U, 2), covariances (U, 2, 2)) of the beliefs, ``ub`` (Q,) the
    belief of each pair and ``rel`` (Q, 2) its position minus the belief's mean; ``sums`` =
    (cols (U, n_cols, S) the points' x, y [, xx, xy, yy] relative to the belief's mean,
    g2 (U, S) their squared norms, tot (U, 1 + n_cols) their count and sums, (r_obs²,
    r_int²)). The distance is numpy's expression, so each point's inside test is the same;
    the sums are numpy's (:func:`_numpy_sum`)."""
    mb, Pb = belief
    cols, g2, tot, radii2 = sums
    need_cov, negative = flags
    Q = ub.shape[0]
    n_cols, S = cols.shape[1], cols.shape[2]
    out = np.empty((Q, 14))
    w = np.empty(S)
    buf = np.empty(S)
    st_in = np.empty(1 + n_cols)
    st_out = np.empty(1 + n_cols)
    for k in range(Q):
        u = ub[k]
        n_int = _inside_disc(w, cols, g2, u, rel[k], radii2)
        st_in[0] = _numpy_sum(w)
        for c in range(n_cols):
            if st_in[0] == 0.0:
                st_in[1 + c] = 0.0         # nothing inside: every sum is 0
                continue
            for s in range(S):
                buf[s] = w[s] * cols[u, c, s]
            st_in[1 + c] = _numpy_sum(buf)
        out[k, 0] = st_in[0] / S
        out[k, 1] = n_int / S
        _moments_into(st_in, mb[u], Pb[u], need_cov, out, k, 2)
        if negative:
            for c in range(1 + n_cols):
                st_out[c] = tot[u, c] - st_in[c]
            _moments_into(st_out, mb[u], Pb[u], need_cov, out, k, 8)
    return out


def seen_q(q: np.ndarray, p_obs: np.ndarray, p_int: np.ndarray) -> np.ndarray:
    """P(not intercepted) after a *seen* outcome: :math:`q (1 - p_{int}/p_{obs})` (the
    target was inside r_obs; the part of it inside r_int was intercepted)."""
    ratio = np.where(p_obs > 0, p_int / np.where(p_obs > 0, p_obs, 1.0), 0.0)
    return q * (1.0 - ratio)


def disc_stats(pb: PlanningProblem, z: np.ndarray, beliefs: tuple, h1: np.ndarray,
               need: tuple[bool, bool]) -> DiscStats:
    """Masses and seen/unseen moments for every (node, action, target) (module docstring).

    ``beliefs`` = (m1 (N, T, 2), P1 (N, T, 2, 2), q (N, T)) the propagated beliefs of the N
    nodes; h1 (N, A, 2) the positions after each action; ``need`` = (need_moments,
    need_cov)."""
    need_moments, need_cov = need
    m1, P1, q = beliefs
    spec = pb.reward
    S = len(z)
    N, A = h1.shape[:2]
    T = m1.shape[1]
    hfirst, hinv = unique_rows(h1.reshape(-1, 2))
    uh = h1.reshape(-1, 2)[hfirst]                             # (H, 2)
    H = len(uh)
    p_obs = np.empty((N, A, T))
    p_int = np.empty((N, A, T))
    pair = np.empty((N, A, T), dtype=np.intp)
    out: dict[str, list] = {k: [] for k in ("m_in", "C_in", "m_out", "C_out", "pp", "pbel")}
    for t in range(T):
        bfirst, binv = unique_rows(np.concatenate(
            [m1[:, t], P1[:, t].reshape(N, 4), q[:, t, None]], axis=1))
        mu_b, P_b, q_b = m1[bfirst, t], P1[bfirst, t], q[bfirst, t]   # (U, 2), (U, 2, 2), (U,)
        code = (binv[:, None] * H + hinv.reshape(N, A)).reshape(-1)
        pc, pinv = dense_unique(code, (int(binv.max()) + 1) * H)
        pair[:, :, t] = pinv.reshape(N, A)
        ub, uhh = pc // H, pc % H                               # (Q,)
        xs = np.einsum("ude,se->usd", chol2(P_b), z)            # (U, S, 2) around m
        # per-belief columns (U, S): x, y [, xx, xy, yy]
        cols = [xs[..., 0], xs[..., 1]]
        if need_moments and need_cov:
            cols += [cols[0] ** 2, cols[0] * cols[1], cols[1] ** 2]
        rel = uh[uhh] - mu_b[ub]                                # (Q, 2)
        stacked = np.ascontiguousarray(np.stack(cols, axis=1))
        g2 = np.ascontiguousarray((xs**2).sum(-1))
        radii2 = (spec.r_obs**2, spec.r_int**2)
        if not need_moments:
            sums = pair_sums(ub, np.ascontiguousarray(rel), stacked, g2, radii2)
            pq = np.stack([sums[:, 1] / S, sums[:, 0] / S], axis=1)
        else:
            st_tot = np.stack([np.full(len(xs), float(S))] + [c.sum(axis=1) for c in cols],
                              axis=1)                           # (U, 3|6)
            pm = pair_moments(ub, np.ascontiguousarray(rel), (mu_b, P_b),
                              (stacked, g2, st_tot, radii2),
                              (need_cov, pb.negative_information))
            pq = pm[:, :2]
            out["m_in"].append(pm[:, 2:4])
            out["C_in"].append(pm[:, 4:8].reshape(-1, 2, 2) if need_cov else None)
            neg = pb.negative_information
            out["m_out"].append(pm[:, 8:10] if neg else None)
            out["C_out"].append(pm[:, 10:14].reshape(-1, 2, 2) if neg and need_cov else None)
        p_obs[:, :, t] = pq[:, 0][pinv].reshape(N, A)
        p_int[:, :, t] = pq[:, 1][pinv].reshape(N, A)
        out["pp"].append(pq)
        out["pbel"].append((mu_b[ub], P_b[ub], q_b[ub]))
    return DiscStats(p_obs, p_int, out["m_in"], out["C_in"], out["m_out"], out["C_out"], pair,
                     out["pp"], out["pbel"], uh, hinv.reshape(N, A))
