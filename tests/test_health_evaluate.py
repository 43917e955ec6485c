"""Baselines of §4.2, the leave-one-pack-out evaluation and the train/evaluate CLI."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from onboard.health.baselines import KMeansBaseline, KNNBaseline, LinearBaseline, NaiveBaseline
from onboard.health.curves import Normalisation, compute_stats, fit_least_squares
from onboard.health.data import CoolingCycle, remaining_lives
from onboard.health.evaluate import EvaluationSettings, evaluate, metrics
from onboard.health.synthetic import synthetic_stand


@pytest.fixture(scope="module")
def stand() -> tuple[list[CoolingCycle], dict[str, int], np.ndarray]:
    cycles, packs = synthetic_stand(4, 0, lives=((40, 50), (90, 100)), stages=(30, 12),
                                    mean_dt_s=60, duration_s=1200)
    return cycles, packs, remaining_lives(cycles, packs)


def test_least_squares_recovers_noise_free_curves() -> None:
    t = np.linspace(0, 1000, 60)
    cyc = [CoolingCycle("a", 0, t, 8 + 0.5 * np.exp(-t / 200), 30 + 0.01 * t - 1e-5 * t**2),
           CoolingCycle("a", 1, t, 7 + 0.2 * np.exp(-t / 400), 28 + 0.02 * t)]
    norm = Normalisation.from_cycles(cyc)
    # choose a grid containing the true normalised rate of cycle 0: b3 = -t_scale/200
    grid = np.array([-norm.t_scale / 200, -norm.t_scale / 400, -1.0])
    x = fit_least_squares(compute_stats(cyc, norm, grid), grid, ridge=1e-12)
    assert x[0, 2] == pytest.approx(grid[0]) and x[1, 2] == pytest.approx(grid[1])
    tn, vn, en = norm.apply(t, cyc[0].v, cyc[0].e)
    np.testing.assert_allclose(x[0, 0] + x[0, 1] * np.exp(x[0, 2] * tn), vn, atol=1e-6)
    np.testing.assert_allclose(np.polyval(x[0, 3:][::-1], tn), en, atol=1e-6)


def test_baselines(stand) -> None:
    cycles, packs, rem = stand
    naive = NaiveBaseline().fit(cycles, rem)
    assert naive.mean_life_ == pytest.approx(np.mean(list(packs.values())))
    np.testing.assert_allclose(naive.predict(cycles[:3]),
                               [max(naive.mean_life_ - c.cycle, 0) for c in cycles[:3]])
    knn = KNNBaseline(1).fit(cycles, rem)
    np.testing.assert_allclose(knn.predict(cycles), rem)  # k = 1 on training data
    sweep = knn.predict_sweep(cycles, [1, 5])
    assert set(sweep) == {1, 5} and sweep[5].shape == rem.shape
    km = KMeansBaseline(3, random_state=0).fit(cycles, rem)
    assert len(np.unique(km.predict(cycles))) <= 3
    lin = LinearBaseline().fit(cycles, rem)
    assert np.all(lin.predict(cycles) >= 0)


def test_metrics_by_hand() -> None:
    true = np.array([5, 40, 80, 200, 400])
    pred = np.array([10, 60, 30, 250, 100])
    m = metrics(true, pred, [50])
    assert m["mae"] == pytest.approx(np.mean([5, 20, 50, 50, 300]))
    assert m["mae_remaining_lt_100"] == pytest.approx(np.mean([5, 20, 50]))
    assert m["mae_remaining_lt_300"] == pytest.approx(np.mean([5, 20, 50, 50]))
    # positives (true<50): 5, 40 → predicted 10 (TP), 60 (FN); negatives: 80→30 (FP), others TN
    assert m["roc"] == [{"w": 50, "tpr": 0.5, "fpr": 1 / 3}]


def test_leave_one_pack_out(stand) -> None:
    cycles, packs, rem = stand
    settings = EvaluationSettings(seed=0, dp_params={"n_sweeps": 2}, ks=(1, 5, 20),
                                  kmeans_ks=(2, 5), thresholds=(10, 50))
    summary, folds = evaluate(cycles, rem, settings)
    assert summary["n_packs"] == 4 and summary["n_cycles"] == len(cycles)
    for name in ("dp", "dp_per_cycle", "naive", "linear", "knn", "kmeans"):
        m = summary["methods"][name]
        assert {"mae", "mae_remaining_lt_100", "mae_remaining_lt_300", "roc"} <= set(m)
        assert [r["w"] for r in m["roc"]] == [10, 50]
    assert summary["methods"]["knn"]["k"] in (1, 5, 20)
    assert summary["methods"]["kmeans"]["k"] in (2, 5)
    # every pack's cycles were predicted once, in cycle order
    assert sorted(f["pack"] for f in folds) == sorted(packs)
    # the synthetic behaviours mark the last 12 / 30 cycles: the DP must exploit that
    dp = summary["methods"]["dp"]["mae_remaining_lt_100"]
    assert dp < summary["methods"]["naive"]["mae_remaining_lt_100"]
    # the results record every setting the thesis leaves open, priors with their meaning
    settings = json.loads(json.dumps(summary["settings"]))
    assert settings["seed"] == 0 and settings["kmeans_restarts"] == 10
    assert settings["dp"]["n_sweeps"] == 2 and settings["dp"]["sigma_l"] == 25.0
    assert settings["dp"]["alpha_prior"] == {"shape": 1.0, "rate": 1.0}
    assert settings["dp"]["prior"]["gamma_v"] == {"shape": 1.0, "scale": 1e6}
    assert settings["tracker"]["threshold_w"] == 50.0 and settings["tracker"]["mixing"] == 1e-3


def _write_stand(d: Path, cycles: list[CoolingCycle], packs: dict[str, int]) -> tuple[Path, Path]:
    cp, pp = d / "cooling_cycles.csv", d / "packs.csv"
    with open(cp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["pack_id", "cycle", "t_s", "voltage_v", "temp_c", "extra"])
        for c in cycles:
            for t, v, e in zip(c.t, c.v, c.e, strict=True):
                w.writerow([c.pack_id, c.cycle, f"{t:.2f}", f"{v:.5f}", f"{e:.3f}", "x"])
    with open(pp, "w", newline="") as fh:
        fh.write("pack_id,cycles_to_death\n" + "".join(f"{k},{v}\n" for k, v in packs.items()))
    return cp, pp


def test_cli_train_and_evaluate(stand, tmp_path: Path) -> None:
    from onboard.cli import main
    from onboard.health.dpmixture import CoolingBehaviourModel

    cycles, packs, _ = stand
    three = {k: packs[k] for k in sorted(packs)[:3]}
    cp, pp = _write_stand(tmp_path, [c for c in cycles if c.pack_id in three], three)
    model = tmp_path / "model.json"
    assert main(["train", "--cycles", str(cp), "--packs", str(pp), "--out", str(model),
                 "--seed", "1", "--sweeps", "2", "--quiet"]) == 0
    m = CoolingBehaviourModel.load(model)
    assert m.n_behaviours_ >= 1 and m.n_train_ == sum(v + 1 for v in three.values())
    out = tmp_path / "eval.json"
    plots = tmp_path / "plots"
    assert main(["evaluate", "--cycles", str(cp), "--packs", str(pp), "--json", str(out),
                 "--sweeps", "2", "--ks", "1,5", "--plots", str(plots), "--quiet"]) == 0
    res = json.loads(out.read_text())
    assert set(res["methods"]) >= {"dp", "naive", "linear", "knn", "kmeans"}
    assert res["n_packs"] == 3
    assert sorted(p.name for p in plots.iterdir()) == ["fig4_5_mae.png", "fig4_6_replacement.png",
                                                       "fig4_7_roc.png"]
    assert main(["train", "--cycles", str(cp), "--packs", str(pp), "--out", str(model),
                 "--sweeps", "0"]) == 2
