"""Nested leave-one-pack-out evaluation of thesis §4.2 on one stand (honest protocol).

Outer loop: each pack p is held out in turn; every method is trained on the other packs and
predicts p's cycles in order. Every choice a method makes (k of k-NN and k-means, the DP
filter variant and its κ, the residual distribution that turns a point predictor into a
distribution) is made *inside the training packs*: the packs are split once (seeded) into
``n_groups`` groups; for outer pack p in group G, the models trained without all of G predict
the packs G \\ {p}, which are training packs of the outer fold. Those models never saw p, and p
is never used to choose anything. (Every outer fold of one group shares the group's inner
models: one extra training per group instead of one per pack and inner fold.)

Choices:

* k-NN / k-means: k with the lowest inner MAE;
* DP: among the HMM filter (with the life-stage table q(j | l, c) of
  :mod:`~onboard.health.stages`) for the persistence λ learned from the training assignments
  and for each λ of ``DEFAULT_LAMBDAS``, the sharpest calibrated one on the inner packs
  (:func:`~onboard.health.selection.choose_calibrated`: lowest inner mean CRPS among the
  variants whose inner 90 % intervals cover 85–95 % overall and near death, else the one
  closest to nominal; Gneiting, Balabdaoui & Raftery 2007). Its PIT
  recalibration (:func:`~onboard.health.calibration.pit_recalibrate`) from the inner packs'
  PIT values is reported as ``dp_recalibrated``, not used: the inner models see fewer packs
  (fewer short lives) than the outer one, so their PIT values misstate the outer model's
  (docs/results/ch4.md measures it). The age-free filter of the previous release, the tempered
  filters and eq. 4.10 alone are reported too, never chosen;
* point predictors' distributions: their inner residuals (true − predicted) at the chosen k.

Per cycle and method the evaluation keeps the point prediction (median for the DP), CRPS,
mid-PIT and whether the 50 % / 90 % central intervals cover the truth.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from onboard.health.calibration import (
    crps,
    pit,
    pit_map,
    pit_recalibrate,
    quantiles,
    residual_pmfs,
)
from onboard.health.filters import (
    LifeModel,
    hmm_filter,
    hmm_filters,
    new_pack_life_prior,
    per_cycle,
    tempered_filter,
)
from onboard.health.folds import FoldTask, TrainSettings
from onboard.health.selection import NEAR_DEATH, VariantScore, choose_calibrated
from onboard.health.stages import StageTable

DEFAULT_KAPPAS: tuple[float, ...] = (0.01, 0.03, 0.1, 0.3, 1.0)
DEFAULT_LAMBDAS: tuple[float, ...] = (0.9, 0.97, 0.99, 0.997, 0.999)
BASELINES = ("naive", "linear", "knn", "kmeans")
SWEPT = {"knn": "ks", "kmeans": "kmeans_ks"}


@dataclass(frozen=True)
class NestedPlan:
    """The tasks of one stand: one per outer pack, one per inner group."""

    stand_dir: str
    packs: tuple[str, ...]
    groups: tuple[tuple[str, ...], ...]
    settings: TrainSettings

    @classmethod
    def make(cls, stand_dir: str, packs: Iterable[str], settings: TrainSettings,
             n_groups: int = 4) -> NestedPlan:
        ps = tuple(sorted(packs))
        if len(ps) < 3:
            raise ValueError("nested evaluation needs at least three packs")
        perm = np.random.default_rng(settings.seed).permutation(len(ps))
        groups = tuple(tuple(sorted(ps[i] for i in part))
                       for part in np.array_split(perm, min(n_groups, len(ps) // 2)))
        return cls(stand_dir, ps, groups, settings)

    def outer(self, pack: str) -> FoldTask:
        return FoldTask(self.stand_dir, (pack,), (pack,), self.settings)

    def inner(self, group: tuple[str, ...]) -> FoldTask:
        return FoldTask(self.stand_dir, group, group, self.settings)

    def tasks(self) -> list[FoldTask]:
        return [self.outer(p) for p in self.packs] + [self.inner(g) for g in self.groups]

    def group_of(self, pack: str) -> tuple[str, ...]:
        return next(g for g in self.groups if pack in g)


def _life_model(res: dict[str, np.ndarray]) -> LifeModel:
    """As :meth:`LifeModel.of` of the fold's model (training lives = the distinct
    age + remaining of its training trajectories)."""
    n_lives = len(np.unique(res["member_age"] + res["member_remaining"]))
    return LifeModel(res["life_pmf"], res["weights"],
                     new_pack_life_prior(res["total_pmf"], n_lives))


def _stage_table(res: dict[str, np.ndarray]) -> StageTable:
    sigma_l, sigma_age = (float(x) for x in res["sigma"])
    return StageTable(res["member_behaviour"], res["member_age"], res["member_remaining"],
                      n_behaviours=int(res["n_behaviours"]), alpha=float(res["alpha"]),
                      size=res["life_pmf"].shape[1], sigma_l=sigma_l, sigma_age=sigma_age)


AGE_FREE = "hmm_agefree_0.997"
"""The filter of the previous release (age-free q(j | l), λ = 0.997), reported, not chosen."""


def dp_variants(res: dict[str, np.ndarray], mask: np.ndarray, kappas: tuple[float, ...],
                lambdas: tuple[float, ...] = DEFAULT_LAMBDAS) -> dict[str, np.ndarray]:
    """Every DP filter's pmfs [n, G] for the cycles ``mask`` of ``res`` (pack by pack):
    ``hmm`` (λ learned from the training assignments) and ``hmm_<λ>`` for each fixed λ, all
    with the life-stage table q(j | l, c) of :mod:`~onboard.health.stages`; ``AGE_FREE``;
    ``tempered_<κ>`` and ``per_cycle`` (eq. 4.10)."""
    lm = _life_model(res)
    stages = _stage_table(res)
    lams = {"hmm": float(res["persistence"]), **{f"hmm_{x:g}": x for x in lambdas}}
    names = [*lams, AGE_FREE, "per_cycle", *(f"tempered_{k:g}" for k in kappas)]
    out = {n: np.empty((int(mask.sum()), lm.size)) for n in names}
    packs = res["pack"][mask]
    post, cyc = res["posterior"][mask], res["cycle"][mask]
    for p in np.unique(packs):
        m = packs == p
        for name, pm in zip(lams, hmm_filters(lm, post[m], cyc[m], list(lams.values()),
                                              stages), strict=True):
            out[name][m] = pm
        out[AGE_FREE][m] = hmm_filter(lm, post[m], cyc[m], 0.997)
        out["per_cycle"][m] = per_cycle(lm, post[m])
        for k in kappas:
            out[f"tempered_{k:g}"][m] = tempered_filter(lm, post[m], cyc[m], k)
    return out


@dataclass(frozen=True)
class InnerPack:
    """One inner pack's scores per candidate DP filter: summed CRPS, 90 % interval hits over
    all its cycles and over those near death, and the PIT values."""

    n: int
    n_near: int
    crps: dict[str, float]
    hits90: dict[str, int]
    hits90_near: dict[str, int]
    pit: dict[str, np.ndarray]


Inner = dict[str, InnerPack]


def _candidates(names: Iterable[str]) -> list[str]:
    """The filters the nested protocol may choose: the life-stage HMM filters."""
    return [n for n in names if n.startswith("hmm") and n != AGE_FREE]


def inner_scores(inner: dict[str, np.ndarray], kappas: tuple[float, ...],
                 lambdas: tuple[float, ...] = DEFAULT_LAMBDAS) -> Inner:
    """:class:`InnerPack` of every inner pack (computed once per group)."""
    pm = dp_variants(inner, np.ones(len(inner["true"]), bool), kappas, lambdas)
    scores = {n: _scores(pm[n], inner["true"]) for n in _candidates(pm)}
    near = inner["true"] < NEAR_DEATH
    out: Inner = {}
    for p in np.unique(inner["pack"]):
        m = inner["pack"] == p
        out[str(p)] = InnerPack(
            n=int(m.sum()), n_near=int((m & near).sum()),
            crps={n: float(s["crps"][m].sum()) for n, s in scores.items()},
            hits90={n: int(s["in90"][m].sum()) for n, s in scores.items()},
            hits90_near={n: int(s["in90"][m & near].sum()) for n, s in scores.items()},
            pit={n: s["pit"][m] for n, s in scores.items()})
    return out


def _scores(pmfs: np.ndarray, true: np.ndarray) -> dict[str, np.ndarray]:
    """Per-cycle point (median), CRPS, PIT and interval hits."""
    def inside(level: float) -> np.ndarray:
        a = (1 - level) / 2
        y = np.rint(true)
        return (y >= quantiles(pmfs, a)) & (y <= quantiles(pmfs, 1 - a))

    return {"pred": quantiles(pmfs, 0.5), "crps": crps(pmfs, true), "pit": pit(pmfs, true),
            "in50": inside(0.5), "in90": inside(0.9)}


def variant_scores(table: Inner, held_out: str) -> list[VariantScore]:
    """Each candidate's mean CRPS and pooled 90 % coverage (all, near death) over the
    group's inner packs other than ``held_out``."""
    rows = [v for p, v in table.items() if p != held_out]
    n, n_near = sum(r.n for r in rows), sum(r.n_near for r in rows)
    return [VariantScore(name, sum(r.crps[name] for r in rows) / n,
                         sum(r.hits90[name] for r in rows) / n,
                         sum(r.hits90_near[name] for r in rows) / n_near if n_near else np.nan)
            for name in rows[0].crps]


