"""Atomic writes for the trajectory files (see :mod:`onboard.atomic`)."""

from __future__ import annotations

import os

from onboard.atomic import write_atomic as _write_atomic


def write_atomic(path: str | os.PathLike[str], data: bytes | str, gzip_by_suffix: bool = True
                 ) -> None:
    """:func:`onboard.atomic.write_atomic`, gzipping ``.gz`` paths by default."""
    _write_atomic(path, data, gzip_by_suffix=gzip_by_suffix)
