"""The four baselines of thesis §4.2, with the fit / predict style of the DP model.

* naive: mean training cycles-to-death minus the elapsed cycles;
* linear regression ``l ~ βx`` (with intercept) on the per-cycle fitted curve parameters;
* k-nearest neighbours: average remaining life of the k nearest feature vectors;
* k-means: k clusters (10 restarts), prediction = mean remaining life of the nearest cluster.

Features x (§4.2: "we first fit a curve to each temperature and each voltage trajectory using
the parametric curves described in Section 4.1.2"): the least-squares (b0, c, b3, d0..d3) of
:func:`onboard.health.curves.fit_least_squares` in the training normalisation, then standardised
(zero mean, unit variance on the training set). All predictions are clipped at 0 cycles.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from sklearn.cluster import KMeans
from sklearn.linear_model import LinearRegression
from sklearn.neighbors import NearestNeighbors

from onboard.health.curves import Normalisation, compute_stats, fit_least_squares
from onboard.health.data import CoolingCycle

DEFAULT_KS: tuple[int, ...] = (1, 2, 5, 10, 20, 50, 100, 200, 300)


class NaiveBaseline:
    """l̂ = mean training cycles_to_death − cycle (cycle counts from the file's first cycle)."""

    def fit(self, cycles: Sequence[CoolingCycle], remaining: np.ndarray) -> NaiveBaseline:
        ctd: dict[str, int] = {}
        for c, r in zip(cycles, remaining, strict=True):
            ctd[c.pack_id] = int(r) + c.cycle
        self.mean_life_ = float(np.mean(list(ctd.values())))
        return self

    def predict(self, cycles: Sequence[CoolingCycle]) -> np.ndarray:
        return np.maximum(self.mean_life_ - np.array([c.cycle for c in cycles], float), 0.0)


class CurveFeatures:
    """Standardised least-squares curve parameters (fit on the training cycles)."""

    def fit(self, cycles: Sequence[CoolingCycle]) -> CurveFeatures:
        self.norm_ = Normalisation.from_cycles(cycles)
        x = self._raw(cycles)
        self.mean_ = x.mean(axis=0)
        sd = x.std(axis=0)
        self.scale_ = np.where(sd > 1e-12, sd, 1.0)
        return self

    def _raw(self, cycles: Sequence[CoolingCycle]) -> np.ndarray:
        x = fit_least_squares(compute_stats(cycles, self.norm_))
        # c spans orders of magnitude with b3: use a signed log so distances stay meaningful
        x[:, 1] = np.sign(x[:, 1]) * np.log1p(np.abs(x[:, 1]))
        return x

    def transform(self, cycles: Sequence[CoolingCycle]) -> np.ndarray:
        return (self._raw(cycles) - self.mean_) / self.scale_


class LinearBaseline:
    """l ~ βx + β0 on the curve features (ordinary least squares)."""

    def fit(self, cycles: Sequence[CoolingCycle], remaining: np.ndarray) -> LinearBaseline:
        self.features_ = CurveFeatures().fit(cycles)
        self.reg_ = LinearRegression().fit(self.features_.transform(cycles), remaining)
        return self

    def predict(self, cycles: Sequence[CoolingCycle]) -> np.ndarray:
        return np.maximum(self.reg_.predict(self.features_.transform(cycles)), 0.0)


class KNNBaseline:
    """Average remaining life of the k nearest training feature vectors (Euclidean)."""

    def __init__(self, k: int = 10) -> None:
        self.k = k

    def fit(self, cycles: Sequence[CoolingCycle], remaining: np.ndarray) -> KNNBaseline:
        self.features_ = CurveFeatures().fit(cycles)
        self.remaining_ = np.asarray(remaining, float)
        self.nn_ = NearestNeighbors().fit(self.features_.transform(cycles))
        return self

    def predict_sweep(self, cycles: Sequence[CoolingCycle], ks: Sequence[int]
                      ) -> dict[int, np.ndarray]:
        """Predictions for several k from one neighbour query (mean of the first k)."""
        kmax = min(max(ks), len(self.remaining_))
        _, idx = self.nn_.kneighbors(self.features_.transform(cycles), n_neighbors=kmax)
        csum = np.cumsum(self.remaining_[idx], axis=1)
        return {k: csum[:, min(k, kmax) - 1] / min(k, kmax) for k in ks}

    def predict(self, cycles: Sequence[CoolingCycle]) -> np.ndarray:
        return self.predict_sweep(cycles, [self.k])[self.k]


class KMeansBaseline:
    """k-means on the features (``n_init`` restarts); predict the nearest cluster's mean life."""

    def __init__(self, k: int = 10, n_init: int = 10, random_state: int | None = None) -> None:
        self.k = k
        self.n_init = n_init
        self.random_state = random_state

    def fit(self, cycles: Sequence[CoolingCycle], remaining: np.ndarray) -> KMeansBaseline:
        self.features_ = CurveFeatures().fit(cycles)
        return self.fit_features(self.features_.transform(cycles), remaining)

    def fit_features(self, x: np.ndarray, remaining: np.ndarray) -> KMeansBaseline:
        k = min(self.k, len(x))
        self.km_ = KMeans(n_clusters=k, n_init=self.n_init, random_state=self.random_state)
        lab = self.km_.fit_predict(x)
        cnt = np.bincount(lab, minlength=k)
        self.cluster_life_ = np.bincount(lab, weights=remaining, minlength=k) / np.maximum(cnt, 1)
        return self

    def predict_features(self, x: np.ndarray) -> np.ndarray:
        return self.cluster_life_[self.km_.predict(x)]

    def predict(self, cycles: Sequence[CoolingCycle]) -> np.ndarray:
        return self.predict_features(self.features_.transform(cycles))
