"""Compiled (numba) fringe level of the forward search, for partial information.

The last level of :class:`~ground.planner.search.ForwardSearch` needs, for every (node,
action), the immediate reward and the expected fringe heuristic of the kept observation
outcomes (:meth:`~ground.planner.search.ForwardSearch._expand_last`). At depth 4 this level
holds tens of thousands of nodes and the numpy version spends its time in (N, A, T, S)-sized
temporaries, sorting and gathering. Here one loop per (node, action) does the same
arithmetic in the same order — per target, over the ``S`` integration points
:math:`g_s = L z_s` of the belief,

.. math:: \\|x_s - h\\|^2 = \\|g_s\\|^2 - 2\\,(h - m) \\cdot g_s + \\|h - m\\|^2

(the numpy expansion, so the inside/outside test of each point is the same), the masses
:math:`p^{obs}, p^{int}`, the seen / unseen means, the reward of :mod:`ground.planner.problem`,
the ``K`` most probable joint outcomes (ties to the lower outcome index, as the stable sort),
and :func:`~ground.planner.search.leaf_terms` of the two states of each target. Values agree
with the numpy version up to float rounding (tested), without its temporaries.

Compiled on first use and cached on disk (``cache=True``).
"""

from __future__ import annotations

import itertools

import numpy as np
from numba import njit

from ground.belief.disc import chol2
from ground.planner.problem import PlanningProblem

#: positions of the scalar parameters in the ``par`` array of :func:`fringe_values`
PAR = ("r_obs2", "r_int2", "step_penalty", "intercept_bonus", "track_bonus", "delta",
       "track_only_after", "negative_information", "max_branches", "min_prob", "v", "weight",
       "r_int", "r_obs")


@njit(cache=True)
def _target_stats(h: np.ndarray, m: np.ndarray, g: np.ndarray, g2: np.ndarray,
                  gsum: np.ndarray, gmax: float, par: np.ndarray, out: np.ndarray) -> None:
    """Masses and seen / unseen means of one target's belief at helicopter position ``h``;
    ``gmax`` = the largest :math:`\\|g_s\\|` (a belief farther than ``r_obs + gmax`` has no
    point inside, which skips the loop and changes nothing).

    out = (p_obs, p_int, seen x, seen y, unseen x, unseen y)."""
    S = g.shape[0]
    r0 = h[0] - m[0]
    r1 = h[1] - m[1]
    rr = r0 * r0 + r1 * r1
    n_in = 0.0
    n_int = 0
    sx = 0.0
    sy = 0.0
    # every point farther than r_obs (with a margin far above rounding): nothing inside
    far = np.sqrt(rr) > np.sqrt(par[0]) + gmax + 1e-6 * (1.0 + np.sqrt(par[0]))
    r_obs2 = par[0]
    r_int2 = par[1]
    for s in range(0 if far else S):
        d2 = g2[s] - 2.0 * (r0 * g[s, 0] + r1 * g[s, 1]) + rr
        inside = 1.0 if d2 <= r_obs2 else 0.0       # branch-free sums
        n_in += inside
        sx += inside * g[s, 0]
        sy += inside * g[s, 1]
        n_int += 1 if d2 <= r_int2 else 0
    out[0] = n_in / S
    out[1] = n_int / S
    out[2] = m[0] + sx / n_in if n_in > 0 else m[0]
    out[3] = m[1] + sy / n_in if n_in > 0 else m[1]
    n_out = S - n_in
    if par[7] > 0 and n_out > 0:
        out[4] = m[0] + (gsum[0] - sx) / n_out
        out[5] = m[1] + (gsum[1] - sy) / n_out
    else:
        out[4] = m[0]
        out[5] = m[1]


@njit(cache=True)
def _leaf_term(h: np.ndarray, mx: float, my: float, q: float, par: np.ndarray) -> float:
    """One target's term of the fringe heuristic (:func:`ground.planner.search.leaf_terms`)."""
    dx = mx - h[0]
    dy = my - h[1]
    d = np.sqrt(dx * dx + dy * dy)
    s_int = max(d - par[12], 0.0) / par[10]
    s_obs = max(d - par[13], 0.0) / par[10]
    return -par[11] * (q * abs(par[2]) * s_int + (1.0 - q) * par[4] * s_obs)


@njit(cache=True)
def _top_k(probs: np.ndarray, K: int, min_prob: float, idx: np.ndarray, w: np.ndarray) -> None:
    """The ``K`` largest of ``probs`` (ties to the lower index), pruned at ``min_prob`` and
    renormalised (:func:`ground.planner.search.select_branches`)."""
    C = probs.shape[0]
    used = np.zeros(C, dtype=np.bool_)
    total = 0.0
    for k in range(K):
        best = -1
        for c in range(C):
            if not used[c] and (best < 0 or probs[c] > probs[best]):
                best = c
        used[best] = True
        idx[k] = best
        w[k] = probs[best] if probs[best] > min_prob else 0.0
        total += w[k]
    for k in range(K):
        w[k] = w[k] / total if total > 0 else 0.0
    if total <= 0:
        w[0] = 1.0


