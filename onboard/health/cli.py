"""``onboard train`` and ``onboard evaluate``: the battery-health model of thesis ch. 4.

    onboard train --cycles FILE --packs FILE --out MODEL [--seed S] [--sweeps N] [--quiet]
    onboard evaluate --cycles FILE --packs FILE [--seed S] --json OUT [--plots DIR]
                     [--sweeps N] [--jobs J] [--ray auto|local|ADDRESS] [--ks 1,2,5,...]
    onboard evaluate-nested --stand DIR [--stand DIR ...] --json OUT [--seed S] [--sweeps N]
                     [--train-stride S] [--jobs J] [--ray auto|local|ADDRESS] [--cache DIR]
    onboard alert-check --model MODEL --cycles FILE --packs FILE --json OUT
                     [--threshold-w W] [--persistence L] [--quiet]
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from kestrel.atomic import write_json_atomic
from kestrel.cli import InputError, common_options
from kestrel.executor import add_executor_options, executor_from_args
from kestrel.progress import progress


def _add_data_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--cycles", required=True, help="cooling_cycles.csv (may be gzipped)")
    p.add_argument("--packs", required=True, help="packs.csv (may be gzipped)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--sweeps", type=int, default=30, help="Gibbs sweeps (default 30)")


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``train`` and ``evaluate`` to the ``onboard`` dispatcher."""
    common = common_options()
    p = sub.add_parser("train", parents=[common], help="train the cooling-behaviour DP model",
                       description="Fit the DP mixture of cooling behaviours (thesis §4.1.2) "
                                   "to a test-stand dataset and save it as JSON.")
    _add_data_args(p)
    p.add_argument("--out", required=True, help="model file to write (JSON)")
    p.set_defaults(func=cmd_train)
    p = sub.add_parser("evaluate", parents=[common],
                       help="leave-one-pack-out evaluation vs baselines (thesis §4.2)",
                       description="Leave-one-pack-out MAE and replacement ROC of the DP model "
                                   "and the naive / linear / k-NN / k-means baselines.")
    _add_data_args(p)
    p.add_argument("--json", required=True, help="write the metrics JSON here")
    p.add_argument("--plots", help="directory for PNG plots (Figs. 4-5..4-7)")
    add_executor_options(p, what="folds")
    p.add_argument("--ks", default=None,
                   help="comma-separated k sweep for k-NN and k-means "
                        "(default 1,2,5,10,20,50,100,200,300)")
    p.set_defaults(func=cmd_evaluate)
    p = sub.add_parser("evaluate-nested", parents=[common],
                       help="nested leave-one-pack-out over several stands, with calibration",
                       description="Every method's choices made inside the training packs; "
                                   "MAE, ROC, interval coverage, CRPS and PIT per stand and "
                                   "mean ± 95 % CI over stands (thesis §4.2).")
    p.add_argument("--stand", action="append", required=True,
                   help="stand directory with cooling_cycles.csv and packs.csv (repeatable)")
    p.add_argument("--json", required=True, help="write the results JSON here")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--sweeps", type=int, default=15, help="Gibbs sweeps (default 15)")
    p.add_argument("--train-stride", type=int, default=3,
                   help="train the DP model on every S-th cycle of each pack (default 3)")
    add_executor_options(p, what="training jobs")
    p.add_argument("--cache", help="directory caching each training job's results (.npz)")
    p.add_argument("--plots", help="directory for PIT histograms (one PNG per stand) and "
                   "Figs. 4-5..4-7 over stands")
    p.set_defaults(func=cmd_evaluate_nested)
    p = sub.add_parser("alert-check", parents=[common],
                       help="first replacement alert against death for every pack of a stand",
                       description="Run the monitor's remaining-life tracker over each pack "
                                   "of a stand the model was not trained on and report how "
                                   "many cycles before death it first alerts.")
    p.add_argument("--model", required=True, help="trained model file (JSON)")
    p.add_argument("--cycles", required=True, help="cooling_cycles.csv (may be gzipped)")
    p.add_argument("--packs", required=True, help="packs.csv (may be gzipped)")
    p.add_argument("--json", required=True, help="write the per-pack alerts JSON here")
    p.add_argument("--threshold-w", type=float, default=50.0, help="alert threshold w")
    p.add_argument("--persistence", type=float, default=None,
                   help="behaviour persistence λ (default: the tracker's)")
    p.set_defaults(func=cmd_alert_check)


def _check_sweeps(args: argparse.Namespace) -> None:
    if args.sweeps < 1:
        raise InputError(f"--sweeps must be >= 1, got {args.sweeps}")


def cmd_train(args: argparse.Namespace) -> int:
    from onboard.health.data import load_dataset
    from onboard.health.dpmixture import CoolingBehaviourModel

    _check_sweeps(args)
    cycles, packs, rem = load_dataset(args.cycles, args.packs)
    model = CoolingBehaviourModel(n_sweeps=args.sweeps, random_state=args.seed)
    model.fit(cycles, rem, progress=lambda it: progress(it, total=args.sweeps, desc="sweeps",
                                                         quiet=args.quiet))
    model.save(args.out)
    if not args.quiet:
        print(f"trained on {len(packs)} packs, {len(cycles)} cycles: "
              f"{model.n_behaviours_} behaviours, alpha={model.alpha_:.3g} -> {args.out}")
    return 0


