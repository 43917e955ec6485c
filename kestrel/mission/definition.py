"""The mission definition both ends read by scenario name (thesis §3.2.3, §3.3.3).

The vehicle (which simulates the targets) and the ground station (which plans) read the same
:class:`MissionConfig` — region, grid cell, interception radius r_int, observation radius
r_obs, number of targets, observability, reward model and step length — instead of the ground
rebuilding the simulator. Which targets an episode has is announced by the vehicle
(:mod:`kestrel.mission.roster`).

============  ======  =========  ===========  =========  ======  =====================
scenario      cell    r_int      r_obs        targets    info    rewards
============  ======  =========  ===========  =========  ======  =====================
corridor      50 m    50 m       ∞            1          full    −10/step, +100 (§3.2.3)
blocks        50 m    50 m       250 m        3          partial −10, +100, +1 (§3.3.3)
city          254 m   (cell)     ∞            1          full    0/−1/−2, +10 (§3.2.3)
city partial  254 m   0.25 mi    1.5 mi       3          partial −10, +100, +1 (§3.3.3)
tracks:FILE   side/20 side/12.7  side·0.47    3          partial −10, +100, +1 (as city)
============  ======  =========  ===========  =========  ======  =====================

One step lasts the scenario's sampling period ``dt_s`` (corridor/blocks 10 s, city 30 s).

Values the thesis does not give, chosen here: the grid cell of CORRIDOR and BLOCKS (50 m, so
the targets, 40–60 m per step, are slower than the helicopter, ≤ 2 cells = 100 m per step);
the episode caps ``max_steps`` (corridor/blocks 60, city 80); the helicopter's start cells
(corridor: beside the corridor, half-way along; blocks: near the right opening where the
targets enter, 3.5 cells north of it, so they start in view but outside r_int; city: the
centre); the flying altitude (50 m, city 150 m). The helicopter flies over obstacles (it is
a helicopter; the obstacles constrain the targets).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from functools import cached_property
from typing import Any

import numpy as np

from kestrel.mission.rewards import GridShareReward, InterceptTrackReward, RewardModel

MILE_M = 1609.344
Box = tuple[float, float, float, float]


@dataclass(frozen=True)
class MissionConfig:
    """Everything that defines a mission besides the targets' paths (validated here).

    bounds: (xmin, ymin, xmax, ymax) metres; agent_start: (x, y) snapped to a cell centre;
    info: "full" (camera sees everything: r_obs = ∞, §3.2) or "partial" (§3.3).
    """

    name: str
    bounds: Box
    cell_m: float
    dt_s: float
    r_int_m: float
    r_obs_m: float
    n_targets: int
    info: str
    reward: RewardModel
    agent_start: tuple[float, float]
    max_steps: int = 200
    alert_network: bool = False
    obstacles: tuple[Box, ...] = ()
    altitude_m: float = 50.0

    def __post_init__(self) -> None:
        x0, y0, x1, y1 = self.bounds
        if not (x1 > x0 and y1 > y0):
            raise ValueError(f"{self.name}: empty bounds {self.bounds}")
        for k in ("cell_m", "dt_s", "r_int_m", "r_obs_m"):
            if not getattr(self, k) > 0:
                raise ValueError(f"{self.name}: {k} must be > 0")
        if self.info not in ("full", "partial"):
            raise ValueError(f"{self.name}: info must be 'full' or 'partial'")
        if self.n_targets < 1 or self.max_steps < 1:
            raise ValueError(f"{self.name}: n_targets and max_steps must be >= 1")

    @cached_property
    def grid_shape(self) -> tuple[int, int]:
        """(nx, ny) cells covering the bounds."""
        x0, y0, x1, y1 = self.bounds
        return (max(1, math.ceil((x1 - x0) / self.cell_m - 1e-9)),
                max(1, math.ceil((y1 - y0) / self.cell_m - 1e-9)))

    @property
    def speed_limit_ms(self) -> float:
        """Continuous-action speed limit: two diagonal cells per step."""
        return 2.0 * math.sqrt(2.0) * self.cell_m / self.dt_s

    def cell_of(self, xy: Sequence[float]) -> tuple[int, int]:
        """Grid cell (i, j) containing ``xy`` (clipped to the grid)."""
        nx, ny = self.grid_shape
        i = math.floor((float(xy[0]) - self.bounds[0]) / self.cell_m)
        j = math.floor((float(xy[1]) - self.bounds[1]) / self.cell_m)
        return min(max(i, 0), nx - 1), min(max(j, 0), ny - 1)

    def cell_centre(self, ij: tuple[int, int]) -> np.ndarray:
        """Centre (x, y) of grid cell ``ij``."""
        return np.array([self.bounds[0] + (ij[0] + 0.5) * self.cell_m,
                         self.bounds[1] + (ij[1] + 0.5) * self.cell_m])

    @property
    def start_xy(self) -> np.ndarray:
        """The helicopter's position at every episode's start: the centre of the start cell."""
        return self.cell_centre(self.cell_of(self.agent_start))


@dataclass(frozen=True)
class Region:
    """The part of a scenario's geometry the mission needs: region, obstacles, step length."""

    bounds: Box
    dt_s: float
    obstacles: tuple[Box, ...] = ()
    grid_n: int = 20


