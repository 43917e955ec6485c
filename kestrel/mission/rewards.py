"""Reward models of the interception-and-tracking missions (thesis §3.2.3, §3.3.3).

Rewards are defined once, here: the vehicle scores the true world with them, the ground
station scores what the vehicle reported and the planner evaluates hypothetical states and
Gaussian beliefs with the same object (:class:`RewardModel`).

Deviation, stated: the thesis gives the CORRIDOR/BLOCKS rewards for one target; with several
targets each not-yet-intercepted *active* target costs −10 per step and pays +100 once when
intercepted, and every active target within ``r_obs`` pays +1 per step (the sum over targets,
which reduces to the thesis's reward for one target).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

_STD_NORMAL = np.random.default_rng(0).standard_normal((256, 2))  # common random numbers


class RewardModel(Protocol):
    """What the planner may evaluate. Shapes broadcast over leading batch dims ``...``."""

    ends_when_all_intercepted: bool

    def evaluate(self, heli_xy: np.ndarray, targets_xy: np.ndarray, intercepted: np.ndarray,
                 active: np.ndarray, move_cells: np.ndarray | int
                 ) -> tuple[np.ndarray, np.ndarray]: ...

    def expected(self, heli_xy: np.ndarray, mean: np.ndarray, cov: np.ndarray,
                 p_intercepted: np.ndarray, active: np.ndarray, move_cells: int,
                 n_samples: int = 64) -> tuple[float, np.ndarray]: ...


def _gaussian_points(mean: np.ndarray, cov: np.ndarray, n_samples: int) -> np.ndarray:
    """Fixed-sample (common random numbers) points of N(mean_i, cov_i): (n, S, 2).

    x = μ + L z with L L^T = Σ (Cholesky, jittered for singular Σ), z the first S rows of a
    fixed standard-normal table — deterministic, so planners comparing actions see the same
    noise (variance reduction)."""
    mean = np.asarray(mean, dtype=float).reshape(-1, 2)
    cov = np.asarray(cov, dtype=float).reshape(-1, 2, 2)
    L = np.linalg.cholesky(cov + 1e-9 * np.eye(2))
    z = _STD_NORMAL[:n_samples]
    return mean[:, None, :] + np.einsum("nij,sj->nsi", L, z)


@dataclass(frozen=True)
class InterceptTrackReward:
    """CORRIDOR / BLOCKS / partial city rewards (§3.2.3, §3.3.3), summed over targets.

    For each *active* target i after the step, with d_i = ‖x_i − x^a‖:

    .. math::
        r_i = \\begin{cases} +B_{int} & \\text{not intercepted before and } d_i \\le r_{int}\\\\
                             c_{step} & \\text{not intercepted and } d_i > r_{int}\\\\
                             0 & \\text{intercepted before}\\end{cases}
              + B_{trk}\\,[d_i \\le r_{obs}]

    with c_step = −10, B_int = +100, B_trk = +1 (BLOCKS) or 0 (CORRIDOR).
    """

    r_int_m: float
    r_obs_m: float
    step_penalty: float = -10.0
    intercept_bonus: float = 100.0
    track_bonus: float = 1.0

    @property
    def ends_when_all_intercepted(self) -> bool:
        """Nothing left to earn once all are intercepted when tracking pays nothing."""
        return self.track_bonus == 0.0

    def evaluate(self, heli_xy: np.ndarray, targets_xy: np.ndarray, intercepted: np.ndarray,
                 active: np.ndarray, move_cells: np.ndarray | int = 0
                 ) -> tuple[np.ndarray, np.ndarray]:
        """Reward (...) of arriving in the state; intercepted flags (..., n) afterwards.

        heli_xy (..., 2); targets_xy (..., n, 2); intercepted, active (..., n) bool."""
        h = np.asarray(heli_xy, dtype=float)[..., None, :]
        d2 = np.sum((np.asarray(targets_xy, dtype=float) - h) ** 2, axis=-1)
        act = np.asarray(active, dtype=bool)
        was = np.asarray(intercepted, dtype=bool)
        hit = (d2 <= self.r_int_m ** 2) & act & ~was
        pending = act & ~was & ~hit
        r = (self.intercept_bonus * hit.sum(-1) + self.step_penalty * pending.sum(-1))
        if self.track_bonus:
            r = r + self.track_bonus * ((d2 <= self.r_obs_m ** 2) & act).sum(-1)
        return r.astype(float), was | hit

    def expected(self, heli_xy: np.ndarray, mean: np.ndarray, cov: np.ndarray,
                 p_intercepted: np.ndarray, active: np.ndarray, move_cells: int = 0,
                 n_samples: int = 64) -> tuple[float, np.ndarray]:
        """Expected reward under independent Gaussian beliefs N(mean_i, cov_i) (n, 2)/(n,2,2)
        and P(intercepted before) ``p_intercepted`` (n,); returns (E[r], P(intercepted after)).

        E[r_i] = p̄_i (P_int,i B_int + (1 − P_int,i) c_step) + B_trk P_obs,i with p̄_i = 1 − p_i
        and P_int,i = P(d_i ≤ r_int), P_obs,i = P(d_i ≤ r_obs) by fixed-sample Monte Carlo."""
        pts = _gaussian_points(mean, cov, n_samples)
        d2 = np.sum((pts - np.asarray(heli_xy, dtype=float)) ** 2, axis=-1)
        p_int = np.mean(d2 <= self.r_int_m ** 2, axis=1)
        act = np.asarray(active, dtype=bool)
        p_before = np.asarray(p_intercepted, dtype=float)
        not_yet = (1.0 - p_before) * act
        r = not_yet * (p_int * self.intercept_bonus + (1 - p_int) * self.step_penalty)
        if self.track_bonus:
            r = r + self.track_bonus * np.mean(d2 <= self.r_obs_m ** 2, axis=1) * act
        return float(r.sum()), p_before + not_yet * p_int


@dataclass(frozen=True)
class GridShareReward:
    """Full-information city rewards (§3.2.3): moves 0/−1/−2, +10 per step per target sharing
    the helicopter's grid cell.

    .. math:: r = c_{move}(k) + B_{share} \\sum_i [\\mathrm{cell}(x_i) = \\mathrm{cell}(x^a)]

    ``intercepted`` is bookkeeping only (set once a target has shared the cell)."""

    cell_m: float
    origin: tuple[float, float]
    move_costs: tuple[float, float, float] = (0.0, -1.0, -2.0)
    share_bonus: float = 10.0
    ends_when_all_intercepted: bool = False

    def cells(self, xy: np.ndarray) -> np.ndarray:
        """Integer grid cell (..., 2) of points (..., 2)."""
        return np.floor((np.asarray(xy, dtype=float) - self.origin) / self.cell_m).astype(int)

    def move_cost(self, move_cells: np.ndarray | int) -> np.ndarray:
        k = np.clip(np.asarray(move_cells, dtype=int), 0, len(self.move_costs) - 1)
        return np.asarray(self.move_costs, dtype=float)[k]

    def evaluate(self, heli_xy: np.ndarray, targets_xy: np.ndarray, intercepted: np.ndarray,
                 active: np.ndarray, move_cells: np.ndarray | int = 0
                 ) -> tuple[np.ndarray, np.ndarray]:
        hc = self.cells(heli_xy)[..., None, :]
        share = np.all(self.cells(targets_xy) == hc, axis=-1) & np.asarray(active, dtype=bool)
        r = self.move_cost(move_cells) + self.share_bonus * share.sum(-1)
        return np.asarray(r, dtype=float), np.asarray(intercepted, dtype=bool) | share

    def expected(self, heli_xy: np.ndarray, mean: np.ndarray, cov: np.ndarray,
                 p_intercepted: np.ndarray, active: np.ndarray, move_cells: int = 0,
                 n_samples: int = 64) -> tuple[float, np.ndarray]:
        pts = _gaussian_points(mean, cov, n_samples)
        share = np.all(self.cells(pts) == self.cells(heli_xy), axis=-1).mean(axis=1)
        act = np.asarray(active, dtype=bool)
        r = float(self.move_cost(move_cells)) + self.share_bonus * float((share * act).sum())
        p = np.asarray(p_intercepted, dtype=float)
        return r, p + (1 - p) * share * act
