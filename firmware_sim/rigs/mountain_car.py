"""Mountain car with a rock and a second valley (thesis §5.3.1, Fig. 5-3).

Dynamics (§5.3.1), with the hill term of the valley the car is in::

    ẋ_{t+1} = ẋ_t + a_t + θ1 cos(θ2 x_t),     a_t ∈ {-0.001, +0.001}
    x_{t+1} = x_t + ẋ_{t+1}

Right valley θ1 = -0.0025, θ2 = 3 (the standard car); left valley θ1 = -0.01, θ2 = 3. A rock
at x = 0.25 slows the car by ``rock_c`` (the misspecification knob c) each time it crosses it.
Reward -1 per step, the episode ends at the goal x ≥ 0.5 or after 500 steps (the time limit
of the registered id). Start x ~ U[-π/6 - 0.1, -π/6 + 0.1], ẋ = 0.

Choices where the thesis gives no value (recorded in results JSON by the harness):

* update order: the velocity first, then the position with the new velocity (the classic
  car of Sutton & Barto, rlpy and Gymnasium; the thesis prints x_{t+1} = x_t + ẋ_t);
* the left valley is the standard hill's next period: it begins at the standard left hilltop
  x = -π/2 and the left wall is the next hilltop x = -π/2 - 2π/3; |ẋ| ≤ 0.07; at the left
  wall the velocity is zeroed (as at -1.2 in the standard car);
* the rock: when x_t and x_{t+1} lie on different sides of 0.25 the speed drops by c toward
  zero, ẋ ← sign(ẋ) max(|ẋ| - c, 0);
* ``start="uniform"`` draws starts uniformly over the whole state box: random-policy data
  from the thesis's start would never leave the right valley, but the thesis's ML fit is
  biased by left-valley data, so the data must visit it.
"""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from firmware_sim.rigs.batch_env import BatchEnv
from firmware_sim.rigs.rollout import BatchDynamics

LEFT_HILLTOP = -np.pi / 2


@dataclass(frozen=True)
class MountainCarParams:
    """The rig's constants (thesis §5.3.1; see the module docstring for our choices)."""

    rock_c: float = 0.0
    rock_x: float = 0.25
    theta1_right: float = -0.0025
    theta1_left: float = -0.01
    theta2: float = 3.0
    force: float = 0.001
    x_min: float = LEFT_HILLTOP - 2 * np.pi / 3
    x_max: float = 0.6
    v_max: float = 0.07
    goal: float = 0.5
    start_center: float = -np.pi / 6
    start_half_width: float = 0.1


def step_batch(p: MountainCarParams, state: np.ndarray,
               action: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One step for a batch of states (n, 2) and action labels (n,) in {0, 1}."""
    x, v = state[:, 0], state[:, 1]
    a = np.where(np.asarray(action) == 1, p.force, -p.force)
    theta1 = np.where(x < LEFT_HILLTOP, p.theta1_left, p.theta1_right)
    # ẋ_{t+1} = ẋ_t + a_t + θ1 cos(θ2 x_t)
    v_new = np.clip(v + a + theta1 * np.cos(p.theta2 * x), -p.v_max, p.v_max)
    # x_{t+1} = x_t + ẋ_{t+1}
    x_new = x + v_new
    crossed = (x - p.rock_x) * (x_new - p.rock_x) < 0
    v_new = np.where(crossed, np.sign(v_new) * np.maximum(np.abs(v_new) - p.rock_c, 0.0), v_new)
    wall = x_new <= p.x_min
    x_new = np.where(wall, p.x_min, np.minimum(x_new, p.x_max))
    v_new = np.where(wall, 0.0, v_new)
    done = x_new >= p.goal
    return np.stack([x_new, v_new], axis=1), -np.ones(len(x)), done


def reset_batch(p: MountainCarParams, n: int, rng: np.random.Generator,
                start: str = "thesis") -> np.ndarray:
    """Start states: the thesis's start interval, or uniform over the state box."""
    if start == "uniform":
        return np.stack([rng.uniform(p.x_min, p.goal, n), rng.uniform(-p.v_max, p.v_max, n)],
                        axis=1)
    x = rng.uniform(p.start_center - p.start_half_width, p.start_center + p.start_half_width, n)
    return np.stack([x, np.zeros(n)], axis=1)


def dynamics(p: MountainCarParams, start: str = "thesis") -> BatchDynamics:
    """The true dynamics for vectorised rollouts (from the thesis's start by default)."""
    return BatchDynamics(reset=lambda n, rng: reset_batch(p, n, rng, start),
                         step=lambda s, a, rng: step_batch(p, s, a),
                         observe=lambda s, rng: s.copy())


class MountainCarRockEnv(BatchEnv):
    """Gymnasium env of the rig: observation (x, ẋ), actions 0 = -0.001, 1 = +0.001."""

    def __init__(self, rock_c: float = 0.0, start: str = "thesis") -> None:
        if rock_c < 0 or not np.isfinite(rock_c):
            raise ValueError(f"rock_c must be finite and >= 0, got {rock_c}")
        if start not in ("thesis", "uniform"):
            raise ValueError(f"start must be 'thesis' or 'uniform', got {start!r}")
        self.params = MountainCarParams(rock_c=float(rock_c))
        self.start = start
        p = self.params
        self.observation_space = gym.spaces.Box(np.array([p.x_min, -p.v_max]),
                                                np.array([p.x_max, p.v_max]), dtype=np.float64)
        self.action_space = gym.spaces.Discrete(2)
        self._state = np.zeros(2)

    def batch_dynamics(self) -> BatchDynamics:
        return dynamics(self.params, self.start)
