"""Signing key files, the mission progress file and the learned-model file of the ground
station's MAVLink missions; ``ground mission --mavlink`` bad input."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from ground.cli import main as ground_main
from ground.link.progress import FILENAME, MissionProgress
from kestrel.cli import InputError
from kestrel.mavlink.signing import read_signing_key as read_key

KEY = bytes(range(32))


def test_key_file_formats_match_the_vehicle(tmp_path):
    from kestrel.mavlink.signing import read_signing_key as load_signing_key

    (tmp_path / "hex").write_text("  " + KEY.hex().upper() + "\n")
    (tmp_path / "raw").write_bytes(KEY)
    for name in ("hex", "raw"):
        assert read_key(tmp_path / name) == KEY == load_signing_key(tmp_path / name)
    (tmp_path / "bad").write_text("zz" * 32)
    (tmp_path / "short").write_bytes(b"\x01" * 31)
    for name in ("bad", "short", "missing"):
        with pytest.raises(InputError, match=name):
            read_key(tmp_path / name)


def test_progress_round_trip_resume_and_refusals(tmp_path):
    p = MissionProgress.open(tmp_path, "blocks", 3)
    assert p.next_episode == 0
    p.begin(0, 3)
    p.rewards += [-10.0, 3.0]
    p.intercepted = [True, False, False]
    p.step = 2
    p.model_path = "model.json"
    p.save()
    assert not [f for f in tmp_path.iterdir() if f.name.startswith(".mission_state.")]
    q = MissionProgress.open(tmp_path, "blocks", 3)
    assert (q.episode, q.step, q.rewards, q.intercepted, q.model_path) == \
        (0, 2, [-10.0, 3.0], [True, False, False], "model.json")
    q.begin(0, 3)  # the same episode: kept
    assert q.rewards == [-10.0, 3.0]
    q.finish(-7.0, -5.0)
    q.save()
    r = MissionProgress.open(tmp_path, "blocks", 3)
    assert r.totals == [-7.0] and r.vehicle_totals == {"0": -5.0} and r.next_episode == 1
    with pytest.raises(InputError, match="belongs to scenario 'blocks' seed 3"):
        MissionProgress.open(tmp_path, "corridor", 3)
    (tmp_path / FILENAME).write_text(json.dumps({"format": "other"}))
    with pytest.raises(InputError, match=FILENAME):
        MissionProgress.open(tmp_path, "blocks", 3)
    (tmp_path / FILENAME).write_text("{not json")
    with pytest.raises(InputError, match=FILENAME):
        MissionProgress.open(tmp_path, "blocks", 3)


def test_mission_mavlink_bad_input_exit_2(tmp_path, capsys):
    base = ["mission", "--scenario", "blocks", "--planner", "pursuit", "--episodes", "1"]
    url = ["--mavlink", "udpin:127.0.0.1:9"]
    (tmp_path / "file").write_text("x")
    for argv in ([*base, *url, "--runs", "2"],
                 [*base, *url, "--timeout", "0"],
                 [*base, *url, "--signing-key-file", str(tmp_path / "nokey")],
                 [*base, *url, "--state", str(tmp_path / "file")],
                 [*base, "--state", str(tmp_path / "s")],          # --state needs --mavlink
                 [*base, *url, "--resume", str(tmp_path / "s.json")]):  # the old flag is gone
        try:
            rc = ground_main(argv)
        except SystemExit as exc:
            rc = exc.code
        err = capsys.readouterr().err
        assert rc == 2, (argv, err)
        assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    (tmp_path / "s").mkdir()
    (tmp_path / "s" / FILENAME).write_text(json.dumps(
        {"format": "kestrel-mission-progress", "version": 1, "scenario": "corridor", "seed": 0}))
    assert ground_main([*base, *url, "--state", str(tmp_path / "s")]) == 2
    assert "belongs to scenario 'corridor'" in capsys.readouterr().err


def _learned_planner(name: str, seed: int = 0):
    """A planner of ``name`` that learned two short BLOCKS episodes in lockstep."""
    from firmware_sim.world.mission_env import MissionEnv
    from ground.missions.runner import fly_episode
    from ground.planner.policies import geometry_from_config, make_planner

    env = MissionEnv("blocks", seed=seed, max_steps=12)
    planner = make_planner(name, geometry_from_config(env.config), depth=2, budget_ms=None,
                           max_branches=2, seed=seed)
    for e in range(2):
        fly_episode(env, planner, e)
    return env, planner


@pytest.mark.parametrize("name", ["markov", "dpgp"])
def test_learned_model_round_trip_predicts_the_same(tmp_path, name):
    from ground.missions.model_state import load_planner_model, save_planner_model

    env, planner = _learned_planner(name)
    n = planner.predictor.n_learned_
    assert n >= 1
    path = save_planner_model(planner, tmp_path)
    assert path is not None and path.parent == tmp_path
    assert not [f for f in tmp_path.iterdir() if f.name.startswith(".")]  # atomic, no temp
    _, fresh = _learned_planner("pursuit")  # any planner object to compare against
    from ground.planner.policies import geometry_from_config, make_planner

    other = make_planner(name, geometry_from_config(env.config), depth=2, budget_ms=None,
                         max_branches=2, seed=0)
    load_planner_model(other, path, n)
    assert other.predictor.n_learned_ == n and other.n_patterns == planner.n_patterns
    # the reloaded model forecasts a belief exactly as the learned one
    b = next(iter(planner.tracker.beliefs.values()))
    h = b.history()
    a = planner.predictor.open_loop(h, b.mean, b.cov, env.config.dt_s, 3, t_now=b.t)
    c = other.predictor.open_loop(h, b.mean, b.cov, env.config.dt_s, 3, t_now=b.t)
    assert np.allclose(a[0], c[0]) and np.allclose(a[1], c[1])
    assert all(math.isfinite(v) for v in a[0].ravel())
    assert save_planner_model(fresh, tmp_path / "none") is None  # pursuit learns nothing
    path.write_text("{bad")
    with pytest.raises(InputError, match=path.name):
        load_planner_model(other, path, n)
