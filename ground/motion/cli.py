"""``ground`` motion-model commands: train, calibrate, predict-eval, clusters, tracks-from-ais.

- ``ground train --tracks FILE --out MODEL [--seed S] [--sweeps N] [--chains C]`` — fit a
  DPGP (thesis §3.2.2, Algorithm 1) and save the versioned model file (C chains: one file
  each, fitted as the tasks of one sweep, ``--jobs J`` / ``--ray``: :mod:`kestrel.executor`).
- ``ground calibrate --model MODEL --tracks FILE [--max-tracks N] [--seed K] --out MODEL``
  — store a split-conformal covariance scale fitted on tracks the model was not trained on
  (:mod:`ground.motion.dpgp.conformal`; ``train`` stores one from its own hold-out).
- ``ground predict-eval --train FILE --test FILE --horizons 60,300,600,1200
  [--methods dpgp,markov,knn,knnv,gp,pursuit,cv] [--seed S] --json OUT [--plots DIR]
  [--cuts N] [--chains C [--jobs J] [--ray auto|local|ADDRESS]] [--calibration FILE]`` — the
  prediction benchmark of
  :mod:`ground.motion.evaluate` (``--chains``: :mod:`ground.motion.chains`;
  ``--calibration``: :mod:`ground.motion.calibration`).
- ``ground clusters --tracks FILE [--labels FILE] [--seed S] --json OUT [--plots DIR]`` —
  online pattern counts and co-clustering rates (:mod:`ground.motion.clusters`).
- ``ground tracks-from-ais --traj FILE --out CSV [...]`` — AIS ``.traj`` → trip CSV
  (:mod:`ground.data.ais`).

The DPGP commands start from the ``default`` preset (:data:`ground.motion.dpgp.PRESETS`);
``--dpgp KEY=VALUE`` (:mod:`ground.motion.dpgp_options`) overrides any setting, e.g.
``--dpgp dt=20,sampler.n_split_merge=0``, and the results JSON records the preset and the
overrides.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys

import numpy as np

from ground.motion.dpgp_options import add_dpgp_argument, parse_dpgp_options
from kestrel.cli import InputError, common_options
from kestrel.executor import add_executor_options, executor_from_args

log = logging.getLogger(__name__)

#: the DPGP preset these commands start from (:data:`ground.motion.dpgp.PRESETS`), recorded in
#: their results JSON with the ``--dpgp`` overrides
DPGP_PRESET = "default"


def register(sub: argparse._SubParsersAction) -> None:
    """Add this package's sub-commands to ``sub``."""
    co = common_options()

    p = sub.add_parser("train", parents=[co], help="fit a DPGP motion model to trajectories")
    p.add_argument("--tracks", required=True, help="trajectory CSV (track_id,t_s,x_m,y_m)")
    p.add_argument("--out", required=True, help="model file to write")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--max-tracks", type=int, default=None, metavar="N",
                   help="train on a seeded random subset of at most N tracks: the N that "
                        "`predict-eval --max-train N --seed K` draws for --subset-seed K")
    p.add_argument("--subset-seed", type=int, default=0, metavar="K",
                   help="seed of the --max-tracks draw (default 0)")
    p.add_argument("--sweeps", type=int, default=None, help="Gibbs sweeps (default: model's)")
    p.add_argument("--track-effect", type=float, default=None, metavar="RHO",
                   help="DPGP per-trajectory flow deviation, variance as a fraction of the "
                        "pattern's signal variance (default: model's; 0 = thesis kernel)")
    p.add_argument("--chains", type=int, default=1, metavar="C",
                   help="fit C independent chains (seeds S, S+1, …), one model file each: "
                        "OUT with .seedS before its suffix (for predict-eval --dpgp-model)")
    add_executor_options(p, what="chains")
    add_dpgp_argument(p)
    p.set_defaults(func=_train)

    p = sub.add_parser("calibrate", parents=[co],
                       help="store a split-conformal covariance scale in a DPGP model file")
    p.add_argument("--model", required=True, help="model file (from `ground train`)")
    p.add_argument("--tracks", required=True,
                   help="trajectory CSV; tracks the model was trained on are left out")
    p.add_argument("--max-tracks", type=int, default=100, metavar="N",
                   help="calibrate on a seeded random subset of at most N of the others")
    p.add_argument("--seed", type=int, default=0, help="seed of the --max-tracks draw")
    p.add_argument("--out", required=True, help="model file to write (may be --model)")
    p.set_defaults(func=_calibrate)

    p = sub.add_parser("predict-eval", parents=[co],
                       help="benchmark DPGP and baselines on held-out tracks")
    p.add_argument("--train", required=True, help="training trajectory CSV")
    p.add_argument("--test", required=True, help="test trajectory CSV")
    p.add_argument("--horizons", default="60,300,600,1200", help="seconds, comma-separated")
    p.add_argument("--methods", default="dpgp,markov,knn,knnv,gp,pursuit,cv",
                   help="comma-separated: dpgp, markov[:coarse|fine|METRES], knn, knnv, gp, "
                        "pursuit, cv")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", required=True, help="results JSON to write")
    p.add_argument("--plots", help="directory for ADE/FDE-vs-horizon PNGs")
    p.add_argument("--cuts", type=int, default=3, help="cut points per test track")
    p.add_argument("--ade-step-s", type=float, default=30.0,
                   help="spacing of the ADE evaluation grid (s)")
    p.add_argument("--max-train", type=int, default=None,
                   help="use a random subset (seeded) of at most this many training tracks")
    p.add_argument("--max-test", type=int, default=None,
                   help="use a random subset (seeded) of at most this many test tracks")
    p.add_argument("--calibration", metavar="FILE",
                   help="held-out trajectory CSV (in neither --train nor --test): also score "
                        "every method with a covariance after split-conformal calibration of "
                        "its covariances on these tracks' cuts (JSON key `calibrated`)")
    p.add_argument("--max-calibration", type=int, default=None,
                   help="use a random subset (seeded) of at most this many calibration tracks")
    p.add_argument("--calibration-level", type=float, default=0.95,
                   help="coverage the calibrated ellipses aim at (default 0.95)")
    p.add_argument("--dpgp-model", action="append", default=None, metavar="MODEL",
                   help="use this trained DPGP model file instead of fitting; repeat it to "
                        "average several chains (e.g. `ground train --seed S` for S = 0, 1, "
                        "2, all on the same tracks)")
    p.add_argument("--chains", type=int, default=1,
                   help="DPGP: average this many independent Gibbs chains (seeds S, S+1, …)")
    add_executor_options(p, what="chains")
    p.add_argument("--sweeps", type=int, default=None, help="DPGP Gibbs sweeps when fitting")
    p.add_argument("--track-effect", type=float, default=None, metavar="RHO",
                   help="DPGP per-trajectory flow deviation, variance as a fraction of the "
                        "pattern's signal variance (default: model's; 0 = thesis kernel)")
    add_dpgp_argument(p)
    p.set_defaults(func=_predict_eval)

    p = sub.add_parser("clusters", parents=[co],
                       help="online DPGP pattern counts and co-clustering error rates")
    p.add_argument("--tracks", required=True, help="trajectory CSV, in the order to add")
    p.add_argument("--labels", help="true labels CSV (track_id,pattern)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", required=True)
    p.add_argument("--plots", help="directory for the patterns-vs-trajectories PNG")
    p.add_argument("--sweeps", type=int, default=None,
                   help="Gibbs sweeps at each online refit (default: model's, thesis 5)")
    p.add_argument("--track-effect", type=float, default=None, metavar="RHO",
                   help="DPGP per-trajectory flow deviation, variance as a fraction of the "
                        "pattern's signal variance (default: model's; 0 = thesis kernel)")
    p.add_argument("--refit-every", type=int, default=None,
                   help="full sweeps after every this many trajectories (default: model's, "
                        "thesis 10)")
    add_dpgp_argument(p)
    p.set_defaults(func=_clusters)

    p = sub.add_parser("tracks-from-ais", parents=[co],
                       help="convert tracktable .traj AIS tracks to the trajectory CSV")
    p.add_argument("--traj", required=True, help="tracktable .traj file (may be gzipped)")
    p.add_argument("--out", required=True, help="trajectory CSV to write (.gz → gzip)")
    p.add_argument("--downsample-s", type=float, default=0.0,
                   help="keep at most one fix per this many seconds (0 = all; 60 ≈ 1/min)")
    p.add_argument("--stop-minutes", type=float, default=5.0,
                   help="a stop this long ends a trip")
    p.add_argument("--stop-speed-mps", type=float, default=0.5,
                   help="below this speed a vessel counts as stopped")
    p.add_argument("--max-gap-minutes", type=float, default=10.0,
                   help="a gap in the fixes longer than this ends a trip")
    p.add_argument("--max-speed-mps", type=float, default=30.0,
                   help="fixes implying a faster speed are dropped as impossible")
    p.add_argument("--reversal-deg", type=float, default=150.0,
                   help="a heading reversal at least this large ends a trip")
    p.add_argument("--min-points", type=int, default=5, help="drop shorter trips")
    p.add_argument("--min-minutes", type=float, default=5.0, help="drop shorter trips")
    p.add_argument("--days", help="keep only trips starting on these UTC dates "
                                  "(YYYY-MM-DD, comma-separated)")
    p.add_argument("--origin", help="frame origin LON,LAT in degrees (default: mean of all "
                                    "fixes in the file)")
    p.set_defaults(func=_tracks_from_ais)


