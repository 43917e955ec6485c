"""Vectorised rollouts of a rig: many true episodes at once, for a policy's real return."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

BatchPolicy = Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True)
class BatchDynamics:
    """A rig's dynamics on batches of internal states.

    ``reset(n, rng)`` draws n start states; ``step(state, action, rng)`` returns
    ``(next_state, reward, terminated)``; ``observe(state, rng)`` maps internal states to what
    the sensors report (the identity for fully observed rigs).
    """

    reset: Callable[[int, np.random.Generator], np.ndarray]
    step: Callable[[np.ndarray, np.ndarray, np.random.Generator],
                   tuple[np.ndarray, np.ndarray, np.ndarray]]
    observe: Callable[[np.ndarray, np.random.Generator], np.ndarray]


def rollout_returns(dyn: BatchDynamics, policy: BatchPolicy, n_episodes: int, horizon: int,
                    seed: int, gamma: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Returns and lengths of ``n_episodes`` real episodes.

    The return is Σ_{t<T} γ^t r_t; with the default γ = 1 it is the undiscounted return of
    eq. 2.3 that chapter 5 uses (γ < 1 is for comparing with discounted estimators such as
    fitted-Q evaluation). Every episode runs until it terminates or for ``horizon`` steps;
    all run side by side.
    """
    rng = np.random.default_rng(seed)
    state = dyn.reset(n_episodes, rng)
    returns = np.zeros(n_episodes)
    lengths = np.zeros(n_episodes, dtype=np.int64)
    alive = np.ones(n_episodes, dtype=bool)
    weight = 1.0
    for _ in range(horizon):
        idx = np.flatnonzero(alive)
        if idx.size == 0:
            break
        act = np.asarray(policy(dyn.observe(state[idx], rng)))
        nxt, rew, term = dyn.step(state[idx], act, rng)
        state[idx] = nxt
        returns[idx] += weight * rew
        weight *= gamma
        lengths[idx] += 1
        alive[idx[term]] = False
    return returns, lengths
