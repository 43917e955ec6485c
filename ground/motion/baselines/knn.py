"""k-nearest-neighbour flow fields (thesis §3.2.3, footnote 10).

:class:`KNNFlow` is the thesis's baseline: "given an (x, y) point, simply search the training
set of trajectories for nearby (x, y) points and interpolate the trajectory derivatives
Δx/Δt, Δy/Δt from the trajectory derivatives of nearby training points". The interpolation is
inverse-distance weighting over the ``k`` nearest training points:

    f(x) = Σ_i w_i d_i / Σ_i w_i,    w_i = 1 / (‖x − x_i‖ + ε)^p

and the prediction integrates ``ẋ = f(x)`` forward from the last fix.

:class:`KNNVelocityFlow` keys neighbours on position *and* current velocity,
``q = (x, y, τ·vx, τ·vy)`` with ``τ = velocity_weight`` seconds (so a velocity difference of
1 m/s counts like τ metres). On two-way lanes (ferries going both ways along one corridor)
the position-only field averages opposite derivatives to ≈ 0; the velocity key picks the
neighbours going the same way. During integration the key's velocity is the previous
step's output, starting from the history's last velocity estimate.

Neighbour search: ``scipy.spatial.cKDTree`` (O(N log N) build, O(k log N) per query).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Self

import numpy as np
from scipy.spatial import cKDTree

from ground.motion.base import Prediction
from ground.motion.baselines.flow_integration import integrate_flow, last_velocity, median_dt
from kestrel.tracks.trajectory import Trajectory


class KNNFlow:
    """Position-keyed k-NN flow field (see module docstring).

    Parameters
    ----------
    k : neighbours (≥ 1).
    power : inverse-distance weight exponent ``p`` (0 → plain mean).
    step_s : integration step; ``None`` → median sampling interval of the training data.
    max_distance_m : if the nearest neighbour is farther than this, the field is 0 there
        (no data → the target is assumed to stay, like the DPGP's zero-mean prior);
        ``None`` → always interpolate.
    n_velocity_points : fixes used to estimate the current velocity (for the velocity key).
    """


    def __init__(self, k: int = 10, power: float = 1.0, step_s: float | None = None,
                 max_distance_m: float | None = None, n_velocity_points: int = 3) -> None:
        if k < 1:
            raise ValueError("k must be >= 1")
        if power < 0:
            raise ValueError("power must be >= 0")
        if step_s is not None and step_s <= 0:
            raise ValueError("step_s must be > 0")
        self.k = k
        self.power = power
        self.step_s = step_s
        self.max_distance_m = max_distance_m
        self.n_velocity_points = n_velocity_points

    # -- learning ---------------------------------------------------------------------------
    def fit(self, trajectories: Sequence[Trajectory]) -> Self:
        self.trajectories_ = [tr for tr in trajectories if len(tr) > 1]
        self._build()
        return self

    def add_trajectory(self, trajectory: Trajectory) -> Self:
        """Online update: append and rebuild the tree (O(N log N))."""
        self.trajectories_ = [*getattr(self, "trajectories_", [])]
        if len(trajectory) > 1:
            self.trajectories_.append(trajectory)
        self._build()
        return self

    def _build(self) -> None:
        pos, vel = [], []
        for tr in self.trajectories_:
            p, d = tr.derivatives()
            pos.append(p)
            vel.append(d)
        self.positions_ = np.concatenate(pos) if pos else np.zeros((0, 2))
        self.velocities_ = np.concatenate(vel) if vel else np.zeros((0, 2))
        self.step_s_ = self.step_s if self.step_s is not None else median_dt(self.trajectories_)
        self.tree_ = cKDTree(self._keys(self.positions_, self.velocities_)) if len(
            self.positions_) else None

    def _keys(self, pos: np.ndarray, vel: np.ndarray) -> np.ndarray:
        return pos

    # -- prediction -------------------------------------------------------------------------
    def flow(self, x: np.ndarray, v: np.ndarray | None = None) -> np.ndarray:
        """Interpolated derivative (2,) at position ``x`` (and current velocity ``v``)."""
        if self.tree_ is None:
            return np.zeros(2)
        v = np.zeros(2) if v is None else v
        q = self._keys(np.asarray(x, float)[None, :], np.asarray(v, float)[None, :])[0]
        k = min(self.k, len(self.positions_))
        d, i = self.tree_.query(q, k=k)
        d, i = np.atleast_1d(d), np.atleast_1d(i)
        if self.max_distance_m is not None and d[0] > self.max_distance_m:
            return np.zeros(2)
        w = 1.0 / (d + 1e-6) ** self.power
        return (w[:, None] * self.velocities_[i]).sum(axis=0) / w.sum()

    def predict(self, history: Trajectory, horizons_s: np.ndarray) -> Prediction:
        if len(history) == 0:
            raise ValueError("history is empty")
        if not hasattr(self, "tree_"):
            self.fit([])
        v0 = last_velocity(history, self.n_velocity_points)
        mean = integrate_flow(self.flow, history.xy[-1], v0, horizons_s, self.step_s_)
        return Prediction(mean)


class KNNVelocityFlow(KNNFlow):
    """k-NN flow keyed on position and current velocity (see module docstring).

    Parameters as :class:`KNNFlow`, plus ``velocity_weight`` τ (seconds): the key is
    ``(x, y, τ vx, τ vy)``; ``None`` → the median sampling interval of the training data
    (then τ·v is the distance covered per fix, the same scale as the spacing of the training
    points along a track).
    """


    def __init__(self, k: int = 10, velocity_weight: float | None = None, power: float = 1.0,
                 step_s: float | None = None, max_distance_m: float | None = None,
                 n_velocity_points: int = 3) -> None:
        super().__init__(k=k, power=power, step_s=step_s, max_distance_m=max_distance_m,
                         n_velocity_points=n_velocity_points)
        if velocity_weight is not None and velocity_weight < 0:
            raise ValueError("velocity_weight must be >= 0")
        self.velocity_weight = velocity_weight

    def _build(self) -> None:
        self.velocity_weight_ = (self.velocity_weight if self.velocity_weight is not None
                                 else median_dt(self.trajectories_))
        super()._build()

    def _keys(self, pos: np.ndarray, vel: np.ndarray) -> np.ndarray:
        return np.hstack([pos, self.velocity_weight_ * vel])
