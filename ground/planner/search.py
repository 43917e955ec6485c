"""POMDP forward search with observation branching (Ross, Pineau, Paquet & Chaib-draa 2008).

The thesis plans with "a standard forward search [Ross et al., 2008]" (§3.3.1): an
AND-OR tree over beliefs, expanded to a depth ``D``; OR nodes choose the helicopter's action,
AND nodes average over observations, values backed up by expectimax

.. math:: V_d(b) = \\max_a \\Big[ R(b, a)
          + \\gamma \\sum_o P(o \\mid b, a)\\, V_{d-1}(\\tau(b, a, o)) \\Big],
          \\qquad V_0(b) = \\hat V(b)

with :math:`\\hat V` a heuristic value at the fringe (Ross et al. §3: online algorithms
evaluate fringe nodes with a bound or heuristic).

Beliefs and observations here (§3.3.1–3.3.2):

* a belief is, per target, a Gaussian :math:`\\mathcal N(m_t, P_t)` and :math:`q_t` =
  P(not intercepted);
* the belief moves by the motion model's predicted increments ``dm[d], dP[d]`` — computed
  once per decision and shared by every node at depth ``d`` (the propagation does not depend
  on the helicopter's action; only the observation branch conditions it). Deviation from
  re-propagating every node through the model: first order, exact for a locally uniform flow;
  it is what makes the search fast enough for 100 ms decisions;
* the observation of target ``t`` is *seen* with probability :math:`p^{obs}_t` (Gaussian mass
  within ``r_obs`` of the helicopter) or *unseen*; joint outcomes over targets are the
  products; on *seen* the belief becomes the Gaussian restricted to the disc, on *unseen* the
  Gaussian restricted to its complement (negative information), both moment-matched
  (:mod:`ground.belief.disc`);
* branching is limited to the ``max_branches`` most probable joint outcomes per AND node
  (renormalised) — Ross et al.'s observation-sampling approximation made deterministic;
  ``max_branches >= 2**T`` is exact expectimax.

:class:`ForwardSearch` is anytime: iterative deepening 1, 2, ... ``max_depth``, each deeper
level built from the previous frontier, stopping when the next level would exceed the
per-decision budget; it returns the best action of the deepest completed depth. Everything
is vectorised over the nodes of a level, and three exact reductions keep the work small
(same values as expanding every branch separately, up to float rounding):

* the sample-point work (masses and moments in the two discs) is done once per distinct
  (belief of target t, helicopter position) pair of a level and gathered to every
  (node, action) that has it — beliefs of a far-away, unseen target repeat across branches,
  and different move sequences reach the same cell;
* children that are bit-for-bit identical (position, beliefs, q) are one belief node of the
  next level — a node's value depends on its state alone (clipped moves, unchanged beliefs);
* the fringe level is not materialised: :func:`leaf_value` is a sum over targets and each
  target is either seen or unseen, so the expected fringe value of an action needs the
  heuristic only for the two states of each target (:meth:`ForwardSearch._expand_last`);
  nor is the level above it: its children stay (position, belief id per target)
  (:mod:`.level_ids`), which the compiled fringe reads directly.

:func:`ground.planner.reference.expectimax_reference` is the same recursion written node by
node (the brute-force reference for tests and the benchmark baseline).
"""

from __future__ import annotations

import collections
import itertools
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ground.belief.disc import mass_in_square, standard_normal_points
from ground.planner.disc_level import DiscStats, disc_stats, seen_q
from ground.planner.fringe_kernel import fringe_level
from ground.planner.level_ids import NodeIds, child_ids, node_ids
from ground.planner.problem import PlanningProblem, RewardSpec
from ground.planner.search_arrays import next_level_ms, unique_rows

