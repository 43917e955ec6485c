"""``ground status``: connect to a vehicle over MAVLink and print its state.

``ground status [--mavlink URL] [--timeout S] [--signing-key-file F] [--json]`` prints the
vehicle's mode, armed state, position (local NED and geodetic), battery, the targets in view
and the last STATUSTEXT; exit 1 (one line on stderr) if no vehicle HEARTBEAT arrives within
the timeout, 2 on bad usage.
"""

from __future__ import annotations

import argparse
import json
import sys

from kestrel.cli import InputError, common_options
from kestrel.loopback import add_allow_argument
from kestrel.mavlink import DEFAULT_GCS_URL


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``status`` to ``sub``."""
    s = sub.add_parser("status", parents=[common_options()],
                       help="print the vehicle's state over MAVLink",
                       description=__doc__.split("\n\n")[1])
    s.add_argument("--mavlink", default=DEFAULT_GCS_URL, metavar="URL",
                   help=f"pymavlink connection (default {DEFAULT_GCS_URL})")
    s.add_argument("--timeout", type=float, default=5.0,
                   help="seconds to wait for a vehicle heartbeat (default 5)")
    s.add_argument("--signing-key-file", default=None,
                   help="MAVLink 2 signing key (64 hex digits or 32 raw bytes)")
    s.add_argument("--json", action="store_true", help="print the state as JSON")
    add_allow_argument(s)
    s.set_defaults(func=run_status)


def run_status(args: argparse.Namespace) -> int:
    import math

    from ground.link.commands import CommandError
    from ground.link.link import MavLink
    from kestrel.mavlink.dialect import mavlink
    from kestrel.mavlink.signing import read_signing_key

    if not (math.isfinite(args.timeout) and args.timeout > 0):
        raise InputError(f"--timeout must be > 0, got {args.timeout}")
    key = read_signing_key(args.signing_key_file) if args.signing_key_file else None
    with MavLink(args.mavlink, signing_key=key,
                 allow_non_loopback=args.allow_non_loopback) as link:
        if link.wait_vehicle(args.timeout) is None:
            sys.stderr.write(f"ground status: no vehicle heartbeat on {args.mavlink} within "
                             f"{args.timeout:g} s\n")
            return 1
        st = link.state
        # the rest arrives at 0.2–4 Hz: ask for what is still missing, then wait briefly
        for msgid, have in ((mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, lambda: st.origin),
                            (mavlink.MAVLINK_MSG_ID_BATTERY_STATUS,
                             lambda: st.battery_remaining_pct is not None)):
            if not have():
                try:
                    link.command_long(mavlink.MAV_CMD_REQUEST_MESSAGE, msgid, retries=2,
                                      timeout_s=0.3)
                except CommandError:  # best effort; the state says "?"
                    pass
        link.wait_for(lambda: st.local_ned is not None and st.lat_deg is not None
                      and st.battery_remaining_pct is not None and st.sim_time_ms is not None,
                      min(2.0, args.timeout))
        link.pump(0.2)
        with link.lock:
            if args.json:
                d = st.to_dict()
                d["link_stats"] = dict(link.stats)
                print(json.dumps(d, indent=1))
            else:
                print(st.describe())
    return 0
