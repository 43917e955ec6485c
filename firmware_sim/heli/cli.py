"""``firmware-sim heli``: the simulated helicopter and its world behind a MAVLink 2 endpoint.

Example::

    firmware-sim heli --scenario blocks --speedup 5 --tlog logs/heli.tlog
    mavproxy.py --master=udpin:127.0.0.1:14550 --no-state     # in another terminal

Signing key file (``--signing-key-file``): 64 hexadecimal digits (the 32-byte key; whitespace
ignored) or exactly 32 raw bytes.
"""

from __future__ import annotations

import argparse
import logging
import math
import signal
import sys

from kestrel.cli import InputError, common_options
from kestrel.loopback import add_allow_argument
from kestrel.mavlink import DEFAULT_VEHICLE_URL


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``heli`` to ``sub``."""
    p = sub.add_parser(
        "heli", parents=[common_options()],
        help="simulated helicopter + targets over MAVLink 2",
        description=__doc__.split("\n\n")[0].split(": ", 1)[1],
        epilog="signing key file: 64 hex digits or 32 raw bytes")
    p.add_argument("--scenario", required=True,
                   help="corridor | blocks | city | tracks:FILE (CSV track_id,t_s,x_m,y_m)")
    p.add_argument("--seed", type=int, default=0, help="world seed (default 0)")
    p.add_argument("--mavlink", default=DEFAULT_VEHICLE_URL,
                   help=f"pymavlink connection (default {DEFAULT_VEHICLE_URL})")
    add_allow_argument(p)
    p.add_argument("--signing-key-file", help="MAVLink 2 signing key (64 hex digits or 32 bytes)")
    p.add_argument("--tlog", help="record the link to this .tlog")
    p.add_argument("--speedup", type=float, default=1.0,
                   help="simulated seconds per wall second (default 1)")
    p.add_argument("--duration", type=float, help="stop after this many simulated seconds")
    p.add_argument("--episodes", type=int, help="stop after this many episodes")
    p.add_argument("--info", choices=("full", "partial"),
                   help="camera: full information (r_obs = inf) or partial (scenario default)")
    p.add_argument("--origin", default="42.3601,-71.0589,10",
                   help="geodetic origin LAT,LON[,ALT_M] of the world frame")
    p.add_argument("--start", choices=("airborne", "landed"), default="airborne",
                   help="start hovering, armed, in STABILIZE (default) or disarmed on the ground")
    p.add_argument("--gcs-timeout", type=float, default=5.0,
                   help="FS_GCS_TIMEOUT: seconds without GCS heartbeat before failsafe")
    p.add_argument("--battery-file",
                   help="JSON battery state {remaining_pct, voltage, warning} polled each second")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from firmware_sim.heli.sim import (
        FlightConfig,
        HeliSim,
        LinkConfig,
        TelemetryConfig,
        WorldConfig,
    )
    from kestrel.geo import GeoOrigin
    from kestrel.mavlink.signing import read_signing_key

    if not (math.isfinite(args.speedup) and args.speedup > 0):
        raise InputError(f"--speedup must be a positive number, got {args.speedup}")
    try:
        origin = GeoOrigin.parse(args.origin)
    except ValueError as exc:
        raise InputError(f"--origin: {exc}") from None
    if not 2 <= args.gcs_timeout <= 120:
        raise InputError("--gcs-timeout must be within 2..120 s (FS_GCS_TIMEOUT range)")
    key = read_signing_key(args.signing_key_file) if args.signing_key_file else None
    sim = HeliSim(args.scenario, args.seed, args.mavlink, speedup=args.speedup,
                  world=WorldConfig(info=args.info, origin=origin, episodes=args.episodes,
                                    duration_s=args.duration),
                  flight=FlightConfig(airborne=args.start == "airborne",
                                      gcs_timeout_s=args.gcs_timeout),
                  link=LinkConfig(signing_key=key, tlog=args.tlog,
                                  allow_non_loopback=args.allow_non_loopback),
                  telemetry=TelemetryConfig(battery_file=args.battery_file))
    if args.quiet:
        logging.getLogger("firmware_sim").setLevel(logging.ERROR)
    signal.signal(signal.SIGTERM, lambda *_: sim.stop(timeout=0))
    sim.open()
    if not args.quiet:
        cfg = sim.config
        sys.stderr.write(
            f"heli: {cfg.name} ({cfg.info} information, r_obs {cfg.r_obs_m:g} m, "
            f"r_int {cfg.r_int_m:g} m, step {cfg.dt_s:g} s) → {args.mavlink}, "
            f"speedup {args.speedup:g}\n")
    try:
        sim.run()
    except KeyboardInterrupt:
        sim.stop(timeout=0)
    if not args.quiet:
        rewards = sim.episode_rewards
        sys.stderr.write(f"heli: {len(rewards)} episode(s) completed; stats "
                         f"{dict(sorted(sim.stats.items()))}\n")
    return 0
