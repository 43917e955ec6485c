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
cycles already survived enter twice: through the survival prior p(l | alive at c) ∝ p_T(c + l)
and through the life-stage table q(j | l, c) of :mod:`onboard.health.stages` (eq. 4.9 over the
behaviour's members of about the pack's age; models saved without training ages use the
age-free q(j | l)). See those modules for the derivation.

The state the monitor journals is the filter's sufficient statistic, the joint a_t(j, l),
stored on its support only: the behaviours and the life range holding mass above
``STATE_PRUNE`` (relative to the largest entry), as zlib-compressed float32 in base64.

``DEFAULT_PERSISTENCE`` is kestrel's choice (the thesis has no time structure): one of the λ
values among which the nested cross-validation of ``onboard evaluate-nested`` chooses, the one
the monitor and ``onboard alert-check`` use (docs/results/ch4.md reports how often the nested
protocol picks each value); every tracker state and alert-check file records it.
"""

from __future__ import annotations

import base64
import binascii
import math
import zlib
from dataclasses import dataclass
from typing import Any

import numpy as np

from kestrel.cli import InputError
from onboard.health.dpmixture import CoolingBehaviourModel
from onboard.health.filters import (
    DEFAULT_MIXING,
    HmmState,
    LifeModel,
    evidence_from_posteriors,
    hmm_step,
)
from onboard.health.stages import StageTable

STATE_VERSION = 3
STATE_PRUNE = 1e-9
"""Entries of the joint below this fraction of its largest entry are not stored (kestrel's
choice; at most (M+1) G · 1e-9 of the mass, about 1e-4 for 80 behaviours on an 800-cycle grid,
is dropped)."""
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
        self._stages = StageTable.of(model)
        self._state: HmmState | None = None
        self.last_cycle: int | None = None

    @property
    def joint(self) -> np.ndarray | None:
        """a_t(j, l) [M+1, G] (None before the first update)."""
        return None if self._state is None else self._state.dense(self._q.shape[0])

    @property
    def pmf(self) -> np.ndarray | None:
        """p(l | cycles so far) on ``model.life_grid_`` (None before the first update)."""
        return None if self._state is None else self._state.marginal()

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
        q = self._q if self._stages is None else self._stages.at(int(cycle))
        self._state = hmm_step(self._lm, q, self._state, delta, int(cycle), evidence,
                               self.persistence, self.mixing)
        self.last_cycle = int(cycle)
        return self._estimate(cycle, posterior, self._state.marginal())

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
        """JSON-safe state (the monitor persists it per pack): the joint over (j, l) on its
        support (module docstring)."""
        out: dict[str, Any] = {
            "version": STATE_VERSION, "last_cycle": self.last_cycle,
            "grid_size": self._lm.size, "n_behaviours": self._q.shape[0],
            "threshold_w": self.threshold_w, "alert_probability": self.alert_probability,
            "persistence": self.persistence, "mixing": self.mixing, "joint": None}
        if self._state is not None:
            st = self._state
            keep = st.block >= STATE_PRUNE * st.block.max()
            sel = keep.any(axis=1)
            rows = st.rows[sel]
            cols = np.flatnonzero(keep.any(axis=0))
            lo, hi = int(cols[0]), int(cols[-1]) + 1
            block = np.where(keep, st.block, 0.0)[sel, lo:hi].astype("<f4")
            out["joint"] = {"rows": [int(j) for j in rows], "l_start": lo, "l_stop": hi,
                            "f32_zlib_b64": base64.b64encode(
                                zlib.compress(block.tobytes(), 9)).decode("ascii")}
        return out

    def _decode_joint(self, stored: dict[str, Any]) -> np.ndarray:
        rows = np.asarray(stored["rows"], np.int64)
        lo, hi = int(stored["l_start"]), int(stored["l_stop"])
        m, g = self._q.shape
        if rows.ndim != 1 or len(rows) == 0 or rows.min() < 0 or rows.max() >= m \
                or not 0 <= lo < hi <= g:
            raise InputError("tracker state does not match the model's behaviours and life grid")
        try:
            raw = zlib.decompress(base64.b64decode(stored["f32_zlib_b64"], validate=True))
        except (binascii.Error, zlib.error) as exc:
            raise InputError(f"bad tracker state: {exc}") from None
        block = np.frombuffer(raw, "<f4")
        if block.size != len(rows) * (hi - lo):
            raise InputError("tracker state does not match the model's behaviours and life grid")
        joint = np.zeros((m, g))
        joint[rows, lo:hi] = block.reshape(len(rows), hi - lo)
        return joint

    @classmethod
    def from_state(cls, model: CoolingBehaviourModel, state: dict[str, Any]
                   ) -> RemainingLifeTracker:
        """Rebuild a tracker; a state that does not fit ``model`` raises InputError.

        Version 2 stored the full joint as nested lists; version 1 a pmf over l only, read as
        the joint q(j | l) π(l)."""
        try:
            version = state.get("version")
            if version not in (1, 2, STATE_VERSION):
                raise InputError(f"tracker state version {version!r} unsupported")
            tr = cls(model, threshold_w=float(state["threshold_w"]),
                     alert_probability=float(state["alert_probability"]),
                     persistence=float(state.get("persistence", DEFAULT_PERSISTENCE)),
                     mixing=float(state["mixing"]))
            stored = state["pmf"] if version == 1 else state["joint"]
            if stored is not None:
                if version == STATE_VERSION:
                    arr = tr._decode_joint(stored)
                    arr = arr / max(float(arr.sum()), 1e-300)
                else:
                    arr = np.asarray(stored, float)
                if version == 1 and arr.ndim == 1 and arr.shape == (tr._lm.size,):
                    arr = tr._q * arr[None, :]
                if arr.shape != tr._q.shape or not np.all(np.isfinite(arr)) \
                        or np.any(arr < 0) or abs(arr.sum() - 1) > 1e-6:
                    raise InputError("tracker state does not match the model's behaviours "
                                     "and life grid")
                tr._state = HmmState.from_dense(arr)
                tr.last_cycle = int(state["last_cycle"])
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise InputError(f"bad tracker state: {exc}") from None
        return tr
