"""Opening a MAVLink connection the same way on both ends of the link (defaults:
:data:`kestrel.mavlink.DEFAULT_VEHICLE_URL`, :data:`kestrel.mavlink.DEFAULT_GCS_URL`)."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from kestrel.cli import InputError
from kestrel.mavlink.dialect import mavutil
from kestrel.mavlink.signing import check_signing_key


def _accept_all(_mav: Any, _msgid: int) -> bool:
    return True


def open_connection(url: str, sysid: int, compid: int, *, signing_key: bytes | None = None,
                    accept_unsigned: bool = False) -> Any:
    """A pymavlink connection on ``url`` (``common`` dialect, robust parsing) as system
    ``sysid`` / component ``compid``.

    With a 32-byte ``signing_key`` every outgoing message is signed (MAVLink 2 signing,
    link id 0). Incoming unsigned or badly signed messages are dropped by pymavlink (they
    arrive as BAD_DATA "Invalid signature") unless ``accept_unsigned``, which passes them on
    so the caller can count and answer them itself (``msg.get_signed()``).
    Raises :class:`InputError` for a connection string pymavlink cannot open."""
    check_signing_key(signing_key)
    try:
        conn = mavutil.mavlink_connection(url, source_system=sysid, source_component=compid,
                                          dialect="common", robust_parsing=True)
    except Exception as exc:  # noqa: BLE001 - any connection error is bad input
        raise InputError(f"cannot open MAVLink {url!r}: {exc}") from None
    if signing_key is not None:
        conn.setup_signing(signing_key, sign_outgoing=True, link_id=0,
                           allow_unsigned_callback=_accept_all if accept_unsigned else None)
    return conn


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

    def write(self, buf: bytes) -> None:
        self.parts.append(bytes(buf))


@contextmanager
def one_datagram(conn: Any) -> Iterator[None]:
    """Send every message sent on ``conn`` inside the block in one write — over UDP one
    datagram, so the receiver gets all of them or none, never a part. Signing, sequence
    numbers and the send callback (the ``.tlog``) work as for single messages. Nested blocks
    join the outer one. For the connection's sending thread only."""
    mav = conn.mav
    if isinstance(mav.file, _Collect):
        yield
        return
    real, sink = mav.file, _Collect()
    mav.file = sink
    try:
        yield
    finally:
        mav.file = real
        if sink.parts:
            real.write(b"".join(sink.parts))
