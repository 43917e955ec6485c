"""The interception POMDP of one decision as a generative (black-box) model.

Sampling solvers (POUCT, POMCP: Silver & Veness 2010) need ``(s', o, r) ~ G(s, a)`` rather
than the Gaussian belief arithmetic of :mod:`ground.planner.search`. This module states the
**same** model as a :class:`~ground.planner.problem.PlanningProblem` (thesis §3.3.1), state by
state, so a solver comparison differs only in the solver:

* state: helicopter position, every target's position, which targets are intercepted, and the
  step ``d`` since the decision (the forecast increments depend on it);
* a target's transition is the motion model's forecast increment (the DPGP or Markov
  prediction cached in the problem): with :math:`L_d L_d^T = dP_d`,

  .. math:: x_{d+1} = x_d + dm_d + L_d\\,\\varepsilon,\\qquad \\varepsilon \\sim \\mathcal N(0, I)

  so a state drawn from the root belief :math:`\\mathcal N(m, P)` has marginal
  :math:`\\mathcal N(m + \\sum dm, P + \\sum dP)`, the search's propagated belief;
* the helicopter's transition is deterministic (``heli + action``, clipped to the region);
* the observation is the joint *seen* / *unseen* outcome of the camera (target within
  ``r_obs``), the outcome the forward search branches on; on *unseen* a particle belief keeps
  only states with the target outside the disc — negative information (§3.3.2) — with no
  moment matching. Full information (§3.2) is one constant observation;
* the reward is the scenario's per-step reward (``problem.reward``; the expectation of this
  sampled reward is :func:`ground.planner.search.step_reward`) plus the action's cost.

Beyond the forecast horizon the targets keep their last increment (a solver whose tree or
rollouts go deeper than ``problem.horizon`` sees extrapolated motion).
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass

import numpy as np

from ground.belief.disc import chol2
from ground.planner.problem import PlanningProblem


@dataclass(frozen=True)
class SimState:
    """One state: heli (x, y); targets ((x, y), ...); caught (bool, ...); d steps taken."""

    heli: tuple[float, float]
    targets: tuple[tuple[float, float], ...]
    caught: tuple[bool, ...]
    d: int


class InterceptionModel:
    """Generative model of one :class:`PlanningProblem` (module docstring).

    ``seed`` seeds the transition noise and the root-belief draws.
    """

    def __init__(self, problem: PlanningProblem, seed: int = 0) -> None:
        self.problem = problem
        self.rng = random.Random(seed)
        pb = problem
        self.actions = [tuple(map(float, a)) for a in pb.actions]
        self.costs = [float(c) for c in pb.action_costs]
        self.dm = pb.dm.tolist()
        self.L = chol2(pb.dP).tolist() if pb.horizon else []
        self.partial = not (pb.full_information or pb.reward.kind == "cell")
        spec = pb.reward
        self.r_obs2 = spec.r_obs**2
        self.r_int2 = spec.r_int**2

    # ---- root belief -------------------------------------------------------------------
    def sample_root(self, n: int) -> list[SimState]:
        """``n`` states from the root belief: targets ~ N(means, covs), caught where q = 0."""
        pb = self.problem
        T = len(pb.means)
        g = np.random.default_rng(self.rng.getrandbits(63))
        L = chol2(pb.covs) if T else np.zeros((0, 2, 2))
        x = pb.means[None] + np.einsum("tij,ntj->nti", L, g.standard_normal((n, T, 2)))
        heli = (float(pb.heli[0]), float(pb.heli[1]))
        caught = tuple(bool(v <= 0.0) for v in pb.q)
        return [SimState(heli, tuple(map(tuple, row)), caught, 0) for row in x.tolist()]

    # ---- one step ----------------------------------------------------------------------
    def _move(self, heli: tuple[float, float], a: int) -> tuple[float, float]:
        dx, dy = self.actions[a]
        hx, hy = heli[0] + dx, heli[1] + dy
        b = self.problem.bounds
        if b is not None:
            hx = min(max(hx, b[0]), b[2])
            hy = min(max(hy, b[1]), b[3])
        return hx, hy

    def _targets(self, s: SimState) -> tuple[tuple[float, float], ...]:
        """x + dm_d + L_d ε for every target (the last increment past the horizon)."""
        if not self.dm:
            return s.targets
        d = min(s.d, len(self.dm) - 1)
        gauss = self.rng.gauss
        out = []
        for (x, y), (mx, my), ((l00, _), (l10, l11)) in zip(s.targets, self.dm[d], self.L[d],
                                                           strict=True):
            e1, e2 = gauss(0.0, 1.0), gauss(0.0, 1.0)
            out.append((x + mx + l00 * e1, y + my + l10 * e1 + l11 * e2))
        return tuple(out)

    def step(self, s: SimState, a: int) -> tuple[SimState, tuple[bool, ...], float]:
        """(s', o, r) ~ G(s, a): move, advance the targets, reward, observe."""
        heli = self._move(s.heli, a)
        targets = self._targets(s)
        spec = self.problem.reward
        r = self.costs[a]
        if spec.kind == "cell":
            o = spec.grid_origin
            c = spec.cell_m
            cell = (math.floor((heli[0] - o[0]) / c), math.floor((heli[1] - o[1]) / c))
            r += spec.cell_bonus * sum(
                (math.floor((x - o[0]) / c), math.floor((y - o[1]) / c)) == cell
                for x, y in targets)
            return SimState(heli, targets, s.caught, s.d + 1), (), r
        seen = []
        caught = list(s.caught)
        for t, (x, y) in enumerate(targets):
            d2 = (x - heli[0]) ** 2 + (y - heli[1]) ** 2
            if not caught[t]:
                if d2 <= self.r_int2:
                    caught[t] = True
                    r += spec.intercept_bonus
                    if spec.penalise_intercept_step:
                        r += spec.step_penalty
                else:
                    r += spec.step_penalty
            in_view = d2 <= self.r_obs2
            if in_view and (caught[t] or not spec.track_only_after_intercept):
                r += spec.track_bonus
            seen.append(in_view)
        obs = tuple(seen) if self.partial else ()
        return SimState(heli, targets, tuple(caught), s.d + 1), obs, r
