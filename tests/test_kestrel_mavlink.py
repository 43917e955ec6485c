"""The shared MAVLink core: per-datagram parsing, STATUSTEXT formats and target ids."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from kestrel.mavlink import events
from kestrel.mavlink.datagram import Receiver, bad_data_kind, parse_datagram
from kestrel.mavlink.dialect import mavlink
from kestrel.mavlink.dispatch import Dispatch
from kestrel.mavlink.targets import (
    callsign_for,
    decode_velocity,
    encode_velocity,
    icao_for,
    target_index,
)


def _mav(key: bytes | None = None) -> mavlink.MAVLink:
    mav = mavlink.MAVLink(None, 1, 1)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.link_id = 0
    return mav


def _frames(mav: mavlink.MAVLink, n: int) -> list[bytes]:
    return [bytes(mav.system_time_encode(i, 1000 * i).pack(mav)) for i in range(n)]


def test_each_datagram_parsed_on_its_own():
    tx, rx = _mav(), _mav()
    a, b, c = _frames(tx, 3)
    whole = parse_datagram(a + b, rx)
    assert [m.time_boot_ms for m in whole.messages] == [0, 1000] and not whole.bad
    cut = parse_datagram(c[:-4], rx)  # a frame cut off at the end of the datagram
    assert cut.messages == [] and cut.truncated
    nxt = parse_datagram(_frames(tx, 1)[0], rx)  # nothing of the cut frame leaks into it
    assert [m.time_boot_ms for m in nxt.messages] == [0] and not nxt.truncated
    bad = bytearray(a)
    bad[-1] ^= 0xFF
    crc = parse_datagram(bytes(bad) + b, rx)
    assert [m.time_boot_ms for m in crc.messages] == [1000]
    assert [bad_data_kind(r) for r in crc.bad] == ["bad_crc"]
    assert bad_data_kind("Bad prefix") == "bad_packets"
    assert bad_data_kind("Invalid signature") == "rejected_signature"


def test_signatures_checked_with_the_connections_signing_state():
    key = bytes(range(32))
    signed = _frames(_mav(key), 1)[0]
    assert parse_datagram(signed, _mav(key)).messages[0].get_signed()
    wrong = parse_datagram(signed, _mav(bytes(32)))
    assert wrong.messages == [] and bad_data_kind(wrong.bad[0]) == "rejected_signature"


class _FakeConn:
    """A byte-stream connection (not UDP): partial frames wait for the next read."""

    def __init__(self, chunks: list[bytes]) -> None:
        self.mav = _mav()
        self.mav.robust_parsing = True
        self.chunks = chunks
        self.posted: list[str] = []

    def recv(self) -> bytes:
        return self.chunks.pop(0) if self.chunks else b""

    def post_message(self, m) -> None:
        self.posted.append(m.get_type())


def test_receiver_counts_garbage_and_handler_errors_never_raises():
    frames = _frames(_mav(), 2)
    conn = _FakeConn([b"\x01garbage", frames[0][:5], frames[0][5:] + frames[1]])
    stats: Counter[str] = Counter()
    seen = []

    def handle(m) -> None:
        seen.append(m.time_boot_ms)
        if m.time_boot_ms == 1000:
            raise RuntimeError("handler bug")

    assert Receiver(stats, handle).poll(conn) is True
    assert seen == [0, 1000] and conn.posted == ["SYSTEM_TIME", "SYSTEM_TIME"]
    assert stats["bad_packets"] == 1 and stats["handler_errors"] == 1


def test_dispatch_table():
    calls = []
    d = Dispatch({"SYSTEM_TIME": lambda m: calls.append(m.time_boot_ms) or "done"})
    tx = _mav()
    m = parse_datagram(_frames(tx, 1)[0], _mav()).messages[0]
    assert "SYSTEM_TIME" in d and "HEARTBEAT" not in d
    assert d(m) == "done" and calls == [0]
    hb = parse_datagram(bytes(tx.heartbeat_encode(6, 8, 0, 0, 4).pack(tx)), _mav()).messages[0]
    assert d(hb, default="none") == "none"


@pytest.mark.parametrize("fmt,fields", [
    (events.EPISODE_START, {"episode": 3, "n_targets": 5}),
    (events.EPISODE_END, {"episode": 12, "reward": -40.0}),
    (events.INTERCEPT, {"callsign": "TGT02"}),
    (events.FAILSAFE_HOVER, {"silent_s": 5.2}),
    (events.ROSTER_ENTRY, {"episode": 1, "index": 0, "first": 0, "last": -1, "track_id": "v 1"}),
    (events.BATTERY_REPLACE, {"pack_id": 3, "threshold_cycles": 50, "probability": 0.73,
                              "cycle": 412}),
    (events.ARM_REFUSED, {"mode": "LAND"}),
])
def test_every_text_parses_back(fmt, fields):
    text = fmt(**fields)
    assert len(text) <= events.MAX_TEXT
    ev = events.parse_status_text(text)
    assert ev is not None and ev.kind == fmt.kind and ev.fields == fields


def test_texts_that_are_not_events():
    assert events.parse_status_text("EPISODE x start") is None
    assert events.parse_status_text("boat intercepted") is None  # not a target callsign
    assert events.EPISODE_END.parse(events.EPISODE_END(episode=1, reward=-12.4))["reward"] == -12
    assert events.split_text("a" * 120) == ["a" * 50, "a" * 50, "a" * 20]
    assert events.split_text("") == [""]
    kinds = [f.kind for f in events.FORMATS]
    assert len(set(kinds)) == len(kinds)


def test_target_ids_and_velocity():
    assert 0 < icao_for("v0") < 2 ** 24 and icao_for("v0") == icao_for("v0") != icao_for("v1")
    assert [callsign_for(i) for i in (0, 11)] == ["TGT01", "TGT12"]
    assert target_index("TGT12") == 11
    with pytest.raises(ValueError):
        target_index("BOAT1")
    v = np.array([3.0, -4.0])
    hv, hdg = encode_velocity(v)
    assert hv == 500 and np.allclose(decode_velocity(hv, hdg), v, atol=0.01)


def test_a_corrupted_message_id_is_malformed_not_a_message():
    from kestrel.mavlink.datagram import UNKNOWN_ID

    frame = bytearray(_frames(_mav(), 1)[0])
    frame[7] ^= 0x5A  # the message id's low byte: now an id outside the dialect, no CRC check
    got = parse_datagram(bytes(frame), _mav())
    assert got.messages == [] and got.bad == [UNKNOWN_ID]
    assert bad_data_kind(UNKNOWN_ID) == "bad_packets"


def test_intact_frames_of_a_corrupted_copy_are_not_delivered_twice():
    tx = _mav()
    step = _frames(tx, 1)[0] + bytes(tx.heartbeat_encode(6, 8, 0, 0, 4).pack(tx))
    copy = bytearray(step)
    copy[-5] ^= 0x01  # the copy's second frame is corrupted, its SYSTEM_TIME intact
    conn = _FakeConn([])
    stats: Counter[str] = Counter()
    seen: list[str] = []
    rx = Receiver(stats, lambda m: seen.append(m.get_type()))
    for data in (step, bytes(copy), step):
        rx._datagram(conn, data)  # as over UDP, one datagram at a time
    # one SYSTEM_TIME (a second would read as "an episode ended here"), one HEARTBEAT
    assert seen == ["SYSTEM_TIME", "HEARTBEAT"]
    assert stats["bad_crc"] == 1 and stats["duplicate_frames"] == 1 and stats["duplicates"] == 1
