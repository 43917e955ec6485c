"""Compiled (numba) fringe level of the forward search, for partial information.

The last level of :class:`~ground.planner.search.ForwardSearch` needs, for every (node,
action), the immediate reward and the expected fringe heuristic of the kept observation
outcomes (:meth:`~ground.planner.search.ForwardSearch._expand_last`). At depth 4 this level
holds tens of thousands of nodes and the numpy version spends its time in (N, A, T, S)-sized
temporaries, sorting and gathering. Here it runs compiled in three passes:

1. :func:`pair_index` — the distinct (belief of target t, helicopter position) pairs of the
   level (beliefs of a far, unseen target repeat across nodes, positions across move
   sequences; on a large depth-4 level they are far fewer than the (node, action, target)
   triples);
2. :func:`pair_stats` — per pair, over the ``S`` integration points :math:`g_s = L z_s` of
   the belief,

   .. math:: \\|x_s - h\\|^2 = \\|g_s\\|^2 - 2\\,(h - m) \\cdot g_s + \\|h - m\\|^2

   (the numpy expansion, so the inside/outside test of each point is the same), the masses
   :math:`p^{obs}, p^{int}`, the seen / unseen means, and from them everything the pair
   adds to a (node, action): its two reward terms, the heuristic's terms
   (:func:`~ground.planner.search.leaf_terms`) for the seen and the unseen state and their
   expectation (:func:`_pair_values`; a belief is numbered with its P(not intercepted), so
   each pair has one);
3. :func:`combine` — per (node, action), the reward of :mod:`ground.planner.problem` and
   the expected fringe value over the ``K`` most probable joint outcomes: when at most one
   target's sighting is uncertain the two possible outcomes are both kept and the value is
   a sum of the pairs' expected terms (most (node, action)s of a large depth-4 level);
   otherwise the outcomes are ranked (ties to the lower outcome index, as the
   stable sort, :func:`_ranked_ev`).

Values agree with the numpy version up to float rounding (tested), without its
temporaries.

Compiled on first use and cached on disk (``cache=True``).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ground.belief.disc import chol2
from ground.planner.disc_level import disc_stats
from ground.planner.level_ids import NodeIds, child_ids, first_occurrence, node_ids
from ground.planner.problem import PlanningProblem, RewardSpec
from ground.planner.search_arrays import unique_rows

#: columns of the per-pair values: p_obs; the two reward terms X, Y of :func:`_pair_values`;
#: the fringe heuristic's term for the seen and for the unseen state; the pair's expected term
#: E (the certain state's term, or the seen / unseen mixture when p_obs is in (0, 1)); and a
#: 0/1 flag for "p_obs is in (0, 1)"; the expectation over both states,
#: p_obs V̂(seen) + (1 - p_obs) V̂(unseen) (the all-outcomes fringe)
NST = 8

#: positions of the scalar parameters in the ``par`` array of the kernels
PAR = ("r_obs2", "r_int2", "step_penalty", "intercept_bonus", "track_bonus", "delta",
       "track_only_after", "negative_information", "max_branches", "min_prob", "v", "weight",
       "r_int", "r_obs", "all_outcomes")


@njit(cache=True)
def _target_stats(h: tuple[float, float], m: tuple[float, float], pts: tuple,
                  gmax: float, par: np.ndarray) -> tuple:
    """Masses and seen / unseen means of one target's belief (mean ``m``) at helicopter
    position ``h``; ``pts`` = (g (S, 2), g2 (S,), gsum (2,)) its points :math:`g_s = L z_s`,
    their squared norms and their sum; ``gmax`` = the largest :math:`\\|g_s\\|` (a belief
    farther than ``r_obs + gmax`` has no point inside, which skips the loop and changes
    nothing). Scalars in and out (no array views: each would cost a reference count).

    Returns (p_obs, p_int, seen x, seen y, unseen x, unseen y)."""
    g, g2, gsum = pts
    mx, my = m
    S = g.shape[0]
    r0 = h[0] - mx
    r1 = h[1] - my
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
    in_x = mx + sx / n_in if n_in > 0 else mx
    in_y = my + sy / n_in if n_in > 0 else my
    n_out = S - n_in
    out_x, out_y = mx, my
    if par[7] > 0 and n_out > 0:
        out_x = mx + (gsum[0] - sx) / n_out
        out_y = my + (gsum[1] - sy) / n_out
    return n_in / S, n_int / S, in_x, in_y, out_x, out_y


@njit(cache=True)
def _leaf_term(hx: float, hy: float, mx: float, my: float, q: float, par: np.ndarray
               ) -> float:
    """One target's term of the fringe heuristic (:func:`ground.planner.search.leaf_terms`)
    from its two distances in steps, ((d - r_int)_+ / v, (d - r_obs)_+ / v) with
    d = ‖m − h‖."""
    dx = mx - hx
    dy = my - hy
    d = np.sqrt(dx * dx + dy * dy)
    s_int = max(d - par[12], 0.0) / par[10]
    s_obs = max(d - par[13], 0.0) / par[10]
    return -par[11] * (q * abs(par[2]) * s_int + (1.0 - q) * par[4] * s_obs)


@njit(cache=True)
def _pair_values(stats: tuple, h: tuple[float, float], qt: float, par: np.ndarray,
                 out: np.ndarray, k: int) -> None:
    """out[k] = the :data:`NST` values of one pair from its :func:`_target_stats` ``stats``,
    the helicopter position ``h`` and the target's P(not intercepted) ``qt``: the reward
    terms of :mod:`ground.planner.problem`,

    .. math:: X = q\\,(1 - \\delta\\,p^{int})\\,r_{step} + q\\,p^{int}\\,r_{int},\\qquad
              Y = \\beta\\,p^{obs}\\,r_{track},

    the heuristic's terms :math:`\\hat v(\\text{seen})` (with
    :math:`q\\,(1 - p^{int}/p^{obs})`) and :math:`\\hat v(\\text{unseen})`, and the pair's
    expected term: the certain state's term when :math:`p^{obs}` is 0 or 1, else
    :math:`(w_s \\hat v(\\text{seen}) + w_n \\hat v(\\text{unseen})) / (w_s + w_n)` with
    :math:`w_s = p^{obs}`, :math:`w_n = 1 - p^{obs}`, each set to 0 at or below ``min_prob``
    (the same expressions, in the same order, as the numpy level)."""
    p_obs, p_int, in_x, in_y, out_x, out_y = stats
    out[k, 0] = p_obs
    out[k, 1] = qt * (1.0 - par[5] * p_int) * par[2] + qt * p_int * par[3]
    beta = (1.0 - qt * (1.0 - p_int)) if par[6] > 0 else 1.0
    out[k, 2] = beta * p_obs * par[4]
    ratio = p_int / p_obs if p_obs > 0 else 0.0
    vs = _leaf_term(h[0], h[1], in_x, in_y, qt * (1.0 - ratio), par)
    vu = _leaf_term(h[0], h[1], out_x, out_y, qt, par)
    out[k, 3] = vs
    out[k, 4] = vu
    out[k, 6] = 0.0
    out[k, 7] = p_obs * vs + (1.0 - p_obs) * vu
    if p_obs >= 1.0:
        out[k, 5] = vs
    elif p_obs <= 0.0:
        out[k, 5] = vu
    else:
        ws = p_obs if p_obs > par[9] else 0.0
        wn = 1.0 - p_obs if 1.0 - p_obs > par[9] else 0.0
        out[k, 5] = (ws * vs + wn * vu) / (ws + wn)
        out[k, 6] = 1.0


@njit(cache=True)
def pair_index(bid: np.ndarray, moves: tuple[np.ndarray, np.ndarray], order: np.ndarray,
               n_pos: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Distinct (belief, position) pairs of a level, grouped by belief.

    bid (N, T) global belief id of each node's target; ``moves`` = (hnode (N,) the
    distinct position of each node, hmove (Hn, A) the position id after each action from
    each distinct position: a table small enough to stay in cache while the nodes are
    visited out of order); order (T, N) the nodes sorted by ``bid[:, t]``. Returns pidx
    (T, N, A) pair of
    each (target, node, action) — target-major and 32-bit, so that a node's row is written
    in one piece — and, per pair, its belief and position ids (Q,) — pairs of one belief are
    consecutive. A mark table over positions, reset after each belief's group, finds the
    distinct pairs in O(N A T) without a sort."""
    hnode, hmove = moves
    N, A = bid.shape[0], hmove.shape[1]
    T = bid.shape[1]
    pidx = np.empty((T, N, A), dtype=np.int32)
    pair_b = np.empty(N * A * T, dtype=np.int64)
    pair_h = np.empty(N * A * T, dtype=np.int64)
    slot = np.full(n_pos, -1, dtype=np.int64)
    touched = np.empty(n_pos, dtype=np.int64)
    Q = 0
    for t in range(T):
        i = 0
        while i < N:
            b = bid[order[t, i], t]
            n_touched = 0
            j = i
            while j < N and bid[order[t, j], t] == b:
                n = order[t, j]
                hn = hnode[n]
                for a in range(A):
                    h = hmove[hn, a]
                    if slot[h] < 0:
                        slot[h] = Q
                        pair_b[Q] = b
                        pair_h[Q] = h
                        Q += 1
                        touched[n_touched] = h
                        n_touched += 1
                    pidx[t, n, a] = slot[h]
                j += 1
            for k in range(n_touched):
                slot[touched[k]] = -1
            i = j
    return pidx, pair_b[:Q], pair_h[:Q]


