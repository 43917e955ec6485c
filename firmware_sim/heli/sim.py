"""The simulated helicopter and its world behind a real MAVLink 2 endpoint.

:class:`HeliSim` puts the parts together and runs them in one loop: the link
(:mod:`~firmware_sim.heli.endpoint`), the handlers of what the ground station sends
(:mod:`~firmware_sim.heli.commands`, :mod:`~firmware_sim.heli.guidance`,
:mod:`~firmware_sim.heli.microservices`, in one dispatch table), the telemetry streams
(:mod:`~firmware_sim.heli.telemetry`), the GCS failsafe (:mod:`~firmware_sim.heli.failsafe`),
the battery (:mod:`~firmware_sim.heli.battery`) and the world's episodes
(:mod:`~firmware_sim.heli.episodes`). MAVLink 2, ``common`` dialect, system 1 component 1,
by default sending to ``udpout:127.0.0.1:14550``; ArduCopter conventions so MAVProxy and
other ground stations drive it unmodified.

Time: simulated time advances ``speedup`` × wall time (:mod:`~firmware_sim.heli.context`).
"""

from __future__ import annotations

import math
import threading
import time
from typing import Any

from firmware_sim.heli.battery import BatteryFile, BatteryState
from firmware_sim.heli.commands import Commands
from firmware_sim.heli.config import FlightConfig, LinkConfig, TelemetryConfig, WorldConfig
from firmware_sim.heli.context import HeliContext
from firmware_sim.heli.endpoint import Endpoint
from firmware_sim.heli.episodes import Episodes
from firmware_sim.heli.failsafe import GcsFailsafe
from firmware_sim.heli.guidance import Guidance
from firmware_sim.heli.microservices import Microservices
from firmware_sim.heli.params import ParamStore, default_params
from firmware_sim.heli.telemetry import Telemetry
from firmware_sim.heli.vehicle import MODE_NAMES, Vehicle
from firmware_sim.world.episodes import load_mission
from kestrel.cli import InputError
from kestrel.mavlink import DEFAULT_VEHICLE_URL, events
from kestrel.mavlink.dialect import mavlink
from kestrel.mavlink.dispatch import Dispatch


