"""RBMS benchmark: one full mountain-car RBMS run (θ_ML + 4 random restarts; target < 10 min).

2,500 random-policy episodes at c = 0.005 (Fig. 5-3a's size), the 500×250 grid, p = 10,
T = 500, six step sizes. Reports wall and process CPU time, the number of distinct θ planned
(each a value iteration + an MFMC evaluation) and the cost per plan; the baseline measured in
the same run is the ML pipeline (fit + one plan + one MFMC evaluation), so the ratio says how
many ML-sized jobs one RBMS search costs. ``--quick`` uses the 150×75 grid and 500 episodes.

Run: ``.venv/bin/python benchmarks/bench_rbms.py [--quick]``
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from ground.batch.mfmc import MFMC
from ground.batch.rbms import RBMS, RBMSConfig
from harness.experiments.ch5_problems import mountain_car


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    grid, episodes = ((150, 75), 500) if args.quick else ((500, 250), 2500)
    problem = mountain_car(0.005, grid)
    data = problem.collect(episodes, 0)
    starts = problem.starts(10, np.random.default_rng(1))
    w0, c0 = time.perf_counter(), time.process_time()
    mfmc = MFMC(data, 10, 500)
    theta_ml = problem.fit(data)
    mfmc.evaluate(problem.planner(theta_ml, 30), starts)
    ml_wall, ml_cpu = time.perf_counter() - w0, time.process_time() - c0
    cfg = RBMSConfig(low=problem.box[0], high=problem.box[1], n_random_restarts=4, seed=0)
    w0, c0 = time.perf_counter(), time.process_time()
    rb = RBMS(lambda th: problem.planner(th, 30), mfmc, starts, cfg).fit(theta_ml)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    print(f"data: {len(data):,} transitions, grid {grid}")
    print(f"baseline ML pipeline: wall {ml_wall:.1f} s, cpu {ml_cpu:.1f} s")
    print(f"RBMS (5 restarts): wall {wall:.1f} s, cpu {cpu:.1f} s, {rb.n_plans_} plans, "
          f"cpu {cpu / rb.n_plans_:.2f} s per plan; ratio RBMS / ML = {cpu / ml_cpu:.0f}x (cpu)")
    print(f"theta_ML = {np.round(theta_ml, 5).tolist()}, theta_RBMS = "
          f"{np.round(rb.theta_, 5).tolist()}, MFMC V = {rb.estimate_.value:.1f}")


if __name__ == "__main__":
    main()
