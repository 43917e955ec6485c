"""What a :class:`~firmware_sim.heli.sim.HeliSim` simulates and how it speaks, in four small
frozen groups: the world and its run limits, the flight and failsafe behaviour, the link, and
the telemetry streams. Bad values raise :class:`~kestrel.cli.InputError` (one-line message).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

from kestrel.cli import InputError
from kestrel.geo import GeoOrigin
from kestrel.mavlink.signing import check_signing_key

#: Telemetry streams and their default rates (Hz, wall clock). HOME_POSITION and
#: GPS_GLOBAL_ORIGIN are slow: they change rarely and are asked for when needed.
DEFAULT_RATES_HZ: Mapping[str, float] = MappingProxyType({
    "HEARTBEAT": 1.0, "SYS_STATUS": 1.0, "GPS_RAW_INT": 1.0, "BATTERY_STATUS": 1.0,
    "LOCAL_POSITION_NED": 4.0, "GLOBAL_POSITION_INT": 4.0, "ATTITUDE": 4.0, "VFR_HUD": 2.0,
    "HOME_POSITION": 0.2, "GPS_GLOBAL_ORIGIN": 0.2,
})

#: how many times each world step's datagram is sent by default
#: (:mod:`firmware_sim.heli.episodes`; a value chosen here, the thesis has no link)
STEP_COPIES = 3


@dataclass(frozen=True)
class WorldConfig:
    """The simulated world and how long it runs.

    info : "full" | "partial" | None (scenario default) — the camera radius, as MissionEnv;
    origin : geodetic origin of the world frame (GPS_GLOBAL_ORIGIN);
    episodes : stop after this many episodes (None = no limit);
    duration_s : stop after this much *simulated* time (None = no limit);
    reset_position : teleport to the scenario start at each new episode (as the lockstep
        environment and the thesis's episodes do)."""

    info: str | None = None
    origin: GeoOrigin = field(default_factory=GeoOrigin)
    episodes: int | None = None
    duration_s: float | None = None
    reset_position: bool = True

    def __post_init__(self) -> None:
        if self.duration_s is not None and not self.duration_s > 0:
            raise InputError(f"--duration must be > 0, got {self.duration_s}")
        if self.episodes is not None and self.episodes < 1:
            raise InputError(f"--episodes must be >= 1, got {self.episodes}")


@dataclass(frozen=True)
class FlightConfig:
    """How the helicopter starts and reacts to a silent ground station.

    airborne : start armed and hovering at the scenario altitude in STABILIZE; False =
        disarmed on the ground (arm, GUIDED, NAV_TAKEOFF first);
    gcs_timeout_s : initial FS_GCS_TIMEOUT (wall seconds, ArduCopter's range 2..120);
    failsafe_hover_s : wall seconds of hover between the failsafe and RTL (ArduCopter goes
        straight to RTL; the hover lets a ground station that only blinked take over again —
        a value chosen here, the thesis has no failsafe)."""

    airborne: bool = True
    gcs_timeout_s: float = 5.0
    failsafe_hover_s: float = 3.0

    def __post_init__(self) -> None:
        if not 2.0 <= self.gcs_timeout_s <= 120.0:
            raise InputError(f"gcs timeout must be within 2..120 s, got {self.gcs_timeout_s}")


@dataclass(frozen=True)
class LinkConfig:
    """The vehicle's end of the MAVLink link.

    signing_key : 32-byte MAVLink 2 signing key, or None (no signing);
    tlog : path of a .tlog recording of the link (both directions), or None;
    sysid, compid : MAVLink ids of the vehicle (1, 1);
    allow_non_loopback : accept a connection string off the loopback interface
        (:func:`kestrel.mavlink.connection.check_url`; ``--allow-non-loopback``);
    step_copies : how many times each world step's datagram is sent
        (:mod:`firmware_sim.heli.episodes`; 1 = once)."""

    signing_key: bytes | None = None
    tlog: str | os.PathLike[str] | None = None
    sysid: int = 1
    compid: int = 1
    allow_non_loopback: bool = False
    step_copies: int = STEP_COPIES

    def __post_init__(self) -> None:
        check_signing_key(self.signing_key)
        if not 1 <= self.step_copies <= 5:
            raise InputError(f"step copies must be within 1..5, got {self.step_copies}")


@dataclass(frozen=True)
class TelemetryConfig:
    """Telemetry streams and the battery source.

    rates_hz : overrides of :data:`DEFAULT_RATES_HZ` (changeable later with
        MAV_CMD_SET_MESSAGE_INTERVAL);
    battery_file : JSON file ``{"remaining_pct": 80, "voltage": 15.9, "warning": null}``
        polled once a (wall) second — how another process (the onboard battery monitor)
        feeds BATTERY_STATUS; write it atomically (temp file + rename)."""

    rates_hz: Mapping[str, float] = field(default_factory=dict)
    battery_file: str | os.PathLike[str] | None = None

    def __post_init__(self) -> None:
        unknown = sorted(set(self.rates_hz) - set(DEFAULT_RATES_HZ))
        if unknown:
            raise InputError(f"no telemetry stream {', '.join(unknown)} "
                             f"(streams: {', '.join(DEFAULT_RATES_HZ)})")
