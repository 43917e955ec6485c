"""Command-line options shared by the batch mission experiments (``kestrel-lab mission-rbms``
and ``mission-srm``): one parent parser, and the command line each records in its JSON."""

from __future__ import annotations

import argparse


def mission_batch_options() -> argparse.ArgumentParser:
    """Parent parser: ``--quick``, ``--seed``, ``--json`` and ``--action-width``."""
    p = argparse.ArgumentParser(add_help=False)
    p.add_argument("--quick", action="store_true", help="small sizes (minutes)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", required=True, help="results file")
    p.add_argument("--action-width", type=float, default=4.0,
                   help="cells per axis normalising MFMC's action term (default 4: the box)")
    return p


def recorded_command(name: str, args: argparse.Namespace, extra: list[str]) -> str:
    """The command line that reproduces a run: the shared options around ``extra``."""
    cmd = [f"kestrel-lab {name}"] + (["--quick"] if args.quick else [])
    cmd += [f"--seed {args.seed}", *extra]
    if args.action_width != 4.0:
        cmd.append(f"--action-width {args.action_width:g}")
    return " ".join(cmd)
