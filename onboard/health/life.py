"""Running remaining-life distribution of thesis §4.1.2 ("Cycles-to-Death Prediction").

"Throughout a test run, we maintain a distribution over l, and after we observe a cycle of data
we shift the distribution by −1 to simulate the amount of life degradation that occurred during
the previous cycle." The thesis does not say how a new cycle's eq. 4.10 prediction is combined
with the maintained distribution. kestrel uses the discrete Bayes filter that makes the thesis's
model consistent (model / estimator separation à la progpy):

predict (shift)::

    π⁻(l) = (1 − ρ) · π(l + Δ) + ρ · u(l),  Δ = cycles elapsed since the last update,
            mass shifted below 0 accumulates at l = 0 (dead), u uniform on the grid, ρ = ``mixing``

update (evidence of the cycle's trajectory x)::

    p(x | l) ∝ p(l | x) / p(l) = Σ_j p(j | x) p(l | j) / p(l)       (Bayes' rule on eq. 4.10)
    π(l) ∝ π⁻(l) · [ (p(l | x) + ε) / (p(l) + ε) ]^κ

with p(l) the pooled training distribution (the new-behaviour row of ``life_pmf_``), ε =
``floor`` keeping the ratio finite where the training data have no support and κ =
``evidence_weight`` (1 = the plain Bayes filter; < 1 tempers the evidence because successive
cycles of one pack are not conditionally independent given l). The initial π is the smoothed
distribution of training packs' cycles-to-death (``model.initial_pmf_``) shifted to the first
observed cycle. ρ > 0 is a small process noise so that an early mistaken mode can be left.
Why not simply replace π by eq. 4.10 each cycle? That discards all earlier evidence and makes
the "shift by −1" meaningless; the filter is the reading in which both sentences hold.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from kestrel.cli import InputError
from onboard.health.dpmixture import CoolingBehaviourModel

STATE_VERSION = 1


@dataclass
class LifeEstimate:
    """Tracker output after one cycle. ``behaviour_id`` = argmax of posterior (−1 = new)."""

    cycle: int
    behaviour_id: int
    posterior: np.ndarray
    pmf: np.ndarray
    median: float
    p10: float
    prob_below_w: float
    alert: bool


def pmf_quantile(pmf: np.ndarray, q: float) -> float:
    """Smallest grid value l with P(L ≤ l) ≥ q (grid = 0, 1, 2, ...)."""
    cdf = np.cumsum(pmf)
    return float(min(int(np.searchsorted(cdf, q * cdf[-1], side="left")), len(pmf) - 1))


class RemainingLifeTracker:
    """Discrete Bayes filter over remaining cycles (module docstring) for one pack."""

    def __init__(self, model: CoolingBehaviourModel, *, threshold_w: float = 50,
                 alert_probability: float = 0.5, evidence_weight: float = 1.0,
                 mixing: float = 1e-3, floor: float = 1e-6) -> None:
        if not threshold_w > 0:
            raise ValueError("threshold_w must be > 0")
        if not 0 < alert_probability <= 1:
            raise ValueError("alert_probability must be in (0, 1]")
        if not 0 < evidence_weight <= 1:
            raise ValueError("evidence_weight must be in (0, 1]")
        if not 0 <= mixing < 1:
            raise ValueError("mixing must be in [0, 1)")
        if not floor > 0:
            raise ValueError("floor must be > 0")
        self.model = model
        self.threshold_w = float(threshold_w)
        self.alert_probability = float(alert_probability)
        self.evidence_weight = float(evidence_weight)
        self.mixing = float(mixing)
        self.floor = float(floor)
        self._pooled = np.asarray(model.life_pmf_[-1], float)
        self.pmf: np.ndarray | None = None
        self.last_cycle: int | None = None

    def settings(self) -> dict[str, float]:
        """The filter's constants (results files record them: the thesis gives none)."""
        return {"threshold_w": self.threshold_w, "alert_probability": self.alert_probability,
                "evidence_weight": self.evidence_weight, "mixing": self.mixing,
                "floor": self.floor}

    # -------------------------------------------------------------- filter steps
    def _shift(self, pmf: np.ndarray, delta: int) -> np.ndarray:
        """π(l) ← π(l + Δ); mass below 0 goes to l = 0."""
        if delta <= 0:
            return pmf
        out = np.zeros_like(pmf)
        if delta < len(pmf):
            out[:-delta] = pmf[delta:]
            out[0] += pmf[:delta].sum()
        else:
            out[0] = pmf.sum()
        return out

    def predict(self, cycle: int) -> np.ndarray:
        """Prior π⁻ for ``cycle`` (does not change the state)."""
        if self.pmf is None or self.last_cycle is None:
            prior = self._shift(np.asarray(self.model.initial_pmf_, float), int(cycle))
        else:
            prior = self._shift(self.pmf, int(cycle) - self.last_cycle)
        prior = (1 - self.mixing) * prior + self.mixing / len(prior)
        return prior / prior.sum()

    def update_posterior(self, posterior: np.ndarray, cycle: int) -> LifeEstimate:
        """Filter step given the behaviour posterior p(j | x) [M+1] of cycle ``cycle``."""
        if self.last_cycle is not None and cycle < self.last_cycle:
            raise ValueError(f"cycle {cycle} is before the last update ({self.last_cycle})")
        posterior = np.asarray(posterior, float)
        prior = self.predict(cycle)
        p_l_x = posterior @ self.model.life_pmf_  # eq. 4.10
        ratio = (p_l_x + self.floor) / (self._pooled + self.floor)
        lr = self.evidence_weight * np.log(ratio)
        pmf = prior * np.exp(lr - lr.max())
        tot = pmf.sum()
        pmf = pmf / tot if tot > 0 and np.isfinite(tot) else prior
        self.pmf = pmf
        self.last_cycle = int(cycle)
        return self._estimate(cycle, posterior, pmf)

    def update(self, t: np.ndarray, v: np.ndarray, e: np.ndarray, cycle: int) -> LifeEstimate:
        """Classify one cooling trajectory (raw units) and update the running distribution."""
        return self.update_posterior(self.model.behaviour_posterior(t, v, e), cycle)

    def _estimate(self, cycle: int, posterior: np.ndarray, pmf: np.ndarray) -> LifeEstimate:
        j = int(np.argmax(posterior))
        w = int(math.ceil(self.threshold_w))
        p_below = float(pmf[: min(w, len(pmf))].sum())  # P(l < w), l integer
        return LifeEstimate(cycle=int(cycle), behaviour_id=-1 if j == len(posterior) - 1 else j,
                            posterior=posterior, pmf=pmf, median=pmf_quantile(pmf, 0.5),
                            p10=pmf_quantile(pmf, 0.1), prob_below_w=p_below,
                            alert=p_below >= self.alert_probability)

    # -------------------------------------------------------------- persistence
    def to_state(self) -> dict[str, Any]:
        """JSON-safe state (the monitor persists it per pack)."""
        return {"version": STATE_VERSION, "last_cycle": self.last_cycle,
                "grid_size": len(self._pooled),
                "pmf": None if self.pmf is None else [float(x) for x in self.pmf],
                "threshold_w": self.threshold_w, "alert_probability": self.alert_probability,
                "evidence_weight": self.evidence_weight, "mixing": self.mixing,
                "floor": self.floor}

    @classmethod
    def from_state(cls, model: CoolingBehaviourModel, state: dict[str, Any]
                   ) -> RemainingLifeTracker:
        """Rebuild a tracker; a state that does not fit ``model`` raises InputError."""
        try:
            if state.get("version") != STATE_VERSION:
                raise InputError(f"tracker state version {state.get('version')!r} unsupported")
            tr = cls(model, threshold_w=float(state["threshold_w"]),
                     alert_probability=float(state["alert_probability"]),
                     evidence_weight=float(state["evidence_weight"]),
                     mixing=float(state["mixing"]), floor=float(state["floor"]))
            if state["pmf"] is not None:
                pmf = np.asarray(state["pmf"], float)
                if pmf.shape != tr._pooled.shape or not np.all(np.isfinite(pmf)) \
                        or np.any(pmf < 0) or abs(pmf.sum() - 1) > 1e-6:
                    raise InputError("tracker state pmf does not match the model's life grid")
                tr.pmf = pmf
                tr.last_cycle = int(state["last_cycle"])
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise InputError(f"bad tracker state: {exc}") from None
        return tr
