"""A uniform grid over a box: the discretisation of value iteration and the tabular model.

The thesis plans by "finely discretizing the continuous model and performing value iteration
using the same discretization for the value function" (§5.3). Values between grid nodes are
read by multilinear interpolation (our choice; the thesis names no interpolation scheme).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kestrel.cli import InputError


@dataclass(frozen=True)
class Grid:
    """``shape[d]`` nodes per dimension spanning ``[low[d], high[d]]`` (nodes on the ends)."""

    low: tuple[float, ...]
    high: tuple[float, ...]
    shape: tuple[int, ...]

    def __post_init__(self) -> None:
        if not (len(self.low) == len(self.high) == len(self.shape)) or not self.shape:
            raise InputError("grid: low, high and shape must have one entry per dimension")
        if any(n < 2 for n in self.shape) or any(h <= lo for lo, h in zip(self.low, self.high,
                                                                          strict=True)):
            raise InputError("grid: need >= 2 nodes per dimension and high > low")

    @property
    def dim(self) -> int:
        return len(self.shape)

    @property
    def size(self) -> int:
        return int(np.prod(self.shape))

    @property
    def step(self) -> np.ndarray:
        return (np.asarray(self.high) - np.asarray(self.low)) / (np.asarray(self.shape) - 1)

    def nodes(self) -> np.ndarray:
        """All nodes, (size, dim), in C order of ``shape``."""
        axes = [np.linspace(lo, h, n) for lo, h, n in zip(self.low, self.high, self.shape,
                                                          strict=True)]
        mesh = np.meshgrid(*axes, indexing="ij")
        return np.stack([m.ravel() for m in mesh], axis=1)

    def _coords(self, points: np.ndarray) -> np.ndarray:
        pts = np.asarray(points, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != self.dim:
            raise InputError(f"grid: points must be (m, {self.dim}), got {pts.shape}")
        u = (pts - np.asarray(self.low)) / self.step
        return np.clip(u, 0.0, np.asarray(self.shape) - 1.0)

    def nearest(self, points: np.ndarray) -> np.ndarray:
        """Flat index of the nearest node of each point (points outside are clipped in)."""
        u = np.rint(self._coords(points)).astype(np.int64)
        return np.ravel_multi_index(tuple(u.T), self.shape)

    def interpolation(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Multilinear interpolation: node indices and weights, both (m, 2**dim).

        f(x) ≈ Σ_j w_j f(node_j) with w_j = Π_d (1 - |u_d - node_j,d|) for the 2**dim corners of
        the cell holding x (x clipped into the box).
        """
        u = self._coords(points)
        shape = np.asarray(self.shape)
        base = np.minimum(np.floor(u).astype(np.int64), shape - 2)
        frac = u - base
        m, d = u.shape
        corners = (np.arange(2**d)[:, None] >> np.arange(d)[None, :]) & 1  # (2**d, d)
        idx = base[:, None, :] + corners[None, :, :]
        w = np.prod(np.where(corners[None, :, :] == 1, frac[:, None, :],
                             1.0 - frac[:, None, :]), axis=2)
        flat = np.ravel_multi_index(tuple(np.moveaxis(idx, 2, 0)), self.shape)
        return flat, w
