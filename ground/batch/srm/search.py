"""The one optimiser behind π̂_k and behind every supremum of eq. 6.8.

The thesis fits π̂_k with "standard gradient descent with random restarts" (§6.1.2). An MFMC
estimate is piecewise constant in the policy's parameters (each stitched step is a nearest
neighbour), so its gradient is zero almost everywhere; we keep the random restarts and replace
the gradient step by a derivative-free, batched coordinate search: every round proposes
``moves`` single-coordinate steps ±h from each search's current point (all 2D of them when
``moves`` ≥ 2D, a random distinct subset otherwise), evaluates all proposals of all searches
in one batched MFMC call (:mod:`ground.batch.srm.batch_mfmc`), moves each search to its best
proposal if that improves it and halves its h otherwise (h starts at the class's cap). The
same routine takes the supremum over the class inside the Rademacher complexity (eq. 6.8)
for all K sign draws at once, as the chapter's bound requires.

The budgets (restarts, rounds, moves per round) are not in the thesis; the defaults of
:class:`SearchConfig` are ours and every experiment records them.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any, Protocol

import numpy as np

from ground.batch.srm.batch_mfmc import PolicyBatchMFMC, supports_batch
from ground.batch.srm.policies import PolicyClass
from ground.batch.srm.rademacher import normalised_loss


class ReturnEstimator(Protocol):
    """What SRM needs from an off-policy estimator: MFMC (:class:`ground.batch.mfmc.MFMC`)
    fits; ``policy`` maps states (p, d_s) to actions (p, d_a)."""

    def evaluate(self, policy: Callable[[np.ndarray], np.ndarray], start_states: np.ndarray) -> Any:
        ...


@dataclass(frozen=True)
class SearchConfig:
    """Budgets of the search (not given by the thesis; chosen here).

    ``n_restarts`` random parameter vectors per class (half at the box's vertices); then
    ``n_local`` coordinate searches from the best of them fit π̂_k, each of ``local_rounds``
    rounds of ``local_moves`` proposals; each supremum in eq. 6.8 gets ``sup_rounds`` rounds
    of ``sup_moves`` proposals from the best candidate already evaluated for its sign draw.
    """

    n_restarts: int = 32
    n_local: int = 1
    local_rounds: int = 8
    local_moves: int = 16
    sup_rounds: int = 3
    sup_moves: int = 8

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class Evaluation:
    """One return estimate of one parameter vector of one class."""

    k: int
    theta: np.ndarray
    returns: np.ndarray  # (Ñ,) per stitched episode
    loss: np.ndarray  # (Ñ,) in [0, 1]
    dispersion: float

    @property
    def value(self) -> float:
        """V_MFMC (eq. 5.7): the mean over stitched episodes."""
        return float(self.returns.mean())


class Evaluator:
    """θ of class k → :class:`Evaluation` through the estimator; keeps every evaluation.

    With an MFMC estimator in the chapter-6 setting (continuous actions, no Lipschitz
    constants) :meth:`many` evaluates a batch of θ in one pass (same numbers as one call per
    θ); any other estimator is called once per θ."""

    def __init__(self, estimator: ReturnEstimator, start_states: np.ndarray,
                 return_range: tuple[float, float]):
        self.estimator = estimator
        self.start_states = np.atleast_2d(np.asarray(start_states, dtype=float))
        self.return_range = (float(return_range[0]), float(return_range[1]))
        self.batch = PolicyBatchMFMC(estimator) if supports_batch(estimator) else None
        self.history: list[Evaluation] = []
        self.n_batches = 0

    def many(self, cls: PolicyClass, k: int, thetas: np.ndarray) -> list[Evaluation]:
        """Evaluate every row of ``thetas`` (clipped into the class's box)."""
        thetas = np.clip(np.atleast_2d(np.asarray(thetas, dtype=float)), -cls.cap, cls.cap)
        self.n_batches += 1
        if self.batch is not None:
            rets = self.batch.returns(cls, thetas, self.start_states)
            disps = np.zeros(len(thetas))
        else:
            ests = [self.estimator.evaluate(cls.policy(t), self.start_states) for t in thetas]
            rets = np.array([np.asarray(e.episode_returns, dtype=float) for e in ests])
            disps = np.array([float(e.dispersion or 0.0) for e in ests])
        evs = [Evaluation(k, t, r, normalised_loss(r, self.return_range), float(d))
               for t, r, d in zip(thetas, rets, disps, strict=True)]
        self.history.extend(evs)
        return evs

    def __call__(self, cls: PolicyClass, k: int, theta: np.ndarray) -> Evaluation:
        return self.many(cls, k, theta)[0]

    @property
    def n_calls(self) -> int:
        return len(self.history)


ScoreMany = Callable[[list[Evaluation], np.ndarray], np.ndarray]


def _proposals(x: np.ndarray, h: np.ndarray, moves: int, rng: np.random.Generator
               ) -> np.ndarray:
    """(S, J, D) single-coordinate steps ±h_s from each x_s: all 2D if moves ≥ 2D."""
    n_search, dim = x.shape
    every = np.concatenate([np.eye(dim), -np.eye(dim)])  # (2D, D)
    if moves >= 2 * dim:
        pick = np.broadcast_to(np.arange(2 * dim), (n_search, 2 * dim))
    else:
        pick = np.argsort(rng.random((n_search, 2 * dim)), axis=1)[:, :moves]
    return x[:, None, :] + h[:, None, None] * every[pick]


def coordinate_search(
    evaluate: Callable[[np.ndarray], list[Evaluation]],
    score: ScoreMany,
    starts: list[Evaluation],
    x0: np.ndarray,
    cls: PolicyClass,
    budget: tuple[int, int],
    rng: np.random.Generator,
) -> list[Evaluation]:
    """S searches at once, search s maximising ``score(evs, s_of_each_ev)`` from ``starts[s]``
    whose parameters in ``cls`` are ``x0[s]``; ``budget`` = (rounds, moves per round).
    Returns the best evaluation of each search."""
    rounds, moves = budget
    best = list(starts)
    if cls.cap <= 0 or rounds < 1 or moves < 1 or not starts:
        return best
    owner = np.arange(len(starts))
    x = np.array(x0, dtype=float).reshape(len(starts), cls.n_params)
    f = score(starts, owner)
    h = np.full(len(starts), float(cls.cap))
    for _ in range(rounds):
        cand = np.clip(_proposals(x, h, moves, rng), -cls.cap, cls.cap)
        n_move = cand.shape[1]
        evs = evaluate(cand.reshape(-1, cls.n_params))
        fc = score(evs, np.repeat(owner, n_move)).reshape(len(starts), n_move)
        j = np.argmax(fc, axis=1)
        better = fc[owner, j] > f
        for s in np.flatnonzero(better):
            best[s] = evs[s * n_move + j[s]]
            x[s], f[s] = best[s].theta, fc[s, j[s]]
        h[~better] /= 2.0
    return best


def fit_class(
    evaluator: Evaluator,
    cls: PolicyClass,
    k: int,
    score: Callable[[Evaluation], float],
    rng: np.random.Generator,
    config: SearchConfig,
    seeds: tuple[np.ndarray, ...] = (),
) -> Evaluation:
    """π̂_k = argmax over Π_k of ``score`` (eq. 6.15 with score V_MFMC − d; MR with V_MFMC):
    ``n_restarts`` draws in the box (half at its vertices, :meth:`PolicyClass.sample`) plus
    ``seeds`` (parameters already in Π_k), then coordinate search from the best."""
    thetas = [np.zeros(cls.n_params)] if cls.cap <= 0 else list(cls.sample(config.n_restarts, rng))
    thetas.extend(seeds)
    starts = evaluator.many(cls, k, np.stack(thetas))
    ranked = sorted(starts, key=score, reverse=True)
    local = ranked[: max(config.n_local, 1)]
    found = coordinate_search(
        lambda th: evaluator.many(cls, k, th),
        lambda evs, _owner: np.array([score(ev) for ev in evs]),
        local, np.stack([ev.theta for ev in local]), cls,
        (config.local_rounds, config.local_moves), rng)
    return max([ranked[0], *found], key=score)
