"""The ground station's connection: open, send from any thread, reopen after a link drop.

pymavlink ``mavutil``, MAVLink 2, ``common`` dialect (:mod:`kestrel.mavlink.connection`),
by default listening on ``udpin:127.0.0.1:14550`` where the vehicle sends. With a 32-byte
signing key every outgoing message is signed and incoming unsigned or badly signed messages
are dropped by pymavlink (counted by the receiver as ``rejected_signature``).
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter
from collections.abc import Callable
from typing import Any

from kestrel.cli import InputError
from kestrel.mavlink.connection import close_quietly, open_connection

log = logging.getLogger(__name__)
REOPEN_TRIES, REOPEN_PAUSE_S = 50, 0.1


class Transport:
    """The connection on ``url`` as system ``sysid`` / component ``compid``; ``conn`` is the
    current pymavlink connection. Raises :class:`InputError` for a URL pymavlink cannot
    open, or one off the loopback interface unless ``allow_non_loopback``
    (:func:`kestrel.mavlink.connection.check_url`)."""

    def __init__(self, url: str, sysid: int, compid: int, signing_key: bytes | None,
                 stats: Counter[str], allow_non_loopback: bool = False) -> None:
        self.url = url
        self.allow_non_loopback = allow_non_loopback
        self.sysid, self.compid = int(sysid), int(compid)
        self.signing_key = signing_key
        self.stats = stats
        self._lock = threading.Lock()
        self.conn: Any = self._open()

    def _open(self) -> Any:
        return open_connection(self.url, self.sysid, self.compid, signing_key=self.signing_key,
                               allow_non_loopback=self.allow_non_loopback)

    def send(self, fn: Callable[[Any], None]) -> None:
        """Call ``fn(mav)`` to send; a send that fails (link down) is counted
        (``send_errors``), not raised: the next heartbeat timeout reopens the link."""
        with self._lock:
            try:
                fn(self.conn.mav)
            except OSError as exc:
                self.stats["send_errors"] += 1
                log.debug("send failed: %s", exc)

    def reconnect(self) -> None:
        """Close and reopen the connection (after a link drop; ``stats['reconnects']``)."""
        with self._lock:
            close_quietly(self.conn)
            for attempt in range(REOPEN_TRIES):
                try:
                    self.conn = self._open()
                    break
                except InputError:
                    if attempt == REOPEN_TRIES - 1:
                        raise
                    time.sleep(REOPEN_PAUSE_S)
        self.stats["reconnects"] += 1

    def close(self) -> None:
        with self._lock:
            close_quietly(self.conn)
