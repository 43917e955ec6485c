"""``kestrel-lab rbms-scan``: how much the cart-pole model class's θ matters on a rig.

ML can only plan badly (thesis §5.3.2, §5.3.3) if some models of the class plan badly on
the rig and ML's fit lands among them; RBMS can only help if MFMC ranks the class's models
as the rig does. This command plans a policy for every θ = (m_c, m_p, l) on a small grid of
values (and for θ_ML), and reports for each its true return and mean time upright (real
rollouts), its MFMC score from the same batch data (Alg. 4, p = 10, T = 500) and, where the
rig has a true model (cart-pole), the share of grid nodes where its greedy action equals the
true-model policy's. Given candidate action-history lengths (``--history``), MFMC matches
on the one chosen from the data (:func:`ground.batch.history.choose_history`) and scores
each candidate as a variant; T = 150 and Δ over the grid's ranges are variants too. The
summary gives how many θ keep ≥ 90 % of the best return, ML's place, and the Spearman rank
correlation between MFMC and the truth over the class (per variant too).
"""

from __future__ import annotations

import argparse
import datetime as dt
import itertools
import sys
from pathlib import Path

import numpy as np
from scipy import stats
from threadpoolctl import threadpool_limits

from ground.batch.history import DEFAULT_CANDIDATES, choose_history
from ground.batch.mfmc import MFMC, MFMCConfig
from ground.batch.planning import plan
from harness.experiments import ch5_problems as problems
from harness.experiments.ch5_stats import true_return
from kestrel.atomic import write_json_atomic
from kestrel.cli import InputError, common_options


def _problem(args: argparse.Namespace) -> problems.Problem:
    if args.rig == "cartpole":
        return problems.cartpole(args.knob, (25, 15, 15), args.wind_form)
    return problems.hydro((7, 11, 11, 11), args.seed)


def _variants(prob: problems.Problem, data, histories: tuple[int, ...]) -> dict[str, MFMC]:
    """Plain MFMC (T = 500, Δ over the data's ranges), with T = 150, with Δ over the grid's
    ranges, and with each candidate action-history length k > 0 (``T500_data_h<k>``)."""
    grid = prob.task.grid
    acts = np.asarray(prob.task.actions, dtype=float)
    ranges = MFMCConfig(state_low=np.asarray(grid.low), state_high=np.asarray(grid.high),
                        action_low=acts.min(keepdims=True), action_high=acts.max(keepdims=True))
    out = {"T500_data": MFMC(data, 10, prob.task.horizon),
           "T150_data": MFMC(data, 10, 150),
           "T500_grid": MFMC(data, 10, prob.task.horizon, config=ranges)}
    out.update({f"T500_data_h{k}": MFMC(data, 10, prob.task.horizon,
                                        config=MFMCConfig(history=k))
                for k in histories if k > 0})
    return out


def scan(args: argparse.Namespace) -> dict:
    """Plan, roll out and MFMC-score every θ on the grid and θ_ML (see the module doc)."""
    prob = _problem(args)
    data = prob.collect(args.episodes, args.seed)
    histories = tuple(sorted(set(args.history)))
    variants = _variants(prob, data, histories)
    if len(histories) > 1:
        choice = choose_history(data, histories, seed=args.seed).as_dict()
    else:
        choice = {"k": histories[0], "candidates": list(histories)}
    main = "T500_data" if choice["k"] == 0 else f"T500_data_h{choice['k']}"
    mfmc = variants[main]
    starts = prob.starts(10, np.random.default_rng(args.seed + 7919))
    theta_ml = prob.fit(data)
    true_table = None
    rows = []
    if prob.true_successor is not None:
        true_pol = plan(prob.task, prob.true_successor, patience=30)
        true_table = true_pol.table
        res = true_return(prob.truth, true_pol, args.rollouts, prob.task.horizon, 1,
                          prob.obs_map)
        rows.append({"model": "true", "theta": None, **res,
                     "mfmc": mfmc.evaluate(true_pol, starts).value, "agreement": 1.0})
    thetas = [("ml", theta_ml)] + [("grid", np.array(t)) for t in
                                    itertools.product(args.values, repeat=3)]
    for label, theta in thetas:
        pol = prob.planner(theta, 30)
        res = true_return(prob.truth, pol, args.rollouts, prob.task.horizon, 1, prob.obs_map)
        agree = None if true_table is None else float(np.mean(pol.table == true_table))
        scores = {k: m.evaluate(pol, starts).value for k, m in variants.items()}
        rows.append({"model": label, "theta": [float(t) for t in theta], **res,
                     "mfmc": scores[main], "agreement": agree, "mfmc_variants": scores})
    grid = [r for r in rows if r["model"] == "grid"]
    best = max(r["return"] for r in rows)
    ret = np.array([r["return"] for r in grid])
    mf = np.array([r["mfmc"] for r in grid])
    pick = grid[int(np.argmax(mf))]
    return {"rig": args.rig, "knob": args.knob, "wind_form": args.wind_form,
            "episodes": args.episodes, "n_transitions": len(data), "seed": args.seed,
            "rollouts": args.rollouts, "values": list(args.values), "rows": rows,
            "mfmc_history": choice,
            "summary": {"best_return": best,
                        "n_within_90pct": int(np.sum(ret >= 0.9 * best)), "n_grid": len(grid),
                        "ml_return": rows[-len(grid) - 1]["return"],
                        "spearman_mfmc_truth": float(stats.spearmanr(mf, ret).statistic),
                        "spearman_variants": {
                            k: float(stats.spearmanr([r["mfmc_variants"][k] for r in grid],
                                                     ret).statistic) for k in variants},
                        "mfmc_pick": pick["theta"], "mfmc_pick_return": pick["return"]}}


