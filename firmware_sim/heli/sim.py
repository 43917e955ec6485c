"""The simulated helicopter and its world behind a real MAVLink 2 endpoint.

pymavlink ``mavutil``, MAVLink 2, ``common`` dialect, system 1 component 1, by default sending
to ``udpout:127.0.0.1:14550`` (where ground stations listen). ArduCopter conventions
(MAV_AUTOPILOT_ARDUPILOTMEGA, custom_mode numbers, COMMAND_ACK for SET_MODE) so MAVProxy and
other ground stations name modes and drive it unmodified.

Time. The vehicle and the world run in *simulated* time, advancing ``speedup`` × wall time;
``time_boot_ms`` / ``time_usec`` fields and the ``.tlog`` timestamps are simulated time (the
tlog's epoch is the wall clock at start). *Link* timing is wall-clock: message rates (Hz), the
GCS-heartbeat failsafe timeout and its hover period — a ground station heartbeats at 1 Hz of
real time whatever the speedup.

Telemetry (rates in Hz, wall clock, changeable with MAV_CMD_SET_MESSAGE_INTERVAL):
HEARTBEAT 1, SYS_STATUS 1, GPS_RAW_INT 1, BATTERY_STATUS 1, LOCAL_POSITION_NED 4,
GLOBAL_POSITION_INT 4, ATTITUDE 4, VFR_HUD 2, HOME_POSITION 0.2, GPS_GLOBAL_ORIGIN 0.2
(the geodetic origin of the world frame: world x east = LOCAL_NED y, world y north =
LOCAL_NED x; :class:`kestrel.geo.GeoOrigin` converts target lat/lon back).

Targets. Every world step (the scenario's ``dt_s`` of simulated time) starts with SYSTEM_TIME
(``time_boot_ms`` = the step's simulated time); then each target the camera
sees (exactly, iff within r_obs, thesis §3.3.1) is reported as ADSB_VEHICLE (emitter
ADSB_EMITTER_TYPE_POINT_OBSTACLE, ICAO = 24-bit CRC of the track id, callsign ``TGT01``…,
``squawk`` 0, no velocity flags: the camera measures position only) immediately followed by
CAMERA_TRACKING_GEO_STATUS (velocities NaN = unknown). At each episode start, when the
scenario has a ground alert network (§3.3.3), every target is announced once as ADSB_VEHICLE
with ``squawk`` 1 and valid velocity/heading flags (true initial position and velocity).
Episode boundaries and interceptions are STATUSTEXT (``EPISODE n start``, ``EPISODE n end
reward R``, ``TGT02 intercepted``); each episode start also announces the episode's roster
(its targets' ids and steps in the world, :mod:`kestrel.mission.roster`).

Signing. With a 32-byte key every outgoing message is signed; any incoming message that is
unsigned or wrongly signed is rejected and counted (``stats['rejected_unsigned']``,
``stats['rejected_badsig']``); rejected COMMAND_LONG/COMMAND_INT are answered with
COMMAND_ACK DENIED; a rejected HEARTBEAT does not count as a live ground station.
"""

from __future__ import annotations

import json
import logging
import math
import os
import select
import struct
import threading
import time
import zlib
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

from firmware_sim.heli.params import ParamStore, default_params  # noqa: E402
from firmware_sim.heli.vehicle import (  # noqa: E402
    ACCEPTED,
    DENIED,
    FAILED,
    FORCE_MAGIC,
    GUIDED,
    LAND,
    MODE_NAMES,
    RTL,
    UNSUPPORTED,
    Vehicle,
)
from firmware_sim.world.episodes import load_mission  # noqa: E402
from firmware_sim.world.world import Camera, World  # noqa: E402
from kestrel.cli import InputError  # noqa: E402
from kestrel.geo import GeoOrigin  # noqa: E402
from kestrel.mavlink.signing import read_signing_key

mavlink = mavutil.mavlink
log = logging.getLogger(__name__)

DEFAULT_URL = "udpout:127.0.0.1:14550"
DEFAULT_RATES_HZ = {
    "HEARTBEAT": 1.0, "SYS_STATUS": 1.0, "GPS_RAW_INT": 1.0, "BATTERY_STATUS": 1.0,
    "LOCAL_POSITION_NED": 4.0, "GLOBAL_POSITION_INT": 4.0, "ATTITUDE": 4.0, "VFR_HUD": 2.0,
    "HOME_POSITION": 0.2, "GPS_GLOBAL_ORIGIN": 0.2,
}
SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
           | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
           | mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
           | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
           | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION
           | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
           | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
           | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mavlink.MAV_SYS_STATUS_AHRS
           | mavlink.MAV_SYS_STATUS_PREARM_CHECK)
FTP_NAK, FTP_ACK = 129, 128
FTP_ERR_UNKNOWN_COMMAND = 7


load_signing_key = read_signing_key  # the key-file format lives in signing_key.py


def icao_for(track_id: str) -> int:
    """Stable made-up 24-bit ICAO address of a target (never 0)."""
    return (zlib.crc32(track_id.encode()) & 0xFFFFFF) or 1


