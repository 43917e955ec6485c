"""An append-only journal of per-pack monitor state: cycle records, rolling checkpoints.

Layout of a state directory::

    journal-<g>.log      segment g: checksummed records, in the order they were committed

A record is ``<u32 length><u32 crc32><payload>`` (little endian, length > 0), the payload
UTF-8 JSON of one of two kinds, each with the pack and a log sequence number ``lsn`` that
grows by one per record across segments:

* a *full* record ``{"pack_id": p, "lsn": n, "state": {...}}`` -- the pack's whole state,
  tracker included (the remaining-life tracker's joint distribution is most of it, ~60 KB);
* a *cycle* record ``{"pack_id": p, "lsn": n, "cycle": {...}, "input": {...}}`` -- what one
  cycle adds: the pack's small fields after the cycle (last cycle, counters, last health
  report, alert status) and, for a processed cycle, the tracker's input (the cycle's
  behaviour posterior, or the cooling rest itself for a tracker that takes only raw curves),
  a few hundred bytes to ~2 KB. Recovery replays the tracker from the pack's last full record
  through the cycle records after it (:func:`onboard.monitor.state.replay_records`).

Long lists of floats are stored packed, ``{"$f64": shape, "z": base64(zlib(float64
little-endian bytes))}``: exact to the bit (:func:`pack_floats`).

Writing: records are staged and :meth:`Journal.commit` writes every staged record with one
``write`` and (``durability="power"``) one ``fdatasync`` -- group commit: the cycles completed
in one receive batch cost one flush. With ``durability="process"`` the commit only writes:
the bytes are in the kernel's page cache, which survives a kill of the process but not a
power cut (docs/results/reliability.md).

Checkpoints without a stall: when segment g holds more than ``max(min_records,
records_per_pack x packs)`` records, segment g + 1 is started and the monitor writes one
pack's full record per commit into it (:meth:`Journal.capture_due`, a few more when a commit
carries many cycles) alongside the cycle records; once every pack has a full record in g + 1
and it is flushed, the older segments are removed. No commit ever writes more than a few
packs' state, so the per-cycle cost does not grow with the number of packs, and recovery
replays at most about ``2 x records_per_pack`` cycles per pack (both are kestrel's choices).

Recovery (:meth:`Journal.open`) reads the segments in order and stops at the first torn
record (short header, short payload, CRC mismatch, a gap in ``lsn``): a record is either
wholly there or ignored, and the torn tail (and any later segment) is cut off before the
next append. A directory of the earlier snapshot format (``snapshot.json`` + whole-state
records) is read as full records and replaced by the first completed checkpoint.
"""

from __future__ import annotations

import base64
import json
import logging
import os
import re
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from kestrel.cli import InputError

log = logging.getLogger(__name__)

SNAPSHOT = "snapshot.json"
SNAPSHOT_FORMAT = "kestrel.monitor.snapshot"
SNAPSHOT_VERSION = 1
_HEADER = struct.Struct("<II")
_SEGMENT = re.compile(r"journal-(\d+)\.log")
DURABILITY = ("power", "process")


_PACK_MIN = 32  # lists shorter than this stay JSON text (kestrel's choice)


def pack_floats(obj: Any) -> Any:
    """``obj`` with every list of >= 32 floats (or a list of equal-length such rows) packed
    as ``{"$f64": shape, "z": ...}``; numpy float arrays are packed too; everything else
    unchanged."""
    if isinstance(obj, dict):
        return {k: pack_floats(v) for k, v in obj.items()}
    if isinstance(obj, np.ndarray):
        obj = obj.tolist()
    if isinstance(obj, list):
        if len(obj) and (len(obj) >= _PACK_MIN or isinstance(obj[0], list)):
            try:
                a = np.asarray(obj)
            except ValueError:  # ragged
                a = None
            if a is not None and a.dtype == np.float64 and a.ndim <= 2 \
                    and a.size >= _PACK_MIN and np.all(np.isfinite(a)):
                raw = zlib.compress(a.astype("<f8").tobytes(), 1)
                return {"$f64": list(a.shape), "z": base64.b64encode(raw).decode()}
        return [pack_floats(v) if isinstance(v, dict | list | np.ndarray) else v for v in obj]
    return obj