def _run(args: argparse.Namespace) -> int:
    if args.episodes is None:
        args.episodes = 316 if args.rig == "hydro" else 2000
    if args.episodes < 1 or args.rollouts < 1 or len(args.values) < 2:
        raise InputError("--episodes and --rollouts must be >= 1, and give >= 2 --values")
    if any(k < 0 for k in args.history):
        raise InputError("--history lengths must be >= 0")
    if any(v <= 0 for v in args.values):
        raise InputError("--values (masses and lengths) must be > 0")
    threadpool_limits(1)
    out = scan(args)
    out.update({"command": " ".join(sys.argv), "date": dt.date.today().isoformat(),
                "grid": [25, 15, 15] if args.rig == "cartpole" else [7, 11, 11, 11]})
    if args.json:
        write_json_atomic(Path(args.json), out)
    print("model | theta (m_c, m_p, l) | true return | time upright | MFMC | agreement")
    for r in out["rows"]:
        th = "-" if r["theta"] is None else "(" + ", ".join(f"{t:.3g}" for t in r["theta"]) + ")"
        ag = "-" if r["agreement"] is None else f"{r['agreement']:.3f}"
        print(f"{r['model']} | {th} | {r['return']:.1f} | {r['length']:.1f} | "
              f"{r['mfmc']:.1f} | {ag}")
    s = out["summary"]
    h = out["mfmc_history"]
    if "error" in h:
        print(f"# MFMC history k = {h['k']} chosen from {h['candidates']} by held-out "
              f"replay state error {[round(v, 4) for v in h['error']]}")
    print(f"# {s['n_within_90pct']} of {s['n_grid']} θ within 90 % of the best return "
          f"{s['best_return']:.1f}; ML {s['ml_return']:.1f}; Spearman(MFMC, truth) = "
          f"{s['spearman_mfmc_truth']:.2f}; MFMC's pick {s['mfmc_pick']} returns "
          f"{s['mfmc_pick_return']:.1f}")
    print("# Spearman by MFMC variant: " + ", ".join(
        f"{k} {v:.2f}" for k, v in s["spearman_variants"].items()))
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("rbms-scan", parents=[common_options()],
                       help="true return and MFMC score of every cart-pole model on a θ grid",
                       description=__doc__.split("\n\n")[1])
    p.add_argument("rig", choices=["cartpole", "hydro"])
    p.add_argument("--knob", type=float, default=0.3, help="cart-pole wind f (default 0.3)")
    p.add_argument("--wind-form", choices=["gravity", "constant"], default="constant")
    p.add_argument("--episodes", type=int, default=None,
                   help="data episodes (default 2,000; hydro 316)")
    p.add_argument("--values", type=float, nargs="+", default=[0.2, 1.0, 5.0],
                   help="values of each of m_c, m_p, l (default 0.2 1 5)")
    p.add_argument("--rollouts", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--history", type=int, nargs="+", default=[0],
                   help="candidate MFMC action-history lengths, chosen by held-out replay "
                        "error and each scored as a variant (default 0 = plain; e.g. "
                        f"{' '.join(map(str, DEFAULT_CANDIDATES))})")
    p.add_argument("--json", default=None)
    p.set_defaults(func=_run)
