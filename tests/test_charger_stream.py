"""Streaming a pack onto CAN: clean DBC frames, paired counters, sim timestamps, logs."""

from __future__ import annotations

import time
import uuid
from pathlib import Path

import can
import pytest

from firmware_sim.charger.pack import PackDesign
from firmware_sim.charger.stand import COOL, DEAD, TestStand
from firmware_sim.charger.stream import SendOptions, stream_pack
from firmware_sim.cli import main
from kestrel.can import FrameCodec, open_bus
from kestrel.cli import InputError

FAST = PackDesign(acceleration=25.0)


def _channel() -> str:
    return f"charger-test-{uuid.uuid4().hex[:8]}"


def _drain(bus: can.BusABC) -> list[can.Message]:
    out = []
    while (m := bus.recv(timeout=0)) is not None:
        out.append(m)
    return out


def test_stream_to_death_decodes_cleanly_on_the_virtual_bus() -> None:
    chan = _channel()
    with open_bus("virtual", chan) as rx, open_bus("virtual", chan) as tx:
        summary = stream_pack(tx, pack_seed=3, pack_id=7, design=FAST)
        msgs = _drain(rx)
    assert summary.frames_sent == len(msgs)
    stand = TestStand(3, 7, design=FAST)
    expected = list(stand.samples())
    assert summary.death_cycle == stand.death_cycle == summary.cycles
    assert summary.samples == len(expected)

    codec = FrameCodec()
    frames = [codec.decode(m) for m in msgs]
    assert all(f is not None for f in frames)
    assert codec.stats.bad == 0 and codec.stats.lost == 0
    names = [f.name for f in frames]
    assert set(names) == {"ChargerCommand", "ChargerStatus", "PackTiming", "PackTelemetry"}
    stamps = [m.timestamp for m in msgs]
    assert stamps == sorted(stamps) and stamps[-1] == pytest.approx(expected[-1].sim_time_s)

    pairs = [(a, b) for a, b in zip(frames, frames[1:], strict=False)
             if a.name == "PackTiming"]
    assert len(pairs) == len(expected)
    for (timing, tele), s in zip(pairs, expected, strict=True):
        assert tele.name == "PackTelemetry"
        assert timing.signals["Counter"] == tele.signals["Counter"]
        assert timing.signals["PackId"] == tele.signals["PackId"] == 7
        assert timing.signals["Cycle"] == s.cycle and tele.signals["Phase"] == s.phase
        assert timing.signals["PhaseTime"] == pytest.approx(s.phase_time_s, abs=0.006)
        assert tele.signals["Voltage"] == pytest.approx(s.voltage_v, abs=0.0006)
        assert tele.timestamp == pytest.approx(s.sim_time_s)
    assert pairs[-1][1].signals["Phase"] == DEAD
    assert sum(1 for _, t in pairs if t.signals["Phase"] == COOL) > 40 * summary.cycles


def test_cycle_limit_stops_without_a_dead_frame_and_charger_frames_are_thinned() -> None:
    chan = _channel()
    with open_bus("virtual", chan) as rx, open_bus("virtual", chan) as tx:
        summary = stream_pack(tx, pack_seed=1, max_cycles=2,
                              options=SendOptions(charger_interval_s=120.0))
        msgs = _drain(rx)
    codec = FrameCodec()
    frames = [codec.decode(m) for m in msgs]
    assert summary.death_cycle is None and summary.cycles == 2
    assert all(f.signals.get("Phase", 0) != DEAD for f in frames)
    charger = [f for f in frames if f.name == "ChargerCommand"]
    gaps = [b.timestamp - a.timestamp for a, b in zip(charger, charger[1:], strict=False)]
    assert min(gaps) >= 120.0
    charging = [f for f in charger if f.signals["Control"] == 0]
    assert charging and all(f.signals["MaxChargeCurrent"] == pytest.approx(3.0) for f in charging)


