"""Monitor logic against the frame protocol, with a stand-in tracker (no trained model).

The stand-in's output depends on how many cycles it has seen and on the data (mean voltage),
so a lost, repeated or corrupted cycle changes what the monitor reports.
"""

from __future__ import annotations

import json
import math
from types import SimpleNamespace
from typing import Any

import can
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from kestrel.can import FrameCodec
from kestrel.can.e2e import crc8_sae_j1850
from onboard.monitor.monitor import Monitor, MonitorHooks, MonitorSettings
from onboard.monitor.segmenter import (
    RestSegmenter,
    Sample,
    SamplePairer,
    SegmenterConfig,
    spike_mask,
)
from onboard.monitor.state import read_state
from onboard.monitor.testsignals import SignalShape, interleave, pack_frames

LIFE = 12


class CountingTracker:
    """Remaining life = LIFE - (cycles seen); P(remaining < w) a logistic of that."""

    def __init__(self, n: int = 0, acc: float = 0.0) -> None:
        self.n = n
        self.acc = acc

    def update(self, t: np.ndarray, v: np.ndarray, e: np.ndarray, cycle: int) -> Any:
        assert len(t) == len(v) == len(e) >= 2
        self.n += 1
        self.acc += float(np.mean(v))
        median = float(LIFE - self.n)
        prob = 1.0 / (1.0 + math.exp(median - 5.0))
        return SimpleNamespace(cycle=cycle, behaviour_id=-1 if self.n % 4 == 0 else self.n % 3,
                               posterior=None, pmf=None, median=median, p10=median - 2,
                               prob_below_w=prob, alert=prob >= 0.5)

    def to_state(self) -> dict[str, Any]:
        return {"n": self.n, "acc": self.acc}

    @classmethod
    def from_state(cls, st: dict[str, Any]) -> CountingTracker:
        return cls(int(st["n"]), float(st["acc"]))


def monitor_options(**kw: Any) -> dict[str, Any]:
    """Monitor keyword arguments from flat ones: settings and hooks fields grouped."""
    names = {f: set(c.__dataclass_fields__) for f, c in (("settings", MonitorSettings),
                                                         ("hooks", MonitorHooks))}
    grouped = {g: {k: kw.pop(k) for k in list(kw) if k in n} for g, n in names.items()}
    return {"settings": MonitorSettings(**grouped["settings"]),
            "hooks": MonitorHooks(**grouped["hooks"]), **kw}


def make_monitor(bus: can.BusABC | None = None, **kw: Any) -> Monitor:
    return Monitor(None, bus, **monitor_options(tracker_factory=CountingTracker,
                                                tracker_loader=CountingTracker.from_state, **kw))


def frames(pack: int = 1, cycles: int = 6, seed: int = 0, **kw: Any) -> list[can.Message]:
    return list(pack_frames(FrameCodec(), pack, cycles, seed=seed, shape=SignalShape(**kw)))


def test_cycles_become_health_reports_and_one_alert() -> None:
    reports = []
    mon = make_monitor(on_health=reports.append)
    s = mon.run(frames(cycles=10))
    assert [r.cycle for r in reports] == list(range(10))
    assert [r.median for r in reports] == [LIFE - k for k in range(1, 11)]
    # P = 0.5 exactly when median = 5: the 7th cycle seen (cycle 6); ">=" alerts there
    assert s["packs"]["1"]["first_alert_cycle"] == 6
    assert len(mon.alerts) == 1 and mon.alerts[0].cycle == 6
    assert s["packs"]["1"]["dead"] is True
    assert s["frames"]["bad"] == 0 and s["unpaired_timing"] == 0
    assert s["unpaired_telemetry"] == 0


def test_output_frames_decode_and_carry_the_report() -> None:
    with can.Bus(interface="virtual", channel="t_out", preserve_timestamps=True) as tx, \
            can.Bus(interface="virtual", channel="t_out") as rx:
        mon = make_monitor(tx)
        mon.run(frames(cycles=9))
        codec = FrameCodec()
        got: dict[str, list[dict[str, float]]] = {}
        while (m := rx.recv(timeout=0.2)) is not None:
            f = codec.decode(m)
            assert f is not None
            got.setdefault(f.name, []).append(dict(f.signals))
    assert [h["Cycle"] for h in got["PackHealth"]] == list(range(9))
    assert [h["BehaviourId"] for h in got["PackHealth"]][3] == 255  # -1 -> "new" on the wire
    assert [x["RemainingMedian"] for x in got["PackLife"]] == [LIFE - k for k in range(1, 10)]
    (alert,) = got["ReplacementAlert"]
    assert alert["Cycle"] == 6 and alert["ThresholdCycles"] == 50
    hb = got["MonitorHeartbeat"]
    assert len(hb) == mon.heartbeats > 0
    assert abs(hb[-1]["Uptime"] - mon.uptime_s) <= 1
    assert codec.stats.lost == 0 and codec.stats.bad == 0


