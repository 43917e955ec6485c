"""Reward Based Model Search (thesis Alg. 5, §5.1.2, §5.2.1).

RBMS treats the parameters θ of a (possibly misspecified) dynamics model class as an indirect
policy parameterisation: the policy π^θ is planned in the model θ, scored from the batch data by
MFMC, and θ is moved to where the score is highest. The search of Alg. 5 is a coordinate
(compass) search with a halving step: for each dimension d in turn, plan and score θ ± δ_d e_d;
step to the better neighbour while it beats V̂(θ), otherwise go on to the next dimension; after
all dimensions halve δ, until δ ≤ δ_min. It restarts from θ_ML and from random draws and keeps
the best restart (§5.1.2, §5.2.1).

Choices where the thesis gives no value (also in :class:`RBMSConfig` and every results JSON):

* per-dimension steps: δ_init,d = ``step_fraction`` · scale_d with scale_d = |θ_ML,d| (the
  parameters differ by orders of magnitude, e.g. θ1 ≈ 0.0025 and θ2 ≈ 3 in mountain car),
  but at least ``min_scale_fraction`` (default 0.1) of the search box's width in d: an ML fit
  that runs to a bound (the hydro stand-in's m_p ≈ 0.007) would otherwise leave a step too
  small to ever leave it;
  default ``step_fraction`` = 0.25 and ``halvings`` = 6 step sizes δ_init, δ_init/2, …,
  δ_init/2⁵ (so δ_min = δ_init / 2⁶);
* random restarts are drawn uniformly in ``[low, high]``, the search box all steps are
  clipped into; default 4 random restarts besides θ_ML;
* the acceptance rule of §5.2.1 (step only if V̂(θ') ≥ V̂(θ) + d) is optional: ``margin`` is
  either a fixed d, or ``"dispersion"`` for d(π; D) of eq. 5.8 (needs Lipschitz constants in
  the MFMC config); the default (``None``) is Alg. 5 as printed (any improvement).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ground.batch.mfmc import MFMC, BatchPolicy, MFMCEstimate
from kestrel.cli import InputError

Planner = Callable[[np.ndarray], BatchPolicy]


@dataclass(frozen=True)
class RBMSConfig:
    """Search settings (see the module docstring for which are ours)."""

    low: tuple[float, ...]
    high: tuple[float, ...]
    step_fraction: float = 0.25
    halvings: int = 6
    n_random_restarts: int = 4
    margin: float | str | None = None
    scale: tuple[float, ...] | None = None
    min_scale_fraction: float = 0.1
    max_steps_per_dimension: int = 50
    seed: int = 0


@dataclass
class _Scored:
    policy: BatchPolicy
    estimate: MFMCEstimate


@dataclass
class RBMS:
    """Alg. 5 over a planner θ ↦ π^θ, scored by an :class:`MFMC` evaluator.

    ``fit(theta_ml)`` runs the search; learned attributes: ``theta_``, ``policy_``,
    ``estimate_`` (MFMC of the chosen policy), ``trace_`` (one dict per scored θ, in order),
    ``restarts_`` (start, end θ and V̂ of each restart) and ``n_plans_`` (distinct θ planned).
    Policies and scores are cached by θ, so revisiting a θ costs nothing.
    """

    planner: Planner
    mfmc: MFMC
    start_states: np.ndarray
    config: RBMSConfig
    _cache: dict = field(default_factory=dict, init=False, repr=False)

    def _key(self, theta: np.ndarray) -> tuple:
        return tuple(np.round(np.asarray(theta, dtype=float), 12).tolist())

    def score(self, theta: np.ndarray) -> _Scored:
        """Plan π^θ and estimate its return by MFMC (cached by θ)."""
        key = self._key(theta)
        if key not in self._cache:
            policy = self.planner(np.asarray(theta, dtype=float))
            self._cache[key] = _Scored(policy, self.mfmc.evaluate(policy, self.start_states))
        return self._cache[key]

    def _margin(self, candidate: MFMCEstimate) -> float:
        m = self.config.margin
        if m is None:
            return 0.0
        if m == "dispersion":
            if candidate.dispersion is None:
                raise InputError("rbms: margin='dispersion' needs Lipschitz constants in MFMC")
            return candidate.dispersion
        return float(m)

    def _search(self, theta: np.ndarray, steps: np.ndarray, restart: int) -> np.ndarray:
        low, high = np.asarray(self.config.low), np.asarray(self.config.high)
        delta = steps.copy()
        for _ in range(self.config.halvings):
            for d in range(theta.size):
                for _ in range(self.config.max_steps_per_dimension):
                    here = self.score(theta).estimate.value
                    moves = []
                    for sign in (1.0, -1.0):
                        cand = theta.copy()
                        cand[d] = np.clip(cand[d] + sign * delta[d], low[d], high[d])
                        est = self.score(cand).estimate
                        self.trace_.append({"restart": restart, "theta": cand.tolist(),
                                            "value": est.value, "delta": float(delta[d]),
                                            "dimension": d})
                        moves.append((est.value, cand, est))
                    best_value, best, best_est = max(moves, key=lambda m: m[0])
                    # Alg. 5 line 7: stop on this dimension unless a neighbour beats V̂(θ)
                    if best_value <= here + self._margin(best_est):
                        break
                    theta = best
            delta = delta / 2.0
        return theta

    def fit(self, theta_ml: np.ndarray) -> RBMS:
        cfg = self.config
        theta_ml = np.asarray(theta_ml, dtype=float)
        low, high = np.asarray(cfg.low, dtype=float), np.asarray(cfg.high, dtype=float)
        if not (low.shape == high.shape == theta_ml.shape) or np.any(high <= low):
            raise InputError("rbms: low, high and θ_ML must have one entry per parameter, "
                             "high > low")
        if cfg.scale is None:
            scale = np.maximum(np.abs(theta_ml), cfg.min_scale_fraction * (high - low))
        else:
            scale = np.asarray(cfg.scale, dtype=float)
        scale = np.where(scale > 0, scale, (high - low) / 4)
        steps = cfg.step_fraction * scale
        rng = np.random.default_rng(cfg.seed)
        starts = [np.clip(theta_ml, low, high)]
        starts += [rng.uniform(low, high) for _ in range(cfg.n_random_restarts)]
        self.trace_: list[dict] = []
        self.restarts_: list[dict] = []
        for r, start in enumerate(starts):
            end = self._search(start.copy(), steps, r)
            self.restarts_.append({"start": start.tolist(), "theta": end.tolist(),
                                   "value": self.score(end).estimate.value})
        best = max(self.restarts_, key=lambda r: r["value"])
        self.theta_ = np.asarray(best["theta"])
        scored = self.score(self.theta_)
        self.policy_, self.estimate_ = scored.policy, scored.estimate
        self.n_plans_ = len(self._cache)
        return self
