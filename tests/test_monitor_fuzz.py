"""Fuzzed buses: the monitor's reports equal a clean run's and every rejected frame is counted
under the reason it was built with.

The fuzz only adds frames to a clean two-pack stream (random ids, wrong DLCs, bad CRCs, error
and remote frames, corrupted copies, duplicates, replays of earlier frames of the same stream),
so the clean run is the right answer. Each added frame's expected reason is known from how it
was built, not from the decoder: a replay ``d`` frames back in its stream (1 <= d <=
16 - max_delta - 1) has counter delta ``16 - d`` and must be rejected as stale.
"""

from __future__ import annotations

import logging
from collections import Counter
from typing import Any

import can
import numpy as np
import pytest
from test_monitor_core import make_monitor

from kestrel.can import FrameCodec
from kestrel.can.e2e import CounterTracker, crc8_sae_j1850
from onboard.monitor.testsignals import interleave, pack_frames

PROTECTED_IDS = (0x18FF1550, 0x18FF1450, 0x18FF20A0, 0x18FF21A0, 0x18FF22A0, 0x18FF2FA0)
KNOWN = {0x1806E5F4: 8, 0x18FF50E5: 8, **{i: 8 for i in PROTECTED_IDS}}
MAX_REPLAY = 16 - CounterTracker().max_delta - 1


def _clean() -> list[can.Message]:
    codec = FrameCodec()
    return list(interleave(pack_frames(codec, 2, 8, seed=3), pack_frames(codec, 5, 8, seed=4)))


def _run(msgs: list[can.Message]) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    reports: list[Any] = []
    s = make_monitor(on_health=reports.append).run(msgs)
    return [r.as_dict() for r in reports], s


def _bad_crc(rng: np.random.Generator) -> can.Message:
    arb = int(rng.choice(PROTECTED_IDS))
    data = bytearray(rng.integers(0, 256, 8, dtype=np.uint8).tobytes())
    good = crc8_sae_j1850(arb.to_bytes(4, "big") + bytes(data[:-1]))
    data[-1] = good ^ int(rng.integers(1, 256))
    return can.Message(arbitration_id=arb, is_extended_id=True, data=bytes(data))


def _junk(rng: np.random.Generator) -> tuple[str, can.Message]:
    kind = ("unknown_id", "bad_dlc", "bad_crc", "not_data")[int(rng.integers(4))]
    if kind == "unknown_id":
        arb = int(rng.integers(0, 0x1FFFFFFF))
        while arb in KNOWN:
            arb = int(rng.integers(0, 0x1FFFFFFF))
        return kind, can.Message(arbitration_id=arb, is_extended_id=True,
                                 data=rng.integers(0, 256, int(rng.integers(0, 9)),
                                                   dtype=np.uint8).tobytes())
    if kind == "bad_dlc":
        arb = int(rng.choice(list(KNOWN)))
        n = int(rng.choice([k for k in range(9) if k != KNOWN[arb]]))
        return kind, can.Message(arbitration_id=arb, is_extended_id=True,
                                 data=rng.integers(0, 256, n, dtype=np.uint8).tobytes())
    if kind == "bad_crc":
        return kind, _bad_crc(rng)
    return kind, can.Message(arbitration_id=int(rng.choice(PROTECTED_IDS)), is_extended_id=True,
                             is_error_frame=bool(rng.random() < 0.5),
                             is_remote_frame=True, data=b"")


def fuzz(clean: list[can.Message], seed: int, rate: float = 0.08
         ) -> tuple[list[can.Message], Counter[str]]:
    """Clean frames with fuzz added after them; the expected count of each reject reason."""
    rng = np.random.default_rng(seed)
    codec = FrameCodec()
    history: dict[tuple[int, int], list[can.Message]] = {}
    out: list[can.Message] = []
    want: Counter[str] = Counter()
    for m in clean:
        out.append(m)
        key = (m.arbitration_id, int(codec.decode(m).signals["PackId"]))
        hist = history.setdefault(key, [])
        hist.append(m)
        r = rng.random()
        if r < rate / 4:
            kind, junk = _junk(rng)
            out.append(junk)
            want[kind] += 1
        elif r < rate / 2:  # a corrupted copy: CRC-8 catches every single-bit error
            data = bytearray(m.data)
            data[int(rng.integers(len(data)))] ^= 1 << int(rng.integers(8))
            out.append(can.Message(arbitration_id=m.arbitration_id, is_extended_id=True,
                                   data=bytes(data)))
            want["bad_crc"] += 1
        elif r < 3 * rate / 4:
            out.append(m)
            want["duplicate"] += 1
        elif r < rate and len(hist) > MAX_REPLAY:  # one replay between two genuine frames
            out.append(hist[-1 - int(rng.integers(1, MAX_REPLAY + 1))])
            want["stale"] += 1
    return out, want


@pytest.mark.parametrize("seed", range(10))
def test_fuzzed_stream_gives_the_clean_reports_and_counts_each_reject_by_reason(seed: int
                                                                               ) -> None:
    clean = _clean()
    ref_reports, ref = _run(clean)
    assert len(ref_reports) == 16 and ref["alerts"]
    msgs, want = fuzz(clean, seed)
    reports, s = _run(msgs)
    assert reports == ref_reports
    assert s["alerts"] == ref["alerts"]
    got = {k: v for k, v in s["frames"]["bad_by_kind"].items() if v}
    assert got == dict(want)
    assert set(want) >= {"duplicate", "stale", "bad_crc"}
    assert s["frames"]["lost"] == 0 and s["frames"]["ok"] == ref["frames"]["ok"]
    assert s["packs"] == ref["packs"]


def test_a_long_flood_is_summarised_in_a_bounded_log(caplog: pytest.LogCaptureFixture) -> None:
    rng = np.random.default_rng(7)
    clean = _clean()
    flood = [_bad_crc(rng) for _ in range(5000)]
    msgs = clean[:200] + flood + clean[200:]
    ref_reports, _ = _run(clean)
    with caplog.at_level(logging.WARNING):
        reports, s = _run(msgs)
    assert reports == ref_reports
    assert s["frames"]["bad_by_kind"]["bad_crc"] == 5000
    summaries = [r.getMessage() for r in caplog.records if "frames dropped so far" in
                 r.getMessage()]
    assert len(summaries) == 5 and summaries[-1].startswith("5000 frames dropped so far")
    assert "bad_crc 5000" in summaries[-1]
    assert len(caplog.records) <= 20