def test_heartbeat_about_once_per_simulated_second() -> None:
    # cooling samples every 0.5 s for 60 s: one heartbeat per simulated second there; charge
    # and discharge samples are 600-900 s apart: at most one heartbeat per sample there
    msgs = frames(cycles=2, dt_s=0.5, rest_s=60.0)
    mon = make_monitor()
    mon.run(msgs)
    sim_span = msgs[-1].timestamp - msgs[0].timestamp
    # the PhaseTime clock is simulated time, less each phase's tail after its last sample
    # (the generator's charge/discharge phases run 600/900 s past their last sample)
    assert mon.uptime_s == pytest.approx(sim_span - 2 * (600 + 900), abs=1.0)
    n_other = 2 * 6 + 1  # charge + discharge samples per cycle, plus the dead sample
    assert 2 * 58 <= mon.heartbeats <= 2 * 61 + n_other


def test_several_packs_are_tracked_separately() -> None:
    a = pack_frames(FrameCodec(), 3, 5, seed=1)
    b = pack_frames(FrameCodec(), 7, 8, seed=2)
    reports = []
    mon = make_monitor(on_health=reports.append)
    s = mon.run(interleave(a, b))
    assert s["packs"]["3"]["cycles_processed"] == 5
    assert s["packs"]["7"]["cycles_processed"] == 8
    assert [r.cycle for r in reports if r.pack_id == 3] == list(range(5))
    assert [r.median for r in reports if r.pack_id == 7][-1] == LIFE - 8
    assert [a.pack_id for a in mon.alerts] == [7]


def test_single_sample_spike_is_removed_not_fitted() -> None:
    mon = make_monitor()
    s = mon.run(frames(cycles=4, spike_every=1))
    assert s["packs"]["1"]["spikes_removed"] == 4
    assert s["packs"]["1"]["cycles_processed"] == 4


def test_spike_mask_flags_only_the_spike() -> None:
    t = np.cumsum(np.random.default_rng(0).uniform(20, 40, 100))
    v = 8.3 + 0.5 * np.exp(-t / 600)
    assert not spike_mask(t, v, 8.0, 0.005).any()
    v2 = v.copy()
    v2[40] += 0.5
    assert np.flatnonzero(spike_mask(t, v2, 8.0, 0.005)).tolist() == [40]


def _cool(cycle: int, t: float, phase: int = 2) -> Sample:
    return Sample(1, cycle, phase, t, 8.0, 30.0, 0.0)


def test_segmenter_rejects_gaps_late_starts_and_short_rests() -> None:
    seg = RestSegmenter(1, SegmenterConfig(min_samples=5, max_samples=50))
    for t in [0, 10, 20, 30, 500, 510, 520]:  # gap
        assert seg.push(_cool(0, t)) is None
    done = seg.push(_cool(0, 0, phase=3))
    assert done is not None and done.status == "gap"
    for t in [400, 410, 420, 430, 440, 450]:  # joined mid-rest
        seg.push(_cool(1, t))
    assert seg.push(_cool(1, 0, phase=3)).status == "missed_start"
    for t in [0, 10, 20]:
        seg.push(_cool(2, t))
    assert seg.push(_cool(2, 0, phase=4)).status == "too_few_samples"
    assert seg.dead
    for t in range(60):
        seg.push(_cool(3, float(t)))
    assert seg.push(_cool(4, 0.0)).status == "too_long"  # cycle change ends the rest too
    assert seg.in_rest  # ... and the new sample opened cycle 4's rest


def test_pairer_counts_unpaired_halves() -> None:
    p = SamplePairer()
    timing = {"PackId": 1, "Counter": 3, "Cycle": 0, "PhaseTime": 1.0}
    tele = {"PackId": 1, "Counter": 3, "Phase": 2, "Voltage": 8.0, "Temperature": 30.0,
            "Current": 0.0}
    assert p.telemetry(tele) is None  # no timing
    p.timing(timing)
    p.timing(timing)  # the first one lost its partner
    assert p.telemetry(tele) is not None
    p.timing({**timing, "Counter": 4})
    assert p.telemetry(tele) is None  # counter mismatch: both halves unpaired
    assert (p.stats.samples, p.stats.unpaired_timing, p.stats.unpaired_telemetry) == (1, 2, 2)


