"""SRM benchmark: how the cost of one SRM fit (π̂_k per class and the empirical Rademacher
complexity of eq. 6.8) grows with the number of sign draws K, the number of classes and the
data size N, on the 1-D toy.

Every supremum over a class is searched with MFMC estimates, so the unit of cost is one MFMC
evaluation. The baseline, measured in the same run at each N, is one ordinary MFMC evaluation
(:meth:`ground.batch.mfmc.MFMC.evaluate`) of a policy of the class, averaged over 16
policies; each row prints the SRM fit time, the MFMC estimates it made and in how many
batched calls, and the ratio  fit time / (estimates × baseline)  (1 = as slow as one MFMC
call per estimate; below 1 = what the batched evaluation saves). ``batch x`` is the
speed-up of the batched evaluation alone: baseline / (time of one batch of 64 / 64).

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
from ground.batch.srm.batch_mfmc import PolicyBatchMFMC

CAPS = (0.0, 0.125, 0.25, 0.375, 0.5)


def eval_seconds(mfmc: MFMC, structure: PolicyStructure, starts: np.ndarray) -> tuple[float, float]:
    """(one MFMC call per policy, one policy's share of a batch of 64) in seconds."""
    cls = structure[-1]
    thetas = cls.sample(64, np.random.default_rng(0))
    t = time.perf_counter()
    for th in thetas[:16]:
        mfmc.evaluate(cls.policy(th), starts)
    single = (time.perf_counter() - t) / 16
    t = time.perf_counter()
    PolicyBatchMFMC(mfmc).returns(cls, thetas, starts)
    return single, (time.perf_counter() - t) / 64


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    sizes = (50, 200) if args.quick else (50, 200, 1000)
    draws = (4, 8) if args.quick else (5, 10, 20)
    n_classes = (2, 5)
    env = Toy1DEnv()
    cfg = MFMCConfig(state_low=[-1.0], state_high=[1.0], action_low=[-0.5], action_high=[0.5])
    search = SearchConfig(n_restarts=32, n_local=1, local_rounds=12, local_moves=8,
                          sup_rounds=6, sup_moves=8)
    basis = RBFBasis.grid([-1.0], [1.0], [4])
    print(f"{'N':>5} {'Ñ':>4} {'K':>3} {'classes':>7} {'fit s':>8} {'calls':>6} {'batches':>7} "
          f"{'1 eval ms':>9} {'batch x':>7} {'ratio':>6}")
    for n in sizes:
        data = collect(env, None, n, seed=1)
        n_tilde = n // 10
        mfmc = MFMC(data, n_tilde, env.horizon, config=cfg)
        starts = np.zeros((n_tilde, 1))
        full = PolicyStructure.capped(basis, CAPS, [-0.5], [0.5])
        single, batched = eval_seconds(mfmc, full, starts)
        for k in draws:
            for c in n_classes:
                caps = CAPS[:1] + CAPS[len(CAPS) - c + 1:] if c < len(CAPS) else CAPS
                st = PolicyStructure.capped(basis, caps, [-0.5], [0.5])
                t = time.perf_counter()
                srm = SRM(st, env.return_range, n_sign_draws=k, search=search, seed=0)
                srm.fit(mfmc, starts)
                dt = time.perf_counter() - t
                ratio = dt / (srm.n_evaluations_ * single)
                print(f"{n:5d} {n_tilde:4d} {k:3d} {c:7d} {dt:8.2f} {srm.n_evaluations_:6d} "
                      f"{srm.n_batches_:7d} {single * 1e3:9.2f} {single / batched:7.1f} "
                      f"{ratio:6.2f}", flush=True)


if __name__ == "__main__":
    main()
