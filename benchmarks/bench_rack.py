"""Benchmark: one monitor process for a rack of K packs on one CAN bus (numbers, no pass/fail).

For K = 1, 16, 128, 512 packs, a producer thread puts the rack's interleaved PackTiming /
PackTelemetry frames on a python-can ``virtual`` bus whose receive queue holds
``--rx-queue`` frames (when it is full the oldest frame is dropped, as a CAN controller's
receive FIFO would), and one :class:`onboard.monitor.Monitor` with ``--state`` (durability
``power``: one ``fdatasync`` per receive batch) reads it in receive batches
(:func:`onboard.monitor.intake.bus_batches`). Three paces:

* ``real``: the rack's real frame rate -- simulated time runs at wall-clock time (the stand
  samples every 20-60 s, so a pack sends about 2 frames per 40 s), from the moment every
  pack's clock has started;
* ``bus``: as fast as the Elcon bus carries, 250 kbit/s = 1,908 frames/s (131 bits per
  extended 8-byte frame before stuffing);
* ``flat``: no pacing and an unbounded receive queue: how many frames/s the monitor holds.

Per run: frames/s held (frames processed / wall time), frames dropped (sent - received),
per-cycle latency p50/p95 (from the send of the frame that completes a cooling rest to the
send of its PackHealth frame, the journal flush included), durable per-cycle cost (staging +
commit time of each receive batch divided by the cycles it completes), RSS after the
bus-rate run and its peak, the peak after the flat-out flood (the unbounded queue's frames),
and the RSS per pack once every pack is tracked (a segmenter and a tracker after one cycle
each; in a 30 s window only some of 512 staggered packs finish a rest). Each K runs in a
fresh process (the producer is a thread of it, with the interpreter's switch interval at
0.1 ms). Baselines measured in the
same run: today's method on the same frames at the bus rate (a full record of the pack's whole
state journaled per cycle), and the cost of one 500-byte append + ``fdatasync`` in the state
directory (the floor of any commit on this disk).

The rack's frames are built once per K before the timed runs: D = min(K, 4) distinct packs
are cycled on the simulated stand, and pack k replays distinct pack ``k % D``'s life from its
own DAQ address (PackId ``k % 256``, node ``k // 256``; CRC recomputed) with its own clock
offset, seeded, in ``[0, 10800)`` simulated seconds -- so packs are at different points of
their cycles, as in a rack.

Usage::

    nice -n 10 .venv/bin/python benchmarks/bench_rack.py [--model MODEL] [--json OUT]
        [--packs 1,16,128,512] [--window-s 30]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import numpy as np
from bench_monitor import train_model

import onboard.monitor.monitor as monitor_mod
from firmware_sim.charger.cli import BUS_FRAMES_PER_S
from firmware_sim.charger.stream import RackSpec, rack_samples, sample_frames
from kestrel.can import FrameCodec
from kestrel.can.e2e import _TABLE
from onboard.health.dpmixture import CoolingBehaviourModel
from onboard.monitor.intake import bus_batches
from onboard.monitor.monitor import Monitor, MonitorSettings

STAGGER_S = 10800.0
DISTINCT = 4
FRAMES_PER_CYCLE = 400  # about: 200 stand samples a cycle, two frames each


@dataclass
class Frames:
    """A rack's frames in send order: ids, 8-byte payloads, simulated send times."""

    ids: np.ndarray
    data: np.ndarray
    t: np.ndarray

    def __len__(self) -> int:
        return len(self.ids)

    def message(self, i: int, timestamp: float) -> can.Message:
        return can.Message(arbitration_id=int(self.ids[i]), is_extended_id=True,
                           data=self.data[i].tobytes(), timestamp=timestamp)


