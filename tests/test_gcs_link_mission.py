"""Missions over MAVLink: MavlinkMissionEnv flying a real simulated helicopter (UDP loopback).

The ground's per-step rewards come from the scenario's own reward model on what the vehicle
reported; the vehicle computes its episode totals independently from the true world — they
must agree."""

from __future__ import annotations

import socket

import numpy as np
import pytest

from firmware_sim.heli.sim import HeliSim
from firmware_sim.world.mission_env import MissionEnv
from ground.link.link import MavLink
from ground.link.remote_env import MavlinkMissionEnv
from ground.missions.runner import action_vectors, fly_episode
from ground.planner.policies import geometry_from_config, make_planner
from kestrel.mission.observations import Observation


def pursuit(env: MavlinkMissionEnv):
    """The thesis's pursuit baseline through the forward search (§3.3.3), small and fast."""
    return make_planner("pursuit", geometry_from_config(env.config), depth=2, budget_ms=30,
                        max_branches=2, seed=0)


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
    # the rest of episode 0 and episode 1 through the mission runner's own loop
    planner = pursuit(env)
    planner.begin_episode(obs.t_s, obs.heli_xy, list(obs.track_ids),
                          {t: p for t, p in zip(obs.track_ids, obs.targets, strict=True)
                           if p is not None})
    done = False
    while not done:
        acts = env.actions()
        k = planner.decide(np.asarray(obs.heli_xy), *action_vectors(env, acts))
        obs, r, done, info = env.step(acts[k])
        planner.observe(obs.t_s, np.asarray(obs.heli_xy), {
            t: p for t, p in zip(obs.track_ids, obs.targets, strict=True) if p is not None},
            {t for t, f in zip(obs.track_ids, obs.intercepted, strict=True) if f})
    results = [{"episode": 0, "reward": info["episode_reward"],
                "vehicle_reward": info["vehicle_episode_reward"]}]
    res = fly_episode(env, planner, 1)
    results.append({"episode": env.episode, "reward": env.episode_reward,
                    "vehicle_reward": env.vehicle_reward(env.episode)})
    assert res.total == pytest.approx(env.episode_reward)  # joined at step 0: all its steps
    # corridor episodes end at the interception: the ground followed the vehicle's boundaries
    assert [r["reward"] for r in results] == pytest.approx(sim.episode_rewards[:2])
    assert [r["vehicle_reward"] for r in results] == pytest.approx(sim.episode_rewards[:2])
    assert sim.stats["setpoint_accepted"] > 0 and sim.mode_name == "GUIDED"


@pytest.mark.parametrize("mission", [("blocks", 100.0)], indirect=True)
def test_mission_runner_planner_flies_over_mavlink(mission):
    """The mission runner's own episode loop and pursuit planner (one planner code path)."""
    sim, env = mission
    planner = pursuit(env)
    sim.start()
    res = fly_episode(env, planner, 0)
    assert res.steps > 5
    assert sim.episode_rewards and res.total == pytest.approx(sim.episode_rewards[0])
    assert env.stats["reward_mismatch"] == 0


@pytest.mark.parametrize("mission", [("blocks", 100.0)], indirect=True)
def test_alerts_and_partial_observation(mission):
    sim, env = mission
    sim.start()
    assert env.alerts() == []  # BLOCKS has no ground alert network (checked after reset)
    seen_counts = []

    def check(s) -> None:
        seen_counts.append(len(s.seen))
        assert env.alerts() == []
        assert set(s.seen) <= set(env.manifest(0).ids)

    res = fly_episode(env, pursuit(env), 0, check)
    info = {"vehicle_episode_reward": env.vehicle_reward(0),
            "episode_reward": env.episode_reward}
    assert res.total == pytest.approx(env.episode_reward)
    assert max(seen_counts) >= 1 and min(seen_counts) < 3  # partial information: some unseen
    assert info["vehicle_episode_reward"] == pytest.approx(sim.episode_rewards[0])
    assert info["episode_reward"] == pytest.approx(sim.episode_rewards[0])
    with pytest.raises(RuntimeError):
        env.step(env.actions()[0])
