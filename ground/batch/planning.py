"""Vectorised finite-horizon value iteration on a grid, and the greedy grid policy (§5.3).

A dynamics model enters as a successor function ``successor(states, action) -> next states``
(deterministic, as in §5.1: m(s, a, w) with the model's noise left out) or, for the tabular
model, as ready transition matrices. The task (known reward and terminal set, §5.1 footnote 2)
enters as :class:`Task`. Backups (eq. 2.7 with γ = 1)::

    Q_k(s, a) = Σ_s' P(s' | s, a) [ r(s, a, s') + (1 - terminal(s')) V_{k-1}(s') ]
    V_k(s)    = max_a Q_k(s, a),   V_0 = 0,   k = 1..T

P is built from the multilinear interpolation weights of the successor state over the grid,
one sparse matrix per action, so a backup is |A| sparse mat-vecs. The returned policy is the
greedy, time-invariant policy of the last backup (the thesis plans time-invariant policies,
§5.1 footnote 3). Our choice: stop before T when the greedy policy has changed on at most a
fraction ``tolerance`` (default 0.001) of the nodes for ``patience`` backups in a row (checked
every 5 backups; near-ties can flip forever); ``patience=0`` runs all T backups.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy import sparse

from ground.batch.grid import Grid
from kestrel.cli import InputError

Successor = Callable[[np.ndarray, int], np.ndarray]


@dataclass(frozen=True)
class Task:
    """What the learner knows of the problem: grid, actions, reward and terminal set.

    ``actions`` are the action values the planner chooses among; ``discrete`` says whether a
    policy should report their indices (a Discrete action space) or the values themselves.
    ``reward(s, s')`` and ``terminal(s')`` act on batches. ``reward_min`` is the lowest reward
    per step, used by the tabular model for state-action pairs the data never tried.
    """

    grid: Grid
    actions: tuple[float, ...]
    reward: Callable[[np.ndarray, np.ndarray], np.ndarray]
    terminal: Callable[[np.ndarray], np.ndarray]
    horizon: int
    discrete: bool
    reward_min: float


@dataclass(frozen=True)
class MDPMatrices:
    """Per action: transition matrix over nodes (rows may sum to < 1; the rest ends the
    episode) and the expected reward of the step from each node."""

    transitions: Sequence[sparse.csr_matrix]
    rewards: np.ndarray  # (A, S)


def model_matrices(task: Task, successor: Successor) -> MDPMatrices:
    """Transition matrices of a deterministic model on the task's grid (interpolated)."""
    nodes = task.grid.nodes()
    n = nodes.shape[0]
    mats, rew = [], np.empty((len(task.actions), n))
    for k in range(len(task.actions)):
        nxt = np.asarray(successor(nodes, k), dtype=float)
        if nxt.shape != nodes.shape or not np.all(np.isfinite(nxt)):
            raise InputError("planning: the model's successor states are not finite (S, d)")
        rew[k] = task.reward(nodes, nxt)
        idx, w = task.grid.interpolation(nxt)
        w = w * (~np.asarray(task.terminal(nxt), dtype=bool))[:, None]
        rows = np.repeat(np.arange(n), idx.shape[1])
        mats.append(sparse.csr_matrix((w.ravel(), (rows, idx.ravel())), shape=(n, n)))
    return MDPMatrices(mats, rew)


@dataclass(frozen=True)
class GridPolicy:
    """Greedy policy on the grid: the action of the nearest node (time-invariant)."""

    grid: Grid
    table: np.ndarray  # (S,) action indices
    actions: tuple[float, ...]
    discrete: bool
    values: np.ndarray  # (S,) V of the last backup

    def __call__(self, states: np.ndarray) -> np.ndarray:
        k = self.table[self.grid.nearest(states)]
        if self.discrete:
            return k
        return np.asarray(self.actions)[k][:, None]


def value_iteration(task: Task, mdp: MDPMatrices, *, patience: int = 30,
                    tolerance: float = 1e-3) -> GridPolicy:
    """Finite-horizon undiscounted value iteration (see the module docstring).

    Backups run in float32 (values are sums of at most T rewards; 7 digits suffice) with the
    A matrices stacked into one, so a backup is one sparse mat-vec and a max; the greedy
    table is read every 5 backups for the stopping rule and once at the end, with actions
    within 1e-3 of the best counted as ties that go to the lowest index (our choice).
    """
    n = task.grid.size
    n_act = len(task.actions)
    if mdp.rewards.shape != (n_act, n):
        raise InputError("planning: rewards must be (A, S)")
    stacked = sparse.vstack(mdp.transitions, format="csr").astype(np.float32)
    rewards = mdp.rewards.astype(np.float32)
    values = np.zeros(n, dtype=np.float32)
    table = np.zeros(n, dtype=np.int64)
    stable = 0
    check = 5
    for k in range(1, task.horizon + 1):
        # Q_k(s, a) = Σ_s' P(s'|s, a) [r + (1 - terminal(s')) V_{k-1}(s')]
        q = (stacked @ values).reshape(n_act, n)
        q += rewards
        if patience and k % check == 0:
            new_table = np.argmax(q, axis=0)
            changed = np.count_nonzero(new_table != table)
            stable = stable + check if changed <= tolerance * n else 0
            table = new_table
        values = q.max(axis=0)
        if patience and stable >= patience:
            break
    # ties (actions within 1e-3 of the best, e.g. where the model says the goal is out of
    # reach) go to the lowest action index, not to float32 rounding
    table = np.argmax(q >= q.max(axis=0) - 1e-3, axis=0)
    return GridPolicy(task.grid, table, task.actions, task.discrete, values.astype(float))


def plan(task: Task, successor: Successor, *, patience: int = 30) -> GridPolicy:
    """Value iteration for a deterministic model given by its successor function."""
    return value_iteration(task, model_matrices(task, successor), patience=patience)
