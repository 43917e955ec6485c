"""Prediction (§3.2.2 "Classification and Prediction"): the flow of each pattern pushed
forward from the history's last point by moment matching, mixed by the pattern posterior.

One Gaussian per pattern (:mod:`ground.motion.moment_matching`, Girard et al. 2003, the
approximation of §3.1.1) is mixed with the posterior weights of eqs. 3.8–3.9
(``mode="average"``) or only the most likely pattern is kept (``mode="map"``, footnote 8).
Each pattern predicts from at most ``prediction.max_support`` support points (greedy
farthest-point subset, "subset of data", R&W §8.3.1) so that one propagation step is cheap:
:meth:`DPGP.predict` takes them from the pattern's members nearest to the history (the N_max
approximation the likelihoods use); :meth:`DPGP.propagate` (the planner, no history) uses a
cached subset of all members. Mixture components whose normalised weight is below
``WEIGHT_FLOOR`` are dropped and the rest renormalised (the largest is always kept): with
dropped mass ε ≤ K·10⁻³ this moves the mixture mean by at most ε/(1−ε)·max_j |μ_j − μ|.

Noise (kestrel deviation, ``prediction.include_noise``): a target's deviation from the flow
persists, so the multi-step covariance is that of the noise-free flow plus ``t² σ_n²``
(Δx_noise = ε·t with ε ~ N(0, σ_n²) drawn once per path), not the ``t·Δt σ_n²`` of
independent per-step noise.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ground.motion.base import Prediction
from ground.motion.dpgp.fallback import propagate_velocity_prior
from ground.motion.dpgp.likelihoods import ALL_POINTS, nearest
from ground.motion.dpgp.options import Settings
from ground.motion.dpgp.recent import own_motion_hyp
from ground.motion.dpgp.state import DPGPState, Pattern
from ground.motion.dpgp.tuples import descriptor
from ground.motion.moment_matching import (
    PatternSupport,
    StackedSupports,
    mix_gaussians,
    propagate_stacked,
)

WEIGHT_FLOOR = 1e-3
STACK_CACHE_SIZE = 16   # stacked-support sets kept for propagate (see propagate_grid)


def farthest_point_subset(X: np.ndarray, k: int, min_spacing: float = 0.0) -> np.ndarray:
    """Indices of at most ``k`` points of ``X (n, 2)`` chosen greedily to be far apart
    (k-centre), starting from the point nearest the centroid, stopping early once every
    point is within ``min_spacing`` of a chosen one; deterministic. O(n k)."""
    n = len(X)
    if k >= n and min_spacing <= 0:
        return np.arange(n)
    first = int(np.argmin(((X - X.mean(0)) ** 2).sum(1)))
    sel = [first]
    d = ((X - X[first]) ** 2).sum(1)
    ms2 = min_spacing * min_spacing
    for _ in range(min(k, n) - 1):
        j = int(np.argmax(d))
        if d[j] <= ms2:
            break
        sel.append(j)
        d = np.minimum(d, ((X - X[j]) ** 2).sum(1))
    return np.array(sel)


def above_floor(w: np.ndarray) -> np.ndarray:
    """Mixture components kept for prediction, for normalised weights ``w``: those at or
    above ``WEIGHT_FLOOR`` (the most likely one always)."""
    return w >= min(WEIGHT_FLOOR, float(w.max()))


def support_of(cfg: Settings, st: DPGPState, p: Pattern, members: Sequence[int]
               ) -> PatternSupport:
    """Prediction support of pattern ``p`` from the points of ``members``: a greedy
    farthest-point subset of at most ``max_support`` points, stopping once every point is
    within ``support_spacing × min(w)`` of one."""
    X, Y, g = st.gather_groups(list(members), ALL_POINTS)
    w_min = float(np.exp(p.log_hyp[:, 2:]).min())
    if len(X) > 16:
        sel = farthest_point_subset(X, cfg.prediction.max_support,
                                    cfg.prediction.support_spacing * w_min)
        X, Y, g = X[sel], Y[sel], g[sel]
    return PatternSupport.build(X, Y, np.exp(p.log_hyp), g, cfg.rho)


def supports(cfg: Settings, st: DPGPState) -> list[PatternSupport]:
    """Per pattern (published order), the prediction support from all members (cached)."""
    out = []
    for lab in st.order:
        p = st.patterns[lab]
        if p.support is None:
            p.support = support_of(cfg, st, p, p.members)
        out.append(p.support)
    return out


def new_support(st: DPGPState) -> PatternSupport:
    """The new pattern's "flow": no data, the prior median hyperparameters (zero flow with
    the prior variance: the target stays where it is)."""
    return PatternSupport.build(np.zeros((0, 2)), np.zeros((0, 2)), st.prior_median)


def components(cfg: Settings, st: DPGPState, weights: np.ndarray | None,
               sups: list[PatternSupport] | None = None
               ) -> list[tuple[float, PatternSupport]]:
    """(weight, support) of the mixture components kept (weights (K,) or (K+1,), default the
    DP prior's: pattern sizes and α), renormalised."""
    sups = supports(cfg, st) if sups is None else sups
    K = len(sups)
    if weights is None:
        weights = np.append(st.pattern_sizes(), st.alpha)
    w = np.asarray(weights, float).reshape(-1)
    if len(w) not in (K, K + 1):
        raise ValueError(f"weights must have length {K} or {K + 1}, got {len(w)}")
    if np.any(w < 0) or w.sum() <= 0:
        raise ValueError("weights must be non-negative and not all zero")
    w = w / w.sum()
    allsup = list(sups) + ([new_support(st)] if len(w) == K + 1 else [])
    keep = above_floor(w)
    comps = [(float(wj), s) for wj, s, k in zip(w, allsup, keep, strict=True) if k]
    tot = sum(c[0] for c in comps)
    return [(wj / tot, s) for wj, s in comps]


def nearest_supports(cfg: Settings, st: DPGPState, X: np.ndarray, w: np.ndarray
                     ) -> list[PatternSupport] | None:
    """Supports for :meth:`DPGP.predict` given the history's flow-tuple positions ``X``:
    for the patterns :func:`components` keeps, from their ``n_nearest`` members nearest to
    the history (the others keep their cached support as a placeholder; they are dropped
    there); None (the cached ones) when the history has no tuples."""
    if len(X) == 0:
        return None
    cached = supports(cfg, st)
    w = np.asarray(w, float)
    keep = above_floor(w / w.sum()) if w.sum() > 0 else np.zeros(len(w), bool)
    desc = descriptor(X)
    out = []
    for j, lab in enumerate(st.order):
        if keep[j]:
            p = st.patterns[lab]
            out.append(support_of(cfg, st, p, nearest(cfg, st, desc, p.members,
                                                      cfg.n_nearest)))
        else:
            out.append(cached[j])
    return out


def time_grid(horizons_s: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Integration times (steps of ``dt`` up to the largest horizon, plus the horizons) and
    the horizons as an array."""
    h = np.asarray(horizons_s, float).reshape(-1)
    if np.any(h < 0) or not np.all(np.isfinite(h)):
        raise ValueError("horizons must be finite and >= 0")
    hmax = float(h.max()) if len(h) else 0.0
    base = np.arange(dt, hmax + 1e-9 * dt, dt) if hmax > 0 else np.zeros(0)
    grid = np.unique(np.concatenate([base, h[h > 0]]))
    return grid, h


def at_horizons(x0: np.ndarray, grid: np.ndarray, h: np.ndarray, mean: np.ndarray,
                cov: np.ndarray) -> Prediction:
    """The grid's Gaussians at the horizons (horizon 0: the last point, no uncertainty)."""
    out_m = np.empty((len(h), 2))
    out_c = np.zeros((len(h), 2, 2))
    for j, hj in enumerate(h):
        if hj <= 0:
            out_m[j] = x0
        else:
            k = int(np.searchsorted(grid, hj - 1e-9 * max(1.0, hj)))
            out_m[j], out_c[j] = mean[k], cov[k]
    return Prediction(out_m, out_c)


def _stacked(st: DPGPState, sups: list[PatternSupport], cacheable: bool) -> StackedSupports:
    """Padded per-pattern constants, built once per set of supports: a pattern change
    rebuilds its support object, so object identity is the cache key (the cached entry holds
    the supports, so their ids cannot be reused while it lives); a few entries are kept
    because the planner alternates between targets' weight vectors."""
    key = tuple(id(s) for s in sups)
    stk = st.stack_cache.get(key)
    if stk is None or not stk.matches(sups):
        stk = StackedSupports.build(sups)
        if cacheable:
            if len(st.stack_cache) >= STACK_CACHE_SIZE:
                st.stack_cache.clear()
            st.stack_cache[key] = stk
    return stk


def propagate_grid(cfg: Settings, st: DPGPState, mu0: np.ndarray, S0: np.ndarray,
                   weights: np.ndarray | None, dts: np.ndarray,
                   extra: tuple[np.ndarray, np.ndarray] | None = None,
                   sups: list[PatternSupport] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Moment-matched propagation of ``N(mu0, S0)`` over steps ``dts`` through each kept
    component (``extra``: the history's own flow tuples added to every support), mixed."""
    comps = components(cfg, st, weights, sups)
    with_extra = extra is not None and len(extra[0]) > 0
    if with_extra:
        assert extra is not None
        comps = [(w, s.with_points(*extra)) for w, s in comps]
    if len(dts) == 0:
        return np.zeros((0, 2)), np.zeros((0, 2, 2))
    stk = _stacked(st, [s for _, s in comps], not with_extra)
    ms, cs = propagate_stacked(mu0, S0, stk, dts, False)
    if cfg.prediction.include_noise:
        # the target's own deviation from the flow persists: Δx_noise = ε·t
        elapsed = np.cumsum(dts)
        sn2 = stk.hyp[:, :, 1] ** 2                                  # (K, 2)
        e2 = elapsed ** 2
        cs[:, :, 0, 0] += e2[None, :] * sn2[:, 0:1]
        cs[:, :, 1, 1] += e2[None, :] * sn2[:, 1:2]
    if len(comps) == 1:
        return ms[0], cs[0]
    return mix_gaussians(np.array([c[0] for c in comps]), ms, cs)


def predict_grid(cfg: Settings, st: DPGPState, x0: np.ndarray, w: np.ndarray,
                 dts: np.ndarray, hist: tuple[np.ndarray, np.ndarray], X: np.ndarray,
                 own: tuple[np.ndarray, np.ndarray] | None = None
                 ) -> tuple[np.ndarray, np.ndarray]:
    """:meth:`DPGP.predict` on the step grid ``dts`` from the last point ``x0``: the learned
    patterns (conditioned on their members nearest the history's tuple positions ``X`` and on
    the history's last tuples ``hist``) by :func:`propagate_grid` and, when ``w`` (K+1,) has a
    new-pattern weight and ``prediction.new_pattern_mean="velocity"``, the new pattern by
    :func:`~ground.motion.dpgp.fallback.propagate_velocity_prior` conditioned on the tuples
    ``own`` (default ``hist``) with the hyperparameters of
    :func:`~ground.motion.dpgp.recent.own_motion_hyp`, mixed with the weights
    (eq. 3.8; components below ``WEIGHT_FLOOR`` dropped as in :func:`components`)."""
    K = len(st.order)
    zero = np.zeros((2, 2))
    if cfg.prediction.new_pattern_mean == "zero" or len(w) == K:
        return propagate_grid(cfg, st, x0, zero, w, dts, hist, nearest_supports(cfg, st, X, w))
    w = np.asarray(w, float) / float(np.sum(w))
    keep = above_floor(w)
    parts: list[tuple[float, np.ndarray, np.ndarray]] = []
    if K and keep[:K].any():
        wk = w[:K]
        parts.append((float(wk[keep[:K]].sum()),
                      *propagate_grid(cfg, st, x0, zero, wk, dts, hist,
                                      nearest_supports(cfg, st, X, wk))))
    if keep[K]:
        ox, oy = hist if own is None else own
        parts.append((float(w[K]), *propagate_velocity_prior(
            x0, ox, oy, own_motion_hyp(cfg, st), dts, cfg.prediction.include_noise)))
    if len(parts) == 1:
        return parts[0][1], parts[0][2]
    return mix_gaussians(np.array([p[0] for p in parts]), np.stack([p[1] for p in parts]),
                         np.stack([p[2] for p in parts]))


def sample_paths(cfg: Settings, comps: list[tuple[float, PatternSupport]], x0: np.ndarray,
                 dts: np.ndarray, n_samples: int, rng: np.random.Generator) -> np.ndarray:
    """The sampling reference of Joseph et al. (2010) (§3.1.1): a pattern per path from the
    component weights, then repeatedly a derivative from the GP predictive at the current
    position, ``x ← x + f Δt``; with noise, one persistent offset ε ~ N(0, σ_n²) per path.
    Returns the positions (L, S, 2) after each step."""
    cw = np.array([c[0] for c in comps])
    which = rng.choice(len(comps), size=n_samples, p=cw / cw.sum())
    x = np.tile(np.asarray(x0, float), (n_samples, 1))
    path = np.empty((len(dts), n_samples, 2))
    eps = np.zeros((n_samples, 2))
    if cfg.prediction.include_noise:
        for j, (_, s) in enumerate(comps):
            sel = which == j
            eps[sel] = s.hyp[:, 1] * rng.standard_normal((int(sel.sum()), 2))
    for k, dtk in enumerate(dts):
        f = np.empty_like(x)
        for j, (_, s) in enumerate(comps):
            sel = which == j
            if sel.any():
                m, v = s.predict(x[sel], False)
                f[sel] = m + np.sqrt(v) * rng.standard_normal(m.shape) + eps[sel]
        x = x + f * dtk
        path[k] = x
    return path
