"""Grid Markov model of target motion (thesis §3.2.3 and §3.3.3).

State: the grid cell of the position and a bin of each velocity component,
``s = (⌊x/c⌋, ⌊y/c⌋, b(vx), b(vy))`` with cell size ``c``. With ``n_velocity_bins = 2`` (the
§3.3.3 choice, "x and y velocity each discretized into two bins") a bin is the sign of the
component; with more bins the edges are the training data's per-axis quantiles. §3.2.3 also
uses 4 or 8 velocity states and 20×20 / 40×40 / 60×60 position grids; ``n_cells`` gives that
resolution relative to the training data's extent when ``cell_size`` is not set.

Learning: each training trajectory is resampled at the model step ``dt`` (linear
interpolation; irregular input timing is fine), velocities are backward differences, and
transition counts ``N(s → s')`` are accumulated. The transition matrix carries a prior mass
``self_transition_prior`` on the self transition (§3.3.3: "initialized with a small
probability mass on self transitions to encode the bias that in the absence of data the
target will tend to stay in the same location"):

    P(s' | s) = (N(s → s') + λ·[s' = s]) / (Σ_s'' N(s → s'') + λ)

A state never seen has only the prior, so the target stays put.

Prediction: the start state is the history's last cell and velocity bin; the discrete
distribution ``p_k`` is propagated ``p_{k+1}(s') = Σ_s p_k(s) P(s' | s)``; at each step the
mean and covariance of the cell centres under ``p_k`` (plus ``c²/12`` per axis for the
uniform position inside a cell) give a Gaussian summary. The mean is reported relative to the
start cell and added to the last fix (so with no data the prediction is exactly the last
position, not the cell centre). Horizons between steps interpolate the moments linearly.
Probabilities below ``prune`` are dropped (mass renormalised) to keep propagation cheap.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Self

import numpy as np

from ground.motion.base import Prediction
from ground.motion.baselines.flow_integration import last_velocity, median_dt
from kestrel.tracks.trajectory import Trajectory

State = tuple[int, int, int, int]


class MarkovModel:
    """Discrete grid Markov model (see module docstring).

    Parameters
    ----------
    cell_size : grid cell side (m); ``None`` → data extent / ``n_cells``.
    n_cells : cells along the longer side of the training data when ``cell_size`` is None.
    n_velocity_bins : bins per velocity axis (2 → sign).
    self_transition_prior : prior pseudo-count λ on the self transition (> 0).
    dt : model time step (s); ``None`` → median sampling interval of the training data.
    prune : drop states with probability below this during propagation.
    """

    def __init__(self, cell_size: float | None = None, n_cells: int = 40,
                 n_velocity_bins: int = 2, self_transition_prior: float = 0.1,
                 dt: float | None = None, prune: float = 1e-5) -> None:
        if cell_size is not None and cell_size <= 0:
            raise ValueError("cell_size must be > 0")
        if n_cells < 1:
            raise ValueError("n_cells must be >= 1")
        if n_velocity_bins < 1:
            raise ValueError("n_velocity_bins must be >= 1")
        if self_transition_prior <= 0:
            raise ValueError("self_transition_prior must be > 0")
        if dt is not None and dt <= 0:
            raise ValueError("dt must be > 0")
        self.cell_size = cell_size
        self.n_cells = n_cells
        self.n_velocity_bins = n_velocity_bins
        self.self_transition_prior = self_transition_prior
        self.dt = dt
        self.prune = prune

    # -- learning ---------------------------------------------------------------------------
    def fit(self, trajectories: Sequence[Trajectory]) -> Self:
        self.trajectories_ = [tr for tr in trajectories if len(tr) > 1]
        trs = self.trajectories_
        self.dt_ = self.dt if self.dt is not None else median_dt(trs)
        if self.cell_size is not None:
            self.cell_size_ = float(self.cell_size)
        elif trs:
            allxy = np.concatenate([tr.xy for tr in trs])
            extent = float(np.max(allxy.max(axis=0) - allxy.min(axis=0)))
            self.cell_size_ = max(extent, 1e-6) / self.n_cells
        else:
            self.cell_size_ = 1.0
        samples = [self._resample(tr) for tr in trs]
        vel = np.concatenate([v for _, v in samples]) if samples else np.zeros((0, 2))
        nb = self.n_velocity_bins
        if nb == 2 or len(vel) == 0:
            self.velocity_edges_ = np.zeros((2, max(nb - 1, 0))) if nb > 1 else np.zeros((2, 0))
            if nb > 2:
                self.velocity_edges_ = np.tile(np.linspace(-1, 1, nb + 1)[1:-1], (2, 1))
        else:
            q = np.arange(1, nb) / nb
            self.velocity_edges_ = np.quantile(vel, q, axis=0).T  # (2, nb-1)
        counts: dict[State, dict[State, float]] = {}
        for xy, v in samples:
            states = self._states(xy, v)
            for a, b in zip(states[:-1], states[1:], strict=True):
                row = counts.setdefault(a, {})
                row[b] = row.get(b, 0.0) + 1.0
        self.transitions_: dict[State, tuple[list[State], np.ndarray]] = {}
        lam = self.self_transition_prior
        for a, row in counts.items():
            row = dict(row)
            row[a] = row.get(a, 0.0) + lam
            tos = list(row)
            c = np.array([row[s] for s in tos])
            self.transitions_[a] = (tos, c / c.sum())
        self.n_states_ = len(self.transitions_)
        return self

    def add_trajectory(self, trajectory: Trajectory) -> Self:
        """Online update (refits counts on all trajectories so far; cheap for this model)."""
        return self.fit([*getattr(self, "trajectories_", []), trajectory])

    def _resample(self, tr: Trajectory) -> tuple[np.ndarray, np.ndarray]:
        t = np.arange(tr.t[0], tr.t[-1] + 1e-9, self.dt_)
        xy = tr.position_at(t)
        v = np.diff(xy, axis=0, prepend=xy[:1]) / self.dt_
        if len(v) > 1:
            v[0] = v[1]
        return xy, v

    def _states(self, xy: np.ndarray, v: np.ndarray) -> list[State]:
        cell = np.floor(np.atleast_2d(xy) / self.cell_size_).astype(np.int64)
        v = np.atleast_2d(v)
        bx = np.searchsorted(self.velocity_edges_[0], v[:, 0], side="right")
        by = np.searchsorted(self.velocity_edges_[1], v[:, 1], side="right")
        return [(int(a), int(b), int(c), int(d)) for a, b, c, d in
                zip(cell[:, 0], cell[:, 1], bx, by, strict=True)]

    # -- prediction -------------------------------------------------------------------------
    def _moments(self, start: State, n_steps: int) -> tuple[np.ndarray, np.ndarray]:
        """Mean (n+1, 2) cell-centre displacement from the start cell and covariance
        (n+1, 2, 2) after 0 … n steps."""
        c = self.cell_size_
        means = np.zeros((n_steps + 1, 2))
        covs = np.zeros((n_steps + 1, 2, 2))
        covs[0] = np.eye(2) * c * c / 12.0
        p: dict[State, float] = {start: 1.0}
        for k in range(1, n_steps + 1):
            nxt: dict[State, float] = {}
            for s, ps in p.items():
                tr = self.transitions_.get(s)
                if tr is None:
                    nxt[s] = nxt.get(s, 0.0) + ps
                    continue
                for s2, q in zip(tr[0], tr[1], strict=True):
                    nxt[s2] = nxt.get(s2, 0.0) + ps * q
            keep = {s: q for s, q in nxt.items() if q >= self.prune}
            tot = sum(keep.values())
            p = {s: q / tot for s, q in keep.items()}
            cells = np.array([[s[0] - start[0], s[1] - start[1]] for s in p], dtype=float) * c
            w = np.fromiter(p.values(), float, len(p))
            m = w @ cells
            d = cells - m
            means[k] = m
            covs[k] = (w[:, None] * d).T @ d + np.eye(2) * c * c / 12.0
        return means, covs

    def predict(self, history: Trajectory, horizons_s: np.ndarray) -> Prediction:
        if len(history) == 0:
            raise ValueError("history is empty")
        if not hasattr(self, "transitions_"):
            self.fit([])
        h = np.asarray(horizons_s, dtype=float).reshape(-1)
        v = last_velocity(history)
        start = self._states(history.xy[-1], v)[0]
        steps = h / self.dt_
        n = int(np.ceil(steps.max() - 1e-9)) if len(h) else 0
        means, covs = self._moments(start, max(n, 0))
        k0 = np.clip(np.floor(steps).astype(int), 0, n)
        k1 = np.clip(k0 + 1, 0, n)
        f = np.clip(steps - k0, 0.0, 1.0)[:, None]
        mean = history.xy[-1] + (1 - f) * means[k0] + f * means[k1]
        cov = (1 - f)[:, :, None] * covs[k0] + f[:, :, None] * covs[k1]
        return Prediction(mean, cov)
