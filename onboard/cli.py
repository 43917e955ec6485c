"""``onboard``: battery-health software next to the charger (train, evaluate, monitor)."""

from __future__ import annotations

import sys
from collections.abc import Sequence

from kestrel.cli import build_dispatcher, run_main

MODULES = ("onboard.health.cli", "onboard.monitor.cli")


def build_parser():
    return build_dispatcher("onboard", __doc__.split(": ", 1)[1].strip(), MODULES)


def main(argv: Sequence[str] | None = None) -> int:
    return run_main(build_parser, argv)


if __name__ == "__main__":
    sys.exit(main())
