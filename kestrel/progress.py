"""Progress bars for long work: shown on a terminal, silent otherwise or with ``--quiet``."""

from __future__ import annotations

import sys
from collections.abc import Iterable, Iterator
from typing import TypeVar

from tqdm import tqdm

T = TypeVar("T")


def progress(
    items: Iterable[T],
    *,
    total: int | None = None,
    desc: str = "",
    quiet: bool = False,
    unit: str = "it",
) -> Iterator[T]:
    """Iterate ``items`` with a tqdm bar on stderr when stderr is a terminal and not quiet."""
    disable = quiet or not sys.stderr.isatty()
    yield from tqdm(items, total=total, desc=desc, disable=disable, unit=unit, leave=False,
                    file=sys.stderr, dynamic_ncols=True)
