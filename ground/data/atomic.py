"""Atomic file writes: temp file in the same directory, fsync, ``os.replace``."""

from __future__ import annotations

import gzip
import os
import tempfile
from pathlib import Path


def write_atomic(path: str | os.PathLike[str], data: bytes | str, gzip_by_suffix: bool = True
                 ) -> None:
    """Write ``data`` to ``path`` so readers see either the old or the new file, never a
    partial one. Text is UTF-8 encoded; with ``gzip_by_suffix`` a ``.gz`` path is gzipped
    (``mtime=0`` so equal content gives equal bytes)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    raw = data.encode("utf-8") if isinstance(data, str) else data
    if gzip_by_suffix and p.suffix == ".gz":
        raw = gzip.compress(raw, mtime=0)
    fd, tmp = tempfile.mkstemp(dir=p.parent, prefix=f".{p.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(raw)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, p)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
