"""Log episodes from any Gymnasium environment (the thesis's batch data D, §5.1.1).

The thesis collects data with uniformly random policies (§5.3.1, §5.3.2) or poor hand-made
controllers (§5.3.3); here a policy is any callable ``policy(observation, rng) -> action``
and ``None`` means uniformly random over the environment's action space.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import numpy as np

from ground.batch.transitions import Episode, Transitions, write_minari
from kestrel.cli import InputError

Policy = Callable[[np.ndarray, np.random.Generator], object]


def _make(env: gym.Env | str) -> gym.Env:
    if isinstance(env, gym.Env):
        return env
    try:
        return gym.make(env)
    except gym.error.Error as exc:
        raise InputError(f"collect: unknown environment {env!r}: {exc}") from None


def collect_episodes(env: gym.Env | str, policy: Policy | None, n_episodes: int, seed: int,
                     max_steps: int | None = None) -> list[Episode]:
    """Run ``n_episodes`` episodes and return them.

    Episode k is reset with its own seed drawn from ``SeedSequence(seed)`` (recorded in
    :attr:`Episode.seed`), and the policy's random generator is seeded from the same sequence,
    so a run is reproducible episode by episode. An episode ends when the environment
    terminates or truncates it, or after ``max_steps`` steps (a truncation).
    """
    if n_episodes < 1:
        raise InputError(f"collect: n_episodes must be >= 1, got {n_episodes}")
    if max_steps is not None and max_steps < 1:
        raise InputError(f"collect: max_steps must be >= 1, got {max_steps}")
    env = _make(env)
    seq = np.random.SeedSequence(seed)
    ep_seeds = seq.generate_state(n_episodes, dtype=np.uint32)
    rng = np.random.default_rng(seq.spawn(1)[0])
    env.action_space.seed(int(rng.integers(2**31)))
    episodes = []
    for k in range(n_episodes):
        obs, _ = env.reset(seed=int(ep_seeds[k]))
        observations, actions, rewards = [np.asarray(obs, dtype=float)], [], []
        terminated = truncated = False
        while not (terminated or truncated):
            a = env.action_space.sample() if policy is None else policy(observations[-1], rng)
            obs, r, terminated, truncated, _ = env.step(a)
            observations.append(np.asarray(obs, dtype=float))
            actions.append(np.asarray(a))
            rewards.append(float(r))
            if max_steps is not None and len(rewards) >= max_steps:
                truncated = truncated or not terminated
        episodes.append(Episode(np.stack(observations), np.stack(actions), np.asarray(rewards),
                                bool(terminated), bool(truncated), int(ep_seeds[k])))
    return episodes


def collect(env: gym.Env | str, policy: Policy | None, n_episodes: int, seed: int,
            max_steps: int | None = None, *, dataset_id: str | None = None,
            root: Path | None = None) -> Transitions:
    """Collect episodes (see :func:`collect_episodes`) as flat :class:`Transitions`.

    With ``dataset_id`` the episodes are also written as a Minari dataset (under ``root``).
    """
    env = _make(env)
    episodes = collect_episodes(env, policy, n_episodes, seed, max_steps)
    if dataset_id is not None:
        write_minari(episodes, dataset_id, env, root=root)
    discrete = isinstance(env.action_space, gym.spaces.Discrete)
    return Transitions.from_episodes(episodes, discrete)
