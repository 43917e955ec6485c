"""Structural Return Maximization (thesis §6.1.2, eqs. 6.14–6.15) and the MR baseline.

SRM fits one policy per class of a structure Π_1 ⊆ Π_2 ⊆ … and keeps the class whose bound on
return (eq. 6.7) is highest:

    π̂_k = argmax_{π ∈ Π_k} V_MFMC(π; D) − d(π; D)                                        (6.15)
    k̂   = argmax_k V_MFMC(π̂_k) − d(π̂_k) − 2(B − A)√(−ln δ / 2Ñ) − Ω(G∘Π_k, D, δ)        (6.14)

The thesis prints both as argmin; maximising a lower bound on return is what SRM means (and
what eq. 2.20 does for risk), so both are argmax here. Ω_k uses the empirical Rademacher
complexity of eq. 6.8 on per-episode returns (default) or the thesis's eq. 6.9 (variant,
``complexity="eq6.9"``), each supremum searched by the optimiser that fits π̂_k
(:mod:`ground.batch.srm.search`). The losses inside eq. 6.8 are taken relative to the
all-zero-weights policy π_0 (in every class of these structures): Bartlett & Mendelson
(2002, Theorem 8) bound the risk with the complexity of φ̃∘F = {φ(y, f(x)) − φ(y, 0)}, not
of the loss class itself. Eq. 6.8 taken literally (no centring) charges even the one-policy
class (B − A)·2E|Σσ_n|/Ñ ≈ (B − A)·1.6/√Ñ, so it is not offered. The same K sign draws are
used for every class, and class k's supremum starts from everything already evaluated in
Π_1 … Π_k, so R̂ never decreases along the structure.

MR (the thesis's "maximum return" learner, Joseph et al. 2013) maximises V_MFMC over the
largest class with the same search budget and the same random restarts as SRM's largest
class.

No confidence correction is made for choosing among the classes (a union bound over k would
replace δ by δ/K); the thesis makes none either and the experiments report the coverage the
chosen policies actually reach.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ground.batch.srm.bound import BoundTerms, bound_terms, check_delta, check_return_range
from ground.batch.srm.policies import LinearPolicy, PolicyClass, PolicyStructure
from ground.batch.srm.rademacher import rademacher_eq69, sign_draws
from ground.batch.srm.search import (
    Evaluation,
    Evaluator,
    ReturnEstimator,
    SearchConfig,
    coordinate_search,
    fit_class,
)
from kestrel.cli import InputError

COMPLEXITIES = ("eq6.8", "eq6.9")


@dataclass(frozen=True)
class ClassResult:
    """One class of the structure after fitting: its π̂_k and every term of its bound."""

    k: int
    cap: float
    theta: np.ndarray
    terms: BoundTerms
    rademacher_per_draw: np.ndarray

    def as_dict(self) -> dict:
        return {"k": self.k, "cap": self.cap, "theta": self.theta.tolist(),
                **self.terms.as_dict()}


def _rngs(seed: int, n_classes: int) -> list[np.random.Generator]:
    """One generator per class (restarts and π̂_k's search), one for the sign draws (index
    ``n_classes``) and one for the suprema's searches (the last)."""
    return [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(n_classes + 2)]


