"""The chapter-6 rigs against their equations (thesis §6.2.1–6.2.3)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from scipy.integrate import solve_ivp

import firmware_sim.rigs  # noqa: F401  (registers the ids)
from firmware_sim.rigs import intruder, pendulum, toy1d
from firmware_sim.rigs.rollout import rollout_returns


def test_toy_step_is_s_plus_a_plus_uniform_noise_clipped():
    env = toy1d.Toy1DEnv()
    s = np.array([[0.0], [0.9], [-0.2], [0.3]])
    a = np.array([[0.2], [0.5], [-0.9], [0.0]])  # -0.9 is clipped to -0.5
    nxt, r, term = env.step_batch(s, a, np.random.default_rng(3))
    e = np.random.default_rng(3).uniform(-0.25, 0.25, size=(4, 1))
    expect = np.clip(s + np.clip(a, -0.5, 0.5) + e, -1, 1)
    np.testing.assert_allclose(nxt, expect)
    np.testing.assert_allclose(r, -5 * np.abs(expect[:, 0]))
    assert not term.any()


def test_toy_noise_is_uniform_quarter():
    env = toy1d.Toy1DEnv()
    nxt, _, _ = env.step_batch(np.zeros((20000, 1)), np.zeros((20000, 1)),
                               np.random.default_rng(0))
    assert nxt.min() >= -0.25 and nxt.max() <= 0.25
    assert abs(nxt.var() - 0.5**2 / 12) < 2e-3


def test_pendulum_acceleration_matches_lagoudakis_parr():
    th, om, u = 0.3, -1.2, 17.0
    alpha = 1 / (2 + 8)
    expect = (9.8 * np.sin(th) - alpha * 2 * 0.5 * om**2 * np.sin(2 * th) / 2
              - alpha * np.cos(th) * u) / (4 * 0.5 / 3 - alpha * 2 * 0.5 * np.cos(th) ** 2)
    got = pendulum.angular_acceleration(np.array([th]), np.array([om]), np.array([u]))
    np.testing.assert_allclose(got, [expect])


def test_pendulum_rk4_step_matches_ode_solution():
    th0, om0, u = 0.2, 0.5, -20.0

    def f(_, y):
        return [y[1], pendulum.angular_acceleration(np.array([y[0]]), np.array([y[1]]),
                                                    np.array([u]))[0]]

    sol = solve_ivp(f, (0, 0.1), [th0, om0], rtol=1e-10, atol=1e-12)
    th, om = pendulum.rk4_step(np.array([th0]), np.array([om0]), np.array([u]))
    np.testing.assert_allclose([th[0], om[0]], sol.y[:, -1], atol=1e-3)  # one RK4 step of 0.1 s


def test_pendulum_fails_past_half_pi_with_minus_one():
    env = pendulum.PendulumEnv()
    s = np.array([[1.55, 3.0], [0.0, 0.0]])
    nxt, r, term = env.step_batch(s, np.zeros((2, 1)), np.random.default_rng(0))
    assert term.tolist() == [True, False]
    assert r.tolist() == [-1.0, 0.0]
    # a stabilising linear controller keeps it up; no control lets it fall
    dyn = env.dynamics()
    up, _ = rollout_returns(dyn, lambda x: 200 * x[:, :1] + 40 * x[:, 1:], 500, 30, seed=1)
    down, _ = rollout_returns(dyn, lambda x: np.zeros((len(x), 1)), 500, 30, seed=1)
    assert up.mean() > -0.05 and down.mean() < -0.95


def test_intruder_cost_and_drift():
    cam = np.array([[0.0, 0.0], [0.0, 0.0], [0.5, 0.5]])
    x = np.array([[0.8, 0.0], [0.02, 0.0], [0.5, 0.4]])
    np.testing.assert_allclose(intruder.monitoring_cost(cam, x),
                               [0.5 / 0.8, 0.02 / 0.05, 0.1 / np.hypot(0.5, 0.4)])
    np.testing.assert_allclose(intruder.intruder_drift(np.array([[0.6, 0.8], [0.03, 0.0]])),
                               [[-0.03, -0.04], [-0.03, 0.0]])
    env = intruder.IntruderEnv()
    s = np.array([[0.95, 0.0, 0.6, 0.8]])
    nxt, r, _ = env.step_batch(s, np.array([[0.3, -0.05]]), np.random.default_rng(2))
    noise = np.random.default_rng(2).uniform(-0.05, 0.05, size=(1, 2))
    np.testing.assert_allclose(nxt[0, :2], [1.0, -0.05])  # step clipped to 0.1, then the box
    np.testing.assert_allclose(nxt[0, 2:], np.array([0.57, 0.76]) + noise[0])
    np.testing.assert_allclose(r, -intruder.monitoring_cost(nxt[:, :2], nxt[:, 2:]))


@pytest.mark.filterwarnings("ignore:.*symmetric and normalized")
@pytest.mark.parametrize("env_id", ["kestrel/Toy1D-v0", "kestrel/LPPendulum-v0",
                                    "kestrel/IntruderMonitoring-v0"])
def test_registered_envs_pass_gymnasium_checks(env_id):
    env = gym.make(env_id)
    check_env(env.unwrapped, skip_render_check=True)
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
