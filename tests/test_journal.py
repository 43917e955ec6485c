"""The monitor's state journal: cycle records replayed on the last full record, torn tails,
rolling checkpoints, group commit, and durable-before-send."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from test_monitor_core import LIFE, frames, make_monitor, monitor_options

from kestrel.can import FrameCodec
from onboard.monitor import journal as journal_mod
from onboard.monitor.journal import Journal, decode_records
from onboard.monitor.monitor import Monitor
from onboard.monitor.state import FORMAT, VERSION, TrackerIO, read_state
from onboard.monitor.testsignals import SignalShape, interleave, pack_frames


class BigTracker:
    """A stand-in whose state (600 floats, > 4 KB) depends on every sample of every cycle fed
    to it, so the monitor journals cycle records (the rest) and recovery must replay them."""

    def __init__(self, acc: list[float] | None = None, n: int = 0) -> None:
        self.acc = np.zeros(600) if acc is None else np.asarray(acc, float)
        self.n = n

    def update(self, t: np.ndarray, v: np.ndarray, e: np.ndarray, cycle: int) -> Any:
        self.n += 1
        self.acc = 0.5 * self.acc + np.sin(np.arange(600) * float(v.mean()) + float(e.sum()))
        median = float(LIFE - self.n)
        prob = 1.0 / (1.0 + np.exp(median - 5.0))
        from types import SimpleNamespace

        return SimpleNamespace(cycle=cycle, behaviour_id=self.n % 3, posterior=None,
                               median=median, p10=median - 2, prob_below_w=float(prob))

    def to_state(self) -> dict[str, Any]:
        return {"acc": [float(x) for x in self.acc], "n": self.n}

    @classmethod
    def from_state(cls, st: dict[str, Any]) -> BigTracker:
        return cls(st["acc"], int(st["n"]))


BIG = TrackerIO(BigTracker, BigTracker.from_state)


def big_monitor(**kw: Any) -> Monitor:
    return Monitor(None, None, **monitor_options(tracker_factory=BigTracker,
                                                 tracker_loader=BigTracker.from_state, **kw))


def _live(mon: Monitor) -> dict[int, Any]:
    """Every pack's full state as the running monitor holds it (not read back)."""
    return {p: {"format": FORMAT, "version": VERSION, **pr.state(mon._settings)}
            for p, pr in mon.packs.items() if pr.tracker is not None}


def _commits(d: Path, msgs: list[Any], **kw: Any) -> list[tuple[int, dict[int, Any]]]:
    """Run a monitor frame by frame; (journal size, every pack's live state) after each
    commit."""
    mon = big_monitor(state_dir=d, heartbeat=False, **kw)
    seg = d / "journal-0.log"
    out = [(seg.stat().st_size, _live(mon))]
    for m in msgs:
        mon.process(m)
        if seg.stat().st_size != out[-1][0]:
            out.append((seg.stat().st_size, _live(mon)))
    return out


def test_truncation_at_every_byte_of_the_last_records_recovers_the_state_before(tmp_path
                                                                               ) -> None:
    src = tmp_path / "src"
    short = SignalShape(rest_s=300.0)  # ten-odd samples a rest: a ~600 B cycle record
    msgs = list(pack_frames(FrameCodec(), 1, 4, seed=1, shape=short))
    commits = _commits(src, msgs)
    buf = (src / "journal-0.log").read_bytes()
    records, end = decode_records(buf)
    assert end == len(buf) and commits[-1][0] == len(buf)
    assert sum(not r.full for r in records) >= 4  # cycle records, replayed on recovery
    assert any(r.input is not None and "rest" in r.input for r in records)
    sizes = [c[0] for c in commits]
    first = sizes[-4]  # every byte offset of the last three commits
    d = tmp_path / "cut"
    d.mkdir()
    for cut in range(first, len(buf) + 1):
        (d / "journal-0.log").write_bytes(buf[:cut])
        whole = max(i for i, e in enumerate(sizes) if e <= cut)
        assert read_state(d, BIG) == commits[whole][1], cut
        if cut % 97 == 0 or cut in sizes:  # the torn tail is cut when the monitor resumes
            j = Journal(d)
            j.open()
            assert j.torn_bytes == cut - sizes[whole]
            j.close()
            assert (d / "journal-0.log").stat().st_size == sizes[whole]


