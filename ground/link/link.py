"""The ground station's MAVLink link (pymavlink ``mavutil``, MAVLink 2, ``common`` dialect).

:class:`MavLink` opens a connection (default ``udpin:127.0.0.1:14550``, where the vehicle
sends), and runs two background threads:

* **receive** — parses every datagram on its own (a corrupted or truncated frame can never
  swallow the frames of the next datagram, as a byte-stream parser would), counts CRC
  failures, bad signatures and other malformed data in :attr:`MavLink.stats` and never stops
  on them; updates :attr:`MavLink.state` (:class:`~ground.link.state.VehicleState`) and the
  per-world-step record :attr:`MavLink.frames` (:class:`StepFrame`); watches the vehicle's
  HEARTBEAT: after ``heartbeat_timeout_s`` without one the link is down
  (:attr:`link_up` False, ``stats['heartbeat_timeouts']``); if nothing at all arrives either,
  the connection is reopened every ``heartbeat_timeout_s`` (``stats['reconnects']``) while
  listening goes on — a link drop is survived, not fatal; the next HEARTBEAT brings it up.
* **heartbeat** — HEARTBEAT (MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID) at ``heartbeat_hz``
  (1 Hz, wall clock), so the vehicle's GCS failsafe sees a live ground station.

Commands (:meth:`MavLink.command_long`, :meth:`command_int`, :meth:`set_mode`) are re-sent
(COMMAND_LONG ``confirmation`` counting up) until the matching COMMAND_ACK arrives, each try
waiting ``timeout_s``, at most ``retries`` tries; then :class:`CommandError` says which
command got no answer. Setpoints (:meth:`send_position_target`) are fire-and-forget
(SET_POSITION_TARGET_LOCAL_NED has no acknowledgement); callers re-send them.

Signing: with a 32-byte key every outgoing message is signed and incoming unsigned or
badly signed messages are rejected (``stats['rejected_signature']``).

Time: the link's own timing (heartbeat rate, command timeouts, heartbeat timeout) is wall
clock; everything about the mission uses the vehicle's simulated ``time_boot_ms``.
"""

from __future__ import annotations

import logging
import os
import re
import select
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

from ground.link.state import TargetReport, VehicleState  # noqa: E402
from kestrel.cli import InputError  # noqa: E402
from kestrel.geo import GeoOrigin  # noqa: E402

mavlink = mavutil.mavlink
log = logging.getLogger(__name__)

DEFAULT_URL = "udpin:127.0.0.1:14550"
GCS_SYSID, GCS_COMPID = 255, mavlink.MAV_COMP_ID_MISSIONPLANNER
#: SET_POSITION_TARGET_LOCAL_NED type_mask: position only (velocity, acceleration, yaw,
#: yaw rate ignored)
POSITION_ONLY_MASK = 0b110111111000
_EPISODE_RE = re.compile(r"EPISODE (\d+) (start|end)(?: reward (-?[\d.]+))?")
_INTERCEPT_RE = re.compile(r"(TGT\d+) intercepted")


class LinkError(RuntimeError):
    """The link could not do what was asked (no vehicle, no acknowledgement, …)."""


class CommandError(LinkError):
    """A command got no COMMAND_ACK after all retries, or was not accepted."""

    def __init__(self, message: str, command: int, result: int | None) -> None:
        super().__init__(message)
        self.command = command
        self.result = result


def command_name(cmd: int) -> str:
    if cmd == mavlink.MAVLINK_MSG_ID_SET_MODE:
        return "SET_MODE"
    e = mavlink.enums["MAV_CMD"].get(cmd)
    return e.name if e is not None else str(cmd)


def result_name(result: int | None) -> str:
    if result is None:
        return "no answer"
    e = mavlink.enums["MAV_RESULT"].get(result)
    return e.name if e is not None else str(result)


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
    """A STATUSTEXT, with the index (in :attr:`MavLink.frames_total`) of the newest frame
    when it arrived; episode/intercept texts parsed."""

    text: str
    severity: int
    frame_index: int
    kind: str = ""            # "episode_start" | "episode_end" | "intercept" | ""
    episode: int | None = None
    reward: float | None = None
    callsign: str | None = None


