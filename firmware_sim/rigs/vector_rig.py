"""A Gymnasium environment whose dynamics are written once, for a batch of states.

The chapter-6 rigs (:mod:`firmware_sim.rigs.toy1d`, :mod:`firmware_sim.rigs.pendulum`,
:mod:`firmware_sim.rigs.intruder`) define their equations as vectorised ``reset_batch`` /
``step_batch`` on arrays of shape ``(n, d_s)``; :class:`VectorRig` turns them into an ordinary
single-instance ``gymnasium.Env`` (``n = 1``), and :meth:`VectorRig.dynamics` hands them to
:func:`firmware_sim.rigs.rollout.rollout_returns`, which runs many real episodes at once (the
"true return" of a policy, thesis §6.2). Both paths call the same equations, so testing one
tests the other.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from firmware_sim.rigs.rollout import BatchDynamics


class VectorRig(gym.Env):
    """Base class: subclasses set ``observation_space``, ``action_space``, ``horizon`` and
    implement :meth:`reset_batch` and :meth:`step_batch`.

    The reward returned by a step is ρ of the state reached (thesis eq. 6.1: the return sums
    ρ(m(s_t, a_t, w_t)) over t = 0..T−1), so a T-step episode's return is the thesis's return
    when ρ(s_0) = 0; every rig here starts where ρ is zero or adds nothing at s_0.
    """

    metadata: dict[str, Any] = {"render_modes": []}
    horizon: int

    def reset_batch(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """``n`` start states, shape ``(n, d_s)``."""
        raise NotImplementedError

    def step_batch(
        self, states: np.ndarray, actions: np.ndarray, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One step for every row: ``(next_states, rewards, terminated)``."""
        raise NotImplementedError

    def clip_actions(self, actions: np.ndarray) -> np.ndarray:
        """Actions clipped to the action space (shape ``(n, d_a)``)."""
        space = self.action_space
        a = np.asarray(actions, dtype=float).reshape(-1, space.shape[0])
        return np.clip(a, space.low, space.high)

    def dynamics(self) -> BatchDynamics:
        """The batch equations for :func:`firmware_sim.rigs.rollout.rollout_returns`
        (fully observed: the observation is the state)."""
        return BatchDynamics(reset=self.reset_batch, step=self.step_batch,
                             observe=lambda s, rng: s)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._state = self.reset_batch(1, self.np_random)[0]
        self._t = 0
        return self._state.copy(), {}

    def step(self, action):
        a = self.clip_actions(np.asarray(action, dtype=float))
        nxt, rew, term = self.step_batch(self._state[None, :], a, self.np_random)
        self._state = nxt[0]
        self._t += 1
        truncated = self._t >= self.horizon and not bool(term[0])
        return self._state.copy(), float(rew[0]), bool(term[0]), truncated, {}
