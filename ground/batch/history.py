"""Choosing MFMC's action-history length k from the batch alone (k-th order Markov matching).

:class:`ground.batch.mfmc.MFMC` can match on z = (s, a_{t-1}, ..., a_{t-k}) instead of s
(``MFMCConfig.history``; the derivation is in its module docstring). Which k a rig needs
depends on hidden states the learner does not know, so k is chosen by how well MFMC's own
step predicts transitions it has not seen — computable from the data alone, no rig constants.

Hold out a fraction of the logged episodes (random, seeded). Each held-out episode e is one
on-policy episode of its (unknown) behaviour policy; its logged actions a_0..a_{L-1}, played
open-loop from its first state s_0, are a (time-indexed) policy whose trajectory on this
realisation is the logged s_0..s_L (MFMC and its bound, §5.2, apply to time-varying policies
as well, §5.1 footnote 3). For each candidate k, MFMC over the other episodes stitches every
held-out replay (:meth:`MFMC.replay`, in groups of p as Alg. 4 uses the data: each transition
once per group), giving s̃_0..s̃_H over the first H = min(L, H_max) steps (a stitched episode
that ended keeps its last state). The score is the mean range-normalised state error::

    e_n(k) = (1/H) Σ_{t=1..H} Σ_d |s̃_{t,d} - s_{t,d}| / range_d,      err(k) = mean_n e_n(k)

With a state reward ρ(s) (the thesis's setting, eq. 5.2) a faithful stitched trajectory
gives a faithful return; the state error is used rather than the return error because the
latter is dominated by the few held-out episodes whose stitched copy reaches (or misses) the
goal or a fall a few steps apart. Eq. 5.8 charges each step L_m δ_t for the matching distance
and holds only if z is a Markov state; a hidden state adds an error that compounds along the
episode and that no δ_t shows. err(k) sees both parts: a longer history spreads the data
over more matching dimensions (larger δ), a hidden lag makes the stitched trajectory drift.

The rig's noise adds the same amount for every k, so k's are compared by paired differences
over the same held-out episodes. One-standard-error rule (Breiman et al. 1984; Hastie et
al., ESL §7.10), toward the plainer estimator: with k* = argmin err, choose the smallest k
whose paired excess e_n(k) - e_n(k*) has mean ≤ its standard error. On a Markov state the
history brings no information and only widens the match, so k = 0 (Alg. 4 as printed) is
kept unless the data show that the history helps.

Our choices (the thesis has no history): candidates (0, 1, 2, 4, 8), a quarter of the
episodes held out but at most 100, H_max = 100 steps, groups of p = 10 (the cost is one
MFMC step per held-out step, group and candidate).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace

import numpy as np

from ground.batch.mfmc import MFMC, MFMCConfig
from ground.batch.transitions import Transitions
from kestrel.cli import InputError

DEFAULT_CANDIDATES = (0, 1, 2, 4, 8)


@dataclass(frozen=True)
class HistoryChoice:
    """The chosen k and, per candidate, the held-out state error err(k) and the standard
    error of its paired excess over the best k."""

    k: int
    candidates: tuple[int, ...]
    error: tuple[float, ...]
    excess_se: tuple[float, ...]
    n_heldout: int
    heldout_fraction: float
    max_steps: int

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class _Heldout:
    states: np.ndarray  # (E, H + 1, d_s), the logged s_0..s_H (padded with s_L)
    actions: np.ndarray  # (E, H) or (E, H, d_a)
    lengths: np.ndarray  # (E,), H of each episode


def _split(data: Transitions, fraction: float, cap: int, steps: int,
           seed: int) -> tuple[Transitions, _Heldout]:
    """Training transitions and the first ``steps`` steps of the held-out episodes."""
    if data.episode_ids is None:
        raise InputError("history: choosing k needs episode_ids")
    ids = np.unique(data.episode_ids)
    n_out = min(int(np.ceil(fraction * ids.size)), cap)
    if not 0.0 < fraction < 1.0 or n_out < 2 or n_out >= ids.size:
        raise InputError(f"history: need a held-out fraction in (0, 1) leaving >= 2 episodes "
                         f"on each side, got {fraction} of {ids.size}")
    held = np.isin(data.episode_ids, np.random.default_rng(seed).permutation(ids)[:n_out])
    h = data.subset(held)
    cuts = np.flatnonzero(np.r_[True, h.episode_ids[1:] != h.episode_ids[:-1]])
    full = np.diff(np.r_[cuts, len(h)])
    lengths = np.minimum(full, steps)
    horizon = int(lengths.max())
    act = h.actions if data.discrete else h.actions.reshape(len(h), -1)
    actions = np.zeros((cuts.size, horizon) + act.shape[1:], dtype=act.dtype)
    t = np.minimum(np.arange(horizon + 1), lengths[:, None])  # (E, H + 1), held at the end
    rows = cuts[:, None] + t
    states = np.where((t < full[:, None])[..., None], h.observations[np.minimum(rows, len(h) - 1)],
                      h.next_observations[cuts + full - 1][:, None])
    take = np.arange(horizon)[None, :] < lengths[:, None]
    actions[take] = act[(cuts[:, None] + np.arange(horizon)[None, :])[take]]
    return data.subset(~held), _Heldout(states, actions, lengths)


def _state_errors(train: Transitions, held: _Heldout, k: int, p: int,
                  config: MFMCConfig) -> np.ndarray:
    """e_n(k) for every held-out episode, replayed in groups of p."""
    mf = MFMC(train, p, held.actions.shape[1], config=replace(config, history=k))
    width = np.ptp(train.observations, axis=0)
    width = np.where(width > 0, width, 1.0)
    out = np.empty(held.lengths.size)
    for g in range(0, out.size, p):
        sl = slice(g, g + p)
        est = mf.replay(held.actions[sl], held.states[sl, 0], held.lengths[sl])
        rows = est.rows  # (m, H); -1 once the stitched episode ended
        last = np.maximum.accumulate(np.where(rows >= 0, np.arange(rows.shape[1]), 0), axis=1)
        stitched = train.next_observations[np.take_along_axis(np.maximum(rows, 0), last, 1)]
        err = np.abs(stitched - held.states[sl, 1:]) / width
        valid = np.arange(rows.shape[1])[None, :] < held.lengths[sl, None]
        out[sl] = (err.sum(axis=2) * valid).sum(axis=1) / held.lengths[sl]
    return out


def choose_history(data: Transitions, candidates: Sequence[int] = DEFAULT_CANDIDATES, *,
                   n_episodes: int = 10, heldout_fraction: float = 0.25,
                   max_heldout: int = 100, max_steps: int = 100, seed: int = 0,
                   config: MFMCConfig | None = None) -> HistoryChoice:
    """Pick MFMC's history length k by held-out replay state error (see the module docstring).

    ``n_episodes`` is MFMC's p (the group size of the replays); ``config`` the other MFMC
    settings (its ``history`` is replaced by each candidate).
    """
    ks = tuple(sorted({int(k) for k in candidates}))
    if not ks or ks[0] < 0:
        raise InputError(f"history: candidates must be integers >= 0, got {list(candidates)}")
    if max_steps < 1 or n_episodes < 1:
        raise InputError("history: max_steps and n_episodes must be >= 1")
    train, held = _split(data, heldout_fraction, max_heldout, max_steps, seed)
    cfg = config or MFMCConfig()
    per_ep = np.stack([_state_errors(train, held, k, n_episodes, cfg) for k in ks])
    err = per_ep.mean(axis=1)
    best = int(np.argmin(err))
    # one-SE rule on the paired excess e_n(k) - e_n(k*)
    excess = per_ep - per_ep[best]
    se = excess.std(axis=1, ddof=1) / np.sqrt(per_ep.shape[1])
    pick = next(i for i in range(len(ks)) if excess[i].mean() <= se[i])
    return HistoryChoice(ks[pick], ks, tuple(float(v) for v in err),
                         tuple(float(v) for v in se), int(per_ep.shape[1]),
                         float(heldout_fraction), int(max_steps))
