"""A simulated stand-in for the hydrodynamic cart-pole (thesis §5.3.3, Fig. 5-5).

The thesis's rig is real hardware: a 6.5 cm × 20 cm flat plate pinned at its trailing edge to a
50 Hz linear actuator in a water channel at Re = 15,000, pointing upstream (passively unstable,
a weather vane). Its data are not public, so this module is a STAND-IN, not a reproduction: a
plate whose dynamics the standard cart-pole model class cannot represent, with

* a weather-vane moment from the normal-force coefficient C_N(α) = 2π sin α before stall,
  blending to 2 sin α after it, at the apparent angle α = ψ - atan(ẋ/U) - r ψ̇ / U;
* a hidden first-order wake lag: the moment follows C_N with time constant τ_w;
* quadratic and linear rotational damping (added mass folded into the gains);
* vortex-shedding torque at the Strouhal frequency 0.2 U / chord plus white torque noise;
* a first-order actuator lag between the commanded and the actual cart acceleration;
* sensor noise on the reported (x, ψ, ẋ, ψ̇).

Observation (x, ψ, ẋ, ψ̇); action a ∈ [-1, 1] commands a cart acceleration a·A_max. The episode
ends when |ψ| > π/15, when the cart leaves its ±0.3 m travel, or after 500 steps (10 s). Reward:
a quadratic cost, ρ = 1 - (ψ / (π/15))², 0 once fallen. All gains below are our choices (the
thesis gives none); U = Re ν / chord ≈ 0.23 m/s with ν = 1e-6 m²/s.

The gains are set so that the rig is hard in the way the thesis's was: the plate diverges
fast (strong weather vane), the 150 ms actuator lag and the 300 ms wake lag put the response
to a command several steps behind it, and the sensors are noisy, so a cart-pole model fitted
by least squares (which has no lag, no wake state and no ẋ → α coupling) plans a controller
that is too aggressive and drops the plate. An earlier, milder setting (40 ms actuator lag,
100 ms wake lag, gain 1.4) was held up by almost any cart-pole model's policy, so it could not
show a difference between ML and RBMS.
"""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from firmware_sim.rigs.rollout import BatchDynamics

PSI_MAX = np.pi / 15


@dataclass(frozen=True)
class HydroParams:
    """Constants of the stand-in (all our choices; see the module docstring)."""

    chord: float = 0.065
    flow: float = 15_000 * 1e-6 / 0.065
    dt: float = 0.02
    accel_max: float = 2.0
    actuator_lag: float = 0.15
    wake_lag: float = 0.3
    aero_gain: float = 6.0
    cart_gain: float = 4.0
    lever: float = 0.03
    damping_quadratic: float = 0.5
    damping_linear: float = 0.3
    stall_angle: float = 0.35
    shedding_amplitude: float = 0.3
    torque_noise: float = 0.2
    sensor_noise: float = 0.01
    x_max: float = 0.3
    psi_max: float = PSI_MAX
    start_psi: float = 0.02


def normal_force(alpha: np.ndarray, stall: float) -> np.ndarray:
    """C_N(α): thin-plate 2π sin α before stall, 2 sin α after, blended smoothly."""
    blend = np.exp(-((alpha / stall) ** 2))
    return (2 * np.pi * blend + 2.0 * (1.0 - blend)) * np.sin(alpha)


def step_batch(p: HydroParams, state: np.ndarray, action: np.ndarray,
               rng: np.random.Generator | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One 50 Hz step for internal states (n, 7) = (x, ψ, ẋ, ψ̇, wake, u, phase)."""
    x, psi, v, w, wake, u, phase = state.T
    a = np.clip(np.asarray(action, dtype=float).reshape(len(x)), -1.0, 1.0)
    # actuator lag: u̇ = (a - u) / τ_a
    u_new = u + p.dt / p.actuator_lag * (a - u)
    x_acc = p.accel_max * u_new
    # apparent angle α = ψ - atan(ẋ / U) - r ψ̇ / U, wake: ẇ = (C_N(α) - w) / τ_w
    alpha = psi - np.arctan(v / p.flow) - p.lever * w / p.flow
    wake_new = wake + p.dt / p.wake_lag * (normal_force(alpha, p.stall_angle) - wake)
    shed = p.shedding_amplitude * np.sin(phase)
    noise = 0.0 if rng is None else rng.normal(0.0, p.torque_noise, len(x))
    psi_acc = (p.aero_gain * wake_new - p.cart_gain * np.cos(psi) * x_acc
               - p.damping_quadratic * w * np.abs(w) - p.damping_linear * w + shed + noise)
    w_new = w + p.dt * psi_acc
    psi_new = psi + p.dt * w_new
    v_new = v + p.dt * x_acc
    x_new = x + p.dt * v_new
    phase_new = phase + 2 * np.pi * 0.2 * p.flow / p.chord * p.dt
    nxt = np.stack([x_new, psi_new, v_new, w_new, wake_new, u_new, phase_new], axis=1)
    done = (np.abs(psi_new) > p.psi_max) | (np.abs(x_new) > p.x_max)
    rew = np.where(done, 0.0, 1.0 - (psi_new / p.psi_max) ** 2)
    return nxt, rew, done


def reset_batch(p: HydroParams, n: int, rng: np.random.Generator) -> np.ndarray:
    """Near upright at rest, with a random shedding phase."""
    s = np.zeros((n, 7))
    s[:, 1] = rng.uniform(-p.start_psi, p.start_psi, n)
    s[:, 6] = rng.uniform(0, 2 * np.pi, n)
    return s


def observe(p: HydroParams, state: np.ndarray, rng: np.random.Generator | None) -> np.ndarray:
    """What the sensors report: (x, ψ, ẋ, ψ̇) with noise."""
    obs = state[:, :4].copy()
    if rng is not None and p.sensor_noise > 0:
        obs += rng.normal(0.0, p.sensor_noise, obs.shape)
    return obs


def dynamics(p: HydroParams) -> BatchDynamics:
    """The stand-in's dynamics for vectorised rollouts."""
    return BatchDynamics(reset=lambda n, rng: reset_batch(p, n, rng),
                         step=lambda s, a, rng: step_batch(p, s, a, rng),
                         observe=lambda s, rng: observe(p, s, rng))


class HydroCartPoleEnv(gym.Env):
    """Gymnasium env of the stand-in: observation (x, ψ, ẋ, ψ̇), action a ∈ [-1, 1]."""

    metadata = {"render_modes": []}

    def __init__(self, flow_scale: float = 1.0) -> None:
        if not flow_scale > 0:
            raise ValueError(f"flow_scale must be > 0, got {flow_scale}")
        base = HydroParams()
        self.params = HydroParams(flow=base.flow * flow_scale,
                                  aero_gain=base.aero_gain * flow_scale**2)
        big = np.full(4, np.inf)
        self.observation_space = gym.spaces.Box(-big, big, dtype=np.float64)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), dtype=np.float64)
        self._state = np.zeros(7)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed, options=options)
        self._state = reset_batch(self.params, 1, self.np_random)[0]
        return observe(self.params, self._state[None], self.np_random)[0], {}

    def step(self, action):
        a = np.asarray(action, dtype=float).reshape(1)
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action {action!r} is not finite")
        nxt, rew, done = step_batch(self.params, self._state[None], a, self.np_random)
        self._state = nxt[0]
        obs = observe(self.params, self._state[None], self.np_random)[0]
        return obs, float(rew[0]), bool(done[0]), False, {}