@njit(cache=True)
def fringe_values(h1: np.ndarray, m1: np.ndarray, L1: np.ndarray, q: np.ndarray,
                  z: np.ndarray, table: np.ndarray, par: np.ndarray, costs: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
    """(R, E[V̂]) both (N, A) of the fringe level (module docstring).

    h1 (N, A, 2) helicopter after each action; m1 (N, T, 2) propagated means, L1 (N, T, 2, 2)
    Cholesky factors of the propagated covariances; q (N, T); z (S, 2) standard points;
    table (C, T) joint outcomes; par: the scalars named in :data:`PAR`; costs (A,)."""
    N, A = h1.shape[0], h1.shape[1]
    T, S, C = m1.shape[1], z.shape[0], table.shape[0]
    K = min(int(par[8]), C)
    R = np.empty((N, A))
    EV = np.empty((N, A))
    g = np.empty((T, S, 2))
    g2 = np.empty((T, S))
    gsum = np.empty((T, 2))
    gmax = np.empty(T)
    st = np.empty((T, 6))
    probs = np.empty(C)
    idx = np.empty(K, dtype=np.int64)
    w = np.empty(K)
    v_seen = np.empty(T)
    v_uns = np.empty(T)
    for n in range(N):
        for t in range(T):
            gsum[t, 0] = 0.0
            gsum[t, 1] = 0.0
            for s in range(S):
                g[t, s, 0] = L1[n, t, 0, 0] * z[s, 0] + L1[n, t, 0, 1] * z[s, 1]
                g[t, s, 1] = L1[n, t, 1, 0] * z[s, 0] + L1[n, t, 1, 1] * z[s, 1]
                g2[t, s] = g[t, s, 0] ** 2 + g[t, s, 1] ** 2
                gsum[t, 0] += g[t, s, 0]
                gsum[t, 1] += g[t, s, 1]
            gmax[t] = np.sqrt(g2[t].max())
        for a in range(A):
            h = h1[n, a]
            r = costs[a]
            for t in range(T):
                _target_stats(h, m1[n, t], g[t], g2[t], gsum[t], gmax[t], par, st[t])
                p_obs, p_int, qt = st[t, 0], st[t, 1], q[n, t]
                r += qt * (1.0 - par[5] * p_int) * par[2] + qt * p_int * par[3]
                beta = (1.0 - qt * (1.0 - p_int)) if par[6] > 0 else 1.0
                r += beta * p_obs * par[4]
                ratio = p_int / p_obs if p_obs > 0 else 0.0
                v_seen[t] = _leaf_term(h, st[t, 2], st[t, 3], qt * (1.0 - ratio), par)
                v_uns[t] = _leaf_term(h, st[t, 4], st[t, 5], qt, par)
            R[n, a] = r
            for c in range(C):
                p = 1.0
                for t in range(T):
                    p *= st[t, 0] if table[c, t] else 1.0 - st[t, 0]
                probs[c] = p
            _top_k(probs, K, par[9], idx, w)
            ev = 0.0
            for k in range(K):
                vk = 0.0
                for t in range(T):
                    vk += v_seen[t] if table[idx[k], t] else v_uns[t]
                ev += w[k] * vk
            EV[n, a] = ev
    return R, EV


def fringe_level(pb: PlanningProblem, d: int, heli: np.ndarray, m: np.ndarray, P: np.ndarray,
                 q: np.ndarray, z: np.ndarray, settings: tuple[int, float, float]
                 ) -> tuple[np.ndarray, np.ndarray]:
    """(R, E[V̂]) (N, A) of the fringe level at depth index ``d`` for N nodes (heli (N, 2),
    m (N, T, 2), P (N, T, 2, 2), q (N, T)) of a partial-information interception problem;
    ``settings`` = (max_branches, min_branch_prob, heuristic_weight) of the search."""
    spec = pb.reward
    T = m.shape[1]
    m1 = m + pb.dm[d]
    L1 = chol2(P + pb.dP[d])
    h1 = pb.move(heli)
    v = max(float(np.max(np.linalg.norm(pb.actions, axis=1))), 1e-9)
    K, min_prob, weight = settings
    named = {"r_obs2": spec.r_obs**2, "r_int2": spec.r_int**2,
             "step_penalty": spec.step_penalty, "intercept_bonus": spec.intercept_bonus,
             "track_bonus": spec.track_bonus,
             "delta": 0.0 if spec.penalise_intercept_step else 1.0,
             "track_only_after": float(spec.track_only_after_intercept),
             "negative_information": float(pb.negative_information),
             "max_branches": float(K), "min_prob": min_prob, "v": v, "weight": weight,
             "r_int": spec.r_int, "r_obs": spec.r_obs}
    par = np.array([named[k] for k in PAR])
    table = np.array(list(itertools.product([True, False], repeat=T)), dtype=np.bool_)
    return fringe_values(np.ascontiguousarray(h1), np.ascontiguousarray(m1), L1,
                         np.ascontiguousarray(q, dtype=float), np.ascontiguousarray(z), table,
                         par, np.ascontiguousarray(pb.action_costs, dtype=float))


_warm = False


def warm_up() -> None:
    """Compile (or load from numba's cache) :func:`fringe_values` now, on a one-node,
    one-target problem, so that the first timed decision does not pay for it (a cold
    compile takes seconds, during which a real-time vehicle flies on). Later calls in the
    same process return at once."""
    global _warm
    if _warm:
        return
    _warm = True
    fringe_values(np.zeros((1, 1, 2)), np.zeros((1, 1, 2)),
                  np.tile(np.eye(2), (1, 1, 1, 1)), np.ones((1, 1)), np.zeros((1, 2)),
                  np.array([[True], [False]]), np.ones(len(PAR)), np.zeros(1))
