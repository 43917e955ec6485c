"""Shared helpers for the monitor's integration tests (no tests here).

* :func:`trained_model_path` -- a small cooling-behaviour model trained once per test process
  from a small simulated stand (2 packs cycled to death, every 3rd cycle, 5 Gibbs sweeps);
* :func:`stream` -- put one simulated pack on a bus with the charger's streamer
  (``firmware_sim.charger.stream.stream_pack``), or, until that module exists, by encoding the
  simulator's samples with the shared codec (the same protocol);
* :func:`recorded_log` -- a candump ``.log`` of such a stream, made once per process.
"""

from __future__ import annotations

import functools
import tempfile
from pathlib import Path
from typing import Any

import can
import numpy as np

TRAIN_SEEDS = (11, 12)
STREAM_SEED = 21
_TMP = Path(tempfile.mkdtemp(prefix="kestrel-monitor-tests-"))


@functools.cache
def trained_model_path() -> Path:
    from firmware_sim.charger.stand import TestStand
    from onboard.health.data import CoolingCycle
    from onboard.health.dpmixture import CoolingBehaviourModel

    cycles, remaining = [], []
    for seed in TRAIN_SEEDS:
        stand = TestStand(seed, pack_id=seed, record_all=False)
        rows: dict[int, list[tuple[float, float, float]]] = {}
        for s in stand.samples():
            if s.phase == 2 and s.cycle % 3 == 0:
                rows.setdefault(s.cycle, []).append((s.phase_time_s, s.voltage_v, s.temp_c))
        assert stand.death_cycle is not None
        for c, r in rows.items():
            a = np.asarray(r)
            cycles.append(CoolingCycle(str(seed), c, a[:, 0], a[:, 1], a[:, 2]))
            remaining.append(stand.death_cycle - c)
    model = CoolingBehaviourModel(n_sweeps=5, random_state=0).fit(cycles, remaining)
    path = _TMP / "model.json"
    model.save(path)
    return path


@functools.cache
def trained_model() -> Any:
    from onboard.health.dpmixture import CoolingBehaviourModel

    return CoolingBehaviourModel.load(trained_model_path())


def have_charger_stream() -> bool:
    try:
        import firmware_sim.charger.stream  # noqa: F401
    except ImportError:
        return False
    return True


def stream(bus: can.BusABC, seed: int = STREAM_SEED, pack_id: int = 1,
           cycles: int | None = None) -> Any:
    """Stream one pack onto ``bus``; returns the streamer's summary."""
    if have_charger_stream():
        from firmware_sim.charger.stream import stream_pack

        return stream_pack(bus, seed, pack_id=pack_id, max_cycles=cycles)
    from firmware_sim.charger.stand import TestStand
    from kestrel.can import FrameCodec

    codec = FrameCodec()
    stand = TestStand(seed, pack_id=pack_id, max_cycles=cycles)
    n = 0
    for s in stand.samples():
        ts = float(s.sim_time_s)
        bus.send(codec.encode("PackTiming", {"PackId": pack_id, "Cycle": s.cycle,
                                             "PhaseTime": round(float(s.phase_time_s), 2)},
                              timestamp=ts))
        bus.send(codec.encode("PackTelemetry", {
            "PackId": pack_id, "Phase": s.phase, "Voltage": float(s.voltage_v),
            "Temperature": float(s.temp_c), "Current": float(s.current_a)}, timestamp=ts))
        n += 2
    return {"frames": n, "death_cycle": stand.death_cycle}


@functools.cache
def recorded_log(cycles: int = 40, seed: int = STREAM_SEED) -> Path:
    """A candump log of one streamed pack (``cycles`` cycles), recorded off a virtual bus."""
    path = _TMP / f"pack_{seed}_{cycles}.log"
    chan = f"rec-{seed}-{cycles}"
    with can.Bus(interface="virtual", channel=chan, preserve_timestamps=True) as tx, \
            can.Bus(interface="virtual", channel=chan, preserve_timestamps=True) as rx:
        writer = can.Logger(str(path))
        stream(tx, seed, cycles=cycles)
        while (m := rx.recv(timeout=0.05)) is not None:
            writer.on_message_received(m)
        writer.stop()
    return path


@functools.cache
def alert_threshold(target_cycle: int, cycles: int = 40, p: float = 0.5) -> float:
    """A threshold w whose first crossing of ``P(remaining < w) >= p`` on
    :func:`recorded_log` comes as close as possible to ``target_cycle`` (so tests see an alert
    mid-stream whatever the trained model predicts)."""
    from onboard.health.life import RemainingLifeTracker
    from onboard.monitor.intake import log_messages
    from onboard.monitor.monitor import Monitor, MonitorHooks

    model = trained_model()
    pmfs: dict[int, np.ndarray] = {}

    class Capture(RemainingLifeTracker):
        def update(self, t, v, e, cycle):  # type: ignore[override]
            est = super().update(t, v, e, cycle)
            pmfs[cycle] = est.pmf
            return est

    Monitor(model, None, hooks=MonitorHooks(
        tracker_factory=lambda: Capture(model),
        tracker_loader=lambda s: Capture.from_state(model, s))).run(
        log_messages(recorded_log(cycles)))
    order = sorted(pmfs)
    cdf = np.cumsum(np.stack([pmfs[c] for c in order]), axis=1)  # P(l <= x)
    best_w, best_err = None, None
    for w in range(1, cdf.shape[1]):
        hit = np.flatnonzero(cdf[:, w - 1] >= p)  # P(l < w) = P(l <= w - 1)
        if len(hit) == 0:
            continue
        err = abs(order[hit[0]] - target_cycle)
        if best_err is None or err < best_err:
            best_w, best_err = w, err
    assert best_w is not None
    return float(best_w)


def tracker_io() -> Any:
    """How to replay the trained model's trackers from a ``--state`` journal (read_state)."""
    from onboard.health.life import RemainingLifeTracker
    from onboard.monitor.state import TrackerIO

    model = trained_model()
    return TrackerIO(lambda: RemainingLifeTracker(model),
                     lambda st: RemainingLifeTracker.from_state(model, st))
