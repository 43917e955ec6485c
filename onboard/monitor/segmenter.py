"""From decoded frames to samples, and from samples to completed cooling rests (one pack each).

Two small state machines, each O(1) per frame:

* :class:`SamplePairer` joins a ``PackTiming`` and the ``PackTelemetry`` that follows it (same
  ``PackId`` and ``Counter``, see ``kestrel.dbc``) into a :class:`Sample`; halves that find no
  partner are counted, never guessed.
* :class:`RestSegmenter` (one per pack) cuts the pack's sample stream into cooling rests from
  the phase signal (thesis §4.1: the voltage and temperature trajectories "while the pack
  rests" after a charge are what the cooling-behaviour model classifies). A rest is the run of
  consecutive phase-2 (cool) samples of one cycle; it completes when the phase leaves 2, the
  cycle number changes, ``PhaseTime`` runs backwards (a new phase whose edge was lost) or the
  pack reports phase 4 (dead). The time base is ``PhaseTime`` -- simulated seconds since the
  phase started, carried in the payload -- so results never depend on the wall clock or on
  transport timestamps.

Memory is bounded: a segmenter holds only the current rest, in arrays that start at 128
samples and double up to ``max_samples`` (a hard cap; a longer rest is rejected as
``too_long``), so a rack of packs costs a few KB of buffer per pack, not ``max_samples``.

Validation when a rest completes (vectorised, once per rest):

* ``too_few_samples`` -- fewer than ``min_samples`` samples;
* ``too_long`` -- more than ``max_samples`` samples (only the first ``max_samples`` kept);
* ``missed_start`` -- the first sample is later than the gap limit after the rest began
  (the monitor joined mid-rest, or the first frames were lost);
* ``gap`` -- two consecutive samples further apart than the gap limit
  ``max(gap_factor * median(dt), min_gap_s)``: the sampling is irregular by design, so the
  limit is relative to the rest's own typical interval.

Glitch robustness: single-sample spikes (a sensor glitch in one sample) are removed from an
accepted rest before it reaches the model. For each interior sample the residual against the
linear interpolation of its two neighbours is

    r_i = x_i - [x_{i-1} + (x_{i+1} - x_{i-1}) (t_i - t_{i-1}) / (t_{i+1} - t_{i-1})]

and a sample is a spike when ``|r_i|`` is a local maximum of ``|r|`` and exceeds
``spike_k`` robust standard deviations ``1.4826 * median(|r|)`` (and an absolute floor of a
few quantisation steps). Smooth curves (exponential voltage relaxation, cubic temperature,
eqs. 4.2-4.3) have small ``r``; a spike of height A gives ``r_i ~ A`` and its neighbours only
``~A/2``, hence the local-maximum test.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

# Values of PackTelemetry.Phase (kestrel.dbc): 0 rest, 1 charge, 2 cool, 3 discharge, 4 dead.
PHASE_COOL, PHASE_DEAD = 2, 4
_FIRST_CAPACITY = 128  # samples; a stand rest has ~60, the buffers double up to max_samples


@dataclass(frozen=True, slots=True)
class Sample:
    """One paired sample of one pack (physical units; ``phase_time`` in simulated seconds)."""

    pack_id: int
    cycle: int
    phase: int
    phase_time: float
    voltage: float
    temperature: float
    current: float


@dataclass
class PairStats:
    """Halves of a sample that found no partner."""

    samples: int = 0
    unpaired_timing: int = 0
    unpaired_telemetry: int = 0


class SamplePairer:
    """Join PackTiming + PackTelemetry with the same (PackId, Counter) into samples.

    Holds at most one pending PackTiming per pack (at most 16 x 256), so memory is bounded.
    """

    def __init__(self) -> None:
        self.stats = PairStats()
        self._pending: dict[int, tuple[int, int, float]] = {}

    def timing(self, s: Mapping[str, float], pack: int | None = None) -> None:
        """A valid PackTiming arrived; wait for its telemetry half. ``pack`` is the pack's
        index (default its PackId)."""
        pack = int(s["PackId"]) if pack is None else pack
        if pack in self._pending:
            self.stats.unpaired_timing += 1
        self._pending[pack] = (
            int(s["Counter"]),
            int(s["Cycle"]),
            float(s["PhaseTime"]),
        )

    def telemetry(self, s: Mapping[str, float], pack: int | None = None) -> Sample | None:
        """A valid PackTelemetry arrived; the sample, if its timing half is pending."""
        pack = int(s["PackId"]) if pack is None else pack
        pending = self._pending.pop(pack, None)
        if pending is None:
            self.stats.unpaired_telemetry += 1
            return None
        counter, cycle, phase_time = pending
        if counter != int(s["Counter"]):
            self.stats.unpaired_timing += 1
            self.stats.unpaired_telemetry += 1
            return None
        self.stats.samples += 1
        return Sample(
            pack_id=pack,
            cycle=cycle,
            phase=int(s["Phase"]),
            phase_time=phase_time,
            voltage=float(s["Voltage"]),
            temperature=float(s["Temperature"]),
            current=float(s["Current"]),
        )

    @property
    def pending(self) -> int:
        """Timing halves still waiting (counted as unpaired if the stream ends here)."""
        return len(self._pending)


@dataclass(frozen=True)
class CompletedRest:
    """A cooling rest that has ended: its samples (if accepted) and why it was rejected."""

    pack_id: int
    cycle: int
    t: np.ndarray  # (N,) seconds since the rest began
    v: np.ndarray  # (N,) volts
    e: np.ndarray  # (N,) deg C
    status: str  # "ok" or a rejection reason
    n_received: int
    n_spikes: int = 0

    @property
    def ok(self) -> bool:
        return self.status == "ok"


@dataclass(frozen=True)
class SegmenterConfig:
    """Validation limits of :class:`RestSegmenter` (checked at construction)."""

    min_samples: int = 8
    max_samples: int = 4096
    gap_factor: float = 8.0
    min_gap_s: float = 1.0
    spike_k: float = 8.0
    spike_floor_v: float = 0.005  # 5 LSB of PackTelemetry.Voltage
    spike_floor_e: float = 0.05  # 5 LSB of PackTelemetry.Temperature

    def __post_init__(self) -> None:
        if not 2 <= self.min_samples <= self.max_samples:
            raise ValueError("need 2 <= min_samples <= max_samples")
        if self.max_samples > 1_000_000:
            raise ValueError("max_samples must be <= 1e6 (memory bound)")
        if self.gap_factor <= 1 or self.min_gap_s < 0 or self.spike_k <= 0:
            raise ValueError("need gap_factor > 1, min_gap_s >= 0, spike_k > 0")


def spike_mask(t: np.ndarray, x: np.ndarray, k: float, floor: float) -> np.ndarray:
    """Boolean (N,) mask of isolated single-sample spikes in ``x(t)`` (see module docstring)."""
    n = x.shape[0]
    mask = np.zeros(n, dtype=bool)
    if n < 5:
        return mask
    dt = t[2:] - t[:-2]
    w = np.divide(t[1:-1] - t[:-2], dt, out=np.full(n - 2, 0.5), where=dt > 0)
    # r_i = x_i - [x_{i-1} + (x_{i+1} - x_{i-1}) w_i]
    r = np.abs(x[1:-1] - (x[:-2] + (x[2:] - x[:-2]) * w))
    scale = 1.4826 * float(np.median(r))
    limit = max(k * scale, floor)
    big = r > limit
    # local maximum of |r| (a spike's neighbours see about half of it)
    left = np.concatenate(([0.0], r[:-1]))
    right = np.concatenate((r[1:], [0.0]))
    mask[1:-1] = big & (r >= left) & (r >= right)
    return mask


class RestSegmenter:
    """Cuts one pack's samples into cooling rests (bounded buffer, O(1) per sample)."""

    __slots__ = ("cfg", "pack_id", "_t", "_v", "_e", "_n", "_received", "_cycle", "_in_rest",
                 "_last_t", "dead")

    def __init__(self, pack_id: int, cfg: SegmenterConfig | None = None) -> None:
        self.cfg = cfg or SegmenterConfig()
        self.pack_id = pack_id
        cap = min(self.cfg.max_samples, _FIRST_CAPACITY)
        self._t = np.empty(cap)
        self._v = np.empty(cap)
        self._e = np.empty(cap)
        self._n = 0
        self._received = 0
        self._cycle = -1
        self._in_rest = False
        self._last_t = -np.inf
        self.dead = False

    @property
    def in_rest(self) -> bool:
        return self._in_rest

    def push(self, s: Sample) -> CompletedRest | None:
        """Feed one sample; returns the rest this sample completed, if any."""
        done = None
        if self._in_rest and (
            s.phase != PHASE_COOL or s.cycle != self._cycle or s.phase_time < self._last_t
        ):
            done = self._finish()
        if s.phase == PHASE_COOL:
            if not self._in_rest:
                self._in_rest = True
                self._cycle = s.cycle
                self._n = 0
                self._received = 0
                self._last_t = -np.inf
            self._received += 1
            if s.phase_time > self._last_t:  # a repeated time stamp adds nothing
                self._last_t = s.phase_time
                if self._n < self.cfg.max_samples:
                    n = self._n
                    if n == len(self._t):
                        self._grow()
                    self._t[n] = s.phase_time
                    self._v[n] = s.voltage
                    self._e[n] = s.temperature
                    self._n = n + 1
        elif s.phase == PHASE_DEAD:
            self.dead = True
        return done

    def _grow(self) -> None:
        """Double the rest buffers (up to ``max_samples``): amortised O(1) per sample."""
        cap = min(2 * len(self._t), self.cfg.max_samples)
        for name in ("_t", "_v", "_e"):
            old = getattr(self, name)
            new = np.empty(cap)
            new[:len(old)] = old
            setattr(self, name, new)

    def flush(self) -> CompletedRest | None:
        """End of input: an unfinished rest is not a completed cycle; drop it (returns None)."""
        self._in_rest = False
        self._n = 0
        return None

    def _finish(self) -> CompletedRest:
        cfg = self.cfg
        n = self._n
        self._in_rest = False
        t = self._t[:n].copy()
        v = self._v[:n].copy()
        e = self._e[:n].copy()
        status = "ok"
        n_spikes = 0
        if self._received > cfg.max_samples:
            status = "too_long"
        elif n < cfg.min_samples:
            status = "too_few_samples"
        else:
            dt = np.diff(t)
            limit = max(cfg.gap_factor * float(np.median(dt)), cfg.min_gap_s)
            if t[0] > limit:
                status = "missed_start"
            elif float(dt.max()) > limit:
                status = "gap"
            else:
                bad = spike_mask(t, v, cfg.spike_k, cfg.spike_floor_v) | spike_mask(
                    t, e, cfg.spike_k, cfg.spike_floor_e
                )
                n_spikes = int(bad.sum())
                if n_spikes:
                    keep = ~bad
                    t, v, e = t[keep], v[keep], e[keep]
        return CompletedRest(self.pack_id, self._cycle, t, v, e, status, self._received, n_spikes)
