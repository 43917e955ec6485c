"""``kestrel-lab srm DOMAIN``: Structural Return Maximization against MR (thesis §6.2, Fig. 6-1).

For every data size N on the domain's grid and every trial: N episodes of a uniformly random
policy are collected from the rig, MFMC stitches Ñ = 0.1·N episodes (§6.2), SRM
(:class:`ground.batch.srm.SRM`) and MR (:class:`ground.batch.srm.MR`) each choose a policy,
and each chosen policy's true return is the mean of 1,000 real rollouts on the rig
(vectorised). Reported per N: true return of SRM and MR with 95 % Student-t intervals over
trials, the chosen class k̂, and over all cells the fraction where the true return of SRM's
policy is at least its bound (eq. 6.7), against the 1 − 3δ the thesis states.

Not given by the thesis and recorded in the JSON: δ = 0.05, the N grid, trials, σ draws,
search budgets, horizons, RBF grids and widths (see :mod:`harness.experiments.ch6_domains`).
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass, replace
from functools import partial
from pathlib import Path

import numpy as np

from ground.batch.collect import collect
from ground.batch.mfmc import MFMC
from ground.batch.srm import MR, SRM
from ground.batch.srm.bound import check_delta
from harness.experiments.ch5_stats import ci95, true_return
from harness.experiments.ch6_domains import DOMAINS, Domain, Scale, domain_settings, get_domain
from harness.experiments.ch6_plots import plot_results
from kestrel.atomic import write_json_atomic
from kestrel.cli import InputError, common_options
from kestrel.executor import Executor, add_executor_options, executor_from_args, make_executor

STITCH_RATIO = 0.1  # Ñ = 0.1·N (§6.2)
N_ROLLOUTS = 1000  # true return from 1,000 real rollouts


@dataclass(frozen=True)
class Learners:
    """SRM's settings shared by every cell of a run."""

    delta: float = 0.05
    complexity: str = "eq6.8"


def n_stitched(n_data: int) -> int:
    """Ñ = ⌊0.1·N⌋; at least one stitched episode is needed."""
    n = int(STITCH_RATIO * n_data + 1e-9)
    if n < 1:
        raise InputError(f"N = {n_data} data episodes give Ñ = 0.1·N < 1 stitched episode; "
                         "use N ≥ 10")
    return n


def _true(domain: Domain, policy, seed: int) -> dict:
    """Mean return and mean episode length (steps before failure on the pendulum, L&P's
    "balancing steps") of 1,000 real rollouts."""
    rig = domain.rig
    return true_return(rig.dynamics(), policy, N_ROLLOUTS, rig.horizon, seed)


def run_cell(domain: Domain, scale: Scale, learners: Learners, n_data: int, seed: int) -> dict:
    """One (N, trial): collect, fit SRM and MR, roll both out."""
    t0 = time.perf_counter()
    n_tilde = n_stitched(n_data)
    ss = np.random.SeedSequence(seed)
    data_seed, fit_seed, start_seed, roll_seed = (int(x) for x in ss.generate_state(4))
    rig = domain.rig
    data = collect(rig, None, n_data, seed=data_seed)
    mfmc = MFMC(data, n_tilde, rig.horizon, config=domain.mfmc_config())
    starts = rig.reset_batch(n_tilde, np.random.default_rng(start_seed))
    srm = SRM(domain.structure, rig.return_range, delta=learners.delta,
              n_sign_draws=scale.n_sign_draws, search=scale.search,
              complexity=learners.complexity, seed=fit_seed)
    srm.fit(mfmc, starts)
    mr = MR(domain.structure, rig.return_range, search=scale.search, seed=fit_seed)
    mr.fit(mfmc, starts)
    classes = []
    for c in srm.classes_:
        real = _true(domain, domain.structure[c.k].policy(c.theta), roll_seed)
        classes.append({**c.as_dict(), "true_return": real["return"],
                        "true_length": real["length"]})
    mr_real = _true(domain, mr.policy_, roll_seed)
    return {
        "n_data": n_data, "n_tilde": n_tilde, "n_transitions": len(data), "k_hat": srm.k_,
        "srm_true": classes[srm.k_]["true_return"], "srm_bound": srm.bound_,
        "srm_v_mfmc": classes[srm.k_]["v_mfmc"],
        "srm_length": classes[srm.k_]["true_length"], "mr_length": mr_real["length"],
        "mr_true": mr_real["return"], "mr_v_mfmc": mr.value_, "mr_theta": mr.theta_.tolist(),
        "classes": classes, "n_evaluations": srm.n_evaluations_ + mr.n_evaluations_,
        "seconds": time.perf_counter() - t0,
    }


def summarise(cells: list[dict], sizes: tuple[int, ...], delta: float) -> dict:
    """Per N: SRM and MR true returns with 95 % CIs, k̂; overall bound coverage."""
    rows = []
    for n in sizes:
        cs = [c for c in cells if c["n_data"] == n]
        srm, mr = ci95([c["srm_true"] for c in cs]), ci95([c["mr_true"] for c in cs])
        rows.append({"n_data": n, "srm": srm, "mr": mr,
                     "srm_length": ci95([c.get("srm_length", np.nan) for c in cs]),
                     "mr_length": ci95([c.get("mr_length", np.nan) for c in cs]),
                     "k_hat": ci95([c["k_hat"] for c in cs]),
                     "bound": ci95([c["srm_bound"] for c in cs]),
                     "srm_above_mr_ci_disjoint": bool(srm["lo"] > mr["hi"]),
                     "mr_above_srm_ci_disjoint": bool(mr["lo"] > srm["hi"])})
    k_means = [r["k_hat"]["mean"] for r in rows]
    held = [c["srm_true"] >= c["srm_bound"] for c in cells]
    return {"per_n": rows,
            "k_hat_non_decreasing": bool(np.all(np.diff(k_means) >= -1e-12)),
            "bound_coverage": float(np.mean(held)) if held else float("nan"),
            "bound_coverage_target": 1 - 3 * delta, "n_cells": len(cells)}