# -- helpers --------------------------------------------------------------------------------
def _write_json(path: str, doc: dict) -> None:
    from kestrel.atomic import write_atomic

    write_atomic(path, json.dumps(doc, indent=2, allow_nan=True) + "\n", gzip_by_suffix=False)


def _dpgp_options(sweeps: int | None, track_effect: float | None = None,
                  options: list[str] | None = None) -> dict[str, object]:
    """DPGP overrides (dotted names) of ``--dpgp``, ``--sweeps`` and ``--track-effect`` (the
    named flags win over the same key in ``--dpgp``)."""
    kw = parse_dpgp_options(options)
    if track_effect is not None:
        if not (np.isfinite(track_effect) and track_effect >= 0):
            raise InputError("--track-effect must be a finite number >= 0")
        kw["kernel.track_effect"] = float(track_effect)
    if sweeps is not None:
        if sweeps < 0:
            raise InputError("--sweeps must be >= 0")
        kw["sampler.n_sweeps"] = sweeps
    return kw


def _subset(tracks: list, n: int | None, seed: int, what: str) -> list:
    if n is None or n >= len(tracks):
        return tracks
    if n < 1:
        raise InputError(f"--max-{what} must be >= 1")
    rng = np.random.default_rng(seed)
    idx = np.sort(rng.choice(len(tracks), size=n, replace=False))
    return [tracks[i] for i in idx]


