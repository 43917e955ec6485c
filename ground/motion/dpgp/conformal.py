"""A split-conformal covariance scale fitted inside :meth:`DPGP.fit` and stored in the model
(kestrel deviation; the thesis does not calibrate its predictions).

:mod:`ground.motion.calibration` scales a predictor's covariance per horizon by
``c = q̂ / χ²₂(level)``, ``q̂`` the split-conformal quantile of held-out Mahalanobis² scores.
Done by ``predict-eval --calibration`` it calibrates one evaluation; stored in the model it
calibrates every later use of it: ``predict``, the mission planner's ``propagate`` and any
results computed from a saved model. :meth:`DPGP.fit` therefore holds out a random (fixed
seed ``HOLDOUT_SEED``, the same for every chain)
``prediction.calibration_fraction`` of the training tracks (at most
``prediction.calibration_max_tracks``), learns the patterns from the rest, and scores the
held-out tracks at their cut points (the cuts of :mod:`ground.motion.evaluate`: a quarter,
half and three quarters of the way along each track) at the horizons of
:func:`calibration_horizons`. Horizons with fewer than the ``⌈level / (1 − level)⌉`` scores
a quantile needs are left out; between calibrated horizons the scale is interpolated in
log c, outside them the nearest one is used
(:meth:`~ground.motion.calibration.CovarianceCalibration.scale_at`). With fewer than
``MIN_HELD_OUT`` held-out tracks nothing is held out and the model is not calibrated.
The fraction (10 %), the cap (100 tracks) and the horizons are kestrel's choices.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from ground.motion.base import Prediction
from ground.motion.calibration import CovarianceCalibration
from kestrel.tracks.trajectory import Trajectory

HOLDOUT_SEED = 0        # the hold-out depends on the tracks only, not on the chain's seed
MIN_HELD_OUT = 7        # 3 cuts each: at least 21 scores, enough for a 95 % quantile
N_HORIZONS = 8          # calibrated horizons, geometric from the step to the longest
CUT_FRACTIONS = (0.25, 0.5, 0.75)


def holdout_split(n: int, fraction: float, max_tracks: int, seed: int | None
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Indices (fit, held out) of ``n`` tracks: ``min(max_tracks, round(fraction · n))``
    drawn at random with ``seed`` (none when that is below ``MIN_HELD_OUT``)."""
    k = min(int(max_tracks), int(round(fraction * n)))
    if fraction <= 0 or k < MIN_HELD_OUT or n - k < 2:
        return np.arange(n), np.zeros(0, int)
    rng = np.random.default_rng(None if seed is None else [int(seed), 0xCA1])
    held = np.sort(rng.choice(n, size=k, replace=False))
    return np.setdiff1d(np.arange(n), held), held


def calibration_horizons(step: float, tracks: Sequence[Trajectory]) -> np.ndarray:
    """``N_HORIZONS`` horizons spaced geometrically from the integration ``step`` to half the
    90th percentile of the held-out tracks' durations (rounded to the step)."""
    dur = np.array([float(t.t[-1] - t.t[0]) for t in tracks if len(t) > 1])
    hi = 0.5 * float(np.percentile(dur, 90)) if len(dur) else step
    if hi <= step:
        return np.array([step])
    h = np.geomspace(step, hi, N_HORIZONS)
    return np.unique(np.maximum(step, np.round(h / step) * step))


def holdout_scores(predict: Callable[[Trajectory, np.ndarray], Prediction],
                   tracks: Sequence[Trajectory], horizons: np.ndarray
                   ) -> dict[float, np.ndarray]:
    """Mahalanobis² scores ``(x − x̂)ᵀ Σ⁻¹ (x − x̂)`` of ``predict`` on every held-out
    track's cuts, by horizon (a horizon is scored at a cut when the track lasts that long and
    the target was seen there, :func:`observed_at`; a cut must be an observed fix)."""
    out: dict[float, list[float]] = {float(h): [] for h in horizons}
    for tr in tracks:
        if len(tr) < 3:
            continue
        seen: set[int] = set()
        for f in CUT_FRACTIONS:
            k = int(np.searchsorted(tr.t, tr.t[0] + f * (tr.t[-1] - tr.t[0]), "right")) - 1
            if k < 1 or k in seen or not tr.observed[k]:
                continue
            seen.add(k)
            hs = horizons[tr.t[k] + horizons <= tr.t[-1] + 1e-9]
            hs = hs[observed_at(tr, tr.t[k] + hs)]
            if len(hs) == 0:
                continue
            pred = predict(tr.until(float(tr.t[k])), hs)
            d = tr.position_at(tr.t[k] + hs) - pred.mean
            for h, dj, cj in zip(hs, d, pred.cov, strict=True):
                out[float(h)].append(float(dj @ np.linalg.solve(cj, dj)))
    return {h: np.asarray(v) for h, v in out.items()}


def observed_at(tr: Trajectory, times: np.ndarray) -> np.ndarray:
    """(T,) bool: the track's position at ``times`` is known, i.e. each time is an observed
    fix or lies between two consecutive observed fixes (a partially observed track's unseen
    fixes are placeholders, not truth)."""
    t = np.asarray(times, float).reshape(-1)
    j = np.clip(np.searchsorted(tr.t, t - 1e-9), 0, len(tr) - 1)
    on_fix = np.abs(tr.t[j] - t) <= 1e-9
    prev = np.maximum(j - 1, 0)
    return np.where(on_fix, tr.observed[j], tr.observed[j] & tr.observed[prev])


def fit_scores(scores: dict[float, np.ndarray], level: float
               ) -> CovarianceCalibration | None:
    """:meth:`CovarianceCalibration.fit` on the horizons with enough finite scores for
    ``level`` (at least ``⌈level / (1 − level)⌉``); None when no horizon has enough."""
    need = int(np.ceil(level / (1.0 - level)))
    usable = {h: s for h, s in scores.items() if len(s) >= need and np.all(np.isfinite(s))}
    if not usable:
        return None
    return CovarianceCalibration.fit(usable, level)


def fit_calibration(predict: Callable[[Trajectory, np.ndarray], Prediction],
                    tracks: Sequence[Trajectory], step: float, level: float
                    ) -> CovarianceCalibration | None:
    """The stored scale: :func:`holdout_scores` at :func:`calibration_horizons`, each
    horizon with enough scores for ``level`` fitted by
    :meth:`CovarianceCalibration.fit`; None when no horizon has enough."""
    return fit_scores(holdout_scores(predict, tracks, calibration_horizons(step, tracks)),
                      level)


def to_json(cal: CovarianceCalibration | None, n_tracks: int) -> dict[str, Any] | None:
    """The model file's record of a calibration (None: not calibrated)."""
    if cal is None:
        return None
    return {"horizons_s": cal.horizons_s.tolist(), "scale": cal.scale.tolist(),
            "n": cal.n.astype(int).tolist(), "level": cal.level, "n_tracks": int(n_tracks)}


def from_json(doc: dict[str, Any] | None) -> CovarianceCalibration | None:
    """Inverse of :func:`to_json` (None for a record without a fitted scale, e.g. a mission's
    score window before it has enough scores)."""
    if not doc or "scale" not in doc:
        return None
    return CovarianceCalibration(np.asarray(doc["horizons_s"], float),
                                 np.asarray(doc["scale"], float),
                                 np.asarray(doc["n"], int), float(doc["level"]))