def test_lost_duplicated_and_corrupted_frames_are_counted() -> None:
    msgs = frames(cycles=4)
    rng = np.random.default_rng(5)
    out: list[can.Message] = []
    dropped = corrupted = duplicated = 0
    for i, m in enumerate(msgs):
        r = rng.random()
        if i > 10 and r < 0.01:
            dropped += 1
            continue
        if r < 0.02:
            data = bytearray(m.data)
            data[2] ^= 0x10
            out.append(can.Message(arbitration_id=m.arbitration_id, is_extended_id=True,
                                   data=bytes(data), timestamp=m.timestamp))
            corrupted += 1
            continue
        out.append(m)
        if r > 0.99:
            out.append(m)
            duplicated += 1
    mon = make_monitor()
    s = mon.run(out)
    f = s["frames"]
    assert f["bad_by_kind"]["bad_crc"] == corrupted
    assert f["bad_by_kind"]["duplicate"] == duplicated
    assert f["lost"] >= dropped + corrupted - 2  # a frame lost at a stream's end is unseen
    assert f["ok"] + f["bad"] == len(out)
    processed = s["packs"]["1"]["cycles_processed"]
    assert processed + sum(s["packs"]["1"]["rejected"].values()) == 4


def test_state_resume_equals_uninterrupted_run(tmp_path) -> None:
    msgs = frames(cycles=10)
    ref = make_monitor(state_dir=tmp_path / "ref")
    ref.run(msgs)
    for cut in (len(msgs) // 3, 2 * len(msgs) // 3 + 7):
        d = tmp_path / f"cut{cut}"
        alerts: list[Any] = []
        first = make_monitor(state_dir=d, on_alert=alerts.append)
        first.run(msgs[:cut])
        second = make_monitor(state_dir=d, on_alert=alerts.append)  # restart, replay from 0
        s = second.run(msgs)
        got = read_state(d)[1]
        want = read_state(tmp_path / "ref")[1]
        assert got == want
        assert [a.cycle for a in alerts] == [6]
        assert s["packs"]["1"]["repeated"] == first.packs[1].cycles_processed


def test_state_written_with_other_settings_is_refused(tmp_path) -> None:
    from kestrel.cli import InputError

    make_monitor(state_dir=tmp_path).run(frames(cycles=2))
    with pytest.raises(InputError, match="threshold_w"):
        make_monitor(state_dir=tmp_path, threshold_w=80)
    (tmp_path / "pack_1.json").write_text("{not json")
    with pytest.raises(InputError, match="pack_1.json"):
        make_monitor(state_dir=tmp_path)


def test_bad_configuration_is_refused() -> None:
    with pytest.raises(ValueError, match="alert_probability"):
        make_monitor(alert_probability=0.0)
    with pytest.raises(ValueError, match="threshold_w"):
        make_monitor(threshold_w=float("nan"))


_CODEC = FrameCodec()
_IDS = [m.frame_id for m in _CODEC.db.messages]


@st.composite
def fuzz_frame(draw: st.DrawFn) -> can.Message:
    kind = draw(st.sampled_from(["random", "known", "known_crc", "error", "remote"]))
    if kind == "error":
        return can.Message(is_error_frame=True)
    if kind == "remote":
        return can.Message(arbitration_id=draw(st.sampled_from(_IDS)), is_remote_frame=True,
                           is_extended_id=True, dlc=8)
    ext = draw(st.booleans()) if kind == "random" else True
    aid = draw(st.integers(0, 0x1FFFFFFF if ext else 0x7FF)) if kind == "random" else draw(
        st.sampled_from(_IDS))
    data = bytearray(draw(st.binary(min_size=0, max_size=64 if kind == "random" else 8)))
    if kind == "known_crc" and len(data) == 8:
        data[7] = crc8_sae_j1850(aid.to_bytes(4, "big") + bytes(data[:7]))
    return can.Message(arbitration_id=aid, is_extended_id=ext, data=bytes(data),
                       is_fd=len(data) > 8, timestamp=draw(st.floats(0, 1e6)))


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(noise=st.lists(fuzz_frame(), max_size=80), seed=st.integers(0, 2**16),
       dup=st.integers(0, 5))
def test_fuzzed_frames_never_crash_and_are_counted(noise, seed, dup) -> None:
    good = frames(cycles=2, seed=seed % 7, rest_s=600.0)
    rng = np.random.default_rng(seed)
    stream = list(good)
    for m in noise:  # sprinkle fuzz (and a few duplicates) through a valid stream
        stream.insert(int(rng.integers(0, len(stream) + 1)), m)
    for _ in range(dup):
        stream.insert(int(rng.integers(1, len(stream))), stream[int(rng.integers(0, len(good)))])
    mon = make_monitor()
    s = mon.run(stream)
    f = s["frames"]
    assert f["ok"] + f["bad"] == len(stream)
    assert s["samples"] <= len(stream) // 2
    for p in s["packs"].values():
        assert p["cycles_processed"] <= 3


def test_exit_on_dead_stops_at_the_dead_sample() -> None:
    msgs = frames(cycles=3) + frames(cycles=3, seed=9)  # a second life follows on the bus
    mon = make_monitor()
    s = mon.run(iter(msgs), exit_on_dead=True)
    assert s["packs"]["1"]["dead"] and s["packs"]["1"]["cycles_processed"] == 3
    assert s["frames"]["ok"] == len(msgs) // 2


def test_state_files_are_replaced_atomically(tmp_path) -> None:
    from kestrel.atomic import write_json_atomic

    target = tmp_path / "pack_1.json"
    write_json_atomic(target, {"a": 1}, sync_dir=True)
    write_json_atomic(target, {"a": 2}, sync_dir=True)
    assert json.loads(target.read_text()) == {"a": 2}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pack_1.json"]  # no temp left


@pytest.mark.parametrize("suffix", [".log", ".asc", ".blf"])
def test_recorded_logs_in_every_format_replay_to_the_same_reports(tmp_path, suffix) -> None:
    from onboard.monitor.intake import log_messages

    msgs = frames(cycles=3)
    path = tmp_path / f"rec{suffix}"
    with can.Logger(str(path)) as writer:
        for m in msgs:
            writer.on_message_received(m)
    direct: list[Any] = []
    make_monitor(on_health=direct.append).run(msgs)
    replayed: list[Any] = []
    make_monitor(on_health=replayed.append).run(log_messages(path))
    assert replayed == direct and len(direct) == 3


def test_unreadable_log_lines_are_counted_and_skipped(tmp_path) -> None:
    from kestrel.cli import InputError
    from onboard.monitor.intake import LogStats, log_messages

    msgs = frames(cycles=2)
    path = tmp_path / "rec.log"
    with can.Logger(str(path)) as writer:
        for m in msgs:
            writer.on_message_received(m)
    lines = path.read_text().splitlines()
    lines[100] = "garbage line"
    lines[200] = "(1.0) can0 1XYZ#zz"
    path.write_text("\n".join(lines) + "\n")
    stats = LogStats()
    got = list(log_messages(path, stats))
    assert stats.bad_records == 2 and len(got) == len(msgs) - 2
    blf = tmp_path / "bad.blf"
    blf.write_bytes(b"LOGG" + b"\x00" * 300)
    with pytest.raises(InputError, match="bad.blf"):
        list(log_messages(blf))


class _Crash(BaseException):
    """Stands in for SIGKILL at a chosen instant (not caught by the monitor)."""


class _CrashingBus:
    def __init__(self, crash_at: int | None) -> None:
        self.crash_at = crash_at
        self.sent: list[can.Message] = []

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.crash_at is not None and len(self.sent) == self.crash_at:
            raise _Crash
        self.sent.append(msg)


def _alert_cycles(msgs: list[can.Message]) -> list[int]:
    codec = FrameCodec()
    out = []
    for m in msgs:
        f = codec.decode(m)
        if f is not None and f.name == "ReplacementAlert":
            out.append(int(f.signals["Cycle"]))
    return out


def test_crash_at_every_output_frame_around_the_alert(tmp_path) -> None:
    """Deterministic version of the kill test for the windows that matter: a crash before
    each frame the monitor sends in and around the alert cycle, and right after the alert
    frame left (before it was recorded as sent)."""
    msgs = frames(cycles=10)
    ref_bus = _CrashingBus(None)
    make_monitor(ref_bus, state_dir=tmp_path / "ref", heartbeat=False).run(msgs)
    ref_state = read_state(tmp_path / "ref")[1]
    n_sent = len(ref_bus.sent)
    alert_at = [i for i, m in enumerate(ref_bus.sent) if _alert_cycles([m])][0]
    cases = [("send", k) for k in range(max(alert_at - 4, 0), min(alert_at + 3, n_sent))]
    cases.append(("after_alert_sent", alert_at))
    for how, k in cases:
        d = tmp_path / f"{how}{k}"
        bus1 = _CrashingBus(k if how == "send" else None)

        def crash_after_send(ev: Any) -> None:
            raise _Crash

        first = make_monitor(bus1, state_dir=d, heartbeat=False,
                             on_alert=crash_after_send if how != "send" else None)
        with pytest.raises(_Crash):
            first.run(msgs)
        bus2 = _CrashingBus(None)
        events: list[Any] = []
        make_monitor(bus2, state_dir=d, heartbeat=False, on_alert=events.append).run(msgs)
        assert read_state(d)[1] == ref_state, (how, k)
        alerts_on_bus = _alert_cycles(bus1.sent) + _alert_cycles(bus2.sent)
        assert set(alerts_on_bus) == {6}, (how, k)  # never dropped
        if how == "after_alert_sent":  # the one window where a second copy is unavoidable
            assert alerts_on_bus == [6, 6] and [e.resent for e in events] == [True]
        else:
            assert alerts_on_bus == [6], (how, k)  # never repeated
