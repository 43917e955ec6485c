"""Executor benchmark: one sweep on the local process pool and on a local Ray cluster, on this
machine, side by side.

The sweep is ``kestrel-lab srm toy1d``'s cells (one task per (N, trial), seeded by its key)
at a small search budget, or with ``--sweep folds`` ``onboard evaluate``'s leave-one-pack-out
folds on a synthetic stand. Measured in the same run: the sweep in this process one task
after another (the baseline), on ``--jobs`` local processes, and on a private Ray cluster on
127.0.0.1 with ``--jobs`` CPUs, twice (the first sweep pays for starting Ray's workers and
their imports, the second runs on warm workers), plus the cluster's start-up. Each line prints
the wall time and its ratio to the baseline; the results of every backend are compared byte
for byte (timings removed).

Run: ``.venv/bin/python benchmarks/bench_executor.py [--sweep srm|folds] [--jobs 2]
[--tasks 12]``
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from kestrel.executor import Executor, make_executor
from kestrel.executor.local import LocalExecutor


def srm_sweep(n_tasks: int) -> Callable[[Executor], bytes]:
    """``n_tasks`` chapter-6 cells on the 1-D toy (sizes 10, 20, 50; trials to fill)."""
    from ground.batch.srm import SearchConfig
    from harness.experiments.ch6_domains import Scale, get_domain
    from harness.experiments.ch6_srm import Learners, run_experiment

    sizes = (10, 20, 50)
    scale = Scale(sizes, max(2, -(-n_tasks // len(sizes))), 4,
                  SearchConfig(n_restarts=3, n_local=2, local_rounds=2, local_moves=4,
                               sup_rounds=1, sup_moves=4))

    def run(ex: Executor) -> bytes:
        out = run_experiment(get_domain("toy1d"), scale, Learners(), seed=0, executor=ex)
        for c in out["cells"]:
            c.pop("seconds")
        return json.dumps(out).encode()
    return run


def folds_sweep(n_tasks: int) -> Callable[[Executor], bytes]:
    """Leave-one-pack-out over a synthetic stand of ``n_tasks`` packs (one fold each)."""
    from onboard.health.data import remaining_lives
    from onboard.health.evaluate import EvaluationSettings, evaluate
    from onboard.health.synthetic import synthetic_stand

    cycles, packs = synthetic_stand(n_tasks, 0, lives=((40, 50), (90, 100)), stages=(30, 12),
                                    mean_dt_s=60, duration_s=1200)
    rem = remaining_lives(cycles, packs)
    settings = EvaluationSettings(seed=0, dp_params={"n_sweeps": 3}, ks=(1, 5, 20),
                                  kmeans_ks=(2, 5))

    def run(ex: Executor) -> bytes:
        summary, folds = evaluate(cycles, rem, settings, executor=ex)
        arrays = [{k: np.asarray(v).tolist() for k, v in f.items()
                   if isinstance(v, np.ndarray)} for f in folds]
        return json.dumps([summary, arrays]).encode()
    return run


SWEEPS = {"srm": srm_sweep, "folds": folds_sweep}


def timed(fn: Callable[[], Any]) -> tuple[float, Any]:
    t = time.perf_counter()
    out = fn()
    return time.perf_counter() - t, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sweep", choices=sorted(SWEEPS), default="srm")
    ap.add_argument("--jobs", type=int, default=2, help="local processes and Ray CPUs")
    ap.add_argument("--tasks", type=int, default=12, help="tasks in the sweep (about)")
    args = ap.parse_args()
    run = SWEEPS[args.sweep](args.tasks)
    rows: list[tuple[str, float]] = []
    t_serial, ref = timed(lambda: run(LocalExecutor(1)))   # also compiles and imports here
    t_serial, ref = timed(lambda: run(LocalExecutor(1)))
    rows.append(("in this process (baseline)", t_serial))
    t_pool, pool_out = timed(lambda: run(LocalExecutor(args.jobs)))
    rows.append((f"local pool, {args.jobs} processes", t_pool))
    t_up, ray_ex = timed(lambda: make_executor(jobs=args.jobs, ray="local"))
    try:
        rows.append((f"Ray start-up ({args.jobs} CPUs, 127.0.0.1)", t_up))
        t_cold, cold_out = timed(lambda: run(ray_ex))
        rows.append(("Ray, first sweep (cold workers)", t_cold))
        t_warm, warm_out = timed(lambda: run(ray_ex))
        rows.append(("Ray, second sweep (warm workers)", t_warm))
    finally:
        ray_ex.close()
    same = pool_out == ref and cold_out == ref and warm_out == ref
    print(f"# {args.sweep} sweep, {args.tasks} tasks, {args.jobs} workers "
          f"({time.strftime('%Y-%m-%d')})")
    print(f"{'backend':44s} {'wall s':>8s} {'÷ baseline':>11s}")
    for name, t in rows:
        print(f"{name:44s} {t:8.2f} {t / t_serial:11.2f}")
    print(f"local pool ÷ Ray (warm): {t_pool / t_warm:.2f}; "
          f"results identical on every backend: {'yes' if same else 'NO'}")


if __name__ == "__main__":
    main()