@njit(cache=True)
def pair_stats(pair_b: np.ndarray, pair_h: np.ndarray, beliefs: tuple, hpos: np.ndarray,
               z: np.ndarray, par: np.ndarray) -> np.ndarray:
    """(Q, NST) values of every distinct pair (:func:`_target_stats`, then
    :func:`_pair_values`); ``beliefs`` = (means (B, 2), Cholesky factors (B, 2, 2), P(not
    intercepted) (B,)) of the level's distinct beliefs. The points :math:`g_s = L z_s` of a
    belief are computed once for its consecutive pairs."""
    bm, bL, bq = beliefs
    Q, S = pair_b.shape[0], z.shape[0]
    st = np.empty((Q, NST))
    g = np.empty((S, 2))
    g2 = np.empty(S)
    gsum = np.empty(2)
    pts = (g, g2, gsum)
    cur = -1
    gmax = 0.0
    for k in range(Q):
        b = pair_b[k]
        if b != cur:
            cur = b
            gsum[0] = 0.0
            gsum[1] = 0.0
            for s in range(S):
                g[s, 0] = bL[b, 0, 0] * z[s, 0] + bL[b, 0, 1] * z[s, 1]
                g[s, 1] = bL[b, 1, 0] * z[s, 0] + bL[b, 1, 1] * z[s, 1]
                g2[s] = g[s, 0] ** 2 + g[s, 1] ** 2
                gsum[0] += g[s, 0]
                gsum[1] += g[s, 1]
            gmax = np.sqrt(g2.max())
        h = (hpos[pair_h[k], 0], hpos[pair_h[k], 1])
        stats = _target_stats(h, (bm[b, 0], bm[b, 1]), pts, gmax, par)
        _pair_values(stats, h, bq[b], par, st, k)
    return st


