"""An append-only journal of per-pack monitor state, with group commit and snapshots.

Layout of a state directory::

    snapshot.json        every pack's state at generation g (written atomically, versioned)
    journal-<g>.log      records appended since that snapshot

A record is ``<u32 length><u32 crc32><payload>`` (little endian), the payload the UTF-8 JSON
``{"pack_id": p, "state": {...}}`` -- the pack's whole state, so replaying a record twice gives
the same result (idempotent) and the last record of a pack wins. Long lists of floats (the
tracker's joint distribution) are stored packed, ``{"$f64": shape, "z": base64(zlib(float64
little-endian bytes))}``: exact to the bit, and about 50 times faster to write than their
decimal text (:func:`pack_floats`; a list that mixes ints and floats comes back as floats).

Writing: :meth:`Journal.stage` buffers a record, :meth:`Journal.commit` writes every staged
record with one ``write`` and (``durability="power"``) one ``fdatasync`` -- group commit: the
cycles completed in one receive batch cost one flush. With ``durability="process"`` the
commit only writes: the bytes are in the kernel's page cache, which survives a kill of the
process but not a power cut (docs/results/reliability.md says what each costs).

Recovery (:meth:`Journal.open`) reads the snapshot, then the records of its generation in
order, and stops at the first torn record (short header, short payload, CRC mismatch): a
record is either wholly there or ignored, and the torn tail is cut off before the next append.

Snapshots bound the journal: when it grows past ``max(min_journal_bytes, 2 x snapshot
size)`` the current state of every pack is written as snapshot ``g + 1``, a fresh
``journal-<g+1>.log`` is created and the old journal removed. The snapshot costs O(packs) but
comes once per O(packs) records, so the amortised cost per cycle does not grow with the
number of packs. A kill at any point of the switch leaves either snapshot g with its journal
or snapshot g + 1 (whose own journal may be missing: it is then empty).
"""

from __future__ import annotations

import base64
import json
import logging
import os
import struct
import zlib
from pathlib import Path
from typing import Any

import numpy as np

from kestrel.atomic import write_json_atomic
from kestrel.cli import InputError

log = logging.getLogger(__name__)

SNAPSHOT = "snapshot.json"
SNAPSHOT_FORMAT = "kestrel.monitor.snapshot"
SNAPSHOT_VERSION = 1
_HEADER = struct.Struct("<II")
DURABILITY = ("power", "process")


_PACK_MIN = 32  # lists shorter than this stay JSON text (kestrel's choice)


def pack_floats(obj: Any) -> Any:
    """``obj`` with every list of >= 32 floats (or a list of equal-length such rows) packed
    as ``{"$f64": shape, "z": ...}``; everything else unchanged."""
    if isinstance(obj, dict):
        return {k: pack_floats(v) for k, v in obj.items()}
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
        return [pack_floats(v) for v in obj]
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
        return [unpack_floats(v) for v in obj]
    return obj


def encode_record(pack_id: int, state: dict[str, Any]) -> bytes:
    """One journal record: length, CRC-32 of the payload, the JSON payload."""
    payload = json.dumps({"pack_id": pack_id, "state": pack_floats(state)}, sort_keys=True,
                         allow_nan=False, separators=(",", ":")).encode()
    return _HEADER.pack(len(payload), zlib.crc32(payload)) + payload


