"""``kestrel-lab``: experiments that run simulated hardware and the software under test together."""

from __future__ import annotations

import sys
from collections.abc import Sequence

from kestrel.cli import build_dispatcher, run_main

# Each module registers its sub-commands with ``register(subparsers)``.
MODULES: tuple[str, ...] = (
    "harness.missions.cli",
    "harness.experiments.ch5_cli",
    "harness.experiments.ch6_srm",
    "harness.experiments.mission_batch",
)


def build_parser():
    return build_dispatcher("kestrel-lab", __doc__.split(": ", 1)[1].strip(), MODULES)


def main(argv: Sequence[str] | None = None) -> int:
    return run_main(build_parser, argv)


if __name__ == "__main__":
    sys.exit(main())
