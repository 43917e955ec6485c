"""`ground predict-eval / clusters / train / tracks-from-ais`: schema, metrics, bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from firmware_sim.world.scenarios import get_scenario
from ground.cli import main
from ground.motion.base import Prediction
from ground.motion.clusters import co_clustering_errors, run_clusters
from ground.motion.evaluate import EvalConfig, make_cuts, run_predict_eval
from kestrel.tracks.track_csv import read_tracks, write_labels, write_tracks
from kestrel.tracks.trajectory import Trajectory


@pytest.fixture(scope="module")
def blocks_files(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, Path]:
    d = tmp_path_factory.mktemp("blocks")
    trajs, labels = get_scenario("blocks").generate(14, seed=2)
    write_tracks(d / "train.csv", trajs[:10])
    write_tracks(d / "test.csv.gz", trajs[10:])
    write_labels(d / "labels.csv", {t.track_id: lab for t, lab in zip(trajs, labels,
                                                                       strict=True)})
    return d / "train.csv", d / "test.csv.gz", d / "labels.csv"


def test_cuts_respect_horizons() -> None:
    tr = Trajectory("a", np.arange(0, 101, 10.0), np.zeros((11, 2)))
    cuts = make_cuts([tr], np.array([20.0, 60.0]), n_cuts=3, ade_step_s=15.0)
    assert [c.t_cut for c in cuts] == [20.0, 50.0, 70.0]
    assert [list(c.horizons) for c in cuts] == [[20.0, 60.0], [20.0], [20.0]]
    np.testing.assert_array_equal(cuts[0].taus, [15.0, 20.0, 30.0, 45.0, 60.0])


class _Oracle:
    """Knows the test track exactly: ADE = FDE = 0; unit covariance."""

    def __init__(self, truth: Trajectory) -> None:
        self.truth = truth

    def fit(self, trajectories):
        return self

    def add_trajectory(self, trajectory):
        return self

    def predict(self, history, horizons_s):
        h = np.asarray(horizons_s)
        return Prediction(self.truth.position_at(history.t[-1] + h),
                          np.repeat(np.eye(2)[None], len(h), 0))


def test_metrics_definitions() -> None:
    tr = Trajectory("a", np.arange(0, 201, 10.0), np.column_stack([np.arange(21) * 30.0,
                                                                   np.zeros(21)]))
    doc = run_predict_eval([tr], [tr], [30, 60],
                           EvalConfig(methods=("pursuit", "cv", "oracle"), n_cuts=2,
                                      ade_step_s=30.0),
                           models={"oracle": _Oracle(tr)})
    m = doc["methods"]
    # pursuit at constant 3 m/s: FDE = 3 h; ADE(60) = mean(90, 180)
    assert m["pursuit"]["fde"] == {"30": 90.0, "60": 180.0}
    assert m["pursuit"]["ade"]["60"] == pytest.approx(135.0)
    assert m["cv"]["fde"]["60"] == pytest.approx(0.0, abs=1e-9)
    assert "nll" not in m["pursuit"]
    assert m["oracle"]["inside95"] == {"30": 1.0, "60": 1.0}
    assert m["oracle"]["nll"]["30"] == pytest.approx(np.log(2 * np.pi), rel=1e-5)
    assert doc["n_cuts"] == 2 and doc["n_tracks"] == 1


@pytest.mark.slow
def test_predict_eval_cli_schema_and_plots(blocks_files, tmp_path: Path) -> None:
    train, test, _ = blocks_files
    out, plots = tmp_path / "r.json", tmp_path / "plots"
    rc = main(["predict-eval", "--train", str(train), "--test", str(test), "--horizons",
               "30,60,120", "--methods", "dpgp,markov,markov:coarse,knn,knnv,gp,pursuit,cv",
               "--seed", "1", "--json", str(out), "--plots", str(plots), "--cuts", "2",
               "--sweeps", "1", "--quiet"])
    assert rc == 0
    doc = json.loads(out.read_text())
    assert doc["n_tracks"] == 4 and doc["n_cuts"] >= 4
    for name in ("dpgp", "markov", "markov:coarse", "knn", "knnv", "gp", "pursuit", "cv"):
        m = doc["methods"][name]
        assert set(m["ade"]) == {"30", "60", "120"} == set(m["fde"])
        assert all(np.isfinite(v) and v >= 0 for v in m["ade"].values())
        assert m["fit_s"] >= 0 and m["predict_ms"] > 0
    for name in ("dpgp", "markov", "gp"):
        assert set(doc["methods"][name]["nll"]) == {"30", "60", "120"}
        assert all(0 <= v <= 1 for v in doc["methods"][name]["inside95"].values())
    # the config is recorded: the preset and its overrides
    assert doc["methods"]["dpgp"]["options"] == {"sampler.n_sweeps": 1}
    assert doc["methods"]["dpgp"]["preset"] == "default"
    # learning from the other tracks beats standing still on this data
    assert doc["methods"]["dpgp"]["ade"]["120"] < doc["methods"]["pursuit"]["ade"]["120"]
    assert (plots / "ade_vs_horizon.png").stat().st_size > 1000
    assert (plots / "fde_vs_horizon.png").exists()


def test_train_then_eval_with_model(blocks_files, tmp_path: Path) -> None:
    train, test, _ = blocks_files
    model = tmp_path / "m.npz"
    assert main(["train", "--tracks", str(train), "--out", str(model), "--seed", "0",
                 "--sweeps", "1", "--quiet"]) == 0
    out = tmp_path / "r.json"
    assert main(["predict-eval", "--train", str(train), "--test", str(test), "--horizons",
                 "60", "--methods", "dpgp", "--dpgp-model", str(model), "--json", str(out),
                 "--quiet"]) == 0
    assert json.loads(out.read_text())["methods"]["dpgp"]["fit_s"] == 0.0


def test_calibrate_stores_a_scale_from_tracks_the_model_did_not_see(tmp_path: Path) -> None:
    trajs, _ = get_scenario("blocks").generate(16, seed=3)
    train, held = tmp_path / "train.csv", tmp_path / "all.csv"
    write_tracks(train, trajs[:8])
    write_tracks(held, trajs)                  # the 8 training tracks are left out
    model, out = tmp_path / "m.npz", tmp_path / "c.npz"
    assert main(["train", "--tracks", str(train), "--out", str(model), "--sweeps", "1",
                 "--quiet"]) == 0
    from ground.motion.model_io import load_model

    assert load_model(model).calibration_ is None     # too few tracks to hold any out
    assert main(["calibrate", "--model", str(model), "--tracks", str(held), "--out",
                 str(out), "--quiet"]) == 0
    m = load_model(out)
    cal = m.calibration_
    assert cal is not None and m.state_.calibration["n_tracks"] == 8
    assert np.all(cal.scale > 0) and np.all(cal.n >= 19)
    h = np.array([60.0, 120.0])
    raw = load_model(model).predict(trajs[9].until(trajs[9].t[5]), h)
    got = m.predict(trajs[9].until(trajs[9].t[5]), h)
    np.testing.assert_allclose(got.mean, raw.mean)
    np.testing.assert_allclose(got.cov, raw.cov * cal.scale_at(h)[:, None, None])
    assert main(["calibrate", "--model", str(model), "--tracks", str(train), "--out",
                 str(out), "--quiet"]) == 2        # every track was a training track


def test_eval_averages_several_model_files(blocks_files, tmp_path: Path) -> None:
    """``--dpgp-model`` repeated: the saved chains are averaged (DPGPChains.from_models),
    and the JSON names them; models trained on other tracks give a one-line error."""
    from ground.motion.chains import DPGPChains
    from ground.motion.model_io import load_model

    train, test, _ = blocks_files
    models = [tmp_path / f"m{s}.npz" for s in (0, 1)]
    for s, m in enumerate(models):
        assert main(["train", "--tracks", str(train), "--out", str(m), "--seed", str(s),
                     "--sweeps", "1", "--quiet"]) == 0
    out = tmp_path / "r.json"
    argv = ["predict-eval", "--train", str(train), "--test", str(test), "--horizons", "60",
            "--methods", "dpgp", "--json", str(out), "--quiet"]
    assert main(argv + ["--dpgp-model", str(models[0]), "--dpgp-model", str(models[1])]) == 0
    doc = json.loads(out.read_text())["methods"]["dpgp"]
    assert doc["chains"] == 2 and doc["models"] == [str(m) for m in models]
    ens = DPGPChains.from_models([load_model(m) for m in models])
    want = run_predict_eval(read_tracks(train), read_tracks(test), np.array([60.0]),
                            EvalConfig(methods=("dpgp",), seed=0, quiet=True),
                            models={"dpgp": ens})
    assert doc["ade"] == pytest.approx(want["methods"]["dpgp"]["ade"], rel=1e-12)
    assert doc["inside95"] == pytest.approx(want["methods"]["dpgp"]["inside95"], rel=1e-12)
    assert main(argv + ["--dpgp-model", str(models[0])]) == 0
    assert json.loads(out.read_text())["methods"]["dpgp"]["ade"] != doc["ade"]
    # --max-tracks draws the subset predict-eval's --max-train draws with the same seed
    sub = tmp_path / "sub.npz"
    assert main(["train", "--tracks", str(train), "--out", str(sub), "--max-tracks", "6",
                 "--subset-seed", "3", "--sweeps", "1", "--quiet"]) == 0
    from ground.motion.cli import _subset

    want_ids = [t.track_id for t in _subset(read_tracks(train), 6, 3, "train")]
    assert sorted(load_model(sub).track_ids_) == sorted(str(i) for i in want_ids)
    assert len(want_ids) == 6


def test_dpgp_options_reach_the_model(blocks_files, tmp_path: Path) -> None:
    from ground.motion.dpgp_options import parse_dpgp_options
    from ground.motion.model_io import load_model

    assert parse_dpgp_options(["shared_noise=no,track_effect=0", "sampler.n_split_merge=3",
                               "dt=none", "prediction.n_nearest=4"]) == {
        "kernel.shared_noise": False, "kernel.track_effect": 0.0, "sampler.n_split_merge": 3,
        "dt": None, "prediction.n_nearest": 4}
    train, _, _ = blocks_files
    model = tmp_path / "m.npz"
    assert main(["train", "--tracks", str(train), "--out", str(model), "--sweeps", "1",
                 "--dpgp", "kernel.track_effect=0,n_split_merge=2", "--dpgp",
                 "approximations.n_max=7", "--quiet"]) == 0
    m = load_model(model)
    assert m.kernel.track_effect == 0.0 and m.sampler.n_split_merge == 2
    assert m.approximations.n_max == 7 and m.sampler.n_sweeps == 1


def test_chains_are_averaged_and_recorded(blocks_files, tmp_path: Path) -> None:
    train, test, _ = blocks_files
    out = tmp_path / "c.json"
    assert main(["predict-eval", "--train", str(train), "--test", str(test), "--horizons",
                 "30,60", "--methods", "dpgp", "--sweeps", "1", "--chains", "2", "--jobs", "2",
                 "--json", str(out), "--quiet"]) == 0
    doc = json.loads(out.read_text())
    assert doc["methods"]["dpgp"]["chains"] == 2
    assert doc["methods"]["dpgp"]["options"] == {"sampler.n_sweeps": 1}


def test_co_clustering_rates() -> None:
    r = co_clustering_errors([0, 0, 1, 1], ["a", "a", "a", "b"])
    # same-true pairs: (0,1) together, (0,2) split, (1,2) split → 2/3
    # different-true pairs: (0,3), (1,3) apart, (2,3) merged → 1/3
    assert r["same_pattern_split"] == pytest.approx(2 / 3)
    assert r["different_patterns_merged"] == pytest.approx(1 / 3)
    assert co_clustering_errors([5, 5], ["x", "x"])["same_pattern_split"] == 0.0


@pytest.mark.slow
def test_clusters_online_counts(blocks_files, tmp_path: Path) -> None:
    train, _, labels = blocks_files
    out = tmp_path / "c.json"
    assert main(["clusters", "--tracks", str(train), "--labels", str(labels), "--seed", "0",
                 "--json", str(out), "--plots", str(tmp_path / "p"), "--quiet"]) == 0
    doc = json.loads(out.read_text())
    assert [c["n_trajectories"] for c in doc["counts"]] == list(range(1, 11))
    assert all(c["n_patterns"] >= 1 for c in doc["counts"])
    cc = doc["co_clustering"]
    assert 0 <= cc["same_pattern_split"] <= 1 and 0 <= cc["different_patterns_merged"] <= 1
    assert (tmp_path / "p" / "patterns_vs_trajectories.png").exists()


def test_run_clusters_with_factory_and_missing_label() -> None:
    class Fake:
        def __init__(self) -> None:
            self.a: list[int] = []

        def add_trajectory(self, tr):
            self.a.append(len(self.a) % 2)
            self.n_patterns_ = len(set(self.a))
            self.assignments_ = np.array(self.a)
            return self

    trs = [Trajectory(str(i), [0.0, 1.0], [[0, 0], [1, 1]]) for i in range(4)]
    doc = run_clusters(trs, {str(i): "ab"[i % 2] for i in range(4)},
                       model_factory=lambda s: Fake())
    assert [c["n_patterns"] for c in doc["counts"]] == [1, 2, 2, 2]
    assert doc["co_clustering"]["same_pattern_split"] == 0.0
    from kestrel.cli import InputError

    with pytest.raises(InputError, match="labels lack"):
        run_clusters(trs, {"0": "a"}, model_factory=lambda s: Fake())


@pytest.mark.parametrize("argv,needle", [
    (["predict-eval", "--train", "{bad}", "--test", "{bad}", "--json", "{o}",
      "--methods", "pursuit"], "bad.csv:2: t_s is not a number"),
    (["predict-eval", "--train", "{good}", "--test", "{good}", "--json", "{o}",
      "--methods", "pursuit,warp"], "unknown method 'warp'"),
    (["predict-eval", "--train", "{good}", "--test", "{good}", "--json", "{o}",
      "--horizons", "60,-5"], "--horizons must be positive"),
    (["predict-eval", "--train", "{good}", "--test", "{good}", "--json", "{o}",
      "--methods", "markov:tiny"], "unknown Markov resolution"),
    (["clusters", "--tracks", "{missing}", "--json", "{o}"], "No such file"),
    (["train", "--tracks", "{bad}", "--out", "{o}"], "bad.csv:2"),
    (["tracks-from-ais", "--traj", "{bad}", "--out", "{o}"], "bad.csv:1: expected a traj"),
    (["predict-eval", "--train", "{good}", "--test", "{good}", "--json", "{o}",
      "--dpgp-model", "{bad}"], "bad.csv"),
    (["train", "--tracks", "{good}", "--out", "{o}", "--dpgp", "warp=1"],
     "unknown DPGP option 'warp'"),
    (["train", "--tracks", "{good}", "--out", "{o}", "--dpgp", "n_max=two"],
     "--dpgp approximations.n_max: expected an integer"),
    (["clusters", "--tracks", "{good}", "--json", "{o}", "--dpgp", "shared_noise=maybe"],
     "expected a boolean"),
    (["clusters", "--tracks", "{good}", "--json", "{o}", "--dpgp", "track_effect=-1"],
     "kernel.track_effect must be"),
    (["clusters", "--tracks", "{good}", "--json", "{o}", "--dpgp", "normalise_speed=1"],
     "unknown DPGP option 'normalise_speed'"),
    (["train", "--tracks", "{good}", "--out", "{o}", "--dpgp", "n_max"], "expected KEY=VALUE"),
    (["train", "--tracks", "{good}", "--out", "{o}", "--max-tracks", "0"],
     "--max-tracks must be >= 1"),
    (["predict-eval", "--train", "{good}", "--test", "{good}", "--json", "{o}",
      "--chains", "0"], "--chains must be >= 1"),
    (["predict-eval", "--train", "{good}", "--test", "{good}", "--json", "{o}",
      "--chains", "2", "--jobs", "0"], "--jobs must be >= 1"),
    (["train", "--tracks", "{good}", "--out", "{o}", "--chains", "0"], "--chains must be >= 1"),
    (["predict-eval", "--train", "{good}", "--test", "{good}", "--json", "{o}",
      "--chains", "2", "--dpgp-model", "{bad}"], "cannot be used with --dpgp-model"),
    (["predict-eval", "--train", "{good}", "--test", "{good}", "--json", "{o}",
      "--dpgp-model", "{m_good}", "--dpgp-model", "{m_other}"], "trained on other tracks"),
    (["predict-eval", "--train", "{good}", "--test", "{good}", "--json", "{o}",
      "--methods", "cv", "--calibration", "{good}"],
     "--calibration: 3 track(s) are also in --train"),
    (["predict-eval", "--train", "{good}", "--test", "{good}", "--json", "{o}",
      "--methods", "cv", "--calibration", "{bad}"], "bad.csv:2"),
    (["predict-eval", "--train", "{good}", "--test", "{good}", "--json", "{o}",
      "--methods", "cv", "--calibration-level", "1.5"], "--calibration-level must be in"),
])
def test_bad_input_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str], argv, needle
                          ) -> None:
    bad = tmp_path / "bad.csv"
    bad.write_text("track_id,t_s,x_m,y_m\na,xx,1,2\n")
    good = tmp_path / "good.csv"
    write_tracks(good, get_scenario("corridor").generate(3, seed=0)[0])
    subs = {"{bad}": str(bad), "{good}": str(good), "{o}": str(tmp_path / "o.json"),
            "{missing}": str(tmp_path / "none.csv")}
    if "{m_good}" in argv:   # two models of different tracks
        other = tmp_path / "other.csv"
        write_tracks(other, get_scenario("corridor").generate(4, seed=1)[0])
        for name, src in (("m_good", good), ("m_other", other)):
            subs["{" + name + "}"] = str(tmp_path / f"{name}.npz")
            assert main(["train", "--tracks", str(src), "--out", subs["{" + name + "}"],
                         "--sweeps", "1", "--quiet"]) == 0
    rc = main([subs.get(a, a) for a in argv])
    err = capsys.readouterr().err
    assert rc == 2
    assert needle in err, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
