"""The DBC codec and its end-to-end protection (kestrel.can.codec / e2e)."""

from __future__ import annotations

import can
import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from kestrel.can import DBC_PATH, FrameCodec
from kestrel.can.e2e import CounterStatus, CounterTracker, crc8_sae_j1850

TELEMETRY = {"PackId": 3, "Phase": 2, "Voltage": 16.234, "Temperature": 31.5, "Current": -1.2}


def test_crc8_matches_the_catalogue_check_value():
    # CRC-8/SAE-J1850 check value from the CRC catalogue.
    assert crc8_sae_j1850(b"123456789") == 0x4B
    assert crc8_sae_j1850(b"") == 0x00


def test_dbc_defines_the_elcon_charger_frames():
    db = cantools.database.load_file(str(DBC_PATH))
    cmd = db.get_message_by_frame_id(0x1806E5F4)
    status = db.get_message_by_frame_id(0x18FF50E5)
    assert cmd.is_extended_frame and status.is_extended_frame
    # Elcon convention: big-endian 0.1 V / 0.1 A; 14.4 V 2.5 A -> 0x0090, 0x0019
    data = cmd.encode({"MaxChargeVoltage": 14.4, "MaxChargeCurrent": 2.5, "Control": 0})
    assert data[:5] == bytes([0x00, 0x90, 0x00, 0x19, 0x00])


def test_round_trip_of_every_protected_message_fills_counter_and_crc():
    tx, rx = FrameCodec(), FrameCodec()
    for i in range(20):
        msg = tx.encode("PackTelemetry", TELEMETRY, timestamp=float(i))
        frame = rx.decode(msg)
        assert frame is not None
        assert frame.signals["Counter"] == i % 16
        assert frame.signals["Voltage"] == pytest.approx(16.234)
        assert frame.timestamp == float(i)
    assert rx.stats.ok == 20 and rx.stats.bad == 0 and rx.stats.lost == 0


def test_corruption_loss_duplicates_and_unknown_ids_are_counted():
    tx, rx = FrameCodec(), FrameCodec()
    msgs = [tx.encode("PackTelemetry", TELEMETRY) for _ in range(6)]
    assert rx.decode(msgs[0]).counter_status is CounterStatus.FIRST
    assert rx.decode(msgs[0]) is None  # replayed
    assert rx.stats.duplicate == 1
    bad = bytearray(msgs[1].data)
    bad[2] ^= 0x01
    corrupted = can.Message(arbitration_id=msgs[1].arbitration_id, data=bad, is_extended_id=True)
    assert rx.decode(corrupted) is None
    assert rx.stats.bad_crc == 1
    after_gap = rx.decode(msgs[4])  # 1..3 never arrived (1 was corrupted)
    assert after_gap is not None and after_gap.counter_status is CounterStatus.LOST
    assert rx.stats.lost == 3
    assert rx.decode(msgs[5]).counter_status is CounterStatus.OK
    assert rx.decode(can.Message(arbitration_id=0x123, data=b"\x00" * 8)) is None
    assert rx.stats.unknown_id == 1
    short = can.Message(arbitration_id=msgs[5].arbitration_id, data=msgs[5].data[:7],
                        is_extended_id=True)
    assert rx.decode(short) is None
    assert rx.stats.bad_dlc == 1
    error_frame = can.Message(arbitration_id=msgs[5].arbitration_id, is_error_frame=True,
                              is_extended_id=True)
    assert rx.decode(error_frame) is None
    assert rx.stats.not_data == 1
    assert rx.stats.bad == 5 and rx.stats.as_dict()["not_data"] == 1


def test_out_of_range_values_are_rejected_even_with_a_valid_crc():
    tx, rx = FrameCodec(), FrameCodec()
    # Phase is 4 bits (0..15 encodable) but the DBC range is 0..4.
    m = tx.message("PackTelemetry")
    raw = dict(TELEMETRY, Phase=9, Counter=0, CRC=0)
    data = bytearray(m.encode(raw, strict=False))
    data[-1] = crc8_sae_j1850(m.frame_id.to_bytes(4, "big") + bytes(data[:-1]))
    msg = can.Message(arbitration_id=m.frame_id, data=bytes(data), is_extended_id=True)
    assert rx.decode(msg) is None
    assert rx.stats.out_of_range == 1


def test_counters_are_per_pack():
    tx, rx = FrameCodec(), FrameCodec()
    for pack in (1, 2, 1, 2):
        assert rx.decode(tx.encode("PackTelemetry", dict(TELEMETRY, PackId=pack))) is not None
    assert rx.stats.lost == 0 and rx.stats.duplicate == 0


def test_counter_tracker_semantics():
    tr = CounterTracker()
    assert tr.check("a", 14) == (CounterStatus.FIRST, 0)
    assert tr.check("a", 15) == (CounterStatus.OK, 0)
    assert tr.check("a", 0) == (CounterStatus.OK, 0)  # wraps
    assert tr.check("a", 0) == (CounterStatus.DUPLICATE, 0)
    assert tr.check("a", 3) == (CounterStatus.LOST, 2)
    assert tr.check("a", 7) == (CounterStatus.LOST, 3)  # delta 4 = max_delta: still a loss