def test_a_flipped_byte_ends_recovery_at_that_record(tmp_path) -> None:
    commits = _commits(tmp_path / "src", frames(cycles=6))
    buf = bytearray((tmp_path / "src" / "journal-0.log").read_bytes())
    at = commits[4][0] + 20  # inside the record after the 4th commit
    buf[at] ^= 0x01
    d = tmp_path / "d"
    d.mkdir()
    (d / "journal-0.log").write_bytes(bytes(buf))
    assert read_state(d, BIG) == commits[4][1]


def test_a_gap_in_the_sequence_numbers_ends_recovery(tmp_path) -> None:
    commits = _commits(tmp_path / "src", frames(cycles=6))
    buf = (tmp_path / "src" / "journal-0.log").read_bytes()
    a, b = commits[3][0], commits[4][0]
    d = tmp_path / "d"
    d.mkdir()
    (d / "journal-0.log").write_bytes(buf[:a] + buf[b:])  # one whole record missing
    assert read_state(d, BIG) == commits[3][1]


def test_checkpoints_bound_the_journal_and_recover_the_same_state(tmp_path) -> None:
    short = SignalShape(rest_s=600.0)
    msgs = list(interleave(*[pack_frames(FrameCodec(), p, 16, seed=p, shape=short)
                             for p in range(4)]))
    ref = big_monitor(heartbeat=False)
    ref.run(msgs)
    mon = big_monitor(state_dir=tmp_path, heartbeat=False, durability="process")
    mon.store.journal.min_records = 8
    mon.store.journal.records_per_pack = 2
    segments = set()
    for m in msgs:
        mon.process(m)
        segments.add(len(list(tmp_path.glob("journal-*.log"))))
    j = mon.store.journal
    assert j.checkpoints >= 5 and max(segments) == 2
    got = read_state(tmp_path, BIG)
    assert {p: st["tracker"] for p, st in got.items()} == {
        p: pr.tracker.to_state() for p, pr in ref.packs.items()}
    assert {p: st["last_cycle"] for p, st in got.items()} == {p: 15 for p in range(4)}
    records, _ = decode_records((tmp_path / f"journal-{j.generation}.log").read_bytes())
    assert len(records) <= 8 + 2 * 4 + 4 + 4  # a checkpoint's full records and what follows


def test_a_kill_inside_a_checkpoint_loses_nothing(tmp_path) -> None:
    short = SignalShape(rest_s=600.0)
    msgs = list(interleave(*[pack_frames(FrameCodec(), p, 12, seed=p, shape=short)
                             for p in range(4)]))
    ref = big_monitor(heartbeat=False)
    mon = big_monitor(state_dir=tmp_path, heartbeat=False, durability="process")
    mon.store.journal.min_records = 10
    mon.store.journal.records_per_pack = 2
    for i, m in enumerate(msgs):
        mon.process(m)
        ref.process(m)
        j = mon.store.journal
        if i > len(msgs) // 2 and j._pending and len(j._pending) < 4:
            break  # "killed": two segments, the checkpoint half written
    assert len(list(tmp_path.glob("journal-*.log"))) == 2
    got = read_state(tmp_path, BIG)
    assert {p: st["tracker"] for p, st in got.items()} == {
        p: pr.tracker.to_state() for p, pr in ref.packs.items()}
    again = big_monitor(state_dir=tmp_path, heartbeat=False, durability="process")
    assert again.store.journal._pending  # the restarted monitor finishes the checkpoint
    again.run(msgs[i + 1:])
    assert again.store.journal.checkpoints == 1
    assert len(list(tmp_path.glob("journal-*.log"))) == 1
    got = {p: {k: v for k, v in st.items() if k not in ("format", "version")}
           for p, st in read_state(tmp_path, BIG).items()}
    assert got == {p: pr.state(again._settings) for p, pr in again.packs.items()}


