"""The simulated test stand: sampling, determinism, glitches, and thesis-like lives (§4.1)."""

from __future__ import annotations

import numpy as np
import pytest

from firmware_sim.charger.dataset import CoolingRows, PackRecord, simulate_stand
from firmware_sim.charger.pack import PackDesign
from firmware_sim.charger.stand import (
    CHARGE,
    COOL,
    DEAD,
    DISCHARGE,
    REST,
    Sample,
    StandConfig,
    TestStand,
)

FAST = PackDesign(acceleration=25.0)


def _run(seed: int, **kw) -> list[Sample]:
    return list(TestStand(seed, **kw).samples())


def test_cycles_run_charge_cool_discharge_rest_with_irregular_sampling() -> None:
    samples = _run(2, max_cycles=4)
    assert samples[0].cycle == 1 and samples[-1].cycle == 4
    t = np.array([s.sim_time_s for s in samples])
    assert np.all(np.diff(t) > 0)
    for c in range(1, 5):
        phases = [s.phase for s in samples if s.cycle == c]
        order = [p for i, p in enumerate(phases) if i == 0 or p != phases[i - 1]]
        assert order == [CHARGE, COOL, DISCHARGE, REST]
    cool = [s for s in samples if s.phase == COOL]
    assert all(s.current_a == 0.0 for s in cool)
    assert all(s.current_a > 0 for s in samples if s.phase == CHARGE)
    assert all(s.current_a < 0 for s in samples if s.phase == DISCHARGE)
    for c in range(1, 5):
        tc = np.array([s.phase_time_s for s in cool if s.cycle == c])
        assert tc[0] < 5.0 and 1650.0 < tc[-1] < 1900.0  # ~30 min rest from its start
        dt = np.diff(tc)
        assert dt.min() > 15.0 and np.median(dt) == pytest.approx(30.0, abs=5.0)
        assert dt.std() > 2.0  # jittered, not a fixed period
    counts = {sum(1 for s in cool if s.cycle == c) for c in range(1, 5)}
    assert len(counts) > 1, "cycles should have different numbers of samples"


def test_same_seed_same_samples_and_different_seed_different_pack() -> None:
    a = _run(5, max_cycles=2)
    b = _run(5, max_cycles=2)
    c = _run(6, max_cycles=2)
    assert a == b
    assert a != c
    ss = np.random.SeedSequence(9)
    assert _run(ss, max_cycles=1) == _run(ss, max_cycles=1)  # a SeedSequence is reusable


def test_recording_everything_or_only_cooling_gives_the_same_pack_history() -> None:
    full = TestStand(12, design=FAST)
    cool_full = [s for s in full.samples() if s.phase == COOL]
    lean = TestStand(12, design=FAST, record_all=False)
    cool_lean = list(lean.samples())
    assert [s for s in cool_lean if s.phase != DEAD] == cool_full
    assert full.death_cycle == lean.death_cycle is not None


def test_glitches_spikes_and_drops_appear_at_their_rates() -> None:
    clean = StandConfig(spike_probability=0.0, drop_probability=0.0)
    noisy = StandConfig(spike_probability=0.05, drop_probability=0.1)
    n_clean = sum(1 for s in TestStand(4, config=clean, max_cycles=3).samples()
                  if s.phase == COOL)
    cool = [s for s in TestStand(4, config=noisy, max_cycles=3).samples() if s.phase == COOL]
    assert 0.8 * n_clean < len(cool) < 0.97 * n_clean
    v = np.array([s.voltage_v for s in cool])
    e = np.array([s.temp_c for s in cool])
    jumps = (np.abs(np.diff(v)) > 0.4).sum() + (np.abs(np.diff(e)) > 2.0).sum()
    assert jumps >= 2


