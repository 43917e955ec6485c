"""Missions over MAVLink: MavlinkMissionEnv flying a real simulated helicopter (UDP loopback).

The ground's per-step rewards come from the scenario's own reward model on what the vehicle
reported; the vehicle computes its episode totals independently from the true world — they
must agree."""

from __future__ import annotations

import socket

import numpy as np
import pytest

from firmware_sim.heli.sim import HeliSim
from firmware_sim.world.mission_env import MissionEnv, Observation
from ground.link.fly import LastSeenPursuit, fly
from ground.link.link import MavLink
from ground.link.remote_env import MavlinkMissionEnv


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def mission(request):
    scenario, speedup = request.param
    port = free_udp_port()
    link = MavLink(f"udpin:127.0.0.1:{port}")
    env = MavlinkMissionEnv(link, scenario, 0)
    # started by the test once its own set-up is done, so the ground flies whole episodes
    sim = HeliSim(scenario, 0, f"udpout:127.0.0.1:{port}", speedup=speedup)
    yield sim, env
    sim.stop()
    link.close()


@pytest.mark.parametrize("mission", [("corridor", 100.0)], indirect=True)
def test_interface_matches_lockstep_env_and_rewards_match_vehicle(mission):
    sim, env = mission
    ref = MissionEnv("corridor", 0)
    sim.start()
    assert env.config == ref.config and env.reward_model == ref.reward_model
    obs = env.reset(0)
    assert isinstance(obs, Observation) and obs.step == 0
    ref_obs = ref.reset(0)
    assert obs.track_ids == ref_obs.track_ids
    assert np.allclose(obs.heli_xy, ref_obs.heli_xy)  # the start cell
    assert env.actions() == ref.actions()
    a = env.actions()[3]
    assert np.allclose(env.next_heli_xy(obs.heli_xy, a)[0], ref.next_heli_xy(obs.heli_xy, a)[0])
    # CORRIDOR is full information: every active target is reported, at its true position
    for p, q in zip(obs.targets, ref_obs.targets, strict=True):
        assert (p is None) == (q is None)
        if p is not None:
            assert np.allclose(p, q, atol=0.05)
    pol = LastSeenPursuit()
    pol.begin(env, obs)
    done = False
    while not done:
        obs, r, done, info = env.step(pol.act(env, obs))
        pol.observe(obs)
    results = [{"episode": 0, "reward": info["episode_reward"],
                "vehicle_reward": info["vehicle_episode_reward"]}]
    results += fly(env, 2, start=1, quiet=True)
    assert [r["episode"] for r in results] == [0, 1]
    # corridor episodes end at the interception: the ground followed the vehicle's boundaries
    assert [r["reward"] for r in results] == pytest.approx(sim.episode_rewards[:2])
    assert [r["vehicle_reward"] for r in results] == pytest.approx(sim.episode_rewards[:2])
    assert sim.stats["setpoint_accepted"] > 0 and sim.mode_name == "GUIDED"


@pytest.mark.parametrize("mission", [("blocks", 100.0)], indirect=True)
def test_mission_runner_planner_flies_over_mavlink(mission):
    """The mission runner's own episode loop and pursuit planner (one planner code path)."""
    from ground.missions.runner import fly_episode
    from ground.planner.policies import geometry_from_config, make_planner

    sim, env = mission
    planner = make_planner("pursuit", geometry_from_config(env.config), depth=2, budget_ms=30,
                           max_branches=2, seed=0)
    sim.start()
    res = fly_episode(env, planner, 0)
    assert res.steps > 5
    assert sim.episode_rewards and res.total == pytest.approx(sim.episode_rewards[0])
    assert env.stats["reward_mismatch"] == 0


@pytest.mark.parametrize("mission", [("blocks", 100.0)], indirect=True)
def test_alerts_and_partial_observation(mission):
    sim, env = mission
    sim.start()
    obs = env.reset(0)
    assert env.alerts() == []  # BLOCKS has no ground alert network
    pol = LastSeenPursuit()
    pol.begin(env, obs)
    seen_counts = []
    done = False
    while not done:
        obs, r, done, info = env.step(pol.act(env, obs))
        pol.observe(obs)
        seen_counts.append(sum(p is not None for p in obs.targets))
        assert obs.active == tuple(bool(v) for v in env.manifest(0).active[obs.step])
    assert info["vehicle_episode_reward"] == pytest.approx(sim.episode_rewards[0])
    assert info["episode_reward"] == pytest.approx(sim.episode_rewards[0])
    with pytest.raises(RuntimeError):
        env.step(env.actions()[0])
