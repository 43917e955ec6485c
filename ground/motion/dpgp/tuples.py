"""Flow tuples of a track (§3.1.1) and the trajectory descriptors of the N_max approximation.

A motion pattern is a flow field from positions to trajectory derivatives; a track enters
the model as its flow tuples ``(x_t, Δx_t / Δt_t)`` from consecutive *observed* points.
:func:`descriptor` and :func:`traj_distance` choose the N_max trajectories of a pattern
nearest to a query (§3.2.2, footnote 7).
"""

from __future__ import annotations

import numpy as np

from kestrel.tracks.trajectory import Trajectory

N_DESC = 8          # descriptor points per trajectory (nearest-trajectory distance)


def observed(traj: Trajectory) -> Trajectory:
    """The observed fixes of ``traj`` (``traj`` itself when every fix was observed)."""
    return traj.observed_part() if not traj.observed.all() else traj


def prepare(traj: Trajectory, dt: float | None) -> tuple[np.ndarray, np.ndarray]:
    """Flow-field tuples of one track: positions (m, 2) and derivatives (m, 2) from
    consecutive *observed* points (§3.1.1), after optional resampling to a fixed ``dt``
    (linear interpolation; a fixed Δt of the derivatives, footnote 3)."""
    tr = observed(traj)
    if len(tr) < 2:
        return np.zeros((0, 2)), np.zeros((0, 2))
    if dt is not None:
        tt = np.arange(tr.t[0], tr.t[-1] + 1e-9 * max(1.0, dt), dt)
        if len(tt) < 2:
            tt = np.array([tr.t[0], tr.t[-1]])
        tr = Trajectory(tr.track_id, tt, tr.position_at(tt))
    return tr.derivatives()


def descriptor(X: np.ndarray) -> np.ndarray:
    """``N_DESC`` points (N_DESC, 2) spread along a trajectory's positions (index order)."""
    if len(X) == 0:
        return np.zeros((N_DESC, 2))
    idx = np.round(np.linspace(0, len(X) - 1, N_DESC)).astype(int)
    return X[idx]


def traj_distance(q: np.ndarray, D: np.ndarray) -> np.ndarray:
    """Distance from a query descriptor ``q (P, 2)`` to member descriptors ``D (M, P, 2)``:
    mean over the query points of the distance to the member's nearest point; (M,)."""
    diff = q[None, :, None, :] - D[:, None, :, :]          # (M, P, P, 2)
    d = np.sqrt((diff * diff).sum(-1)).min(axis=2)          # (M, P)
    return d.mean(axis=1)
