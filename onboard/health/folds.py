"""One training job of the nested protocol: train every method once, predict some packs.

A :class:`FoldTask` names a stand, the packs held out of training and the packs to predict.
:func:`run_task` trains the DP model (Algorithm 3) and the four baselines of thesis §4.2 on
the other packs and returns, for each predicted pack, everything the filters and metrics need
(behaviour posteriors, the baselines' predictions for every k of the sweeps). Results are
cached as ``.npz`` (never pickled) keyed by the task, so a re-run evaluates new filter
variants without retraining.

The DP model may be trained on every ``train_stride``-th cycle of each training pack (a
compute budget: consecutive cooling curves are nearly identical); the baselines always see
every training cycle, which can only favour them.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import asdict, dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
from sklearn.linear_model import LinearRegression
from sklearn.neighbors import NearestNeighbors

from kestrel.atomic import write_npz_atomic
from onboard.health.baselines import CurveFeatures, KMeansBaseline, NaiveBaseline
from onboard.health.data import CoolingCycle, load_dataset
from onboard.health.dpmixture import CoolingBehaviourModel
from onboard.health.filters import LifeModel, learn_persistence
from onboard.health.stages import StageTable


@dataclass(frozen=True)
class TrainSettings:
    """Training choices shared by every task (recorded in the results JSON)."""

    seed: int = 0
    n_sweeps: int = 15
    train_stride: int = 3
    sigma_l: float = 25.0
    sigma_age: float = 25.0
    """Age bandwidth σ_c of :mod:`~onboard.health.stages` (the thesis has none; = σ_l)."""
    ks: tuple[int, ...] = (1, 2, 5, 10, 20, 50, 100, 200, 300)
    kmeans_ks: tuple[int, ...] = (20, 50, 100, 300)
    kmeans_restarts: int = 1
    """k-means restarts (the thesis gives none; 1 is scikit-learn's default for k-means++
    and keeps the sweep affordable)."""


@dataclass(frozen=True)
class FoldTask:
    """Train without ``held_out`` on the stand in ``stand_dir``; predict ``predict``."""

    stand_dir: str
    held_out: tuple[str, ...]
    predict: tuple[str, ...]
    settings: TrainSettings

    def key(self) -> str:
        blob = json.dumps(asdict(self), sort_keys=True).encode()
        return hashlib.sha256(blob).hexdigest()[:20]


@lru_cache(maxsize=2)
def _stand(stand_dir: str) -> tuple[list[CoolingCycle], dict[str, int], np.ndarray]:
    d = Path(stand_dir)
    cycles, packs, rem = load_dataset(d / "cooling_cycles.csv", d / "packs.csv")
    return list(cycles), dict(packs), np.asarray(rem)


def behaviour_spread(model: CoolingBehaviourModel, sigma_age: float) -> dict[str, float]:
    """Life-stage pooling (thesis §4.2.2): spread of remaining life inside behaviours.

    ``within_sd``: count-weighted mean of each behaviour's standard deviation of its members'
    remaining lives; ``overall_sd``: that of all training cycles; ``within_iqr``: likewise for
    the inter-quartile range; ``wide_fraction``: share of training cycles in behaviours whose
    IQR exceeds 100 cycles; ``within_age_sd``: the count-weighted sd inside behaviour × age
    band of 50 cycles (what conditioning on age leaves, :mod:`~onboard.health.stages`).
    """
    rems = [np.asarray(r, float) for r in model.train_remaining_]
    n = np.array([len(r) for r in rems], float)
    sds = np.array([r.std() if len(r) > 1 else 0.0 for r in rems])
    iqr = np.array([np.subtract(*np.percentile(r, [75, 25])) if len(r) > 1 else 0.0
                    for r in rems])
    allr = np.concatenate(rems)
    return {"within_sd": float(n @ sds / n.sum()), "overall_sd": float(allr.std()),
            "within_iqr": float(n @ iqr / n.sum()),
            "wide_fraction": float(n[iqr > 100].sum() / n.sum()),
            "within_age_sd": StageTable.of(model, sigma_age).spread_by_age()}


def _baselines(train: list[CoolingCycle], r_train: np.ndarray, test: list[CoolingCycle],
               s: TrainSettings) -> dict[str, np.ndarray]:
    """The four baselines of :mod:`~onboard.health.baselines` from one feature computation
    (naive; linear; k-NN and k-means for every k of their sweeps), clipped at 0 cycles."""
    feats = CurveFeatures().fit(train)
    x_train, x_test = feats.transform(train), feats.transform(test)
    r = np.asarray(r_train, float)
    lin = LinearRegression().fit(x_train, r).predict(x_test)
    kmax = min(max(s.ks), len(r))
    _, idx = NearestNeighbors().fit(x_train).kneighbors(x_test, n_neighbors=kmax)
    csum = np.cumsum(r[idx], axis=1)
    knn = np.stack([csum[:, min(k, kmax) - 1] / min(k, kmax) for k in s.ks])
    kmeans = np.stack([
        KMeansBaseline(k, n_init=s.kmeans_restarts, random_state=s.seed)
        .fit_features(x_train, r).predict_features(x_test) for k in s.kmeans_ks])
    return {"naive": NaiveBaseline().fit(train, r).predict(test),
            "linear": np.maximum(lin, 0.0), "knn": knn, "kmeans": kmeans}


def run_task(task: FoldTask) -> dict[str, np.ndarray]:
    """Train on the stand minus ``held_out``; flat dict of arrays (the cache's content)."""
    cycles, _, rem = _stand(task.stand_dir)
    s = task.settings
    held = set(task.held_out)
    tr_idx = [i for i, c in enumerate(cycles) if c.pack_id not in held]
    dp_idx = [i for i in tr_idx if cycles[i].cycle % s.train_stride == 0]
    te_idx = sorted((i for i, c in enumerate(cycles) if c.pack_id in set(task.predict)),
                    key=lambda i: (cycles[i].pack_id, cycles[i].cycle))
    dp_train = [cycles[i] for i in dp_idx]
    model = CoolingBehaviourModel(n_sweeps=s.n_sweeps, sigma_l=s.sigma_l,
                                  random_state=s.seed).fit(dp_train, rem[dp_idx])
    lm = LifeModel.of(model)
    lam = learn_persistence([c.pack_id for c in dp_train], [c.cycle for c in dp_train],
                            model.assignments_, rem[dp_idx], lm)
    test = [cycles[i] for i in te_idx]
    out: dict[str, np.ndarray] = {
        "life_pmf": lm.life_pmf, "weights": lm.weights,
        # the smoothed training lives; the evaluation adds the new-pack term itself
        "total_pmf": np.asarray(model.initial_pmf_, float),
        "persistence": np.array(lam), "n_behaviours": np.array(model.n_behaviours_),
        "spread": np.array(list(behaviour_spread(model, s.sigma_age).values())),
        "member_behaviour": np.asarray(model.assignments_, np.int64),
        "member_age": np.array([c.cycle for c in dp_train], np.int64),
        "member_remaining": np.asarray(rem[dp_idx], np.int64),
        "alpha": np.array(model.alpha_), "sigma": np.array([s.sigma_l, s.sigma_age]),
        "pack": np.array([c.pack_id for c in test]), "cycle": np.array([c.cycle for c in test]),
        "true": rem[te_idx].astype(float), "posterior": model.behaviour_posteriors(test)}
    base = _baselines([cycles[i] for i in tr_idx], rem[tr_idx], test, s)
    out.update({f"pred_{k}": v for k, v in base.items()})
    return out


def cached_task(task: FoldTask, cache_dir: str | None) -> dict[str, np.ndarray]:
    """:func:`run_task`, read from / written to ``cache_dir/<key>.npz`` when given."""
    if cache_dir is None:
        return run_task(task)
    path = Path(cache_dir) / f"{task.key()}.npz"
    if path.exists():
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    out = run_task(task)
    os.makedirs(cache_dir, exist_ok=True)
    write_npz_atomic(path, out)
    return out


def settings_dict(s: TrainSettings) -> dict[str, Any]:
    """JSON-ready training settings, with the defaults the thesis leaves open."""
    return {**asdict(s), "dp_alpha_prior": {"shape": 1.0, "rate": 1.0}}