def test_stale_counters_are_rejected_with_a_bounded_delta():
    tr = CounterTracker()
    for c in range(10):
        tr.check("s", c)
    for back in range(1, 12):  # a replay of a frame 1..11 frames old: delta 15..5
        assert tr.check("s", (9 - back) % 16) == (CounterStatus.STALE, 0), back
    assert tr.check("s", 10) == (CounterStatus.OK, 0)  # the stream goes on unharmed
    # a real loss of 8 frames: rejected until three in order resynchronise the stream
    assert tr.check("s", 3) == (CounterStatus.STALE, 0)
    assert tr.check("s", 4) == (CounterStatus.STALE, 0)
    assert tr.check("s", 5) == (CounterStatus.LOST, 10)
    assert tr.check("s", 6) == (CounterStatus.OK, 0)


def test_codec_drops_a_replayed_frame_as_stale():
    tx, rx = FrameCodec(), FrameCodec()
    msgs = [tx.encode("PackTelemetry", TELEMETRY) for _ in range(8)]
    for m in msgs:
        assert rx.decode(m) is not None
    assert rx.decode(msgs[2]) is None
    assert rx.stats.stale == 1 and rx.stats.lost == 0 and rx.stats.ok == 8


@settings(max_examples=300, deadline=None)
@given(
    arb=st.one_of(st.sampled_from([0x18FF1450, 0x18FF1550, 0x18FF50E5, 0x1806E5F4, 0x18FF2FA0]),
                  st.integers(0, 0x1FFFFFFF)),
    data=st.binary(min_size=0, max_size=8),
    ext=st.booleans(),
)
def test_decoder_puts_arbitrary_frames_in_the_right_bucket(arb, data, ext):
    rx = FrameCodec()
    if not ext:
        arb &= 0x7FF
    msg = can.Message(arbitration_id=arb, data=data, is_extended_id=ext)
    found = rx._by_id.get((arb, ext))
    m = None if found is None else found[0]
    got = rx.decode(msg)
    buckets = {k: v for k, v in rx.stats.as_dict().items() if v}
    if m is None:
        want = "unknown_id"
    elif len(data) != m.length:
        want = "bad_dlc"
    elif "CRC" in [sig.name for sig in m.signals] and crc8_sae_j1850(
            arb.to_bytes(4, "big") + data[:-1]) != data[-1]:
        want = "bad_crc"
    else:  # intact: decoded, or a value outside its DBC range
        want = "ok" if got is not None else "out_of_range"
    assert buckets == {want: 1}
    assert (got is not None) == (want == "ok")


def test_several_daq_nodes_send_one_message_from_consecutive_addresses():
    tx, rx = FrameCodec(), FrameCodec()
    assert tx.nodes("PackTiming") == tx.nodes("PackTelemetry") == 16
    assert tx.nodes("PackHealth") == 1
    base = tx.message("PackTiming").frame_id
    a = tx.encode("PackTiming", {"PackId": 1, "Cycle": 3, "PhaseTime": 1.0}, node=0)
    b = tx.encode("PackTiming", {"PackId": 1, "Cycle": 4, "PhaseTime": 1.0}, node=15)
    assert (a.arbitration_id, b.arbitration_id) == (base, base + 15)
    fa, fb = rx.decode(a), rx.decode(b)
    assert (fa.node, fb.node) == (0, 15) and fb.signals["Cycle"] == 4
    # each node has its own counter stream: both are first frames, nothing lost
    assert fa.signals["Counter"] == fb.signals["Counter"] == 0 and rx.stats.lost == 0
    # the CRC covers the id actually sent: a frame moved to another node's id is refused
    moved = can.Message(arbitration_id=base + 1, data=a.data, is_extended_id=True)
    assert rx.decode(moved) is None and rx.stats.bad_crc == 1
    beyond = can.Message(arbitration_id=base + 16, data=a.data, is_extended_id=True)
    assert rx.decode(beyond) is None and rx.stats.unknown_id == 1
    with pytest.raises(ValueError, match="node 16"):
        tx.encode("PackTiming", {"PackId": 1, "Cycle": 3, "PhaseTime": 1.0}, node=16)
    with pytest.raises(ValueError, match="node 1"):
        tx.encode("PackHealth", {"PackId": 1, "Cycle": 3, "BehaviourId": 0,
                                 "ProbReplace": 0.1}, node=1)


def test_monitor_status_and_missed_cycles_round_trip():
    tx, rx = FrameCodec(), FrameCodec()
    m = tx.encode("MonitorStatus", {"PacksTracked": 512, "CyclesMissed": 70000,
                                    "RestsRejected": 9})
    f = rx.decode(m)
    assert f.name == "MonitorStatus" and f.signals["PacksTracked"] == 512
    assert f.signals["CyclesMissed"] == 70000 and f.signals["RestsRejected"] == 9
    h = rx.decode(tx.encode("PackHealth", {"PackId": 3, "Shelf": 1, "Cycle": 7,
                                           "BehaviourId": 2, "ProbReplace": 0.2,
                                           "MissedCycles": 5}))
    assert (h.signals["Shelf"], h.signals["PackId"], h.signals["MissedCycles"]) == (1, 3, 5)