# --------------------------------------------------------------------------------------------
# Primitives shared by the vectorised search and the reference
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SearchParams:
    """How the forward search expands and scores its tree (thesis §3.3.1).

    ``max_branches``: observation outcomes kept per action (the most probable K);
    ``gamma``: discount; ``n_points`` / ``seed``: the standard-normal sample points of the
    disc statistics; ``heuristic_weight``: weight of the leaf heuristic;
    ``min_branch_prob``: outcomes less probable than this are pruned; ``stay_steps``: steps
    of the stay policy whose value is the cell reward's fringe value (:func:`stay_terms`;
    kestrel's choice, 10: γ^10 ≈ 0.6 of the first step's weight at γ = 0.95);
    ``fringe_outcomes``: ``"kept"`` (the ``max_branches`` most probable outcomes at every
    level, the search of thesis §3.3.1) or ``"all"`` — at the fringe level only, the
    expectation over every joint outcome (a sum over targets of two-state expectations: no
    ranking). ``"all"`` is an approximation of the ``"kept"`` search (kestrel's, for deep
    searches): it moves the root Q-values by at most :attr:`SearchResult.fringe_bound`,
    computed per decision.
    """

    max_branches: int = 4
    gamma: float = 0.95
    n_points: int = 32
    heuristic_weight: float = 1.0
    min_branch_prob: float = 1e-6
    seed: int = 0
    stay_steps: int = 10
    fringe_outcomes: str = "kept"


def outcome_table(n_targets: int, full_information: bool) -> np.ndarray:
    """(C, T) bool: every joint seen/unseen outcome (C = 2**T), or one all-seen row."""
    if full_information or n_targets == 0:
        return np.ones((1, n_targets), dtype=bool)
    return np.array(list(itertools.product([True, False], repeat=n_targets)), dtype=bool)


def outcome_probs(p_obs: np.ndarray, table: np.ndarray, full_information: bool) -> np.ndarray:
    """(..., C) joint outcome probabilities :math:`\\prod_t p_t^{s_t}(1-p_t)^{1-s_t}`."""
    if full_information:
        return np.ones(p_obs.shape[:-1] + (1,))
    out = np.ones(p_obs.shape[:-1] + (table.shape[0],))
    for t in range(table.shape[1]):          # T passes over (..., C), no (..., C, T) array
        p = p_obs[..., t, None]
        out *= np.where(table[:, t], p, 1.0 - p)
    return out


