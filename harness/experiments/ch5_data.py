"""Batch data from a rig, many episodes side by side (the thesis's D, §5.3).

Stepping a Gymnasium env one transition at a time costs ~100 µs in Python; the rigs also
expose their dynamics on batches, so the harness logs all episodes at once. The result is the
same :class:`ground.batch.transitions.Transitions` (and, on request, the same Minari dataset)
that :func:`ground.batch.collect.collect` would give.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from firmware_sim.rigs.rollout import BatchDynamics
from ground.batch.transitions import Episode, Transitions, write_minari

#: policy(observations (m, d), episode indices (m,), step t, rng) -> actions
DataPolicy = Callable[[np.ndarray, np.ndarray, int, np.random.Generator], np.ndarray]


def collect_batch(dyn: BatchDynamics, policy: DataPolicy, n_episodes: int, horizon: int,
                  seed: int, *, discrete: bool,
                  reset: Callable[[int, np.random.Generator], np.ndarray] | None = None
                  ) -> Transitions:
    """Log ``n_episodes`` episodes of at most ``horizon`` steps as flat transitions."""
    rng = np.random.default_rng(seed)
    state = (reset or dyn.reset)(n_episodes, rng)
    obs = dyn.observe(state, rng)
    alive = np.ones(n_episodes, dtype=bool)
    rows: list[tuple[np.ndarray, ...]] = []
    for t in range(horizon):
        idx = np.flatnonzero(alive)
        if idx.size == 0:
            break
        act = np.asarray(policy(obs[idx], idx, t, rng))
        nxt, rew, term = dyn.step(state[idx], act, rng)
        nobs = dyn.observe(nxt, rng)
        rows.append((obs[idx], act, rew, nobs, term, idx))
        state[idx] = nxt
        obs[idx] = nobs
        alive[idx[term]] = False
    cols = [np.concatenate([r[k] for r in rows]) for k in range(6)]
    order = np.argsort(cols[5], kind="stable")  # episode by episode, steps in order
    return Transitions(*(c[order] for c in cols[:5]), discrete, cols[5][order])


def to_episodes(data: Transitions) -> list[Episode]:
    """Split episode-ordered transitions back into episodes (for writing Minari)."""
    cuts = np.flatnonzero(np.diff(data.episode_ids)) + 1
    out = []
    for rows in np.split(np.arange(len(data)), cuts):
        obs = np.vstack([data.observations[rows], data.next_observations[rows[-1:]]])
        out.append(Episode(obs, data.actions[rows], data.rewards[rows],
                           bool(data.terminals[rows[-1]]), not bool(data.terminals[rows[-1]])))
    return out


def save_minari(data: Transitions, dataset_id: str, env_id: str, root: Path | None) -> None:
    """Write the data as the Minari dataset ``dataset_id`` of the registered rig ``env_id``."""
    write_minari(to_episodes(data), dataset_id, env_id, root=root)


def random_discrete(n_actions: int) -> DataPolicy:
    """The thesis's uniformly random policy over action labels (§5.3.1, §5.3.2)."""
    return lambda obs, idx, t, rng: rng.integers(0, n_actions, len(obs))
