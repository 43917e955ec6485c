"""``kestrel-lab rbms``: the chapter-5 experiments (RBMS against ML, tabular and true models).

``kestrel-lab rbms mountain-car|cartpole|hydro|ice [--quick] --seed S --json out.json
--plots dir/`` runs panel a (return against the misspecification knob) and panel b (return
against data size) of the thesis's Figs. 5-3 and 5-4, the data-size panel of Fig. 5-5 for the
hydro stand-in, or MAP against RBMS by data removal on ice and concrete (§5.4), with 95 %
confidence intervals over seeds (and ± one standard error in the plots, as in the thesis).
``--quick`` is a reduced size that finishes in minutes on two cores; the default is the
thesis's size. All settings and our choices are written into the JSON.
"""

from __future__ import annotations

import argparse
import datetime as dt
import sys
from dataclasses import dataclass, field, replace
from functools import partial
from pathlib import Path

from threadpoolctl import threadpool_limits

from harness.experiments import ch5_mfmc_check, ch5_scan
from harness.experiments import ch5_problems as problems
from harness.experiments.ch5_data import save_minari
from harness.experiments.ch5_ice import plot_ice, run_ice
from harness.experiments.ch5_plots import plot_panel
from harness.experiments.ch5_run import METHODS, Settings
from harness.experiments.ch5_sweep import Sweep, knob_sweep, size_sweep
from kestrel.atomic import write_json_atomic
from kestrel.cli import InputError, common_options
from kestrel.executor import add_executor_options, executor_from_args


@dataclass(frozen=True)
class Preset:
    """Sizes of one experiment at one scale (all our choices unless the thesis gives them)."""

    grid: tuple[int, ...]
    knobs: tuple[float, ...]
    n_episodes: int
    sizes: tuple[int, ...]
    knob_b: float
    n_seeds: int
    settings: Settings = field(default_factory=Settings)


PRESETS = {
    ("mountain-car", True): Preset((150, 75), (0.0, 0.005, 0.01, 0.02), 500, (100, 500, 2000),
                                   0.005, 3, Settings(n_rollouts=300, restarts=2, halvings=4)),
    ("mountain-car", False): Preset((500, 250), (0.0, 0.0025, 0.005, 0.0075, 0.01, 0.015, 0.02),
                                    2500, (100, 250, 500, 1000, 2500, 5000), 0.005, 5),
    ("cartpole", True): Preset((25, 15, 15), (0.0, 3.0, 10.0), 2000, (200, 2000),
                               0.2, 3, Settings(n_rollouts=300, restarts=1, halvings=3)),
    ("cartpole", False): Preset((50, 30, 30), (0.0, 0.1, 0.2, 0.3, 0.5, 1.0, 3.0, 10.0), 10_000,
                                (200, 500, 1000, 5000, 10_000), 0.2, 5),
    ("hydro", True): Preset((7, 11, 11, 11), (), 316, (316,), 1.0, 2,
                            Settings(n_rollouts=10, restarts=1, halvings=3)),
    ("hydro", False): Preset((7, 11, 11, 11), (), 316, (50, 100, 200, 316), 1.0, 5,
                             Settings(n_rollouts=10)),
}

THESIS = {"mountain-car": "§5.3.1, Fig. 5-3", "cartpole": "§5.3.2, Fig. 5-4",
          "hydro": "§5.3.3, Fig. 5-5 (simulated stand-in)", "ice": "§5.4.2, Figs. 5-6 to 5-8"}


def _run_ice(args: argparse.Namespace, seeds: tuple[int, ...]) -> int:
    res = run_ice(seeds, 15 if args.quick else 40)
    models = res.pop("_models")
    res.update({"experiment": "ice", "thesis": THESIS["ice"], "quick": args.quick,
                "seeds": list(seeds), "command": " ".join(sys.argv),
                "date": dt.date.today().isoformat()})
    if args.json:
        write_json_atomic(Path(args.json), res)
    if args.plots:
        plot_ice(models, Path(args.plots))
    print(f"# ice: true return from the start [95% CI] over {len(seeds)} seeds")
    for m, c in res["summary"].items():
        print(f"{m} | {c['mean']:.1f} [{c['lo']:.1f}, {c['hi']:.1f}]")
    return 0