class HeliSim:
    """Simulated helicopter + world with a MAVLink endpoint.

    Parameters
    ----------
    scenario : "corridor" | "blocks" | "city" | "tracks:FILE" (or a ScenarioSpec)
    seed : world seed (episode e's targets from ``default_rng([seed, e])``)
    mavlink_url : pymavlink connection string (default ``udpout:127.0.0.1:14550``)
    speedup : simulated seconds per wall second (> 0)
    world : :class:`~firmware_sim.heli.config.WorldConfig` (camera information, geodetic
        origin, episode and duration limits, position reset)
    flight : :class:`~firmware_sim.heli.config.FlightConfig` (airborne start, GCS failsafe)
    link : :class:`~firmware_sim.heli.config.LinkConfig` (signing key, tlog, MAVLink ids)
    telemetry : :class:`~firmware_sim.heli.config.TelemetryConfig` (stream rates, battery
        file)

    Attributes
    ----------
    stats : counters of the link (``rx_*``, ``tx_*``, ``bad_packets``, ``rejected_*``,
        ``setpoint_*``, ``battery_file_errors`` …)
    """

    def __init__(self, scenario: Any = "blocks", seed: int = 0,
                 mavlink_url: str = DEFAULT_VEHICLE_URL, *, speedup: float = 1.0,
                 world: WorldConfig | None = None, flight: FlightConfig | None = None,
                 link: LinkConfig | None = None,
                 telemetry: TelemetryConfig | None = None) -> None:
        if not speedup > 0:
            raise InputError(f"--speedup must be > 0, got {speedup}")
        world = world or WorldConfig()
        flight = flight or FlightConfig()
        link = link or LinkConfig()
        telemetry = telemetry or TelemetryConfig()
        self.config, self.source = load_mission(scenario, seed, world.info)
        cfg = self.config
        self.seed = seed
        self.speedup = float(speedup)
        self.duration_s = world.duration_s
        self.origin = world.origin
        self.url = mavlink_url
        params = ParamStore(default_params(math.ceil(cfg.speed_limit_ms * 100.0), link.sysid))
        params.set("FS_GCS_TIMEOUT", flight.gcs_timeout_s)
        margin = max(cfg.cell_m, 100.0)
        x0, y0, x1, y1 = cfg.bounds
        self.fence = (x0 - margin, y0 - margin, x1 + margin, y1 + margin)
        start = cfg.cell_centre(cfg.cell_of(cfg.agent_start))
        vehicle = Vehicle(start, params, airborne=flight.airborne, altitude_m=cfg.altitude_m,
                          fence=self.fence)
        ctx = self.ctx = HeliContext(vehicle, params, world.origin, int(link.sysid),
                                     int(link.compid))
        self.stats = ctx.stats
        self.battery = BatteryState(ctx.lock)
        self._battery_file = (None if telemetry.battery_file is None
                              else BatteryFile(telemetry.battery_file, self.battery, ctx.stats))
        self.failsafe = GcsFailsafe(ctx, flight.failsafe_hover_s)
        self.telemetry = Telemetry(ctx, telemetry.rates_hz, self.battery, self.failsafe)
        guidance = Guidance(ctx)
        self.commands = Commands(ctx, self.telemetry, guidance, self.failsafe)
        self._dispatch = Dispatch({"HEARTBEAT": self.failsafe.on_heartbeat,
                                   **self.commands.handlers(), **guidance.handlers(),
                                   **Microservices(ctx).handlers()})
        self.endpoint = Endpoint(ctx, mavlink_url, link)
        self.endpoint.bind(self._handle, self.commands.on_rejected)
        self.episodes = Episodes(ctx, cfg, self.source, world, self.telemetry,
                                 link.step_copies)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.running = False

    # -- public API ------------------------------------------------------------------------
    def open(self) -> HeliSim:
        """Open the MAVLink link (and tlog) now; ``start``/``run`` do it if needed.
        Raises :class:`InputError` for a connection string pymavlink cannot open."""
        if not self.endpoint.is_open:
            self.endpoint.open()
            self.running = True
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
        self.battery.set(remaining_pct, voltage, warning)

    def statustext(self, text: str, severity: int = mavlink.MAV_SEVERITY_INFO) -> None:
        """Queue a STATUSTEXT (≤ 50 characters each; longer text is split)."""
        self.ctx.texts.put(text, severity)

    # -- state -----------------------------------------------------------------------------
    @property
    def vehicle(self) -> Vehicle:
        return self.ctx.vehicle

    @property
    def params(self) -> ParamStore:
        return self.ctx.params

    @property
    def t_sim(self) -> float:
        """Simulated time (s)."""
        return self.ctx.clock.t_s

    @property
    def mode_name(self) -> str:
        return MODE_NAMES[self.ctx.vehicle.mode]

    @property
    def rates_hz(self) -> dict[str, float]:
        """Current telemetry rates (Hz) by message name."""
        return self.telemetry.rates_hz

    @property
    def world(self) -> Any:
        """The current episode's :class:`~firmware_sim.world.world.World`."""
        return self.episodes.world

    @property
    def episode(self) -> int:
        return self.episodes.episode

    @property
    def episode_rewards(self) -> list[float]:
        """The vehicle's totals of the finished episodes (true world)."""
        return self.episodes.episode_rewards

    @property
    def gcs_last_hb(self) -> float | None:
        """Wall time of the last valid ground-station HEARTBEAT (None before one)."""
        return self.failsafe.last_heartbeat

    @property
    def failsafe_stage(self) -> str:
        """"" | "hover" | "rtl" (:mod:`~firmware_sim.heli.failsafe`)."""
        return self.failsafe.stage

    def snapshot(self) -> dict[str, Any]:
        """Thread-safe copy of the vehicle state (world frame)."""
        with self.ctx.lock:
            v = self.ctx.vehicle
            return {"t_s": self.t_sim, "mode": self.mode_name, "armed": v.armed,
                    "xy": v.heli.xy.copy(), "alt_m": v.heli.alt_m, "episode": self.episode,
                    "failsafe": self.failsafe_stage, "stats": dict(self.stats)}

    # -- loop ------------------------------------------------------------------------------
    def _handle(self, msg: Any) -> None:
        mtype = msg.get_type()
        if mtype not in self._dispatch:
            return
        if mtype != "HEARTBEAT" and not self.ctx.addressed_to_us(msg):
            return
        with self.ctx.lock:
            self._dispatch(msg)

    def _loop(self) -> None:
        try:
            self.episodes.new_episode()
            wall0, sim0 = time.monotonic(), self.t_sim
            while not self._stop.is_set() and self._tick(wall0, sim0):
                self.endpoint.idle(0.01)
        finally:
            self.running = False
            try:
                self.episodes.send_echoes(flush=True)
                self.telemetry.flush_text()
            except Exception:  # noqa: BLE001 - link may be gone on shutdown
                pass
            self.endpoint.close()

    def _tick(self, wall0: float, sim0: float) -> bool:
        """One pass of the loop; False once the run's duration or episodes are reached."""
        self.episodes.send_echoes()  # one more copy of the recent step datagrams
        self.endpoint.poll()
        now = time.monotonic()
        target = sim0 + (now - wall0) * self.speedup
        if self.duration_s is not None:
            target = min(target, self.duration_s)
        self.episodes.advance_to(target)
        self.failsafe.check(now)
        if self._battery_file is not None:
            self._battery_file.poll(now)
        self.telemetry.send_periodic(now)
        if self.duration_s is not None and self.t_sim >= self.duration_s - 1e-9:
            self.statustext(events.DURATION_REACHED())
            self.telemetry.flush_text()
            return False
        return not self.episodes.finished


__all__ = ["HeliSim", "WorldConfig", "FlightConfig", "LinkConfig", "TelemetryConfig"]
