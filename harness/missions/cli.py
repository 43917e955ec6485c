"""``kestrel-lab mission``: a planner flies lockstep missions on the simulated world.

``kestrel-lab mission --scenario corridor|blocks|city|tracks:FILE --planner
dpgp|markov|pursuit|naive --episodes N [--runs R] [--seed S] [--depth D] [--budget-ms B]
[--branches K] [--info I] [--markov-cell M] [--markov-bins B] [--track-effect RHO]
[--dpgp KEY=VALUE …] [--json OUT] [--plots DIR] [--window W] [--rrd-dir DIR] [--jobs J]
[--ray auto|local|ADDRESS]``: run ``r`` flies ``N`` episodes on world seed ``S + r`` with a
fresh planner of seed ``S + r``, which learns online across its episodes (the runs are the
tasks of one sweep: ``--jobs`` local processes or a Ray cluster, :mod:`kestrel.executor`);
results JSON and plot as ``ground mission`` (:mod:`ground.missions.results`). Exit codes:
0 done; 2 bad usage / input.
"""

from __future__ import annotations

import argparse

from ground.missions.cli import (
    add_mission_options,
    mission_settings,
    recorder_for,
    report_mission,
    validate_mission,
)
from kestrel.cli import InputError, common_options
from kestrel.executor import add_executor_options, executor_from_args
from kestrel.progress import progress


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``mission``."""
    p = sub.add_parser("mission", parents=[common_options()],
                       help="fly lockstep interception/tracking missions on the simulated world",
                       description=__doc__.split("\n\n")[1])
    add_mission_options(p)
    add_executor_options(p, what="runs")
    p.set_defaults(func=_mission)


def _mission(args: argparse.Namespace) -> int:
    from harness.missions.lockstep import run_lockstep

    validate_mission(args)
    settings = mission_settings(args)
    recorder = recorder_for(args)

    def bar(it, total: int | None = None):
        unit = "episodes" if total is None else "runs"
        return progress(it, total=len(it) if total is None else total,
                        desc=f"{args.planner} {unit}", quiet=args.quiet)

    try:
        with executor_from_args(args) as ex:
            runs = run_lockstep(settings, make_recorder=recorder, progress=bar, executor=ex)
    except ValueError as exc:
        raise InputError(str(exc)) from None
    finally:
        if recorder is not None:
            recorder.close()
    return report_mission(args, settings, runs, {}, "kestrel-lab mission")