def _cell_task(domain: Domain, scale: Scale, learners: Learners, cell: tuple[int, int, int]
               ) -> dict:
    """One (N, trial) task: :func:`run_cell` with the seed its key derives."""
    n, trial, cell_seed = cell
    return {**run_cell(domain, scale, learners, n, seed=cell_seed), "trial": trial}


def run_experiment(domain: Domain, scale: Scale, learners: Learners, seed: int,
                   quiet: bool = True, executor: Executor | None = None) -> dict:
    """Every (N, trial) cell of the run, its summary and its settings. The cells are the
    tasks of one sweep on ``executor`` (default: one after another here), keyed
    ``"N=… trial=…"``; cell (N, trial) is seeded by ``SeedSequence([seed, N, trial])``."""
    for n in scale.sizes:
        n_stitched(n)
    tasks = {f"N={n} trial={trial}":
             (n, trial, int(np.random.SeedSequence([seed, n, trial]).generate_state(1)[0]))
             for n in scale.sizes for trial in range(scale.n_trials)}

    def said(_key: str, cell: dict) -> None:
        if not quiet:
            print(f"{domain.name} N={cell['n_data']} trial={cell['trial']} k̂={cell['k_hat']} "
                  f"SRM {cell['srm_true']:.3f} MR {cell['mr_true']:.3f} "
                  f"bound {cell['srm_bound']:.2f} ({cell['seconds']:.1f} s)", flush=True)

    ex = make_executor() if executor is None else executor
    cells = ex.map(partial(_cell_task, domain, scale, learners), tasks, on_result=said).values()
    settings = {**domain_settings(domain, scale), "seed": seed, "delta": learners.delta,
                "complexity": learners.complexity, "centred": True,
                "stitch_ratio": STITCH_RATIO, "n_rollouts": N_ROLLOUTS,
                "data_policy": "uniformly random", "hoeffding_n": "n_tilde",
                "dispersion": "0 (no Lipschitz constants given)"}
    return {"settings": settings, "summary": summarise(cells, scale.sizes, learners.delta),
            "cells": cells}


def _scale(args: argparse.Namespace, domain: Domain) -> Scale:
    scale = domain.quick if args.quick else domain.full
    if args.sizes:
        scale = replace(scale, sizes=tuple(args.sizes))
    if args.trials is not None:
        if args.trials < 2:
            raise InputError(f"--trials must be ≥ 2 for a confidence interval, got {args.trials}")
        scale = replace(scale, n_trials=args.trials)
    if args.sign_draws is not None:
        if args.sign_draws < 1:
            raise InputError(f"--sign-draws must be ≥ 1, got {args.sign_draws}")
        scale = replace(scale, n_sign_draws=args.sign_draws)
    return scale


def _command(args: argparse.Namespace) -> str:
    parts = ["kestrel-lab srm", args.domain] + (["--quick"] if args.quick else [])
    parts += [f"--seed {args.seed}"]
    if args.sizes:
        parts.append("--sizes " + " ".join(str(n) for n in args.sizes))
    for flag, value in (("--trials", args.trials), ("--sign-draws", args.sign_draws)):
        if value is not None:
            parts.append(f"{flag} {value}")
    if args.delta != 0.05:
        parts.append(f"--delta {args.delta}")
    if args.complexity != "eq6.8":
        parts.append(f"--complexity {args.complexity}")
    return " ".join(parts)


def cmd_srm(args: argparse.Namespace) -> int:
    learners = Learners(delta=check_delta(args.delta), complexity=args.complexity)
    domain = get_domain(args.domain)
    scale = _scale(args, domain)
    for n in scale.sizes:
        n_stitched(n)
    with executor_from_args(args) as ex:
        result = run_experiment(domain, scale, learners, args.seed, quiet=args.quiet,
                                executor=ex)
    result["settings"]["command"] = _command(args)
    write_json_atomic(args.json, result, indent=1)
    if args.plots:
        plot_results(result, Path(args.plots))
    s = result["summary"]
    for r in s["per_n"]:
        srm, mr = r["srm"], r["mr"]
        print(f"N={r['n_data']:5d}  SRM {srm['mean']:9.3f} ± {srm['hi'] - srm['mean']:.3f}"
              f"  MR {mr['mean']:9.3f} ± {mr['hi'] - mr['mean']:.3f}"
              f"  k̂ {r['k_hat']['mean']:.2f}")
    print(f"bound coverage {s['bound_coverage']:.3f} (target ≥ {s['bound_coverage_target']:.2f})")
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "srm", parents=[common_options()],
        help="Structural Return Maximization vs MR on a chapter-6 domain (Fig. 6-1)")
    p.add_argument("domain", choices=sorted(DOMAINS))
    p.add_argument("--quick", action="store_true", help="small N grid and budgets (minutes)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", required=True, help="results file")
    p.add_argument("--plots", help="directory for the figures")
    p.add_argument("--sizes", type=int, nargs="+", help="data sizes N (episodes)")
    p.add_argument("--trials", type=int, help="trials per N")
    p.add_argument("--sign-draws", type=int, help="Monte Carlo σ draws in eq. 6.8")
    p.add_argument("--delta", type=float, default=0.05, help="confidence δ in (0, 1)")
    p.add_argument("--complexity", choices=("eq6.8", "eq6.9"), default="eq6.8")
    add_executor_options(p, what="cells (N × trial)")
    p.set_defaults(func=cmd_srm)
