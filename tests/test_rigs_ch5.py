"""The chapter-5 rigs: dynamics against their equations, Gymnasium API, registered ids."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.envs.classic_control.cartpole import CartPoleEnv

import firmware_sim.rigs  # noqa: F401  (registers the ids)
from firmware_sim.rigs import cartpole_wind as cp
from firmware_sim.rigs import hydro_cartpole as hy
from firmware_sim.rigs import mountain_car as mc
from firmware_sim.rigs.rollout import rollout_returns


def test_mountain_car_step_follows_the_thesis_equations():
    p = mc.MountainCarParams()
    s = np.array([[-0.5, 0.01], [-2.0, 0.0]])
    nxt, rew, done = mc.step_batch(p, s, np.array([1, 0]))
    v0 = 0.01 + 0.001 - 0.0025 * np.cos(3 * -0.5)  # right valley
    v1 = 0.0 - 0.001 - 0.01 * np.cos(3 * -2.0)  # left valley: θ1 = -0.01
    np.testing.assert_allclose(nxt[:, 1], [v0, v1])
    np.testing.assert_allclose(nxt[:, 0], [-0.5 + v0, -2.0 + v1])
    np.testing.assert_array_equal(rew, [-1, -1])
    assert not done.any()


def test_mountain_car_rock_slows_by_c_and_goal_terminates():
    p = mc.MountainCarParams(rock_c=0.005)
    s = np.array([[0.24, 0.03], [0.49, 0.05]])
    nxt, _, done = mc.step_batch(p, s, np.array([1, 1]))
    v_free = 0.03 + 0.001 - 0.0025 * np.cos(3 * 0.24)
    assert nxt[0, 1] == pytest.approx(v_free - 0.005)
    assert nxt[0, 0] == pytest.approx(0.24 + v_free)  # the position moved before the knock
    assert done.tolist() == [False, True]


def test_cartpole_matches_gymnasium_with_gymnasium_constants():
    p = cp.CartPoleParams(m_c=1.0, m_p=0.1, length=0.5, force=10.0, noise_psi=0.0)
    ref = CartPoleEnv()
    ref.reset(seed=0)
    x = np.array([0.1, -0.3, 0.05, 0.4])  # kestrel order (x, ψ, ẋ, ψ̇)
    ref.state = np.array([x[0], x[2], x[1], x[3]])  # gymnasium order (x, ẋ, θ, θ̇)
    obs, *_ = ref.step(1)
    nxt, _, _ = cp.step_batch(p, x[None], np.array([1]), None)
    np.testing.assert_allclose(nxt[0], [obs[0], obs[2], obs[1], obs[3]], rtol=1e-6)


def test_cartpole_wind_acts_like_extra_gravity_and_noise_is_on_psi():
    p = cp.CartPoleParams(wind_f=0.3, noise_psi=0.0)
    s = np.array([[0.0, 0.1, 0.0, 0.0]])
    with_wind = cp.step_batch(p, s, np.array([1]), None)[0]
    _, psi_acc = cp.accelerations(p, np.array([0.1]), np.array([0.0]), np.array([5.0]), 10.1)
    assert with_wind[0, 3] == pytest.approx(0.02 * psi_acc[0])
    noisy = cp.CartPoleParams(wind_f=0.3)
    a = cp.step_batch(noisy, np.zeros((2000, 4)), np.ones(2000, int), np.random.default_rng(1))
    assert np.std(a[0][:, 1]) == pytest.approx(0.01, rel=0.1)
    assert np.all(a[0][:, 3] == a[0][0, 3])  # no noise on ψ̇
    _, rew, done = cp.step_batch(p, np.array([[0, 0.0, 0, 0], [0, 0.3, 0, 0]]),
                                 np.array([0, 0]), None)
    assert rew[0] == pytest.approx(1.0) and rew[1] == 0.0 and done.tolist() == [False, True]


def test_hydro_standin_is_unstable_and_needs_more_than_a_pd_on_the_angle():
    d = hy.dynamics(hy.HydroParams())
    _, idle = rollout_returns(d, lambda o: np.zeros(len(o)), 50, 500, 0)
    _, pd = rollout_returns(d, lambda o: np.clip(20 * o[:, 1] + 3 * o[:, 3], -1, 1), 50, 500, 0)
    gain = np.array([-1.91, 3.93, -8.18, 4.54])  # a state feedback found by random search
    _, held = rollout_returns(d, lambda o: np.clip(o @ gain, -1, 1), 50, 500, 0)
    # the lags and the ẋ → α coupling defeat a stiff PD on ψ; feedback on ẋ as well holds it
    assert idle.mean() < 150 and pd.mean() < 150 and held.min() == 500
    # C_N(α): 2π sin α for small α, 2 sin α past stall
    assert hy.normal_force(np.array([1e-3]), 0.35)[0] == pytest.approx(2 * np.pi * 1e-3, rel=1e-3)
    assert hy.normal_force(np.array([1.4]), 0.35)[0] == pytest.approx(2 * np.sin(1.4), rel=1e-3)


@pytest.mark.parametrize("env_id,kwargs", [
    ("kestrel/MountainCarRock-v0", {"rock_c": 0.005}),
    ("kestrel/CartPoleWind-v0", {"wind_f": 0.2}),
    ("kestrel/HydroCartPole-v0", {}),
])
def test_registered_envs_follow_the_gymnasium_api_and_seed(env_id, kwargs):
    env = gym.make(env_id, **kwargs)
    assert env.spec.max_episode_steps == 500
    runs = []
    for _ in range(2):
        obs, _ = env.reset(seed=7)
        env.action_space.seed(3)
        traj = [obs]
        for _ in range(10):
            obs, r, term, trunc, _ = env.step(env.action_space.sample())
            assert env.observation_space.contains(obs) and np.isfinite(r)
            traj.append(obs)
            if term or trunc:
                break
        runs.append(np.stack(traj))
    np.testing.assert_array_equal(runs[0], runs[1])
    with pytest.raises(ValueError):
        gym.make("kestrel/MountainCarRock-v0", rock_c=-1.0)


def test_constant_wind_pushes_away_from_upright_by_f_over_m_p():
    s = np.array([[0.0, 0.05, 0.0, 0.0], [0.0, -0.05, 0.0, 0.0]])
    base = cp.step_batch(cp.CartPoleParams(noise_psi=0.0), s, np.array([1, 1]), None)[0]
    p = cp.CartPoleParams(wind_f=0.6, wind_form="constant", noise_psi=0.0)
    windy = cp.step_batch(p, s, np.array([1, 1]), None)[0]
    denom = 1.0 * (4.0 / 3.0 - 1.0 * np.cos(0.05) ** 2 / 2.0)
    np.testing.assert_allclose(windy[:, 3] - base[:, 3], 0.02 * 0.6 / denom * np.array([1, -1]))


def test_ice_concrete_moves_slides_pits_and_goal():
    from firmware_sim.rigs import ice_concrete as ic

    p = ic.IceParams()
    s = np.array([[0.05, 0.05], [0.05, 0.5], [0.3, 0.05], [0.85, 0.05], [0.05, 0.02]])
    nxt, rew, done = ic.step_batch(p, s, np.array([1, 1, 0, 1, 1]))
    np.testing.assert_allclose(nxt[0], [0.15, 0.05])  # concrete: exactly right
    np.testing.assert_allclose(nxt[1], [0.15, 0.45])  # ice: right and a slide south
    assert rew[2] == -100 and done[2]  # up from the strip into the pit field
    assert rew[3] == -1 and done[3]  # goal
    assert not done[4] and rew[4] == -1
    env = gym.make("kestrel/IceConcrete-v0")
    obs, _ = env.reset(seed=0)
    np.testing.assert_allclose(obs, [0.05, 0.05])