class SRM:
    """Structural Return Maximization over ``structure`` (eqs. 6.14–6.15).

    ``return_range`` is [A, B] with A ≤ Σ_t ρ ≤ B (eq. 6.7); ``delta`` the confidence δ
    (0.05, not given by the thesis); ``n_sign_draws`` the K Monte Carlo draws of σ in eq. 6.8
    (20, not given by the thesis). Learned attributes
    after :meth:`fit`: ``k_`` (k̂, 0-based),
    ``theta_``, ``policy_``, ``bound_``, ``classes_`` (a :class:`ClassResult` per class) and
    ``n_evaluations_`` (MFMC estimates), ``n_batches_`` (batched calls that made them) and
    ``signs_`` (the K × Ñ sign draws).
    """

    def __init__(
        self,
        structure: PolicyStructure,
        return_range: tuple[float, float],
        *,
        delta: float = 0.05,
        n_sign_draws: int = 20,
        search: SearchConfig | None = None,
        complexity: str = "eq6.8",
        seed: int = 0,
    ):
        self.structure = structure
        self.return_range = check_return_range(return_range)
        self.delta = check_delta(delta)
        if int(n_sign_draws) < 1:
            raise InputError(f"n_sign_draws must be ≥ 1, got {n_sign_draws}")
        if complexity not in COMPLEXITIES:
            raise InputError(f"complexity must be one of {COMPLEXITIES}, got {complexity!r}")
        self.n_sign_draws = int(n_sign_draws)
        self.search = search or SearchConfig()
        self.complexity = complexity
        self.seed = int(seed)

    def fit(self, estimator: ReturnEstimator, start_states: np.ndarray) -> SRM:
        """Fit π̂_k and Ω_k for every class, then choose k̂ by the largest bound."""
        evaluator = Evaluator(estimator, start_states, self.return_range)
        rngs = _rngs(self.seed, len(self.structure))
        signs: np.ndarray | None = None
        floor: np.ndarray | None = None
        first = self.structure[0]
        self._ref = evaluator(first, 0, np.zeros(first.n_params)).loss
        fitted: list[np.ndarray] = []
        results: list[ClassResult] = []
        for k, cls in enumerate(self.structure.classes):
            seeds = tuple(cls.lift(t, self.structure[j]) for j, t in enumerate(fitted))
            best = fit_class(evaluator, cls, k, lambda ev: ev.value - ev.dispersion,
                             rngs[k], self.search, seeds)
            fitted.append(best.theta)
            n = len(best.returns)
            if signs is None:
                signs = sign_draws(self.n_sign_draws, n, rngs[len(self.structure)])
                floor = np.zeros(self.n_sign_draws)
            per_draw = self._complexity(evaluator, cls, k, signs, floor, rngs[-1])
            floor = np.maximum(floor, per_draw) if self.complexity == "eq6.8" else floor
            r_hat = float(per_draw.mean())
            terms = bound_terms(best.value, best.dispersion, r_hat, n, self.delta,
                                self.return_range)
            results.append(ClassResult(k, cls.cap, best.theta, terms, per_draw))
        self.classes_ = tuple(results)
        self.k_ = int(np.argmax([r.terms.bound for r in results]))
        self.theta_ = results[self.k_].theta
        self.policy_: LinearPolicy = self.structure[self.k_].policy(self.theta_)
        self.bound_ = results[self.k_].terms.bound
        self.n_evaluations_ = evaluator.n_calls
        self.n_batches_ = evaluator.n_batches
        self.signs_ = signs
        return self

    def _candidates(self, evaluator: Evaluator, k: int) -> list[Evaluation]:
        return [ev for ev in evaluator.history if ev.k <= k]

    def _complexity(self, evaluator, cls: PolicyClass, k: int, signs, floor,
                    rng: np.random.Generator) -> np.ndarray:
        """Per sign draw: sup over Π_k of (2/Ñ)|σ·(ℓ(π) − ℓ(π_0))| (eq. 6.8, centred) or the
        eq. 6.9 variant. Every θ evaluated so far in Π_1 … Π_k is a member of Π_k, so the
        supremum of each draw starts as the maximum over all of them; then one batched
        coordinate search per draw (all K draws in the same MFMC calls) from its best."""
        if self.complexity == "eq6.9":
            a, b = self.return_range
            cands = self._candidates(evaluator, k)
            values = np.array([(ev.value - b) / (b - a) for ev in cands])
            disp = np.array([ev.dispersion / (b - a) for ev in cands])
            value = rademacher_eq69(values, disp, signs, self.delta)
            return np.full(len(signs), value)
        n = signs.shape[1]

        def pool_scores() -> tuple[list[Evaluation], np.ndarray]:
            cands = self._candidates(evaluator, k)
            losses = np.stack([ev.loss for ev in cands]) - self._ref
            return cands, (2.0 / n) * np.abs(signs @ losses.T)  # (K, H)

        cands, scores = pool_scores()
        if cls.cap > 0 and self.search.sup_rounds > 0:
            best = np.argmax(scores, axis=1)
            starts = [cands[i] for i in best]
            x0 = np.stack([cls.lift(ev.theta, self.structure[ev.k]) for ev in starts])

            def score(evs: list[Evaluation], owner: np.ndarray) -> np.ndarray:
                losses = np.stack([ev.loss for ev in evs]) - self._ref
                return (2.0 / n) * np.abs(np.einsum("hn,hn->h", losses, signs[owner]))

            coordinate_search(lambda th: evaluator.many(cls, k, th), score, starts, x0, cls,
                              (self.search.sup_rounds, self.search.sup_moves), rng)
            cands, scores = pool_scores()
        return np.maximum(np.asarray(floor, dtype=float), scores.max(axis=1))

    def describe(self) -> dict:
        """The settings (for results JSON)."""
        return {"delta": self.delta, "n_sign_draws": self.n_sign_draws,
                "complexity": self.complexity, "centred": True,
                "return_range": list(self.return_range),
                "search": self.search.as_dict(), "seed": self.seed,
                "structure": self.structure.describe()}


class MR:
    """The maximum-return baseline: argmax V_MFMC over the largest class of ``structure``.

    Learned attributes after :meth:`fit`: ``theta_``, ``policy_``, ``value_`` (V_MFMC of the
    chosen policy) and ``n_evaluations_``.
    """

    def __init__(
        self,
        structure: PolicyStructure,
        return_range: tuple[float, float],
        *,
        search: SearchConfig | None = None,
        seed: int = 0,
    ):
        self.structure = structure
        self.return_range = check_return_range(return_range)
        self.search = search or SearchConfig()
        self.seed = int(seed)

    def fit(self, estimator: ReturnEstimator, start_states: np.ndarray) -> MR:
        evaluator = Evaluator(estimator, start_states, self.return_range)
        k = len(self.structure) - 1
        cls = self.structure[k]
        best = fit_class(evaluator, cls, k, lambda ev: ev.value,
                         _rngs(self.seed, len(self.structure))[k], self.search)
        self.theta_ = best.theta
        self.policy_: LinearPolicy = cls.policy(best.theta)
        self.value_ = best.value
        self.n_evaluations_ = evaluator.n_calls
        return self
