"""Posterior averaging over independent DPGP chains (ground.motion.chains)."""

from __future__ import annotations

import numpy as np
import pytest

from firmware_sim.world.scenarios import get_scenario
from ground.motion.chains import DPGPChains
from ground.motion.dpgp import DPGP
from ground.motion.dpgp.presets import preset_params

ONE_SWEEP = preset_params("default", {"sampler.n_sweeps": 1})


@pytest.fixture(scope="module")
def blocks():
    trajs, _ = get_scenario("blocks").generate(24, seed=3)
    return trajs[:20], trajs[20:]


def test_chains_are_seeded_dpgps_and_predict_their_mixture(blocks) -> None:
    train, test = blocks
    ens = DPGPChains(3, random_state=5, dpgp_params=ONE_SWEEP).fit(train)
    assert len(ens.chains_) == 3 and len(ens.n_patterns_) == 3
    hist = test[0].until(test[0].t[6])
    hz = np.array([10.0, 40.0, 80.0])
    singles = []
    for c, m in enumerate(ens.chains_):
        alone = DPGP(random_state=5 + c, **ONE_SWEEP).fit(train)   # chain c = seed 5 + c
        np.testing.assert_array_equal(m.assignments_, alone.assignments_)
        singles.append(alone.predict(hist, hz))
    p = ens.predict(hist, hz)
    means = np.stack([s.mean for s in singles])
    assert np.ptp(means, axis=0).max() > 1e-3  # the chains differ: the average is not one
    # μ = mean of the chains' means; Σ = E[Σ_c] + spread of the means (≥ the average Σ_c)
    np.testing.assert_allclose(p.mean, means.mean(axis=0), rtol=1e-10, atol=1e-9)
    dev = means - p.mean
    want = np.mean([s.cov for s in singles], axis=0) + np.einsum("chi,chj->hij", dev,
                                                                 dev) / 3
    np.testing.assert_allclose(p.cov, want, rtol=1e-9, atol=1e-9)
    assert np.all(np.linalg.eigvalsh(p.cov - np.mean([s.cov for s in singles], 0)) > -1e-9)


def test_parallel_fit_equals_serial_and_one_chain_is_a_dpgp(blocks) -> None:
    train, test = blocks
    hist = test[1].until(test[1].t[5])
    hz = np.array([20.0, 60.0])
    serial = DPGPChains(2, random_state=0, dpgp_params=ONE_SWEEP).fit(train)
    para = DPGPChains(2, random_state=0, dpgp_params=ONE_SWEEP, n_jobs=2).fit(train)
    a, b = serial.predict(hist, hz), para.predict(hist, hz)
    np.testing.assert_allclose(a.mean, b.mean)
    np.testing.assert_allclose(a.cov, b.cov)
    one = DPGPChains(1, random_state=0, dpgp_params=ONE_SWEEP).fit(train)
    ref = DPGP(random_state=0, **ONE_SWEEP).fit(train).predict(hist, hz)
    np.testing.assert_allclose(one.predict(hist, hz).mean, ref.mean)


def test_chain_configuration_is_validated() -> None:
    with pytest.raises(ValueError, match="n_chains"):
        DPGPChains(0)
    with pytest.raises(ValueError, match="random_state"):
        DPGPChains(2, dpgp_params={"random_state": 1})
    with pytest.raises(ValueError, match="dt must be"):
        DPGPChains(2, dpgp_params={"dt": -1.0})
    with pytest.raises(RuntimeError, match="not fitted"):
        DPGPChains(2).predict(None, np.array([1.0]))


def test_chains_from_saved_models_equal_fitted_chains(blocks, tmp_path) -> None:
    """Chains fitted separately and saved (``ground train --seed S``) average exactly as
    the chains :meth:`DPGPChains.fit` runs; models of other tracks are refused."""
    from ground.motion.model_io import load_model, save_model

    train, test = blocks
    hist = test[2].until(test[2].t[6])
    hz = np.array([15.0, 45.0])
    fitted = DPGPChains(2, random_state=4, dpgp_params=ONE_SWEEP).fit(train)
    paths = [save_model(DPGP(random_state=4 + c, **ONE_SWEEP).fit(train), tmp_path / f"{c}.npz")
             for c in range(2)]
    loaded = DPGPChains.from_models([load_model(p) for p in reversed(paths)])
    assert loaded.n_chains == 2 and loaded.n_patterns_ == fitted.n_patterns_[::-1]
    a, b = fitted.predict(hist, hz), loaded.predict(hist, hz)
    np.testing.assert_allclose(b.mean, a.mean, rtol=1e-10, atol=1e-9)
    np.testing.assert_allclose(b.cov, a.cov, rtol=1e-9, atol=1e-9)
    other = DPGP(random_state=0, **ONE_SWEEP).fit(train[:15])
    with pytest.raises(ValueError, match="other tracks"):
        DPGPChains.from_models([fitted.chains_[0], other])
    with pytest.raises(ValueError, match="not a fitted DPGP"):
        DPGPChains.from_models([fitted.chains_[0], DPGP()])
