"""The simulated charger test stand: cycles one NiMH pack to death and samples it.

The stand of thesis §4.1.1 cycles a pack automatically through charge, a cooling rest (added
by the charger so constant cycling does not overheat the pack) and discharge, until the pack
can no longer hold charge. Per cycle (cycle numbers start at 1)::

    charge (phase 1)    constant current; stop on −ΔV, on dT/dt, on over-temperature
                        or on the safety timer (the usual NiMH fast-charge terminations)
    cool   (phase 2)    open circuit for ~30 min: the trajectory the thesis models
    discharge (3)       constant current to the end-of-discharge voltage
    rest   (phase 0)    short open-circuit pause before the next charge

After a discharge that delivers less than ``death_fraction`` of the nominal capacity the pack
is dead: the stand emits one phase-4 sample and stops. That last cycle's cooling rest is the
last one recorded, which is how :mod:`firmware_sim.charger.dataset` defines
``cycles_to_death``.

Measurement (what an observer sees, unlike the charger's own termination logic, which reads
the clean signals): samples at irregular instants (nominal period per phase with uniform
jitter), Gaussian noise on voltage and temperature, rare spikes and dropped samples.
Ambient temperature drifts with a daily cycle plus a slow random walk. Everything is drawn
from the stand's seed, so the same seed gives the same samples bit for bit.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from firmware_sim.charger.pack import CycleAgeing, NiMHPack, PackDesign, PackParams

REST, CHARGE, COOL, DISCHARGE, DEAD = 0, 1, 2, 3, 4


@dataclass(frozen=True, slots=True)
class Sample:
    """One measurement of the pack on the stand (current > 0 charges the pack)."""

    pack_id: int
    cycle: int
    phase: int
    phase_time_s: float
    sim_time_s: float
    voltage_v: float
    temp_c: float
    current_a: float


@dataclass(frozen=True)
class StandConfig:
    """Charger protocol, sampling and sensor model. Validated at construction."""

    charge_current_a: float = 3.0  # 1C for the 3 Ah pack
    discharge_current_a: float = 3.0
    cutoff_v_per_cell: float = 1.0
    neg_delta_v_per_cell: float = 0.004  # −ΔV termination
    dtdt_c_per_min: float = 1.0  # dT/dt termination
    dtdt_window_s: float = 60.0
    max_charge_temp_c: float = 50.0
    charge_timer_factor: float = 1.5  # timer = factor · nominal capacity / current
    termination_holdoff_s: float = 300.0  # ignore −ΔV and dT/dt in the first minutes
    cool_duration_s: float = 1800.0
    cool_duration_jitter_s: float = 90.0
    rest_duration_s: float = 900.0
    death_fraction: float = 0.65  # dead when discharge delivers < this · nominal capacity
    max_cycles: int = 3000  # safety stop for packs that never die
    # sampling: nominal period per phase and relative jitter (uniform ±)
    period_charge_s: float = 45.0
    period_cool_s: float = 30.0
    period_discharge_s: float = 60.0
    period_rest_s: float = 60.0
    period_jitter: float = 0.3
    max_substep_s: float = 30.0  # integration step inside charge/discharge
    fine_substep_s: float = 10.0  # ... near the end of a charge
    # sensors
    voltage_noise_v: float = 0.005
    temp_noise_c: float = 0.08
    spike_probability: float = 5e-4
    drop_probability: float = 3e-3
    # room
    ambient_c: float = 23.0
    ambient_daily_amp_c: float = 0.8
    ambient_walk_c: float = 0.05  # per-cycle random-walk step (reverts to the mean)

    def __post_init__(self) -> None:
        for name in ("charge_current_a", "discharge_current_a", "cutoff_v_per_cell",
                     "neg_delta_v_per_cell", "dtdt_c_per_min", "dtdt_window_s",
                     "max_charge_temp_c", "charge_timer_factor", "cool_duration_s",
                     "rest_duration_s", "period_charge_s", "period_cool_s",
                     "period_discharge_s", "period_rest_s", "max_substep_s",
                     "fine_substep_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"StandConfig.{name}: must be finite and > 0, got {v}")
        for name in ("termination_holdoff_s", "cool_duration_jitter_s", "voltage_noise_v",
                     "temp_noise_c", "ambient_daily_amp_c", "ambient_walk_c"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"StandConfig.{name}: must be finite and >= 0, got {v}")
        for name in ("spike_probability", "drop_probability", "death_fraction"):
            v = getattr(self, name)
            if not 0.0 <= v < 1.0:
                raise ValueError(f"StandConfig.{name}: must be in [0, 1), got {v}")
        if not 0.0 <= self.period_jitter < 1.0:
            raise ValueError(f"StandConfig.period_jitter: must be in [0, 1), got "
                             f"{self.period_jitter}")
        if self.cool_duration_jitter_s >= self.cool_duration_s:
            raise ValueError("StandConfig.cool_duration_jitter_s must be < cool_duration_s")
        if int(self.max_cycles) != self.max_cycles or self.max_cycles < 1:
            raise ValueError(f"StandConfig.max_cycles: need an integer >= 1, got "
                             f"{self.max_cycles}")


@dataclass
class CycleRecord:
    """Per-cycle log of the stand (ground truth, for tests and plots)."""

    cycle: int
    charge_s: float
    termination: str
    charge_end_temp_c: float
    peak_cool_temp_c: float
    discharge_ah: float
    ageing: CycleAgeing


def pack_rngs(seed: int | np.random.SeedSequence) -> tuple[np.random.Generator,
                                                            np.random.Generator,
                                                            np.random.Generator]:
    """The (pack-drawing, schedule, sensor) generators of one pack seed.

    A pack seed is an int or a :class:`numpy.random.SeedSequence`; it is split into three
    independent streams: the pack's draw, the stand's schedule (sample-time jitter, rest
    lengths, ambient drift) and the sensors (noise, spikes, drops). So whether a sample is
    recorded, and how noisy the sensors are, never changes the pack's physical history.
    """
    ss = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
    # Children built from (entropy, spawn_key) rather than ss.spawn(), which is stateful:
    # the same SeedSequence must give the same pack however often it is used.
    kids = [np.random.SeedSequence(ss.entropy, spawn_key=(*ss.spawn_key, k)) for k in range(3)]
    return (np.random.default_rng(kids[0]), np.random.default_rng(kids[1]),
            np.random.default_rng(kids[2]))


@dataclass
class TestStand:
    """Cycle one pack until it dies, yielding :class:`Sample` s (iterate :meth:`samples`).

    Parameters
    ----------
    seed: the pack seed (int or SeedSequence): draws the pack and the measurement noise.
    pack_id: written into every sample.
    design, config: pack population and stand protocol.
    max_cycles: stop after this many cycles even if the pack still lives (``None``: the
        config's safety limit).
    record_all: if False, only cooling-phase samples are yielded (the others are simulated
        and measured identically, just not handed out) — what the data-set writer needs.
    """

    __test__ = False  # not a pytest class

    seed: int | np.random.SeedSequence
    pack_id: int = 1
    design: PackDesign = field(default_factory=PackDesign)
    config: StandConfig = field(default_factory=StandConfig)
    max_cycles: int | None = None
    record_all: bool = True
    history: list[CycleRecord] = field(init=False, default_factory=list)
    death_cycle: int | None = field(init=False, default=None)
    last_rest_peak_c: float = field(init=False, default=float("nan"))

    def __post_init__(self) -> None:
        if self.max_cycles is not None and self.max_cycles < 1:
            raise ValueError(f"max_cycles must be >= 1, got {self.max_cycles}")
        pack_rng, self._rng, self._sensor = pack_rngs(self.seed)
        self.params = PackParams.draw(self.design, pack_rng)
        c = self.config
        self._ambient_phase = float(pack_rng.uniform(0, 2 * math.pi))
        self._ambient_offset = float(pack_rng.normal(0.0, 0.3))
        self._walk = 0.0
        self.pack = NiMHPack(self.design, self.params, ambient_c=self.ambient(0.0))
        self.t = 0.0
        self._cycle_limit = min(self.max_cycles or c.max_cycles, c.max_cycles)

    # ----------------------------------------------------------------- helpers
    def ambient(self, t: float) -> float:
        """Room temperature at simulated time ``t`` (daily cycle + slow random walk)."""
        c = self.config
        return (c.ambient_c + self._ambient_offset + self._walk
                + c.ambient_daily_amp_c * math.sin(2 * math.pi * t / 86400.0
                                                   + self._ambient_phase))

    def _period(self, nominal: float) -> float:
        j = self.config.period_jitter
        return nominal * (1.0 + j * (2.0 * float(self._rng.random()) - 1.0))

    def _measure(self, cycle: int, phase: int, t0: float) -> Sample | None:
        """A noisy sample of the pack now, or ``None`` if the sample is dropped."""
        c, rng = self.config, self._sensor
        u = rng.random(4).tolist()
        noise = rng.standard_normal(2).tolist()
        if u[0] < c.drop_probability:
            return None
        v = self.pack.voltage_v + c.voltage_noise_v * noise[0]
        temp = self.pack.surface_c + c.temp_noise_c * noise[1]
        if u[1] < c.spike_probability:  # connector / ADC glitch on one channel
            mag = 0.5 + 3.0 * u[3]
            if u[2] < 0.5:
                v += mag if u[3] < 0.5 else -mag
            else:
                temp += 5.0 * mag if u[3] < 0.5 else -5.0 * mag
        return Sample(self.pack_id, cycle, phase, self.t - t0, self.t, max(v, 0.0), temp,
                      self.pack.current_a)

    def _open_circuit(self, cycle: int, phase: int, duration: float,
                      period: float) -> Iterator[Sample]:
        """Rest at I = 0 for ``duration`` s, stepping from one sample instant to the next."""
        t0 = self.t
        pack = self.pack
        pack.step(0.0, 1e-3, self.ambient(self.t))
        self.t += 1e-3
        emit = self.record_all or phase == COOL
        peak = pack.surface_c
        # first sample within the first couple of seconds
        next_s = t0 + float(self._rng.uniform(0.5, 2.5))
        while next_s <= t0 + duration:
            dt = next_s - self.t
            if dt > 0:
                pack.step(0.0, dt, self.ambient(self.t))
                self.t = next_s
                peak = max(peak, pack.surface_c)
            # measured even when not recorded: one sensor stream per sample
            s = self._measure(cycle, phase, t0)
            if emit and s is not None:
                yield s
            next_s += self._period(period)
        end = t0 + duration
        if end > self.t:
            pack.step(0.0, end - self.t, self.ambient(self.t))
            self.t = end
        self.last_rest_peak_c = max(peak, pack.surface_c)

    def _substep_s(self, charging: bool, cutoff: float) -> float:
        """Largest integration step now.

        Finer steps close to the end-of-discharge voltage (the cut-off is a comparator) and in
        the last part of the charge, where the terminations act; a numerical choice only
        (every step is exact for its constant current)."""
        c, pack = self.config, self.pack
        if charging:
            return c.max_substep_s if pack.max_soc < 0.75 else c.fine_substep_s
        near = pack.voltage_v < cutoff + 0.3 or pack.min_soc < 0.05
        return c.fine_substep_s / 3.0 if near else c.max_substep_s

    def _charge_stop(self, temps: deque[tuple[float, float]], elapsed: float,
                     peak_v: float) -> tuple[str | None, float]:
        """The charge termination that acts now, if any, and the running voltage peak.

        Over-temperature at any time; after the hold-off, -dV from the peak voltage and a
        dT/dt over the window (``temps``, updated here with the current surface temperature).
        """
        c, n = self.config, self.design.n_cells
        v, ts = self.pack.voltage_v, self.pack.surface_c
        temps.append((self.t, ts))
        while temps[0][0] < self.t - c.dtdt_window_s:
            temps.popleft()
        if ts >= c.max_charge_temp_c:
            return "temperature", peak_v
        if elapsed < c.termination_holdoff_s:
            return None, peak_v
        peak_v = max(peak_v, v)
        if v <= peak_v - c.neg_delta_v_per_cell * n:
            return "-dV", peak_v
        span = self.t - temps[0][0]
        if span >= 0.5 * c.dtdt_window_s and (ts - temps[0][1]) / span * 60.0 >= c.dtdt_c_per_min:
            return "dT/dt", peak_v
        return None, peak_v

    def _driven(self, cycle: int, phase: int, current: float,
                period: float) -> Iterator[Sample | str]:
        """Charge (current > 0) or discharge at constant current until a termination.

        Yields samples, and finally the termination reason (a ``str``).
        """
        c, pack = self.config, self.pack
        n = self.design.n_cells
        t0 = self.t
        emit = self.record_all
        next_s = t0 + float(self._rng.uniform(0.5, 2.5))
        charging = current > 0
        timer = c.charge_timer_factor * 3600.0 * self.design.capacity_ah / abs(current)
        if not charging:
            timer *= 1.5
        peak_v = -1.0
        temps: deque[tuple[float, float]] = deque()
        cutoff = c.cutoff_v_per_cell * n
        reason = "timer"
        last_sample = -math.inf
        while True:
            if self.t - t0 >= timer:
                break
            dt = min(self._substep_s(charging, cutoff), next_s - self.t, t0 + timer - self.t)
            if dt > 1e-9:
                pack.step(current, dt, self.ambient(self.t))
                self.t += dt
                stop: str | None = None
                if charging:
                    stop, peak_v = self._charge_stop(temps, self.t - t0, peak_v)
                elif pack.voltage_v <= cutoff:
                    stop = "cutoff"
                if stop is not None:
                    reason = stop
                    break
            if self.t >= next_s - 1e-9:
                # measured even when not recorded: one sensor stream per sample
                s = self._measure(cycle, phase, t0)
                last_sample = self.t
                if emit and s is not None:
                    yield s
                next_s += self._period(period)
        # one last sample at the termination instant (the charger logs its stop)
        if self.t > last_sample + 1e-6:
            s = self._measure(cycle, phase, t0)
            if emit and s is not None:
                yield s
        pack.current_a = 0.0
        yield reason

    # ----------------------------------------------------------------- cycling
    def samples(self) -> Iterator[Sample]:
        """Run the stand: yield every sample until the pack dies (or the cycle limit)."""
        c = self.config
        nominal = self.design.capacity_ah
        for cycle in range(1, self._cycle_limit + 1):
            # --- charge
            t_start = self.t
            reason = "timer"
            for item in self._driven(cycle, CHARGE, c.charge_current_a, c.period_charge_s):
                if isinstance(item, str):
                    reason = item
                else:
                    yield item
            charge_s = self.t - t_start
            end_temp = self.pack.surface_c
            # --- cooling rest
            dur = c.cool_duration_s + c.cool_duration_jitter_s * (2 * self._rng.random() - 1)
            yield from self._open_circuit(cycle, COOL, float(dur), c.period_cool_s)
            peak = self.last_rest_peak_c
            # --- discharge
            t_start = self.t
            for item in self._driven(cycle, DISCHARGE, -c.discharge_current_a,
                                     c.period_discharge_s):
                if not isinstance(item, str):
                    yield item
            delivered = c.discharge_current_a * (self.t - t_start) / 3600.0
            ageing = self.pack.end_cycle()
            self.history.append(CycleRecord(cycle, charge_s, reason, end_temp, peak,
                                            delivered, ageing))
            self._walk = 0.9 * self._walk + c.ambient_walk_c * float(self._rng.standard_normal())
            if delivered < c.death_fraction * nominal:
                self.death_cycle = cycle
                yield Sample(self.pack_id, cycle, DEAD, 0.0, self.t, self.pack.voltage_v,
                             self.pack.surface_c, 0.0)
                return
            # --- rest before the next charge
            yield from self._open_circuit(cycle, REST, c.rest_duration_s, c.period_rest_s)
