"""Reading MAVLink off a connection: UDP datagram by datagram, built on pymavlink's
``MAVLink.parse_buffer``.

Over UDP every datagram is parsed on its own by a fresh parser that shares the connection's
signing state (key, stream timestamps, counters): a corrupted or truncated frame can never
swallow the frames of the next datagram, as a byte-stream parser that waits for the missing
bytes would. Byte-stream transports (serial, TCP) are parsed with the connection's own
parser, which keeps partial frames across reads, as they should be.

Malformed input is counted, never raised: each BAD_DATA frame under the key its
``bad_key`` gives (:func:`bad_data_kind` by default: ``bad_crc``, ``rejected_signature``,
``bad_packets``; a frame of a message id outside the dialect, :data:`UNKNOWN_ID`, as
``bad_packets``), a frame cut off at the end of a datagram as ``bad_packets``, a failing
socket read or parse as ``recv_errors``, a handler that raised as ``handler_errors``.

Duplicated datagrams (a network that delivers one datagram twice) are dropped and counted
as ``duplicates``: a datagram identical to one of the last :data:`DEDUP_WINDOW` received
within :data:`DEDUP_AGE_S` seconds. No two frames a sender means to send differ in nothing:
every frame carries its sender's sequence number, which repeats only after 256 frames, and
the window is shorter than that. A deliberate repetition (the vehicle sends SYSTEM_TIME
twice at an episode boundary) has its own sequence number and is kept. The same holds frame
by frame: a valid frame identical to one of the last :data:`DEDUP_FRAMES` delivered within
:data:`DEDUP_AGE_S` is dropped and counted as ``duplicate_frames`` (two copies of one
datagram of several frames, one of them corrupted in another frame, differ as datagrams but
repeat their intact frames).

Signing (MAVLink 2). pymavlink rejects a signed frame whose timestamp is not newer than the
last one of its stream (link id, system, component): a replayed frame is rejected. But it
records the frame's timestamp *before* it checks the signature, so one forged frame with a
far-future timestamp would make every later genuine frame look like a replay.
:func:`parse_datagram` puts back the stream timestamps that frames without a valid signature
moved, so only a genuinely signed frame advances its stream.
"""

from __future__ import annotations

import logging
import select
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from kestrel.mavlink.dialect import mavutil

log = logging.getLogger(__name__)
#: why a frame of a message id outside the dialect is counted as malformed: pymavlink decodes
#: such a frame as ``UNKNOWN_<id>`` without a CRC check (it has no CRC_EXTRA for it), which
#: is what a corrupted message id byte gives
UNKNOWN_ID = "unknown message id (corrupted?)"
DEDUP_WINDOW = 64
DEDUP_FRAMES = 128
DEDUP_AGE_S = 0.5


@dataclass
class ParsedDatagram:
    """What one datagram held: the decoded ``messages`` in order, the reasons of its
    malformed frames (``bad``), and whether it ended inside a frame (``truncated``)."""

    messages: list[Any] = field(default_factory=list)
    bad: list[str] = field(default_factory=list)
    truncated: bool = False


def parse_datagram(data: bytes, mav: Any) -> ParsedDatagram:
    """Parse one UDP datagram with a fresh parser of ``mav``'s dialect sharing ``mav``'s
    signing state (so signatures are checked and stream timestamps advance as on ``mav``)."""
    parser = type(mav)(None, mav.srcSystem, mav.srcComponent)
    parser.signing = mav.signing
    parser.robust_parsing = True
    streams = dict(mav.signing.stream_timestamps)
    out = ParsedDatagram()
    try:
        msgs = parser.parse_buffer(data) or []
    except Exception as exc:  # noqa: BLE001 - malformed input is counted, never fatal
        out.bad.append(f"parse error: {exc}")
        msgs = []
    for m in msgs:
        if m.get_type() == "BAD_DATA":
            out.bad.append(str(getattr(m, "reason", "")))
        elif m.get_type().startswith("UNKNOWN_"):
            out.bad.append(UNKNOWN_ID)
        else:
            out.messages.append(m)
    out.truncated = parser.buf_len() > 0
    _keep_genuine_timestamps(mav.signing, streams, out.messages)
    return out


def _keep_genuine_timestamps(signing: Any, before: dict[Any, int], msgs: list[Any]) -> None:
    """Undo the stream-timestamp updates of frames that were not validly signed (module
    docstring): a stream keeps a new timestamp only if a genuine frame of it came."""
    now = signing.stream_timestamps
    if now == before:
        return
    genuine = {(m.get_link_id(), m.get_srcSystem(), m.get_srcComponent())
               for m in msgs if m.get_signed()}
    for key in [k for k in now if k not in genuine and now[k] != before.get(k)]:
        if key in before:
            now[key] = before[key]
        else:
            del now[key]


