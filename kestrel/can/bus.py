"""The one CAN bus factory every kestrel process uses.

Configuration comes, in order, from explicit arguments (the ``--can-interface`` /
``--can-channel`` flags), then python-can's own configuration: the ``CAN_INTERFACE``,
``CAN_CHANNEL`` and ``CAN_BITRATE`` environment variables and ``~/.canrc``, ``~/can.conf``
files (see python-can's "Configuration" docs). With nothing configured the bus is python-can's
in-process ``virtual`` bus on channel ``kestrel``, the embedded default for single-process runs.

Back-ends kestrel supports and tests:

``virtual``
    In-process; every bus opened on the same channel in one process sees the others' frames.
``remote``
    python-can-remote: a real bus shared by several processes over a websocket. Start the
    server bound to loopback, then give every client
    ``--can-interface remote --can-channel ws://127.0.0.1:54701/``::

        python -m can_remote -i virtual -c 0 -H 127.0.0.1 -p 54701
``socketcan``
    The Linux kernel's CAN stack, e.g. a virtual ``vcan0`` device::

        sudo modprobe vcan
        sudo ip link add dev vcan0 type vcan
        sudo ip link set up vcan0
        firmware-sim charger --stream --pack-seed 1 --can-interface socketcan --can-channel vcan0

    It needs a kernel with ``AF_CAN``; :func:`socketcan_available` tells whether this host has
    it and the factory refuses with that reason otherwise.

python-can's ``udp_multicast`` interface is refused: it sends to multicast addresses.

Loopback only (:mod:`kestrel.loopback`): a channel or ``host`` naming a network address off
the loopback interface (``ws://0.0.0.0:54701/``, ``socket://10.0.0.2:3333``) is refused
unless ``allow_non_loopback`` (``--allow-non-loopback``). python-can-remote's server listens
on every interface (0.0.0.0) unless told otherwise: start it with
:func:`remote_server_command`, which always names the host.
"""

from __future__ import annotations

import argparse
import os
import socket
import sys
from typing import Any
from urllib.parse import urlsplit

import can

from kestrel.cli import InputError
from kestrel.loopback import LOOPBACK_HOST, add_allow_argument, check_host

DEFAULT_INTERFACE = "virtual"
DEFAULT_CHANNEL = "kestrel"
BITRATE = 250_000
REFUSED_INTERFACES = {"udp_multicast": "it sends to multicast addresses; use 'remote' instead"}


class BusConfigError(InputError):
    """The bus could not be opened as configured (one-line reason in ``str(exc)``; a command
    line reports it like any bad input, exit 2)."""


def socketcan_available() -> tuple[bool, str]:
    """Whether this host's kernel offers ``AF_CAN`` raw sockets, and why not if it does not."""
    if not hasattr(socket, "AF_CAN"):
        return False, "this Python has no socket.AF_CAN (not Linux?)"
    try:
        s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except OSError as exc:
        return False, f"the kernel has no CAN support (AF_CAN: {exc.strerror})"
    s.close()
    return True, ""


def resolve_config(interface: str | None = None, channel: str | None = None) -> dict[str, Any]:
    """Merge explicit settings over python-can's configuration, with kestrel's defaults."""
    given: dict[str, Any] = {}
    if interface:
        given["interface"] = interface
    if channel:
        given["channel"] = channel
    try:
        cfg = dict(can.util.load_config(config=given))
    except can.CanInterfaceNotImplementedError as exc:
        if interface:
            raise BusConfigError(f"CAN interface: {exc}") from None
        cfg = dict(given)  # nothing configured anywhere: kestrel's default below
    cfg.setdefault("interface", DEFAULT_INTERFACE)
    if cfg.get("channel") in (None, ""):
        if cfg["interface"] == DEFAULT_INTERFACE:
            cfg["channel"] = DEFAULT_CHANNEL
        elif cfg["interface"] == "remote":
            cfg["channel"] = "ws://127.0.0.1:54701/"
    return cfg


def check_channel(cfg: dict[str, Any], allow_non_loopback: bool = False) -> None:
    """:class:`~kestrel.cli.InputError` when the resolved bus ``cfg`` names a network host
    off the loopback interface (a ``scheme://host`` channel or a ``host`` option)."""
    chan = str(cfg.get("channel", ""))
    hosts = [urlsplit(chan).hostname or ""] if "://" in chan else []
    if cfg.get("host") is not None:
        hosts.append(str(cfg["host"]))
    for host in hosts:
        check_host(host, f"CAN bus {cfg['interface']}:{chan}", allow_non_loopback)


def remote_server_command(port: int, channel: str = "0", host: str = LOOPBACK_HOST,
                          allow_non_loopback: bool = False) -> list[str]:
    """The command starting a python-can-remote server on ``host:port`` over a ``virtual``
    bus ``channel``; the host is always given (the server's own default is 0.0.0.0)."""
    check_host(host, f"python-can-remote server on {host}:{port}", allow_non_loopback)
    return [sys.executable, "-m", "can_remote", "-i", "virtual", "-c", channel, "-H", host,
            "-p", str(int(port))]


def open_bus(
    interface: str | None = None,
    channel: str | None = None,
    *,
    receive_own_messages: bool = False,
    allow_non_loopback: bool = False,
    **kwargs: Any,
) -> can.BusABC:
    """Open the configured bus; use it as a context manager.

    Raises :class:`BusConfigError` with a one-line reason if it cannot be opened, or if it
    names a host off the loopback interface unless ``allow_non_loopback``.
    """
    cfg = resolve_config(interface, channel)
    try:
        check_channel({**cfg, **kwargs}, allow_non_loopback)
    except InputError as exc:
        raise BusConfigError(str(exc)) from None
    name = str(cfg["interface"])
    if name in REFUSED_INTERFACES:
        raise BusConfigError(f"CAN interface {name!r} is not allowed: {REFUSED_INTERFACES[name]}")
    if name == "socketcan":
        ok, why = socketcan_available()
        if not ok:
            raise BusConfigError(f"socketcan unavailable: {why}")
    if name == "virtual":
        cfg.setdefault("preserve_timestamps", True)
    if name == "remote":
        cfg.setdefault("bitrate", BITRATE)
    cfg.update(kwargs)
    cfg.pop("interface")
    chan = cfg.pop("channel")
    try:
        return can.Bus(
            interface=name, channel=chan, receive_own_messages=receive_own_messages, **cfg
        )
    except (can.CanError, OSError, ValueError, ImportError) as exc:
        raise BusConfigError(f"cannot open CAN bus {name}:{chan}: {exc}") from None


def add_can_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--can-interface`` and ``--can-channel`` (defaults from python-can config)."""
    g = parser.add_argument_group("CAN bus")
    g.add_argument(
        "--can-interface",
        default=os.environ.get("CAN_INTERFACE"),
        help="python-can interface: virtual (default), remote, socketcan",
    )
    g.add_argument(
        "--can-channel",
        default=os.environ.get("CAN_CHANNEL"),
        help="channel: virtual name (default 'kestrel'), ws://127.0.0.1:PORT/ for remote, "
        "vcan0 for socketcan",
    )
    add_allow_argument(g)
