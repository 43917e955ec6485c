"""DPGPPredictor's per-target pattern-posterior cache: hits only on identical histories."""

from __future__ import annotations

import numpy as np

from ground.belief.predictor import DPGPPredictor
from kestrel.tracks.trajectory import Trajectory


class CountingModel:
    """Stands in for DPGP: counts pattern_posterior calls; weights depend on the history."""

    def __init__(self) -> None:
        self.calls = 0

    def pattern_posterior(self, history: Trajectory) -> np.ndarray:
        self.calls += 1
        s = float(history.xy.sum())
        return np.array([1.0 / (1.0 + abs(s)), 1.0 - 1.0 / (1.0 + abs(s))])

    def fit(self, trajs: list[Trajectory]) -> CountingModel:
        return self

    def add_trajectory(self, traj: Trajectory) -> None:
        pass


def traj(tid: str, xy: list[list[float]]) -> Trajectory:
    return Trajectory(tid, np.arange(len(xy), dtype=float), np.array(xy, float))


def test_cache_is_per_target_and_exact():
    m = CountingModel()
    p = DPGPPredictor(m)
    a, b = traj("a", [[0, 0], [1, 0]]), traj("b", [[5, 5], [6, 5]])
    wa = p.weights(a)
    p.weights(b)
    assert np.array_equal(p.weights(a), wa) and p.weights(b) is not None
    assert m.calls == 2                       # interleaved targets both hit
    a2 = traj("a", [[0, 0], [1, 3]])          # same length, different content
    assert not np.array_equal(p.weights(a2), wa)
    assert m.calls == 3
    p.learn(traj("a", [[0, 0], [1, 0], [2, 0]]))
    p.weights(a2)
    assert m.calls == 4                       # learning invalidates the cache
