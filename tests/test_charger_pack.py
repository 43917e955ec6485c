"""Physics sanity of the simulated NiMH pack and the stand's cycles (thesis §4.1.1–4.1.2)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import curve_fit

from firmware_sim.charger.pack import NiMHPack, PackDesign, PackParams
from firmware_sim.charger.stand import CHARGE, COOL, StandConfig, TestStand

QUIET_SENSORS = StandConfig(voltage_noise_v=0.0, temp_noise_c=0.0, spike_probability=0.0,
                            drop_probability=0.0)


def _cooling(stand: TestStand, cycle: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rows = [(s.phase_time_s, s.voltage_v, s.temp_c) for s in stand.samples()
            if s.cycle == cycle and s.phase == COOL]
    a = np.array(rows)
    return a[:, 0], a[:, 1], a[:, 2]


@pytest.fixture(scope="module")
def clean_cycle() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cooling rest of cycle 2 of a fresh pack, measured without sensor noise."""
    return _cooling(TestStand(7, config=QUIET_SENSORS, max_cycles=2), 2)


def test_rest_voltage_relaxes_exponentially_to_an_asymptote(clean_cycle) -> None:
    t, v, _ = clean_cycle
    assert np.all(np.diff(v) < 0), "rest voltage must fall monotonically"
    keep = t > 120.0  # after the fast charge-transfer pair has relaxed

    # eq. 4.2: v = b0 + b1 exp(b3 t) (b2 folds into b1)
    def model(tt, b0, b1, b3):
        return b0 + b1 * np.exp(b3 * tt)

    (b0, b1, b3), _ = curve_fit(model, t[keep], v[keep], p0=(v[-1], v[keep][0] - v[-1], -1e-3))
    rms = float(np.sqrt(np.mean((model(t[keep], b0, b1, b3) - v[keep]) ** 2)))
    lin = np.polyval(np.polyfit(t[keep], v[keep], 1), t[keep]) - v[keep]
    assert b1 > 0 and b3 < 0
    assert b0 < v[-1]  # still relaxing towards the asymptote at the end of the rest
    assert 1 / 3000 < -b3 < 1 / 200  # a diffusion time constant of minutes
    assert rms < 0.01 and rms < 0.1 * float(np.sqrt(np.mean(lin**2)))


def test_surface_temperature_overshoots_after_charge_then_decays(clean_cycle) -> None:
    t, _, e = clean_cycle
    k = int(np.argmax(e))
    assert 30.0 < t[k] < 900.0, "peak must come minutes after the charge ends"
    assert e[k] > e[0] + 1.0
    assert e[-1] < e[k] - 3.0
    # eq. 4.3: a cubic describes the rest (a few percent of its range), far better than a line
    def rms(deg: int) -> float:
        return float(np.sqrt(np.mean((np.polyval(np.polyfit(t, e, deg), t) - e) ** 2)))

    assert rms(3) < 0.08 * float(np.ptp(e))
    assert rms(3) < 0.5 * rms(1)


@pytest.fixture(scope="module")
def aged_stand() -> TestStand:
    """Pack seed 3 (it has the weak-cell defect) aged 25x faster, cycled to death."""
    stand = TestStand(3, design=PackDesign(acceleration=25.0), record_all=False)
    for _ in stand.samples():
        pass
    return stand


def test_capacity_fades_monotonically_and_the_pack_dies(aged_stand: TestStand) -> None:
    design, stand = aged_stand.design, aged_stand
    caps = np.array([r.ageing.capacity_ah for r in stand.history])
    res = np.array([r.ageing.resistance_ohm for r in stand.history])
    assert stand.death_cycle is not None and stand.death_cycle == len(stand.history)
    assert np.all(np.diff(caps) <= 1e-12)
    assert np.all(np.diff(res) >= -1e-12)
    assert stand.history[-1].discharge_ah < StandConfig().death_fraction * design.capacity_ah
    assert stand.history[0].discharge_ah > 0.85 * design.capacity_ah


def test_the_defective_weak_cell_is_driven_into_reversal_and_overcharge(aged_stand) -> None:
    """The latent defect: the weakest cell alone is reversed at the end of discharges and
    overcharged ever more as it dries out; the bulk never reverses."""
    hist = aged_stand.history
    assert aged_stand.params.defect
    rev = np.array([r.ageing.reversal_ah for r in hist])
    over = np.array([r.ageing.overcharge_ah for r in hist])
    assert np.all(rev[:, 0] == 0.0) and rev[0, 1] == 0.0 and rev[-1, 1] > 0.3
    assert over[-1, 1] > 3 * over[0, 1] and over[-1, 1] > 3 * over[-1, 0]
    assert all(20.0 < r.ageing.mean_temp_c < 60.0 for r in hist)


def test_rest_temperature_peaks_above_the_end_of_charge_every_cycle(aged_stand) -> None:
    """§4.1.2: "the battery initially continues to get warmer after the charging phase"."""
    assert all(r.peak_cool_temp_c > r.charge_end_temp_c + 1.0 for r in aged_stand.history)


def test_open_circuit_steps_are_exact_whatever_their_length() -> None:
    design = PackDesign()
    params = PackParams.draw(design, np.random.default_rng(0))
    # No heat source at rest once the RC pairs are relaxed: the two-node thermal update is the
    # exact matrix exponential, so one 20-minute step equals 120 ten-second steps.
    a = NiMHPack(design, params, ambient_c=20.0)
    b = NiMHPack(design, params, ambient_c=20.0)
    for p in (a, b):
        p.core_c, p.surface_c = 40.0, 33.0
    a.step(0.0, 1200.0, 20.0)
    for _ in range(120):
        b.step(0.0, 10.0, 20.0)
    assert a.surface_c == pytest.approx(b.surface_c, abs=1e-9)
    assert a.core_c == pytest.approx(b.core_c, abs=1e-9)
    assert a.surface_c < 33.0 and a.core_c < 40.0 and a.core_c > a.surface_c > 20.0


def test_charge_ends_on_a_real_termination_and_heats_the_pack() -> None:
    stand = TestStand(11, config=QUIET_SENSORS, max_cycles=3)
    charge = [s for s in stand.samples() if s.phase == CHARGE and s.cycle == 3]
    assert stand.history[2].termination in {"-dV", "dT/dt", "temperature"}
    assert charge[-1].temp_c > charge[0].temp_c + 3.0
    assert 30 * 60 < stand.history[2].charge_s < 90 * 60  # ~1C charge of a 3 Ah pack


def test_design_validation_names_the_field() -> None:
    with pytest.raises(ValueError, match="capacity_ah"):
        PackDesign(capacity_ah=-1.0)
    with pytest.raises(ValueError, match="defect_probability"):
        PackDesign(defect_probability=1.5)
    with pytest.raises(ValueError, match="period_cool_s"):
        StandConfig(period_cool_s=math.nan)


def test_latent_defect_is_drawn_with_its_probability() -> None:
    design = PackDesign()
    draws = [PackParams.draw(design, np.random.default_rng(s)).defect for s in range(400)]
    assert 0.4 < np.mean(draws) < 0.6
    never = PackDesign(defect_probability=0.0)
    assert not any(PackParams.draw(never, np.random.default_rng(s)).defect for s in range(50))
