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


def observed_runs(traj: Trajectory) -> list[Trajectory]:
    """The maximal runs of consecutive observed fixes of ``traj`` (one run, ``traj`` itself,
    when every fix was observed)."""
    m = np.asarray(traj.observed, bool)
    if m.all():
        return [traj]
    edges = np.flatnonzero(np.diff(np.r_[0, m.astype(np.int8), 0]))
    return [Trajectory(traj.track_id, traj.t[s:e], traj.xy[s:e])
            for s, e in zip(edges[::2], edges[1::2], strict=True)]


def _run_tuples(tr: Trajectory, dt: float | None) -> tuple[np.ndarray, np.ndarray]:
    if len(tr) < 2:
        return np.zeros((0, 2)), np.zeros((0, 2))
    if dt is not None:
        tt = np.arange(tr.t[0], tr.t[-1] + 1e-9 * max(1.0, dt), dt)
        if len(tt) < 2:
            tt = np.array([tr.t[0], tr.t[-1]])
        tr = Trajectory(tr.track_id, tt, tr.position_at(tt))
    return tr.derivatives()


def prepare(traj: Trajectory, dt: float | None) -> tuple[np.ndarray, np.ndarray]:
    """Flow-field tuples of one track: positions (m, 2) and derivatives (m, 2) of
    consecutive fixes that were both *observed* (§3.1.1), each run of observed fixes after
    optional resampling to a fixed ``dt`` (linear interpolation; a fixed Δt of the
    derivatives, footnote 3). A chord across an unobserved gap, ``(x_b − x_a)/(t_b − t_a)``,
    is no sample of the flow at ``x_a`` (the target may have turned meanwhile) and gives no
    tuple; to learn from the gap, complete it first (Algorithm 2,
    :mod:`ground.motion.partial`)."""
    parts = [_run_tuples(r, dt) for r in observed_runs(traj)]
    if len(parts) == 1:
        return parts[0]
    return (np.concatenate([p[0] for p in parts]).reshape(-1, 2),
            np.concatenate([p[1] for p in parts]).reshape(-1, 2))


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
