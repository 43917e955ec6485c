"""Readers for the battery test-stand files (thesis §4.1.1 data set; ``docs/formats.md``).

``cooling_cycles.csv``: ``pack_id,cycle,t_s,voltage_v,temp_c`` -- one row per sample of the
cooling rest that follows each charge (thesis §4.1.1). ``packs.csv``: ``pack_id,cycles_to_death``.

* gzip is detected by its magic bytes (``1f 8b``), not by the file name;
* columns may come in any order, extra columns are ignored;
* irregular sampling and differing sample counts per cycle are normal;
* rows of one (pack, cycle) need not be contiguous, but within a cycle ``t_s`` must be
  non-decreasing in file order (a decrease means a corrupt or mis-merged log);
* any malformed content raises :class:`kestrel.cli.InputError` whose message names the
  file and the (1-based, header = line 1) line, e.g.
  ``cooling_cycles.csv:17: voltage_v 'abc' is not a number``.
"""

from __future__ import annotations

import csv
import gzip
import io
import math
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from kestrel.cli import InputError

CYCLE_COLUMNS = ("pack_id", "cycle", "t_s", "voltage_v", "temp_c")
PACK_COLUMNS = ("pack_id", "cycles_to_death")


@dataclass(frozen=True)
class CoolingCycle:
    """One post-charge cooling trajectory (thesis §4.1.2: ``t_{0:N}, v_{0:N}, e_{0:N}``).

    ``t`` seconds since the start of the rest, ``v`` volts, ``e`` temperature (°C); all 1-D
    float arrays of the same length N+1, ``t`` non-decreasing.
    """

    pack_id: str
    cycle: int
    t: np.ndarray
    v: np.ndarray
    e: np.ndarray


def _open_text(path: str | os.PathLike[str]) -> io.TextIOBase:
    with open(path, "rb") as fh:
        magic = fh.read(2)
    if magic == b"\x1f\x8b":
        return io.TextIOWrapper(gzip.open(path, "rb"), encoding="utf-8", newline="")
    return open(path, encoding="utf-8", newline="")  # noqa: SIM115


def _read_columns(
    path: str | os.PathLike[str], wanted: Sequence[str]
) -> tuple[dict[str, list[str]], np.ndarray]:
    """Read the ``wanted`` columns of a CSV as lists of strings plus each row's line number."""
    name = os.path.basename(os.fspath(path))
    try:
        fh = _open_text(path)
    except OSError as exc:
        raise InputError(f"{name}: cannot open: {exc.strerror or exc}") from exc
    cols: dict[str, list[str]] = {w: [] for w in wanted}
    lines: list[int] = []
    try:
        with fh:
            reader = csv.reader(fh)
            try:
                header = next(reader)
            except StopIteration:
                raise InputError(f"{name}:1: empty file (expected header "
                                 f"{','.join(wanted)})") from None
            header = [h.strip().lstrip("\ufeff") for h in header]
            missing = [w for w in wanted if w not in header]
            if missing:
                raise InputError(f"{name}:1: missing column(s) {', '.join(missing)} "
                                 f"(header is {','.join(header)})")
            idx = [header.index(w) for w in wanted]
            width = max(idx) + 1
            lists = [cols[w] for w in wanted]
            pairs = list(zip(idx, lists, strict=True))
            for row in reader:
                if not row or (len(row) == 1 and not row[0].strip()):
                    continue  # blank line
                if len(row) < width:
                    raise InputError(f"{name}:{reader.line_num}: expected at least {width} "
                                     f"fields, found {len(row)}")
                for k, lst in pairs:
                    lst.append(row[k])
                lines.append(reader.line_num)
    except (UnicodeDecodeError, csv.Error, EOFError, OSError, gzip.BadGzipFile) as exc:
        raise InputError(f"{name}: unreadable CSV: {exc}") from exc
    if not lines:
        raise InputError(f"{name}: no data rows")
    return cols, np.asarray(lines, dtype=np.int64)


def _to_float(name: str, col: str, values: list[str], lines: np.ndarray) -> np.ndarray:
    try:
        arr = np.array(values, dtype=np.float64)
    except ValueError:
        arr = None
    if arr is not None:
        bad = ~np.isfinite(arr)
        if not bad.any():
            return arr
        k = int(np.argmax(bad))
        raise InputError(f"{name}:{lines[k]}: {col} {values[k]!r} is not a finite number")
    for k, s in enumerate(values):
        try:
            x = float(s)
        except ValueError:
            raise InputError(f"{name}:{lines[k]}: {col} {s!r} is not a number") from None
        if not math.isfinite(x):
            raise InputError(f"{name}:{lines[k]}: {col} {s!r} is not a finite number")
    raise AssertionError("unreachable")  # pragma: no cover


def _to_int(name: str, col: str, values: list[str], lines: np.ndarray) -> np.ndarray:
    arr = _to_float(name, col, values, lines)
    frac = arr != np.round(arr)
    if frac.any():
        k = int(np.argmax(frac))
        raise InputError(f"{name}:{lines[k]}: {col} {values[k]!r} is not an integer")
    return arr.astype(np.int64)


