"""Remaining-life distributions of the behaviours (thesis eq. 4.9) on an integer grid.

    p(l | j, θ^j) ∝ Σ_i N(l; l_i, σ_l²) 1{z_i = j}                                  (4.9)

evaluated on l = 0, 1, ..., L and renormalised there. The thesis leaves p(l | new behaviour)
unspecified; kestrel uses the pooled training distribution Σ_j n_j p(l|j) / N, i.e. eq. 4.9
over all training trajectories (the prior predictive averaged over behaviours). The same
smoothing of the training packs' cycles-to-death is the running tracker's prior at cycle 0.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


def smooth_on_grid(values_per_row: Sequence[np.ndarray], grid: np.ndarray, sigma_l: float
                   ) -> np.ndarray:
    """Rows ∝ Σ_i N(l; l_i, σ_l²) on the integer grid (eq. 4.9), renormalised on the grid."""
    size = len(grid)
    hist = np.zeros((len(values_per_row), size))
    for r, vals in enumerate(values_per_row):
        np.add.at(hist[r], np.clip(np.asarray(vals, np.int64), 0, size - 1), 1.0)
    diff = grid[:, None] - grid[None, :]
    kern = np.exp(-0.5 * (diff / float(sigma_l)) ** 2)
    pmf = hist @ kern
    tot = pmf.sum(axis=1, keepdims=True)
    return pmf / np.where(tot > 0, tot, 1.0)


@dataclass(frozen=True)
class LifeTables:
    """``grid`` [L+1]; ``pmf`` [M+1, L+1] (eq. 4.9 per behaviour, last row the pooled one);
    ``initial`` [L+1] (smoothed training cycles-to-death)."""

    grid: np.ndarray
    pmf: np.ndarray
    initial: np.ndarray


def life_tables(train_remaining: Sequence[np.ndarray], train_lives: np.ndarray,
                sigma_l: float) -> LifeTables:
    """Eq. 4.9 for every behaviour given its members' remaining lives, plus the pooled row.

    The grid reaches 4 σ_l beyond the longest life seen, so no row is cut off.
    """
    longest = max(max(int(r.max()) for r in train_remaining if len(r)), int(train_lives.max()))
    grid = np.arange(longest + int(math.ceil(4 * sigma_l)) + 1)
    rows = [*train_remaining, np.concatenate(list(train_remaining))]
    return LifeTables(grid, smooth_on_grid(rows, grid, sigma_l),
                      smooth_on_grid([train_lives], grid, sigma_l)[0])
