"""Loopback only, unless the user says otherwise: the one check every kestrel socket goes
through.

Every server kestrel starts and every address it sends to is on the loopback interface
(127.0.0.0/8, ``::1``, ``localhost``) unless the command line has ``--allow-non-loopback``
(:func:`add_allow_argument`). An address that is not — ``0.0.0.0`` (every interface), an
empty host, a LAN or broadcast address — is refused with a one-line
:class:`~kestrel.cli.InputError` naming the address and the flag. The MAVLink side
(:func:`kestrel.mavlink.connection.check_url`) and the CAN side
(:func:`kestrel.can.bus.check_channel`) both call :func:`check_host`.
"""

from __future__ import annotations

import argparse
import ipaddress

from kestrel.cli import InputError

ALLOW_FLAG = "--allow-non-loopback"
LOOPBACK_HOST = "127.0.0.1"


def is_loopback(host: str) -> bool:
    """Whether ``host`` (an IP address or ``localhost``) is on the loopback interface."""
    h = host.strip().strip("[]").lower()
    if h == "localhost":
        return True
    try:
        return ipaddress.ip_address(h).is_loopback
    except ValueError:
        return False


def check_host(host: str, what: str, allow_non_loopback: bool = False) -> None:
    """:class:`InputError` unless ``host`` is loopback or ``allow_non_loopback``; ``what``
    names the address in the message (e.g. ``"MAVLink udpin:0.0.0.0:14550"``)."""
    if allow_non_loopback or is_loopback(host):
        return
    shown = host or "every interface"
    raise InputError(f"{what}: {shown}, not the loopback interface ({LOOPBACK_HOST}); "
                     f"pass {ALLOW_FLAG} to allow it")


def add_allow_argument(parser: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
    """Add ``--allow-non-loopback`` to ``parser`` (dest ``allow_non_loopback``)."""
    parser.add_argument(ALLOW_FLAG, action="store_true",
                        help="allow addresses off the loopback interface (default: only "
                             f"{LOOPBACK_HOST}; the link is then open to the network)")
