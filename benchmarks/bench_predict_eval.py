"""Prediction cost of every method on BLOCKS, as ratios against constant velocity.

Run: ``.venv/bin/python benchmarks/bench_predict_eval.py [--n-train 60] [--n-test 20]``.
Prints fit time and mean predict time per cut for each method, and the predict-time ratio
against the constant-velocity baseline measured in the same run. Also prints how the
Markov and k-NN fit costs grow with the number of training trajectories.
"""

from __future__ import annotations

import argparse
import time

from firmware_sim.world.scenarios import get_scenario
from ground.motion.evaluate import evaluate_method, make_cuts, make_method, summarise


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n-train", type=int, default=60)
    ap.add_argument("--n-test", type=int, default=20)
    ap.add_argument("--methods", default="cv,pursuit,markov,knn,knnv,gp,dpgp")
    args = ap.parse_args()
    trajs, _ = get_scenario("blocks").generate(args.n_train + args.n_test, seed=0)
    train, test = trajs[: args.n_train], trajs[args.n_train:]
    import numpy as np

    cuts = make_cuts(test, np.array([60.0, 120.0, 240.0]), n_cuts=3)
    rows = {}
    for name in args.methods.split(","):
        res = summarise(evaluate_method(make_method(name, 0), train, test, cuts))
        rows[name] = res
    base = rows["cv"]["predict_ms"] if "cv" in rows else 1.0
    print(f"BLOCKS: {len(train)} train, {len(cuts)} cuts; predict ratio vs cv ({base:.3f} ms)")
    print(f"{'method':<10}{'fit_s':>9}{'predict_ms':>12}{'ratio':>9}{'ADE@240':>10}")
    for name, r in rows.items():
        print(f"{name:<10}{r['fit_s']:9.3f}{r['predict_ms']:12.3f}{r['predict_ms'] / base:9.1f}"
              f"{r['ade'].get('240', float('nan')):10.1f}")
    print("fit-cost growth (s) with training trajectories:")
    for name in ("markov", "knnv"):
        ts = []
        for n in (20, 40, 80):
            data, _ = get_scenario("blocks").generate(n, seed=1)
            t0 = time.perf_counter()
            make_method(name).fit(data)
            ts.append(time.perf_counter() - t0)
        print(f"  {name:<8}" + "  ".join(f"N={n}: {t:.4f}" for n, t in zip((20, 40, 80), ts,
                                                                        strict=True)))


if __name__ == "__main__":
    main()
