"""Per-pack monitor state that survives a kill: a checksummed journal with snapshots.

Storage is :class:`onboard.monitor.journal.Journal` (``snapshot.json`` + ``journal-<g>.log``
in the ``--state`` directory). A pack's state (self-describing, versioned)::

    {"format": "kestrel.monitor.pack_state", "version": 1, "pack_id": 3,
     "model_id": "<sha256 of the model file or ''>", "threshold_w": 50, "alert_probability": 0.5,
     "last_cycle": 412, "cycles_processed": 380, "cycles_missed": 2,
     "tracker": {...RemainingLifeTracker.to_state()...},
     "last_health": {"pack_id": 3, "cycle": 412, "behaviour_id": 7, "median": 41, "p10": 12,
                     "prob_below_w": 0.62},
     "alert": {"status": "sent", "cycle": 412, "prob": 0.62}, "dead": false}

Crash-consistency protocol (the monitor follows it, :class:`StateStore` only writes):

1. when a cycle completes, the model update runs in memory;
2. the new state -- with ``last_cycle`` advanced and, if this cycle triggers the replacement
   alert, ``alert.status = "pending"`` -- is staged; the monitor commits every staged record
   of a receive batch with one write and one ``fdatasync`` (group commit);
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
from pathlib import Path
from typing import Any

from kestrel.cli import InputError
from onboard.monitor.journal import SNAPSHOT, Journal

FORMAT = "kestrel.monitor.pack_state"
VERSION = 1


_HEALTH_KEYS = ("pack_id", "cycle", "behaviour_id", "median", "p10", "prob_below_w")
_ALERT_STATUS = ("none", "pending", "sent")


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


def validate_pack_state(where: Any, obj: Any, pack_id: int | None = None) -> dict[str, Any]:
    """Check one pack's state (format, version, every field's type); return it, or raise
    :class:`InputError` naming ``where`` (a file, or a file and record)."""
    if not isinstance(obj, dict) or obj.get("format") != FORMAT:
        raise InputError(f"{where}: not a kestrel monitor state")
    if obj.get("version") != VERSION:
        raise InputError(f"{where}: monitor state version {obj.get('version')!r} "
                         f"not supported (expected {VERSION})")
    for key in ("pack_id", "last_cycle", "tracker", "alert"):
        if key not in obj:
            raise InputError(f"{where}: monitor state lacks {key!r}")
    pid = obj["pack_id"]
    if not _is_int(pid) or not 0 <= pid <= 255 or (pack_id is not None and pid != pack_id):
        raise InputError(f"{where}: bad pack_id {pid!r}")
    for key in ("last_cycle", "cycles_processed", "cycles_missed"):
        if key in obj and not _is_int(obj[key]):
            raise InputError(f"{where}: {key} = {obj[key]!r} is not an integer")
    if not isinstance(obj["tracker"], dict):
        raise InputError(f"{where}: 'tracker' must be an object")
    if "dead" in obj and not isinstance(obj["dead"], bool):
        raise InputError(f"{where}: 'dead' must be true or false")
    _check_health(where, obj.get("last_health"))
    _check_alert(where, obj["alert"])
    return obj


class StateStore:
    """The monitor's durable per-pack state: a :class:`Journal` plus validation.

    ``durability``: ``"power"`` (default; every commit is flushed to the device) or
    ``"process"`` (survives a kill of the monitor, not a power cut; see
    docs/results/reliability.md).
    """

    def __init__(self, directory: str | Path, durability: str = "power",
                 min_journal_bytes: int = 1 << 20) -> None:
        self.journal = Journal(directory, durability, min_journal_bytes)
        self.dir = self.journal.dir

    def where(self, pack_id: int) -> str:
        """How error messages name a pack's state."""
        return f"{self.dir}: pack {pack_id}"

    def stage(self, pack_id: int, state: dict[str, Any]) -> None:
        self.journal.stage(pack_id, {"format": FORMAT, "version": VERSION, **state})

    @property
    def pending(self) -> bool:
        return self.journal.pending

    def commit(self, sync: bool = True) -> None:
        self.journal.commit(sync)

    def save(self, pack_id: int, state: dict[str, Any]) -> None:
        """Stage and commit one pack's state (durable when this returns)."""
        self.stage(pack_id, state)
        self.commit()

    def close(self) -> None:
        self.journal.close()

    def load_all(self) -> dict[int, dict[str, Any]]:
        """Every pack's recovered state, validated; raises InputError naming a bad file."""
        legacy = self._legacy() if not (self.dir / SNAPSHOT).exists() else {}
        raw = self.journal.open()
        for pid, st in legacy.items():
            if pid not in raw:
                self.journal.stage(pid, st)
        out = {}
        for pid, st in {**legacy, **raw}.items():
            out[pid] = validate_pack_state(self.where(pid), st, pid)
        self.journal.commit()
        return out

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


def read_state(directory: str | Path) -> dict[int, dict[str, Any]]:
    """Every pack's durable state in a ``--state`` directory, validated, without changing
    anything on disk (what a restarted monitor would resume from)."""
    j = Journal(directory)
    raw = j.open(writable=False)
    legacy = StateStore(directory)._legacy() if not (j.dir / SNAPSHOT).exists() else {}
    return {pid: validate_pack_state(f"{j.dir}: pack {pid}", st, pid)
            for pid, st in {**legacy, **raw}.items()}
