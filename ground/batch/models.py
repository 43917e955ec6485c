"""Parametric dynamics model classes of §5.3 and their maximum-likelihood fits (eq. 2.6).

* :class:`MountainCarModel` (θ1, θ2): the standard car, ẋ' = ẋ + a + θ1 cos(θ2 x), x' = x + ẋ'
  (one hill shape for the whole track: no second valley, no rock), §5.3.1;
* :class:`CartPoleModel` (m_c, m_p, l): the Barto et al. (1983) cart-pole with g = 9.8 and
  dt = 0.02 known, §5.3.2 and §5.3.3.

ML (eq. 2.6, θ̂ = argmax Π m(s, a, s'; θ)) under Gaussian noise on the velocity updates is least
squares on those updates, which is what the fits below solve. Each model's ``successor`` is
deterministic (the mean), the form value iteration plans with.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import optimize

from ground.batch.tasks import MC_V_MAX, MC_X_MIN
from ground.batch.transitions import Transitions
from kestrel.cli import InputError


@dataclass(frozen=True)
class MountainCarModel:
    """The standard mountain-car model class with parameters θ = (θ1, θ2)."""

    theta: tuple[float, float]
    actions: tuple[float, ...] = (-0.001, 0.001)

    def successor(self, states: np.ndarray, action: int) -> np.ndarray:
        x, v = states[:, 0], states[:, 1]
        t1, t2 = self.theta
        # ẋ' = ẋ + a + θ1 cos(θ2 x),  x' = x + ẋ'
        v_new = np.clip(v + self.actions[action] + t1 * np.cos(t2 * x), -MC_V_MAX, MC_V_MAX)
        x_new = x + v_new
        wall = x_new <= MC_X_MIN
        return np.stack([np.where(wall, MC_X_MIN, x_new), np.where(wall, 0.0, v_new)], axis=1)


def fit_mountain_car(data: Transitions, *, seed: int = 0,
                     theta2_range: tuple[float, float] = (0.5, 6.0)) -> MountainCarModel:
    """ML (least squares) θ for the standard car from (x, ẋ) transitions (eq. 2.6).

    Uses the transitions whose velocity was not clipped and that did not hit the wall. θ1 has a
    closed form given θ2; θ2 is found by a grid search over ``theta2_range`` on a random subset
    of 5,000 rows (seeded) and refined on all rows by bounded scalar minimisation.
    """
    if data.state_dim != 2 or not data.discrete:
        raise InputError("fit_mountain_car: needs (x, ẋ) states and discrete actions")
    x, v, v_new = data.observations[:, 0], data.observations[:, 1], data.next_observations[:, 1]
    ok = (np.abs(v_new) < MC_V_MAX - 1e-12) & (data.next_observations[:, 0] > MC_X_MIN)
    acts = np.array(MountainCarModel((0.0, 0.0)).actions)
    a = acts[np.clip(data.actions, 0, len(acts) - 1)]
    y = (v_new - v - a)[ok]
    x = x[ok]
    if y.size < 3:
        raise InputError("fit_mountain_car: fewer than 3 usable transitions")

    def sse(t2: float, xs: np.ndarray, ys: np.ndarray) -> tuple[float, float]:
        c = np.cos(t2 * xs)
        t1 = float(ys @ c / max(c @ c, 1e-300))  # θ1 = Σ y cos / Σ cos²
        return float(np.sum((ys - t1 * c) ** 2)), t1

    rng = np.random.default_rng(seed)
    sub = rng.choice(y.size, min(y.size, 5_000), replace=False)
    xs, ys = x[sub], y[sub]
    grid = np.linspace(*theta2_range, 552)
    c = np.cos(np.outer(grid, xs))  # all θ2 at once: (552, n)
    t1 = (c @ ys) / np.maximum(np.einsum("ij,ij->i", c, c), 1e-300)
    best = grid[int(np.argmin(np.sum((ys[None, :] - t1[:, None] * c) ** 2, axis=1)))]
    width = grid[1] - grid[0]
    res = optimize.minimize_scalar(lambda t: sse(t, x, y)[0], bounds=(best - width, best + width),
                                   method="bounded")
    t2 = float(res.x)
    return MountainCarModel((sse(t2, x, y)[1], t2))


@dataclass(frozen=True)
class CartPoleModel:
    """The Barto cart-pole model class with θ = (m_c, m_p, l).

    ``with_position`` says whether states are (x, ψ, ẋ, ψ̇) (hydro, §5.3.3) or (ψ, ẋ, ψ̇)
    (§5.3.2, whose grid leaves x out). ``force_scale`` maps an action value to Newtons
    (1 for ±5 N; our choice 5 for the hydro actions a ∈ [-1, 1]).
    """

    theta: tuple[float, float, float]
    actions: tuple[float, ...] = (-5.0, 5.0)
    with_position: bool = False
    force_scale: float = 1.0
    g: float = 9.8
    dt: float = 0.02

    def accelerations(self, psi: np.ndarray, w: np.ndarray,
                      force: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(ẍ, ψ̈) of Barto et al. (1983) for force F (see firmware's rig for the same form)."""
        m_c, m_p, length = self.theta
        total = m_c + m_p
        sin, cos = np.sin(psi), np.cos(psi)
        # τ = (F + m_p l ψ̇² sin ψ)/(m_c + m_p)
        tau = (force + m_p * length * w**2 * sin) / total
        # ψ̈ = (g sin ψ - τ cos ψ) / (l (4/3 - m_p cos²ψ/(m_c + m_p)))
        psi_acc = (self.g * sin - cos * tau) / (length * (4.0 / 3.0 - m_p * cos**2 / total))
        # ẍ = τ - m_p l ψ̈ cos ψ / (m_c + m_p)
        return tau - m_p * length * psi_acc * cos / total, psi_acc

    def _split(self, states: np.ndarray):
        if self.with_position:
            return states[:, 0], states[:, 1], states[:, 2], states[:, 3]
        return None, states[:, 0], states[:, 1], states[:, 2]

    def successor(self, states: np.ndarray, action: int) -> np.ndarray:
        x, psi, v, w = self._split(states)
        force = np.full(len(psi), self.actions[action] * self.force_scale)
        x_acc, psi_acc = self.accelerations(psi, w, force)
        out = [psi + self.dt * w, v + self.dt * x_acc, w + self.dt * psi_acc]
        if self.with_position:
            out.insert(0, x + self.dt * v)
        return np.stack(out, axis=1)


