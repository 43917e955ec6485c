"""Lagoudakis & Parr's inverted pendulum (thesis §6.2.2, Fig. 6-1(c)).

The thesis refers to Lagoudakis and Parr (2003, "Least-squares policy iteration", JMLR 4,
§9.1) for the system: a pendulum of mass m on a cart of mass M, half-length l, driven by a
horizontal force u on the cart,

    θ̈ = [g sin θ − α m l θ̇² sin(2θ)/2 − α cos θ · u] / [4l/3 − α m l cos² θ],   α = 1/(m + M)

with g = 9.8, m = 2, M = 8, l = 0.5, a control step dt = 0.1 s, u ∈ [−50, 50] plus noise
U[−10, 10] on the applied force. The episode fails (reward −1, terminal) when |θ| > π/2;
every other step earns 0 (Lagoudakis & Parr's reward). The thesis starts it upright
(θ = θ̇ = 0). Not given by the thesis, chosen here: the integrator (classical RK4 over each
0.1 s step with the force held) and the horizon T = 30 steps (3 s, :data:`PENDULUM_HORIZON`),
so a return lies in [−1, 0].
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from firmware_sim.rigs.vector_rig import VectorRig

G = 9.8
MASS_PENDULUM = 2.0
MASS_CART = 8.0
HALF_LENGTH = 0.5
ALPHA = 1.0 / (MASS_PENDULUM + MASS_CART)
DT = 0.1
MAX_FORCE = 50.0
FORCE_NOISE = 10.0
FAIL_ANGLE = np.pi / 2
PENDULUM_HORIZON = 30  # not given by the thesis; chosen here
MAX_RATE = 12.0  # observation bound on |θ̇| (rad/s); rates stay well inside it before failure


def angular_acceleration(theta: np.ndarray, omega: np.ndarray, u: np.ndarray) -> np.ndarray:
    """θ̈ of Lagoudakis & Parr (2003) §9.1, elementwise."""
    ml = ALPHA * MASS_PENDULUM * HALF_LENGTH
    num = G * np.sin(theta) - ml * omega**2 * np.sin(2 * theta) / 2 - ALPHA * np.cos(theta) * u
    return num / (4 * HALF_LENGTH / 3 - ml * np.cos(theta) ** 2)


def rk4_step(theta: np.ndarray, omega: np.ndarray, u: np.ndarray, dt: float = DT):
    """One classical Runge–Kutta step of (θ, θ̇) with the force ``u`` held over ``dt``."""

    def f(th, om):
        return om, angular_acceleration(th, om, u)

    k1 = f(theta, omega)
    k2 = f(theta + dt / 2 * k1[0], omega + dt / 2 * k1[1])
    k3 = f(theta + dt / 2 * k2[0], omega + dt / 2 * k2[1])
    k4 = f(theta + dt * k3[0], omega + dt * k3[1])
    th = theta + dt / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
    om = omega + dt / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
    return th, om


class PendulumEnv(VectorRig):
    """Gymnasium env ``kestrel/LPPendulum-v0``: state ``[θ, θ̇]``, action ``[u]`` (newtons)."""

    def __init__(self, horizon: int = PENDULUM_HORIZON):
        self.horizon = int(horizon)
        high = np.array([np.pi, MAX_RATE])
        self.observation_space = spaces.Box(-high, high, dtype=np.float64)
        self.action_space = spaces.Box(-MAX_FORCE, MAX_FORCE, shape=(1,), dtype=np.float64)
        self.return_range = (-1.0, 0.0)

    def reset_batch(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """Upright and at rest (thesis §6.2.2)."""
        return np.zeros((n, 2))

    def step_batch(self, states, actions, rng):
        """RK4 over 0.1 s with u + U[−10, 10]; reward −1 and terminal once |θ| > π/2."""
        u = self.clip_actions(actions)[:, 0] + rng.uniform(
            -FORCE_NOISE, FORCE_NOISE, size=len(states)
        )
        th, om = rk4_step(states[:, 0], states[:, 1], u)
        failed = np.abs(th) > FAIL_ANGLE
        nxt = np.column_stack([th, np.clip(om, -MAX_RATE, MAX_RATE)])
        return nxt, np.where(failed, -1.0, 0.0), failed
