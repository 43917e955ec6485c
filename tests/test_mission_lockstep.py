"""Lockstep missions against the real MissionEnv: rewards, JSON schema, online learning, rrd."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from firmware_sim.world.mission_env import MissionEnv
from ground.missions.results import ci95_halfwidth, sliding_window
from ground.missions.runner import MissionSettings, fly_episode
from ground.planner.policies import PredictorOptions, geometry_from_config, make_planner
from harness.cli import main as lab_main
from harness.missions.lockstep import run_lockstep


def test_pursuit_mission_cli_writes_results(tmp_path):
    out = tmp_path / "r.json"
    rc = lab_main(["mission", "--scenario", "corridor", "--planner", "pursuit",
                      "--episodes", "3", "--runs", "2", "--seed", "4", "--json", str(out),
                      "--plots", str(tmp_path / "plots"), "--rrd-dir", str(tmp_path / "rrd"),
                      "--quiet"])
    assert rc == 0
    res = json.loads(out.read_text())
    assert set(res) >= {"planner", "scenario", "runs", "mean_reward", "ci95",
                        "decision_ms_p50", "decision_ms_p95", "patterns"}
    assert res["planner"] == "pursuit" and res["scenario"] == "corridor"
    assert len(res["runs"]) == 2 and all(len(r) == 3 for r in res["runs"])
    flat = [v for r in res["runs"] for v in r]
    assert all(math.isfinite(v) for v in flat)
    assert res["mean_reward"] == pytest.approx(np.mean(flat))
    assert res["ci95"] >= 0 and res["decision_ms_p95"] >= res["decision_ms_p50"] >= 0
    assert (tmp_path / "plots" / "corridor_pursuit.png").stat().st_size > 1000
    rrds = sorted((tmp_path / "rrd").glob("*.rrd"))
    assert len(rrds) == 2 and all(p.stat().st_size > 1000 for p in rrds)


def test_episode_reward_equals_sum_of_world_rewards():
    env = MissionEnv("blocks", seed=3, max_steps=25)
    planner = make_planner("pursuit", geometry_from_config(env.config), depth=2)
    res = fly_episode(env, planner, 0)
    assert res.total == pytest.approx(env.log.total)
    assert res.steps == len(env.log.rewards) and res.steps <= 25
    assert len(res.decision_ms) == res.steps


def test_pursuit_intercepts_blocks_targets():
    """Pursuit planning through the forward search must intercept at least one of the three
    targets it starts next to (intercepting pays +100; doing nothing never does)."""
    env = MissionEnv("blocks", seed=1, max_steps=40)
    planner = make_planner("pursuit", geometry_from_config(env.config), depth=3,
                           budget_ms=None)
    fly_episode(env, planner, 0)
    assert env.intercepted.sum() >= 1


def test_dpgp_learns_online_across_episodes():
    s = MissionSettings("blocks", "dpgp", episodes=2, seed=0, depth=2,
                        env_kwargs={"max_steps": 12})
    runs = run_lockstep(s)
    assert len(runs[0]) == 2
    pats = [e.n_patterns for e in runs[0]]
    assert all(p is not None and p >= 1 for p in pats)
    assert all(math.isfinite(e.total) for e in runs[0])
    # the same loop by hand: each episode's tracks are learned (the model grows)
    env = MissionEnv("blocks", seed=0, max_steps=12)
    planner = make_planner("dpgp", geometry_from_config(env.config), depth=2, budget_ms=None,
                           max_branches=2, seed=0)
    learned = []
    for e in range(2):
        fly_episode(env, planner, e)
        learned.append(planner.predictor.n_learned_)
    assert 1 <= learned[0] < learned[1]


def test_same_seed_same_rewards():
    s = MissionSettings("corridor", "markov", episodes=2, seed=7, depth=2, budget_ms=None)
    a = [e.total for e in run_lockstep(s)[0]]
    b = [e.total for e in run_lockstep(s)[0]]
    assert a == b


def test_bad_cli_input_exits_2(capsys):
    assert lab_main(["mission", "--scenario", "nowhere", "--planner", "pursuit",
                        "--episodes", "1"]) == 2
    assert lab_main(["mission", "--scenario", "tracks:/no/such.csv", "--planner",
                        "pursuit", "--episodes", "1"]) == 2
    assert lab_main(["mission", "--scenario", "blocks", "--planner", "pursuit",
                        "--episodes", "0"]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and err.count("error:") == 3


def test_results_statistics():
    assert ci95_halfwidth([1.0]) == 0.0
    assert ci95_halfwidth([1.0, 3.0]) == pytest.approx(12.7062 * 1.0, rel=1e-3)
    sw = sliding_window(np.array([[0.0, 2.0, 4.0, 6.0]]), 2)
    assert np.allclose(sw, [[0.0, 1.0, 3.0, 5.0]])


def test_cli_startup_is_light_and_status_registered_once():
    """``ground --help`` builds every sub-command's parser without the planners' heavy
    imports; ``status`` comes from ground.link.cli alone."""
    import subprocess
    import sys

    from ground.missions.cli import PLANNER_CHOICES
    from ground.planner.policies import PLANNERS

    assert PLANNER_CHOICES == PLANNERS
    code = ("import sys; from ground.cli import build_parser; p = build_parser(); "
            "sub = [a for a in p._actions if a.dest == 'command' or a.choices][-1]; "
            "print(sorted(sub.choices)); "
            "print(sorted({m.split('.')[0] for m in sys.modules} & "
            "{'filterpy', 'scipy', 'sklearn', 'pymavlink', 'rerun', 'matplotlib'}))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60, check=True).stdout.splitlines()
    assert "'status'" in out[0] and "'mission'" in out[0]
    assert out[1] == "[]", out[1]
    import ground.missions.cli as mcli

    assert not hasattr(mcli, "_status")


def test_markov_resolution_and_track_effect_options_reach_the_planner(tmp_path, capsys):
    from ground.missions.runner import MissionSettings

    geo = geometry_from_config(MissionEnv("corridor", seed=0).config)
    pl = make_planner("markov", geo,
                      predictor=PredictorOptions(markov_cell_m=20.0, markov_velocity_bins=4))
    assert pl.predictor.model.cell_size == 20.0 and pl.predictor.model.n_velocity_bins == 4
    dp = make_planner("dpgp", geo,
                      predictor=PredictorOptions(dpgp_params={"kernel.track_effect": 0.0}))
    assert dp.predictor.model.kernel.track_effect == 0.0
    res = run_lockstep(MissionSettings("corridor", "markov", 2, planner_kwargs={
        "markov_cell_m": 20.0, "markov_velocity_bins": 4}))
    assert len(res[0]) == 2
    out = tmp_path / "m.json"
    assert lab_main(["mission", "--scenario", "corridor", "--planner", "markov",
                        "--episodes", "2", "--markov-cell", "25", "--markov-bins", "4",
                        "--json", str(out), "--quiet"]) == 0
    assert json.loads(out.read_text())["planner"] == "markov"
    capsys.readouterr()
    for bad in (["--markov-cell", "0"], ["--markov-bins", "0"], ["--track-effect", "-1"],
                ["--dpgp", "warp=1"], ["--dpgp", "track_effect=-2"]):
        rc = lab_main(["mission", "--scenario", "corridor", "--planner", "markov",
                          "--episodes", "1", "--quiet", *bad])
        err = capsys.readouterr().err.strip()
        assert rc == 2 and bad[0] in err and "Traceback" not in err
        assert len(err.splitlines()) == 1
    # --dpgp reaches the DPGP planner's model and is recorded with the results
    out = tmp_path / "d.json"
    assert lab_main(["mission", "--scenario", "corridor", "--planner", "dpgp",
                        "--episodes", "1", "--dpgp", "history_points=2,track_effect=0",
                        "--json", str(out), "--quiet"]) == 0
    doc = json.loads(out.read_text())
    assert doc["planner_options"] == {"prediction.history_points": 2,
                                      "kernel.track_effect": 0.0}
    assert doc["dpgp_preset"] == "mission"
