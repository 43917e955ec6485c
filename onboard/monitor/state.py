"""Per-pack monitor state that survives a kill: a checksummed journal of cycle records.

Storage is :class:`onboard.monitor.journal.Journal` (``journal-<g>.log`` segments in the
``--state`` directory). A pack's full state (self-describing, versioned)::

    {"format": "kestrel.monitor.pack_state", "version": 1, "pack_id": 3, "shelf": 0,
     "model_id": "<sha256 of the model file or ''>", "threshold_w": 50, "alert_probability": 0.5,
     "last_cycle": 412, "last_seen_cycle": 413, "cycles_processed": 380, "cycles_missed": 2,
     "tracker": {...RemainingLifeTracker.to_state()...},
     "last_health": {"pack_id": 3, "cycle": 412, "behaviour_id": 7, "median": 41, "p10": 12,
                     "prob_below_w": 0.62},
     "alert": {"status": "sent", "cycle": 412, "prob": 0.62}, "dead": false}

``pack_id`` is the frame's PackId (0..255) and ``shelf`` the DAQ node that sent it (0..15,
see ``kestrel.dbc``); the monitor's pack index is ``256 * shelf + pack_id``. A cycle record
holds the same fields without ``tracker`` (and without format and version), plus the
tracker's input; :func:`replay_records` rebuilds each pack from its last full record and the
cycle records after it. A pack whose full record is small (at most
:data:`SMALL_STATE_BYTES`, about two cycle records) journals full records only: whichever is
smaller is written.

Crash-consistency protocol (the monitor follows it, :class:`StateStore` only writes):

1. when a cycle completes, the model update runs in memory;
2. the cycle's record -- with ``last_cycle`` advanced and, if this cycle triggers the
   replacement alert, ``alert.status = "pending"`` -- is staged; the monitor commits every
   staged record of a receive batch with one write and one ``fdatasync`` (group commit);
3. only then are the batch's PackHealth/PackLife frames sent; a pending alert is sent next
   and recorded as ``"sent"`` by a record written without a flush of its own (the next
   commit makes it power-safe; it already survives a kill of the process).

Killed before 2 completes: nothing of the cycle is durable and nothing was sent; the
replayed/re-streamed cycle is processed again on restart with the same result. Killed after
2: on restart every cycle ``<= last_cycle`` is ignored, the last health pair is re-broadcast
and a pending alert is sent. The alert is therefore never dropped; it is repeated if the
process dies between handing the alert frame to the bus and the "sent" record reaching the
kernel (or, on power loss, the next flush). Such a re-send is marked "(after restart, may be a
repeat)" on the console and in the summary (``resent``) and carries the same
``(PackId, Cycle)`` on the bus, so a receiver can tell; exactly-once delivery across a crash is
impossible without the receiver's help. (A pending alert found at restart is marked the same
way even if the kill came before it was sent.)

State directories of the previous format (one ``pack_<id>.json`` per pack) are read once as
the starting state and then left alone.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from kestrel.cli import InputError
from onboard.monitor.journal import SNAPSHOT, Journal, Record

FORMAT = "kestrel.monitor.pack_state"
VERSION = 1
MAX_SHELVES = 16
SMALL_STATE_BYTES = 1024
"""A pack whose full record is at most this big journals full records only (kestrel's
choice: about two cycle records of the real tracker, whose behaviour posterior and fields take
~500 bytes)."""


_HEALTH_KEYS = ("pack_id", "cycle", "behaviour_id", "median", "p10", "prob_below_w")
_ALERT_STATUS = ("none", "pending", "sent")
_INT_FIELDS = ("last_cycle", "last_seen_cycle", "cycles_processed", "cycles_missed")


def pack_index(shelf: int, pack_id: int) -> int:
    """The monitor's key of a pack: ``256 * shelf + pack_id``."""
    return 256 * int(shelf) + int(pack_id)


def _no_constant(name: str) -> Any:
    raise ValueError(f"{name} is not a number JSON allows")


def _is_int(x: Any) -> bool:
    return type(x) is int


def _is_num(x: Any) -> bool:
    return type(x) in (int, float)


def _check_health(where: Any, lh: Any) -> None:
    if lh is None:
        return
    if not isinstance(lh, dict) or set(lh) != set(_HEALTH_KEYS):
        raise InputError(f"{where}: 'last_health' must be null or an object with exactly the "
                         f"keys {', '.join(_HEALTH_KEYS)}")
    for k in _HEALTH_KEYS:
        ok = _is_int(lh[k]) if k in ("pack_id", "cycle", "behaviour_id") else _is_num(lh[k])
        if not ok:
            raise InputError(f"{where}: last_health.{k} = {lh[k]!r} is not a number of the "
                             "right kind")


