"""The options every sweep command shares: ``--jobs J`` and ``--ray auto|local|ADDRESS``.

Without ``--ray`` a sweep runs on the local backend (``--jobs`` processes, default 1), unless
``RAY_ADDRESS`` is set in the environment: then on the Ray cluster it names, as Ray's own
tools do. ``--ray`` with no Ray installed fails with one line naming the ``fleet`` extra.
"""

from __future__ import annotations

import argparse
import os

from kestrel.executor.base import Executor
from kestrel.executor.registry import make_executor
from kestrel.loopback import add_allow_argument

RAY_ADDRESS_ENV = "RAY_ADDRESS"


def add_executor_options(parser: argparse.ArgumentParser, *, allow_flag: bool = True,
                         what: str = "tasks") -> None:
    """Add ``--jobs`` and ``--ray`` (and ``--allow-non-loopback`` unless ``allow_flag`` is
    False because the parser has it already); ``what`` names the tasks in the help."""
    g = parser.add_argument_group("where the sweep runs")
    g.add_argument("--jobs", type=int, default=None, metavar="J",
                   help=f"{what} run at once: local processes (default 1, in this process); "
                        "with --ray, the CPUs of a local cluster or the tasks in flight")
    g.add_argument("--ray", default=None, metavar="auto|local|ADDRESS",
                   help=f"run the {what} on Ray: 'auto' (RAY_ADDRESS or the cluster `ray "
                        "start` started here, else a local one), 'local' (a private cluster "
                        "on 127.0.0.1) or a cluster address HOST:PORT / ray://HOST:10001 "
                        f"(default: ${RAY_ADDRESS_ENV} if set, else no Ray)")
    if allow_flag:
        add_allow_argument(g)


def executor_from_args(args: argparse.Namespace) -> Executor:
    """The executor ``--jobs`` / ``--ray`` / ``RAY_ADDRESS`` ask for (use it as a context
    manager: it shuts down a Ray cluster it started)."""
    ray = args.ray if args.ray is not None else (os.environ.get(RAY_ADDRESS_ENV) or None)
    return make_executor(jobs=args.jobs, ray=ray,
                         allow_non_loopback=bool(getattr(args, "allow_non_loopback", False)))
