"""Atomic file writes, the one way every kestrel process stores state that must survive.

A reader (or a process restarted after a kill) sees either the old file or the new one,
never a partial one: the data goes to a temporary file in the same directory, is flushed and
fsync'ed, then ``os.replace``-d over the target; with ``sync_dir`` the directory entry is
fsync'ed too, so the rename itself survives a power cut (the monitor's per-pack state uses it).
"""

from __future__ import annotations

import gzip
import io
import json
import os
import tempfile
from pathlib import Path
from typing import Any


def write_atomic(
    path: str | os.PathLike[str],
    data: bytes | str,
    *,
    gzip_by_suffix: bool = False,
    mode: int = 0o644,
    sync_dir: bool = False,
) -> Path:
    """Write ``data`` (text is UTF-8) to ``path`` atomically; returns the path.

    With ``gzip_by_suffix`` a path ending in ``.gz`` is gzipped (``mtime=0``: equal content
    gives equal bytes). ``mode`` is applied to the new file (``mkstemp`` would leave 0600).
    """
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    raw = data.encode("utf-8") if isinstance(data, str) else data
    if gzip_by_suffix and p.suffix == ".gz":
        raw = gzip.compress(raw, mtime=0)
    fd, tmp = tempfile.mkstemp(dir=p.parent, prefix=f".{p.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, mode)
        with os.fdopen(fd, "wb") as fh:
            fh.write(raw)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, p)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    if sync_dir:
        dfd = os.open(p.parent, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    return p


def write_json_atomic(
    path: str | os.PathLike[str], obj: Any, *, sync_dir: bool = False, **dumps_kwargs: Any
) -> Path:
    """``json.dumps(obj, **dumps_kwargs)`` written with :func:`write_atomic`."""
    return write_atomic(path, json.dumps(obj, **dumps_kwargs), sync_dir=sync_dir)


def write_npz_atomic(path: str | os.PathLike[str], arrays: dict[str, Any]) -> Path:
    """``numpy.savez_compressed`` of ``arrays`` written with :func:`write_atomic`."""
    import numpy as np

    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    return write_atomic(path, buf.getvalue())
