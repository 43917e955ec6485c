"""``ground mission`` and ``ground mission-compare``.

``ground mission --mavlink URL --scenario corridor|blocks|city|tracks:FILE --planner
dpgp|markov|pursuit|naive --episodes N [--seed S] [--depth D] [--budget-ms B] [--branches K]
[--info I] [--markov-cell M] [--markov-bins B] [--track-effect RHO] [--dpgp KEY=VALUE …]
[--complete-tails]
[--json OUT] [--plots DIR] [--window W] [--rrd-dir DIR] [--signing-key-file F] [--timeout S]
[--state DIR]``: the planner loop flies a running ``firmware-sim heli`` in real time
(:func:`ground.missions.runner.run_mavlink`), keeping its progress and learned model in
``--state DIR`` so a restarted ground station resumes the mission. The same missions in one
process, lockstep with the simulated world, are ``kestrel-lab mission`` (same options but
the MAVLink ones, plus ``--runs R``).

``ground mission-compare --json A.json B.json … [--plot PNG] [--out JSON]``: one table and
one sliding-window plot of several planners' results (:mod:`ground.missions.compare`).

Exit codes: 0 done; 1 the vehicle was silent or refused the mission (one line on stderr);
2 bad usage / input. (``ground status`` is :mod:`ground.link.cli`.)
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ground.motion.dpgp_options import add_dpgp_argument, parse_dpgp_options
from kestrel.cli import InputError, common_options
from kestrel.loopback import add_allow_argument
from kestrel.mavlink import DEFAULT_GCS_URL

#: the planner names of :data:`ground.planner.policies.PLANNERS`, repeated here so that
#: building the parser does not import the planners (filterpy, scipy); a test checks both agree
PLANNER_CHOICES = ("dpgp", "markov", "pursuit", "naive")


def add_mission_options(p: argparse.ArgumentParser) -> None:
    """The options of a mission run that do not depend on the transport (shared with
    ``kestrel-lab mission``)."""
    p.add_argument("--scenario", required=True, help="corridor | blocks | city | tracks:FILE")
    p.add_argument("--planner", required=True, choices=PLANNER_CHOICES)
    p.add_argument("--episodes", type=int, required=True)
    p.add_argument("--runs", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--depth", type=int, default=3, help="forward-search depth (steps)")
    p.add_argument("--budget-ms", type=float, default=80.0,
                   help="per-decision time budget (anytime search); 0 = unlimited")
    p.add_argument("--branches", type=int, default=3,
                   help="joint observation outcomes kept per node")
    p.add_argument("--markov-cell", type=float, default=None, metavar="M",
                   help="Markov planner: position cell in metres (default: interception "
                        "radius, §3.3.3)")
    p.add_argument("--markov-bins", type=int, default=2,
                   help="Markov planner: velocity bins per axis (default 2, §3.3.3)")
    p.add_argument("--track-effect", type=float, default=None, metavar="RHO",
                   help="DPGP planner: per-trajectory flow deviation (default: model's; "
                        "0 = thesis kernel)")
    add_dpgp_argument(p)
    p.add_argument("--complete-tails", action="store_true",
                   help="DPGP planner: Algorithm 2 also completes the unobserved head and tail "
                        "of every partial track (the thesis as written; default: learn a "
                        "track over its observed span)")
    p.add_argument("--info", choices=("full", "partial"), default=None,
                   help="override the scenario's observability")
    p.add_argument("--json", type=Path, default=None, help="results JSON")
    p.add_argument("--plots", type=Path, default=None, help="folder for the sliding-window PNG")
    p.add_argument("--window", type=int, default=10, help="sliding-window length (episodes)")
    p.add_argument("--rrd-dir", type=Path, default=None, help="one .rrd per run here")


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``mission`` and ``mission-compare``."""
    p = sub.add_parser("mission", parents=[common_options()],
                       help="fly interception/tracking missions on a running vehicle",
                       description=__doc__.split("\n\n")[1])
    add_mission_options(p)
    p.add_argument("--mavlink", default=None, metavar="URL",
                   help=f"the running firmware-sim heli to fly (e.g. {DEFAULT_GCS_URL})")
    p.add_argument("--signing-key-file", type=Path, default=None)
    p.add_argument("--timeout", type=float, default=20.0,
                   help="MAVLink: seconds to wait for the vehicle / a world step")
    p.add_argument("--state", type=Path, default=None, metavar="DIR",
                   help="MAVLink: mission progress + learned model here (atomic); a "
                        "restarted ground station with the same DIR resumes the mission")
    add_allow_argument(p)
    p.set_defaults(func=_mission)

    p = sub.add_parser("mission-compare", parents=[common_options()],
                       help="compare planners' mission JSONs: table and Fig. 3-13-style plot",
                       description="Mean episode reward ± 95%% CI, paired per-run "
                                   "differences against the first planner given, and "
                                   "episodes to plateau (ground.missions.compare).")
    p.add_argument("--json", nargs="+", required=True, type=Path,
                   help="ground mission JSON files (same scenario); the first is the "
                        "reference; files of the same planner are pooled as runs")
    p.add_argument("--plot", type=Path, default=None, help="PNG with all planners' curves")
    p.add_argument("--window", type=int, default=10, help="sliding window of the plot")
    p.add_argument("--plateau-window", type=int, default=5,
                   help="leading window for episodes to plateau")
    p.add_argument("--first", type=int, default=5, help="report the mean of the first N")
    p.add_argument("--out", type=Path, default=None, help="comparison JSON to write")
    p.set_defaults(func=_mission_compare)