class TlogWriter:
    """``.tlog``: for each message an 8-byte big-endian µs timestamp then the raw frame
    (the format mavlogdump.py / MAVProxy read)."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.f = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        self.lock = threading.Lock()

    def write(self, usec: int, buf: bytes) -> None:
        with self.lock:
            if not self.f.closed:
                self.f.write(struct.pack(">Q", usec) + bytes(buf))

    def close(self) -> None:
        with self.lock:
            if not self.f.closed:
                self.f.flush()
                os.fsync(self.f.fileno())
                self.f.close()


class HeliSim:
    """Simulated helicopter + world with a MAVLink endpoint.

    Parameters
    ----------
    scenario : "corridor" | "blocks" | "city" | "tracks:FILE" (or a ScenarioSpec)
    seed : world seed (episode e's targets from ``default_rng([seed, e])``)
    mavlink_url : pymavlink connection string (default ``udpout:127.0.0.1:14550``)
    signing_key : 32-byte MAVLink 2 signing key, or None (no signing)
    tlog : path of a .tlog recording of the link (both directions), or None
    speedup : simulated seconds per wall second (> 0)
    duration_s : stop after this much *simulated* time (None = no limit)
    episodes : stop after this many episodes (None = no limit)
    info : "full" | "partial" | None (scenario default) — camera radius, as MissionEnv
    origin : GeoOrigin of the world frame
    airborne : start armed and hovering at the scenario altitude in STABILIZE (default);
        False = disarmed on the ground (arm, GUIDED, NAV_TAKEOFF first)
    gcs_timeout_s : initial FS_GCS_TIMEOUT (wall seconds)
    failsafe_hover_s : wall seconds of hover between the failsafe and RTL
    rates_hz : overrides of DEFAULT_RATES_HZ
    reset_position : teleport to the scenario start at each new episode (as the lockstep
        environment and the thesis's episodes do)
    sysid, compid : MAVLink ids (1, 1)
    battery_file : JSON file ``{"remaining_pct": 80, "voltage": 15.9, "warning": null}``
        polled once a (wall) second — how another process (the onboard battery monitor)
        feeds BATTERY_STATUS; write it atomically (temp file + rename). Unreadable or
        malformed contents are counted (``stats['battery_file_errors']``) and ignored.
    """

    def __init__(self, scenario: Any = "blocks", seed: int = 0,
                 mavlink_url: str = DEFAULT_URL, *, signing_key: bytes | None = None,
                 tlog: str | os.PathLike[str] | None = None, speedup: float = 1.0,
                 duration_s: float | None = None, episodes: int | None = None,
                 info: str | None = None, origin: GeoOrigin | None = None,
                 airborne: bool = True, gcs_timeout_s: float = 5.0,
                 failsafe_hover_s: float = 3.0, rates_hz: dict[str, float] | None = None,
                 reset_position: bool = True, sysid: int = 1, compid: int = 1,
                 battery_file: str | os.PathLike[str] | None = None) -> None:
        if not speedup > 0:
            raise InputError(f"--speedup must be > 0, got {speedup}")
        if duration_s is not None and not duration_s > 0:
            raise InputError(f"--duration must be > 0, got {duration_s}")
        if episodes is not None and episodes < 1:
            raise InputError(f"--episodes must be >= 1, got {episodes}")
        if not 2.0 <= gcs_timeout_s <= 120.0:
            raise InputError(f"gcs timeout must be within 2..120 s, got {gcs_timeout_s}")
        if signing_key is not None and len(signing_key) != 32:
            raise InputError("signing key must be 32 bytes")
        self.config, self.source = load_mission(scenario, seed, info)
        cfg = self.config
        self.seed = seed
        self.speedup = float(speedup)
        self.duration_s = duration_s
        self.max_episodes = episodes
        self.origin = origin or GeoOrigin()
        self.url = mavlink_url
        self.signing_key = signing_key
        self.sysid, self.compid = int(sysid), int(compid)
        self.failsafe_hover_s = float(failsafe_hover_s)
        self.reset_position = reset_position
        self.rates_hz = dict(DEFAULT_RATES_HZ)
        self.rates_hz.update(rates_hz or {})
        speed_cms = math.ceil(cfg.speed_limit_ms * 100.0)
        self.params = ParamStore(default_params(speed_cms, self.sysid))
        self.params.set("FS_GCS_TIMEOUT", gcs_timeout_s)
        start = cfg.cell_centre(cfg.cell_of(cfg.agent_start))
        margin = max(cfg.cell_m, 100.0)
        x0, y0, x1, y1 = cfg.bounds
        self.fence = (x0 - margin, y0 - margin, x1 + margin, y1 + margin)
        self.vehicle = Vehicle(start, self.params, airborne=airborne,
                               altitude_m=cfg.altitude_m, fence=self.fence)
        self.home_alt_m = 0.0
        self.camera = Camera(cfg.r_obs_m)
        self.stats: Counter[str] = Counter()
        self.battery = {"remaining": 100, "voltage": 16.8, "warning": None}
        self._battery_pending_text: str | None = None
        self.battery_file = Path(battery_file) if battery_file else None
        self._battery_mtime: float | None = None
        self._battery_next_poll = 0.0
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.conn: Any = None
        self.tlog_path = Path(tlog) if tlog else None
        self._tlog: TlogWriter | None = None
        self.t_sim = 0.0
        self.episode = -1
        self.episode_rewards: list[float] = []
        self.gcs_last_hb: float | None = None   # wall time of the last valid GCS heartbeat
        self.failsafe_stage = ""                  # "", "hover", "rtl"
        self._failsafe_t = 0.0
        self._next_send: dict[str, float] = {}
        self._statustext: list[tuple[int, str]] = []
        self._deferred: list[Any] = []
        self._epoch_usec = int(time.time() * 1e6)
        self.running = False

    # -- public API ------------------------------------------------------------------------
    def open(self) -> HeliSim:
        """Open the MAVLink link (and tlog) now; ``start``/``run`` do it if needed.
        Raises :class:`InputError` for a connection string pymavlink cannot open."""
        if self.conn is None:
            self._open()
        return self

    def start(self) -> HeliSim:
        """Run in a background thread (returns once the link is open)."""
        self.open()
        self._thread = threading.Thread(target=self._loop, name="heli-sim", daemon=True)
        self._thread.start()
        return self

    def run(self) -> int:
        """Run in this thread until stopped, duration or episodes reached. Returns 0."""
        self.open()
        self._loop()
        return 0

    def stop(self, timeout: float = 5.0) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout)

    def join(self, timeout: float | None = None) -> None:
        if self._thread is not None:
            self._thread.join(timeout)

    def set_battery(self, remaining_pct: float, voltage: float | None = None,
                    warning: str | None = None) -> None:
        """Battery state for BATTERY_STATUS / SYS_STATUS (e.g. from the onboard monitor).

        A new non-empty ``warning`` is sent once as STATUSTEXT (severity WARNING) and clears
        the battery health bit of SYS_STATUS while it stands; ``None`` clears it."""
        if not 0 <= remaining_pct <= 100:
            raise ValueError(f"remaining_pct must be within 0..100, got {remaining_pct}")
        with self._lock:
            if warning and warning != self.battery["warning"]:
                self._battery_pending_text = warning
            self.battery = {"remaining": int(round(remaining_pct)),
                            "voltage": self.battery["voltage"] if voltage is None else voltage,
                            "warning": warning or None}

    def _poll_battery_file(self, now: float) -> None:
        if self.battery_file is None or now < self._battery_next_poll:
            return
        self._battery_next_poll = now + 1.0
        try:
            mtime = self.battery_file.stat().st_mtime_ns
        except OSError:
            return  # not written yet
        if mtime == self._battery_mtime:
            return
        self._battery_mtime = mtime
        try:
            d = json.loads(self.battery_file.read_text())
            warning = d.get("warning")
            self.set_battery(float(d["remaining_pct"]),
                             None if d.get("voltage") is None else float(d["voltage"]),
                             None if warning is None else str(warning))
        except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
            self.stats["battery_file_errors"] += 1
            log.warning("%s: bad battery state (%s)", self.battery_file, exc)

    def statustext(self, text: str, severity: int = mavlink.MAV_SEVERITY_INFO) -> None:
        """Queue a STATUSTEXT (≤ 50 characters each; longer text is split)."""
        with self._lock:
            for i in range(0, max(len(text), 1), 50):
                self._statustext.append((severity, text[i:i + 50]))

    @property
    def mode_name(self) -> str:
        return MODE_NAMES[self.vehicle.mode]

    def snapshot(self) -> dict[str, Any]:
        """Thread-safe copy of the vehicle state (world frame)."""
        with self._lock:
            v = self.vehicle
            return {"t_s": self.t_sim, "mode": self.mode_name, "armed": v.armed,
                    "xy": v.heli.xy.copy(), "alt_m": v.heli.alt_m, "episode": self.episode,
                    "failsafe": self.failsafe_stage, "stats": dict(self.stats)}

    # -- link ------------------------------------------------------------------------------
    def _open(self) -> None:
        try:
            self.conn = mavutil.mavlink_connection(
                self.url, source_system=self.sysid, source_component=self.compid,
                dialect="common", robust_parsing=True)
        except Exception as exc:  # noqa: BLE001 - any connection error is bad input
            raise InputError(f"cannot open MAVLink {self.url!r}: {exc}") from None
        if self.signing_key is not None:
            self.conn.setup_signing(self.signing_key, sign_outgoing=True,
                                    allow_unsigned_callback=lambda _mav, _mid: True, link_id=0)
        if self.tlog_path is not None:
            self._tlog = TlogWriter(self.tlog_path)
            self.conn.mav.set_send_callback(self._on_send)
        self.running = True

    def _usec(self) -> int:
        return self._epoch_usec + int(self.t_sim * 1e6)

    def _on_send(self, msg: Any) -> None:
        if self._tlog is not None:
            self._tlog.write(self._usec(), msg.get_msgbuf())

    def _time_boot_ms(self) -> int:
        return int(round(self.t_sim * 1000)) & 0xFFFFFFFF

    # -- main loop -------------------------------------------------------------------------
    def _loop(self) -> None:
        try:
            self._new_episode()
            wall0 = time.monotonic()
            sim0 = self.t_sim
            fd = self.conn.port.fileno() if hasattr(self.conn, "port") else None
            while not self._stop.is_set():
                self._poll()
                now = time.monotonic()
                target = sim0 + (now - wall0) * self.speedup
                if self.duration_s is not None:
                    target = min(target, self.duration_s)
                self._advance_to(target)
                self._failsafe(now)
                self._poll_battery_file(now)
                self._send_periodic(now)
                if self.duration_s is not None and self.t_sim >= self.duration_s - 1e-9:
                    self.statustext("Simulation duration reached")
                    self._flush_text()
                    break
                if self.max_episodes is not None and self.episode >= self.max_episodes:
                    break
                if fd is not None:
                    select.select([fd], [], [], 0.01)
                else:
                    time.sleep(0.01)
        finally:
            self.running = False
            try:
                self._flush_text()
            except Exception:  # noqa: BLE001 - link may be gone on shutdown
                pass
            if self._tlog is not None:
                self._tlog.close()
            if self.conn is not None:
                try:
                    self.conn.close()
                except Exception:  # noqa: BLE001
                    pass

    def _advance_to(self, target: float) -> None:
        """Integrate the vehicle to simulated time ``target``; step the world on its grid."""
        phys_dt = min(0.1, self.config.dt_s / 4)
        while self.t_sim < target - 1e-9:
            if self.max_episodes is not None and self.episode >= self.max_episodes:
                return
            t_next_world = (self.k + 1) * self.config.dt_s + self._episode_t0
            h = min(phys_dt, target - self.t_sim, t_next_world - self.t_sim)
            with self._lock:
                self.vehicle.advance(h, self.t_sim + h)
                self.t_sim += h
                self._drain_vehicle_events()
            if self.t_sim >= t_next_world - 1e-9:
                self.t_sim = t_next_world  # exactly on the world-step grid
                self._world_step()

    # -- world -----------------------------------------------------------------------------
    def _new_episode(self) -> None:
        cfg = self.config
        self.episode += 1
        if self.max_episodes is not None and self.episode >= self.max_episodes:
            return
        tracks = self.source.tracks(self.episode)
        t_end = max(float(tr.t[-1]) for tr in tracks)
        self.n_steps = max(1, int(min(cfg.max_steps, math.ceil(t_end / cfg.dt_s - 1e-9))))
        self.world = World(tracks, cfg.dt_s, self.n_steps)
        self.k = 0
        self._episode_t0 = self.t_sim
        self.intercepted = np.zeros(self.world.n_targets, dtype=bool)
        self.ep_reward = 0.0
        self.callsigns = [f"TGT{i + 1:02d}" for i in range(self.world.n_targets)]
        with self._lock:
            if self.reset_position and self.episode > 0:
                self.vehicle.teleport(cfg.cell_centre(cfg.cell_of(cfg.agent_start)))
        self._last_world_xy = self.vehicle.heli.xy.copy()
        self.statustext(f"EPISODE {self.episode} start ({self.world.n_targets} targets)")
        for text in self.world.roster(self.episode).texts():
            self.statustext(text)
        if cfg.alert_network:
            for i, tr in enumerate(self.world.tracks):
                v = (tr.xy[1] - tr.xy[0]) / (tr.t[1] - tr.t[0])
                self._send_adsb(i, tr.xy[0], v, alert=True)
        self._report_targets()

    def _world_step(self) -> None:
        self.k += 1
        w = self.world
        xy, act = w.positions[self.k], w.active[self.k]
        heli = self.vehicle.heli.xy.copy()
        moved = min(2, int(round(math.dist(heli, self._last_world_xy) / self.config.cell_m)))
        self._last_world_xy = heli
        r, after = self.config.reward.evaluate(heli, xy, self.intercepted, act, moved)
        for i in np.flatnonzero(after & ~self.intercepted):
            self.statustext(f"{self.callsigns[i]} intercepted")
        self.intercepted = after
        self.ep_reward += float(r)
        self._report_targets()
        all_caught = bool(np.all(self.intercepted | ~w.active[self.k:].any(axis=0)))
        done = (self.k >= self.n_steps or not w.active[self.k:].any()
                or (self.config.reward.ends_when_all_intercepted and all_caught))
        if done:
            self.episode_rewards.append(self.ep_reward)
            self.statustext(f"EPISODE {self.episode} end reward {self.ep_reward:.0f}")
            self._new_episode()

    def _report_targets(self) -> None:
        """One world step's camera output: SYSTEM_TIME (the step's simulated time), then
        ADSB_VEHICLE + CAMERA_TRACKING_GEO_STATUS per target in view."""
        self._send("SYSTEM_TIME")
        w = self.world
        xy, act = w.positions[self.k], w.active[self.k]
        seen = self.camera.seen_mask(self.vehicle.heli.xy, xy, act)
        for i in np.flatnonzero(seen):
            self._send_adsb(i, xy[i], None, alert=False)
            self._send_tracking(xy[i])
        self.stats["targets_reported"] += int(seen.sum())

    def _send_adsb(self, i: int, xy: np.ndarray, v: np.ndarray | None, alert: bool) -> None:
        lat, lon = self.origin.to_geo(float(xy[0]), float(xy[1]))
        flags = (mavlink.ADSB_FLAGS_VALID_COORDS | mavlink.ADSB_FLAGS_VALID_CALLSIGN
                 | mavlink.ADSB_FLAGS_SIMULATED)
        hdg, hv = 0, 0
        if v is not None:
            flags |= mavlink.ADSB_FLAGS_VALID_VELOCITY | mavlink.ADSB_FLAGS_VALID_HEADING
            hv = int(min(65535, round(math.hypot(v[0], v[1]) * 100)))
            hdg = int(round(math.degrees(math.atan2(v[0], v[1])) % 360 * 100)) % 36000
        tid = self.world.track_ids[i]
        self.conn.mav.adsb_vehicle_send(
            icao_for(tid), int(lat * 1e7), int(lon * 1e7),
            mavlink.ADSB_ALTITUDE_TYPE_GEOMETRIC, int(self.origin.alt_m * 1000), hdg, hv, 0,
            self.callsigns[i].encode(), mavlink.ADSB_EMITTER_TYPE_POINT_OBSTACLE, 0, flags,
            1 if alert else 0)

    def _send_tracking(self, xy: np.ndarray) -> None:
        lat, lon = self.origin.to_geo(float(xy[0]), float(xy[1]))
        heli = self.vehicle.heli
        dist = math.sqrt(float(np.sum((xy - heli.xy) ** 2)) + heli.alt_m ** 2)
        nan = float("nan")
        self.conn.mav.camera_tracking_geo_status_send(
            mavlink.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE, int(lat * 1e7), int(lon * 1e7),
            float(self.origin.alt_m), 0.0, 0.0, nan, nan, nan, nan, float(dist), nan, nan)

    # -- receive ---------------------------------------------------------------------------
    def _poll(self) -> None:
        if isinstance(self.conn, mavutil.mavudp):
            self._poll_datagrams()
            return
        for _ in range(200):
            try:
                msg = self.conn.recv_match(blocking=False)
            except Exception as exc:  # noqa: BLE001 - a bad packet must never stop the loop
                self.stats["recv_errors"] += 1
                log.debug("receive error: %s", exc)
                continue
            if msg is None:
                return
            self._dispatch(msg)

    def _poll_datagrams(self) -> None:
        """UDP: parse each datagram on its own, so a corrupted or truncated frame can never
        swallow the frames of the next datagram (a byte-stream parser would)."""
        mav = self.conn.mav
        for _ in range(200):
            try:
                data = self.conn.recv()  # one datagram; keeps mavudp's peer bookkeeping
            except Exception as exc:  # noqa: BLE001
                self.stats["recv_errors"] += 1
                log.debug("receive error: %s", exc)
                return
            if not data:
                return
            msgs = []
            try:
                m = mav.parse_char(data)
                while m is not None:
                    msgs.append(m)
                    m = mav.parse_char(b"")
            except Exception as exc:  # noqa: BLE001
                self.stats["recv_errors"] += 1
                log.debug("parse error: %s", exc)
            if mav.buf_len() > 0:  # an incomplete frame at the end of the datagram
                self.stats["bad_packets"] += 1
            mav.buf = bytearray()
            mav.buf_index = 0
            mav.expected_length = mavlink.HEADER_LEN_V1 + 2
            for m in msgs:
                if m.get_type() != "BAD_DATA":
                    try:
                        self.conn.post_message(m)
                    except Exception:  # noqa: BLE001
                        self.stats["recv_errors"] += 1
                self._dispatch(m)

    def _dispatch(self, msg: Any) -> None:
        try:
            self._handle(msg)
        except Exception as exc:  # noqa: BLE001
            self.stats["handler_errors"] += 1
            log.warning("error handling %s: %s", msg.get_type(), exc)

    def _for_me(self, msg: Any) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        return ts in (0, self.sysid) and tc in (0, self.compid)

    def _handle(self, msg: Any) -> None:
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            self.stats["bad_packets"] += 1
            if self.stats["bad_packets"] <= 5 or self.stats["bad_packets"] % 100 == 0:
                log.warning("bad packet #%d: %s", self.stats["bad_packets"],
                         getattr(msg, "reason", ""))
            return
        if msg.get_srcSystem() == self.sysid and msg.get_srcComponent() == self.compid:
            return  # our own echo
        if self._tlog is not None:
            self._tlog.write(self._usec(), msg.get_msgbuf())
        self.stats[f"rx_{mtype}"] += 1
        if self.signing_key is not None and not msg.get_signed():
            has_sig = bool(msg.get_header().incompat_flags & mavlink.MAVLINK_IFLAG_SIGNED)
            self.stats["rejected_badsig" if has_sig else "rejected_unsigned"] += 1
            if mtype in ("COMMAND_LONG", "COMMAND_INT") and self._for_me(msg):
                self._ack(msg.command, DENIED, msg)
            n = self.stats["rejected_badsig"] + self.stats["rejected_unsigned"]
            if n == 1 or n % 50 == 0:
                self.statustext(f"Rejected {n} unsigned/badly signed msgs",
                                mavlink.MAV_SEVERITY_WARNING)
            return
        handler = getattr(self, f"_on_{mtype.lower()}", None)
        if handler is None:
            return
        if mtype != "HEARTBEAT" and not self._for_me(msg):
            return
        with self._lock:
            handler(msg)

    def _on_heartbeat(self, msg: Any) -> None:
        if msg.type == mavlink.MAV_TYPE_GCS:
            now = time.monotonic()
            self.gcs_last_hb = now
            if self.failsafe_stage:
                self.statustext("GCS failsafe cleared", mavlink.MAV_SEVERITY_NOTICE)
                self.failsafe_stage = ""

    def _ack(self, command: int, result: int, msg: Any) -> None:
        self.conn.mav.command_ack_send(command, result, 0, 0, msg.get_srcSystem(),
                                       msg.get_srcComponent())
        self.stats[f"ack_{result}"] += 1

    def _on_set_mode(self, msg: Any) -> None:
        if not msg.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            result = UNSUPPORTED
        else:
            result = self._set_mode(int(msg.custom_mode))
        self._ack(mavlink.MAVLINK_MSG_ID_SET_MODE, result, msg)  # as ArduPilot does

    def _set_mode(self, mode: int) -> int:
        result = self.vehicle.set_mode(mode)
        if result == ACCEPTED:
            self.failsafe_stage = "" if mode != RTL else self.failsafe_stage
        return result

    def _on_command_long(self, msg: Any) -> None:
        p = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6,
             msg.param7]
        self._ack(msg.command, self._command(msg.command, p, msg, frame=None), msg)
        self._run_deferred()

    def _run_deferred(self) -> None:
        """Messages a command asked for go out after its COMMAND_ACK."""
        pending, self._deferred = self._deferred, []
        for fn in pending:
            fn()

    def _on_command_int(self, msg: Any) -> None:
        p = [msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z]
        if msg.command == mavlink.MAV_CMD_DO_REPOSITION:
            result = self._reposition(msg)
        else:
            result = self._command(msg.command, p, msg, frame=msg.frame)
        self._ack(msg.command, result, msg)
        self._run_deferred()

    def _command(self, cmd: int, p: list[float], msg: Any, frame: int | None) -> int:
        v = self.vehicle
        if cmd == mavlink.MAV_CMD_DO_SET_MODE:
            if not int(p[0]) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return UNSUPPORTED
            return self._set_mode(int(p[1]))
        if cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            return v.arm(p[0] > 0.5, force=int(p[1]) == FORCE_MAGIC)
        if cmd == mavlink.MAV_CMD_NAV_TAKEOFF:
            return v.takeoff(float(p[6]))
        if cmd == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return self._set_mode(RTL)
        if cmd == mavlink.MAV_CMD_NAV_LAND:
            return self._set_mode(LAND)
        if cmd == mavlink.MAV_CMD_DO_CHANGE_SPEED:
            ok = p[1] > 0 and self.params.set("WPNAV_SPEED", p[1] * 100.0)
            v.apply_params()
            return ACCEPTED if ok else DENIED
        if cmd == mavlink.MAV_CMD_GET_HOME_POSITION:
            self._deferred.append(lambda: self._send("HOME_POSITION"))
            return ACCEPTED
        if cmd == mavlink.MAV_CMD_REQUEST_MESSAGE:
            if not self._can_send_id(int(p[0])):
                return UNSUPPORTED
            self._deferred.append(lambda: self._send_by_id(int(p[0])))
            return ACCEPTED
        if cmd == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._deferred.append(self._send_autopilot_version)
            return ACCEPTED
        if cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._set_interval(int(p[0]), float(p[1]))
        if cmd == mavlink.MAV_CMD_DO_REPOSITION:
            return UNSUPPORTED  # only as COMMAND_INT (as ArduPilot)
        return UNSUPPORTED

    def _reposition(self, msg: Any) -> int:
        frames = (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT,
                  mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
        if msg.frame not in frames:
            return UNSUPPORTED
        v = self.vehicle
        if v.mode != GUIDED:
            if not int(msg.param2) & mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE:
                return FAILED
            if not v.flying:
                return FAILED
            v.set_mode(GUIDED)
        xy = None
        if msg.x != 0 or msg.y != 0:
            xy = np.array(self.origin.to_local(msg.x / 1e7, msg.y / 1e7))
        alt = None if not math.isfinite(msg.z) else self._alt_above_home(msg.frame, msg.z)
        result = v.goto(xy, alt)
        if result == ACCEPTED and msg.param1 > 0:
            self.params.set("WPNAV_SPEED", msg.param1 * 100.0)
            v.apply_params()
        return result

    def _alt_above_home(self, frame: int, z: float) -> float:
        if frame in (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT):
            return z - self.origin.alt_m  # AMSL → above home (home at the origin altitude)
        return z

    def _on_set_position_target_local_ned(self, msg: Any) -> None:
        v = self.vehicle
        m = msg.type_mask
        pos_used = (m & 0b111) != 0b111
        vel_used = (m & 0b111000) != 0b111000
        frame = msg.coordinate_frame
        heli = v.heli
        if frame not in (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_OFFSET_NED,
                         mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED):
            self.stats["setpoint_bad_frame"] += 1
            return
        body = frame in (mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED)
        relative = frame != mavlink.MAV_FRAME_LOCAL_NED
        c, s = math.cos(heli.yaw), math.sin(heli.yaw)

        def to_ne(a: float, b: float) -> tuple[float, float]:
            # body (forward, right) → (north, east), rotated by yaw (ArduCopter body frames)
            return (a * c - b * s, a * s + b * c) if body else (a, b)

        if pos_used:
            px = 0.0 if m & 1 else msg.x
            py = 0.0 if m & 2 else msg.y
            n, e = to_ne(px, py)
            if relative:
                xy = heli.xy + np.array([e, n])
                alt = None if m & 4 else heli.alt_m - msg.z
            else:
                xy = np.array([heli.xy[0] if m & 2 else e, heli.xy[1] if m & 1 else n])
                alt = None if m & 4 else -msg.z
            result = v.goto(xy, alt)
        elif vel_used:
            n, e = to_ne(0.0 if m & 8 else msg.vx, 0.0 if m & 16 else msg.vy)
            result = v.velocity(np.array([e, n]), self.t_sim)
        else:
            self.stats["setpoint_ignored"] += 1
            return
        if result == ACCEPTED and not (m & 1024) and math.isfinite(msg.yaw):
            heli.yaw = float(msg.yaw)
        self.stats["setpoint_accepted" if result == ACCEPTED else "setpoint_rejected"] += 1

    def _on_mission_item_int(self, msg: Any) -> None:
        self._mission_item(msg, msg.x / 1e7, msg.y / 1e7)

    def _on_mission_item(self, msg: Any) -> None:
        self._mission_item(msg, float(msg.x), float(msg.y))

    def _mission_item(self, msg: Any, lat: float, lon: float) -> None:
        mt = getattr(msg, "mission_type", 0)
        if msg.current == 2 and msg.command == mavlink.MAV_CMD_NAV_WAYPOINT:
            xy = np.array(self.origin.to_local(lat, lon))
            alt = self._alt_above_home(msg.frame, float(msg.z))
            ok = self.vehicle.goto(xy, alt) == ACCEPTED
            res = mavlink.MAV_MISSION_ACCEPTED if ok else mavlink.MAV_MISSION_ERROR
        else:
            res = mavlink.MAV_MISSION_UNSUPPORTED
        self.conn.mav.mission_ack_send(msg.get_srcSystem(), msg.get_srcComponent(), res, mt)

    def _on_mission_request_list(self, msg: Any) -> None:
        self.conn.mav.mission_count_send(msg.get_srcSystem(), msg.get_srcComponent(), 0,
                                         getattr(msg, "mission_type", 0))

    def _on_mission_count(self, msg: Any) -> None:
        res = (mavlink.MAV_MISSION_ACCEPTED if msg.count == 0
               else mavlink.MAV_MISSION_UNSUPPORTED)
        self.conn.mav.mission_ack_send(msg.get_srcSystem(), msg.get_srcComponent(), res,
                                       getattr(msg, "mission_type", 0))

    def _on_mission_clear_all(self, msg: Any) -> None:
        self.conn.mav.mission_ack_send(msg.get_srcSystem(), msg.get_srcComponent(),
                                       mavlink.MAV_MISSION_ACCEPTED,
                                       getattr(msg, "mission_type", 0))

    def _on_param_request_list(self, msg: Any) -> None:
        for i, name in enumerate(self.params.names):
            self._send_param(name, i)

    def _on_param_request_read(self, msg: Any) -> None:
        names = self.params.names
        name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
        if msg.param_index >= 0:
            if msg.param_index < len(names):
                self._send_param(names[msg.param_index], msg.param_index)
        elif name in self.params:
            self._send_param(name, names.index(name))

    def _on_param_set(self, msg: Any) -> None:
        name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
        if name not in self.params:
            self.stats["param_unknown"] += 1
            return
        if not self.params.set(name, float(msg.param_value)):
            self.stats["param_rejected"] += 1
            self.statustext(f"Param {name} rejected: out of range", mavlink.MAV_SEVERITY_WARNING)
        self.vehicle.apply_params()
        self._send_param(name, self.params.names.index(name))

    def _send_param(self, name: str, index: int) -> None:
        self.conn.mav.param_value_send(name.encode(), float(self.params[name]),
                                       mavlink.MAV_PARAM_TYPE_REAL32, len(self.params.names),
                                       index)

    def _on_file_transfer_protocol(self, msg: Any) -> None:
        payload = bytes(msg.payload)
        if len(payload) < 12:
            self.stats["ftp_malformed"] += 1
            return
        seq, session, opcode = struct.unpack_from("<HBB", payload, 0)
        if opcode in (FTP_ACK, FTP_NAK):
            return
        reply = bytearray(251)
        struct.pack_into("<HBBBBBBI", reply, 0, (seq + 1) & 0xFFFF, session, FTP_NAK, 1,
                         opcode, 0, 0, 0)
        reply[12] = FTP_ERR_UNKNOWN_COMMAND
        self.stats["ftp_nak"] += 1
        self.conn.mav.file_transfer_protocol_send(0, msg.get_srcSystem(),
                                                  msg.get_srcComponent(), list(reply))

    # -- failsafe --------------------------------------------------------------------------
    def _failsafe(self, now: float) -> None:
        """GCS heartbeat failsafe: after FS_GCS_TIMEOUT s of silence (only once a GCS has
        been seen, as ArduCopter) hover for ``failsafe_hover_s``, then RTL."""
        if not self.params["FS_GCS_ENABLE"] or self.gcs_last_hb is None:
            return
        with self._lock:
            v = self.vehicle
            silent = now - self.gcs_last_hb
            if not self.failsafe_stage:
                if silent > self.params["FS_GCS_TIMEOUT"] and v.flying and v.mode not in (
                        RTL, LAND):
                    self.failsafe_stage = "hover"
                    self._failsafe_t = now
                    v.hover()
                    self.statustext(f"GCS failsafe: no heartbeat {silent:.1f}s, hovering",
                                    mavlink.MAV_SEVERITY_CRITICAL)
            elif self.failsafe_stage == "hover" and now - self._failsafe_t >= self.failsafe_hover_s:
                self.failsafe_stage = "rtl"
                v.set_mode(RTL)
                self.statustext("GCS failsafe: RTL", mavlink.MAV_SEVERITY_CRITICAL)

    # -- telemetry -------------------------------------------------------------------------
    def _drain_vehicle_events(self) -> None:
        for sev, text in self.vehicle.events:
            self.statustext(text, sev)
        self.vehicle.events.clear()

    def _flush_text(self) -> None:
        with self._lock:
            pending, self._statustext = self._statustext, []
            if self._battery_pending_text:
                pending.append((mavlink.MAV_SEVERITY_WARNING,
                                self._battery_pending_text[:50]))
                self._battery_pending_text = None
        for sev, text in pending:
            self.conn.mav.statustext_send(sev, text.encode())

    def _send_periodic(self, now: float) -> None:
        self._flush_text()
        for name, hz in self.rates_hz.items():
            if hz <= 0:
                continue
            due = self._next_send.get(name, 0.0)
            if now >= due:
                self._send(name)
                self._next_send[name] = max(due + 1.0 / hz, now) if due else now + 1.0 / hz

    def _set_interval(self, msgid: int, interval_us: float) -> int:
        name = self._name_for_id(msgid)
        if name is None or name not in DEFAULT_RATES_HZ:
            return UNSUPPORTED
        if interval_us == -1:
            self.rates_hz[name] = 0.0
        elif interval_us == 0:
            self.rates_hz[name] = DEFAULT_RATES_HZ[name]
        elif interval_us > 0:
            self.rates_hz[name] = min(50.0, 1e6 / interval_us)
            self._next_send[name] = 0.0
        else:
            return DENIED
        return ACCEPTED

    @staticmethod
    def _name_for_id(msgid: int) -> str | None:
        cls = mavlink.mavlink_map.get(msgid)
        return None if cls is None else cls.msgname

    def _can_send_id(self, msgid: int) -> bool:
        name = self._name_for_id(msgid)
        return name in DEFAULT_RATES_HZ or name == "AUTOPILOT_VERSION"

    def _send_by_id(self, msgid: int) -> bool:
        name = self._name_for_id(msgid)
        if name in DEFAULT_RATES_HZ:
            self._send(name)
            return True
        if name == "AUTOPILOT_VERSION":
            self._send_autopilot_version()
            return True
        return False

    def _send_autopilot_version(self) -> None:
        caps = (mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2)
        self.conn.mav.autopilot_version_send(caps, 0x01000000, 0, 0, 0, [0] * 8, [0] * 8,
                                             [0] * 8, 0, 0, self.sysid)

    def _send(self, name: str) -> None:
        with self._lock:
            self._send_locked(name)

    def _send_locked(self, name: str) -> None:
        mav = self.conn.mav
        v = self.vehicle
        h = v.heli
        tb = self._time_boot_ms()
        lat, lon = self.origin.to_geo(float(h.xy[0]), float(h.xy[1]))
        if name == "HEARTBEAT":
            base = (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                    | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
                    | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED)
            if v.armed:
                base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            state = (mavlink.MAV_STATE_CRITICAL if self.failsafe_stage
                     else mavlink.MAV_STATE_ACTIVE if v.armed else mavlink.MAV_STATE_STANDBY)
            mav.heartbeat_send(mavlink.MAV_TYPE_HELICOPTER, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                               base, v.mode, state)
        elif name == "SYS_STATUS":
            bat = self.battery
            sensors = SENSORS | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY \
                | mavlink.MAV_SYS_STATUS_GEOFENCE
            health = SENSORS
            if not bat["warning"]:
                health |= mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
            if v.inside_fence(h.xy):
                health |= mavlink.MAV_SYS_STATUS_GEOFENCE
            mav.sys_status_send(sensors, sensors, health, 100, int(bat["voltage"] * 1000), -1,
                                bat["remaining"], 0, 0, 0, 0, 0, 0)
        elif name == "LOCAL_POSITION_NED":
            mav.local_position_ned_send(tb, float(h.xy[1]), float(h.xy[0]), -h.alt_m,
                                        float(h.vel_xy[1]), float(h.vel_xy[0]), -h.vz_ms)
        elif name == "GLOBAL_POSITION_INT":
            mav.global_position_int_send(
                tb, int(lat * 1e7), int(lon * 1e7),
                int((self.origin.alt_m + h.alt_m) * 1000), int(h.alt_m * 1000),
                int(h.vel_xy[1] * 100), int(h.vel_xy[0] * 100), int(-h.vz_ms * 100),
                int(math.degrees(h.yaw) % 360 * 100))
        elif name == "ATTITUDE":
            speed = float(np.hypot(*h.vel_xy))
            mav.attitude_send(tb, 0.0, -min(0.35, 0.02 * speed), h.yaw, 0.0, 0.0, 0.0)
        elif name == "VFR_HUD":
            speed = float(np.hypot(*h.vel_xy))
            mav.vfr_hud_send(speed, speed, int(math.degrees(h.yaw) % 360),
                             50 if v.armed else 0, float(self.origin.alt_m + h.alt_m), h.vz_ms)
        elif name == "GPS_RAW_INT":
            mav.gps_raw_int_send(int(self.t_sim * 1e6), mavlink.GPS_FIX_TYPE_3D_FIX,
                                 int(lat * 1e7), int(lon * 1e7),
                                 int((self.origin.alt_m + h.alt_m) * 1000), 80, 120,
                                 int(np.hypot(*h.vel_xy) * 100), 65535, 14)
        elif name == "GPS_GLOBAL_ORIGIN":
            mav.gps_global_origin_send(int(self.origin.lat_deg * 1e7),
                                       int(self.origin.lon_deg * 1e7),
                                       int(self.origin.alt_m * 1000), self._usec())
        elif name == "SYSTEM_TIME":
            mav.system_time_send(self._usec(), tb)
        elif name == "HOME_POSITION":
            hl, ho = self.origin.to_geo(float(v.home_xy[0]), float(v.home_xy[1]))
            mav.home_position_send(int(hl * 1e7), int(ho * 1e7), int(self.origin.alt_m * 1000),
                                   float(v.home_xy[1]), float(v.home_xy[0]), 0.0,
                                   [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, int(self.t_sim * 1e6))
        elif name == "BATTERY_STATUS":
            bat = self.battery
            mv = int(bat["voltage"] * 1000)
            cells = [min(mv, 65534)] + [65535] * 9
            rem = bat["remaining"]
            state = (mavlink.MAV_BATTERY_CHARGE_STATE_CRITICAL if rem < 10
                     else mavlink.MAV_BATTERY_CHARGE_STATE_LOW if rem < 25 or bat["warning"]
                     else mavlink.MAV_BATTERY_CHARGE_STATE_OK)
            mav.battery_status_send(0, mavlink.MAV_BATTERY_FUNCTION_ALL,
                                    mavlink.MAV_BATTERY_TYPE_NIMH, 32767, cells, -1, -1, -1,
                                    rem, 0, state)
        self.stats[f"tx_{name}"] += 1


__all__ = ["HeliSim", "load_signing_key", "icao_for", "DEFAULT_URL", "GeoOrigin",
           "LAND", "MODE_NAMES"]
