"""Benchmarks of the onboard monitor (numbers for the README; no pass/fail).

1. Frame decode + validate throughput of ``kestrel.can.FrameCodec.decode`` (DLC, CRC-8,
   ranges, rolling counters) on the simulator's real traffic, against the named baseline
   measured in the same run: raw ``cantools`` ``Database.decode_message`` (no validation).
   Target >= 20,000 frames/s.
2. Per-cycle monitor update: wall time of the ``Monitor.process`` call that completes a
   cooling rest (segment validation, spike removal, behaviour posterior eqs. 4.7-4.8,
   remaining-life update eq. 4.10, health frames), without and with ``--state`` persistence
   (one journal commit per cycle). Target < 5 ms.
3. Durable state per cycle at the store layer, K = 1 .. 512 packs of real state (a pack's
   state half-way through its life) on one monitor, four methods interleaved cycle by cycle:
   the whole-file rewrite of 0.1.0 (temp file, fsync, rename, fsync of the directory), a
   journal record of the pack's whole state per cycle (the journal before cycle records) with
   the tracker's joint dense (20 x 452 floats, as the tracker wrote it until it stored only
   its support) and as the tracker writes it now, and the cycle record (the pack's fields and
   the tracker's input, one fdatasync; the rolling checkpoint's full records included when
   they fall due); group commit of a receive batch that completes a cycle of every pack;
   process-only durability without a flush. Target median < 5 ms, flat in K.
4. Peak memory (max RSS) of ``onboard monitor`` replaying a short and a full-life candump log
   in a subprocess (``resource.getrusage(RUSAGE_CHILDREN)``), against the named baseline of a
   bare interpreter importing the same modules. Target < 150 MB, and flat in run length.

Usage::

    .venv/bin/python benchmarks/bench_monitor.py [--model MODEL] [--json OUT]

Without ``--model`` a small model is trained first from a simulated 4-pack stand.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import can
import numpy as np

from firmware_sim.charger.stand import TestStand
from firmware_sim.charger.stream import SendOptions, stream_pack
from kestrel.atomic import write_json_atomic
from kestrel.can import FrameCodec
from onboard.health.data import CoolingCycle
from onboard.health.dpmixture import CoolingBehaviourModel
from onboard.health.life import RemainingLifeTracker
from onboard.monitor.journal import encode_cycle_record, encode_record
from onboard.monitor.monitor import Monitor, MonitorHooks
from onboard.monitor.state import StateStore, TrackerIO, read_state

BENCH_PACK_SEED = 101


class _Sink:
    """A bus stand-in that keeps what is sent (stream_pack only calls ``send``)."""

    def __init__(self) -> None:
        self.frames: list[can.Message] = []

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.frames.append(msg)


def train_model(path: Path, seeds: tuple[int, ...] = (1, 2, 3, 4)) -> float:
    t0 = time.perf_counter()
    cycles, remaining = [], []
    for seed in seeds:
        stand = TestStand(seed, pack_id=seed, record_all=False)
        rows: dict[int, list[tuple[float, float, float]]] = {}
        for s in stand.samples():
            if s.phase == 2:
                rows.setdefault(s.cycle, []).append((s.phase_time_s, s.voltage_v, s.temp_c))
        for c, r in rows.items():
            a = np.asarray(r)
            cycles.append(CoolingCycle(str(seed), c, a[:, 0], a[:, 1], a[:, 2]))
            remaining.append(int(stand.death_cycle) - c)
    CoolingBehaviourModel(n_sweeps=10, random_state=0).fit(cycles, remaining).save(path)
    return time.perf_counter() - t0


def bench_decode(frames: list[can.Message], repeats: int = 3) -> dict[str, float]:
    db = FrameCodec().db
    best_raw = best_codec = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        for m in frames:
            db.decode_message(m.arbitration_id, m.data)
        best_raw = min(best_raw, time.perf_counter() - t0)
        codec = FrameCodec()
        codec.db  # noqa: B018 - load the DBC outside the timed loop
        t0 = time.perf_counter()
        for m in frames:
            codec.decode(m)
        best_codec = min(best_codec, time.perf_counter() - t0)
        assert codec.stats.ok == len(frames), codec.stats
    n = len(frames)
    return {"frames": n, "codec_fps": n / best_codec, "cantools_fps": n / best_raw,
            "codec_over_cantools": best_raw / best_codec}


def bench_cycle_update(model: CoolingBehaviourModel, frames: list[can.Message],
                       state_dir: Path | None) -> dict[str, float]:
    reports: list[Any] = []
    mon = Monitor(model, None, state_dir=state_dir, hooks=MonitorHooks(on_health=reports.append))
    per_cycle, per_frame = [], []
    for m in frames:
        n = len(reports)
        t0 = time.perf_counter()
        mon.process(m)
        dt = time.perf_counter() - t0
        (per_cycle if len(reports) > n else per_frame).append(dt)
    a = np.asarray(per_cycle) * 1e3
    return {"cycles": len(a), "median_ms": float(np.median(a)),
            "p95_ms": float(np.percentile(a, 95)), "max_ms": float(a.max()),
            "other_frames_us_mean": float(np.mean(per_frame) * 1e6)}


def _stats_ms(dt: list[float]) -> dict[str, float]:
    a = np.asarray(dt) * 1e3
    return {"median_ms": float(np.median(a)), "p95_ms": float(np.percentile(a, 95)),
            "mean_ms": float(a.mean())}


def _timed(dt: list[float], fn: Any, *args: Any) -> None:
    t0 = time.perf_counter()
    fn(*args)
    dt.append(time.perf_counter() - t0)


def bench_store(template: dict[str, Any], tracker: Any, root: Path, k: int, cycles: int
                ) -> dict[str, Any]:
    """Per-cycle cost of making one pack's new cycle durable, with ``k`` packs' state, by
    four methods measured interleaved (cycle c of each method back to back, so the disk's
    mood is the same for all): the whole-file rewrite of 0.1.0, a journal record of the
    pack's whole state (``tracker.to_state()`` and its encoding included; its joint dense or
    as the tracker stores it), and a cycle record
    (the pack's fields and the tracker's input; the rolling checkpoint's full records
    included when they fall due)."""
    fields = {kk: v for kk, v in template.items() if kk not in ("tracker", "format", "version")}
    inp = {"posterior": [1.0 / 20] * 20}

    def full_state(p: int, c: int) -> dict[str, Any]:
        return {**fields, "pack_id": p % 256, "shelf": p // 256, "last_cycle": c,
                "tracker": tracker.to_state()}

    def dense(p: int, c: int) -> dict[str, Any]:  # the joint in full (20 x 452 floats)
        st = full_state(p, c)
        return {**st, "tracker": {**st["tracker"], "joint": tracker.joint.tolist()}}

    out: dict[str, Any] = {"packs": k, "cycles": cycles,
                           "state_bytes": len(json.dumps(template)),
                           "full_record_bytes": len(encode_record(0, template)),
                           "dense_record_bytes": len(encode_record(0, dense(0, 0))),
                           "cycle_record_bytes": len(encode_cycle_record(0, fields, inp, 0))}
    d = root / f"rewrite{k}"
    d.mkdir(parents=True)
    stores = {}
    for name, mode in (("dense", "power"), ("full", "power"), ("cycle", "power"),
                       ("cycle_process", "process")):
        st = StateStore(root / f"{name}{k}", durability=mode)
        st.load_all(None)
        stores[name] = st
    for p in range(k):
        state = {**template, "pack_id": p % 256, "shelf": p // 256}
        write_json_atomic(d / f"pack_{p}.json", state, sync_dir=True, sort_keys=True)
        for st in stores.values():
            st.stage(p, state)
    for st in stores.values():
        st.commit()
    dt: dict[str, list[float]] = {n: [] for n in ("rewrite", "dense", "full", "cycle",
                                                  "cycle_process")}

    def rewrite(p: int, c: int) -> None:
        write_json_atomic(d / f"pack_{p}.json", full_state(p, c), sync_dir=True,
                          sort_keys=True, allow_nan=False)

    def full(name: str, p: int, c: int) -> None:
        stores[name].stage(p, (dense if name == "dense" else full_state)(p, c))
        stores[name].commit()

    def cycle(name: str, p: int, c: int) -> None:
        st = stores[name]
        st.stage_cycle(p, {**fields, "pack_id": p % 256, "shelf": p // 256, "last_cycle": c},
                       inp)
        for q in st.capture_due():
            st.stage(q, full_state(q, c))
        st.commit()

    for c in range(cycles):
        p = c % k
        _timed(dt["rewrite"], rewrite, p, c)
        _timed(dt["dense"], full, "dense", p, c)
        _timed(dt["full"], full, "full", p, c)
        _timed(dt["cycle"], cycle, "cycle", p, c)
        _timed(dt["cycle_process"], cycle, "cycle_process", p, c)
    for name, v in dt.items():
        out[name] = _stats_ms(v)
    st = stores["cycle"]
    out["cycle_group_commit"] = _group_commit(st, fields, inp, full_state, k, cycles)
    out["checkpoints"] = st.journal.checkpoints
    for st in stores.values():
        st.close()
    return out


def _group_commit(st: StateStore, fields: dict[str, Any], inp: dict[str, Any],
                  full_state: Any, k: int, cycles: int) -> dict[str, float]:
    """Per-cycle cost when one receive batch completes a cycle of every pack."""
    gc = []
    for b in range(max(1, cycles // k)):
        t0 = time.perf_counter()
        for p in range(k):
            st.stage_cycle(p, {**fields, "pack_id": p % 256, "shelf": p // 256,
                               "last_cycle": cycles + b}, inp)
        for q in st.capture_due():
            st.stage(q, full_state(q, cycles + b))
        st.commit()
        gc.append((time.perf_counter() - t0) / k)
    return _stats_ms(gc)


def max_rss_child_mb(cmd: list[str]) -> tuple[float, float]:
    """Run ``cmd`` in a fresh process and return (its max RSS in MB, wall seconds).

    RUSAGE_CHILDREN's maxrss is the largest of all waited-for children so far, so each
    measurement runs under its own intermediate interpreter that reports it.
    """
    code = ("import resource, subprocess, sys, time; t=time.perf_counter(); "
            "r=subprocess.run(sys.argv[1:], stdout=subprocess.DEVNULL); "
            "assert r.returncode == 0, r; "
            "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss, "
            "time.perf_counter()-t)")
    out = subprocess.run([sys.executable, "-c", code, *cmd], capture_output=True, text=True,
                         check=True).stdout.split()
    return int(out[0]) / 1024.0, float(out[1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", help="trained model (default: train a small one)")
    ap.add_argument("--json", help="write the numbers here")
    ap.add_argument("--store-only", action="store_true",
                    help="only the durable-state comparisons (sections 2 and 3)")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench-monitor-"))
    results: dict[str, Any] = {}

    if args.model:
        model_path = Path(args.model)
    else:
        model_path = tmp / "model.json"
        results["train_s"] = train_model(model_path)
    model = CoolingBehaviourModel.load(model_path)
    results["model_behaviours"] = int(model.n_behaviours_)

    # the full life of one new pack, as the charger streams it, also recorded as candump .log
    full_log, short_log = tmp / "full.log", tmp / "short.log"
    sink = _Sink()
    summary = stream_pack(sink, BENCH_PACK_SEED, options=SendOptions(log_path=full_log))
    stream_pack(_Sink(), BENCH_PACK_SEED, max_cycles=40,
                options=SendOptions(log_path=short_log))
    frames = sink.frames
    results["stream"] = {"frames": len(frames), "death_cycle": summary.death_cycle}

    d = bench_decode(frames[:60000 if not args.store_only else 1000])
    results["decode"] = d
    print(f"decode+validate: FrameCodec {d['codec_fps']:,.0f} frames/s; baseline raw cantools "
          f"decode_message {d['cantools_fps']:,.0f} frames/s (codec/raw = "
          f"{d['codec_over_cantools']:.2f}); target >= 20,000 frames/s "
          f"-> {'OK' if d['codec_fps'] >= 20000 else 'MISSED'}")

    runs = (("no_state", None), ("with_state", tmp / "state"))
    for label, sdir in runs[1:] if args.store_only else runs:
        u = bench_cycle_update(model, frames, sdir)
        if sdir is not None:
            results["journal_bytes"] = sum(p.stat().st_size for p in sdir.iterdir())
        results[f"cycle_update_{label}"] = u
        print(f"per-cycle update ({label.replace('_', ' ')}): median {u['median_ms']:.2f} ms, "
              f"p95 {u['p95_ms']:.2f} ms, max {u['max_ms']:.2f} ms over {u['cycles']} cycles; "
              f"other frames {u['other_frames_us_mean']:.1f} us each; target < 5 ms "
              f"-> {'OK' if u['median_ms'] < 5 else 'MISSED'} (median)")

    trackers = TrackerIO(lambda: RemainingLifeTracker(model),
                         lambda st: RemainingLifeTracker.from_state(model, st))
    # a pack's state in mid-life (the remaining-life distribution still wide), as a rack holds
    mid = Monitor(model, None, state_dir=tmp / "state-mid")
    mid.run(frames[:len(frames) // 2])
    mid.close()
    template = read_state(tmp / "state-mid", trackers)[1]
    tracker = RemainingLifeTracker.from_state(model, template["tracker"])
    results["store"] = []
    for k in (1, 8, 64, 512):
        r = bench_store(template, tracker, tmp / "store", k, cycles=200)
        results["store"].append(r)
        rw, de, fu, cy, cp, gc = (r["rewrite"], r["dense"], r["full"], r["cycle"],
                                  r["cycle_process"], r["cycle_group_commit"])
        print(f"durable state, {k:3d} packs (records: dense whole state "
              f"{r['dense_record_bytes']} B, whole state {r['full_record_bytes']} B, cycle "
              f"{r['cycle_record_bytes']} B): median (mean) ms per cycle: whole-file "
              f"rewrite {rw['median_ms']:.2f} ({rw['mean_ms']:.2f}); dense whole-state record "
              f"{de['median_ms']:.2f} ({de['mean_ms']:.2f}); whole-state record "
              f"{fu['median_ms']:.2f} ({fu['mean_ms']:.2f}); cycle record {cy['median_ms']:.2f}"
              f" ({cy['mean_ms']:.2f}) = {fu['median_ms'] / cy['median_ms']:.1f}x faster than "
              f"the whole-state record; group commit {gc['median_ms']:.3f}; process-only "
              f"{cp['median_ms']:.3f}; {r['checkpoints']} checkpoints; target < 5 ms -> "
              f"{'OK' if cy['median_ms'] < 5 else 'MISSED'}", flush=True)

    if args.store_only:
        _finish(args, results, tmp)
        return 0
    # baseline: the interpreter with everything the monitor imports, loading the model
    base_mb, _ = max_rss_child_mb([sys.executable, "-c", "import sys, onboard.monitor.cli, "
                                   "onboard.monitor.monitor, onboard.monitor.intake, "
                                   "onboard.health.life; from onboard.health.dpmixture import "
                                   "CoolingBehaviourModel as M; M.load(sys.argv[1])",
                                   str(model_path)])
    mon = [str(Path(sys.executable).parent / "onboard"), "monitor", "--model", str(model_path),
           "--quiet"]
    short_mb, short_s = max_rss_child_mb([*mon, "--replay", str(short_log)])
    full_mb, full_s = max_rss_child_mb([*mon, "--replay", str(full_log),
                                        "--state", str(tmp / "state-rss")])
    rrd_mb, rrd_s = max_rss_child_mb([*mon, "--replay", str(full_log),
                                      "--rrd", str(tmp / "full.rrd")])
    results["memory"] = {"baseline_imports_mb": base_mb, "short_replay_mb": short_mb,
                         "full_replay_mb": full_mb, "full_replay_s": full_s,
                         "short_replay_s": short_s, "full_replay_rrd_mb": rrd_mb,
                         "full_replay_rrd_s": rrd_s}
    print(f"peak RSS: baseline (interpreter + monitor imports + model) {base_mb:.1f} MB; "
          f"monitor replaying 40 cycles {short_mb:.1f} MB; full life "
          f"({summary.death_cycle} cycles, "
          f"{len(frames):,} frames, {full_s:.1f} s) {full_mb:.1f} MB; target < 150 MB "
          f"-> {'OK' if full_mb < 150 else 'MISSED'}; with --rrd {rrd_mb:.1f} MB ({rrd_s:.1f} s)")
    _finish(args, results, tmp)
    return 0


def _finish(args: argparse.Namespace, results: dict[str, Any], tmp: Path) -> None:
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
