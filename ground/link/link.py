"""The ground station's MAVLink link (pymavlink ``mavutil``, MAVLink 2, ``common`` dialect).

:class:`MavLink` opens a connection (default ``udpin:127.0.0.1:14550``, where the vehicle
sends; :mod:`ground.link.transport`) and runs two background threads:

* **receive** — parses every datagram on its own (:class:`kestrel.mavlink.datagram.Receiver`:
  a corrupted or truncated frame can never swallow the frames of the next datagram), counts
  CRC failures, bad signatures and other malformed data in :attr:`MavLink.stats` and never
  stops on them; dispatches each message from the vehicle through one table to the state
  (:class:`~ground.link.state.StateReader`), the per-world-step record
  (:class:`~ground.link.steps.StepLog`) and the command acknowledgements
  (:class:`~ground.link.commands.Commander`); watches the vehicle's HEARTBEAT: after
  ``heartbeat_timeout_s`` without one the link is down (:attr:`link_up` False,
  ``stats['heartbeat_timeouts']``); if nothing at all arrives either, the connection is
  reopened every ``heartbeat_timeout_s`` (``stats['reconnects']``) while listening goes on —
  a link drop is survived, not fatal; the next HEARTBEAT brings it up.
* **heartbeat** — HEARTBEAT (MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID) at ``heartbeat_hz``
  (1 Hz, wall clock), so the vehicle's GCS failsafe sees a live ground station.

Commands are re-sent until their COMMAND_ACK (:mod:`ground.link.commands`).

Time: the link's own timing (heartbeat rate, command timeouts, heartbeat timeout) is wall
clock; everything about the mission uses the vehicle's simulated ``time_boot_ms``.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from typing import Any

import numpy as np

from ground.link.commands import (
    POSITION_ONLY_MASK,
    Commander,
    CommandError,
    LinkError,
    command_name,
    result_name,
)
from ground.link.state import StateReader, VehicleState
from ground.link.steps import STEP_MESSAGES, StepFrame, StepLog, TextEvent
from ground.link.transport import Transport
from kestrel.cli import InputError
from kestrel.mavlink import DEFAULT_GCS_URL
from kestrel.mavlink.datagram import Receiver
from kestrel.mavlink.dialect import mavlink
from kestrel.mavlink.dispatch import Dispatch
from kestrel.mavlink.signing import check_signing_key

log = logging.getLogger(__name__)
GCS_SYSID, GCS_COMPID = 255, mavlink.MAV_COMP_ID_MISSIONPLANNER


class MavLink:
    """Ground-station MAVLink link. See the module docstring.

    Parameters
    ----------
    url : pymavlink connection string (default ``udpin:127.0.0.1:14550``)
    signing_key : 32-byte MAVLink 2 signing key or None
    ids : our (system, component) ids (255, 190 = MAV_COMP_ID_MISSIONPLANNER)
    heartbeat_hz : our HEARTBEAT rate (wall clock)
    heartbeat_timeout_s : vehicle HEARTBEAT silence that counts as a link drop (reopen)
    target_system : vehicle system id (None = the first vehicle heard)
    step_dt_ms : the world step in ms when known (used to time a step whose SYSTEM_TIME
        was lost); None = not inferred
    allow_non_loopback : accept a ``url`` off the loopback interface
        (:func:`kestrel.mavlink.connection.check_url`; ``--allow-non-loopback``)

    Attributes
    ----------
    on_message : optional callable ``f(msg)`` called (in the receive thread, after the state
        is updated, outside the state lock) for every valid message from the vehicle
    """

    def __init__(self, url: str = DEFAULT_GCS_URL, *, signing_key: bytes | None = None,
                 ids: tuple[int, int] = (GCS_SYSID, GCS_COMPID), heartbeat_hz: float = 1.0,
                 heartbeat_timeout_s: float = 5.0, target_system: int | None = None,
                 step_dt_ms: int | None = None, allow_non_loopback: bool = False) -> None:
        check_signing_key(signing_key)
        if not heartbeat_hz > 0 or not heartbeat_timeout_s > 0:
            raise InputError("heartbeat rate and timeout must be > 0")
        self.url = url
        self.signing_key = signing_key
        self.sysid, self.compid = int(ids[0]), int(ids[1])
        self.heartbeat_period_s = 1.0 / heartbeat_hz
        self.heartbeat_timeout_s = float(heartbeat_timeout_s)
        self.target_system = target_system
        self.target_component = 1
        self.state = VehicleState()
        self.stats: Counter[str] = Counter()
        self.link_up = False
        #: last time the receiver found the socket empty (a frame whose last part is older
        #: than that by a margin is complete)
        self.drained_at = 0.0
        self.on_message: Callable[[Any], None] | None = None
        self._cond = threading.Condition(threading.RLock())
        self._stop = threading.Event()
        self.transport = Transport(url, self.sysid, self.compid, signing_key, self.stats,
                                   allow_non_loopback)
        self.commands = Commander(self.transport, self.state, self._cond, self._target,
                                  self.stats)
        self._reader = StateReader(self.state, self.stats)
        self.steps = StepLog(self.state, self.stats, step_dt_ms)
        self._dispatch = Dispatch({**self._reader.handlers(), **self.steps.handlers(),
                                   "HEARTBEAT": self._on_heartbeat,
                                   "COMMAND_ACK": self.commands.on_command_ack})
        self._receiver = Receiver(self.stats, self._handle, max_reads=500)
        self._last_rx_hb = self._last_rx_any = time.monotonic()
        self._rx = threading.Thread(target=self._rx_loop, name="gcs-link-rx", daemon=True)
        self._hb = threading.Thread(target=self._hb_loop, name="gcs-link-hb", daemon=True)
        self._rx.start()
        self._hb.start()

    # -- what was received -----------------------------------------------------------------
    @property
    def lock(self) -> threading.Condition:
        """The condition guarding :attr:`state`, :attr:`frames`, :attr:`texts`."""
        return self._cond

    @property
    def conn(self) -> Any:
        """The current pymavlink connection."""
        return self.transport.conn

    @property
    def frames(self) -> deque[StepFrame]:
        return self.steps.frames

    @property
    def frames_total(self) -> int:
        return self.steps.frames_total

    @property
    def texts(self) -> deque[TextEvent]:
        return self.steps.texts

    @property
    def texts_total(self) -> int:
        return self.steps.texts_total

    @property
    def positions(self) -> deque[tuple[int, np.ndarray, np.ndarray]]:
        """LOCAL_POSITION_NED samples ``(time_boot_ms, world xy, world velocity)``."""
        return self._reader.positions

    @property
    def quiet_s(self) -> float:
        """Seconds (monotonic clock) since the last message of any kind arrived."""
        return time.monotonic() - self._last_rx_any

    @property
    def step_dt_ms(self) -> int | None:
        return self.steps.step_dt_ms

    @step_dt_ms.setter
    def step_dt_ms(self, value: int | None) -> None:
        self.steps.step_dt_ms = value

    # -- commands --------------------------------------------------------------------------
    def command_long(self, command: int, *params: float, **kw: Any) -> int:
        """:meth:`ground.link.commands.Commander.command_long`."""
        return self.commands.command_long(command, *params, **kw)

    def set_mode(self, mode: str | int, **kw: Any) -> None:
        """:meth:`ground.link.commands.Commander.set_mode`."""
        self.commands.set_mode(mode, **kw)

    def set_message_interval(self, msgid: int, hz: float) -> int:
        """MAV_CMD_SET_MESSAGE_INTERVAL (``hz`` ≤ 0 disables); returns the MAV_RESULT."""
        us = -1.0 if hz <= 0 else 1e6 / hz
        return self.command_long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msgid, us)

    def request_message(self, msgid: int) -> int:
        return self.command_long(mavlink.MAV_CMD_REQUEST_MESSAGE, msgid)

    def send_position_target(self, x_east: float, y_north: float, alt_m: float) -> None:
        """:meth:`ground.link.commands.Commander.send_position_target`."""
        self.commands.send_position_target(x_east, y_north, alt_m)

    def send_heartbeat(self) -> None:
        self.transport.send(lambda m: m.heartbeat_send(
            mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE))
        self.stats["tx_HEARTBEAT"] += 1

    def _target(self) -> tuple[int, int]:
        return (self.target_system or 1), self.target_component

    # -- waiting ---------------------------------------------------------------------------
    def wait_for(self, predicate: Callable[[], Any], timeout_s: float) -> Any:
        """Wait until ``predicate()`` (called under the state lock) is truthy; returns its
        value, or None on timeout."""
        end = time.monotonic() + timeout_s
        with self._cond:
            while True:
                v = predicate()
                if v:
                    return v
                left = end - time.monotonic()
                if left <= 0:
                    return None
                self._cond.wait(min(left, 0.1))

    def wait_vehicle(self, timeout_s: float) -> VehicleState | None:
        """The vehicle state once a HEARTBEAT has been heard, or None after ``timeout_s``."""
        ok = self.wait_for(lambda: self.state.heard, timeout_s)
        return self.state if ok else None

    def pump(self, seconds: float, predicate: Callable[[], Any] | None = None) -> bool:
        """Let the receiver run for up to ``seconds`` (it runs in the background anyway);
        with ``predicate``, return as soon as it is truthy. Returns whether it was (True
        without a predicate)."""
        if predicate is None:
            self._stop.wait(max(0.0, seconds))
            return True
        return bool(self.wait_for(predicate, seconds))

    # -- connection ------------------------------------------------------------------------
    def reconnect(self) -> None:
        """Close and reopen the connection (after a link drop); state is kept."""
        self.transport.reconnect()
        log.warning("nothing from the vehicle for %.1f s: reopened %s",
                    self.heartbeat_timeout_s, self.url)

    def close(self) -> None:
        self._stop.set()
        for t in (self._rx, self._hb):
            if t is not threading.current_thread():
                t.join(2.0)
        self.transport.close()

    def __enter__(self) -> MavLink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- threads ---------------------------------------------------------------------------
    def _hb_loop(self) -> None:
        while True:
            self.send_heartbeat()
            if self._stop.wait(self.heartbeat_period_s):
                return

    def _rx_loop(self) -> None:
        while not self._stop.is_set():
            try:
                if self._receiver.poll(self.transport.conn, 0.01):
                    self.drained_at = time.monotonic()
            except Exception as exc:  # noqa: BLE001 - the receiver must never die
                self.stats["recv_errors"] += 1
                log.debug("receive loop error: %s", exc)
                time.sleep(0.01)
            self._watch_link(time.monotonic())

    def _watch_link(self, now: float) -> None:
        """HEARTBEAT timeout: the link is down; nothing at all either: reopen the
        connection (a socket or route that went bad), repeated every timeout until back."""
        if now - self._last_rx_hb > self.heartbeat_timeout_s and self.link_up:
            self.link_up = False
            self.stats["heartbeat_timeouts"] += 1
            log.warning("no vehicle HEARTBEAT for %.1f s", now - self._last_rx_hb)
        if not self.link_up and now - self._last_rx_any > self.heartbeat_timeout_s:
            try:
                self.reconnect()
            except InputError as exc:
                log.error("%s", exc)
            self._last_rx_any = time.monotonic()

    # -- receiving -------------------------------------------------------------------------
    def _from_vehicle(self, m: Any) -> bool:
        if m.get_srcSystem() == self.sysid and m.get_srcComponent() == self.compid:
            return False  # our own echo
        if m.get_type() == "HEARTBEAT" and m.type == mavlink.MAV_TYPE_GCS:
            return False  # another ground station
        if self.target_system is not None and m.get_srcSystem() != self.target_system:
            self.stats["rx_other_system"] += 1
            return False
        return True

    def _handle(self, m: Any) -> None:
        """Update the state from one message of the vehicle, then :attr:`on_message`."""
        if not self._from_vehicle(m):
            return
        mtype = m.get_type()
        self.stats[f"rx_{mtype}"] += 1
        self._last_rx_any = time.monotonic()
        with self._cond:
            if mtype not in STEP_MESSAGES:
                self.steps.close_open_frame()
            self._dispatch(m)
            self._cond.notify_all()
        if self.on_message is not None:
            self.on_message(m)

    def _on_heartbeat(self, m: Any) -> None:
        st = self.state
        first = st.last_heartbeat_wall is None
        back = not self.link_up and not first
        if self.target_system is None:
            self.target_system = m.get_srcSystem()
        self.target_component = m.get_srcComponent()
        self._reader.on_heartbeat(m)
        self._last_rx_hb = st.last_heartbeat_wall or time.monotonic()
        self.link_up = True
        if back or first:  # back up: tell the vehicle at once (its GCS failsafe); first
            self.send_heartbeat()  # (udpin): now we know where to send
        if first and st.origin is None:  # needed to place targets: ask (not waiting)
            ts, tc = m.get_srcSystem(), m.get_srcComponent()
            self.transport.send(lambda mv: mv.command_long_send(
                ts, tc, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, 0, 0, 0, 0, 0, 0))


__all__ = ["MavLink", "LinkError", "CommandError", "StepFrame", "TextEvent",
           "POSITION_ONLY_MASK", "command_name", "result_name", "mavlink"]
