"""Stream one pack's life on the test stand onto a CAN bus (DBC frames, simulated time).

Per stand sample (see :mod:`firmware_sim.charger.stand`) the data-acquisition node sends

* ``PackTiming`` (PackId, Counter, Cycle, PhaseTime) and then
* ``PackTelemetry`` (PackId, Counter, Phase, Voltage, Temperature, Current)

with the same PackId and the same rolling Counter (this module sets the counter of both
explicitly, so they stay in step whatever else the codec has encoded). At sample instants at
least ``charger_interval_s`` of simulated time apart the charger pair is sent too
(Elcon/TC convention, ~1 Hz at most): ``ChargerCommand`` (BMS → charger: max voltage, max
current, Control 0 = charge / 1 = stop) and ``ChargerStatus`` (output voltage and current,
status bits). The stand samples every 20–60 s, so in practice every sample carries a charger
pair. After the pack dies a last ``PackTiming``/``PackTelemetry`` pair with Phase 4 (dead) is
sent.

All frames are built by :class:`kestrel.can.FrameCodec` from ``kestrel.dbc`` (no hand-packed
bytes) and carry the *simulated* time in ``timestamp``. Values outside the DBC ranges are
saturated as a real sensor front end would (e.g. a temperature spike above 120 °C).

A rack (:func:`stream_rack`): K packs cycled at once and their pack frames interleaved on
one bus in simulated-time order, as a rack's data acquisition would send them. Pack k (index
``first_index + k``) is PackId ``index % 256`` from DAQ node ``index // 256`` (a shelf of up
to 256 packs per node, at J1939 source address ``0x50 + node``, ``kestrel.dbc``), each pack
with its own counter streams; pack k's clock starts at a seeded offset in
``[0, stagger_s)`` so the packs are at different points of their cycles, as in a rack that
was not loaded all at once. No charger frames are sent in rack mode: the Elcon/TC charger
frames carry fixed addresses (one charger per bus), so a rack's chargers are not on this bus.

By default frames go out as fast as the host allows. ``rate`` caps the frame rate (frames per
wall-clock second) and ``realtime`` paces simulated time at ``realtime`` × wall-clock time.
``log_path`` records the traffic with ``can.Logger`` (format from the extension: candump
``.log``, ``.asc``, ``.blf``, ...).
"""

from __future__ import annotations

import heapq
import math
import os
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import can
import numpy as np

from firmware_sim.charger.pack import PackDesign
from firmware_sim.charger.stand import CHARGE, DEAD, Sample, StandConfig, TestStand
from kestrel.can import FrameCodec
from kestrel.cli import InputError


@dataclass(frozen=True)
class StreamSummary:
    """What :func:`stream_pack` sent."""

    pack_id: int
    frames_sent: int
    samples: int
    cycles: int  # last cycle number streamed
    death_cycle: int | None  # None if the cycle limit stopped the pack first
    sim_time_s: float
    wall_s: float

    @property
    def frames_per_s(self) -> float:
        return self.frames_sent / self.wall_s if self.wall_s > 0 else math.inf

    def line(self) -> str:
        death = f"died at cycle {self.death_cycle}" if self.death_cycle else "still alive"
        return (f"pack {self.pack_id}: {self.frames_sent} frames, {self.samples} samples, "
                f"{self.cycles} cycles, {death}; {self.sim_time_s / 86400:.1f} simulated days "
                f"in {self.wall_s:.1f} s ({self.frames_per_s:.0f} frames/s)")