@njit(cache=True, inline="always")
def _top_k(probs: np.ndarray, n: int, K: int, min_prob: float, idx: np.ndarray,
           w: np.ndarray) -> None:
    """The ``K`` largest of ``probs[:n]`` (ties to the lower index, as the stable sort of
    :func:`ground.planner.search.select_branches`), pruned at ``min_prob`` and renormalised;
    one pass, inserting into the sorted list of the K best so far."""
    nk = 0
    for c in range(n):
        pc = probs[c]
        if nk == K and not pc > probs[idx[K - 1]]:
            continue
        j = nk if nk < K else K - 1
        while j > 0 and pc > probs[idx[j - 1]]:
            idx[j] = idx[j - 1]
            j -= 1
        idx[j] = c
        if nk < K:
            nk += 1
    total = 0.0
    for k in range(K):
        pc = probs[idx[k]]
        w[k] = pc if pc > min_prob else 0.0
        total += w[k]
    for k in range(K):
        w[k] = w[k] / total if total > 0 else 0.0
    if total <= 0:
        w[0] = 1.0


@njit(cache=True, inline="always")
def _ranked_ev(js: np.ndarray, st: np.ndarray, K: int, min_prob: float, scratch: tuple
               ) -> float:
    """E[V̂] of one (node, action) — ``js`` (T,) its pairs — over its ``K`` most probable
    joint outcomes: the general case, two or more targets (``u``) whose sighting is
    uncertain.

    The joint outcome probabilities :math:`\\prod_t p_t^{s_t}(1-p_t)^{1-s_t}`
    (:func:`ground.planner.search.outcome_probs`; outcome ``c``: bit ``T-1-t`` is 1 when
    target ``t`` is unseen) are positive only for the :math:`2^{|u|}` outcomes in which
    every other target is in its certain state, where its factor is exactly 1: so only
    those are enumerated (in increasing ``c``, the products taken in target order), and
    the K best ranked (:func:`_top_k`). Outcomes of probability 0 that a K larger than
    :math:`2^{|u|}` would keep have weight 0 and change no sum."""
    probs, idx, w, unc = scratch
    T = js.shape[0]
    nu = 0
    for t in range(T):
        if st[js[t], 6] > 0:
            unc[nu] = t
            nu += 1
    L = 1 << nu
    for c in range(L):
        x = 1.0
        for i in range(nu):
            p = st[js[unc[i]], 0]
            x *= (1.0 - p) if (c >> (nu - 1 - i)) & 1 else p
        probs[c] = x
    Kc = min(K, L)
    _top_k(probs, L, Kc, min_prob, idx, w)
    ev = 0.0
    for k in range(Kc):
        c = idx[k]
        vk = 0.0
        i = 0
        for t in range(T):
            j = js[t]
            if i < nu and unc[i] == t:
                vk += st[j, 4] if (c >> (nu - 1 - i)) & 1 else st[j, 3]
                i += 1
            else:
                vk += st[j, 5]
        ev += w[k] * vk
    return ev


