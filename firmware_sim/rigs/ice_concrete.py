"""The ice-and-concrete world of thesis §5.4.2 (Figs. 5-6 to 5-8).

A 2-D world (x1, x2) ∈ [0, 1]²; actions 0 = up (+0.1 in x2) and 1 = right (+0.1 in x1).
Below the discontinuity x2 = 0.1 is concrete, where the actions do exactly that; above it is
ice, where the agent also slides south by ``slide`` (the knob; default 0.05). Deterministic.
Reward -1 per action and -100 for falling into a pit; the episode ends in a pit or at the goal.

The thesis gives the layout only as a picture; ours (our choice): start (0.05, 0.05) in the
middle of the concrete strip; goal x1 ≥ 0.95; pits south of the world (x2 < 0) and a pit field
on the ice just above the strip for 0.2 ≤ x1 ≤ 0.8 and x2 ≥ 0.12, so the good route runs
along the concrete and a model that believes "right" slides south on the concrete (a GP
smoothing the discontinuity) is lured off it. ``start="uniform"`` draws starts uniformly over
the world (the thesis's data start "randomly in a state"); starts in a pit are redrawn.
"""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from firmware_sim.rigs.batch_env import BatchEnv
from firmware_sim.rigs.rollout import BatchDynamics


@dataclass(frozen=True)
class IceParams:
    """Layout and step sizes (all our choices; see the module docstring)."""

    step: float = 0.1
    slide: float = 0.05
    ice_from: float = 0.1
    goal_x1: float = 0.95
    pit_x1: tuple[float, float] = (0.2, 0.8)
    pit_x2: float = 0.12
    start: tuple[float, float] = (0.05, 0.05)


def in_pit(p: IceParams, s: np.ndarray) -> np.ndarray:
    x1, x2 = s[:, 0], s[:, 1]
    field = (x1 >= p.pit_x1[0]) & (x1 <= p.pit_x1[1]) & (x2 >= p.pit_x2)
    return (x2 < 0.0) | field


def step_batch(p: IceParams, state: np.ndarray,
               action: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One move for states (n, 2) and actions (n,) in {0 = up, 1 = right}."""
    a = np.asarray(action)
    ice = state[:, 1] >= p.ice_from
    d1 = np.where(a == 1, p.step, 0.0)
    d2 = np.where(a == 0, p.step, 0.0) - np.where(ice, p.slide, 0.0)
    nxt = np.column_stack([np.minimum(state[:, 0] + d1, 1.0), np.minimum(state[:, 1] + d2, 1.0)])
    pit = in_pit(p, nxt)
    goal = (nxt[:, 0] >= p.goal_x1 - 1e-9) & ~pit
    return nxt, np.where(pit, -100.0, -1.0), pit | goal


def reset_batch(p: IceParams, n: int, rng: np.random.Generator,
                start: str = "fixed") -> np.ndarray:
    if start == "fixed":
        return np.tile(np.asarray(p.start, dtype=float), (n, 1))
    s = rng.uniform(0.0, 1.0, (n, 2))
    bad = in_pit(p, s) | (s[:, 0] >= p.goal_x1 - 1e-9)
    while bad.any():
        s[bad] = rng.uniform(0.0, 1.0, (int(bad.sum()), 2))
        bad = in_pit(p, s) | (s[:, 0] >= p.goal_x1 - 1e-9)
    return s


def dynamics(p: IceParams, start: str = "fixed") -> BatchDynamics:
    """The world's moves for vectorised rollouts (from the fixed start by default)."""
    return BatchDynamics(reset=lambda n, rng: reset_batch(p, n, rng, start),
                         step=lambda s, a, rng: step_batch(p, s, a),
                         observe=lambda s, rng: s.copy())


class IceConcreteEnv(BatchEnv):
    """Gymnasium env of the world: observation (x1, x2), actions 0 = up, 1 = right."""

    def __init__(self, slide: float = 0.05, start: str = "fixed") -> None:
        if not 0 <= slide < 1:
            raise ValueError(f"slide must lie in [0, 1), got {slide}")
        if start not in ("fixed", "uniform"):
            raise ValueError(f"start must be 'fixed' or 'uniform', got {start!r}")
        self.params = IceParams(slide=float(slide))
        self.start = start
        self.observation_space = gym.spaces.Box(np.array([0.0, -1.0]), np.ones(2),
                                                dtype=np.float64)
        self.action_space = gym.spaces.Discrete(2)
        self._state = np.zeros(2)

    def batch_dynamics(self) -> BatchDynamics:
        return dynamics(self.params, self.start)
