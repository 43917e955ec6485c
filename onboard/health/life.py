"""Running remaining-life distribution of thesis §4.1.2 ("Cycles-to-Death Prediction").

"Throughout a test run, we maintain a distribution over l, and after we observe a cycle of data
we shift the distribution by −1 to simulate the amount of life degradation that occurred during
the previous cycle." The thesis does not say how a new cycle's eq. 4.10 prediction is combined
with the maintained distribution. Treating successive cooling curves of one pack as independent
given l (multiplying eq. 4.10 likelihood ratios over hundreds of cycles) makes the distribution
far too sure of itself, because those curves are strongly correlated. :class:`RemainingLifeTracker`
therefore runs the behaviour hidden-Markov filter of :mod:`onboard.health.filters` over
(behaviour, remaining life): the behaviour persists from cycle to cycle with probability λ
(``persistence``) and is otherwise redrawn given the life stage (eq. 4.9 by Bayes' rule); the
shift by −Δ drops the mass below 0 (a pack still sending cooling curves is alive), and the
cycles already survived enter through the survival prior p(l | alive at c) ∝ p_T(c + l). See
that module for the derivation.

``DEFAULT_PERSISTENCE`` is kestrel's choice (the thesis has no time structure): one of the λ
values among which the nested cross-validation of ``onboard evaluate-nested`` chooses, the one
the monitor and ``onboard alert-check`` use (docs/results/ch4.md reports how often the nested
protocol picks each value); every tracker state and alert-check file records it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from kestrel.cli import InputError
from onboard.health.dpmixture import CoolingBehaviourModel
from onboard.health.filters import (
    DEFAULT_MIXING,
    LifeModel,
    evidence_from_posteriors,
    hmm_step,
)

STATE_VERSION = 2
DEFAULT_PERSISTENCE = 0.997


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
    """Behaviour-HMM filter over remaining cycles (module docstring) for one pack."""

    def __init__(self, model: CoolingBehaviourModel, *, threshold_w: float = 50,
                 alert_probability: float = 0.5, persistence: float = DEFAULT_PERSISTENCE,
                 mixing: float = DEFAULT_MIXING) -> None:
        if not threshold_w > 0:
            raise ValueError("threshold_w must be > 0")
        if not 0 < alert_probability <= 1:
            raise ValueError("alert_probability must be in (0, 1]")
        if not 0 <= persistence < 1:
            raise ValueError("persistence must be in [0, 1)")
        if not 0 <= mixing < 1:
            raise ValueError("mixing must be in [0, 1)")
        self.model = model
        self.threshold_w = float(threshold_w)
        self.alert_probability = float(alert_probability)
        self.persistence = float(persistence)
        self.mixing = float(mixing)
        self._lm = LifeModel.of(model)
        self._q = self._lm.behaviour_given_life()
        self.joint: np.ndarray | None = None
        self.last_cycle: int | None = None

    @property
    def pmf(self) -> np.ndarray | None:
        """p(l | cycles so far) on ``model.life_grid_`` (None before the first update)."""
        return None if self.joint is None else self.joint.sum(axis=0)

    def settings(self) -> dict[str, float]:
        """The filter's constants (results files record them: the thesis gives none)."""
        return {"threshold_w": self.threshold_w, "alert_probability": self.alert_probability,
                "persistence": self.persistence, "mixing": self.mixing}

    def update_posterior(self, posterior: np.ndarray, cycle: int) -> LifeEstimate:
        """Filter step given the behaviour posterior p(j | x) [M+1] of cycle ``cycle``."""
        if self.last_cycle is not None and cycle < self.last_cycle:
            raise ValueError(f"cycle {cycle} is before the last update ({self.last_cycle})")
        posterior = np.asarray(posterior, float)
        evidence = evidence_from_posteriors(posterior[None, :], self._lm.weights)[0]
        delta = 0 if self.last_cycle is None else int(cycle) - self.last_cycle
        self.joint = hmm_step(self._lm, self._q, self.joint, delta, int(cycle), evidence,
                              self.persistence, self.mixing)
        self.last_cycle = int(cycle)
        return self._estimate(cycle, posterior, self.joint.sum(axis=0))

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
        """JSON-safe state (the monitor persists it per pack): the joint over (j, l)."""
        return {"version": STATE_VERSION, "last_cycle": self.last_cycle,
                "grid_size": self._lm.size,
                "joint": None if self.joint is None
                else [[float(x) for x in row] for row in self.joint],
                "threshold_w": self.threshold_w, "alert_probability": self.alert_probability,
                "persistence": self.persistence, "mixing": self.mixing}

    @classmethod
    def from_state(cls, model: CoolingBehaviourModel, state: dict[str, Any]
                   ) -> RemainingLifeTracker:
        """Rebuild a tracker; a state that does not fit ``model`` raises InputError.

        A version-1 state (a pmf over l only) is read as the joint q(j | l) π(l)."""
        try:
            version = state.get("version")
            if version not in (1, STATE_VERSION):
                raise InputError(f"tracker state version {version!r} unsupported")
            tr = cls(model, threshold_w=float(state["threshold_w"]),
                     alert_probability=float(state["alert_probability"]),
                     persistence=float(state.get("persistence", DEFAULT_PERSISTENCE)),
                     mixing=float(state["mixing"]))
            stored = state["joint"] if version == STATE_VERSION else state["pmf"]
            if stored is not None:
                arr = np.asarray(stored, float)
                if version == 1 and arr.ndim == 1 and arr.shape == (tr._lm.size,):
                    arr = tr._q * arr[None, :]
                if arr.shape != tr._q.shape or not np.all(np.isfinite(arr)) \
                        or np.any(arr < 0) or abs(arr.sum() - 1) > 1e-6:
                    raise InputError("tracker state does not match the model's behaviours "
                                     "and life grid")
                tr.joint = arr
                tr.last_cycle = int(state["last_cycle"])
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise InputError(f"bad tracker state: {exc}") from None
        return tr