def _check_alert(where: Any, al: Any) -> None:
    if not isinstance(al, dict) or al.get("status") not in _ALERT_STATUS:
        raise InputError(f"{where}: 'alert' must be an object whose status is one of "
                         f"{', '.join(_ALERT_STATUS)}")
    cyc, prob = al.get("cycle"), al.get("prob")
    if not (cyc is None or _is_int(cyc)) or not (prob is None or _is_num(prob)):
        raise InputError(f"{where}: alert cycle/prob must be null or numbers")
    if al["status"] != "none" and (cyc is None or prob is None):
        raise InputError(f"{where}: a {al['status']} alert needs its cycle and prob")


def validate_fields(where: Any, obj: Any, pack_key: int | None = None) -> dict[str, Any]:
    """Check a pack's fields (everything but the tracker); return them, or raise
    :class:`InputError` naming ``where``."""
    if not isinstance(obj, dict):
        raise InputError(f"{where}: not a kestrel monitor state")
    for key in ("pack_id", "last_cycle", "alert"):
        if key not in obj:
            raise InputError(f"{where}: monitor state lacks {key!r}")
    pid, shelf = obj["pack_id"], obj.get("shelf", 0)
    if not _is_int(pid) or not 0 <= pid <= 255 or not _is_int(shelf) \
            or not 0 <= shelf < MAX_SHELVES \
            or (pack_key is not None and pack_index(shelf, pid) != pack_key):
        raise InputError(f"{where}: bad pack_id {pid!r} (shelf {shelf!r})")
    for key in _INT_FIELDS:
        if key in obj and not _is_int(obj[key]):
            raise InputError(f"{where}: {key} = {obj[key]!r} is not an integer")
    if "dead" in obj and not isinstance(obj["dead"], bool):
        raise InputError(f"{where}: 'dead' must be true or false")
    _check_health(where, obj.get("last_health"))
    _check_alert(where, obj["alert"])
    return obj


def validate_pack_state(where: Any, obj: Any, pack_key: int | None = None) -> dict[str, Any]:
    """Check one pack's full state (format, version, every field's type); return it, or
    raise :class:`InputError` naming ``where`` (a file, or a file and record)."""
    if not isinstance(obj, dict) or obj.get("format") != FORMAT:
        raise InputError(f"{where}: not a kestrel monitor state")
    if obj.get("version") != VERSION:
        raise InputError(f"{where}: monitor state version {obj.get('version')!r} "
                         f"not supported (expected {VERSION})")
    if "tracker" not in obj:
        raise InputError(f"{where}: monitor state lacks 'tracker'")
    if not isinstance(obj["tracker"], dict):
        raise InputError(f"{where}: 'tracker' must be an object")
    return validate_fields(where, obj, pack_key)


@dataclass(frozen=True)
class TrackerIO:
    """How to rebuild a pack's tracker for replay: ``new()`` or ``load(state)``."""

    new: Callable[[], Any]
    load: Callable[[dict[str, Any]], Any]


def tracker_input(tracker: Any, estimate: Any, t: np.ndarray, v: np.ndarray,
                  e: np.ndarray) -> dict[str, Any]:
    """What a cycle record stores to replay ``tracker``'s update: the behaviour posterior
    when the tracker can be fed one (``update_posterior``, thesis eqs. 4.7-4.8), otherwise
    the cooling rest itself."""
    post = getattr(estimate, "posterior", None)
    if hasattr(tracker, "update_posterior") and isinstance(post, np.ndarray):
        return {"posterior": [float(x) for x in post]}
    return {"rest": {"t": np.asarray(t, float), "v": np.asarray(v, float),
                     "e": np.asarray(e, float)}}


def apply_input(where: Any, tracker: Any, inp: Any, cycle: int) -> None:
    """Replay one journaled cycle on ``tracker``; :class:`InputError` if it does not fit."""
    try:
        if "posterior" in inp:
            tracker.update_posterior(np.asarray(inp["posterior"], float), cycle)
        else:
            r = inp["rest"]
            tracker.update(np.asarray(r["t"], float), np.asarray(r["v"], float),
                           np.asarray(r["e"], float), cycle)
    except InputError:
        raise
    except Exception as exc:  # noqa: BLE001 - any replay failure is a bad record
        raise InputError(f"{where}: cannot replay the journaled cycle: {exc}") from None