def pack_life(seed: int, cycles: int) -> Frames:
    """One pack's frames (PackId 0, node 0) for ``cycles`` cycles."""
    codec = FrameCodec()
    ids, data, ts = [], [], []
    counters = 0
    for t, _idx, s in rack_samples(RackSpec(1, first_seed=seed), cycles):
        for m in sample_frames(codec, s, 0, counters % 16, t):
            ids.append(m.arbitration_id)
            data.append(np.frombuffer(m.data, np.uint8))
            ts.append(t)
        counters += 1
    return Frames(np.asarray(ids, np.uint32), np.stack(data), np.asarray(ts))


def _crc8(ids: np.ndarray, data: np.ndarray) -> np.ndarray:
    """CRC-8/SAE-J1850 of id (4 bytes, big-endian) + payload bytes 0..6, vectorised."""
    table = np.asarray(_TABLE, np.uint8)
    crc = np.full(len(ids), 0xFF, np.uint8)
    cols = [(ids >> s) & 0xFF for s in (24, 16, 8, 0)] + [data[:, j] for j in range(7)]
    for col in cols:
        crc = table[crc ^ col.astype(np.uint8)]
    return crc ^ 0xFF


def rack_frames(k: int, n_frames: int, lives: dict[int, Frames], seed: int = 0,
                t_from: float = 0.0) -> Frames:
    """The first ``n_frames`` frames at or after rack time ``t_from`` (in time order) of a
    rack of ``k`` packs (each pack's life is cut to what it can contribute, so that a big
    rack is built in bounded memory)."""
    offsets = np.random.default_rng(seed).uniform(0.0, STAGGER_S, k)
    cap = math.ceil(3 * n_frames / k + t_from / 10.0) + 5 * FRAMES_PER_CYCLE
    parts_id, parts_data, parts_t = [], [], []
    for p in range(k):
        life = lives[p % DISTINCT]
        data = life.data[:cap].copy()
        data[:, 0] = p % 256
        ids = life.ids[:cap] + np.uint32(p // 256)
        data[:, 7] = _crc8(ids, data)
        parts_id.append(ids)
        parts_data.append(data)
        parts_t.append(life.t[:cap] + offsets[p])
    t = np.concatenate(parts_t)
    order = np.argsort(t, kind="stable")
    order = order[t[order] >= t_from][:n_frames]
    t_last = t[order[-1]]
    for part, life in zip(parts_t, (lives[p % DISTINCT] for p in range(k)), strict=True):
        if len(part) < len(life.t) and part[-1] <= t_last:
            raise RuntimeError("a pack's life was cut inside the window: raise the cap")
    return Frames(np.concatenate(parts_id)[order], np.concatenate(parts_data)[order], t[order])


def _rss_mb() -> float:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * resource.getpagesize() / 2**20


class _Sink:
    """The monitor's output bus: per-cycle latency from each PackHealth frame's timestamp
    (the wall time its completing frame was sent, see :func:`run_rack`)."""

    def __init__(self, health_id: int) -> None:
        self.health_id = health_id
        self.latency: list[float] = []

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if msg.arbitration_id == self.health_id and msg.timestamp > 0:
            self.latency.append(time.time() - msg.timestamp)


class _TimedStore:
    """Times the monitor's staging + commit per receive batch and counts its cycles."""

    def __init__(self, mon: Monitor) -> None:
        self.per_cycle: list[float] = []
        self._t = 0.0
        self._cycles = 0
        store = mon.store
        assert store is not None
        for name in ("stage", "stage_cycle", "commit"):
            setattr(store, name, self._wrap(getattr(store, name), name))

    def _wrap(self, fn: Callable[..., Any], name: str) -> Callable[..., Any]:
        def timed(*a: Any, **kw: Any) -> Any:
            t0 = time.perf_counter()
            out = fn(*a, **kw)
            self._t += time.perf_counter() - t0
            if name == "stage_cycle" and a[2] is not None or name == "stage" \
                    and a[1].get("last_health") is not None:
                self._cycles += 1
            if name == "commit" and self._cycles:
                self.per_cycle.extend([self._t / self._cycles] * self._cycles)
            if name == "commit":
                self._t, self._cycles = 0.0, 0
            return out
        return timed


def _producer(bus: can.BusABC, frames: Frames, pace: str, window_s: float,
              done: threading.Event, sent: list[int]) -> None:
    t0 = time.perf_counter()
    sim0 = float(frames.t[0]) if len(frames) else 0.0
    for i in range(len(frames)):
        if pace == "bus":
            target = i / BUS_FRAMES_PER_S
        elif pace == "real":
            target = float(frames.t[i]) - sim0
        else:
            target = 0.0
        if target > window_s:
            break
        ahead = target - (time.perf_counter() - t0)
        if ahead > 0.0005:
            time.sleep(ahead)
        bus.send(frames.message(i, 0.0))
        sent[0] += 1
    if pace == "real":  # the rack stays on the bus for the whole window
        time.sleep(max(0.0, window_s - (time.perf_counter() - t0)))
    done.set()


@dataclass(frozen=True)
class RunSpec:
    """One timed run: K packs, pace, whether the whole state is journaled per cycle."""

    packs: int
    pace: str
    full_records: bool
    window_s: float
    rx_queue: int


def run_rack(model: Any, frames: Frames, spec: RunSpec, root: Path) -> dict[str, Any]:
    """Stream ``frames`` at ``spec.pace`` to a monitor with durable state; the numbers."""
    chan = f"rack-{spec.packs}-{spec.pace}-{spec.full_records}-{time.monotonic_ns()}"
    rx_queue = 0 if spec.pace == "flat" else spec.rx_queue
    state_dir = root / chan
    old_small = monitor_mod.SMALL_STATE_BYTES
    if spec.full_records:  # today's method: every record holds the pack's whole state
        monitor_mod.SMALL_STATE_BYTES = 1 << 40
    try:
        rss0 = _rss_mb()
        codec = FrameCodec()
        sink = _Sink(codec.message("PackHealth").frame_id)
        mon = Monitor(model, sink, settings=MonitorSettings(heartbeat=False),  # type: ignore
                      state_dir=state_dir)
        timer = _TimedStore(mon)
        done, sent = threading.Event(), [0]
        with can.Bus(interface="virtual", channel=chan, rx_queue_size=rx_queue) as rx, \
                can.Bus(interface="virtual", channel=chan, preserve_timestamps=False) as tx:
            prod = threading.Thread(target=_producer, args=(tx, frames, spec.pace,
                                                           spec.window_s, done, sent))
            t0 = time.perf_counter()
            prod.start()
            got = [0]
            for batch in bus_batches(rx, stop=lambda: done.is_set() and got[0] >= sent[0],
                                     poll_s=0.01, idle_timeout=spec.window_s + 2.0):
                mon.process_batch(batch)
                got[0] += len(batch)
            wall = time.perf_counter() - t0
            prod.join()
        rss1 = _rss_mb()
        packs_seen = len(mon.packs)
        mon.close()
    finally:
        monitor_mod.SMALL_STATE_BYTES = old_small
    shutil.rmtree(state_dir, ignore_errors=True)
    lat = np.asarray(sink.latency) * 1e3
    dur = np.asarray(timer.per_cycle) * 1e3
    return {
        "packs": spec.packs, "pace": spec.pace, "full_records": spec.full_records,
        "rx_queue": rx_queue, "frames_sent": sent[0], "frames_received": got[0],
        "dropped": sent[0] - got[0], "lost_by_counter": mon.codec.stats.lost, "wall_s": wall,
        "frames_per_s": got[0] / wall if wall > 0 else math.nan,
        "cycles": len(lat), "packs_seen": packs_seen,
        "latency_p50_ms": _q(lat, 50), "latency_p95_ms": _q(lat, 95),
        "durable_p50_ms": _q(dur, 50), "durable_p95_ms": _q(dur, 95),
        "durable_mean_ms": float(dur.mean()) if len(dur) else None,
        "checkpoints": mon.store.journal.checkpoints if mon.store else 0,
        "rss_per_pack_kb": (rss1 - rss0) * 1024 / spec.packs, "rss_mb": rss1,
        "maxrss_so_far_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    }


def rack_memory(model: Any, k: int) -> dict[str, float]:
    """RSS a monitor needs per pack once every one of ``k`` packs is tracked: its segmenter
    and a tracker after one cycle (the bus-rate window reaches only some packs' first rest)."""
    mon = Monitor(model, None, settings=MonitorSettings(heartbeat=False))
    t = np.arange(60) * 30.0
    v, e = 8.3 + 0.4 * np.exp(-t / 500.0), 35.0 - 0.002 * t
    rss0 = _rss_mb()
    for p in range(k):
        pr = mon._pack(p)
        pr.tracker = mon._new_tracker()
        pr.tracker.update(t, v, e, 0)
    rss1 = _rss_mb()
    return {"tracked_rss_per_pack_kb": (rss1 - rss0) * 1024 / k,
            "tracked_rss_mb": rss1}


def _q(a: np.ndarray, q: float) -> float | None:
    return float(np.percentile(a, q)) if len(a) else None


def _fmt(x: float | None, spec: str = ".2f") -> str:
    return "-" if x is None else format(x, spec)


def _lives_needed(ks: list[int], n_bus: int) -> dict[int, int]:
    """Cycles each distinct pack needs so that no run's window runs dry."""
    need = {d: 2 for d in range(DISTINCT)}
    for k in ks:
        for d in range(min(k, DISTINCT)):
            share = math.ceil(k / DISTINCT) if k >= DISTINCT else 1
            need[d] = max(need[d], math.ceil(n_bus / k * share / FRAMES_PER_CYCLE) + 2)
    return need


def _fdatasync_ms(path: Path, n: int = 40) -> float:
    """Median cost of appending 500 bytes and one fdatasync here: the floor of a commit."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    dt = []
    try:
        for _ in range(n):
            t0 = time.perf_counter()
            os.write(fd, b"x" * 500)
            os.fdatasync(fd)
            dt.append(time.perf_counter() - t0)
    finally:
        os.close(fd)
    return float(np.median(dt) * 1e3)


def _load_lives(path: Path) -> dict[int, Frames]:
    z = np.load(path)
    return {d: Frames(z[f"ids{d}"], z[f"data{d}"], z[f"t{d}"]) for d in range(DISTINCT)}


def run_packs(model_path: Path, lives_path: Path, k: int, args: argparse.Namespace
              ) -> list[dict[str, Any]]:
    """Every run for ``k`` packs, in this process (a fresh one per K)."""
    model = CoolingBehaviourModel.load(model_path)
    # the producer thread shares the interpreter with the monitor: hand the GIL over every
    # 0.1 ms (not 5 ms) so that it never holds the monitor up after a flush returns
    sys.setswitchinterval(1e-4)
    n_bus = int(BUS_FRAMES_PER_S * args.window_s)
    lives = _load_lives(lives_path)
    frames = rack_frames(k, n_bus * 3, lives)
    # the real rate starts once every pack's clock has started
    real = rack_frames(k, 2 * k + 16, lives, t_from=STAGGER_S)
    root = Path(tempfile.mkdtemp(prefix=f"bench-rack-{k}-"))
    floor = _fdatasync_ms(root / "probe")
    mem = rack_memory(model, k)  # first, in this fresh process: its growth is its own
    rows = []
    for pace, full, window in (("bus", False, args.window_s),
                               ("bus", True, args.window_s / 2),
                               ("flat", False, args.window_s / 3),
                               ("real", False, args.real_window_s)):
        rows.append(run_rack(model, real if pace == "real" else frames,
                             RunSpec(k, pace, full, window, args.rx_queue), root))
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    for r in rows:
        r["peak_rss_mb"] = peak
        r["fdatasync_500b_ms"] = floor
        r.update(mem)
    shutil.rmtree(root, ignore_errors=True)
    return rows


def _print(k: int, rows: list[dict[str, Any]]) -> None:
    for r in rows:
        label = "full-state records" if r["full_records"] else "cycle records"
        print(f"K={k:3d} {r['pace']:4s} {label:18s} {r['frames_per_s']:8.0f} frames/s, "
              f"dropped {r['dropped']}, cycles {r['cycles']}, latency p50/p95 "
              f"{_fmt(r['latency_p50_ms'])}/{_fmt(r['latency_p95_ms'])} ms, durable p50/p95 "
              f"{_fmt(r['durable_p50_ms'])}/{_fmt(r['durable_p95_ms'])} ms per cycle",
              flush=True)
    new, old = rows[0], rows[1]
    ratio = (old["durable_p50_ms"] / new["durable_p50_ms"]
             if new["durable_p50_ms"] and old["durable_p50_ms"] else math.nan)
    print(f"K={k:3d} RSS {new['rss_mb']:.0f} MB after the bus-rate run (peak "
          f"{new['maxrss_so_far_mb']:.0f} MB; {new['peak_rss_mb']:.0f} MB after the flat-out "
          f"flood), {new['tracked_rss_per_pack_kb']:.0f} KB per pack with every pack tracked "
          f"({new['tracked_rss_mb']:.0f} MB); durable per cycle at the bus rate: "
          f"cycle records {_fmt(new['durable_p50_ms'])} ms vs today's whole-state records "
          f"{_fmt(old['durable_p50_ms'])} ms (median; baseline / new = {ratio:.2f}); one "
          f"500-byte append + fdatasync here costs {new['fdatasync_500b_ms']:.2f} ms", flush=True)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", help="trained model (default: train bench_monitor.py's)")
    ap.add_argument("--packs", default="1,16,128,512", help="comma-separated K values")
    ap.add_argument("--window-s", type=float, default=30.0,
                    help="wall seconds of traffic per bus-rate run (default 30; flat-out "
                         "runs send a third of it, the whole-state baseline half)")
    ap.add_argument("--real-window-s", type=float, default=10.0,
                    help="wall seconds per real-rate run (default 10)")
    ap.add_argument("--rx-queue", type=int, default=1024,
                    help="receive queue of the monitor's bus in frames (default 1024)")
    ap.add_argument("--json", help="write the numbers here")
    ap.add_argument("--one", type=int, help=argparse.SUPPRESS)  # child: one K
    ap.add_argument("--lives", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one is not None:
        rows = run_packs(Path(args.model), Path(args.lives), args.one, args)
        Path(args.json).write_text(json.dumps(rows))
        return 0
    ks = [int(x) for x in args.packs.split(",")]
    tmp = Path(tempfile.mkdtemp(prefix="bench-rack-"))
    model_path = Path(args.model) if args.model else tmp / "model.json"
    if not args.model:
        train_model(model_path)
    need = _lives_needed(ks, int(BUS_FRAMES_PER_S * args.window_s))
    t0 = time.perf_counter()
    lives = {d: pack_life(d, need[d]) for d in range(DISTINCT)}
    lives_path = tmp / "lives.npz"
    np.savez(lives_path, **{f"{n}{d}": getattr(f, n) for d, f in lives.items()
                            for n in ("ids", "data", "t")})
    print(f"built {DISTINCT} pack lives ({sum(len(v) for v in lives.values()):,} frames, "
          f"cycles {list(need.values())}) in {time.perf_counter() - t0:.0f} s", flush=True)
    rows = []
    for k in ks:  # each K in a fresh process, so that its RSS is its own
        out = tmp / f"rows{k}.json"
        subprocess.run([sys.executable, __file__, "--one", str(k), "--model", str(model_path),
                        "--lives", str(lives_path), "--json", str(out), "--window-s",
                        str(args.window_s), "--real-window-s", str(args.real_window_s),
                        "--rx-queue", str(args.rx_queue)], check=True)
        got = json.loads(out.read_text())
        _print(k, got)
        rows.extend(got)
    if args.json:
        Path(args.json).write_text(json.dumps({"rows": rows, "rx_queue": args.rx_queue,
                                               "window_s": args.window_s,
                                               "stagger_s": STAGGER_S,
                                               "distinct_packs": DISTINCT}, indent=2))
    shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