def _choose_point(inner: dict[str, np.ndarray], mask: np.ndarray, name: str,
                  settings: TrainSettings) -> tuple[int, np.ndarray]:
    """(index into the k sweep, inner residuals at that k) for one point predictor."""
    true = inner["true"][mask]
    pred = inner[f"pred_{name}"]
    if pred.ndim == 1:
        return -1, true - pred[mask]
    mae = np.abs(pred[:, mask] - true[None, :]).mean(axis=1)
    j = int(np.argmin(mae))
    return j, true - pred[j, mask]


def _recalibration(table: Inner, choice: str, held_out: str) -> tuple[np.ndarray, np.ndarray]:
    """PIT map of the chosen variant from the group's other packs (never ``held_out``)."""
    vals = [v.pit[choice] for p, v in table.items() if p != held_out]
    return pit_map(np.concatenate(vals) if vals else np.empty(0))


def evaluate_outer(plan: NestedPlan, pack: str, outer: dict[str, np.ndarray],
                   inner: dict[str, np.ndarray], table: Inner,
                   kappas: tuple[float, ...] = DEFAULT_KAPPAS) -> dict[str, Any]:
    """All methods' per-cycle scores on held-out ``pack``, choices made on ``inner``: the DP
    variant by :func:`~onboard.health.selection.choose_calibrated` of the group's other
    packs' :func:`variant_scores` (``dp``; the per-cycle, age-free and tempered filters are
    reported, not chosen) and, reported beside it, that variant recalibrated
    by its inner PIT values (``dp_recalibrated``)."""
    inner_mask = inner["pack"] != pack
    true = outer["true"]
    mask = np.ones(len(true), bool)
    inner_dp = variant_scores(table, pack)
    choice = choose_calibrated(inner_dp)
    variants = dp_variants(outer, mask, kappas)
    knots = _recalibration(table, choice, pack)
    scores = {"dp": _scores(variants[choice], true),
              "dp_recalibrated": _scores(pit_recalibrate(variants[choice], knots), true),
              "dp_hmm": _scores(variants["hmm"], true),
              f"dp_{AGE_FREE}": _scores(variants[AGE_FREE], true),
              **{f"dp_{n}": _scores(v, true) for n, v in variants.items()
                 if n.startswith("hmm_")},
              "dp_per_cycle": _scores(variants["per_cycle"], true)}
    scores.update({f"dp_{n}": _scores(v, true) for n, v in variants.items()
                   if n.startswith("tempered_")})
    chosen_k: dict[str, int] = {}
    size = outer["life_pmf"].shape[1]
    for name in BASELINES:
        j, resid = _choose_point(inner, inner_mask, name, plan.settings)
        pred = outer[f"pred_{name}"]
        pred = pred if j < 0 else pred[j]
        if j >= 0:
            chosen_k[name] = int(getattr(plan.settings, SWEPT[name])[j])
        scores[name] = _scores(residual_pmfs(pred, resid, size), true)
        scores[name]["pred"] = pred  # the point prediction itself, not the pmf's median
    return {"pack": pack, "true": true, "scores": scores, "dp_choice": choice,
            "dp_inner": [asdict(v) for v in inner_dp],
            "chosen_k": chosen_k, "persistence": float(outer["persistence"]),
            "n_behaviours": int(outer["n_behaviours"]), "spread": outer["spread"].tolist()}


def run_plan(plan: NestedPlan, run: Callable[[list[FoldTask]], list[dict[str, np.ndarray]]],
             kappas: tuple[float, ...] = DEFAULT_KAPPAS) -> list[dict[str, Any]]:
    """Run every task of ``plan`` with ``run`` (e.g. a process pool) → one record per pack."""
    tasks = plan.tasks()
    results = dict(zip([t.key() for t in tasks], run(tasks), strict=True))
    tables = {g: inner_scores(results[plan.inner(g).key()], kappas) for g in plan.groups}
    out = []
    for p in plan.packs:
        g = plan.group_of(p)
        out.append(evaluate_outer(plan, p, results[plan.outer(p).key()],
                                  results[plan.inner(g).key()], tables[g], kappas))
    return out
