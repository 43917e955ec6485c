"""World, camera, rewards and the lockstep MissionEnv (thesis §3.2.1, §3.3.1, §3.3.3)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from firmware_sim.world.episodes import ExplicitTracks, load_mission
from firmware_sim.world.mission_env import MissionEnv
from firmware_sim.world.world import Camera, Helicopter, World
from kestrel.cli import InputError
from kestrel.mission.actions import GridAction, PositionTarget, grid_actions
from kestrel.mission.definition import MissionConfig
from kestrel.mission.rewards import GridShareReward, InterceptTrackReward
from kestrel.tracks.trajectory import Trajectory


def line_track(tid: str, start, vel, n: int = 11, dt: float = 10.0) -> Trajectory:
    t = np.arange(n) * dt
    xy = np.asarray(start, float) + np.outer(t, vel)
    return Trajectory(tid, t, xy)


def small_config(**kw) -> MissionConfig:
    base = dict(name="test", bounds=(0.0, 0.0, 1000.0, 1000.0), cell_m=50.0, dt_s=10.0,
                r_int_m=50.0, r_obs_m=200.0, n_targets=1, info="partial",
                reward=InterceptTrackReward(50.0, 200.0), agent_start=(25.0, 25.0),
                max_steps=50)
    base.update(kw)
    return MissionConfig(**base)


# -- camera / world -------------------------------------------------------------------------
def test_camera_exact_inside_radius_nothing_outside():
    cam = Camera(100.0)
    targets = np.array([[0.0, 99.9], [0.0, 100.0], [70.0, 70.0], [0.0, 100.1]])
    obs = cam.observe(np.zeros(2), targets)
    assert np.array_equal(obs[0], targets[0]) and np.array_equal(obs[1], targets[1])
    assert np.array_equal(obs[2], targets[2])  # 98.99 m
    assert obs[3] is None
    # inactive targets are never seen
    assert cam.observe(np.zeros(2), targets, np.array([False, True, True, True]))[0] is None


def test_world_interpolates_and_marks_inactive():
    tr = Trajectory("a", [10.0, 30.0], [[0.0, 0.0], [20.0, 0.0]])
    w = World([tr], dt_s=10.0, n_steps=4)
    assert w.active[:, 0].tolist() == [False, True, True, True, False]
    assert w.positions[2, 0].tolist() == [10.0, 0.0]
    assert w.last_active_step() == 3


def test_helicopter_speed_limit():
    h = Helicopter([0.0, 0.0], alt_m=10.0, speed_ms=5.0)
    h.set_target([100.0, 0.0])
    h.advance(2.0)
    assert h.xy[0] == pytest.approx(10.0) and h.xy[1] == pytest.approx(0.0)
    assert h.yaw == pytest.approx(math.pi / 2)  # flying east
    for _ in range(20):
        h.advance(1.0)
    assert h.xy.tolist() == [100.0, 0.0]


# -- rewards --------------------------------------------------------------------------------
def test_intercept_track_reward_terms():
    rm = InterceptTrackReward(r_int_m=10.0, r_obs_m=100.0)
    heli = np.zeros(2)
    targets = np.array([[5.0, 0.0], [50.0, 0.0], [500.0, 0.0]])
    r, after = rm.evaluate(heli, targets, np.zeros(3, bool), np.ones(3, bool))
    # +100 (intercept) +1 (in view) ; -10 +1 ; -10
    assert float(r) == 100 + 1 - 10 + 1 - 10
    assert after.tolist() == [True, False, False]
    # once intercepted: no more bonus or penalty, tracking still pays
    r2, _ = rm.evaluate(heli, targets, after, np.ones(3, bool))
    assert float(r2) == 1 + (-10 + 1) - 10
    # inactive targets earn nothing
    r3, _ = rm.evaluate(heli, targets, after, np.array([True, False, False]))
    assert float(r3) == 1


def test_reward_batch_matches_single():
    rm = InterceptTrackReward(10.0, 100.0)
    rng = np.random.default_rng(3)
    H = rng.uniform(-100, 100, (7, 2))
    T = rng.uniform(-100, 100, (7, 3, 2))
    I = rng.random((7, 3)) < 0.3
    A = np.ones((7, 3), bool)
    rb, ab = rm.evaluate(H, T, I, A)
    for b in range(7):
        r, a = rm.evaluate(H[b], T[b], I[b], A[b])
        assert float(rb[b]) == float(r) and np.array_equal(ab[b], a)


def test_expected_reward_limits():
    rm = InterceptTrackReward(10.0, 100.0)
    tiny = np.array([np.eye(2) * 1e-6])
    r, p = rm.expected(np.zeros(2), np.array([[3.0, 0.0]]), tiny, np.zeros(1), np.ones(1, bool))
    assert r == pytest.approx(101.0) and p[0] == pytest.approx(1.0)
    r, p = rm.expected(np.zeros(2), np.array([[1e4, 0.0]]), tiny, np.zeros(1), np.ones(1, bool))
    assert r == pytest.approx(-10.0) and p[0] == pytest.approx(0.0)


def test_grid_share_reward():
    rm = GridShareReward(cell_m=100.0, origin=(0.0, 0.0))
    r, _ = rm.evaluate(np.array([150.0, 150.0]), np.array([[199.0, 101.0], [250.0, 150.0]]),
                       np.zeros(2, bool), np.ones(2, bool), move_cells=2)
    assert float(r) == -2 + 10
    r, _ = rm.evaluate(np.array([150.0, 150.0]), np.array([[250.0, 150.0]]),
                       np.zeros(1, bool), np.ones(1, bool), move_cells=1)
    assert float(r) == -1


# -- MissionEnv -----------------------------------------------------------------------------
def test_grid_actions_and_moves():
    acts = grid_actions(8)
    assert len(acts) == 17 and sorted({a.cells for a in acts}) == [0, 1, 2]
    assert len(grid_actions(4)) == 9
    env = MissionEnv(config=small_config(), source=ExplicitTracks(
        [[line_track("a", (900, 900), (0, 0))]]))
    env.reset(0)
    # at the corner cell (0, 0): no move leaves the region
    names = {a.name for a in env.actions()}
    assert names == {"stay", "N1", "E1", "NE1", "N2", "E2", "NE2"}
    obs, r, done, info = env.step(GridAction(2, 1))
    assert obs.heli_xy.tolist() == [125.0, 75.0] and info["move_cells"] == 2


def test_episode_camera_interception_and_done():
    # target walks east along y = 525 at 5 m/s; helicopter waits on its path
    tr = line_track("a", (0.0, 525.0), (5.0, 0.0), n=21)
    cfg = small_config(agent_start=(225.0, 525.0))
    env = MissionEnv(config=cfg, source=ExplicitTracks([[tr]]))
    obs = env.reset(0)
    assert obs.targets[0] is None and obs.intercepted == (False,)  # 225 m away > r_obs
    rewards, seen = [], []
    done = False
    while not done:
        obs, r, done, info = env.step(GridAction(0, 0))
        rewards.append(r)
        seen.append(obs.targets[0] is not None)
        if obs.targets[0] is not None:  # exact position when seen
            assert np.allclose(obs.targets[0], info["truth"][0])
    # step k: target at x = 50 k; within r_obs (200) from k = 1, intercepted (<= 50) at k = 4
    assert seen[:6] == [True] * 6
    assert rewards[:4] == [-9.0, -9.0, -9.0, 101.0]
    assert rewards[4] == 1.0  # tracking only, after interception
    assert env.log.total == pytest.approx(sum(rewards))
    assert done and env.k == 20  # ran to the end of the track (tracking pays)


def test_corridor_like_episode_ends_on_intercept():
    tr = line_track("a", (0.0, 525.0), (5.0, 0.0), n=21)
    cfg = small_config(agent_start=(225.0, 525.0), r_obs_m=math.inf,
                       reward=InterceptTrackReward(50.0, math.inf, track_bonus=0.0))
    env = MissionEnv(config=cfg, source=ExplicitTracks([[tr]]))
    env.reset(0)
    rs, done = [], False
    while not done:
        _, r, done, _ = env.step(GridAction(0, 0))
        rs.append(r)
    assert rs == [-10.0, -10.0, -10.0, 100.0]


def test_continuous_actions_respect_speed_limit():
    tr = line_track("a", (900, 900), (0, 0))
    env = MissionEnv(config=small_config(), source=ExplicitTracks([[tr]]),
                     action_space="continuous")
    obs = env.reset(0)
    limit = env.config.speed_limit_ms * env.config.dt_s
    obs2, *_ = env.step(PositionTarget(1000.0, 25.0))
    assert np.linalg.norm(obs2.heli_xy - obs.heli_xy) == pytest.approx(limit)
    assert all(isinstance(a, PositionTarget) for a in env.actions())


@pytest.mark.parametrize("name", ["corridor", "blocks", "city"])
def test_scenarios_deterministic_and_sane(name):
    a, b = MissionEnv(name, seed=5), MissionEnv(name, seed=5)
    oa, ob = a.reset(3), b.reset(3)
    assert np.array_equal(oa.heli_xy, ob.heli_xy) and oa.track_ids == ob.track_ids
    rng = np.random.default_rng(0)
    done = False
    while not done:
        acts = a.actions()
        act = acts[rng.integers(len(acts))]
        oa, ra, done, ia = a.step(act)
        ob, rb, _, ib = b.step(act)
        assert ra == rb and np.array_equal(ia["truth"], ib["truth"])
        x0, y0, x1, y1 = a.config.bounds
        assert x0 <= oa.heli_xy[0] <= x1 and y0 <= oa.heli_xy[1] <= y1
    c = MissionEnv(name, seed=6)
    c.reset(3)
    assert not np.array_equal(c.world.positions, a.world.positions)


def test_blocks_parameters_follow_thesis():
    env = MissionEnv("blocks", seed=0)
    obs = env.reset(0)
    cfg = env.config
    assert cfg.n_targets == 3 and len(obs.targets) == 3
    assert cfg.r_obs_m >= 4 * cfg.r_int_m  # r_obs >> r_int
    assert cfg.info == "partial" and env.alerts() == []
    # agent starts near the right opening, sees the targets, has intercepted none
    assert obs.heli_xy[0] > 0.9 * cfg.bounds[2]
    assert all(t is not None for t in obs.targets) and not any(obs.intercepted)
    assert len(set(env.labels())) == 3 or len(env.labels()) == 3


def test_city_full_and_partial():
    full = MissionEnv("city", seed=0)
    full.reset(0)
    assert full.config.grid_shape == (20, 20)
    side_mi = (full.config.bounds[2] - full.config.bounds[0]) / 1609.344
    assert side_mi ** 2 == pytest.approx(10.0, rel=0.01)
    assert isinstance(full.reward_model, GridShareReward)
    part = MissionEnv("city", seed=0, info="partial")
    part.reset(0)
    assert part.config.r_obs_m == pytest.approx(1.5 * 1609.344)
    assert part.config.r_int_m == pytest.approx(0.25 * 1609.344)
    alerts = part.alerts()
    assert len(alerts) == part.config.n_targets == 3
    tr = part.world.tracks[0]
    assert np.allclose(alerts[0].xy, tr.xy[0])
    assert np.allclose(alerts[0].v_xy, (tr.xy[1] - tr.xy[0]) / (tr.t[1] - tr.t[0]))


def test_replay_tracks(tmp_path):
    f = tmp_path / "trips.csv"
    rows = ["track_id,t_s,x_m,y_m,extra"]
    for k in range(4):
        for i in range(15):
            rows.append(f"v{k},{100 + 60 * i},{i * 300.0},{k * 500.0 + i * 10},z")
    f.write_text("\n".join(rows) + "\n")
    env = MissionEnv(f"tracks:{f}", seed=1)
    obs = env.reset(0)
    assert len(obs.targets) == 3 and env.config.dt_s == pytest.approx(60.0)
    assert all(tr.t[0] == 0.0 for tr in env.world.tracks)
    assert len(env.alerts()) == 3


def test_bad_scenario_and_bad_file(tmp_path):
    with pytest.raises(InputError):
        load_mission("nope")
    bad = tmp_path / "bad.csv"
    bad.write_text("track_id,t_s,x_m\n1,0,0\n")
    with pytest.raises(InputError, match="bad.csv"):
        load_mission(f"tracks:{bad}")
    with pytest.raises(InputError):
        load_mission(f"tracks:{tmp_path / 'missing.csv'}")


def test_step_validation():
    env = MissionEnv(config=small_config(), source=ExplicitTracks(
        [[line_track("a", (900, 900), (0, 0), n=2)]]))
    with pytest.raises(RuntimeError):
        env.step(GridAction(0, 0))
    env.reset(0)
    with pytest.raises(TypeError):
        env.step((1.0, 2.0))
    _, _, done, _ = env.step(GridAction(0, 0))
    assert done
    with pytest.raises(RuntimeError):
        env.step(GridAction(0, 0))


def test_planner_helpers_match_step():
    env = MissionEnv("blocks", seed=2)
    obs = env.reset(0)
    for act in env.actions_at(obs.heli_xy)[:5]:
        nxt, moved = env.next_heli_xy(obs.heli_xy, act)
        assert moved == act.cells
    act = env.actions()[3]
    pred, _ = env.next_heli_xy(obs.heli_xy, act)
    obs2, r, _, info = env.step(act)
    assert np.array_equal(pred, obs2.heli_xy)
    # the reward model on the true state reproduces the step reward
    r2, _ = env.reward_model.evaluate(obs2.heli_xy, info["truth"], np.zeros(3, bool),
                                      np.array(obs2.active), info["move_cells"])
    assert float(r2) == r
