"""Choosing MFMC's action-history length k from the batch alone (k-th order Markov matching).

:class:`ground.batch.mfmc.MFMC` can match on z = (s, a_{t-1}, ..., a_{t-k}) instead of s
(``MFMCConfig.history``; the derivation is in its module docstring). Which k a rig needs
depends on hidden states the learner does not know, so k is chosen by how well MFMC
reproduces episodes it has not seen — computable from the data alone, no rig constants:

* Hold out a fraction of the logged episodes (random, seeded). Each held-out episode e is
  one on-policy episode of its (unknown) behaviour policy; its logged action sequence
  a_0..a_{L-1}, played open-loop from its first state s_0, is a (time-indexed) policy whose
  return on this realisation is the logged return R_e = Σ_t r_t (eq. 5.2; the thesis's
  policies are time-invariant, §5.1 footnote 3, but MFMC and its bound, §5.2, apply as well
  to time-varying ones).
* For each candidate k, MFMC over the remaining episodes stitches each held-out episode's
  replay (:meth:`MFMC.replay`, in groups of p as MFMC is used, Alg. 4), giving V̂_e(k). The
  score is the mean squared error over held-out episodes::

      err(k) = (1/|E|) Σ_e (V̂_e(k) - R_e)²

  The rig's own noise adds the same variance for every k (R_e is one realisation), so k's
  are compared by paired differences on the same episodes.
* One-standard-error rule (Breiman et al. 1984; Hastie et al., ESL §7.10), toward the
  plainer estimator: with k* = argmin err, choose the smallest k whose paired excess
  δ_e(k) = (V̂_e(k) - R_e)² - (V̂_e(k*) - R_e)² has mean ≤ its standard error. On a Markov
  state the history only adds matching noise, so k = 0 (Alg. 4 as printed) is kept unless
  the data show that history helps.

Our choices (the thesis has no history): candidates (0, 1, 2, 4, 8), a quarter of the
episodes held out, groups of p = 10.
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
    """The chosen k and, per candidate, the held-out mean squared error, the mean error
    (bias of V̂_e - R_e) and the standard error of the paired excess over the best k."""

    k: int
    candidates: tuple[int, ...]
    mse: tuple[float, ...]
    bias: tuple[float, ...]
    excess_se: tuple[float, ...]
    n_heldout: int
    heldout_fraction: float

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class _Heldout:
    starts: np.ndarray
    actions: np.ndarray
    lengths: np.ndarray
    returns: np.ndarray


def _split(data: Transitions, fraction: float, seed: int) -> tuple[Transitions, _Heldout]:
    """Training transitions and the held-out episodes as padded action arrays."""
    if data.episode_ids is None:
        raise InputError("history: choosing k needs episode_ids")
    ids = np.unique(data.episode_ids)
    n_out = int(np.ceil(fraction * ids.size))
    if not 0.0 < fraction < 1.0 or n_out < 2 or n_out >= ids.size:
        raise InputError(f"history: need a held-out fraction in (0, 1) leaving >= 2 episodes "
                         f"on each side, got {fraction} of {ids.size}")
    out = np.random.default_rng(seed).permutation(ids)[:n_out]
    held = np.isin(data.episode_ids, out)
    h = data.subset(held)
    cuts = np.flatnonzero(np.r_[True, h.episode_ids[1:] != h.episode_ids[:-1]])
    lengths = np.diff(np.r_[cuts, len(h)])
    act = h.actions if data.discrete else h.actions.reshape(len(h), -1)
    pad = np.zeros((cuts.size, int(lengths.max())) + act.shape[1:], dtype=act.dtype)
    pos = np.arange(len(h)) - np.repeat(cuts, lengths)
    pad[np.repeat(np.arange(cuts.size), lengths), pos] = act
    heldout = _Heldout(h.observations[cuts], pad, lengths,
                       np.add.reduceat(h.rewards, cuts))
    return data.subset(~held), heldout


def _replayed(train: Transitions, held: _Heldout, k: int, p: int,
              config: MFMCConfig) -> np.ndarray:
    """V̂_e(k) for every held-out episode, in groups of p."""
    mf = MFMC(train, p, held.actions.shape[1], config=replace(config, history=k))
    out = np.empty(held.lengths.size)
    for g in range(0, out.size, p):
        sl = slice(g, g + p)
        out[sl] = mf.replay(held.actions[sl], held.starts[sl], held.lengths[sl]).episode_returns
    return out


def choose_history(data: Transitions, candidates: Sequence[int] = DEFAULT_CANDIDATES, *,
                   n_episodes: int = 10, heldout_fraction: float = 0.25, seed: int = 0,
                   config: MFMCConfig | None = None) -> HistoryChoice:
    """Pick MFMC's history length k by held-out replay error (see the module docstring).

    ``n_episodes`` is MFMC's p (the group size of the replays); ``config`` the other MFMC
    settings (its ``history`` is replaced by each candidate).
    """
    ks = tuple(sorted({int(k) for k in candidates}))
    if not ks or ks[0] < 0:
        raise InputError(f"history: candidates must be integers >= 0, got {list(candidates)}")
    train, held = _split(data, heldout_fraction, seed)
    cfg = config or MFMCConfig()
    # err(k) = mean_e (V̂_e(k) - R_e)²
    errors = np.stack([_replayed(train, held, k, n_episodes, cfg) - held.returns for k in ks])
    sq = errors**2
    best = int(np.argmin(sq.mean(axis=1)))
    # one-SE rule on the paired excess δ_e(k) = sq_e(k) - sq_e(k*)
    excess = sq - sq[best]
    se = excess.std(axis=1, ddof=1) / np.sqrt(sq.shape[1])
    pick = next(i for i in range(len(ks)) if excess[i].mean() <= se[i])
    return HistoryChoice(ks[pick], ks, tuple(float(v) for v in sq.mean(axis=1)),
                         tuple(float(v) for v in errors.mean(axis=1)),
                         tuple(float(v) for v in se), int(held.lengths.size),
                         float(heldout_fraction))
