"""The interface every motion model (DPGP and the baselines) offers the rest of kestrel.

scikit-learn conventions: ``__init__`` stores parameters only; ``fit`` learns from a list of
:class:`~kestrel.tracks.trajectory.Trajectory` and returns ``self``; learned attributes end in
``_``; ``random_state`` seeds anything stochastic.

``predict(history, horizons_s)`` answers: having seen ``history`` (a track up to now), where
will the target be ``horizons_s`` seconds after the last point of ``history``? It returns a
:class:`Prediction` with a mean and, for models that have one, a Gaussian covariance per
horizon.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol, Self, runtime_checkable

import numpy as np

from kestrel.tracks.trajectory import Trajectory


@dataclass(frozen=True)
class Prediction:
    """Predicted positions.

    mean : (H, 2) metres; cov : (H, 2, 2) metres², or ``None`` for point predictors.
    """

    mean: np.ndarray
    cov: np.ndarray | None = None


@runtime_checkable
class MotionModel(Protocol):
    """What :mod:`ground.motion` models implement (see module docstring)."""

    def fit(self, trajectories: Sequence[Trajectory]) -> Self: ...

    def add_trajectory(self, trajectory: Trajectory) -> Self: ...

    def predict(self, history: Trajectory, horizons_s: np.ndarray) -> Prediction: ...
