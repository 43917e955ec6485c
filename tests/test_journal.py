"""The monitor's state journal: torn tails, snapshots, group commit, and durable-before-send."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from test_monitor_core import frames, make_monitor

from kestrel.can import FrameCodec
from onboard.monitor import journal as journal_mod
from onboard.monitor.journal import Journal, decode_records, encode_record
from onboard.monitor.state import read_state
from onboard.monitor.testsignals import SignalShape, interleave, pack_frames


def _state(pid: int, k: int) -> dict[str, Any]:
    return {"last_cycle": k, "tracker": {"n": k, "blob": "x" * (k % 7)}, "pid": pid}


def _write(d: Path, n: int, **kw: Any) -> list[dict[int, dict[str, Any]]]:
    """Append n records (packs 0..2 in turn), one commit each; the state after each."""
    j = Journal(d, **kw)
    j.open()
    after = [{}]
    for k in range(n):
        j.stage(k % 3, _state(k % 3, k))
        j.commit()
        after.append(dict(j.states))
    j.close()
    return after


def test_truncation_at_every_byte_of_the_last_records_recovers_the_state_before(tmp_path
                                                                               ) -> None:
    after = _write(tmp_path / "src", 12)
    buf = (tmp_path / "src" / "journal-0.log").read_bytes()
    ends = [0]
    for pid, st in [(k % 3, _state(k % 3, k)) for k in range(12)]:
        ends.append(ends[-1] + len(encode_record(pid, st)))
    assert ends[-1] == len(buf)
    first = ends[-4]  # every byte offset of the last three records
    for cut in range(first, len(buf) + 1):
        d = tmp_path / f"c{cut}"
        d.mkdir()
        (d / "journal-0.log").write_bytes(buf[:cut])
        whole = max(i for i, e in enumerate(ends) if e <= cut)
        j = Journal(d)
        assert j.open() == after[whole], cut
        assert j.torn_bytes == cut - ends[whole]
        # the torn tail is cut: a record appended now is read back after it
        j.stage(9, {"last_cycle": 99})
        j.close()
        assert Journal(d).open() == {**after[whole], 9: {"last_cycle": 99}}, cut


def test_a_flipped_byte_ends_recovery_at_that_record(tmp_path) -> None:
    after = _write(tmp_path, 6)
    p = tmp_path / "journal-0.log"
    buf = bytearray(p.read_bytes())
    records, _ = decode_records(bytes(buf))
    off4 = sum(len(encode_record(pid, st)) for pid, st in records[:4])
    at = bytes(buf).index(b'"last_cycle":4', off4) + len(b'"last_cycle":')
    buf[at] ^= 0x01  # record 5 still parses (last_cycle 4 -> 5); only its CRC tells
    p.write_bytes(bytes(buf))
    assert Journal(tmp_path).open() == after[4]


def test_snapshots_bound_the_journal_and_recover_the_same_state(tmp_path) -> None:
    after = _write(tmp_path, 300, min_journal_bytes=2000)
    j = Journal(tmp_path, min_journal_bytes=2000)
    assert j.open() == after[-1]
    assert j.generation > 3
    assert (tmp_path / f"journal-{j.generation}.log").stat().st_size <= 2000 + 200
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        ["snapshot.json", f"journal-{j.generation}.log"])


def test_a_kill_inside_the_snapshot_switch_loses_nothing(tmp_path, monkeypatch) -> None:
    j = Journal(tmp_path, min_journal_bytes=10**9)
    j.open()
    for k in range(20):
        j.stage(k % 4, _state(k % 4, k))
        j.commit()
    want = dict(j.states)
    # the snapshot of generation 1 is on disk, the old journal not yet removed
    monkeypatch.setattr(Path, "unlink", lambda self, missing_ok=False: None)
    j.snapshot()
    monkeypatch.undo()
    assert (tmp_path / "journal-0.log").exists()
    assert Journal(tmp_path).open() == want
    assert not (tmp_path / "journal-0.log").exists()  # the stale journal is removed
    # snapshot renamed into place but its journal never created
    (tmp_path / "journal-1.log").unlink()
    assert Journal(tmp_path).open() == want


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
    assert Journal(tmp_path).open()[1] == st  # bit for bit
    assert (tmp_path / "journal-0.log").stat().st_size < len(json.dumps(st)) // 2