def _count_syncs(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """Record the journal size at every fdatasync."""
    synced: list[int] = []
    real = os.fdatasync

    def spy(fd: int) -> None:
        real(fd)
        synced.append(os.fstat(fd).st_size)

    monkeypatch.setattr(journal_mod.os, "fdatasync", spy)
    return synced


def test_group_commit_one_fdatasync_per_receive_batch(tmp_path, monkeypatch) -> None:
    codec = FrameCodec()
    alive = SignalShape(die=False)
    msgs = list(interleave(*[pack_frames(codec, p, 3, seed=p, shape=alive) for p in range(5)]))
    mon = make_monitor(state_dir=tmp_path, heartbeat=False)
    synced = _count_syncs(monkeypatch)
    mon.process_batch(msgs)
    assert len(synced) == 1
    assert {pid: st["last_cycle"] for pid, st in read_state(tmp_path).items()} == {
        p: 2 for p in range(5)}


def test_the_live_bus_path_commits_once_per_receive_batch(tmp_path, monkeypatch) -> None:
    import uuid

    import can

    from onboard.monitor.intake import bus_batches

    alive = SignalShape(die=False)
    msgs = list(interleave(*[pack_frames(FrameCodec(), p, 3, seed=p, shape=alive)
                             for p in range(5)]))
    chan = f"gc-{uuid.uuid4().hex[:8]}"
    with can.Bus(interface="virtual", channel=chan) as rx, \
            can.Bus(interface="virtual", channel=chan) as tx:
        mon = make_monitor(state_dir=tmp_path, heartbeat=False)
        synced = _count_syncs(monkeypatch)
        for m in msgs:  # everything is buffered before the monitor reads: one batch
            tx.send(m)
        mon.run_batches(bus_batches(rx, poll_s=0.0, idle_timeout=0.01, max_batch=len(msgs)))
    assert len(synced) == 1
    assert {pid: st["last_cycle"] for pid, st in read_state(tmp_path).items()} == {
        p: 2 for p in range(5)}


def test_state_is_flushed_before_any_frame_that_depends_on_it(tmp_path, monkeypatch) -> None:
    synced = _count_syncs(monkeypatch)
    journal = tmp_path / "journal-0.log"
    checked: list[int] = []

    class Bus:
        def send(self, m: Any, timeout: float | None = None) -> None:
            f = FrameCodec().db.get_message_by_frame_id(m.arbitration_id)
            if f.name not in ("PackHealth", "ReplacementAlert"):
                return
            cycle = int(f.decode(m.data)["Cycle"])
            assert read_state(tmp_path)[1]["last_cycle"] >= cycle
            assert synced and synced[-1] == journal.stat().st_size  # nothing unflushed
            checked.append(cycle)

    make_monitor(Bus(), state_dir=tmp_path, heartbeat=False).run(frames(cycles=10))
    assert sorted(set(checked)) == list(range(10))
    assert len(synced) >= 10


def test_process_durability_never_flushes_and_survives_a_kill(tmp_path, monkeypatch) -> None:
    synced = _count_syncs(monkeypatch)
    ref = tmp_path / "ref"
    make_monitor(state_dir=ref).run(frames(cycles=8))
    mon = make_monitor(state_dir=tmp_path / "p", durability="process")
    mon.run(frames(cycles=8))
    n_power = len(synced)
    assert n_power >= 8
    # no close(): the process "dies" here; what was written is in the page cache
    assert read_state(tmp_path / "p") == read_state(ref)
    make_monitor(state_dir=tmp_path / "q", durability="process").run(frames(cycles=8))
    assert len(synced) == n_power


def test_old_per_pack_files_are_read_once_as_the_start(tmp_path) -> None:
    from kestrel.atomic import write_json_atomic

    ref = tmp_path / "ref"
    make_monitor(state_dir=ref).run(frames(cycles=4))
    old = read_state(ref)[1]
    legacy = tmp_path / "legacy"
    legacy.mkdir()
    write_json_atomic(legacy / "pack_1.json", old)
    mon = make_monitor(state_dir=legacy)
    assert mon.packs[1].last_cycle == old["last_cycle"]
    mon.close()
    shutil.rmtree(ref)
    assert read_state(legacy)[1] == old


def test_float_arrays_are_packed_exactly(tmp_path) -> None:
    from onboard.monitor.journal import pack_floats

    rng = np.random.default_rng(1)
    joint = (rng.random((20, 452)) ** 40).tolist()  # many tiny values, as a tracker's joint
    st = {"tracker": {"joint": joint, "grid": list(range(40)), "short": [0.5, 1e-300]}}
    packed = pack_floats(st)
    assert "$f64" in packed["tracker"]["joint"] and packed["tracker"]["grid"] == list(range(40))
    j = Journal(tmp_path)
    j.open()
    j.stage(1, st)
    j.close()
    assert Journal(tmp_path).open()[0].state == st  # bit for bit
    assert (tmp_path / "journal-0.log").stat().st_size < len(json.dumps(st)) // 2
