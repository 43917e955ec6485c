"""Calibration of remaining-life distributions: interval coverage, CRPS, PIT (thesis §4.2).

Every predictive distribution is a pmf on the integer grid l = 0..G−1 (rows of an [n, G]
array); ``true`` holds the realised remaining lives (clipped onto the grid).

* central interval of level 1 − a: [F⁻¹(a/2), F⁻¹(1 − a/2)] with F⁻¹(q) the smallest l with
  F(l) ≥ q; coverage = fraction of ``true`` inside (both ends included);
* CRPS (Gneiting & Raftery 2007) on the integer grid: Σ_l (F(l) − 1{l ≥ y})²;
* PIT, mid-point form for a discrete predictive: F(y − 1) + ½ p(y) (uniform when calibrated).

Point predictors get a distribution from their empirical residuals on validation packs
(:func:`residual_pmfs`): l̂ + r for every residual r, histogrammed on the grid.

Distributions that are too narrow or biased on validation packs are recalibrated by their
validation PIT values (:func:`pit_recalibrate`, Kuleshov et al. 2018): F'(l) = R(F(l)) with R
the empirical CDF of the PIT values, so that the PIT of F' is uniform on the validation packs.
"""

from __future__ import annotations

import numpy as np

PIT_BINS = 10


def quantiles(pmfs: np.ndarray, q: float) -> np.ndarray:
    """F⁻¹(q) per row: smallest grid index with F ≥ q·F(end)."""
    cdf = np.cumsum(pmfs, axis=1)
    hit = cdf >= q * cdf[:, -1:] - 1e-12
    return np.argmax(hit, axis=1).astype(float)


def _true_idx(true: np.ndarray, size: int) -> np.ndarray:
    return np.clip(np.rint(np.asarray(true, float)).astype(np.int64), 0, size - 1)


def coverage(pmfs: np.ndarray, true: np.ndarray, level: float) -> float:
    """Fraction of ``true`` inside the central ``level`` interval."""
    a = (1 - level) / 2
    lo, hi = quantiles(pmfs, a), quantiles(pmfs, 1 - a)
    y = _true_idx(true, pmfs.shape[1])
    return float(np.mean((y >= lo) & (y <= hi)))


def crps(pmfs: np.ndarray, true: np.ndarray) -> np.ndarray:
    """CRPS per row (cycles): Σ_l (F(l) − 1{l ≥ y})²."""
    cdf = np.cumsum(pmfs, axis=1)
    cdf = cdf / cdf[:, -1:]
    y = _true_idx(true, pmfs.shape[1])
    step = np.arange(pmfs.shape[1])[None, :] >= y[:, None]
    return np.sum((cdf - step) ** 2, axis=1)


def pit(pmfs: np.ndarray, true: np.ndarray) -> np.ndarray:
    """Mid-point PIT per row: F(y − 1) + ½ p(y)."""
    p = pmfs / pmfs.sum(axis=1, keepdims=True)
    cdf = np.cumsum(p, axis=1)
    y = _true_idx(true, pmfs.shape[1])
    r = np.arange(len(y))
    return cdf[r, y] - 0.5 * p[r, y]


def pit_histogram(values: np.ndarray, bins: int = PIT_BINS) -> list[float]:
    """Fraction of PIT values per equal-width bin on [0, 1] (1/bins each when calibrated)."""
    h, _ = np.histogram(np.clip(values, 0, 1), bins=bins, range=(0.0, 1.0))
    return [float(x) for x in h / max(len(values), 1)]


def residual_pmfs(pred: np.ndarray, residuals: np.ndarray, size: int) -> np.ndarray:
    """Predictive pmfs [n, G] of point predictions + empirical residuals (clipped on grid)."""
    res = np.asarray(residuals, float)
    if res.size == 0:
        res = np.zeros(1)
    idx = np.clip(np.rint(np.asarray(pred, float)[:, None] + res[None, :]).astype(np.int64),
                  0, size - 1)
    rows = np.repeat(np.arange(len(pred)), res.size)
    out = np.bincount(rows * size + idx.ravel(), minlength=len(pred) * size).astype(float)
    return out.reshape(len(pred), size) / res.size


def pit_map(pit_values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Knots (x, R(x)) of the piecewise-linear empirical CDF R of validation PIT values,
    pinned at (0, 0) and (1, 1)."""
    v = np.sort(np.clip(np.asarray(pit_values, float), 0.0, 1.0))
    if v.size == 0:
        return np.array([0.0, 1.0]), np.array([0.0, 1.0])
    ecdf = (np.arange(1, v.size + 1) - 0.5) / v.size
    return np.concatenate([[0.0], v, [1.0]]), np.concatenate([[0.0], ecdf, [1.0]])


def pit_recalibrate(pmfs: np.ndarray, knots: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """Rows with CDF F'(l) = R(F(l)), R from :func:`pit_map` → pmfs [n, G]."""
    cdf = np.cumsum(pmfs, axis=1)
    cdf = cdf / cdf[:, -1:]
    new = np.interp(cdf, knots[0], knots[1])
    new[:, -1] = 1.0
    return np.diff(new, axis=1, prepend=0.0)


def summary(pmfs: np.ndarray, true: np.ndarray, masks: dict[str, np.ndarray]
            ) -> dict[str, dict[str, float | list[float] | None]]:
    """Coverage at 50 % / 90 %, mean CRPS and PIT histogram on each subset mask."""
    out: dict[str, dict[str, float | list[float] | None]] = {}
    c = crps(pmfs, true)
    p = pit(pmfs, true)
    for name, m in masks.items():
        if not m.any():
            out[name] = {"coverage_50": None, "coverage_90": None, "crps": None, "pit": None}
            continue
        out[name] = {"coverage_50": coverage(pmfs[m], true[m], 0.5),
                     "coverage_90": coverage(pmfs[m], true[m], 0.9),
                     "crps": float(c[m].mean()), "pit": pit_histogram(p[m])}
    return out
