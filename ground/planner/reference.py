"""Brute-force reference of the forward search: plain recursive expectimax, node by node.

The same belief MDP as :class:`~ground.planner.search.ForwardSearch` (Ross et al. 2008, the
forward search of thesis §3.3.1), without its caching and vectorisation: the tests check the
search against it, and the planner benchmark uses it as the "no caching, no vectorisation"
baseline.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ground.belief.disc import split_by_disc, standard_normal_points
from ground.planner.problem import PlanningProblem
from ground.planner.search import (
    SearchParams,
    leaf_value,
    outcome_probs,
    outcome_table,
    select_branches,
    step_reward,
)


def expectimax_reference(problem: PlanningProblem, depth: int,
                         params: SearchParams | None = None, *,
                         increments: Callable[[int, int, np.ndarray, np.ndarray],
                                              tuple[np.ndarray, np.ndarray]] | None = None
                         ) -> np.ndarray:
    """Root Q-values (A,) by plain recursive expectimax over the same belief MDP.

    ``params``: the search settings (default: :class:`~ground.planner.search.SearchParams`
    with no limit on the branches, ``max_branches = 2**30``).
    ``increments(d, t, mean, cov) -> (dm, dP)`` recomputes a node's propagation (e.g. by
    calling the motion model again); by default the problem's cached increments are used.
    """
    p = params if params is not None else SearchParams(max_branches=1 << 30)
    max_branches, gamma = p.max_branches, p.gamma
    min_branch_prob = p.min_branch_prob
    z = standard_normal_points(p.n_points, p.seed)
    spec = problem.reward
    T = len(problem.means)
    full = problem.full_information or spec.kind == "cell"
    table = outcome_table(T, full)

    def value(d: int, h: np.ndarray, m: np.ndarray, P: np.ndarray, q: np.ndarray) -> float:
        if d == depth:
            return float(leaf_value(problem, h, m, q, p, covs=P, depth=depth))
        return float(np.max(qvals(d, h, m, P, q)))

    def qvals(d: int, h: np.ndarray, m: np.ndarray, P: np.ndarray, q: np.ndarray) -> np.ndarray:
        m1, P1 = m.copy(), P.copy()
        for t in range(T):
            if increments is None:
                m1[t] += problem.dm[d, t]
                P1[t] += problem.dP[d, t]
            else:
                a, b = increments(d, t, m[t], P[t])
                m1[t] += a
                P1[t] += b
        out = np.empty(len(problem.actions))
        for ai in range(len(problem.actions)):
            h1 = problem.move(h, problem.actions[ai:ai + 1])[0]
            splits = [split_by_disc(m1[t][None], P1[t][None], h1[None], spec.r_obs, z)
                      for t in range(T)] if spec.kind == "intercept" else []
            ints = [split_by_disc(m1[t][None], P1[t][None], h1[None], spec.r_int, z,
                                  need_moments=False).p_in[0]
                    for t in range(T)] if spec.kind == "intercept" else []
            p_obs = (np.array([s.p_in[0] for s in splits]) if splits else np.ones(T))
            p_int = np.array(ints) if ints else np.zeros(T)
            r = problem.action_costs[ai] + float(step_reward(spec, h1, m1, P1, q, p_obs, p_int))
            probs = outcome_probs(p_obs, table, full)
            idx, w = select_branches(probs, max_branches, min_branch_prob)
            if p.fringe_outcomes == "all" and d == depth - 1:
                idx, w = np.arange(len(probs)), probs      # every outcome at the fringe
            ev = 0.0
            for c, wc in zip(idx, w, strict=True):
                if wc <= 0:
                    continue
                if full:
                    mc, Pc, qc = m1, P1, q * (1.0 - p_int)
                else:
                    mc, Pc, qc = m1.copy(), P1.copy(), q.copy()
                    for t in range(T):
                        s = splits[t]
                        if table[c, t]:
                            mc[t], Pc[t] = s.mean_in[0], s.cov_in[0]
                            ratio = p_int[t] / p_obs[t] if p_obs[t] > 0 else 0.0
                            qc[t] = q[t] * (1.0 - ratio)
                        elif problem.negative_information:
                            mc[t], Pc[t] = s.mean_out[0], s.cov_out[0]
                ev += wc * value(d + 1, h1, mc, Pc, qc)
            out[ai] = r + gamma * ev
        return out

    return qvals(0, problem.heli, problem.means.copy(), problem.covs.copy(), problem.q.copy())