@njit(cache=True, inline="always")
def _outcome_value(js: np.ndarray, st: np.ndarray, us: tuple[int, int, int], nu: int,
                   c: int) -> float:
    """Σ_t V̂_t of outcome ``c`` of the ``nu`` uncertain targets ``us`` (bit ``nu-1-i`` of
    ``c`` set: ``us[i]`` unseen), the other targets in their certain state; in target
    order."""
    vk = 0.0
    i = 0
    for t in range(js.shape[0]):
        j = js[t]
        if i < nu and t == us[i]:
            vk += st[j, 4] if (c >> (nu - 1 - i)) & 1 else st[j, 3]
            i += 1
        else:
            vk += st[j, 5]
    return vk


@njit(cache=True, inline="always")
def _few_uncertain_ev(js: np.ndarray, st: np.ndarray, us: tuple[int, int, int], nu: int,
                      min_prob: float) -> float:
    """:func:`_ranked_ev` for two or three uncertain targets ``us`` and K = 3, on scalars:
    the same products in the same order, the three best kept by strict comparisons (ties to
    the lower index, as :func:`_top_k`), then the same weights and sums."""
    p0 = st[js[us[0]], 0]
    p1 = st[js[us[1]], 0]
    p2 = st[js[us[2]], 0] if nu == 3 else 1.0
    a, b, c = -1.0, -1.0, -1.0
    ia, ib, ic = 0, 0, 0
    for k in range(1 << nu):
        x = (1.0 - p0) if (k >> (nu - 1)) & 1 else p0
        x *= (1.0 - p1) if (k >> (nu - 2)) & 1 else p1
        if nu == 3:
            x *= (1.0 - p2) if k & 1 else p2
        if x > a:
            c, ic, b, ib, a, ia = b, ib, a, ia, x, k
        elif x > b:
            c, ic, b, ib = b, ib, x, k
        elif x > c:
            c, ic = x, k
    wa = a if a > min_prob else 0.0
    wb = b if b > min_prob else 0.0
    wc = c if c > min_prob else 0.0
    total = 0.0 + wa + wb + wc
    if total <= 0:
        return _outcome_value(js, st, us, nu, ia)
    ev = 0.0 + (wa / total) * _outcome_value(js, st, us, nu, ia)
    ev += (wb / total) * _outcome_value(js, st, us, nu, ib)
    ev += (wc / total) * _outcome_value(js, st, us, nu, ic)
    return ev