def _track_key(tr) -> tuple:
    """What identifies a track across files: id, length, first and last fix."""
    return (tr.track_id, len(tr), float(tr.t[0]), float(tr.t[-1]),
            *map(float, tr.xy[0]), *map(float, tr.xy[-1]))


def _require_held_out(cal: list, other: list, what: str) -> None:
    """Calibration needs held-out tracks: refuse any track that is also in ``other`` (same
    id, length, first and last fix)."""
    seen = {_track_key(tr) for tr in other if len(tr)}
    both = [tr.track_id for tr in cal if len(tr) and _track_key(tr) in seen]
    if both:
        raise InputError(f"--calibration: {len(both)} track(s) are also in {what} (e.g. "
                         f"{both[0]!r}); calibration needs held-out tracks")


def _require_dpgp() -> None:
    try:
        import ground.motion.dpgp  # noqa: F401
    except ImportError as exc:
        raise InputError(f"DPGP model is not available ({exc})") from None


# -- commands -------------------------------------------------------------------------------
def _train(args: argparse.Namespace) -> int:
    from kestrel.tracks.track_csv import read_tracks

    _require_dpgp()
    from ground.motion.dpgp import DPGP
    from ground.motion.model_io import save_model

    tracks = _subset(read_tracks(args.tracks), args.max_tracks, args.subset_seed, "tracks")
    opts = _dpgp_options(args.sweeps, args.track_effect, args.dpgp)
    if args.chains < 1:
        raise InputError("--chains must be >= 1")
    if args.chains == 1:
        model = DPGP.from_preset(DPGP_PRESET, opts, random_state=args.seed).fit(tracks)
        fitted = [(model, args.out)]
    else:
        from pathlib import Path

        from ground.motion.chains import DPGPChains
        from ground.motion.dpgp.presets import preset_params

        out = Path(args.out)
        with executor_from_args(args) as ex:
            chains = DPGPChains(args.chains, args.seed, preset_params(DPGP_PRESET, opts),
                                executor=ex).fit(tracks)
        fitted = [(m, out.with_name(f"{out.stem}.seed{args.seed + c}{out.suffix}"))
                  for c, m in enumerate(chains.chains_)]
    for model, path in fitted:
        save_model(model, path)
        if not args.quiet:
            sys.stderr.write(f"trained DPGP on {len(tracks)} tracks: {model.n_patterns_} "
                             f"patterns → {path}\n")
    return 0


