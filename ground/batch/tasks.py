"""The three chapter-5 tasks as the learner knows them: grids, actions, reward, terminal set.

The thesis assumes the reward and the start are known (§5.1, footnote 2); only the dynamics
are learned. These are the learner's own statements of the tasks of §5.3 (the simulated
rigs live elsewhere and are never imported here). Grids are the thesis's (§5.3.1-5.3.3); the
grid ranges, which the thesis does not give, are our choices.
"""

from __future__ import annotations

import numpy as np

from ground.batch.grid import Grid
from ground.batch.planning import Task

PSI_MAX = np.pi / 15

#: mountain car: x from the left wall of the second valley (-π/2 - 2π/3) to 0.6, |ẋ| ≤ 0.07
MC_X_MIN = -np.pi / 2 - 2 * np.pi / 3
MC_X_MAX = 0.6
MC_V_MAX = 0.07
MC_GOAL = 0.5
MC_FORCE = 0.001


def mountain_car_task(shape: tuple[int, int] = (500, 250), horizon: int = 500) -> Task:
    """§5.3.1: -1 per step, goal x ≥ 0.5, actions ±0.001 (labels 0, 1), 500×250 grid."""

    def reward(s: np.ndarray, s_next: np.ndarray) -> np.ndarray:
        return -np.ones(len(s))

    def terminal(s_next: np.ndarray) -> np.ndarray:
        return s_next[:, 0] >= MC_GOAL

    grid = Grid((MC_X_MIN, -MC_V_MAX), (MC_X_MAX, MC_V_MAX), tuple(shape))
    return Task(grid, (-MC_FORCE, MC_FORCE), reward, terminal, horizon, True, -1.0)


def _upright_reward(quadratic: bool, psi_index: int, terminal):
    """ρ(s') = 1 - (ψ/ψ_max)² or 1 - |ψ|/ψ_max, and 0 when s' ends the episode."""

    def reward(s: np.ndarray, s_next: np.ndarray) -> np.ndarray:
        psi = s_next[:, psi_index]
        r = 1.0 - (psi / PSI_MAX) ** 2 if quadratic else 1.0 - np.abs(psi) / PSI_MAX
        return np.where(terminal(s_next), 0.0, r)

    return reward


def cartpole_task(shape: tuple[int, int, int] = (50, 30, 30), horizon: int = 500) -> Task:
    """§5.3.2: state (ψ, ẋ, ψ̇), reward 1 - |ψ|/(π/15), fallen at |ψ| > π/15, actions ±5 N.

    Grid ranges (ours): ψ ∈ ±π/15, ẋ ∈ ±2 m/s, ψ̇ ∈ ±3 rad/s.
    """

    def terminal(s_next: np.ndarray) -> np.ndarray:
        return np.abs(s_next[:, 0]) > PSI_MAX

    grid = Grid((-PSI_MAX, -2.0, -3.0), (PSI_MAX, 2.0, 3.0), tuple(shape))
    return Task(grid, (-5.0, 5.0), _upright_reward(False, 0, terminal), terminal, horizon, True,
                0.0)


HYDRO_X_MAX = 0.3


def hydro_task(shape: tuple[int, int, int, int] = (7, 11, 11, 11), horizon: int = 500) -> Task:
    """§5.3.3: state (x, ψ, ẋ, ψ̇), actions {-1, -0.9, ..., 1}, quadratic cost.

    Our choices: reward 1 - (ψ/(π/15))² (0 once fallen), the episode also ends when the cart
    leaves ±0.3 m; grid x ∈ ±0.3 m, ψ ∈ ±π/15, ẋ ∈ ±0.5 m/s, ψ̇ ∈ ±2 rad/s.
    """

    def terminal(s_next: np.ndarray) -> np.ndarray:
        return (np.abs(s_next[:, 1]) > PSI_MAX) | (np.abs(s_next[:, 0]) > HYDRO_X_MAX)

    grid = Grid((-HYDRO_X_MAX, -PSI_MAX, -0.5, -2.0), (HYDRO_X_MAX, PSI_MAX, 0.5, 2.0),
                tuple(shape))
    actions = tuple(np.round(np.linspace(-1.0, 1.0, 21), 10))
    return Task(grid, actions, _upright_reward(True, 1, terminal), terminal, horizon, False, 0.0)


#: ice and concrete (§5.4.2): the learner's copy of the layout (our choice; see the rig)
ICE_GOAL_X1 = 0.95
ICE_PIT_X1 = (0.2, 0.8)
ICE_PIT_X2 = 0.12


def ice_pit(s: np.ndarray) -> np.ndarray:
    """The pits: south of the world, and the field on the ice above the concrete strip."""
    field = (s[:, 0] >= ICE_PIT_X1[0]) & (s[:, 0] <= ICE_PIT_X1[1]) & (s[:, 1] >= ICE_PIT_X2)
    return (s[:, 1] < 0.0) | field


def ice_task(shape: tuple[int, int] = (41, 45), horizon: int = 100) -> Task:
    """§5.4.2: -1 per action, -100 in a pit, the episode ends in a pit or at x1 ≥ 0.95.

    Grid (ours): x1 ∈ [0, 1], x2 ∈ [-0.1, 1]; actions 0 = up, 1 = right; horizon 100.
    """

    def reward(s: np.ndarray, s_next: np.ndarray) -> np.ndarray:
        return np.where(ice_pit(s_next), -100.0, -1.0)

    def terminal(s_next: np.ndarray) -> np.ndarray:
        return ice_pit(s_next) | (s_next[:, 0] >= ICE_GOAL_X1 - 1e-9)

    grid = Grid((0.0, -0.1), (1.0, 1.0), tuple(shape))
    return Task(grid, (0.0, 1.0), reward, terminal, horizon, True, -100.0)