def decode_records(buf: bytes) -> tuple[list[tuple[int, dict[str, Any]]], int]:
    """The whole records at the start of ``buf`` and the byte offset where they end (the
    first torn or corrupt record and everything after it are not returned)."""
    out: list[tuple[int, dict[str, Any]]] = []
    off = 0
    while off + _HEADER.size <= len(buf):
        n, crc = _HEADER.unpack_from(buf, off)
        end = off + _HEADER.size + n
        if end > len(buf):
            break
        payload = buf[off + _HEADER.size:end]
        if zlib.crc32(payload) != crc:
            break
        try:
            obj = json.loads(payload)
            rec = (obj["pack_id"], unpack_floats(obj["state"]))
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
    min_journal_bytes:
        The journal is never compacted below this size.
    """

    def __init__(self, directory: str | Path, durability: str = "power",
                 min_journal_bytes: int = 1 << 20) -> None:
        if durability not in DURABILITY:
            raise InputError(f"durability must be one of {DURABILITY}, got {durability!r}")
        self.dir = Path(directory)
        if self.dir.exists() and not self.dir.is_dir():
            raise InputError(f"{self.dir}: --state must be a directory")
        self.dir.mkdir(parents=True, exist_ok=True)
        self.durability = durability
        self.min_journal_bytes = int(min_journal_bytes)
        self.states: dict[int, dict[str, Any]] = {}
        self.generation = 0
        self.snapshot_bytes = 0
        self.snapshots = 0
        self.torn_bytes = 0
        self._staged: list[bytes] = []
        self._fd: int | None = None
        self._size = 0

    # ------------------------------------------------------------------ recovery
    def journal_path(self, generation: int | None = None) -> Path:
        g = self.generation if generation is None else generation
        return self.dir / f"journal-{g}.log"

    def open(self, writable: bool = True) -> dict[int, dict[str, Any]]:
        """Recover every pack's last durable state (raw, not yet validated) and (``writable``)
        cut a torn tail and open the journal for appending; returns ``{pack_id: state}``."""
        snap = self.dir / SNAPSHOT
        if snap.exists():
            self._read_snapshot(snap)
        jp = self.journal_path()
        if jp.exists():
            buf = jp.read_bytes()
            records, good = decode_records(buf)
            for pid, st in records:
                self.states[pid] = st
            self.torn_bytes = len(buf) - good
            if self.torn_bytes and writable:
                log.warning("%s: ignored a torn record at byte %d (%d bytes)", jp, good,
                            self.torn_bytes)
                os.truncate(jp, good)
        if not writable:
            return dict(self.states)
        for old in self.dir.glob("journal-*.log"):
            if old != jp:
                old.unlink()
        self._fd = os.open(jp, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        self._size = os.fstat(self._fd).st_size
        return dict(self.states)

    def _read_snapshot(self, snap: Path) -> None:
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
            self.states = {int(k): unpack_floats(v) for k, v in packs.items()}
        except (ValueError, TypeError, KeyError, zlib.error) as exc:
            raise InputError(f"{snap}: bad pack entry: {exc}") from None
        self.generation = gen
        self.snapshot_bytes = snap.stat().st_size

    # ------------------------------------------------------------------ writing
    def stage(self, pack_id: int, state: dict[str, Any]) -> None:
        """Buffer ``state`` as the pack's new state; durable at the next :meth:`commit`."""
        self.states[pack_id] = state
        self._staged.append(encode_record(pack_id, state))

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
        if self._staged:
            data = b"".join(self._staged)
            self._staged.clear()
            os.write(self._fd, data)
            self._size += len(data)
            if sync and self.durability == "power":
                os.fdatasync(self._fd)
        if self._size > max(self.min_journal_bytes, 2 * self.snapshot_bytes):
            self.snapshot()

    def snapshot(self) -> None:
        """Write every pack's state as the next generation and start an empty journal."""
        assert self._fd is not None
        gen = self.generation + 1
        doc = {"format": SNAPSHOT_FORMAT, "version": SNAPSHOT_VERSION, "generation": gen,
               "packs": {str(k): pack_floats(v) for k, v in sorted(self.states.items())}}
        path = write_json_atomic(self.dir / SNAPSHOT, doc, sync_dir=True, sort_keys=True,
                                 allow_nan=False)
        self.snapshot_bytes = path.stat().st_size
        old = self.journal_path()
        os.close(self._fd)
        self.generation = gen
        self._fd = os.open(self.journal_path(), os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        self._size = 0
        _fsync_dir(self.dir)  # the new journal's name must survive a power cut too
        old.unlink(missing_ok=True)
        self.snapshots += 1

    def close(self) -> None:
        """Commit what is staged and close the journal file."""
        if self._fd is not None:
            self.commit()
            os.close(self._fd)
            self._fd = None


def _fsync_dir(directory: Path) -> None:
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
