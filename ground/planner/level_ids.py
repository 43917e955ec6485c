"""A level of the forward search as belief ids, so its children need not be materialised.

A belief node of :class:`~ground.planner.search.ForwardSearch` is the helicopter's position
and, per target, a Gaussian with its P(not intercepted) (thesis §3.3.1). A child's belief of
target ``t`` is one of two states of a (belief, position) pair of its parent's level — the
seen or the unseen part of the disc split (:mod:`ground.planner.disc_level`) — so the
distinct child beliefs of a target are found among the 2 Q_t pair states (Q_t pairs)
instead of among the M children, and a child is (position id, one belief id per target):
identical children are found by comparing T + 1 integers instead of 4 T + 2 ... 7 T + 2
floats. The same children are merged as by comparing their arrays bit for bit (two
children are equal exactly when their positions and all their targets' beliefs are), so the
search's nodes and values do not change. The fringe level
(:func:`ground.planner.fringe_kernel.fringe_level`) reads the ids directly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from ground.planner.disc_level import DiscStats, seen_q
from ground.planner.search_arrays import unique_rows


@dataclass
class NodeIds:
    """N belief nodes: heli (N, 2) positions; bid (N, T) per target an id into
    ``tables[t]`` = (means (B_t, 2), covariances (B_t, 2, 2), P(not intercepted) (B_t,))."""

    heli: np.ndarray
    bid: np.ndarray
    tables: list

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(heli (N, 2), means (N, T, 2), covs (N, T, 2, 2), q (N, T)) of the nodes."""
        T = self.bid.shape[1]
        cols = [tuple(tab[i][self.bid[:, t]] for i in range(3))
                for t, tab in enumerate(self.tables)]
        N = len(self.heli)
        if T == 0:
            return self.heli, np.zeros((N, 0, 2)), np.zeros((N, 0, 2, 2)), np.zeros((N, 0))
        return (self.heli, np.stack([c[0] for c in cols], axis=1),
                np.stack([c[1] for c in cols], axis=1), np.stack([c[2] for c in cols], axis=1))


def _table(rows: np.ndarray) -> tuple[tuple, np.ndarray]:
    """The distinct rows of ``rows`` (n, 7) = (mean, covariance, q) as a belief table, and
    the id of each row."""
    first, inv = unique_rows(rows)
    u = rows[first]
    return (np.ascontiguousarray(u[:, :2]), u[:, 2:6].reshape(-1, 2, 2).copy(),
            np.ascontiguousarray(u[:, 6])), inv


def node_ids(heli: np.ndarray, m: np.ndarray, P: np.ndarray, q: np.ndarray) -> NodeIds:
    """The nodes given as arrays (heli (N, 2), m (N, T, 2), P (N, T, 2, 2), q (N, T)) as
    ids: per target the distinct (mean, covariance, q) rows."""
    N, T = m.shape[:2]
    bid = np.empty((N, T), dtype=np.int64)
    tables = []
    for t in range(T):
        tab, bid[:, t] = _table(np.concatenate([m[:, t], P[:, t].reshape(N, 4), q[:, t, None]],
                                               axis=1))
        tables.append(tab)
    return NodeIds(np.asarray(heli, dtype=float), bid, tables)


def child_ids(st: DiscStats, parent: np.ndarray, seen: np.ndarray
              ) -> tuple[np.ndarray, NodeIds]:
    """The distinct children of a level as ids, and the node of each child (M,).

    ``st``: the level's disc statistics (with covariances); ``parent`` (M,) the (node,
    action) index (into N A) of each kept child; ``seen`` (M, T) its outcome. A child's
    target ``t`` takes the seen state of its pair, (seen mean, seen covariance,
    :math:`q (1 - p^{int}/p^{obs})`), or the unseen one, (unseen mean and covariance — the
    belief itself without negative information —, q): the same values, bit for bit, as
    the materialised children."""
    M, T = seen.shape
    cid = np.empty((M, T), dtype=np.int64)
    tables = []
    pairs = st.pair.reshape(-1, T)[parent]                      # (M, T)
    for t in range(T):
        pm, pP, pq = st.pair_belief[t]
        Qt = len(pq)
        mo = st.m_out[t] if st.m_out[t] is not None else pm
        co = st.C_out[t] if st.C_out[t] is not None else pP
        qs = seen_q(pq, st.pair_p[t][:, 0], st.pair_p[t][:, 1])
        rows = np.concatenate([
            np.concatenate([st.m_in[t], st.C_in[t].reshape(Qt, 4), qs[:, None]], axis=1),
            np.concatenate([mo, co.reshape(Qt, 4), pq[:, None]], axis=1)])
        tab, inv = _table(rows)
        tables.append(tab)
        cid[:, t] = inv[pairs[:, t] + Qt * (~seen[:, t])]
    pos = st.hid.reshape(-1)[parent]
    first, inv = unique_rows(np.column_stack([pos, cid]).astype(float))
    return inv, NodeIds(st.hpos[pos[first]], cid[first], tables)


@njit(cache=True)
def first_occurrence(ids: np.ndarray, n_ids: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ids ``ids`` (N,) in ``[0, n_ids)`` renumbered by first occurrence: (rank (N,) the new
    id of each entry, used (U,) the old id of each new one, order (N,) the entries sorted
    by new id, stably — a counting sort)."""
    N = ids.shape[0]
    new = np.full(n_ids, -1, dtype=np.int64)
    used = np.empty(n_ids, dtype=np.int64)
    rank = np.empty(N, dtype=np.int64)
    U = 0
    for i in range(N):
        b = ids[i]
        if new[b] < 0:
            new[b] = U
            used[U] = b
            U += 1
        rank[i] = new[b]
    start = np.zeros(U + 1, dtype=np.int64)
    for i in range(N):
        start[rank[i] + 1] += 1
    for u in range(U):
        start[u + 1] += start[u]
    order = np.empty(N, dtype=np.int64)
    for i in range(N):
        order[start[rank[i]]] = i
        start[rank[i]] += 1
    return rank, used[:U], order