def validate_mission(args: argparse.Namespace) -> None:
    """InputError for bad values of :func:`add_mission_options`' options."""
    for flag, value, low in (("--episodes", args.episodes, 1), ("--runs", args.runs, 1),
                             ("--depth", args.depth, 1), ("--budget-ms", args.budget_ms, 0),
                             ("--branches", args.branches, 1), ("--window", args.window, 1)):
        if value < low:
            raise InputError(f"{flag} must be >= {low}")
    sc = args.scenario
    if not (sc in ("corridor", "blocks", "city") or sc.startswith("tracks:")):
        raise InputError(f"unknown scenario {sc!r}; choose corridor, blocks, city or tracks:FILE")
    if sc.startswith("tracks:") and not Path(sc[7:]).is_file():
        raise InputError(f"{sc[7:]}: no such tracks file")


def _validate_link(args: argparse.Namespace) -> None:
    if not args.mavlink:
        raise InputError("ground mission flies a running vehicle: give --mavlink URL "
                         "(missions in one process: kestrel-lab mission)")
    validate_mission(args)
    if args.signing_key_file is not None and not args.signing_key_file.is_file():
        raise InputError(f"{args.signing_key_file}: no such signing key file")
    if args.runs != 1:
        raise InputError("--mavlink flies one run: use --runs 1")
    if not args.timeout > 0:
        raise InputError("--timeout must be > 0")
    if args.state is not None and args.state.exists() and not args.state.is_dir():
        raise InputError(f"{args.state}: --state must be a folder")


def mission_settings(args: argparse.Namespace):
    """The :class:`~ground.missions.runner.MissionSettings` of parsed mission options."""
    from ground.missions.runner import MissionSettings

    return MissionSettings(
        scenario=args.scenario, planner=args.planner, episodes=args.episodes, runs=args.runs,
        seed=args.seed, depth=args.depth, budget_ms=args.budget_ms or None,
        max_branches=args.branches, env_kwargs={"info": args.info} if args.info else {},
        planner_kwargs=_planner_kwargs(args))


def recorder_for(args: argparse.Namespace):
    """One ``.rrd`` per run under ``--rrd-dir`` (or None)."""
    if args.rrd_dir is None:
        return None
    from ground.missions.rrd import RunRecordings

    return RunRecordings(args.rrd_dir, args.scenario, args.planner)


