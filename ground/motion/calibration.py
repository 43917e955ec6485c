"""Split-conformal calibration of Gaussian prediction regions (a deviation from the thesis,
which does not calibrate its predictions).

A predictor that returns ``N(x̂(τ), Σ(τ))`` for the position ``τ`` seconds ahead claims
that the true position falls inside its 95 % ellipse ``{x : (x − x̂)ᵀ Σ⁻¹ (x − x̂) ≤ χ²₂(0.95)}``
95 % of the time. When the claim is wrong (DPGP with resampled tracks is over-confident on
NY Harbor AIS), one scalar per horizon fixes it without touching the mean:

    score_i = m²_i = (x_i − x̂_i)ᵀ Σ_i⁻¹ (x_i − x̂_i)           (calibration cuts i = 1…n)
    q̂       = the ⌈(n + 1)·level⌉-th smallest score
    c       = q̂ / χ²₂(level),    Σ'(τ) = c Σ(τ)

With held-out calibration cuts exchangeable with the test cuts, the scaled ellipse holds
the truth with probability at least ``level`` (split conformal prediction, Vovk, Gammerman
& Shafer 2005; Angelopoulos & Bates 2021, §1; the non-conformity score here is the
Mahalanobis distance, so the region keeps the predicted ellipse's shape). ``c`` < 1 shrinks
an under-confident predictor. The ADE is unchanged by construction.

The calibration tracks must be held out from training: scored in-sample, the scores are too
small and so is ``c``. ``ground predict-eval --calibration FILE`` refuses tracks that are also
in the training or the test set.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np


def chi2_2_ppf(level: float) -> float:
    """Quantile of χ² with 2 degrees of freedom: ``−2 log(1 − level)``."""
    return float(-2.0 * np.log1p(-level))


def conformal_quantile(scores: np.ndarray, level: float) -> float:
    """The ⌈(n + 1)·level⌉-th smallest of ``scores (n,)`` (the split-conformal quantile).

    Raises ValueError when n is too small for ``level`` (n < level / (1 − level))."""
    s = np.sort(np.asarray(scores, float).reshape(-1))
    n = len(s)
    k = int(np.ceil((n + 1) * level))
    if k > n:
        need = int(np.ceil(level / (1.0 - level)))
        raise ValueError(f"{n} calibration scores are too few for level {level} "
                         f"(need at least {need})")
    return float(s[k - 1])


@dataclass(frozen=True)
class CovarianceCalibration:
    """Per-horizon covariance scales ``scale (H,)`` at ``horizons_s (H,)`` (seconds), from
    ``n (H,)`` calibration cuts each, for coverage ``level``. Build with :meth:`fit`."""

    horizons_s: np.ndarray
    scale: np.ndarray
    n: np.ndarray
    level: float

    @classmethod
    def fit(cls, scores_by_horizon: Mapping[float, np.ndarray], level: float = 0.95
            ) -> CovarianceCalibration:
        """``scores_by_horizon``: horizon (s) → Mahalanobis² scores of the calibration cuts."""
        if not 0.0 < level < 1.0:
            raise ValueError("level must be in (0, 1)")
        if not scores_by_horizon:
            raise ValueError("no calibration scores")
        hs = np.array(sorted(float(h) for h in scores_by_horizon))
        by_h = {float(h): v for h, v in scores_by_horizon.items()}
        q = np.array([conformal_quantile(by_h[h], level) for h in hs])
        if not np.all(np.isfinite(q)):
            raise ValueError("a calibration quantile is infinite (degenerate covariances)")
        n = np.array([len(np.asarray(by_h[h]).reshape(-1)) for h in hs])
        # c = q̂ / χ²₂(level)
        return cls(hs, q / chi2_2_ppf(level), n, float(level))

    def scale_at(self, taus: np.ndarray) -> np.ndarray:
        """Scales at lead times ``taus (T,)``: linear in log c between the calibrated
        horizons, the nearest calibrated value outside them."""
        t = np.asarray(taus, float).reshape(-1)
        if len(self.horizons_s) == 1:
            return np.full(len(t), float(self.scale[0]))
        return np.exp(np.interp(t, self.horizons_s, np.log(self.scale)))

    def apply(self, cov: np.ndarray, taus: np.ndarray) -> np.ndarray:
        """``cov (T, 2, 2)`` scaled by :meth:`scale_at` of ``taus (T,)``."""
        return np.asarray(cov, float) * self.scale_at(taus)[:, None, None]

    def apply_increment(self, cov: np.ndarray, start_cov: np.ndarray,
                        taus: np.ndarray) -> np.ndarray:
        """Forecast covariances ``cov (T, 2, 2)`` of a belief that started with covariance
        ``start_cov (2, 2)``, with only the forecast's own growth scaled.

        The scales were fitted on forecasts from a known position (the last fix), so they
        calibrate the covariance a forecast *adds*, Q(τ) = Σ(τ) − Σ(0). A belief that is
        already uncertain (a target unseen for a while, whose filter has been predicting step
        by step) keeps its own covariance and gets the calibrated growth on top:

            Σ̃(τ) = Σ(0) + c(τ) · (Σ(τ) − Σ(0))

        (first order in the flow's Jacobian, which carries Σ(0) forward as Σ(0) where the
        field is smooth). Scaling the whole of Σ(τ) instead would multiply the filter's
        covariance by c(Δt) at every predict step, so an unseen target's uncertainty would
        grow like c(Δt)ⁿ. From a point start (Σ(0) → 0) this is :meth:`apply`.
        """
        cov = np.asarray(cov, float)
        start = np.asarray(start_cov, float).reshape(1, 2, 2)
        return start + self.scale_at(taus)[:, None, None] * (cov - start)