#: 10 square miles (§3.2.3) → a 5089 m square
CITY_SIDE_M = float(math.sqrt(10.0) * MILE_M)

#: the scenarios' regions; the target generators (in the simulator) use the same boxes
REGIONS: dict[str, Region] = {
    "corridor": Region((-50.0, 0.0, 1050.0, 400.0), 10.0),
    "blocks": Region((0.0, 0.0, 1200.0, 800.0), 10.0, ((400.0, 250.0, 800.0, 550.0),)),
    "city": Region((0.0, 0.0, CITY_SIDE_M, CITY_SIDE_M), 30.0, grid_n=20),
}
#: where the BLOCKS targets enter (the right opening); the helicopter starts near it
BLOCKS_ENTRY = (1150.0, 400.0)


def _corridor(r: Region, info: str | None, n_targets: int | None) -> MissionConfig:
    b, cell = r.bounds, 50.0
    info = info or "full"
    r_obs = math.inf if info == "full" else 5 * cell
    start = (0.5 * (b[0] + b[2]), b[3] - cell)  # beside the corridor, half-way along
    return MissionConfig("corridor", b, cell, r.dt_s, cell, r_obs, n_targets or 1, info,
                         InterceptTrackReward(cell, r_obs, track_bonus=0.0), start,
                         max_steps=60)


def _blocks(r: Region, info: str | None, n_targets: int | None) -> MissionConfig:
    b, cell = r.bounds, 50.0
    info = info or "partial"
    r_obs = 5 * cell if info == "partial" else math.inf
    sx, sy = BLOCKS_ENTRY
    start = (min(sx, b[2] - cell), sy + 3.5 * cell)
    return MissionConfig("blocks", b, cell, r.dt_s, cell, r_obs, n_targets or 3, info,
                         InterceptTrackReward(cell, r_obs), start, max_steps=60,
                         obstacles=r.obstacles)


def _city(r: Region, info: str | None, n_targets: int | None) -> MissionConfig:
    b = r.bounds
    cell = (b[2] - b[0]) / r.grid_n
    info = info or "full"
    centre = (0.5 * (b[0] + b[2]), 0.5 * (b[1] + b[3]))
    if info == "full":
        return MissionConfig("city", b, cell, r.dt_s, cell / 2, math.inf, n_targets or 1,
                             info, GridShareReward(cell, (b[0], b[1])), centre, max_steps=80,
                             altitude_m=150.0)
    r_int, r_obs = 0.25 * MILE_M, 1.5 * MILE_M
    return MissionConfig("city", b, cell, r.dt_s, r_int, r_obs, n_targets or 3, info,
                         InterceptTrackReward(r_int, r_obs), centre, max_steps=80,
                         alert_network=True, altitude_m=150.0)


_BUILDERS = {"corridor": _corridor, "blocks": _blocks, "city": _city}
SCENARIO_NAMES = tuple(sorted(_BUILDERS))


def mission_config(name: str, info: str | None = None, n_targets: int | None = None,
                   **overrides: Any) -> MissionConfig:
    """The mission definition of scenario ``name`` (table in the module docstring).

    ``info`` overrides full/partial (``city`` with ``info="partial"`` is §3.3.3's city);
    ``overrides`` replace any :class:`MissionConfig` field. ValueError for an unknown name.
    """
    build = _BUILDERS.get(name)
    if build is None:
        raise ValueError(f"unknown scenario {name!r}; choose from {', '.join(SCENARIO_NAMES)}")
    cfg = build(REGIONS[name], info, n_targets)
    return replace(cfg, **overrides) if overrides else cfg