def _calibrate(args: argparse.Namespace) -> int:
    """``ground calibrate``: the stored scale of :mod:`ground.motion.dpgp.conformal`, fitted
    on tracks of ``--tracks`` whose ids the model was not trained on."""
    from kestrel.tracks.track_csv import read_tracks

    _require_dpgp()
    from ground.motion.model_io import load_model, save_model

    model = load_model(args.model)
    seen = set(model.track_ids_)
    held = [t for t in read_tracks(args.tracks) if str(t.track_id) not in seen]
    held = _subset(held, args.max_tracks, args.seed, "tracks")
    try:
        model.calibrate(held)
    except ValueError as exc:
        raise InputError(f"--tracks: {exc}") from None
    save_model(model, args.out)
    if not args.quiet:
        cal = model.calibration_
        scales = ", ".join(f"{h:.0f} s ×{c:.2f}" for h, c in zip(cal.horizons_s, cal.scale,
                                                                   strict=True))
        sys.stderr.write(f"calibrated on {len(held)} held-out tracks: {scales} → {args.out}\n")
    return 0


def _parse_horizons(text: str) -> list[float]:
    """The ``--horizons`` list: comma-separated positive seconds."""
    try:
        horizons = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise InputError(f"--horizons must be comma-separated seconds, got {text!r}"
                         ) from None
    if not horizons or any(h <= 0 or not np.isfinite(h) for h in horizons):
        raise InputError("--horizons must be positive seconds")
    return horizons


def _parse_methods(text: str) -> list[str]:
    """The ``--methods`` list: comma-separated names, none twice."""
    methods = [m.strip() for m in text.split(",") if m.strip()]
    if not methods:
        raise InputError("--methods is empty")
    if len(set(methods)) != len(methods):
        raise InputError("--methods lists a method twice")
    return methods


def _check_eval_counts(args: argparse.Namespace) -> None:
    """Reject bad ``--cuts``, ``--ade-step-s``, ``--chains`` and ``--jobs``."""
    if args.cuts < 1:
        raise InputError("--cuts must be >= 1")
    if args.ade_step_s <= 0:
        raise InputError("--ade-step-s must be > 0")
    if args.chains < 1:
        raise InputError("--chains must be >= 1")
    if args.chains > 1 and args.dpgp_model:
        raise InputError("--chains fits its own chains; it cannot be used with --dpgp-model")


