"""The helicopter's actions and its known, deterministic transition (thesis §3.2.1, §3.2.3).

Grid actions (§3.2.3) are *stay*, *move one cell* or *move two cells* in one of
``directions`` (8 or 4) compass directions; the helicopter sits at cell centres and moves
leaving the region are not offered. Continuous actions are position targets flown at the
mission's speed limit ``2·√2·cell/dt`` (so every grid move is reachable in one step).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from kestrel.mission.definition import MissionConfig

_COMPASS = {(0, 1): "N", (1, 1): "NE", (1, 0): "E", (1, -1): "SE", (0, -1): "S",
            (-1, -1): "SW", (-1, 0): "W", (-1, 1): "NW"}


@dataclass(frozen=True, slots=True)
class GridAction:
    """Move ``(di, dj)`` cells (i along x/east, j along y/north); ``cells`` = 0, 1 or 2."""

    di: int
    dj: int

    @property
    def cells(self) -> int:
        return max(abs(self.di), abs(self.dj))

    @property
    def name(self) -> str:
        if self.cells == 0:
            return "stay"
        c = self.cells
        return f"{_COMPASS[(self.di // c, self.dj // c)]}{c}"


@dataclass(frozen=True, slots=True)
class PositionTarget:
    """Continuous action: fly towards ``(x, y)`` metres for one step at the speed limit."""

    x: float
    y: float


def grid_actions(directions: int = 8) -> tuple[GridAction, ...]:
    """Stay plus one- and two-cell moves in ``directions`` (4 or 8) compass directions."""
    if directions not in (4, 8):
        raise ValueError(f"directions must be 4 or 8, got {directions}")
    dirs = [(0, 1), (1, 0), (0, -1), (-1, 0)]
    if directions == 8:
        dirs += [(1, 1), (1, -1), (-1, -1), (-1, 1)]
    acts = [GridAction(0, 0)]
    for c in (1, 2):
        acts += [GridAction(c * a, c * b) for a, b in dirs]
    return tuple(acts)


class Moves:
    """The actions offered at a position and where they lead (§3.2.1: the agent's next
    position given an action is deterministic and known to the planner).

    Parameters
    ----------
    config : the mission definition (grid, bounds, speed limit)
    action_space : "grid" (:class:`GridAction`) or "continuous" (:class:`PositionTarget`)
    directions : 8 or 4 compass directions for grid moves
    """

    def __init__(self, config: MissionConfig, action_space: str = "grid",
                 directions: int = 8) -> None:
        if action_space not in ("grid", "continuous"):
            raise ValueError("action_space must be 'grid' or 'continuous'")
        self.config = config
        self.action_space = action_space
        self._moves = grid_actions(directions)
        self._cache: dict[tuple[int, int], list[GridAction]] = {}

    def actions_at(self, heli_xy: np.ndarray) -> list[Any]:
        """The legal moves at ``heli_xy`` (never leaving the region); for the continuous
        space the same moves as :class:`PositionTarget` (a finite candidate set for the
        planner — any other target is also accepted by :meth:`next_heli_xy`)."""
        cell = self.config.cell_of(heli_xy)
        acts = self._cache.get(cell)
        if acts is None:
            nx, ny = self.config.grid_shape
            i, j = cell
            acts = [a for a in self._moves if 0 <= i + a.di < nx and 0 <= j + a.dj < ny]
            self._cache[cell] = acts
        if self.action_space == "grid":
            return list(acts)
        c = self.config.cell_m
        x, y = float(heli_xy[0]), float(heli_xy[1])
        return [PositionTarget(x + a.di * c, y + a.dj * c) for a in acts]

    def next_heli_xy(self, heli_xy: np.ndarray, action: Any) -> tuple[np.ndarray, int]:
        """Next position and cells moved.

        Grid: cell centre + (di, dj)·cell (clipped to the grid). Continuous: at most
        ``speed_limit·dt`` towards the target; cells moved = round(distance / cell)."""
        cfg = self.config
        if isinstance(action, GridAction):
            nx, ny = cfg.grid_shape
            i, j = cfg.cell_of(heli_xy)
            ni = min(max(i + action.di, 0), nx - 1)
            nj = min(max(j + action.dj, 0), ny - 1)
            c = cfg.cell_m
            nxt = np.array([cfg.bounds[0] + (ni + 0.5) * c, cfg.bounds[1] + (nj + 0.5) * c])
            return nxt, max(abs(ni - i), abs(nj - j))
        if isinstance(action, PositionTarget):
            tgt = np.array([action.x, action.y], dtype=float)
        else:
            tgt = np.asarray(action, dtype=float).reshape(2)
        b = cfg.bounds
        tgt = np.array([min(max(tgt[0], b[0]), b[2]), min(max(tgt[1], b[1]), b[3])])
        d = tgt - heli_xy
        dist = math.hypot(d[0], d[1])
        reach = cfg.speed_limit_ms * cfg.dt_s
        nxt = tgt if dist <= reach else heli_xy + d * (reach / dist)
        moved = math.hypot(*(nxt - heli_xy))
        return nxt, min(2, int(round(moved / cfg.cell_m)))

    def check(self, action: Any) -> None:
        """TypeError unless ``action`` belongs to this action space."""
        if self.action_space == "grid" and not isinstance(action, GridAction):
            raise TypeError(f"grid action space needs a GridAction, got {action!r}")
