"""Cart-pole with wind (thesis §5.3.2, Fig. 5-4).

The Barto et al. (1983) cart-pole with m_c = m_p = l = 1 (l the pivot-to-centre length, as
in Barto), a wind force f pushing the pole in the direction of gravity (the misspecification
knob) and N(0, 0.01²) noise on ψ each step. Actions ±5 N; the episode starts at all zeros and
ends when |ψ| > π/15 or after 500 steps; reward 1 - |ψ|/(π/15) (0 once fallen).

Equations (Barto et al. 1983, the form Gymnasium's CartPole uses), with g' the effective
gravity::

    τ  = (F + m_p l ψ̇² sin ψ) / (m_c + m_p)
    ψ̈ = (g' sin ψ - τ cos ψ) / (l (4/3 - m_p cos² ψ / (m_c + m_p)))
    ẍ  = τ - m_p l ψ̈ cos ψ / (m_c + m_p)

Choices where the thesis gives no value: g = 9.8, dt = 0.02 s, explicit Euler (x and ψ move
with the old velocities, as in Gymnasium); the wind is a force f on the pole's mass along
gravity, so its torque grows with sin ψ like gravity's: g' = g + f / m_p (``wind_form=
"gravity"``, the default). Because that form can be absorbed by the model class (a heavier or
shorter pole), ``wind_form="constant"`` is offered as a second reading: a push of constant
size f / m_p away from upright, g sin ψ → g sin ψ + (f / m_p) sign ψ, which no (m_c, m_p, l)
reproduces. The cart's track is unbounded (the thesis's value grid leaves x out).
"""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from firmware_sim.rigs.batch_env import BatchEnv
from firmware_sim.rigs.rollout import BatchDynamics

PSI_MAX = np.pi / 15


@dataclass(frozen=True)
class CartPoleParams:
    """The rig's constants (thesis §5.3.2; g, dt and the wind form are our choices)."""

    wind_f: float = 0.0
    wind_form: str = "gravity"
    m_c: float = 1.0
    m_p: float = 1.0
    length: float = 1.0
    g: float = 9.8
    dt: float = 0.02
    force: float = 5.0
    noise_psi: float = 0.01
    psi_max: float = PSI_MAX


def accelerations(p: CartPoleParams, psi: np.ndarray, psi_dot: np.ndarray,
                  force: np.ndarray, g_eff: float) -> tuple[np.ndarray, np.ndarray]:
    """(ẍ, ψ̈) of the Barto cart-pole for applied force F and effective gravity g'."""
    total = p.m_c + p.m_p
    sin, cos = np.sin(psi), np.cos(psi)
    # τ = (F + m_p l ψ̇² sin ψ) / (m_c + m_p)
    tau = (force + p.m_p * p.length * psi_dot**2 * sin) / total
    # ψ̈ = (g' sin ψ - τ cos ψ) / (l (4/3 - m_p cos²ψ / (m_c + m_p)))
    psi_acc = (g_eff * sin - cos * tau) / (p.length * (4.0 / 3.0 - p.m_p * cos**2 / total))
    # ẍ = τ - m_p l ψ̈ cos ψ / (m_c + m_p)
    x_acc = tau - p.m_p * p.length * psi_acc * cos / total
    return x_acc, psi_acc


def reward(psi: np.ndarray, psi_max: float = PSI_MAX) -> np.ndarray:
    """ρ = 1 - |ψ|/(π/15), and 0 once the pole has fallen (§5.3.2)."""
    return np.maximum(1.0 - np.abs(psi) / psi_max, 0.0)


def step_batch(p: CartPoleParams, state: np.ndarray, action: np.ndarray,
               rng: np.random.Generator | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One step for states (n, 4) = (x, ψ, ẋ, ψ̇) and action labels (n,): 0 = -F, 1 = +F."""
    x, psi, v, w = state.T
    force = np.where(np.asarray(action) == 1, p.force, -p.force)
    if p.wind_form == "gravity":
        # wind along gravity: g' = g + f / m_p
        x_acc, psi_acc = accelerations(p, psi, w, force, p.g + p.wind_f / p.m_p)
    else:
        # constant push away from upright: g sin ψ + (f / m_p) sign ψ
        x_acc, psi_acc = accelerations(p, psi, w, force, p.g)
        total = p.m_c + p.m_p
        cos = np.cos(psi)
        d_psi = p.wind_f / p.m_p * np.sign(psi) / (p.length * (4.0 / 3.0 - p.m_p * cos**2 / total))
        psi_acc = psi_acc + d_psi
        x_acc = x_acc - p.m_p * p.length * d_psi * cos / total
    psi_new = psi + p.dt * w
    if rng is not None and p.noise_psi > 0:
        psi_new = psi_new + rng.normal(0.0, p.noise_psi, psi.shape)
    nxt = np.stack([x + p.dt * v, psi_new, v + p.dt * x_acc, w + p.dt * psi_acc], axis=1)
    done = np.abs(psi_new) > p.psi_max
    return nxt, reward(psi_new, p.psi_max), done


def dynamics(p: CartPoleParams) -> BatchDynamics:
    """The true dynamics (with noise) for vectorised rollouts from the upright start."""
    return BatchDynamics(reset=lambda n, rng: np.zeros((n, 4)),
                         step=lambda s, a, rng: step_batch(p, s, a, rng),
                         observe=lambda s, rng: s.copy())


class CartPoleWindEnv(BatchEnv):
    """Gymnasium env of the rig: observation (x, ψ, ẋ, ψ̇), actions 0 = -5 N, 1 = +5 N."""

    def __init__(self, wind_f: float = 0.0, wind_form: str = "gravity") -> None:
        if not np.isfinite(wind_f):
            raise ValueError(f"wind_f must be finite, got {wind_f}")
        if wind_form not in ("gravity", "constant"):
            raise ValueError(f"wind_form must be 'gravity' or 'constant', got {wind_form!r}")
        self.params = CartPoleParams(wind_f=float(wind_f), wind_form=wind_form)
        big = np.full(4, np.inf)
        self.observation_space = gym.spaces.Box(-big, big, dtype=np.float64)
        self.action_space = gym.spaces.Discrete(2)
        self._state = np.zeros(4)

    def batch_dynamics(self) -> BatchDynamics:
        return dynamics(self.params)