class MavLink:
    """Ground-station MAVLink link. See the module docstring.

    Parameters
    ----------
    url : pymavlink connection string (default ``udpin:127.0.0.1:14550``)
    signing_key : 32-byte MAVLink 2 signing key or None
    sysid, compid : our ids (255, 190 = MAV_COMP_ID_MISSIONPLANNER)
    heartbeat_hz : our HEARTBEAT rate (wall clock)
    heartbeat_timeout_s : vehicle HEARTBEAT silence that counts as a link drop (reopen)
    target_system : vehicle system id (None = the first vehicle heard)
    step_dt_ms : the world step in ms when known (used to time a step whose SYSTEM_TIME
        was lost); None = not inferred
    link_timeout_s : alias of ``heartbeat_timeout_s``

    Attributes
    ----------
    on_message : optional callable ``f(msg)`` called (in the receive thread, after the state
        is updated, outside the state lock) for every valid message from the vehicle
    """

    def __init__(self, url: str = DEFAULT_URL, *, signing_key: bytes | None = None,
                 sysid: int = GCS_SYSID, compid: int = GCS_COMPID, heartbeat_hz: float = 1.0,
                 heartbeat_timeout_s: float = 5.0, target_system: int | None = None,
                 step_dt_ms: int | None = None, link_timeout_s: float | None = None) -> None:
        if link_timeout_s is not None:  # alias
            heartbeat_timeout_s = link_timeout_s
        if signing_key is not None and len(signing_key) != 32:
            raise InputError("signing key must be 32 bytes")
        if not heartbeat_hz > 0 or not heartbeat_timeout_s > 0:
            raise InputError("heartbeat rate and timeout must be > 0")
        self.url = url
        self.signing_key = signing_key
        self.sysid, self.compid = int(sysid), int(compid)
        self.heartbeat_period_s = 1.0 / heartbeat_hz
        self.heartbeat_timeout_s = float(heartbeat_timeout_s)
        self.target_system = target_system
        self.target_component = 1
        self.step_dt_ms = step_dt_ms
        self.state = VehicleState()
        self.stats: Counter[str] = Counter()
        self.frames: deque[StepFrame] = deque(maxlen=4096)
        self.frames_total = 0          # frames ever appended (index of the next one)
        self.texts: deque[TextEvent] = deque(maxlen=4096)
        self.texts_total = 0
        self.positions: deque[tuple[int, np.ndarray, np.ndarray]] = deque(maxlen=256)
        self.link_up = False
        #: last time the receiver found the socket empty (a frame whose last part is older
        #: than that by a margin is complete)
        self.drained_at = 0.0
        self._cond = threading.Condition(threading.RLock())
        self._send_lock = threading.Lock()
        self._acks: deque[tuple[float, int, int]] = deque(maxlen=256)  # (wall, cmd, result)
        self._stop = threading.Event()
        self.on_message: Callable[[Any], None] | None = None
        self._pending_alerts: list[TargetReport] = []
        self.conn: Any = None
        self._open()
        self._last_rx_hb = self._last_rx_any = time.monotonic()
        self._rx = threading.Thread(target=self._rx_loop, name="gcs-link-rx", daemon=True)
        self._hb = threading.Thread(target=self._hb_loop, name="gcs-link-hb", daemon=True)
        self._rx.start()
        self._hb.start()

    # -- connection ------------------------------------------------------------------------
    def _open(self) -> None:
        try:
            conn = mavutil.mavlink_connection(self.url, source_system=self.sysid,
                                              source_component=self.compid, dialect="common",
                                              robust_parsing=True)
        except Exception as exc:  # noqa: BLE001 - any connection error is bad input
            raise InputError(f"cannot open MAVLink {self.url!r}: {exc}") from None
        if self.signing_key is not None:
            conn.setup_signing(self.signing_key, sign_outgoing=True,
                               allow_unsigned_callback=None, link_id=0)
        self.conn = conn

    def reconnect(self) -> None:
        """Close and reopen the connection (after a link drop); state is kept."""
        with self._send_lock:
            old = self.conn
            try:
                old.close()
            except Exception:  # noqa: BLE001
                pass
            for attempt in range(50):
                try:
                    self._open()
                    break
                except InputError:
                    if attempt == 49:
                        raise
                    time.sleep(0.1)
        self.stats["reconnects"] += 1
        log.warning("nothing from the vehicle for %.1f s: reopened %s",
                    self.heartbeat_timeout_s, self.url)

    def close(self) -> None:
        self._stop.set()
        for t in (self._rx, self._hb):
            if t is not threading.current_thread():
                t.join(2.0)
        with self._send_lock:
            try:
                self.conn.close()
            except Exception:  # noqa: BLE001
                pass

    def __enter__(self) -> MavLink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- sending ---------------------------------------------------------------------------
    def _send(self, fn: Callable[[Any], None]) -> None:
        with self._send_lock:
            try:
                fn(self.conn.mav)
            except OSError as exc:  # link down: the next heartbeat timeout reopens it
                self.stats["send_errors"] += 1
                log.debug("send failed: %s", exc)

    def _hb_loop(self) -> None:
        while True:
            self.send_heartbeat()
            if self._stop.wait(self.heartbeat_period_s):
                return

    def send_heartbeat(self) -> None:
        self._send(lambda m: m.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID,
                                              0, 0, mavlink.MAV_STATE_ACTIVE))
        self.stats["tx_HEARTBEAT"] += 1

    def _target(self) -> tuple[int, int]:
        return (self.target_system or 1), self.target_component

    def command_long(self, command: int, *params: float, retries: int = 6,
                     timeout_s: float = 0.4, require_accepted: bool = False) -> int:
        """Send COMMAND_LONG until its COMMAND_ACK; returns the MAV_RESULT.

        Raises :class:`CommandError` after ``retries`` unanswered tries (or, with
        ``require_accepted``, when the result is not MAV_RESULT_ACCEPTED)."""
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        if len(p) != 7:
            raise ValueError("COMMAND_LONG takes at most 7 parameters")
        ts, tc = self._target()

        def send(conf: int) -> None:
            self._send(lambda m: m.command_long_send(ts, tc, command, conf, *p))

        return self._with_ack(command, send, retries, timeout_s, require_accepted)

    def command_int(self, command: int, frame: int, params: tuple[float, float, float, float],
                    x: int, y: int, z: float, *, retries: int = 6, timeout_s: float = 0.4,
                    require_accepted: bool = False) -> int:
        """Send COMMAND_INT until its COMMAND_ACK (as :meth:`command_long`)."""
        ts, tc = self._target()

        def send(_conf: int) -> None:
            self._send(lambda m: m.command_int_send(ts, tc, frame, command, 0, 0, *params,
                                                    int(x), int(y), float(z)))

        return self._with_ack(command, send, retries, timeout_s, require_accepted)

    def _with_ack(self, command: int, send: Callable[[int], None], retries: int,
                  timeout_s: float, require_accepted: bool) -> int:
        if retries < 1 or not timeout_s > 0:
            raise ValueError("retries must be >= 1 and timeout_s > 0")
        name = command_name(command)
        for attempt in range(retries):
            t_sent = time.monotonic()
            send(attempt)
            self.stats["commands_sent"] += 1
            if attempt:
                self.stats["command_retries"] += 1
            result = self._wait_ack(command, t_sent, timeout_s)
            if result is not None:
                if require_accepted and result != mavlink.MAV_RESULT_ACCEPTED:
                    raise CommandError(f"{name}: vehicle answered {result_name(result)}",
                                       command, result)
                return result
        self.stats["commands_unanswered"] += 1
        raise CommandError(f"{name}: no COMMAND_ACK after {retries} tries "
                           f"({timeout_s:g} s each) on {self.url}", command, None)

    def _wait_ack(self, command: int, since: float, timeout_s: float) -> int | None:
        end = since + timeout_s
        with self._cond:
            while True:
                for wall, cmd, result in reversed(self._acks):
                    if wall < since:
                        break
                    if cmd == command:
                        return result
                left = end - time.monotonic()
                if left <= 0:
                    return None
                self._cond.wait(left)

    def set_mode(self, mode: str | int, *, via: str = "command", retries: int = 6,
                 timeout_s: float = 0.4) -> None:
        """Change flight mode (ArduCopter custom_mode name or number) and wait for the
        acknowledgement; ``via="command"`` sends COMMAND_LONG MAV_CMD_DO_SET_MODE,
        ``via="set_mode"`` the SET_MODE message (acknowledged with COMMAND_ACK command 11,
        as ArduPilot does). Raises :class:`CommandError` unless accepted."""
        number = self._mode_number(mode)
        flag = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if via == "command":
            self.command_long(mavlink.MAV_CMD_DO_SET_MODE, flag, number, retries=retries,
                              timeout_s=timeout_s, require_accepted=True)
        elif via == "set_mode":
            ts, _ = self._target()

            def send(_conf: int) -> None:
                self._send(lambda m: m.set_mode_send(ts, flag, number))

            self._with_ack(mavlink.MAVLINK_MSG_ID_SET_MODE, send, retries, timeout_s, True)
        else:
            raise ValueError("via must be 'command' or 'set_mode'")
        with self._cond:  # accepted: believe it until the next HEARTBEAT says otherwise
            st = self.state
            st.custom_mode = number
            names = mavutil.mode_mapping_bynumber(st.vehicle_type or
                                                  mavlink.MAV_TYPE_HELICOPTER) or {}
            st.mode = names.get(number, f"Mode({number})")

    def _mode_number(self, mode: str | int) -> int:
        if isinstance(mode, int):
            return mode
        vt = self.state.vehicle_type if self.state.vehicle_type is not None \
            else mavlink.MAV_TYPE_HELICOPTER
        mapping = mavutil.mode_mapping_byname(vt) or mavutil.mode_mapping_acm
        try:
            return int(mapping[mode.upper()])
        except KeyError:
            raise InputError(f"unknown flight mode {mode!r}") from None

    def set_message_interval(self, msgid: int, hz: float) -> int:
        """MAV_CMD_SET_MESSAGE_INTERVAL (``hz`` ≤ 0 disables); returns the MAV_RESULT."""
        us = -1.0 if hz <= 0 else 1e6 / hz
        return self.command_long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msgid, us)

    def request_message(self, msgid: int) -> int:
        return self.command_long(mavlink.MAV_CMD_REQUEST_MESSAGE, msgid)

    def send_position_target(self, x_east: float, y_north: float, alt_m: float) -> None:
        """SET_POSITION_TARGET_LOCAL_NED (LOCAL_NED, position only) to world (x east,
        y north) at ``alt_m`` above home — fire-and-forget."""
        ts, tc = self._target()
        tb = int(self.state.sim_time_ms or 0) & 0xFFFFFFFF
        self._send(lambda m: m.set_position_target_local_ned_send(
            tb, ts, tc, mavlink.MAV_FRAME_LOCAL_NED, POSITION_ONLY_MASK, float(y_north),
            float(x_east), -float(alt_m), 0, 0, 0, 0, 0, 0, 0, 0))
        self.stats["tx_setpoint"] += 1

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

    def goto_local(self, x_east: float, y_north: float, alt_m: float) -> None:
        """Alias of :meth:`send_position_target` (world frame)."""
        self.send_position_target(x_east, y_north, alt_m)

    @property
    def lock(self) -> threading.Condition:
        """The condition guarding :attr:`state`, :attr:`frames`, :attr:`texts`."""
        return self._cond

    def vehicle_silent_s(self) -> float:
        return time.monotonic() - self._last_rx_hb

    # -- receiving -------------------------------------------------------------------------
    def _rx_loop(self) -> None:
        while not self._stop.is_set():
            try:
                self._rx_once()
            except Exception as exc:  # noqa: BLE001 - the receiver must never die
                self.stats["rx_errors"] += 1
                log.debug("receive loop error: %s", exc)
                time.sleep(0.01)
            now = time.monotonic()
            if now - self._last_rx_hb > self.heartbeat_timeout_s and self.link_up:
                self.link_up = False   # HEARTBEAT timeout: the link is down
                self.stats["heartbeat_timeouts"] += 1
                log.warning("no vehicle HEARTBEAT for %.1f s", now - self._last_rx_hb)
            if not self.link_up and now - self._last_rx_any > self.heartbeat_timeout_s:
                # nothing at all from the vehicle either: reopen the connection (a socket or
                # route that went bad) and keep listening; repeated every timeout until back
                try:
                    self.reconnect()
                except InputError as exc:
                    log.error("%s", exc)
                self._last_rx_any = time.monotonic()

    def _rx_once(self) -> None:
        conn = self.conn
        port = getattr(conn, "port", None)
        fd = port.fileno() if port is not None and hasattr(port, "fileno") else None
        if fd is not None and fd >= 0:
            r, _, _ = select.select([fd], [], [], 0.01)
            if not r:
                self.drained_at = time.monotonic()
                return
        datagram = isinstance(conn, mavutil.mavudp)
        for _ in range(500):
            data = conn.recv()
            if not data:
                self.drained_at = time.monotonic()
                return
            self._parse(conn, bytes(data), datagram)

    def _parse(self, conn: Any, data: bytes, datagram: bool) -> None:
        mav = conn.mav
        msgs: list[Any] = []
        try:
            m = mav.parse_char(data)
            while m is not None:
                msgs.append(m)
                m = mav.parse_char(b"")
        except Exception as exc:  # noqa: BLE001 - counted, never fatal
            self._count_bad(str(exc))
        if datagram:
            if mav.buf_len() > 0:   # an incomplete frame at the end of the datagram
                self.stats["bad_packets"] += 1
            mav.buf = bytearray()
            mav.buf_index = 0
            mav.expected_length = mavlink.HEADER_LEN_V1 + 2
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                self._count_bad(str(getattr(m, "reason", "")))
                continue
            try:
                conn.post_message(m)
            except Exception:  # noqa: BLE001
                self.stats["rx_errors"] += 1
            try:
                if self._handle(m) and self.on_message is not None:
                    self.on_message(m)
            except Exception as exc:  # noqa: BLE001
                self.stats["handler_errors"] += 1
                log.warning("error handling %s: %s", m.get_type(), exc)

    def _count_bad(self, reason: str) -> None:
        r = reason.lower()
        key = ("bad_crc" if "crc" in r else "rejected_signature" if "signature" in r
               else "bad_packets")
        self.stats[key] += 1
        if self.stats[key] <= 3 or self.stats[key] % 100 == 0:
            log.debug("%s #%d: %s", key, self.stats[key], reason)

    def _append_frame(self, frame: StepFrame) -> None:
        if self.frames and not self.frames[-1].closed:
            self.frames[-1].closed = True
        self.frames.append(frame)
        self.frames_total += 1

    def _handle(self, m: Any) -> bool:
        """Update the state from one message; False if it was not from the vehicle."""
        mtype = m.get_type()
        src = m.get_srcSystem()
        if src == self.sysid and m.get_srcComponent() == self.compid:
            return False
        if mtype == "HEARTBEAT" and m.type == mavlink.MAV_TYPE_GCS:
            return False
        if self.target_system is not None and src != self.target_system:
            self.stats["rx_other_system"] += 1
            return False
        self.stats[f"rx_{mtype}"] += 1
        st = self.state
        now = time.monotonic()
        self._last_rx_any = now
        with self._cond:
            if mtype not in ("ADSB_VEHICLE", "CAMERA_TRACKING_GEO_STATUS", "SYSTEM_TIME"):
                if self.frames and not self.frames[-1].closed:
                    self.frames[-1].closed = True
            if mtype == "HEARTBEAT":
                first = st.last_heartbeat_wall is None
                back = not self.link_up and not first
                if self.target_system is None:
                    self.target_system = src
                self.target_component = m.get_srcComponent()
                st.sysid, st.compid = src, m.get_srcComponent()
                st.vehicle_type, st.autopilot = m.type, m.autopilot
                st.custom_mode = int(m.custom_mode)
                names = mavutil.mode_mapping_bynumber(m.type) or {}
                st.mode = names.get(st.custom_mode, f"Mode({st.custom_mode})")
                st.armed = bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                st.system_status = m.system_status
                st.last_heartbeat_wall = now
                self._last_rx_hb = now
                self.link_up = True
                if back:  # link back up: tell the vehicle at once (its GCS failsafe)
                    self.send_heartbeat()
                if first:  # udpin: now we know where to send; don't wait for the next tick
                    self.send_heartbeat()
                    if st.origin is None:  # needed to place targets: ask (not waiting)
                        ts, tc = src, m.get_srcComponent()
                        self._send(lambda mv: mv.command_long_send(
                            ts, tc, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                            mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, 0, 0, 0, 0, 0, 0))
            elif mtype == "COMMAND_ACK":
                ts = getattr(m, "target_system", 0)
                if ts in (0, self.sysid):
                    self._acks.append((now, int(m.command), int(m.result)))
            elif mtype == "LOCAL_POSITION_NED":
                st.local_ned = (m.x, m.y, m.z)
                st.local_vel_ned = (m.vx, m.vy, m.vz)
                st.local_t_ms = int(m.time_boot_ms)
                self.positions.append((int(m.time_boot_ms), np.array([m.y, m.x]),
                                       np.array([m.vy, m.vx])))
            elif mtype == "GLOBAL_POSITION_INT":
                st.lat_deg, st.lon_deg = m.lat / 1e7, m.lon / 1e7
                st.alt_amsl_m, st.alt_rel_m = m.alt / 1000.0, m.relative_alt / 1000.0
                st.heading_deg = None if m.hdg == 65535 else m.hdg / 100.0
            elif mtype == "BATTERY_STATUS":
                st.battery_remaining_pct = None if m.battery_remaining < 0 \
                    else int(m.battery_remaining)
                cell0 = m.voltages[0]
                st.battery_voltage_v = None if cell0 == 65535 else cell0 / 1000.0
                st.battery_charge_state = getattr(m, "charge_state", None)
            elif mtype == "SYS_STATUS":
                if st.battery_voltage_v is None and m.voltage_battery not in (0, 65535):
                    st.battery_voltage_v = m.voltage_battery / 1000.0
                if st.battery_remaining_pct is None and m.battery_remaining >= 0:
                    st.battery_remaining_pct = int(m.battery_remaining)
            elif mtype == "GPS_GLOBAL_ORIGIN":
                try:
                    st.origin = GeoOrigin(m.latitude / 1e7, m.longitude / 1e7, m.altitude / 1e3)
                except ValueError:
                    self.stats["bad_origin"] += 1
            elif mtype == "SYSTEM_TIME":
                self._on_system_time(m, now)
            elif mtype == "ADSB_VEHICLE":
                self._on_adsb(m, now)
            elif mtype == "CAMERA_TRACKING_GEO_STATUS":
                pass  # the same point as the preceding ADSB_VEHICLE (which names the target)
            elif mtype == "STATUSTEXT":
                self._on_statustext(m)
            self._cond.notify_all()
        return True

    def _on_system_time(self, m: Any, now: float) -> None:
        t = int(m.time_boot_ms)
        prev = self.frames[-1] if self.frames else None
        if prev is not None and prev.inferred and prev.t_ms == t:
            prev.inferred = False  # the SYSTEM_TIME was late, not lost
            self.stats["inferred_steps"] -= 1
            self.state.sim_time_ms = t
            return
        repeat = prev is not None and prev.t_ms == t and not prev.repeat
        frame = StepFrame(t, repeat=repeat, wall=now)
        if prev is not None and not prev.closed and prev.t_ms == -1:
            frame.alerts = prev.alerts  # alerts that arrived before this SYSTEM_TIME
            self.frames.pop()
            self.frames_total -= 1
        elif self._pending_alerts:
            frame.alerts = self._pending_alerts
        self._pending_alerts = []
        self._append_frame(frame)
        self.state.sim_time_ms = t

    def _on_adsb(self, m: Any, now: float) -> None:
        st = self.state
        lat, lon = m.lat / 1e7, m.lon / 1e7
        cs = m.callsign if isinstance(m.callsign, str) else m.callsign.decode(errors="replace")
        cs = cs.rstrip("\x00").strip()
        xy = None if st.origin is None else np.array(st.origin.to_local(lat, lon))
        alert = m.squawk == 1
        v = None
        if m.flags & mavlink.ADSB_FLAGS_VALID_VELOCITY and m.flags & \
                mavlink.ADSB_FLAGS_VALID_HEADING:
            sp, hdg = m.hor_velocity / 100.0, np.radians(m.heading / 100.0)
            v = np.array([sp * np.sin(hdg), sp * np.cos(hdg)])  # heading from north, clockwise
        rep = TargetReport(int(m.ICAO_address), cs, lat, lon, xy, v, None, alert)
        if alert:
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
            self._append_frame(frame)
            self.stats["inferred_steps"] += 1
            st.sim_time_ms = frame.t_ms
        rep.t_ms = frame.t_ms
        frame.reports.append(rep)
        frame.wall = now
        st.targets[rep.callsign] = rep

    def _on_statustext(self, m: Any) -> None:
        text = m.text if isinstance(m.text, str) else m.text.decode(errors="replace")
        text = text.rstrip("\x00")
        self.state.statustexts.append((int(m.severity), text))
        kind, ep, rew, cs = "", None, None, None
        mm = _EPISODE_RE.search(text)
        if mm:
            kind = f"episode_{mm.group(2)}"
            ep = int(mm.group(1))
            rew = None if mm.group(3) is None else float(mm.group(3))
        else:
            mi = _INTERCEPT_RE.search(text)
            if mi:
                kind, cs = "intercept", mi.group(1)
        self.texts.append(TextEvent(text, int(m.severity), self.frames_total - 1, kind, ep, rew,
                                    cs))
        self.texts_total += 1
        if m.severity <= mavlink.MAV_SEVERITY_WARNING:
            log.info("vehicle: %s", text)


__all__ = ["MavLink", "LinkError", "CommandError", "StepFrame", "TextEvent", "DEFAULT_URL",
           "POSITION_ONLY_MASK", "command_name", "result_name"]
