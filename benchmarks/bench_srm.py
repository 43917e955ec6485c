"""SRM benchmark: how the cost of the empirical Rademacher complexity (eq. 6.8) grows with the
number of sign draws K, the number of classes and the data size N, on the 1-D toy.

Every supremum over a class is searched with MFMC estimates, so the unit of cost is one MFMC
evaluation. The baseline, measured in the same run at each N, is the time of one MFMC
evaluation of a fixed policy; each row prints the SRM fit time, the number of MFMC calls,
and the ratio  fit time / (calls × one evaluation)  (≈ 1 when MFMC is all the cost).

Run: ``.venv/bin/python benchmarks/bench_srm.py [--quick]``
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from firmware_sim.rigs.toy1d import Toy1DEnv
from ground.batch.collect import collect
from ground.batch.mfmc import MFMC, MFMCConfig
from ground.batch.srm import SRM, PolicyStructure, RBFBasis, SearchConfig

CAPS = (0.0, 0.125, 0.25, 0.375, 0.5)


def one_eval_seconds(mfmc: MFMC, starts: np.ndarray, repeats: int = 20) -> float:
    def pol(s):
        return np.clip(-s, -0.5, 0.5)

    t = time.perf_counter()
    for _ in range(repeats):
        mfmc.evaluate(pol, starts)
    return (time.perf_counter() - t) / repeats


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    sizes = (50, 200) if args.quick else (50, 200, 800)
    draws = (4, 8) if args.quick else (5, 10, 20)
    n_classes = (2, 5)
    env = Toy1DEnv()
    cfg = MFMCConfig(state_low=[-1.0], state_high=[1.0], action_low=[-0.5], action_high=[0.5])
    search = SearchConfig(n_restarts=16, n_local=1, local_rounds=8, local_moves=8, sup_rounds=3,
                          sup_moves=8)
    basis = RBFBasis.grid([-1.0], [1.0], [4])
    print(f"{'N':>5} {'Ñ':>4} {'K':>3} {'classes':>7} {'fit s':>8} {'calls':>6} "
          f"{'1 eval ms':>9} {'ratio':>6}")
    for n in sizes:
        data = collect(env, None, n, seed=1)
        n_tilde = n // 10
        mfmc = MFMC(data, n_tilde, env.horizon, config=cfg)
        starts = np.zeros((n_tilde, 1))
        base = one_eval_seconds(mfmc, starts)
        for k in draws:
            for c in n_classes:
                caps = CAPS[:1] + CAPS[len(CAPS) - c + 1:] if c < len(CAPS) else CAPS
                st = PolicyStructure.capped(basis, caps, [-0.5], [0.5])
                t = time.perf_counter()
                srm = SRM(st, env.return_range, n_sign_draws=k, search=search, seed=0)
                srm.fit(mfmc, starts)
                dt = time.perf_counter() - t
                ratio = dt / (srm.n_evaluations_ * base)
                print(f"{n:5d} {n_tilde:4d} {k:3d} {c:7d} {dt:8.2f} {srm.n_evaluations_:6d} "
                      f"{base * 1e3:9.2f} {ratio:6.2f}", flush=True)


if __name__ == "__main__":
    main()
