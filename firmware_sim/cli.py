"""``firmware-sim``: the simulated hardware (charger test stand, targets, helicopter)."""

from __future__ import annotations

import sys
from collections.abc import Sequence

from kestrel.cli import build_dispatcher, run_main

MODULES = ("firmware_sim.charger.cli", "firmware_sim.world.cli", "firmware_sim.heli.cli")


def build_parser():
    return build_dispatcher("firmware-sim", __doc__.split(": ", 1)[1].strip(), MODULES)


def main(argv: Sequence[str] | None = None) -> int:
    return run_main(build_parser, argv)


if __name__ == "__main__":
    sys.exit(main())