@njit(cache=True)
def combine(pidx: np.ndarray, st: np.ndarray, par: np.ndarray, costs: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray, float]:
    """(R, E[V̂]) both (N, A) from the pair values (module docstring), and the bound of
    the all-outcomes fringe (0 without it).

    With ``all_outcomes`` the expectation runs over every joint outcome, which is a sum of
    the pairs' two-state expectations, :math:`E[\\hat V] = \\sum_t p_t \\hat v_t(s) + (1 -
    p_t) \\hat v_t(u)` — the approximation of :func:`_all_outcomes_bound`.

    When every target but at most one (``u``) is seen with probability exactly 0 or 1, at
    most two outcomes have a positive probability and both are among the K kept
    (K >= 2**n_unc), so no ranking is needed:

    .. math:: E[\\hat V] = \\sum_{t \\ne u} E_t + E_u

    with :math:`E_t` the pairs' expected terms (:func:`_pair_values`); otherwise
    :func:`_few_uncertain_ev` or :func:`_ranked_ev`."""
    T, N, A = pidx.shape[0], pidx.shape[1], pidx.shape[2]
    C = 1 << T
    K = min(int(par[8]), C)
    if par[14] > 0:
        return _all_outcomes(pidx, st, costs, K)
    R = np.empty((N, A))
    EV = np.empty((N, A))
    scratch = (np.empty(C), np.empty(K, dtype=np.int64), np.empty(K),
               np.empty(T, dtype=np.int64))
    js = np.empty(T, dtype=np.int64)
    for n in range(N):
        for a in range(A):
            r = costs[a]
            n_unc = 0                     # targets whose seen probability is not 0 or 1
            t_unc = -1
            us = (-1, -1, -1)             # the first three of them
            ev = 0.0
            for t in range(T):
                j = pidx[t, n, a]                # scalar reads: no array views
                js[t] = j
                r += st[j, 1]
                r += st[j, 2]
                if st[j, 6] > 0:
                    us = ((t, -1, -1) if n_unc == 0 else (us[0], t, -1) if n_unc == 1
                          else (us[0], us[1], t) if n_unc == 2 else us)
                    n_unc += 1
                    t_unc = t
                else:
                    ev += st[j, 5]
            R[n, a] = r
            if n_unc <= 1 and (1 << n_unc) <= K:
                EV[n, a] = ev + st[js[t_unc], 5] if n_unc == 1 else ev
            elif n_unc <= 3 and K == 3:
                EV[n, a] = _few_uncertain_ev(js, st, us, n_unc, par[9])
            else:
                EV[n, a] = _ranked_ev(js, st, K, par[9], scratch)
    return R, EV, 0.0


@njit(cache=True)
def _all_outcomes(pidx: np.ndarray, st: np.ndarray, costs: np.ndarray, K: int
                  ) -> tuple[np.ndarray, np.ndarray, float]:
    """:func:`combine` with the expectation over all outcomes, and its bound.

    Against the K most probable outcomes renormalised (the search's branching), the
    difference of one (node, action) is :math:`(1 - W_K)\\,(E_{dropped} - E_{kept})`
    with :math:`W_K` the kept mass; outcome values differ only through the targets whose
    sighting is uncertain (``u``), so :math:`|E_{dropped} - E_{kept}| \\le \\sum_{t \\in u}
    |\\hat v_t(s) - \\hat v_t(u)|`, and the K best of the :math:`L = 2^{|u|}` positive
    outcomes hold at least K / L of the mass: the bound is
    :math:`\\max (1 - K/L)_+ \\sum_{t \\in u} |\\hat v_t(s) - \\hat v_t(u)|` over the level
    (0 when :math:`L \\le K`: nothing is dropped)."""
    T, N, A = pidx.shape[0], pidx.shape[1], pidx.shape[2]
    R = np.empty((N, A))
    EV = np.empty((N, A))
    bound = 0.0
    for n in range(N):
        for a in range(A):
            r = costs[a]
            ev = 0.0
            n_unc = 0
            spread = 0.0
            for t in range(T):
                j = pidx[t, n, a]
                r += st[j, 1]
                r += st[j, 2]
                ev += st[j, 7]
                if st[j, 6] > 0:
                    n_unc += 1
                    spread += abs(st[j, 3] - st[j, 4])
            R[n, a] = r
            EV[n, a] = ev
            L = 1 << n_unc
            if L > K:
                bound = max(bound, (1.0 - K / L) * spread)
    return R, EV, bound


