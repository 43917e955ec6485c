"""``ground mission`` and ``ground status``.

``ground mission --scenario corridor|blocks|city|tracks:FILE --planner dpgp|markov|pursuit|naive
--episodes N [--runs R] [--seed S] [--depth D] [--budget-ms B] [--branches K] [--json OUT]
[--plots DIR] [--rrd-dir DIR] [--mavlink URL] [--signing-key-file F] [--resume STATE]``:
lockstep in-process by default; with ``--mavlink`` the same planner flies a running
``firmware-sim heli`` in real time (see :mod:`ground.missions.mavlink_transport`).

``ground status [--mavlink URL] [--timeout S]``: connect, print mode, position, battery and
targets in view; exit 1 if no vehicle is heard within the timeout.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from onboard.cli_support import InputError, common_options
from onboard.progress import progress

DEFAULT_URL = "udpin:127.0.0.1:14550"


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``mission`` and ``status``."""
    from ground.planner.policies import PLANNERS

    p = sub.add_parser("mission", parents=[common_options()],
                       help="fly interception/tracking missions with a planner",
                       description=__doc__.split("\n\n")[1])
    p.add_argument("--scenario", required=True, help="corridor | blocks | city | tracks:FILE")
    p.add_argument("--planner", required=True, choices=PLANNERS)
    p.add_argument("--episodes", type=int, required=True)
    p.add_argument("--runs", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--depth", type=int, default=3, help="forward-search depth (steps)")
    p.add_argument("--budget-ms", type=float, default=80.0,
                   help="per-decision time budget (anytime search); 0 = unlimited")
    p.add_argument("--branches", type=int, default=3,
                   help="joint observation outcomes kept per node")
    p.add_argument("--info", choices=("full", "partial"), default=None,
                   help="override the scenario's observability")
    p.add_argument("--json", type=Path, default=None, help="results JSON")
    p.add_argument("--plots", type=Path, default=None, help="folder for the sliding-window PNG")
    p.add_argument("--window", type=int, default=10, help="sliding-window length (episodes)")
    p.add_argument("--rrd-dir", type=Path, default=None, help="one .rrd per run here")
    p.add_argument("--mavlink", default=None, metavar="URL",
                   help=f"fly a running firmware-sim heli (e.g. {DEFAULT_URL})")
    p.add_argument("--signing-key-file", type=Path, default=None)
    p.add_argument("--timeout", type=float, default=20.0,
                   help="MAVLink: seconds to wait for the vehicle")
    p.add_argument("--resume", type=Path, default=None, metavar="STATE.json",
                   help="MAVLink: keep completed episodes here; a restarted mission continues")
    p.set_defaults(func=_mission)

    s = sub.add_parser("status", parents=[common_options()],
                       help="print the vehicle's state over MAVLink")
    s.add_argument("--mavlink", default=DEFAULT_URL, metavar="URL")
    s.add_argument("--timeout", type=float, default=5.0)
    s.add_argument("--signing-key-file", type=Path, default=None)
    s.set_defaults(func=_status)


def _validate(args: argparse.Namespace) -> None:
    if args.episodes < 1:
        raise InputError("--episodes must be >= 1")
    if args.runs < 1:
        raise InputError("--runs must be >= 1")
    if args.depth < 1:
        raise InputError("--depth must be >= 1")
    if args.budget_ms < 0:
        raise InputError("--budget-ms must be >= 0")
    if args.branches < 1:
        raise InputError("--branches must be >= 1")
    if args.window < 1:
        raise InputError("--window must be >= 1")
    sc = args.scenario
    if not (sc in ("corridor", "blocks", "city") or sc.startswith("tracks:")):
        raise InputError(f"unknown scenario {sc!r}; choose corridor, blocks, city or tracks:FILE")
    if sc.startswith("tracks:") and not Path(sc[7:]).is_file():
        raise InputError(f"{sc[7:]}: no such tracks file")
    if args.signing_key_file is not None and not args.signing_key_file.is_file():
        raise InputError(f"{args.signing_key_file}: no such signing key file")


def _mission(args: argparse.Namespace) -> int:
    from ground.missions.results import plot_sliding, summarise, write_json_atomic
    from ground.missions.runner import MissionSettings, run_lockstep

    _validate(args)
    settings = MissionSettings(
        scenario=args.scenario, planner=args.planner, episodes=args.episodes, runs=args.runs,
        seed=args.seed, depth=args.depth, budget_ms=args.budget_ms or None,
        max_branches=args.branches, env_kwargs={"info": args.info} if args.info else {})
    recorder = None
    if args.rrd_dir is not None:
        from ground.missions.rrd import RunRecordings

        recorder = RunRecordings(args.rrd_dir, args.scenario, args.planner)
    try:
        if args.mavlink:
            from ground.missions.mavlink_transport import run_mavlink

            runs = run_mavlink(settings, args.mavlink, key_file=args.signing_key_file,
                               timeout_s=args.timeout, make_recorder=recorder,
                               quiet=args.quiet, state_path=args.resume)
        else:
            def bar(it):
                return progress(it, total=len(it), desc=f"{args.planner} episodes",
                                quiet=args.quiet)

            runs = run_lockstep(settings, make_recorder=recorder, progress=bar)
    except ValueError as exc:
        raise InputError(str(exc)) from None
    finally:
        if recorder is not None:
            recorder.close()
    summary = summarise(args.planner, args.scenario, runs)
    if args.json:
        write_json_atomic(args.json, summary)
    if args.plots:
        name = args.scenario.replace(":", "_").replace("/", "_")
        plot_sliding([summary], args.plots / f"{name}_{args.planner}.png", window=args.window)
    if not args.quiet:
        p95 = summary["decision_ms_p95"]
        print(f"{args.planner} on {args.scenario}: mean episode reward "
              f"{summary['mean_reward']:.2f} ± {summary['ci95']:.2f} (95% CI), "
              f"{summary['steps']} steps, decision p95 "
              f"{p95 if p95 is None else round(p95, 2)} ms")
    return 0


def _status(args: argparse.Namespace) -> int:
    from ground.link.link import LinkError, MavLink

    key = None
    if args.signing_key_file is not None:
        from ground.link.signing import read_key

        key = read_key(args.signing_key_file)
    try:
        link = MavLink(args.mavlink, signing_key=key)
    except LinkError as exc:
        raise InputError(str(exc)) from None
    try:
        st = link.wait_vehicle(args.timeout)
        if st is None:
            sys.stderr.write(f"ground status: no vehicle heard on {args.mavlink} within "
                             f"{args.timeout:g} s\n")
            return 1
        link.pump(min(1.5, args.timeout))
        print(link.state.describe())
        return 0
    finally:
        link.close()
