"""The chapter-5 figures as sweeps over seeds: return against the misspecification knob
(panel a of Figs. 5-3 and 5-4) and against the amount of data (panel b; Fig. 5-5 for hydro).

Each panel is one sweep on :mod:`kestrel.executor` (local processes or a Ray cluster): a task
per (knob value, seed) for panel a, a task per seed for panel b (its sizes are prefixes of one
data set). A task's data and rollouts are seeded by the seed its key names; RBMS's restarts
run inside the task (they share its cache of scored policies).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import partial
from typing import Any

from harness.experiments.ch5_problems import Problem
from harness.experiments.ch5_run import Settings, run_methods
from harness.experiments.ch5_stats import ci95
from kestrel.cli import InputError
from kestrel.executor import Executor, make_executor
from kestrel.progress import progress


@dataclass(frozen=True)
class Sweep:
    """One panel: ``xs`` are knob values (panel a) or episode counts (panel b)."""

    name: str
    x_label: str
    xs: tuple[float, ...]
    seeds: tuple[int, ...]
    metric: str = "return"


def _summary(runs: list[dict], xs: Sequence[float], metric: str) -> dict:
    runs = [r for r in runs if "methods" in r]
    methods = sorted({m for r in runs for m in r["methods"]})
    out = {}
    for m in methods:
        out[m] = [ci95([r["methods"][m][metric] for r in runs
                        if r["x"] == x and m in r["methods"]]) for x in xs]
    return out


def _one(problem: Problem, data, x: float, seed: int, settings: Settings,
         methods: Sequence[str]) -> dict:
    """One run; too little data for MFMC (p·T > |D|) is recorded, not fatal to the sweep."""
    row = {"x": x, "seed": seed, "n_transitions": len(data)}
    try:
        row["methods"] = run_methods(problem, data, seed, settings, methods)
    except InputError as exc:
        row["error"] = str(exc)
    return row


def _knob_cell(build: Callable[[float], Problem], n_episodes: int, settings: Settings,
               methods: Sequence[str], cell: tuple[float, int]) -> dict:
    """One panel-a task: fresh data of ``n_episodes`` at knob ``x`` and seed ``seed``."""
    x, seed = cell
    problem = build(x)
    return _one(problem, problem.collect(n_episodes, seed), x, seed, settings, methods)


def _size_cells(problem: Problem, xs: Sequence[int], settings: Settings,
                methods: Sequence[str], seed: int) -> list[dict]:
    """One panel-b task: one seed's data set of the largest size and a run on each of its
    nested prefixes."""
    data = problem.collect(int(max(xs)), seed)
    return [_one(problem, data.first_episodes(n), n, seed, settings, methods) for n in xs]


def _progress(quiet: bool, name: str):
    return lambda keys, total: progress(keys, total=total, desc=name, quiet=quiet)


def _partial_saver(keys: Sequence[str], on_run: Callable[[list], None] | None,
                   flatten: bool) -> Callable[[str, Any], None] | None:
    """``on_result`` for the executor: after every finished task, ``on_run`` with the runs
    finished so far, in task order."""
    if on_run is None:
        return None
    done: dict[str, Any] = {}

    def saved(key: str, value: Any) -> None:
        done[key] = value
        rows = [done[k] for k in keys if k in done]
        on_run([r for rs in rows for r in rs] if flatten else rows)
    return saved


def knob_sweep(build: Callable[[float], Problem], n_episodes: int, sweep: Sweep,
               settings: Settings, methods: Sequence[str], quiet: bool,
               on_run: Callable[[list], None] | None = None,
               executor: Executor | None = None) -> dict:
    """Panel a: for each knob value and seed, fresh data of ``n_episodes`` episodes; one
    task per (knob, seed) on ``executor`` (default: one after another here).
    ``on_run(runs)`` is called after every run (to save partial results)."""
    tasks = {f"{sweep.name} {sweep.x_label}={x} seed={s}": (x, s)
             for x in sweep.xs for s in sweep.seeds}
    ex = make_executor() if executor is None else executor
    runs = ex.map(partial(_knob_cell, build, n_episodes, settings, methods), tasks,
                  progress=_progress(quiet, sweep.name),
                  on_result=_partial_saver(list(tasks), on_run, False)).values()
    return {"x_label": sweep.x_label, "xs": list(sweep.xs), "metric": sweep.metric,
            "n_episodes": n_episodes, "runs": runs,
            "summary": _summary(runs, sweep.xs, sweep.metric)}


def size_sweep(problem: Problem, sweep: Sweep, settings: Settings, methods: Sequence[str],
               quiet: bool, on_run: Callable[[list], None] | None = None,
               executor: Executor | None = None) -> dict:
    """Panel b: per seed one data set of the largest size; smaller sizes are its first
    episodes (nested data, as when logging continues). One task per seed on ``executor``
    (default: one after another here)."""
    xs = [int(x) for x in sweep.xs]
    tasks = {f"{sweep.name} seed={s}": s for s in sweep.seeds}
    ex = make_executor() if executor is None else executor
    per_seed = ex.map(partial(_size_cells, problem, xs, settings, methods), tasks,
                      progress=_progress(quiet, sweep.name),
                      on_result=_partial_saver(list(tasks), on_run, True)).values()
    runs = [r for rs in per_seed for r in rs]
    return {"x_label": sweep.x_label, "xs": xs, "metric": sweep.metric,
            "runs": runs, "summary": _summary(runs, xs, sweep.metric)}
