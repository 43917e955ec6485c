"""A single-instance Gymnasium environment over a rig's batch equations.

The chapter-5 rigs write their dynamics once, on batches of states
(:class:`~firmware_sim.rigs.rollout.BatchDynamics`: ``reset``, ``step``, ``observe``), for
vectorised rollouts. :class:`BatchEnv` runs the same three functions with a batch of one, so
the Gymnasium environment a user steps and the rollouts that give a policy's true return
share every equation (testing one tests the other). The chapter-6 rigs do the same with
:class:`~firmware_sim.rigs.vector_rig.VectorRig`, which also owns their horizon.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from firmware_sim.rigs.rollout import BatchDynamics


class BatchEnv(gym.Env):
    """Base class: subclasses set ``observation_space`` and ``action_space`` and implement
    :meth:`batch_dynamics`; ``reset`` and ``step`` draw from the environment's
    ``np_random``, so ``reset(seed=)`` fixes the episode."""

    metadata: dict[str, Any] = {"render_modes": []}

    def batch_dynamics(self) -> BatchDynamics:
        """This environment's equations on batches (with its start rule)."""
        raise NotImplementedError

    def _action_row(self, action: Any) -> np.ndarray:
        """``action`` as a batch of one, validated against the action space."""
        if isinstance(self.action_space, gym.spaces.Discrete):
            if not self.action_space.contains(int(action)):
                raise ValueError(f"action {action!r} not in {self.action_space}")
            return np.array([int(action)])
        a = np.asarray(action, dtype=float).reshape(1)
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action {action!r} is not finite")
        return a

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed, options=options)
        dyn = self.batch_dynamics()
        self._state = dyn.reset(1, self.np_random)[0]
        return dyn.observe(self._state[None], self.np_random)[0], {}

    def step(self, action):
        dyn = self.batch_dynamics()
        nxt, rew, done = dyn.step(self._state[None], self._action_row(action), self.np_random)
        self._state = nxt[0]
        obs = dyn.observe(self._state[None], self.np_random)[0]
        return obs, float(rew[0]), bool(done[0]), False, {}
