"""A small, seeded telemetry generator speaking the pack protocol (for tests and benchmarks).

It is *not* the test-stand simulator (``firmware_sim.charger`` is): it draws simple curves of
the thesis's shapes (exponential rest voltage, eq. 4.2; cubic-like temperature, eq. 4.3) so
that monitor logic -- pairing, segmentation, validation, persistence -- can be exercised with
known ground truth and no trained model. Each sample is a PackTiming + PackTelemetry pair
encoded with :class:`kestrel.can.FrameCodec`.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import can
import numpy as np

from kestrel.can import FrameCodec


@dataclass(frozen=True)
class SignalShape:
    """How :func:`pack_frames` draws a pack's cycles.

    first_cycle : number of the first cycle; rest_s : length of the cooling rest; dt_s : mean
    sample interval (jittered +-30 %); spike_every : > 0 adds a single-sample voltage spike to
    every n-th cooling rest; die : end with a phase-4 sample; t0 : simulated time of the first
    message."""

    first_cycle: int = 0
    rest_s: float = 2700.0
    dt_s: float = 30.0
    spike_every: int = 0
    die: bool = True
    t0: float = 0.0


def pack_frames(
    codec: FrameCodec,
    pack_id: int,
    cycles: int,
    *,
    seed: int = 0,
    shape: SignalShape | None = None,
) -> Iterator[can.Message]:
    """Frames of ``cycles`` charge -> cool -> discharge cycles of one pack, then phase 4.

    ``shape`` (default :class:`SignalShape`) sets the rest length, the sample interval, the
    spikes and the start; message timestamps are simulated seconds from ``shape.t0``.
    """
    shape = SignalShape() if shape is None else shape
    first_cycle, rest_s, dt_s = shape.first_cycle, shape.rest_s, shape.dt_s
    spike_every, die, t0 = shape.spike_every, shape.die, shape.t0
    rng = np.random.default_rng(seed)
    clock = t0

    def sample(cycle: int, phase: int, pt: float, v: float, e: float, i: float
               ) -> list[can.Message]:
        nonlocal clock
        ts = clock
        return [
            codec.encode("PackTiming", {"PackId": pack_id, "Cycle": cycle, "PhaseTime": pt},
                         timestamp=ts),
            codec.encode("PackTelemetry", {"PackId": pack_id, "Phase": phase, "Voltage": v,
                                           "Temperature": e, "Current": i}, timestamp=ts),
        ]

    for k in range(cycles):
        c = first_cycle + k
        age = k / max(cycles, 1)
        for j in range(3):  # charge
            pt = 600.0 * j
            yield from sample(c, 1, pt, 8.5 + 0.1 * j, 25 + 3 * j, 2.0)
            clock += 600.0
        t = 0.0
        n = 0
        spike_at = -1
        if spike_every and k % spike_every == 0:
            spike_at = 20
        amp, tau = 0.4 + 0.3 * age, 500.0 - 200.0 * age
        while t <= rest_s:
            v = 8.3 + amp * np.exp(-t / tau) + rng.normal(0, 0.002)
            x = t / rest_s
            e = 35 + (4 + 6 * age) * x * np.exp(-3 * x) * 3 - 8 * x + rng.normal(0, 0.03)
            if n == spike_at:
                v += 1.5
            yield from sample(c, 2, round(t, 2), round(v, 3), round(e, 2), 0.0)
            n += 1
            step = dt_s * rng.uniform(0.7, 1.3)
            t += step
            clock += step
        for j in range(3):  # discharge
            yield from sample(c, 3, 900.0 * j, 8.0 - 0.2 * j, 30.0 - j, -3.0)
            clock += 900.0
    if die:
        yield from sample(first_cycle + cycles, 4, 0.0, 6.0, 25.0, 0.0)


def interleave(*streams: Iterator[can.Message]) -> Iterator[can.Message]:
    """Round-robin pairs of frames (a Timing+Telemetry pair stays together) from streams."""
    its = [iter(s) for s in streams]
    while its:
        alive = []
        for it in its:
            try:
                a = next(it)
                b = next(it)
            except StopIteration:
                continue
            yield a
            yield b
            alive.append(it)
        its = alive
