"""The trajectory CSV: ``track_id,t_s,x_m,y_m`` (+ ignored extra columns).

Reading rules (the format is fed by external evaluations, so the reader is lenient where the
meaning is unambiguous and strict where it is not):

- columns may come in any order; extra columns are ignored by :func:`read_tracks` (and
  available per track through :func:`read_track_table`);
- the file may be gzip-compressed (detected by the magic bytes ``1f 8b``, not the suffix);
- rows of one track may be interleaved with other tracks and unsorted in time: each track is
  sorted by ``t_s`` (stable);
- rows with the *same* ``t_s`` in one track are merged into one fix at the mean position
  (a duplicated fix is common in logged data; two different positions at one instant carry no
  usable velocity, the mean is the least-squares position);
- timestamps need not be regular;
- blank lines are skipped;
- anything else malformed (missing column, non-numeric or non-finite value, empty track id,
  too few fields) raises :class:`kestrel.cli.InputError` ``"FILE:LINE: reason"``.

Tracks are returned in order of first appearance in the file.
"""

from __future__ import annotations

import csv
import gzip
import io
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from kestrel.atomic import write_atomic
from kestrel.cli import InputError
from kestrel.tracks.trajectory import Trajectory

REQUIRED = ("track_id", "t_s", "x_m", "y_m")
GZIP_MAGIC = b"\x1f\x8b"


def open_text(path: str | os.PathLike[str]) -> io.TextIOBase:
    """Open ``path`` for text reading, gunzipping when it starts with the gzip magic bytes."""
    p = Path(path)
    if p.is_dir():
        raise InputError(f"{p}: is a directory")
    with open(p, "rb") as fh:
        magic = fh.read(2)
    if magic == GZIP_MAGIC:
        return io.TextIOWrapper(gzip.open(p, "rb"), encoding="utf-8", newline="")
    return open(p, encoding="utf-8", newline="")  # noqa: SIM115


@dataclass
class TrackTable:
    """Tracks plus, per track, the first value of every extra column (e.g. vessel id, day)."""

    trajectories: list[Trajectory]
    extras: dict[str, dict[str, str]] = field(default_factory=dict)


def _float(value: str, name: str, where: str) -> float:
    try:
        v = float(value)
    except ValueError:
        raise InputError(f"{where}: {name} is not a number: {value!r}") from None
    if not math.isfinite(v):
        raise InputError(f"{where}: {name} is not finite: {value!r}")
    return v


def read_track_table(path: str | os.PathLike[str]) -> TrackTable:
    """Read a trajectory CSV (rules in the module docstring) with per-track extra columns."""
    name = str(path)
    rows: dict[str, list[tuple[float, float, float]]] = {}
    extras: dict[str, dict[str, str]] = {}
    try:
        fh = open_text(path)
        with fh:
            reader = csv.reader(fh)
            header: list[str] | None = None
            for row in reader:
                line = reader.line_num
                if not row or all(not c.strip() for c in row):
                    continue
                if header is None:
                    header = [c.strip() for c in row]
                    missing = [c for c in REQUIRED if c not in header]
                    if missing:
                        raise InputError(
                            f"{name}:{line}: header lacks column(s) {', '.join(missing)} "
                            f"(need {','.join(REQUIRED)})")
                    idx = [header.index(c) for c in REQUIRED]
                    extra_idx = [(i, c) for i, c in enumerate(header) if c not in REQUIRED]
                    need = max(idx) + 1
                    continue
                where = f"{name}:{line}"
                if len(row) < need:
                    raise InputError(f"{where}: expected {len(header)} fields, got {len(row)}")
                tid = row[idx[0]].strip()
                if not tid:
                    raise InputError(f"{where}: empty track_id")
                t = _float(row[idx[1]], "t_s", where)
                x = _float(row[idx[2]], "x_m", where)
                y = _float(row[idx[3]], "y_m", where)
                if tid not in rows:
                    rows[tid] = []
                    extras[tid] = {c: (row[i].strip() if i < len(row) else "")
                                   for i, c in extra_idx}
                rows[tid].append((t, x, y))
    except UnicodeDecodeError as exc:
        raise InputError(f"{name}: not a UTF-8 text CSV ({exc.reason})") from None
    except (OSError, EOFError, gzip.BadGzipFile) as exc:
        if isinstance(exc, FileNotFoundError | PermissionError | IsADirectoryError):
            raise
        raise InputError(f"{name}: cannot read: {exc}") from None
    except csv.Error as exc:
        raise InputError(f"{name}: malformed CSV: {exc}") from None
    if header is None:
        raise InputError(f"{name}: empty file (expected header {','.join(REQUIRED)})")
    if not rows:
        raise InputError(f"{name}: no data rows")
    trajs = [_build(tid, np.asarray(r, dtype=float)) for tid, r in rows.items()]
    return TrackTable(trajs, extras)


