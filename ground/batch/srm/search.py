"""The one optimiser behind π̂_k and behind every supremum of eq. 6.8.

The thesis fits π̂_k with "standard gradient descent with random restarts" (§6.1.2). An MFMC
estimate is piecewise constant in the policy's parameters (each stitched step is a nearest
neighbour), so its gradient is zero almost everywhere; we keep the random restarts and replace
the gradient step by a derivative-free local search (``scipy.optimize.minimize``, Powell's
method with bounds by default), stopped after a fixed number of return estimates. The same
routine — restarts, then local search from the best candidates — takes the supremum over the
class inside the Rademacher complexity (eq. 6.8), as the chapter's bound requires.

The budgets (restarts, local searches, estimates per search) are not in the thesis; the
defaults of :class:`SearchConfig` are ours and every experiment records them.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any, Protocol

import numpy as np
from scipy.optimize import minimize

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

    ``n_restarts`` random parameter vectors per class; ``n_local`` local searches from the best
    of them when fitting π̂_k, each stopped after ``local_maxfev`` return estimates; each
    supremum in eq. 6.8 gets one local search of ``sup_maxfev`` estimates from the best
    candidate already evaluated. ``method`` is any bounded ``scipy.optimize.minimize`` method.
    """

    n_restarts: int = 32
    n_local: int = 2
    local_maxfev: int = 80
    sup_maxfev: int = 30
    method: str = "Powell"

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
    """θ of class k → :class:`Evaluation` through the estimator; keeps every evaluation."""

    def __init__(self, estimator: ReturnEstimator, start_states: np.ndarray,
                 return_range: tuple[float, float]):
        self.estimator = estimator
        self.start_states = np.atleast_2d(np.asarray(start_states, dtype=float))
        self.return_range = (float(return_range[0]), float(return_range[1]))
        self.history: list[Evaluation] = []

    def __call__(self, cls: PolicyClass, k: int, theta: np.ndarray) -> Evaluation:
        theta = np.clip(np.asarray(theta, dtype=float), -cls.cap, cls.cap)
        est = self.estimator.evaluate(cls.policy(theta), self.start_states)
        returns = np.asarray(est.episode_returns, dtype=float)
        ev = Evaluation(k, theta, returns, normalised_loss(returns, self.return_range),
                        float(est.dispersion or 0.0))
        self.history.append(ev)
        return ev

    @property
    def n_calls(self) -> int:
        return len(self.history)


class _Budget(Exception):
    """Raised inside the objective when the estimate budget is spent."""


def local_search(
    fun: Callable[[np.ndarray], float], x0: np.ndarray, cap: float, maxfev: int, method: str
) -> tuple[np.ndarray, float]:
    """Maximise ``fun`` over the box [−cap, cap]^D from ``x0`` with at most ``maxfev`` calls;
    returns the best point seen and its value (never worse than ``x0``)."""
    best = {"x": np.asarray(x0, dtype=float), "f": -np.inf}
    calls = [0]

    def neg(x: np.ndarray) -> float:
        if calls[0] >= maxfev:
            raise _Budget
        calls[0] += 1
        f = fun(np.clip(x, -cap, cap))
        if f > best["f"]:
            best["x"], best["f"] = np.clip(np.array(x, dtype=float), -cap, cap), f
        return -f

    if cap <= 0 or maxfev < 1:
        return best["x"], fun(best["x"])
    bounds = [(-cap, cap)] * len(best["x"])
    options: dict[str, float] = {"maxfev": maxfev}
    if method == "Powell":
        options.update(xtol=1e-3 * cap, ftol=1e-9)
    try:
        minimize(neg, np.clip(best["x"], -cap, cap), method=method, bounds=bounds,
                 options=options)
    except _Budget:
        pass
    return best["x"], best["f"]


def best_local(
    evaluate: Callable[[np.ndarray], Evaluation],
    score: Callable[[Evaluation], float],
    starts: list[Evaluation],
    cls: PolicyClass,
    config: SearchConfig,
) -> Evaluation:
    """Local searches (``config.n_local`` of ``config.local_maxfev`` estimates) from the best
    ``starts`` by ``score``; returns the best evaluation found."""
    ranked = sorted(starts, key=score, reverse=True)
    best = ranked[0]
    if cls.cap <= 0:
        return best
    for start in ranked[: config.n_local]:
        seen: dict[str, Evaluation] = {}

        def f(x: np.ndarray, seen: dict[str, Evaluation] = seen) -> float:
            ev = evaluate(x)
            s = score(ev)
            if "best" not in seen or s > score(seen["best"]):
                seen["best"] = ev
            return s

        local_search(f, start.theta, cls.cap, config.local_maxfev, config.method)
        if "best" in seen and score(seen["best"]) > score(best):
            best = seen["best"]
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
    ``seeds`` (parameters already in Π_k), then local search from the best."""
    thetas = [np.zeros(cls.n_params)] if cls.cap <= 0 else list(cls.sample(config.n_restarts, rng))
    thetas.extend(seeds)
    starts = [evaluator(cls, k, t) for t in thetas]
    return best_local(lambda x: evaluator(cls, k, x), score, starts, cls, config)
