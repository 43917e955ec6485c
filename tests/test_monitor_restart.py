"""Kill-and-restart: a monitor process is SIGKILLed at forced instants, restarted on the same
state directory, and compared with an uninterrupted run.

The child process kills itself with ``os.kill(getpid(), SIGKILL)`` -- a real kill, no
exception handling, no ``atexit`` -- at an instant drawn per seed, so the instants do not
depend on the speed of the disk:

* ``frame``: after a random frame anywhere in the run;
* ``staged``: at the alert cycle, before its state is committed (nothing durable yet);
* ``durable``: at the alert cycle, after the commit and before any frame of it is sent;
* ``alert_sent``: after the alert frame left and before it was recorded as sent.

What must hold (onboard.monitor.state): on a replayed log, the final per-pack state equals the
uninterrupted run's exactly (no cycle lost or applied twice) and the alert is on the bus at
least once, a second copy only after a kill past the commit, and then marked as a possible
repeat. On a live bus (the frames sent while the monitor is down are gone) every cycle of the
run is accounted for exactly once: reported, rejected (a rest cut by the restart) or counted
as missed -- none invented, none silently dropped.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

TESTS = Path(__file__).parent
N_CYCLES = 10
ALERT_CYCLE = 6  # the stand-in tracker of test_monitor_core alerts at the 7th cycle seen

CHILD = r"""
import json, os, signal, sys
from test_monitor_core import frames, make_monitor

state, out_path, seed, start, stop, kind, at = sys.argv[1:8]
seed, start, stop, at = int(seed), int(start), int(stop), int(at)
msgs = frames(cycles=N_CYCLES, seed=seed)[start:stop]
out = os.open(out_path, os.O_WRONLY | os.O_CREAT | os.O_APPEND)

def die():
    os.kill(os.getpid(), signal.SIGKILL)

class Bus:  # every sent frame reaches the file before the next line runs
    def send(self, m, timeout=None):
        os.write(out, json.dumps(["frame", m.arbitration_id, m.data.hex()]).encode() + b"\n")

def on_alert(ev):
    os.write(out, json.dumps(["alert", ev.cycle, ev.resent]).encode() + b"\n")

mon = make_monitor(Bus(), state_dir=state, heartbeat=False, on_alert=on_alert)
armed = False
def failpoint(point, pack, cycle):
    if point == kind and (armed or cycle == at):
        die()
mon.failpoint = failpoint if kind in ("durable", "alert_sent") else None
for i, m in enumerate(msgs):
    if kind == "frame" and i == at:
        die()
    mon._process_one(m)
    armed = any(p.alert_status == "pending" for p in mon.packs.values())
    if kind == "staged" and armed:
        die()
    mon.flush()
