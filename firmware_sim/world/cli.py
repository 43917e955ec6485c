"""``firmware-sim tracks``: synthetic target trajectories of the simulated world.

``firmware-sim tracks --scenario corridor|blocks|city --n N --seed S --out CSV [--labels CSV]``
writes the trajectory CSV (``track_id,t_s,x_m,y_m``) and, optionally, the true
pattern labels (``track_id,pattern``). See :mod:`firmware_sim.world.scenarios`.
"""

from __future__ import annotations

import argparse
import sys

from kestrel.cli import InputError, common_options


def register(sub: argparse._SubParsersAction) -> None:
    """Add this package's sub-commands to ``sub``."""
    from firmware_sim.world.scenarios import SCENARIOS

    p = sub.add_parser("tracks", parents=[common_options()],
                       help="generate synthetic target trajectories with true pattern labels",
                       description=__doc__.split("\n\n")[1])
    p.add_argument("--scenario", required=True, choices=sorted(SCENARIOS))
    p.add_argument("--n", type=int, required=True, help="number of trajectories")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True, help="trajectory CSV to write (.gz → gzip)")
    p.add_argument("--labels", help="also write true labels here (track_id,pattern)")
    p.set_defaults(func=_tracks)


def _tracks(args: argparse.Namespace) -> int:
    from firmware_sim.world.scenarios import get_scenario
    from kestrel.tracks.track_csv import write_labels, write_tracks

    if args.n < 1:
        raise InputError(f"--n must be at least 1, got {args.n}")
    trajs, labels = get_scenario(args.scenario).generate(args.n, seed=args.seed)
    write_tracks(args.out, trajs)
    if args.labels:
        write_labels(args.labels, {t.track_id: lab for t, lab in zip(trajs, labels, strict=True)})
    if not args.quiet:
        n_pts = sum(len(t) for t in trajs)
        sys.stderr.write(f"{args.scenario}: {len(trajs)} tracks, {n_pts} points → {args.out}\n")
    return 0
