"""Pursuit and constant-velocity baselines (thesis §3.2.3: "naive pursuit")."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Self

import numpy as np

from ground.motion.base import Prediction
from ground.motion.baselines.flow_integration import last_velocity
from kestrel.tracks.trajectory import Trajectory


class Pursuit:
    """The target stays where it was last seen: ``x̂(t + h) = x(t)`` for every horizon.

    Point predictor (no covariance); learns nothing.
    """

    def fit(self, trajectories: Sequence[Trajectory]) -> Self:
        return self

    def add_trajectory(self, trajectory: Trajectory) -> Self:
        return self

    def predict(self, history: Trajectory, horizons_s: np.ndarray) -> Prediction:
        h = np.asarray(horizons_s, dtype=float).reshape(-1)
        if len(history) == 0:
            raise ValueError("history is empty")
        return Prediction(np.repeat(history.xy[-1][None, :], len(h), axis=0))


class ConstantVelocity:
    """Constant-velocity extrapolation with a residual-fitted covariance.

    Mean: ``x̂(t + h) = x(t) + h · v̂`` with ``v̂`` the least-squares velocity of the last
    ``n_points`` fixes (:func:`last_velocity`).

    Covariance (isotropic): ``Σ(h) = (a·h + b·h²) I₂`` with ``a, b ≥ 0`` fitted by
    non-negative least squares to the squared per-axis errors that this same predictor makes
    on the training trajectories (cut at every fix, horizons up to ``max_horizon_s``): ``a``
    captures random-walk drift, ``b`` velocity error. Without training data the prediction
    has no covariance.

    Parameters
    ----------
    n_points : fixes used for the velocity estimate (≥ 2).
    max_horizon_s : longest horizon used when fitting the covariance.
    max_cuts : cap on the number of (track, cut) pairs used for the fit (evenly spread).
    """

    def __init__(self, n_points: int = 3, max_horizon_s: float = 1200.0,
                 max_cuts: int = 2000) -> None:
        if n_points < 2:
            raise ValueError("n_points must be >= 2")
        if max_horizon_s <= 0:
            raise ValueError("max_horizon_s must be > 0")
        self.n_points = n_points
        self.max_horizon_s = max_horizon_s
        self.max_cuts = max_cuts

    def fit(self, trajectories: Sequence[Trajectory]) -> Self:
        self.trajectories_ = list(trajectories)
        self._fit_cov()
        return self

    def add_trajectory(self, trajectory: Trajectory) -> Self:
        self.trajectories_ = [*getattr(self, "trajectories_", []), trajectory]
        self._fit_cov()
        return self

    def _fit_cov(self) -> None:
        cuts = [(tr, k) for tr in self.trajectories_ for k in range(1, len(tr) - 1)]
        if len(cuts) > self.max_cuts:
            cuts = [cuts[i] for i in np.linspace(0, len(cuts) - 1, self.max_cuts).astype(int)]
        hs, se = [], []
        for tr, k in cuts:
            v = last_velocity(Trajectory(tr.track_id, tr.t[: k + 1], tr.xy[: k + 1]),
                              self.n_points)
            h = tr.t[k + 1:] - tr.t[k]
            m = h <= self.max_horizon_s
            err = tr.xy[k + 1:][m] - (tr.xy[k] + h[m, None] * v)
            hs.append(h[m])
            se.append(0.5 * np.sum(err * err, axis=1))  # mean per-axis squared error
        self.cov_coef_ = None
        if hs and sum(len(x) for x in hs) >= 2:
            from scipy.optimize import nnls

            h = np.concatenate(hs)
            a = np.column_stack([h, h * h])
            coef, _ = nnls(a, np.concatenate(se))
            self.cov_coef_ = coef

    def predict(self, history: Trajectory, horizons_s: np.ndarray) -> Prediction:
        h = np.asarray(horizons_s, dtype=float).reshape(-1)
        if len(history) == 0:
            raise ValueError("history is empty")
        v = last_velocity(history, self.n_points)
        mean = history.xy[-1] + h[:, None] * v
        coef = getattr(self, "cov_coef_", None)
        if coef is None:
            return Prediction(mean)
        var = np.maximum(coef[0] * h + coef[1] * h * h, 1e-6)
        return Prediction(mean, var[:, None, None] * np.eye(2))