def report_mission(args: argparse.Namespace, settings, runs: list, extra: dict,
                   prog: str) -> int:
    """Summarise ``runs``: results JSON, sliding-window plot and one line on stdout."""
    from ground.missions.results import plot_sliding, summarise, write_json_atomic

    if not runs[0]:
        sys.stderr.write(f"{prog}: no episode completed\n")
        return 1
    summary = summarise(args.planner, args.scenario, runs)
    summary["planner_options"] = _planner_options(args.planner, settings.planner_kwargs)
    if args.planner == "dpgp":
        from ground.planner.policies import MISSION_DPGP_PRESET

        summary["dpgp_preset"] = MISSION_DPGP_PRESET
    if extra:
        summary["mavlink"] = extra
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


def _mission(args: argparse.Namespace) -> int:
    _validate_link(args)
    settings = mission_settings(args)
    recorder = recorder_for(args)
    try:
        runs, extra = _fly_mavlink(args, settings, recorder)
    except ValueError as exc:
        raise InputError(str(exc)) from None
    except _MissionFailed as exc:
        sys.stderr.write(f"ground mission: {exc}\n")
        return 1
    finally:
        if recorder is not None:
            recorder.close()
    return report_mission(args, settings, runs, extra, "ground mission")


def _planner_kwargs(args: argparse.Namespace) -> dict:
    kw: dict = {}
    if args.markov_cell is not None:
        if not args.markov_cell > 0:
            raise InputError("--markov-cell must be > 0")
        kw["markov_cell_m"] = float(args.markov_cell)
    if args.markov_bins < 1:
        raise InputError("--markov-bins must be >= 1")
    kw["markov_velocity_bins"] = int(args.markov_bins)
    params = parse_dpgp_options(args.dpgp)
    if args.track_effect is not None:
        if not args.track_effect >= 0:
            raise InputError("--track-effect must be >= 0")
        params["kernel.track_effect"] = float(args.track_effect)
    if params:
        kw["dpgp_params"] = params
    if args.complete_tails:
        kw["complete_tails"] = True
    return kw


def _planner_options(planner: str, kw: dict) -> dict:
    """The options that change this planner (recorded in the results JSON)."""
    if planner == "markov":
        return {"cell_m": kw.get("markov_cell_m"), "velocity_bins": kw["markov_velocity_bins"]}
    if planner == "dpgp":
        opts = dict(kw.get("dpgp_params", {}))
        if kw.get("complete_tails"):
            opts["complete_tails"] = True
        return opts
    return {}


def _mission_compare(args: argparse.Namespace) -> int:
    from ground.missions.compare import compare, format_table, load_summary, pool_runs
    from ground.missions.results import plot_sliding, write_json_atomic

    for name in ("window", "plateau_window", "first"):
        if getattr(args, name) < 1:
            raise InputError(f"--{name.replace('_', '-')} must be >= 1")
    docs = pool_runs([load_summary(p) for p in args.json])
    doc = compare(docs, window=args.plateau_window, first=args.first)
    print(format_table(doc))
    if args.out:
        write_json_atomic(args.out, doc)
    if args.plot:
        for d, row in zip(docs, doc["planners"], strict=True):
            d["mean_reward"], d["ci95"] = row["mean_reward"], row["ci95"]
        plot_sliding(docs, args.plot, window=args.window)
    return 0


class _MissionFailed(Exception):
    """The vehicle went silent or refused the mission (exit 1)."""


def _fly_mavlink(args: argparse.Namespace, settings, recorder) -> tuple[list, dict]:
    """``--mavlink``: :func:`ground.missions.runner.run_mavlink`; link failures → exit 1."""
    from dataclasses import asdict

    from ground.link.link import LinkError
    from ground.missions.runner import run_mavlink
    from kestrel.mavlink.signing import read_signing_key as read_key

    key = read_key(args.signing_key_file) if args.signing_key_file is not None else None

    def said(res) -> None:
        if not args.quiet:
            print(f"episode {res.episode}: reward {res.total:g} ({res.steps} steps)",
                  flush=True)

    try:
        runs, out = run_mavlink(settings, args.mavlink, signing_key=key,
                                state_dir=args.state, vehicle_timeout_s=args.timeout,
                                make_recorder=recorder, on_episode=said,
                                allow_non_loopback=args.allow_non_loopback)
    except LinkError as exc:
        raise _MissionFailed(str(exc)) from None
    return runs, asdict(out)
