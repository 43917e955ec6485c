"""Trajectories as every motion model sees them, and the trajectory CSV format.

A :class:`Trajectory` is one target's time-stamped positions in a local metric frame
(``track_id,t_s,x_m,y_m``, see docs/formats.md). Timestamps may be irregular. ``observed``
marks which points were actually seen (partial observability, thesis §3.3.2); unobserved
points, when present, are placeholders a model may fill in (Algorithm 2).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Trajectory:
    """One track.

    Attributes
    ----------
    track_id : str
    t : (L,) float array, seconds, strictly increasing
    xy : (L, 2) float array, metres
    observed : (L,) bool array; all True for fully observed tracks
    """

    track_id: str
    t: np.ndarray
    xy: np.ndarray
    observed: np.ndarray = field(default=None)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        t = np.asarray(self.t, dtype=float).reshape(-1)
        xy = np.asarray(self.xy, dtype=float).reshape(-1, 2)
        if len(t) != len(xy):
            raise ValueError(f"track {self.track_id}: {len(t)} times but {len(xy)} positions")
        if len(t) > 1 and np.any(np.diff(t) <= 0):
            raise ValueError(f"track {self.track_id}: timestamps must strictly increase")
        obs = (np.ones(len(t), dtype=bool) if self.observed is None
               else np.asarray(self.observed, dtype=bool).reshape(-1))
        if len(obs) != len(t):
            raise ValueError(f"track {self.track_id}: observed mask has the wrong length")
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "xy", xy)
        object.__setattr__(self, "observed", obs)

    def __len__(self) -> int:
        return len(self.t)

    def until(self, t_cut: float) -> Trajectory:
        """The part of the track with ``t <= t_cut`` (what an observer has seen by then)."""
        k = int(np.searchsorted(self.t, t_cut, side="right"))
        return Trajectory(self.track_id, self.t[:k], self.xy[:k], self.observed[:k])

    def observed_part(self) -> Trajectory:
        """Only the observed points."""
        m = self.observed
        return Trajectory(self.track_id, self.t[m], self.xy[m])

    def derivatives(self) -> tuple[np.ndarray, np.ndarray]:
        """Flow-field training tuples of thesis §3.1.1: positions (L-1, 2) and the trajectory
        derivatives (Δx/Δt, Δy/Δt) (L-1, 2) of consecutive points."""
        dt = np.diff(self.t)[:, None]
        return self.xy[:-1], np.diff(self.xy, axis=0) / dt

    def position_at(self, t: np.ndarray | float) -> np.ndarray:
        """Linear interpolation of the track at time(s) ``t`` (clamped at the ends)."""
        tt = np.atleast_1d(np.asarray(t, dtype=float))
        out = np.column_stack([np.interp(tt, self.t, self.xy[:, 0]),
                               np.interp(tt, self.t, self.xy[:, 1])])
        return out if np.ndim(t) else out[0]