def replay_records(records: list[Record], directory: Path, trackers: TrackerIO | None
                   ) -> tuple[dict[int, dict[str, Any]], dict[int, Any]]:
    """Each pack's state after ``records`` (validated), and the trackers that cycle records
    were replayed on (their ``state["tracker"]`` is then out of date).

    A cycle record of a pack before its first full record belongs to a removed segment's
    state: the full record written by the checkpoint after it includes it, so it is skipped
    (a pack with such records and no full record at all is an error)."""
    states: dict[int, dict[str, Any]] = {}
    live: dict[int, Any] = {}
    orphans: dict[int, str] = {}
    for rec in records:
        pid = rec.pack_id
        where = f"{directory}: pack {pid} ({rec.where})"
        if rec.state is not None:
            states[pid] = validate_pack_state(where, rec.state, pid)
            live.pop(pid, None)
            orphans.pop(pid, None)
            continue
        base = states.get(pid)
        if base is None:  # its base went with a removed segment: a later full record has it
            orphans.setdefault(pid, where)
            continue
        fields = validate_fields(where, rec.fields, pid)
        if rec.input is not None and fields["last_cycle"] > base["last_cycle"]:
            tr = live.get(pid)
            if tr is None:
                if trackers is None:
                    raise InputError(f"{where}: replaying the journal needs the tracker "
                                     "(the model)")
                tr = trackers.load(base["tracker"])
                live[pid] = tr
            apply_input(where, tr, rec.input, fields["last_cycle"])
        states[pid] = {**base, **fields}
    if orphans:
        raise InputError(f"{next(iter(orphans.values()))}: a cycle record and no full record "
                         "of the pack")
    return states, live


class StateStore:
    """The monitor's durable per-pack state: a :class:`Journal` plus validation and replay.

    ``durability``: ``"power"`` (default; every commit is flushed to the device) or
    ``"process"`` (survives a kill of the monitor, not a power cut; see
    docs/results/reliability.md).
    """

    def __init__(self, directory: str | Path, durability: str = "power",
                 min_records: int = 1024) -> None:
        self.journal = Journal(directory, durability, min_records)
        self.dir = self.journal.dir

    def where(self, pack_id: int) -> str:
        """How error messages name a pack's state."""
        return f"{self.dir}: pack {pack_id}"

    def needs_full(self, pack_id: int) -> bool:
        return self.journal.needs_full(pack_id)

    def stage(self, pack_id: int, state: dict[str, Any]) -> int:
        """Stage the pack's full state; returns the record's size in bytes."""
        return self.journal.stage(pack_id, {"format": FORMAT, "version": VERSION, **state})

    def stage_cycle(self, pack_id: int, fields: dict[str, Any],
                    inp: dict[str, Any] | None = None) -> int:
        return self.journal.stage_cycle(pack_id, fields, inp)

    def capture_due(self) -> list[int]:
        return self.journal.capture_due()

    @property
    def pending(self) -> bool:
        return self.journal.pending

    def commit(self, sync: bool = True) -> None:
        self.journal.commit(sync)

    def close(self) -> None:
        self.journal.close()

    def load_all(self, trackers: TrackerIO | None
                 ) -> tuple[dict[int, dict[str, Any]], dict[int, Any]]:
        """Every pack's recovered state, validated (and the trackers replay produced);
        raises InputError naming a bad file."""
        legacy = self._legacy() if not (self.dir / SNAPSHOT).exists() else {}
        records = self.journal.open()
        states, live = replay_records(records, self.dir, trackers)
        for pid, st in legacy.items():
            if pid not in states:
                self.journal.stage(pid, st)
                states[pid] = st
        self.journal.commit()
        return states, live

    def _legacy(self) -> dict[int, dict[str, Any]]:
        out: dict[int, dict[str, Any]] = {}
        for p in sorted(self.dir.glob("pack_*.json")):
            try:
                obj = json.loads(p.read_text(), parse_constant=_no_constant)
            except (OSError, ValueError) as exc:
                raise InputError(f"{p}: unreadable monitor state: {exc}") from None
            obj = validate_pack_state(p, obj)
            if p.name != f"pack_{obj['pack_id']}.json":
                raise InputError(f"{p}: bad pack_id {obj['pack_id']!r}")
            out[obj["pack_id"]] = obj
        return out


def read_state(directory: str | Path, trackers: TrackerIO | None = None
               ) -> dict[int, dict[str, Any]]:
    """Every pack's durable full state in a ``--state`` directory, validated, without
    changing anything on disk (what a restarted monitor would resume from). Journaled
    cycles are replayed with ``trackers`` (needed unless every pack's last record is full)."""
    j = Journal(directory)
    states, live = replay_records(j.open(writable=False), j.dir, trackers)
    for pid, tr in live.items():
        states[pid] = {**states[pid], "tracker": tr.to_state()}
    legacy = StateStore(directory)._legacy() if not (j.dir / SNAPSHOT).exists() else {}
    return {**legacy, **states}
