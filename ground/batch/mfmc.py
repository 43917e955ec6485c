"""Model-Free Monte Carlo policy evaluation from batch data (thesis Alg. 4, eqs. 5.5-5.13).

MFMC [Fonteneau et al., 2010] estimates the return of a policy π from off-policy transitions
by stitching p artificial on-policy episodes out of the data: from s̃ it takes the transition
(s, a, r, s') nearest to (s̃, π(s̃)) under the distance Δ of eq. 5.5, removes it from D, and
moves to s'. The estimate (eq. 5.7) is the mean of the p stitched returns.

Distance (eq. 5.5 in the range-normalised form of §5.3 and §5.3.3)::

    Δ((s, a), (s', a')) = Σ_d |s_d - s'_d| / (s_d,max - s_d,min)   [+ Σ_k |a_k - a'_k| / range_k]

For discrete actions Δ is infinite unless a = a' (one k-d tree per action); for continuous
actions the action term is added (one tree over states and actions). The ranges default to
the data's own minimum and maximum per dimension.

Semantics of :meth:`MFMC.evaluate` (the thesis leaves these open; our choices):

* The p episodes advance together, one step at a time (vectorised). Within a step episode n
  picks before episode n + 1; an episode whose nearest candidates are all used widens its
  query and picks after the others of that step. Each transition is used at most once per
  evaluation (Alg. 4 line 6); the data are whole again at the next call.
* An episode runs for T transitions (Alg. 4's loop says ``0..T``; the text, §5.1.1, says "after
  T transitions"; we use T), or stops early when the matched transition is terminal (its s'
  ended a logged episode, e.g. the goal); later steps add reward 0.
* The return is the sum of the logged rewards r of the matched transitions. Eq. 5.7 writes
  Σ ρ(s̃_t) with a state reward; logged data carry r with each step, which is what Gymnasium
  gives and equals ρ(s') for the thesis's state rewards.
* When the pool of transitions (for the chosen action) is exhausted, evaluation raises
  :class:`kestrel.cli.InputError`; p·T larger than |D| is refused up front.

Bounds (optional): with Lipschitz constants (L_m, L_ρ, L_π) in the Δ metric, the dispersion of
eq. 5.8 ``d(π; D) = max_n Σ_t L_{T-t} δ_t^n`` with ``L_{T-t} = L_ρ Σ_{i<T-t} [L_m(1+L_π)]^i``;
with a confidence δ and the return range B - A, the Hoeffding term of eq. 5.13
``(B - A) sqrt(-ln δ / 2N)`` where we take N = p, the number of stitched episodes whose mean
is the estimate (the thesis's N is ambiguous).

Finite action history (``MFMCConfig.history = k``; not in the thesis). Eq. 5.6 takes the
logged successor s' of the nearest (s, a) as a sample of the stitched episode's next state.
That is sound when the successor depends on (s, a) only — the Markov state of §5.1, which
the analysis of §5.2.1 (Lipschitz m over S × A) assumes. On a rig with hidden states h
(an actuator lag, a wake) the observed s is not Markov: s' = m(s, h, a, w), and a matched
transition carries the h of the logged controller's past, not the evaluated policy's. The
general remedy for partial observation is a finite-history state: when h is a stable function
of the past commands, e.g. a first-order lag u_t = Σ_{j≥0} β(1 - β)^j a_{t-1-j}, the
augmented state::

    z_t = (s_t, a_{t-1}, ..., a_{t-k})      (a k-th order Markov state)

determines h up to the tail (1 - β)^k of the history it drops, so matching on z makes eq. 5.6
pick transitions whose hidden state is near the stitched episode's, and eq. 5.8 holds with
Lipschitz constants over z. Δ extends in the range-normalised form of §5.3, each history
coordinate divided by its action's data range (as a state coordinate by its own)::

    Δ((z, a), (z', a')) = Σ_d |s_d - s'_d| / range_d
                          + Σ_{j=1..k} Σ_c |a_{t-j,c} - a'_{t-j,c}| / range_c
                          [+ Σ_c |a_c - a'_c| / range_c]

The stitched episode's own history holds the actions the evaluated policy chose (with
discrete actions these are the matched ones); before the first step it is 0 in data and
query alike (a rig at rest; our choice). Discrete labels enter the history as numbers. A
longer history adds k·d_a dimensions to the nearest-neighbour search, so at fixed |D| the
matched distances δ (and d(π; D)) grow: k trades the hidden-state bias against the matching
error, and :mod:`ground.batch.history` chooses it from the batch. ``history = 0`` is
Alg. 4 as printed.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from ground.batch.transitions import Transitions
from kestrel.cli import InputError

BatchPolicy = Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True)
class Lipschitz:
    """Lipschitz constants of the dynamics, reward and policy in the Δ metric (§5.1)."""

    m: float
    rho: float
    pi: float


@dataclass(frozen=True)
class MFMCConfig:
    """Settings of MFMC that the thesis does not fix.

    ``state_low``/``state_high`` (and ``action_low``/``action_high`` for continuous actions)
    give the normalising ranges of Δ; ``None`` means the data's min/max. ``lipschitz`` enables
    the dispersion term d(π; D) (eq. 5.8); ``delta`` with ``return_range`` (B - A) enables the
    Hoeffding term of eq. 5.13. ``initial_k`` is how many neighbours a query asks first.
    ``history`` is k, the number of previous actions appended to the matching state (see
    the module docstring; 0 = Alg. 4 as printed); their ranges are the action ranges.
    """

    state_low: np.ndarray | None = None
    state_high: np.ndarray | None = None
    action_low: np.ndarray | None = None
    action_high: np.ndarray | None = None
    lipschitz: Lipschitz | None = None
    delta: float | None = None
    return_range: float | None = None
    initial_k: int = 8
    history: int = 0


@dataclass(frozen=True)
class MFMCEstimate:
    """The MFMC estimate of one policy's return and its parts.

    ``value`` is the mean of ``episode_returns`` (eq. 5.7); ``distances[n, t]`` is δ_t^n, the
    Δ of the transition matched at step t of stitched episode n (0 after it stopped);
    ``episode_lengths`` counts the transitions each stitched episode used and ``rows[n, t]``
    is the data row it used at step t (-1 after it stopped).
    """

    value: float
    episode_returns: np.ndarray
    n_episodes: int
    horizon: int
    dispersion: float | None
    hoeffding: float | None
    episode_lengths: np.ndarray | None = None
    distances: np.ndarray | None = None
    rows: np.ndarray | None = None

    @property
    def standard_error(self) -> float:
        """Standard error of the mean over the p stitched returns."""
        if self.n_episodes < 2:
            return float("nan")
        return float(np.std(self.episode_returns, ddof=1) / np.sqrt(self.n_episodes))

    @property
    def lower_bound(self) -> float | None:
        """V_MFMC - d(π; D) - (B - A) sqrt(-ln δ / 2N) (eq. 5.13), from the terms given."""
        if self.dispersion is None and self.hoeffding is None:
            return None
        return self.value - (self.dispersion or 0.0) - (self.hoeffding or 0.0)


def _ranges(values: np.ndarray, low, high, what: str) -> np.ndarray:
    lo = np.min(values, axis=0) if low is None else np.broadcast_to(
        np.asarray(low, dtype=float), values.shape[1:])
    hi = np.max(values, axis=0) if high is None else np.broadcast_to(
        np.asarray(high, dtype=float), values.shape[1:])
    width = np.asarray(hi - lo, dtype=float)
    if np.any(width < 0) or not np.all(np.isfinite(width)):
        raise InputError(f"mfmc: {what} ranges must be finite with high >= low")
    return np.where(width > 0, width, 1.0)


class _Pool:
    """A k-d tree over some transitions plus the map from its rows to data rows."""

    def __init__(self, points: np.ndarray, rows: np.ndarray) -> None:
        self.tree = cKDTree(points)
        self.rows = rows

    def nearest_unused(self, queries: np.ndarray, used: np.ndarray, k0: int,
                       what: str) -> tuple[np.ndarray, np.ndarray]:
        """Data rows (and Δ) of the nearest unused points, marked used, in query order."""
        m = queries.shape[0]
        out_rows = np.empty(m, dtype=np.int64)
        out_d = np.empty(m)
        pending = np.arange(m)
        size = self.rows.size
        k = min(k0, size)
        while pending.size:
            d, li = self.tree.query(queries[pending], k=k, p=1)
            d, li = d.reshape(pending.size, k), li.reshape(pending.size, k)
            gi = self.rows[li]
            avail = ~used[gi]
            has = avail.any(axis=1)
            first = np.argmax(avail, axis=1)
            ok = np.flatnonzero(has)
            chosen = gi[ok, first[ok]]
            if np.unique(chosen).size == chosen.size:
                used[chosen] = True
                out_rows[pending[ok]] = chosen
                out_d[pending[ok]] = d[ok, first[ok]]
                done = has
            else:  # two episodes want the same transition: resolve in episode order
                done = np.zeros(pending.size, dtype=bool)
                for j in ok:
                    free = np.flatnonzero(~used[gi[j]])
                    if free.size:
                        used[gi[j, free[0]]] = True
                        out_rows[pending[j]] = gi[j, free[0]]
                        out_d[pending[j]] = d[j, free[0]]
                        done[j] = True
            pending = pending[~done]
            if pending.size and k == size:
                raise InputError(f"mfmc: ran out of data: all {size} transitions {what} are "
                                 "used; give more data or fewer/shorter stitched episodes")
            k = min(4 * k, size)
        return out_rows, out_d


class MFMC:
    """Model-Free Monte Carlo evaluator over fixed batch data (see the module docstring).

    ``n_episodes`` is p (the thesis uses p = 10, §5.3) and ``horizon`` is T. The k-d trees are
    built once here; :meth:`evaluate` can then be called for many policies.
    """

    def __init__(self, data: Transitions, n_episodes: int, horizon: int, *,
                 config: MFMCConfig | None = None) -> None:
        if not isinstance(data, Transitions):
            raise InputError("mfmc: data must be Transitions")
        if n_episodes < 1 or horizon < 1:
            raise InputError(f"mfmc: need p >= 1 and T >= 1, got p={n_episodes}, T={horizon}")
        if n_episodes * horizon > len(data):
            raise InputError(f"mfmc: p*T = {n_episodes}*{horizon} = {n_episodes * horizon} "
                             f"exceeds the {len(data)} transitions in the data")
        self.data = data
        self.n_episodes = int(n_episodes)
        self.horizon = int(horizon)
        self.config = config or MFMCConfig()
        if self.config.initial_k < 1:
            raise InputError("mfmc: initial_k must be >= 1")
        if self.config.history < 0:
            raise InputError(f"mfmc: history must be >= 0, got {self.config.history}")
        self.state_scale_ = 1.0 / _ranges(data.observations, self.config.state_low,
                                          self.config.state_high, "state")
        act = data.actions.reshape(len(data), -1).astype(float)
        unit = 1.0 / _ranges(act, self.config.action_low, self.config.action_high, "action")
        # Δ over z = (s, a_{t-1}, ..., a_{t-k}): each lagged action by its action's range
        self.history_scale_ = np.tile(unit, self.config.history)
        states = np.hstack([data.observations * self.state_scale_,
                            data.previous_actions(self.config.history) * self.history_scale_])
        if data.discrete:
            self.actions_ = np.unique(data.actions)
            self.pools_ = {int(a): _Pool(states[rows], rows)
                           for a in self.actions_
                           for rows in [np.flatnonzero(data.actions == a)]}
            self.action_scale_ = None
        else:
            self.action_scale_ = unit
            self.pools_ = {0: _Pool(np.hstack([states, act * unit]), np.arange(len(data)))}

    def _start(self, start_states: np.ndarray, m: int | None = None) -> np.ndarray:
        s = np.asarray(start_states, dtype=float)
        d = self.data.state_dim
        m = self.n_episodes if m is None else m
        if s.ndim == 1 and s.shape == (d,):
            s = np.tile(s, (m, 1))
        if s.shape != (m, d) or not np.all(np.isfinite(s)):
            raise InputError(f"mfmc: start_states must be finite (p, d_s) = "
                             f"({m}, {d}), got shape {s.shape}")
        return s.copy()

    def _actions(self, policy: BatchPolicy, states: np.ndarray) -> np.ndarray:
        return self._checked(np.asarray(policy(states)), states.shape[0])

    def _checked(self, a: np.ndarray, m: int) -> np.ndarray:
        if self.data.discrete:
            if a.shape != (m,):
                raise InputError(f"mfmc: the policy must return ({m},) actions, got {a.shape}")
            return a.astype(np.int64)
        a = a.reshape(m, -1) if a.size == m * self.data.actions.shape[1] else a
        if a.shape != (m, self.data.actions.shape[1]) or not np.all(np.isfinite(a)):
            raise InputError(f"mfmc: the policy must return finite ({m}, "
                             f"{self.data.actions.shape[1]}) actions, got {a.shape}")
        return a.astype(float)

    def _match(self, states: np.ndarray, history: np.ndarray, actions: np.ndarray,
               used: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        k0 = max(self.config.initial_k, 1)
        q = np.hstack([states * self.state_scale_, history * self.history_scale_])
        if not self.data.discrete:
            pts = np.hstack([q, actions * self.action_scale_])
            return self.pools_[0].nearest_unused(pts, used, k0, "")
        rows = np.empty(len(states), dtype=np.int64)
        dist = np.empty(len(states))
        for a in np.unique(actions):
            pool = self.pools_.get(int(a))
            if pool is None:
                raise InputError(f"mfmc: the policy chose action {int(a)}, which never "
                                 "appears in the data")
            sel = np.flatnonzero(actions == a)
            rows[sel], dist[sel] = pool.nearest_unused(q[sel], used, k0,
                                                       f"with action {int(a)}")
        return rows, dist

    def evaluate(self, policy: BatchPolicy, start_states: np.ndarray) -> MFMCEstimate:
        """Stitch p episodes of at most T steps from ``start_states`` (p, d_s) under ``policy``.

        ``policy`` maps a batch of states (m, d_s) to actions, (m,) labels for discrete data
        or (m, d_a) for continuous; it is called once per step on the still-running episodes.
        """
        s = self._start(start_states)
        return self._stitch(lambda idx, t, states: self._actions(policy, states), s,
                            np.full(self.n_episodes, self.horizon))

    def replay(self, actions: np.ndarray, start_states: np.ndarray,
               lengths: np.ndarray) -> MFMCEstimate:
        """Stitch m episodes that play given action sequences open-loop (a time-indexed policy).

        ``actions`` is (m, L) labels or (m, L, d_a) values with L <= T; episode n plays its
        first ``lengths[n]`` actions from ``start_states[n]`` (its history starts at the pad,
        0). Used to score MFMC against logged episodes (:mod:`ground.batch.history`); m need
        not be p.
        """
        a = np.asarray(actions)
        n = np.asarray(lengths, dtype=np.int64)
        m = a.shape[0] if a.ndim else 0
        if a.ndim < 2 or n.shape != (m,) or a.shape[1] > self.horizon or np.any(n < 0) \
                or np.any(n > a.shape[1]):
            raise InputError(f"mfmc: replay needs (m, L[, d_a]) actions with L <= T = "
                             f"{self.horizon} and m lengths within L, got {a.shape}, {n.shape}")
        s = self._start(start_states, m)
        return self._stitch(lambda idx, t, states: self._checked(a[idx, t], idx.size), s, n)

    def _stitch(self, choose: Callable[[np.ndarray, int, np.ndarray], np.ndarray],
                s: np.ndarray, lengths: np.ndarray) -> MFMCEstimate:
        """Alg. 4 for len(s) episodes at once; ``choose(episodes, t, states)`` gives ã_t."""
        p, horizon = len(s), self.horizon
        used = np.zeros(len(self.data), dtype=bool)
        active = np.ones(p, dtype=bool)
        returns = np.zeros(p)
        steps = np.zeros(p, dtype=np.int64)
        dist = np.zeros((p, horizon))
        used_rows = np.full((p, horizon), -1, dtype=np.int64)
        history = np.zeros((p, self.history_scale_.size))
        d_a = self.history_scale_.size // max(self.config.history, 1)
        for t in range(horizon):
            active &= lengths > t
            idx = np.flatnonzero(active)
            if idx.size == 0:
                break
            a = choose(idx, t, s[idx])
            rows, d = self._match(s[idx], history[idx], a, used)
            # eq. 5.7: the stitched return sums the rewards of the matched transitions
            returns[idx] += self.data.rewards[rows]
            s[idx] = self.data.next_observations[rows]
            if history.shape[1]:  # z' = (s', ã_t, ã_{t-1}, ..., ã_{t-k+1})
                history[idx] = np.hstack([a.reshape(idx.size, -1), history[idx, :-d_a]])
            dist[idx, t] = d
            used_rows[idx, t] = rows
            steps[idx] += 1
            active[idx[self.data.terminals[rows]]] = False
        return MFMCEstimate(float(returns.mean()), returns, p, horizon,
                            self._dispersion(dist), self._hoeffding(), steps, dist,
                            used_rows)

    def _dispersion(self, dist: np.ndarray) -> float | None:
        lip = self.config.lipschitz
        if lip is None:
            return None
        # L_{T-t} = L_ρ Σ_{i=0}^{T-t-1} [L_m (1 + L_π)]^i   (eq. 5.8)
        q = lip.m * (1.0 + lip.pi)
        remaining = self.horizon - np.arange(self.horizon)
        if np.isclose(q, 1.0):
            weights = lip.rho * remaining.astype(float)
        else:
            weights = lip.rho * (1.0 - q ** remaining) / (1.0 - q)
        # d(π; D) = max_n Σ_t L_{T-t} δ_t^n
        return float(np.max(dist @ weights))

    def _hoeffding(self) -> float | None:
        cfg = self.config
        if cfg.delta is None or cfg.return_range is None:
            return None
        if not 0.0 < cfg.delta < 1.0 or cfg.return_range < 0:
            raise InputError("mfmc: delta must lie in (0, 1) and return_range be >= 0")
        # (B - A) sqrt(-ln δ / 2N), N = p stitched episodes   (eq. 5.13)
        return float(cfg.return_range * np.sqrt(-np.log(cfg.delta) / (2.0 * self.n_episodes)))
