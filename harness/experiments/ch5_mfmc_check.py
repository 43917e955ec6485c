"""``kestrel-lab mfmc-check``: MFMC's estimate of a fixed policy against its true return.

On each rig a fixed, reasonable hand-written policy is evaluated (a) by MFMC (Alg. 4, p = 10,
T = 500) from random-policy (hydro: poor-controller) data of growing size, over several data
seeds, and (b) by 1,000 real rollouts on the rig (eq. 2.3). Reported per data size: the mean
MFMC estimate, its bias against the truth and its spread (standard deviation over seeds), and
the mean Δ of the matched transitions (how far the stitching had to reach).
"""

from __future__ import annotations

import argparse
import datetime as dt
import sys
from pathlib import Path

import numpy as np

from ground.batch.mfmc import MFMC
from harness.experiments import ch5_problems as problems
from harness.experiments.ch5_stats import true_return
from kestrel.atomic import write_json_atomic
from kestrel.cli import InputError, common_options
from kestrel.progress import progress

#: fixed policies on the learner's state layout (our choices: an energy-pumping car, a
#: bang-bang and a stiff PD pole)
POLICIES = {
    "mountain-car": ("push along the velocity", lambda s: (s[:, 1] > 0).astype(int)),
    "cartpole": ("bang-bang on 10 psi + psi_dot", lambda s: (10 * s[:, 0] + s[:, 2] > 0)
                 .astype(int)),
    "hydro": ("state feedback a = clip(-1.91 x + 3.93 psi - 8.18 x_dot + 4.54 psi_dot)",
              lambda s: np.clip(s @ np.array([-1.91, 3.93, -8.18, 4.54]), -1, 1)[:, None]),
}
SIZES = {"mountain-car": (100, 500, 2500), "cartpole": (200, 1000, 10_000),
         "hydro": (316, 1000, 3000)}


def _problem(name: str):
    if name == "mountain-car":
        return problems.mountain_car(0.005, (10, 10))
    if name == "cartpole":
        return problems.cartpole(0.2, (5, 5, 5))
    return problems.hydro((3, 3, 3, 3), 0)


def check(name: str, seeds: tuple[int, ...], n_rollouts: int, quiet: bool) -> dict:
    """MFMC bias and spread against the true return, per data size."""
    problem = _problem(name)
    label, policy = POLICIES[name]
    truth = true_return(problem.truth, policy, n_rollouts, problem.task.horizon, 12345,
                        problem.obs_map)
    rows = []
    for size in progress(SIZES[name], desc=name, quiet=quiet):
        vals, reach = [], []
        for seed in seeds:
            data = problem.collect(size, seed)
            mf = MFMC(data, 10, problem.task.horizon)
            est = mf.evaluate(policy, problem.starts(10, np.random.default_rng(seed + 1)))
            vals.append(est.value)
            lengths = np.maximum(est.episode_lengths, 1)
            reach.append(float(np.mean(est.distances.sum(1) / lengths)))
        v = np.asarray(vals)
        rows.append({"episodes": size, "mfmc_mean": float(v.mean()),
                     "bias": float(v.mean() - truth["return"]),
                     "spread_sd": float(v.std(ddof=1)) if v.size > 1 else float("nan"),
                     "mean_delta": float(np.mean(reach)), "values": vals})
    return {"rig": name, "policy": label, "true_return": truth["return"],
            "true_return_sd": truth["return_sd"], "n_rollouts": n_rollouts, "rows": rows}


def _run(args: argparse.Namespace) -> int:
    if args.n_seeds < 2:
        raise InputError("--n-seeds must be >= 2 (the spread needs two data sets)")
    seeds = tuple(range(args.seed, args.seed + args.n_seeds))
    rigs = list(POLICIES) if args.rig == "all" else [args.rig]
    out = {"command": " ".join(sys.argv), "date": dt.date.today().isoformat(),
           "p": 10, "T": 500, "seeds": list(seeds),
           "results": [check(r, seeds, args.rollouts, args.quiet) for r in rigs]}
    if args.json:
        write_json_atomic(Path(args.json), out)
    for res in out["results"]:
        print(f"# {res['rig']}: {res['policy']}; true return {res['true_return']:.1f} "
              f"({res['n_rollouts']} rollouts)")
        print("episodes | MFMC mean | bias | sd over seeds | mean Δ per step")
        for r in res["rows"]:
            print(f"{r['episodes']} | {r['mfmc_mean']:.1f} | {r['bias']:+.1f} | "
                  f"{r['spread_sd']:.1f} | {r['mean_delta']:.4f}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("mfmc-check", parents=[common_options()],
                       help="MFMC estimates of a fixed policy against its true return",
                       description=__doc__.split("\n\n")[1])
    p.add_argument("rig", choices=["mountain-car", "cartpole", "hydro", "all"])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--n-seeds", type=int, default=5)
    p.add_argument("--rollouts", type=int, default=1000)
    p.add_argument("--json", default=None)
    p.set_defaults(func=_run)
