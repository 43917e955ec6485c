"""The chapter-5 figures as sweeps over seeds: return against the misspecification knob
(panel a of Figs. 5-3 and 5-4) and against the amount of data (panel b; Fig. 5-5 for hydro).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

from harness.experiments.ch5_problems import Problem
from harness.experiments.ch5_run import Settings, run_methods
from harness.experiments.ch5_stats import ci95
from kestrel.cli import InputError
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


def knob_sweep(build: Callable[[float], Problem], n_episodes: int, sweep: Sweep,
               settings: Settings, methods: Sequence[str], quiet: bool,
               on_run: Callable[[list], None] | None = None) -> dict:
    """Panel a: for each knob value and seed, fresh data of ``n_episodes`` episodes.
    ``on_run(runs)`` is called after every run (to save partial results)."""
    runs: list[dict] = []
    jobs = [(x, s) for x in sweep.xs for s in sweep.seeds]
    for x, seed in progress(jobs, desc=sweep.name, quiet=quiet):
        problem = build(x)
        runs.append(_one(problem, problem.collect(n_episodes, seed), x, seed, settings,
                         methods))
        if on_run:
            on_run(runs)
    return {"x_label": sweep.x_label, "xs": list(sweep.xs), "metric": sweep.metric,
            "n_episodes": n_episodes, "runs": runs,
            "summary": _summary(runs, sweep.xs, sweep.metric)}


def size_sweep(problem: Problem, sweep: Sweep, settings: Settings, methods: Sequence[str],
               quiet: bool, on_run: Callable[[list], None] | None = None) -> dict:
    """Panel b: per seed one data set of the largest size; smaller sizes are its first
    episodes (nested data, as when logging continues)."""
    runs: list[dict] = []
    biggest = int(max(sweep.xs))
    jobs = [(s, int(x)) for s in sweep.seeds for x in sweep.xs]
    cache: dict = {}
    for seed, n in progress(jobs, desc=sweep.name, quiet=quiet):
        if seed not in cache:
            cache.clear()
            cache[seed] = problem.collect(biggest, seed)
        runs.append(_one(problem, cache[seed].first_episodes(n), n, seed, settings, methods))
        if on_run:
            on_run(runs)
    return {"x_label": sweep.x_label, "xs": [int(x) for x in sweep.xs], "metric": sweep.metric,
            "runs": runs, "summary": _summary(runs, [int(x) for x in sweep.xs], sweep.metric)}
