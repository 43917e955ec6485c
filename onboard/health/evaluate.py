"""Leave-one-pack-out evaluation of thesis §4.2 (DP model vs the four baselines).

For each held-out pack: train the DP model and the baselines on the other packs, then predict
every cycle of the held-out pack in order. The DP prediction of a cycle is the median of the
running remaining-life distribution (:class:`onboard.health.life.RemainingLifeTracker`);
``dp_per_cycle`` is the median of that cycle's eq. 4.10 alone (no running filter).

Metrics per method: ``mae`` (all cycles), ``mae_remaining_lt_100``, ``mae_remaining_lt_300``
(cycles whose *true* remaining life is below 100 / 300) and the replacement trade-off of §4.2.2
/ Fig. 4-7: for each threshold w, positive = true remaining < w, predicted positive = point
prediction < w (the same rule for every method; for the DP the point prediction is the median,
so "median < w" ⇔ "P(remaining < w) > 0.5" up to grid rounding); ``tpr`` = TP/(TP+FN),
``fpr`` = FP/(FP+TN).

k for k-NN and k-means is swept (``DEFAULT_KS``) and, as in the thesis ("We chose the
best-performing value of k for each plot"), the reported k is the best of the sweep *on the test
folds* (lowest overall MAE); this favours the baselines. Each sweep entry is reported too, and
``best_of_sweep`` gives the best value of every metric over k.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import partial
from typing import Any

import numpy as np

from kestrel.executor import Executor, make_executor
from onboard.health.baselines import (
    DEFAULT_KS,
    CurveFeatures,
    KMeansBaseline,
    KNNBaseline,
    LinearBaseline,
    NaiveBaseline,
)
from onboard.health.data import CoolingCycle
from onboard.health.dpmixture import CoolingBehaviourModel
from onboard.health.dpmixture.model_io import encode_settings
from onboard.health.life import RemainingLifeTracker, pmf_quantile

DEFAULT_THRESHOLDS: tuple[int, ...] = (10, 20, 30, 50, 75, 100, 150, 200)


def run_fold(cycles: Sequence[CoolingCycle], remaining: np.ndarray, test_pack: str, *,
             seed: int, dp_params: dict[str, Any], ks: Sequence[int],
             kmeans_ks: Sequence[int]) -> dict[str, Any]:
    """Train on all packs but ``test_pack``; predict the held-out pack's cycles in order."""
    is_test = np.array([c.pack_id == test_pack for c in cycles])
    train = [c for c, m in zip(cycles, is_test, strict=True) if not m]
    test = sorted((c for c, m in zip(cycles, is_test, strict=True) if m), key=lambda c: c.cycle)
    r_train = remaining[~is_test]
    order = np.argsort([c.cycle for c in cycles if c.pack_id == test_pack], kind="stable")
    r_test = remaining[is_test][order]
    out: dict[str, Any] = {"pack": test_pack, "true": r_test}

    dp = CoolingBehaviourModel(random_state=seed, **dp_params).fit(train, r_train)
    post = dp.behaviour_posteriors(test)
    tracker = RemainingLifeTracker(dp)
    med, per_cycle, pbelow50 = [], [], []
    for c, p in zip(test, post, strict=True):
        est = tracker.update_posterior(p, c.cycle)
        med.append(est.median)
        pbelow50.append(est.prob_below_w)
        per_cycle.append(pmf_quantile(p @ dp.life_pmf_, 0.5))
    out["dp"] = np.array(med)
    out["dp_per_cycle"] = np.array(per_cycle)
    out["dp_p_below_50"] = np.array(pbelow50)
    out["dp_n_behaviours"] = dp.n_behaviours_
    out["dp_behaviour"] = np.argmax(post, axis=1)
    out["tracker_settings"] = tracker.settings()
    out["naive"] = NaiveBaseline().fit(train, r_train).predict(test)
    out["linear"] = LinearBaseline().fit(train, r_train).predict(test)
    knn = KNNBaseline().fit(train, r_train)
    out["knn"] = knn.predict_sweep(test, ks)
    feats = CurveFeatures().fit(train)
    x_train, x_test = feats.transform(train), feats.transform(test)
    out["kmeans"] = {k: KMeansBaseline(k, random_state=seed).fit_features(x_train, r_train)
                     .predict_features(x_test) for k in kmeans_ks}
    return out


def metrics(true: np.ndarray, pred: np.ndarray, thresholds: Sequence[int]) -> dict[str, Any]:
    """MAE overall / for true remaining < 100 and < 300, and (tpr, fpr) per threshold w."""
    err = np.abs(pred - true)

    def mae(mask: np.ndarray) -> float | None:
        return float(err[mask].mean()) if mask.any() else None

    roc = []
    for w in thresholds:
        pos, pp = true < w, pred < w
        tp, fn = int(np.sum(pos & pp)), int(np.sum(pos & ~pp))
        fp, tn = int(np.sum(~pos & pp)), int(np.sum(~pos & ~pp))
        roc.append({"w": int(w), "tpr": tp / (tp + fn) if tp + fn else None,
                    "fpr": fp / (fp + tn) if fp + tn else None})
    return {"mae": mae(np.ones_like(true, bool)), "mae_remaining_lt_100": mae(true < 100),
            "mae_remaining_lt_300": mae(true < 300), "roc": roc}