def _builder(name: str, preset: Preset, args: argparse.Namespace, seed: int = 0):
    if name == "mountain-car":
        return partial(problems.mountain_car, grid=preset.grid)
    if name == "cartpole":
        return partial(problems.cartpole, grid=preset.grid, wind_form=args.wind_form)
    return lambda _x: problems.hydro(preset.grid, seed)


def _override(preset: Preset, args: argparse.Namespace) -> Preset:
    """The preset with the sizes given on the command line."""
    settings = preset.settings
    if args.restarts is not None or args.halvings is not None:
        if (args.restarts or 0) < 0 or (args.halvings is not None and args.halvings < 1):
            raise InputError("--restarts must be >= 0 and --halvings >= 1")
        settings = replace(settings, restarts=settings.restarts if args.restarts is None
                           else args.restarts, halvings=settings.halvings
                           if args.halvings is None else args.halvings)
    knobs = preset.knobs if args.knobs is None else tuple(args.knobs)
    sizes = preset.sizes if args.sizes is None else tuple(args.sizes)
    if any(n < 1 for n in sizes) or (args.episodes is not None and args.episodes < 1):
        raise InputError("--sizes and --episodes must be >= 1")
    episodes = preset.n_episodes if args.episodes is None else args.episodes
    return replace(preset, knobs=knobs, sizes=sizes, n_episodes=episodes, settings=settings)


def _run(args: argparse.Namespace) -> int:
    default_seeds = 5 if args.experiment == "ice" else PRESETS[(args.experiment, args.quick)
                                                                ].n_seeds
    n_seeds = default_seeds if args.n_seeds is None else args.n_seeds
    if n_seeds < 1:
        raise InputError("--n-seeds must be >= 1")
    seeds = tuple(range(args.seed, args.seed + n_seeds))
    threadpool_limits(1)  # one BLAS thread: the machine is shared, and GP fits oversubscribe
    if args.experiment == "ice":
        return _run_ice(args, seeds)
    preset = _override(PRESETS[(args.experiment, args.quick)], args)
    methods = tuple(args.methods.split(",")) if args.methods else METHODS
    bad = set(methods) - set(METHODS)
    if bad:
        raise InputError(f"unknown methods {sorted(bad)}; choose from {', '.join(METHODS)}")
    build = _builder(args.experiment, preset, args, args.seed)
    probe = build(preset.knob_b)
    metric = "length" if args.experiment == "hydro" else "return"
    result = {"experiment": args.experiment, "thesis": THESIS[args.experiment],
              "quick": args.quick, "seeds": list(seeds), "command": " ".join(sys.argv),
              "date": dt.date.today().isoformat(), "grid": list(preset.grid),
              "settings": preset.settings.as_dict(), "choices": probe.choices,
              "knob": probe.knob, "metric": metric, "panels": {}}

    def partial(key: str):
        def save(runs: list) -> None:
            if args.json:
                result["panels"][key] = {"partial": True, "runs": runs}
                write_json_atomic(Path(args.json), result)
        return save

    with executor_from_args(args) as ex:
        if args.panel in ("a", "both") and preset.knobs:
            result["panels"]["a"] = knob_sweep(
                build, preset.n_episodes, Sweep("a", probe.knob, preset.knobs, seeds, metric),
                preset.settings, methods, args.quiet, partial("a"), executor=ex)
        if args.panel in ("b", "both"):
            result["panels"]["b"] = size_sweep(
                probe, Sweep("b", "episodes", tuple(float(s) for s in preset.sizes), seeds,
                             metric),
                preset.settings, methods, args.quiet, partial("b"), executor=ex)
            result["panels"]["b"][probe.knob] = preset.knob_b
    if args.json:
        write_json_atomic(Path(args.json), result)
    if args.plots:
        for key, panel in result["panels"].items():
            plot_panel(panel, Path(args.plots) / f"ch5-{args.experiment}-{key}.png",
                       f"{args.experiment} ({THESIS[args.experiment]}) panel {key}")
    _print(result)
    return 0