def _build(tid: str, arr: np.ndarray) -> Trajectory:
    """Sort by time and merge duplicated timestamps into their mean position."""
    order = np.argsort(arr[:, 0], kind="stable")
    arr = arr[order]
    t_unique, inverse, counts = np.unique(arr[:, 0], return_inverse=True, return_counts=True)
    if len(t_unique) == len(arr):
        return Trajectory(tid, arr[:, 0], arr[:, 1:3])
    xy = np.zeros((len(t_unique), 2))
    np.add.at(xy, inverse, arr[:, 1:3])
    return Trajectory(tid, t_unique, xy / counts[:, None])


def read_tracks(path: str | os.PathLike[str]) -> list[Trajectory]:
    """Read a trajectory CSV into a list of :class:`Trajectory` (see module docstring)."""
    return read_track_table(path).trajectories


def _atomic_write(path: str | os.PathLike[str], text: str) -> None:
    write_atomic(path, text, gzip_by_suffix=True)


def write_tracks(
    path: str | os.PathLike[str],
    trajectories: Iterable[Trajectory],
    extras: Mapping[str, Mapping[str, object]] | None = None,
    extra_columns: Sequence[str] | None = None,
) -> None:
    """Write trajectories as ``track_id,t_s,x_m,y_m[,extra...]`` (atomically; ``.gz`` → gzip).

    ``extras[track_id][column]`` is written on every row of that track (constant per track,
    e.g. vessel id, day, frame origin). Times and positions are written with enough digits to
    round-trip (``repr`` of the float).
    """
    trajs = list(trajectories)
    extras = extras or {}
    cols = list(extra_columns) if extra_columns is not None else sorted(
        {c for e in extras.values() for c in e})
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow([*REQUIRED, *cols])
    for tr in trajs:
        ex = extras.get(tr.track_id, {})
        tail = [ex.get(c, "") for c in cols]
        for t, (x, y) in zip(tr.t, tr.xy, strict=True):
            w.writerow([tr.track_id, repr(float(t)), repr(float(x)), repr(float(y)), *tail])
    _atomic_write(path, buf.getvalue())


def read_labels(path: str | os.PathLike[str]) -> dict[str, str]:
    """Read a ``track_id,pattern`` CSV (any column order, extra columns ignored)."""
    name = str(path)
    out: dict[str, str] = {}
    try:
        with open_text(path) as fh:
            reader = csv.reader(fh)
            header = None
            for row in reader:
                line = reader.line_num
                if not row or all(not c.strip() for c in row):
                    continue
                if header is None:
                    header = [c.strip() for c in row]
                    if "track_id" not in header or "pattern" not in header:
                        raise InputError(f"{name}:{line}: header must have track_id,pattern")
                    it, ip = header.index("track_id"), header.index("pattern")
                    continue
                if len(row) <= max(it, ip):
                    raise InputError(f"{name}:{line}: expected {len(header)} fields, "
                                     f"got {len(row)}")
                tid, pat = row[it].strip(), row[ip].strip()
                if not tid or not pat:
                    raise InputError(f"{name}:{line}: empty track_id or pattern")
                if tid in out and out[tid] != pat:
                    raise InputError(f"{name}:{line}: track {tid!r} labelled twice "
                                     f"({out[tid]!r} and {pat!r})")
                out[tid] = pat
    except UnicodeDecodeError as exc:
        raise InputError(f"{name}: not a UTF-8 text CSV ({exc.reason})") from None
    except csv.Error as exc:
        raise InputError(f"{name}: malformed CSV: {exc}") from None
    if header is None:
        raise InputError(f"{name}: empty file (expected header track_id,pattern)")
    return out


def write_labels(path: str | os.PathLike[str], labels: Mapping[str, str]) -> None:
    """Write a ``track_id,pattern`` CSV atomically."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["track_id", "pattern"])
    for tid, pat in labels.items():
        w.writerow([tid, pat])
    _atomic_write(path, buf.getvalue())
