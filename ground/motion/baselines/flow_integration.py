"""Shared kinematics for the baselines: velocity from the last fixes, forward integration.

One job: turn a history into a current velocity estimate and step a flow field forward.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from kestrel.tracks.trajectory import Trajectory


def last_velocity(history: Trajectory, n_points: int = 3) -> np.ndarray:
    """(2,) least-squares velocity of the last ``n_points`` fixes (m/s).

    Fits ``x(t) = x̄ + v (t − t̄)`` to the last points: ``v = Σ (t−t̄)(x−x̄) / Σ (t−t̄)²``.
    Exact for a straight line at constant speed; zero for a single fix.
    """
    if len(history) < 2:
        return np.zeros(2)
    t = history.t[-n_points:]
    xy = history.xy[-n_points:]
    dt = t - t.mean()
    return (dt[:, None] * (xy - xy.mean(axis=0))).sum(axis=0) / np.sum(dt * dt)


def integrate_flow(
    velocity: Callable[[np.ndarray, np.ndarray], np.ndarray],
    x0: np.ndarray,
    v0: np.ndarray,
    horizons_s: np.ndarray,
    step_s: float,
) -> np.ndarray:
    """Positions (H, 2) at ``horizons_s`` by forward-Euler integration of a flow field.

    ``x_{k+1} = x_k + Δt · f(x_k, v_k)``, ``v_{k+1} = f(x_k, v_k)`` with ``Δt = step_s``
    (the last step shortened to land on the largest horizon); positions at intermediate
    horizons are linearly interpolated between steps. ``f`` receives the current position
    (2,) and current velocity (2,) (velocity-keyed fields use it; others ignore it).
    """
    h = np.asarray(horizons_s, dtype=float).reshape(-1)
    if len(h) == 0:
        return np.zeros((0, 2))
    h_max = float(h.max())
    n = max(1, int(np.ceil(h_max / step_s - 1e-9))) if h_max > 0 else 0
    times = np.minimum(np.arange(n + 1) * step_s, h_max)
    xs = np.empty((n + 1, 2))
    xs[0] = x0
    x, v = np.asarray(x0, float).copy(), np.asarray(v0, float).copy()
    for k in range(n):
        v = np.asarray(velocity(x, v), dtype=float)
        x = x + (times[k + 1] - times[k]) * v
        xs[k + 1] = x
    return np.column_stack([np.interp(h, times, xs[:, 0]), np.interp(h, times, xs[:, 1])])


def median_dt(trajectories) -> float:
    """Median sampling interval (s) over all trajectories; 1.0 when there is none."""
    d = [np.diff(tr.t) for tr in trajectories if len(tr) > 1]
    if not d:
        return 1.0
    return float(np.median(np.concatenate(d)))
