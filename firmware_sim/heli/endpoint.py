"""The vehicle's end of the MAVLink link: the connection, signing, the ``.tlog`` recording
and the screening of what arrives.

pymavlink ``mavutil``, MAVLink 2, ``common`` dialect, by default sending to
``udpout:127.0.0.1:14550`` (where ground stations listen). Every datagram is parsed on its
own (:mod:`kestrel.mavlink.datagram`); malformed ones are counted (``bad_packets``,
``recv_errors``), never fatal.

Signing. With a 32-byte key every outgoing message is signed; any incoming message that is
unsigned or wrongly signed is rejected and counted (``stats['rejected_unsigned']``,
``stats['rejected_badsig']``) and handed to ``on_rejected`` (which answers commands with
COMMAND_ACK DENIED) instead of ``handle``.
"""

from __future__ import annotations

import os
import struct
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

from firmware_sim.heli.config import LinkConfig
from firmware_sim.heli.context import HeliContext
from kestrel.mavlink.connection import close_quietly, open_connection
from kestrel.mavlink.datagram import Receiver, wait_readable
from kestrel.mavlink.dialect import mavlink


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


def _all_bad_packets(_reason: str) -> str:
    return "bad_packets"  # the vehicle counts every malformed frame alike


class Endpoint:
    """Opens the link on ``url`` and delivers each valid, properly signed message from
    someone else to ``handle`` (set with :meth:`bind`)."""

    def __init__(self, ctx: HeliContext, url: str, link: LinkConfig) -> None:
        self.ctx = ctx
        self.url = url
        self.link = link
        self._tlog: TlogWriter | None = None
        self._receiver = Receiver(ctx.stats, self._receive, bad_key=_all_bad_packets)
        self._handle: Callable[[Any], None] = lambda _msg: None
        self._on_rejected: Callable[[Any], None] = lambda _msg: None

    def bind(self, handle: Callable[[Any], None], on_rejected: Callable[[Any], None]) -> None:
        """Where accepted messages and messages rejected for their signature go."""
        self._handle, self._on_rejected = handle, on_rejected

    @property
    def is_open(self) -> bool:
        return self.ctx.conn is not None

    def open(self) -> None:
        """Open the connection (and the tlog). :class:`InputError` for a bad URL."""
        conn = open_connection(self.url, self.ctx.sysid, self.ctx.compid,
                               signing_key=self.link.signing_key, accept_unsigned=True,
                               allow_non_loopback=self.link.allow_non_loopback)
        if self.link.tlog is not None:
            self._tlog = TlogWriter(self.link.tlog)
            conn.mav.set_send_callback(self._record)
        self.ctx.conn = conn

    def poll(self) -> None:
        """Handle everything that has arrived."""
        self._receiver.poll(self.ctx.conn)

    def idle(self, wait_s: float) -> None:
        """Wait up to ``wait_s`` for something to arrive."""
        wait_readable(self.ctx.conn, wait_s)

    def close(self) -> None:
        if self._tlog is not None:
            self._tlog.close()
        close_quietly(self.ctx.conn)

    def _record(self, msg: Any) -> None:
        if self._tlog is not None:
            self._tlog.write(self.ctx.clock.usec(), msg.get_msgbuf())

    def _receive(self, msg: Any) -> None:
        ctx = self.ctx
        if msg.get_srcSystem() == ctx.sysid and msg.get_srcComponent() == ctx.compid:
            return  # our own echo
        self._record(msg)
        ctx.stats[f"rx_{msg.get_type()}"] += 1
        if self.link.signing_key is not None and not msg.get_signed():
            has_sig = bool(msg.get_header().incompat_flags & mavlink.MAVLINK_IFLAG_SIGNED)
            ctx.stats["rejected_badsig" if has_sig else "rejected_unsigned"] += 1
            self._on_rejected(msg)
            return
        self._handle(msg)