def unpack_floats(obj: Any) -> Any:
    """The inverse of :func:`pack_floats` (nested lists of Python floats)."""
    if isinstance(obj, dict):
        if "$f64" in obj:
            shape = tuple(int(n) for n in obj["$f64"])
            raw = zlib.decompress(base64.b64decode(obj["z"]))
            return np.frombuffer(raw, "<f8").reshape(shape).tolist()
        return {k: unpack_floats(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [unpack_floats(v) if isinstance(v, dict | list) else v for v in obj]
    return obj


@dataclass(frozen=True)
class Record:
    """One recovered record: a pack's full ``state``, or a cycle's ``fields`` (and the
    tracker ``input`` of a processed cycle). ``where`` names it in error messages."""

    pack_id: int
    lsn: int | None
    where: str
    state: dict[str, Any] | None = None
    fields: dict[str, Any] | None = None
    input: dict[str, Any] | None = None

    @property
    def full(self) -> bool:
        return self.state is not None


def _frame(payload: dict[str, Any]) -> bytes:
    body = json.dumps(pack_floats(payload), sort_keys=True, allow_nan=False,
                      separators=(",", ":")).encode()
    return _HEADER.pack(len(body), zlib.crc32(body)) + body


def encode_record(pack_id: int, state: dict[str, Any], lsn: int | None = None) -> bytes:
    """One full record: length, CRC-32 of the payload, the JSON payload."""
    payload: dict[str, Any] = {"pack_id": pack_id, "state": state}
    if lsn is not None:
        payload["lsn"] = lsn
    return _frame(payload)


def encode_cycle_record(pack_id: int, fields: dict[str, Any],
                        tracker_input: dict[str, Any] | None, lsn: int) -> bytes:
    """One cycle record (see the module docstring)."""
    payload: dict[str, Any] = {"pack_id": pack_id, "lsn": lsn, "cycle": fields}
    if tracker_input is not None:
        payload["input"] = tracker_input
    return _frame(payload)


def _parse(obj: Any, where: str) -> Record:
    if not isinstance(obj, dict):
        raise TypeError("not an object")
    pid, lsn = obj["pack_id"], obj.get("lsn")
    if type(pid) is not int or not (lsn is None or type(lsn) is int):
        raise TypeError("pack_id and lsn must be integers")
    if "state" in obj:
        return Record(pid, lsn, where, state=unpack_floats(obj["state"]))
    inp = obj.get("input")
    return Record(pid, lsn, where, fields=obj["cycle"],
                  input=None if inp is None else unpack_floats(inp))


def decode_records(buf: bytes, name: str = "journal") -> tuple[list[Record], int]:
    """The whole records at the start of ``buf`` and the byte offset where they end (the
    first torn or corrupt record and everything after it are not returned)."""
    out: list[Record] = []
    off = 0
    while off + _HEADER.size <= len(buf):
        n, crc = _HEADER.unpack_from(buf, off)
        end = off + _HEADER.size + n
        if n == 0 or end > len(buf):
            break
        payload = buf[off + _HEADER.size:end]
        if zlib.crc32(payload) != crc:
            break
        try:
            rec = _parse(json.loads(payload), f"{name} record {len(out)}")
        except (ValueError, KeyError, TypeError, zlib.error):
            break
        out.append(rec)
        off = end
    return out, off


class Journal:
    """Durable per-pack state for one monitor (see the module docstring).

    Parameters
    ----------
    directory:
        The state directory (created if missing).
    durability:
        ``"power"`` (fdatasync at every commit) or ``"process"`` (write only).
    min_records, records_per_pack:
        A new segment (and checkpoint) starts when the current one holds more than
        ``max(min_records, records_per_pack x packs)`` records.
    """

    def __init__(self, directory: str | Path, durability: str = "power",
                 min_records: int = 1024, records_per_pack: int = 16) -> None:
        if durability not in DURABILITY:
            raise InputError(f"durability must be one of {DURABILITY}, got {durability!r}")
        self.dir = Path(directory)
        if self.dir.exists() and not self.dir.is_dir():
            raise InputError(f"{self.dir}: --state must be a directory")
        self.dir.mkdir(parents=True, exist_ok=True)
        self.durability = durability
        self.min_records = int(min_records)
        self.records_per_pack = int(records_per_pack)
        self.generation = 0
        self.checkpoints = 0
        self.torn_bytes = 0
        self.known: set[int] = set()  # packs with a full record in a live segment
        self._full_here: set[int] = set()  # ... in the current segment
        self._pending: list[int] | None = None  # packs still to checkpoint (rotation)
        self._staged: list[bytes] = []
        self._lsn = -1
        self._records_here = 0
        self._fd: int | None = None

    # ------------------------------------------------------------------ recovery
    def journal_path(self, generation: int | None = None) -> Path:
        g = self.generation if generation is None else generation
        return self.dir / f"journal-{g}.log"

    def _segments(self) -> list[int]:
        gens = []
        for p in self.dir.glob("journal-*.log"):
            m = _SEGMENT.fullmatch(p.name)
            if m:
                gens.append(int(m.group(1)))
        return sorted(gens)

    def open(self, writable: bool = True) -> list[Record]:
        """Recover every durable record in commit order and (``writable``) cut a torn tail
        and open the journal for appending."""
        records: list[Record] = []
        snap = self.dir / SNAPSHOT
        first = 0
        if snap.exists():
            records, first = self._read_snapshot(snap)
        gens = [g for g in self._segments() if g >= first]
        stale = [g for g in self._segments() if g < first]
        self.generation = gens[0] if gens else first
        stop_at: tuple[int, int] | None = None
        for g in gens:
            self.generation = g
            buf = self.journal_path(g).read_bytes()
            got, good = decode_records(buf, self.journal_path(g).name)
            for i, rec in enumerate(got):
                if rec.lsn is not None and self._lsn >= 0 and rec.lsn != self._lsn + 1:
                    good = _offset_of(buf, i)
                    got = got[:i]
                    break
                if rec.lsn is not None:
                    self._lsn = rec.lsn
            self._note(got)
            records.extend(got)
            if good < len(buf):
                stop_at = (g, good)
                self.torn_bytes = len(buf) - good
                break
        if not writable:
            return records
        self._cut(stop_at, gens, stale)
        self._fd = os.open(self.journal_path(), os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        if len({g for g in gens if g <= self.generation}) > 1:  # a checkpoint was running
            self._pending = sorted(self.known - self._full_here)
        return records

    def _note(self, got: list[Record]) -> None:
        """Track which packs have full records (``got`` is the latest segment so far)."""
        self._full_here = set()
        self._records_here = len(got)
        for r in got:
            if r.full:
                self.known.add(r.pack_id)
                self._full_here.add(r.pack_id)

    def _cut(self, stop_at: tuple[int, int] | None, gens: list[int], stale: list[int]) -> None:
        if stop_at is not None:
            g, good = stop_at
            log.warning("%s: ignored a torn record at byte %d (%d bytes)",
                        self.journal_path(g), good, self.torn_bytes)
            os.truncate(self.journal_path(g), good)
            for later in gens:
                if later > g:
                    self.journal_path(later).unlink()
        for old in stale:
            self.journal_path(old).unlink()

    def _read_snapshot(self, snap: Path) -> tuple[list[Record], int]:
        try:
            obj = json.loads(snap.read_text())
        except (OSError, ValueError) as exc:
            raise InputError(f"{snap}: unreadable monitor snapshot: {exc}") from None
        if not isinstance(obj, dict) or obj.get("format") != SNAPSHOT_FORMAT:
            raise InputError(f"{snap}: not a kestrel monitor snapshot")
        if obj.get("version") != SNAPSHOT_VERSION:
            raise InputError(f"{snap}: snapshot version {obj.get('version')!r} not supported "
                             f"(expected {SNAPSHOT_VERSION})")
        gen, packs = obj.get("generation"), obj.get("packs")
        if type(gen) is not int or gen < 0 or not isinstance(packs, dict):
            raise InputError(f"{snap}: snapshot needs an integer 'generation' and a 'packs' "
                             "object")
        try:
            recs = [Record(int(k), None, f"{snap.name} pack {k}", state=unpack_floats(v))
                    for k, v in packs.items()]
        except (ValueError, TypeError, KeyError, zlib.error) as exc:
            raise InputError(f"{snap}: bad pack entry: {exc}") from None
        self.known.update(r.pack_id for r in recs)
        return recs, gen

    # ------------------------------------------------------------------ writing
    def needs_full(self, pack_id: int) -> bool:
        """Whether the pack's next record must be a full one (no full record of it lives)."""
        return pack_id not in self.known

    def stage(self, pack_id: int, state: dict[str, Any]) -> int:
        """Buffer a full record of the pack's ``state``; durable at the next :meth:`commit`.
        Returns the record's size in bytes."""
        self._lsn += 1
        rec = encode_record(pack_id, state, self._lsn)
        self._staged.append(rec)
        self.known.add(pack_id)
        self._full_here.add(pack_id)
        if self._pending is not None and pack_id in self._pending:
            self._pending.remove(pack_id)
        return len(rec)

    def stage_cycle(self, pack_id: int, fields: dict[str, Any],
                    tracker_input: dict[str, Any] | None = None) -> int:
        """Buffer a cycle record (the pack must have a full record, :meth:`needs_full`)."""
        if pack_id not in self.known:
            raise RuntimeError(f"pack {pack_id}: a cycle record needs a full record first")
        self._lsn += 1
        rec = encode_cycle_record(pack_id, fields, tracker_input, self._lsn)
        self._staged.append(rec)
        return len(rec)

    def capture_due(self) -> list[int]:
        """Packs whose full record the running checkpoint wants in this commit: one, plus
        one per 8 records staged (so a checkpoint keeps pace with big receive batches)."""
        if not self._pending:
            return []
        n = 1 + len(self._staged) // 8
        return self._pending[:n]

    @property
    def pending(self) -> bool:
        """Whether records are staged and not yet written."""
        return bool(self._staged)

    def commit(self, sync: bool = True) -> None:
        """Write every staged record in one ``write``; then, with ``durability="power"``
        and ``sync``, one ``fdatasync``. ``sync=False`` leaves the records for the next
        synced commit to make power-safe (they already survive a process kill)."""
        if self._fd is None:
            raise RuntimeError("Journal.open() first")
        synced = not self._staged or (sync or self.durability == "process")
        if self._staged:
            data = b"".join(self._staged)
            n = len(self._staged)
            self._staged.clear()
            os.write(self._fd, data)
            self._records_here += n
            if sync and self.durability == "power":
                os.fdatasync(self._fd)
        if self._pending is not None:
            if not self._pending and synced:
                self._finish_checkpoint()
        elif synced and self._records_here > max(self.min_records,
                                                 self.records_per_pack * len(self.known)):
            self._roll()

    def _roll(self) -> None:
        """Start segment g + 1 and a checkpoint of every pack into it."""
        assert self._fd is not None
        os.close(self._fd)
        self.generation += 1
        self._fd = os.open(self.journal_path(), os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        if self.durability == "power":
            _fsync_dir(self.dir)  # the new segment's name must survive a power cut too
        self._records_here = 0
        self._full_here = set()
        self._pending = sorted(self.known)

    def _finish_checkpoint(self) -> None:
        """Every pack has a flushed full record in the current segment: drop older ones."""
        for g in self._segments():
            if g < self.generation:
                self.journal_path(g).unlink(missing_ok=True)
        (self.dir / SNAPSHOT).unlink(missing_ok=True)
        self.known = set(self._full_here)
        self._pending = None
        self.checkpoints += 1

    def close(self) -> None:
        """Commit what is staged and close the journal file."""
        if self._fd is not None:
            self.commit()
            os.close(self._fd)
            self._fd = None


def _offset_of(buf: bytes, index: int) -> int:
    """Byte offset of record ``index`` in ``buf`` (records before it are whole)."""
    off = 0
    for _ in range(index):
        n, _crc = _HEADER.unpack_from(buf, off)
        off += _HEADER.size + n
    return off


def _fsync_dir(directory: Path) -> None:
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
