"""The nested evaluation over several stands (stand seeds), parallel over training jobs.

Every training job of every stand (:class:`~onboard.health.folds.FoldTask`: 13 outer folds
plus one per inner group for a 13-pack stand) is independent: they run as the tasks of one
sweep (:mod:`kestrel.executor`: local processes or a Ray cluster), each result cached on
disk, then all filters and metrics are computed in the parent from the cached posteriors.
Any subset of jobs can be run elsewhere and its ``.npz`` files dropped into the cache.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from kestrel.executor import Executor, make_executor
from onboard.health.data import load_packs
from onboard.health.filters import EVIDENCE_FLOOR
from onboard.health.folds import FoldTask, TrainSettings, cached_task, settings_dict
from onboard.health.nested import DEFAULT_KAPPAS, DEFAULT_LAMBDAS, NestedPlan, run_plan
from onboard.health.report import across_stands, stand_summary
from onboard.health.selection import BAND, NEAR_DEATH

DEFAULT_THRESHOLDS: tuple[int, ...] = (10, 20, 30, 50, 75, 100, 150, 200)


def _label(task: FoldTask) -> str:
    """The task key a failure is reported under: stand and held-out packs."""
    return f"{task.stand_dir}: without {'+'.join(task.held_out)}"


def _run_all(tasks: list[FoldTask], executor: Executor, cache_dir: str | None,
             progress: Callable[..., Any] | None) -> dict[str, dict[str, np.ndarray]]:
    work = partial(cached_task, cache_dir=cache_dir)
    keyed = {_label(t): t for t in tasks}
    done = executor.map(work, keyed, progress=progress).values()
    return {t.key(): r for t, r in zip(keyed.values(), done, strict=True)}


def _stand_summary(plan: NestedPlan, cache_dir: str | None, kappas: tuple[float, ...],
                   thresholds: Sequence[int],
                   results: dict[str, dict[str, np.ndarray]] | None = None) -> dict[str, Any]:
    """One stand's records and summary, from ``results`` or the cache."""
    def run(ts: list[FoldTask]) -> list[dict[str, np.ndarray]]:
        return [results[t.key()] if results is not None else cached_task(t, cache_dir)
                for t in ts]

    return stand_summary(run_plan(plan, run, kappas), thresholds)


def evaluate_stands(stand_dirs: Sequence[str], settings: TrainSettings, *,
                    cache_dir: str | None = None, kappas: tuple[float, ...] = DEFAULT_KAPPAS,
                    thresholds: Sequence[int] = DEFAULT_THRESHOLDS, n_groups: int = 4,
                    progress: Callable[..., Any] | None = None,
                    executor: Executor | None = None) -> dict[str, Any]:
    """Nested leave-one-pack-out on every stand → JSON-ready results (per stand and across).

    The training jobs run on ``executor`` (default: one after another here), one task per
    :class:`FoldTask` keyed by its stand and held-out packs; with ``cache_dir`` (a folder
    every worker can read, e.g. on a shared disk) each stand's summary is a task too."""
    t0 = time.monotonic()
    plans = [NestedPlan.make(str(d), load_packs(Path(d) / "packs.csv"), settings, n_groups)
             for d in stand_dirs]
    tasks = [t for p in plans for t in p.tasks()]
    ex = make_executor() if executor is None else executor
    results = _run_all(tasks, ex, cache_dir, progress)
    work = partial(_stand_summary, cache_dir=cache_dir, kappas=kappas, thresholds=thresholds)
    if cache_dir is not None:
        summaries = ex.map(work, {f"stand {i}: {p.stand_dir}": p
                                  for i, p in enumerate(plans)}).values()
    else:
        summaries = [_stand_summary(p, cache_dir, kappas, thresholds, results) for p in plans]
    per_stand = {p.stand_dir: s for p, s in zip(plans, summaries, strict=True)}
    out = {"stands": per_stand, "across_stands": across_stands(list(per_stand.values())),
           "settings": {**settings_dict(settings), "kappas": list(kappas),
                        "n_groups": n_groups, "thresholds": list(thresholds),
                        "filter_mixing": 1e-3, "tempered_floor": 1e-6,
                        "dp_selection": "among the life-stage HMM filters (learned λ and the "
                                        "λ grid) whose inner 90 % intervals cover within "
                                        "dp_coverage_band overall and at remaining < "
                                        f"{NEAR_DEATH}, the lowest inner mean CRPS; if none, "
                                        "the one closest to nominal",
                        "dp_coverage_band": list(BAND),
                        "dp_lambdas": list(DEFAULT_LAMBDAS),
                        "dp_recalibrated": "the chosen filter's PIT map from the inner packs "
                                           "(reported, not used)",
                        "evidence_floor": EVIDENCE_FLOOR,
                        "k_selection": "lowest inner MAE (nested, training packs only)"},
           "n_training_jobs": len(tasks), "wall_s": time.monotonic() - t0}
    return out
