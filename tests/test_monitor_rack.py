"""A rack on one monitor: packs interleaved on one bus (same PackIds from different DAQ nodes)
are reported exactly as each pack alone, and on a live bus the cycles that pass while the
monitor is down are counted -- on the bus and in the log -- never invented or dropped."""

from __future__ import annotations

import heapq
import logging
import uuid
from typing import Any

import can
import numpy as np
from test_monitor_core import frames, make_monitor
from test_monitor_support import trained_model

from firmware_sim.charger.pack import PackDesign
from firmware_sim.charger.stream import RackSpec, rack_samples, sample_frames
from kestrel.can import FrameCodec
from onboard.monitor.intake import bus_batches
from onboard.monitor.monitor import Monitor, MonitorHooks, MonitorSettings
from onboard.monitor.outputs import HealthReport

FAST = PackDesign(acceleration=25.0)


def _rack_messages(racks: list[RackSpec], cycles: int) -> list[can.Message]:
    """The frames of several racks merged in time order, as one bus carries them."""
    codec = FrameCodec()
    counters: dict[int, int] = {}
    out = []
    merged = heapq.merge(*[rack_samples(r, cycles, design=FAST) for r in racks],
                         key=lambda x: (x[0], x[1]))
    for t, idx, s in merged:
        n = counters.get(idx, 0)
        counters[idx] = n + 1
        out.extend(sample_frames(codec, s, idx, n % 16, t))
    return out


def _reports(msgs: list[can.Message]) -> dict[int, list[HealthReport]]:
    got: list[HealthReport] = []
    model = trained_model()
    Monitor(model, None, settings=MonitorSettings(threshold_w=40.0),
            hooks=MonitorHooks(on_health=got.append)).run_batches([msgs[i:i + 300] for i in
                                                                 range(0, len(msgs), 300)])
    out: dict[int, list[HealthReport]] = {}
    for r in got:
        out.setdefault(r.pack_id, []).append(r)
    return out


def test_interleaved_packs_give_each_pack_alone_s_reports() -> None:
    # packs 0, 1 on DAQ node 0 and 256, 257 on node 1: PackIds 0 and 1 appear twice
    racks = [RackSpec(2, first_seed=21, first_index=0, stagger_s=4000.0, seed=1),
             RackSpec(2, first_seed=23, first_index=256, stagger_s=4000.0, seed=2)]
    msgs = _rack_messages(racks, 2)
    rack = _reports(msgs)
    assert sorted(rack) == [0, 1, 256, 257]
    for idx in rack:  # each pack alone: its own frames (test_charger_stream: the same bytes
        # as that pack streamed by itself), at its own address
        alone = [m for m in msgs if (m.arbitration_id & 0xFF) - 0x50 == idx // 256
                 and m.data[0] == idx % 256]
        got = _reports(alone)
        assert list(got) == [idx] and len(got[idx]) >= 1
        assert rack[idx] == got[idx], idx
    assert len({r.median for reps in rack.values() for r in reps}) > 1  # packs differ


class _Out:
    """The monitors' output bus: decoded frames in order (each monitor's counters start
    afresh, so frames are decoded without the counter check)."""

    def __init__(self) -> None:
        self.db = FrameCodec().db
        self.frames: list[tuple[str, dict[str, Any]]] = []

    def send(self, m: can.Message, timeout: float | None = None) -> None:
        msg = self.db.get_message_by_frame_id(m.arbitration_id)
        self.frames.append((msg.name, msg.decode(m.data)))

    def named(self, name: str) -> list[dict[str, Any]]:
        return [sig for n, sig in self.frames if n == name]


def _drain(mon: Monitor, bus: can.BusABC) -> None:
    mon.run_batches(bus_batches(bus, poll_s=0.0, idle_timeout=0.01))


def test_cycles_sent_while_the_monitor_is_down_are_counted_on_the_bus(tmp_path, caplog
                                                                      ) -> None:
    n_cycles = 10
    msgs = frames(cycles=n_cycles, seed=3)
    rng = np.random.default_rng(7)
    for trial in range(4):
        chan = f"gap-{uuid.uuid4().hex[:8]}"
        down_at = int(rng.integers(len(msgs) // 5, len(msgs) // 2))
        up_at = down_at + int(rng.integers(len(msgs) // 4, len(msgs) // 3))  # > one cycle
        state = tmp_path / f"s{trial}"
        out = _Out()
        caplog.clear()
        with can.Bus(interface="virtual", channel=chan) as tx:
            rx = can.Bus(interface="virtual", channel=chan)
            first = make_monitor(out, state_dir=state)
            for m in msgs[:down_at]:
                tx.send(m)
            _drain(first, rx)
            rx.shutdown()  # the monitor is killed: no close(), nobody hears the next frames
            for m in msgs[down_at:up_at]:
                tx.send(m)
            with can.Bus(interface="virtual", channel=chan) as rx2, caplog.at_level(
                    logging.WARNING, "onboard.monitor.monitor"):
                second = make_monitor(out, state_dir=state)
                for m in msgs[up_at:]:
                    tx.send(m)
                _drain(second, rx2)
        s = second.summary()["packs"]["1"]
        health = out.named("PackHealth")
        reported = [int(h["Cycle"]) for h in health]
        fresh = sorted(set(reported))
        # the restart re-broadcasts the last report once; nothing else repeats
        assert len(reported) - len(fresh) <= 1, trial
        assert set(fresh) <= set(range(n_cycles))
        rejected = sum(first.summary()["packs"]["1"]["rejected"].values()) \
            + sum(s["rejected"].values())
        assert s["cycles_missed"] >= 1
        assert len(fresh) + rejected + s["cycles_missed"] == n_cycles, (trial, s)
        assert s["cycles_processed"] == len(fresh)
        # on the bus: each report after the outage carries the pack's missed count, and the
        # monitor's status frame the rack's total
        assert int(health[-1]["MissedCycles"]) == s["cycles_missed"]
        before = [h for h in health[:len(health) // 4]]
        assert before and all(int(h["MissedCycles"]) == 0 for h in before)
        status = out.named("MonitorStatus")
        assert int(status[-1]["CyclesMissed"]) == s["cycles_missed"]
        assert int(status[-1]["PacksTracked"]) == 1
        # and in the log: one WARNING naming the cycle numbers never seen
        lines = [r.getMessage() for r in caplog.records if "missed" in r.getMessage()]
        assert len(lines) == 1 and f"{s['cycles_missed']} cycle(s) missed" in lines[0]
