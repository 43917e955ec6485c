"""``ground``: the ground station (motion models, missions, vehicle status)."""

from __future__ import annotations

import sys
from collections.abc import Sequence

from kestrel.cli import build_dispatcher, run_main

MODULES = ("ground.motion.cli", "ground.missions.cli", "ground.link.cli")


def build_parser():
    return build_dispatcher("ground", __doc__.split(": ", 1)[1].strip(), MODULES)


def main(argv: Sequence[str] | None = None) -> int:
    return run_main(build_parser, argv)


if __name__ == "__main__":
    sys.exit(main())
