"""Metrics of the nested evaluation, per stand and over stand seeds (thesis §4.2, Fig. 4-4).

Per stand, over all held-out cycles: MAE overall and for true remaining life < 100 / < 300;
the replacement ROC of Fig. 4-7 (positive = true remaining < w, alarm = point prediction < w);
50 % / 90 % interval coverage, mean CRPS and the PIT histogram, overall and < 100; and the
per-pack breakdown (short- against long-life packs, split at the widest gap between sorted
pack lives, as the stand's bimodal lives suggest).

Over stands: mean and 95 % Student-t interval of each stand's value (one value per stand
seed), and the same for the paired differences baseline − DP.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy import stats

from onboard.health.calibration import pit_histogram

SUBSETS = {"all": None, "lt100": 100, "lt300": 300}


def _cat(records: Sequence[dict[str, Any]], method: str, key: str) -> np.ndarray:
    return np.concatenate([r["scores"][method][key] for r in records])


def _subset(true: np.ndarray, name: str) -> np.ndarray:
    lim = SUBSETS[name]
    return np.ones(len(true), bool) if lim is None else true < lim


def method_metrics(records: Sequence[dict[str, Any]], method: str,
                   thresholds: Sequence[int]) -> dict[str, Any]:
    """All metrics of one method over the held-out cycles of one stand."""
    true = np.concatenate([r["true"] for r in records])
    pred = _cat(records, method, "pred")
    err = np.abs(pred - true)
    out: dict[str, Any] = {}
    for name in SUBSETS:
        m = _subset(true, name)
        ok = bool(m.any())
        out[f"mae_{name}"] = float(err[m].mean()) if ok else None
        out[f"cov50_{name}"] = float(_cat(records, method, "in50")[m].mean()) if ok else None
        out[f"cov90_{name}"] = float(_cat(records, method, "in90")[m].mean()) if ok else None
        out[f"crps_{name}"] = float(_cat(records, method, "crps")[m].mean()) if ok else None
    out["pit_all"] = pit_histogram(_cat(records, method, "pit"))
    out["pit_lt100"] = pit_histogram(_cat(records, method, "pit")[true < 100])
    roc = []
    for w in thresholds:
        pos, alarm = true < w, pred < w
        roc.append({"w": int(w),
                    "tpr": float(np.mean(alarm[pos])) if pos.any() else None,
                    "fpr": float(np.mean(alarm[~pos])) if (~pos).any() else None})
    out["roc"] = roc
    out.update(binned_curves(true, pred))
    return out


CURVE_EDGES = {"mae_by_remaining": 50, "alarm_by_remaining": 25, "truth_by_prediction": 25}
CURVE_MAX = 800


def binned_curves(true: np.ndarray, pred: np.ndarray, w: int = 50) -> dict[str, list[Any]]:
    """The curves of thesis Figs. 4-5 and 4-6 on fixed bins (None where a bin is empty):
    MAE per 50 cycles of true remaining life; fraction alarmed (prediction < ``w``) per 25
    cycles of true remaining life; fraction truly < ``w`` per 25 cycles of prediction."""
    def per_bin(x: np.ndarray, y: np.ndarray, width: int) -> list[float | None]:
        idx = np.clip((x // width).astype(np.int64), 0, CURVE_MAX // width - 1)
        n = np.bincount(idx, minlength=CURVE_MAX // width)
        tot = np.bincount(idx, weights=y, minlength=CURVE_MAX // width)
        return [float(t / k) if k else None for t, k in zip(tot, n, strict=True)]

    return {"mae_by_remaining": per_bin(true, np.abs(pred - true), 50),
            "alarm_by_remaining": per_bin(true, (pred < w).astype(float), 25),
            "truth_by_prediction": per_bin(np.maximum(pred, 0), (true < w).astype(float), 25)}


def per_pack(records: Sequence[dict[str, Any]], methods: Sequence[str]) -> dict[str, Any]:
    """Per pack: life and MAE (all, < 100) per method; short/long split and group means."""
    lives = {r["pack"]: int(r["true"].max()) + 1 for r in records}
    srt = sorted(lives.values())
    gap = int(np.argmax(np.diff(srt))) if len(srt) > 1 else 0
    split = (srt[gap] + srt[gap + 1]) / 2 if len(srt) > 1 else srt[0] + 0.5
    rows = []
    for r in records:
        row: dict[str, Any] = {"pack": r["pack"], "life": lives[r["pack"]],
                               "group": "short" if lives[r["pack"]] < split else "long"}
        near = r["true"] < 100
        for m in methods:
            e = np.abs(r["scores"][m]["pred"] - r["true"])
            row[m] = {"mae": float(e.mean()),
                      "mae_lt100": float(e[near].mean()) if near.any() else None}
        rows.append(row)
    groups: dict[str, Any] = {}
    for g in ("short", "long"):
        sel = [row for row in rows if row["group"] == g]
        groups[g] = {m: {"mae": float(np.mean([row[m]["mae"] for row in sel])) if sel else None,
                         "mae_lt100": float(np.mean([row[m]["mae_lt100"] for row in sel]))
                         if sel else None} for m in methods}
        groups[g]["n_packs"] = len(sel)
    return {"split_life": float(split), "packs": rows, "groups": groups}


def stand_summary(records: Sequence[dict[str, Any]], thresholds: Sequence[int]
                  ) -> dict[str, Any]:
    """Everything reported for one stand."""
    methods = list(records[0]["scores"])
    spread = np.array([r["spread"] for r in records])
    return {
        "methods": {m: method_metrics(records, m, thresholds) for m in methods},
        "per_pack": per_pack(records, methods),
        "dp_choice_per_fold": [r["dp_choice"] for r in records],
        "dp_inner_per_fold": [r["dp_inner"] for r in records],
        "chosen_k_per_fold": [r["chosen_k"] for r in records],
        "persistence_per_fold": [r["persistence"] for r in records],
        "n_behaviours_per_fold": [r["n_behaviours"] for r in records],
        "behaviour_spread_mean": dict(zip(("within_sd", "overall_sd", "within_iqr",
                                           "wide_fraction", "within_age_sd"),
                                          spread.mean(axis=0).tolist(), strict=True)),
        "n_cycles": int(sum(len(r["true"]) for r in records)),
    }


def mean_ci(values: Sequence[float]) -> dict[str, float | int | None]:
    """Mean and 95 % Student-t half-width over stands."""
    v = np.asarray([x for x in values if x is not None], float)
    if len(v) == 0:
        return {"mean": None, "ci95": None, "n": 0}
    half = float(stats.t.ppf(0.975, len(v) - 1) * v.std(ddof=1) / np.sqrt(len(v))) \
        if len(v) > 1 else None
    return {"mean": float(v.mean()), "ci95": half, "n": int(len(v))}


def _roc_at(m: dict[str, Any], w: int, key: str) -> float | None:
    return next((r[key] for r in m["roc"] if r["w"] == w), None)


SCALARS = ("mae_all", "mae_lt100", "mae_lt300", "cov50_all", "cov90_all", "cov50_lt100",
           "cov90_lt100", "crps_all", "crps_lt100")


def across_stands(stand_summaries: Sequence[dict[str, Any]], w: int = 50) -> dict[str, Any]:
    """Mean ± CI over stands of each scalar, TPR/FPR at ``w``, paired baseline − DP gaps."""
    methods = list(stand_summaries[0]["methods"])
    out: dict[str, Any] = {"methods": {}, "differences_vs_dp": {}}
    for m in methods:
        ms = [s["methods"][m] for s in stand_summaries]
        entry = {k: mean_ci([x[k] for x in ms]) for k in SCALARS}
        entry[f"tpr_w{w}"] = mean_ci([_roc_at(x, w, "tpr") for x in ms])
        entry[f"fpr_w{w}"] = mean_ci([_roc_at(x, w, "fpr") for x in ms])
        out["methods"][m] = entry
    for b in ("naive", "linear", "knn", "kmeans"):
        out["differences_vs_dp"][b] = {
            k: mean_ci([s["methods"][b][k] - s["methods"]["dp"][k] for s in stand_summaries])
            for k in ("mae_all", "mae_lt100", "mae_lt300")}
    return out