def load_packs(path: str | os.PathLike[str]) -> dict[str, int]:
    """Read ``packs.csv`` → ``{pack_id: cycles_to_death}`` (duplicates and negatives rejected)."""
    name = os.path.basename(os.fspath(path))
    cols, lines = _read_columns(path, PACK_COLUMNS)
    ids = [s.strip() for s in cols["pack_id"]]
    life = _to_int(name, "cycles_to_death", cols["cycles_to_death"], lines)
    out: dict[str, int] = {}
    for k, (pid, n) in enumerate(zip(ids, life, strict=True)):
        if not pid:
            raise InputError(f"{name}:{lines[k]}: empty pack_id")
        if pid in out:
            raise InputError(f"{name}:{lines[k]}: duplicate pack_id {pid!r}")
        if n < 0:
            raise InputError(f"{name}:{lines[k]}: cycles_to_death {int(n)} is negative")
        out[pid] = int(n)
    return out


def load_cycles(path: str | os.PathLike[str]) -> list[CoolingCycle]:
    """Read ``cooling_cycles.csv`` → cycles grouped by (pack, cycle), sorted by pack then cycle.

    Rows of a group keep their file order; ``t_s`` must not decrease within a group.
    Cost: one C-level CSV pass plus O(R log R) for the grouping sort (R rows).
    """
    name = os.path.basename(os.fspath(path))
    cols, lines = _read_columns(path, CYCLE_COLUMNS)
    ids = np.array([s.strip() for s in cols["pack_id"]])
    empty = ids == ""
    if empty.any():
        raise InputError(f"{name}:{lines[int(np.argmax(empty))]}: empty pack_id")
    cyc = _to_int(name, "cycle", cols["cycle"], lines)
    t = _to_float(name, "t_s", cols["t_s"], lines)
    v = _to_float(name, "voltage_v", cols["voltage_v"], lines)
    e = _to_float(name, "temp_c", cols["temp_c"], lines)
    if (cyc < 0).any():
        k = int(np.argmax(cyc < 0))
        raise InputError(f"{name}:{lines[k]}: cycle {int(cyc[k])} is negative")
    if (t < 0).any():
        k = int(np.argmax(t < 0))
        raise InputError(f"{name}:{lines[k]}: t_s {cols['t_s'][k]!r} is negative")
    upack, pinv = np.unique(ids, return_inverse=True)
    # stable sort by (pack, cycle) keeps file order inside a group
    order = np.lexsort((np.arange(len(cyc)), cyc, pinv))
    pinv, cyc, t, v, e, lines = (a[order] for a in (pinv, cyc, t, v, e, lines))
    key_change = np.flatnonzero((np.diff(pinv) != 0) | (np.diff(cyc) != 0)) + 1
    starts = np.concatenate([[0], key_change])
    ends = np.concatenate([key_change, [len(cyc)]])
    dt = np.diff(t)
    same = np.ones(len(dt), dtype=bool)
    same[key_change - 1] = False
    back = same & (dt < 0)
    if back.any():
        k = int(np.argmax(back)) + 1
        raise InputError(f"{name}:{lines[k]}: t_s {float(t[k])} decreases within pack "
                         f"{str(upack[pinv[k]])!r} cycle {int(cyc[k])} "
                         f"(previous {float(t[k - 1])})")
    out: list[CoolingCycle] = []
    for s, en in zip(starts, ends, strict=True):
        out.append(CoolingCycle(str(upack[pinv[s]]), int(cyc[s]), t[s:en].copy(),
                                v[s:en].copy(), e[s:en].copy()))
    return out


def remaining_lives(
    cycles: Iterable[CoolingCycle], packs: dict[str, int], *, cycles_name: str = "cooling_cycles",
) -> np.ndarray:
    """Remaining life ``cycles_to_death − cycle`` (l of eq. 4.9) of each cycle; a pack missing
    from ``packs`` is an InputError."""
    cycles = list(cycles)
    missing = sorted({c.pack_id for c in cycles} - set(packs))
    if missing:
        raise InputError(f"{cycles_name}: pack(s) {', '.join(missing[:5])} have no "
                         f"cycles_to_death in packs.csv")
    rem = np.array([packs[c.pack_id] - c.cycle for c in cycles], dtype=np.int64)
    if (rem < 0).any():
        c = cycles[int(np.argmax(rem < 0))]
        raise InputError(f"{cycles_name}: pack {c.pack_id!r} cycle {c.cycle} is after its "
                         f"cycles_to_death {packs[c.pack_id]}")
    return rem


def load_dataset(
    cycles_path: str | os.PathLike[str], packs_path: str | os.PathLike[str],
    *, min_samples: int = 5,
) -> tuple[list[CoolingCycle], dict[str, int], np.ndarray]:
    """Load both files → (cycles, packs, remaining lives). Cycles with fewer than
    ``min_samples`` samples cannot be fitted by the 4-parameter curves and are dropped."""
    cycles = load_cycles(cycles_path)
    packs = load_packs(packs_path)
    cycles = [c for c in cycles if len(c.t) >= min_samples]
    if not cycles:
        raise InputError(f"{os.path.basename(os.fspath(cycles_path))}: no cycle has at least "
                         f"{min_samples} samples")
    rem = remaining_lives(cycles, packs, cycles_name=os.path.basename(os.fspath(cycles_path)))
    return cycles, packs, rem
