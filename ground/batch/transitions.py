"""Batch data as flat transition arrays, read from and written to Minari datasets.

The thesis's data set D = {(s_i, a_i, s'_i)} (§5.1.1, re-indexed episodes of §5.2.1) is stored
here as one row per one-step transition, with the reward of the step and whether s' ended the
episode. Minari (Farama's offline-RL format) is the on-disk form, so a user's own Minari
datasets are data sources as good as the ones :mod:`ground.batch.collect` writes.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import gymnasium as gym
import numpy as np

from kestrel.cli import InputError


@dataclass(frozen=True)
class Episode:
    """One logged episode: ``observations`` has one row more than ``actions``/``rewards``."""

    observations: np.ndarray  # (T+1, d_s)
    actions: np.ndarray  # (T,) int or (T, d_a) float
    rewards: np.ndarray  # (T,)
    terminated: bool
    truncated: bool
    seed: int | None = None

    def __len__(self) -> int:
        return len(self.rewards)


def _fail(msg: str) -> None:
    raise InputError(f"transitions: {msg}")


@dataclass(frozen=True)
class Transitions:
    """Flat one-step transitions (s, a, r, s', terminal), one row each.

    ``discrete`` says whether ``actions`` are integer labels of shape (N,) (a finite action
    set, as in mountain car and cart-pole) or real vectors of shape (N, d_a). ``terminals[i]``
    is true when ``next_observations[i]`` ended its episode (goal reached, pole fallen); a
    transition cut by a time limit is not terminal. ``episode_ids`` (optional) numbers the
    episode each row came from, so data can be subset by episode. Construction validates
    shapes and finiteness and raises :class:`kestrel.cli.InputError` with one line.
    """

    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    next_observations: np.ndarray
    terminals: np.ndarray
    discrete: bool
    episode_ids: np.ndarray | None = field(default=None)

    def __post_init__(self) -> None:
        obs = np.asarray(self.observations, dtype=float)
        nxt = np.asarray(self.next_observations, dtype=float)
        if obs.ndim != 2:
            _fail(f"observations must be (N, d_s), got shape {obs.shape}")
        n = obs.shape[0]
        if nxt.shape != obs.shape:
            _fail(f"next_observations shape {nxt.shape} != observations shape {obs.shape}")
        act = np.asarray(self.actions)
        if self.discrete:
            if act.shape != (n,):
                _fail(f"discrete actions must be (N,) = ({n},), got shape {act.shape}")
            if n and not np.all(np.equal(np.mod(act, 1), 0)):
                _fail("discrete actions must be integers")
            act = act.astype(np.int64)
        else:
            act = np.asarray(act, dtype=float)
            if act.ndim == 1:
                act = act[:, None]
            if act.ndim != 2 or act.shape[0] != n:
                _fail(f"continuous actions must be (N, d_a) with N = {n}, got {act.shape}")
        rew = np.asarray(self.rewards, dtype=float)
        term = np.asarray(self.terminals)
        if rew.shape != (n,):
            _fail(f"rewards must be (N,) = ({n},), got shape {rew.shape}")
        if term.shape != (n,):
            _fail(f"terminals must be (N,) = ({n},), got shape {term.shape}")
        for name, arr in (("observations", obs), ("next_observations", nxt),
                          ("actions", act), ("rewards", rew)):
            if not np.all(np.isfinite(arr)):
                _fail(f"{name} contain NaN or infinite values")
        object.__setattr__(self, "observations", obs)
        object.__setattr__(self, "next_observations", nxt)
        object.__setattr__(self, "actions", act)
        object.__setattr__(self, "rewards", rew)
        object.__setattr__(self, "terminals", term.astype(bool))
        if self.episode_ids is not None:
            ids = np.asarray(self.episode_ids, dtype=np.int64)
            if ids.shape != (n,):
                _fail(f"episode_ids must be (N,) = ({n},), got shape {ids.shape}")
            object.__setattr__(self, "episode_ids", ids)

    def __len__(self) -> int:
        return self.observations.shape[0]

    @property
    def state_dim(self) -> int:
        return self.observations.shape[1]

    @property
    def n_episodes(self) -> int:
        """Number of distinct episodes (0 when episode ids are unknown)."""
        return 0 if self.episode_ids is None else int(np.unique(self.episode_ids).size)

    def subset(self, mask: np.ndarray) -> Transitions:
        """The rows selected by a boolean mask or an index array."""
        ids = None if self.episode_ids is None else self.episode_ids[mask]
        return Transitions(self.observations[mask], self.actions[mask], self.rewards[mask],
                           self.next_observations[mask], self.terminals[mask], self.discrete,
                           ids)

    def previous_actions(self, k: int, pad: float = 0.0) -> np.ndarray:
        """The k actions before each row's action in its episode, newest first: (N, k·d_a).

        Row i at step t of its episode gets (a_{t-1}, ..., a_{t-k}); steps before the episode's
        start are ``pad`` (a rig at rest before its first command; our choice). Discrete labels
        are returned as numbers. Needs ``episode_ids`` with each episode's rows consecutive and
        in time order (s'_i = s_{i+1} inside an episode), as :meth:`from_episodes` writes them.
        """
        if k < 0:
            _fail(f"the action history length must be >= 0, got {k}")
        act = self.actions.reshape(len(self), -1).astype(float)
        if k == 0:
            return np.empty((len(self), 0))
        ids = self.episode_ids
        if ids is None:
            _fail("an action history needs episode_ids")
        same = ids[1:] == ids[:-1]
        starts = np.flatnonzero(np.r_[True, ~same])
        if np.unique(ids[starts]).size != starts.size or not np.allclose(
                self.next_observations[:-1][same], self.observations[1:][same]):
            _fail("an action history needs each episode's rows consecutive and in time order")
        pos = np.arange(len(self)) - np.repeat(starts, np.diff(np.r_[starts, len(self)]))
        out = np.full((len(self), k, act.shape[1]), float(pad))
        for j in range(1, k + 1):
            ok = pos >= j
            out[ok, j - 1] = act[np.flatnonzero(ok) - j]
        return out.reshape(len(self), -1)

    def first_episodes(self, n: int) -> Transitions:
        """The transitions of the first ``n`` episodes (by episode id order)."""
        if self.episode_ids is None:
            _fail("first_episodes needs episode_ids")
        keep = np.unique(self.episode_ids)[:n]
        return self.subset(np.isin(self.episode_ids, keep))

    @classmethod
    def from_episodes(cls, episodes: Sequence[Episode], discrete: bool) -> Transitions:
        """Flatten logged episodes; row i of episode k is (s_i, a_i, r_i, s_{i+1})."""
        if not episodes:
            _fail("no episodes")
        obs, act, rew, nxt, term, ids = [], [], [], [], [], []
        for k, ep in enumerate(episodes):
            o = np.asarray(ep.observations, dtype=float)
            if o.ndim == 1:
                o = o[:, None]
            t = len(ep.rewards)
            if o.shape[0] != t + 1:
                _fail(f"episode {k}: {o.shape[0]} observations for {t} steps (need T+1)")
            obs.append(o[:-1])
            nxt.append(o[1:])
            act.append(np.asarray(ep.actions))
            rew.append(np.asarray(ep.rewards, dtype=float))
            done = np.zeros(t, dtype=bool)
            if t and ep.terminated:
                done[-1] = True
            term.append(done)
            ids.append(np.full(t, k))
        return cls(np.concatenate(obs), np.concatenate(act), np.concatenate(rew),
                   np.concatenate(nxt), np.concatenate(term), discrete, np.concatenate(ids))

    @classmethod
    def from_minari(cls, dataset) -> Transitions:
        """Flatten a :class:`minari.MinariDataset` (or a path to one) into transitions.

        Observations must be flat Box vectors; actions a Discrete label or a flat Box vector,
        and they must lie in the dataset's action space.
        """
        import minari

        if isinstance(dataset, (str, os.PathLike)):
            dataset = minari.MinariDataset(Path(dataset) / "data"
                                           if (Path(dataset) / "data").is_dir() else dataset)
        space = dataset.action_space
        discrete = isinstance(space, gym.spaces.Discrete)
        if not discrete and not isinstance(space, gym.spaces.Box):
            _fail(f"unsupported action space {space} (need Discrete or Box)")
        episodes = [Episode(np.asarray(e.observations), np.asarray(e.actions),
                            np.asarray(e.rewards), bool(e.terminations[-1]) if len(e) else False,
                            bool(e.truncations[-1]) if len(e) else False)
                    for e in dataset.iterate_episodes()]
        data = cls.from_episodes(episodes, discrete)
        _check_in_space(data.actions, space)
        return data


def _check_in_space(actions: np.ndarray, space: gym.Space) -> None:
    if isinstance(space, gym.spaces.Discrete):
        lo, hi = int(space.start), int(space.start + space.n - 1)
        bad = (actions < lo) | (actions > hi)
    else:
        low = np.broadcast_to(space.low.ravel(), actions.shape[1:])
        high = np.broadcast_to(space.high.ravel(), actions.shape[1:])
        if actions.shape[1] != low.size:
            _fail(f"actions have {actions.shape[1]} components, the space {space.shape}")
        bad = np.any((actions < low - 1e-9) | (actions > high + 1e-9), axis=1)
    if np.any(bad):
        i = int(np.flatnonzero(bad)[0])
        _fail(f"action {actions[i]!r} at row {i} lies outside the action space {space}")


@contextlib.contextmanager
def _datasets_root(root: Path | None) -> Iterator[None]:
    """Point Minari at ``root`` (its documented MINARI_DATASETS_PATH) for one call."""
    if root is None:
        yield
        return
    old = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(root)
    try:
        yield
    finally:
        if old is None:
            del os.environ["MINARI_DATASETS_PATH"]
        else:
            os.environ["MINARI_DATASETS_PATH"] = old


def write_minari(episodes: Sequence[Episode], dataset_id: str, env: gym.Env | str, *,
                 root: Path | None = None, author: str = "kestrel",
                 description: str | None = None):
    """Write logged episodes as the Minari dataset ``dataset_id`` and return it.

    ``root`` is the datasets directory (default: Minari's own, ``~/.minari/datasets`` or
    ``$MINARI_DATASETS_PATH``). An existing dataset of that id is never overwritten: Minari
    refuses and this raises :class:`InputError`.
    """
    import minari
    from minari.data_collector.episode_buffer import EpisodeBuffer

    if not episodes:
        _fail("no episodes to write")
    buffers = []
    for k, ep in enumerate(episodes):
        t = len(ep.rewards)
        term = np.zeros(t, dtype=bool)
        trunc = np.zeros(t, dtype=bool)
        if t:
            term[-1] = ep.terminated
            trunc[-1] = ep.truncated or not ep.terminated
        buffers.append(EpisodeBuffer(
            id=k, seed=ep.seed, observations=np.asarray(ep.observations, dtype=np.float32),
            actions=np.asarray(ep.actions), rewards=list(np.asarray(ep.rewards, dtype=float)),
            terminations=list(term), truncations=list(trunc), infos={}))
    with _datasets_root(root):
        try:
            return minari.create_dataset_from_buffers(
                dataset_id, buffers, env=env, eval_env=env, algorithm_name="kestrel logged policy",
                author=author, code_permalink="kestrel", author_email="kestrel@localhost",
                description=description or f"{len(buffers)} logged episodes")
        except ValueError as exc:
            raise InputError(f"minari: {exc}") from None


def load_minari(dataset_id: str, *, root: Path | None = None) -> Transitions:
    """Load the local Minari dataset ``dataset_id`` (under ``root`` if given) as transitions."""
    import minari

    with _datasets_root(root):
        try:
            ds = minari.load_dataset(dataset_id)
        except (FileNotFoundError, ValueError) as exc:
            raise InputError(f"minari: cannot load {dataset_id!r}: {exc}") from None
    return Transitions.from_minari(ds)