def _print(result: dict) -> None:
    for key, panel in result["panels"].items():
        print(f"# {result['experiment']} panel {key}: mean {panel['metric']} "
              f"[95% CI] over {len(result['seeds'])} seeds")
        print(" | ".join([panel["x_label"]] + [str(x) for x in panel["xs"]]))
        for m, cis in panel["summary"].items():
            cells = [f"{c['mean']:.1f} [{c['lo']:.1f}, {c['hi']:.1f}]" for c in cis]
            print(" | ".join([m] + cells))


def _save_data(args: argparse.Namespace) -> int:
    if args.episodes < 1:
        raise InputError("--episodes must be >= 1")
    preset = PRESETS[(args.experiment, True)]
    problem = _builder(args.experiment, preset, args, args.seed)(args.knob)
    data = problem.collect(args.episodes, args.seed)
    dataset_id = args.dataset_id or f"kestrel/{args.experiment}-seed{args.seed}-v0"
    save_minari(data, dataset_id, problem.env_id, Path(args.root) if args.root else None)
    print(f"{dataset_id}: {data.n_episodes} episodes, {len(data)} transitions")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    d = sub.add_parser("rbms-data", parents=[common_options()],
                       help="log a chapter-5 rig's batch data as a Minari dataset")
    d.add_argument("experiment", choices=["mountain-car", "cartpole", "hydro"])
    d.add_argument("--knob", type=float, default=0.0, help="rock c / wind f (default 0)")
    d.add_argument("--episodes", type=int, default=100)
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--wind-form", choices=["gravity", "constant"], default="gravity")
    d.add_argument("--dataset-id", default=None, help="default kestrel/<rig>-seed<S>-v0")
    d.add_argument("--root", default=None, help="Minari datasets directory (default Minari's)")
    d.set_defaults(func=_save_data)
    p = sub.add_parser("rbms", parents=[common_options()],
                       help="chapter-5 experiments: RBMS vs ML, tabular and true models",
                       description=__doc__.split("\n\n")[1])
    p.add_argument("experiment", choices=["mountain-car", "cartpole", "hydro", "ice"])
    p.add_argument("--quick", action="store_true", help="reduced sizes (minutes)")
    p.add_argument("--seed", type=int, default=0, help="first seed (default 0)")
    p.add_argument("--n-seeds", type=int, default=None, help="seeds (default: the preset's)")
    p.add_argument("--panel", choices=["a", "b", "both"], default="both")
    p.add_argument("--methods", default=None, help=f"comma list from {','.join(METHODS)}")
    p.add_argument("--wind-form", choices=["gravity", "constant"], default="gravity",
                   help="cart-pole wind reading (see firmware_sim.rigs.cartpole_wind)")
    p.add_argument("--knobs", type=float, nargs="+", default=None, help="panel a knob values")
    p.add_argument("--sizes", type=int, nargs="+", default=None, help="panel b episode counts")
    p.add_argument("--episodes", type=int, default=None, help="panel a episodes per data set")
    p.add_argument("--restarts", type=int, default=None, help="RBMS random restarts")
    p.add_argument("--halvings", type=int, default=None, help="RBMS step sizes")
    p.add_argument("--json", default=None, help="write results here")
    p.add_argument("--plots", default=None, help="write PNG plots into this directory")
    add_executor_options(p, what="runs (panel a: knob × seed; panel b: seeds)")
    p.set_defaults(func=_run)
    ch5_mfmc_check.register(sub)
    ch5_scan.register(sub)
