"""Split-conformal covariance calibration (ground.motion.calibration) and its use in
`ground predict-eval --calibration`."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from firmware_sim.world.scenarios import get_scenario
from ground.cli import main
from ground.motion.calibration import (
    CovarianceCalibration,
    chi2_2_ppf,
    conformal_quantile,
)
from ground.motion.evaluate import MethodResult, calibrated_summary
from kestrel.tracks.track_csv import write_tracks


def test_chi2_quantile_matches_scipy() -> None:
    from scipy.stats import chi2

    for p in (0.5, 0.9, 0.95, 0.99):
        assert chi2_2_ppf(p) == pytest.approx(chi2.ppf(p, 2), rel=1e-12)


def test_conformal_quantile_order_statistic_and_too_few_scores() -> None:
    s = np.arange(1.0, 20.0)[::-1]                 # 19 scores 19 … 1
    assert conformal_quantile(s, 0.95) == 19.0     # ⌈20 · 0.95⌉ = 19th smallest
    assert conformal_quantile(np.arange(1.0, 41.0), 0.9) == 37.0   # ⌈41 · 0.9⌉ = 37
    with pytest.raises(ValueError, match="too few for level 0.95 .need at least 19"):
        conformal_quantile(np.ones(18), 0.95)


def _scores(rng: np.random.Generator, n: int, true_var: float) -> np.ndarray:
    """Mahalanobis² under a unit predicted covariance of truths drawn with variance
    ``true_var`` per axis."""
    d = rng.normal(0.0, np.sqrt(true_var), (n, 2))
    return np.sum(d * d, axis=1)


def test_scale_recovers_an_overconfident_covariance() -> None:
    rng = np.random.default_rng(0)
    cal = CovarianceCalibration.fit({60.0: _scores(rng, 4000, 4.0),
                                     300.0: _scores(rng, 4000, 0.25)})
    np.testing.assert_allclose(cal.scale, [4.0, 0.25], rtol=0.1)
    # fresh cuts fall inside the scaled 95 % ellipse 95 % of the time
    fresh = _scores(rng, 20000, 4.0)
    inside = np.mean(fresh / cal.scale[0] <= chi2_2_ppf(0.95))
    assert inside == pytest.approx(0.95, abs=0.01)


def test_finite_sample_coverage_guarantee() -> None:
    """With n = 19 exchangeable calibration scores the next score is covered with
    probability exactly 19/20 (continuous scores): the split-conformal guarantee."""
    rng = np.random.default_rng(1)
    hits = 0
    trials = 4000
    for _ in range(trials):
        s = _scores(rng, 20, 3.0)
        q = conformal_quantile(s[:19], 0.95)
        hits += s[19] <= q
    assert hits / trials == pytest.approx(0.95, abs=0.012)


def test_scale_interpolates_in_log_between_horizons() -> None:
    cal = CovarianceCalibration(np.array([60.0, 300.0]), np.array([1.0, 4.0]),
                                np.array([30, 30]), 0.95)
    np.testing.assert_allclose(cal.scale_at(np.array([30.0, 60.0, 180.0, 300.0, 900.0])),
                               [1.0, 1.0, 2.0, 4.0, 4.0])
    cov = np.repeat(np.eye(2)[None], 2, 0)
    np.testing.assert_allclose(cal.apply(cov, np.array([60.0, 300.0]))[:, 0, 0], [1.0, 4.0])


def test_calibrated_summary_scores_the_scaled_covariances() -> None:
    rng = np.random.default_rng(2)
    cal, test = MethodResult(), MethodResult()
    cal.m2[60.0] = list(_scores(rng, 500, 9.0))
    d = rng.normal(0.0, 3.0, (400, 2))
    test.disp[60.0] = list(d)
    test.cov[60.0] = [np.eye(2)] * 400
    out = calibrated_summary(test, cal, 0.95)
    c = out["scale"]["60"]
    assert c == pytest.approx(9.0, rel=0.15)
    m2 = np.sum(d * d, axis=1) / (c + 1e-6)
    assert out["inside"]["60"] == pytest.approx(np.mean(m2 <= chi2_2_ppf(0.95)))
    nll = np.log(2 * np.pi) + np.log(c + 1e-6) + 0.5 * m2
    assert out["nll"]["60"] == pytest.approx(nll.mean(), rel=1e-9)
    assert out["n_calibration"]["60"] == 500 and out["level"] == 0.95


def test_predict_eval_cli_calibration(tmp_path: Path) -> None:
    spec = get_scenario("corridor")
    trajs, _ = spec.generate(30, seed=3)
    cal, _ = spec.generate(10, seed=4)   # ids "0"…"9" again: other tracks, so accepted
    assert {t.track_id for t in cal} <= {t.track_id for t in trajs[:20]}
    paths = {}
    for name, part in (("train", trajs[:20]), ("test", trajs[20:30]), ("cal", cal)):
        paths[name] = tmp_path / f"{name}.csv"
        write_tracks(paths[name], part)
    out = tmp_path / "r.json"
    rc = main(["predict-eval", "--train", str(paths["train"]), "--test", str(paths["test"]),
               "--calibration", str(paths["cal"]), "--horizons", "30,60", "--methods",
               "cv,pursuit", "--json", str(out), "--quiet", "--cuts", "3"])
    assert rc == 0
    doc = json.loads(out.read_text())
    assert doc["n_calibration_cuts"] >= 19 and doc["calibration_file"] == str(paths["cal"])
    cv = doc["methods"]["cv"]["calibrated"]
    assert set(cv["scale"]) == {"30", "60"} and all(v > 0 for v in cv["scale"].values())
    assert all(0.0 <= v <= 1.0 for v in cv["inside"].values())
    assert "calibrated" not in doc["methods"]["pursuit"]      # no covariance to calibrate