s = mon.run([])
mon.close()
os.write(out, json.dumps(["summary", s]).encode() + b"\n")
""".replace("N_CYCLES", str(N_CYCLES))


def _child(state: Path, out: Path, seed: int, window: tuple[int, int], kill: tuple[str, int]
           ) -> int:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(TESTS), os.environ.get(
        "PYTHONPATH", "")])}
    args = [str(state), str(out), str(seed), str(window[0]), str(window[1]), kill[0],
            str(kill[1])]
    r = subprocess.run([sys.executable, "-c", CHILD, *args], env=env, timeout=120,
                       capture_output=True, text=True)
    assert r.returncode in (0, -signal.SIGKILL), r.stderr
    return r.returncode


def _read(out: Path) -> tuple[list[tuple[int, int, bool]], dict | None]:
    """(health/alert records, final summary) of one output file."""
    from kestrel.can import FrameCodec

    codec, events, summary = FrameCodec(), [], None
    import can

    for line in out.read_text().splitlines():
        rec = json.loads(line)
        if rec[0] == "frame":
            f = codec.decode(can.Message(arbitration_id=rec[1], is_extended_id=True,
                                         data=bytes.fromhex(rec[2])))
            assert f is not None
            if f.name == "ReplacementAlert":
                events.append(("bus_alert", int(f.signals["Cycle"]), False))
            elif f.name == "PackHealth":
                events.append(("health", int(f.signals["Cycle"]), False))
        elif rec[0] == "alert":
            events.append(("alert", rec[1], rec[2]))
        else:
            summary = rec[1]
    return events, summary


def _kill_plan(seed: int, n_frames: int) -> tuple[str, int]:
    rng = np.random.default_rng(seed)
    kind = ("frame", "staged", "durable", "alert_sent")[seed % 4]
    return kind, int(rng.integers(1, n_frames)) if kind == "frame" else ALERT_CYCLE


def _n_frames(seed: int) -> int:
    from test_monitor_core import frames

    return len(frames(cycles=N_CYCLES, seed=seed))


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> dict[int, dict]:
    """The uninterrupted run's final state per seed (in-process: same code path)."""
    from test_monitor_core import frames, make_monitor

    from onboard.monitor.state import read_state

    out = {}
    for seed in range(8):
        d = tmp_path_factory.mktemp(f"ref{seed}")
        make_monitor(state_dir=d, heartbeat=False).run(frames(cycles=N_CYCLES, seed=seed))
        out[seed] = read_state(d)[1]
    return out


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(8))
def test_sigkill_then_replay_matches_uninterrupted_run(tmp_path: Path, seed: int,
                                                       reference: dict[int, dict]) -> None:
    from onboard.monitor.state import read_state

    n = _n_frames(seed)
    kind, at = _kill_plan(seed, n)
    state = tmp_path / "state"
    assert _child(state, tmp_path / "a.out", seed, (0, n), (kind, at)) == -signal.SIGKILL
    assert _child(state, tmp_path / "b.out", seed, (0, n), ("none", -1)) == 0
    first, _ = _read(tmp_path / "a.out")
    second, summary = _read(tmp_path / "b.out")
    assert read_state(state)[1] == reference[seed], (kind, at)
    assert summary is not None
    bus = [c for k, c, _ in first + second if k == "bus_alert"]
    assert set(bus) == {ALERT_CYCLE}, (kind, at)  # never dropped
    marked = [r for k, _, r in second if k == "alert"]
    if kind == "alert_sent":  # sent, killed before recording it: the copy is marked
        assert len(bus) == 2 and marked == [True]
    elif kind == "durable":  # durable as pending, never sent: sent once, marked
        assert len(bus) == 1 and marked == [True]
    else:  # killed before the alert was durable, or far from it
        assert len(bus) == 1
        assert all(not r for r in marked)
    # each cycle's health is on the bus; a second copy only as the restart's re-broadcast
    health = [c for k, c, _ in first + second if k == "health"]
    assert sorted(set(health)) == list(range(N_CYCLES))
    assert len(health) - N_CYCLES <= 1


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(8, 12))
def test_sigkill_on_a_live_bus_counts_the_cycles_it_missed(tmp_path: Path, seed: int) -> None:
    """The bus keeps going while the monitor is down: the restarted monitor sees a later
    frame; every cycle is reported, rejected or counted missed, exactly once."""
    n = _n_frames(seed)
    rng = np.random.default_rng(1000 + seed)
    at = int(rng.integers(n // 5, n // 2))
    down = int(rng.integers(n // 5, n // 4))  # frames nobody hears: one whole cycle at least
    state = tmp_path / "state"
    assert _child(state, tmp_path / "a.out", seed, (0, n), ("frame", at)) == -signal.SIGKILL
    assert _child(state, tmp_path / "b.out", seed, (at + down, n), ("none", -1)) == 0
    first, _ = _read(tmp_path / "a.out")
    second, summary = _read(tmp_path / "b.out")
    assert summary is not None
    pack = summary["packs"]["1"]
    reported = sorted({c for k, c, _ in first + second if k == "health"})
    assert reported == sorted(set(reported)) and set(reported) <= set(range(N_CYCLES))
    n_rejected = sum(pack["rejected"].values())
    assert pack["cycles_missed"] >= 1  # the outage spans at least one whole cycle's frames
    assert len(reported) + n_rejected + pack["cycles_missed"] == N_CYCLES, pack
    assert pack["cycles_processed"] == len(reported)
