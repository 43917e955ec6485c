"""Array helpers of the vectorised forward search (:mod:`ground.planner.search`): exact
deduplication of rows, means and covariances from point sums, and the cost model of the
anytime loop."""

from __future__ import annotations

import numpy as np
from numba import njit

from ground.belief.disc import MIN_VAR


@njit(cache=True)
def _group_rows(b: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
    """Groups of rows of ``b`` (n, c) uint64 with equal hashes, in hash order: (first
    index of each group, group of each row, whether every row equals its group's first).
    The hash is a multiply-xor over the row's words; the stable sort makes each group's
    first row its first occurrence."""
    n, c = b.shape
    mult = np.uint64(0x9E3779B97F4A7C15)
    shift = np.uint64(29)
    h = np.empty(n, dtype=np.uint64)
    for i in range(n):
        v = np.uint64(0x243F6A8885A308D3)
        for j in range(c):
            v = (v ^ b[i, j]) * mult
            v ^= v >> shift
        h[i] = v
    order = np.argsort(h, kind="mergesort")
    first = np.empty(n, dtype=np.int64)
    inv = np.empty(n, dtype=np.int64)
    g = -1
    same = True
    for k in range(n):
        i = order[k]
        if k == 0 or h[i] != h[order[k - 1]]:
            g += 1
            first[g] = i
        inv[i] = g
        f = first[g]
        for j in range(c):
            if b[i, j] != b[f, j]:
                same = False
    return first[:g + 1], inv, same


def unique_rows(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(first index of each distinct row, inverse (N,)) of a 2-D float array, exact equality.

    Rows are compared bit for bit (``-0.0`` is normalised to ``0.0`` first). Each row is
    hashed to one 64-bit integer (multiply-xor over its words) so a 1-D sort finds the
    groups; the grouping is then verified word by word and, on a hash collision, redone by
    sorting the raw rows — the result is exact either way. Compiled (:func:`_group_rows`):
    one pass per row instead of one numpy pass per column.
    """
    x = np.ascontiguousarray(x, dtype=float) + 0.0
    if x.shape[0] == 0:
        return np.zeros(0, dtype=np.intp), np.zeros(0, dtype=np.intp)
    b = x.view(np.uint64)
    first, inv, same = _group_rows(b)
    if same:
        return first, inv
    v = b.view(np.dtype((np.void, 8 * b.shape[1]))).ravel()
    _, first, inv = np.unique(v, return_index=True, return_inverse=True)
    return first, inv.reshape(-1)


def dense_unique(code: np.ndarray, n_codes: int) -> tuple[np.ndarray, np.ndarray]:
    """``np.unique(code, return_inverse=True)`` for integers in ``[0, n_codes)``: a mark
    table and its running count instead of a sort when the table is small."""
    if n_codes > 8 * len(code) + 1024:
        pc, inv = np.unique(code, return_inverse=True)
        return pc, inv.reshape(-1)
    mark = np.zeros(n_codes, dtype=bool)
    mark[code] = True
    rank = np.cumsum(mark) - 1
    return np.flatnonzero(mark), rank[code]



def next_level_ms(costs: list[tuple[int, float]], n_next: int,
                  seen: list[tuple[int, float]] | None = None) -> float:
    """Predicted ms of expanding ``n_next`` nodes, from the levels done so far.

    ``seen``: (nodes, ms) of the search's recent levels, this decision's and earlier ones'.
    Once they hold two different node counts the cost is the least-squares line
    :math:`a + b N` through them (a, b >= 0): a level of 1 node costs about what a level of
    50 costs in vectorised code (fixed costs), which a ratio of node counts cannot say.

    Before that: vectorised levels cost less than linearly in their node count while fixed
    overheads dominate, and linearly once the arrays are large, so the cost is modelled as
    :math:`c_d (N_{d+1}/N_d)^{\\alpha}` with :math:`\\alpha` fitted on the last two levels,
    clipped to [0.5, 1] (kestrel's choice; 0.5 before two levels exist: after a level of one
    node the fixed costs dominate, and 0.75 stopped BLOCKS searches at depth 1 under a
    100 ms budget on a loaded machine). A cost model that multiplied by the branching
    factor again (the node count already includes it) stopped the search at depth 1 under
    every budget below a second.
    """
    if seen and len({n for n, _ in seen}) >= 2:
        n, ms = np.array(seen, dtype=float).T
        b = max(float(np.polyfit(n, ms, 1)[0]), 0.0)
        a = max(float(np.mean(ms - b * n)), 0.0)
        return a + b * n_next
    if not costs:
        return 0.0
    n_last, c_last = costs[-1]
    alpha = 0.5
    if len(costs) >= 2:
        (n0, c0), (n1, c1) = costs[-2], costs[-1]
        if n1 > n0 and c0 > 0 and c1 > 0:
            alpha = float(np.clip(np.log(c1 / c0) / np.log(n1 / n0), 0.5, 1.0))
    return c_last * max(1.0, n_next / max(n_last, 1)) ** alpha


def moments(st: np.ndarray, mb: np.ndarray, Pb: np.ndarray, need_cov: bool
             ) -> tuple[np.ndarray, np.ndarray | None]:
    """Mean (Q, 2) and covariance (Q, 2, 2) from sums ``st`` = (n, Σx, Σy[, Σxx, Σxy, Σyy])
    of points relative to the belief mean ``mb``; parts with no points keep ``(mb, Pb)``.
    The numpy form of the compiled moments of :mod:`ground.planner.disc_level` (tested
    equal bit for bit), kept for that test and for the searches of earlier revisions that
    ``benchmarks/bench_planner.py --baseline-rev`` loads.

    .. math:: \\mu = \\bar x,\\qquad C = \\overline{x x^T} - \\mu \\mu^T + \\epsilon I
    """
    n = st[..., 0]
    ok = n > 0
    nn = np.where(ok, n, 1.0)
    mu = st[..., 1:3] / nn[..., None]
    mean = np.where(ok[..., None], mb + mu, mb)
    if not need_cov:
        return mean, None
    sxx, sxy, syy = (st[..., k] / nn for k in (3, 4, 5))
    c = np.empty(n.shape + (2, 2))
    c[..., 0, 0] = sxx - mu[..., 0] ** 2
    c[..., 0, 1] = c[..., 1, 0] = sxy - mu[..., 0] * mu[..., 1]
    c[..., 1, 1] = syy - mu[..., 1] ** 2
    return mean, np.where(ok[..., None, None], c, Pb) + MIN_VAR * np.eye(2)
