"""Opening a MAVLink connection the same way on both ends of the link (defaults:
:data:`kestrel.mavlink.DEFAULT_VEHICLE_URL`, :data:`kestrel.mavlink.DEFAULT_GCS_URL`).

Loopback only (:mod:`kestrel.loopback`): :func:`check_url` refuses a network address off the
loopback interface — ``udpin:0.0.0.0:14550``, ``tcpin::5760``, ``udpout:192.168.1.5:14550``,
a bare ``HOST:PORT`` (pymavlink listens on it), and every ``udpbcast:`` / ``mcast:`` URL —
unless ``allow_non_loopback``. Serial devices, log files and Unix sockets are not network
addresses. A ``udpout`` socket is bound to ``127.0.0.1`` before its first datagram (the
kernel would otherwise bind its source port on every interface, where anyone can send to
it)."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from kestrel.cli import InputError
from kestrel.loopback import LOOPBACK_HOST, check_host, is_loopback
from kestrel.mavlink.dialect import mavutil
from kestrel.mavlink.signing import check_signing_key

#: pymavlink URL schemes with a host, and those that are never on the loopback interface
_HOST_SCHEMES = ("udpin", "udpout", "udp", "tcpin", "tcp", "wsserver", "ws", "wss")
_NEVER_LOOPBACK = ("udpbcast", "mcast")
_LOG_SUFFIXES = ("mavlink", "log", "raw", "tlog")


def url_host(url: str) -> str | None:
    """The host of a network MAVLink URL as pymavlink reads it (``""`` = every interface),
    or None when ``url`` is not a network address (a serial device, a file, a Unix
    socket)."""
    scheme, sep, rest = url.partition(":")
    if sep and scheme in _NEVER_LOOPBACK:
        return rest.rsplit(":", 1)[0] or ""
    if sep and scheme in _HOST_SCHEMES:
        rest = rest.removeprefix("//")
    elif ":" in url and url.rsplit(".", 1)[-1].lower() not in _LOG_SUFFIXES \
            and scheme not in ("uds", "unix", "csv"):
        rest = url  # a bare HOST:PORT: pymavlink listens on it
    else:
        return None
    return rest.rsplit(":", 1)[0].split("/", 1)[0] if ":" in rest else rest


def check_url(url: str, allow_non_loopback: bool = False) -> None:
    """:class:`InputError` (one line, naming ``--allow-non-loopback``) for a network URL off
    the loopback interface, unless ``allow_non_loopback`` (module docstring)."""
    host = url_host(url)
    if host is None:
        return
    if url.partition(":")[0] in _NEVER_LOOPBACK and not allow_non_loopback:
        check_host("broadcast/multicast", f"MAVLink {url}")
    check_host(host, f"MAVLink {url}", allow_non_loopback)


def _accept_all(_mav: Any, _msgid: int) -> bool:
    return True


def open_connection(url: str, sysid: int, compid: int, *, signing_key: bytes | None = None,
                    accept_unsigned: bool = False, allow_non_loopback: bool = False) -> Any:
    """A pymavlink connection on ``url`` (``common`` dialect, robust parsing) as system
    ``sysid`` / component ``compid``.

    With a 32-byte ``signing_key`` every outgoing message is signed (MAVLink 2 signing,
    link id 0). Incoming unsigned or badly signed messages are dropped by pymavlink (they
    arrive as BAD_DATA "Invalid signature") unless ``accept_unsigned``, which passes them on
    so the caller can count and answer them itself (``msg.get_signed()``).
    Raises :class:`InputError` for a connection string pymavlink cannot open, and for a
    network address off the loopback interface unless ``allow_non_loopback``
    (:func:`check_url`)."""
    check_signing_key(signing_key)
    check_url(url, allow_non_loopback)
    try:
        conn = mavutil.mavlink_connection(url, source_system=sysid, source_component=compid,
                                          dialect="common", robust_parsing=True)
    except Exception as exc:  # noqa: BLE001 - any connection error is bad input
        raise InputError(f"cannot open MAVLink {url!r}: {exc}") from None
    _bind_udpout_to_loopback(url, conn)
    if signing_key is not None:
        conn.setup_signing(signing_key, sign_outgoing=True, link_id=0,
                           allow_unsigned_callback=_accept_all if accept_unsigned else None)
    return conn


def _bind_udpout_to_loopback(url: str, conn: Any) -> None:
    """A ``udpout`` socket to a loopback address gets its source port on 127.0.0.1."""
    if not url.startswith("udpout:") or not is_loopback(url_host(url) or ""):
        return
    try:
        conn.port.bind((LOOPBACK_HOST, 0))
    except OSError as exc:
        close_quietly(conn)
        raise InputError(f"cannot bind MAVLink {url!r} to {LOOPBACK_HOST}: {exc}") from None


def close_quietly(conn: Any) -> None:
    """Close ``conn``; a link that is already gone is not an error on shutdown."""
    if conn is None:
        return
    try:
        conn.close()
    except Exception:  # noqa: BLE001 - closing a broken socket
        pass


class _Collect:
    """Stands in for a connection's file while :func:`one_datagram` collects frames."""

    def __init__(self) -> None:
        self.parts: list[bytes] = []
        self.data = b""  # what went out, once the block is left

    def write(self, buf: bytes) -> None:
        self.parts.append(bytes(buf))


@contextmanager
def one_datagram(conn: Any) -> Iterator[_Collect]:
    """Send every message sent on ``conn`` inside the block in one write — over UDP one
    datagram, so the receiver gets all of them or none, never a part. Signing, sequence
    numbers and the send callback (the ``.tlog``) work as for single messages. Nested blocks
    join the outer one. For the connection's sending thread only. The object it yields has
    the bytes sent in ``data`` once the block is left (to send the very same datagram again:
    a receiver drops the copy as a duplicate, :mod:`kestrel.mavlink.datagram`)."""
    mav = conn.mav
    if isinstance(mav.file, _Collect):
        yield mav.file
        return
    real, sink = mav.file, _Collect()
    mav.file = sink
    try:
        yield sink
    finally:
        mav.file = real
        if sink.parts:
            sink.data = b"".join(sink.parts)
            real.write(sink.data)