def _load_eval_models(methods: list[str], dpgp_model: list | None) -> dict:
    """Check the method names and load the fitted DPGP model(s) of ``--dpgp-model``."""
    from ground.motion.evaluate import make_method

    for m in methods:  # validate names before any expensive work
        if m != "dpgp":
            make_method(m)
    models = {}
    if "dpgp" in methods:
        _require_dpgp()
        if dpgp_model:
            from ground.motion.model_io import load_model

            loaded = [load_model(f) for f in dpgp_model]
            if len(loaded) == 1:
                models["dpgp"] = loaded[0]
            else:
                from ground.motion.chains import DPGPChains

                try:
                    models["dpgp"] = DPGPChains.from_models(loaded)
                except ValueError as exc:
                    raise InputError(f"--dpgp-model: {exc}") from None
    return models


def _read_eval_tracks(args: argparse.Namespace) -> tuple[list, list, list | None]:
    """The train, test and (optional) calibration tracks, subset and held apart."""
    from kestrel.tracks.track_csv import read_tracks

    train = _subset(read_tracks(args.train), args.max_train, args.seed, "train")
    test = _subset(read_tracks(args.test), args.max_test, args.seed + 1, "test")
    cal = None
    if args.calibration:
        cal = _subset(read_tracks(args.calibration), args.max_calibration, args.seed + 2,
                      "calibration")
        _require_held_out(cal, train, "--train")
        _require_held_out(cal, test, "--test")
    return train, test, cal


def _record_eval_inputs(doc: dict, args: argparse.Namespace, methods: list[str],
                        opts: dict) -> None:
    """Add the input files and the DPGP configuration that produced the numbers to ``doc``."""
    doc["train_file"], doc["test_file"] = args.train, args.test
    if args.calibration:
        doc["calibration_file"] = args.calibration
    if "dpgp" in methods and not args.dpgp_model:
        # the DPGP configuration that produced the numbers (preset and its overrides)
        doc["methods"]["dpgp"]["preset"] = DPGP_PRESET
        doc["methods"]["dpgp"]["options"] = dict(opts)
        doc["methods"]["dpgp"]["chains"] = args.chains
    elif "dpgp" in methods:
        doc["methods"]["dpgp"]["models"] = [str(f) for f in args.dpgp_model]
        doc["methods"]["dpgp"]["chains"] = len(args.dpgp_model)


def _predict_eval(args: argparse.Namespace) -> int:
    from ground.motion.evaluate import EvalConfig, plot_results, run_predict_eval

    horizons = _parse_horizons(args.horizons)
    methods = _parse_methods(args.methods)
    _check_eval_counts(args)
    models = _load_eval_models(methods, args.dpgp_model)
    if not 0.0 < args.calibration_level < 1.0:
        raise InputError("--calibration-level must be in (0, 1)")
    train, test, cal = _read_eval_tracks(args)
    from ground.motion.dpgp.presets import preset_params

    opts = (_dpgp_options(args.sweeps, args.track_effect, args.dpgp) if "dpgp" in methods
            else {})
    kw = preset_params(DPGP_PRESET, opts)
    with executor_from_args(args) as ex:
        cfg = EvalConfig(methods=tuple(methods), seed=args.seed, n_cuts=args.cuts,
                         ade_step_s=args.ade_step_s, quiet=args.quiet, dpgp_kwargs=kw,
                         dpgp_chains=args.chains, calibration_level=args.calibration_level,
                         executor=ex)
        doc = run_predict_eval(train, test, horizons, cfg, models=models, calibration=cal)
    _record_eval_inputs(doc, args, methods, opts)
    _write_json(args.json, doc)
    if args.plots:
        plot_results(doc, args.plots)
    if not args.quiet:
        _print_table(doc)
    return 0