def bad_data_kind(reason: str) -> str:
    """The statistics key of a malformed frame from pymavlink's reason text."""
    r = reason.lower()
    if "crc" in r:
        return "bad_crc"
    if "signature" in r:
        return "rejected_signature"
    return "bad_packets"


class Receiver:
    """Non-blocking reader of a pymavlink connection handing each valid message to
    ``handle``.

    Parameters
    ----------
    stats : counters the malformed input is added to (see the module docstring)
    handle : called with every valid message, after ``conn.post_message`` (pymavlink's
        own bookkeeping); an exception it raises is counted as ``handler_errors``
    bad_key : statistics key of a BAD_DATA frame from its reason
    max_reads : reads per :meth:`poll` at most (so a flood cannot starve the caller)
    """

    def __init__(self, stats: Counter[str], handle: Callable[[Any], object], *,
                 bad_key: Callable[[str], str] = bad_data_kind, max_reads: int = 200) -> None:
        self.stats = stats
        self.handle = handle
        self.bad_key = bad_key
        self.max_reads = int(max_reads)
        self._recent: deque[tuple[float, bytes]] = deque(maxlen=DEDUP_WINDOW)
        self._recent_frames: deque[tuple[float, bytes]] = deque(maxlen=DEDUP_FRAMES)

    def poll(self, conn: Any, wait_s: float = 0.0) -> bool:
        """Read what has arrived on ``conn`` (waiting up to ``wait_s`` for the first byte);
        returns True when the connection was found empty (everything read)."""
        if wait_s > 0 and not _readable(conn, wait_s):
            return True
        datagram = isinstance(conn, mavutil.mavudp)
        for _ in range(self.max_reads):
            try:
                data = conn.recv()  # one datagram over UDP; keeps mavudp's peer bookkeeping
            except Exception as exc:  # noqa: BLE001 - a bad read must never stop the caller
                self._count("recv_errors", f"receive error: {exc}")
                return False
            if not data:
                return True
            if datagram:
                self._datagram(conn, bytes(data))
            else:
                self._stream(conn, bytes(data))
        return False

    def _duplicate(self, data: bytes, recent: deque[tuple[float, bytes]] | None = None
                   ) -> bool:
        """Whether ``data`` repeats a datagram (or, with ``recent`` the frame window, a
        frame) just received (module docstring)."""
        recent = self._recent if recent is None else recent
        now = time.monotonic()
        while recent and now - recent[0][0] > DEDUP_AGE_S:
            recent.popleft()
        if any(d == data for _t, d in recent):
            return True
        recent.append((now, data))
        return False

    def _datagram(self, conn: Any, data: bytes) -> None:
        if self._duplicate(data):
            self.stats["duplicates"] += 1
            return
        parsed = parse_datagram(data, conn.mav)
        for reason in parsed.bad:
            self._count("recv_errors" if reason.startswith("parse error")
                        else self.bad_key(reason), reason)
        if parsed.truncated:
            self._count("bad_packets", "frame cut off at the end of a datagram")
        for m in parsed.messages:
            if self._duplicate(bytes(m.get_msgbuf()), self._recent_frames):
                self.stats["duplicate_frames"] += 1
                continue
            self._deliver(conn, m)

    def _stream(self, conn: Any, data: bytes) -> None:
        try:
            msgs = conn.mav.parse_buffer(data) or []
        except Exception as exc:  # noqa: BLE001
            self._count("recv_errors", f"parse error: {exc}")
            return
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                reason = str(getattr(m, "reason", ""))
                self._count(self.bad_key(reason), reason)
            else:
                self._deliver(conn, m)

    def _deliver(self, conn: Any, m: Any) -> None:
        try:
            conn.post_message(m)
        except Exception:  # noqa: BLE001
            self.stats["recv_errors"] += 1
        try:
            self.handle(m)
        except Exception as exc:  # noqa: BLE001 - one bad message must not stop the loop
            self.stats["handler_errors"] += 1
            log.warning("error handling %s: %s", m.get_type(), exc)

    def _count(self, key: str, reason: str) -> None:
        self.stats[key] += 1
        n = self.stats[key]
        if n <= 3 or n % 100 == 0:
            log.debug("%s #%d: %s", key, n, reason)


def _fileno(conn: Any) -> int | None:
    port = getattr(conn, "port", None)
    fd = port.fileno() if port is not None and hasattr(port, "fileno") else None
    return fd if fd is not None and fd >= 0 else None


def _readable(conn: Any, wait_s: float) -> bool:
    """Whether ``conn``'s socket has data within ``wait_s`` (True if it has no socket)."""
    fd = _fileno(conn)
    if fd is None:
        return True
    r, _, _ = select.select([fd], [], [], wait_s)
    return bool(r)


def wait_readable(conn: Any, wait_s: float) -> None:
    """Return when ``conn`` has data or after ``wait_s`` (a main loop's idle wait; a plain
    sleep for connections without a socket)."""
    if _fileno(conn) is None:
        time.sleep(wait_s)
    else:
        _readable(conn, wait_s)