@dataclass(frozen=True)
class EvaluationSettings:
    """What a leave-one-pack-out evaluation fits and scores.

    seed : seed of every stochastic model; dp_params : keyword arguments of
    :class:`CoolingBehaviourModel`; ks : the k-NN baseline's candidate k; kmeans_ks : the
    k-means baseline's candidate k (``None``: the same as ``ks``); thresholds : the remaining-life
    thresholds ``w`` of the ROC points."""

    seed: int = 0
    dp_params: Mapping[str, Any] = field(default_factory=dict)
    ks: Sequence[int] = DEFAULT_KS
    kmeans_ks: Sequence[int] | None = None
    thresholds: Sequence[int] = DEFAULT_THRESHOLDS


def evaluate(
    cycles: Sequence[CoolingCycle], remaining: np.ndarray,
    settings: EvaluationSettings | None = None, *,
    jobs: int = 1, progress: Callable[..., Any] | None = None,
    executor: Executor | None = None,
) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """Leave-one-pack-out over all packs → (JSON-ready summary, per-fold raw predictions).

    One task per held-out pack (key ``"pack <id>"``), on ``executor`` (default: ``jobs``
    local processes); every fold uses ``settings.seed``, whoever runs it."""
    settings = EvaluationSettings() if settings is None else settings
    seed, ks, thresholds = settings.seed, settings.ks, settings.thresholds
    cycles = list(cycles)
    remaining = np.asarray(remaining)
    packs = sorted({c.pack_id for c in cycles})
    if len(packs) < 2:
        raise ValueError("leave-one-pack-out needs at least two packs")
    kmeans_ks = tuple(ks if settings.kmeans_ks is None else settings.kmeans_ks)
    kw = {"seed": seed, "dp_params": dict(settings.dp_params), "ks": tuple(ks),
          "kmeans_ks": kmeans_ks}
    ex = make_executor(jobs=jobs) if executor is None else executor
    folds = ex.map(partial(run_fold, cycles, remaining, **kw), {f"pack {p}": p for p in packs},
                   progress=progress).values()
    summary = summarise(folds, ks, kmeans_ks, thresholds)
    summary["settings"] = {
        "seed": seed,
        "dp": encode_settings(CoolingBehaviourModel(random_state=seed, **kw["dp_params"])
                              .get_params()),
        "tracker": folds[0]["tracker_settings"],
        "kmeans_restarts": KMeansBaseline(1).n_init,
    }
    return summary, folds


def _cat(folds: list[dict[str, Any]], key: str, k: int | None = None) -> np.ndarray:
    return np.concatenate([f[key] if k is None else f[key][k] for f in folds])


def summarise(folds: list[dict[str, Any]], ks: Sequence[int], kmeans_ks: Sequence[int],
              thresholds: Sequence[int]) -> dict[str, Any]:
    true = _cat(folds, "true")
    methods: dict[str, Any] = {}
    for name in ("dp", "dp_per_cycle", "naive", "linear"):
        methods[name] = metrics(true, _cat(folds, name), thresholds)
    methods["dp"]["n_behaviours_per_fold"] = [int(f["dp_n_behaviours"]) for f in folds]
    for name, sweep_ks in (("knn", ks), ("kmeans", kmeans_ks)):
        sweep = {int(k): metrics(true, _cat(folds, name, k), thresholds) for k in sweep_ks}
        best_k = min(sweep, key=lambda k: sweep[k]["mae"])
        entry = dict(sweep[best_k])
        entry["k"] = best_k
        entry["k_selection"] = "lowest overall MAE over the sweep, on the test folds"
        best: dict[str, Any] = {}
        for metric in ("mae", "mae_remaining_lt_100", "mae_remaining_lt_300"):
            kk = [k for k in sweep if sweep[k][metric] is not None]
            if kk:
                kb = min(kk, key=lambda k, m=metric: sweep[k][m])
                best[metric] = {"k": kb, "value": sweep[kb][metric]}
        entry["best_of_sweep"] = best
        entry["sweep"] = [{"k": k, **{m: v for m, v in sweep[k].items()}} for k in sweep]
        methods[name] = entry
    return {"methods": methods, "n_packs": len(folds), "n_cycles": int(len(true)),
            "thresholds": [int(w) for w in thresholds]}


def point_predictions(folds: list[dict[str, Any]], summary: dict[str, Any]
                      ) -> dict[str, np.ndarray]:
    """Concatenated predictions per method (k-NN / k-means at their reported k)."""
    out = {"true": _cat(folds, "true")}
    for name in ("dp", "dp_per_cycle", "naive", "linear"):
        out[name] = _cat(folds, name)
    for name in ("knn", "kmeans"):
        out[name] = _cat(folds, name, summary["methods"][name]["k"])
    return out