def _clip(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


def sample_frames(codec: FrameCodec, s: Sample, pack: int, counter: int, timestamp: float
                  ) -> list[can.Message]:
    """PackTiming + PackTelemetry of one stand sample of pack index ``pack`` (PackId
    ``pack % 256`` from DAQ node ``pack // 256``), both with ``counter``; values outside the
    DBC ranges saturate as a sensor front end would."""
    ident = {"PackId": pack % 256}
    node = pack // 256
    return [
        codec.encode("PackTiming", {
            **ident,
            "Cycle": min(s.cycle, 65535),
            "PhaseTime": _clip(s.phase_time_s, 0.0, 167772.15),
        }, timestamp=timestamp, counter=counter, node=node),
        codec.encode("PackTelemetry", {
            **ident,
            "Phase": s.phase,
            "Voltage": _clip(s.voltage_v, 0.0, 40.0),
            "Temperature": _clip(s.temp_c, -40.0, 120.0),
            "Current": _clip(s.current_a, -12.8, 12.7),
        }, timestamp=timestamp, counter=counter, node=node),
    ]


def open_can_logger(path: str | os.PathLike[str]) -> can.Listener:
    """A python-can ``Logger`` for ``path``; :class:`InputError` on an unknown format."""
    try:
        return can.Logger(str(path))
    except ValueError as exc:
        raise InputError(f"--log {path}: {exc}") from None


class _Pacer:
    """Sleep so that frames do not exceed ``rate``/s and sim time runs ≤ ``realtime``×."""

    def __init__(self, rate: float | None, realtime: float | None) -> None:
        self.rate, self.realtime = rate, realtime
        self.t0 = time.perf_counter()
        self.sim0: float | None = None

    def wait(self, frames: int, sim_t: float) -> None:
        target = 0.0
        if self.rate:
            target = frames / self.rate
        if self.realtime:
            if self.sim0 is None:
                self.sim0 = sim_t
            target = max(target, (sim_t - self.sim0) / self.realtime)
        ahead = target - (time.perf_counter() - self.t0)
        if ahead > 0.001:
            time.sleep(ahead)


@dataclass(frozen=True)
class SendOptions:
    """How :func:`stream_pack` sends its frames.

    rate : cap on frames per wall-clock second (``None``: as fast as possible); realtime :
    simulated seconds per wall-clock second (``None``: as fast as possible); charger_interval_s :
    simulated seconds between ChargerCommand/ChargerStatus pairs; log_path : also record every
    frame to this python-can log file; codec : the frame codec (a fresh one by default)."""

    rate: float | None = None
    realtime: float | None = None
    charger_interval_s: float = 1.0
    log_path: str | os.PathLike[str] | None = None
    codec: FrameCodec | None = None


@dataclass(frozen=True)
class StreamHooks:
    """Control of a running :func:`stream_pack` from outside.

    stop : set this event to stop streaming early (the summary says how far it got);
    on_sample : called with each stand sample before its frames are sent."""

    stop: threading.Event | None = None
    on_sample: Callable[[Sample], None] | None = None


def stream_pack(
    bus: can.BusABC,
    pack_seed: int,
    pack_id: int = 1,
    max_cycles: int | None = None,
    *,
    design: PackDesign | None = None,
    config: StandConfig | None = None,
    options: SendOptions | None = None,
    hooks: StreamHooks | None = None,
) -> StreamSummary:
    """Cycle pack ``pack_seed`` on the stand and send its frames on ``bus``.

    Parameters
    ----------
    bus: an open python-can bus (e.g. from :func:`kestrel.can.open_bus`).
    pack_seed: the pack's seed (the same seed is the same pack as ``TestStand(pack_seed)``).
    pack_id: 0..255, the ``PackId`` of the frames.
    max_cycles: stop after this many cycles (``None``: run until the pack dies).
    design, config: pack population and stand protocol (defaults by default).
    options: pacing, charger-frame interval, log file and codec (:class:`SendOptions`).
    hooks: early stop and a per-sample callback (:class:`StreamHooks`).
    """
    options = options or SendOptions()
    hooks = hooks or StreamHooks()
    rate, realtime, codec = options.rate, options.realtime, options.codec
    log_path, charger_interval_s = options.log_path, options.charger_interval_s
    stop, on_sample = hooks.stop, hooks.on_sample
    if not 0 <= pack_id <= 255:
        raise InputError(f"pack id must be in 0..255, got {pack_id}")
    if max_cycles is not None and max_cycles < 1:
        raise InputError(f"cycles must be >= 1, got {max_cycles}")
    for name, v in (("rate", rate), ("realtime", realtime)):
        if v is not None and not (math.isfinite(v) and v > 0):
            raise InputError(f"{name} must be a positive number, got {v}")
    codec = codec or FrameCodec()
    design = design or PackDesign()
    config = config or StandConfig()
    stand = TestStand(pack_seed, pack_id, design, config, max_cycles=max_cycles)
    logger = open_can_logger(log_path) if log_path is not None else None
    pacer = _Pacer(rate, realtime)
    max_v = round(1.6 * design.n_cells, 1)
    frames = samples = 0
    cycle = 0
    last_charger = -math.inf
    sim_t = 0.0
    wall0 = time.perf_counter()

    def send(msg: can.Message) -> None:
        nonlocal frames
        bus.send(msg)
        if logger is not None:
            logger.on_message_received(msg)
        frames += 1
        if rate or realtime:
            pacer.wait(frames, msg.timestamp)

    try:
        for s in stand.samples():
            if stop is not None and stop.is_set():
                break
            if on_sample is not None:
                on_sample(s)
            sim_t, cycle = s.sim_time_s, s.cycle
            v = _clip(s.voltage_v, 0.0, 40.0)
            temp = _clip(s.temp_c, -40.0, 120.0)
            if s.sim_time_s - last_charger >= charger_interval_s:
                last_charger = s.sim_time_s
                charging = s.phase == CHARGE
                send(codec.encode("ChargerCommand", {
                    "MaxChargeVoltage": max_v,
                    "MaxChargeCurrent": config.charge_current_a if charging else 0.0,
                    "Control": 0 if charging else 1,
                }, timestamp=sim_t))
                send(codec.encode("ChargerStatus", {
                    "OutputVoltage": v if charging else 0.0,
                    "OutputCurrent": _clip(s.current_a, 0.0, 6553.5) if charging else 0.0,
                    "HardwareFailure": 0,
                    "OverTemperature": int(temp >= config.max_charge_temp_c),
                    "InputVoltageFault": 0,
                    "BatteryNotConnected": 0,
                    "CommunicationTimeout": 0,
                }, timestamp=sim_t))
            for msg in sample_frames(codec, s, pack_id, samples % 16, sim_t):
                send(msg)
            samples += 1
            if s.phase == DEAD:
                break
    finally:
        if logger is not None:
            logger.stop()
    return StreamSummary(pack_id, frames, samples, cycle, stand.death_cycle, sim_t,
                         time.perf_counter() - wall0)


MAX_RACK_PACKS = 16 * 256
"""Pack indices a rack can address: 16 DAQ nodes of 256 PackIds (``kestrel.dbc``)."""


@dataclass(frozen=True)
class RackSpec:
    """Which packs a rack streams.

    packs : K; first_seed : pack k's seed is ``first_seed + k``; first_index : pack k's
    index is ``first_index + k`` (PackId ``index % 256`` from DAQ node ``index // 256``);
    stagger_s : pack k's clock starts at a seeded offset in ``[0, stagger_s)`` simulated
    seconds; seed : seed of those offsets."""

    packs: int
    first_seed: int = 0
    first_index: int = 0
    stagger_s: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        if self.packs < 1:
            raise InputError(f"--packs must be >= 1, got {self.packs}")
        if self.first_seed < 0:
            raise InputError(f"pack seeds must be >= 0, got {self.first_seed}")
        if not (0 <= self.first_index and self.first_index + self.packs <= MAX_RACK_PACKS):
            raise InputError(f"pack indices {self.first_index}..{self.first_index + self.packs - 1}"
                             f" do not fit 0..{MAX_RACK_PACKS - 1} (16 DAQ nodes x 256 PackIds)")
        if not (math.isfinite(self.stagger_s) and self.stagger_s >= 0):
            raise InputError(f"stagger must be a number of seconds >= 0, got {self.stagger_s}")

    def offsets(self) -> np.ndarray:
        """Each pack's start offset in simulated seconds."""
        return np.random.default_rng(self.seed).uniform(0.0, self.stagger_s, self.packs) \
            if self.stagger_s > 0 else np.zeros(self.packs)


@dataclass(frozen=True)
class RackSummary:
    """What :func:`stream_rack` sent."""

    packs: int
    frames_sent: int
    samples: int
    deaths: int
    sim_time_s: float
    wall_s: float

    @property
    def frames_per_s(self) -> float:
        return self.frames_sent / self.wall_s if self.wall_s > 0 else math.inf

    def line(self) -> str:
        return (f"rack of {self.packs} packs: {self.frames_sent} frames, {self.samples} "
                f"samples, {self.deaths} packs died; {self.sim_time_s / 86400:.1f} simulated "
                f"days in {self.wall_s:.1f} s ({self.frames_per_s:.0f} frames/s)")


def rack_samples(rack: RackSpec, max_cycles: int | None = None, *,
                 design: PackDesign | None = None, config: StandConfig | None = None
                 ) -> Iterator[tuple[float, int, Sample]]:
    """``(rack time, pack index, sample)`` of every pack of ``rack`` merged in rack-time
    order (ties: lower index first); a pack's stream ends after its phase-4 sample."""
    design = design or PackDesign()
    config = config or StandConfig()
    offsets = rack.offsets()
    heap: list[tuple[float, int, Sample, Iterator[Sample]]] = []
    for k in range(rack.packs):
        idx = rack.first_index + k
        it = TestStand(rack.first_seed + k, idx, design, config, max_cycles=max_cycles).samples()
        first = next(it, None)
        if first is not None:
            heap.append((first.sim_time_s + float(offsets[k]), idx, first, it))
    heapq.heapify(heap)
    while heap:
        t, idx, s, it = heap[0]
        yield t, idx, s
        nxt = None if s.phase == DEAD else next(it, None)
        if nxt is None:
            heapq.heappop(heap)
        else:
            heapq.heapreplace(heap, (nxt.sim_time_s + float(offsets[idx - rack.first_index]),
                                     idx, nxt, it))


def stream_rack(
    bus: can.BusABC,
    rack: RackSpec,
    max_cycles: int | None = None,
    *,
    design: PackDesign | None = None,
    config: StandConfig | None = None,
    options: SendOptions | None = None,
    hooks: StreamHooks | None = None,
) -> RackSummary:
    """Cycle the packs of ``rack`` at once and send their frames on ``bus``, interleaved in
    simulated-time order (module docstring); ``options`` pace and log it as for
    :func:`stream_pack` (its charger interval is unused: no charger frames in a rack)."""
    options = options or SendOptions()
    hooks = hooks or StreamHooks()
    for name, v in (("rate", options.rate), ("realtime", options.realtime)):
        if v is not None and not (math.isfinite(v) and v > 0):
            raise InputError(f"{name} must be a positive number, got {v}")
    if max_cycles is not None and max_cycles < 1:
        raise InputError(f"cycles must be >= 1, got {max_cycles}")
    codec = options.codec or FrameCodec()
    logger = open_can_logger(options.log_path) if options.log_path is not None else None
    pacer = _Pacer(options.rate, options.realtime)
    counters: dict[int, int] = {}
    frames = deaths = 0
    t = 0.0
    wall0 = time.perf_counter()
    try:
        for t, idx, s in rack_samples(rack, max_cycles, design=design, config=config):
            if hooks.stop is not None and hooks.stop.is_set():
                break
            if hooks.on_sample is not None:
                hooks.on_sample(s)
            n = counters.get(idx, 0)
            counters[idx] = n + 1
            for msg in sample_frames(codec, s, idx, n % 16, t):
                bus.send(msg)
                if logger is not None:
                    logger.on_message_received(msg)
                frames += 1
                if options.rate or options.realtime:
                    pacer.wait(frames, t)
            deaths += s.phase == DEAD
    finally:
        if logger is not None:
            logger.stop()
    return RackSummary(rack.packs, frames, sum(counters.values()), deaths, t,
                       time.perf_counter() - wall0)