def test_cli_log_file_replays_with_logreader(tmp_path: Path, capsys) -> None:
    log = tmp_path / "stand.log"
    chan = _channel()
    rc = main(["charger", "--stream", "--pack-seed", "2", "--cycles", "1", "--can-interface",
               "virtual", "--can-channel", chan, "--log", str(log)])
    assert rc == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1 and "frames" in out[0] and "1 cycles" in out[0]
    sent = int(out[0].split(": ")[1].split(" frames")[0])
    codec = FrameCodec()
    msgs = list(can.LogReader(str(log)))
    assert len(msgs) == sent
    assert all(codec.decode(m) is not None for m in msgs)
    assert codec.stats.bad == 0 and codec.stats.lost == 0


def test_rate_cap_paces_the_stream() -> None:
    chan = _channel()
    with open_bus("virtual", chan) as tx:
        t0 = time.perf_counter()
        summary = stream_pack(tx, pack_seed=1, max_cycles=1, options=SendOptions(rate=20000.0))
        wall = time.perf_counter() - t0
    assert wall >= summary.frames_sent / 20000.0 * 0.95


def test_bad_arguments_raise_input_error() -> None:
    with open_bus("virtual", _channel()) as tx:
        with pytest.raises(InputError, match="pack id"):
            stream_pack(tx, 1, pack_id=256)
        with pytest.raises(InputError, match="cycles"):
            stream_pack(tx, 1, max_cycles=0)
        with pytest.raises(InputError, match="rate"):
            stream_pack(tx, 1, options=SendOptions(rate=-5.0))


def test_rack_interleaves_packs_in_time_order_each_unchanged() -> None:
    from firmware_sim.charger.stream import RackSpec, stream_rack

    class Sink:
        def __init__(self) -> None:
            self.msgs: list[can.Message] = []

        def send(self, m: can.Message, timeout: float | None = None) -> None:
            self.msgs.append(m)

    rack = Sink()
    summary = stream_rack(rack, RackSpec(3, first_seed=5, first_index=255, stagger_s=3600.0),
                          1, design=FAST)
    assert summary.frames_sent == len(rack.msgs) and summary.packs == 3
    stamps = [m.timestamp for m in rack.msgs]
    assert stamps == sorted(stamps)
    codec = FrameCodec()
    by_pack: dict[tuple[int, int], list[bytes]] = {}
    first: dict[tuple[int, int], float] = {}
    for m in rack.msgs:
        f = codec.decode(m)
        assert f is not None and f.name in ("PackTiming", "PackTelemetry")
        by_pack.setdefault((f.node, int(f.signals["PackId"])), []).append(bytes(m.data))
        first.setdefault((f.node, int(f.signals["PackId"])), m.timestamp)
    assert codec.stats.bad == 0 and codec.stats.lost == 0
    assert sorted(by_pack) == [(0, 255), (1, 0), (1, 1)]
    for k, key in enumerate([(0, 255), (1, 0), (1, 1)]):
        alone = Sink()
        stream_rack(alone, RackSpec(1, first_seed=5 + k, first_index=255 + k), 1, design=FAST)
        assert by_pack[key] == [bytes(m.data) for m in alone.msgs], key
    # the clocks are staggered: each pack starts at its own offset within the stagger
    starts = sorted(first.values())
    assert len(set(starts)) == 3 and starts[-1] - starts[0] < 3600.0


def test_cli_streams_a_rack_and_refuses_indices_beyond_16_nodes(tmp_path: Path,
                                                                 capsys) -> None:
    log = tmp_path / "rack.log"
    rc = main(["charger", "--stream", "--packs", "2", "--pack-seed", "3", "--pack-id", "511",
               "--cycles", "1", "--ageing-acceleration", "25", "--can-channel", _channel(),
               "--log", str(log), "--rate", "bus"])
    assert rc == 0 and "rack of 2 packs" in capsys.readouterr().out
    codec = FrameCodec()
    frames = [codec.decode(m) for m in can.LogReader(str(log))]
    assert {(f.node, int(f.signals["PackId"])) for f in frames} == {(1, 255), (2, 0)}
    rc = main(["charger", "--stream", "--packs", "2", "--pack-seed", "3", "--pack-id", "4095"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "0..4095" in err[0]
