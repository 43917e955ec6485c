"""Per-pack monitor state that survives a kill: one JSON file per pack, written atomically.

File ``<dir>/pack_<id>.json`` (self-describing, versioned)::

    {"format": "kestrel.monitor.pack_state", "version": 1, "pack_id": 3,
     "model_id": "<sha256 of the model file or ''>", "threshold_w": 50, "alert_probability": 0.5,
     "last_cycle": 412, "cycles_processed": 380, "cycles_rejected": {"gap": 2},
     "tracker": {...RemainingLifeTracker.to_state()...},
     "last_health": {"cycle": 412, "behaviour_id": 7, "median": 41, "p10": 12,
                     "prob_below_w": 0.62},
     "alert": {"status": "sent", "cycle": 412, "prob": 0.62}, "dead": false}

Crash-consistency protocol (the monitor follows it, :class:`StateStore` only writes):

1. when a cycle completes, the model update runs in memory;
2. the new state -- with ``last_cycle`` advanced and, if this cycle triggers the replacement
   alert, ``alert.status = "pending"`` -- is written atomically (temp file in the same
   directory, fsync, ``os.replace``, fsync of the directory);
3. only then are the cycle's PackHealth/PackLife frames sent; a pending alert is sent next
   and recorded as ``"sent"`` with a second atomic write.

Killed before 2: nothing was persisted and nothing sent; the replayed/re-streamed cycle is
processed again on restart with the same result. Killed after 2: on restart every cycle
``<= last_cycle`` is ignored, the last health pair is re-broadcast and a pending alert is
sent. The alert is therefore never dropped; it can be repeated only if the process dies in
the few milliseconds between handing the alert frame to the bus and the second write
completing (one fsync). Such a re-send is marked "(after restart, may be a repeat)" on the
console and carries the same ``(PackId, Cycle)`` on the bus, so a receiver can tell;
exactly-once delivery across a crash is impossible without the receiver's help. (A pending
alert found at restart is marked the same way even if the kill came before it was sent.)
The restarted monitor also re-broadcasts each pack's last PackHealth/PackLife
(at-least-once: the kill may have come before they were sent).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from kestrel.atomic import write_json_atomic
from kestrel.cli import InputError

FORMAT = "kestrel.monitor.pack_state"
VERSION = 1


def atomic_write_json(path: Path, obj: Any) -> None:
    """Write ``obj`` as JSON to ``path`` so that a reader sees the old or the new file only
    (the directory entry is fsync'ed too: the rename must survive a power cut)."""
    write_json_atomic(path, obj, sync_dir=True, sort_keys=True, allow_nan=False)


class StateStore:
    """A directory of per-pack state files."""

    def __init__(self, directory: str | Path) -> None:
        self.dir = Path(directory)
        if self.dir.exists() and not self.dir.is_dir():
            raise InputError(f"{self.dir}: --state must be a directory")
        self.dir.mkdir(parents=True, exist_ok=True)

    def path(self, pack_id: int) -> Path:
        return self.dir / f"pack_{pack_id}.json"

    def save(self, pack_id: int, state: dict[str, Any]) -> None:
        atomic_write_json(self.path(pack_id), {"format": FORMAT, "version": VERSION, **state})

    def load_all(self) -> dict[int, dict[str, Any]]:
        """Every pack's state, validated; raises InputError naming a bad file."""
        out: dict[int, dict[str, Any]] = {}
        for p in sorted(self.dir.glob("pack_*.json")):
            try:
                obj = json.loads(p.read_text())
            except (OSError, ValueError) as exc:
                raise InputError(f"{p}: unreadable monitor state: {exc}") from None
            if not isinstance(obj, dict) or obj.get("format") != FORMAT:
                raise InputError(f"{p}: not a kestrel monitor state file")
            if obj.get("version") != VERSION:
                raise InputError(f"{p}: monitor state version {obj.get('version')!r} "
                                 f"not supported (expected {VERSION})")
            for key in ("pack_id", "last_cycle", "tracker", "alert"):
                if key not in obj:
                    raise InputError(f"{p}: monitor state lacks {key!r}")
            pid = obj["pack_id"]
            if not isinstance(pid, int) or not 0 <= pid <= 255 or p.name != f"pack_{pid}.json":
                raise InputError(f"{p}: bad pack_id {pid!r}")
            out[pid] = obj
        return out
