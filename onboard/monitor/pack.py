"""What the monitor keeps per pack, and its settings and hooks.

* :class:`PackRuntime` -- one pack's segmenter, tracker and counters (bounded memory: one
  rest buffer and scalars), and the fields and full state the journal stores;
* :class:`AlertEvent` -- a replacement alert as sent;
* :class:`MonitorSettings`, :class:`MonitorHooks` -- what a
  :class:`~onboard.monitor.monitor.Monitor` decides and its pluggable parts.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from onboard.monitor.outputs import HealthReport
from onboard.monitor.segmenter import RestSegmenter, SegmenterConfig


class LifeTracker(Protocol):
    """What the monitor needs from ``onboard.health.life.RemainingLifeTracker``."""

    def update(self, t: np.ndarray, v: np.ndarray, e: np.ndarray, cycle: int) -> Any: ...

    def to_state(self) -> dict[str, Any]: ...


@dataclass(frozen=True)
class AlertEvent:
    """A replacement alert as sent on the bus."""

    pack_id: int
    cycle: int
    prob: float
    threshold_w: float
    resent: bool = False  # re-sent on restart: the previous run may have sent it already

    def line(self) -> str:
        tail = " (after restart, may be a repeat)" if self.resent else ""
        return (f"ALERT pack {self.pack_id} cycle {self.cycle}: "
                f"P(remaining < {self.threshold_w:g}) = {self.prob:.3f} -> replace{tail}")


@dataclass
class PackRuntime:
    """Everything the monitor keeps about one pack (bounded: one rest buffer + scalars)."""

    pack_id: int
    segmenter: RestSegmenter
    tracker: LifeTracker | None = None
    last_cycle: int = -1
    cycles_processed: int = 0
    cycles_this_run: int = 0
    cycles_missed: int = 0  # cycle numbers never seen on the bus (e.g. while the monitor was down)
    last_seen_cycle: int = -1  # last rest seen, accepted or rejected
    repeated: int = 0
    rejected: Counter[str] = field(default_factory=Counter)
    spikes_removed: int = 0
    last_health: HealthReport | None = None
    alert_status: str = "none"  # none | pending | sent
    alert_cycle: int | None = None
    alert_prob: float | None = None
    dead: bool = False
    dead_this_run: bool = False
    small: bool = False  # the tracker's state is small: journal full records only
    # simulated clock from PhaseTime increments
    clock_key: tuple[int, int] | None = None
    clock_last: float = 0.0
    elapsed_s: float = 0.0

    def fields(self, settings: dict[str, Any]) -> dict[str, Any]:
        """The pack's state without the tracker (what a cycle record holds)."""
        return {
            **settings,
            "pack_id": self.pack_id % 256,
            "shelf": self.pack_id // 256,
            "last_cycle": self.last_cycle,
            "last_seen_cycle": self.last_seen_cycle,
            "cycles_processed": self.cycles_processed,
            "cycles_missed": self.cycles_missed,
            "last_health": None if self.last_health is None else self.last_health.as_dict(),
            "alert": {"status": self.alert_status, "cycle": self.alert_cycle,
                      "prob": self.alert_prob},
            "dead": self.dead,
        }

    def state(self, settings: dict[str, Any]) -> dict[str, Any]:
        """The pack's full state (a full record)."""
        assert self.tracker is not None
        return {**self.fields(settings), "tracker": self.tracker.to_state()}


@dataclass(frozen=True)
class MonitorSettings:
    """What a :class:`Monitor` decides and how it persists.

    threshold_w, alert_probability:
        Alert when ``P(remaining < threshold_w) >= alert_probability`` (thesis §4.2.2).
    model_id:
        Identity of the model (e.g. the model file's sha256), stored in the state so that a
        state directory is never resumed with another model.
    segmenter:
        Validation limits for the cooling rests (``None``: :class:`SegmenterConfig` defaults).
    heartbeat:
        Send MonitorHeartbeat about once per simulated second of traffic: when a sample
        moves the simulated clock past the next whole second. Where samples are sparser
        than 1 Hz (the stand samples every 20-60 s) that is one heartbeat per sample -- the
        monitor never bursts several heartbeats for one sample.
    durability:
        ``"power"`` (fdatasync at every commit) or ``"process"`` (write only), see
        :mod:`onboard.monitor.journal`.
    """

    threshold_w: float = 50.0
    alert_probability: float = 0.5
    model_id: str = ""
    segmenter: SegmenterConfig | None = None
    heartbeat: bool = True
    durability: str = "power"


@dataclass(frozen=True)
class MonitorHooks:
    """The pluggable parts of a :class:`Monitor`.

    tracker_factory, tracker_loader:
        Build a fresh tracker / restore one from its state; default
        ``RemainingLifeTracker(model, ...)`` and ``RemainingLifeTracker.from_state``.
    on_alert, on_health:
        Callbacks for each alert sent / each completed cycle's report.
    """

    tracker_factory: Callable[[], LifeTracker] | None = None
    tracker_loader: Callable[[dict[str, Any]], LifeTracker] | None = None
    on_alert: Callable[[AlertEvent], None] | None = None
    on_health: Callable[[HealthReport], None] | None = None