def test_measurement_noise_is_gaussian_around_the_clean_signal() -> None:
    quiet = StandConfig(voltage_noise_v=0.0, temp_noise_c=0.0, spike_probability=0.0,
                        drop_probability=0.0)
    noisy = StandConfig(voltage_noise_v=0.01, temp_noise_c=0.2, spike_probability=0.0,
                        drop_probability=0.0)
    a = [s for s in TestStand(8, config=quiet, max_cycles=2).samples() if s.phase == COOL]
    b = [s for s in TestStand(8, config=noisy, max_cycles=2).samples() if s.phase == COOL]
    assert [s.sim_time_s for s in a] == [s.sim_time_s for s in b]  # noise has its own stream
    dv = np.array([y.voltage_v - x.voltage_v for x, y in zip(a, b, strict=True)])
    de = np.array([y.temp_c - x.temp_c for x, y in zip(a, b, strict=True)])
    assert dv.std() == pytest.approx(0.01, rel=0.25) and abs(dv.mean()) < 0.003
    assert de.std() == pytest.approx(0.2, rel=0.25) and abs(de.mean()) < 0.06


def test_dead_pack_ends_with_one_phase_4_sample() -> None:
    stand = TestStand(1, design=FAST)
    samples = list(stand.samples())
    assert samples[-1].phase == DEAD
    assert sum(s.phase == DEAD for s in samples) == 1
    assert samples[-1].cycle == stand.death_cycle == max(s.cycle for s in samples)
    assert any(s.phase == COOL and s.cycle == stand.death_cycle for s in samples)


# --------------------------------------------------------------------- default physics
@pytest.fixture(scope="module")
def stand13() -> tuple[CoolingRows, list[PackRecord]]:
    """The shipped configuration: 13 packs, seed 0, cycled to death (the thesis's stand)."""
    return simulate_stand(13, 0)


def _features(rows: CoolingRows, pack: int, cycles: range) -> np.ndarray:
    """Per cycle: rest-voltage relaxation amplitude, end voltage, peak and end temperature."""
    out = []
    for c in cycles:
        m = (rows.pack_id == pack) & (rows.cycle == c)
        t, v, e = rows.t_s[m], rows.voltage_v[m], rows.temp_c[m]
        v_early = np.median(v[(t > 50) & (t < 150)])
        v_end = np.median(v[-4:])
        e_peak = np.max(np.convolve(e, np.ones(3) / 3, "valid"))
        out.append((v_early - v_end, v_end, e_peak, np.median(e[-4:])))
    return np.array(out)


@pytest.mark.slow
def test_default_lives_are_bimodal_in_the_thesis_range(stand13) -> None:
    _, packs = stand13
    lives = np.array([p.cycles_to_death for p in packs])
    assert all(p.died for p in packs)
    assert (lives < 400).sum() >= 3 and (lives > 600).sum() >= 3
    assert 230 <= lives.min() <= 330 and 640 <= lives.max() <= 760
    # a gap between the modes: few packs in between (the thesis had 2 of 13)
    assert ((lives >= 400) & (lives <= 600)).sum() <= 3


@pytest.mark.slow
def test_short_and_long_packs_look_alike_early_and_change_near_death(stand13) -> None:
    rows, packs = stand13
    by_life = sorted(packs, key=lambda p: p.cycles_to_death)
    short, long_ = by_life[0], by_life[-1]
    early_s = _features(rows, short.pack_id, range(10, 50))
    early_l = _features(rows, long_.pack_id, range(10, 50))
    spread = np.sqrt(0.5 * (early_s.var(0) + early_l.var(0)))
    gap = np.abs(early_s.mean(0) - early_l.mean(0))
    assert np.all(gap < 2.5 * spread), (gap, spread)  # indistinguishable within the noise
    for p, early in ((short, early_s), (long_, early_l)):
        late = _features(rows, p.pack_id, range(p.cycles_to_death - 29, p.cycles_to_death + 1))
        z = np.abs(late.mean(0) - early.mean(0)) / early.std(0)
        assert z.max() > 5.0, z  # ageing visibly changes the cooling curves near death
