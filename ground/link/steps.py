"""The vehicle's world steps as the ground station received them, and its STATUSTEXT events.

Each world step the vehicle sends SYSTEM_TIME (the step's simulated ``time_boot_ms``), then
ADSB_VEHICLE (+ CAMERA_TRACKING_GEO_STATUS) for each target in view
(:mod:`kestrel.mavlink.targets`). :class:`StepLog`
groups them into :class:`StepFrame` records; any other message closes the open frame. A
report whose SYSTEM_TIME was lost opens an *inferred* frame one step later (when the step
length is known). STATUSTEXT becomes a :class:`TextEvent`, parsed with
:func:`kestrel.mavlink.events.parse_status_text`.
"""

from __future__ import annotations

import logging
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ground.link.state import TargetReport, VehicleState
from kestrel.mavlink.dialect import as_text, mavlink
from kestrel.mavlink.events import parse_status_text
from kestrel.mavlink.targets import ALERT_SQUAWK, decode_velocity

log = logging.getLogger(__name__)
#: the messages of one world step; any other message closes the step's frame
STEP_MESSAGES = frozenset({"ADSB_VEHICLE", "CAMERA_TRACKING_GEO_STATUS", "SYSTEM_TIME"})
_VALID_VELOCITY = mavlink.ADSB_FLAGS_VALID_VELOCITY | mavlink.ADSB_FLAGS_VALID_HEADING


@dataclass
class StepFrame:
    """One world step as the vehicle reported it: SYSTEM_TIME then the targets in view.

    t_ms : the step's simulated time; reports : ADSB_VEHICLE of targets in view (squawk 0);
    alerts : alert-network ADSB_VEHICLE (squawk 1) sent just before an episode's first step;
    repeat : a second SYSTEM_TIME with the same time as the previous one (the vehicle ends
    an episode and starts the next at the same instant); inferred : the SYSTEM_TIME was
    lost and the time is the previous step's plus one step."""

    t_ms: int
    reports: list[TargetReport] = field(default_factory=list)
    alerts: list[TargetReport] = field(default_factory=list)
    repeat: bool = False
    inferred: bool = False
    closed: bool = False
    wall: float = 0.0          # arrival of the last part (SYSTEM_TIME or report)


@dataclass(frozen=True)
class TextEvent:
    """A STATUSTEXT, with the index (in :attr:`StepLog.frames_total`) of the newest frame
    when it arrived; episode/intercept texts parsed (:mod:`kestrel.mavlink.events`)."""

    text: str
    severity: int
    frame_index: int
    kind: str = ""            # "episode_start" | "episode_end" | "intercept" | … | ""
    episode: int | None = None
    reward: float | None = None
    callsign: str | None = None


class StepLog:
    """Frames and texts of the vehicle (call the handlers under the link's lock).

    frames / frames_total : the latest frames and how many were ever appended (the index of
    the next one); texts / texts_total : the same for STATUSTEXT; step_dt_ms : the world
    step in ms when known (to time a step whose SYSTEM_TIME was lost), else None."""

    def __init__(self, state: VehicleState, stats: Counter[str],
                 step_dt_ms: int | None = None) -> None:
        self.state = state
        self.stats = stats
        self.step_dt_ms = step_dt_ms
        self.frames: deque[StepFrame] = deque(maxlen=4096)
        self.frames_total = 0
        self.texts: deque[TextEvent] = deque(maxlen=4096)
        self.texts_total = 0
        self._pending_alerts: list[TargetReport] = []

    def handlers(self) -> dict[str, Callable[[Any], None]]:
        """Message type → handler, for the link's dispatch table. CAMERA_TRACKING_GEO_STATUS
        repeats the point of the preceding ADSB_VEHICLE (which names the target)."""
        return {"SYSTEM_TIME": self._system_time, "ADSB_VEHICLE": self._adsb_vehicle,
                "CAMERA_TRACKING_GEO_STATUS": lambda _m: None,
                "STATUSTEXT": self._statustext}

    def close_open_frame(self) -> None:
        if self.frames and not self.frames[-1].closed:
            self.frames[-1].closed = True

    def _append(self, frame: StepFrame) -> None:
        self.close_open_frame()
        self.frames.append(frame)
        self.frames_total += 1

    def _system_time(self, m: Any) -> None:
        t = int(m.time_boot_ms)
        prev = self.frames[-1] if self.frames else None
        if prev is not None and prev.inferred and prev.t_ms == t:
            prev.inferred = False  # the SYSTEM_TIME was late, not lost
            self.stats["inferred_steps"] -= 1
            self.state.sim_time_ms = t
            return
        repeat = prev is not None and prev.t_ms == t and not prev.repeat
        frame = StepFrame(t, repeat=repeat, wall=time.monotonic())
        if prev is not None and not prev.closed and prev.t_ms == -1:
            frame.alerts = prev.alerts  # alerts that arrived before this SYSTEM_TIME
            self.frames.pop()
            self.frames_total -= 1
        elif self._pending_alerts:
            frame.alerts = self._pending_alerts
        self._pending_alerts = []
        self._append(frame)
        self.state.sim_time_ms = t

    def _report(self, m: Any) -> TargetReport:
        lat, lon = m.lat / 1e7, m.lon / 1e7
        origin = self.state.origin
        xy = None if origin is None else np.array(origin.to_local(lat, lon))
        v = None
        if m.flags & _VALID_VELOCITY == _VALID_VELOCITY:
            v = decode_velocity(m.hor_velocity, m.heading)
        return TargetReport(int(m.ICAO_address), as_text(m.callsign).strip(), lat, lon, xy, v,
                            None, m.squawk == ALERT_SQUAWK)

    def _adsb_vehicle(self, m: Any) -> None:
        st, now = self.state, time.monotonic()
        rep = self._report(m)
        if rep.alert:
            # alert-network announcements precede the first SYSTEM_TIME of an episode
            self._pending_alerts.append(rep)
            st.targets[rep.callsign] = rep
            return
        frame = self.frames[-1] if self.frames else None
        if frame is None or frame.closed or any(r.icao == rep.icao for r in frame.reports):
            # its SYSTEM_TIME was lost: the next step on the grid
            if frame is None or self.step_dt_ms is None:
                self.stats["orphan_target_reports"] += 1
                return
            frame = StepFrame(frame.t_ms + self.step_dt_ms, inferred=True, wall=now)
            self._append(frame)
            self.stats["inferred_steps"] += 1
            st.sim_time_ms = frame.t_ms
        rep.t_ms = frame.t_ms
        frame.reports.append(rep)
        frame.wall = now
        st.targets[rep.callsign] = rep

    def _statustext(self, m: Any) -> None:
        text = as_text(m.text)
        self.state.statustexts.append((int(m.severity), text))
        ev = parse_status_text(text)
        f = {} if ev is None else ev.fields
        self.texts.append(TextEvent(text, int(m.severity), self.frames_total - 1,
                                    "" if ev is None else ev.kind, f.get("episode"),
                                    f.get("reward"), f.get("callsign")))
        self.texts_total += 1
        if m.severity <= mavlink.MAV_SEVERITY_WARNING:
            log.info("vehicle: %s", text)
