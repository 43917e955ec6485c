"""MFMC for many policies of one linear class at once (thesis Alg. 4, eq. 5.7, vectorised).

SRM evaluates thousands of parameter vectors per fit: the random restarts, the local search
for π̂_k (eq. 6.15) and, for every sign draw, the supremum of eq. 6.8. Each is an ordinary
MFMC estimate (:meth:`ground.batch.mfmc.MFMC.evaluate`); :class:`PolicyBatchMFMC` computes P
of them in one pass with the same semantics, so the results are those of P separate calls:

* every policy stitches its own Ñ episodes from its own copy of the data (each transition at
  most once per policy and evaluation, Alg. 4 line 6);
* all P·Ñ queries of a step go to the k-d tree of the MFMC instance in one call;
* within one policy, episode n picks before episode n + 1, and an episode whose nearest
  candidates are all used widens its query (×4) and picks after the others of that step —
  MFMC's order. Policies whose first choices do not collide are accepted at once; for the
  others the episodes are resolved rank by rank, one rank for all such policies at a time.

Only continuous actions (one tree over states and actions) and no dispersion term (no
Lipschitz constants) are handled, the chapter-6 experiments' setting; anything else goes
through :meth:`MFMC.evaluate` one policy at a time (:class:`ground.batch.srm.search.Evaluator`
decides).
"""

from __future__ import annotations

import numpy as np

from ground.batch.mfmc import MFMC
from ground.batch.srm.policies import PolicyClass
from kestrel.cli import InputError


def supports_batch(estimator: object) -> bool:
    """True when ``estimator`` is an MFMC this module can evaluate policies in batches with
    (continuous actions, no bound terms, matching on the state alone: a history-augmented
    MFMC is evaluated policy by policy)."""
    return (isinstance(estimator, MFMC) and not estimator.data.discrete
            and estimator.config.lipschitz is None and estimator.config.history == 0)


def _ranks(groups: np.ndarray) -> np.ndarray:
    """Position of every element within its run of equal values (``groups`` sorted)."""
    if groups.size == 0:
        return groups.copy()
    starts = np.flatnonzero(np.r_[True, groups[1:] != groups[:-1]])
    lengths = np.diff(np.r_[starts, groups.size])
    return np.arange(groups.size) - np.repeat(starts, lengths)


class PolicyBatchMFMC:
    """P MFMC estimates per call over the data and trees of ``mfmc`` (see module docstring)."""

    def __init__(self, mfmc: MFMC) -> None:
        if not supports_batch(mfmc):
            raise InputError("batched MFMC needs continuous actions and no Lipschitz constants")
        self.mfmc = mfmc
        self.pool = mfmc.pools_[0]
        self.k0 = max(mfmc.config.initial_k, 1)

    def _starts(self, start_states: np.ndarray) -> np.ndarray:
        s = np.asarray(start_states, dtype=float)
        p, d = self.mfmc.n_episodes, self.mfmc.data.state_dim
        if s.ndim == 1 and s.shape == (d,):
            s = np.tile(s, (p, 1))
        if s.shape != (p, d) or not np.all(np.isfinite(s)):
            raise InputError(f"mfmc: start_states must be finite (p, d_s) = ({p}, {d}), "
                             f"got shape {s.shape}")
        return s

    def returns(self, cls: PolicyClass, thetas: np.ndarray,
                start_states: np.ndarray) -> np.ndarray:
        """Per-stitched-episode returns (P, Ñ) of the policies ``cls.policy(θ_j)``."""
        thetas = np.atleast_2d(np.asarray(thetas, dtype=float))
        weights = np.stack([cls.weights(t) for t in thetas])  # (P, M, d_a)
        n_pol, data = len(thetas), self.mfmc.data
        s = np.broadcast_to(self._starts(start_states),
                            (n_pol, self.mfmc.n_episodes, data.state_dim)).copy()
        active = np.ones(s.shape[:2], dtype=bool)
        returns = np.zeros(s.shape[:2])
        used = np.zeros((n_pol, len(data)), dtype=bool)
        for _ in range(self.mfmc.horizon):
            pi, ni = np.nonzero(active)  # row-major: by policy, then episode order
            if pi.size == 0:
                break
            states = s[pi, ni]
            # a = clip(Σ_i φ_i f_i(s), A) for each row's own policy (eq. 6.12)
            acts = np.einsum("rm,rma->ra", cls.basis.features(states), weights[pi])
            acts = np.clip(acts, cls.low, cls.high)
            pts = np.hstack([states * self.mfmc.state_scale_, acts * self.mfmc.action_scale_])
            rows = self._match(pts, pi, used)
            # eq. 5.7: the stitched return sums the rewards of the matched transitions
            returns[pi, ni] += data.rewards[rows]
            s[pi, ni] = data.next_observations[rows]
            active[pi, ni] = ~data.terminals[rows]
        return returns

    def _match(self, pts: np.ndarray, pol: np.ndarray, used: np.ndarray) -> np.ndarray:
        """Data rows of the nearest unused transitions, per policy in episode order."""
        out = np.empty(len(pts), dtype=np.int64)
        pending = np.arange(len(pts))
        size = self.pool.rows.size
        k = min(self.k0, size)
        while pending.size:
            # identical queries (e.g. every episode at s_0 = 0) are asked once
            uniq, inv = np.unique(pts[pending], axis=0, return_inverse=True)
            _, li = self.pool.tree.query(uniq, k=k, p=1)
            cand = self.pool.rows[np.asarray(li).reshape(len(uniq), k)[inv.ravel()]]
            pp = pol[pending]
            done = self._resolve(cand, pp, used, out, pending)
            pending = pending[~done]
            if pending.size and k == size:
                raise InputError(f"mfmc: ran out of data: all {size} transitions are used; "
                                 "give more data or fewer/shorter stitched episodes")
            k = min(4 * k, size)
        return out

    @staticmethod
    def _resolve(cand: np.ndarray, pp: np.ndarray, used: np.ndarray, out: np.ndarray,
                 pending: np.ndarray) -> np.ndarray:
        """Assign first free candidates; returns which pending queries got one."""
        avail = ~used[pp[:, None], cand]
        has = avail.any(axis=1)
        chosen = cand[np.arange(len(cand)), np.argmax(avail, axis=1)]
        ok = np.flatnonzero(has)
        keys = pp[ok] * used.shape[1] + chosen[ok]
        _, inv, counts = np.unique(keys, return_inverse=True, return_counts=True)
        clash = np.zeros(used.shape[0], dtype=bool)
        clash[pp[ok[counts[inv] > 1]]] = True
        done = np.zeros(len(cand), dtype=bool)
        fast = ok[~clash[pp[ok]]]
        used[pp[fast], chosen[fast]] = True
        out[pending[fast]] = chosen[fast]
        done[fast] = True
        slow = ok[clash[pp[ok]]]  # sorted by policy, then episode
        rank = _ranks(pp[slow])
        for r in range(int(rank.max()) + 1 if slow.size else 0):
            sel = slow[rank == r]  # at most one query per policy
            av = ~used[pp[sel][:, None], cand[sel]]
            got = av.any(axis=1)
            sel, first = sel[got], np.argmax(av[got], axis=1)
            rows = cand[sel, first]
            used[pp[sel], rows] = True
            out[pending[sel]] = rows
            done[sel] = True
        return done