def select_branches(probs: np.ndarray, max_branches: int, min_prob: float
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Keep the ``max_branches`` most probable outcomes (> ``min_prob``) per row, renormalised.

    Returns (idx (..., K) outcome indices, w (..., K) weights summing to 1; 0 = pruned).
    """
    K = min(max_branches, probs.shape[-1])
    order = np.argsort(-probs, axis=-1, kind="stable")[..., :K]
    pk = np.take_along_axis(probs, order, axis=-1)
    pk = np.where(pk > min_prob, pk, 0.0)
    s = pk.sum(axis=-1, keepdims=True)
    w = np.where(s > 0, pk / np.where(s > 0, s, 1.0), 0.0)
    # If every outcome was pruned keep the single most likely one.
    w[..., 0] = np.where(s[..., 0] > 0, w[..., 0], 1.0)
    return order, w


def step_reward(spec: RewardSpec, heli: np.ndarray, means: np.ndarray, covs: np.ndarray,
                q: np.ndarray, p_obs: np.ndarray, p_int: np.ndarray) -> np.ndarray:
    """(...,) expected reward over targets (module docstring of :mod:`.problem`).

    p_obs, p_int, q : (..., T); heli (..., 2); means (..., T, 2) (for the city cell reward).
    """
    if spec.kind == "cell":
        o = np.asarray(spec.grid_origin)
        cell = np.floor((heli - o) / spec.cell_m)
        centre = o + (cell + 0.5) * spec.cell_m
        T = means.shape[-2]
        c = np.broadcast_to(centre[..., None, :], means.shape).reshape(-1, 2)
        pc = mass_in_square(means.reshape(-1, 2), covs.reshape(-1, 2, 2), c, spec.cell_m / 2)
        return spec.cell_bonus * pc.reshape(means.shape[:-2] + (T,)).sum(axis=-1)
    delta = 0.0 if spec.penalise_intercept_step else 1.0
    r = q * (1.0 - delta * p_int) * spec.step_penalty + q * p_int * spec.intercept_bonus
    beta = (1.0 - q * (1.0 - p_int)) if spec.track_only_after_intercept else 1.0
    r = r + beta * p_obs * spec.track_bonus
    return r.sum(axis=-1)


def leaf_value(problem: PlanningProblem, heli: np.ndarray, means: np.ndarray, q: np.ndarray,
               params: SearchParams, *, covs: np.ndarray | None = None, depth: int = 0
               ) -> np.ndarray:
    """Fringe value :math:`\\hat V` of leaves at ``depth``: the sum over targets of
    :func:`leaf_terms` (heli (..., 2), means (..., T, 2), q (..., T); covs (..., T, 2, 2) is
    needed for the city's cell reward)."""
    return leaf_terms(problem, heli, means, q, params, covs=covs, depth=depth).sum(axis=-1)


def leaf_terms(problem: PlanningProblem, heli: np.ndarray, means: np.ndarray, q: np.ndarray,
               params: SearchParams, *, covs: np.ndarray | None = None, depth: int = 0
               ) -> np.ndarray:
    """(..., T) per-target terms of the fringe value :func:`leaf_value`, scaled by
    ``params.heuristic_weight`` (w).

    Interception rewards (CORRIDOR, BLOCKS): the steps still needed to reach each target,

    .. math:: \\hat v_t = -w \\Big[q_t\\,|r_{step}|\\,\\frac{(\\|m_t - h\\| - r_{int})_+}{v}
              + (1-q_t)\\,r_{track}\\,\\frac{(\\|m_t - h\\| - r_{obs})_+}{v}\\Big]

    (v = the longest move per step; ignores the targets' own motion).

    Cell reward (city): the value of *staying* in the leaf's cell for ``params.stay_steps``
    more steps (:func:`stay_terms`) — a lower bound on the optimal value under the model,
    since staying costs nothing and every reward is >= 0, that charges nothing for moves.
    (kestrel's choice; the thesis does not say how its search values the fringe. The
    earlier "steps to the target × cell bonus" charged a pursuit's missed bonuses as if
    sharing the target's cell were certain on arrival, which made pursuit look worth its
    move costs.)
    """
    spec = problem.reward
    weight = params.heuristic_weight
    if spec.kind == "cell":
        if covs is None:
            raise ValueError("the cell reward's fringe value needs the leaves' covariances")
        return weight * stay_terms(problem, heli, means, covs, depth, params)
    v = max(float(np.max(np.linalg.norm(problem.actions, axis=1))), 1e-9)
    diff = means - heli[..., None, :]
    d = np.sqrt((diff**2).sum(axis=-1))
    s_int = np.maximum(d - spec.r_int, 0.0) / v
    s_obs = np.maximum(d - spec.r_obs, 0.0) / v
    return -weight * (q * abs(spec.step_penalty) * s_int + (1.0 - q) * spec.track_bonus * s_obs)


def stay_terms(problem: PlanningProblem, heli: np.ndarray, means: np.ndarray,
               covs: np.ndarray, depth: int, params: SearchParams) -> np.ndarray:
    """(..., T) expected discounted cell reward of staying in the helicopter's cell for
    ``L = params.stay_steps`` steps after a leaf at ``depth``:

    .. math:: \\hat v_t = \\sum_{k=1}^{L} \\gamma^{k-1}\\, r_{cell}\\,
              P\\big(x_t^{(d+k)} \\in \\mathrm{cell}(h)\\big)

    with the target's belief moved on by the forecast increments ``dm[d+k-1], dP[d+k-1]``,
    the last one repeated beyond the forecast horizon (as
    :class:`~ground.planner.generative.InterceptionModel` does); staying costs 0
    (§3.2.3)."""
    spec = problem.reward
    o = np.asarray(spec.grid_origin)
    centre = o + (np.floor((heli - o) / spec.cell_m) + 0.5) * spec.cell_m        # (..., 2)
    c = np.broadcast_to(centre[..., None, :], means.shape).reshape(-1, 2)
    P = np.broadcast_to(covs, means.shape + (2,)).reshape(-1, 4)
    # leaves repeat (cell, belief) pairs (full information: one belief per depth), so the
    # sum is computed once per distinct pair and gathered
    first, inv = unique_rows(np.concatenate([c, means.reshape(-1, 2), P], axis=1))
    c, m, P = c[first], means.reshape(-1, 2)[first].copy(), P[first].reshape(-1, 2, 2).copy()
    out = np.zeros(len(first))
    H = problem.horizon
    t_of = (np.arange(means.size // 2) % means.shape[-2])[first]             # target index
    for k in range(params.stay_steps):
        j = min(depth + k, H - 1)
        m += problem.dm[j][t_of]
        P += problem.dP[j][t_of]
        out += params.gamma**k * spec.cell_bonus * mass_in_square(m, P, c, spec.cell_m / 2)
    return out[inv].reshape(means.shape[:-1])


# --------------------------------------------------------------------------------------------
# Vectorised anytime search
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SearchResult:
    """Outcome of one decision.

    action : index into ``problem.actions``; q_values : (A,) root action values at ``depth``;
    depth : deepest completed depth; nodes : belief nodes expanded; fringe_bound : with
    ``SearchParams(fringe_outcomes="all")``, the most the root Q-values can differ from the
    ``"kept"`` search's, up to float rounding (:math:`\\gamma^D` times the fringe level's bound,
    :func:`~ground.planner.fringe_kernel.combine`: expectimax backups do not increase a
    uniform error); 0 otherwise.
    """

    action: int
    value: float
    q_values: np.ndarray
    depth: int
    nodes: int
    fringe_bound: float = 0.0


@dataclass
class _Level:
    R: np.ndarray        # (N, A) expected immediate reward of each action
    parent: np.ndarray   # (M,) action-node index (into N*A) of each child branch
    w: np.ndarray        # (M,) branch probability of each child
    inv: np.ndarray      # (M,) index of each child's (deduplicated) belief node one level down
    n: int               # N belief nodes at this level


class ForwardSearch:
    """Anytime, vectorised POMDP forward search (module docstring).

    Parameters
    ----------
    max_depth : deepest lookahead (steps); needs ``problem.horizon >= max_depth``.
    budget_ms : per-decision wall-time budget (``None`` = always search to ``max_depth``).
    params : :class:`SearchParams` (default ``SearchParams()``): ``max_branches`` joint
        observation outcomes kept per AND node (``>= 2**T`` = exact); ``gamma`` discount;
        ``n_points`` integration points per Gaussian (disc masses/moments);
        ``heuristic_weight`` scale of the fringe value :func:`leaf_value` (0 = none);
        ``min_branch_prob`` outcomes less likely than this are pruned; ``seed`` seeds the
        integration points (deterministic search).
    clock : time source for the budget (injectable for tests).
    """

    #: partial-information fringe levels run compiled (:mod:`.fringe_kernel`); False = the
    #: numpy version (same values up to float rounding; kept as the tests' reference)
    compiled_fringe: bool = True

    def __init__(self, max_depth: int = 3, budget_ms: float | None = 80.0,
                 params: SearchParams | None = None,
                 clock: Callable[[], float] = time.perf_counter) -> None:
        p = params if params is not None else SearchParams()
        if max_depth < 1:
            raise ValueError(f"max_depth must be >= 1, got {max_depth}")
        if p.max_branches < 1:
            raise ValueError(f"max_branches must be >= 1, got {p.max_branches}")
        if budget_ms is not None and budget_ms <= 0:
            raise ValueError("budget_ms must be positive")
        if not 0 < p.gamma <= 1:
            raise ValueError("gamma must be in (0, 1]")
        if p.fringe_outcomes not in ("kept", "all"):
            raise ValueError(f"fringe_outcomes must be 'kept' or 'all', got {p.fringe_outcomes!r}")
        self.max_depth = max_depth
        self.budget_ms = budget_ms
        self.params = p
        self.clock = clock
        self.z_ = standard_normal_points(p.n_points, p.seed)
        #: (nodes, ms) of the last 20 levels searched, over decisions (the cost model's data)
        self.level_costs_: collections.deque = collections.deque(maxlen=20)

    # ---- one level of expansion --------------------------------------------------------
    def _branch(self, pb: PlanningProblem, d: int, heli: np.ndarray, m: np.ndarray,
                P: np.ndarray, q: np.ndarray, need_cov: bool) -> dict:
        """Propagate the N nodes' beliefs one step, reward every action, select branches.

        Returns a dict: m1 (N,T,2), P1 (N,T,2,2), h1 (N,A,2), q (N,T), st (disc statistics
        or None), p_obs / p_int (N,A,T), R (N,A), idx / w (N,A,K) kept outcomes and weights,
        table (C,T), full.
        """
        spec = pb.reward
        N, T = m.shape[0], m.shape[1]
        A = len(pb.actions)
        m1 = m + pb.dm[d]
        P1 = P + pb.dP[d]
        h1 = pb.move(heli)                                        # (N, A, 2)
        mb = np.broadcast_to(m1[:, None], (N, A, T, 2))
        Pb = np.broadcast_to(P1[:, None], (N, A, T, 2, 2))
        qb = np.broadcast_to(q[:, None], (N, A, T))
        full = pb.full_information or spec.kind == "cell"
        st: DiscStats | None = None
        if spec.kind == "intercept":
            st = disc_stats(pb, self.z_, (m1, P1, q), h1, (not full, need_cov))
            p_obs, p_int = st.p_obs, st.p_int
        else:
            p_obs = np.ones((N, A, T))
            p_int = np.zeros((N, A, T))
        R = pb.action_costs[None, :] + step_reward(spec, h1, mb, Pb, qb, p_obs, p_int)
        table = outcome_table(T, full)
        probs = outcome_probs(p_obs, table, full)                 # (N, A, C)
        idx, w = select_branches(probs, self.params.max_branches, self.params.min_branch_prob)
        return {"m1": m1, "P1": P1, "h1": h1, "q": q, "st": st, "p_obs": p_obs,
                "p_int": p_int, "R": R, "idx": idx, "w": w, "table": table, "full": full}

    def _expand(self, pb: PlanningProblem, d: int, nodes: tuple, as_ids: bool):
        """Expand N nodes (heli, m, P, q) into their distinct (action, kept outcome)
        children: (R (N, A), parent (M,), w (M,), inv (M,) the distinct child of each
        child, the distinct children) — as arrays (heli, m, P, q), or with ``as_ids`` and
        partial information as :class:`~.level_ids.NodeIds` (not materialised: the
        compiled fringe reads the ids).

        Identical children (same position, beliefs, q) are one belief node: expanding them
        once is exact, a node's value being a function of its state."""
        R, parent, w, children = self._children(pb, d, nodes, as_ids)
        if isinstance(children, tuple) and len(children) == 2:
            inv, ids = children
            return R, parent, w, inv, ids
        hc, mc, Pc, qc = children
        T = mc.shape[1]
        first, inv = unique_rows(np.concatenate(
            [hc, mc.reshape(-1, 2 * T), qc, Pc.reshape(-1, 4 * T)], axis=1))
        return R, parent, w, inv, (hc[first], mc[first], Pc[first], qc[first])

    def _children(self, pb: PlanningProblem, d: int, nodes: tuple, as_ids: bool):
        """(R, parent, w, children) of :meth:`_expand`, the children not yet deduplicated
        (or, with ``as_ids`` and partial information, (inv, NodeIds) already)."""
        heli, m, P, q = nodes
        N, T = m.shape[0], m.shape[1]
        A = len(pb.actions)
        if T == 0:
            h1 = pb.move(heli)
            R = np.broadcast_to(pb.action_costs, (N, A)).copy()
            children = (h1.reshape(-1, 2), np.zeros((N * A, 0, 2)), np.zeros((N * A, 0, 2, 2)),
                        np.zeros((N * A, 0)))
            return R, np.arange(N * A), np.ones(N * A), children
        b = self._branch(pb, d, heli, m, P, q, True)
        m1, P1, h1, st, w, idx = b["m1"], b["P1"], b["h1"], b["st"], b["w"], b["idx"]
        K = idx.shape[-1]
        keep = (w > 0).reshape(-1)
        parent = np.repeat(np.arange(N * A), K)[keep]
        wk = w.reshape(-1)[keep]
        seen = b["table"][idx.reshape(-1)[keep]]                   # (M, T)
        if as_ids and not b["full"]:
            return b["R"], parent, wk, child_ids(st, parent, seen)
        node = parent // A                                         # (M,) belief node
        flat = (N * A, T)
        if b["full"]:
            mc = m1[node]
            Pc = P1[node]
            qc = (q[:, None] * (1.0 - b["p_int"])).reshape(flat)[parent]
        else:
            assert st is not None
            M = len(parent)
            mc = np.empty((M, T, 2))
            Pc = np.empty((M, T, 2, 2))
            pr = st.pair.reshape(flat)[parent]                    # (M, T) pair per target
            for t in range(T):
                s_t, k_t = seen[:, t], pr[:, t]
                mo = st.m_out[t][k_t] if st.m_out[t] is not None else m1[node, t]
                mc[:, t] = np.where(s_t[:, None], st.m_in[t][k_t], mo)
                Co = st.C_out[t][k_t] if st.C_out[t] is not None else P1[node, t]
                Pc[:, t] = np.where(s_t[:, None, None], st.C_in[t][k_t], Co)
            q_seen = seen_q(b["q"][:, None], b["p_obs"], b["p_int"]).reshape(flat)[parent]
            qc = np.where(seen, q_seen, q[node])
        hc = h1.reshape(N * A, 2)[parent]
        return b["R"], parent, wk, (hc, mc, Pc, qc)

    def _expand_last(self, pb: PlanningProblem, d: int, nodes: tuple | NodeIds
                     ) -> tuple[np.ndarray, np.ndarray, float]:
        """The fringe level without materialising its children: (R, E[V̂]) both (N, A),
        for N ``nodes`` given as arrays (heli, m, P, q) or as :class:`~.level_ids.NodeIds`,
        and the bound of the all-outcomes expectation (``fringe_outcomes="all"``; 0
        otherwise).

        The heuristic :func:`leaf_value` is a sum of per-target terms and a child's target
        ``t`` is in one of two states (seen / unseen), so

        .. math:: E[\\hat V] = \\sum_k w_k \\sum_t \\hat v_t(s_{kt})

        needs :math:`\\hat v_t` only for the two states of each (node, action, target).
        """
        if isinstance(nodes, NodeIds) and not self.compiled_fringe:
            nodes = nodes.arrays()
        if isinstance(nodes, NodeIds):
            N, T = nodes.bid.shape
        else:
            heli, m, P, q = nodes
            N, T = m.shape[0], m.shape[1]
        A = len(pb.actions)
        all_outcomes = self.params.fringe_outcomes == "all"
        if T == 0:
            return np.broadcast_to(pb.action_costs, (N, A)).copy(), np.zeros((N, A)), 0.0
        if self.compiled_fringe and not (pb.full_information or pb.reward.kind == "cell"):
            ids = nodes if isinstance(nodes, NodeIds) else node_ids(*nodes)
            return fringe_level(pb, d, ids, self.z_, (
                self.params.max_branches, self.params.min_branch_prob,
                self.params.heuristic_weight, all_outcomes))
        b = self._branch(pb, d, heli, m, P, q, need_cov=False)
        m1, h1, st, w, idx = b["m1"], b["h1"], b["st"], b["w"], b["idx"]
        if b["full"]:
            v = leaf_terms(pb, h1, np.broadcast_to(m1[:, None], (N, A, T, 2)),
                           q[:, None] * (1.0 - b["p_int"]), self.params,
                           covs=b["P1"][:, None], depth=d + 1).sum(axis=-1)
            return b["R"], w.sum(axis=-1) * v, 0.0
        assert st is not None
        m_seen = np.empty((N, A, T, 2))
        m_uns = np.empty((N, A, T, 2))
        for t in range(T):
            k_t = st.pair[:, :, t]
            m_seen[:, :, t] = st.m_in[t][k_t]
            m_uns[:, :, t] = st.m_out[t][k_t] if st.m_out[t] is not None else m1[:, None, t]
        q_seen = seen_q(b["q"][:, None], b["p_obs"], b["p_int"])
        v_seen = leaf_terms(pb, h1, m_seen, q_seen, self.params)            # (N, A, T)
        v_uns = leaf_terms(pb, h1, m_uns, np.broadcast_to(q[:, None], (N, A, T)), self.params)
        if all_outcomes:
            p = b["p_obs"]
            unc = (p > 0) & (p < 1)
            L = 2.0 ** unc.sum(axis=-1)
            K = min(self.params.max_branches, 2**T)
            spread = np.where(unc, np.abs(v_seen - v_uns), 0.0).sum(axis=-1)
            bound = float(np.max(np.where(L > K, (1.0 - K / L) * spread, 0.0)))
            return b["R"], (p * v_seen + (1.0 - p) * v_uns).sum(axis=-1), bound
        seen = b["table"][idx]                                               # (N, A, K, T)
        vk = np.where(seen, v_seen[:, :, None], v_uns[:, :, None]).sum(axis=-1)
        return b["R"], (w * vk).sum(axis=-1), 0.0

    def _backup(self, levels: list[_Level], v_leaf: np.ndarray | None, A: int,
                last: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
        """Expectimax backup from the fringe; returns root Q-values (A,).

        ``v_leaf`` : values of the deepest level's (deduplicated) children, or ``last`` =
        (R, E[V̂]) of a fringe level expanded by :meth:`_expand_last`."""
        if last is not None:
            Q = last[0] + self.params.gamma * last[1]
            v, q_root = Q.max(axis=1), Q
        else:
            v = v_leaf
        for lev in reversed(levels):
            ev = np.bincount(lev.parent, weights=lev.w * v[lev.inv], minlength=lev.n * A)
            Q = lev.R + self.params.gamma * ev.reshape(lev.n, A)
            v = Q.max(axis=1)
            q_root = Q
        return q_root[0]

    def _record(self, costs: list, cost: tuple[int, float]) -> None:
        """Keep a level's (nodes, ms) for this decision and for the next ones
        (:func:`~.search_arrays.next_level_ms`)."""
        costs.append(cost)
        self.level_costs_.append(cost)

    def plan(self, problem: PlanningProblem) -> SearchResult:
        """Choose an action for ``problem`` (anytime within ``budget_ms``)."""
        t0 = self.clock()
        D = min(self.max_depth, problem.horizon)
        if D < 1:
            raise ValueError("problem has no predicted steps (horizon 0)")
        A = len(problem.actions)
        cur: tuple | NodeIds = (problem.heli[None], problem.means[None], problem.covs[None],
                                problem.q[None])
        n_cur = 1
        levels: list[_Level] = []
        best: SearchResult | None = None
        nodes = 0
        costs: list[tuple[int, float]] = []     # (nodes expanded, ms) of each level
        for d in range(D):
            now = self.clock()
            if best is not None and self.budget_ms is not None:
                pred = next_level_ms(costs, n_cur, list(self.level_costs_))
                if (now - t0) * 1e3 + pred > self.budget_ms:
                    break
            ts = self.clock()
            if d == D - 1:
                # the fringe: children are leaves, only their expected value is needed
                R, ev, bound = self._expand_last(problem, d, cur)
                nodes += n_cur
                qv = self._backup(levels, None, A, last=(R, ev))
                bound *= self.params.gamma ** (d + 1)
            else:
                # the fringe's nodes stay ids when the compiled fringe will read them
                R, parent, w, inv, cur = self._expand(
                    problem, d, cur, as_ids=self.compiled_fringe and d == D - 2)
                nodes += n_cur
                levels.append(_Level(R, parent, w, inv, n_cur))
                n_cur = len(cur.heli) if isinstance(cur, NodeIds) else len(cur[0])
                if self.budget_ms is None:      # no early stop: only depth D's answer is used
                    self._record(costs, (levels[-1].n, (self.clock() - ts) * 1e3))
                    continue
                hc, mc, Pc, qc = cur.arrays() if isinstance(cur, NodeIds) else cur
                v_leaf = leaf_value(problem, hc, mc, qc, self.params, covs=Pc, depth=d + 1)
                qv = self._backup(levels, v_leaf, A)
            self._record(costs, (n_cur if d == D - 1 else levels[-1].n,
                                 (self.clock() - ts) * 1e3))
            a = int(np.argmax(qv))
            best = SearchResult(a, float(qv[a]), qv, d + 1, nodes,
                                bound if d == D - 1 else 0.0)
        assert best is not None
        return SearchResult(best.action, best.value, best.q_values, best.depth, nodes,
                            best.fringe_bound)