def _write_json_atomic(path: str, obj: Any) -> None:
    write_json_atomic(path, obj, indent=1)


def _fmt(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.1f}"


def cmd_evaluate(args: argparse.Namespace) -> int:
    from onboard.health.data import load_dataset
    from onboard.health.evaluate import EvaluationSettings, evaluate, point_predictions

    _check_sweeps(args)
    from onboard.health.baselines import DEFAULT_KS

    ks = DEFAULT_KS
    if args.ks:
        try:
            ks = tuple(int(x) for x in args.ks.split(","))
        except ValueError:
            raise InputError(f"--ks must be comma-separated integers, got {args.ks!r}") from None
        if not ks or min(ks) < 1:
            raise InputError(f"--ks values must be >= 1, got {args.ks!r}")
    cycles, packs, rem = load_dataset(args.cycles, args.packs)
    if len({c.pack_id for c in cycles}) < 2:
        raise InputError(f"{args.cycles}: leave-one-pack-out needs at least two packs")
    settings = EvaluationSettings(seed=args.seed, dp_params={"n_sweeps": args.sweeps}, ks=ks)
    with executor_from_args(args) as ex:
        summary, folds = evaluate(
            cycles, rem, settings, executor=ex,
            progress=lambda it, total: progress(it, total=total, desc="folds",
                                                quiet=args.quiet))
    _write_json_atomic(args.json, summary)
    if args.plots:
        from onboard.health.plots import plot_all

        plot_all(point_predictions(folds, summary), summary, args.plots)
    if not args.quiet:
        for name, m in summary["methods"].items():
            roc50 = next((r for r in m["roc"] if r["w"] == 50), None)
            k = f" k={m['k']}" if "k" in m else ""
            extra = (f" tpr@50={roc50['tpr']:.3f} fpr@50={roc50['fpr']:.3f}"
                     if roc50 and roc50["tpr"] is not None and roc50["fpr"] is not None else "")
            print(f"{name:13s}{k:7s} mae={_fmt(m['mae'])} "
                  f"mae<100={_fmt(m['mae_remaining_lt_100'])} "
                  f"mae<300={_fmt(m['mae_remaining_lt_300'])}{extra}", file=sys.stdout)
    return 0


def cmd_evaluate_nested(args: argparse.Namespace) -> int:
    import os

    from onboard.health.folds import TrainSettings
    from onboard.health.seeds import evaluate_stands

    _check_sweeps(args)
    if args.train_stride < 1:
        raise InputError("--train-stride must be >= 1")
    for d in args.stand:
        for f in ("cooling_cycles.csv", "packs.csv"):
            if not os.path.isfile(os.path.join(d, f)):
                raise InputError(f"{d}: no {f}")
    settings = TrainSettings(seed=args.seed, n_sweeps=args.sweeps,
                             train_stride=args.train_stride)
    with executor_from_args(args) as ex:
        out = evaluate_stands(
            args.stand, settings, executor=ex, cache_dir=args.cache,
            progress=lambda it, total: progress(it, total=total, desc="training jobs",
                                                quiet=args.quiet))
    _write_json_atomic(args.json, out)
    if args.plots:
        from onboard.health.plots import plot_nested, plot_pit

        for i, st in enumerate(out["stands"].values()):
            plot_pit(st, os.path.join(args.plots, f"pit_stand{i}.png"))
        plot_nested(out, args.plots)
    if not args.quiet:
        for name, m in out["across_stands"]["methods"].items():
            cells = " ".join(f"{k}={_fmt_ci(m[k])}" for k in
                             ("mae_all", "mae_lt100", "mae_lt300", "cov90_all", "cov90_lt100",
                              "crps_all", "tpr_w50", "fpr_w50"))
            print(f"{name:18s} {cells}")
        print(f"wall {out['wall_s']:.0f} s for {out['n_training_jobs']} training jobs")
    return 0


def _fmt_ci(e: dict[str, Any]) -> str:
    if e["mean"] is None:
        return "n/a"
    ci = "" if e["ci95"] is None else f"±{e['ci95']:.3g}"
    return f"{e['mean']:.3g}{ci}"


def cmd_alert_check(args: argparse.Namespace) -> int:
    from onboard.health.alertcheck import first_alerts, summarise_alerts
    from onboard.health.data import load_dataset
    from onboard.health.dpmixture import CoolingBehaviourModel
    from onboard.health.life import DEFAULT_PERSISTENCE

    lam = DEFAULT_PERSISTENCE if args.persistence is None else args.persistence
    if not 0 <= lam < 1 or not args.threshold_w > 0:
        raise InputError("--persistence must be in [0, 1) and --threshold-w > 0")
    model = CoolingBehaviourModel.load(args.model)
    cycles, packs, _ = load_dataset(args.cycles, args.packs)
    rows = first_alerts(model, cycles, packs, threshold_w=args.threshold_w, persistence=lam)
    summary = summarise_alerts(rows, args.threshold_w)
    _write_json_atomic(args.json, {"packs": rows, "summary": summary, "persistence": lam})
    if not args.quiet:
        for r in rows:
            print(f"pack {r['pack']:>4s} life {r['life']:4d} first alert {r['first_alert']} "
                  f"lead {r['lead']}")
        print(json.dumps(summary))
    return 0