def fringe_level(pb: PlanningProblem, d: int, nodes: NodeIds, z: np.ndarray,
                 settings: tuple[int, float, float, bool]
                 ) -> tuple[np.ndarray, np.ndarray, float]:
    """(R, E[V̂]) (N, A) of the fringe level at depth index ``d`` for the N ``nodes``
    (:class:`~ground.planner.level_ids.NodeIds`: positions and per-target belief ids) of a
    partial-information interception problem, and the all-outcomes bound of
    :func:`combine`; ``settings`` = (max_branches, min_branch_prob, heuristic_weight,
    all_outcomes) of the search.

    The sample-point work is done once per distinct (belief of target t, helicopter
    position) pair (:func:`pair_index`, :func:`pair_stats`), as the numpy levels do; the
    arithmetic of each pair is the same, so the values are those of one loop per (node,
    action, target). Each target's beliefs are propagated once per belief
    (:math:`m + \\Delta m_d`, :math:`P + \\Delta P_d`) and numbered by first occurrence
    among the nodes, so the pairs follow the node order (locality)."""
    heli, T = nodes.heli, nodes.bid.shape[1]
    N = len(heli)
    # positions after each move: distinct node positions x actions, then distinct results
    hf, hinv = unique_rows(heli)
    h1u = pb.move(heli[hf])                                   # (Hn, A, 2)
    A = h1u.shape[1]
    pf, pinv = unique_rows(h1u.reshape(-1, 2))
    hpos = np.ascontiguousarray(h1u.reshape(-1, 2)[pf])       # (H, 2)
    moves = (np.ascontiguousarray(hinv), np.ascontiguousarray(pinv.reshape(-1, A)))
    bid = np.empty((N, T), dtype=np.int64)
    order = np.empty((T, N), dtype=np.int64)
    bms, bPs, bqs = [], [], []
    off = 0
    for t in range(T):
        tm, tP, tq = nodes.tables[t]
        rank, used, order[t] = first_occurrence(np.ascontiguousarray(nodes.bid[:, t]), len(tq))
        bid[:, t] = rank + off
        off += len(used)
        bms.append(tm[used] + pb.dm[d, t])
        bPs.append(tP[used] + pb.dP[d, t])
        bqs.append(tq[used])
    beliefs = (np.ascontiguousarray(np.concatenate(bms)), chol2(np.concatenate(bPs)),
               np.ascontiguousarray(np.concatenate(bqs), dtype=float))
    par = _par(pb, settings)
    pidx, pair_b, pair_h = pair_index(bid, moves, order, len(hpos))
    st = pair_stats(pair_b, pair_h, beliefs, hpos, np.ascontiguousarray(z), par)
    return combine(pidx, st, par, np.ascontiguousarray(pb.action_costs, dtype=float))


def _par(pb: PlanningProblem, settings: tuple[int, float, float, bool]) -> np.ndarray:
    """The scalars of :data:`PAR` for ``pb`` and the search ``settings``."""
    spec = pb.reward
    v = max(float(np.max(np.linalg.norm(pb.actions, axis=1))), 1e-9)
    K, min_prob, weight, all_outcomes = settings
    named = {"r_obs2": spec.r_obs**2, "r_int2": spec.r_int**2,
             "step_penalty": spec.step_penalty, "intercept_bonus": spec.intercept_bonus,
             "track_bonus": spec.track_bonus,
             "delta": 0.0 if spec.penalise_intercept_step else 1.0,
             "track_only_after": float(spec.track_only_after_intercept),
             "negative_information": float(pb.negative_information),
             "max_branches": float(K), "min_prob": min_prob, "v": v, "weight": weight,
             "r_int": spec.r_int, "r_obs": spec.r_obs, "all_outcomes": float(all_outcomes)}
    return np.array([named[k] for k in PAR])


_warm = False


def warm_up() -> None:
    """Compile (or load from numba's cache) the kernels of :func:`fringe_level` and of the
    materialised levels (:mod:`.disc_level`, :mod:`.level_ids`) now, on a one-node,
    one-target problem, so that the first timed decision does not pay for it (a
    cold compile takes seconds, during which a real-time vehicle flies on). Later calls in
    the same process return at once."""
    global _warm
    if _warm:
        return
    _warm = True
    pb = PlanningProblem(heli=[0.0, 0.0], actions=[[0.0, 0.0], [1.0, 0.0]], means=[[5.0, 0.0]],
                         covs=[np.eye(2)], q=[1.0], dm=np.zeros((1, 1, 2)),
                         dP=np.zeros((1, 1, 2, 2)), reward=RewardSpec(r_obs=2.0, r_int=1.0))
    z = np.zeros((8, 2))
    nodes = node_ids(pb.heli[None], pb.means[None], pb.covs[None], pb.q[None])
    fringe_level(pb, 0, nodes, z, (2, 1e-6, 1.0, False))
    fringe_level(pb, 0, nodes, z, (2, 1e-6, 1.0, True))
    # the materialised levels' kernels (disc sums, child ids) on the same problem
    st = disc_stats(pb, z, (pb.means[None], pb.covs[None], pb.q[None]), pb.move(pb.heli[None]),
                    (True, True))
    child_ids(st, np.arange(2), np.ones((2, 1), dtype=bool))