def _action_values(model: CartPoleModel, data: Transitions) -> np.ndarray:
    if data.discrete:
        return np.asarray(model.actions)[np.clip(data.actions, 0, len(model.actions) - 1)]
    return data.actions[:, 0]


def fit_cartpole(data: Transitions, template: CartPoleModel, *, seed: int = 0,
                 max_rows: int = 50_000) -> CartPoleModel:
    """ML (least squares) θ = (m_c, m_p, l) from the velocity updates (eq. 2.6).

    Residuals (ẋ' - ẋ)/dt - ẍ(θ) and (ψ̇' - ψ̇)/dt - ψ̈(θ), each scaled by its standard deviation
    from a first unweighted fit (Gaussian ML with unknown per-output variance); fitted on at
    most ``max_rows`` random rows (seeded) over log θ so the masses and length stay positive.
    """
    d = 4 if template.with_position else 3
    if data.state_dim != d:
        raise InputError(f"fit_cartpole: needs {d}-dimensional states, got {data.state_dim}")
    rng = np.random.default_rng(seed)
    rows = rng.choice(len(data), min(len(data), max_rows), replace=False)
    s, s_next = data.observations[rows], data.next_observations[rows]
    force = _action_values(template, data)[rows] * template.force_scale
    _, psi, v, w = template._split(s)
    _, _, v2, w2 = template._split(s_next)
    acc_obs = np.stack([(v2 - v) / template.dt, (w2 - w) / template.dt])

    def resid(log_theta: np.ndarray, scale: np.ndarray) -> np.ndarray:
        model = CartPoleModel(tuple(np.exp(log_theta)), template.actions)
        pred = np.stack(model.accelerations(psi, w, force))
        return ((acc_obs - pred) / scale[:, None]).ravel()

    x0 = np.log(np.asarray(template.theta, dtype=float))
    first = optimize.least_squares(resid, x0, args=(np.ones(2),), bounds=(-5.0, 5.0))
    scale = np.maximum(resid(first.x, np.ones(2)).reshape(2, -1).std(axis=1), 1e-9)
    final = optimize.least_squares(resid, first.x, args=(scale,), bounds=(-5.0, 5.0))
    return CartPoleModel(tuple(float(t) for t in np.exp(final.x)), template.actions,
                         template.with_position, template.force_scale, template.g, template.dt)
