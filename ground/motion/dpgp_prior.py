"""Hyperparameter prior of a *new* motion pattern (eq. 3.9) and the data scales it uses.

Eq. 3.9 integrates a trajectory's likelihood over the GP hyperparameters of a pattern that
has no trajectories yet; :class:`HyperPrior` is the distribution integrated over (Monte Carlo,
``n_mc`` draws). The thesis does not state its prior; kestrel's is log-normal and *scaled to
the data* so the same defaults work for synthetic scenarios (metres, seconds, a few m/s) and
real AIS tracks (kilometres of harbour, ferries at 10 m/s):

- ``w_x, w_y ~ LogNormal(log(w_rel[0] · extent), w_rel[1])`` with ``extent`` the larger
  1–99 % quantile range of the training positions;
- ``σ_x ~ LogNormal(log(sigma_x_rel[0] · rms), sigma_x_rel[1])`` with ``rms`` the RMS of the
  training derivatives (per output, about zero — the GP mean is zero);
- ``σ_n ~ LogNormal(log(sigma_n_rel[0] · rms), sigma_n_rel[1])``.

Each entry is ``(median relative to the scale, standard deviation of the log)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class DataScale:
    """``extent`` (metres, scalar) of the positions, ``rms`` (2,) of the derivatives and
    ``resolution`` (metres): the median distance from a flow tuple's position to the nearest
    other one (0 when unknown, e.g. a model file written before it existed)."""

    extent: float
    rms: np.ndarray
    resolution: float = 0.0

    @classmethod
    def from_data(cls, X: np.ndarray, Y: np.ndarray) -> DataScale:
        """Scales of positions ``X (n, 2)`` and derivatives ``Y (n, 2)``, floored so that a
        single short track still gives finite, positive values. ``resolution`` costs one
        k-d tree query, O(n log n)."""
        if len(X) < 2:
            return cls(1.0, np.ones(2))
        from scipy.spatial import cKDTree

        lo, hi = np.quantile(X, [0.01, 0.99], axis=0)
        extent = float(max(np.max(hi - lo), 1e-3))
        rms = np.sqrt(np.mean(Y * Y, axis=0))
        rms = np.maximum(rms, max(float(rms.max()), 1e-9) * 0.05)
        nn = cKDTree(X).query(X, k=2)[0][:, 1]
        return cls(extent, rms, float(np.median(nn)))


@dataclass(frozen=True)
class HyperPrior:
    """Log-normal prior on ``(σ_x, σ_n, w_x, w_y)`` relative to a :class:`DataScale`."""

    w_rel: tuple[float, float] = (0.15, 0.75)
    sigma_x_rel: tuple[float, float] = (1.0, 0.5)
    sigma_n_rel: tuple[float, float] = (0.15, 0.5)

    def __post_init__(self) -> None:
        for name in ("w_rel", "sigma_x_rel", "sigma_n_rel"):
            med, sd = getattr(self, name)
            if not (med > 0 and sd >= 0 and np.isfinite(med) and np.isfinite(sd)):
                raise ValueError(f"HyperPrior.{name} must be (median > 0, log-sd >= 0)")

    def median(self, scale: DataScale) -> np.ndarray:
        """Natural hyperparameters (2, 4) at the prior median."""
        out = np.empty((2, 4))
        for d in range(2):
            out[d] = [self.sigma_x_rel[0] * scale.rms[d], self.sigma_n_rel[0] * scale.rms[d],
                      self.w_rel[0] * scale.extent, self.w_rel[0] * scale.extent]
        return out

    def sample(self, n: int, scale: DataScale, rng: np.random.Generator) -> np.ndarray:
        """``n`` draws of natural hyperparameters, shape (n, 2, 4)."""
        med = np.log(self.median(scale))
        sd = np.array([self.sigma_x_rel[1], self.sigma_n_rel[1], self.w_rel[1], self.w_rel[1]])
        return np.exp(med[None] + sd[None, None, :] * rng.standard_normal((n, 2, 4)))

    def to_dict(self) -> dict:
        return {"w_rel": list(self.w_rel), "sigma_x_rel": list(self.sigma_x_rel),
                "sigma_n_rel": list(self.sigma_n_rel)}

    @classmethod
    def from_dict(cls, d: dict) -> HyperPrior:
        return cls(tuple(d["w_rel"]), tuple(d["sigma_x_rel"]),  # type: ignore[arg-type]
                   tuple(d["sigma_n_rel"]))  # type: ignore[arg-type]