def _print_table(doc: dict) -> None:
    hs = list(next(iter(doc["methods"].values()))["ade"])
    sys.stderr.write(f"{doc['n_cuts']} cuts on {doc['n_tracks']} tracks; ADE (m) by horizon\n")
    sys.stderr.write("method        " + "".join(f"{h:>9}" for h in hs) + "   fit_s  pred_ms\n")
    for name, m in doc["methods"].items():
        row = "".join(f"{m['ade'].get(h, float('nan')):9.1f}" for h in hs)
        sys.stderr.write(f"{name:<14}{row}{m['fit_s']:8.2f}{m['predict_ms']:9.2f}\n")
    rows = [(name, m["inside95"], m.get("calibrated", {}).get("inside"))
            for name, m in doc["methods"].items() if "inside95" in m]
    if rows:
        sys.stderr.write("fraction inside the 95% ellipse (calibrated on --calibration)\n")
        for name, raw, cal in rows:
            r = "".join(f"{raw.get(h, float('nan')):9.2f}" for h in hs)
            c = "" if cal is None else "   calibrated" + "".join(
                f"{cal.get(h, float('nan')):6.2f}" for h in hs)
            sys.stderr.write(f"{name:<14}{r}{c}\n")


def _clusters(args: argparse.Namespace) -> int:
    from ground.motion.clusters import plot_counts, run_clusters
    from kestrel.tracks.track_csv import read_labels, read_tracks

    _require_dpgp()
    tracks = read_tracks(args.tracks)
    labels = read_labels(args.labels) if args.labels else None
    from ground.motion.dpgp import DPGP

    opts = _dpgp_options(args.sweeps, args.track_effect, args.dpgp)
    if args.refit_every is not None:
        if args.refit_every < 0:
            raise InputError("--refit-every must be >= 0")
        opts["sampler.refit_every"] = args.refit_every
    doc = run_clusters(tracks, labels, seed=args.seed, quiet=args.quiet,
                       model_factory=lambda s: DPGP.from_preset(DPGP_PRESET, opts,
                                                                random_state=s))
    doc["tracks_file"] = args.tracks
    doc["dpgp_preset"], doc["dpgp_options"] = DPGP_PRESET, dict(opts)
    _write_json(args.json, doc)
    if args.plots:
        plot_counts(doc, args.plots)
    if not args.quiet:
        msg = f"{len(tracks)} tracks → {doc['final_n_patterns']} patterns"
        if "co_clustering" in doc:
            c = doc["co_clustering"]
            msg += (f"; same-pattern split {c['same_pattern_split']:.3f}, different-patterns "
                    f"merged {c['different_patterns_merged']:.3f} (thesis 0.26 / 0.16)")
        sys.stderr.write(msg + "\n")
    return 0


def _tracks_from_ais(args: argparse.Namespace) -> int:
    from ground.data.ais import TripParams, ais_trips, read_traj
    from kestrel.geo import GeoOrigin
    from kestrel.tracks.track_csv import write_tracks

    params = TripParams(
        max_speed_mps=args.max_speed_mps, downsample_s=args.downsample_s,
        max_gap_s=60.0 * args.max_gap_minutes, stop_speed_mps=args.stop_speed_mps,
        stop_s=60.0 * args.stop_minutes, reversal_deg=args.reversal_deg,
        min_points=args.min_points, min_duration_s=60.0 * args.min_minutes)
    frame = None
    if args.origin:
        try:
            lon0, lat0 = (float(x) for x in args.origin.split(","))
        except ValueError:
            raise InputError(f"--origin must be LON,LAT, got {args.origin!r}") from None
        frame = GeoOrigin(lat_deg=lat0, lon_deg=lon0, alt_m=0.0)
    days = {d.strip() for d in args.days.split(",") if d.strip()} if args.days else None
    vessels = read_traj(args.traj)
    trips, extras, frame = ais_trips(vessels, params, frame=frame, days=days)
    if not trips:
        raise InputError(f"{args.traj}: no trips left after cleaning and splitting")
    write_tracks(args.out, trips, extras, extra_columns=["vessel_id", "day", "lon0", "lat0"])
    if not args.quiet:
        sys.stderr.write(f"{len(vessels)} vessels → {len(trips)} trips, "
                         f"{sum(len(t) for t in trips)} fixes; origin lon0={frame.lon_deg:.6f} "
                         f"lat0={frame.lat_deg:.6f} → {args.out}\n")
    return 0
