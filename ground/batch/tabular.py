"""The large tabular Markov model fitted by ML counts on the planning grid (§5.3, fn. 10).

Each logged transition is assigned to the grid node nearest to s and to s'; for every node and
action the ML estimate (eq. 2.6 for a multinomial) is P(s' | s, a) = n(s, a, s') / n(s, a), and
the reward of the step the mean logged reward. Transitions that ended an episode carry their
probability to "episode over" (value 0). Our choice for pairs (s, a) the data never tried: they
are absorbing with the task's lowest per-step reward (a pessimistic unknown), since ML leaves
them undefined.
"""

from __future__ import annotations

import numpy as np
from scipy import sparse

from ground.batch.planning import MDPMatrices, Task
from ground.batch.transitions import Transitions
from kestrel.cli import InputError


def _action_index(task: Task, data: Transitions) -> np.ndarray:
    if data.discrete:
        if data.actions.min() < 0 or data.actions.max() >= len(task.actions):
            raise InputError("tabular: data actions outside the task's action labels")
        return data.actions
    values = np.asarray(task.actions)
    return np.argmin(np.abs(data.actions[:, :1] - values[None, :]), axis=1)


def tabular_matrices(task: Task, data: Transitions) -> MDPMatrices:
    """ML-count transition matrices and mean rewards on the task's grid."""
    if data.state_dim != task.grid.dim:
        raise InputError(f"tabular: data states have {data.state_dim} dimensions, the grid "
                         f"{task.grid.dim}")
    n, n_act = task.grid.size, len(task.actions)
    s = task.grid.nearest(data.observations)
    s2 = task.grid.nearest(data.next_observations)
    a = _action_index(task, data)
    key = a * n + s
    counts = np.bincount(key, minlength=n_act * n).reshape(n_act, n).astype(float)
    reward_sum = np.bincount(key, weights=data.rewards, minlength=n_act * n).reshape(n_act, n)
    seen = counts > 0
    rewards = np.where(seen, reward_sum / np.maximum(counts, 1), task.reward_min)
    live = ~data.terminals
    mats = []
    for k in range(n_act):
        sel = live & (a == k)
        m = sparse.csr_matrix((np.ones(int(sel.sum())), (s[sel], s2[sel])), shape=(n, n))
        inv = np.where(seen[k], 1.0 / np.maximum(counts[k], 1), 0.0)
        m = sparse.diags(inv) @ m
        unseen = np.flatnonzero(~seen[k])
        m = m + sparse.csr_matrix((np.ones(unseen.size), (unseen, unseen)), shape=(n, n))
        mats.append(m.tocsr())
    return MDPMatrices(mats, rewards)
